"""Monte Carlo vs the external MCML 1.2.2 runs of ../shared/data/reference/mcml_layered_dev.json (tier 3).

Each case gives MCML's Rd, Tt (mean and standard error of 4 runs of 1e5 photons), specular reflectance and the
radial profile Rd(ρ) in 0.05 mm annuli [1/mm²] (its last bin is MCML's overflow bin and is not compared).
The json carries no standard error for Rd(ρ): MCML's per-bin σ is taken as ours scaled by sqrt(N_ours / 4e5)
(same estimator, same variance per photon), and both are combined.

The default run uses 4 cases copied to tests/data/mc_mcml_layered_subset.json; ``-m slow`` runs all 20.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from scipy.stats import chi2  # scipy comes with scikit-image

from skinoptics.montecarlo import simulate

from helpers import load_mcml_dev, mcml_case_props

DATA = Path(__file__).resolve().parent / "data" / "mc_mcml_layered_subset.json"
K = 4.0


def check_case(case, n_photons, seed):
    props = mcml_case_props(case)
    dr = case["radial_bin_mm"]
    ref_prof = torch.tensor(case["radial_reflectance_per_mm2"], dtype=torch.float64)
    nbins = ref_prof.numel()
    edges = torch.arange(nbins + 1, dtype=torch.float64) * dr
    r = simulate(props, n_photons, seed=seed, radial_bins_mm=edges, n_batches=20, progress=False)
    name = case["name"]
    assert abs(float(r.specular[0]) - case["specular"]) < 1e-6, name
    n_ref = case["photons_per_run"] * case["runs"]
    for ours, se, ref, ref_se in (
        (r.diffuse_reflectance, r.diffuse_reflectance_se, case["diffuse_reflectance"], case["diffuse_reflectance_se"]),
        (r.transmittance, r.transmittance_se, case["transmittance"], case["transmittance_se"]),
    ):
        # the reference's SE comes from only 4 MCML runs (3 degrees of freedom: it can be low by 2×); both codes
        # score the same per-photon statistic, so its SE is also at least ours scaled by sqrt(n_ours / n_ref), the
        # same scaling the radial check below uses
        ref_sig = max(ref_se, float(se[0]) * math.sqrt(n_photons / n_ref))
        sig = math.sqrt(float(se[0]) ** 2 + ref_sig**2)
        assert abs(float(ours[0]) - ref) <= K * sig + 1e-12, f"{name}: {float(ours[0]):.5f} vs {ref:.5f} ± {sig:.5f}"
    # radial profile, bins 0 .. nbins-2 where our estimate is resolved (relative σ < 10 %). Farther out a bin is
    # fed by a handful of packets, its weight distribution is heavy-tailed and the batch σ underestimates the
    # error (seen: a bin at 17 % relative σ off by 6.6 σ), so the test would judge the error bar, not the physics.
    prof, prof_se = r.radial_reflectance[0, :-1], r.radial_reflectance_se[0, :-1]
    ref_p = ref_prof[:-1]
    use = (prof > 0) & (prof_se < 0.10 * prof) & (ref_p > 0)
    # only the leading run of resolved bins: past the first unresolved bin a bin passes the 10 % test mostly when
    # its own σ is underestimated (seen at 3e5 photons: random_11_13 bin 29, isolated, 0.52× MCML at "7.5 σ")
    use = torch.cumprod(use.to(torch.int64), 0).bool()
    assert int(use.sum()) >= 3, f"{name}: too few resolved radial bins"
    sig = prof_se[use] * math.sqrt(1.0 + n_photons / n_ref)
    z = (prof[use] - ref_p[use]) / sig
    # noise alone: Σz² ~ χ²(ν), each term inflated by the t-distributed batch σ (mean 19/17 for 20 sub-runs);
    # the bound has a false-alarm rate of 1e-3 per case
    nu = int(use.sum())
    bound = chi2.ppf(1.0 - 1e-3, nu) / nu * 19.0 / 17.0
    assert float((z * z).mean()) < bound, (
        f"{name}: mean z² = {float((z * z).mean()):.2f} over {nu} bins (bound {bound:.2f})"
    )
    assert float(z.abs().max()) < 6.0, f"{name}: max |z| = {float(z.abs().max()):.2f}"


def _subset():
    return json.loads(DATA.read_text())["cases"]


@pytest.mark.parametrize("case", _subset(), ids=lambda c: c["name"])
def test_mcml_dev_subset(case):
    check_case(case, 12_000, seed=1)


@pytest.mark.slow
def test_mcml_dev_all_20(shared_dir):
    cases = load_mcml_dev(shared_dir)
    assert len(cases) == 20
    # 3e5 photons per case (the numba kernel traces them faster than the torch kernel traced 1e5): at 1e5 the
    # darkest stack (random_11_8, Rd 0.008) resolves only 2-3 radial bins below 10 % relative σ, depending on
    # the seed, so the ≥ 3-bin requirement judged the luck of the draw
    for i, case in enumerate(cases):
        check_case(case, 300_000, seed=100 + i)
