"""Loading phantoms from TOML: the built-in ones in ``models/`` (shipped as ``skinoptics.models``) or any file.

Schema (see ``models/vct-derma-model2.toml``)::

    [phantom]       name, description, reference, n_above, n_below, extends (optional: a phantom to start from)
    [[layers]]      one table per layer, top first: the fields of :class:`~skinoptics.tissue.Layer`;
                    ``scattering = {a_prime_per_mm, f_ray, b_mie}``; ``g`` a number or {g0, slope_per_nm, wavelength0_nm}
    [lesion]        the fields of :class:`~skinoptics.tissue.Lesion`
    [maps]          map alias → list of "layer.field"
    [overrides.X]   with ``extends``: fields of layer X (or ``lesion``) to change
    [calibration]   optional record of how the phantom was calibrated (targets, achieved colour; not read)

Every error names the file, the layer and the field, with the value and the allowed range.
"""

from __future__ import annotations

import tomllib
from dataclasses import fields, replace
from importlib import resources
from pathlib import Path

from ..errors import SkinOpticsError, ValidationError
from ..schema import array, check, number, table, text
from ..spectra import AnisotropyLaw, ScatteringLaw
from .layers import Layer, Lesion
from .model import SkinModel

__all__ = ["load_phantom", "list_phantoms", "phantom_from_dict"]

_LAYER_KEYS = {f.name for f in fields(Layer)}
_LESION_KEYS = {f.name for f in fields(Lesion)} - {"name"}
#: The shape of a phantom file (:mod:`skinoptics.schema`): its tables and the ``[phantom]`` keys; the layers' fields
#: and ranges are checked by :class:`~skinoptics.tissue.layers.Layer` (``check_field``).
PHANTOM_SCHEMA = table(
    {
        "phantom": table(
            {
                "name": text(),
                "description": text(),
                "reference": text(),
                "n_above": number(),
                "n_below": number(),
                "extends": text("a phantom name or .toml path"),
            },
            description="the [phantom] table",
        ),
        "layers": array(table({}, extra=True, description="a [[layers]] table"), description="[[layers]] tables"),
        "lesion": table({}, extra=True, description="the [lesion] table"),
        "maps": table({}, extra=True, description="the [maps] table"),
        "overrides": table({}, extra=True, description="[overrides.LAYER] tables"),
        "calibration": table({}, extra=True, description="a table (the calibration record)"),
    },
    description="a phantom file",
)


def _builtin_dir():
    return resources.files("skinoptics.models")


def list_phantoms() -> dict[str, str]:
    """Built-in phantom names → descriptions."""
    out = {}
    for entry in sorted(_builtin_dir().iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".toml"):
            data = _read(entry.read_text(encoding="utf-8"), entry.name)
            out[entry.name[:-5]] = data.get("phantom", {}).get("description", "")
    return out


