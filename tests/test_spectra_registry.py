"""The chromophore registry (``skinoptics.spectra.CHROMOPHORES``) is the one place that defines a chromophore.

The test adds one entry — and nothing else — in a fresh interpreter before the tissue package is imported, then checks
that the new chromophore is a validated layer field, enters the absorption sum with its spectrum, is a per-pixel map,
has a default inversion range and is accepted (and range-checked) in a phantom file.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from skinoptics import spectra
from skinoptics.errors import ValidationError
from skinoptics.tissue import LAYER_FIELDS, Layer
from skinoptics.tissue.layers import VOLUME_FRACTIONS

REPO = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import math, sys, types
    pkg = types.ModuleType("skinoptics")           # import skinoptics.spectra without the package __init__,
    pkg.__path__ = [sys.argv[1] + "/skinoptics"]   # which imports the tissue layer before we can register
    sys.modules["skinoptics"] = pkg
    import skinoptics.spectra as sp
    # ---- the one registry entry (a test dye with bilirubin's spectrum) ----
    sp.CHROMOPHORES["test_dye"] = sp.Chromophore(
        "test_dye", "test_dye_g_per_L", "g/L", ("bilirubin",), "test: bilirubin spectrum", (0.0, math.inf),
        (1e-4, 1e-2), "test range")
    # ------------------------------------------------------------------------
    import torch
    from skinoptics.errors import ValidationError
    from skinoptics.inversion import registry_bound
    from skinoptics.tissue import LAYER_FIELDS, phantom_from_dict
    assert "test_dye_g_per_L" in LAYER_FIELDS
    doc = {"phantom": {"name": "t"}, "layers": [{"name": "a", "thickness_mm": 0.1, "mus_per_mm": 10.0,
                                                 "test_dye_g_per_L": 0.01}],
           "maps": {"dye": ["a.test_dye_g_per_L"]}}
    m = phantom_from_dict(doc, "dye.toml")
    wl = torch.tensor([450.0, 600.0], dtype=torch.float64)
    mua = m.optical_properties(wl).mua[:, 0]
    expect = 0.01 * sp.bilirubin(wl)
    assert torch.allclose(mua, expect, rtol=1e-12), (mua, expect)
    mapped = m.optical_properties(wl, {"dye": torch.full((1, 1, 1), 0.02, dtype=torch.float64)}).mua[0, 0, 0, :, 0]
    assert torch.allclose(mapped, 2 * expect, rtol=1e-12)
    b = registry_bound(m, "dye")
    assert (b.lo, b.hi, b.scale) == (1e-4, 1e-2, "log"), b
    doc["layers"][0]["test_dye_g_per_L"] = -1.0
    try:
        phantom_from_dict(doc, "dye.toml")
    except ValidationError as exc:
        assert "dye.toml" in str(exc) and "test_dye_g_per_L" in str(exc), str(exc)
    else:
        raise AssertionError("negative concentration accepted")
    print("OK")
""")


def test_one_registry_entry_adds_a_chromophore_everywhere():
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(REPO)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().endswith("OK"), out.stderr[-3000:]


def test_layer_fields_come_from_the_registry():
    for c in spectra.CHROMOPHORES.values():
        assert c.field in LAYER_FIELDS and hasattr(Layer("x", 0.1, mus_per_mm=1.0), c.field)
        assert (c.field in VOLUME_FRACTIONS) == c.volume_fraction
        if c.mix_field:
            assert LAYER_FIELDS[c.mix_field][:2] == (0.0, 1.0)
        lo, hi = c.physiological
        assert c.allowed[0] <= lo < hi <= c.allowed[1] and c.citation and c.physiological_source


def test_mixture_is_the_weighted_sum_of_its_spectra():
    wl = torch.tensor([420.0, 560.0, 680.0], dtype=torch.float64)
    mel = spectra.CHROMOPHORES["melanin"].absorption(wl, 0.7)
    assert torch.allclose(mel, 0.7 * spectra.eumelanin(wl) + 0.3 * spectra.pheomelanin(wl), rtol=1e-12)
    bl = spectra.absorption("blood", wl, mix=0.9)
    assert torch.allclose(bl, spectra.blood(wl, 0.9), rtol=1e-12)


def test_bad_registry_entry_is_refused():
    with pytest.raises(ValidationError, match="SPECTRA"):
        spectra.Chromophore("x", "x", "g/L", ("no_such_spectrum",), "c", (0.0, 1.0), (0.1, 0.2), "s")
