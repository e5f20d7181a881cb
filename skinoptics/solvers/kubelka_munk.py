"""Kubelka-Munk two-flux reflectance of a layered slab stack, with a collimated first pass.

Model
-----
Inside each layer the diffuse light is two fluxes, F⁺ going down and F⁻ going up::

    dF⁺/dz = −(K + S) F⁺ + S F⁻ + S₁ I
   −dF⁻/dz = −(K + S) F⁻ + S F⁺ + S₂ I,        dI/dz = −σ I

where I is the collimated (unscattered, normally incident) beam, σ its extinction, and S₁, S₂ the rates at which
it feeds the forward and backward diffuse fluxes (a collimated first pass). Each layer is solved in closed form
(:func:`km_layer`, :func:`km_layer_collimated`) and the layers and interfaces are combined by the adding method
with internal sources (:func:`_stack`). Every index step is an interface element whose diffuse reflectivities
are Fresnel integrals (:func:`skinoptics.fresnel.diffuse_reflectivity`) — the Saunderson correction in its
general multilayer form. The collimated beam crosses an index step with the normal-incidence Fresnel
transmittance; the part it loses there is re-emitted as diffuse light going back up (documented approximation:
that beam is not followed as collimated light).

Energy is conserved exactly: diffuse + specular + transmittance + absorbed.sum(−1) = 1 (to rounding).

K, S mappings (``mapping=``)
----------------------------
``"star"`` (default)
    K = 2 μa, S = ¾ μs' − ¼ μa (Star, Marijnissen & van Gemert 1988, from matching the diffusion
    approximation), S clipped at 0 where μa > 3 μs' (outside the validity of the mapping; documented).
``"pathlength"``
    K = 2 μa, S = μs': a diffuse (Lambertian) flux travels on average twice the layer depth and an isotropic
    scatterer sends half of it back.
``"classic"``
    K = μa, S = μs' (the naive identification, kept for comparison).
``"calibrated"``
    A seven-parameter mapping fitted to adding-doubling (see *Calibrated mapping* below).

Collimated beam (star, pathlength, classic): σ = μa + μs' (transport-corrected extinction: forward-peaked
scattering is folded back into the beam as in the δ-Eddington approximation), S₁ = S₂ = μs'/2 (the first
reduced-scattering event is isotropic). The accuracy of each mapping is measured in ``docs/accuracy.md``.

Calibrated mapping
------------------
Why. In a low-albedo layer (μa ≳ μs': a melanin-rich epidermis, a melanin lesion) most of the diffuse
reflectance is light scattered *once* or a few times, and the similarity relation behind S₂ = μs'/2 (isotropic
first reduced scattering) overstates the backward share of a forward-peaked scatterer: a Henyey-Greenstein
scatterer sends back b(g) = (1 − g)/(2g)·[(1 + g)/√(1 + g²) − 1] of μs (b(0.85) = 0.036 against (1 − g)/2 = 0.075),
and that light leaves obliquely (longer paths, more total internal reflection than a Lambertian flux). Star's
S is also clipped to 0 where μa > 3μs'. The calibrated mapping makes the backward source depend on g and on
the albedo, and K, S smooth functions of the albedo. Form (u = 1 − a = μa/(μa + μs'), a the transport albedo)::

    K  = 2 μa · [1 + θ₃ u + θ₅ u²]
    S  = μs' · θ₀ · exp(−θ₁ u − θ₆ u²)
    σ  = μa + μs'
    S₂ = ½ μs' · (1 − g)^θ₄ · exp(−θ₂ u)
    S₁ = μs' − S₂

With θ₀ = ¾, θ₁ = ⅓ and the rest 0 this is Star's mapping near a = 1 (S = ¾μs' − ¼μa + O(u²), S₁ = S₂ = μs'/2).
For θ₁, θ₂, θ₄, θ₅, θ₆ ≥ 0 and θ₃ ≥ −1: S is non-increasing and K increasing in μa (dK/dμa =
2[(1 + θ₃u(2 − u)) + θ₅u²(3 − 2u)] > 0), S₂ is non-increasing in μa and 0 < S₂ ≤ μs'/2 ≤ S₁ for g ≥ 0, so each
layer stays an energy-conserving KM layer; everything is smooth in μa, μs, g (no clip).

Fitted coefficients (:data:`CALIBRATED_PARAMS`, rounded here):
θ = (1.544, 0.8196, 0.8027, −1 (at its bound), 0.4835, 1.013, 1.177), fitted by ``python benchmarks/km_calibration_fit.py`` (L-BFGS, loss = mean squared log-ratio of Rd) on training
data from ``python benchmarks/km_calibration_data.py``: 1152 random skin-like 7-slot stacks (stratum corneum,
epidermis, papillary dermis, lesion, two blood nets, dermis: 480 with a lesion in half of them, 672 with a lesion
at a random depth of 0.005–0.25 mm; the distribution is tabulated in that script) solved by the project's
adding-doubling solver, collimated normal incidence, air above and below; 80 % fitted, 20 % held out. No
external reference (MCML dev set or published tables) enters the fit. Held-out errors are in
``docs/accuracy.md``.

Caveat: the fit optimises Rd under collimated light only. Its K, S are an effective pair for that task (θ₀ is
far from Star's ¾, compensating the reduced backward source), not a better physical K, S for diffuse light.

Validity range (the training box): per layer μs' ≈ 0.6–42 /mm, μa 0.01–35 /mm, g 0.68–0.96, thicknesses
0.002–1.7 mm, n 1.33–1.7, collimated illumination, Rd roughly 0.005–0.6. Outside it the mapping stays a
bounded, energy-conserving KM model but its accuracy is unmeasured; for diffuse illumination the collimated
terms are unused and only the K, S part of the fit applies: not calibrated for that case, use ``"star"``.

References
----------
- P. Kubelka & F. Munk (1931), Z. Tech. Phys. 12:593; P. Kubelka (1948), J. Opt. Soc. Am. 38:448.
- W. M. Star, J. P. A. Marijnissen & M. J. C. van Gemert (1988), Phys. Med. Biol. 33:437.
- J. L. Saunderson (1942), J. Opt. Soc. Am. 32:727.
- S. N. Thennadil (2008), J. Opt. Soc. Am. A 25:1480 (KM with collimated illumination).
- W. J. Wiscombe & J. H. Joseph (1977), J. Atmos. Sci. 34:1408 (δ-Eddington).
- L. G. Henyey & J. L. Greenstein (1941), Astrophys. J. 93:70 (phase function).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..errors import ValidationError
from ._common import BIG_THICKNESS_MM, ReflectanceResult, check_props, divided_exp, interface_terms

__all__ = [
    "km_coefficients",
    "km_collimated_coefficients",
    "km_layer",
    "km_layer_collimated",
    "km_layer_all",
    "km_reflectance",
    "series_depth",
    "solve_stack",
    "solve_rd",
    "transport_albedo",
    "MAPPINGS",
    "CALIBRATED_PARAMS",
]

MAPPINGS = ("star", "pathlength", "classic", "calibrated")

#: Fitted (θ₀ … θ₆) of the ``"calibrated"`` mapping (module docstring; benchmarks/km_calibration_fit.py).
CALIBRATED_PARAMS = (
    1.5440503390304898,
    0.8195869657010996,
    0.8027175873927075,
    -1.0,
    0.4835471072243859,
    1.012597482427072,
    1.1768403099220892,
)


# A tiny optical depth added to K·d keeps 0/0 away at K = 0 exactly while β = √(K(K+2S)) stays consistent
# with K and S (the exp-only identities need β² = K(K+2S) exactly). It shifts R and T by O(1e-60) (float64)
# or O(1e-20) (float32) relative, far below rounding; unlike a clamp it keeps dR/dK at K = 0.
def _k_floor(dtype: torch.dtype) -> float:
    return 1e-60 if dtype == torch.float64 else 1e-20


def transport_albedo(mua: Tensor, musp: Tensor) -> Tensor:
    """a = μs'/(μa + μs') [dimensionless]; 1 where μa = μs' = 0 (value and gradient finite, double-where)."""
    den = mua + musp
    zero = den <= 0
    den_safe = torch.where(zero, torch.ones_like(den), den)
    return torch.where(zero, torch.ones_like(den), musp / den_safe)


