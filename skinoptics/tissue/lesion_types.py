"""Lesion types as data: ``models/lesions/*.toml``, each a set of components placed in a host skin phantom.

A **lesion type** is one TOML file with a ``[lesion]`` table (name, description, references, default radius, the
dermoscopic structures it shows), optional ``[parameters]`` (named scalars with a cited range, e.g. the Breslow
depth of a melanoma) and one or more ``[[components]]``. A **component** is a slab of changed tissue between two
depths [mm]:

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

:func:`compose_lesion` turns (host phantom, lesion type, per-pixel mask and profiles) into an ordinary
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

import torch
from torch import Tensor

from ..errors import SkinOpticsError, ValidationError
from .layers import Layer
from .model import SkinModel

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
]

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
    known = {"lesion", "parameters", "components"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValidationError(unknown[0], "table", "one of [lesion], [parameters], [[components]]", source=source)
    head = data.get("lesion", {})
    name = head.get("name", Path(source).stem)
    params = {}
    for k, spec in data.get("parameters", {}).items():
        if not isinstance(spec, Mapping) or "value" not in spec or "range" not in spec:
            raise ValidationError(
                f"parameters.{k}", spec, "a table {value = X, range = [lo, hi], source = '...'}", source=source
            )
        lo, hi = _range_pair(spec["range"], f"parameters.{k}.range", source, None)
        v = _check_number(f"parameters.{k}", spec["value"], lo, hi, "(its cited range)", source, None)
        params[k] = (v, (lo, hi), str(spec.get("source", "")))
    raw = data.get("components")
    if not isinstance(raw, list) or not raw:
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


def list_lesion_types() -> dict[str, str]:
    """Built-in lesion types: name → description."""
    out = {}
    for p in sorted((e for e in _lesions_dir().iterdir() if e.name.endswith(".toml")), key=lambda e: e.name):
        try:
            out[p.name[:-5]] = tomllib.loads(p.read_text(encoding="utf-8")).get("lesion", {}).get("description", "")
        except tomllib.TOMLDecodeError:
            out[p.name[:-5]] = "(unreadable TOML)"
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


# --------------------------------------------------------------------------------------------------- composition
@dataclass(frozen=True)
class ComposedLesion:
    """A host phantom with a lesion type composed in.

    Attributes
    ----------
    model : SkinModel
        The split stack (no ``lesion`` table): render it with any solver.
    maps : dict str → Tensor (B, H, W)
        Per-pixel maps for ``model`` (sub-layer thicknesses [mm], melanin, blood, SO2).
    mask : Tensor (B, H, W)
        The lesion mask used.
    lesion_type : LesionType
    profiles : dict component → Tensor (B, H, W)
        The profile map each component used (1 where it had none).
    """

    model: SkinModel
    maps: dict
    mask: Tensor
    lesion_type: LesionType
    profiles: dict


#: Anatomical landmarks a component may be anchored to, so one lesion type fits phantoms with different layer
#: names (``vct-derma-model2``: living_epidermis / dermis; physiological phantoms: basal_layer / reticular_dermis).
LANDMARKS = {
    "surface": "the skin surface (depth 0)",
    "granular": "top of the living epidermis = bottom of the stratum corneum (Breslow's reference)",
    "dej": "dermo-epidermal junction = bottom of the last layer of group 'epidermis'",
    "papillary_dermis.top": "top of the first dermal layer",
    "reticular_dermis.top": "top of the layer named reticular_dermis (or dermis)",
}


def _anchor_depth(model: SkinModel, anchor: str, src: str, comp: str) -> float:
    """Depth [mm] of a landmark (:data:`LANDMARKS`) or of ``LAYER.top`` / ``LAYER.bottom`` in the host."""
    tops, z = {}, 0.0
    for l in model.layers:
        tops[l.name] = (z, z + l.thickness_mm)
        z += l.thickness_mm
    names = model.layer_names
    if anchor == "surface":
        return 0.0
    if anchor == "granular":
        return tops[names[0]][1] if names[0] == "stratum_corneum" else 0.0
    if anchor == "dej":
        epi = [l.name for l in model.layers if l.group == "epidermis"]
        if not epi:
            raise ValidationError("anchor", anchor, "a host with layers of group 'epidermis'", layer=comp, source=src)
        return tops[epi[-1]][1]
    if anchor == "papillary_dermis.top" and "papillary_dermis" not in tops:
        derm = [l.name for l in model.layers if l.group == "dermis"]
        if derm:
            return tops[derm[0]][0]
    if anchor == "reticular_dermis.top" and "reticular_dermis" not in tops and "dermis" in tops:
        return tops["dermis"][0]
    lname, side = anchor.rsplit(".", 1)
    if lname not in tops:
        raise ValidationError(
            "anchor",
            anchor,
            "a landmark (" + ", ".join(LANDMARKS) + ") or LAYER.top/bottom of the host: " + ", ".join(names),
            layer=comp,
            source=src,
        )
    return tops[lname][0] if side == "top" else tops[lname][1]


def _scaled_scattering(layer: Layer, scale: float) -> dict:
    if scale == 1.0:
        return {}
    if layer.scattering is not None:
        s = layer.scattering
        return {"scattering": replace(s, a_prime_per_mm=s.a_prime_per_mm * scale)}
    return {"mus_per_mm": layer.mus_per_mm * scale}


def compose_lesion(
    host: SkinModel | str,
    lesion_type: LesionType | str,
    mask=None,
    *,
    pixel_pitch_mm: float = 0.05,
    seed: int = 0,
    profiles: Mapping[str, Tensor] | None = None,
    dtype=torch.float64,
    **parameters,
) -> ComposedLesion:
    """Compose a lesion type into a host phantom on a pixel grid.

    Parameters
    ----------
    host : SkinModel or str
        The skin phantom (name or model). Its own Table 2 ``[lesion]`` (if any) is not used.
    lesion_type : LesionType or str
        The lesion type (name or model).
    mask : Tensor (B, 1, H, W) or (B, H, W), optional
        Lesion presence in [0, 1] (scales the component thicknesses). Default: a ``(1, 1, 1)`` core pixel.
    pixel_pitch_mm : float
        Pixel pitch [mm/pixel] for the structure generators.
    seed : int
        Seed of the structure generators (component ``k`` uses ``seed + k``).
    profiles : dict, optional
        Per-component maps ``(B, H, W)`` in [0, 1] that replace the drawn profiles (e.g. all ones for the core).
    **parameters
        Values for the lesion type's ``[parameters]`` (e.g. ``breslow_mm=1.0``), range-checked.

    Returns
    -------
    ComposedLesion
    """
    from ..tissue import load_phantom
    from .structures import STRUCTURES

    model = load_phantom(host) if isinstance(host, str) else host
    lt = load_lesion_type(lesion_type) if isinstance(lesion_type, str) else lesion_type
    if parameters:
        lt = lt.with_parameters(**parameters)
    src = lt.source or lt.name
    if mask is None:
        mask = torch.ones(1, 1, 1, dtype=dtype)
    mask = torch.as_tensor(mask, dtype=dtype)
    if mask.dim() == 4:
        mask = mask[:, 0]
    if mask.dim() != 3:
        raise ValidationError("mask", tuple(mask.shape), "(B, 1, H, W) or (B, H, W)", source="compose_lesion")
    if bool(((mask < 0) | (mask > 1) | torch.isnan(mask)).any()):
        raise ValidationError("mask", float(mask.min()), "values in [0, 1]", source="compose_lesion")
    B, H, W = mask.shape

    # Nominal (maximal) extent of each component [mm], and its per-pixel thickness.
    z_bot = []
    z = 0.0
    for l in model.layers:
        z += l.thickness_mm
        z_bot.append(z)
    z_top = [b - l.thickness_mm for b, l in zip(z_bot, model.layers)]
    total = z_bot[-1]
    spans, per_pixel, used = [], {}, {}
    for k, c in enumerate(lt.components):
        ref = _anchor_depth(model, c.anchor, src, c.name) + lt.value(c, "offset_mm")
        if c.bottom_anchor is not None:  # e.g. a tumour from the DEJ down to the Breslow depth
            end = _anchor_depth(model, c.bottom_anchor, src, c.name) + lt.value(c, "bottom_offset_mm")
            t = end - ref if c.grow == "down" else ref - end
            if t < 0:
                raise ValidationError(
                    "bottom_offset_mm",
                    lt.value(c, "bottom_offset_mm"),
                    f"a bottom below the top ({ref:g} mm)",
                    layer=c.name,
                    source=src,
                )
        else:
            t = lt.value(c, "thickness_mm")
        top, bot = (ref, ref + t) if c.grow == "down" else (ref - t, ref)
        if top < -1e-12 or bot > total + 1e-12:
            raise ValidationError(
                "thickness_mm",
                t,
                f"a slab inside the host stack [0, {total:g}] mm (it spans [{top:g}, {bot:g}] mm)",
                layer=c.name,
                source=src,
            )
        spans.append((max(top, 0.0), min(bot, total), ref))
        prof = None if profiles is None else profiles.get(c.name)
        if prof is None and c.profile is not None:
            args = {k2: v for k2, v in c.profile.items() if k2 not in ("structure", "target", "floor")}
            gen = torch.Generator().manual_seed(int(seed) + k)
            prof = STRUCTURES[c.profile["structure"]](
                (H, W), pixel_pitch_mm, batch_size=B, generator=gen, mask=mask[:, None], dtype=dtype, **args
            )[:, 0]
        if prof is not None:
            prof = torch.as_tensor(prof, dtype=dtype)
            if prof.dim() == 4:
                prof = prof[:, 0]
            floor = float(c.profile.get("floor", 0.0)) if c.profile else 0.0
            prof = floor + (1.0 - floor) * prof
        used[c.name] = prof if prof is not None else torch.ones_like(mask)
        target = c.profile.get("target", "density") if c.profile else "density"
        thick_scale = mask * (used[c.name] if target == "thickness" else 1.0)
        dens = used[c.name] if target == "density" and prof is not None else None
        per_pixel[c.name] = (t * thick_scale, dens)
    order = sorted(range(len(spans)), key=lambda i: spans[i][0])
    for a, b in zip(order, order[1:]):
        if spans[b][0] < spans[a][1] - 1e-12:
            raise ValidationError(
                "offset_mm",
                spans[b][0],
                f"components that do not overlap ('{lt.components[a].name}' ends at "
                f"{spans[a][1]:g} mm, '{lt.components[b].name}' starts at {spans[b][0]:g} mm)",
                layer=lt.components[b].name,
                source=src,
            )

    layers, maps, alias_map = [], {}, {}
    for li, l in enumerate(model.layers):
        Z0, Z1 = z_top[li], z_bot[li]
        inside = [i for i in order if spans[i][0] < Z1 - 1e-12 and spans[i][1] > Z0 + 1e-12]
        if not inside:
            layers.append(l)
            alias_map[l.name] = [l.name]
            continue
        # Per-pixel piece interval inside this host layer.
        cursor = torch.full((B, H, W), Z0, dtype=dtype)
        pieces = []
        for i in inside:
            c = lt.components[i]
            thick, dens = per_pixel[c.name]
            ref = spans[i][2]
            top = torch.full_like(thick, ref) if c.grow == "down" else ref - thick
            bot = top + thick
            ptop = top.clamp(Z0, Z1)
            pbot = bot.clamp(Z0, Z1)
            ptop = torch.maximum(ptop, cursor)
            pbot = torch.maximum(pbot, ptop)
            pieces.append((c, ptop - cursor, pbot - ptop, dens))
            cursor = pbot
        names = [l.name]
        gaps = [pieces[0][1]]
        sub_layers = [l.replace(name=l.name)]
        for k, (c, gap_before, thick, dens) in enumerate(pieces):
            if k > 0:
                gaps.append(gap_before)
                gname = f"{l.name}~{k}"
                sub_layers.append(l.replace(name=gname))
                names.append(gname)
            pname = f"{l.name}+{c.name}"
            mel_add, blood_add = lt.value(c, "melanin"), lt.value(c, "blood")
            keep = 1.0 - mel_add - blood_add
            mel = l.melanin * keep + mel_add
            blood = l.blood * keep + blood_add
            ratio = (
                ((l.melanin * keep * l.eumelanin_ratio + mel_add * c.eumelanin_ratio) / mel)
                if mel > 0
                else l.eumelanin_ratio
            )
            so2 = ((l.blood * keep * l.so2 + blood_add * c.so2) / blood) if blood > 0 else l.so2
            changes = dict(
                name=pname,
                melanin=mel,
                blood=blood,
                eumelanin_ratio=ratio,
                so2=so2,
                water=l.water * keep,
                fat=l.fat * keep,
                **_scaled_scattering(l, c.scattering_scale),
            )
            try:
                sub_layers.append(l.replace(**changes).validate(src))
            except ValidationError as exc:
                raise ValidationError(
                    "melanin+blood",
                    mel + blood,
                    f"a component that fits host layer '{l.name}' ({exc})",
                    layer=c.name,
                    source=src,
                ) from None
            names.append(pname)
            maps[f"{pname}.thickness_mm"] = thick
            if dens is not None:
                maps[f"{pname}.melanin"] = l.melanin * (1 - (mel_add + blood_add) * dens) + mel_add * dens
                if blood_add > 0:
                    maps[f"{pname}.blood"] = l.blood * (1 - (mel_add + blood_add) * dens) + blood_add * dens
        below = torch.full_like(cursor, Z1) - cursor
        gaps.append(below)
        tail = f"{l.name}~{len(pieces)}"
        sub_layers.append(l.replace(name=tail))
        names.append(tail)
        layers.extend(sub_layers)  # [host, piece 1, host~1, piece 2, ..., host~k]
        gap_names = [n for n in names if "+" not in n]
        for gname, gthk in zip(gap_names, gaps):
            maps[f"{gname}.thickness_mm"] = gthk.clamp_min(0.0)
        alias_map[l.name] = gap_names
    aliases = {}
    for alias, targets in model.map_aliases.items():
        new = []
        for t in targets:
            lname, fld = t.split(".", 1)
            new += [f"{n}.{fld}" for n in alias_map.get(lname, [lname])]
        aliases[alias] = tuple(new)
    composed = SkinModel(
        name=f"{model.name}+{lt.name}",
        layers=tuple(layers),
        lesion=None,
        n_above=model.n_above,
        n_below=model.n_below,
        map_aliases=aliases,
        description=f"{model.description} with lesion type {lt.name}",
        source=model.source,
    )
    return ComposedLesion(composed, maps, mask, lt, used)
