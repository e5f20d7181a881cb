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

Known limit (measured): Monte Carlo images show a dark halo *outside* the lesion edge, where light that entered
the skin next to the lesion is absorbed through its sides. A contrast-conserving kernel (Σ K = 1) cannot
produce that extra loss; see the validation table in the README.

It is measured against the Monte Carlo reflectance image of a finite lesion by ``skinoptics validate``.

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

__all__ = ["homogenised_optics", "lesion_kernel", "kernel_rms_radius_mm", "apply_lateral_spread", "spread",
           "SAMPLED_DEPTH_MARGIN_MM"]

SAMPLED_DEPTH_MARGIN_MM = 0.25
#: Kernel pixels within this many pixels of the axis are averaged over 3×3 sub-samples.
SUBSAMPLED_PX = 8
#: Radial profile samples per pixel of :func:`lesion_kernel` (0: evaluate every pixel directly).
RADIAL_SAMPLES_PER_PX = 4
#: Wavelengths convolved at once in the FFT path (bounds memory).
FFT_WAVELENGTH_CHUNK = 4


def homogenised_optics(background: OpticalProperties, depth_mm: float, margin_mm: float = SAMPLED_DEPTH_MARGIN_MM):
    """Thickness-weighted mean mua and mus' [1/mm] of an unbatched ``(L, N)`` stack over [0, depth + margin] mm.

    Returns ``(mua, musp, n_top, n_above)``, each ``(L,)``.
    """
    if background.batch_shape != torch.Size():
        raise ShapeError(f"homogenised_optics: needs an unbatched (L, N) stack; got batch {tuple(background.batch_shape)}")
    thk = background.thickness  # (L, N)
    z_bot = torch.cumsum(thk, -1)
    z_top = z_bot - thk
    zmax = depth_mm + margin_mm
    w = (torch.minimum(z_bot, torch.full_like(z_bot, zmax)) - z_top).clamp_min(0.0)
    wsum = w.sum(-1).clamp_min(1e-12)
    mua = (w * background.mua).sum(-1) / wsum
    musp = (w * background.musp).sum(-1) / wsum
    return mua, musp, background.n[..., 0], background.n_above


def lesion_kernel(background: OpticalProperties, depth_mm: float, pixel_pitch_mm: float, *,
                  max_radius_px: int | None = None, truncate: float = 6.0,
                  lesion: OpticalProperties | None = None, images: int = 8,
                  radial_samples_per_px: int = RADIAL_SAMPLES_PER_PX) -> Tensor:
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
    absorbing = None
    if lesion is not None:
        absorbing = (lesion.mua[..., 0] >= lesion.musp[..., 0])  # (L,)
        if lesion.mua.shape[-2] != background.mua.shape[-2]:
            raise ShapeError(f"lesion_kernel: lesion has {lesion.mua.shape[-2]} wavelengths, background "
                             f"{background.mua.shape[-2]}")
    use_slab = absorbing is not None and bool(absorbing.any())
    mua, musp, n_top, n_above = homogenised_optics(background, depth_mm)
    if use_slab:  # the slab above an absorbing lesion: only the tissue between the surface and the lesion top
        s_mua, s_musp, _, _ = homogenised_optics(background, max(depth_mm, 1e-4), margin_mm=0.0)
        mua = torch.where(absorbing, s_mua, mua)
        musp = torch.where(absorbing, s_musp, musp)
    mut = mua + musp
    z0 = 1.0 / mut
    D = 1.0 / (3.0 * mut)
    mueff = torch.sqrt(3.0 * mua * mut)
    _, A = boundary_factor(n_top, n_above)
    zb = 2.0 * A * D
    scale = float((depth_mm + z0 + 2 * zb).max())
    tail = float((1.0 / mueff.clamp_min(1e-6)).min())
    radius = int(math.ceil(truncate * min(scale + tail, 5 * scale + 1e-9) / pixel_pitch_mm))
    radius = max(radius, 1)
    if max_radius_px is not None:
        radius = max(1, min(radius, int(max_radius_px)))
    dtype, device = mua.dtype, mua.device
    z = depth_mm
    a1 = ((z - z0) ** 2)[:, None, None] + (pixel_pitch_mm / 6) ** 2
    a2 = ((z + z0 + 2 * zb) ** 2)[:, None, None]
    m = mueff[:, None, None]

    def semi_infinite(rho2):  # (L, *, *) dipole fluence of the source and its image at squared distance rho2 [mm²]
        r1 = torch.sqrt(a1 + rho2)
        r2 = torch.sqrt(a2 + rho2)
        return (torch.exp(-m * r1) / r1 - torch.exp(-m * r2) / r2).clamp_min(0.0)

    if use_slab:
        # slab u ∈ [0, Ls] (u = z + z_b): zero fluence at the extrapolated surface u = 0 and at the absorbing lesion
        # top u = Ls; source at u0 = z_b + min(z0, d/2); images at ±u0 + 2kLs with alternating sign. The kernel is the
        # downward flux −D ∂φ/∂u at u = Ls (the light that the lesion takes away), Σ_k [f(Δ1) − f(Δ2)] with
        # f(Δ) = Δ (μ_eff + 1/r) e^{−μ_eff r}/r², Δ1 = Ls − u0 − 2kLs, Δ2 = Ls + u0 − 2kLs.
        Ls = (depth_mm + zb)[:, None, None]
        u0 = (zb + torch.clamp(z0, max=depth_mm / 2.0))[:, None, None]
        soft = (pixel_pitch_mm / 6) ** 2
        ks = torch.arange(-images, images + 1, dtype=dtype, device=device)

        d1 = (Ls - u0 - 2 * ks[:, None, None, None] * Ls).unsqueeze(-1)  # (2K+1, L, 1, 1, 1)
        d2 = (Ls + u0 - 2 * ks[:, None, None, None] * Ls).unsqueeze(-1)
        mk = m.unsqueeze(-1)

        def slab(rho2):  # rho2 (a, b) → (L, a, b); the image sum is one broadcast over k (no Python loop)
            J = 0.0
            for sign, delta in ((1.0, d1), (-1.0, d2)):
                rr = torch.sqrt(delta ** 2 + rho2.reshape(1, 1, *rho2.shape[-2:], 1) + soft)
                J = J + sign * (delta * (mk + 1.0 / rr) * torch.exp(-mk * rr) / rr ** 2).sum(0)
            return J[..., 0].clamp_min(0.0)

        sel = absorbing[:, None, None]

        def dipole(rho2):
            return torch.where(sel, slab(rho2), semi_infinite(rho2))
    else:
        dipole = semi_infinite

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
    phi = phi / phi.sum((-2, -1), keepdim=True)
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
        kp[:, : r + 1, Mw - r:] = kc[:, r:, :r]
        kp[:, Mh - r:, : r + 1] = kc[:, :r, r:]
        kp[:, Mh - r:, Mw - r:] = kc[:, :r, :r]
        kf = torch.fft.rfft2(kp)
        del kp
        xf = torch.fft.rfft2(x, s=(Mh, Mw))
        del x
        xf *= kf
        del kf
        y = torch.fft.irfft2(xf, s=(Mh, Mw))
        out[:, sl] = y[..., r:r + H, r:r + W]
    return out


