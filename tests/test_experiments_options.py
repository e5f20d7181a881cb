"""experiments/options.py: the option parsers the experiment commands share."""

import argparse

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.experiments.options import float_list, name_list, wavelength_grid


def test_float_list():
    assert float_list("25.8, 45.8 65.8") == (25.8, 45.8, 65.8)
    assert float_list("") == ()
    with pytest.raises(argparse.ArgumentTypeError, match="'1,x'"):
        float_list("1,x")


def test_name_list():
    assert name_list(" a, b,,c ") == ("a", "b", "c")


def test_wavelength_grid():
    torch.testing.assert_close(
        wavelength_grid("400:700:4", source="t"), torch.tensor([400.0, 500.0, 600.0, 700.0], dtype=torch.float64)
    )
    for bad in ("400:700", "700:400:4", "400:700:1", "a:b:c"):
        with pytest.raises(ValidationError, match="wavelengths"):
            wavelength_grid(bad, source="t")
