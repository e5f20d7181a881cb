"""The wavelength grid every spectral tensor travels with: a 1-D floating tensor ``(L,)`` [nm], checked in one place.

The camera (:mod:`skinoptics.imaging.camera`) and the inversion (:mod:`skinoptics.inversion`) both check their grids
with :func:`check_wavelengths`.
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import ShapeError, ValidationError

__all__ = ["check_wavelengths"]


def check_wavelengths(wavelengths, dtype=None, *, source: str | None = None) -> torch.Tensor:
    """The one wavelength-grid check of the package: a grid ``(L,)`` [nm] as a floating tensor, non-empty, finite,
    > 0 nm and strictly increasing, else :class:`ShapeError` / :class:`ValidationError` (naming ``source``).

    ``dtype``: the floating dtype to return (default: a floating tensor's own, float64 for anything else)."""
    if not isinstance(wavelengths, torch.Tensor):
        wavelengths = torch.as_tensor(np.asarray(wavelengths, dtype=np.float64))
    where = f"{source}: " if source else ""
    if wavelengths.ndim != 1 or wavelengths.numel() == 0:
        raise ShapeError(
            f"{where}wavelengths must be a non-empty 1-D tensor (L,) [nm], got shape {tuple(wavelengths.shape)}"
        )
    if dtype is not None:
        wavelengths = wavelengths.to(dtype)
    elif not torch.is_floating_point(wavelengths):
        wavelengths = wavelengths.to(torch.float64)
    if not bool(torch.isfinite(wavelengths).all()) or bool((wavelengths <= 0).any()):
        raise ValidationError("wavelengths", "non-finite or ≤ 0 values", "finite values > 0 nm", source=source)
    if wavelengths.numel() > 1 and not bool((wavelengths[1:] > wavelengths[:-1]).all()):
        raise ValidationError(
            "wavelengths", "not strictly increasing", "a strictly increasing grid [nm]", source=source
        )
    return wavelengths
