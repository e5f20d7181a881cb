"""Helpers shared by the fitting studies (tables, error statistics, environment line)."""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent

#: Multispectral bands of the studies [nm]: narrow bands spanning the melanin slope, the haemoglobin Q bands
#: (540/560/580 for SO2) and the red, where blood barely absorbs.
BANDS_8 = (420.0, 460.0, 500.0, 540.0, 560.0, 580.0, 620.0, 680.0)


def environment() -> str:
    return (
        f"Python {platform.python_version()}, torch {torch.__version__}, {torch.get_num_threads()} thread(s), "
        f"{platform.machine()}"
    )


def rel_err(est, true) -> np.ndarray:
    est, true = np.asarray(est, float), np.asarray(true, float)
    return np.abs(est - true) / np.abs(true)


def abs_err(est, true) -> np.ndarray:
    return np.abs(np.asarray(est, float) - np.asarray(true, float))


def stats(x) -> tuple[float, float]:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan")
    return float(np.median(x)), float(np.percentile(x, 95))


def md_table(header: list[str], rows: list[list]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=1, default=float) + "\n")


def lab_d65(reflectance, wavelengths) -> np.ndarray:
    """CIELAB ``(N, 3)`` of reflectance spectra ``(N, L)`` under D65, CIE 1931 2° (colour-science integration)."""
    import colour

    wavelengths = np.asarray(wavelengths, float)
    shape = colour.SpectralShape(float(wavelengths[0]), float(wavelengths[-1]), float(wavelengths[1] - wavelengths[0]))
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    ill = colour.SDS_ILLUMINANTS["D65"].copy().align(shape)
    wp = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    xyz = (
        colour.msds_to_XYZ(np.atleast_2d(np.asarray(reflectance, float)), cmfs, ill, method="Integration", shape=shape)
        / 100.0
    )
    return np.asarray(colour.XYZ_to_Lab(xyz, wp))


def delta_e00(lab1, lab2) -> np.ndarray:
    """CIEDE2000 between CIELAB arrays (broadcasting; colour-science)."""
    import colour

    return np.asarray(colour.delta_E(np.asarray(lab1, float), np.asarray(lab2, float), method="CIE 2000"))
