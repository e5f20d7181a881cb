"""Image-level validation runs end to end on a tiny grid and reports finite, sensible numbers."""

import math

import pytest

from skinoptics.errors import ValidationError
from skinoptics.experiments.validate_images import ImageValidationConfig, run_image_validation


def test_tiny_image_validation(tmp_path):
    cfg = ImageValidationConfig(
        depths_mm=(0.1458,),
        wavelengths_nm=(450.0, 550.0, 650.0),
        pixels=12,
        field_of_view_mm=4.0,
        lesion_radius_mm=1.0,
        photons=4000,
        methods=("km",),
    )
    cache = tmp_path / "mc.pt"
    res = run_image_validation(cfg, out_dir=tmp_path, progress=False, verbose=False, mc_cache=cache)
    assert len(res["rows"]) == 2  # lateral spread on and off
    for r in res["rows"]:
        for k in ("de_lesion", "de_skin", "de_pixel_mean", "de_pixel_p95", "de_pixel_mc_noise"):
            assert math.isfinite(r[k]) and r[k] >= 0
        assert 0 < r["contrast_mc"] < 1 and 0 < r["contrast_analytic"] < 1
    assert (tmp_path / "validate_images.csv").is_file() and cache.is_file()
    again = run_image_validation(cfg, progress=False, verbose=False, mc_cache=cache)  # served from the cache
    assert again["mc_seconds"] == 0.0 and again["rows"] == res["rows"]


def test_bad_config():
    with pytest.raises(ValidationError, match="lesion_radius_mm"):
        ImageValidationConfig(lesion_radius_mm=5.0).validate()
    with pytest.raises(ValidationError, match="photons"):
        ImageValidationConfig(photons=10).validate()
