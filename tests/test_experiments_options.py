"""experiments/options.py: the option parsers the experiment commands share."""

import argparse

import pytest

from skinoptics.experiments.options import float_list, name_list


def test_float_list():
    assert float_list("25.8, 45.8 65.8") == (25.8, 45.8, 65.8)
    assert float_list("") == ()
    with pytest.raises(argparse.ArgumentTypeError, match="'1,x'"):
        float_list("1,x")


def test_name_list():
    assert name_list(" a, b,,c ") == ("a", "b", "c")
