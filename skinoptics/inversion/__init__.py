"""Chromophore inversion: spectra or images → parameter maps, through the differentiable forward model.

Public API
----------
:func:`fit_spectra`
    Fit reflectance spectra ``(N, L)``.
:func:`fit_image`
    Fit an RGB image (with its camera) or a multispectral image ``(B, L, H, W)`` pixel by pixel, optional TV.
:class:`FitOptions`
    Solver settings (optimiser, iterations, starts, uncertainty thresholds) as one validated object.
:class:`FitResult`
    Maps, Gauss-Newton std and correlation, identifiability flags, fitted values, residual, RMSE.
:data:`PARAMETERS`
    Names and documented ranges of the free parameters.
:func:`tsumura_unmix`
    Classical log-RGB melanin/haemoglobin unmixing baseline.
"""

from .baseline import TsumuraUnmixing, tsumura_unmix
from .core import OPTIMIZERS, FitOptions, FitResult, fit_image, fit_observations, fit_spectra
from .forward import ForwardModel, camera_observation, specular_weight
from .parameters import PARAMETERS, Bound, registry_bound

__all__ = [
    "fit_spectra",
    "fit_image",
    "fit_observations",
    "FitResult",
    "FitOptions",
    "ForwardModel",
    "PARAMETERS",
    "Bound",
    "registry_bound",
    "OPTIMIZERS",
    "camera_observation",
    "specular_weight",
    "tsumura_unmix",
    "TsumuraUnmixing",
]
