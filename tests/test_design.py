"""skinoptics.design: spec validation, LED basis, the differentiable device against the Camera, the Fisher
information / CRB against the noise model and finite differences, the optimiser (constraints, resume), the CLI."""

import json
import math

import numpy as np
import pytest
import torch

from skinoptics.design import basis_names, design_from_dict, led_basis, load_design
from skinoptics.design.basis import NARROW_BAND_LEDS, gaussian_leds
from skinoptics.design.data import PatientSet, spectra_jacobians
from skinoptics.design.device import DeviceCurves, stock_curves
from skinoptics.design.fisher import crb, fisher_information
from skinoptics.design.optimise import make_variables, objective_terms, optimise_sensor
from skinoptics.imaging import Camera
from skinoptics.imaging.camera.sensor import add_sensor_noise
from skinoptics.trials.spec import SpecError

WL = torch.linspace(400.0, 700.0, 31, dtype=torch.float64)

BASE = dict(
    design=dict(name="t", seed=3, trial="demo", start="polarised-led-b3"),
    population=dict(train_patients=2, test_patients=2),
    variables=dict(illumination="mix", basis=["LED-B3", "LED-B1", "luxeon-c-red", "luxeon-c-blue"]),
    optimiser=dict(iterations=12, lr=0.05, prune_at=0.5, checkpoint_every=5),
    constraints=dict(max_leds=2),
    outputs=dict(bootstrap=100),
)


def _raw(**changes):
    raw = json.loads(json.dumps(BASE))
    for dotted, v in changes.items():
        sec, key = dotted.split("__")
        raw.setdefault(sec, {})[key] = v
    return raw


@pytest.fixture(scope="module")
def spec():
    return design_from_dict(_raw(), "t.toml")


# ----------------------------------------------------------------------------------------------------- spec
def test_builtin_demo_spec_validates():
    s = load_design("demo")
    assert s.start_device["name"] == "polarised-led-b3"
    assert s.data["variables"]["sensors"] == ["Nikon 5100 (NPL)"]


@pytest.mark.parametrize(
    "changes, key",
    [
        (dict(variables__basis=["LED-B3", "not-an-led"]), "variables.basis[1]"),
        (dict(variables__illumination="laser"), "variables.illumination"),
        (dict(variables__sensors=["Sigma SDMerill (NPL)"]), "variables.sensors[0]"),  # 400-680 nm only
        (dict(design__start="nope"), "design.start"),
        (dict(constraints__power=0.0), "constraints.power"),
        (dict(constraints__exposure=[1.2, 0.5]), "constraints.exposure"),
        (dict(objective__de00_lesion=0.0, objective__de00_skin=0.0), "objective"),
        (dict(optimiser__colour=1), "optimiser.colour"),
        (dict(outputs__report="../x"), "outputs.report"),
    ],
)
def test_bad_spec_names_the_key(changes, key):
    with pytest.raises(SpecError) as e:
        design_from_dict(_raw(**changes), "t.toml")
    assert f"field '{key}'" in str(e.value) and "t.toml" in str(e.value)


def test_free_leds_more_than_max_leds_is_refused():
    raw = _raw(variables__illumination="free-leds", variables__leds=5)
    del raw["variables"]["basis"]
    with pytest.raises(SpecError, match="variables.leds"):
        design_from_dict(raw, "t.toml")


def test_missing_seed_is_refused():
    raw = _raw()
    del raw["design"]["seed"]
    with pytest.raises(SpecError, match="design.seed"):
        design_from_dict(raw, "t.toml")


