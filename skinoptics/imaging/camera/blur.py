"""Lens blur: a Gaussian [mm at the skin plane] or a given point-spread function, kornia filters or FFT.

Functions (kornia style) :func:`psf_blur`, :func:`gaussian_psf_blur`, :func:`lens_blur` and the Module twin
:class:`LensBlur`. :mod:`skinoptics.imaging.lateral` uses :func:`psf_blur` for the lateral light spread.
"""

from __future__ import annotations

import math

import kornia
import torch
from torch import nn

from ...errors import ShapeError, ValidationError
from .checks import check_image, check_positive

__all__ = ["psf_blur", "gaussian_psf_blur", "lens_blur", "LensBlur", "FFT_MIN_KERNEL_PSF", "FFT_MIN_KERNEL_GAUSSIAN"]

#: A general (non-separable) PSF switches from direct convolution to FFT at this kernel side [px]. Measured on the
#: 2-core CPU machine with kornia 0.9 (3-channel images): 256² direct/FFT 4.2/1.2 ms at 15 px; 1024² 95/56 ms at
#: 15 px, 68/63 ms at 9 px, 233/88 ms at 31 px.
FFT_MIN_KERNEL_PSF = 15
#: A Gaussian PSF uses kornia's separable filter (cost ∝ k) up to this kernel side [px], FFT above. Measured: 1024²
#: separable/FFT 41/88 ms at 31 px, 58/61 ms at 51 px, 107/71 ms at 101 px.
FFT_MIN_KERNEL_GAUSSIAN = 65


def psf_blur(
    image: torch.Tensor, kernel: torch.Tensor, *, method: str = "auto", border_type: str = "reflect"
) -> torch.Tensor:
    """Convolve an image with a point-spread function (true convolution: the kernel is flipped).

    Parameters
    ----------
    image : torch.Tensor
        ``(B, C, H, W)``.
    kernel : torch.Tensor
        ``(kH, kW)``, ``(1, kH, kW)`` or ``(B, kH, kW)`` PSF in pixels, odd sides (centred). It is used as given
        (normalise it to sum 1 to conserve energy).
    method : {"auto", "direct", "fft"}
        ``"direct"``: :func:`kornia.filters.filter2d`; ``"fft"``: :func:`kornia.filters.fft_conv`; ``"auto"``: FFT
        when the larger kernel side is >= :data:`FFT_MIN_KERNEL_PSF`.
    border_type : str
        Padding mode (kornia names); ``"reflect"`` mirrors about the edge pixel (kornia repeats the reflection
        periodically for kernels larger than the image).

    Returns
    -------
    torch.Tensor
        ``(B, C, H, W)``.
    """
    check_image(image, "image")
    if kernel.ndim == 2:
        kernel = kernel[None]
    if kernel.ndim != 3 or kernel.shape[0] not in (1, image.shape[0]):
        raise ShapeError(
            f"kernel must be (kH, kW), (1, kH, kW) or (B, kH, kW) with B={image.shape[0]}, got {tuple(kernel.shape)}"
        )
    kh, kw = kernel.shape[-2:]
    if kh % 2 == 0 or kw % 2 == 0:
        raise ShapeError(f"kernel sides must be odd so that the PSF is centred, got {kh}x{kw}")
    if not bool(torch.isfinite(kernel).all()):
        raise ValidationError("kernel", "non-finite values", "finite values")
    if method == "auto":
        method = "fft" if max(kh, kw) >= FFT_MIN_KERNEL_PSF else "direct"
    kernel = kernel.to(image)
    if method == "direct":
        return kornia.filters.filter2d(image, kernel, border_type=border_type, behaviour="conv")
    if method == "fft":
        return kornia.filters.fft_conv(image, kernel, border_type=border_type, behaviour="conv")
    raise ValidationError("method", method, "'auto', 'direct' or 'fft'", source="psf_blur")


