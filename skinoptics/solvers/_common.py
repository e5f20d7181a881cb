"""Shared pieces of the analytic solvers: the result type, input checks, safe elementwise helpers and the
interface (Fresnel) terms of a layer stack.

Every helper here keeps its value *and gradient* finite over the whole parameter box, using the
double-``where`` idiom (the argument of a risky branch is replaced inside the branch, not only its output).
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
from torch import Tensor

from .. import fresnel
from ..errors import ShapeError, ValidationError
from ..tissue.properties import OpticalProperties

__all__ = [
    "ReflectanceResult",
    "check_props",
    "phi1",
    "divided_exp",
    "effective_indices",
    "interface_reflectivities",
    "compact",
    "in_float64",
    "result_as",
    "BIG_THICKNESS_MM",
]

#: A semi-infinite (``inf``) layer is evaluated as a slab this thick [mm]. At this thickness a slab with any
#: absorption is opaque to all digits and a non-absorbing scatterer reflects 1 − O(1e-12 / (S·mm)).
BIG_THICKNESS_MM = 1e12


class ReflectanceResult:
    """Output of :func:`skinoptics.solvers.reflectance`.

    All fractions are of the incident power [dimensionless].

    Attributes
    ----------
    diffuse : Tensor
        Diffuse reflectance Rd, specular excluded, ``(*batch, L)``.
    specular : Tensor
        Specular (first-surface) reflectance, ``(*batch, L)``: the normal-incidence Fresnel reflectance for
        collimated illumination, the hemispherical Fresnel reflectivity for diffuse illumination.
    transmittance : Tensor
        Total transmittance out of the bottom of the stack (collimated + diffuse), ``(*batch, L)``.
    absorbed : Tensor
        Fraction absorbed in each layer, ``(*batch, L, N)``.

    A solver may hand over ``transmittance`` and ``absorbed`` as a callable ``rest`` instead (the Rd-only fast
    path of :func:`skinoptics.solvers.reflectance`): the full solve then runs on first access of either, once,
    in the autograd mode that was active when the result was made, and both are cached.
    """

    __slots__ = ("diffuse", "specular", "_transmittance", "_absorbed", "_rest")

    def __init__(
        self,
        diffuse: Tensor,
        specular: Tensor,
        transmittance: Tensor | None = None,
        absorbed: Tensor | None = None,
        *,
        rest=None,
    ):
        if (transmittance is None or absorbed is None) and rest is None:
            raise ValueError("ReflectanceResult: give transmittance and absorbed, or a callable rest")
        self.diffuse, self.specular = diffuse, specular
        self._transmittance, self._absorbed, self._rest = transmittance, absorbed, rest

    def _fill(self):
        if self._absorbed is None:
            self._transmittance, self._absorbed = self._rest()
            self._rest = None

    @property
    def transmittance(self) -> Tensor:
        self._fill()
        return self._transmittance

    @property
    def absorbed(self) -> Tensor:
        self._fill()
        return self._absorbed

    @property
    def total(self) -> Tensor:
        """Total reflectance, specular included, ``(*batch, L)``."""
        return self.diffuse + self.specular

    def energy_balance(self) -> Tensor:
        """``diffuse + specular + transmittance + absorbed.sum(-1)``; 1 where the model conserves energy."""
        return self.diffuse + self.specular + self.transmittance + self.absorbed.sum(-1)


def check_props(props, source: str) -> OpticalProperties:
    """Check the type and shapes of ``props`` at a solver's entry point (values were validated at build)."""
    if not isinstance(props, OpticalProperties):
        raise TypeError(f"{source}: expected OpticalProperties, got {type(props).__name__}")
    shape = props.mua.shape
    if len(shape) < 2:
        raise ShapeError(f"{source}: optical properties must be (*batch, L, N); got {tuple(shape)}")
    for name in ("mus", "g", "n", "thickness"):
        if getattr(props, name).shape != shape:
            raise ShapeError(f"{source}: {name} has shape {tuple(getattr(props, name).shape)}, mua {tuple(shape)}")
    for name in ("n_above", "n_below"):
        if getattr(props, name).shape != shape[:-1]:
            raise ShapeError(
                f"{source}: {name} must be (*batch, L) = {tuple(shape[:-1])}; got {tuple(getattr(props, name).shape)}"
            )
    if not props.mua.is_floating_point():
        raise ValidationError("mua", str(props.mua.dtype), "a floating-point dtype", source=source)
    return props


