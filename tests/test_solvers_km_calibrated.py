"""The calibrated Kubelka-Munk mapping (``reflectance(props, "km", mapping="calibrated")``).

Checks Star's mapping as the limit of the form, the conditions that keep the model valid (S₂ ∈ [0, μs'], K increasing and S
non-increasing in μa), gradients, that the module constants are the recorded fit, and the accuracy on the
self-generated held-out data and, as a test set, the external MCML stacks. Property tests over the whole box
run in test_solvers_properties.py (method "km-calibrated").
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from skinoptics.solvers import reflectance
from skinoptics.solvers.kubelka_munk import (
    CALIBRATED_PARAMS,
    km_coefficients,
    km_collimated_coefficients,
    transport_albedo,
)
from skinoptics.tissue.properties import OpticalProperties

from helpers import load_mcml_dev, mcml_case_props

F64 = torch.float64
REPO = Path(__file__).resolve().parents[1]
FIT = REPO / "benchmarks" / "data" / "km_calibration_fit.json"


def test_transport_albedo_edges():
    mua = torch.tensor([0.0, 1.0, 0.0, 2.0], dtype=F64, requires_grad=True)
    musp = torch.tensor([0.0, 0.0, 3.0, 2.0], dtype=F64, requires_grad=True)
    a = transport_albedo(mua, musp)
    torch.testing.assert_close(a, torch.tensor([1.0, 0.0, 1.0, 0.5], dtype=F64))
    a.sum().backward()
    assert bool(torch.isfinite(mua.grad).all() and torch.isfinite(musp.grad).all())


def test_star_limit_at_high_albedo():
    # θ = (3/4, 1/3, 0, …, 0) gives Star's K = 2μa, S = ¾μs' − ¼μa to O((μa/μs')²) and S₁ = S₂ = μs'/2
    mua, musp = torch.tensor([1e-4, 1e-3], dtype=F64), torch.tensor([1.0, 2.0], dtype=F64)
    th = (0.75, 1 / 3, 0.0, 0.0, 0.0, 0.0, 0.0)
    K, S = km_coefficients(mua, musp, "calibrated", params=th)
    Ks, Ss = km_coefficients(mua, musp, "star")
    torch.testing.assert_close(K, Ks, rtol=1e-14, atol=0)
    torch.testing.assert_close(S, Ss, rtol=1e-6, atol=0)
    g = torch.tensor([0.0, 0.9], dtype=F64)
    _, S1, S2 = km_collimated_coefficients(mua, musp / (1 - g), g, "calibrated", params=th)
    torch.testing.assert_close(S2, 0.5 * musp, rtol=1e-12, atol=0)
    torch.testing.assert_close(S1, 0.5 * musp, rtol=1e-12, atol=0)


def test_fitted_coefficients_keep_the_model_valid():
    t0, t1, t2, t3, t4, t5, t6 = CALIBRATED_PARAMS
    assert t0 > 0 and min(t1, t2, t4, t5, t6) >= 0 and t3 >= -1
    mua = torch.logspace(-4, 3, 400, dtype=F64)
    for musp in (0.0, 0.1, 10.0, 1e4):
        for g in (0.0, 0.5, 0.9, 0.99):
            mp = torch.full_like(mua, musp)
            K, S = km_coefficients(mua, mp, "calibrated")
            sigma, S1, S2 = km_collimated_coefficients(mua, mp / (1 - g), torch.full_like(mua, g), "calibrated")
            assert bool((K.diff() > 0).all()) and bool((S.diff() <= 1e-12 * (1 + S[:-1])).all())
            assert bool((S2 >= 0).all() and (S2 <= 0.5 * mp * (1 + 1e-12)).all())
            torch.testing.assert_close(S1 + S2, mp, rtol=1e-12, atol=1e-12)
            torch.testing.assert_close(sigma, mua + mp)


def test_constants_are_the_recorded_fit():
    rec = json.loads(FIT.read_text())
    assert np.allclose(rec["theta"], CALIBRATED_PARAMS, rtol=1e-12, atol=0)


def _props_npz(z, idx):
    t = lambda k: torch.tensor(z[k][idx][:, None, :], dtype=F64)  # noqa: E731
    return OpticalProperties.from_tensors(t("mua"), t("mus"), t("g"), t("n"), t("thickness"), 1.0, 1.0)


def test_heldout_training_error_as_recorded():
    # the self-generated held-out stacks (never fitted): the recorded error is what the module constants give
    import importlib.util

    spec = importlib.util.spec_from_file_location("kmfit", REPO / "benchmarks" / "km_calibration_fit.py")
    kmfit = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(kmfit)
    z = kmfit.load()
    _, te = kmfit.split(z["rd_ad"].shape[0])
    rd = reflectance(_props_npz(z, te), "km", mapping="calibrated").diffuse[:, 0].numpy()
    e = np.abs(rd / z["rd_ad"][te] - 1)
    rec = json.loads(FIT.read_text())["heldout"]["calibrated"]
    assert abs(np.median(e) - rec["median"]) < 1e-9 and abs(np.percentile(e, 95) - rec["p95"]) < 1e-9
    star = reflectance(_props_npz(z, te), "km", mapping="star").diffuse[:, 0].numpy()
    es = np.abs(star / z["rd_ad"][te] - 1)
    assert np.median(e) < np.median(es) and np.percentile(e, 95) < np.percentile(es, 95)


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_gradcheck(ill):
    g = torch.Generator().manual_seed(5)
    mua = (0.05 + 20 * torch.rand(2, 3, generator=g, dtype=F64)).requires_grad_()
    mus = (5 + 60 * torch.rand(2, 3, generator=g, dtype=F64)).requires_grad_()
    gg = (0.5 + 0.45 * torch.rand(2, 3, generator=g, dtype=F64)).requires_grad_()
    n = (1.3 + 0.4 * torch.rand(2, 3, generator=g, dtype=F64)).requires_grad_()
    d = (0.01 + 0.5 * torch.rand(3, generator=g, dtype=F64)).requires_grad_()

    def f(mua, mus, gg, n, d):
        p = OpticalProperties.from_tensors(mua, mus, gg, n, d, 1.0, 1.0, validate=False)
        r = reflectance(p, "km", ill, mapping="calibrated")
        return r.diffuse, r.transmittance, r.absorbed

    assert torch.autograd.gradcheck(f, (mua, mus, gg, n, d))


def test_gradcheck_params():
    # the fit differentiates through the coefficients
    p = OpticalProperties.from_tensors(
        torch.tensor([[2.0, 20.0, 0.1]], dtype=F64),
        torch.tensor([[100.0, 60.0, 30.0]], dtype=F64),
        torch.tensor([[0.9, 0.8, 0.8]], dtype=F64),
        torch.tensor([[1.53, 1.4, 1.4]], dtype=F64),
        torch.tensor([0.02, 0.08, math.inf], dtype=F64),
        1.0,
        1.0,
    )
    th = (
        torch.tensor(CALIBRATED_PARAMS, dtype=F64) + torch.tensor([0, 0, 0, 0.1, 0, 0, 0], dtype=F64)
    ).requires_grad_()
    assert torch.autograd.gradcheck(lambda t: reflectance(p, "km", mapping="calibrated", params=t).diffuse, (th,))


def test_float32():
    p = OpticalProperties.from_tensors(
        torch.tensor([[0.02, 25.0, 0.07]], dtype=F64),
        torch.tensor([[100.0, 45.0, 20.0]], dtype=F64),
        torch.tensor([[0.9, 0.85, 0.76]], dtype=F64),
        torch.tensor([[1.53, 1.34, 1.4]], dtype=F64),
        torch.tensor([0.02, 0.08, 1.5], dtype=F64),
        1.0,
        1.0,
    )
    a = reflectance(p, "km", mapping="calibrated").diffuse
    b = reflectance(p.to(torch.float32), "km", mapping="calibrated").diffuse
    assert b.dtype == torch.float32 and abs(float(b) - float(a)) < 1e-6


def test_dev_set_calibrated_beats_star(shared_dir):
    # external MCML stacks as a test set (nothing was fitted to them): better median and p95 than Star's mapping
    cases = load_mcml_dev(shared_dir)
    mc = np.array([c["diffuse_reflectance"] for c in cases])
    err = {
        m: np.abs(np.array([float(reflectance(mcml_case_props(c), "km", mapping=m).diffuse) for c in cases]) / mc - 1)
        for m in ("star", "calibrated")
    }
    assert np.median(err["calibrated"]) < np.median(err["star"])
    assert np.percentile(err["calibrated"], 95) < np.percentile(err["star"], 95)
