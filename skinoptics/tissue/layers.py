"""Layer and lesion descriptions with their validation rules.

A :class:`Layer` holds one slab's geometry, refractive index, scattering and chromophore content. Every field has
a documented unit and allowed range (:data:`LAYER_FIELDS`); :func:`check_field` enforces them with an error that
names the source, layer, field, value and range. Nothing is clamped.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

from ..errors import ValidationError
from ..spectra import CHROMOPHORES, AnisotropyLaw, ScatteringLaw

__all__ = [
    "Layer",
    "Lesion",
    "LAYER_FIELDS",
    "SCATTER_FIELDS",
    "chromophore_fields",
    "VOLUME_FRACTIONS",
    "check_field",
    "check_volume_sum",
]

INF = math.inf

#: Structural fields: field → (lower, upper, lower inclusive, upper inclusive, unit/description).
_STRUCTURE_FIELDS: dict[str, tuple[float, float, bool, bool, str]] = {
    "thickness_mm": (0.0, INF, True, True, "mm"),
    "n": (1.0, INF, True, False, "refractive index"),
    "g": (-1.0, 1.0, False, False, "anisotropy"),
    "mus_per_mm": (0.0, INF, True, False, "1/mm (grey scattering)"),
    "mua_per_mm": (0.0, INF, True, False, "1/mm (grey absorption)"),
}


def chromophore_fields() -> dict[str, tuple[tuple[float, float, bool, bool, str], float]]:
    """Layer fields generated from :data:`skinoptics.spectra.CHROMOPHORES`: field → (range spec, default)."""
    out = {}
    for c in CHROMOPHORES.values():
        lo, hi = c.allowed
        out[c.field] = ((lo, hi, True, not math.isinf(hi), c.unit), 0.0)
        if c.mix_field:
            out[c.mix_field] = ((0.0, 1.0, True, True, c.mix_unit), c.mix_default)
    return out


#: field → (lower, upper, lower inclusive, upper inclusive, unit/description): the structural fields and one per
#: chromophore concentration / mixing fraction of the registry.
LAYER_FIELDS: dict[str, tuple[float, float, bool, bool, str]] = {
    **_STRUCTURE_FIELDS,
    **{k: spec for k, (spec, _) in chromophore_fields().items()},
}
#: Fields that are volume fractions of the same layer and must sum to at most 1.
VOLUME_FRACTIONS = tuple(c.field for c in CHROMOPHORES.values() if c.volume_fraction)


def _with_chromophore_fields(cls):
    """Add one float field per registry concentration / mixing fraction to the dataclass ``cls`` (before ``group``)."""
    ann = {k: v for k, v in cls.__annotations__.items() if k != "group"}
    for fld, (_, default) in chromophore_fields().items():
        ann[fld] = "float"
        setattr(cls, fld, default)
    ann["group"] = cls.__annotations__["group"]
    cls.__annotations__ = ann
    return cls


#: Fields of a layer's ScatteringLaw (also per-pixel maps ``"layer.a_prime_per_mm"`` etc.).
SCATTER_FIELDS = {
    "a_prime_per_mm": (0.0, INF, True, False, "1/mm"),
    "f_ray": (0.0, 1.0, True, True, "fraction"),
    "b_mie": (0.0, INF, True, False, "Mie exponent"),
}


def _range_text(lo, hi, lo_inc, hi_inc, unit) -> str:
    return f"{'[' if lo_inc else '('}{lo:g}, {hi:g}{']' if hi_inc else ')'} {unit}"


def check_field(field: str, value: float, *, layer: str | None, source: str | None, spec=None) -> float:
    """Check one scalar field against :data:`LAYER_FIELDS`; return it as float or raise :class:`ValidationError`."""
    lo, hi, lo_inc, hi_inc, unit = spec or LAYER_FIELDS[field]
    allowed = _range_text(lo, hi, lo_inc, hi_inc, unit)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValidationError(field, value, allowed, layer=layer, source=source, hint="expected a number")
    v = float(value)
    ok = not math.isnan(v) and (v >= lo if lo_inc else v > lo) and (v <= hi if hi_inc else v < hi)
    if field == "thickness_mm" and math.isinf(v):
        ok = False  # infinite thickness is only allowed through OpticalProperties (semi-infinite solver cases)
    if not ok:
        raise ValidationError(
            field, v, allowed if field != "thickness_mm" else "[0, inf) mm, finite", layer=layer, source=source
        )
    return v


def check_volume_sum(values: dict, *, layer: str | None, source: str | None) -> None:
    total = sum(float(values.get(k, 0.0)) for k in VOLUME_FRACTIONS)
    if total > 1.0 + 1e-12:
        raise ValidationError(
            "+".join(VOLUME_FRACTIONS), total, "sum ≤ 1 (volume fractions)", layer=layer, source=source
        )


@dataclass(frozen=True)
@_with_chromophore_fields
class Layer:
    """One tissue slab.

    Attributes
    ----------
    name : str
        Layer name, unique in its stack (e.g. ``"living_epidermis"``).
    thickness_mm : float
        Thickness [mm], finite, ≥ 0.
    n : float
        Refractive index, ≥ 1.
    g : float or AnisotropyLaw
        Scattering anisotropy, in (−1, 1), a constant or a law g(λ).
    scattering : ScatteringLaw or None
        Reduced-scattering law mus'(λ); mus = mus'/(1 − g). Exclusive with ``mus_per_mm``.
    mus_per_mm : float or None
        Grey (wavelength-independent) scattering coefficient [1/mm].
    mua_per_mm : float
        Grey absorption [1/mm] added to the chromophores (Model 1 uses only this).
    <chromophore fields> : float
        One field per entry of :data:`skinoptics.spectra.CHROMOPHORES` (generated from the registry), e.g.
        ``melanin`` [melanosome volume fraction] with ``eumelanin_ratio``, ``blood`` [whole-blood volume fraction]
        with ``so2``, ``beta_carotene_g_per_L`` and ``bilirubin_g_per_L`` [g/L], ``water``, ``fat`` [volume
        fraction], ``baseline`` [scale on Jacques' bloodless-skin absorption]. Ranges in :data:`LAYER_FIELDS`.
    group : str
        Free tag ("epidermis", "dermis", "blood_net", …) used by tables and map aliases.
    """

    name: str
    thickness_mm: float
    n: float = 1.4
    g: float | AnisotropyLaw = 0.9
    scattering: ScatteringLaw | None = None
    mus_per_mm: float | None = None
    mua_per_mm: float = 0.0
    group: str = ""

    def __post_init__(self):
        self.validate()

    def validate(self, source: str | None = None) -> "Layer":
        """Check every field; raise :class:`ValidationError` naming ``source``, the layer and the field."""
        src = source or "Layer"
        for f in LAYER_FIELDS:
            v = getattr(self, f)
            if f == "mus_per_mm" and v is None:
                continue
            if f == "g" and isinstance(v, AnisotropyLaw):
                check_field("g", v.g0, layer=self.name, source=src)
                continue
            check_field(f, v, layer=self.name, source=src)
        if self.scattering is None and self.mus_per_mm is None:
            raise ValidationError("scattering", None, "a scattering law or mus_per_mm", layer=self.name, source=src)
        if self.scattering is not None and self.mus_per_mm is not None:
            raise ValidationError(
                "mus_per_mm", self.mus_per_mm, "absent when a scattering law is given", layer=self.name, source=src
            )
        if self.scattering is not None:
            for k, spec in SCATTER_FIELDS.items():
                check_field(f"scattering.{k}", getattr(self.scattering, k), layer=self.name, source=src, spec=spec)
        check_volume_sum(asdict(self), layer=self.name, source=src)
        return self

    def replace(self, **changes) -> "Layer":
        """A copy with ``changes`` applied (validated); ``a_prime_per_mm``, ``f_ray``, ``b_mie`` change the law."""
        scat = {k: changes.pop(k) for k in list(changes) if k in SCATTER_FIELDS}
        if scat:
            if self.scattering is None:
                k = sorted(scat)[0]
                raise ValidationError(
                    k, scat[k], "a layer with a scattering law", layer=self.name, source="Layer.replace"
                )
            changes["scattering"] = replace(self.scattering, **{k: float(v) for k, v in scat.items()})
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValidationError(
                sorted(unknown)[0],
                changes[sorted(unknown)[0]],
                "a Layer field: " + ", ".join(f.name for f in fields(self)),
                layer=self.name,
                source="Layer.replace",
            )
        return replace(self, **changes)


@dataclass(frozen=True)
class Lesion(Layer):
    """A melanin lesion inserted at a depth, replacing the tissue it occupies (laterally infinite in 1-D solves).

    Same fields as :class:`Layer` (``thickness_mm`` is the lesion thickness) plus ``default_depth_mm``, the top
    depth [mm] below the skin surface used when none is given.
    """

    default_depth_mm: float = 0.0

    def validate(self, source: str | None = None) -> "Lesion":
        super().validate(source)
        check_field(
            "default_depth_mm",
            self.default_depth_mm,
            layer=self.name,
            source=source or "Lesion",
            spec=(0.0, INF, True, False, "mm"),
        )
        return self
