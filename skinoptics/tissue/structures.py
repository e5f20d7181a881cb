"""Dermoscopic structures as seeded per-pixel map generators.

Every generator has the signature ``f(image_size, pixel_pitch_mm, *, batch_size=1, generator=None, mask=None,
dtype=torch.float64, device=None, **parameters) -> Tensor (B, 1, H, W)`` with values in [0, 1] (1 = the structure
at full strength). Lengths are in mm on the physical pixel grid of :mod:`skinoptics.imaging.lesions` (pixel
``(i, j)`` has its centre at ``x = (j + 0.5) p``, ``y = (i + 0.5) p`` [mm], pitch ``p`` [mm/pixel]); the random draws
come only from ``generator`` (a :class:`torch.Generator`; ``None`` means a fresh generator seeded with 0), so a seed
reproduces a map exactly and different seeds give different maps. ``mask`` ``(B, 1, H, W)`` (the lesion) locates the
lesion (centroid, equivalent radius) for the structures that need it and confines the others.

The maps are profiles for :mod:`skinoptics.tissue.lesion_types` components (``profile = {structure = NAME, ...}``):
e.g. the pigment network modulates the basal melanin density, a blood-lake map the thickness of a blood slab.

Kept in :mod:`skinoptics.tissue` (the virtual-patient stage) rather than beside the mask helpers of
:mod:`skinoptics.imaging.lesions` because lesion types (tissue) draw them and no module imports a later stage.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..errors import ValidationError

__all__ = [
    "STRUCTURES",
    "rete_ridges",
    "pigment_network",
    "dots_globules",
    "streaks",
    "blue_white_veil",
    "regression_areas",
    "peppering",
    "vessels",
    "blood_lakes",
    "smooth_noise",
]

_SRC = "skinoptics.tissue.structures"


def pixel_grid(image_size, pixel_pitch_mm, dtype, device):
    """Pixel-centre coordinates [mm] of an ``image_size`` grid of ``pixel_pitch_mm`` [mm/pixel] (the structure
    generators' shared grid; checks the size)."""
    h, w = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
    if not (isinstance(h, int) and isinstance(w, int) and h >= 1 and w >= 1):
        raise ValidationError("image_size", image_size, "an int or (H, W) of positive ints", source=_SRC)
    p = float(pixel_pitch_mm)
    if not (math.isfinite(p) and p > 0):
        raise ValidationError("pixel_pitch_mm", pixel_pitch_mm, "(0, inf) mm/pixel", source=_SRC)
    y = (torch.arange(h, dtype=dtype, device=device) + 0.5) * p
    x = (torch.arange(w, dtype=dtype, device=device) + 0.5) * p
    yy, xx = torch.meshgrid(y, x, indexing="ij")
    return h, w, p, xx, yy


def _positive(name, v, lo=0.0, hi=math.inf, inclusive_lo=False):
    ok = (
        isinstance(v, (int, float))
        and not isinstance(v, bool)
        and math.isfinite(float(v))
        and (float(v) >= lo if inclusive_lo else float(v) > lo)
        and float(v) <= hi
    )
    if not ok:
        raise ValidationError(name, v, f"{'[' if inclusive_lo else '('}{lo:g}, {hi:g}]", source=_SRC)
    return float(v)


def _gen(generator):
    return generator if generator is not None else torch.Generator().manual_seed(0)


def _uniform(gen, *shape, dtype):
    return torch.rand(*shape, generator=gen, dtype=torch.float64).to(dtype)


def _lesion_geometry(mask, b, h, w, p, dtype, device):
    """Centroid ``(B, 2)`` [mm] and equivalent radius ``(B,)`` [mm] of the mask (default: centred, 40 % of the field)."""
    if mask is None:
        c = torch.tensor([[w * p / 2, h * p / 2]], dtype=dtype, device=device).expand(b, 2)
        return c, torch.full((b,), 0.4 * min(h, w) * p, dtype=dtype, device=device)
    m = torch.as_tensor(mask, dtype=dtype, device=device)
    m = m.reshape(m.shape[0], h, w) if m.dim() == 4 else m
    area = m.sum((-2, -1)).clamp_min(1e-12)
    _, _, _, xx, yy = pixel_grid((h, w), p, dtype, device)
    cx = (m * xx).sum((-2, -1)) / area
    cy = (m * yy).sum((-2, -1)) / area
    return torch.stack([cx, cy], -1).expand(b, 2), torch.sqrt(area * p * p / math.pi).expand(b)


def _confine(out, mask):
    if mask is None:
        return out
    m = torch.as_tensor(mask, dtype=out.dtype, device=out.device)
    m = m if m.dim() == 4 else m[:, None]
    return out * (m > 0).to(out.dtype)


def _soft_edge(d, p):
    """Signed distance [mm] (negative inside) → coverage in [0, 1] over one pixel."""
    return (0.5 - d / p).clamp(0.0, 1.0)


def smooth_noise(
    image_size, pixel_pitch_mm, *, scale_mm=1.0, batch_size=1, generator=None, dtype=torch.float64, device=None
) -> Tensor:
    """Smooth random field ``(B, 1, H, W)``, zero mean, unit std, correlation length about ``scale_mm`` [mm].

    Gaussian values on a lattice of spacing ``scale_mm`` [mm], bicubic-interpolated to the pixels.
    """
    h, w, p, _, _ = pixel_grid(image_size, pixel_pitch_mm, dtype, device)
    s = _positive("scale_mm", scale_mm)
    gh, gw = max(2, int(math.ceil(h * p / s)) + 2), max(2, int(math.ceil(w * p / s)) + 2)
    g = torch.randn(batch_size, 1, gh, gw, generator=_gen(generator), dtype=torch.float64).to(
        dtype=dtype, device=device
    )
    up = torch.nn.functional.interpolate(
        g, size=(int(gh * s / p), int(gw * s / p)), mode="bicubic", align_corners=True
    )[..., :h, :w]
    up = up - up.mean((-2, -1), keepdim=True)
    return up / up.std((-2, -1), keepdim=True).clamp_min(1e-12)


def _coverage_threshold(field, mask, coverage):
    """Threshold ``field`` so that ``coverage`` of the mask (or image) is 1, with a one-σ/8 soft edge."""
    B = field.shape[0]
    inside = (
        torch.ones_like(field, dtype=torch.bool)
        if mask is None
        else (torch.as_tensor(mask, device=field.device).reshape(-1, 1, *field.shape[-2:]) > 0).expand(field.shape)
    )
    out = torch.empty_like(field)
    for b in range(B):
        vals = field[b][inside[b]]
        thr = torch.quantile(vals, 1.0 - coverage) if vals.numel() else field.new_tensor(0.0)
        out[b] = ((field[b] - thr) * 8.0 + 0.5).clamp(0.0, 1.0)
    return out


def rete_ridges(
    image_size,
    pixel_pitch_mm,
    *,
    spacing_mm=0.1,
    jitter=0.35,
    batch_size=1,
    generator=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Rete-ridge field ``(B, 1, H, W)`` in [0, 1]: 0 at a dermal papilla's centre, 1 on the ridges between papillae.

    The papillae are a jittered lattice of spacing ``spacing_mm`` [mm] (``jitter``, a fraction of the spacing in
    [0, 0.5]); the value is ``t = 2 d1 / (d1 + d2)`` (``d1``, ``d2``: distances to the nearest and second-nearest
    papilla) through a raised cosine, so the ridges have a smooth profile and a width that follows the local cell
    size: no pixel-sharp lines. Used by :mod:`skinoptics.tissue.microstructure` (the normal skin's junction) and by
    :func:`pigment_network` (a junctional lesion's enlarged rete).
    """
    h, w, p, xx, yy = pixel_grid(image_size, pixel_pitch_mm, dtype, device)
    s = _positive("spacing_mm", spacing_mm)
    j = _positive("jitter", jitter, 0.0, 0.5, inclusive_lo=True)
    gen = _gen(generator)
    ny, nx = int(math.ceil(h * p / s)) + 5, int(math.ceil(w * p / s)) + 5
    gy, gx = torch.meshgrid(
        torch.arange(ny, dtype=dtype, device=device) - 2,
        torch.arange(nx, dtype=dtype, device=device) - 2,
        indexing="ij",
    )
    pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1) * s
    flat = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)
    # the two nearest papillae lie in the 5 x 5 cells around the pixel's cell (jitter <= 0.5 cell): a local search,
    # so memory grows with the pixels, not pixels x papillae
    ix = (flat[:, 0] / s).floor().long() + 2
    iy = (flat[:, 1] / s).floor().long() + 2
    off = torch.arange(-2, 3, device=device)
    cand = ((iy[:, None, None] + off[None, :, None]) * nx + (ix[:, None, None] + off[None, None, :])).reshape(-1, 25)
    out = []
    for _ in range(batch_size):
        c = pts + (_uniform(gen, *pts.shape, dtype=dtype).to(device) * 2 - 1) * j * s
        d = (flat[:, None, :] - c[cand]).norm(dim=-1).topk(2, dim=-1, largest=False).values
        t = (2 * d[:, 0] / (d[:, 0] + d[:, 1]).clamp_min(1e-12)).clamp(0, 1)
        out.append((0.5 - 0.5 * torch.cos(math.pi * t)).reshape(h, w))
    return torch.stack(out)[:, None]


def pigment_network(
    image_size,
    pixel_pitch_mm,
    *,
    mesh_mm=0.3,
    line_width_mm=0.06,
    jitter=0.35,
    batch_size=1,
    generator=None,
    mask=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Pigment network: melanin on the rete ridges seen from above, pigmented lines around paler holes.

    Drawn from the anatomy rather than painted: the ridges are :func:`rete_ridges` of spacing ``mesh_mm`` [mm]
    (the hole-to-hole spacing; typical networks have holes of 0.1-0.4 mm, Menzies' atlas) and cell jitter
    ``jitter`` in [0, 0.5] (0 = a regular lattice; larger = an atypical, irregular network). The pigment sits where
    the melanocytic nests sit, on the ridges: a line of soft profile and mean width ``line_width_mm`` [mm], whose
    strength varies along the ridges with a nest field (smooth noise at the mesh scale, amplitude ``jitter``), so
    lines thicken, fade and break as in real networks. Confined to ``mask`` when given.
    """
    h, w, p, _, _ = pixel_grid(image_size, pixel_pitch_mm, dtype, device)
    m = _positive("mesh_mm", mesh_mm)
    lw = _positive("line_width_mm", line_width_mm, hi=m)
    j = _positive("jitter", jitter, 0.0, 0.5, inclusive_lo=True)
    gen = _gen(generator)
    ridge = rete_ridges(
        (h, w), p, spacing_mm=m, jitter=j, batch_size=batch_size, generator=gen, dtype=dtype, device=device
    )
    t = torch.arccos((1 - 2 * ridge).clamp(-1, 1)) / math.pi  # back to the linear t: 1 on the border
    half = lw / m  # 1 - t is about the distance to the border / mesh
    line = (0.5 + 0.5 * torch.cos(math.pi * ((1 - t) / (2 * half)).clamp(0, 1))) * (t > 0)
    nests = smooth_noise((h, w), p, scale_mm=m, batch_size=batch_size, generator=gen, dtype=dtype, device=device)
    strength = (1 + 1.5 * j * nests).clamp(0, 1.5) / 1.5
    return _confine((line * strength).clamp(0, 1), mask)


def _disks(xx, yy, centres, radii, p):
    """Union of disks (soft edge) ``(H, W)``; centres ``(K, 2)``, radii ``(K,)`` [mm]."""
    if centres.shape[0] == 0:
        return torch.zeros_like(xx)
    flat = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)
    d = torch.cdist(flat, centres) - radii[None]
    return _soft_edge(d.min(-1).values.reshape(xx.shape), p)


def _soft_disks(xx, yy, centres, radii, p):
    """Union (max) of soft nests ``(H, W)``: a raised cosine of radius ``radii`` [mm] plus half a pixel."""
    if centres.shape[0] == 0:
        return torch.zeros_like(xx)
    flat = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)
    r = (torch.cdist(flat, centres) / (radii[None] + 0.5 * p)).clamp(max=1.0)
    return (0.5 + 0.5 * torch.cos(math.pi * r)).max(-1).values.reshape(xx.shape)


def _points_in(gen, mask_b, n, h, w, p, dtype, device, region=None):
    """``n`` uniform random points [mm] inside ``mask_b > 0.5`` (or the whole field)."""
    if n == 0:
        return torch.zeros(0, 2, dtype=dtype, device=device)
    sel = torch.ones(h, w, dtype=torch.bool, device=device) if mask_b is None else (mask_b > 0.5)
    if region is not None:
        sel = sel & (region > 0.5)
    idx = sel.reshape(-1).nonzero().squeeze(1)
    if idx.numel() == 0:
        return torch.zeros(0, 2, dtype=dtype, device=device)
    pick = idx[(_uniform(gen, n, dtype=torch.float64) * idx.numel()).long().clamp_max(idx.numel() - 1).to(device)]
    jit = _uniform(gen, n, 2, dtype=dtype).to(device) - 0.5
    x = ((pick % w).to(dtype) + 0.5 + jit[:, 0]) * p
    y = ((pick // w).to(dtype) + 0.5 + jit[:, 1]) * p
    return torch.stack([x, y], -1)


def _mask_b(mask, b, h, w, dtype, device):
    if mask is None:
        return None
    m = torch.as_tensor(mask, dtype=dtype, device=device)
    m = m.reshape(m.shape[0], h, w)
    return m[min(b, m.shape[0] - 1)]


def dots_globules(
    image_size,
    pixel_pitch_mm,
    *,
    density_per_mm2=3.0,
    radius_mm=(0.03, 0.15),
    batch_size=1,
    generator=None,
    mask=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Dots (radius < 0.05 mm) and globules (0.05–0.15 mm, nests of melanocytes): random disks in the lesion.

    Set by ``density_per_mm2`` [1/mm²], the mean number per mm² of lesion area (Poisson count), and ``radius_mm``
    ``(min, max)`` [mm], the range the radii are drawn from, log-uniformly (a spread of sizes: dots are < 0.1 mm
    across, globules larger; Argenziano et al. 2003 consensus). Each has a soft, raised-cosine profile (a nest is
    densest at its centre), not a hard disk. Placed uniformly inside ``mask`` (or the field).
    """
    h, w, p, xx, yy = pixel_grid(image_size, pixel_pitch_mm, dtype, device)
    dens = _positive("density_per_mm2", density_per_mm2, inclusive_lo=True)
    r0, r1 = (float(radius_mm), float(radius_mm)) if isinstance(radius_mm, (int, float)) else map(float, radius_mm)
    _positive("radius_mm", r0)
    _positive("radius_mm", r1, lo=r0, inclusive_lo=True)
    gen = _gen(generator)
    out = []
    for b in range(batch_size):
        mb = _mask_b(mask, b, h, w, dtype, device)
        area = (h * w * p * p) if mb is None else float((mb > 0.5).sum()) * p * p
        n = int(torch.poisson(torch.tensor([dens * area], dtype=torch.float64), generator=gen).item())
        c = _points_in(gen, mb, n, h, w, p, dtype, device)
        u = _uniform(gen, c.shape[0], dtype=dtype).to(device)
        r = r0 * (r1 / r0) ** u  # log-uniform: many small dots, fewer large globules
        out.append(_soft_disks(xx, yy, c, r, p))
    return _confine(torch.stack(out)[:, None], mask)


def _segments_distance(xx, yy, a, b):
    """Min distance [mm] of each pixel to segments ``a → b`` (``(K, 2)`` each); ``(H, W)``."""
    if a.shape[0] == 0:
        return torch.full_like(xx, math.inf)
    P = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)[:, None]  # (N, 1, 2)
    ab = (b - a)[None]
    t = (((P - a[None]) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-18)).clamp(0, 1)
    d = (P - (a[None] + t[..., None] * ab)).norm(dim=-1)
    return d.min(-1).values.reshape(xx.shape)


def streaks(
    image_size,
    pixel_pitch_mm,
    *,
    count=12,
    length_mm=0.6,
    width_mm=0.06,
    start=0.8,
    batch_size=1,
    generator=None,
    mask=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Streaks (radial streaming / pseudopods): irregular lines at the lesion periphery.

    Set by ``count`` (number of streaks, placed at random angles), ``length_mm`` [mm] (length, ±50 % random),
    ``width_mm`` [mm] (base width; each streak wanders, its heading a random walk of ±0.35 rad per eighth of its
    length, and tapers to 30 % of the base width at its tip, with a Gaussian cross-section) and ``start`` (where they begin, as a fraction of the lesion's
    equivalent radius). The lesion centre and radius come from ``mask`` (default: centred, 40 % of the field). Not
    confined to the mask: streaks extend beyond the lesion body.
    """
    h, w, p, xx, yy = pixel_grid(image_size, pixel_pitch_mm, dtype, device)
    n = int(_positive("count", count, inclusive_lo=True))
    ln = _positive("length_mm", length_mm)
    wd = _positive("width_mm", width_mm)
    st = _positive("start", start, 0.0, 2.0, inclusive_lo=True)
    gen = _gen(generator)
    centre, radius = _lesion_geometry(mask, batch_size, h, w, p, dtype, device)
    out = []
    for b in range(batch_size):
        th = _uniform(gen, n, dtype=dtype).to(device) * 2 * math.pi
        L = ln * (0.5 + 1.0 * _uniform(gen, n, dtype=dtype).to(device))
        img = torch.zeros_like(xx)
        for k in range(n):  # a wandering, tapering line: 8 segments, the heading random-walks (±0.35 rad)
            pos = centre[b] + torch.stack([torch.cos(th[k]), torch.sin(th[k])]) * (st * radius[b])
            ang = th[k]
            for q in range(8):
                ang = ang + 0.35 * (2 * _uniform(gen, 1, dtype=dtype).to(device)[0] - 1)
                nxt = pos + torch.stack([torch.cos(ang), torch.sin(ang)]) * (L[k] / 8)
                half = 0.5 * wd * (1 - 0.7 * q / 8)
                d = _segments_distance(xx, yy, pos[None], nxt[None])
                img = torch.maximum(img, torch.exp(-0.5 * (d / (0.6 * half)) ** 2))
                pos = nxt
        out.append(img)
    return torch.stack(out)[:, None]


def blue_white_veil(
    image_size,
    pixel_pitch_mm,
    *,
    coverage=0.4,
    scale_mm=1.0,
    batch_size=1,
    generator=None,
    mask=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Blue-white veil: a confluent, structureless patch over part of the lesion.

    Set by ``coverage`` in (0, 1], the fraction of the lesion (mask) it covers, and ``scale_mm`` [mm], the
    correlation length of the smooth random field whose top ``coverage`` quantile forms the patch (larger = fewer,
    rounder patches). Confined to ``mask``.
    """
    cov = _positive("coverage", coverage, 0.0, 1.0)
    f = smooth_noise(
        image_size,
        pixel_pitch_mm,
        scale_mm=scale_mm,
        batch_size=batch_size,
        generator=generator,
        dtype=dtype,
        device=device,
    )
    return _confine(_coverage_threshold(f, mask, cov), mask)


def regression_areas(
    image_size,
    pixel_pitch_mm,
    *,
    coverage=0.3,
    scale_mm=0.8,
    batch_size=1,
    generator=None,
    mask=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Regression areas (scar-like depigmentation): irregular patches over part of the lesion.

    Set by ``coverage`` in (0, 1], the lesion fraction covered, and ``scale_mm`` [mm], the patch size scale (as
    :func:`blue_white_veil`, from an independent draw). Confined to ``mask``.
    """
    return blue_white_veil(
        image_size,
        pixel_pitch_mm,
        coverage=coverage,
        scale_mm=scale_mm,
        batch_size=batch_size,
        generator=generator,
        mask=mask,
        dtype=dtype,
        device=device,
    )


def peppering(
    image_size,
    pixel_pitch_mm,
    *,
    density_per_mm2=40.0,
    radius_mm=0.02,
    coverage=0.5,
    scale_mm=0.8,
    batch_size=1,
    generator=None,
    mask=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Peppering (granularity): fine grey granules of melanophages, clustered in regression areas.

    Set by ``density_per_mm2`` [1/mm²] (granules per mm² inside the clusters), ``radius_mm`` [mm] (granule radius,
    ~0.01–0.03 mm: melanophages are 20–40 µm cells), ``coverage`` (lesion fraction of the clusters, as
    :func:`regression_areas`) and ``scale_mm`` [mm] (cluster size). Confined to ``mask``.
    """
    h, w, p, xx, yy = pixel_grid(image_size, pixel_pitch_mm, dtype, device)
    dens = _positive("density_per_mm2", density_per_mm2, inclusive_lo=True)
    r = _positive("radius_mm", radius_mm)
    gen = _gen(generator)
    areas = regression_areas(
        image_size,
        pixel_pitch_mm,
        coverage=coverage,
        scale_mm=scale_mm,
        batch_size=batch_size,
        generator=gen,
        mask=mask,
        dtype=dtype,
        device=device,
    )
    out = []
    for b in range(batch_size):
        reg = areas[b, 0]
        a = float((reg > 0.5).sum()) * p * p
        n = int(torch.poisson(torch.tensor([dens * a], dtype=torch.float64), generator=gen).item())
        c = _points_in(gen, None, n, h, w, p, dtype, device, region=reg)
        out.append(_disks(xx, yy, c, torch.full((c.shape[0],), r, dtype=dtype, device=device), p))
    return _confine(torch.stack(out)[:, None], mask)


def vessels(
    image_size,
    pixel_pitch_mm,
    *,
    kind="dotted",
    spacing_mm=0.25,
    radius_mm=0.03,
    count=6,
    width_mm=0.04,
    length_mm=2.0,
    tortuosity=0.4,
    branch_levels=3,
    batch_size=1,
    generator=None,
    mask=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Vessels seen from above: dotted, linear (serpentine) or arborising (tree-like).

    ``kind="dotted"``: capillary loops seen end-on, dots of radius ``radius_mm`` [mm] on a jittered lattice of
    spacing ``spacing_mm`` [mm]. ``kind="linear"``: ``count`` random-walk vessels of width ``width_mm`` [mm] and
    length ``length_mm`` [mm]; ``tortuosity`` in [0, 1] is the turn per step (0 = straight). ``kind="arborising"``:
    ``count`` trees, each a trunk of length ``length_mm`` and width ``width_mm`` that forks ``branch_levels`` times
    (branches 0.7 × as long and wide, ±25–45°), as the arborising vessels of basal cell carcinoma. Centres inside
    ``mask``; dotted vessels are confined to it.
    """
    h, w, p, xx, yy = pixel_grid(image_size, pixel_pitch_mm, dtype, device)
    if kind not in ("dotted", "linear", "arborising"):
        raise ValidationError("kind", kind, "'dotted', 'linear' or 'arborising'", source=_SRC)
    gen = _gen(generator)
    out = []
    for b in range(batch_size):
        mb = _mask_b(mask, b, h, w, dtype, device)
        if kind == "dotted":
            s = _positive("spacing_mm", spacing_mm)
            r = _positive("radius_mm", radius_mm, hi=s)
            gy, gx = torch.meshgrid(
                torch.arange(int(h * p / s) + 1, dtype=dtype),
                torch.arange(int(w * p / s) + 1, dtype=dtype),
                indexing="ij",
            )
            c = (torch.stack([gx.reshape(-1), gy.reshape(-1)], -1) + 0.5) * s
            c = (c + (_uniform(gen, *c.shape, dtype=dtype) - 0.5) * 0.4 * s).to(device)
            out.append(_disks(xx, yy, c, torch.full((c.shape[0],), r, dtype=dtype, device=device), p))
            continue
        n = int(_positive("count", count, inclusive_lo=True))
        wd = _positive("width_mm", width_mm)
        ln = _positive("length_mm", length_mm)
        tort = _positive("tortuosity", tortuosity, 0.0, 1.0, inclusive_lo=True)
        starts = _points_in(gen, mb, n, h, w, p, dtype, device)
        segs_a, segs_b, widths = [], [], []
        step = max(2 * p, ln / 16)

        def walk(x0, th0, length, width, levels, step=step, tort=tort, segs_a=segs_a, segs_b=segs_b, widths=widths):
            # called within this iteration only; the defaults bind this vessel's state (ruff B023)
            pos, th = x0, th0
            for _ in range(max(1, int(length / step))):
                th = th + tort * (float(_uniform(gen, 1, dtype=dtype)) - 0.5) * 1.5
                nxt = pos + step * torch.tensor([math.cos(th), math.sin(th)], dtype=dtype, device=device)
                segs_a.append(pos)
                segs_b.append(nxt)
                widths.append(width)
                pos = nxt
            if levels > 0:
                for sign in (-1, 1):
                    turn = sign * math.radians(25 + 20 * float(_uniform(gen, 1, dtype=dtype)))
                    walk(pos, th + turn, 0.7 * length, 0.7 * width, levels - 1)

        lv = int(_positive("branch_levels", branch_levels, 0, 6, inclusive_lo=True)) if kind == "arborising" else 0
        for k in range(starts.shape[0]):
            th0 = float(_uniform(gen, 1, dtype=dtype)) * 2 * math.pi
            walk(starts[k], th0, ln if kind == "linear" else ln / 2, wd, lv)
        if not segs_a:
            out.append(torch.zeros_like(xx))
            continue
        A, Bv = torch.stack(segs_a), torch.stack(segs_b)
        wv = torch.tensor(widths, dtype=dtype, device=device)
        P = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)[:, None]
        ab = (Bv - A)[None]
        t = (((P - A[None]) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-18)).clamp(0, 1)
        d = (P - (A[None] + t[..., None] * ab)).norm(dim=-1) - wv[None] / 2
        out.append(_soft_edge(d.min(-1).values.reshape(xx.shape), p))
    res = torch.stack(out)[:, None]
    return _confine(res, mask) if kind == "dotted" else res


def blood_lakes(
    image_size,
    pixel_pitch_mm,
    *,
    density_per_mm2=1.5,
    radius_mm=(0.15, 0.4),
    batch_size=1,
    generator=None,
    mask=None,
    dtype=torch.float64,
    device=None,
) -> Tensor:
    """Red lacunae (blood lakes) of a haemangioma: well-demarcated round-to-oval blood-filled spaces.

    Set by ``density_per_mm2`` [1/mm²] (lacunae per mm² of lesion) and ``radius_mm`` ``(min, max)`` [mm]
    (lacuna radii, drawn uniformly; lacunae are ~0.2–1 mm across). As :func:`dots_globules`, larger.
    """
    return dots_globules(
        image_size,
        pixel_pitch_mm,
        density_per_mm2=density_per_mm2,
        radius_mm=radius_mm,
        batch_size=batch_size,
        generator=generator,
        mask=mask,
        dtype=dtype,
        device=device,
    )


#: Structure name → generator (the names a lesion type's ``profile.structure`` may use).
STRUCTURES = {
    "pigment_network": pigment_network,
    "dots_globules": dots_globules,
    "streaks": streaks,
    "blue_white_veil": blue_white_veil,
    "regression_areas": regression_areas,
    "peppering": peppering,
    "vessels": vessels,
    "blood_lakes": blood_lakes,
}
