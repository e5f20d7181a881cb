"""The image-level Monte Carlo reference (issue 14): provenance, stated noise, and the fast path against it.

``skinoptics/data/mc_images_ref_v2.pt`` is made by ``benchmarks/mc_image_reference.py`` (the command, photon counts and
seeds are stored in the file). The fast path is the bench's recommended configuration (``adding-table``, 12
camera-matched wavelengths, float32, every skip rule on, lateral spread with the side-wall halo term) rendered on the
reference's 24² grid; the library's image default (``km-calibrated``, kept for textured patients' speed) is held to
the lesion-core tolerance too.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from skinoptics.experiments.bench import MC_REF, REF_DEPTHS_MM
from skinoptics.experiments.bench.config import BenchConfig
from skinoptics.experiments.bench.scene import ErrorScene
from skinoptics.montecarlo.reference import load_mc_reference

#: The fast path: the bench's recommended configuration (``benchmarks/bench_results/bench.json``, "recommended").
FAST_PATH = BenchConfig("adding-table", "c12", "float32", "all")
#: The library's image default (``solvers.DEFAULT_IMAGE_SOLVER``) in the same camera configuration.
DEFAULT_PATH = BenchConfig("km-calibrated", "c12", "float32", "all")
#: Issue-14 targets for the lesion-core and surrounding-skin colours, ΔE00 at every depth. The stated tolerance is
#: the target plus twice the reference's own noise of that colour (``provenance["noise"][depth]["core_de00"]``,
#: ``["skin_de00"]``): the fast path must not be demonstrably worse than the target. Measured (2.4e6 photons per
#: depth) at 25.8, 85.8, 145.8, 285.8 µm: ``adding-table`` core 0.34, 0.37, 0.40, 0.32 and skin 1.05, 0.81, 0.73,
#: 0.81 (25.8 µm misses the skin target by 0.05, under its noise 0.09); ``km-calibrated`` core 0.47, 1.41, 0.71,
#: 0.57 (85.8 µm misses by 1.5 σ, inside the stated tolerance) and skin 2.16, 2.04, 1.97, 1.99 (a miss; asserted to
#: fail). Noise: core 0.29, 0.28, 0.24, 0.10; skin 0.09, 0.14, 0.13, 0.14.
TARGET_LESION_DE00 = 1.0
TARGET_SKIN_DE00 = 1.0


@pytest.fixture(scope="module")
def stored():
    if not MC_REF.is_file():
        pytest.skip(f"MC reference {MC_REF} absent")
    return load_mc_reference(MC_REF)


def test_reference_provenance(stored):
    key, images, prov = stored["key"], stored["images"], stored["provenance"]
    assert prov["complete"] and sorted(images) == sorted(REF_DEPTHS_MM)
    assert prov["photons_per_depth"] == key["photons"] == prov["parts"] * prov["photons_per_part"]
    assert key["photons"] >= 2_000_000  # ≥ 10× the 2e5 of the retired mc_images_ref.pt
    assert "benchmarks/mc_image_reference.py" in prov["command"] and f"--photons {key['photons']}" in prov["command"]
    assert f"--seed {key['seed']}" in prov["command"]
    all_seeds = [s for d in REF_DEPTHS_MM for s in prov["seeds"][d]]
    assert len(all_seeds) == len(set(all_seeds)) == prov["parts"] * len(REF_DEPTHS_MM)  # independent runs
    assert prov["backend"] in ("numba", "torch") and "focus_mm" in prov["variance_reduction"]
    for d in REF_DEPTHS_MM:
        halves = images[d]
        assert len(halves) == 2
        for h in halves:
            assert h.shape == (1, len(key["wl"]), key["px"], key["px"]) and bool(torch.isfinite(h).all())
            assert float(h.min()) >= 0.0
        # the two halves are independent: they differ by noise, not by a copy
        assert not torch.equal(halves[0], halves[1])
        noise = prov["noise"][d]
        for k in ("core_de00", "core_de00_bench", "pixel_de00_p95", "pixel_de00_median", "skin_de00"):
            assert math.isfinite(noise[k]) and noise[k] > 0


def test_stated_noise_matches_the_halves(stored):
    # the bench-convention core noise stored in the file is recomputed independently through the bench's own scene
    scene = ErrorScene(MC_REF, REF_DEPTHS_MM)
    for d in REF_DEPTHS_MM:
        assert scene.mc[d]["noise_core"] == pytest.approx(
            stored["provenance"]["noise"][d]["core_de00_bench"], rel=1e-6, abs=1e-9
        )


def test_the_bench_and_the_validation_use_this_reference():
    # one reference: the bench's default is the converged file, and the retired 2e5-photon one is gone
    assert MC_REF.name == "mc_images_ref_v2.pt" and MC_REF.is_file()
    assert not MC_REF.with_name("mc_images_ref.pt").exists()


def _lab(lin):
    import colour

    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(colour.cctf_encoding(np.clip(lin, 0, None), function="sRGB")))


def _skin_de00(scene, cfg, d):
    import colour

    n = scene.core.shape[0]
    yy, xx = np.mgrid[0:n, 0:n]
    ring = np.hypot((xx + 0.5 - n / 2) * scene.pitch, (yy + 0.5 - n / 2) * scene.pitch) > 1.5 * scene.radius
    lin = scene.render(cfg, d)[0].permute(1, 2, 0).numpy()
    return float(colour.delta_E(_lab(lin[ring].mean(0)), _lab(scene.mc[d]["lin"][ring].mean(0)), method="CIE 2000"))


def _core_de00(scene, cfg, d):
    import colour

    lin = scene.render(cfg, d)[0].permute(1, 2, 0).numpy()
    return float(
        colour.delta_E(_lab(lin[scene.core].mean(0)), _lab(scene.mc[d]["lin"][scene.core].mean(0)), method="CIE 2000")
    )


@pytest.mark.parametrize("cfg", [FAST_PATH, DEFAULT_PATH], ids=lambda c: c.solver)
def test_fast_path_against_the_reference_within_the_stated_tolerance(stored, cfg):
    scene = ErrorScene(MC_REF, REF_DEPTHS_MM)
    for d in REF_DEPTHS_MM:
        de = _core_de00(scene, cfg, d)
        stated = TARGET_LESION_DE00 + 2.0 * stored["provenance"]["noise"][d]["core_de00"]
        assert de <= stated, f"{d * 1000:.1f} µm: lesion-core ΔE00 {de:.2f} > stated {stated:.2f}"


def test_recommended_fast_path_skin_ring_within_the_stated_tolerance(stored):
    """The surrounding skin (r > 1.5 R) needs both the 1-D accuracy and the side-wall halo term.

    The library default km-calibrated misses it (its 1-D Rd is 2-6 % low on this skin), which gives the check its
    power.
    """
    scene = ErrorScene(MC_REF, REF_DEPTHS_MM)
    for d in REF_DEPTHS_MM:
        de = _skin_de00(scene, FAST_PATH, d)
        stated = TARGET_SKIN_DE00 + 2.0 * stored["provenance"]["noise"][d]["skin_de00"]
        assert de <= stated, f"{d * 1000:.1f} µm: skin-ring ΔE00 {de:.2f} > stated {stated:.2f}"
        assert _skin_de00(scene, DEFAULT_PATH, d) > stated


def test_the_tolerance_has_power(stored):
    # the same check rejects a solver known to be worse: plain Kubelka-Munk (Star mapping, comparison only) misses
    # the stated tolerance at some depth of this reference, so the check above can fail
    scene = ErrorScene(MC_REF, REF_DEPTHS_MM)
    excess = [
        _core_de00(scene, BenchConfig("km", "c12", "float32", "all"), d)
        - (TARGET_LESION_DE00 + 2.0 * stored["provenance"]["noise"][d]["core_de00"])
        for d in REF_DEPTHS_MM
    ]
    assert max(excess) > 0, excess
