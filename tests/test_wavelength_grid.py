"""The one wavelength-grid parser (issue 24 item 7): every spelling, and the errors naming the field."""

from __future__ import annotations

import tomllib

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.imaging.camera import camera_matched_wavelengths
from skinoptics.imaging.camera.grid import parse_wavelength_grid

F64 = torch.float64


def test_start_stop_count_and_toml_triple():
    want = torch.tensor([400.0, 500.0, 600.0, 700.0], dtype=F64)
    for spec in ("400:700:4", [400, 700, 4], (400.0, 700.0, 4)):
        g = parse_wavelength_grid(spec)
        torch.testing.assert_close(g.nodes, want, rtol=0, atol=0)
        assert g.quadrature == "trapezoid" and g.spectral_range_nm is None


def test_named_grids():
    u = parse_wavelength_grid("u4")
    torch.testing.assert_close(u.nodes, torch.tensor([400.0, 500.0, 600.0, 700.0], dtype=F64))
    assert u.quadrature == "trapezoid"
    assert parse_wavelength_grid("u1").nodes.tolist() == [550.0]
    p = parse_wavelength_grid("p4", dtype=torch.float32)
    assert p.quadrature == "projected" and p.spectral_range_nm == (400.0, 700.0) and p.nodes.dtype == torch.float32


def test_camera_matched_spellings_agree_and_follow_the_device():
    default = camera_matched_wavelengths(6)
    for spec in ("camera:6", "c6", {"camera": 6}):
        g = parse_wavelength_grid(spec)
        torch.testing.assert_close(g.nodes, default, rtol=0, atol=0)
        assert g.quadrature == "projected" and g.spectral_range_nm == (400.0, 700.0)
    d65 = parse_wavelength_grid("camera:6", illuminant="D65", sensitivities="cie1931").nodes
    assert not torch.equal(d65, default)  # placed for that light and observer


def test_toml_forms():
    data = tomllib.loads('a = [400, 700, 31]\nb = {camera = 12}\nc = "camera:12"\n')
    assert parse_wavelength_grid(data["a"]).nodes.numel() == 31
    torch.testing.assert_close(parse_wavelength_grid(data["b"]).nodes, parse_wavelength_grid(data["c"]).nodes)


@pytest.mark.parametrize(
    "bad",
    [
        "400:700",
        "700:400:4",
        "400:700:1",
        "a:b:c",
        "camera:1",
        "camera:x",
        "c1",
        "x8",
        [400, 700],
        [400, 700, 4.0],
        {"camera": 12, "x": 1},
        {"camera": "12"},
        31,
        None,
    ],
)
def test_bad_spellings_name_the_field(bad):
    with pytest.raises(ValidationError) as e:
        parse_wavelength_grid(bad, key="imaging.wavelengths_nm", source="spec.toml")
    assert e.value.field == "imaging.wavelengths_nm" and e.value.source == "spec.toml"


def test_trial_spec_takes_the_camera_matched_form():
    """``[imaging] wavelengths_nm = {camera = N}``: each device gets N nodes matched to its own light and camera."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from trial_helpers import tiny_raw

    from skinoptics.imaging.camera import camera_matched_wavelengths
    from skinoptics.trials.cases import make_dermatoscope
    from skinoptics.trials.spec import SpecError, spec_from_dict

    raw = tiny_raw()
    raw["imaging"]["wavelengths_nm"] = {"camera": 6}
    spec = spec_from_dict(raw, "tiny.toml")
    im = json.dumps(spec.data["imaging"], sort_keys=True)
    for dev in (spec.data["devices"][0], spec.data["reference"]):
        cam = make_dermatoscope(json.dumps(dev, sort_keys=True), im).camera
        want = camera_matched_wavelengths(6, illuminant=dev["illuminant"], sensitivities=dev["camera"])
        torch.testing.assert_close(cam.wavelengths, want, rtol=0, atol=0)
        assert cam.quadrature == "projected"
    raw["imaging"]["wavelengths_nm"] = {"camera": 1}
    with pytest.raises(SpecError) as e:
        spec_from_dict(raw, "tiny.toml")
    assert e.value.field == "imaging.wavelengths_nm" and "tiny.toml" in str(e.value)