def phi1(y: Tensor) -> Tensor:
    """(1 − e^{−y}) / y for y ≥ 0, equal to 1 at y = 0, finite value and gradient everywhere.

    Uses ``expm1`` (no cancellation) and the series 1 − y/2 + y²/6 below y = 1e-6 (double-where).
    """
    small = y < 1e-6
    y_safe = torch.where(small, torch.ones_like(y), y)
    return torch.where(small, 1.0 - y / 2.0 + y * y / 6.0, -torch.expm1(-y_safe) / y_safe)


def divided_exp(a: Tensor, b: Tensor) -> Tensor:
    """The divided difference (e^{−b} − e^{−a}) / (a − b) for a, b ≥ 0; equal to e^{−a} at a = b.

    Written as e^{−min(a,b)} · phi1(|a − b|): no overflow and no cancellation, smooth through a = b.
    """
    m = torch.minimum(a, b)
    return torch.exp(-m) * phi1((a - b).abs())


def compact(x: Tensor) -> Tensor:
    """A view of ``x`` with every stride-0 (broadcast) dimension narrowed to size 1.

    Lets an expensive elementwise function run once per distinct value of a broadcast tensor; expand the
    result back with ``.expand(x.shape)``. Gradients flow (expand's backward sums over the copies).
    """
    idx = [slice(None) if (s != 0 or n == 1) else slice(0, 1) for s, n in zip(x.stride(), x.shape)]
    return x[tuple(idx)]


def in_float64(props: OpticalProperties) -> OpticalProperties:
    """``props`` cast to float64 (gradients flow through the cast), keeping broadcast (stride-0) dimensions broadcast
    (adding-doubling needs its indices to stay one set; deduplication finds shared layers)."""
    fields = ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")
    return replace(props, **{f: compact(getattr(props, f)).double().expand(getattr(props, f).shape) for f in fields})


def result_as(res: ReflectanceResult, dtype: torch.dtype) -> ReflectanceResult:
    """``res`` with every output cast to ``dtype`` (a lazy transmittance and absorption stay lazy)."""
    if res._absorbed is not None:
        return ReflectanceResult(
            res.diffuse.to(dtype), res.specular.to(dtype), res.transmittance.to(dtype), res.absorbed.to(dtype)
        )
    return ReflectanceResult(
        res.diffuse.to(dtype),
        res.specular.to(dtype),
        rest=lambda: (res.transmittance.to(dtype), res.absorbed.to(dtype)),
    )


def stack_indices(props: OpticalProperties) -> tuple[Tensor, Tensor]:
    """The indices of a stack and, per interface, which two of them meet there.

    Returns
    -------
    n_ext : Tensor
        ``(*lead, N + 2)`` = ``[n_above, n_1 … n_N, n_below]`` on the broadcast-compacted shape (so Fresnel
        integrals run once per distinct index, see :func:`compact`).
    src : Tensor
        ``(*lead', N + 2)`` int64 positions into ``n_ext``: position 0 is the medium above, N + 1 the medium below,
        and layer i maps to itself, or — if its thickness is zero — to the nearest non-empty layer below it (or
        the medium below). A zero-thickness layer is thereby a no-op: the interfaces around it collapse to one
        and its own ``n`` gets zero gradient. ``lead'`` follows the thickness map.
    """
    n, th = compact(props.n), compact(props.thickness)
    na, nb = compact(props.n_above).unsqueeze(-1), compact(props.n_below).unsqueeze(-1)
    N = props.n.shape[-1]
    lead = torch.broadcast_shapes(n.shape[:-1], na.shape[:-1], nb.shape[:-1])
    n_ext = torch.cat([na.expand(*lead, 1), n.expand(*lead, N), nb.expand(*lead, 1)], dim=-1)
    keep = torch.cat([th > 0, torch.ones_like(th[..., :1], dtype=torch.bool)], dim=-1).flip(-1)
    pos = torch.arange(N + 1, device=n.device).expand(keep.shape)
    src = N + 1 - torch.where(keep, pos, torch.zeros_like(pos)).cummax(dim=-1).values.flip(-1)
    src = torch.cat([torch.zeros_like(src[..., :1]), src], dim=-1)
    return n_ext, src


