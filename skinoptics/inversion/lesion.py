"""Lesion chromophore parameters for the inversion: a lesion type composed into a skin as one free-able column.

:func:`lesion_column` composes a lesion type of the library (``models/lesions/*.toml``) into a host phantom at a
lesion-core pixel (every profile 1, the component thicknesses folded into the layers) and adds map aliases for
the lesion's chromophores, so :func:`~skinoptics.inversion.fit_spectra` and :func:`~skinoptics.inversion.fit_image`
free them like any skin parameter and report them with their Gauss-Newton uncertainty:

=========================  ================  ======  ===================================================
name                       range             scale   what it sets
=========================  ================  ======  ===================================================
``dej_melanin``            [0.002, 0.6]      log     melanin volume fraction of the lesion layers in the
                                                     epidermis (junctional nests, basal melanin at the DEJ)
``dermal_melanin``         [0.001, 0.3]      log     melanin of the lesion layers in the dermis (dermal
                                                     nests, melanophages, blue-naevus melanocytes)
``lesion_blood``           [0.001, 0.5]      log     blood volume fraction of the lesion layers
``collagen_scattering``    [1, 12] 1/mm      log     reduced scattering a' (500 nm) of every dermal layer
=========================  ================  ======  ===================================================

Each alias sets the lesion layer with the largest value to the parameter and the others in proportion (the lesion type's own ratios
between its layers are kept). Ranges: epidermal melanosome fractions up to 43 % (Jacques 1998) and more inside
melanocytic nests; dermal melanin of blue naevi a few % (the library's ``melanin_range``); a' of dermis 2-7 /mm
(Salomatina 2006; Jacques 2013) widened for scar-like, collagen-rich regression. The depth of the dermal
melanin is not a free parameter yet (it is the lesion type's geometry). A layer field that a lesion parameter sets
is removed from the host's aliases (``blood`` then sets the host layers only).
"""

from __future__ import annotations

import torch

from ..errors import ValidationError
from ..tissue import SkinModel
from .parameters import Bound

__all__ = ["LESION_PARAMETERS", "lesion_column"]

#: Free lesion parameters: name → Bound (pass ``bounds=LESION_PARAMETERS`` restricted to the freed names, or let
#: :func:`lesion_bounds` do it).
LESION_PARAMETERS = {
    "dej_melanin": Bound(0.002, 0.6, "log", "volume fraction"),
    "dermal_melanin": Bound(0.001, 0.3, "log", "volume fraction"),
    "lesion_blood": Bound(0.001, 0.5, "log", "volume fraction"),
    "collagen_scattering": Bound(1.0, 12.0, "log", "a' [1/mm] at 500 nm"),
}


def lesion_bounds(model: SkinModel, free) -> dict:
    """Bounds for the lesion names in ``free`` (the ``bounds=`` argument of a fit): :data:`LESION_PARAMETERS`,
    with the upper end of a volume fraction lowered so that every target layer keeps melanin + blood + water +
    fat ≤ 0.99 (the fixed fractions at their values in ``model``, the room left shared by the freed ones)."""
    from dataclasses import replace as _replace

    free = [k for k in free if k in LESION_PARAMETERS]
    freed = {}  # layer → the fraction fields set by free parameters
    for k in free:
        for lname, fld, _ in model.map_targets(k):
            if fld in _FRACTIONS:
                freed.setdefault(lname, set()).add(fld)
    out = {}
    for k in free:
        b = LESION_PARAMETERS[k]
        hi = b.hi
        for lname, fld, factor in model.map_targets(k):
            if fld in _FRACTIONS:
                layer = model.layer(lname)
                fixed = sum(float(getattr(layer, f)) for f in _FRACTIONS if f not in freed[lname])
                hi = min(hi, (0.99 - fixed) / len(freed[lname]) / factor)  # the room shared by the freed fields
        if not hi > b.lo:
            raise ValidationError(
                k, hi, f"> {b.lo} (room left in the layer's volume fractions)", source="lesion_bounds"
            )
        out[k] = _replace(b, hi=hi)
    return out


_FRACTIONS = ("melanin", "blood", "water", "fat")


def _alias(layers, field: str):
    """``("L0.field", "L1.field*f1", …)`` with ``f_i = value_i / value_0`` ≤ 1: the layer with the largest value
    first (non-zero values only)."""
    vals = [(l.name, float(getattr(l, field) if field != "a_prime_per_mm" else l.scattering.a_prime_per_mm))
            for l in layers]  # fmt: skip
    vals = sorted([(n, v) for n, v in vals if v > 0], key=lambda nv: -nv[1])
    if not vals:
        return None
    ref = vals[0][1]
    return tuple(f"{n}.{field}" + ("" if i == 0 else f"*{v / ref:.12g}") for i, (n, v) in enumerate(vals))


def lesion_column(host, lesion_type, **parameters) -> SkinModel:
    """A lesion-core column of ``lesion_type`` in ``host`` with the aliases of :data:`LESION_PARAMETERS`.

    Parameters
    ----------
    host : SkinModel or str
        The skin phantom.
    lesion_type : str or LesionType
        A lesion type of the library.
    **parameters
        The lesion type's ``[parameters]`` (e.g. ``breslow_mm``).

    Returns
    -------
    SkinModel
        The split stack with the thicknesses of the core pixel, its host aliases, and ``dej_melanin``,
        ``dermal_melanin``, ``lesion_blood`` (where the type has such layers) and ``collagen_scattering``.
    """
    from dataclasses import replace

    from ..tissue import load_phantom
    from ..tissue.lesion_types import compose_lesion, load_lesion_type

    model = load_phantom(host) if isinstance(host, str) else host
    lt = load_lesion_type(lesion_type) if isinstance(lesion_type, str) else lesion_type
    ones = {c.name: torch.ones(1, 1, 1, dtype=torch.float64) for c in lt.components}
    comp = compose_lesion(model, lt, None, profiles=ones, **parameters)
    col = comp.model
    for k, v in comp.maps.items():
        col = col.with_map_value(k, float(v.reshape(())))
    lesion_layers = [l for l in col.layers if "+" in l.name and l.thickness_mm > 0]
    epi = [l for l in lesion_layers if l.group == "epidermis"]
    derm = [l for l in lesion_layers if l.group != "epidermis"]
    aliases = dict(col.map_aliases)
    for name, layers, fld in (
        ("dej_melanin", epi, "melanin"),
        ("dermal_melanin", derm, "melanin"),
        ("lesion_blood", lesion_layers, "blood"),
        (
            "collagen_scattering",
            [l for l in col.layers if l.group == "dermis" and l.thickness_mm > 0],
            "a_prime_per_mm",
        ),
    ):
        a = _alias(layers, fld)
        if a is not None:
            aliases[name] = a
    # a field set by a lesion parameter is taken out of the host's aliases (one map per field)
    owned = {t.split("*")[0] for k in LESION_PARAMETERS if k in aliases for t in aliases[k]}
    for k, targets in list(aliases.items()):
        if k not in LESION_PARAMETERS:
            kept = tuple(t for t in targets if t.split("*")[0] not in owned)
            if kept:
                aliases[k] = kept
            else:
                del aliases[k]
    if not any(k in aliases for k in ("dej_melanin", "dermal_melanin", "lesion_blood")):
        raise ValidationError(
            "lesion_type", lt.name, "a lesion type with melanin or blood in its layers", source="lesion_column"
        )
    return replace(col, map_aliases=aliases)
