"""Image formation: camera model, colour difference, lesion masks and image files.

This namespace re-exports the camera, colour, lesion and file helpers. Scene/spectral rendering and the lateral
point-spread model live in :mod:`skinoptics.imaging.scene`, :mod:`skinoptics.imaging.lateral` and
:mod:`skinoptics.imaging.dermatoscope`; import them from those modules.
"""

from .camera import (
    DEFAULT_COLOUR_CORRECTION,
    DEFAULT_ILLUMINANT,
    DEFAULT_SENSITIVITIES,
    FFT_MIN_KERNEL_GAUSSIAN,
    FFT_MIN_KERNEL_PSF,
    Camera,
    CameraGeometry,
    CameraOutput,
    ContactPlate,
    add_sensor_noise,
    apply_response,
    camera_matched_wavelengths,
    colour_correction_matrix,
    default_colour_correction,
    dermoscopy_reflectance,
    gamma_encode,
    gaussian_psf_blur,
    lens_blur,
    load_illuminant,
    load_sensitivities,
    projected_kernel,
    psf_blur,
    quadrature_weights,
    spectral_to_raw,
    srgb_encode,
    white_balance_gains,
)
from .colour import delta_e2000, safe_sqrt, srgb_to_lab
from .dermatoscope import Dermatoscope, DermoscopyResult, camera_band
from .io import read_png, to_uint8, write_linear_image, write_png
from .lateral import apply_lateral_spread, lesion_kernel
from .lesions import (
    border_radius,
    disk_mask,
    ellipse_mask,
    irregular_border_coefficients,
    irregular_mask,
    pixel_coordinates,
)
from .reader import ReaderResult, classify_colours
from .scene import SkipRules, SpectralImage, reflectance_image

__all__ = [
    "Dermatoscope",
    "DermoscopyResult",
    "camera_band",
    "SkipRules",
    "SpectralImage",
    "reflectance_image",
    "apply_lateral_spread",
    "lesion_kernel",
    "ReaderResult",
    "classify_colours",
    "Camera",
    "CameraGeometry",
    "CameraOutput",
    "ContactPlate",
    "DEFAULT_ILLUMINANT",
    "DEFAULT_SENSITIVITIES",
    "DEFAULT_COLOUR_CORRECTION",
    "default_colour_correction",
    "FFT_MIN_KERNEL_GAUSSIAN",
    "FFT_MIN_KERNEL_PSF",
    "add_sensor_noise",
    "apply_response",
    "colour_correction_matrix",
    "dermoscopy_reflectance",
    "gamma_encode",
    "gaussian_psf_blur",
    "lens_blur",
    "load_illuminant",
    "load_sensitivities",
    "psf_blur",
    "quadrature_weights",
    "projected_kernel",
    "camera_matched_wavelengths",
    "spectral_to_raw",
    "srgb_encode",
    "white_balance_gains",
    "delta_e2000",
    "safe_sqrt",
    "srgb_to_lab",
    "read_png",
    "to_uint8",
    "write_linear_image",
    "write_png",
    "border_radius",
    "disk_mask",
    "ellipse_mask",
    "irregular_border_coefficients",
    "irregular_mask",
    "pixel_coordinates",
]
