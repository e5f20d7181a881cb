"""Tests of skinoptics.inversion: round trips, bounds, errors, uncertainty and identifiability, baseline, loader."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError
from skinoptics.inversion import PARAMETERS, Bound, ForwardModel, TsumuraUnmixing, fit_image, fit_spectra, tsumura_unmix
from skinoptics.inversion.data import issa_path, load_issa
from skinoptics.tissue import load_phantom

BANDS = torch.tensor([420.0, 460.0, 500.0, 540.0, 560.0, 580.0, 620.0, 680.0], dtype=torch.float64)
FREE3 = ("epidermal_melanin", "blood", "so2")
# hand-picked truths inside the documented ranges (light to dark skin, low to high blood)
TRUTH = {"epidermal_melanin": [0.01, 0.05, 0.2], "blood": [0.01, 0.04, 0.1], "so2": [0.5, 0.75, 0.9]}


@pytest.fixture(scope="module")
def model():
    return load_phantom("vct-derma-model2")


@pytest.fixture(scope="module")
def clean(model):
    fm = ForwardModel(model, BANDS, FREE3)
    x = {k: torch.tensor(v, dtype=torch.float64) for k, v in TRUTH.items()}
    return fm.spectra(x)


# ------------------------------------------------------------------------------------------------ round trips
def test_round_trip_noise_free_spectra(model, clean):
    res = fit_spectra(clean, BANDS, model, FREE3, n_starts=2)
    for k, v in TRUTH.items():
        assert torch.allclose(res.params[k], torch.tensor(v, dtype=torch.float64), rtol=1e-4, atol=1e-5), k
    assert bool(res.converged.all())
    assert float(res.rmse.max()) < 1e-7
    assert res.residual.shape == clean.shape and res.spectra.shape == clean.shape


def test_round_trip_float32(model, clean):
    res = fit_spectra(clean.float(), BANDS.float(), model, FREE3, n_starts=2)
    assert res.params["epidermal_melanin"].dtype == torch.float32
    mel = torch.tensor(TRUTH["epidermal_melanin"])
    assert torch.allclose(res.params["epidermal_melanin"], mel, rtol=2e-2)


@pytest.mark.parametrize("optimizer", ["adam", "lbfgs"])
def test_gradient_optimizers_reduce_misfit(model, clean, optimizer):
    init = {"epidermal_melanin": 0.03, "blood": 0.03, "so2": 0.7}
    res = fit_spectra(clean, BANDS, model, FREE3, optimizer=optimizer, max_iter=60, lr=0.1, init=init)
    start = fit_spectra(clean, BANDS, model, FREE3, init=init, max_iter=1)  # one LM step from the same start
    assert float(res.rmse.median()) < 0.01
    assert torch.isfinite(res.rmse).all() and start.rmse.shape == res.rmse.shape


def test_fd_and_ad_jacobians_agree(model, clean):
    a = fit_spectra(clean[:1], BANDS, model, FREE3, noise_sigma=0.01, jacobian="fd")
    b = fit_spectra(clean[:1], BANDS, model, FREE3, noise_sigma=0.01, jacobian="ad")
    for k in FREE3:
        assert torch.allclose(a.params[k], b.params[k], rtol=1e-5)
        assert torch.allclose(a.std[k], b.std[k], rtol=1e-4)


def test_fit_image_rgb_round_trip(model):
    from skinoptics.imaging import Camera
    from skinoptics.inversion import camera_observation

    cam = Camera(torch.arange(400.0, 701.0, 20.0, dtype=torch.float64))
    free = ("epidermal_melanin", "blood")
    fm = ForwardModel(model, cam.wavelengths, free, observe=camera_observation(cam), specular="polarised")
    x = {
        "epidermal_melanin": torch.tensor([0.02, 0.08, 0.15, 0.3], dtype=torch.float64),
        "blood": torch.tensor([0.02, 0.05, 0.03, 0.08], dtype=torch.float64),
    }
    img = fm(x).T.reshape(1, 3, 2, 2)
    res = fit_image(img, model, camera=cam, free=free, n_starts=2)
    assert res.params["epidermal_melanin"].shape == (1, 2, 2)
    assert torch.allclose(res.params["epidermal_melanin"].reshape(-1), x["epidermal_melanin"], rtol=1e-3)
    assert torch.allclose(res.params["blood"].reshape(-1), x["blood"], rtol=1e-2)
    tv = fit_image(img, model, camera=cam, free=free, tv_weight=1e-3, tv_iter=2, max_iter=5)
    assert tv.params["blood"].shape == (1, 2, 2) and torch.isfinite(tv.params["blood"]).all()


def test_fit_multispectral_image_with_lesion_depth(model):
    free = ("lesion_depth_mm", "epidermal_melanin")
    fm = ForwardModel(model, BANDS, free)
    x = {
        "lesion_depth_mm": torch.tensor([0.03, 0.12], dtype=torch.float64),
        "epidermal_melanin": torch.tensor([0.02, 0.05], dtype=torch.float64),
    }
    img = fm.spectra(x).T.reshape(1, 8, 1, 2)
    res = fit_image(img, model, wavelengths=BANDS, free=free, specular="excluded", n_starts=2)
    assert torch.allclose(res.params["lesion_depth_mm"].reshape(-1), x["lesion_depth_mm"], atol=1e-4)


# ------------------------------------------------------------------------------------------------ bounds
def test_bounds_respected(model):
    # a white, flat spectrum asks for less than no melanin/blood: the fit must stay strictly inside the box
    y = torch.full((2, BANDS.numel()), 0.95, dtype=torch.float64)
    y[1] = 1e-3  # and a black one asks for more than the maximum
    res = fit_spectra(y, BANDS, model, FREE3)
    for k in FREE3:
        b = PARAMETERS[k]
        assert bool((res.params[k] > b.lo).all() and (res.params[k] < b.hi).all()), k
    assert torch.isfinite(res.rmse).all()


def test_bound_reparameterisation_roundtrip():
    for b in (Bound(0.0, 1.0), Bound(1e-4, 0.5, "log")):
        x = torch.tensor(
            [b.lo + 1e-3 * (b.hi - b.lo), 0.5 * (b.lo + b.hi), b.hi - 1e-3 * (b.hi - b.lo)], dtype=torch.float64
        )
        assert torch.allclose(b.forward(b.inverse(x)), x, rtol=1e-9)
        u = torch.tensor([-50.0, 0.0, 50.0], dtype=torch.float64)
        v = b.forward(u)
        assert bool((v >= b.lo).all() and (v <= b.hi).all())
    with pytest.raises(ValidationError):
        Bound(0.0, 1.0, "log")
    with pytest.raises(ValidationError):
        Bound(1.0, 0.5)


# ------------------------------------------------------------------------------------------------ errors
def test_raise_exception_shape(model, clean):
    with pytest.raises(ShapeError):
        fit_spectra(clean[:, :5], BANDS, model, FREE3)
    with pytest.raises(ShapeError):
        fit_spectra(clean[0], BANDS, model, FREE3)
    with pytest.raises(ShapeError):
        fit_image(clean.T.reshape(1, 8, 3), model, wavelengths=BANDS)


def test_nan_input(model, clean):
    y = clean.clone()
    y[1, 3] = float("nan")
    with pytest.raises(ValidationError, match="non-finite"):
        fit_spectra(y, BANDS, model, FREE3)


def test_raise_exception_unknown_parameter(model, clean):
    with pytest.raises(ValidationError, match="free"):
        fit_spectra(clean, BANDS, model, ("epidermal_melanin", "haemoglobin"))
    with pytest.raises(ValidationError, match="bounds"):
        fit_spectra(clean, BANDS, model, ("epidermal_melanin", "dermis.n"))  # a non-chromophore field needs bounds
    with pytest.raises(ValidationError):
        fit_spectra(clean, BANDS, model, ("blood", "blood"))
    with pytest.raises(ValidationError):
        fit_spectra(clean, BANDS, model, FREE3, optimizer="newton")


def test_chromophore_fields_take_the_registry_range(model):
    """A freed 'layer.<chromophore field>' defaults to the cited physiological range of its registry entry."""
    from skinoptics.inversion.parameters import resolve_bounds
    from skinoptics.spectra import CHROMOPHORES

    b = resolve_bounds(("dermis.baseline", "dermis.bilirubin_g_per_L"), model)
    assert (b["dermis.baseline"].lo, b["dermis.baseline"].hi) == CHROMOPHORES["baseline"].physiological
    assert (b["dermis.bilirubin_g_per_L"].lo, b["dermis.bilirubin_g_per_L"].hi) == CHROMOPHORES[
        "bilirubin"
    ].physiological


def test_raise_exception_wavelengths_out_of_range(model):
    wl = torch.tensor([200.0, 400.0, 500.0], dtype=torch.float64)
    with pytest.raises(ValidationError):
        fit_spectra(torch.full((1, 3), 0.3, dtype=torch.float64), wl, model, FREE3)
    with pytest.raises(ValidationError):
        fit_spectra(torch.full((1, 3), 0.3, dtype=torch.float64), torch.tensor([500.0, 450.0, 600.0]), model, FREE3)


# ------------------------------------------------------------------------------------------------ uncertainty
def test_uncertainty_finite_and_flags_unidentifiable(model):
    # β-carotene absorbs nothing above ≈ 550 nm: red-only data cannot see it, melanin they can
    wl = torch.tensor([600.0, 630.0, 660.0, 700.0], dtype=torch.float64)
    free = ("epidermal_melanin", "carotene")
    fm = ForwardModel(model, wl, free)
    y = fm.spectra(
        {
            "epidermal_melanin": torch.tensor([0.05], dtype=torch.float64),
            "carotene": torch.tensor([1e-3], dtype=torch.float64),
        }
    )
    res = fit_spectra(y, wl, model, free, noise_sigma=0.01)
    assert torch.isfinite(res.std["epidermal_melanin"]).all()
    assert bool(res.identifiable["epidermal_melanin"].all())
    assert not bool(res.identifiable["carotene"].any())


def test_uncertainty_scales_with_noise(model, clean):
    a = fit_spectra(clean, BANDS, model, FREE3, noise_sigma=0.01)
    b = fit_spectra(clean, BANDS, model, FREE3, noise_sigma=0.02)
    for k in FREE3:
        assert torch.allclose(b.std[k], 2 * a.std[k], rtol=1e-3)
    corr = a.correlation
    assert corr.shape == (3, 3, 3)
    assert torch.allclose(torch.diagonal(corr, dim1=1, dim2=2), torch.ones(3, 3, dtype=torch.float64), atol=1e-9)


# ------------------------------------------------------------------------------------------------ baseline
def test_tsumura_unmix_recovers_beer_lambert_densities():
    """Closed form: OD = d_mel·a_mel + d_hb·a_hb + d0 is inverted exactly."""
    from skinoptics.imaging import Camera
    from skinoptics.inversion.baseline import _band_vectors

    cam = Camera(torch.arange(400.0, 701.0, 10.0, dtype=torch.float64))
    A = _band_vectors(cam, 0.75)
    d = torch.tensor([[0.01, 0.002, 0.1], [0.05, 0.01, 0.3]], dtype=torch.float64)
    lin = torch.exp(-(d @ A.T))
    dm, dh = tsumura_unmix(lin, cam)
    assert torch.allclose(dm, d[:, 0], rtol=1e-9) and torch.allclose(dh, d[:, 1], rtol=1e-9)
    base = TsumuraUnmixing(cam).calibrate(lin, d[:, 0] * 2, d[:, 1] * 3)
    m, b = base.predict(lin)
    assert torch.allclose(m, 2 * d[:, 0], atol=1e-9)
    with pytest.raises(ValidationError):
        tsumura_unmix(torch.zeros(1, 3, dtype=torch.float64), cam)


# ------------------------------------------------------------------------------------------------ ISSA loader
def test_issa_loader_skips_without_shared(tmp_path, capsys):
    missing = tmp_path / "nope.csv"
    assert issa_path(missing) is None
    with pytest.raises(FileNotFoundError):
        load_issa(missing)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fitting"))
    try:
        import issa_real_skin
    finally:
        sys.path.pop(0)
    assert issa_real_skin.main(["--data", str(missing), "--out", str(tmp_path)]) == 0
    assert "skipped" in capsys.readouterr().out
    assert not (tmp_path / "issa_real_skin.md").exists()


def test_issa_loader_reads_shared(shared_dir):
    d = load_issa(shared_dir / "data" / "skin_spectra" / "issa_dev.csv")
    assert d.reflectance.shape == (4247, 31)
    assert d.wavelengths[0] == 400 and d.wavelengths[-1] == 700
    assert set(d.ethnicity) >= {"CA", "CN", "AF"}
    assert math.isfinite(float(d.reflectance.sum()))


def test_scattering_slope_and_scale_closed_forms(model):
    """Δb leaves μs at 500 nm unchanged; Δb = 0 and scale = 1 are the phantom itself."""
    wl = torch.tensor([450.0, 500.0, 600.0], dtype=torch.float64)
    ref = ForwardModel(model, wl, ("epidermal_melanin",)).spectra(
        {"epidermal_melanin": torch.tensor([0.02], dtype=torch.float64)}
    )
    fm = ForwardModel(model, wl, ("epidermal_melanin", "scattering_slope", "scattering_scale"))
    one = lambda v: torch.tensor([v], dtype=torch.float64)  # noqa: E731
    same = fm.spectra({"epidermal_melanin": one(0.02), "scattering_slope": one(0.0), "scattering_scale": one(1.0)})
    assert torch.allclose(same, ref, rtol=1e-12)
    tilted = fm.spectra({"epidermal_melanin": one(0.02), "scattering_slope": one(1.0), "scattering_scale": one(1.0)})
    assert torch.allclose(tilted[:, 1], ref[:, 1], rtol=1e-12)
    assert bool((tilted[:, 0] - ref[:, 0]).abs() > 1e-4) and bool((tilted[:, 2] - ref[:, 2]).abs() > 1e-4)
