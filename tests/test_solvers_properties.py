"""Property tests of both solvers over the whole parameter box (hypothesis).

Box: mua ∈ [0, 1e3] /mm, mus ∈ [0, 1e4] /mm, g ∈ [0, 0.99], n ∈ [1, 2], d ∈ [0, 100] mm (exactly 0 and 1e-6
included, ``inf`` for the last layer), 1–100 wavelengths, 1–12 layers. Each example draws sizes and a seed;
values are log-uniform with a share of exact edge values (0, the box maxima, 1e-6 mm, TIR-producing indices).
"""

import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skinoptics.solvers import reflectance
from skinoptics.tissue.properties import OpticalProperties

F64 = torch.float64
METHODS = ["km", "diffusion", "km-calibrated"]
# "km-calibrated": method="km" with mapping="calibrated" (the adding-doubling-fitted K, S and collimated split)
_VARIANTS = {"km-calibrated": ("km", {"mapping": "calibrated"})}


def _solve(p, method, ill):
    m, opt = _VARIANTS.get(method, (method, {}))
    return reflectance(p, m, ill, **opt)


ILLUMINATIONS = ["collimated", "diffuse"]
SETTINGS = dict(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _mix(gen, shape, lo, hi, edges, p_edge=0.25, log=True):
    u = torch.rand(shape, generator=gen, dtype=F64)
    if log:
        x = torch.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
    else:
        x = lo + u * (hi - lo)
    pick = torch.rand(shape, generator=gen, dtype=F64) < p_edge
    e = torch.tensor(edges, dtype=F64)[torch.randint(len(edges), shape, generator=gen)]
    return torch.where(pick, e, x)


def random_stack(seed: int, B: int, L: int, N: int, inf_last: bool) -> OpticalProperties:
    gen = torch.Generator().manual_seed(seed)
    mua = _mix(gen, (B, L, N), 1e-4, 1e3, [0.0, 1e3, 1e-4])
    mus = _mix(gen, (B, L, N), 1e-3, 1e4, [0.0, 1e4, 1e-3])
    g = _mix(gen, (B, L, N), 0.0, 0.99, [0.0, 0.99], log=False)
    n = _mix(gen, (B, L, N), 1.0, 2.0, [1.0, 2.0, 1.4], log=False)
    d = _mix(gen, (B, 1, N), 1e-6, 100.0, [0.0, 1e-6, 100.0])
    if inf_last:
        d[..., -1] = math.inf
    n_above = _mix(gen, (B, L), 1.0, 2.0, [1.0, 2.0], log=False)
    n_below = _mix(gen, (B, L), 1.0, 2.0, [1.0, 2.0], log=False)
    return OpticalProperties.from_tensors(mua, mus, g, n, d, n_above, n_below)


sizes = dict(
    seed=st.integers(0, 2**31 - 1),
    B=st.integers(1, 2),
    L=st.integers(1, 100),
    N=st.integers(1, 12),
    inf_last=st.booleans(),
    method=st.sampled_from(METHODS),
    ill=st.sampled_from(ILLUMINATIONS),
)


@settings(**SETTINGS)
@given(**sizes)
def test_bounds(seed, B, L, N, inf_last, method, ill):
    p = random_stack(seed, B, L, N, inf_last)
    r = _solve(p, method, ill)
    for f in (r.diffuse, r.specular, r.transmittance, r.absorbed):
        assert bool(torch.isfinite(f).all())
    tol = 1e-12
    assert bool(((r.diffuse >= -tol) & (r.diffuse <= 1 + tol)).all())
    assert bool((r.diffuse + r.specular + r.transmittance <= 1 + 1e-10).all())
    assert bool((r.absorbed >= -1e-10).all())
    assert r.diffuse.shape == (B, L) and r.absorbed.shape == (B, L, N)


@settings(**SETTINGS)
@given(**sizes, layer=st.integers(0, 11), factor=st.floats(1.0, 100.0))
def test_monotone_in_mua(seed, B, L, N, inf_last, method, ill, layer, factor):
    p = random_stack(seed, B, L, N, inf_last)
    i = layer % N
    mua2 = p.mua.clone()
    mua2[..., i] = mua2[..., i] * factor + 1e-3
    q = OpticalProperties.from_tensors(mua2, p.mus, p.g, p.n, p.thickness, p.n_above, p.n_below)
    a, b = _solve(p, method, ill).diffuse, _solve(q, method, ill).diffuse
    assert bool((b <= a * (1 + 1e-10) + 1e-14).all())


@settings(**SETTINGS)
@given(**sizes, layer=st.integers(0, 11), frac=st.floats(0.01, 0.99))
def test_layer_split_invariance(seed, B, L, N, inf_last, method, ill, layer, frac):
    # both methods solve each layer exactly (two-flux / δ-P1 closed forms), so a split changes nothing
    p = random_stack(seed, B, L, N, inf_last)
    i = layer % N
    if bool(torch.isinf(p.thickness[..., i]).any()):
        i = max(i - 1, 0) if N > 1 else i
        if bool(torch.isinf(p.thickness[..., i]).any()):
            return
    idx = list(range(i + 1)) + list(range(i, N))
    d = p.thickness[..., idx].clone()
    d[..., i] = p.thickness[..., i] * frac
    d[..., i + 1] = p.thickness[..., i] * (1 - frac)
    q = OpticalProperties.from_tensors(
        p.mua[..., idx], p.mus[..., idx], p.g[..., idx], p.n[..., idx], d, p.n_above, p.n_below
    )
    a, b = _solve(p, method, ill), _solve(q, method, ill)
    torch.testing.assert_close(b.diffuse, a.diffuse, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(b.transmittance, a.transmittance, rtol=1e-9, atol=1e-12)


@settings(**SETTINGS)
@given(**sizes)
def test_float32_matches_float64(seed, B, L, N, inf_last, method, ill):
    p = random_stack(seed, B, L, N, inf_last)
    a = _solve(p, method, ill)
    b = _solve(p.to(torch.float32), method, ill)
    assert b.diffuse.dtype == torch.float32
    for f in ("diffuse", "specular", "transmittance"):
        assert float((getattr(b, f).double() - getattr(a, f)).abs().max()) <= 1e-4, f
    assert float((b.absorbed.double() - a.absorbed).abs().max()) <= 1e-4


@settings(**SETTINGS)
@given(**sizes)
def test_gradients_finite(seed, B, L, N, inf_last, method, ill):
    p = random_stack(seed, B, L, N, inf_last)
    leaves = [x.clone().requires_grad_() for x in (p.mua, p.mus, p.g, p.n)]
    d = p.thickness.clone().requires_grad_()
    q = OpticalProperties.from_tensors(*leaves, d, p.n_above, p.n_below, validate=False)
    r = _solve(q, method, ill)
    (r.diffuse.sum() + r.transmittance.sum() + r.absorbed.sum()).backward()
    for x in leaves:
        assert bool(torch.isfinite(x.grad).all())
    fin = torch.isfinite(p.thickness)
    assert bool(torch.isfinite(d.grad[fin]).all())


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("ill", ILLUMINATIONS)
def test_gradients_finite_at_exact_edges(method, ill):
    # zero absorption, zero scattering, zero thickness, 1e-6 mm, TIR (n = 2 under air), matched indices
    mua = torch.tensor([[0.0, 0.0, 1e3, 0.1, 0.0]], dtype=F64, requires_grad=True)
    mus = torch.tensor([[0.0, 1e4, 0.0, 10.0, 0.0]], dtype=F64, requires_grad=True)
    g = torch.tensor([[0.0, 0.99, 0.5, 0.9, 0.0]], dtype=F64, requires_grad=True)
    n = torch.tensor([[2.0, 1.0, 1.4, 2.0, 1.0]], dtype=F64, requires_grad=True)
    d = torch.tensor([0.0, 1e-6, 100.0, 0.5, math.inf], dtype=F64)
    p = OpticalProperties.from_tensors(mua, mus, g, n, d, 1.0, 1.0)
    r = _solve(p, method, ill)
    (r.diffuse.sum() + r.transmittance.sum()).backward()
    for x in (mua, mus, g, n):
        assert bool(torch.isfinite(x.grad).all())


def test_select_layers_equals_index_select():
    """select_layers' run-of-narrow-views path gives the same tensors as torch.index_select (issue 13)."""
    import torch

    from skinoptics.tissue import OpticalProperties

    g = torch.Generator().manual_seed(1)
    shape = (4, 3, 6)
    props = OpticalProperties.from_tensors(
        torch.rand(shape, generator=g),
        5 + torch.rand(shape, generator=g),
        0.8 * torch.rand(shape, generator=g),
        1.3 + torch.rand(shape, generator=g),
        torch.rand(6, generator=g),
    )
    for index in ([0, 1, 2, 4, 5], [3], [5, 0, 1], [-1, -2]):
        sel = props.select_layers(index)
        t = torch.tensor([i % 6 for i in index])
        for k in ("mua", "mus", "g", "n", "thickness"):
            assert torch.equal(getattr(sel, k), torch.index_select(getattr(props, k), -1, t))
        assert sel.layer_names == tuple(props.layer_names[i] for i in index)