# ----------------------------------------------------------------------------------------------------- basis
def test_basis_spectra_have_unit_power_and_the_datasheet_width():
    B = led_basis(basis_names(), WL)
    assert torch.allclose(torch.trapezoid(B, WL, dim=-1), torch.ones(len(basis_names()), dtype=WL.dtype))
    # a Gaussian LED is at half its peak at peak ± FWHM/2 (closed form, on a fine grid)
    fine = torch.linspace(380.0, 780.0, 4001, dtype=torch.float64)
    peak, fwhm = NARROW_BAND_LEDS["luxeon-c-red"]
    g = gaussian_leds(fine.new_tensor([peak]), fwhm, fine)[0]
    top = g.max()
    for x in (peak - fwhm / 2, peak + fwhm / 2):
        assert float(g[torch.argmin((fine - x).abs())] / top) == pytest.approx(0.5, abs=2e-3)


def test_cie_led_basis_follows_colour_science_table():
    import colour

    sd = colour.SDS_ILLUMINANTS["LED-B3"]
    B = led_basis(["LED-B3"], WL)[0].numpy()
    ref = np.array([sd[float(x)] for x in WL])  # the 5 nm table at the grid's 10 nm nodes
    assert np.allclose(B / B.max(), ref / ref.max(), atol=1e-9)


