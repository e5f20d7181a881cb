"""Lateral light transport: the depth-dependent point-spread of a buried lesion's contrast.

A 1-D solve per pixel treats every column as laterally infinite, so a small buried lesion would look as dark as a
wide one and as sharp at 280 µm as at 25 µm. Light in skin travels sideways under the surface, so a buried lesion
both fades and blurs with depth (the VCT-Derma paper saw this in its Monte Carlo images). This module adds that
with a physically derived kernel.

Model and assumptions
---------------------
1. **Perturbation (Born) picture.** The lesion changes the reflectance of the background skin by
   ΔR(x) = R_lesion,1D(x) − R_background,1D(x) per column. Under wide-field illumination the light reaching the
   lesion is laterally uniform, so by reciprocity the surface point x sees the lesion at x' through the fluence
   that a pencil beam entering at x deposits at (x', z), z the lesion's top depth. The image is
   R(x) = R_background(x) + Σ_x' K_z(|x − x'|) ΔR(x'), with K_z that fluence normalised to unit sum; so a lesion much
   wider than the kernel keeps its 1-D reflectance (exact limit), and a small or deep one is attenuated and blurred.
2. **Pencil-beam fluence at depth z** = the transport-unscattered part e^{−μt′ z} (a δ at ρ = 0; μt′ = μa + μs′)
   plus the diffuse part (1 − e^{−μt′ z})·φ(ρ, z)/Σφ, with φ the standard dipole (Farrell, Patterson & Wilson 1992):
   an isotropic source at z0 = 1/μt′ and its negative image at −(z0 + 2 z_b), z_b = 2AD, D = 1/(3 μt′),
   μ_eff = √(3 μa μt′), and the boundary factor A = (1 + R_eff)/(1 − R_eff) of the top layer against the medium
   above from the Fresnel integrals (Haskell et al. 1994; :func:`skinoptics.solvers.diffusion.boundary_factor`,
   the same one the diffusion solver and its dipole use).
3. **Absorbing lesions (slab model).** Where the lesion absorbs diffuse light (its μa ≥ μs′; the VCT-Derma lesion
   has μa 6–26 /mm against μs′ 4–8 /mm) photons cannot travel under it, so the detected light that senses it
   lives in the slab of tissue above its top. The diffuse part is then the flux into an absorbing plane at depth
   z from the same source, with zero fluence at the extrapolated surface (−z_b) and at z: a series of image
   sources. Its lateral scale is about z + z_b instead of the semi-infinite dipole's long 1/μ_eff tail.
   Measured against Monte Carlo images of a finite VCT-Derma lesion (``skinoptics validate --images``) this
   halves the colour error of the lesion core against the semi-infinite kernel (ΔE00 2.4 against 5.5 at 145.8 µm).
4. **Homogenised optics.** μa and μs′ are the thickness-weighted means of the background stack: over [0, z] for
   the slab model, over [0, z + 0.25 mm] for the semi-infinite one (the tissue above the lesion plus about one
   dermal transport length, 1/μt′ ≈ 0.2–0.3 mm in Table 2).
5. Only the lesion's top depth sets the kernel. Depth maps are interpolated between depth nodes
   (``depth_bin_mm``), each node convolved with its own kernel (superposition).
6. **Frequency domain** (default of :func:`apply_lateral_spread`). The kernel's 2-D Fourier transform is closed
   form (:meth:`KernelModel.transfer`: FT of e^{−μr}/r is 2π e^{−|z|q}/q, q = √(μ² + k²); the slab image series
   sums to a sinh ratio), so no real-space kernel is built and no kernel FFT is taken; the FFT grid is padded only
   by the radius outside which the kernel holds less than :data:`TAIL_MASS` of its mass, not half the image.

7. **Side walls: the dark halo** (issue 14; ``halo=True``, the default; :class:`WallModel`). Items 1–6 conserve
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

It is measured against the Monte Carlo reflectance image of a finite lesion by ``skinoptics validate`` and
``benchmarks/rim_profile.py``.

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
from .camera.blur import psf_blur

__all__ = [
    "homogenised_optics",
    "lesion_kernel",
    "kernel_rms_radius_mm",
    "apply_lateral_spread",
    "spread",
    "wall_model",
    "wall_source",
    "WallModel",
    "SAMPLED_DEPTH_MARGIN_MM",
]

SAMPLED_DEPTH_MARGIN_MM = 0.25
#: Kernel pixels within this many pixels of the axis are averaged over 3×3 sub-samples.
SUBSAMPLED_PX = 8
#: Radial profile samples per pixel of :func:`lesion_kernel` (0: evaluate every pixel directly).
RADIAL_SAMPLES_PER_PX = 4
#: Wavelengths convolved at once in the FFT path (bounds memory).
FFT_WAVELENGTH_CHUNK = 4
#: Kernel mass allowed outside the FFT padding (:meth:`KernelModel.tail_radius_px`); the image error it causes is
#: at most this fraction of the lesion contrast.
TAIL_MASS = 1e-4
#: Relative transfer-function amplitude at the Nyquist frequency above which the first alias ring is added.
ALIAS_TOL = 1e-5
#: The halo term's smooth part (G and the top kernel applied to it) runs on a grid coarsened so that the wall
#: kernel's scale h spans at least this many coarse pixels (:meth:`WallModel.coarsening`).
HALO_SAMPLES_PER_H = 8


def homogenised_optics(background: OpticalProperties, depth_mm: float, margin_mm: float = SAMPLED_DEPTH_MARGIN_MM):
    """Thickness-weighted mean mua and mus' [1/mm] of an unbatched ``(L, N)`` stack over [0, depth + margin] mm.

    Returns ``(mua, musp, n_top, n_above)``, each ``(L,)``.
    """
    if background.batch_shape != torch.Size():
        raise ShapeError(
            f"homogenised_optics: needs an unbatched (L, N) stack; got batch {tuple(background.batch_shape)}"
        )
    thk = background.thickness  # (L, N)
    z_bot = torch.cumsum(thk, -1)
    z_top = z_bot - thk
    zmax = depth_mm + margin_mm
    w = (torch.minimum(z_bot, torch.full_like(z_bot, zmax)) - z_top).clamp_min(0.0)
    wsum = w.sum(-1).clamp_min(1e-12)
    mua = (w * background.mua).sum(-1) / wsum
    musp = (w * background.musp).sum(-1) / wsum
    return mua, musp, background.n[..., 0], background.n_above


class KernelModel:
    """The optics and the real-space/frequency-domain forms of one depth node's sensitivity kernel.

    Built by :func:`kernel_model`. ``dipole(rho2)`` is the diffuse fluence/flux ``(L, *s)`` at squared lateral
    distance ``rho2`` [mm²] (not normalised); :meth:`transfer` is its closed-form 2-D Fourier transform; the
    kernel of :func:`lesion_kernel` is ``b δ + (1 − b) φ/Σφ`` with the ballistic fraction ``b = e^{−μt′ z}``.
    """

    def __init__(self, depth_mm, pixel_pitch_mm, mua, musp, zb, absorbing, images):
        self.depth_mm, self.pitch, self.images = float(depth_mm), float(pixel_pitch_mm), int(images)
        self.mut = mua + musp
        self.z0 = 1.0 / self.mut
        self.mueff = torch.sqrt(3.0 * mua * self.mut)
        self.zb = zb
        self.absorbing = absorbing
        self.use_slab = absorbing is not None and bool(absorbing.any())
        self.ballistic = torch.exp(-self.mut * self.depth_mm)  # (L,)
        z = self.depth_mm
        self.soft = (self.pitch / 6) ** 2
        self.h1sq = (z - self.z0) ** 2 + self.soft  # (L,) squared source height [mm²] (softened by (pitch/6)²)
        self.h2sq = (z + self.z0 + 2 * zb) ** 2  # image source
        if self.use_slab:
            self.Ls = z + zb  # slab width [mm]
            self.u0 = zb + torch.clamp(self.z0, max=z / 2.0)  # source position in the slab [mm]

    def radius_px(self, truncate: float) -> int:
        """Half-width [px] of the truncated real-space kernel (``truncate`` lateral scales + the 1/μ_eff tail)."""
        scale = float((self.depth_mm + self.z0 + 2 * self.zb).max())
        tail = float((1.0 / self.mueff.clamp_min(1e-6)).min())
        return max(1, int(math.ceil(truncate * min(scale + tail, 5 * scale + 1e-9) / self.pitch)))

    def dipole(self, rho2: Tensor) -> Tensor:
        """Diffuse part ``(L, *rho2.shape)`` at squared lateral distances ``rho2`` [mm²] (``rho2`` is 2-D)."""
        m = self.mueff[:, None, None]
        r1 = torch.sqrt(self.h1sq[:, None, None] + rho2)
        r2 = torch.sqrt(self.h2sq[:, None, None] + rho2)
        semi = (torch.exp(-m * r1) / r1 - torch.exp(-m * r2) / r2).clamp_min(0.0)
        if not self.use_slab:
            return semi
        # slab u ∈ [0, Ls] (u = z + z_b): zero fluence at the extrapolated surface u = 0 and at the absorbing lesion
        # top u = Ls; source at u0 = z_b + min(z0, d/2); images at ±u0 + 2kLs with alternating sign. The kernel is the
        # downward flux −D ∂φ/∂u at u = Ls (the light that the lesion takes away), Σ_k [f(Δ1) − f(Δ2)] with
        # f(Δ) = Δ (μ_eff + 1/r) e^{−μ_eff r}/r², Δ1 = Ls − u0 − 2kLs, Δ2 = Ls + u0 − 2kLs.
        ks = torch.arange(-self.images, self.images + 1, dtype=rho2.dtype, device=rho2.device)
        Ls, u0 = self.Ls[:, None, None], self.u0[:, None, None]
        mk = m.unsqueeze(-1)
        J = 0.0
        for sign, delta in ((1.0, Ls - u0), (-1.0, Ls + u0)):
            d = (delta - 2 * ks[:, None, None, None] * Ls).unsqueeze(-1)  # (2K+1, L, 1, 1, 1)
            rr = torch.sqrt(d**2 + rho2.reshape(1, 1, *rho2.shape[-2:], 1) + self.soft)
            J = J + sign * (d * (mk + 1.0 / rr) * torch.exp(-mk * rr) / rr**2).sum(0)
        return torch.where(self.absorbing[:, None, None], J[..., 0].clamp_min(0.0), semi)

    def transfer(self, k2: Tensor, images: int | None = None) -> Tensor:
        """Closed-form 2-D Fourier transform ``(L, *k2.shape)`` of :meth:`dipole` at squared spatial frequency ``k2``
        [rad²/mm²] (``k2`` is 2-D), up to a factor 2π.

        FT{e^{−μ√(h² + ρ²)}/√(h² + ρ²)} = 2π e^{−h q}/q with q = √(μ² + k²), so the dipole is
        (e^{−h₁q} − e^{−h₂q})/q. The slab flux f(Δ) = −∂_Δ e^{−μr}/r transforms to sign(Δ) e^{−|Δ|q} (the
        (pitch/6)² softening only tames the real-space peak and is left out); its 2K + 1 image pairs sum to
        2 sinh(u₀q) Σ_j x^{2j+1} (j ≤ K, plus j ≤ K − 1), x = e^{−L_s q}, a truncated geometric series
        (``images=K``, the transform of the real-space sum with K pairs); ``images=None`` sums it to infinity,
        2 sinh(u₀q)/sinh(L_s q), the converged slab (the 8-pair real-space kernel differs from it by ~1e-2 in L1
        at 0.1 mm: its truncated sum has a clamped negative tail).
        """
        m = self.mueff[:, None, None]
        q = torch.sqrt(m**2 + k2).clamp_min(1e-12)
        h1 = torch.sqrt(self.h1sq - self.soft)[:, None, None]  # continuous transform: no softening
        h2 = torch.sqrt(self.h2sq)[:, None, None]
        semi = -torch.exp(-h1 * q) * torch.expm1(-(h2 - h1) * q) / q
        if not self.use_slab:
            return semi
        Ls, u0, K = self.Ls[:, None, None], self.u0[:, None, None], images
        # 2 sinh(u0 q) x = e^{−(Ls−u0)q} − e^{−(Ls+u0)q} (no overflow); Σ_{j≤n} x^{2j} = (1 − x^{2n+2})/(1 − x²)
        lead = torch.exp(-(Ls - u0) * q) * -torch.expm1(-2 * u0 * q)
        if K is None:  # the infinite series: 2 sinh(u0 q)/sinh(Ls q)
            geo = 2.0 / -torch.expm1(-2 * Ls * q)
        else:
            x2 = torch.exp(-2 * Ls * q)
            geo = (2.0 - x2 ** (K + 1) - x2**K) / -torch.expm1(-2 * Ls * q)
        return torch.where(self.absorbing[:, None, None], lead * geo, semi)

    def tail_radius_px(self, tail_mass: float, max_radius_px: int) -> int:
        """Smallest radius R [px] ≤ ``max_radius_px`` whose disc holds all but ``tail_mass`` of the diffuse part
        (every wavelength), from the radial profile integrated ∫ φ 2πρ dρ (trapezoid, step pitch/4)."""
        h = self.pitch / 4
        n = 4 * int(max_radius_px) + 1
        rho = torch.arange(n, dtype=self.mut.dtype, device=self.mut.device) * h
        with torch.no_grad():
            f = self.dipole(rho[None, :] ** 2)[:, 0] * rho  # (L, n)
            cum = torch.cumsum(torch.cat([f.new_zeros(f.shape[0], 1), 0.5 * (f[:, 1:] + f[:, :-1])], -1), -1)
            outside = 1.0 - cum / cum[:, -1:].clamp_min(1e-300)  # (L, n) mass beyond rho (within the cap)
            ok = (outside <= tail_mass).all(0)
        idx = int(torch.nonzero(ok)[0]) if bool(ok.any()) else n - 1
        return max(1, min(int(max_radius_px), int(math.ceil(idx / 4))))


def kernel_model(
    background: OpticalProperties,
    depth_mm: float,
    pixel_pitch_mm: float,
    *,
    lesion: OpticalProperties | None = None,
    images: int = 8,
) -> KernelModel:
    """The optics of the kernel of a lesion whose top is ``depth_mm`` [mm] deep (see :func:`lesion_kernel`)."""
    if not (depth_mm >= 0 and math.isfinite(depth_mm)):
        raise ValidationError("depth_mm", depth_mm, "[0, inf) mm", source="lesion_kernel")
    if not (pixel_pitch_mm > 0 and math.isfinite(pixel_pitch_mm)):
        raise ValidationError("pixel_pitch_mm", pixel_pitch_mm, "(0, inf) mm/pixel", source="lesion_kernel")
    absorbing = None
    if lesion is not None:
        absorbing = lesion.mua[..., 0] >= lesion.musp[..., 0]  # (L,)
        if lesion.mua.shape[-2] != background.mua.shape[-2]:
            raise ShapeError(
                f"lesion_kernel: lesion has {lesion.mua.shape[-2]} wavelengths, background {background.mua.shape[-2]}"
            )
    use_slab = absorbing is not None and bool(absorbing.any())
    mua, musp, n_top, n_above = homogenised_optics(background, depth_mm)
    if use_slab:  # the slab above an absorbing lesion: only the tissue between the surface and the lesion top
        s_mua, s_musp, _, _ = homogenised_optics(background, max(depth_mm, 1e-4), margin_mm=0.0)
        mua = torch.where(absorbing, s_mua, mua)
        musp = torch.where(absorbing, s_musp, musp)
    _, A = boundary_factor(n_top, n_above)  # Haskell 1994, the one implementation in solvers.diffusion
    zb = 2.0 * A / (3.0 * (mua + musp))
    return KernelModel(depth_mm, pixel_pitch_mm, mua, musp, zb, absorbing, images)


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
        f = int(float(self.h.min()) / (HALO_SAMPLES_PER_H * float(pixel_pitch_mm)))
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


def lesion_kernel(
    background: OpticalProperties,
    depth_mm: float,
    pixel_pitch_mm: float,
    *,
    max_radius_px: int | None = None,
    truncate: float = 6.0,
    lesion: OpticalProperties | None = None,
    images: int = 8,
    radial_samples_per_px: int = RADIAL_SAMPLES_PER_PX,
) -> Tensor:
    """Sensitivity kernel K_z ``(L, k, k)`` (each slice sums to 1) of a lesion whose top is ``depth_mm`` deep.

    Parameters
    ----------
    background : OpticalProperties
        The background (no-lesion) stack, unbatched ``(L, N)``.
    depth_mm : float
        Lesion top depth below the surface [mm], ≥ 0.
    pixel_pitch_mm : float
        Pixel size on the skin [mm/pixel], > 0.
    max_radius_px : int, optional
        Cap on the kernel half-width [pixels] (e.g. the image half-size).
    truncate : float
        Half-width in units of the dipole's lateral scale (z + z0 + 2 z_b) + 1/μ_eff tail; the tail beyond is
        dropped and the kernel renormalised.
    lesion : OpticalProperties, optional
        The lesion material ``(L, 1)``. At wavelengths where it is absorbing for diffuse light (μa ≥ μs′, e.g. the
        VCT-Derma lesion: μa 6–26 /mm against μs′ 4–8 /mm) the diffuse part is the *slab* model (see the module
        docstring): the flux into an absorbing plane at the lesion top from a source in the tissue above it,
        by images between the extrapolated surface and that plane. Elsewhere, or without ``lesion``, it is the
        semi-infinite dipole fluence.
    images : int
        Image pairs on each side in the slab series.
    radial_samples_per_px : int
        Beyond :data:`SUBSAMPLED_PX` the kernel is a 1-D radial profile sampled this many times per pixel and
        interpolated linearly (the kernel is radially symmetric; ``tests/test_imaging_lateral.py`` bounds the
        difference from direct evaluation); 0 evaluates the dipole/slab sum at every pixel centre.
    """
    if not (depth_mm >= 0 and math.isfinite(depth_mm)):
        raise ValidationError("depth_mm", depth_mm, "[0, inf) mm", source="lesion_kernel")
    if not (pixel_pitch_mm > 0 and math.isfinite(pixel_pitch_mm)):
        raise ValidationError("pixel_pitch_mm", pixel_pitch_mm, "(0, inf) mm/pixel", source="lesion_kernel")
    km = kernel_model(background, depth_mm, pixel_pitch_mm, lesion=lesion, images=images)
    dipole, mut, z = km.dipole, km.mut, depth_mm
    dtype, device = mut.dtype, mut.device
    if z == 0.0:  # a lesion at the surface: no tissue above it, all sensed light is ballistic (a δ kernel)
        return torch.ones(mut.shape[0], 1, 1, dtype=dtype, device=device)
    radius = km.radius_px(truncate)
    if max_radius_px is not None:
        radius = max(1, min(radius, int(max_radius_px)))

    # the kernel is radially symmetric: evaluate one quadrant (offsets 0…radius) and mirror it; pixel-centre
    # values, except within SUBSAMPLED_PX of the axis, where the mean of 3×3 sub-samples per pixel tames the
    # 1/r peak of the dipole (further out the midpoint rule is accurate to (pitch/r)²/24 < 1e-3)
    ax = torch.arange(0, radius + 1, dtype=dtype, device=device) * pixel_pitch_mm
    rho2 = ax[:, None] ** 2 + ax[None, :] ** 2
    if radial_samples_per_px > 0 and radius > SUBSAMPLED_PX:
        # radially symmetric: evaluate a 1-D profile on a fine radial grid (step pitch / radial_samples_per_px)
        # and interpolate it linearly to the quadrant, instead of the image-source sum at every pixel
        h = pixel_pitch_mm / radial_samples_per_px
        n_r = int(math.ceil(math.sqrt(2.0) * radius * radial_samples_per_px)) + 2
        prof = dipole((torch.arange(n_r, dtype=dtype, device=device) * h)[None, :] ** 2)[:, 0]  # (L, n_r)
        pos = torch.sqrt(rho2) / h
        i0 = pos.floor().long().clamp(max=n_r - 2)
        f = pos - i0.to(dtype)
        quad = prof[:, i0] * (1.0 - f) + prof[:, i0 + 1] * f  # (L, r+1, r+1)
    else:
        quad = dipole(rho2)  # (L, r+1, r+1)
    inner = min(radius, SUBSAMPLED_PX)
    sub = torch.tensor([-1 / 3, 0.0, 1 / 3], dtype=dtype, device=device) * pixel_pitch_mm
    xs = (ax[: inner + 1, None] + sub[None, :]).reshape(-1)
    fine = dipole(xs[:, None] ** 2 + xs[None, :] ** 2)
    quad[:, : inner + 1, : inner + 1] = fine.reshape(-1, inner + 1, 3, inner + 1, 3).mean((2, 4))
    top = torch.cat([quad.flip(-2)[:, :-1], quad], -2)
    phi = torch.cat([top.flip(-1)[..., :-1], top], -1)  # (L, k, k), centre at [radius, radius]
    phi = phi / phi.sum((-2, -1), keepdim=True).clamp_min(torch.finfo(dtype).tiny)  # Σφ underflows only as b → 1
    ballistic = torch.exp(-mut * z)  # (L,)
    kernel = (1.0 - ballistic)[:, None, None] * phi
    kernel[:, radius, radius] += ballistic
    return kernel


def _fast_size(n: int) -> int:
    """Smallest m >= n of the form 2^a 3^b 5^c (fast FFT lengths)."""
    m = n
    while True:
        k = m
        for f in (2, 3, 5):
            while k % f == 0:
                k //= f
        if k == 1:
            return m
        m += 1


def spread(image: Tensor, kernel: Tensor) -> Tensor:
    """Convolve ``(B, L, H, W)`` with a per-wavelength, centred, symmetric kernel ``(L, k, k)`` (reflect borders).

    Same result as :func:`skinoptics.imaging.camera.psf_blur` with ``border_type="reflect"`` (tested), computed
    through real FFTs of a fast length (2^a 3^b 5^c ≥ H + k − 1, so nothing wraps) a few wavelengths at a time.
    Direct convolution (kornia) for small kernels.
    """
    B, L, H, W = image.shape
    k = kernel.shape[-1]
    r = k // 2
    if k < 2 * 8 + 1 or r >= min(H, W):
        kb = kernel.unsqueeze(0).expand(B, L, k, k).reshape(B * L, k, k)
        return psf_blur(image.reshape(B * L, 1, H, W), kb).reshape(B, L, H, W)
    Mh, Mw = _fast_size(H + 2 * r), _fast_size(W + 2 * r)
    out = torch.empty_like(image)
    kernel = kernel.to(image)
    for s in range(0, L, FFT_WAVELENGTH_CHUNK):
        sl = slice(s, s + FFT_WAVELENGTH_CHUNK)
        x = torch.nn.functional.pad(image[:, sl], (r, r, r, r), mode="reflect")
        kc = kernel[sl]
        kp = kc.new_zeros(kc.shape[0], Mh, Mw)  # the kernel with its centre at [0, 0] (negative offsets wrap)
        kp[:, : r + 1, : r + 1] = kc[:, r:, r:]
        kp[:, : r + 1, Mw - r :] = kc[:, r:, :r]
        kp[:, Mh - r :, : r + 1] = kc[:, :r, r:]
        kp[:, Mh - r :, Mw - r :] = kc[:, :r, :r]
        kf = torch.fft.rfft2(kp)
        del kp
        xf = torch.fft.rfft2(x, s=(Mh, Mw))
        del x
        xf *= kf
        del kf
        y = torch.fft.irfft2(xf, s=(Mh, Mw))
        out[:, sl] = y[..., r : r + H, r : r + W]
    return out


#: Samples of the 1-D radial transfer table that :func:`pixel_transfer` interpolates linearly.
TRANSFER_TABLE = 1 << 15


def pixel_transfer(km: KernelModel, Mh: int, Mw: int) -> Tensor:
    """Transfer function ``(L, Mh, Mw // 2 + 1)`` (``rfft2`` layout) of the pixel kernel ``b δ + (1 − b) φ`` on an
    ``Mh × Mw`` periodic grid of pitch ``km.pitch`` [mm], from the closed form :meth:`KernelModel.transfer` (infinite
    slab image series) times the pixel box sinc(kx p/2π) sinc(ky p/2π), normalised to 1 at k = 0. Where the
    transform is not negligible at the Nyquist frequency (> :data:`ALIAS_TOL`; shallow, sharp kernels) the first
    alias ring (k + 2πm/p, |m| ≤ 1 per axis) is summed (the box sinc vanishes at those rings' k = 0, so the sum
    stays 1 there). The transform is radially symmetric: it is evaluated on a 1-D table of :data:`TRANSFER_TABLE`
    samples of |k| and interpolated linearly (relative error ≲ (Δk h)²/8 < 1e-6 for the heights h ≲ 1 mm here).
    """
    p, dt, dev = km.pitch, km.mut.dtype, km.mut.device
    kx = 2 * math.pi * torch.fft.fftfreq(Mh, d=p, dtype=dt, device=dev)[: Mh // 2 + 1]  # |kx| symmetric: half
    ky = 2 * math.pi * torch.fft.rfftfreq(Mw, d=p, dtype=dt, device=dev)
    zero = km.transfer(torch.zeros(1, 1, dtype=dt, device=dev), None)[:, 0]  # (L, 1)
    nyq = km.transfer(torch.full((1, 1), (math.pi / p) ** 2, dtype=dt, device=dev), None)[:, 0] * (2 / math.pi)
    rings = (0,) if float((nyq / zero).abs().max()) <= ALIAS_TOL else (-1, 0, 1)
    k_max = math.hypot(float(kx.abs().max()), float(ky.abs().max())) + 2 * math.pi * max(rings) * math.sqrt(2) / p
    step = k_max / (TRANSFER_TABLE - 2)
    kt = torch.arange(TRANSFER_TABLE, dtype=dt, device=dev) * step
    table = km.transfer(kt[None, :] ** 2, None)[:, 0] / zero  # (L, n) normalised radial transform
    H = 0.0
    for mx in rings:
        ax = kx + 2 * math.pi * mx / p
        sx = torch.sinc(ax * p / (2 * math.pi))
        for my in rings:
            ay = ky + 2 * math.pi * my / p
            box = sx[:, None] * torch.sinc(ay * p / (2 * math.pi))[None, :]
            pos = torch.sqrt(ax[:, None] ** 2 + ay[None, :] ** 2) / step
            i0 = pos.floor().long().clamp(max=TRANSFER_TABLE - 2)
            f = pos - i0.to(dt)
            H = H + torch.lerp(table[:, i0], table[:, i0 + 1], f) * box
    b = km.ballistic[:, None, None]
    H = H * (1.0 - b) + b
    return torch.cat([H, H[:, 1 : (Mh + 1) // 2].flip(-2)], -2)  # rows of negative kx mirror the positive ones


def spread_transfer(image: Tensor, km: KernelModel, pad_px: int) -> Tensor:
    """Convolve ``(B, L, H, W)`` with the kernel of ``km`` in the frequency domain: reflect-pad by ``pad_px``
    (the kernel's tail radius, < min(H, W)), real FFT of a fast length, times :func:`pixel_transfer`, inverse FFT.
    No real-space kernel is built and no kernel FFT is taken."""
    B, L, H, W = image.shape
    r = int(pad_px)
    Mh, Mw = _fast_size(H + 2 * r), _fast_size(W + 2 * r)
    T = pixel_transfer(km, Mh, Mw).to(image.dtype)
    out = torch.empty_like(image)
    for s in range(0, L, FFT_WAVELENGTH_CHUNK):
        sl = slice(s, s + FFT_WAVELENGTH_CHUNK)
        x = torch.nn.functional.pad(image[:, sl], (r, r, r, r), mode="reflect") if r else image[:, sl]
        xf = torch.fft.rfft2(x, s=(Mh, Mw))
        del x
        xf = xf * T[sl]
        out[:, sl] = torch.fft.irfft2(xf, s=(Mh, Mw))[..., r : r + H, r : r + W]
    return out


def kernel_rms_radius_mm(kernel: Tensor, pixel_pitch_mm: float) -> Tensor:
    """RMS radius √(Σ K ρ²) [mm] of each ``(L, k, k)`` kernel slice."""
    k = kernel.shape[-1]
    r = (torch.arange(k, dtype=kernel.dtype, device=kernel.device) - k // 2) * pixel_pitch_mm
    rho2 = r[:, None] ** 2 + r[None, :] ** 2
    return torch.sqrt((kernel * rho2).sum((-2, -1)))


def apply_lateral_spread(
    with_lesion: Tensor,
    background: Tensor,
    background_props: OpticalProperties,
    depth_mm,
    pixel_pitch_mm: float,
    *,
    lesion_mask: Tensor | None = None,
    depth_bin_mm: float = 0.005,
    min_rms_px: float = 0.5,
    stats: dict | None = None,
    lesion_props: OpticalProperties | None = None,
    frequency_domain: bool = True,
    halo: bool = True,
    lesion_thickness_mm: float | None = None,
) -> Tensor:
    """Image reflectance with the lesion contrast spread by the depth-dependent kernel.

    Parameters
    ----------
    with_lesion, background : Tensor ``(B, L, H, W)``
        Per-column 1-D reflectance with and without the lesion.
    background_props : OpticalProperties
        Unbatched ``(L, N)`` background stack (sets the kernel optics).
    depth_mm : float or Tensor ``(B, H, W)``
        Lesion top depth [mm] (a map is interpolated between nodes ``depth_bin_mm`` apart; differentiable).
    pixel_pitch_mm : float
        [mm/pixel].
    lesion_mask : Tensor ``(B, H, W)``, optional
        Where the lesion is (restricts the depth nodes to lesion pixels).
    frequency_domain : bool
        Convolve by the closed-form transfer function (:func:`spread_transfer`, FFT grid padded by the kernel's
        :data:`TAIL_MASS` radius) where the kernel is wider than :data:`SUBSAMPLED_PX`; False: the real-space
        kernel of :func:`lesion_kernel` (8 slab images, truncated at half the image) as before.
    min_rms_px : float
        Skip rule: where the kernel's RMS radius is below this many pixels the convolution is skipped (the
        kernel is then a near-δ; the error is bounded by the kernel mass off the centre pixel, reported in
        ``stats``).
    halo : bool
        Add the side-wall loss of an absorbing lesion (module docstring, item 7: the dark halo outside its edge;
        needs ``lesion_props``, zero at wavelengths where the lesion is not absorbing). False: the
        contrast-conserving top kernel alone (the model before issue 14).
    lesion_thickness_mm : float, optional
        Lesion thickness [mm] > 0: the depth range [z, z + thickness] beside the lesion whose optics set the wall
        kernel (None: :data:`SAMPLED_DEPTH_MARGIN_MM`).

    Returns
    -------
    Tensor ``(B, L, H, W)``
    """
    if with_lesion.shape != background.shape or with_lesion.dim() != 4:
        raise ShapeError(
            f"apply_lateral_spread: with_lesion {tuple(with_lesion.shape)} and background "
            f"{tuple(background.shape)} must both be (B, L, H, W)"
        )
    stats = stats if stats is not None else {}
    delta = with_lesion - background
    with torch.no_grad():
        contrast = (delta != 0).any(1)  # (B, H, W): pixels with lesion contrast at some wavelength
    if not bool(contrast.any()):
        stats["lateral"] = "skipped: no lesion contrast"
        return with_lesion
    B, L, H, W = delta.shape
    depth = torch.as_tensor(depth_mm, dtype=delta.dtype, device=delta.device)
    if depth.dim() == 0:
        bins = [(float(depth), None)]
    else:
        if depth.shape != (B, H, W):
            raise ShapeError(
                f"apply_lateral_spread: depth map must be (B, H, W) = {(B, H, W)}; got {tuple(depth.shape)}"
            )
        # linear interpolation between depth nodes spaced depth_bin_mm: a pixel at f = depth/bin nodes sends
        # (1 − w) of its contrast through the kernel of node ⌊f⌋ and w = f − ⌊f⌋ through that of ⌊f⌋ + 1, so the
        # image is continuous in the depth map and w carries its gradient
        f = depth / depth_bin_mm
        lo = torch.floor(f.detach())
        w = f - lo
        inside = torch.ones_like(lo, dtype=torch.bool) if lesion_mask is None else (lesion_mask.detach() > 0)
        nodes = torch.unique(torch.cat([lo[inside], lo[inside] + 1]))
        bins = []
        for v in nodes.tolist():
            weight = ((lo == v) & inside).to(w.dtype) * (1.0 - w) + ((lo + 1 == v) & inside).to(w.dtype) * w
            if depth.requires_grad or bool((weight != 0).any()):
                bins.append((v * depth_bin_mm, weight))
    out = background.clone()
    rest = delta if depth.dim() else None  # contrast not yet assigned to a node (depth maps)
    stats["lateral_bins"] = []
    cap = (min(H, W) - 1) // 2
    # the columns that hold the lesion (its 1-D contrast is not zero there): the wall term lives outside them. A
    # soft mask's edge pixel holds the whole (black) lesion column, so the mask value itself would double-count it.
    m = contrast.to(delta.dtype)
    for z, where in bins:
        part = delta if where is None else delta * where[:, None]
        if rest is not None:
            rest = rest - part
        with torch.no_grad():
            nz = (contrast if where is None else contrast & (where != 0)).any(0)  # (H, W)
            rows, cols = nz.any(-1).nonzero(), nz.any(-2).nonzero()
        if rows.numel() == 0:
            if frequency_domain:
                continue
            rows, cols = torch.tensor([0, H - 1]), torch.tensor([0, W - 1])  # real-space path: as before
        box = [int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1]  # contrast bounding box
        info = dict(depth_mm=z)
        wm = (
            wall_model(background_props, z, pixel_pitch_mm, lesion_props, thickness_mm=lesion_thickness_mm)
            if halo
            else None
        )
        if wm is not None and cap >= 1:
            # the side-wall loss lives outside the lesion, within G's tail radius of it: computed on the contrast
            # box ± that radius (G's 1/ρ tail usually reaches the cap: then on the whole image)
            g_tail = wm.tail_radius_px(TAIL_MASS, cap)
            y0, y1 = max(0, box[0] - g_tail), min(H, box[1] + g_tail)
            x0, x1 = max(0, box[2] - g_tail), min(W, box[3] + g_tail)
            f = wm.coarsening(pixel_pitch_mm, min(y1 - y0, x1 - x0))
            info.update(halo_pad_px=g_tail, halo_window=(y0, y1, x0, x1), halo_coarsening=f)
            mw = m[:, y0:y1, x0:x1]
            if f == 1:
                wall = wall_source(part[..., y0:y1, x0:x1], mw, wm, g_tail)
                part = part.clone()  # delta / the node's share: not modified in place
                part[..., y0:y1, x0:x1] += wall
                box = [y0, y1, x0, x1]
            else:
                # K ∗ ((1 − m) S) = K ∗ S − K ∗ (m S): S is smooth on the scale h ≥ HALO_SAMPLES_PER_H coarse
                # pixels, so G and K ∗ S go through a grid f times coarser; m S lives on the lesion (its box)
                hh, ww = y1 - y0, x1 - x0
                wmc = wm.at_pitch(pixel_pitch_mm * f)
                sc = wall_capture(coarsen(part[..., y0:y1, x0:x1], f), coarsen(mw[:, None], f)[:, 0], wmc, g_tail // f)
                part = part.clone()
                part[..., y0:y1, x0:x1] -= mw[:, None] * refine(sc, f, hh, ww)
                kmc = kernel_model(background_props, z, pixel_pitch_mm * f, lesion=lesion_props)
                kpad = kmc.tail_radius_px(TAIL_MASS, max(1, min(sc.shape[-2:]) - 1))
                ks = refine(spread_transfer(sc, kmc, kpad), f, hh, ww)
                out[..., y0:y1, x0:x1] += ks  # out is this function's own copy
        if frequency_domain:
            km = kernel_model(background_props, z, pixel_pitch_mm, lesion=lesion_props)
            tail = km.tail_radius_px(TAIL_MASS, min(cap, km.radius_px(6.0)))
            if tail > SUBSAMPLED_PX and float((1.0 - km.ballistic).max()) ** 0.5 * tail >= min_rms_px:
                # only the window of the contrast's bounding box ± the tail radius is convolved (outside it the
                # spread contrast is below TAIL_MASS of the contrast); reflect padding of that window equals the
                # image's reflect border: a window side inside the image has ≥ tail zero pixels next to it
                y0, y1 = max(0, box[0] - tail), min(H, box[1] + tail)
                x0, x1 = max(0, box[2] - tail), min(W, box[3] + tail)
                blurred = spread_transfer(part[..., y0:y1, x0:x1], km, tail)
                stats["lateral_bins"].append(
                    dict(info, skipped=False, path="transfer", pad_px=tail, window=(y0, y1, x0, x1))
                )
                out[..., y0:y1, x0:x1] += blurred  # out is this function's own copy
                continue
            kcap = tail
        else:
            kcap = cap
        kernel = lesion_kernel(background_props, z, pixel_pitch_mm, max_radius_px=kcap, lesion=lesion_props)
        rms = kernel_rms_radius_mm(kernel, pixel_pitch_mm) / pixel_pitch_mm
        if float(rms.max()) < min_rms_px:
            c = kernel.shape[-1] // 2
            stats["lateral_bins"].append(dict(info, skipped=True, off_centre_mass=float(1 - kernel[:, c, c].min())))
            out = out + part
            continue
        blurred = spread(part, kernel)
        stats["lateral_bins"].append(dict(info, skipped=False, rms_px=float(rms.max()), kernel_px=kernel.shape[-1]))
        out = out + blurred
    return out if rest is None else out + rest
