"""Clear layers, float32 and batch independence in the transport solvers (issue 25 items 3 and 4).

A clear slab (μa = μs = 0) made ``adding-doubling`` and ``adding-table`` raise a raw singular LinAlgError for the whole
batch (its totally reflected directions keep their flux forever); ``adding-doubling`` in float32 returned garbage,
and one doubling count per batch put Rd outside [0, 1] on extreme float64 stacks.
"""

import math

import numpy as np
import pytest
import torch
from scipy.integrate import quad

from skinoptics.errors import SolverError
from skinoptics.solvers import reflectance
from skinoptics.solvers.adding_doubling import flux_solve
from skinoptics.tissue.properties import OpticalProperties

F32, F64 = torch.float32, torch.float64


def _fresnel(cos_i: float, n1: float, n2: float) -> float:
    """Unpolarised Fresnel reflectance from n1 into n2 at incidence cosine cos_i (1 beyond the critical angle)."""
    sin_t2 = (n1 / n2) ** 2 * (1 - cos_i**2)
    if sin_t2 >= 1:
        return 1.0
    cos_t = math.sqrt(1 - sin_t2)
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)
    return (rs * rs + rp * rp) / 2


def _slab(mua, mus, g, n, d, n_out=1.0, dtype=F64):
    """Stacks ``(B, 1, N)`` (or ``(1, N)``) sharing one set of layer indices ``n`` (N,) (adding-doubling needs one)."""
    t = lambda v: torch.tensor(v, dtype=dtype)  # noqa: E731
    mua = t(mua)
    return OpticalProperties.from_tensors(mua, t(mus), t(g), t(n).expand(mua.shape), t(d), n_out, n_out)


def _clear_slab_rd(rho: float, n: float = 1.5) -> float:
    # collimated beam: enters with 1 − r0, reflects r0 at the bottom into the most normal upward direction, which
    # then bounces between the two interfaces (reflectivity ρ each): Rd = (1 − r0) r0 (1 − ρ) / (1 − ρ²)
    r0 = ((n - 1) / (n + 1)) ** 2
    return (1 - r0) * r0 * (1 - rho) / (1 - rho * rho)


@pytest.mark.parametrize("dtype", [F64, F32])
def test_clear_slab_adding_doubling_closed_form(dtype):
    # the solver's most normal bin: first s-segment [0, 1] (n 1.0 < 1.5), Gauss nodes in t = √(1 − s²)
    x, _ = np.polynomial.legendre.leggauss(8)
    s0 = math.sqrt(1 - ((x.max() + 1) / 2) ** 2)
    rho = _fresnel(math.sqrt(1 - s0**2 / 2.25), 1.5, 1.0)
    r = reflectance(_slab([[0.0]], [[0.0]], [[0.0]], [1.5], [1.0], dtype=dtype), "adding-doubling")
    tol = 1e-12 if dtype == F64 else 1e-7
    assert float(r.diffuse) == pytest.approx(_clear_slab_rd(rho), abs=tol)
    assert float(r.transmittance) == pytest.approx(1 - 0.04 - _clear_slab_rd(rho), abs=tol)
    assert float(r.absorbed.abs().max()) <= tol


@pytest.mark.parametrize("dtype", [F64, F32])
def test_clear_slab_adding_table_closed_form(dtype):
    # the most normal of the K = 6 cells spans sin²θ ∈ [0, W] in the slab; its reflectivity is the Fresnel
    # reflectance averaged uniformly in sin²θ over the cell (the table's interface rule), integrated here by quad
    x, w = np.polynomial.legendre.leggauss(6)
    mu = (x + 1) / 2
    W = mu * w / (mu * w).sum()
    width = W[np.argmax(mu)]
    rho = quad(lambda u: _fresnel(math.sqrt(1 - u), 1.5, 1.0), 0, width, epsabs=1e-14)[0] / width
    r = reflectance(_slab([[0.0]], [[0.0]], [[0.0]], [1.5], [1.0], dtype=dtype), "adding-table")
    tol = 1e-10 if dtype == F64 else 1e-7
    assert float(r.diffuse) == pytest.approx(_clear_slab_rd(rho), abs=tol)
    assert float(r.transmittance) == pytest.approx(1 - 0.04 - _clear_slab_rd(rho), abs=tol)