def _gaussian_kernel_1d(sigma: torch.Tensor, radius: int) -> torch.Tensor:
    x = torch.arange(-radius, radius + 1, dtype=sigma.dtype, device=sigma.device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def gaussian_psf_blur(
    image: torch.Tensor, sigma_px, *, truncate: float = 4.0, method: str = "auto", border_type: str = "reflect"
) -> torch.Tensor:
    """Gaussian lens blur with standard deviation ``sigma_px`` [pixels] (differentiable in ``sigma_px``).

    Parameters
    ----------
    image : torch.Tensor
        ``(B, C, H, W)``.
    sigma_px : float or torch.Tensor
        Scalar standard deviation [px] (isotropic), > 0.
    truncate : float
        Kernel half-width ``ceil(truncate·σ)`` [px].
    method : {"auto", "direct", "fft"}
        ``"direct"``: :func:`kornia.filters.gaussian_blur2d` (separable); ``"fft"``: the same sampled, normalised
        kernel through :func:`kornia.filters.fft_conv`; ``"auto"``: FFT when the kernel side is
        >= :data:`FFT_MIN_KERNEL_GAUSSIAN`.

    Returns
    -------
    torch.Tensor
        ``(B, C, H, W)``.
    """
    check_image(image, "image")
    check_positive("sigma_px", sigma_px)
    check_positive("truncate", truncate)
    sigma = sigma_px if isinstance(sigma_px, torch.Tensor) else torch.tensor(float(sigma_px))
    sigma = sigma.to(image)
    if sigma.numel() != 1:
        raise ShapeError(f"sigma_px must be a scalar, got shape {tuple(sigma.shape)}")
    sigma = sigma.reshape(())
    radius = max(1, int(math.ceil(truncate * float(sigma.detach()))))
    size = 2 * radius + 1
    if method == "auto":
        method = "fft" if size >= FFT_MIN_KERNEL_GAUSSIAN else "direct"
    if method == "direct":
        s = sigma.reshape(1, 1).expand(image.shape[0], 2)
        return kornia.filters.gaussian_blur2d(image, (size, size), s, border_type=border_type)
    if method == "fft":
        k1 = _gaussian_kernel_1d(sigma, radius)
        return kornia.filters.fft_conv(
            image, (k1[:, None] * k1[None, :])[None], border_type=border_type, behaviour="conv"
        )
    raise ValidationError("method", method, "'auto', 'direct' or 'fft'", source="gaussian_psf_blur")


def lens_blur(
    image: torch.Tensor,
    *,
    sigma_mm=None,
    pixel_pitch_mm: float | None = None,
    psf: torch.Tensor | None = None,
    method: str = "auto",
) -> torch.Tensor:
    """Lens blur: a Gaussian of ``sigma_mm`` [mm at the skin plane], or a given PSF kernel [px]; or nothing.

    ``sigma_mm`` is converted to pixels with ``pixel_pitch_mm`` [mm/pixel]. Exactly one of ``sigma_mm`` and ``psf``
    may be given; with neither the image is returned unchanged.
    """
    if sigma_mm is not None and psf is not None:
        raise ValidationError("psf", "both sigma_mm and psf", "one of sigma_mm or psf")
    if psf is not None:
        return psf_blur(image, psf, method=method)
    if sigma_mm is None:
        return image
    if pixel_pitch_mm is None:
        raise ValidationError("pixel_pitch_mm", None, "(0, inf) mm/pixel, needed to convert sigma_mm")
    check_positive("pixel_pitch_mm", pixel_pitch_mm, "(0, inf) mm/pixel")
    check_positive("sigma_mm", sigma_mm, "(0, inf) mm")
    return gaussian_psf_blur(image, sigma_mm / pixel_pitch_mm, method=method)


class LensBlur(nn.Module):
    """Module twin of :func:`lens_blur`: a Gaussian of ``sigma_mm`` [mm at the skin plane] or a PSF kernel [px].

    Parameters
    ----------
    sigma_mm : float or torch.Tensor, optional
        Gaussian standard deviation [mm at the skin plane], > 0; a tensor may require grad.
    pixel_pitch_mm : float, optional
        Pixel pitch [mm/pixel], needed with ``sigma_mm``.
    psf : torch.Tensor, optional
        ``(kH, kW)`` PSF [px], odd sides, instead of the Gaussian.
    method : {"auto", "direct", "fft"}
        As for :func:`lens_blur`.

    Notes
    -----
    With neither ``sigma_mm`` nor ``psf`` the module is the identity. ``forward``: ``(B, C, H, W)`` →
    ``(B, C, H, W)``. The attributes may be changed after construction (e.g. a new ``sigma_mm`` in an optimisation).
    """

    def __init__(
        self, sigma_mm=None, pixel_pitch_mm: float | None = None, psf: torch.Tensor | None = None, method: str = "auto"
    ):
        super().__init__()
        if sigma_mm is not None and psf is not None:
            raise ValidationError("psf", "both sigma_mm and psf", "one of sigma_mm or psf", source="LensBlur")
        if sigma_mm is not None:
            check_positive("sigma_mm", sigma_mm, "(0, inf) mm")
        self.sigma_mm = sigma_mm
        self.pixel_pitch_mm = pixel_pitch_mm
        self.psf = psf
        self.method = method

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return lens_blur(
            image, sigma_mm=self.sigma_mm, pixel_pitch_mm=self.pixel_pitch_mm, psf=self.psf, method=self.method
        )

    def extra_repr(self) -> str:
        kind = "psf" if self.psf is not None else ("gaussian" if self.sigma_mm is not None else "none")
        return f"{kind}, method={self.method!r}"
