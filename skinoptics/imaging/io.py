"""Image files: 8-bit PNG (display image) and float linear images (.npy / .tif).

The writers refuse out-of-range or NaN input instead of clamping: camera images are already in [0, 1] (the camera
clips at saturation). 8-bit quantisation rounds to the nearest level, ``round(255 · x)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import skimage.io
import torch

from ..errors import ShapeError, ValidationError

__all__ = ["write_png", "read_png", "write_linear_image", "to_uint8"]


def _as_chw_batch(image, name: str) -> np.ndarray:
    if isinstance(image, torch.Tensor):
        arr = image.detach().cpu().numpy()
    else:
        arr = np.asarray(image)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[1] != 3:
        raise ShapeError(f"{name} must have shape (3, H, W) or (B, 3, H, W), got {tuple(arr.shape)}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise TypeError(f"{name} must be floating point in [0, 1], got dtype {arr.dtype}")
    return arr


def to_uint8(image) -> np.ndarray:
    """``(3, H, W)`` or ``(B, 3, H, W)`` floats in [0, 1] → ``(B, H, W, 3)`` uint8 (``round(255 x)``).

    Raises
    ------
    ValidationError
        On NaN/inf or values outside [0, 1].
    """
    arr = _as_chw_batch(image, "image")
    if not np.isfinite(arr).all():
        raise ValidationError(
            "image", f"{int((~np.isfinite(arr)).sum())} non-finite values", "finite values in [0, 1]", source="to_uint8"
        )
    lo, hi = float(arr.min()), float(arr.max())
    if lo < 0.0 or hi > 1.0:
        raise ValidationError(
            "image",
            f"range [{lo:.6g}, {hi:.6g}]",
            "[0, 1]",
            source="to_uint8",
            hint="images are written unclamped; clip (camera saturation) before writing",
        )
    q = np.rint(arr.astype(np.float64) * 255.0).astype(np.uint8)
    return np.ascontiguousarray(q.transpose(0, 2, 3, 1))


def _targets(path, batch: int, overwrite: bool) -> list[Path]:
    paths = [Path(p) for p in path] if isinstance(path, (list, tuple)) else [Path(path)]
    if len(paths) != batch:
        raise ShapeError(f"{batch} image(s) need {batch} path(s), got {len(paths)}")
    for p in paths:
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p} exists; pass overwrite=True (CLI: --force) to replace it")
        if not p.parent.exists():
            raise FileNotFoundError(f"directory {p.parent} does not exist")
    return paths


def write_png(path, image, *, overwrite: bool = False) -> list[Path]:
    """Write an 8-bit sRGB PNG with :func:`skimage.io.imsave`.

    Parameters
    ----------
    path : str or Path or list of them
        Output file; one per image for a batch ``B > 1``.
    image : torch.Tensor or numpy.ndarray
        ``(3, H, W)`` or ``(B, 3, H, W)`` in [0, 1] (already response-encoded, e.g. sRGB).
    overwrite : bool
        Replace existing files; otherwise an existing file raises :class:`FileExistsError`.

    Returns
    -------
    list of Path
        The files written.
    """
    q = to_uint8(image)
    paths = _targets(path, q.shape[0], overwrite)
    for p, img in zip(paths, q):
        skimage.io.imsave(str(p), img, check_contrast=False)
    return paths


def read_png(path, *, dtype=torch.float64) -> torch.Tensor:
    """Read an 8-bit RGB(A) PNG → ``(1, 3, H, W)`` tensor in [0, 1] (alpha dropped, grey expanded to 3 channels)."""
    arr = skimage.io.imread(str(path))
    if arr.dtype != np.uint8:
        raise ValidationError("png dtype", str(arr.dtype), "uint8 (8-bit PNG)", source=str(path))
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=-1)
    if arr.ndim != 3 or arr.shape[-1] not in (3, 4):
        raise ShapeError(f"{path}: expected an RGB or RGBA image, got array shape {arr.shape}")
    t = torch.from_numpy(np.ascontiguousarray(arr[..., :3].transpose(2, 0, 1))).to(dtype) / 255.0
    return t[None]


def write_linear_image(path, image, *, overwrite: bool = False) -> Path:
    """Write a float image (e.g. the camera's pre-clip linear values) unquantised.

    ``.npy``: the array as is ``(B, C, H, W)`` float32/64. ``.tif``/``.tiff``: float32 ``(H, W, C)`` per image
    (single image only), via :func:`skimage.io.imsave`. NaN/inf are refused; values outside [0, 1] are kept.
    """
    p = Path(path)
    arr = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4:
        raise ShapeError(f"image must be (C, H, W) or (B, C, H, W), got {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ValidationError("image", "non-finite values", "finite values", source="write_linear_image")
    if p.exists() and not overwrite:
        raise FileExistsError(f"{p} exists; pass overwrite=True (CLI: --force) to replace it")
    suffix = p.suffix.lower()
    if suffix == ".npy":
        np.save(p, arr)
    elif suffix in (".tif", ".tiff"):
        if arr.shape[0] != 1:
            raise ShapeError(f"TIFF output takes one image, got a batch of {arr.shape[0]}; use .npy")
        skimage.io.imsave(str(p), arr[0].transpose(1, 2, 0).astype(np.float32), check_contrast=False)
    else:
        raise ValidationError("path suffix", suffix, "'.npy', '.tif' or '.tiff'", source="write_linear_image")
    return p
