"""Composing a lesion type (:mod:`skinoptics.tissue.lesion_types`) into a host phantom on a pixel grid.

:func:`compose_lesion` is the one lesion abstraction: any lesion type, layered components or the VCT-Derma
``slab``, becomes a :class:`ComposedLesion` holding what the lesion is: the model to render, its per-pixel maps,
its mask, its nominal top depth and thickness [mm]. Render it with
``Dermatoscope.render(c.model, c.maps, lesion_depth_mm=c.lesion_depth_mm)``; turn it into the Monte Carlo's
inclusion with :func:`skinoptics.montecarlo.inclusion.lesion_cylinder`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Mapping

import torch
from torch import Tensor

from ..errors import ValidationError
from .layers import Layer
from .model import SkinModel

if TYPE_CHECKING:
    from .lesion_types import LesionType

__all__ = ["ComposedLesion", "compose_lesion", "PHANTOM_LESION_TYPE"]

#: The lesion of a phantom without a library type: its own Table 2 ``[lesion]`` slab at a chosen depth
#: (``models/lesions/vct-derma-slab.toml``).
PHANTOM_LESION_TYPE = "vct-derma-slab"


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
    depth_mm, thickness_mm : float
        Nominal top depth and thickness [mm] of the lesion (of its deepest-reaching span of components, at full
        mask and profile).
    lesion_depth_mm : float or None
        A ``slab`` lesion's top depth [mm], for ``Dermatoscope.render(..., lesion_depth_mm=...)`` (the model keeps
        the host's ``[lesion]`` and ``maps`` hold its ``lesion_mask``); None for a layered lesion (its depths are
        in ``maps``).
    """

    model: SkinModel
    maps: dict
    mask: Tensor
    lesion_type: LesionType
    profiles: dict
    depth_mm: float = 0.0
    thickness_mm: float = 0.0
    lesion_depth_mm: float | None = None


def _anchor_depth(model: SkinModel, anchor: str, src: str, comp: str) -> float:
    """Depth [mm] of a landmark (:data:`~.lesion_types.LANDMARKS`) or of ``LAYER.top`` / ``LAYER.bottom`` in the
    host."""
    from .lesion_types import LANDMARKS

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
    from .lesion_types import load_lesion_type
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
    if lt.kind == "slab":
        return _compose_slab(model, lt, mask, src)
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
    top = min((sp[0] for sp in spans), default=0.0)
    bottom = max((sp[1] for sp in spans), default=0.0)
    return ComposedLesion(composed, maps, mask, lt, used, depth_mm=top, thickness_mm=bottom - top)


def _compose_slab(model: SkinModel, lt, mask: Tensor, src: str) -> ComposedLesion:
    """A ``slab`` lesion type: the host's own ``[lesion]`` with its top at the type's ``depth_mm`` [mm]."""
    if model.lesion is None:
        raise ValidationError(
            "host", model.name, f"a phantom with a [lesion] table (lesion type '{lt.name}' is its slab)", source=src
        )
    depth = float(lt.parameters["depth_mm"][0])
    total = sum(l.thickness_mm for l in model.layers)
    if depth + model.lesion.thickness_mm > total + 1e-12:
        raise ValidationError(
            "parameters.depth_mm",
            depth,
            f"[0, {total - model.lesion.thickness_mm:g}] mm (the slab inside the host stack)",
            source=src,
        )
    return ComposedLesion(
        model,
        {"lesion_mask": mask},
        mask,
        lt,
        {},
        depth_mm=depth,
        thickness_mm=float(model.lesion.thickness_mm),
        lesion_depth_mm=depth,
    )
