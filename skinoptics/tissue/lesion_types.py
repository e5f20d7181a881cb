"""Lesion types as data: ``models/lesions/*.toml``, each a set of components placed in a host skin phantom.

A **lesion type** is one TOML file with a ``[lesion]`` table (name, description, references, default radius, the
dermoscopic structures it shows, ``kind``), optional ``[parameters]`` (named scalars with a cited range, e.g. the
Breslow depth of a melanoma) and, for ``kind = "layered"`` (the default), one or more ``[[components]]``.

``kind = "slab"`` (e.g. ``vct-derma-slab``, the VCT-Derma Table 2 lesion) has no components: the lesion is the host
phantom's own ``[lesion]`` tissue (its optics and thickness [mm]), a slab replacing the tissue it occupies with its
top at the ``depth_mm`` parameter [mm]; it renders through the phantom's lesion path (with the lateral spread).

A **component** is a slab of changed tissue between two depths [mm]:

- **where**: ``anchor`` = an anatomical landmark (:data:`LANDMARKS`: ``"surface"``, ``"granular"``, ``"dej"``,
  ``"papillary_dermis.top"``, ``"reticular_dermis.top"``; they resolve on any phantom) or ``"LAYER.top"`` /
  ``"LAYER.bottom"`` of a named host layer, an ``offset_mm``
  from it (negative = above) and a ``thickness_mm``; ``grow = "down"`` keeps the top at anchor + offset,
  ``grow = "up"`` keeps the bottom there (a basal-layer pigment band grows up from the dermo-epidermal junction).
  Instead of ``thickness_mm`` a component may give its other end as ``bottom_anchor`` + ``bottom_offset_mm`` (the
  invasive melanoma runs from the DEJ to ``granular`` + ``breslow_mm``: Breslow's depth is measured from the granular
  layer). ``thickness_mm``, ``offset_mm`` and ``bottom_offset_mm`` may name a ``[parameters]`` entry instead of a
  number. A component may span several host layers; it then changes each of them. Components must not overlap.
- **what**: ``melanin`` (melanosome volume fraction added, [0, 1]), ``eumelanin_ratio`` (eumelanin share of the
  added melanin), ``blood`` (whole-blood volume fraction added) with ``so2``, and ``scattering_scale`` (factor on the
  host's reduced scattering, e.g. fibrosis > 1). The added volume displaces host tissue: a host fraction ``x``
  becomes ``x·(1 − melanin − blood) + added``; the eumelanin ratio and SO2 are volume-weighted mixtures.
- **per-pixel profile**: ``profile = {structure = "NAME", target = "density" | "thickness", floor = F, ...}`` draws
  a map ``s`` in [0, 1] from :mod:`skinoptics.tissue.structures` (extra keys are the generator's arguments, lengths
  in mm); the target is scaled by ``F + (1 − F)·s``. The lesion mask always scales the thickness (partial volume at
  the border, nothing outside). Scattering changes are carried by the slab thickness (a density profile scales only
  the chromophores).
- **cited ranges**: every numeric field ``X`` may carry ``X_range = [lo, hi]`` with ``X_source`` (the literature
  range); values outside their own cited range are refused.

:func:`~skinoptics.tissue.lesion_compose.compose_lesion` (module :mod:`~skinoptics.tissue.lesion_compose`)
turns (host phantom, lesion type, per-pixel mask and profiles) into an ordinary
:class:`~skinoptics.tissue.model.SkinModel` whose host layers are split where components sit, plus the per-pixel
maps (``"SUBLAYER.thickness_mm"``, ``"SUBLAYER.melanin"``, ...). Any solver and the
:class:`~skinoptics.imaging.dermatoscope.Dermatoscope` render it unchanged; the Table 2 single-slab
:class:`~skinoptics.tissue.layers.Lesion` path of :meth:`SkinModel.optical_properties` is left as it is
(``vct-derma-model2`` renders exactly as before). Sub-layer names: ``HOST`` (the host tissue above the first
component), ``HOST+COMPONENT`` (a component piece), ``HOST~k`` (host tissue below the k-th piece).

Errors: a bad definition raises :class:`~skinoptics.errors.ValidationError` naming the file, the component and the
field, the value and the allowed range.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Mapping

from ..errors import SkinOpticsError, ValidationError
from ..schema import array, boolean, check, choice, number, table, text

__all__ = [
    "Component",
    "LesionType",
    "ComposedLesion",
    "load_lesion_type",
    "list_lesion_types",
    "lesion_type_from_dict",
    "compose_lesion",
    "COMPONENT_FIELDS",
    "LANDMARKS",
    "LESION_KINDS",
]

#: Lesion-type kinds (module notes): components changing host tissue, or the host's own ``[lesion]`` slab.
LESION_KINDS = ("layered", "slab")
_NAMES = array(text(), description="a list of strings")
#: The shape of a lesion-type file (:mod:`skinoptics.schema`): its tables, the ``[lesion]`` keys and the
#: ``[parameters]`` entries; components are checked field by field below (their cited ranges need code).
LESION_TYPE_SCHEMA = table(
    {
        "lesion": table(
            {
                "name": text(),
                "kind": choice(*LESION_KINDS),
                "description": text(),
                "radius_mm": number(0.05, 20.0, unit="mm"),
                "shape": choice("disk", "irregular"),
                "structures": _NAMES,
                "expected_colours": _NAMES,
                "melanin_lesion": boolean(),
                "references": _NAMES,
            },
            description="the [lesion] table",
        ),
        "parameters": table(
            {},
            extra=True,
            description="the [parameters] table",
        )
        | {
            "additionalProperties": table(
                {"value": number(), "range": array(number(), min_items=2, max_items=2), "source": text()},
                required=("value", "range"),
                description="a table {value = X, range = [lo, hi], source = '...'}",
            )
        },
        "components": array(table({}, extra=True, description="a [[components]] table")),
    },
    description="a lesion-type file ([lesion], [parameters], [[components]])",
)

#: component field → (lower, upper, unit) for the numeric fields (inclusive bounds).
COMPONENT_FIELDS: dict[str, tuple[float, float, str]] = {
    "offset_mm": (-10.0, 10.0, "mm"),
    "bottom_offset_mm": (-10.0, 10.0, "mm"),
    "thickness_mm": (0.0, 10.0, "mm"),
    "melanin": (0.0, 1.0, "melanosome volume fraction added"),
    "eumelanin_ratio": (0.0, 1.0, "eumelanin share of the added melanin"),
    "blood": (0.0, 1.0, "whole-blood volume fraction added"),
    "so2": (0.0, 1.0, "oxygen saturation of the added blood"),
    "scattering_scale": (0.0, 100.0, "factor on the host reduced scattering"),
}
_COMPONENT_KEYS = set(COMPONENT_FIELDS) | {"name", "anchor", "grow", "profile", "description", "bottom_anchor"}
_PARAM_FIELDS = ("thickness_mm", "offset_mm", "bottom_offset_mm")
_PROFILE_TARGETS = ("density", "thickness")


def _lesions_dir():
    """The built-in lesion types: ``models/lesions`` (shipped as package data of ``skinoptics.models``)."""
    return resources.files("skinoptics.models").joinpath("lesions")


@dataclass(frozen=True)
class Component:
    """One slab of changed tissue (see the module notes). Lengths [mm]; fractions are volume fractions.

    ``thickness_mm`` or (``bottom_anchor``, ``bottom_offset_mm``) sets its extent; str values of the length fields
    name a lesion-type parameter. ``ranges``/``sources`` hold the cited ``X_range``/``X_source`` of each field.
    """

    name: str
    anchor: str
    thickness_mm: float | str | None = None
    offset_mm: float | str = 0.0
    bottom_anchor: str | None = None
    bottom_offset_mm: float | str = 0.0
    grow: str = "down"
    melanin: float = 0.0
    eumelanin_ratio: float = 1.0
    blood: float = 0.0
    so2: float = 0.75
    scattering_scale: float = 1.0
    profile: Mapping | None = None
    ranges: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    sources: Mapping[str, str] = field(default_factory=dict)
    description: str = ""


@dataclass(frozen=True)
class LesionType:
    """A lesion type: its components, named parameters with ranges, and presentation hints.

    Attributes
    ----------
    name, description : str
    components : tuple of Component
    parameters : dict name → (value, (lo, hi), source)
        Named scalars [mm or fraction] a component field may refer to (e.g. ``breslow_mm``).
    radius_mm : float
        Default lesion radius [mm] for images.
    shape : str
        ``"disk"`` or ``"irregular"`` outline for images.
    structures : tuple of str
        Dermoscopic structures the type shows (documentation; the per-component profiles draw them).
    expected_colours : tuple of str
        The ABCD colours a dermoscopist names for this type (the reader's target).
    references : tuple of str
    source : str
        The file it came from.
    kind : str
        ``"layered"`` (components) or ``"slab"`` (the host's ``[lesion]`` at the ``depth_mm`` parameter).
    """

    name: str
    components: tuple[Component, ...]
    parameters: Mapping[str, tuple[float, tuple[float, float], str]] = field(default_factory=dict)
    radius_mm: float = 2.0
    shape: str = "disk"
    structures: tuple[str, ...] = ()
    expected_colours: tuple[str, ...] = ()
    melanin_lesion: bool = True
    description: str = ""
    references: tuple[str, ...] = ()
    source: str = ""
    kind: str = "layered"

    def with_parameters(self, **values) -> "LesionType":
        """A copy with parameter values changed (checked against their cited range)."""
        params = dict(self.parameters)
        for k, v in values.items():
            if k not in params:
                raise ValidationError(
                    "parameters", k, "one of " + (", ".join(params) or "(none)"), source=self.source or self.name
                )
            _, (lo, hi), src = params[k]
            _check_number(f"parameters.{k}", v, lo, hi, "cited range", self.source or self.name, None)
            params[k] = (float(v), (lo, hi), src)
        return replace(self, parameters=params)

    def value(self, comp: Component, fld: str) -> float:
        """A component field's number, with parameter references resolved."""
        v = getattr(comp, fld)
        return float(self.parameters[v][0]) if isinstance(v, str) else float(v)


def _check_number(fld, value, lo, hi, unit, source, component) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or math.isnan(float(value))
        or not (lo <= float(value) <= hi)
    ):
        raise ValidationError(fld, value, f"[{lo:g}, {hi:g}] {unit}", layer=component, source=source)
    return float(value)


def lesion_type_from_dict(data: dict, source: str = "<dict>") -> LesionType:
    """Build and validate a :class:`LesionType` from parsed TOML (``source`` names the file in errors)."""
    check(data, LESION_TYPE_SCHEMA, source=source)
    head = data.get("lesion", {})
    name = head.get("name", Path(source).stem)
    params = {}
    for k, spec in data.get("parameters", {}).items():
        lo, hi = _range_pair(spec["range"], f"parameters.{k}.range", source, None)
        v = _check_number(f"parameters.{k}", spec["value"], lo, hi, "(its cited range)", source, None)
        params[k] = (v, (lo, hi), str(spec.get("source", "")))
    kind = head.get("kind", "layered")
    if kind not in LESION_KINDS:
        raise ValidationError("lesion.kind", kind, "one of " + ", ".join(LESION_KINDS), source=source)
    raw = data.get("components")
    if kind == "slab":
        if raw is not None:
            raise ValidationError("components", "table", "none for kind 'slab' (the host's [lesion])", source=source)
        if "depth_mm" not in params:
            raise ValidationError(
                "parameters.depth_mm", None, "a slab's top depth {value, range, source} [mm]", source=source
            )
        raw = []
    elif not isinstance(raw, list) or not raw:
        raise ValidationError("components", raw, "one or more [[components]] tables", source=source)
    comps = []
    for i, rc in enumerate(raw):
        cname = rc.get("name", f"#{i + 1}")
        if "name" not in rc:
            raise ValidationError("name", None, "a component name", layer=cname, source=source)
        if not isinstance(cname, str) or not cname.replace("_", "").isalnum():
            raise ValidationError("name", cname, "letters, digits and '_'", layer=cname, source=source)
        ranges, sources, kw = {}, {}, {}
        for key, v in rc.items():
            if key.endswith("_range"):
                base = key[:-6]
                if base not in COMPONENT_FIELDS:
                    raise ValidationError(
                        key,
                        v,
                        "X_range for a numeric field X of " + ", ".join(COMPONENT_FIELDS),
                        layer=cname,
                        source=source,
                    )
                ranges[base] = _range_pair(v, key, source, cname)
            elif key.endswith("_source"):
                sources[key[:-7]] = str(v)
            elif key not in _COMPONENT_KEYS:
                raise ValidationError(
                    key,
                    v,
                    "a component field: " + ", ".join(sorted(_COMPONENT_KEYS)) + " (or X_range / X_source)",
                    layer=cname,
                    source=source,
                )
            else:
                kw[key] = v
        if "anchor" not in kw:
            raise ValidationError("anchor", None, "required", layer=cname, source=source)
        if ("thickness_mm" in kw) == ("bottom_anchor" in kw):
            raise ValidationError(
                "thickness_mm",
                kw.get("thickness_mm"),
                "exactly one of thickness_mm or bottom_anchor (+ bottom_offset_mm)",
                layer=cname,
                source=source,
            )
        for fld, (lo, hi, unit) in COMPONENT_FIELDS.items():
            if fld not in kw:
                continue
            v = kw[fld]
            if isinstance(v, str):
                if fld not in _PARAM_FIELDS or v not in params:
                    raise ValidationError(
                        fld,
                        v,
                        "a number"
                        + (" or a [parameters] name (" + ", ".join(params) + ")" if fld in _PARAM_FIELDS else ""),
                        layer=cname,
                        source=source,
                    )
                pv, (plo, phi), _ = params[v]
                _check_number(fld, plo, lo, hi, unit, source, cname)
                _check_number(fld, phi, lo, hi, unit, source, cname)
                continue
            _check_number(fld, v, lo, hi, unit, source, cname)
            if fld in ranges:
                rlo, rhi = ranges[fld]
                _check_number(fld, v, rlo, rhi, f"(its cited {fld}_range)", source, cname)
        grow = kw.get("grow", "down")
        if grow not in ("down", "up"):
            raise ValidationError("grow", grow, "'down' or 'up'", layer=cname, source=source)
        for akey in ("anchor", "bottom_anchor"):
            anchor = kw.get(akey, "surface")
            if not isinstance(anchor, str) or not (anchor in LANDMARKS or anchor.endswith((".top", ".bottom"))):
                raise ValidationError(
                    akey,
                    anchor,
                    "a landmark (" + ", ".join(LANDMARKS) + "), 'LAYER.top' or 'LAYER.bottom'",
                    layer=cname,
                    source=source,
                )
        prof = kw.get("profile")
        if prof is not None:
            if not isinstance(prof, Mapping) or "structure" not in prof:
                raise ValidationError(
                    "profile",
                    prof,
                    "a table {structure = NAME, target = 'density'|'thickness', floor = F, ...}",
                    layer=cname,
                    source=source,
                )
            from .structures import STRUCTURES

            if prof["structure"] not in STRUCTURES:
                raise ValidationError(
                    "profile.structure",
                    prof["structure"],
                    "one of " + ", ".join(STRUCTURES),
                    layer=cname,
                    source=source,
                )
            if prof.get("target", "density") not in _PROFILE_TARGETS:
                raise ValidationError(
                    "profile.target", prof.get("target"), "'density' or 'thickness'", layer=cname, source=source
                )
            _check_number("profile.floor", prof.get("floor", 0.0), 0.0, 1.0, "", source, cname)
        if kw.get("melanin", 0.0) + kw.get("blood", 0.0) > 1.0:
            raise ValidationError(
                "melanin+blood",
                kw.get("melanin", 0.0) + kw.get("blood", 0.0),
                "sum ≤ 1 (volume fractions)",
                layer=cname,
                source=source,
            )
        kw.pop("name", None)
        comps.append(Component(name=cname, ranges=ranges, sources=sources, **kw))
    names = [c.name for c in comps]
    if len(set(names)) != len(names):
        raise ValidationError("name", names, "unique component names", source=source)
    radius = _check_number("lesion.radius_mm", head.get("radius_mm", 2.0), 0.05, 20.0, "mm", source, None)
    shape = head.get("shape", "disk")
    if shape not in ("disk", "irregular"):
        raise ValidationError("lesion.shape", shape, "'disk' or 'irregular'", source=source)
    refs = head.get("references", [])
    return LesionType(
        name=name,
        components=tuple(comps),
        parameters=params,
        radius_mm=radius,
        shape=shape,
        structures=tuple(head.get("structures", [])),
        expected_colours=tuple(head.get("expected_colours", [])),
        melanin_lesion=bool(head.get("melanin_lesion", True)),
        description=head.get("description", ""),
        references=tuple(refs),
        source=source,
        kind=kind,
    )


def _range_pair(v, key, source, comp) -> tuple[float, float]:
    ok = (
        isinstance(v, (list, tuple))
        and len(v) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        and float(v[0]) <= float(v[1])
    )
    if not ok:
        raise ValidationError(key, v, "[lo, hi] with lo ≤ hi", layer=comp, source=source)
    return float(v[0]), float(v[1])


def list_lesion_types(kind: str | None = None) -> dict[str, str]:
    """Built-in lesion types: name → description; ``kind`` (:data:`LESION_KINDS`) keeps that kind only (e.g.
    ``"layered"``: the types that compose into any phantom; a ``"slab"`` needs a host with a ``[lesion]`` table)."""
    out = {}
    for p in sorted((e for e in _lesions_dir().iterdir() if e.name.endswith(".toml")), key=lambda e: e.name):
        try:
            head = tomllib.loads(p.read_text(encoding="utf-8")).get("lesion", {})
        except tomllib.TOMLDecodeError:
            head = {"description": "(unreadable TOML)"}
        if kind is None or head.get("kind", "layered") == kind:
            out[p.name[:-5]] = head.get("description", "")
    return out


def load_lesion_type(name_or_path) -> LesionType:
    """Load a built-in lesion type by name (:func:`list_lesion_types`) or a TOML file by path."""
    s = str(name_or_path)
    path = Path(s)
    if s.endswith(".toml") or path.exists():
        if not path.is_file():
            raise SkinOpticsError(f"{s}: lesion type file not found")
        src = str(path)
    else:
        path = _lesions_dir().joinpath(f"{s}.toml")
        if not path.is_file():
            raise ValidationError(
                "lesion type",
                s,
                "a built-in lesion type (" + ", ".join(list_lesion_types()) + ") or a .toml path",
                source="load_lesion_type",
            )
        src = f"models/lesions/{s}.toml"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SkinOpticsError(f"{src}: not valid TOML ({exc})") from exc
    return lesion_type_from_dict(data, src)


#: Anatomical landmarks a component may be anchored to, so one lesion type fits phantoms with different layer
#: names (``vct-derma-model2``: living_epidermis / dermis; physiological phantoms: basal_layer / reticular_dermis).
LANDMARKS = {
    "surface": "the skin surface (depth 0)",
    "granular": "top of the living epidermis = bottom of the stratum corneum (Breslow's reference)",
    "dej": "dermo-epidermal junction = bottom of the last layer of group 'epidermis'",
    "papillary_dermis.top": "top of the first dermal layer",
    "reticular_dermis.top": "top of the layer named reticular_dermis (or dermis)",
}


# The composition (:mod:`.lesion_compose`) is re-exported here, where callers have always found it.
from .lesion_compose import ComposedLesion, compose_lesion  # noqa: E402
