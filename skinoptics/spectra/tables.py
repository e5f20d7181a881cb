"""Tabulated spectra shipped in ``skinoptics/data`` and linear interpolation in torch.

Each CSV keeps the citation and unit header of its source (lines starting with ``#``). Tables are parsed once
and cached as float64 numpy arrays; :func:`interpolate` turns them into tensors on the caller's dtype/device.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources

import numpy as np
import torch
from torch import Tensor

from ..errors import WavelengthRangeError

__all__ = ["Table", "load_spectrum_table", "interpolate", "check_range"]


@dataclass(frozen=True)
class Table:
    """One tabulated spectrum: wavelengths [nm], named value columns, and the header (citation, units)."""

    file: str
    header: str
    wavelength_nm: np.ndarray
    columns: dict

    @property
    def range_nm(self) -> tuple[float, float]:
        return float(self.wavelength_nm[0]), float(self.wavelength_nm[-1])


@functools.lru_cache(maxsize=None)
def load_spectrum_table(file: str) -> Table:
    """Parse ``skinoptics/data/<file>`` (header lines start with ``#``; first column is wavelength [nm])."""
    text = resources.files("skinoptics.data").joinpath(file).read_text(encoding="utf-8")
    lines = text.splitlines()
    header = "\n".join(l[1:].strip() for l in lines if l.startswith("#"))
    body = [l for l in lines if l.strip() and not l.startswith("#")]
    names = body[0].split(",")
    data = np.array([[float(v) for v in l.split(",")] for l in body[1:]], dtype=np.float64)
    order = np.argsort(data[:, 0], kind="stable")
    data = data[order]
    cols = {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(names[1:], start=1)}
    return Table(file=file, header=header, wavelength_nm=np.ascontiguousarray(data[:, 0]), columns=cols)


def check_range(wavelengths: Tensor, lo: float, hi: float, what: str, extrapolate: bool) -> None:
    """Raise :class:`WavelengthRangeError` if any wavelength [nm] is outside [lo, hi] and not ``extrapolate``."""
    if extrapolate:
        return
    wmin, wmax = float(wavelengths.min()), float(wavelengths.max())
    if wmin < lo or wmax > hi:
        bad = wmin if wmin < lo else wmax
        raise WavelengthRangeError(
            "wavelength_nm",
            bad,
            f"[{lo:g}, {hi:g}] nm",
            source=what,
            hint="pass extrapolate=True to extend the end values",
        )


def interpolate(file: str, column: str, wavelengths: Tensor, *, extrapolate: bool = False) -> Tensor:
    """Linearly interpolate ``column`` of a shipped table on ``wavelengths`` [nm].

    Outside the tabulated range this raises :class:`WavelengthRangeError` unless ``extrapolate=True``, in which
    case the end values are held constant (documented, never silent).

    Returns a tensor of the shape, dtype and device of ``wavelengths``.
    """
    tab = load_spectrum_table(file)
    wl = torch.as_tensor(wavelengths)
    if not wl.is_floating_point():
        wl = wl.to(torch.get_default_dtype())
    lo, hi = tab.range_nm
    check_range(wl, lo, hi, f"{file} ({column})", extrapolate)
    x = torch.as_tensor(tab.wavelength_nm, dtype=wl.dtype, device=wl.device)
    y = torch.as_tensor(tab.columns[column], dtype=wl.dtype, device=wl.device)
    w = wl.clamp(lo, hi)  # only reached out of range when extrapolation was asked for
    idx = torch.searchsorted(x, w.reshape(-1).contiguous()).clamp(1, len(x) - 1).reshape(w.shape)
    x0, x1, y0, y1 = x[idx - 1], x[idx], y[idx - 1], y[idx]
    t = (w - x0) / (x1 - x0)
    return y0 + t * (y1 - y0)
