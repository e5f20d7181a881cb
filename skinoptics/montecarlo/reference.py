"""The one reader and writer of cached Monte Carlo reference images (``skinoptics/data/mc_images_ref_*.pt``).

A reference file is a :func:`torch.save` of a plain dict (read back with ``weights_only=True``: tensors, numbers,
strings, lists and dicts only, so loading a file never runs code)::

    schema      int, the layout version (:data:`SCHEMA_VERSION`; a file without it is schema 1, the layout every
                shipped file has)
    key         dict: the scene: ``model`` (phantom) or ``case``, ``wl`` (wavelengths [nm]), ``fov`` (field of
                view [mm]), ``px`` (pixels per side), ``r`` (lesion radius [mm]), ``photons``, ``seed``, …
    images      dict: lesion top depth [mm] → two independent halves, each a reflectance image ``(1, L, px, px)``
    provenance  dict, optional: command, seeds, photon counts, noise, machine, …

:func:`load_mc_reference` checks that layout and says which file and key is wrong.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..errors import SkinOpticsError, ValidationError

__all__ = ["SCHEMA_VERSION", "load_mc_reference", "save_mc_reference"]

#: Layout version written by :func:`save_mc_reference` (see the module docstring).
SCHEMA_VERSION = 1
_KEY_FIELDS = ("wl", "fov", "px", "r")


def _check(stored, source: str) -> dict:
    if not isinstance(stored, dict):
        raise ValidationError(
            "<file>", type(stored).__name__, "a dict with key, images (and provenance)", source=source
        )
    schema = stored.get("schema", 1)
    if schema != SCHEMA_VERSION:
        raise ValidationError("schema", schema, f"{SCHEMA_VERSION} (this version of skinoptics)", source=source)
    key, images = stored.get("key"), stored.get("images")
    if not isinstance(key, dict):
        raise ValidationError("key", type(key).__name__, "a dict describing the scene", source=source)
    for k in _KEY_FIELDS:
        if k not in key:
            raise ValidationError(f"key.{k}", None, "present (" + ", ".join(_KEY_FIELDS) + ")", source=source)
    if not isinstance(images, dict):
        raise ValidationError("images", type(images).__name__, "a dict depth [mm] → two image halves", source=source)
    shape = (1, len(key["wl"]), int(key["px"]), int(key["px"]))
    for depth, halves in images.items():
        ok = isinstance(halves, (list, tuple)) and len(halves) == 2
        if not ok or not all(isinstance(h, torch.Tensor) and tuple(h.shape) == shape for h in halves):
            raise ValidationError(
                f"images[{depth}]", type(halves).__name__, f"two tensors of shape {shape}", source=source
            )
    provenance = stored.get("provenance", {})
    if not isinstance(provenance, dict):
        raise ValidationError("provenance", type(provenance).__name__, "a dict", source=source)
    return dict(schema=schema, key=key, images=images, provenance=provenance)


def load_mc_reference(path) -> dict:
    """Read a reference file (``torch.load(..., weights_only=True)``, on the CPU) and check its layout.

    Returns
    -------
    dict
        ``schema``, ``key``, ``images`` and ``provenance`` (empty where the file has none).
    """
    path = Path(path)
    if not path.is_file():
        raise SkinOpticsError(f"{path}: Monte Carlo reference file not found")
    try:
        stored = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling refused (not plain data) or a damaged file
        raise SkinOpticsError(f"{path}: not a readable Monte Carlo reference ({str(exc)[:200]})") from exc
    return _check(stored, str(path))


def save_mc_reference(path, key: dict, images: dict, provenance: dict | None = None) -> Path:
    """Write a reference file (schema :data:`SCHEMA_VERSION`) atomically: to a temporary file beside it, then
    renamed into place, so a reader never sees a half-written file. The layout is checked before writing."""
    path = Path(path)
    data = _check(dict(schema=SCHEMA_VERSION, key=key, images=images, provenance=provenance or {}), str(path))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        torch.save(data, tmp)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