def _read(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SkinOpticsError(f"{source}: not valid TOML: {exc}") from exc


def _layer_kwargs(raw: dict, source: str, layer: str, keys: set[str]) -> dict:
    unknown = sorted(set(raw) - keys)
    if unknown:
        raise ValidationError(
            unknown[0],
            raw[unknown[0]],
            "a known field: " + ", ".join(sorted(keys)),
            layer=layer,
            source=source,
            hint="unknown field or chromophore name",
        )
    kw = dict(raw)
    if isinstance(kw.get("scattering"), dict):
        s = kw["scattering"]
        need = {"a_prime_per_mm", "f_ray", "b_mie"}
        if set(s) != need:
            raise ValidationError(
                "scattering", s, "a table with exactly a_prime_per_mm, f_ray, b_mie", layer=layer, source=source
            )
        kw["scattering"] = ScatteringLaw(**{k: float(v) for k, v in s.items()})
    if isinstance(kw.get("g"), dict):
        gd = kw["g"]
        if not set(gd) <= {"g0", "slope_per_nm", "wavelength0_nm"} or "g0" not in gd:
            raise ValidationError(
                "g", gd, "a number or a table {g0, slope_per_nm, wavelength0_nm}", layer=layer, source=source
            )
        kw["g"] = AnisotropyLaw(**{k: float(v) for k, v in gd.items()})
    return kw


def _build(cls, kw: dict, source: str, layer: str):
    try:
        obj = object.__new__(cls)
        # construct without validating first, then validate with the file named as the source
        for f in fields(cls):
            object.__setattr__(obj, f.name, kw.get(f.name, f.default))
    except TypeError as exc:  # pragma: no cover - defensive
        raise SkinOpticsError(f"{source}: layer '{layer}': {exc}") from exc
    obj.validate(source)
    return obj


def phantom_from_dict(data: dict, source: str = "<dict>", *, _depth: int = 0) -> SkinModel:
    """Build a :class:`SkinModel` from parsed TOML (``source`` names the file in errors)."""
    if _depth > 8:
        raise SkinOpticsError(f"{source}: 'extends' chain deeper than 8 (a cycle?)")
    check(data, PHANTOM_SCHEMA, source=source)
    ph = data.get("phantom", {})
    name = ph.get("name", Path(source).stem)
    if "extends" in ph:
        base = load_phantom(ph["extends"], _depth=_depth + 1)
        if "layers" in data:
            raise ValidationError(
                "layers", "[[layers]]", "absent with 'extends' (use [overrides.LAYER])", source=source
            )
        model = base
        for lname, changes in data.get("overrides", {}).items():
            if lname == "lesion":
                if base.lesion is None:
                    raise ValidationError("overrides.lesion", changes, "a base phantom with a lesion", source=source)
                kw = _layer_kwargs(changes, source, "lesion", _LESION_KEYS)
                merged = {f.name: getattr(base.lesion, f.name) for f in fields(Lesion)} | kw
                model = replace(model, lesion=_build(Lesion, merged, source, "lesion"))
                continue
            if lname not in base.layer_names:
                raise ValidationError("overrides", lname, "a layer of " + ", ".join(base.layer_names), source=source)
            kw = _layer_kwargs(changes, source, lname, _LAYER_KEYS - {"name"})
            merged = {f.name: getattr(base.layer(lname), f.name) for f in fields(Layer)} | kw
            layers = tuple(_build(Layer, merged, source, lname) if l.name == lname else l for l in model.layers)
            model = replace(model, layers=layers)
        return replace(
            model,
            name=name,
            description=ph.get("description", base.description),
            source=source,
            n_above=float(ph.get("n_above", base.n_above)),
            n_below=float(ph.get("n_below", base.n_below)),
        )
    if "overrides" in data:
        raise ValidationError("overrides", "table", "only with [phantom] extends", source=source)
    raw_layers = data.get("layers")
    if not isinstance(raw_layers, list) or not raw_layers:
        raise ValidationError("layers", raw_layers, "one or more [[layers]] tables", source=source)
    layers = []
    for i, raw in enumerate(raw_layers):
        lname = raw.get("name", f"#{i + 1}")
        if "name" not in raw:
            raise ValidationError("name", None, "a layer name", layer=lname, source=source)
        if "thickness_mm" not in raw:
            raise ValidationError("thickness_mm", None, "[0, inf) mm, required", layer=lname, source=source)
        layers.append(_build(Layer, _layer_kwargs(raw, source, lname, _LAYER_KEYS), source, lname))
    lesion = None
    if "lesion" in data:
        kw = _layer_kwargs(data["lesion"], source, "lesion", _LESION_KEYS)
        kw["name"] = "lesion"
        lesion = _build(Lesion, kw, source, "lesion")
    aliases = {}
    for alias, targets in data.get("maps", {}).items():
        if isinstance(targets, str):
            targets = [targets]
        aliases[alias] = tuple(targets)
    try:
        n_above = float(ph.get("n_above", 1.0))
        n_below = float(ph.get("n_below", 1.0))
    except (TypeError, ValueError) as exc:
        raise SkinOpticsError(f"{source}: [phantom] n_above/n_below must be numbers") from exc
    return SkinModel(
        name=name,
        layers=tuple(layers),
        lesion=lesion,
        n_above=n_above,
        n_below=n_below,
        map_aliases=aliases,
        description=ph.get("description", ""),
        source=source,
    )


def load_phantom(name_or_path, *, _depth: int = 0) -> SkinModel:
    """Load a built-in phantom by name (see :func:`list_phantoms`) or a TOML file by path.

    >>> m = load_phantom("vct-derma-model2")
    >>> m.layer_names[0]
    'stratum_corneum'
    """
    s = str(name_or_path)
    path = Path(s)
    if s.endswith(".toml") or path.exists():
        if not path.is_file():
            raise SkinOpticsError(f"{s}: phantom file not found")
        return phantom_from_dict(_read(path.read_text(encoding="utf-8"), str(path)), str(path), _depth=_depth)
    entry = _builtin_dir().joinpath(f"{s}.toml")
    if not entry.is_file():
        raise ValidationError(
            "phantom",
            s,
            "a built-in phantom (" + ", ".join(list_phantoms()) + ") or a .toml path",
            source="load_phantom",
        )
    return phantom_from_dict(
        _read(entry.read_text(encoding="utf-8"), f"models/{s}.toml"), f"models/{s}.toml", _depth=_depth
    )