def pair_table(fn, n_ext: Tensor) -> Tensor:
    """``fn(n_ext[..., a], n_ext[..., b])`` for all pairs, flattened to ``(*lead, M·M)`` (a-major)."""
    M = n_ext.shape[-1]
    a = n_ext.unsqueeze(-1).expand(*n_ext.shape, M)
    b = n_ext.unsqueeze(-2).expand(*n_ext.shape[:-1], M, M)
    return fn(a, b).reshape(*n_ext.shape[:-1], M * M)


def gather_pairs(table: Tensor, src_a: Tensor, src_b: Tensor, M: int) -> Tensor:
    """Pick ``table[..., a·M + b]`` for index tensors ``src_a``, ``src_b`` (broadcast leading shapes)."""
    idx = src_a * M + src_b
    lead = torch.broadcast_shapes(table.shape[:-1], idx.shape[:-1])
    return torch.gather(table.expand(*lead, table.shape[-1]), -1, idx.expand(*lead, idx.shape[-1]))


def effective_indices(props: OpticalProperties) -> Tensor:
    """Indices seen at each interface, ``(*lead, N + 2)``: ``[n_above, n_eff_1 … n_eff_N, n_below]``
    (zero-thickness layers take the index of the nearest non-empty layer below, see :func:`stack_indices`)."""
    n_ext, src = stack_indices(props)
    lead = torch.broadcast_shapes(n_ext.shape[:-1], src.shape[:-1])
    return torch.gather(n_ext.expand(*lead, n_ext.shape[-1]), -1, src.expand(*lead, src.shape[-1]))


def pair_values(fn, n_ext: Tensor, src_a: Tensor, src_b: Tensor) -> Tensor:
    """``fn(n_ext[src_a], n_ext[src_b])`` along the last axis, by whichever is cheaper: a table over all index
    pairs of the compact ``n_ext`` (when the indices are shared by many stacks), or direct evaluation."""
    M = n_ext.shape[-1]
    lead = torch.broadcast_shapes(n_ext.shape[:-1], src_a.shape[:-1])
    n_table = math.prod(n_ext.shape[:-1]) * M * M
    n_direct = math.prod(lead) * src_a.shape[-1]
    if n_table <= n_direct:
        return gather_pairs(pair_table(fn, n_ext), src_a, src_b, M)
    ne = n_ext.expand(*lead, M)
    na = torch.gather(ne, -1, src_a.expand(*lead, src_a.shape[-1]))
    nb = torch.gather(ne, -1, src_b.expand(*lead, src_b.shape[-1]))
    return fn(na, nb)


def interface_terms(props: OpticalProperties):
    """Fresnel terms of the N + 1 interfaces of a stack, each ``(*lead, N + 1)``.

    Returns r_down (hemispherical reflectivity for diffuse light arriving from above, n_j → n_{j+1}), r_up
    (from below) and r_norm (normal incidence), computed once per distinct index pair where that is cheaper.
    """
    n_ext, src = stack_indices(props)
    a, b = src[..., :-1], src[..., 1:]
    return (
        pair_values(fresnel.diffuse_reflectivity, n_ext, a, b),
        pair_values(fresnel.diffuse_reflectivity, n_ext, b, a),
        pair_values(fresnel.normal_incidence, n_ext, a, b),
    )


def interface_reflectivities(n_seq: Tensor) -> tuple[Tensor, Tensor]:
    """Hemispherical Fresnel reflectivities of consecutive indices ``n_seq`` ``(..., M + 1)`` → two ``(..., M)``:
    light arriving from above (n_j → n_{j+1}) and from below (n_{j+1} → n_j)."""
    n1, n2 = n_seq[..., :-1], n_seq[..., 1:]
    return fresnel.diffuse_reflectivity(n1, n2), fresnel.diffuse_reflectivity(n2, n1)
