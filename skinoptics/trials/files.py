"""Atomic folder writes for the trial layer: :func:`skinoptics.outputs.staged_folder` (a folder is built under a
temporary name beside its destination, marked as skinoptics's, and renamed into place only when complete; a folder
skinoptics did not create is never replaced)."""

from __future__ import annotations

from ..outputs import staged_folder

__all__ = ["staged_folder"]
