"""Adding-doubling solution of the radiative transport equation for a layered slab (reference method).

The 1-D transport problem (azimuthally averaged, Henyey-Greenstein phase function, δ-M scaled) is solved on a
discrete set of directions by doubling each layer from an optically very thin slab and adding layers and
interfaces (van de Hulst 1980; Prahl 1995). Unlike KM and diffusion it is accurate at any albedo and any
optical thickness, up to the angular quadrature and the δ-M truncation.

Directions across index steps. Refraction conserves s = n sin θ. The directions are therefore bins in s: the
breakpoints are the distinct indices of the stack (ambient included), and each segment [b_{m−1}, b_m] gets
Gauss-Legendre nodes in t = √(b_m² − s²). In a layer of index n_j the bins with s < n_j exist, with
μ_j = √(1 − s²/n_j²); the Lambertian flux weight of a bin is W = 2 t dt / n_j², a polynomial in t, so the
hemispherical integrals are exact per segment and in the layer's own top segment μ_j = t/n_j is Gauss in μ.
In flux variables an interface is then *diagonal* (each bin keeps its s): T = 1 − R_Fresnel(μ_j), with total
internal reflection for s above the index on the other side. Bins that do not exist in a layer carry nothing.

Collimated normal incidence (s = 0) is handled exactly as an unscattered beam, attenuated by the δ-M scaled
extinction, whose first scattering feeds the bins; the source terms double and add with the matrices. The
beam's Fresnel reflection at internal index steps is re-emitted into the most normal upward bin (tiny).

Limits: collimated illumination only; the refractive indices must be the same for every stack and wavelength
of a call (they define the direction grid); cost grows with the cube of the number of bins. Energy is
conserved to rounding.

Precision: float64 throughout. Other input dtypes (float32) are solved in float64 and the results returned in the
input dtype, gradients flowing through the casts. Doubling from a thin start amplifies rounding by the number of
doublings, 2^n ≈ τ/δ, which float32 cannot carry (a plain 1 mm slab gave Rd = 18.1 and singular systems); the
reference is slow anyway, so float64 costs little against refusing float32. Each layer is doubled from its own start
δ = min(max(thin, √(τ eps/μ_min)), 1e-7) μ_min (balancing the O(δ) start error against the 2^n
rounding, at most the table generator's 1e-7), not from one start
set by the thickest layer of the batch (which put Rd outside [0, 1] on extreme stacks).

References
----------
- H. C. van de Hulst (1980), *Multiple Light Scattering*, vol. 1, ch. 5 (adding and doubling).
- S. A. Prahl (1995), "The adding-doubling method", in *Optical-Thermal Response of Laser-Irradiated Tissue*,
  Welch & van Gemert (eds.), ch. 5.
- W. J. Wiscombe (1977), J. Atmos. Sci. 34:1408 (δ-M method).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from .. import fresnel
from ..errors import SolverError, ValidationError
from ..numerics import gauss_legendre
from ._common import BIG_THICKNESS_MM, ReflectanceResult, check_props, in_float64, result_as, stack_indices

__all__ = [
    "adding_doubling_reflectance",
    "doubled_layer",
    "double_once",
    "double_each",
    "add_elements",
    "flux_solve",
    "legendre_polynomials",
]


def _grid(breaks: list[float], per_segment: int):
    """Bins in s = n sin θ: nodes s, t, Gauss weights in t, and the segment's upper breakpoint."""
    x, w = gauss_legendre(per_segment)
    s_all, t_all, tw_all, top = [], [], [], []
    lo = 0.0
    for b in breaks:
        tmax = math.sqrt(b * b - lo * lo)
        t = (x + 1) / 2 * tmax
        s_all.append(np.sqrt(np.maximum(b * b - t * t, 0.0)))
        t_all.append(t)
        tw_all.append(w / 2 * tmax)
        top.append(np.full(per_segment, b))
        lo = b
    return (np.concatenate(s_all), np.concatenate(t_all), np.concatenate(tw_all), np.concatenate(top))


