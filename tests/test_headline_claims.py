"""The README's headline claims, asserted in the default (CI) tier and held to their recorded values.

Each test recomputes a headline number at a CI-sized cost and compares it with the record it was published from
(the files that ``tools/regenerate.py`` regenerates), with the tolerance stated in the test, and checks the target
the README states. A change that moves a headline number fails here until its record is regenerated
(``python tools/regenerate.py --only NAME``) and the README follows (``tools/regenerate.py --readme``).

=====================================  ===========================================  =================================
claim                                  record                                       tolerance
=====================================  ===========================================  =================================
km-calibrated dev Rd ≤ 5 % / ≤ 10 %    benchmarks/solvers_accuracy.json             Rd per case 0.1 % rel.;
                                                                                    median, p95 0.1 percentage point
MC passes MCML table 6.1 within 3σ     published (van de Hulst 1980; MCML manual)   3σ (ours, and MCML's published σ)
bench headline (lesion-core ΔE00)      benchmarks/bench_results/bench.json          0.05 ΔE00, 0.1/255 grey
image-level ΔE00 vs MC images          docs/validate_images.csv                     0.05 ΔE00 per depth
ISSA dev fit quality (subsample)       fitting/issa_real_skin.json                  3 bootstrap σ of a 213-median
=====================================  ===========================================  =================================

0.05 ΔE00 is a twentieth of a just-noticeable colour difference and a fifth or less of the converged MC reference's
own noise on the lesion-core colour (0.10–0.29 ΔE00, ``skinoptics/data/mc_images_ref_v2.pt``), so only a real change
of the pipeline (or of the reference) moves a number past it. Tests that need
``../shared`` skip with a reason without it; the always-run versions use the subset in ``tests/data``.
About 25 s in all on 2 cores (the ISSA subsample is 14 s of it, and skips without ../shared).
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from skinoptics.montecarlo.reference import load_mc_reference

from helpers import load_mcml_dev, mcml_case_props

pytestmark = pytest.mark.usefixtures("one_thread")

REPO = Path(__file__).resolve().parents[1]
ACCURACY = REPO / "benchmarks" / "solvers_accuracy.json"
KM_CAL = "KM, calibrated mapping (fit to own adding-doubling)"
SUBSET = REPO / "tests" / "data" / "mc_mcml_layered_subset.json"
BENCH = REPO / "benchmarks" / "bench_results" / "bench.json"
IMAGES = REPO / "docs" / "validate_images.csv"
ISSA = REPO / "fitting" / "issa_real_skin.json"


def _lab(linear):
    """CIELAB (D65) of linear sRGB, by colour-science directly (independent of skinoptics' colour module)."""
    import colour

    wp = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    return colour.XYZ_to_Lab(
        colour.RGB_to_XYZ(np.clip(linear, 0, None), colour.RGB_COLOURSPACES["sRGB"], apply_cctf_decoding=False), wp
    )


def _de00(a, b):
    import colour

    return float(colour.delta_E(_lab(a), _lab(b), method="CIE 2000"))


def _km_calibrated_rd(case) -> float:
    from skinoptics.solvers import reflectance

    return float(reflectance(mcml_case_props(case), "km-calibrated").diffuse)


# ------------------------------------------------------------------ km-calibrated on the external MCML stacks
def test_km_calibrated_dev_subset_as_recorded():
    """Always runs: the 4 dev cases copied to tests/data. Each Rd equals its recorded value, each error is within
    the p95 target (10 %) and their median within the median target (5 %)."""
    rec = json.loads(ACCURACY.read_text())
    rd_rec, mc_rec = rec["dev_rd"][KM_CAL], rec["mc_rd"]
    errs = []
    for case in json.loads(SUBSET.read_text())["cases"]:
        i = int(np.argmin([abs(m - case["diffuse_reflectance"]) for m in mc_rec]))
        assert mc_rec[i] == pytest.approx(case["diffuse_reflectance"], rel=1e-12), case["name"]
        rd = _km_calibrated_rd(case)
        assert rd == pytest.approx(rd_rec[i], rel=1e-3), f"{case['name']}: Rd {rd:.5f}, recorded {rd_rec[i]:.5f}"
        errs.append(abs(rd / case["diffuse_reflectance"] - 1))
    assert max(errs) <= 0.10 and float(np.median(errs)) <= 0.05, errs


def test_km_calibrated_dev_all_20(shared_dir):
    """The README's 2.6 % / 7.8 % (targets 5 % / 10 %) on all 20 dev stacks, as recorded to 0.1 point."""
    cases = load_mcml_dev(shared_dir)
    err = np.array([abs(_km_calibrated_rd(c) / c["diffuse_reflectance"] - 1) for c in cases])
    rec = json.loads(ACCURACY.read_text())["dev_summary"][KM_CAL]
    med, p95 = float(np.median(err)), float(np.percentile(err, 95))
    assert med <= 0.05 and p95 <= 0.10, (med, p95)
    assert abs(med - rec["median"]) < 1e-3 and abs(p95 - rec["p95"]) < 1e-3, (med, p95, rec)


# ------------------------------------------------------------------ Monte Carlo against MCML table 6.1
def test_monte_carlo_passes_mcml_table_6_1_at_3_sigma():
    """Slab μa 1, μs 9 /mm, g 0.75, 0.2 mm, n 1 (MCML manual table 6.1): van de Hulst's exact Rd 0.09739,
    Tt 0.66096 within 3σ of our estimate at 1e5 photons (about 1 s), and MCML's own 0.09734 ± 0.00035,
    0.66096 ± 0.0002 within 3 combined σ."""
    from skinoptics import OpticalProperties
    from skinoptics.montecarlo import simulate

    t = lambda v: torch.tensor([v], dtype=torch.float64)
    p = OpticalProperties.from_tensors(t([1.0]), t([9.0]), t([0.75]), t([1.0]), torch.tensor([0.2]), 1.0, 1.0)
    r = simulate(p, 100_000, seed=61, progress=False)
    rd, rd_se = float(r.diffuse_reflectance[0]), float(r.diffuse_reflectance_se[0])
    tt, tt_se = float(r.transmittance[0]), float(r.transmittance_se[0])
    assert abs(rd - 0.09739) <= 3 * rd_se and abs(tt - 0.66096) <= 3 * tt_se, (rd, rd_se, tt, tt_se)
    assert abs(rd - 0.09734) <= 3 * math.hypot(rd_se, 0.00035) and abs(tt - 0.66096) <= 3 * math.hypot(tt_se, 2e-4)
    assert rd_se < 0.01 * rd  # the check has power: σ below 1 % of Rd


# ------------------------------------------------------------------ the bench headline against the cached MC images
def test_bench_headline_as_recorded():
    """The recommended configuration's lesion-core ΔE00 against the cached MC images (mean over the 4 depths,
    and the worst depth) and its mean-grey error, recomputed from the bench's MC_REF
    (skinoptics/data/mc_images_ref_v2.pt, the converged reference; about 5 s)."""
    from skinoptics.experiments import bench
    from skinoptics.experiments.bench.scene import ErrorScene
    from skinoptics.experiments.sweep import measure_lesion

    rec = json.loads(BENCH.read_text())
    row = next(r for r in rec["rows"] if r["config"] == rec["recommended"])
    scene = ErrorScene(bench.MC_REF, bench.REF_DEPTHS_MM)
    assert len(scene.depths) == row["images"] == 4
    cfg = bench.BenchConfig(row["solver"], row["grid"], row["dtype"], row["skip"])
    de, grey = [], []
    for d in scene.depths:
        lin_t = scene.render(cfg, d)
        lin = lin_t[0].permute(1, 2, 0).numpy()
        de.append(_de00(lin[scene.core].mean(0), scene.mc[d]["lin"][scene.core].mean(0)))
        grey.append(
            abs(
                measure_lesion(lin_t, scene.pitch, scene.radius)["mean_grey"]
                - measure_lesion(scene.mc[d]["lin_t"], scene.pitch, scene.radius)["mean_grey"]
            )
        )
    assert float(np.mean(de)) == pytest.approx(row["de_lesion_mean"], abs=0.05), de
    assert float(np.max(de)) == pytest.approx(row["de_lesion_max"], abs=0.05), de
    assert float(np.mean(grey)) == pytest.approx(row["grey_abs_err_mean"], abs=0.1), grey


# ------------------------------------------------------------------ image-level validation against the cached MC images
def test_image_validation_as_recorded(tmp_path):
    """``docs/validate_images.csv``'s km-calibrated lesion-core ΔE00 per depth, lateral spread on and off, from the
    cached MC images (a copy, so nothing can be written into the package; no MC is run: about 4 s)."""
    from skinoptics.experiments import bench
    from skinoptics.experiments.validate_images import ImageValidationConfig, run_image_validation

    ref = tmp_path / bench.MC_REF.name
    shutil.copy(bench.MC_REF, ref)
    stored = load_mc_reference(ref)
    cfg = ImageValidationConfig.from_reference(stored, methods=("km-calibrated",))
    res = run_image_validation(cfg, progress=False, verbose=False, mc_cache=ref)
    assert res["mc_seconds"] == 0.0, "the MC reference did not match the configuration: MC was run"
    rec = {
        (float(r["depth_um"]), r["lateral"] == "True"): float(r["de_lesion"])
        for r in csv.DictReader(IMAGES.open())
        if r["method"] == "km-calibrated"
    }
    got = {(r["depth_um"], r["lateral"]): r["de_lesion"] for r in res["rows"]}
    assert set(got) == set(rec)
    for k, v in got.items():
        assert v == pytest.approx(rec[k], abs=0.05), (k, v, rec[k])


# ------------------------------------------------------------------ ISSA in-vivo fit quality
def test_issa_fit_quality_on_a_subsample(shared_dir):
    """Every 20th ISSA dev spectrum (213 of 4,247), fitted as ``fitting/issa_real_skin.py`` fits all of them
    ("physical" configuration): the median ΔE00 and RMSE are within 3 bootstrap standard deviations of a 213-spectrum
    median (0.125 ΔE00 and 0.0008, measured on this subsample) of the recorded full-set medians (about 14 s)."""
    sys.path.insert(0, str(REPO / "fitting"))
    try:
        import issa_real_skin as issa
    finally:
        sys.path.remove(str(REPO / "fitting"))
    from skinoptics.inversion import fit_spectra
    from skinoptics.inversion.data import load_issa
    from skinoptics.tissue import load_phantom

    d = load_issa(str(shared_dir / "data" / "skin_spectra" / "issa_dev.csv"))
    idx = np.arange(0, len(d.reflectance), 20)
    cfg = issa.CONFIGS["physical"]
    res = fit_spectra(
        torch.tensor(d.reflectance[idx], dtype=torch.float64),
        torch.tensor(d.wavelengths, dtype=torch.float64),
        load_phantom("vct-derma-model2"),
        cfg["free"],
        bounds=cfg["bounds"],
        illumination="collimated",
        specular="included",
        n_starts=1,
        lut_size=4096,
        max_iter=30,
        chunk_size=1024,
        progress=False,
    )
    de = issa.delta_e00_d65(d.reflectance[idx], res.spectra.numpy(), d.wavelengths)
    rec = json.loads(ISSA.read_text())["physical"]
    assert float(np.median(de)) == pytest.approx(rec["de00"][0], abs=3 * 0.125)
    assert float(np.median(res.rmse.numpy())) == pytest.approx(rec["rmse"][0], abs=3 * 0.0008)
