"""Loaders of the measured data sets the inversion studies use.

The International Skin Spectra Archive (ISSA) development subset lives in the project's data room
(``../shared/data/skin_spectra/issa_dev.csv`` beside the repository); it is not part of a user's clone, so
:func:`load_issa` raises :class:`FileNotFoundError` with the path it tried and :func:`issa_path` returns None when
it is absent.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["ISSA", "issa_path", "load_issa", "ISSA_BODY_SITES", "ISSA_ETHNICITIES"]

#: ISSA body_location_code → site (from the CSV header).
ISSA_BODY_SITES = {
    1: "back of hand",
    2: "cheek",
    3: "cheek bone",
    4: "chin",
    5: "ear lobe",
    6: "forehead",
    7: "inner arm",
    8: "neck",
    9: "nose tip",
    10: "outer arm",
    11: "palm",
    12: "ring finger",
}
#: ISSA ethnicity codes (from the CSV header; others are kept as given).
ISSA_ETHNICITIES = {"CA": "Caucasian", "CN": "Chinese", "AF": "African"}

_DEFAULT = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "skin_spectra" / "issa_dev.csv"


@dataclass
class ISSA:
    """ISSA spectra: ``reflectance (N, L)`` [0–1, specular included] on ``wavelengths (L,)`` [nm], with metadata."""

    wavelengths: np.ndarray
    reflectance: np.ndarray
    ethnicity: np.ndarray
    body_site: np.ndarray
    origin: np.ndarray
    record: np.ndarray


def issa_path(path=None) -> Path | None:
    """The ISSA CSV path if it exists (default: ``../shared/data/skin_spectra/issa_dev.csv``), else None."""
    p = Path(path) if path is not None else _DEFAULT
    return p if p.is_file() else None


def load_issa(path=None) -> ISSA:
    """Read the ISSA CSV (comment lines start with ``#``; columns R400..R700).

    Rows with a missing or non-finite reflectance value are dropped (none in the development subset).

    Raises
    ------
    FileNotFoundError
        The file is absent (e.g. outside the project's data room).
    """
    p = issa_path(path)
    if p is None:
        raise FileNotFoundError(
            f"ISSA spectra not found at {Path(path) if path is not None else _DEFAULT} "
            "(../shared/data is not part of a user's clone)"
        )
    with open(p, newline="") as fh:
        rows = [r for r in csv.reader(line for line in fh if not line.startswith("#"))]
    head, body = rows[0], rows[1:]
    rcols = [i for i, h in enumerate(head) if h.startswith("R") and h[1:].isdigit()]
    wl = np.array([float(head[i][1:]) for i in rcols])
    col = {h: i for i, h in enumerate(head)}
    refl, keep = [], []
    for r in body:
        try:
            v = np.array([float(r[i]) for i in rcols])
        except (ValueError, IndexError):
            continue
        if np.all(np.isfinite(v)):
            refl.append(v)
            keep.append(r)
    site = np.array(
        [
            ISSA_BODY_SITES.get(int(r[col["body_location_code"]]), r[col["body_location_code"]])
            if r[col["body_location_code"]].strip().isdigit()
            else "unknown"
            for r in keep
        ]
    )
    return ISSA(
        wavelengths=wl,
        reflectance=np.stack(refl),
        ethnicity=np.array([r[col["ethnicity"]] for r in keep]),
        body_site=site,
        origin=np.array([r[col["origin"]] for r in keep]),
        record=np.array([r[col["record"]] for r in keep]),
    )
