"""Cache-sized chunks for :func:`skinoptics.solvers.reflectance` (issue 13).

A 1-D solve is ~100 element-wise passes over ``(*batch, L, N)`` tensors. Over a megapixel batch each pass allocates
(and page-faults) hundreds of MB; over chunks of about :data:`skinoptics.solvers.CHUNK_ELEMENTS` elements the
temporaries are re-used allocator blocks of ~0.5 MB (float32) that stay in cache, which is several times faster
(``skinoptics bench --suite speed``, rows ``lever/chunk_elements=…``). Under autograd each chunk is checkpointed
(:func:`torch.utils.checkpoint.checkpoint`): the backward pass recomputes it, so memory is one chunk's graph.
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
import torch.utils.checkpoint
from torch import Tensor

from ._common import ReflectanceResult, check_props

__all__ = ["solve_chunked", "flat_batch"]

_FIELDS = ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")


def flat_batch(x: Tensor, nb: int, n: int) -> Tensor:
    """``x`` ``(*batch, …)`` (``nb`` batch dimensions) as ``(n, …)``; a tensor broadcast over the whole batch stays
    a stride-0 view (so the solvers still evaluate its Fresnel terms once)."""
    if nb == 1:
        return x
    if all(st == 0 or sz == 1 for st, sz in zip(x.stride()[:nb], x.shape[:nb])):
        return x[(0,) * nb].expand(n, *x.shape[nb:])
    return x.reshape(n, *x.shape[nb:])


def solve_chunked(solve, props, step: int) -> ReflectanceResult:
    """``solve(props) → ReflectanceResult`` over chunks of ``step`` stacks of the flattened batch.

    ``diffuse`` and ``specular`` are solved now (checkpointed per chunk when an input requires grad);
    ``transmittance`` and ``absorbed`` chunk by chunk on first access (see :class:`ReflectanceResult`).
    """
    props = check_props(props, "solvers.reflectance")
    batch, nb = props.batch_shape, len(props.batch_shape)
    n = math.prod(batch)
    flat = {k: flat_batch(getattr(props, k), nb, n) for k in _FIELDS}
    grad = torch.is_grad_enabled() and any(v.requires_grad for v in flat.values())

    def one(*tensors):
        res = solve(replace(props, **dict(zip(_FIELDS, tensors))))
        return res.diffuse, res.specular

    outs = []
    for s in range(0, n, step):
        part = [v[s : s + step] for v in flat.values()]
        outs.append(torch.utils.checkpoint.checkpoint(one, *part, use_reentrant=False) if grad else one(*part))
    shape = (*batch, props.n_wavelengths)
    diffuse = torch.cat([o[0] for o in outs]).reshape(shape)
    specular = torch.cat([o[1] for o in outs]).reshape(shape)
    grad_mode = torch.is_grad_enabled()

    def rest():
        tr, ab = [], []
        with torch.set_grad_enabled(grad_mode):
            for s in range(0, n, step):
                res = solve(replace(props, **{k: v[s : s + step] for k, v in flat.items()}))
                tr.append(res.transmittance)
                ab.append(res.absorbed)
        return torch.cat(tr).reshape(shape), torch.cat(ab).reshape(*shape, props.n_layers)

    return ReflectanceResult(diffuse, specular, rest=rest)
