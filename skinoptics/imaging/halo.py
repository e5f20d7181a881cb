"""The side-wall (halo) term of lateral light transport (:mod:`skinoptics.imaging.lateral`, item 7).

**Side walls: the dark halo** (issue 14; ``halo=True``, the default; :class:`WallModel`). Items 1–6 conserve
   the lesion contrast (Σ K = 1), so the skin around an absorbing lesion keeps its 1-D reflectance. In Monte Carlo
   it does not: light that enters beside the lesion and travels below its top depth is absorbed through its side
   walls, a dark ring just outside the edge (2–8 % of the skin Rd at 529–700 nm for the validation lesion).

   *Derivation* (diffusion, extrapolated boundary, the homogenised tissue; reciprocity as in item 1). Let
   u(x, Z) be the probability that light at (x, Z) reaches the lesion before it escapes, weighted by the chance
   e^{−μ_eff (Z_hit − h)} it would have escaped from its hit depth without the lesion (a first-passage
   decomposition: R_bg − R is, per photon path, "hit the lesion" × "would have come back"; the 1-D contrast ΔR
   counts hits on the top face at depth h only, weight 1). Z is the depth below the extrapolated surface (u = 0
   there), h = z + z_b the lesion top, T its thickness; u obeys ∇²u = μ_eff² u. The slab between the surface and
   the plane Z = h is what the top kernel K of items 2–3 describes: by Green's reciprocity K is the Poisson kernel
   of that slab, so u at the surface source is K ∗ u(·, h) exactly, and the image is
   R = R_bg + K ∗ [ΔR + (1 − m) · W · ΔR_local], with m the lesion columns and W = u(·, h) outside them. Items 1–6
   take W = 0. Here W is the *exact straight-wall solution*, generalised to any mask:

   - straight wall (a half-plane lesion; the problem is 2-D in the distance d to the wall and Z). Fourier sine
     transform in Z of the wall data f(Z) on the plane d = 0 — f = Z/h on the gap (0, h) above the lesion (the
     slab's own 1-D trace), e^{−μ_eff (Z − h)} on the wall (h, h + T), ½ e^{−μ_eff T} below the lesion (half of
     its bottom corner's value: that region is bounded by the lesion on one side only) — gives
     W(d) = ∫_0^∞ A(κ) sin(κh) e^{−d √(μ_eff² + κ²)} dκ;
   - any mask: W = min(1, 2 G ∗ m), with G radially symmetric and its line marginal −W′(d)/2, so that 2 G ∗ m
     is W for a straight edge (a half-plane holds G mass ½ at the edge). By the Fourier slice theorem G's 2-D
     transfer function is the 1-D transform of −W′/2, which is closed form (the κ-integrals are elementary):
     T(k) = ramp + e(h) − e^{−μ_eff T} [e(h + T) − ½ s(h + T)], q = √(μ_eff² + k²),
     F(b) = 1 − (k²/q²)(1 − e^{−q b}), s(σ) = ½ [F(h + σ) − F(σ − h)],
     e(σ) = (μ_eff/2q)(e^{−q(σ−h)} − e^{−q(σ+h)}) + ½ (e^{−q(σ+h)} − e^{−q(σ−h)}) (σ > h), e(h) by continuity,
     ramp = 1 − (k²/q²)[1 − (1 − e^{−2qh})/(2qh)] − ½ F(2h); T(0) = 1. Without absorption and for T → ∞ it is
     (1 − e^{−2kh})/(2kh): W(d) = (2/π) atan(2h/d) − (d/2πh) ln(1 + 4h²/d²), the quarter-plane solution with the
     ramp on the gap (a wall reaching the surface would give e^{−kh}, (2/π) atan(h/d)).
   - ΔR_local: min(2, 1/(G ∗ m)) G ∗ ΔR, i.e. W times the G-weighted mean lesion contrast (so a uniform lesion's
     contrast, and W ≤ 1 in the gaps of a concave mask: the walls never take more than the light there).
   - optics: h = z + z_b with z_b of the tissue above the lesion (the slab kernel's), μ_eff of the tissue over
     [0, z + T] (where the light travels to the wall), T the lesion thickness (``lesion_thickness_mm``). The wall
     term is on at the wavelengths where the lesion absorbs diffuse light (item 3's μa ≥ μs′) and zero elsewhere:
     a weakly absorbing lesion is item 1's Born picture, whose semi-infinite kernel already senses the lesion
     from the side.

   *Checks* (``tests/test_imaging_halo.py``): a finite-difference solution of the same straight-wall problem
   (weighted data, T = 1 mm) against the closed form, W at d = 0.1 / 0.25 / 0.5 / 1 / 2 mm: h 0.45 mm, μ_eff
   0.77 /mm: 0.648 / 0.456 / 0.262 / 0.106 / 0.024 (FD) against 0.705 / 0.481 / 0.278 / 0.110 / 0.025; h 0.3 mm,
   μ_eff 2 /mm: 0.529 / 0.291 / 0.111 / 0.022 / 0.001 against 0.564 / 0.297 / 0.116 / 0.022 / 0.001.
   Against the Monte Carlo reference (``benchmarks/rim_profile.py``, ``docs/rim_profile.md``): with
   adding-doubling 1-D columns the surrounding-skin ΔE00 drops from 1.57–1.69 to 0.71–1.02 at the four depths.

   *Known limits.* (a) Curvature: 2 G ∗ m is exact for a straight edge; against an axisymmetric finite-difference
   solution for a black cylinder (h 0.45 mm, μ_eff 0.77 /mm, T 1 mm) it is 6–25 % low for radius 1.5 mm
   (W at d = 0.1 / 0.5 / 1 / 2 mm: 0.549 / 0.187 / 0.066 / 0.012 against 0.586 / 0.217 / 0.079 / 0.016) and about
   2× low for radius 0.5 mm (0.333 / 0.090 / 0.027 / 0.004 against 0.583 / 0.179 / 0.062 / 0.010): a small lesion's
   walls catch light in proportion to their area, more than its footprint does. An edge-density form E ∗ |∇m|
   (also exact for a straight edge) is 12–20 % high for both radii, but diffusion itself over-predicts the Monte
   Carlo halo: against MC images of lesions not in the repository (VCT-Derma Model 2 and lesion optics, 1 mm
   thick, 6e5 photons, 24 px; adding-doubling columns) the rim RMS of Rd over r = R … R + 1.3 mm at 8 wavelengths
   is, for radius 0.5 mm at 145.8 µm, 0.016 (2 G ∗ m), 0.030 (edge form), 0.060 (no term), and for radius 1 mm at
   45.8 µm 0.013, 0.030, 0.081 — so the area form is the one used. (b) Diffusion near the surface:
   at 25.8 µm the tissue above the lesion is ≪ one transport length. (c) The ½ rule below the lesion and the ramp on
   the gap are approximations of the trace there (the FD rows above show their effect: ≤ 0.06 near the edge).
   (d) The wall's own reflectance is that of the top face (ΔR scales both). (e) The stack's bottom boundary is
   ignored (an FD check with the VCT-Derma stack's 2 mm bottom moves W by < 0.005).
   *Numerics*: G and the top kernel applied to S = ΔR_local (K ∗ ((1 − m) S) = K ∗ S − K ∗ (m S)) run on a grid
   coarsened to :data:`HALO_SAMPLES_PER_H` pixels per h (bilinear back; ≤ 3e-3 Rd from the full-resolution result
   at 256²–512², tested); G's 1/ρ³ tail reaches the image's half-size, so its FFT is padded by that.


References
----------
T. J. Farrell, M. S. Patterson & B. Wilson (1992), Med. Phys. 19:879 (dipole, extrapolated boundary).
R. C. Haskell et al. (1994), J. Opt. Soc. Am. A 11:2727 (boundary factor A).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..errors import ShapeError, ValidationError
from ..solvers.diffusion import boundary_factor
from ..tissue import OpticalProperties
from .lateral_kernel import SAMPLED_DEPTH_MARGIN_MM, homogenised_optics, spread_transfer

__all__ = ["WallModel", "wall_model", "wall_capture", "wall_source", "coarsen", "refine", "HALO_SAMPLES_PER_H"]

#: The halo term's smooth part (G and the top kernel applied to it) runs on a grid coarsened so that the wall
#: kernel's scale h spans at least this many coarse pixels (:meth:`WallModel.coarsening`).
HALO_SAMPLES_PER_H = 8


class WallModel:
    """The side-wall capture kernel G of one depth node (module docstring, item 7).

    Built by :func:`wall_model`. ``W = min(1, 2 G ∗ m)`` is the probability that light at the lesion-top plane
    outside the lesion (mask m) reaches the lesion before it escapes through the surface. G is radially symmetric;
    its transfer function (2-D Fourier transform) is the 1-D transform of the exact straight-edge capture profile
    W(d) (Fourier slice theorem: G's line marginal is −W′(d)/2), closed form in :meth:`transfer` (module docstring,
    item 7), with h = z + z_b [mm] the lesion top's distance from the extrapolated surface, μ_eff [1/mm] and the
    lesion thickness T [mm]. T(0) = 1: a point at the wall is captured.
    """

    def __init__(self, pixel_pitch_mm, height_mm, mueff, thickness_mm, absorbing):
        self.pitch = float(pixel_pitch_mm)
        self.h = height_mm  # (L,) [mm]
        self.mueff = mueff  # (L,) [1/mm]
        self.thickness = float(thickness_mm)  # [mm]
        self.absorbing = absorbing  # (L,) bool: the wavelengths with a wall term
        self.mut = torch.ones_like(mueff)  # dtype/device carrier for pixel_transfer
        self.ballistic = torch.zeros_like(mueff)  # no δ part (pixel_transfer)

    def transfer(self, k2: Tensor, images: int | None = None) -> Tensor:
        """Transfer function T(k) ``(L, *k2.shape)`` at squared spatial frequency ``k2`` [rad²/mm²] (``k2`` 2-D),
        1 at k = 0 (``images`` is ignored; same call as :meth:`KernelModel.transfer`). Closed form of the module
        docstring, item 7: ramp + e(h) − e^{−μT}[e(h + T) − ½ s(h + T)]."""
        m, h, t = self.mueff[:, None, None], self.h[:, None, None], self.thickness
        q2 = (m**2 + k2).clamp_min(1e-24)
        q = torch.sqrt(q2)
        r = k2 / q2

        def F(b):  # the response to the data sign(Z) seen from distance b: 1 − (k²/q²)(1 − e^{−qb})
            return 1.0 + r * torch.expm1(-q * b)

        def step(s):  # data 1 on (s, ∞), s ≥ h
            return 0.5 * (F(h + s) - F(s - h))

        def expo(s):  # data e^{−μ(Z − s)} on (s, ∞), s ≥ h
            near, far = torch.exp(-q * (s - h)), torch.exp(-q * (h + s))
            return m / (2 * q) * (near - far) + 0.5 * (far - near)

        # data Z/h on the gap (0, h): (1/2h) ∫_0^{2h} F − ½ F(2h)
        ramp = 1.0 - r * (1.0 + torch.expm1(-2.0 * q * h) / (2.0 * q * h)) - 0.5 * F(2.0 * h)
        at_h = m / (2 * q) * -torch.expm1(-2.0 * q * h) + 0.5 * torch.exp(-2.0 * q * h)  # expo(h): sign(0) = 0
        wall_end = torch.exp(-m * t)  # the escape weight at the lesion's bottom corner
        return ramp + at_h - wall_end * (expo(h + t) - 0.5 * step(h + t))

    def profile_1d(self, d: Tensor) -> Tensor:
        """The straight-edge capture probability W(d) ``(L, n)`` at distances ``d`` [mm] ``(n,)`` ≥ 0 from the
        edge, 2 ∫_d^∞ g with g the line marginal of G (numerical inverse cosine transform of :meth:`transfer`)."""
        k_max = 200.0 / float(self.h.min())
        kk = torch.linspace(0.0, k_max, 200_001, dtype=self.h.dtype, device=self.h.device)
        t = self.transfer(kk[None, :] ** 2)[:, 0]  # (L, nk)
        dk = float(kk[1] - kk[0])
        # ∫_0^d g = (1/π) ∫ T(k) sin(kd)/k dk (trapezoid; the sinc is 1·d at k = 0)
        sk = torch.where(
            kk[:, None] > 0, torch.sin(kk[:, None] * d[None, :]) / kk[:, None].clamp_min(1e-30), d[None, :]
        )
        w = torch.full((kk.numel(),), dk, dtype=kk.dtype, device=kk.device)
        w[0] = w[-1] = dk / 2
        return 1.0 - 2.0 * (t * w) @ sk / math.pi

    def coarsening(self, pixel_pitch_mm: float, window_px: int) -> int:
        """Block size f ≥ 1 of the coarse grid the wall term may use: G's scale h spans at least
        :data:`HALO_SAMPLES_PER_H` coarse pixels (at every wavelength) and the window keeps ≥ 16 of them."""
        f = int(float(self.h.detach().min()) / (HALO_SAMPLES_PER_H * float(pixel_pitch_mm)))
        return max(1, min(f, int(window_px) // 16))

    def at_pitch(self, pixel_pitch_mm: float) -> "WallModel":
        """The same kernel on a grid of pitch ``pixel_pitch_mm`` [mm]."""
        return WallModel(pixel_pitch_mm, self.h, self.mueff, self.thickness, self.absorbing)

    def tail_radius_px(self, tail_mass: float, max_radius_px: int) -> int:
        """Radius [px] ≤ ``max_radius_px`` of the FFT padding: G's far tail is ~h/ρ³ (mass outside ρ ≈ h/ρ, cut
        by absorption at 1/μ_eff), which reaches the cap here; ``max_radius_px`` unless (h/ρ) e^{−μ_eff (ρ − h)} <
        ``tail_mass`` at every wavelength within it."""
        rho = torch.arange(int(max_radius_px) + 1, dtype=self.h.dtype, device=self.h.device) * self.pitch
        with torch.no_grad():
            r = torch.sqrt(self.h[:, None] ** 2 + rho[None, :] ** 2)
            out = self.h[:, None] / r * torch.exp(-self.mueff[:, None] * (r - self.h[:, None]))
            ok = (out <= tail_mass).all(0)
        idx = int(torch.nonzero(ok)[0]) if bool(ok.any()) else int(max_radius_px)
        return max(1, idx)


def wall_model(
    background: OpticalProperties,
    depth_mm: float,
    pixel_pitch_mm: float,
    lesion: OpticalProperties | None,
    *,
    thickness_mm: float | None = None,
) -> WallModel | None:
    """The side-wall capture kernel of a lesion whose top is ``depth_mm`` [mm] deep and ``thickness_mm`` [mm]
    thick (None: :data:`SAMPLED_DEPTH_MARGIN_MM`), or None where it has no wall term: no ``lesion`` given, or the
    lesion absorbs diffuse light (μa ≥ μs′) at no wavelength (see the module docstring, item 7)."""
    if not (depth_mm >= 0 and math.isfinite(depth_mm)):
        raise ValidationError("depth_mm", depth_mm, "[0, inf) mm", source="wall_model")
    if not (pixel_pitch_mm > 0 and math.isfinite(pixel_pitch_mm)):
        raise ValidationError("pixel_pitch_mm", pixel_pitch_mm, "(0, inf) mm/pixel", source="wall_model")
    thickness = SAMPLED_DEPTH_MARGIN_MM if thickness_mm is None else float(thickness_mm)
    if not (thickness > 0 and math.isfinite(thickness)):
        raise ValidationError("lesion_thickness_mm", thickness_mm, "(0, inf) mm", source="wall_model")
    if lesion is None:
        return None
    if lesion.mua.shape[-2] != background.mua.shape[-2]:
        raise ShapeError(
            f"wall_model: lesion has {lesion.mua.shape[-2]} wavelengths, background {background.mua.shape[-2]}"
        )
    absorbing = lesion.mua[..., 0] >= lesion.musp[..., 0]  # (L,)
    if not bool(absorbing.any()):
        return None
    # escape boundary: the extrapolated surface of the tissue above the lesion (as the slab kernel's z_b)
    s_mua, s_musp, n_top, n_above = homogenised_optics(background, max(depth_mm, 1e-4), margin_mm=0.0)
    _, A = boundary_factor(n_top, n_above)
    zb = 2.0 * A / (3.0 * (s_mua + s_musp))
    # absorption on the way to the wall: the tissue over [0, z + thickness] beside the lesion
    mua, musp, _, _ = homogenised_optics(background, depth_mm, thickness)
    return WallModel(pixel_pitch_mm, depth_mm + zb, torch.sqrt(3.0 * mua * (mua + musp)), thickness, absorbing)


def wall_capture(part: Tensor, mask: Tensor, wm: WallModel, pad_px: int) -> Tensor:
    """S = (G ∗ ΔR) · min(2, 1/(G ∗ m)) ``(B, L, h, w)``, zero at wavelengths where the lesion is not absorbing:
    the side-wall loss is (1 − m) S (module docstring, item 7).

    ``part`` ``(B, L, h, w)`` is the lesion contrast ΔR, ``mask`` ``(B, h, w)`` the lesion columns m in [0, 1];
    both convolutions go through :func:`spread_transfer` (reflect-padded by ``pad_px`` < min(h, w)) at the pitch
    of ``wm``.
    """
    B, L, h, w = part.shape
    both = torch.cat([part, mask[:, None].to(part).expand(B, L, h, w)], 0)  # one FFT pass for G∗ΔR and G∗m
    g = spread_transfer(both, wm, min(int(pad_px), min(h, w) - 1))
    g_part, g_mask = g[:B], g[B:].clamp_min(0.0)
    capture = 2.0 / (2.0 * g_mask).clamp_min(1.0)  # min(2, 1/(G∗m)): the wall takes at most all of it
    keep = wm.absorbing.to(part.dtype)[None, :, None, None]
    return g_part * capture * keep


def wall_source(part: Tensor, mask: Tensor, wm: WallModel, pad_px: int) -> Tensor:
    """The side-wall loss (1 − m) S ``(B, L, h, w)`` (:func:`wall_capture`) that the top kernel then spreads."""
    return (1.0 - mask[:, None].to(part)) * wall_capture(part, mask, wm, pad_px)


def coarsen(x: Tensor, f: int) -> Tensor:
    """``(B, C, h, w)`` → block means of f × f pixels (the last partial block padded by replication)."""
    if f == 1:
        return x
    ph, pw = (-x.shape[-2]) % f, (-x.shape[-1]) % f
    if ph or pw:
        x = torch.nn.functional.pad(x, (0, pw, 0, ph), mode="replicate")
    return torch.nn.functional.avg_pool2d(x, f)


def refine(x: Tensor, f: int, h: int, w: int) -> Tensor:
    """Inverse of :func:`coarsen`: bilinear interpolation of block means to the ``h × w`` pixel centres."""
    if f == 1:
        return x
    return torch.nn.functional.interpolate(x, scale_factor=f, mode="bilinear", align_corners=False)[..., :h, :w]
