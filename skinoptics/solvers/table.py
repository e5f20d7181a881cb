"""Tabulated forward models: multilinear interpolation of a function tabulated on a grid of nodes.

A layered solve is smooth in the few parameters that vary across a scene or a fit (melanin, blood, a lesion
thickness, …). Tabulating it on a grid of ``k`` nodes per parameter and interpolating multilinearly replaces one
layered solve per sample by a 2^P-corner weighted sum; the error is second order in the node spacing (measured by
the callers: ``TableForward.max_error`` in inversion, the ``table`` rows of ``skinoptics bench --suite speed`` for
images). Two ways to use it:

- :func:`interpolate_dense` — a full table ``(k₁, …, k_P, C)`` built once (the inversion's ``TableForward``);
- :func:`interpolate_sparse` — the table of an image: only the nodes at the corners of cells that some sample
  falls in are evaluated (a scene's maps occupy a thin part of the parameter box), then interpolated.

Nodes may be non-uniform per axis (e.g. the distinct values of a map that takes few values, which makes that axis
exact). Interpolation is differentiable in the sample coordinates (not in the tabulated values of the sparse
table, which are computed without gradient).
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import torch
from torch import Tensor

from ..errors import ShapeError, ValidationError

__all__ = ["cell_coordinates", "interpolate_dense", "interpolate_sparse", "axis_nodes"]


def axis_nodes(values: Tensor, levels: int) -> Tensor:
    """Nodes ``(k,)`` for one axis: the distinct values of ``values`` when there are at most ``4 · levels`` of them
    (the axis is then exact: e.g. a lesion mask, 0 and 1 plus its anti-aliased edge values), else ``levels``
    uniform nodes from their minimum to their maximum."""
    if int(levels) != levels or levels < 2:
        raise ValidationError("table levels", levels, "an integer ≥ 2", source="solvers.table")
    with torch.no_grad():
        flat = values.detach().reshape(-1)
        lo, hi = flat.min(), flat.max()
        if lo == hi:
            return lo.reshape(1)
        uniq = torch.unique(flat)
        if uniq.numel() <= 4 * levels:
            return uniq
        return torch.linspace(float(lo), float(hi), int(levels), dtype=values.dtype, device=values.device)


def cell_coordinates(x: Tensor, nodes: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
    """Cell of each sample and its position inside it.

    Parameters
    ----------
    x : Tensor ``(n, P)``
        Samples (may require grad), inside the node range of each axis (values outside are clamped to the end
        cells; extrapolation is refused upstream).
    nodes : sequence of P increasing ``(k_j,)`` tensors
        An axis with a single node is constant (weight 1 on that node).

    Returns
    -------
    i0 : Tensor ``(n, P)`` long
        Lower corner node index per axis.
    f : Tensor ``(n, P)``
        Fractional position in [0, 1] (differentiable in ``x``).
    """
    if x.dim() != 2 or x.shape[1] != len(nodes):
        raise ShapeError(f"cell_coordinates: x must be (n, {len(nodes)}); got {tuple(x.shape)}")
    i0s, fs = [], []
    for j, nd in enumerate(nodes):
        xj = x[:, j]
        if nd.numel() == 1:
            i0s.append(torch.zeros_like(xj, dtype=torch.long))
            fs.append(torch.zeros_like(xj))
            continue
        i0 = (torch.searchsorted(nd, xj.detach().contiguous(), right=True) - 1).clamp(0, nd.numel() - 2)
        lo, hi = nd[i0], nd[i0 + 1]
        i0s.append(i0)
        fs.append(((xj - lo) / (hi - lo)).clamp(0.0, 1.0))
    return torch.stack(i0s, -1), torch.stack(fs, -1)


def _corners(i0: Tensor, f: Tensor, sizes: Sequence[int]):
    """Flat corner node indices ``(n, 2^P)`` (axis-major, row-major over ``sizes``) and multilinear weights."""
    P = i0.shape[1]
    bits = torch.cartesian_prod(*([torch.tensor([0, 1], device=i0.device)] * P)).reshape(-1, P)  # (2^P, P)
    step = torch.tensor([1 if k > 1 else 0 for k in sizes], device=i0.device)
    strides = torch.tensor([math.prod(sizes[j + 1 :]) for j in range(P)], device=i0.device)
    idx = ((i0[:, None, :] + bits[None] * step) * strides).sum(-1)
    wgt = torch.where(bits[None].bool(), f[:, None, :], 1 - f[:, None, :]).prod(-1)
    return idx, wgt


def interpolate_dense(table: Tensor, x: Tensor, nodes: Sequence[Tensor]) -> Tensor:
    """Multilinear interpolation of a full table ``(k₁, …, k_P, C)`` at samples ``x`` ``(n, P)`` → ``(n, C)``."""
    P = len(nodes)
    if tuple(table.shape[:P]) != tuple(nd.numel() for nd in nodes):
        raise ShapeError(
            f"interpolate_dense: table {tuple(table.shape)} does not match the nodes {[nd.numel() for nd in nodes]}"
        )
    i0, f = cell_coordinates(x, nodes)
    idx, wgt = _corners(i0, f, [nd.numel() for nd in nodes])
    flat = table.reshape(-1, table.shape[-1])
    return torch.einsum("nk,nkc->nc", wgt, flat[idx])


def interpolate_sparse(fn: Callable[[Tensor], Tensor], x: Tensor, nodes: Sequence[Tensor]) -> tuple[Tensor, int]:
    """Multilinear interpolation of ``fn`` tabulated only on the corner nodes that the samples need.

    Parameters
    ----------
    fn : callable
        ``(M, P)`` node coordinates → ``(M, C)`` values (evaluated once, without gradient).
    x : Tensor ``(n, P)``
        Samples.
    nodes : sequence of P increasing ``(k_j,)`` tensors

    Returns
    -------
    values : Tensor ``(n, C)``
    n_nodes : int
        How many nodes ``fn`` was evaluated on.
    """
    sizes = [nd.numel() for nd in nodes]
    i0, f = cell_coordinates(x, nodes)
    idx, wgt = _corners(i0, f, sizes)
    with torch.no_grad():
        cells, cell_inv = torch.unique(idx[:, 0], return_inverse=True)  # occupied cells (by lower corner)
        rep = torch.empty(cells.numel(), dtype=torch.long, device=x.device)
        rep.scatter_(0, cell_inv, torch.arange(idx.shape[0], device=x.device))
        need, node_inv = torch.unique(idx[rep], return_inverse=True)  # their corner nodes
        coords = []
        rest = need.clone()
        for j in range(len(nodes) - 1, -1, -1):  # flat node index → per-axis index
            coords.append(nodes[j][rest % sizes[j]])
            rest = rest // sizes[j]
        pts = torch.stack(coords[::-1], -1).to(x.dtype)
        vals = fn(pts)  # (M, C)
        node_of = node_inv[cell_inv]  # (n, 2^P) rows of vals
    vals = vals.to(wgt.dtype)
    out = wgt[:, 0, None] * vals[node_of[:, 0]]  # one corner at a time: (n, C) each
    for c in range(1, wgt.shape[1]):
        out = out + wgt[:, c, None] * vals[node_of[:, c]]
    return out, int(need.numel())
