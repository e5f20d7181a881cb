"""Stress stacks for the solver stress tier (issue 25): the whole parameter box of tests/test_solvers_properties.py,
with a large share of exact edge values, drawn as one batched tensor.

Box: mua ∈ [0, 1e3] /mm, mus ∈ [0, 1e4] /mm, g ∈ [0, g_max] (0.99, or a solver's documented maximum), n ∈ [1, 2],
d ∈ [0, 100] mm with ``inf`` for the last layer in a share of the stacks. Exact edges: mua = 0, mus = 0, clear
layers (both 0), zero thickness, 1e-6 mm, the box maxima, index steps to 1 and 2 (TIR), matched indices.
"""

from __future__ import annotations

import math

import torch

from skinoptics.tissue.properties import OpticalProperties

F64 = torch.float64


def _mix(gen, shape, lo, hi, edges, p_edge, log=True):
    u = torch.rand(shape, generator=gen, dtype=F64)
    x = torch.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))) if log else lo + u * (hi - lo)
    pick = torch.rand(shape, generator=gen, dtype=F64) < p_edge
    e = torch.tensor(edges, dtype=F64)[torch.randint(len(edges), shape, generator=gen)]
    return torch.where(pick, e, x)


def stress_stacks(
    seed: int, B: int, N: int = 4, *, g_max: float = 0.99, shared_indices: bool = False, p_edge: float = 0.3
) -> OpticalProperties:
    """``B`` random stacks of ``N`` layers at one wavelength, ``(B, 1, N)``, float64.

    ``shared_indices``: one set of layer indices and media above/below for the whole batch (adding-doubling builds
    its direction grid from them), drawn from the edge indices.
    """
    gen = torch.Generator().manual_seed(seed)
    shape = (B, 1, N)
    mua = _mix(gen, shape, 1e-4, 1e3, [0.0, 1e3, 1e-4], p_edge)
    mus = _mix(gen, shape, 1e-3, 1e4, [0.0, 1e4, 1e-3], p_edge)
    clear = torch.rand(shape, generator=gen) < p_edge / 2
    mua, mus = torch.where(clear, 0.0, mua), torch.where(clear, 0.0, mus)
    g = _mix(gen, shape, 0.0, g_max, [0.0, g_max], p_edge, log=False)
    d = _mix(gen, (B, 1, N), 1e-6, 100.0, [0.0, 1e-6, 100.0], p_edge)
    d[..., -1] = torch.where(torch.rand(B, 1, generator=gen) < 0.3, math.inf, d[..., -1])
    edges_n = [1.0, 1.33, 1.4, 1.5, 2.0]
    if shared_indices:
        pick = torch.randint(len(edges_n), (N + 2,), generator=gen)
        v = torch.tensor(edges_n, dtype=F64)[pick]
        n, n_above, n_below = v[1:-1].expand(shape), v[:1].expand(B, 1), v[-1:].expand(B, 1)
    else:
        n = _mix(gen, shape, 1.0, 2.0, edges_n, p_edge, log=False)
        n_above = _mix(gen, (B, 1), 1.0, 2.0, [1.0, 1.4, 2.0], 0.6, log=False)
        n_below = _mix(gen, (B, 1), 1.0, 2.0, [1.0, 1.4, 2.0], 0.6, log=False)
    return OpticalProperties.from_tensors(mua, mus, g, n, d, n_above, n_below)