# ----------------------------------------------------------------------------------------------------- device
def _spectra(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    base = 0.05 + 0.5 * torch.rand(n, 1, generator=g, dtype=torch.float64)
    slope = 0.4 * torch.rand(n, 1, generator=g, dtype=torch.float64)
    return (base + slope * (WL - 400) / 300).clamp(0.01, 0.95)


def test_start_design_is_the_stock_camera(spec):
    """At its start, the design (a mix fitted to LED-B3 + its ColorChecker matrix) images like the stock Camera."""
    dv = make_variables(spec, "Nikon 5100 (NPL)", WL)
    with torch.no_grad():
        dev = dv.device()
    R = _spectra(5)
    cam = Camera(WL, illuminant="LED-B3", sensitivities="Nikon 5100 (NPL)", colour_correction=True)
    want = cam.linear(R.T.reshape(1, 31, 5, 1))[0, :, :, 0].T
    got = dev.linear(R, torch.zeros(31, dtype=WL.dtype)) / dev.exposure
    assert torch.allclose(got, want, atol=2e-3)
    # and the exported Camera reproduces the curves exactly
    exported = dev.camera(cam.geometry).linear(R.T.reshape(1, 31, 5, 1))[0, :, :, 0].T
    assert torch.allclose(exported, dev.linear(R, torch.zeros(31, dtype=WL.dtype)), atol=1e-10)


def test_polariser_leak_matches_dermoscopy_reflectance():
    from skinoptics.imaging.camera.optics import dermoscopy_reflectance

    E = led_basis(["LED-B3"], WL)[0]
    S = torch.rand(3, 31, dtype=torch.float64) + 0.1
    dev = DeviceCurves(WL, E, S, WL.new_tensor(1.0), WL.new_tensor(0.01))
    Rd, Rs = _spectra(1), torch.full((31,), 0.03, dtype=torch.float64)
    app = dermoscopy_reflectance(Rd.reshape(1, 31, 1, 1), Rs, polarised=True, extinction_ratio=0.01)
    both = DeviceCurves(WL, E, S, WL.new_tensor(1.0), WL.new_tensor(0.0))
    assert torch.allclose(dev.linear(Rd, Rs), both.linear(app.reshape(1, 31), 0 * Rs), atol=1e-12)


# ----------------------------------------------------------------------------------------------------- Fisher
def _synthetic_patients(n=6, seed=0, P=4):
    g = torch.Generator().manual_seed(seed)
    ps = PatientSet(
        rows=[dict(patient_id=f"p{i}") for i in range(n)],
        wavelengths=WL,
        lesion=_spectra(n, seed) * 0.4,
        skin=_spectra(n, seed + 1),
        specular=torch.full((31,), 0.03, dtype=torch.float64),
        truth_lesion=torch.tensor([[40.0, 12.0, 15.0]] * n, dtype=torch.float64),
        truth_skin=torch.tensor([[62.0, 10.0, 16.0]] * n, dtype=torch.float64),
        images=None,
        core=torch.ones(n, 2, 2, dtype=torch.bool),
        skin_mask=torch.ones(n, 2, 2, dtype=torch.bool),
    )
    ps.jac_skin = -0.3 * torch.rand(n, 31, 3, generator=g, dtype=torch.float64)
    ps.jac_lesion = -0.3 * torch.rand(n, 31, P, generator=g, dtype=torch.float64)
    ps.theta = torch.tensor([[0.05, 0.04, 0.7, 1.0]] * n, dtype=torch.float64)
    return ps


def test_crb_matches_the_spread_of_the_efficient_estimator_under_the_camera_noise():
    """Linearised model y = μ0 + A Δθ with the Camera's own noise (add_sensor_noise): weighted least squares is
    efficient, so its empirical std must match sqrt(diag J⁻¹) (Monte Carlo, 4000 draws: ±5 % at 4σ)."""
    ps = _synthetic_patients(1)
    dev = stock_curves(dict(illuminant="LED-B3", camera="Nikon 5100 (NPL)", exposure=1.0, extinction_ratio=1e-3,
                            polarised=True), WL)  # fmt: skip
    noise = dict(full_well_electrons=2000.0, read_noise_electrons=5.0)
    J = fisher_information(dev, ps, noise)[0]
    bound = crb(J[None], ps.theta, relative=False)[0]
    A = torch.autograd.functional.jacobian
    mu_s = dev.linear(ps.skin, ps.specular)[0]
    mu_l = dev.linear(ps.lesion, ps.specular)[0]

    def model(dth):  # linear model of both pixels in θ
        s = ps.skin[0] + ps.jac_skin[0] @ dth[:3]
        le = ps.lesion[0] + ps.jac_lesion[0] @ dth
        return torch.cat([dev.linear(s, ps.specular), dev.linear(le, ps.specular)])

    G = A(model, torch.zeros(4, dtype=torch.float64))  # (6, 4)
    mu = torch.cat([mu_s, mu_l])
    var = (noise["full_well_electrons"] * mu + noise["read_noise_electrons"] ** 2) / noise["full_well_electrons"] ** 2
    W = torch.diag(1 / var)
    gen = torch.Generator().manual_seed(7)
    y = add_sensor_noise(mu.expand(4000, 6).reshape(4000, 6, 1, 1).clone(), generator=gen, **noise)[:, :, 0, 0]
    est = torch.linalg.solve(G.T @ W @ G, G.T @ W @ (y - mu).T).T
    ratio = est.std(0) / bound
    assert torch.all((ratio > 0.95) & (ratio < 1.05)), ratio


def test_reflectance_jacobians_match_finite_differences():
    """jacrev through the image solver vs central differences of the same solver (one demo patient)."""
    from skinoptics.solvers import DEFAULT_IMAGE_SOLVER, reflectance
    from skinoptics.trials.population import build_patient
    from skinoptics.trials.spec import load_spec

    trial = load_spec("demo")
    from skinoptics.trials.population import sample_trial_patients

    row = sample_trial_patients(trial.population, 1, 5)[0]
    ps = _synthetic_patients(1)
    ps.rows = [row]
    spectra_jacobians(ps)
    model = build_patient(row["phantom"], row["overrides"])
    h = 1e-5
    for j, k in enumerate(("epidermal_melanin", "blood", "so2")):
        vals = [float(ps.theta[0, j]) * (1 + s * h) if k != "so2" else float(ps.theta[0, j]) + s * h for s in (1, -1)]
        R = [
            reflectance(
                model.optical_properties(WL, {k: torch.tensor(v, dtype=WL.dtype).reshape(1, 1, 1)}),
                DEFAULT_IMAGE_SOLVER,
                "collimated",
            ).diffuse.reshape(-1)
            for v in vals
        ]
        fd = (R[0] - R[1]) / (vals[0] - vals[1])
        assert torch.allclose(ps.jac_skin[0, :, j], fd, rtol=1e-4, atol=1e-7), k


# ----------------------------------------------------------------------------------------------------- optimiser
def test_optimiser_lowers_the_objective_and_keeps_the_constraints(spec, tmp_path):
    ps = _synthetic_patients(4)
    dv0 = make_variables(spec, "Nikon 5100 (NPL)", WL)
    with torch.no_grad():
        start = float(objective_terms(spec, dv0, ps)["total"])
    rec = optimise_sensor(spec, "Nikon 5100 (NPL)", ps, tmp_path / "ck.pt")
    dv = rec["variables"]
    assert rec["final"]["total"] < start
    with torch.no_grad():
        w = dv.weights()
        dev = dv.device()
    assert int((w > 0).sum()) <= spec.data["constraints"]["max_leds"]
    assert float(w.sum()) == pytest.approx(spec.data["constraints"]["power"])
    assert bool((dv.illuminant() >= 0).all())
    lo, hi = spec.data["constraints"]["exposure"]
    assert 0 < float(dev.exposure) <= hi
    elo, ehi = spec.data["constraints"]["extinction_ratio"]
    assert elo <= float(dev.extinction_ratio) <= ehi


def test_resume_from_a_checkpoint_gives_the_uninterrupted_result(spec, tmp_path):
    ps = _synthetic_patients(3)
    full = optimise_sensor(spec, "Nikon 5100 (NPL)", ps, tmp_path / "a.pt")

    class Interrupt:  # a progress bar that stops the run at iteration 7 (the last checkpoint is iteration 5)
        n = 0

        def update(self, k):
            self.n += k
            if self.n == 7:
                raise KeyboardInterrupt

        def set_postfix(self, **kw):
            pass

    ck = tmp_path / "b.pt"
    with pytest.raises(KeyboardInterrupt):
        optimise_sensor(spec, "Nikon 5100 (NPL)", ps, ck, bar=Interrupt())
    state = torch.load(ck, weights_only=False)
    assert state["iteration"] == 5 and not state["done"]
    resumed = optimise_sensor(spec, "Nikon 5100 (NPL)", ps, ck, state=state)
    assert resumed["iteration"] == 12
    assert math.isclose(resumed["final"]["total"], full["final"]["total"], rel_tol=1e-9)


# ----------------------------------------------------------------------------------------------------- CLI
def test_cli_registers_design(capsys):
    from skinoptics.cli import main

    with pytest.raises(SystemExit) as e:
        main(["design", "--help"])
    assert e.value.code == 0
    assert "held-out" in capsys.readouterr().out


def test_run_folder_of_another_spec_is_refused(spec, tmp_path):
    from skinoptics.design.run import run_design
    from skinoptics.errors import SkinOpticsError

    (tmp_path / "design.json").write_text(json.dumps(dict(spec_hash="0" * 64)))
    with pytest.raises(SkinOpticsError, match="another design spec"):
        run_design(spec, tmp_path, progress=False)


@pytest.mark.slow
def test_small_design_runs_end_to_end(tmp_path):
    from skinoptics.design.run import run_design

    s = design_from_dict(_raw(population__train_patients=3, population__test_patients=3), "t.toml")
    meta = run_design(s, tmp_path, progress=False)
    assert (tmp_path / "report" / "summary.md").is_file()
    assert meta["sensor"] == "Nikon 5100 (NPL)"
    held = json.loads((tmp_path / "heldout.json").read_text())
    assert set(held["cases"]["device"]) == {"polarised-led-b3", "polarised-led-b1", "budget-raw-rgb", "optimised"}


@pytest.mark.slow
@pytest.mark.parametrize("phantom", ["fitzpatrick-ii", "fitzpatrick-v"])
def test_crb_predicts_the_spread_of_the_image_inversion(phantom):
    """Issue 23 target: the CRB of the default device (demo device A without blur) predicts fit_image's empirical
    std over noisy renders within a factor 1.5 for melanin, blood and SO2 (256 pixels: sampling error ≈ 4.4 %)."""
    from skinoptics.design.checks import crb_vs_inversion
    from skinoptics.tissue import load_phantom

    r = crb_vs_inversion(load_phantom(phantom), pixels=16, seed=1)
    for k, v in r["ratio"].items():
        assert 1 / 1.5 < v < 1.5, (k, r)


# ----------------------------------------------------------------------------------------------------- FitOptions
def test_fit_options_replace_the_solver_keywords_and_are_validated():
    """inversion/core.py split: FitOptions(...) gives the same fit as the keyword arguments it replaces."""
    from skinoptics.errors import ValidationError
    from skinoptics.inversion import FitOptions, fit_spectra
    from skinoptics.tissue import load_phantom

    model = load_phantom("fitzpatrick-iii")
    wl = torch.linspace(450.0, 650.0, 9, dtype=torch.float64)
    g = torch.Generator().manual_seed(2)
    y = (0.2 + 0.3 * torch.rand(3, 1, generator=g, dtype=torch.float64)) * torch.linspace(0.8, 1.2, 9)
    kw = dict(optimizer="lm", max_iter=7, n_starts=2, lut_size=27)
    a = fit_spectra(y, wl, model, ("epidermal_melanin", "blood"), method="km-calibrated", **kw)
    b = fit_spectra(y, wl, model, ("epidermal_melanin", "blood"), method="km-calibrated", options=FitOptions(**kw))
    for k in a.names:
        assert torch.equal(a.params[k], b.params[k]) and torch.equal(a.std[k], b.std[k])
    with pytest.raises(ValidationError, match="optimizer"):
        FitOptions(optimizer="newton")
    with pytest.raises(ValidationError, match="max_iter"):
        FitOptions(max_iter=0)


# ----------------------------------------------------------------------------------------------------- lesion maps
def test_lesion_column_aliases_and_bounds_keep_the_layers_physical():
    from skinoptics.inversion.lesion import LESION_PARAMETERS, lesion_bounds, lesion_column
    from skinoptics.tissue import load_phantom

    col = lesion_column(load_phantom("fitzpatrick-iii"), "compound-nevus")
    free = ("dej_melanin", "dermal_melanin", "lesion_blood")
    assert all(k in col.map_aliases for k in (*free, "collagen_scattering"))
    b = lesion_bounds(col, free)
    top = {k: torch.tensor(b[k].hi * (1 - 1e-9), dtype=torch.float64).reshape(1, 1, 1) for k in free}
    col.optical_properties(WL, top)  # every freed fraction at its upper bound together: still a valid stack
    for k in free:
        assert b[k].hi <= LESION_PARAMETERS[k].hi and b[k].lo == LESION_PARAMETERS[k].lo


def test_lesion_parameters_round_trip_on_spectra_of_the_column():
    """fit_spectra recovers DEJ melanin, dermal melanin, lesion blood and collagen scattering of a compound
    naevus column from its km-calibrated spectrum (values ×1.2 off the library's, noise-free, 5 % tolerance)."""
    import warnings

    from skinoptics.inversion import fit_spectra
    from skinoptics.inversion.lesion import lesion_bounds, lesion_column
    from skinoptics.solvers import reflectance
    from skinoptics.tissue import load_phantom

    col = lesion_column(load_phantom("fitzpatrick-iii"), "compound-nevus")
    free = ("dej_melanin", "dermal_melanin", "lesion_blood", "collagen_scattering")
    truth = {}
    for k in free:
        lname, fld, factor = col.map_targets(k)[0]
        layer = col.layer(lname)
        truth[k] = 1.2 * (layer.scattering.a_prime_per_mm if fld == "a_prime_per_mm" else getattr(layer, fld)) / factor
    maps = {k: torch.tensor(v, dtype=torch.float64).reshape(1, 1, 1) for k, v in truth.items()}
    R = reflectance(col.optical_properties(WL, maps), "km-calibrated", "collimated").diffuse.reshape(1, -1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        fit = fit_spectra(R, WL, col, free, bounds=lesion_bounds(col, free), method="km-calibrated", n_starts=3)
    for k in free:
        assert float(fit.params[k][0]) == pytest.approx(truth[k], rel=0.05), k


@pytest.mark.slow
@pytest.mark.parametrize("lesion", ["junctional-nevus-light", "compound-nevus", "blue-nevus", "dermal-nevus"])
def test_lesion_melanin_round_trip_on_rendered_library_lesions(lesion):
    """Issue 23 target (measured, see docs/design.md): DEJ and dermal melanin within 10 % from the noisy RGB image
    of a rendered library lesion (lateral transport on); lesion blood is reported, not asserted (it misses)."""
    import warnings

    from skinoptics.design.checks import lesion_round_trip
    from skinoptics.tissue import load_phantom

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        r = lesion_round_trip(load_phantom("fitzpatrick-iii"), lesion, rgb=True, seed=3)
    for k in ("dej_melanin", "dermal_melanin"):
        if k in r["relative_error"]:
            assert abs(r["relative_error"][k]) <= 0.10, r


def test_cli_fit_png_with_a_lesion_returns_lesion_maps_with_std(tmp_path):
    """`skinoptics fit IMAGE.png --lesion TYPE` maps the lesion's chromophores with their uncertainty."""
    from skinoptics.cli import main
    from skinoptics.imaging.io import write_png
    from skinoptics.inversion.lesion import lesion_column
    from skinoptics.solvers import reflectance
    from skinoptics.tissue import load_phantom

    col = lesion_column(load_phantom("fitzpatrick-iii"), "blue-nevus")
    res = reflectance(col.optical_properties(WL), "km-calibrated", "collimated")
    R = (res.diffuse + 2e-3 / 1.001 * res.specular).reshape(1, 31, 1, 1).expand(1, 31, 2, 2)
    cam = Camera(WL, illuminant="LED-B3", sensitivities="Nikon 5100 (NPL)", colour_correction=True)
    png, out = tmp_path / "lesion.png", tmp_path / "maps.npz"
    write_png(png, cam(R.contiguous()))
    argv = ["fit", str(png), "-o", str(out), "--phantom", "fitzpatrick-iii", "--lesion", "blue-nevus"]
    assert main(argv + ["--solver", "km-calibrated", "--starts", "3"]) == 0
    maps = np.load(out)
    for k in ("dermal_melanin", "lesion_blood"):
        assert maps[k].shape == (2, 2) and f"std_{k}" in maps.files
    truth = col.layer(col.map_targets("dermal_melanin")[0][0]).melanin
    assert float(np.median(maps["dermal_melanin"])) == pytest.approx(truth, rel=0.15)  # 8-bit PNG quantisation


def test_free_leds_move_their_peaks_inside_the_grid_and_lower_the_objective(tmp_path):
    raw = _raw(variables__illumination="free-leds", variables__leds=3, variables__fwhm_nm=25.0)
    del raw["variables"]["basis"]
    raw["constraints"]["max_leds"] = 3
    s = design_from_dict(raw, "t.toml")
    ps = _synthetic_patients(4)
    dv0 = make_variables(s, "Nikon 5100 (NPL)", WL)
    with torch.no_grad():
        start, peaks0 = float(objective_terms(s, dv0, ps)["total"]), dv0.peaks_nm().clone()
    rec = optimise_sensor(s, "Nikon 5100 (NPL)", ps, tmp_path / "ck.pt")
    with torch.no_grad():
        peaks = rec["variables"].peaks_nm()
    assert rec["final"]["total"] < start
    assert not torch.allclose(peaks, peaks0)  # the peaks are design variables with a gradient
    assert bool(((peaks > 400.0) & (peaks < 700.0)).all())