def _calibrated(mua: Tensor, musp: Tensor, params):
    u = 1.0 - transport_albedo(mua, musp)
    K = 2.0 * mua * (1.0 + params[3] * u + params[5] * u * u)
    return K, musp * params[0] * torch.exp(-(params[1] + params[6] * u) * u)


def km_collimated_coefficients(mua: Tensor, mus: Tensor, g: Tensor, mapping: str = "star", params=None):
    """Collimated-beam extinction σ and source rates S₁ (forward), S₂ (backward) [1/mm] (module docstring).

    Parameters
    ----------
    mua, mus : Tensor
        Absorption and scattering coefficients [1/mm].
    g : Tensor
        Anisotropy [dimensionless].
    mapping : str
        One of :data:`MAPPINGS`; only ``"calibrated"`` differs from σ = μa + μs', S₁ = S₂ = μs'/2.
    params : sequence of 7 floats or Tensor, optional
        θ of the calibrated mapping (default :data:`CALIBRATED_PARAMS`).
    """
    musp = mus * (1.0 - g)
    sigma = mua + musp
    if mapping != "calibrated":
        return sigma, 0.5 * musp, 0.5 * musp
    params = CALIBRATED_PARAMS if params is None else params
    u = 1.0 - transport_albedo(mua, musp)
    ok = g < 1.0  # (1 − g)^θ₄ with a safe base (double-where)
    one_m_g = torch.where(ok, 1.0 - g, torch.ones_like(g))
    S2 = (
        0.5
        * musp
        * torch.where(ok, torch.exp(params[4] * torch.log(one_m_g)), torch.zeros_like(g))
        * torch.exp(-params[2] * u)
    )
    return sigma, musp - S2, S2