def flux_solve(A: Tensor, B: Tensor, source: str = "adding_doubling") -> Tensor:
    """X = A⁻¹ B for a batch of multiple-reflection matrices A = I − M ``(*shape, K, K)`` of the adding and doubling
    steps (M a product of flux operators: non-negative, columns summing to ≤ 1), B ``(*shape, K, P)``.

    A direction bin that keeps all of its flux (M_kk = 1, so its column of M is e_k: a clear layer between two total
    internal reflections) is closed: nothing scatters into it either (reciprocity), its row of B is 0 and its flux
    is 0. Its pivot A_kk = 0 (to rounding, ≤ 64 eps) is set to 1, which gives exactly that solution and keeps the
    system regular. A batch element that is singular all the same is refused with :class:`SolverError` naming its
    indices in ``shape`` (stack, …, wavelength), never a raw LinAlgError for the whole batch.
    """
    pivots = A.diagonal(dim1=-2, dim2=-1)
    closed = pivots.abs() <= 64 * torch.finfo(A.dtype).eps
    A = A + torch.diag_embed(closed.to(A.dtype))
    X, info = torch.linalg.solve_ex(A, B)
    bad = info != 0
    if bool(bad.any()):
        raise SolverError(
            source,
            [tuple(int(i) for i in row) for row in bad.nonzero()[:5]],
            f"{int(bad.sum())} of {bad.numel()} (stack, …, wavelength) elements of shape {tuple(bad.shape)} have a "
            "singular multiple-reflection matrix",
        )
    return X


def legendre_polynomials(mu: Tensor, L: int) -> Tensor:
    """P_0 … P_{L−1} at ``mu`` → ``(..., L)``."""
    P = [torch.ones_like(mu), mu]
    for l in range(1, L - 1):
        P.append(((2 * l + 1) * mu * P[l] - l * P[l - 1]) / (l + 1))
    return torch.stack(P[:L], dim=-1)


def doubled_layer(mu: Tensor, W: Tensor, ex: Tensor, a: Tensor, tau: Tensor, g: Tensor, Lmax: int, thin: float):
    """Reflection and transmission operators of one homogeneous HG layer, by δ-M scaling and doubling.

    Parameters
    ----------
    mu : Tensor ``(K,)``
        Direction cosines of the K bins in the layer (1 where a bin does not exist).
    W : Tensor ``(K,)``
        Lambertian flux weights of the bins (Σ W = 1 over the existing bins, 0 elsewhere).
    ex : Tensor ``(K,)`` bool
        Which bins exist in the layer.
    a, tau, g : Tensor ``(*shape)``
        Single-scattering albedo, optical thickness (μa + μs)·d before δ-M scaling (finite, ≥ 0) and HG asymmetry.
    Lmax : int
        Legendre terms of the phase function; δ-M truncation f = g^Lmax.
    thin : float
        Optical thickness (over the smallest direction cosine) of the starting layer of the doubling.

    Returns
    -------
    R, T : Tensor ``(*shape, K, K)``
        Flux reflection and (ballistic + scattered) transmission matrices [dimensionless], ``[..., out, in]``.
    Rc, Tc : Tensor ``(*shape, K)``
        Diffuse flux reflected and transmitted per bin for a unit collimated normal beam entering the layer.
    E : Tensor ``(*shape)``
        The unscattered beam's transmission e^{−τ'} (δ-M scaled optical thickness τ').
    """
    dt, dev = tau.dtype, tau.device
    K = mu.shape[-1]
    wmu = W / (2 * mu)  # dμ weights
    f = g**Lmax
    ls = torch.arange(Lmax, dtype=dt, device=dev)
    chi = (g.unsqueeze(-1) ** ls - f.unsqueeze(-1)) / (1 - f).unsqueeze(-1)  # δ-M
    a_s = a * (1 - f) / (1 - a * f)
    tau = (1 - a * f) * tau  # scaled optical depth
    Pm = legendre_polynomials(mu, Lmax)  # (K, Lmax)
    P1 = legendre_polynomials(torch.ones(1, dtype=dt, device=dev), Lmax)[0]
    sign = (-1.0) ** ls
    c = (2 * ls + 1) * chi  # (..., Lmax)
    # h(μ_k → ±μ_i) = Σ c_l P_l(μ_k) P_l(±μ_i)
    h_same = torch.einsum("...l,kl,il->...ik", c, Pm, Pm)
    h_opp = torch.einsum("...l,kl,il->...ik", c * sign, Pm, Pm)
    hc_same = torch.einsum("...l,l,il->...i", c, P1, Pm)
    hc_opp = torch.einsum("...l,l,il->...i", c * sign, P1, Pm)
    # renormalise so each incident direction scatters exactly (1/2)∫h dμ' = 1 over the grid
    norm = ((h_same + h_opp) * wmu.unsqueeze(-1)).sum(-2) / 2  # (..., k)
    norm = torch.where(norm > 0, norm, torch.ones_like(norm))
    h_same, h_opp = h_same / norm.unsqueeze(-2), h_opp / norm.unsqueeze(-2)
    normc = ((hc_same + hc_opp) * wmu).sum(-1, keepdim=True) / 2
    normc = torch.where(normc > 0, normc, torch.ones_like(normc))
    hc_same, hc_opp = hc_same / normc, hc_opp / normc
    mask = (ex.unsqueeze(-1) & ex.unsqueeze(-2)).to(dt)
    # doubling count, per layer: start at optical depth ≤ thin · μ_min. (One count for the batch, set by its thickest
    # layer, doubled a thin layer from a needlessly thin start and amplified its rounding by 2^n: Rd outside [0, 1].)
    mu_min = float(mu[ex].min()) if bool(ex.any()) else 1.0
    with torch.no_grad():
        pos = tau > 0
        tau_ = torch.where(pos, tau, torch.ones_like(tau))
        start = torch.clamp(torch.sqrt(tau_ * torch.finfo(tau.dtype).eps / mu_min), min=thin, max=max(thin, 1e-7))
        start = start * mu_min
        ratio = tau_ / start
        n_d = torch.where(pos, torch.ceil(torch.log2(ratio)).clamp_min(0), torch.zeros_like(tau)).to(torch.long)
    delta = tau * torch.ldexp(torch.ones_like(tau), -n_d)
    dl = delta.unsqueeze(-1).unsqueeze(-1)
    as_ = a_s.unsqueeze(-1).unsqueeze(-1)
    muk = mu.view(1, K)
    mui = mu.view(K, 1)
    R = as_ * dl * h_opp * W.view(K, 1) / (4 * mui * muk) * mask
    T = (
        torch.diag_embed(torch.exp(-delta.unsqueeze(-1) / mu) * ex.to(dt))
        + as_ * dl * h_same * W.view(K, 1) / (4 * mui * muk) * mask
    )
    Rc = a_s.unsqueeze(-1) * delta.unsqueeze(-1) * hc_opp * W / (4 * mu) * ex.to(dt)
    Tc = a_s.unsqueeze(-1) * delta.unsqueeze(-1) * hc_same * W / (4 * mu) * ex.to(dt)
    E = torch.exp(-delta)
    return double_each(R, T, Rc, Tc, E, n_d)


