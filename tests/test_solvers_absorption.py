"""Per-layer absorption against quantities computed independently of each solver's own flux bookkeeping.

Every analytic solver computes the absorption of a layer as the net flux into it minus the net flux out, so
``energy_balance()`` (R + T + specular + Σ absorbed) telescopes to 1 by construction and checks nothing. Here the
per-layer absorption is held against:

* MCML's published per-layer absorption of its three-layer sample (SAMPLE.MCO, 1e6 photons; Wang, Jacques & Zheng
  1995, Comput. Methods Programs Biomed. 47:131, tables 6.6/6.7): the adding-doubling reference must match it
  within 3σ of a 1e6-photon tally (binomial bound) plus the rounding of the published figures;
* the project's Monte Carlo, whose absorption is a tally of deposited photon weight (an independent
  computation): the adding-doubling per-layer absorption must fall within 4σ of the MC mean (σ from 8 independent
  batches) plus 0.5 % for adding-doubling's own discretisation (it is 0.16-0.36 % against MCML above);
* the approximate solvers (KM, calibrated KM, diffusion) against adding-doubling, within their recorded per-layer
  errors on the MCML sample (KM 13.8 %, calibrated 7.7 %, diffusion 8.1 %) plus 2 percentage points: an
  accuracy guard on the absorption split that a solver change cannot silently worsen.
"""

import math

import pytest
import torch

from skinoptics.montecarlo import simulate
from skinoptics.solvers import reflectance
from skinoptics.tissue.properties import OpticalProperties

from helpers import registry_solvers

pytestmark = pytest.mark.usefixtures("one_thread")

F64 = torch.float64
MCML_SAMPLE_ABSORBED = (0.2612, 0.1488, 0.2316)  # per layer, SAMPLE.MCO


def _props(mua, mus, g, n, d, n_above=1.0, n_below=1.0):
    t = lambda x: torch.as_tensor(x, dtype=F64)
    return OpticalProperties.from_tensors(t(mua), t(mus), t(g), t(n), t(d), n_above, n_below)


def _mcml_sample():
    return _props([[0.1, 0.1, 0.2]], [[10.0, 1.0, 1.0]], [[0.9, 0.0, 0.7]], [[1.37] * 3], [1.0, 1.0, 2.0])


def test_adding_doubling_absorption_matches_mcml_published():
    a = reflectance(_mcml_sample(), "adding-doubling").absorbed[0].tolist()
    for got, ref in zip(a, MCML_SAMPLE_ABSORBED):
        tol = 3 * math.sqrt(ref * (1 - ref) / 1e6) + 5e-5
        assert abs(got - ref) < tol, (got, ref, tol)


def test_monte_carlo_absorption_matches_adding_doubling():
    # index-mismatched three-layer stack, a strongly absorbing middle layer, glass-like substrate below
    p = _props(
        [[0.1, 0.5, 0.05]], [[10.0, 20.0, 15.0]], [[0.9, 0.8, 0.85]], [[1.4, 1.33, 1.4]], [0.1, 0.5, 1.0], 1.0, 1.2
    )
    ad = reflectance(p, "adding-doubling").absorbed[0]
    batches = torch.stack([simulate(p, 2500, seed=100 + s, progress=False).absorbed[0] for s in range(8)])
    mean, se = batches.mean(0), batches.std(0) / math.sqrt(batches.shape[0])
    for layer in range(3):
        tol = 4 * float(se[layer]) + 0.005 * float(ad[layer])
        assert abs(float(mean[layer]) - float(ad[layer])) < tol, (layer, float(mean[layer]), float(ad[layer]), tol)


#: Worst per-layer absorption error against adding-doubling on the MCML sample, as measured for each approximate
#: solver of the registry (adding-table 0.23 %: it is built from the same single-layer doubling). A solver registered
#: without an entry here fails below until its error is measured and recorded.
RECORDED_SPLIT_ERROR = {"km": 0.138, "km-calibrated": 0.077, "adding-table": 0.0023, "diffusion": 0.081}


@pytest.mark.parametrize("method", registry_solvers(only=lambda s: not s.comparison_only))
def test_approximate_solvers_absorption_split(method):
    assert method in RECORDED_SPLIT_ERROR, f"{method}: no recorded per-layer absorption error (measure it)"
    recorded = RECORDED_SPLIT_ERROR[method]
    p = _mcml_sample()
    ad = reflectance(p, "adding-doubling").absorbed[0]
    got = reflectance(p, method).absorbed[0]
    err = float(((got - ad) / ad).abs().max())
    assert err < recorded + 0.02, f"{method}: worst per-layer absorption error {err:.3f} (recorded {recorded})"
    assert bool((got >= 0).all())


@pytest.mark.parametrize("method", registry_solvers())
def test_absorption_follows_the_absorber(method):
    # raising μa of one layer raises that layer's absorption, and lowers the light that reaches the layer below
    base = [[0.1, 0.2, 0.05]]
    more = [[0.1, 0.6, 0.05]]
    args = ([[20.0, 25.0, 15.0]], [[0.9, 0.8, 0.85]], [[1.4, 1.4, 1.4]], [0.1, 0.3, 1.0])
    a = reflectance(_props(base, *args), method).absorbed[0]
    b = reflectance(_props(more, *args), method).absorbed[0]
    assert float(b[1]) > float(a[1]) and float(b[2]) < float(a[2])