def km_coefficients(mua: Tensor, musp: Tensor, mapping: str = "star", params=None) -> tuple[Tensor, Tensor]:
    """Kubelka-Munk absorption K and scattering S [1/mm] from μa and μs' [1/mm] (see module docstring).

    ``params``: θ of the ``"calibrated"`` mapping (default :data:`CALIBRATED_PARAMS`); ignored otherwise.
    """
    if mapping == "calibrated":
        return _calibrated(mua, musp, CALIBRATED_PARAMS if params is None else params)
    if mapping == "star":
        # Star, Marijnissen & van Gemert 1988, eq. (14)-(15)
        return 2.0 * mua, torch.clamp(0.75 * musp - 0.25 * mua, min=0.0)
    if mapping == "pathlength":
        return 2.0 * mua, musp
    if mapping == "classic":
        return mua, musp
    raise ValidationError("mapping", mapping, f"one of {MAPPINGS}", source="kubelka_munk")


def series_depth(dtype: torch.dtype) -> float:
    """Optical depth below which a KM layer is evaluated by its second-order series [dimensionless].

    The series' error is O(τ³) (≤ 2e-9 in float32, 3e-18 in float64 at this depth), below rounding; above it the
    closed forms are well conditioned. Thin layers include zero-thickness and clear (K = S = σ = 0) layers, where
    the closed forms are 0/0 and their gradients overflow in float32.
    """
    return torch.finfo(dtype).eps ** (1.0 / 3.0) / 4.0


