"""The camera Module: geometry, output, and :class:`Camera` that chains the stages of this package.

Camera geometry
---------------
The dermatoscope images the skin plane at the working distance ``d`` (6 mm in VCT-Derma). The field of view at the
skin ``FOV`` [mm] (its width) and the number of pixels ``W`` give the pixel pitch ``p = FOV / W`` [mm/pixel] (square
pixels); the full angular field is ``2·atan(FOV / (2 d))``. This is a pinhole model at a fixed focus: no distortion,
no vignetting (cos⁴ fall-off), no depth of field. Lens blur is given in mm at the skin plane and converted to pixels
with ``p``. The default field (10 mm over 256 pixels) is a choice of this package, not a VCT-Derma value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from ...errors import ShapeError, ValidationError
from .blur import lens_blur
from .checks import check_image, check_positive, check_spectral_range, check_wavelengths, finite_range
from .colorimetry import colour_correction_matrix, white_balance_gains
from .data import (
    DEFAULT_ILLUMINANT,
    DEFAULT_SENSITIVITIES,
    default_colour_correction,
    load_illuminant,
    load_sensitivities,
    observer_name,
)
from .quadrature import DEFAULT_PROJECTED_RANGE_NM, fine_grid, projected_kernel, quadrature_weights
from .sensor import add_sensor_noise, apply_response

__all__ = ["Camera", "CameraGeometry", "CameraOutput"]


@dataclass(frozen=True)
class CameraGeometry:
    """Imaging geometry: working distance, field of view at the skin and pixel count → pixel pitch.

    Attributes
    ----------
    field_of_view_mm : float
        Width of the imaged skin area [mm] (along W).
    image_size : tuple[int, int]
        ``(H, W)`` pixels.
    working_distance_mm : float
        Lens-to-skin distance [mm] (6 mm in VCT-Derma).
    """

    field_of_view_mm: float = 10.0
    image_size: tuple[int, int] = (256, 256)
    working_distance_mm: float = 6.0

    def __post_init__(self):
        size = self.image_size
        if isinstance(size, int):
            object.__setattr__(self, "image_size", (size, size))
            size = self.image_size
        if len(size) != 2 or any((not isinstance(s, (int, np.integer))) or s < 1 for s in size):
            raise ValidationError("image_size", size, "(H, W) positive integers", source="CameraGeometry")
        for f in ("field_of_view_mm", "working_distance_mm"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0):
                raise ValidationError(f, v, "(0, inf) mm", source="CameraGeometry")

    @classmethod
    def from_angle(cls, full_angle_deg: float, image_size=(256, 256), working_distance_mm: float = 6.0):
        """Geometry from the full angular field of view [deg]: ``FOV = 2 d tan(θ/2)``."""
        if not (0.0 < full_angle_deg < 180.0):
            raise ValidationError("full_angle_deg", full_angle_deg, "(0, 180) deg", source="CameraGeometry")
        fov = 2.0 * working_distance_mm * math.tan(math.radians(full_angle_deg) / 2.0)
        return cls(fov, image_size, working_distance_mm)

    @property
    def pixel_pitch_mm(self) -> float:
        """Pixel pitch at the skin plane [mm/pixel] = FOV / W."""
        return self.field_of_view_mm / self.image_size[1]

    @property
    def field_of_view_height_mm(self) -> float:
        """Height of the imaged area [mm] = pitch · H."""
        return self.pixel_pitch_mm * self.image_size[0]

    @property
    def angular_field_of_view_deg(self) -> float:
        """Full angular field of view (width) [deg] = 2 atan(FOV / 2d)."""
        return math.degrees(2.0 * math.atan(self.field_of_view_mm / (2.0 * self.working_distance_mm)))


class CameraOutput(NamedTuple):
    """What :meth:`Camera.capture` returns.

    Attributes
    ----------
    image : torch.Tensor
        ``(B, 3, H, W)`` in [0, 1], after saturation and the response curve.
    linear : torch.Tensor
        ``(B, 3, H, W)`` linear, white-balanced, exposed (and noisy) values *before* the saturation clip.
    saturated : torch.Tensor
        ``(B, 3, H, W)`` bool, where ``linear`` was outside [0, 1].
    """

    image: torch.Tensor
    linear: torch.Tensor
    saturated: torch.Tensor


class Camera(nn.Module):
    """Dermatoscope camera: spectral reflectance image ``(B, L, H, W)`` → RGB image ``(B, 3, H, W)`` in [0, 1].

    Parameters
    ----------
    wavelengths : torch.Tensor
        ``(L,)`` grid [nm], strictly increasing, inside the data range of the illuminant and sensitivities
        (380-780 nm for the defaults). Its dtype/device set those of the held spectral tensors; :meth:`to` moves them.
    illuminant : str or torch.Tensor
        Name in :data:`colour.SDS_ILLUMINANTS` (default ``"LED-B3"``, a white LED; ``"D65"`` etc.) or an ``(L,)``
        tensor.
    sensitivities : str or torch.Tensor
        ``"Nikon 5100 (NPL)"`` (default) or another key of :data:`colour.MSDS_CAMERA_SENSITIVITIES` (camera RGB), a
        CIE observer (``"cie1931"``: XYZ → linear sRGB, see :func:`load_sensitivities`) or a ``(3, L)`` tensor.
    exposure : float or torch.Tensor
        Linear value of a perfect white diffuser after white balance (1 puts it at saturation). A tensor (scalar or
        ``(B,)``) may require grad.
    white_balance : bool
        Per-channel gains so that the white diffuser is neutral; otherwise one gain (white's largest channel = 1).
    response : {"srgb", "gamma", "linear"}
        Response curve after saturation.
    gamma : float
        Exponent for ``response="gamma"`` (output = linear^(1/gamma)).
    blur_sigma_mm : float or torch.Tensor, optional
        Gaussian lens blur [mm at the skin plane].
    psf : torch.Tensor, optional
        Lens PSF kernel ``(kH, kW)`` [px] instead of the Gaussian.
    geometry : CameraGeometry, optional
        Sets the pixel pitch for ``blur_sigma_mm``; default ``CameraGeometry()`` (10 mm field, 256², 6 mm).
    noise : bool
        Add shot + read noise (:func:`add_sensor_noise`).
    full_well_electrons, read_noise_electrons : float
        Noise parameters [e⁻].
    quadrature : {"trapezoid", "riemann", "projected"}
        Spectral quadrature (module docstring): the sampled rules of :func:`quadrature_weights`, or ``"projected"``
        (camera curves integrated on a 1 nm grid against the piecewise-linear reflectance; needs L >= 2 nodes).
    spectral_range_nm : (float, float), optional
        Integration range [nm] of ``"projected"``: default 400-700 nm, widened to the first and last node where
        they lie outside it; the reflectance is held constant beyond the outer nodes. Every node must lie inside
        the range. Only for ``"projected"``.
    colour_correction : bool, optional
        Map white-balanced camera RGB to linear sRGB with a 3x3 matrix fitted on the ColorChecker
        (:func:`colour_correction_matrix`); folded into :attr:`sensitivities`. Camera sensitivities only. Default
        (None): :func:`~skinoptics.imaging.camera.data.default_colour_correction`, i.e.
        :data:`~skinoptics.imaging.camera.data.DEFAULT_COLOUR_CORRECTION` (on) for camera sensitivities with white
        balance, off for a CIE observer or without white balance.

    Notes
    -----
    Colour space of the output: with a camera's sensitivities and no colour correction the image is white-balanced
    *camera RGB* with the chosen response curve (what a linear camera model gives; the ColorChecker then differs from
    colorimetric sRGB by a mean ΔE00 of about 6); with ``colour_correction=True`` (mean ΔE00 about 0.7-0.9 on the
    ColorChecker) or ``sensitivities="cie1931"`` it is sRGB, which :func:`skinoptics.imaging.colour.srgb_to_lab`
    expects.

    Saturation: the linear values are clipped to [0, 1] before the response curve because a sensor pixel saturates at
    its full well (and cannot record negative charge); the gradient is zero where a pixel is clipped.
    :meth:`capture` also returns the pre-clip linear values.
    """

    def __init__(
        self,
        wavelengths,
        *,
        illuminant=DEFAULT_ILLUMINANT,
        sensitivities=DEFAULT_SENSITIVITIES,
        exposure=1.0,
        white_balance: bool = True,
        response: str = "srgb",
        gamma: float = 2.2,
        blur_sigma_mm=None,
        psf: torch.Tensor | None = None,
        geometry: CameraGeometry | None = None,
        noise: bool = False,
        full_well_electrons: float = 10000.0,
        read_noise_electrons: float = 5.0,
        quadrature: str = "trapezoid",
        colour_correction: bool | None = None,
        spectral_range_nm: tuple[float, float] | None = None,
    ):
        super().__init__()
        wl = check_wavelengths(wavelengths)
        if colour_correction is None:
            colour_correction = default_colour_correction(sensitivities, white_balance)
        _check_options(
            wl,
            illuminant=illuminant,
            sensitivities=sensitivities,
            exposure=exposure,
            white_balance=white_balance,
            response=response,
            blur_sigma_mm=blur_sigma_mm,
            psf=psf,
            full_well_electrons=full_well_electrons,
            read_noise_electrons=read_noise_electrons,
            quadrature=quadrature,
            colour_correction=colour_correction,
            spectral_range_nm=spectral_range_nm,
        )
        self.geometry = geometry if geometry is not None else CameraGeometry()
        self.illuminant_name = illuminant if isinstance(illuminant, str) else "custom"
        self.sensitivities_name = sensitivities if isinstance(sensitivities, str) else "custom"
        self.quadrature = quadrature
        fine, self.spectral_range_nm = _integration_grid(wl, quadrature, spectral_range_nm)
        grid = wl if fine is None else fine.to(wl.dtype)  # white balance, colour correction: on the fine grid
        E, S, w, self.colour_correction_matrix = _camera_curves(
            illuminant, sensitivities, grid, "trapezoid" if fine is not None else quadrature, colour_correction
        )
        if self.colour_correction_matrix is not None:
            self.colour_correction_matrix = self.colour_correction_matrix.to(wl.device)
        kernel, E, S, w = _node_kernel(wl, E, S, w, fine)
        self.register_buffer("wavelengths", wl)
        self.register_buffer("illuminant", E)  # (L,) on the nodes (informative for "projected")
        self.register_buffer("sensitivities", S)  # (3, L) after colour correction, on the nodes
        self.register_buffer("weights", w)
        #: (3, L) weights [E·S units × nm] applied to R(λ_i): raw_c = Σ_i kernel[c, i] R(λ_i)
        self.register_buffer("kernel", kernel)
        self.register_buffer("gains", _white_gains(kernel, white_balance))
        self.exposure = exposure
        self.response = response
        self.gamma = gamma
        self.blur_sigma_mm = blur_sigma_mm
        self.psf = psf
        self.noise = noise
        self.full_well_electrons = full_well_electrons
        self.read_noise_electrons = read_noise_electrons

    @property
    def pixel_pitch_mm(self) -> float:
        """Pixel pitch at the skin [mm/pixel] from :attr:`geometry`."""
        return self.geometry.pixel_pitch_mm

    def linear(self, reflectance: torch.Tensor) -> torch.Tensor:
        """Noise-free linear image ``(B, 3, H, W)``: spectral integration, lens blur, white balance, exposure."""
        check_image(reflectance, "reflectance")
        L = self.wavelengths.numel()
        if reflectance.shape[1] != L:
            raise ShapeError(
                f"reflectance must be (B, L, H, W) with L={L} (the camera's wavelength grid), "
                f"got {tuple(reflectance.shape)}"
            )
        lo, hi = finite_range(reflectance)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValidationError("reflectance", "non-finite values", "finite values >= 0", source="Camera")
        if lo < 0:
            raise ValidationError("reflectance", f"min {lo:.4g}", "[0, inf)", source="Camera")
        raw = torch.einsum("cl,blhw->bchw", self.kernel.to(reflectance), reflectance)
        raw = lens_blur(raw, sigma_mm=self.blur_sigma_mm, pixel_pitch_mm=self.pixel_pitch_mm, psf=self.psf)
        exposure = self.exposure
        if isinstance(exposure, torch.Tensor) and exposure.ndim == 1:
            exposure = exposure[:, None, None, None]
        gains = self.gains.to(raw)[None, :, None, None]
        return raw * gains * exposure

    def capture(self, reflectance: torch.Tensor, generator: torch.Generator | None = None) -> CameraOutput:
        """Full pipeline; returns the image, the pre-clip linear values and the saturation mask.

        Parameters
        ----------
        reflectance : torch.Tensor
            ``(B, L, H, W)`` apparent spectral reflectance (>= 0), e.g. from :func:`dermoscopy_reflectance`.
        generator : torch.Generator, optional
            Seeded generator for the noise (only used when ``noise=True``).
        """
        lin = self.linear(reflectance)
        if self.noise:
            lin = add_sensor_noise(
                lin,
                full_well_electrons=self.full_well_electrons,
                read_noise_electrons=self.read_noise_electrons,
                generator=generator,
            )
        saturated = (lin < 0) | (lin > 1)
        image = apply_response(lin.clamp(0.0, 1.0), self.response, self.gamma)
        return CameraOutput(image, lin, saturated)

    def forward(self, reflectance: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(B, L, H, W)`` reflectance → ``(B, 3, H, W)`` image in [0, 1] (see :meth:`capture`)."""
        return self.capture(reflectance, generator).image

    def white_image(self, height: int = 1, width: int = 1) -> torch.Tensor:
        """Image of a perfect white diffuser (R = 1 at every wavelength), ``(1, 3, height, width)``."""
        ones = torch.ones(
            1, self.wavelengths.numel(), height, width, dtype=self.wavelengths.dtype, device=self.wavelengths.device
        )
        return self(ones)

    def extra_repr(self) -> str:
        return (
            f"L={self.wavelengths.numel()}, quadrature={self.quadrature!r}, illuminant={self.illuminant_name!r}, "
            f"sensitivities={self.sensitivities_name!r}, response={self.response!r}, "
            f"pitch={self.pixel_pitch_mm:.4g} mm/px"
        )


# ------------------------------------------------------------------------------------ Camera construction steps
def _check_options(
    wl: torch.Tensor,
    *,
    illuminant,
    sensitivities,
    exposure,
    white_balance,
    response,
    blur_sigma_mm,
    psf,
    full_well_electrons,
    read_noise_electrons,
    quadrature,
    colour_correction,
    spectral_range_nm,
) -> None:
    """Every check of :class:`Camera`'s arguments that needs no spectral data."""
    if quadrature not in ("trapezoid", "riemann", "projected"):
        raise ValidationError("quadrature", quadrature, "'trapezoid', 'riemann' or 'projected'", source="Camera")
    if spectral_range_nm is not None and quadrature != "projected":
        raise ValidationError(
            "spectral_range_nm", spectral_range_nm, "None unless quadrature='projected'", source="Camera"
        )
    if quadrature == "projected" and wl.numel() < 2:
        raise ValidationError(
            "wavelengths", f"{wl.numel()} node", ">= 2 nodes for quadrature='projected'", source="Camera"
        )
    if response not in ("srgb", "gamma", "linear"):
        raise ValidationError("response", response, "'srgb', 'gamma' or 'linear'", source="Camera")
    check_positive("exposure", exposure, "(0, inf)")
    if blur_sigma_mm is not None:
        check_positive("blur_sigma_mm", blur_sigma_mm, "(0, inf) mm")
    if blur_sigma_mm is not None and psf is not None:
        raise ValidationError("psf", "both blur_sigma_mm and psf", "one of blur_sigma_mm or psf", source="Camera")
    check_positive("full_well_electrons", full_well_electrons, "(0, inf) electrons")
    check_positive("read_noise_electrons", read_noise_electrons, "[0, inf) electrons", allow_zero=True)
    if quadrature == "projected" and (isinstance(illuminant, torch.Tensor) or isinstance(sensitivities, torch.Tensor)):
        raise ValidationError(
            "quadrature",
            quadrature,
            "'trapezoid' or 'riemann' with tensor illuminant or "
            "sensitivities (the projected rule resamples them on a 1 nm grid)",
            source="Camera",
        )
    if colour_correction:
        if not white_balance:
            raise ValidationError("colour_correction", True, "False when white_balance=False", source="Camera")
        if isinstance(sensitivities, str) and observer_name(sensitivities) is not None:
            raise ValidationError("colour_correction", True, "False for a CIE observer (already sRGB)", source="Camera")


def _integration_grid(wl: torch.Tensor, quadrature: str, spectral_range_nm):
    """``(fine, (lo, hi))``: the 1 nm grid [nm] (float64) of the projected rule and its range, or ``(None, span of
    the nodes)`` for the sampled rules."""
    if quadrature != "projected":
        return None, (float(wl[0]), float(wl[-1]))
    nodes = wl.detach().cpu().double().numpy()
    if spectral_range_nm is None:
        lo = min(DEFAULT_PROJECTED_RANGE_NM[0], float(nodes[0]))
        hi = max(DEFAULT_PROJECTED_RANGE_NM[1], float(nodes[-1]))
    else:
        lo, hi = check_spectral_range(spectral_range_nm, "Camera")
        if nodes[0] < lo or nodes[-1] > hi:
            raise ValidationError(
                "wavelengths",
                f"[{nodes[0]:g}, {nodes[-1]:g}] nm",
                f"nodes inside spectral_range_nm [{lo:g}, {hi:g}] nm",
                source="Camera",
            )
    return torch.as_tensor(fine_grid(nodes, lo, hi)), (lo, hi)


def _camera_curves(illuminant, sensitivities, grid: torch.Tensor, quadrature: str, colour_correction: bool):
    """Illuminant ``(L,)``, sensitivities ``(3, L)`` (colour-corrected and white-balanced when asked), weights ``(L,)``
    [nm] on ``grid``, and the colour-correction matrix ``(3, 3)`` or None."""
    E = load_illuminant(illuminant, grid)
    S = load_sensitivities(sensitivities, grid, illuminant=E, quadrature=quadrature)
    w = quadrature_weights(grid, quadrature)
    if not colour_correction:
        return E, S, w, None
    m = colour_correction_matrix(S, E, w, grid, quadrature)
    return E, m @ (white_balance_gains(E, S, w)[:, None] * S), w, m


def _node_kernel(wl: torch.Tensor, E: torch.Tensor, S: torch.Tensor, w: torch.Tensor, fine: torch.Tensor | None):
    """The per-node kernel ``(3, L)`` and the illuminant, sensitivities and weights on the nodes ``wl``.

    Sampled rules (``fine`` None): ``kernel = S E w``. Projected: :func:`projected_kernel` on ``fine``, the curves
    interpolated onto the nodes (informative only)."""
    if fine is None:
        return S * (E * w)[None, :], E, S, w
    nodes, fn = wl.detach().cpu().double().numpy(), fine.numpy()
    kernel = torch.as_tensor(
        projected_kernel(nodes, E.double().numpy(), S.double().numpy(), fn), dtype=wl.dtype, device=wl.device
    )

    def at_nodes(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.interp(nodes, fn, x), dtype=wl.dtype, device=wl.device)

    return (
        kernel,
        at_nodes(E.double().numpy()),
        torch.stack([at_nodes(c) for c in S.double().numpy()]),
        quadrature_weights(wl),
    )


def _white_gains(kernel: torch.Tensor, white_balance: bool) -> torch.Tensor:
    """``(3,)`` gains from the white response ``Σ_i kernel[c, i]``: per channel, or one (largest channel → 1)."""
    white = kernel.sum(-1)
    if bool((white <= 0).any()):
        raise ValidationError(
            "white response",
            white.tolist(),
            "> 0 in every channel",
            source="Camera",
            hint="illuminant and sensitivities do not overlap on this grid",
        )
    return 1.0 / white if white_balance else (1.0 / white.max()).expand(3).clone()