def kernel_rms_radius_mm(kernel: Tensor, pixel_pitch_mm: float) -> Tensor:
    """RMS radius √(Σ K ρ²) [mm] of each ``(L, k, k)`` kernel slice."""
    k = kernel.shape[-1]
    r = (torch.arange(k, dtype=kernel.dtype, device=kernel.device) - k // 2) * pixel_pitch_mm
    rho2 = r[:, None] ** 2 + r[None, :] ** 2
    return torch.sqrt((kernel * rho2).sum((-2, -1)))


def apply_lateral_spread(with_lesion: Tensor, background: Tensor, background_props: OpticalProperties, depth_mm,
                         pixel_pitch_mm: float, *, lesion_mask: Tensor | None = None, depth_bin_mm: float = 0.005,
                         min_rms_px: float = 0.5, stats: dict | None = None,
                         lesion_props: OpticalProperties | None = None) -> Tensor:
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
    min_rms_px : float
        Skip rule: where the kernel's RMS radius is below this many pixels the convolution is skipped (the
        kernel is then a near-δ; the error is bounded by the kernel mass off the centre pixel, reported in
        ``stats``).

    Returns
    -------
    Tensor ``(B, L, H, W)``
    """
    if with_lesion.shape != background.shape or with_lesion.dim() != 4:
        raise ShapeError(f"apply_lateral_spread: with_lesion {tuple(with_lesion.shape)} and background "
                         f"{tuple(background.shape)} must both be (B, L, H, W)")
    stats = stats if stats is not None else {}
    delta = with_lesion - background
    if not bool((delta != 0).any()):
        stats["lateral"] = "skipped: no lesion contrast"
        return with_lesion
    B, L, H, W = delta.shape
    depth = torch.as_tensor(depth_mm, dtype=delta.dtype, device=delta.device)
    if depth.dim() == 0:
        bins = [(float(depth), None)]
    else:
        if depth.shape != (B, H, W):
            raise ShapeError(f"apply_lateral_spread: depth map must be (B, H, W) = {(B, H, W)}; got {tuple(depth.shape)}")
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
    rest = delta.clone()
    stats["lateral_bins"] = []
    for z, where in bins:
        part = delta if where is None else delta * where[:, None]
        if where is not None:
            rest = rest - part
        kernel = lesion_kernel(background_props, z, pixel_pitch_mm, max_radius_px=(min(H, W) - 1) // 2,
                               lesion=lesion_props)
        rms = kernel_rms_radius_mm(kernel, pixel_pitch_mm) / pixel_pitch_mm
        if float(rms.max()) < min_rms_px:
            c = kernel.shape[-1] // 2
            stats["lateral_bins"].append(dict(depth_mm=z, skipped=True, off_centre_mass=float(1 - kernel[:, c, c].min())))
            out = out + part
            continue
        blurred = spread(part, kernel)
        stats["lateral_bins"].append(dict(depth_mm=z, skipped=False, rms_px=float(rms.max()), kernel_px=kernel.shape[-1]))
        out = out + blurred
    return out + (rest if depth.dim() else 0.0)