def _layer_terms(K: Tensor, S: Tensor, d: Tensor, K2S: Tensor | None = None, sigma: Tensor | None = None):
    """Optical depths k = K d, s = S d and the mask of thin layers, with the closed-form terms x = β d
    (β = √(K(K+2S))), ρ = R∞, 1 − ρ and E = e^{−x} evaluated on safe depths where the layer is thin.

    ``K2S`` = K + 2S may be passed when it is known in closed form (S may then be negative, as in the δ-P1
    form of the diffusion solver, where K + 2S = 3 μtr/2 avoids a cancellation). A layer is thin where
    k + |s| (+ σd when ``sigma`` is given) < :func:`series_depth`; there the closed-form terms are computed from
    k = s = 1 instead (double-where: the series replaces them, and no 0/0 reaches the gradient).
    """
    k, s = K * d, S * d
    depth = k + s.abs() + (0.0 if sigma is None else sigma * d)
    thin = depth < series_depth(K.dtype)
    one = torch.ones_like(depth)
    floor = _k_floor(K.dtype)
    k_ = torch.where(thin, one, k) + floor
    s_ = torch.where(thin, one, s)
    k2s = (k_ + 2.0 * s_) if K2S is None else (torch.where(thin, 3.0 * one, K2S * d) + floor)
    x = torch.sqrt(k_ * k2s)
    den = k_ + s_ + x
    rho = s_ / den  # R∞ = S / (K + S + β)
    one_m_rho = (k_ + x) / den  # 1 − R∞ without cancellation
    E = torch.exp(-x)
    return (k, s, thin), (k_, s_, x, rho, one_m_rho, E)


def _diffuse_layer(rho: Tensor, one_m_rho: Tensor, x: Tensor, E: Tensor):
    """R, T of a symmetric KM layer from its :func:`_layer_terms`, plus 1 − E² and 1 − ρ²E² (reused by the
    collimated response)."""
    one_m_E2 = -torch.expm1(-2.0 * x)
    one_m_rhoE = one_m_rho - rho * torch.expm1(-x)  # 1 − ρE = (1 − ρ) + ρ(1 − E)
    den = one_m_rhoE * (1.0 + rho * E)  # 1 − ρ²E²
    R = rho * one_m_E2 / den
    T = E * one_m_rho * (1.0 + rho) / den
    return R, T, one_m_E2, den


def _diffuse_series(k: Tensor, s: Tensor, thin: Tensor, R: Tensor, T: Tensor):
    """R, T with thin layers replaced by the series R = s − s(k + s), T = 1 − (k + s) + k²/2 + ks + s² (+ O(τ³);
    the expansion of Kubelka's sinh/cosh solution, exact in value and first derivative at τ = 0)."""
    ks = k + s
    return torch.where(thin, s - s * ks, R), torch.where(thin, 1.0 - ks + 0.5 * k * k + k * s + s * s, T)


