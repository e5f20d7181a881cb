"""The checks every trial-spec key goes through: each names the file and the dotted key, the value and what is allowed.

Shared by :mod:`skinoptics.trials.spec` (trial, imaging, devices, metrics, outputs) and
:mod:`skinoptics.trials.spec_population` (the population).
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path, PurePosixPath

from ..errors import SkinOpticsError, ValidationError

__all__ = [
    "list_model_specs",
    "read_spec_file",
    "SpecError",
    "err",
    "check_keys",
    "num",
    "flag",
    "check_choice",
    "value_range",
    "sub_path",
]


class SpecError(ValidationError):
    """A bad trial spec: names the file and the dotted key."""


def err(source, key, value, allowed, hint=None):
    """A :class:`SpecError` for ``key`` of the spec file ``source``."""
    return SpecError(key, value, allowed, source=source, hint=hint)


def check_keys(raw, allowed, source, prefix):
    """``raw`` is a table whose keys are all in ``allowed`` (``prefix``: its dotted key); the data-file validation
    layer, :func:`skinoptics.schema.check`."""
    from ..schema import check, table

    try:
        check(raw, table(dict.fromkeys(allowed, {}), description="a TOML table"), source=source, prefix=prefix)
    except ValidationError as exc:
        raise err(source, exc.field, exc.value, exc.allowed, hint="unknown key") from None


def num(source, key, v, lo=None, hi=None, allowed="", *, lo_open=False, integer=False):
    """A finite number (an int with ``integer``) in [lo, hi] (``(lo, hi]`` with ``lo_open``); returns it."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise err(source, key, v, allowed or ("an integer" if integer else "a number"))
    if not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
        raise err(source, key, v, allowed)
    return v


def flag(source, key, v):
    """``true`` or ``false``."""
    if not isinstance(v, bool):
        raise err(source, key, v, "true or false")
    return v


def check_choice(source, key, v, options):
    """One of ``options``."""
    if v not in options:
        raise err(source, key, v, "one of " + ", ".join(repr(o) for o in options))
    return v


def value_range(source, key, v, lo, hi, allowed):
    """A number or a [lo, hi] range → [lo, hi] (lo ≤ hi, both inside the limits)."""
    vals = v if isinstance(v, list) else [v, v]
    if len(vals) != 2:
        raise err(source, key, v, f"a number or a [lo, hi] range in {allowed}")
    for x in vals:
        num(
            source,
            key,
            x,
            lo,
            hi,
            allowed,
            lo_open=lo is not None
            and lo == 0.0
            and key.endswith(("radius_mm", "melanin_scale", "aspect", "thickness_mm")),
        )
    if vals[0] > vals[1]:
        raise err(source, key, v, "lo ≤ hi", hint="impossible range")
    return [float(vals[0]), float(vals[1])]


def sub_path(source, key, v):
    """A relative folder inside the run folder (no ``..``, no absolute path) → its POSIX form."""
    if not isinstance(v, str) or not v:
        raise err(source, key, v, "a relative folder name inside the run folder")
    p = PurePosixPath(v.replace("\\", "/"))
    if p.is_absolute() or ".." in p.parts or v.startswith("~") or ":" in v:
        raise err(
            source,
            key,
            v,
            "a relative folder inside the run folder (no '..', no absolute path)",
            hint="path escapes the run folder",
        )
    return str(p)


def list_model_specs(folder: str) -> list[str]:
    """Names of the built-in specs in ``models/FOLDER/*.toml`` (shipped as ``skinoptics.models``)."""
    d = resources.files("skinoptics.models").joinpath(folder)
    return sorted(e.name[:-5] for e in d.iterdir() if e.name.endswith(".toml"))


def read_spec_file(name_or_path, folder: str, what: str) -> tuple[Path, str, dict]:
    """A spec's path, text and parsed TOML: a built-in name of ``models/FOLDER`` or a ``.toml`` path.

    Raises
    ------
    SkinOpticsError
        Neither a built-in name (listed) nor a file, or not valid TOML (naming the file and the TOML error).
    """
    s = str(name_or_path)
    p = Path(s)
    if not s.endswith(".toml") and not p.exists():
        names = list_model_specs(folder)
        if s not in names:
            raise SkinOpticsError(f"{s}: not a built-in {what} ({', '.join(names)}) nor a .toml file")
        p = Path(str(resources.files("skinoptics.models").joinpath(folder, f"{s}.toml")))
    if not p.is_file():
        raise SkinOpticsError(f"{p}: {what} file not found")
    text = p.read_text(encoding="utf-8")
    try:
        return p, text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SkinOpticsError(f"{p}: not valid TOML: {exc}") from exc