def double_each(R: Tensor, T: Tensor, Rc: Tensor, Tc: Tensor, E: Tensor, n_d: Tensor):
    """Double each layer of a batch ``n_d`` ``(*shape)`` times (:func:`double_once`), stopping early where it is
    opaque (every transmission below √eps/100: further doublings change R by O(T²), below rounding)."""
    K = R.shape[-1]
    shape = torch.broadcast_shapes(R.shape[:-2], T.shape[:-2], Rc.shape[:-1], Tc.shape[:-1], E.shape, n_d.shape)
    R, T = R.expand(*shape, K, K).reshape(-1, K, K), T.expand(*shape, K, K).reshape(-1, K, K)
    Rc, Tc = Rc.expand(*shape, K).reshape(-1, K), Tc.expand(*shape, K).reshape(-1, K)
    E, n_d = E.expand(shape).reshape(-1), n_d.expand(shape).reshape(-1)
    opaque = (torch.finfo(E.dtype).eps ** 0.5) / 100
    for step in range(int(n_d.max()) if n_d.numel() else 0):
        with torch.no_grad():
            busy = (n_d > step) & ((T.amax((-2, -1)) > opaque) | (Tc.amax(-1) > opaque) | (E > opaque))
        idx = busy.nonzero().squeeze(1)
        if idx.numel() == 0:
            break
        if idx.numel() == n_d.numel():
            R, T, Rc, Tc, E = double_once(R, T, Rc, Tc, E)
            continue
        new = double_once(R[idx], T[idx], Rc[idx], Tc[idx], E[idx])
        R, T, Rc, Tc, E = (x.index_copy(0, idx, y) for x, y in zip((R, T, Rc, Tc, E), new))
    return (
        R.reshape(*shape, K, K),
        T.reshape(*shape, K, K),
        Rc.reshape(*shape, K),
        Tc.reshape(*shape, K),
        E.reshape(shape),
    )


