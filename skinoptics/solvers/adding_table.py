"""Few-stream adding with tabulated layer operators: adding-doubling accuracy at a fraction of its cost.

Method
------
Each layer carries its own K directions per hemisphere: Gauss-Legendre nodes μ_k in [0, 1] of the layer's own
direction cosine, with Lambertian flux weights W_k = 2 μ_k w_k (Σ W = 1). After δ-M scaling (f = g^{2K}) the
operators of a homogeneous Henyey-Greenstein layer — flux reflection and transmission matrices R, T ``(K, K)``,
the diffuse flux Rc, Tc ``(K,)`` that a unit collimated normal beam entering the layer sends back and forward, and
the unscattered beam's e^{−τ'} — depend only on the scaled albedo a' = a(1 − f)/(1 − af) (a = μs/(μa + μs)), the
scaled optical thickness τ' = (1 − af)(μa + μs)·d [dimensionless] and g. They are read from a table
(:data:`TABLE_FILE`, made by ``python fitting/adding_table.py`` with the doubling of
:mod:`skinoptics.solvers.adding_doubling`; R and T stored as R_ij/W_i, symmetric by reciprocity) by tricubic
Lagrange interpolation on a' ∈ [0, 1], τ' ∈ [0, τ0 = 1], g ∈ [0, 0.98]. The ballistic diagonal e^{−τ'/μ_k} of T
and e^{−τ'} are exact; the interpolated scattered parts are rescaled so that reflection + transmission + the
interpolated absorbed fraction = 1 per incident direction (a lossless layer stays exactly lossless). A thicker
layer is read at τ'/2^m ∈ (τ0/2, τ0] and doubled m times exactly
(:func:`skinoptics.solvers.adding_doubling.double_once`); since τ0/2 and τ0 are nodes, the result is continuous
across the octaves. A semi-infinite (``inf``) layer is a slab of 1e12 mm (doubling stops once it is opaque).

The beam's single scattering back out of each layer is then replaced by the exact Henyey-Greenstein one
(:func:`single_scatter_correction`, as in the TMS method), since δ-M with 2K terms distorts the backward lobe that
carries much of Rd above absorbing layers; energy-neutral.

Interfaces between layers of different index (any per stack, per layer and per wavelength). Refraction conserves
s = n sin θ and Lambertian flux is uniform in sin²θ, so the K directions of a layer are taken as K cells of
s² = n² sin²θ, each as wide as its weight W_k (the most normal direction nearest s = 0). A cell's flux is spread
uniformly over its s²-interval; the part that lands in a cell of the other layer is transmitted with the Fresnel
transmittance averaged over that overlap (8-point Gauss-Legendre in the cosine on the lower-index side, where the
integrand is smooth), the part beyond the other index is totally reflected, and the reflected flux stays in its
cell. Flux is conserved exactly at every interface; the hemispherical Fresnel reflectivity of Lambertian light is
reproduced to quadrature accuracy. The media above and below are non-scattering and semi-infinite.

The collimated (normally incident) beam is exact: Fresnel at normal incidence at each index step, attenuated by
e^{−τ'} in each layer; its reflection at an internal index step is re-emitted into the most normal upward cell of
the layer above (as in adding-doubling; a tiny term). Diffuse (Lambertian) illumination enters the top as flux
W_k per ambient cell.

Modules: the stream grid, the table (generation, loading, interpolation) and the single-scatter correction live in
:mod:`skinoptics.solvers.layer_table` (re-exported here); the interfaces, the adding and the dispatch here.

Adding: Rd by one bottom-up sweep of K×K batched solves; transmittance and per-layer absorption, when read, by the
two-sweep adding of :func:`skinoptics.solvers.adding_doubling.add_elements`. Energy is conserved to rounding.
Without autograd, each distinct column and each distinct layer is solved once (images repeat them).

Accuracy and limits: the few-stream discretisation (K = 6 in the shipped table) and the table interpolation;
measured against the full adding-doubling (8 nodes per index segment) and Monte Carlo on random skin-like stacks
(``benchmarks/adding_table.md``; the table is built from single layers only) and against the external MCML dev
stacks (``docs/accuracy.md``). g must lie in the
table's range (ValidationError otherwise; nothing is clamped). Differentiable in all optical properties.

References
----------
- H. C. van de Hulst (1980), *Multiple Light Scattering*, vol. 1, ch. 5 (adding and doubling).
- S. A. Prahl (1995), "The adding-doubling method", in *Optical-Thermal Response of Laser-Irradiated Tissue*, ch. 5.
- W. J. Wiscombe (1977), J. Atmos. Sci. 34:1408 (δ-M method).
- T. Nakajima & M. Tanaka (1988), J. Quant. Spectrosc. Radiat. Transfer 40:51 (TMS single-scattering correction).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .. import fresnel
from ..errors import ValidationError
from ..numerics import gauss_legendre
from ..tissue.properties import OpticalProperties
from ._common import BIG_THICKNESS_MM, ReflectanceResult, check_props, effective_indices, in_float64, result_as
from .adding_doubling import add_elements, flux_solve
from .layer_table import (
    TABLE_FILE,
    LayerTable,
    build_table,
    layer_operators,
    layer_operators_by_doubling,
    load_table,
    scaled_variables,
    single_scatter_correction,
    stream_grid,
    unscaled_variables,
)

__all__ = [
    "adding_table_reflectance",
    "stream_grid",
    "layer_operators_by_doubling",
    "build_table",
    "load_table",
    "LayerTable",
    "interface_operators",
    "layer_operators",
    "single_scatter_correction",
    "scaled_variables",
    "unscaled_variables",
    "TABLE_FILE",
]

#: Gauss-Legendre nodes per overlap interval of the interface integrals.
INTERFACE_ORDER = 8
SOURCE = "adding_table"


def _few_distinct(rows: Tensor) -> bool:
    """Whether the ``(M, P)`` rows may have at most M/2 distinct values: a cheap 1-D test on a random projection
    (equal rows project equally; a collision can only under-count, and the exact row-wise unique follows)."""
    w = torch.rand(rows.shape[-1], generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    return torch.unique(rows.double() @ w.to(rows.device)).numel() <= rows.shape[0] // 2


def _unique_layer_operators(table: LayerTable, a: Tensor, tau: Tensor, g: Tensor):
    """:func:`layer_operators`, once per distinct (a, τ, g) when no gradient is needed (an image repeats its
    homogeneous layers over the pixels)."""
    if a.numel() <= 64 or any(x.requires_grad for x in (a, tau, g)):
        return layer_operators(table, a, tau, g)
    rows = torch.stack([a, tau, g], -1)
    if not _few_distinct(rows):
        return layer_operators(table, a, tau, g)
    keys, inverse = torch.unique(rows, dim=0, return_inverse=True)
    if keys.shape[0] > a.numel() // 2:
        return layer_operators(table, a, tau, g)
    ops = layer_operators(table, keys[:, 0], keys[:, 1], keys[:, 2])
    return tuple(x[inverse] for x in ops)


def _sqrt0(x: Tensor) -> Tensor:
    """√x for x ≥ 0 with a finite gradient at 0 (the argument is floored at a tiny positive number)."""
    return torch.sqrt(x.clamp_min(1e-30))


def interface_operators(n1: Tensor, n2: Tensor, K: int):
    """Flux operators of a smooth interface between the K-direction cells of two media (module docstring).

    Parameters
    ----------
    n1, n2 : Tensor ``(*shape)``
        Refractive index above and below.
    K : int
        Directions per hemisphere on each side.

    Returns
    -------
    r12, r21 : Tensor ``(*shape, K, K)``
        Reflection (diagonal) of light arriving from above (in the cells of medium 1) and from below (medium 2).
    t12, t21 : Tensor ``(*shape, K, K)``
        Transmission down ``[cell in 2, cell in 1]`` and up ``[cell in 1, cell in 2]``. Columns of ``r + t`` sum to 1.
    """
    dt, dev = n1.dtype, n1.device
    _, _, cells = stream_grid(K, dt, dev)  # (K, 2) in sin²θ
    n1e, n2e = n1[..., None, None], n2[..., None, None]
    # s² interval of cell j (medium 2, rows) and cell i (medium 1, columns)
    lo = torch.maximum(n2e**2 * cells[:, 0, None], n1e**2 * cells[None, :, 0])
    hi = torch.minimum(n2e**2 * cells[:, 1, None], n1e**2 * cells[None, :, 1])
    nlo = torch.minimum(n1e, n2e)
    nhi = torch.maximum(n1e, n2e)
    # cosine on the lower-index side at the ends of the overlap; empty overlap → equal ends
    c_lo = _sqrt0(1 - hi / nlo**2)
    c_hi = _sqrt0(1 - torch.minimum(lo, hi) / nlo**2)
    c_hi = torch.maximum(c_hi, c_lo)
    x, w = gauss_legendre(INTERFACE_ORDER)
    x = torch.as_tensor(x, dtype=dt, device=dev)
    w = torch.as_tensor(w, dtype=dt, device=dev)
    half = (c_hi - c_lo)[..., None] / 2
    c = c_lo[..., None] + half * (x + 1)
    rf = fresnel.unpolarised(c, nlo[..., None], nhi[..., None])
    # ∫ (1 − R) ds² with s² = n_lo²(1 − c²): ds² = 2 n_lo² c dc
    integral = (w * half * (1 - rf) * 2 * nlo[..., None] ** 2 * c).sum(-1)  # (*shape, K2, K1)
    width1 = n1e**2 * (cells[None, :, 1] - cells[None, :, 0])
    width2 = n2e**2 * (cells[:, 1, None] - cells[:, 0, None])
    t12 = integral / width1
    t21 = (integral / width2).transpose(-1, -2)
    r12 = torch.diag_embed(1 - t12.sum(-2))
    r21 = torch.diag_embed(1 - t21.sum(-2))
    return r12, r21, t12, t21


def _interfaces(n1: Tensor, n2: Tensor, K: int):
    """:func:`interface_operators`, evaluated once per distinct index pair when no gradient is needed (stacks repeat
    a handful of pairs over pixels and wavelengths)."""
    if n1.numel() <= 64 or n1.requires_grad or n2.requires_grad:
        return interface_operators(n1, n2, K)
    pairs, inverse = torch.unique(torch.stack([n1.reshape(-1), n2.reshape(-1)], -1), dim=0, return_inverse=True)
    if pairs.shape[0] == n1.numel():
        return interface_operators(n1, n2, K)
    ops = interface_operators(pairs[:, 0], pairs[:, 1], K)
    return tuple(x[inverse].reshape(*n1.shape, K, K) for x in ops)


def _unique_stacks(props, illumination, table, full):
    """Solve each distinct stack × wavelength once when no gradient is needed and fewer than half are distinct (an
    image repeats its columns); None otherwise. Results are those of the full solve, gathered."""
    fields = (props.mua, props.mus, props.g, props.n, props.thickness)
    if any(x.requires_grad for x in fields + (props.n_above, props.n_below)):
        return None
    shape = props.mua.shape
    M = math.prod(shape[:-1])
    if M <= 64:
        return None
    N = shape[-1]
    rows = torch.cat(
        [x.expand(shape).reshape(M, N) for x in fields]
        + [x.expand(shape[:-1]).reshape(M, 1) for x in (props.n_above, props.n_below)],
        -1,
    )
    if not _few_distinct(rows):
        return None
    keys, inverse = torch.unique(rows, dim=0, return_inverse=True)
    if keys.shape[0] > M // 2:
        return None
    U = keys.shape[0]
    q = OpticalProperties.from_tensors(
        *(keys[:, i * N : (i + 1) * N].reshape(U, 1, N) for i in range(5)),
        keys[:, 5 * N].reshape(U, 1),
        keys[:, 5 * N + 1].reshape(U, 1),
        validate=False,
    )
    r = adding_table_reflectance(q, illumination, table=table, full=full)

    def back(x):
        return x.reshape(U, *x.shape[2:])[inverse].reshape(*shape[:-1], *x.shape[2:])

    def rest():
        return back(r.transmittance), back(r.absorbed)

    return ReflectanceResult(back(r.diffuse), back(r.specular), rest=rest)


def _check(props, table: LayerTable):
    lo, hi = table.g_range
    g = props.g
    tol = torch.finfo(torch.float32).eps  # a float32 g of 0.98 is 0.98000002 once solved in float64
    bad = (g < lo - tol) | (g > hi + tol)
    if bool(bad.any()):
        v = float(g[bad].reshape(-1)[0])
        raise ValidationError(
            "g", v, f"[{lo:g}, {hi:g}] (the range of the adding-table layer operators)", source=SOURCE
        )


@torch.compiler.disable
def adding_table_reflectance(
    props, illumination: str = "collimated", *, table: str | None = None, full: bool = False
) -> ReflectanceResult:
    """Rd, specular, Tt and absorption per layer by few-stream adding with tabulated layer operators.

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)``: mua, mus [1/mm], g (inside the table's range, [0, 0.98] for the shipped table), n,
        thickness [mm] (``inf`` allowed, 0 is a no-op), n_above, n_below ``(*batch, L)``. Indices may differ per
        stack, wavelength and layer.
    illumination : {"collimated", "diffuse"}
        Normally incident beam or Lambertian light from the medium above.
    table : str, optional
        Path of a table file (default :data:`TABLE_FILE`).
    full : bool
        Solve transmittance and absorption eagerly (default: on first access).

    Notes
    -----
    Not traced by :func:`torch.compile` (``torch.compiler.disable``): its sizes depend on the data (distinct columns
    and layers, per-layer doubling counts), and compiling it at the bench's 256² ran for over 12 minutes; a
    compiled caller runs it eagerly.

    Precision: computed in float64 whatever the input dtype; other dtypes (float32) are cast in and the results cast
    back (gradients flow). In float32 the near-lossless, thick stacks of the stress box (Rd ≈ 0.9–1, multiple
    reflection under lossless doubled layers) differed from float64 by up to 2.6e-2 in Rd (156 of 2000 stress stacks
    above 1e-4); solving in float64 costs 1.3× the float32 time on a CPU (2000 stacks × 4 wavelengths × 6 layers).

    Returns
    -------
    ReflectanceResult
        ``diffuse``, ``specular``, ``transmittance`` ``(*batch, L)``, ``absorbed`` ``(*batch, L, N)``
        [dimensionless]; energy conserved to rounding.
    """
    props = check_props(props, SOURCE)
    if illumination not in ("collimated", "diffuse"):
        raise ValidationError("illumination", illumination, "'collimated' or 'diffuse'", source=SOURCE)
    tab = load_table(table)
    _check(props, tab)
    if props.dtype != torch.float64:  # solved in float64: float32 lost up to 2.6e-2 in Rd (notes below)
        return result_as(adding_table_reflectance(in_float64(props), illumination, table=table, full=full), props.dtype)
    dedup = _unique_stacks(props, illumination, table, full)
    if dedup is not None:
        return dedup
    K = tab.K
    dt, dev = props.dtype, props.device
    shape = props.mua.shape[:-1]  # (*batch, L)
    N = props.n_layers
    ext = torch.broadcast_shapes(props.mua.shape, props.mus.shape, props.g.shape, props.thickness.shape)
    mua, mus = props.mua.expand(ext), props.mus.expand(ext)
    g = props.g.expand(ext)
    d = torch.where(torch.isinf(props.thickness), torch.full_like(props.thickness, BIG_THICKNESS_MM), props.thickness)
    d = d.expand(ext)
    ext_ = mua + mus
    a = torch.where(ext_ > 0, mus / torch.where(ext_ > 0, ext_, torch.ones_like(ext_)), torch.zeros_like(ext_))
    tau = ext_ * d
    R, T, Rc, Tc, E = _unique_layer_operators(tab, a.reshape(-1), tau.reshape(-1), g.reshape(-1))
    R, T = R.reshape(*ext, K, K), T.reshape(*ext, K, K)
    Rc, Tc, E = Rc.reshape(*ext, K), Tc.reshape(*ext, K), E.reshape(*ext)

    n_eff = effective_indices(props)  # (*lead, N + 2); zero-thickness layers take the index below
    r12, r21, t12, t21 = _interfaces(n_eff[..., :-1], n_eff[..., 1:], K)  # (*lead, N + 1, K, K)
    rn = fresnel.normal_incidence(n_eff[..., :-1], n_eff[..., 1:])  # (*lead, N + 1)
    up0 = torch.zeros(K, dtype=dt, device=dev)
    up0[-1] = 1.0  # the most normal cell

    def iface(j):
        return r12[..., j, :, :], r21[..., j, :, :], t12[..., j, :, :], t21[..., j, :, :]

    zero = torch.zeros(*shape, K, dtype=dt, device=dev)
    _, W, _ = stream_grid(K, dt, dev)
    if illumination == "collimated":
        specular = rn[..., 0].expand(shape)
        P = 1.0 - specular
        top_src = zero
    else:
        specular = (r12[..., 0, :, :].diagonal(dim1=-2, dim2=-1) * W).sum(-1).expand(shape)
        top_src = (t12[..., 0, :, :] @ W).expand(*shape, K)
        P = torch.zeros(shape, dtype=dt, device=dev)
    elements = [(*iface(0), zero, top_src)]
    P_in = []
    for j in range(N):
        P_in.append(P)
        elements.append(
            (
                R[..., j, :, :],
                R[..., j, :, :],
                T[..., j, :, :],
                T[..., j, :, :],
                P[..., None] * Rc[..., j, :],
                P[..., None] * Tc[..., j, :],
            )
        )
        P = P * E[..., j]
        r = rn[..., j + 1]
        elements.append((*iface(j + 1), (P * r)[..., None] * up0, zero))
        P = P * (1 - r)

    def rest():
        u, dn = add_elements(elements, zero)
        absorbed = []
        Pj = P_in + [None]
        for i in range(N):
            top, bot = 2 * i + 1, 2 * i + 2
            absorbed.append((dn[top] - u[top] + Pj[i]) - (dn[bot] - u[bot] + Pj[i] * E[..., i]))
        return dn[-1] + P, torch.stack(absorbed, -1)

    # Rd: one bottom-up sweep (nothing diffuse comes from above the stack)
    Rb = torch.zeros(*shape, K, K, dtype=dt, device=dev)
    Eb = zero
    eye = torch.eye(K, dtype=dt, device=dev)
    for Rt, Rb_, Td, Tu, Eu, Ed in reversed(elements):
        B = eye - Rb @ Rb_
        rhs = torch.cat([Rb @ Td, (Eb + (Rb @ Ed[..., None])[..., 0])[..., None]], -1)
        sol = flux_solve(B, rhs, SOURCE)  # a closed bin (clear layer under TIR) carries no flux
        Rb = Rt + Tu @ sol[..., :K]
        Eb = Eu + (Tu @ sol[..., K:])[..., 0]
    diffuse = Eb.sum(-1)
    if full:
        tt, ab = rest()
        return ReflectanceResult(diffuse, specular, tt, ab)
    return ReflectanceResult(diffuse, specular, rest=rest)
