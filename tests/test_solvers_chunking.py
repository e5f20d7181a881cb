"""The fast paths of :func:`skinoptics.solvers.reflectance` (issue 13) against the full solve, float64.

- Rd-only (one adding sweep, :func:`solve_rd`) against the two-sweep solve with fluxes at every cut
  (:func:`solve_stack`, the path that also gives the absorption): equal to 1e-12;
- the solver's own chunking (flattened batch, checkpointed under autograd) against one unchunked solve, values and
  gradients;
- the lazily solved transmittance and absorption against the eager full solve (energy balance included).
"""

import pytest
import torch

from skinoptics import solvers
from skinoptics.solvers.kubelka_munk import km_reflectance
from skinoptics.tissue import OpticalProperties

from helpers import registry_solvers

F64 = torch.float64


def random_stacks(batch, L=5, N=6, seed=0, varying_n=True, requires_grad=False):
    g = torch.Generator().manual_seed(seed)
    shape = (*batch, L, N)
    mua = torch.rand(shape, generator=g, dtype=F64) ** 2 * 30 + 1e-3  # 0.001–30 /mm: clear to opaque
    mus = torch.rand(shape, generator=g, dtype=F64) * 60 + 0.5
    aniso = torch.rand(shape, generator=g, dtype=F64) * 0.3 + 0.65
    n = (
        (torch.rand(shape, generator=g, dtype=F64) * 0.3 + 1.33)
        if varying_n
        else torch.tensor([1.5, 1.34, 1.4, 1.45, 1.4, 1.38][:N], dtype=F64).expand(shape)
    )
    th = torch.rand((*batch, 1, N), generator=g, dtype=F64) * 0.3
    th = torch.where(torch.rand(th.shape, generator=g, dtype=F64) < 0.2, torch.zeros_like(th), th)  # empty layers
    th[..., -1] = float("inf")
    th = th.expand(shape)
    if requires_grad:
        mua, mus = mua.requires_grad_(), mus.requires_grad_()
    return OpticalProperties.from_tensors(mua, mus, aniso, n, th, 1.0, 1.0)


@pytest.mark.parametrize(
    "mapping, illumination",
    [
        ("star", "collimated"),
        ("star", "diffuse"),
        ("calibrated", "collimated"),
        ("classic", "collimated"),
        ("classic", "diffuse"),
    ],
)
def test_rd_only_equals_full_solve(mapping, illumination):
    props = random_stacks((40,), seed=1)
    fast = km_reflectance(props, illumination, mapping)
    full = km_reflectance(props, illumination, mapping, full=True)
    assert torch.allclose(fast.diffuse, full.diffuse, rtol=0, atol=1e-12)
    assert torch.allclose(fast.specular, full.specular, rtol=0, atol=0)
    # the lazily solved rest is the full solve's
    assert torch.equal(fast.transmittance, full.transmittance)
    assert torch.equal(fast.absorbed, full.absorbed)
    assert torch.allclose(fast.energy_balance(), torch.ones_like(fast.diffuse), atol=1e-12)
    assert 0.0 < float(full.diffuse.min()) and float(full.diffuse.max()) < 1.0  # a non-trivial case


def test_rd_only_gradient_equals_full_solve():
    props = random_stacks((12,), seed=2, requires_grad=True)
    gf = torch.autograd.grad(km_reflectance(props, mapping="calibrated").diffuse.sum(), [props.mua, props.mus])
    gs = torch.autograd.grad(
        km_reflectance(props, mapping="calibrated", full=True).diffuse.sum(), [props.mua, props.mus]
    )
    for a, b in zip(gf, gs):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)
        assert float(a.abs().max()) > 0


@pytest.mark.parametrize("method", registry_solvers(slow_references=True))
def test_chunked_equals_unchunked(method):
    props = random_stacks((7, 9), seed=3, varying_n=False)  # 2-D batch, indices broadcast over it
    one = solvers.reflectance(props, method, chunk_elements=0)
    for chunk in (1, 5 * 6 * 4, 5 * 6 * 10):  # 1 stack, 4 and 10 stacks per chunk (ragged end)
        res = solvers.reflectance(props, method, chunk_elements=chunk)
        assert res.diffuse.shape == (7, 9, 5)
        assert torch.allclose(res.diffuse, one.diffuse, rtol=0, atol=1e-13)
        assert torch.allclose(res.specular, one.specular, rtol=0, atol=0)
        assert torch.allclose(res.transmittance, one.transmittance, rtol=0, atol=1e-13)
        assert torch.allclose(res.absorbed, one.absorbed, rtol=0, atol=1e-13)


def test_chunked_gradient_equals_unchunked():
    props = random_stacks((30,), seed=4, requires_grad=True)
    g1 = torch.autograd.grad(
        solvers.reflectance(props, "km-calibrated", chunk_elements=0).diffuse.square().sum(), [props.mua, props.mus]
    )
    g2 = torch.autograd.grad(
        solvers.reflectance(props, "km-calibrated", chunk_elements=5 * 6 * 7).diffuse.square().sum(),
        [props.mua, props.mus],
    )
    for a, b in zip(g1, g2):
        assert torch.allclose(a, b, rtol=1e-12, atol=1e-14)


def test_chunk_size_is_validated():
    from skinoptics.errors import ValidationError

    with pytest.raises(ValidationError, match="chunk_elements"):
        solvers.reflectance(random_stacks((2,)), "km", chunk_elements=-1)
