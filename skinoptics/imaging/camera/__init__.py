"""Dermatoscope camera: spectral reflectance image → RGB image.

The model, in the order the light meets it::

    reflectance R(λ) (B, L, H, W)  [apparent reflectance: diffuse + whatever specular the optics let through,
        │                           see dermoscopy_reflectance]
        ▼  spectral integration       raw_c = Σ_λ w_λ E(λ) R(λ) S_c(λ)                (B, 3, H, W)
        ▼  lens blur (PSF)            Gaussian (kornia) or a given kernel, FFT above a size threshold
        ▼  white balance, exposure    lin_c = exposure · raw_c / raw_c[white]      (white diffuser → exposure)
           (optional colour correction: a white-preserving 3x3 matrix to linear sRGB, folded into S_c)
        ▼  sensor noise (optional)    Poisson-Gaussian shot + read noise, Gaussian approximation
        ▼  saturation                 clip to [0, 1]
        ▼  response curve             sRGB transfer (kornia), gamma, or linear
    image (B, 3, H, W) in [0, 1]

Spectral data (illuminants, camera sensitivities, colour-matching functions) come from colour-science, are
resampled once onto the wavelength grid with colour's own interpolator for each dataset (the one
:meth:`colour.SpectralDistribution.align` uses) and are then held as tensors.

Modules, in that order:

========================  ==========================================================================================
:mod:`.checks`            argument checks shared by the modules below
:mod:`.quadrature`        quadrature weights, the projected (camera-matched) kernel
:mod:`.data`              illuminants, camera sensitivities, CIE observers (colour-science), camera-matched nodes
:mod:`.colorimetry`       spectral → raw, white balance, colour correction to linear sRGB
:mod:`.blur`              lens blur: Gaussian or PSF (functions and the :class:`LensBlur` Module)
:mod:`.sensor`            shot + read noise, response curves
:mod:`.optics`            dermoscopy optics: contact plate, cross-polariser (apparent reflectance)
:mod:`.camera`            :class:`Camera` (the Module chaining the stages), :class:`CameraGeometry`,
                          :class:`CameraOutput`
========================  ==========================================================================================

A new camera is a colour-science name (``colour.MSDS_CAMERA_SENSITIVITIES``) or a ``(3, L)`` tensor given to
:class:`Camera`; a new illuminant a key of ``colour.SDS_ILLUMINANTS`` or an ``(L,)`` tensor.
"""

from .blur import FFT_MIN_KERNEL_GAUSSIAN, FFT_MIN_KERNEL_PSF, LensBlur, gaussian_psf_blur, lens_blur, psf_blur
from .camera import Camera, CameraGeometry, CameraOutput
from .colorimetry import colour_correction_matrix, spectral_to_raw, white_balance_gains
from .data import (
    DEFAULT_COLOUR_CORRECTION,
    DEFAULT_ILLUMINANT,
    DEFAULT_SENSITIVITIES,
    camera_matched_wavelengths,
    default_colour_correction,
    load_illuminant,
    load_sensitivities,
)
from .optics import (
    DEFAULT_EXTINCTION_RATIO,
    ContactPlate,
    analyser_factors,
    dermoscopy_reflectance,
    specular_fraction,
)
from .quadrature import DEFAULT_PROJECTED_RANGE_NM, PROJECTED_STEP_NM, projected_kernel, quadrature_weights
from .sensor import add_sensor_noise, apply_response, gamma_encode, srgb_encode

__all__ = [
    "Camera",
    "CameraGeometry",
    "CameraOutput",
    "ContactPlate",
    "DEFAULT_ILLUMINANT",
    "DEFAULT_SENSITIVITIES",
    "DEFAULT_COLOUR_CORRECTION",
    "default_colour_correction",
    "DEFAULT_PROJECTED_RANGE_NM",
    "PROJECTED_STEP_NM",
    "FFT_MIN_KERNEL_PSF",
    "FFT_MIN_KERNEL_GAUSSIAN",
    "quadrature_weights",
    "projected_kernel",
    "camera_matched_wavelengths",
    "load_illuminant",
    "load_sensitivities",
    "spectral_to_raw",
    "white_balance_gains",
    "colour_correction_matrix",
    "lens_blur",
    "LensBlur",
    "gaussian_psf_blur",
    "psf_blur",
    "add_sensor_noise",
    "apply_response",
    "srgb_encode",
    "gamma_encode",
    "dermoscopy_reflectance",
    "analyser_factors",
    "specular_fraction",
    "DEFAULT_EXTINCTION_RATIO",
]
