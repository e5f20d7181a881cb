"""Argument checks shared by the camera modules: wavelength grids, positive scalars, image tensors, ranges."""

from __future__ import annotations

import math

import torch

from ...errors import ShapeError, ValidationError
from ...spectra.wavelengths import check_wavelengths  # the one grid check, re-exported for the camera modules

__all__ = ["check_wavelengths", "check_positive", "check_image", "finite_range", "check_spectral_range"]


def check_positive(name: str, value, allowed: str = "(0, inf)", *, allow_zero: bool = False) -> None:
    """Raise :class:`ValidationError` naming ``name``, the first bad value and ``allowed`` unless every value is finite
    and > 0 (>= 0 with ``allow_zero``)."""
    v = value.detach() if isinstance(value, torch.Tensor) else torch.as_tensor(value, dtype=torch.float64)
    bad = ~torch.isfinite(v) | ((v < 0) if allow_zero else (v <= 0))
    if bool(bad.any()):
        shown = float(v[bad].flatten()[0]) if v.ndim else float(v)
        raise ValidationError(name, shown, allowed)


def check_image(x: torch.Tensor, name: str, channels: int | None = None) -> None:
    """``x`` must be a floating ``(B, C, H, W)`` tensor (with ``C == channels`` when given)."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 4:
        raise ShapeError(f"{name} must have shape (B, C, H, W), got {tuple(x.shape)}")
    if channels is not None and x.shape[1] != channels:
        raise ShapeError(f"{name} must have {channels} channels (dim 1), got shape {tuple(x.shape)}")
    if not torch.is_floating_point(x):
        raise TypeError(f"{name} must be a floating tensor, got {x.dtype}")


def finite_range(x: torch.Tensor) -> tuple[float, float]:
    """(min, max) of a tensor as floats; NaN anywhere gives NaN (torch min/max propagate NaN). One pass, cheap."""
    if x.numel() == 0:
        return 0.0, 0.0
    lo, hi = torch.aminmax(x.detach())
    return float(lo), float(hi)


def check_spectral_range(spectral_range_nm, source: str) -> tuple[float, float]:
    """``(lo, hi)`` [nm] as floats, finite with ``lo < hi``; errors name ``source``."""
    try:
        lo, hi = (float(v) for v in spectral_range_nm)
    except (TypeError, ValueError):
        raise ValidationError("spectral_range_nm", spectral_range_nm, "(lo, hi) in nm", source=source) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValidationError(
            "spectral_range_nm", spectral_range_nm, "finite (lo, hi) with lo < hi [nm]", source=source
        )
    return lo, hi