def double_once(R: Tensor, T: Tensor, Rc: Tensor, Tc: Tensor, E: Tensor):
    """One doubling step: the operators of a layer → those of two identical layers on top of each other.

    Shapes and meaning as returned by :func:`doubled_layer` (``R``, ``T`` ``(*shape, K, K)``; ``Rc``, ``Tc``
    ``(*shape, K)``; ``E`` ``(*shape)``); the layer must be up-down symmetric (homogeneous), as every doubled layer is.
    """
    eye = torch.eye(R.shape[-1], dtype=R.dtype, device=R.device)
    X = flux_solve(eye - R @ R, eye.expand_as(R))
    u = X @ (R @ Tc.unsqueeze(-1) + E.unsqueeze(-1).unsqueeze(-1) * Rc.unsqueeze(-1))
    dn = Tc.unsqueeze(-1) + R @ u
    Rc, Tc = Rc + (T @ u)[..., 0], (T @ dn)[..., 0] + E.unsqueeze(-1) * Tc
    TX = T @ X
    R, T = R + TX @ R @ T, TX @ T
    return R, T, Rc, Tc, E * E


def add_elements(elements, zero: Tensor) -> tuple[list[Tensor], list[Tensor]]:
    """Adding over a stack of elements (layers, interfaces), top first: total up and down flux at every cut.

    Parameters
    ----------
    elements : list of tuples ``(Rt, Rb, Td, Tu, Eu, Ed)``
        Per element: reflection of light arriving from above (``Rt``) and from below (``Rb``), downward (``Td``)
        and upward (``Tu``) transmission, ``(..., K, K)`` flux matrices ``[out, in]``, and the element's own
        sources ``(..., K)``: diffuse flux it emits upward out of its top (``Eu``) and downward out of its bottom
        (``Ed``). Nothing enters from above the first or below the last element.
    zero : Tensor ``(*shape, K)``
        Zeros of the batch shape, dtype and device of the result.

    Returns
    -------
    up, down : lists of ``len(elements) + 1`` tensors ``(*shape)``
        Total diffuse flux going up and down at each cut (cut 0 above the first element) [fraction of the
        incident power]; ``up[0]`` is the diffuse reflectance.
    """
    K = zero.shape[-1]
    shape = zero.shape[:-1]
    dt, dev = zero.dtype, zero.device

    def mv(Mx, v):
        return (Mx @ v.unsqueeze(-1))[..., 0]

    eyeK = torch.eye(K, dtype=dt, device=dev)
    Ra, Ea = [torch.zeros(*shape, K, K, dtype=dt, device=dev)], [zero]
    for Rt, Rb_, Td, Tu, Eu, Ed in elements:
        A = eyeK - Ra[-1] @ Rt
        dcut = flux_solve(A, (Ea[-1] + mv(Ra[-1], Eu)).unsqueeze(-1))[..., 0]
        Ra.append(Rb_ + Td @ flux_solve(A, Ra[-1] @ Tu))
        Ea.append(Ed + mv(Td, dcut))
    Rb, Eb = [torch.zeros(*shape, K, K, dtype=dt, device=dev)], [zero]
    for Rt, Rb_, Td, Tu, Eu, Ed in reversed(elements):
        B = eyeK - Rb[-1] @ Rb_
        ucut = flux_solve(B, (Eb[-1] + mv(Rb[-1], Ed)).unsqueeze(-1))[..., 0]
        Rb.append(Rt + Tu @ flux_solve(B, Rb[-1] @ Td))
        Eb.append(Eu + mv(Tu, ucut))
    Rb, Eb = Rb[::-1], Eb[::-1]
    u, dn = [], []
    for j in range(len(elements) + 1):
        C = eyeK - Rb[j] @ Ra[j]
        uj = flux_solve(C, (Eb[j] + mv(Rb[j], Ea[j])).unsqueeze(-1))[..., 0]
        u.append(uj.sum(-1))
        dn.append((Ea[j] + mv(Ra[j], uj)).sum(-1))
    return u, dn


