"""Lateral light transport: the depth-dependent point-spread of a buried lesion's contrast.

A 1-D solve per pixel treats every column as laterally infinite, so a small buried lesion would look as dark as a
wide one and as sharp at 280 µm as at 25 µm. Light in skin travels sideways under the surface, so a buried lesion
both fades and blurs with depth (the VCT-Derma paper saw this in its Monte Carlo images). This module adds that
with a physically derived kernel.

The kernel (items 1–6 below, :mod:`skinoptics.imaging.lateral_kernel`) and the side-wall term (item 7,
:mod:`skinoptics.imaging.halo`) live in their own modules; this one applies them.

Model and assumptions
---------------------
- Items 1–6, the sensitivity kernel: see :mod:`skinoptics.imaging.lateral_kernel` (Born picture, pencil-beam
  fluence at the depth of the contrast, the slab model for absorbing structures, homogenised optics, depth nodes,
  the closed-form transfer function).
- Item 7, the side walls of an absorbing structure, the dark halo: see :mod:`skinoptics.imaging.halo`.

It is measured against the Monte Carlo reflectance image of a finite lesion by ``skinoptics validate`` and
``benchmarks/rim_profile.py``.

References
----------
T. J. Farrell, M. S. Patterson & B. Wilson (1992), Med. Phys. 19:879 (dipole, extrapolated boundary).
R. C. Haskell et al. (1994), J. Opt. Soc. Am. A 11:2727 (boundary factor A).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..errors import ShapeError
from ..tissue import OpticalProperties
from .halo import WallModel, coarsen, refine, wall_capture, wall_model, wall_source
from .lateral_kernel import (
    SAMPLED_DEPTH_MARGIN_MM,
    SUBSAMPLED_PX,
    TAIL_MASS,
    homogenised_optics,
    kernel_model,
    kernel_rms_radius_mm,
    lesion_kernel,
    pixel_transfer,
    spread,
    spread_transfer,
)

__all__ = [
    "homogenised_optics",
    "lesion_kernel",
    "kernel_model",
    "kernel_rms_radius_mm",
    "pixel_transfer",
    "apply_lateral_spread",
    "spread_contrast",
    "spread",
    "wall_model",
    "wall_source",
    "WallModel",
    "SAMPLED_DEPTH_MARGIN_MM",
]


def apply_lateral_spread(
    with_lesion: Tensor,
    background: Tensor,
    background_props: OpticalProperties,
    depth_mm,
    pixel_pitch_mm: float,
    **options,
) -> Tensor:
    """Image reflectance ``(B, L, H, W)`` with the lesion contrast spread by the depth-dependent kernel:
    ``background + spread_contrast(with_lesion − background, ...)``.

    ``with_lesion`` and ``background`` ``(B, L, H, W)`` are the per-column 1-D reflectance with and without the
    lesion; the other arguments and ``options`` are those of :func:`spread_contrast`.
    """
    if with_lesion.shape != background.shape or with_lesion.dim() != 4:
        raise ShapeError(
            f"apply_lateral_spread: with_lesion {tuple(with_lesion.shape)} and background "
            f"{tuple(background.shape)} must both be (B, L, H, W)"
        )
    if options.get("stats") is None:
        options["stats"] = {}
    stats = options["stats"]
    delta = with_lesion - background
    with torch.no_grad():
        any_contrast = bool((delta != 0).any())
    if not any_contrast:
        stats["lateral"] = "skipped: no lesion contrast"
        return with_lesion
    return background + spread_contrast(delta, background_props, depth_mm, pixel_pitch_mm, **options)


def spread_contrast(
    delta: Tensor,
    background_props: OpticalProperties,
    depth_mm,
    pixel_pitch_mm: float,
    *,
    lesion_mask: Tensor | None = None,
    depth_bin_mm: float = 0.005,
    min_rms_px: float = 0.5,
    stats: dict | None = None,
    lesion_props: OpticalProperties | None = None,
    frequency_domain: bool = True,
    halo: bool = True,
    lesion_thickness_mm: float | None = None,
    wall_mask: Tensor | None = None,
) -> Tensor:
    """The contrast ``delta`` after lateral transport: spread by the kernel of its depth, plus the side-wall loss
    where ``lesion_props`` absorbs (``halo``).

    Parameters
    ----------
    delta : Tensor ``(B, L, H, W)``
        Per-column 1-D reflectance minus the background's (the contrast).
    background_props : OpticalProperties
        Unbatched ``(L, N)`` background stack (sets the kernel optics).
    depth_mm : float or Tensor ``(B, H, W)``
        Lesion top depth [mm] (a map is interpolated between nodes ``depth_bin_mm`` apart; differentiable).
    pixel_pitch_mm : float
        [mm/pixel].
    lesion_mask : Tensor ``(B, H, W)``, optional
        Where the lesion is (restricts the depth nodes to lesion pixels).
    frequency_domain : bool
        Convolve by the closed-form transfer function (:func:`spread_transfer`, FFT grid padded by the kernel's
        :data:`TAIL_MASS` radius) where the kernel is wider than :data:`SUBSAMPLED_PX`; False: the real-space
        kernel of :func:`lesion_kernel` (8 slab images, truncated at half the image) as before.
    min_rms_px : float
        Skip rule: where the kernel's RMS radius is below this many pixels the convolution is skipped (the
        kernel is then a near-δ; the error is bounded by the kernel mass off the centre pixel, reported in
        ``stats``).
    halo : bool
        Add the side-wall loss of an absorbing lesion (module docstring, item 7: the dark halo outside its edge;
        needs ``lesion_props``, zero at wavelengths where the lesion is not absorbing). False: the
        contrast-conserving top kernel alone (the model before issue 14).
    lesion_thickness_mm : float, optional
        Lesion thickness [mm] > 0: the depth range [z, z + thickness] beside the lesion whose optics set the wall
        kernel (None: :data:`SAMPLED_DEPTH_MARGIN_MM`).
    wall_mask : Tensor ``(B, H, W)``, optional
        The columns that hold the absorbing structure (> 0); the side-wall loss lives outside them (default:
        the pixels with contrast).

    Returns
    -------
    Tensor ``(B, L, H, W)``
    """
    stats = stats if stats is not None else {}
    with torch.no_grad():
        contrast = (delta != 0).any(1)  # (B, H, W): pixels with lesion contrast at some wavelength
    if not bool(contrast.any()):
        stats["lateral"] = "skipped: no lesion contrast"
        return delta
    B, L, H, W = delta.shape
    depth = torch.as_tensor(depth_mm, dtype=delta.dtype, device=delta.device)
    if depth.dim() == 0:
        bins = [(float(depth), None)]
    else:
        if depth.shape != (B, H, W):
            raise ShapeError(
                f"apply_lateral_spread: depth map must be (B, H, W) = {(B, H, W)}; got {tuple(depth.shape)}"
            )
        # linear interpolation between depth nodes spaced depth_bin_mm: a pixel at f = depth/bin nodes sends
        # (1 − w) of its contrast through the kernel of node ⌊f⌋ and w = f − ⌊f⌋ through that of ⌊f⌋ + 1, so the
        # image is continuous in the depth map and w carries its gradient
        f = depth / depth_bin_mm
        lo = torch.floor(f.detach())
        w = f - lo
        inside = torch.ones_like(lo, dtype=torch.bool) if lesion_mask is None else (lesion_mask.detach() > 0)
        nodes = torch.unique(torch.cat([lo[inside], lo[inside] + 1]))
        bins = []
        for v in nodes.tolist():
            weight = ((lo == v) & inside).to(w.dtype) * (1.0 - w) + ((lo + 1 == v) & inside).to(w.dtype) * w
            if depth.requires_grad or bool((weight != 0).any()):
                bins.append((v * depth_bin_mm, weight))
    out = torch.zeros_like(delta)
    rest = delta if depth.dim() else None  # contrast not yet assigned to a node (depth maps)
    stats["lateral_bins"] = []
    cap = (min(H, W) - 1) // 2
    # the columns that hold the lesion (its 1-D contrast is not zero there): the wall term lives outside them. A
    # soft mask's edge pixel holds the whole (black) lesion column, so the mask value itself would double-count it.
    m = (contrast if wall_mask is None else wall_mask.detach() > 0).to(delta.dtype)
    for z, where in bins:
        part = delta if where is None else delta * where[:, None]
        if rest is not None:
            rest = rest - part
        with torch.no_grad():
            nz = (contrast if where is None else contrast & (where != 0)).any(0)  # (H, W)
            rows, cols = nz.any(-1).nonzero(), nz.any(-2).nonzero()
        if rows.numel() == 0:
            if frequency_domain:
                continue
            rows, cols = torch.tensor([0, H - 1]), torch.tensor([0, W - 1])  # real-space path: as before
        box = [int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1]  # contrast bounding box
        info = dict(depth_mm=z)
        wm = (
            wall_model(background_props, z, pixel_pitch_mm, lesion_props, thickness_mm=lesion_thickness_mm)
            if halo
            else None
        )
        if wm is not None and cap >= 1:
            # the side-wall loss lives outside the lesion, within G's tail radius of it: computed on the contrast
            # box ± that radius (G's 1/ρ tail usually reaches the cap: then on the whole image)
            g_tail = wm.tail_radius_px(TAIL_MASS, cap)
            y0, y1 = max(0, box[0] - g_tail), min(H, box[1] + g_tail)
            x0, x1 = max(0, box[2] - g_tail), min(W, box[3] + g_tail)
            f = wm.coarsening(pixel_pitch_mm, min(y1 - y0, x1 - x0))
            info.update(halo_pad_px=g_tail, halo_window=(y0, y1, x0, x1), halo_coarsening=f)
            mw = m[:, y0:y1, x0:x1]
            if f == 1:
                wall = wall_source(part[..., y0:y1, x0:x1], mw, wm, g_tail)
                part = part.clone()  # delta / the node's share: not modified in place
                part[..., y0:y1, x0:x1] += wall
                box = [y0, y1, x0, x1]
            else:
                # K ∗ ((1 − m) S) = K ∗ S − K ∗ (m S): S is smooth on the scale h ≥ HALO_SAMPLES_PER_H coarse
                # pixels, so G and K ∗ S go through a grid f times coarser; m S lives on the lesion (its box)
                hh, ww = y1 - y0, x1 - x0
                wmc = wm.at_pitch(pixel_pitch_mm * f)
                sc = wall_capture(coarsen(part[..., y0:y1, x0:x1], f), coarsen(mw[:, None], f)[:, 0], wmc, g_tail // f)
                part = part.clone()
                part[..., y0:y1, x0:x1] -= mw[:, None] * refine(sc, f, hh, ww)
                kmc = kernel_model(background_props, z, pixel_pitch_mm * f, lesion=lesion_props)
                kpad = kmc.tail_radius_px(TAIL_MASS, max(1, min(sc.shape[-2:]) - 1))
                ks = refine(spread_transfer(sc, kmc, kpad), f, hh, ww)
                out[..., y0:y1, x0:x1] += ks  # out is this function's own tensor
        if frequency_domain:
            km = kernel_model(background_props, z, pixel_pitch_mm, lesion=lesion_props)
            tail = km.tail_radius_px(TAIL_MASS, min(cap, km.radius_px(6.0)))
            if tail > SUBSAMPLED_PX and float((1.0 - km.ballistic).detach().max()) ** 0.5 * tail >= min_rms_px:
                # only the window of the contrast's bounding box ± the tail radius is convolved (outside it the
                # spread contrast is below TAIL_MASS of the contrast); reflect padding of that window equals the
                # image's reflect border: a window side inside the image has ≥ tail zero pixels next to it
                y0, y1 = max(0, box[0] - tail), min(H, box[1] + tail)
                x0, x1 = max(0, box[2] - tail), min(W, box[3] + tail)
                blurred = spread_transfer(part[..., y0:y1, x0:x1], km, tail)
                stats["lateral_bins"].append(
                    dict(info, skipped=False, path="transfer", pad_px=tail, window=(y0, y1, x0, x1))
                )
                out[..., y0:y1, x0:x1] += blurred  # out is this function's own tensor
                continue
            kcap = tail
        else:
            kcap = cap
        kernel = lesion_kernel(background_props, z, pixel_pitch_mm, max_radius_px=kcap, lesion=lesion_props)
        rms = kernel_rms_radius_mm(kernel, pixel_pitch_mm) / pixel_pitch_mm
        if float(rms.detach().max()) < min_rms_px:
            c = kernel.shape[-1] // 2
            stats["lateral_bins"].append(
                dict(info, skipped=True, off_centre_mass=float(1 - kernel[:, c, c].detach().min()))
            )
            out = out + part
            continue
        blurred = spread(part, kernel)
        stats["lateral_bins"].append(
            dict(info, skipped=False, rms_px=float(rms.detach().max()), kernel_px=kernel.shape[-1])
        )
        out = out + blurred
    return out if rest is None else out + rest


# ------------------------------------------------------------------------------------ any heterogeneous tissue
#: Depth-node spacing [mm] of the layer bands of :func:`lateral_transport` (their depth varies with the thickness
#: maps above them, e.g. a DEJ undulation; the kernel changes little over 20 µm).
BAND_DEPTH_BIN_MM = 0.02
#: Depth-node spacing [mm] of the Table 2 lesion's depth map (as :func:`apply_lateral_spread`).
LESION_DEPTH_BIN_MM = 0.005
LESION_GEOMETRY = ("lesion_mask", "lesion_depth_mm", "lesion_thickness_mm")


def _border_median(v: Tensor) -> Tensor:
    """Lower median, 0-dim, of a ``(B, H, W)`` map over the image border (first and last rows and columns): the
    skin around a centred lesion, however much of the field the lesion fills. An actual pixel value, so a set of
    thickness maps stays consistent; its gradient goes to that pixel."""
    if v.shape[-2] <= 2 or v.shape[-1] <= 2:
        return v.reshape(-1).median()
    edge = torch.cat([v[..., 0, :], v[..., -1, :], v[..., 1:-1, 0], v[..., 1:-1, -1]], -1)
    return edge.reshape(-1).median()


def _column(props: OpticalProperties, c: int) -> OpticalProperties:
    """Column ``c`` of a ``(1, 1, C, L, N)`` stack as an unbatched ``(L, N)`` one."""
    from dataclasses import replace

    flat = props.reshape_batch(-1)
    return replace(
        flat, **{k: getattr(flat, k)[c] for k in ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")}
    )


def _layer_optics(props: OpticalProperties, i: int) -> OpticalProperties:
    """Layer ``i`` of an unbatched ``(L, N)`` stack as an ``(L, 1)`` material (the absorbing test, the halo)."""
    return props.select_layers([i])


def lateral_transport(
    model,
    wavelengths: Tensor,
    maps: dict,
    diffuse: Tensor,
    solve,
    pixel_pitch_mm: float,
    *,
    escape_model=None,
    lesion_depth_mm=None,
    halo: bool = True,
    stats: dict | None = None,
) -> Tensor:
    """Lateral light transport of every per-pixel map of a phantom: one path for Table 2 slabs, library lesions,
    structures and skin texture.

    The 1-D reflectance ``diffuse`` ``(B, L, H, W)`` of each pixel column is split into a laterally uniform
    background and the contrast against it, and the contrast into **depth bands**, each spread with the kernel of
    the depth where it arises (:func:`spread_contrast`: the pencil-beam kernel, the slab model and the side-wall
    halo term wherever the band's tissue absorbs diffuse light, μa ≥ μs′):

    1. **Background**: every map at its median over the image border of every batch element (an actual pixel
       value: the skin around a centred lesion, however much of the field it fills; the sub-layer thickness maps of
       a composed lesion stay consistent), the Table 2 lesion absent. One column, solved with ``solve``; ΔR = ``diffuse`` − R_bg.
    2. **Bands**: one per layer whose fields are mapped (``"LAYER.FIELD"`` targets of every map, aliases resolved
       with their factors), plus the Table 2 lesion (``lesion_mask`` / ``lesion_depth_mm`` /
       ``lesion_thickness_mm`` and the lesion material maps). Band b's linearised contrast is
       c_b(x) = Σ_t s_t Δp_t(x) over its targets t, with Δp_t the map's deviation from the background and s_t the
       secant slope (R(bg + δ_t) − R_bg)/δ_t of one column (δ_t the mean non-zero deviation; the lesion's column
       is the lesion at its median depth and thickness, mask 1, and Δp = the mask). ΔR is shared out by
       w_b = |c_b| / Σ |c_b| per pixel and wavelength: Σ_b w_b = 1, so the contrast is conserved and a
       laterally uniform image is returned unchanged (exact).
    3. **Depth**: a layer band sits at its layer's top (per pixel, from the thickness maps above it); a layer whose
       only mapped field is its thickness (an undulating junction, the host gap above a lesion piece) at the moved
       interface, top + min(t_bg, t). Depth maps go through nodes :data:`BAND_DEPTH_BIN_MM` apart
       (:data:`LESION_DEPTH_BIN_MM` for the Table 2 lesion). The band's material (for the slab model and the halo)
       is its layer in the band's secant column; its thickness (halo) the median over its contrast pixels.
    4. **Escape boundary**: the kernel optics come from ``escape_model`` (default ``model``) at the background
       maps, so under a contact plate the air boundary is used (the plate's clear layers are in ``solve``).

    Parameters
    ----------
    model : SkinModel
        The phantom the columns were solved with.
    wavelengths : Tensor ``(L,)``
        The solved wavelengths [nm].
    maps : dict of ``(B, H, W)`` tensors
        The per-pixel maps (:meth:`SkinModel.optical_properties`).
    diffuse : Tensor ``(B, L, H, W)``
        Per-column 1-D diffuse reflectance of ``maps``.
    solve : callable
        ``solve(maps) -> (B', L, H', W')`` diffuse reflectance of other maps with the same solver settings.
    pixel_pitch_mm : float
        [mm/pixel].
    lesion_depth_mm : float, optional
        Scalar Table 2 lesion top depth [mm] where no ``lesion_depth_mm`` map is given.
    halo : bool
        The side-wall term (:mod:`skinoptics.imaging.halo`) on absorbing bands.
    stats : dict, optional
        Filled with ``lateral_columns`` (the extra 1-D columns solved), ``lateral_background`` (the background
        value of every mapped ``LAYER.FIELD``) and ``lateral_bands`` (per band its layer and its depth-node
        records).

    Returns
    -------
    Tensor ``(B, L, H, W)``
        The diffuse reflectance with lateral transport, ``R_bg + Σ_b spread_b(w_b ΔR)``.
    """
    stats = stats if stats is not None else {}
    escape_model = model if escape_model is None else escape_model
    shape = next(iter(maps.values())).shape if maps else None
    if diffuse.dim() != 4 or diffuse.shape[1] != wavelengths.numel() or (shape and diffuse.shape[-2:] != shape[-2:]):
        raise ShapeError(
            f"lateral_transport: diffuse must be (B, L, H, W) with L = {wavelengths.numel()} wavelengths and the "
            f"maps' (H, W) = {None if shape is None else tuple(shape[-2:])}; got {tuple(diffuse.shape)}"
        )
    B, L, H, W = diffuse.shape
    dt, dev = diffuse.dtype, diffuse.device
    has_lesion = model.lesion is not None and (any(k in maps for k in LESION_GEOMETRY) or lesion_depth_mm is not None)
    lesion_keys = [k for k in maps if k == "lesion_melanin" or k.startswith("lesion.")]
    # per-target pixel values (a later map overrides an earlier one, as SkinModel does)
    index = {name: i for i, name in enumerate(model.layer_names)}
    targets: dict[tuple[str, str], Tensor] = {}
    for key, v in maps.items():
        if key in LESION_GEOMETRY or key in lesion_keys:
            continue
        for lname, fld, factor in model.map_targets(key):
            targets[(lname, fld)] = v * factor if factor != 1.0 else v
    bg = {t: _border_median(v) for t, v in targets.items()}
    # the columns: background, one secant column per target with contrast, the lesion column
    cols: list[dict] = [{}]
    slopes: list[tuple[tuple[str, str], float]] = []
    for t, v in targets.items():
        dv = v - bg[t]
        nz = dv.detach() != 0
        if bool(nz.any()):
            d = dv[nz].mean()
            cols.append({t: bg[t] + d})
            slopes.append((t, d))
    lesion_col = None
    if has_lesion:
        mask = maps.get("lesion_mask")
        mask = torch.ones(B, H, W, dtype=dt, device=dev) if mask is None else mask.to(dt)
        depth = maps.get(
            "lesion_depth_mm", lesion_depth_mm if lesion_depth_mm is not None else model.lesion.default_depth_mm
        )
        depth = depth.to(dtype=dt, device=dev) if isinstance(depth, Tensor) else float(depth)
        inside = mask.detach() > 0
        if bool(inside.any()):
            lcol = {"lesion_mask": 1.0}
            for k in ("lesion_depth_mm", "lesion_thickness_mm", *lesion_keys):
                if k in maps:
                    lcol[k] = maps[k].to(dt)[inside].median()
            if not isinstance(depth, Tensor):
                lcol["lesion_depth_mm"] = depth
            lesion_col = len(cols)
            cols.append(lcol)
    if len(cols) == 1:
        stats["lateral"] = "skipped: no per-pixel contrast"
        return diffuse
    # the columns as (1, 1, C) maps: layer targets as "LAYER.FIELD", the lesion maps only in its column
    C = len(cols)

    def row(values):  # floats and 0-dim tensors (differentiable) → (1, 1, C)
        return torch.stack([torch.as_tensor(x, dtype=dt, device=dev) for x in values]).reshape(1, 1, C)

    col_maps = {f"{t[0]}.{t[1]}": row([c.get(t, bg[t]) for c in cols]) for t in targets}
    layer_maps = dict(col_maps)
    if lesion_col is not None:
        for k, v in cols[lesion_col].items():
            vals = [v if i == lesion_col or k != "lesion_mask" else 0.0 for i in range(C)]
            col_maps[k] = row(vals)
    r_cols = solve(col_maps)[0, :, 0]  # (L, C), differentiable (the split follows the maps)
    stats["lateral_columns"] = C
    stats["lateral_background"] = {f"{t[0]}.{t[1]}": float(v.detach()) for t, v in bg.items()}
    if layer_maps:  # differentiable too: the kernel optics follow the background maps
        props = escape_model.optical_properties(wavelengths, layer_maps)  # (1, 1, C, L, N)
        bg_props = _column(props, 0)
    else:
        bg_props = escape_model.optical_properties(wavelengths)
    r_bg = r_cols[:, 0]
    delta = diffuse - r_bg[None, :, None, None]
    # linearised band contrasts c_b (B, L, H, W)
    bands: dict[str, Tensor] = {}
    for i, (t, d) in enumerate(slopes, start=1):
        s = (r_cols[:, i] - r_bg) / d  # (L,)
        c = s[None, :, None, None] * (targets[t] - bg[t])[:, None]
        bands[t[0]] = bands[t[0]] + c if t[0] in bands else c
    if lesion_col is not None:
        bands["lesion"] = (r_cols[:, lesion_col] - r_bg)[None, :, None, None] * mask[:, None]
    names = list(bands)
    mag = torch.stack([bands[n].abs() for n in names])  # (nb, B, L, H, W)
    total = mag.sum(0)
    safe = total > 0
    weights = torch.where(safe, mag / torch.where(safe, total, torch.ones_like(total)), 1.0 / len(names))
    # per-pixel layer tops [mm] from the thickness maps (the nominal thickness where none is given)
    thick = [targets.get((ln, "thickness_mm"), model.layers[i].thickness_mm) for i, ln in enumerate(model.layer_names)]
    out = r_bg[None, :, None, None].expand(B, L, H, W).clone()
    stats["lateral_bands"] = []
    for b, name in enumerate(names):
        part = weights[b] * delta
        info: dict = {}
        if name == "lesion":
            spread = spread_contrast(
                part,
                bg_props,
                depth,
                pixel_pitch_mm,
                lesion_mask=mask,
                depth_bin_mm=LESION_DEPTH_BIN_MM,
                stats=info,
                lesion_props=model.lesion_properties(wavelengths),
                halo=halo,
                lesion_thickness_mm=_lesion_thickness(model, maps, mask),
                wall_mask=mask,
            )
            stats["lateral_bands"].append(dict(band="lesion", **info))
            out = out + spread
            continue
        i = index[name]
        top = sum(thick[:i]) if i else 0.0
        fields = {f for (ln, f) in targets if ln == name}
        if fields == {"thickness_mm"}:  # a moved interface: the changed tissue starts at top + min(t_bg, t)
            top = top + torch.minimum(targets[(name, "thickness_mm")], bg[(name, "thickness_mm")])
        band_depth = top
        if isinstance(top, Tensor):
            with torch.no_grad():
                lo_d, hi_d = float(top.min()), float(top.max())
            if hi_d - lo_d < 1e-9:
                band_depth = lo_d
            else:
                band_depth = top.to(dt).expand(B, H, W)
        # the band's material: its layer in its secant column (the first of its targets)
        ci = 1 + [t[0] for t, _ in slopes].index(name)
        material = _layer_optics(_column(props, ci), i)
        with torch.no_grad():
            where = torch.zeros(B, H, W, dtype=torch.bool, device=dev)
            for ln, f in targets:
                if ln == name:
                    where |= targets[(ln, f)].detach() != bg[(ln, f)]
            tl = thick[i]
            tval = float(tl.detach()[where].median()) if isinstance(tl, Tensor) and bool(where.any()) else float(tl)
        spread = spread_contrast(
            part,
            bg_props,
            band_depth,
            pixel_pitch_mm,
            depth_bin_mm=BAND_DEPTH_BIN_MM,
            stats=info,
            lesion_props=material,
            halo=halo,
            lesion_thickness_mm=tval if tval > 0 else None,
            wall_mask=where,
        )
        stats["lateral_bands"].append(dict(band=name, **info))
        out = out + spread
    return out


def _lesion_thickness(model, maps, mask) -> float:
    """Table 2 lesion thickness [mm] for the side-wall term: the phantom's, or the mean of a
    ``lesion_thickness_mm`` map over the lesion (mask > 0 and thickness > 0)."""
    t = maps.get("lesion_thickness_mm")
    if not isinstance(t, Tensor):
        return float(model.lesion.thickness_mm if t is None else t)
    with torch.no_grad():
        where = (mask > 0) & (t > 0)
        return float(t[where].mean()) if bool(where.any()) else float(model.lesion.thickness_mm)
