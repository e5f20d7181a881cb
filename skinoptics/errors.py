"""Exceptions raised by skinoptics.

Every validation error names *where* the bad value came from (file, layer, field),
the value itself and the allowed range, so a user can fix the input without reading code.
"""

from __future__ import annotations

__all__ = ["SkinOpticsError", "ValidationError", "ShapeError", "WavelengthRangeError", "SolverError"]


class SkinOpticsError(Exception):
    """Base class of all skinoptics errors."""


class ValidationError(SkinOpticsError, ValueError):
    """A parameter value is outside its physical range.

    Parameters
    ----------
    field:
        Name of the offending field, e.g. ``"thickness_mm"``.
    value:
        The rejected value (a number, or a short description such as ``"min -0.1"``).
    allowed:
        The allowed range in words, e.g. ``"[0, inf) mm"``.
    layer:
        Layer name, when the field belongs to a layer.
    source:
        File path or API entry point the value came from.
    """

    def __init__(
        self,
        field: str,
        value,
        allowed: str,
        *,
        layer: str | None = None,
        source: str | None = None,
        hint: str | None = None,
    ):
        self.field, self.value, self.allowed, self.layer, self.source = field, value, allowed, layer, source
        where = []
        if source:
            where.append(str(source))
        if layer:
            where.append(f"layer '{layer}'")
        where.append(f"field '{field}'")
        msg = f"{': '.join(where)}: value {value!r} is not allowed (allowed: {allowed})"
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)


class ShapeError(SkinOpticsError, ValueError):
    """A tensor argument has the wrong shape."""


class WavelengthRangeError(ValidationError):
    """Wavelengths lie outside the tabulated range of a spectrum and extrapolation was not requested."""


class SolverError(SkinOpticsError, ValueError):
    """A solver cannot handle some stacks of a batch: names them (indices into the batch) and says why.

    Parameters
    ----------
    source:
        The solver (API entry point).
    stacks:
        The offending batch indices (the first few).
    reason:
        Why they cannot be solved, and the count.
    """

    def __init__(self, source: str, stacks, reason: str):
        self.source, self.stacks, self.reason = source, stacks, reason
        super().__init__(f"{source}: cannot solve the stacks at indices {stacks}: {reason}")