def km_layer(K: Tensor, S: Tensor, d: Tensor, K2S: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Diffuse reflectance and transmittance of one KM layer (symmetric), exp-only, overflow-free.

    R = R∞ (1 − E²) / (1 − R∞² E²),  T = E (1 − R∞²) / (1 − R∞² E²),  E = e^{−βd}, R∞ = S/(K + S + β),

    which is Kubelka's sinh/cosh solution R = S sinh(βd) / ((K+S) sinh(βd) + β cosh(βd)) with numerator and
    denominator multiplied by 2 e^{−βd}/(K+S+β). Exact at K → 0 (R = Sd/(1+Sd)), S → 0 (T = e^{−Kd}),
    d → 0 (R = 0, T = 1) and d → ∞ (R = R∞, T = 0). Computed in optical depths, so ``d`` may be 1e12. Optically
    thin layers (zero thickness, clear layers) use the second-order series (:func:`series_depth`), so values and
    gradients stay finite in float32.

    Parameters
    ----------
    K, S : Tensor
        KM absorption and scattering [1/mm], ≥ 0.
    d : Tensor
        Thickness [mm], finite, ≥ 0.

    Returns
    -------
    R, T : Tensor
        [dimensionless], broadcast shape.
    """
    (k, s, thin), (_, _, x, rho, one_m_rho, E) = _layer_terms(K, S, d, K2S)
    return _diffuse_series(k, s, thin, *_diffuse_layer(rho, one_m_rho, x, E)[:2])


def km_layer_collimated(
    K: Tensor, S: Tensor, sigma: Tensor, S1: Tensor, S2: Tensor, d: Tensor, K2S: Tensor | None = None
):
    """Response of one KM layer to a unit collimated beam entering at its top (no light entering otherwise).

    Solves the two-flux equations with the source terms S₁ I, S₂ I (module docstring) with F⁺(0) = 0,
    F⁻(d) = 0. The particular solution ∝ e^{−σz} is singular at σ = β; the combination below is not: it is
    written with the divided difference (e^{−σd} − e^{−βd})/(β − σ) (:func:`divided_exp`) and
    b − R∞ a = (S₂ + R∞ S₁)/(β + σ), so it is finite and smooth through σ = β, K = 0 and d = 0. Optically thin
    layers use the second-order series Rc = s₂ − (k + s + σd) s₂/2 + s s₁/2, Tcd likewise with s₁ ↔ s₂
    (:func:`series_depth`).

    Parameters
    ----------
    K, S : Tensor
        KM coefficients for diffuse light [1/mm].
    sigma : Tensor
        Extinction of the collimated beam [1/mm].
    S1, S2 : Tensor
        Rates at which the beam feeds the downward and upward diffuse fluxes [1/mm] (S₁ + S₂ ≤ σ).
    d : Tensor
        Thickness [mm], finite.

    Returns
    -------
    Rc, Tcd, Tcc : Tensor
        Diffuse light leaving the top, diffuse light leaving the bottom, collimated light leaving the bottom
        [dimensionless, per unit incident collimated power].
    """
    return km_layer_all(K, S, sigma, S1, S2, d, K2S)[2:]


def km_layer_all(K: Tensor, S: Tensor, sigma: Tensor, S1: Tensor, S2: Tensor, d: Tensor, K2S: Tensor | None = None):
    """:func:`km_layer` and :func:`km_layer_collimated` of the same layer in one pass (the shared terms — β, R∞,
    e^{−βd}, 1 − R∞²E² — are computed once): returns ``R, T, Rc, Tcd, Tcc`` [dimensionless]."""
    (k0, s0, thin), (k, s, x, rho, one_m_rho, E) = _layer_terms(K, S, d, K2S, sigma)
    R, T, one_m_E2, den = _diffuse_layer(rho, one_m_rho, x, E)
    sg0, s10, s20 = sigma * d, S1 * d, S2 * d
    eps = torch.exp(-sg0)
    half = torch.full_like(sg0, 0.5)
    sg, s1, s2 = torch.where(thin, 2.0 * half, sg0), torch.where(thin, half, s10), torch.where(thin, half, s20)
    one_m_rho2 = one_m_rho * (1.0 + rho)
    dd = divided_exp(x, sg)  # (e^{−σd} − e^{−βd}) / ((β − σ) d)
    ks = k + s
    b_num = s2 * (ks - sg) + s * s1
    a_num = s1 * (ks + sg) + s * s2
    q = s2 + rho * s1
    inv = 1.0 / ((x + sg) * den)
    Rc = (q * one_m_E2 - b_num * one_m_rho2 * E * dd) * inv
    Tcd = (a_num * one_m_rho2 * dd - rho * torch.exp(-sg) * one_m_E2 * q) * inv
    h = 0.5 * (k0 + s0 + sg0)  # second-order series of thin layers (module docstring of km_layer_collimated)
    Rc = torch.where(thin, s20 - h * s20 + 0.5 * s0 * s10, Rc)
    Tcd = torch.where(thin, s10 - h * s10 + 0.5 * s0 * s20, Tcd)
    return (*_diffuse_series(k0, s0, thin, R, T), Rc, Tcd, eps)


def _add_below(Ra_bot, Ea_down, R_top, R_bot, T_down, T_up, E_up, E_down):
    """Adding: append element e below the stack A; return (R_bot, E_down) of the combined stack."""
    inv = 1.0 / (1.0 - Ra_bot * R_top)
    d = (Ea_down + Ra_bot * E_up) * inv  # downward flux at the cut between A and e
    return R_bot + T_up * Ra_bot * T_down * inv, E_down + T_down * d


def _add_above(Rb_top, Eb_up, R_top, R_bot, T_down, T_up, E_up, E_down):
    """Adding: put element e on top of the stack B; return (R_top, E_up) of the combined stack."""
    inv = 1.0 / (1.0 - R_bot * Rb_top)
    u = (Eb_up + Rb_top * E_down) * inv  # upward flux at the cut between e and B
    return R_top + T_down * Rb_top * T_up * inv, E_up + T_up * u


def _stack(elements, ext_down):
    """Fluxes at every cut of a stack of elements (each a tuple R_top, R_bot, T_down, T_up, E_up, E_down).

    Two sweeps of the adding method with internal sources: top-down gives, at each cut, the reflectance
    from below and the emitted downward flux of everything above; bottom-up the same for everything below.
    Returns lists u, d of the upward and downward diffuse fluxes at the M + 1 cuts.
    """
    M = len(elements)
    zero = torch.zeros_like(ext_down)
    Ra, Ea = [zero], [ext_down]
    for e in elements:
        r, ed = _add_below(Ra[-1], Ea[-1], *e)
        Ra.append(r)
        Ea.append(ed)
    Rb, Eb = [zero], [zero]
    for e in reversed(elements):
        r, eu = _add_above(Rb[-1], Eb[-1], *e)
        Rb.append(r)
        Eb.append(eu)
    Rb, Eb = Rb[::-1], Eb[::-1]
    u, d = [], []
    for j in range(M + 1):
        inv = 1.0 / (1.0 - Ra[j] * Rb[j])
        u.append((Eb[j] + Rb[j] * Ea[j]) * inv)
        d.append((Ea[j] + Ra[j] * Eb[j]) * inv)
    return u, d


def _coefficients(mua: Tensor, mus: Tensor, g: Tensor, mapping: str, params, collimated: bool):
    """K, S and (collimated) σ, S₁, S₂ [1/mm] of :func:`km_coefficients` / :func:`km_collimated_coefficients`,
    with the transport albedo and μs' of the calibrated mapping computed once."""
    musp = mus * (1.0 - g)
    if mapping != "calibrated":
        K, S = km_coefficients(mua, musp, mapping, params)
        return (K, S) + ((mua + musp, 0.5 * musp, 0.5 * musp) if collimated else (None, None, None))
    th = CALIBRATED_PARAMS if params is None else params
    u = 1.0 - transport_albedo(mua, musp)
    K = 2.0 * mua * (1.0 + th[3] * u + th[5] * u * u)
    S = musp * th[0] * torch.exp(-(th[1] + th[6] * u) * u)
    if not collimated:
        return K, S, None, None, None
    ok = g < 1.0  # (1 − g)^θ₄ with a safe base (double-where)
    one_m_g = torch.where(ok, 1.0 - g, torch.ones_like(g))
    S2 = 0.5 * musp * torch.where(ok, torch.exp(th[4] * torch.log(one_m_g) - th[2] * u), torch.zeros_like(g))
    return K, S, mua + musp, musp - S2, S2


def km_reflectance(
    props, illumination: str = "collimated", mapping: str = "star", params=None, *, full: bool = False
) -> ReflectanceResult:
    """Kubelka-Munk reflectance, transmittance and absorption of a layered stack.

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)`` stack (mua, mus [1/mm], g, n, thickness [mm]; ``inf`` allowed for the last layer,
        evaluated as 1e12 mm). Zero-thickness layers are no-ops.
    illumination : {"collimated", "diffuse"}
        ``"collimated"``: a normally incident beam (dermatoscope LEDs) with a collimated first pass;
        ``"diffuse"``: Lambertian illumination from above (ambient light).
    mapping : {"star", "pathlength", "classic", "calibrated"}
        How K and S follow from μa and μs' (module docstring).
    params : sequence of 7 floats or Tensor, optional
        θ of the ``"calibrated"`` mapping (default :data:`CALIBRATED_PARAMS`; for refitting only).
    full : bool
        Solve for every output at once. Default False: Rd and the specular part come from one adding sweep
        (:func:`solve_rd`, equal to the full solve to rounding) and the transmittance and per-layer absorption
        are solved only if they are read (:class:`ReflectanceResult`).

    Returns
    -------
    ReflectanceResult
        Energy is conserved exactly (to rounding).
    """
    props = check_props(props, "kubelka_munk")
    if illumination not in ("collimated", "diffuse"):
        raise ValidationError("illumination", illumination, "'collimated' or 'diffuse'", source="kubelka_munk")
    if mapping not in MAPPINGS:
        raise ValidationError("mapping", mapping, f"one of {MAPPINGS}", source="kubelka_munk")
    th = props.thickness
    d = torch.where(torch.isinf(th), torch.full_like(th, BIG_THICKNESS_MM), th)
    collimated = illumination == "collimated"
    K, S, sigma, S1, S2 = _coefficients(props.mua, props.mus, props.g, mapping, params, collimated)
    if collimated:
        layers = km_layer_all(K, S, sigma, S1, S2, d)
    else:
        layers = km_layer(K, S, d) + (None, None, None)
    r_down, r_up, r_norm = interface_terms(props)
    specular = r_norm[..., 0] if collimated else r_down[..., 0]
    if full:
        interfaces = (r_down, r_up, 1.0 - r_down, 1.0 - r_up)
        u0, d_last, P_out, absorbed = solve_stack(layers, interfaces, r_norm if collimated else None)
        diffuse = u0 - (0.0 if collimated else specular)
        return ReflectanceResult(diffuse, specular.expand_as(diffuse), d_last + P_out, absorbed)
    diffuse = solve_rd(layers, (r_down, r_up), r_norm if collimated else None)
    grad_mode = torch.is_grad_enabled()

    def rest():
        with torch.set_grad_enabled(grad_mode):
            res = km_reflectance(props, illumination, mapping, params, full=True)
        return res.transmittance, res.absorbed

    return ReflectanceResult(diffuse, specular.expand_as(diffuse), rest=rest)


def solve_rd(layers, interfaces, r_norm=None) -> Tensor:
    """Diffuse reflectance Rd of a stack by one bottom-up adding sweep (no fluxes at the inner cuts, no
    absorption): the same Rd as :func:`solve_stack` to rounding, in about half its operations.

    Parameters
    ----------
    layers : tuple (R, T, Rc, Tcd, Tcc)
        As :func:`solve_stack` (the last three None for diffuse illumination), each ``(..., N)``.
    interfaces : tuple (r_down, r_up)
        Hemispherical reflectivities of the N + 1 interfaces for light arriving from above and from below,
        broadcastable to ``(..., N + 1)``; the transmittances are 1 − r.
    r_norm : Tensor or None
        ``(..., N + 1)`` normal-incidence reflectance of each interface (collimated light); None for diffuse
        light entering as a unit downward flux above interface 0.

    Returns
    -------
    Tensor ``(...)``
        Rd, specular excluded [dimensionless].
    """
    R, T, Rc, Tcd, Tcc = layers
    r_down, r_up = interfaces
    N = R.shape[-1]
    collimated = r_norm is not None
    if collimated:  # collimated power entering layer i and arriving at interface i + 1 (top-down products)
        P_in, P_at = [], []
        P = 1.0 - r_norm[..., 0]
        for i in range(N):
            P_in.append(P)
            P = P * Tcc[..., i]
            P_at.append(P)
            if i + 1 < N:
                P = P * (1.0 - r_norm[..., i + 1])
    Rb = r_down[..., N]  # the bottom interface on top of nothing
    Eb = P_at[N - 1] * r_norm[..., N] if collimated else None
    for i in range(N - 1, -1, -1):
        Ri, Ti = R[..., i], T[..., i]  # layer i (symmetric) on top of the stack below
        inv = 1.0 / (1.0 - Ri * Rb)
        if collimated:
            Eb = P_in[i] * Rc[..., i] + Ti * (Eb + Rb * P_in[i] * Tcd[..., i]) * inv
        Rb = Ri + Ti * Rb * Ti * inv
        rd, ru = r_down[..., i], r_up[..., i]  # interface i on top
        inv = 1.0 / (1.0 - ru * Rb)
        t_up = 1.0 - ru
        if collimated:
            Eb = t_up * Eb * inv + (P_at[i - 1] * r_norm[..., i] if i > 0 else 0.0)
        Rb = rd + (1.0 - rd) * Rb * t_up * inv
    return Eb if collimated else Rb - r_down[..., 0]


def solve_stack(layers, interfaces, r_norm=None):
    """Combine layers and interfaces by adding with internal sources.

    Parameters
    ----------
    layers : tuple (R, T, Rc, Tcd, Tcc)
        Symmetric layer reflectance/transmittance and collimated response, each ``(..., N)``; the last three
        are None for diffuse illumination.
    interfaces : tuple (R_top, R_bot, T_down, T_up)
        The N + 1 interface elements, each broadcastable to ``(..., N + 1)`` (index 0 on top of layer 1).
    r_norm : Tensor or None
        ``(..., N + 1)`` collimated (normal-incidence) reflectance of each interface; None for diffuse light,
        which then enters as a unit downward flux above interface 0. Collimated light enters layer 1 with
        power 1 − r_norm[0]; the part reflected at interface j ≥ 1 is re-emitted as upward diffuse light there.

    Returns
    -------
    u0, d_last, P_out, absorbed
        Upward diffuse flux above the stack, downward diffuse flux below it, collimated power leaving the
        bottom ``(...)``, absorbed power per layer ``(..., N)``.
    """
    R, T, Rc, Tcd, Tcc = layers
    collimated = r_norm is not None
    N = R.shape[-1]
    shape = torch.broadcast_shapes(
        R.shape[:-1], *(x.shape[:-1] for x in interfaces), *(() if r_norm is None else (r_norm.shape[:-1],))
    )
    R_top, R_bot, T_down, T_up = (x.expand(*shape, N + 1) for x in interfaces)
    R, T = R.expand(*shape, N), T.expand(*shape, N)
    zero = torch.zeros(shape, dtype=R.dtype, device=R.device)
    if collimated:
        r_norm = r_norm.expand(*shape, N + 1)
        Rc, Tcd, Tcc = (x.expand(*shape, N) for x in (Rc, Tcd, Tcc))
        P = 1.0 - r_norm[..., 0]
    else:
        P = zero
    elements = [(R_top[..., 0], R_bot[..., 0], T_down[..., 0], T_up[..., 0], zero, zero)]
    P_in = []
    for i in range(N):
        Ri, Ti = R[..., i], T[..., i]
        P_in.append(P)
        if collimated:
            elements.append((Ri, Ri, Ti, Ti, P * Rc[..., i], P * Tcd[..., i]))
            P = P * Tcc[..., i]
            rn = r_norm[..., i + 1]
            elements.append((R_top[..., i + 1], R_bot[..., i + 1], T_down[..., i + 1], T_up[..., i + 1], P * rn, zero))
            P = P * (1.0 - rn)
        else:
            elements.append((Ri, Ri, Ti, Ti, zero, zero))
            elements.append((R_top[..., i + 1], R_bot[..., i + 1], T_down[..., i + 1], T_up[..., i + 1], zero, zero))
    u, dn = _stack(elements, zero if collimated else torch.ones_like(zero))
    absorbed = []
    for i in range(N):
        top, bot = 2 * i + 1, 2 * i + 2  # cuts above and below layer i
        c_in = P_in[i]
        c_out = c_in * Tcc[..., i] if collimated else zero
        absorbed.append((dn[top] - u[top] + c_in) - (dn[bot] - u[bot] + c_out))
    return u[0], dn[-1], P, torch.stack(absorbed, dim=-1)
