"""The one wavelength-grid parser: every spelling of a grid → nodes [nm], their quadrature and integration range.

Spellings (the CLI's ``--wavelengths``, the bench's grid names, a trial spec's ``imaging.wavelengths_nm``):

==========================  ============================================================================  ===========
spelling                    nodes [nm]                                                                    quadrature
==========================  ============================================================================  ===========
``"400:700:31"``            ``linspace(400, 700, 31)`` (START:STOP:COUNT, COUNT ≥ 2)                      trapezoid
``[400, 700, 31]`` (TOML)   the same (``[lo, hi, n]``, n an integer)                                      trapezoid
``"u8"``                    8 evenly spaced over 400-700 nm (``u1``: 550 nm)                              trapezoid
``"p8"``                    8 evenly spaced over 400-700 nm                                               projected
``"camera:12"``, ``"c12"``  12 camera-matched nodes (:func:`~.data.camera_matched_wavelengths`) over      projected
``{camera = 12}`` (TOML)    400-700 nm for the device's illuminant and sensitivities
a 1-D tensor                the nodes themselves                                                          trapezoid
==========================  ============================================================================  ===========

``"projected"`` grids integrate the camera curves over :data:`GRID_RANGE_NM` (see :class:`~.camera.Camera`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch

from ...errors import ValidationError
from .data import camera_matched_wavelengths
from .quadrature import DEFAULT_PROJECTED_RANGE_NM

__all__ = ["GRID_RANGE_NM", "WavelengthGrid", "parse_wavelength_grid", "GRID_FORMS"]

#: Range [nm] of the named grids (``u<n>``, ``p<n>``, ``c<n>``, ``camera:<n>``) and of their projected quadrature.
GRID_RANGE_NM = DEFAULT_PROJECTED_RANGE_NM
#: The allowed spellings, in words (error messages).
GRID_FORMS = "'START:STOP:COUNT' [nm] (e.g. 400:700:31), [lo, hi, n], 'camera:N' or {camera = N}, 'cN', 'uN' or 'pN'"

_NAMED = re.compile(r"^(camera:|[upc])(\d+)$")


@dataclass(frozen=True)
class WavelengthGrid:
    """A parsed grid.

    Attributes
    ----------
    nodes : Tensor ``(L,)``
        Strictly increasing wavelengths [nm].
    quadrature : str
        ``"trapezoid"`` or ``"projected"`` (the :class:`~.camera.Camera` argument of that name).
    spectral_range_nm : (float, float) or None
        Integration range [nm] of a projected grid; None for trapezoid.
    """

    nodes: torch.Tensor
    quadrature: str = "trapezoid"
    spectral_range_nm: tuple[float, float] | None = None


def _bad(spec, key, source, allowed=GRID_FORMS):
    return ValidationError(key, spec, allowed, source=source)


def _linspace(lo, hi, n, spec, key, source, dtype):
    if not (0 < lo < hi and n >= 2):
        raise _bad(spec, key, source, "0 < START < STOP [nm] and COUNT >= 2")
    return torch.linspace(float(lo), float(hi), int(n), dtype=dtype)


def parse_wavelength_grid(
    spec,
    *,
    illuminant=None,
    sensitivities=None,
    dtype=None,
    device=None,
    key: str = "wavelengths",
    source: str | None = None,
) -> WavelengthGrid:
    """Parse any spelling of a wavelength grid (module docstring) into a :class:`WavelengthGrid`.

    Parameters
    ----------
    spec : str, list, tuple, dict or Tensor
        The grid.
    illuminant, sensitivities : str, optional
        Device names the camera-matched nodes are placed for (defaults: the camera defaults).
    dtype, device : optional
        Of the nodes (default float64 on the CPU; a tensor ``spec`` keeps its own unless given).
    key, source : str
        The field and where it came from, for the :class:`~skinoptics.errors.ValidationError` a bad spelling raises.
    """
    if isinstance(spec, WavelengthGrid):
        grid = spec
    elif isinstance(spec, torch.Tensor):
        grid = WavelengthGrid(spec.to(dtype=dtype or spec.dtype))
    else:
        dt = dtype or torch.float64
        grid = _parse(spec, illuminant, sensitivities, dt, key, source)
    if device is not None or (dtype is not None and grid.nodes.dtype != dtype):
        grid = WavelengthGrid(grid.nodes.to(device=device, dtype=dtype), grid.quadrature, grid.spectral_range_nm)
    return grid


def _parse(spec, illuminant, sensitivities, dt, key, source) -> WavelengthGrid:
    if isinstance(spec, dict):  # TOML camera-matched form {camera = N}
        n = spec.get("camera")
        if set(spec) != {"camera"} or not isinstance(n, int) or isinstance(n, bool):
            raise _bad(spec, key, source, "{camera = N} with an integer N >= 2, or " + GRID_FORMS)
        spec = f"camera:{n}"
    if isinstance(spec, (list, tuple)):  # TOML [lo, hi, n]
        ok = len(spec) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in spec)
        if not ok or not isinstance(spec[2], int):
            raise _bad(spec, key, source, "[lo, hi, n] [nm] with an integer n, or " + GRID_FORMS)
        return WavelengthGrid(_linspace(spec[0], spec[1], spec[2], spec, key, source, dt))
    if not isinstance(spec, str):
        raise _bad(spec, key, source)
    text = spec.strip()
    named = _NAMED.match(text)
    if named:
        kind, n = named.group(1), int(named.group(2))
        if n < (1 if kind == "u" else 2):
            raise _bad(spec, key, source, "N >= 2 nodes (u<N>: N >= 1), e.g. camera:12, c12, u8")
        if kind in ("camera:", "c"):
            nodes = camera_matched_wavelengths(
                n, illuminant=illuminant, sensitivities=sensitivities, spectral_range_nm=GRID_RANGE_NM, dtype=dt
            )
            return WavelengthGrid(nodes, "projected", GRID_RANGE_NM)
        nodes = torch.linspace(*GRID_RANGE_NM, n, dtype=dt) if n > 1 else torch.tensor([550.0], dtype=dt)
        return WavelengthGrid(nodes) if kind == "u" else WavelengthGrid(nodes, "projected", GRID_RANGE_NM)
    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise _bad(spec, key, source) from None
    return WavelengthGrid(_linspace(lo, hi, n, spec, key, source, dt))
