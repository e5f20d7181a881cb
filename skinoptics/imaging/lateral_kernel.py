"""The depth-dependent sensitivity kernel of lateral light transport and its convolution (real space or closed-form
transfer function). Used by :mod:`skinoptics.imaging.lateral` (the one lateral-transport path) and
:mod:`skinoptics.imaging.halo` (the side-wall term).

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
    "KernelModel",
    "kernel_model",
    "lesion_kernel",
    "kernel_rms_radius_mm",
    "spread",
    "pixel_transfer",
    "spread_transfer",
    "SAMPLED_DEPTH_MARGIN_MM",
    "SUBSAMPLED_PX",
    "TAIL_MASS",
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
        scale = float((self.depth_mm + self.z0 + 2 * self.zb).detach().max())
        tail = float((1.0 / self.mueff.detach().clamp_min(1e-6)).min())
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
    rings = (0,) if float((nyq / zero).detach().abs().max()) <= ALIAS_TOL else (-1, 0, 1)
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