def _by_empty_layers(props, per_segment: int, thin: float) -> ReflectanceResult:
    """Stacks whose empty (zero-thickness) layers differ: solve each group of stacks that share the same empty
    layers on its own (the direction grid depends on which interfaces exist) and put the results back in order."""
    from dataclasses import replace

    batch = props.mua.shape[:-2]
    flat = props.reshape_batch(-1)
    full = flat.thickness.expand(flat.mua.shape) > 0  # (B, L, N)
    if not bool((full == full[:, :1]).all()):
        raise ValidationError(
            "thickness",
            "empty at some wavelengths only",
            "the same empty layers at every wavelength of a stack",
            source="adding_doubling",
        )
    patterns, inverse = torch.unique(full[:, 0], dim=0, return_inverse=True)
    B = full.shape[0]

    def take(x, idx):  # keep batch-shared (stride-0) fields shared, so the indices stay one set for the call
        x = x.expand(B, *x.shape[1:])
        return x[:1].expand(idx.numel(), *x.shape[1:]) if x.stride(0) == 0 else x[idx]

    parts = []
    for k in range(patterns.shape[0]):
        idx = (inverse == k).nonzero().squeeze(1)
        sub = replace(
            flat,
            **{f: take(getattr(flat, f), idx) for f in ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")},
        )
        parts.append((idx, adding_doubling_reflectance(sub, "collimated", per_segment, thin)))
    out = {}
    for name in ("diffuse", "specular", "transmittance", "absorbed"):
        first = getattr(parts[0][1], name)
        buf = first.new_zeros((B,) + tuple(first.shape[1:]))
        for idx, res in parts:
            buf = buf.index_copy(0, idx, getattr(res, name))
        out[name] = buf.reshape(*batch, *buf.shape[1:])
    return ReflectanceResult(**out)


def adding_doubling_reflectance(
    props, illumination: str = "collimated", per_segment: int = 8, thin: float = 1e-9
) -> ReflectanceResult:
    """Rd, specular, Tt and absorption per layer by adding-doubling (module docstring).

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)``; n, n_above, n_below must not vary over batch and wavelength.
    illumination : {"collimated"}
        Normal incidence only.
    per_segment : int
        Gauss nodes per index segment of the direction grid.
    thin : float
        Optical thickness (over the smallest direction cosine) of the starting layer of the doubling.
    """
    props = check_props(props, "adding_doubling")
    if illumination != "collimated":
        raise ValidationError("illumination", illumination, "'collimated' (adding-doubling)", source="adding_doubling")
    if props.dtype != torch.float64:  # computed in float64, returned in the input dtype (module docstring)
        return result_as(adding_doubling_reflectance(in_float64(props), illumination, per_segment, thin), props.dtype)
    n_ext, src = stack_indices(props)
    if math.prod(n_ext.shape[:-1]) != 1:
        raise ValidationError(
            "n",
            "varies over batch/wavelength",
            "the same per-layer indices for the whole call",
            source="adding_doubling",
        )
    dt, dev = props.dtype, props.device
    n_list = [float(v) for v in n_ext.reshape(-1)]
    N = props.n_layers
    if math.prod(src.shape[:-1]) != 1 and not bool((src == src.reshape(-1, N + 2)[:1]).all()):
        return _by_empty_layers(props, per_segment, thin)
    src_v = [int(v) for v in src.reshape(-1, N + 2)[0]]
    n_eff = [n_list[i] for i in src_v]
    breaks = sorted(set(n_eff))  # empty layers are no-ops: their index must not shape the grid
    s_np, t_np, tw_np, _ = _grid(breaks, per_segment)
    K = s_np.size
    s = torch.as_tensor(s_np, dtype=dt, device=dev)
    t = torch.as_tensor(t_np, dtype=dt, device=dev)
    tw = torch.as_tensor(tw_np, dtype=dt, device=dev)
    eye = torch.eye(K, dtype=dt, device=dev)
    Lmax = 2 * K
    shape = props.mua.shape[:-1]

    def exists(nv):
        return s < nv * (1 - 1e-15)

    def mu_of(nv):
        return torch.sqrt(torch.clamp(1 - (s / nv) ** 2, min=0.0))

    d = torch.where(torch.isinf(props.thickness), torch.full_like(props.thickness, BIG_THICKNESS_MM), props.thickness)
    thick_nonzero = props.thickness > 0

    layers = []
    for j in range(N):
        nj = n_eff[j + 1]
        ex = exists(nj)
        mu = torch.where(ex, mu_of(nj), torch.ones_like(s))
        W = torch.where(ex, 2 * t * tw / nj**2, torch.zeros_like(s))  # Lambertian flux weights, Σ = 1
        g = props.g[..., j]
        a = torch.where(
            props.mua[..., j] + props.mus[..., j] > 0,
            props.mus[..., j] / (props.mua[..., j] + props.mus[..., j]).clamp_min(1e-300),
            torch.zeros_like(g),
        )
        R, T, Rc, Tc, E = doubled_layer(
            mu, W, ex, a, (props.mua[..., j] + props.mus[..., j]) * d[..., j], g, Lmax, thin
        )
        zero_layer = ~thick_nonzero[..., j]
        zl = zero_layer.unsqueeze(-1).unsqueeze(-1)
        R = torch.where(zl, torch.zeros_like(R), R)
        T = torch.where(zl, eye.expand_as(T), T)
        Rc = torch.where(zero_layer.unsqueeze(-1), torch.zeros_like(Rc), Rc)
        Tc = torch.where(zero_layer.unsqueeze(-1), torch.zeros_like(Tc), Tc)
        E = torch.where(zero_layer, torch.ones_like(E), E)
        layers.append((R, T, Rc, Tc, E))

    # interfaces (diagonal in s), between effective indices
    inter = []
    for j in range(N + 1):
        n1, n2 = n_eff[j], n_eff[j + 1]
        e1, e2 = exists(n1), exists(n2)
        mu1 = torch.where(e1, mu_of(n1), torch.ones_like(s))
        mu2 = torch.where(e2, mu_of(n2), torch.ones_like(s))
        r12 = fresnel.unpolarised(mu1, torch.tensor(n1, dtype=dt), torch.tensor(n2, dtype=dt))
        r21 = fresnel.unpolarised(mu2, torch.tensor(n2, dtype=dt), torch.tensor(n1, dtype=dt))
        r12 = torch.where(e1, torch.where(e2, r12, torch.ones_like(r12)), torch.zeros_like(r12))
        r21 = torch.where(e2, torch.where(e1, r21, torch.ones_like(r21)), torch.zeros_like(r21))
        t12 = torch.where(e1 & e2, 1 - r12, torch.zeros_like(r12))
        t21 = torch.where(e1 & e2, 1 - r21, torch.zeros_like(r21))
        rn = ((n1 - n2) / (n1 + n2)) ** 2
        inter.append((torch.diag(r12), torch.diag(r21), torch.diag(t12), torch.diag(t21), rn, e1))

    # elements top→bottom with sources from the collimated beam
    zeroK = torch.zeros(*shape, K, dtype=dt, device=dev)
    specular = torch.full(shape, inter[0][4], dtype=dt, device=dev)
    P = 1.0 - specular
    elements, P_in, E_list = [], [], []
    r12, r21, t12, t21, rn, e1 = inter[0]
    elements.append((r12, r21, t12, t21, zeroK, zeroK))
    for j in range(N):
        R, T, Rc, Tc, E = layers[j]
        P_in.append(P)
        elements.append((R, R, T, T, P.unsqueeze(-1) * Rc, P.unsqueeze(-1) * Tc))
        P = P * E
        E_list.append(E)
        r12, r21, t12, t21, rn, e_above = inter[j + 1]
        up = torch.zeros(K, dtype=dt, device=dev)
        if rn > 0:  # the beam's reflection goes back up in the most normal bin of the layer above
            k0 = int(torch.argmin(torch.where(exists(n_eff[j + 1]), s, torch.full_like(s, 1e9))))
            up[k0] = 1.0
        elements.append((r12, r21, t12, t21, (P * rn).unsqueeze(-1) * up, zeroK))
        P = P * (1 - rn)

    u, dn = add_elements(elements, zeroK)
    absorbed = []
    for i in range(N):
        top, bot = 2 * i + 1, 2 * i + 2
        absorbed.append((dn[top] - u[top] + P_in[i]) - (dn[bot] - u[bot] + P_in[i] * E_list[i]))
    return ReflectanceResult(
        diffuse=u[0], specular=specular, transmittance=dn[-1] + P, absorbed=torch.stack(absorbed, dim=-1)
    )
