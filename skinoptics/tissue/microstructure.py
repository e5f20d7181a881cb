"""Skin micro-structure from anatomy: seeded per-pixel maps of normal skin (issue 20).

:func:`skin_microstructure` turns a phantom (plain or with a composed lesion,
:func:`skinoptics.tissue.lesion_types.compose_lesion`) and a pixel grid into the per-pixel maps that
:meth:`skinoptics.imaging.dermatoscope.Dermatoscope.render` takes (``"layer.field"`` keys, absolute values, shapes
``(B, H, W)``), plus a ``surface_shading`` map in (0, 1] (the relief's shading of the illumination, applied to the
apparent reflectance by the dermatoscope). Each part is one option of :class:`MicroStructure` (``None`` or 0
switches it off) and draws only from its own seeded generator:

- **rete ridges / dermal papillae** (:func:`skinoptics.tissue.structures.rete_ridges`): the dermo-epidermal junction undulates; over a papilla the
  living epidermis is thinner, at a ridge thicker, and the basal layer, which wraps the ridge, carries more melanin
  per column. Papilla spacing ≈ 0.1 mm (dermal papilla density 70-150 /mm² on the forearm and back, Huzaira et al.,
  J Invest Dermatol 116:846, 2001; Sauermann et al., Skin Res Technol 8:52, 2002), rete depth 0.02-0.06 mm
  (Huzaira 2001). The faint network of normal skin and a junctional lesion's network (its basal melanin is
  modulated by the same ridges) follow from this field, not from a painted mesh.
- **capillary loops and subpapillary plexus**: one loop per papilla (Braverman, Microcirculation 7:369, 2000:
  loops 10-20 µm wide in each papilla; the subpapillary plexus 0.3-0.5 mm below the surface, its vessels 40-50 µm
  wide in a mesh of about 0.5-1 mm); papillary-dermis blood rises in the papillae, the plexus
  blood follows a vessel net.
- **follicular openings / pores**: 0.05-0.1 mm openings at 0.2-1 /mm² (Otberg et al., J Invest Dermatol 122:14,
  2004: 18-29 /cm² on forearm and back, up to 290 /cm² on the forehead), each a shading dip with a keratin plug
  (stratum-corneum scattering ×3, the white specks of real dermoscopy).
- **surface furrows** (sulci cutis): lines 0.03-0.06 mm wide about 0.3-1 mm apart in two or three directions
  (Piérard et al., Int J Cosmet Sci 2003; the skin micro-relief rhombi), shading down to ``furrow_shading``.
- **hair**: pigmented shafts 0.05-0.1 mm across (terminal hair 60-80 µm, Robbins, *Chemical and Physical Behavior
  of Human Hair*), modelled as a thickened, melanised stratum corneum column under the shaft (eumelanin volume
  fraction ``hair_melanin``), and a shadow band beside it.
- **mm-scale mottling** of epidermal melanin and dermal blood: smooth fields of ~1 mm correlation, relative std
  ``mottling`` (the heterogeneity of skin chromophore maps at mm scales, e.g. Jolivot et al., Skin Res Technol
  19:e48, 2013).

The maps are multiplicative modulations of the phantom's own values, so the tissue keeps its calibrated means
(volume fractions ``v`` are modulated through their odds, ``v f / (1 − v + v f)``, which is ``v f`` for the small
fractions of normal skin and stays below 1 in a lesion's dense pieces); every value stays inside the layer-field
ranges (:class:`skinoptics.errors.ValidationError` otherwise). Lengths in
[mm]; pixel ``(i, j)`` has its centre at ``x = (j + 0.5) p``, ``y = (i + 0.5) p`` [mm] (pitch ``p`` [mm/pixel]).
The dermis below the rete keeps its thickness (a 1-D column cannot represent the interdigitation; the deeper layers
shift by at most half the rete depth, below the depth resolution of visible reflectance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from ..errors import ValidationError
from .structures import pixel_grid, rete_ridges, smooth_noise

__all__ = ["MicroStructure", "SkinTexture", "skin_microstructure"]

_SRC = "skinoptics.tissue.microstructure"


@dataclass(frozen=True)
class MicroStructure:
    """Options of :func:`skin_microstructure`; a 0 switches a part off. Lengths [mm], densities [1/mm²].

    Defaults are the cited anatomical scales of the module docstring (light skin, forearm/back).
    """

    papilla_spacing_mm: float = 0.1
    rete_depth_mm: float = 0.04
    basal_contrast: float = 0.6
    capillary_blood: float = 1.5
    plexus_mesh_mm: float = 0.7
    plexus_width_mm: float = 0.045
    pore_density_per_mm2: float = 0.5
    pore_radius_mm: float = 0.04
    furrow_spacing_mm: float = 0.5
    furrow_width_mm: float = 0.045
    furrow_shading: float = 0.82
    hair_count_per_mm2: float = 0.08
    hair_width_mm: float = 0.07
    hair_melanin: float = 0.3
    mottling: float = 0.15
    mottling_scale_mm: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            hi = 1.0 if f.name in ("furrow_shading", "hair_melanin", "basal_contrast", "mottling") else 10.0
            if not (isinstance(v, (int, float)) and math.isfinite(float(v)) and 0.0 <= float(v) <= hi):
                raise ValidationError(f.name, v, f"[0, {hi:g}]", source=_SRC)

    @classmethod
    def off(cls) -> "MicroStructure":
        """Every part switched off (a clean physics image)."""
        return cls(**{f.name: 0.0 for f in fields(cls)})


@dataclass(frozen=True)
class SkinTexture:
    """Output of :func:`skin_microstructure`: ``maps`` (``"layer.field"`` → ``(B, H, W)``) and ``surface_shading``
    ``(B, H, W)`` in (0, 1]; ``fields`` the named intermediate fields (``rete``, ``hair``, …) ``(B, H, W)``."""

    maps: dict
    surface_shading: Tensor
    fields: dict

    def render_maps(self) -> dict:
        """``maps`` plus ``surface_shading``: what :meth:`Dermatoscope.render` takes."""
        return {**self.maps, "surface_shading": self.surface_shading}


def _gen(seed: int, part: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(seed) * 7919 + part)


def _lines(xx, yy, spacing, width, gen, n_dir=3):
    """Soft random line families (furrows, vessels): ``n_dir`` directions, lines ``spacing`` [mm] apart (±40 %),
    a Gaussian cross-section of FWHM ``width`` [mm], each line gently wavy; ``(H, W)`` in [0, 1]."""
    out = torch.zeros_like(xx)
    sig = width / 2.355
    for k in range(n_dir):
        th = (k + float(torch.rand((), generator=gen))) * math.pi / n_dir
        u = xx * math.cos(th) + yy * math.sin(th)
        v = -xx * math.sin(th) + yy * math.cos(th)
        wav = 0.3 * spacing * torch.sin(2 * math.pi * v / (3 * spacing) + 6.28 * float(torch.rand((), generator=gen)))
        lo, hi = float((u + wav).min()), float((u + wav).max())
        pos = lo - spacing * float(torch.rand((), generator=gen))
        while pos < hi + spacing:
            d = (u + wav - pos) / sig
            strength = 0.5 + 0.5 * float(torch.rand((), generator=gen))
            out = torch.maximum(out, strength * torch.exp(-0.5 * d * d))
            pos += spacing * (0.6 + 0.8 * float(torch.rand((), generator=gen)))
    return out


def _blobs(xx, yy, density, radius, gen, area):
    """Soft Gaussian blobs ``(H, W)`` in [0, 1] at a Poisson number ``density × area`` of uniform positions."""
    n = int(torch.poisson(torch.tensor([density * area], dtype=torch.float64), generator=gen).item())
    out = torch.zeros_like(xx)
    W, H = float(xx.max()) + float(xx.min()), float(yy.max()) + float(yy.min())
    for _ in range(n):
        cx, cy = float(torch.rand((), generator=gen)) * W, float(torch.rand((), generator=gen)) * H
        r = radius * (0.6 + 0.8 * float(torch.rand((), generator=gen)))
        out = torch.maximum(out, torch.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * (r / 1.2) ** 2)))
    return out


def _hairs(xx, yy, count_density, width, gen, area):
    """Hair shafts ``(H, W)`` in [0, 1] (soft cylinder profile) and their shadow band ``(H, W)`` in [0, 1]."""
    n = int(torch.poisson(torch.tensor([count_density * area], dtype=torch.float64), generator=gen).item())
    shaft, shadow = torch.zeros_like(xx), torch.zeros_like(xx)
    W, H = float(xx.max()) + float(xx.min()), float(yy.max()) + float(yy.min())
    for _ in range(n):
        cx, cy = float(torch.rand((), generator=gen)) * W, float(torch.rand((), generator=gen)) * H
        th = float(torch.rand((), generator=gen)) * math.pi
        bend = (float(torch.rand((), generator=gen)) - 0.5) * 0.3  # curvature [1/mm]
        wd = width * (0.7 + 0.6 * float(torch.rand((), generator=gen)))
        u = (xx - cx) * math.cos(th) + (yy - cy) * math.sin(th)
        v = -(xx - cx) * math.sin(th) + (yy - cy) * math.cos(th) - bend * u * u
        r = (2 * v / wd).abs()
        shaft = torch.maximum(shaft, torch.sqrt((1 - r * r).clamp_min(0)))  # chord length of the cylinder
        shadow = torch.maximum(shadow, torch.exp(-0.5 * ((v - 0.9 * wd) / (0.5 * wd)) ** 2) * (r > 1))
    return shaft, shadow


def _value(model, maps, name, fld, B, H, W, dtype):
    key = f"{name}.{fld}"
    if key in maps:
        return maps[key]
    layer = model.layer(name)
    src = layer.scattering if fld in ("a_prime_per_mm", "f_ray", "b_mie") else layer
    return torch.full((B, H, W), float(getattr(src, fld)), dtype=dtype)


def _pieces(model, host):
    """Layers of ``model`` that come from host layer ``host`` (itself, its gaps ``host~k`` and lesion pieces)."""
    return [n for n in model.layer_names if n == host or n.startswith(host + "~") or n.startswith(host + "+")]


def skin_microstructure(
    model, image_size, pixel_pitch_mm, *, options: MicroStructure | None = None, seed: int = 0, maps=None, dtype=None
) -> SkinTexture:
    """Per-pixel micro-structure maps of ``model`` on a ``(H, W)`` grid of pitch ``pixel_pitch_mm`` [mm/pixel].

    Parameters
    ----------
    model : SkinModel
        A layered phantom built on ``skin-physiological`` (layers ``stratum_corneum``, ``living_epidermis``,
        ``basal_layer``, ``papillary_dermis``, ``upper_plexus``), possibly with a composed lesion. Other phantoms
        (e.g. the VCT-Derma stacks) get only the parts whose layers they have.
    maps : dict, optional
        Existing maps (a composed lesion's); the micro-structure modulates them (their thickness maps get the rete
        undulation added) and the result holds them all.
    options : MicroStructure, optional
        Default :class:`MicroStructure` ().
    seed : int
        Each part draws from its own generator seeded from ``seed``.

    Returns
    -------
    SkinTexture
    """
    opt = options or MicroStructure()
    base = dict(maps or {})
    dtype = dtype or next((v.dtype for v in base.values() if isinstance(v, Tensor)), torch.float64)
    h, w, p, xx, yy = pixel_grid(image_size, pixel_pitch_mm, dtype, None)
    B = next((v.shape[0] for v in base.values() if isinstance(v, Tensor)), 1)
    area = h * w * p * p
    names = set(model.layer_names)
    out = dict(base)
    fieldmaps: dict = {}
    shading = torch.ones(B, h, w, dtype=dtype)

    def scale(host, fld, factor, lesion=False):  # modulate a field of the host pieces (and the lesion's, if asked)
        for n in _pieces(model, host):
            if "+" in n and not lesion:
                continue
            v = _value(model, out, n, fld, B, h, w, dtype)
            if float(v.abs().max()) > 0:
                if fld in ("melanin", "blood"):  # a volume fraction: scale its odds v/(1-v), so it stays in [0, 1)
                    out[f"{n}.{fld}"] = v * factor / (1 - v + v * factor)
                else:
                    out[f"{n}.{fld}"] = v * factor

    if opt.papilla_spacing_mm > 0 and "living_epidermis" in names:
        rete = rete_ridges((h, w), p, spacing_mm=opt.papilla_spacing_mm, batch_size=B, generator=_gen(seed, 1))[:, 0]
        rete = rete.to(dtype)
        fieldmaps["rete"] = rete
        if opt.rete_depth_mm > 0:
            t = _value(model, out, "living_epidermis", "thickness_mm", B, h, w, dtype)
            out["living_epidermis.thickness_mm"] = (t + opt.rete_depth_mm * (rete - 0.5)).clamp_min(0.2 * t)
        if opt.basal_contrast > 0 and "basal_layer" in names:
            scale("basal_layer", "melanin", 1 + opt.basal_contrast * (rete - 0.5) * 2 * 0.99, lesion=True)
        if opt.capillary_blood > 0 and "papillary_dermis" in names:
            loops = (1 - rete).clamp(0, 1) ** 4  # the loop sits in the papilla's centre
            scale("papillary_dermis", "blood", 1 + opt.capillary_blood * (loops - loops.mean()).clamp_min(-0.9))
    if opt.plexus_mesh_mm > 0 and "upper_plexus" in names:
        net = _lines(xx, yy, opt.plexus_mesh_mm, opt.plexus_width_mm, _gen(seed, 2))
        fieldmaps["plexus"] = net
        scale("upper_plexus", "blood", (0.7 + 1.2 * net)[None].expand(B, h, w))
    if opt.mottling > 0:
        if "living_epidermis" in names:
            m = smooth_noise((h, w), p, scale_mm=opt.mottling_scale_mm, batch_size=B, generator=_gen(seed, 3))[:, 0]
            m = (1 + opt.mottling * m.to(dtype)).clamp(0.3, 1.7)
            fieldmaps["melanin_mottling"] = m
            scale("living_epidermis", "melanin", m)
            scale("basal_layer", "melanin", m)
        if "upper_plexus" in names:
            m = smooth_noise((h, w), p, scale_mm=opt.mottling_scale_mm, batch_size=B, generator=_gen(seed, 4))[:, 0]
            m = (1 + opt.mottling * m.to(dtype)).clamp(0.3, 1.7)
            fieldmaps["blood_mottling"] = m
            for host in ("papillary_dermis", "upper_plexus"):
                scale(host, "blood", m)
    if opt.furrow_spacing_mm > 0 and opt.furrow_shading < 1:
        fur = _lines(xx, yy, opt.furrow_spacing_mm, opt.furrow_width_mm, _gen(seed, 5))
        fieldmaps["furrows"] = fur
        shading = shading * (1 - (1 - opt.furrow_shading) * fur)[None]
    if opt.pore_density_per_mm2 > 0 and "stratum_corneum" in names:
        pores = _blobs(xx, yy, opt.pore_density_per_mm2, opt.pore_radius_mm, _gen(seed, 6), area)
        fieldmaps["pores"] = pores
        shading = shading * (1 - 0.25 * pores)[None]
        plug = (pores > 0.5).to(dtype) * pores  # keratin plug in the opening
        scale("stratum_corneum", "a_prime_per_mm", (1 + 2 * plug)[None].expand(B, h, w))
    if opt.hair_count_per_mm2 > 0 and opt.hair_melanin > 0 and "stratum_corneum" in names:
        shaft, shadow = _hairs(xx, yy, opt.hair_count_per_mm2, opt.hair_width_mm, _gen(seed, 7), area)
        fieldmaps["hair"] = shaft
        sc = _value(model, out, "stratum_corneum", "thickness_mm", B, h, w, dtype)
        out["stratum_corneum.thickness_mm"] = sc + opt.hair_width_mm * shaft[None]
        mel = _value(model, out, "stratum_corneum", "melanin", B, h, w, dtype)
        hair = opt.hair_width_mm * shaft[None]
        frac = hair / (sc + hair).clamp_min(1e-9)  # share of the column's stratum corneum that is hair
        out["stratum_corneum.melanin"] = mel * (1 - frac) + opt.hair_melanin * frac
        ratio = _value(model, out, "stratum_corneum", "eumelanin_ratio", B, h, w, dtype)
        out["stratum_corneum.eumelanin_ratio"] = ratio * (1 - frac) + 0.95 * frac  # hair: eumelanin
        shading = shading * (1 - 0.3 * shadow)[None]
    return SkinTexture(out, shading, fieldmaps)
