"""Diffusion theory for layered skin: the Farrell dipole and a layered δ-P1 solver in Hankel space.

Semi-infinite dipole
--------------------
:func:`dipole_total_reflectance` and :func:`dipole_radial_profile` are Farrell, Patterson & Wilson (1992),
with the boundary factor A = (1 + R_eff)/(1 − R_eff) from the Fresnel integrals (Haskell et al. 1994, via
:func:`boundary_factor`). They are the textbook reference (single homogeneous layer only).

Layered δ-P1 (method "diffusion")
---------------------------------
Each layer is δ-Eddington scaled (Joseph, Wiscombe & Weinman 1976): f = g², μs* = μs(1 − g²), g* = g/(1 + g),
μt* = μa + μs*, μtr = μa + μs(1 − g), D = 1/(3 μtr). The unscattered (collimated) beam is exact,
E(z) ∝ exp(−∫μt*), and feeds the diffuse fluence φ (the δ-P1 model of Carp, Prahl & Venugopalan 2004).
After a Hankel transform in ρ (radial frequency k) the P1 equations of one layer are::

    dF/dz + (μa + D k²) φ = μs* E,        dφ/dz = −F/D + 3 g* μs* E.

In the partial currents j± = φ/4 ± F/2 these are *exactly* a two-flux (Kubelka-Munk) system with
K = 2(μa + D k²), S = 3μtr/4 − (μa + D k²) (so at k = 0, Star's K, S), β = √(3 μtr (μa + D k²)) and the
collimated sources S₁,₂ = (μs*/2)(1 ± 3g*/2), σ = μt*. The layers are therefore solved with the overflow-free
closed forms of :mod:`skinoptics.solvers.kubelka_munk` and combined by the same adding method:

- boundary to the outside: the partial-current condition φ = ∓2A F, i.e. an interface element with internal
  reflectance R_eff and escape 1 − R_eff (Haskell et al. 1994). Rd = j₋(0)(1 − R_eff) equals Haskell's
  (1 − R_φ)/4 φ − (1 − R_j)/2 F exactly, so the model conserves energy;
- index steps inside the stack (``interface=``): by default the partial currents are coupled by the
  hemispherical Fresnel reflectivities (as in the KM solver; all reflectances ≥ 0, so Rd stays in [0, 1]);
  ``"aronson"`` imposes φ/n² and F continuous (Aronson 1995), reflectances ±(1 − c)/(1 + c),
  c = n_below²/n_above², which can push Rd below 0 under strongly absorbing layers;
- where μa > 3μs' the P1 scattering term S = ¾μtr − μa would be negative; it is clipped (see
  :func:`dp1_coefficients`);
- collimated light crosses each index step with the normal-incidence Fresnel transmittance; the reflected part
  is re-emitted as upward diffuse light (as in the KM solver).

k = 0 gives the total reflectance, transmittance and absorption per layer; the radial profile Rd(ρ) is the
inverse Hankel transform (1/2π)∫ Rd(k) J₀(kρ) k dk by composite Gauss-Legendre quadrature. This replaces the
Donner & Jensen (2005) multipole: it solves the same layered diffusion problem in frequency space exactly
(Liemert & Kienle 2010 do it with the transfer-matrix form), with no image-source truncation, and its thin-layer
behaviour is better because the collimated beam is not replaced by a point source at one mean free path.
Energy: diffuse + specular + transmittance + absorbed.sum(−1) = 1 to rounding.

References
----------
- T. J. Farrell, M. S. Patterson & B. Wilson (1992), Med. Phys. 19:879.
- R. C. Haskell, L. O. Svaasand, T.-T. Tsay et al. (1994), J. Opt. Soc. Am. A 11:2727.
- J. H. Joseph, W. J. Wiscombe & J. A. Weinman (1976), J. Atmos. Sci. 33:2452 (δ-Eddington).
- S. A. Carp, S. A. Prahl & V. Venugopalan (2004), J. Biomed. Opt. 9:632 (δ-P1).
- R. Aronson (1995), J. Opt. Soc. Am. A 12:2532 (boundary conditions at index steps).
- C. Donner & H. W. Jensen (2005), ACM Trans. Graph. 24:1032.
- A. Liemert & A. Kienle (2010), J. Biomed. Opt. 15:025003 (N-layered diffusion, frequency domain).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from .. import fresnel
from ..errors import ShapeError, ValidationError
from ..numerics import gauss_legendre
from ..tissue.properties import OpticalProperties
from ._common import (
    BIG_THICKNESS_MM,
    ReflectanceResult,
    check_props,
    interface_terms,
    pair_values,
    stack_indices,
)
from .kubelka_munk import km_layer, km_layer_collimated, solve_stack

__all__ = [
    "reflection_moment_j",
    "boundary_factor",
    "dipole_parameters",
    "dipole_total_reflectance",
    "dipole_radial_profile",
    "dp1_coefficients",
    "diffusion_reflectance",
    "diffusion_radial_profile",
    "diffusion_radial_binned",
    "hankel_grid",
]


def reflection_moment_j(n1, n2, order: int = 64) -> Tensor:
    """R_j = ∫₀¹ 3μ² R(μ) dμ, the flux-weighted Fresnel moment for light going from n1 into n2.

    Split at the critical cosine μc like :func:`skinoptics.fresnel.diffuse_reflectivity`: the TIR part gives
    μc³ exactly and Gauss-Legendre integrates [μc, 1] (Haskell et al. 1994, eq. 2.7; Prahl 1988, eq. B.27).
    """
    n1, n2 = torch.broadcast_tensors(torch.as_tensor(n1), torch.as_tensor(n2))
    mu_c = fresnel.critical_cosine(n1, n2)
    x, w = gauss_legendre(order)
    x = torch.as_tensor(x, dtype=n1.dtype, device=n1.device)
    w = torch.as_tensor(w, dtype=n1.dtype, device=n1.device)
    lo = mu_c.unsqueeze(-1)
    half = (1.0 - lo) / 2.0
    mu = lo + half * (x + 1.0)
    r = fresnel.unpolarised(mu, n1.unsqueeze(-1), n2.unsqueeze(-1))
    return mu_c**3 + (half * (w * r * 3.0 * mu * mu)).sum(-1)


def boundary_factor(n_inside, n_outside) -> tuple[Tensor, Tensor]:
    """Effective internal reflectance R_eff and A = (1 + R_eff)/(1 − R_eff) of a diffusing medium's boundary.

    R_eff = (R_φ + R_j)/(2 − R_φ + R_j) with R_φ = ∫ 2μ R dμ and R_j = ∫ 3μ² R dμ (Haskell et al. 1994,
    eq. 2.9), both from the Fresnel equations for light inside (n_inside) hitting the boundary.
    """
    r_phi = fresnel.diffuse_reflectivity(
        *torch.broadcast_tensors(torch.as_tensor(n_inside), torch.as_tensor(n_outside))
    )
    r_j = reflection_moment_j(n_inside, n_outside)
    r_eff = (r_phi + r_j) / (2.0 - r_phi + r_j)
    return r_eff, (1.0 + r_eff) / (1.0 - r_eff)


# --------------------------------------------------------------------------- the dipole (Farrell 1992)
def dipole_parameters(mua: Tensor, musp: Tensor, n_rel, n_outside=1.0) -> dict:
    """The extrapolated-boundary dipole of a semi-infinite medium (Farrell, Patterson & Wilson 1992).

    The one dipole of the package: :func:`dipole_total_reflectance`, :func:`dipole_radial_profile` and the lateral
    kernel (:mod:`skinoptics.imaging.lateral`, which takes :func:`boundary_factor` from here) use these terms.

    Parameters
    ----------
    mua, musp : Tensor
        Absorption and reduced scattering [1/mm] (μa + μs' > 0), any shape.
    n_rel : Tensor or float
        Refractive index of the medium (relative to ``n_outside``).
    n_outside : Tensor or float
        Refractive index of the medium above (default 1).

    Returns
    -------
    dict
        ``albedo`` a' = μs'/(μa + μs'), ``D`` = 1/(3(μa + μs')) [mm], ``mueff`` = √(μa/D) [1/mm],
        ``z0`` = 1/(μa + μs') [mm] (depth of the isotropic source), ``A`` (:func:`boundary_factor`),
        ``zb`` = 2AD [mm] (extrapolated boundary; the image source sits at −(z0 + 2 zb)).
    """
    n_rel = torch.as_tensor(n_rel, dtype=mua.dtype, device=mua.device)
    n_out = torch.as_tensor(n_outside, dtype=mua.dtype, device=mua.device)
    _, A = boundary_factor(n_rel, n_out * torch.ones_like(n_rel))
    mutp = mua + musp
    D = 1.0 / (3.0 * mutp)
    return dict(albedo=musp / mutp, D=D, mueff=torch.sqrt(mua / D), z0=1.0 / mutp, A=A, zb=2.0 * A * D)


def dipole_total_reflectance(mua: Tensor, musp: Tensor, n_rel) -> Tensor:
    """Total diffuse reflectance of a semi-infinite medium, Farrell, Patterson & Wilson (1992) eq. (25).

    Rd = (a'/2) e^{−√(3(1−a'))} (1 + e^{−(4/3) A √(3(1−a'))}), a' = μs'/(μa + μs'), A from
    :func:`boundary_factor` (medium index n_rel relative to the outside).

    Parameters
    ----------
    mua, musp : Tensor
        Absorption and reduced scattering [1/mm] (μa + μs' > 0).
    n_rel : Tensor or float
        Refractive index of the medium relative to the outside.
    """
    dp = dipole_parameters(mua, musp, n_rel)
    a = dp["albedo"]
    root = torch.sqrt(3.0 * (1.0 - a))
    return 0.5 * a * torch.exp(-root) * (1.0 + torch.exp(-4.0 / 3.0 * dp["A"] * root))


def dipole_radial_profile(mua: Tensor, musp: Tensor, n_rel, rho_mm: Tensor) -> Tensor:
    """Radial diffuse reflectance [1/mm²] of a semi-infinite medium, Farrell et al. (1992) eq. (21).

    R(ρ) = (a'/4π) [z0 (μeff + 1/r1) e^{−μeff r1}/r1² + (z0 + 2zb)(μeff + 1/r2) e^{−μeff r2}/r2²], with
    the terms of :func:`dipole_parameters` and r1,2 the distances [mm] to the source and its image.
    ``mua``, ``musp`` broadcast against ``rho_mm[..., None]``-style trailing radial axis.
    """
    dp = dipole_parameters(mua, musp, n_rel)
    mueff_, z0_, zb_, a_ = (dp[k].unsqueeze(-1) for k in ("mueff", "z0", "zb", "albedo"))
    r1 = torch.sqrt(z0_**2 + rho_mm**2)
    r2 = torch.sqrt((z0_ + 2 * zb_) ** 2 + rho_mm**2)
    t1 = z0_ * (mueff_ + 1 / r1) * torch.exp(-mueff_ * r1) / r1**2
    t2 = (z0_ + 2 * zb_) * (mueff_ + 1 / r2) * torch.exp(-mueff_ * r2) / r2**2
    return a_ / (4 * math.pi) * (t1 + t2)


# --------------------------------------------------------------------------- layered δ-P1
def dp1_coefficients(mua: Tensor, mus: Tensor, g: Tensor, k2: Tensor | float = 0.0):
    """Two-flux coefficients of the δ-P1 equations of a layer at squared radial frequency k² [1/mm²].

    Returns K, S, K + 2S [1/mm] (diffuse part), σ = μt* and the collimated sources S₁, S₂ [1/mm] (module
    docstring). A layer with μtr = 0 (vacuum) has D = ∞; it is treated as laterally non-spreading (D k² := 0).

    Where μa > 3μs' the P1 value S = ¾μtr − μa would be negative (a negative "reflectance" for diffuse light:
    P1 is invalid there); the μa part of S is then clipped so that S = −D k², i.e. at k = 0 the layer is a
    pure absorber for diffuse light with K = 2μa (Star's KM mapping with its clip). The collimated sources are
    unchanged.
    """
    mus_star = mus * (1.0 - g * g)
    g_star = g / (1.0 + g)
    mut_star = mua + mus_star
    mutr = mua + mus * (1.0 - g)
    pos = mutr > 0
    D = 1.0 / (3.0 * torch.where(pos, mutr, torch.ones_like(mutr)))
    m = mua + torch.where(pos, D, torch.zeros_like(D)) * k2
    Dk2 = m - mua
    K = 2.0 * m
    s0 = 0.75 * mutr - mua
    s0 = torch.where(s0 > 0, s0, torch.zeros_like(s0))
    S = s0 - Dk2
    K2S = 2.0 * (mua + s0)  # = 1.5 μtr where the clip is inactive
    S1 = 0.5 * mus_star * (1.0 + 1.5 * g_star)
    S2 = 0.5 * mus_star * (1.0 - 1.5 * g_star)
    return K, S, K2S, mut_star, S1, S2


INTERFACES = ("fresnel", "aronson")


def _interfaces(props: OpticalProperties, interface: str = "fresnel"):
    """Interface elements of the δ-P1 stack and the collimated Fresnel terms (all ``(*batch, L, N + 1)``).

    Internal index steps: ``"fresnel"`` (default) couples the partial currents with the hemispherical Fresnel
    reflectivities, like the KM solver (positive reflectances; in equilibrium it obeys the n² law of
    radiance); ``"aronson"`` imposes φ/n² and F continuous (Aronson 1995), whose partial-current
    reflectances ±(1 − c)/(1 + c) are negative on one side and can drive Rd below 0 under a strongly
    absorbing layer.
    """
    n_ext, src = stack_indices(props)
    a, b = src[..., :-1], src[..., 1:]
    r_down, r_up, r_norm = interface_terms(props)
    if interface == "fresnel":
        R_top, R_bot = r_down, r_up
        T_down, T_up = 1.0 - R_top, 1.0 - R_bot
    elif interface == "aronson":
        c = pair_values(lambda x, y: (y / x) ** 2, n_ext, a, b)
        R_top = (1.0 - c) / (1.0 + c)
        R_bot = -R_top
        T_down = 2.0 * c / (1.0 + c)
        T_up = 2.0 / (1.0 + c)
    else:
        raise ValidationError("interface", interface, f"one of {INTERFACES}", source="diffusion")
    # the two boundaries with the outside: partial-current condition with Haskell's R_eff (inside -> outside)
    reff = lambda x, y: boundary_factor(x, y)[0]  # noqa: E731
    reff_top = pair_values(reff, n_ext, src[..., 1:2], src[..., 0:1])
    reff_bot = pair_values(reff, n_ext, src[..., -2:-1], src[..., -1:])
    r_ext = r_down[..., :1]
    shape = torch.broadcast_shapes(R_top.shape, reff_top.shape[:-1] + R_top.shape[-1:])
    ex = lambda x: x.expand(*shape[:-1], x.shape[-1])  # noqa: E731
    R_top = torch.cat([ex(r_ext), ex(R_top[..., 1:-1]), ex(reff_bot)], dim=-1)
    T_down = torch.cat([ex(1.0 - r_ext), ex(T_down[..., 1:-1]), ex(1.0 - reff_bot)], dim=-1)
    R_bot = torch.cat([ex(reff_top), ex(R_bot[..., 1:-1]), ex(torch.zeros_like(reff_bot))], dim=-1)
    T_up = torch.cat([ex(1.0 - reff_top), ex(T_up[..., 1:-1]), ex(torch.ones_like(reff_bot))], dim=-1)
    return (R_top, R_bot, T_down, T_up), r_norm, r_ext[..., 0]


def _thickness(props) -> Tensor:
    return torch.where(
        torch.isinf(props.thickness), torch.full_like(props.thickness, BIG_THICKNESS_MM), props.thickness
    )


def _solve(props, k2, collimated: bool, interface: str = "fresnel"):
    """Solve the stack at squared frequencies ``k2`` (broadcast as an extra axis before N, or scalar 0)."""
    mua, mus, g, d = props.mua, props.mus, props.g, _thickness(props)
    interfaces, r_norm, r_ext = _interfaces(props, interface)
    if isinstance(k2, Tensor):
        mua, mus, g, d = (x.unsqueeze(-2) for x in (mua, mus, g, d))
        interfaces = tuple(x.unsqueeze(-2) for x in interfaces)
        r_norm = r_norm.unsqueeze(-2)
        r_ext = r_ext.unsqueeze(-1)
        k2 = k2.unsqueeze(-1)
    K, S, K2S, sigma, S1, S2 = dp1_coefficients(mua, mus, g, k2)
    R, T = km_layer(K, S, d, K2S)
    if collimated:
        Rc, Tcd, Tcc = km_layer_collimated(K, S, sigma, S1, S2, d, K2S)
        layers = (R, T, Rc, Tcd, Tcc)
    else:
        layers = (R, T, None, None, None)
    u0, d_last, P_out, absorbed = solve_stack(layers, interfaces, r_norm if collimated else None)
    specular = r_norm[..., 0] if collimated else r_ext
    return u0, d_last, P_out, absorbed, specular


def diffusion_reflectance(props, illumination: str = "collimated", interface: str = "fresnel") -> ReflectanceResult:
    """Layered δ-P1 diffusion: reflectance, transmittance and absorption of a stack (module docstring).

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)`` stack; ``inf`` thickness allowed for the last layer (evaluated as 1e12 mm).
    illumination : {"collimated", "diffuse"}
        Normally incident beam, or Lambertian light entering through the top boundary.
    interface : {"fresnel", "aronson"}
        Coupling at internal index steps (see :func:`_interfaces`).

    Returns
    -------
    ReflectanceResult
        Energy is conserved to rounding.
    """
    props = check_props(props, "diffusion")
    if illumination not in ("collimated", "diffuse"):
        raise ValidationError("illumination", illumination, "'collimated' or 'diffuse'", source="diffusion")
    collimated = illumination == "collimated"
    u0, d_last, P_out, absorbed, specular = _solve(props, 0.0, collimated, interface)
    diffuse = u0 if collimated else u0 - specular
    return ReflectanceResult(
        diffuse=diffuse, specular=specular.expand_as(diffuse), transmittance=d_last + P_out, absorbed=absorbed
    )


def hankel_grid(k_max: float, panel: float, order: int = 8, *, dtype=torch.float64, device=None):
    """Composite Gauss-Legendre nodes and weights on [0, k_max] [1/mm] with panels of width ≤ ``panel``."""
    n_panels = max(1, int(math.ceil(k_max / panel)))
    x, w = gauss_legendre(order)
    edges = np.linspace(0.0, k_max, n_panels + 1)
    half = np.diff(edges)[:, None] / 2
    mid = (edges[:-1, None] + edges[1:, None]) / 2
    k = (mid + half * x[None, :]).ravel()
    wk = (half * w[None, :]).ravel()
    return torch.as_tensor(k, dtype=dtype, device=device), torch.as_tensor(wk, dtype=dtype, device=device)


def _spectrum(props, k: Tensor, chunk: int):
    """Rd(k) ``(*batch, L, K)`` for a normally incident pencil beam, in chunks of ``chunk`` frequencies."""
    out = []
    for i in range(0, k.shape[0], chunk):
        kk = k[i : i + chunk]
        out.append(_solve(props, kk * kk, True)[0])
    return torch.cat(out, dim=-1)


# Scale [1/mm] of the functions whose Hankel transforms are subtracted from Rd(k) (see _tail_terms).
_C_TAIL = 1.0


def _tail_terms(props, k_max: float):
    """Asymptotic tail of Rd(k) ≈ a/k + b/k² at large k (fitted at k_max and 2 k_max), as a, b ``(*batch, L)``.

    The inverse Hankel transform converges slowly because Rd(k) ~ a/k (the flux source term of δ-P1 next to
    the surface). We subtract a/√(k² + c²) + b/(k² + c²), whose transforms are known exactly,
    (1/2π)∫ J₀(kρ) k/√(k²+c²) dk = e^{−cρ}/(2πρ) and (1/2π)∫ J₀(kρ) k/(k²+c²) dk = K₀(cρ)/(2π), and integrate
    only the O(1/k³) remainder numerically.
    """
    kk = torch.tensor([k_max, 2.0 * k_max], dtype=props.dtype, device=props.device)
    f = _solve(props, kk * kk, True)[0]
    fa, fb = f[..., 0] * kk[0], f[..., 1] * kk[1]  # k Rd(k) = a + b/k
    b = (fa - fb) / (1.0 / kk[0] - 1.0 / kk[1])
    a = fb - b / kk[1]
    return a, b


def _default_grid(props, rho_max: float, k_max: float | None, panel: float | None):
    if k_max is None:
        k_max = 200.0
    if panel is None:
        panel = min(math.pi / max(rho_max, 1e-3), 2.0)
    return k_max, hankel_grid(k_max, panel, dtype=props.dtype, device=props.device)


def _remainder(props, k, k_max, chunk):
    spec = _spectrum(props, k, chunk)  # (*batch, L, K)
    a, b = _tail_terms(props, k_max)
    c = _C_TAIL
    spec = spec - a.unsqueeze(-1) / torch.sqrt(k * k + c * c) - b.unsqueeze(-1) / (k * k + c * c)
    return spec, a, b


def diffusion_radial_profile(
    props, rho_mm, *, k_max: float | None = None, panel: float | None = None, chunk: int = 512
) -> Tensor:
    """Radially resolved diffuse reflectance Rd(ρ) [1/mm²] of a layered stack for a normal pencil beam.

    Rd(ρ) = (1/2π) ∫₀^∞ Rd(k) J₀(kρ) k dk, with Rd(k) the δ-P1 stack response at radial frequency k; the
    a/k + b/k² tail is transformed exactly and the remainder by Gauss-Legendre on [0, k_max].

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)`` stack.
    rho_mm : Tensor
        ``(R,)`` radii [mm], > 0 (Rd diverges like 1/ρ at ρ = 0).
    k_max : float, optional
        Upper frequency of the numerical part [1/mm] (default 200/mm).
    panel : float, optional
        Quadrature panel width [1/mm] (default π/ρ_max, capped at 2/mm).
    chunk : int
        Frequencies solved at once (memory bound).

    Returns
    -------
    Tensor
        ``(*batch, L, R)`` [1/mm²].
    """
    props = check_props(props, "diffusion_radial_profile")
    rho = torch.as_tensor(rho_mm, dtype=props.dtype, device=props.device)
    if rho.dim() != 1:
        raise ShapeError(f"diffusion_radial_profile: rho_mm must be (R,); got {tuple(rho.shape)}")
    if not bool((rho > 0).all()):
        raise ValidationError("rho_mm", float(rho.min()), "(0, inf) mm", source="diffusion_radial_profile")
    k_max, (k, w) = _default_grid(props, float(rho.max()), k_max, panel)
    spec, a, b = _remainder(props, k, k_max, chunk)
    kern = torch.special.bessel_j0(k[:, None] * rho[None, :]) * (w * k)[:, None] / (2 * math.pi)  # (K, R)
    c = _C_TAIL
    tail = (
        a.unsqueeze(-1) * torch.exp(-c * rho) / rho + b.unsqueeze(-1) * torch.special.modified_bessel_k0(c * rho)
    ) / (2 * math.pi)
    return spec @ kern + tail


def diffusion_radial_binned(
    props, edges_mm, *, k_max: float | None = None, panel: float | None = None, chunk: int = 512
) -> Tensor:
    """Rd averaged over annuli [ρ_i, ρ_{i+1}) [1/mm²], as Monte Carlo codes (MCML) score it.

    Uses ∫ J₀(kρ) ρ dρ = ρ J₁(kρ)/k, so the annulus average of the Hankel integral is exact in ρ; the tail
    terms of :func:`diffusion_radial_profile` are averaged in closed form.

    Parameters
    ----------
    edges_mm : Tensor
        ``(R + 1,)`` increasing bin edges [mm], first ≥ 0.

    Returns
    -------
    Tensor
        ``(*batch, L, R)`` [1/mm²].
    """
    props = check_props(props, "diffusion_radial_binned")
    e = torch.as_tensor(edges_mm, dtype=props.dtype, device=props.device)
    if e.dim() != 1 or e.shape[0] < 2 or not bool((e[1:] > e[:-1]).all()) or float(e[0]) < 0:
        raise ValidationError(
            "edges_mm", tuple(e.shape), "increasing (R + 1,) edges ≥ 0 mm", source="diffusion_radial_binned"
        )
    k_max, (k, w) = _default_grid(props, float(e.max()), k_max, panel)
    spec, a, b = _remainder(props, k, k_max, chunk)
    kr = k[:, None] * e[None, :]
    prim = e[None, :] * torch.special.bessel_j1(kr) / k[:, None]  # ∫_0^ρ J0(kρ') ρ' dρ'
    area = (e[1:] ** 2 - e[:-1] ** 2) / 2.0
    kern = (prim[:, 1:] - prim[:, :-1]) / area[None, :] * (w * k)[:, None] / (2 * math.pi)
    c = _C_TAIL
    # ∫ e^{-cρ}/ρ ρ dρ = −e^{−cρ}/c ;  ∫ K0(cρ) ρ dρ = −ρ K1(cρ)/c, with ρ K1(cρ) → 1/c at ρ = 0
    p_exp = -torch.exp(-c * e) / c
    e_safe = torch.where(e > 0, e, torch.ones_like(e))
    rk1 = torch.where(e > 0, e_safe * torch.special.modified_bessel_k1(c * e_safe), torch.full_like(e, 1.0 / c))
    p_k0 = -rk1 / c
    tail = (
        (a.unsqueeze(-1) * (p_exp[1:] - p_exp[:-1]) + b.unsqueeze(-1) * (p_k0[1:] - p_k0[:-1])) / area / (2 * math.pi)
    )
    return spec @ kern + tail