@pytest.mark.parametrize("method", ["adding-doubling", "adding-table"])
def test_one_clear_stack_does_not_sink_the_batch(method):
    mua = [[[0.1, 0.05]], [[0.0, 0.0]], [[1.0, 0.0]]]
    mus = [[[20.0, 10.0]], [[0.0, 0.0]], [[5.0, 0.0]]]
    g = [[[0.9, 0.8]]] * 3
    n = [1.5, 1.5]
    d = [0.2, 1.0]
    batch = reflectance(_slab(mua, mus, g, n, d), method)
    for i in range(3):
        solo = reflectance(_slab(mua[i], mus[i], g[i], n, d), method)
        torch.testing.assert_close(batch.diffuse[i], solo.diffuse, rtol=1e-9, atol=1e-12)
        torch.testing.assert_close(batch.transmittance[i], solo.transmittance, rtol=1e-9, atol=1e-12)


def test_flux_solve_refuses_a_singular_system_naming_it():
    A = torch.eye(3, dtype=F64).repeat(4, 1, 1)
    A[2] = torch.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # singular, no closed bin
    with pytest.raises(SolverError, match=r"\[\(2,\)\].*1 of 4"):
        flux_solve(A, torch.ones(4, 3, 1, dtype=F64))


def test_adding_doubling_float32_is_solved_in_float64():
    # a plain 1 mm slab gave Rd = 18.1 in float32
    leaves = {}
    for dt in (F32, F64):
        mua = torch.tensor([[0.1]], dtype=F32).to(dt).requires_grad_()
        p = _slab([[0.1]], [[10.0]], [[0.9]], [1.4], [1.0], dtype=F32).to(dt)
        r = reflectance(OpticalProperties.from_tensors(mua, p.mus, p.g, p.n, p.thickness, 1.0, 1.0), "adding-doubling")
        assert r.diffuse.dtype == dt
        r.diffuse.sum().backward()
        leaves[dt] = (float(r.diffuse), float(mua.grad))
    assert 0 < leaves[F32][0] < 1
    assert leaves[F32][0] == pytest.approx(leaves[F64][0], abs=1e-7)
    assert leaves[F32][1] == pytest.approx(leaves[F64][1], rel=1e-6)


def test_adding_doubling_thin_layer_independent_of_the_batch():
    # a nearly lossless 100 mm layer (τ = 1.2e4) under a clear 100 mm layer: one doubling count for the batch, or a
    # too thin start, amplified its rounding until Rd = 1.0043; each layer now starts from its own thickness
    mua = [[0.0, 0.0021, 1e-4, 696.3]]
    mus = [[0.0, 81.0, 124.6, 0.0072]]
    g = [[0.0, 0.22, 0.18, 0.14]]
    n = [1.33, 1.5, 1.0, 1.33]
    extreme = [[100.0, 1e-6, 100.0, math.inf]]
    r = reflectance(_slab(mua, mus, g, n, extreme, n_out=1.4), "adding-doubling")
    assert 0.99 < float(r.diffuse) < 1.0
    plain = ([[0.1, 0.1, 0.1, 0.1]], [[10.0, 10.0, 10.0, 10.0]], [[0.9, 0.9, 0.9, 0.9]], [[0.01, 0.02, 0.01, 0.01]])
    alone = reflectance(_slab(*plain[:3], n, plain[3], n_out=1.4), "adding-doubling")
    batch = reflectance(
        _slab([plain[0], mua], [plain[1], mus], [plain[2], g], n, [plain[3], extreme], n_out=1.4), "adding-doubling"
    )
    torch.testing.assert_close(batch.diffuse[0], alone.diffuse, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(batch.diffuse[1], r.diffuse, rtol=1e-9, atol=1e-12)


def test_adding_table_float32_matches_float64():
    # the worst of 2000 stress stacks: float32 Rd was off by 2.6e-2 (near-lossless multiple reflection); adding-table
    # now solves in float64 and returns float32
    p = OpticalProperties.from_tensors(
        *(
            torch.tensor([[v]], dtype=F32)
            for v in (
                [0.0, 0.01211, 0.356808, 0.0],
                [0.0, 0.004615, 0.0, 10000.0],
                [0.506111, 0.414394, 0.772159, 0.887467],
                [1.0, 1.907591, 1.630338, 1.0],
            )
        ),
        torch.tensor([7.733957, 0.0, 0.004481, math.inf], dtype=F32),
        2.0,
        2.0,
    )
    a, b = reflectance(p, "adding-table"), reflectance(p.to(F64), "adding-table")
    assert a.diffuse.dtype == F32 and a.transmittance.dtype == F32
    assert 0.8 < float(b.diffuse) < 1
    assert abs(float(a.diffuse) - float(b.diffuse)) < 1e-6
