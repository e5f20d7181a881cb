"""``skinoptics gallery``: the lesion library rendered on skin phantoms, read by the ABCD colour reader, and the
realistic variant of the VCT-Derma depth sweep.

One command writes everything (``skinoptics gallery --out docs/gallery [--phantoms NAME ...]``):

- ``structures.png``: one panel per dermoscopic structure generator (default parameters);
- ``gallery.png``: every lesion type (rows) on every skin phantom (columns), each tile labelled with the reader's
  colour names (those covering ≥ 5 % of the lesion) and the colour count;
- ``core_colours.csv`` / ``.md``: per lesion type and phantom the **lesion-core colour** (CIELAB D65, hue h_ab,
  chroma), the surrounding skin, ΔE00 and the reader's name of the core;
- ``realistic_sweep.png`` / ``.csv``: a realistic lesion (a melanocytic nest, :data:`SWEEP_LESION`) lowered through a
  realistic patient at the paper's depths 25.8…285.8 µm, its grey value beside the paper's Tables 3/4, and its
  colour and reader name at each depth;
- ``summary.json``: the targets of issue 12 and what was measured.

Render path: the default of ``skinoptics render`` (README): :class:`~skinoptics.imaging.dermatoscope.Dermatoscope`, solver
:data:`~skinoptics.solvers.DEFAULT_IMAGE_SOLVER`, 12 camera-matched wavelengths with the projected quadrature, Nikon D5100 + LED-B3, colour
correction to sRGB, cross-polarised. Lesion types are composed into the phantom by
:func:`skinoptics.tissue.lesion_types.compose_lesion`; nothing is painted: every colour is rendered physics.

**Core colour**: the colour of one pixel column at the lesion type's nominal parameters (every profile at 1, mask 1)
against the phantom without lesion, rendered as a 2-pixel image with the same camera (no lateral spread).
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ..errors import SkinOpticsError, ValidationError
from ..outputs import follow_umask
from ..solvers import DEFAULT_IMAGE_SOLVER
from .gallery_sweep import SWEEP_LESION, realistic_sweep, write_sweep

__all__ = [
    "default_camera",
    "core_colour",
    "render_lesion_type",
    "run_gallery",
    "realistic_sweep",
    "add_parser",
    "GALLERY_PHANTOMS",
    "SWEEP_LESION",
]

#: Skin phantoms of the default gallery (regenerate on the calibrated skin with ``--phantoms``).
GALLERY_PHANTOMS = ("fitzpatrick-i", "fitzpatrick-iii", "fitzpatrick-v")
_SRC = "skinoptics gallery"
#: The gallery's device (:meth:`skinoptics.imaging.Dermatoscope.from_device`): the camera defaults (white LED,
#: Nikon D5100, sRGB response) with colour correction, cross-polarised.
GALLERY_DEVICE = {"colour_correction": True, "polarised": True}


def default_camera(pixels=(2, 1), field_of_view_mm: float = 1.0, wavelengths: int = 12, dtype=None):
    """The default render camera (as ``skinoptics render``): 12 camera-matched nodes, projected quadrature, sRGB;
    ``dtype`` default float64."""
    from ..imaging import CameraGeometry
    from ..imaging.dermatoscope import camera_from_device

    h, w = pixels
    return camera_from_device(
        GALLERY_DEVICE,
        wavelengths=f"camera:{wavelengths}",
        geometry=CameraGeometry(float(field_of_view_mm), (h, w), 6.0),
        dtype=dtype,
    )


def _scope(camera, method=DEFAULT_IMAGE_SOLVER, realism: bool = False):
    """The gallery's dermatoscope; ``realism``: with the device artefacts (PH² profile) and the depolarisation."""
    from ..imaging.dermatoscope import Dermatoscope

    device = {**GALLERY_DEVICE, "depolarisation": realism, "artefacts": realism}
    return Dermatoscope.from_device(device, camera=camera, method=method, lateral=False)


def _lab(srgb) -> np.ndarray:
    """sRGB (…, 3) in [0, 1] → CIELAB D65 (:func:`skinoptics.imaging.colour.srgb_to_lab_array`)."""
    from ..imaging.colour import srgb_to_lab_array

    return srgb_to_lab_array(np.asarray(srgb, dtype=np.float64))


def _hue(lab) -> float:
    return float(math.degrees(math.atan2(lab[2], lab[1])) % 360.0)


def core_colour(
    phantom, lesion_type, *, camera=None, method: str = DEFAULT_IMAGE_SOLVER, components=None, **parameters
) -> dict:
    """Lesion-core and skin colour of a lesion type on a phantom, and the reader's name of the core.

    Parameters
    ----------
    phantom : str or SkinModel
    lesion_type : str or LesionType
    camera : Camera, optional
        Default :func:`default_camera` with 2 × 1 pixels.
    components : sequence of str, optional
        Components present in the core column (profile 1); the others get profile 0 (absent). Default: all.
    **parameters
        Lesion-type parameters (e.g. ``breslow_mm``).

    Returns
    -------
    dict
        ``lab``, ``skin_lab`` (L*, a*, b*), ``hue_deg`` h_ab [deg], ``chroma`` C*ab, ``delta_e00`` (core vs skin),
        ``srgb`` and ``skin_srgb`` (8-bit), ``reader`` (the core's colour name, white judged against the skin),
        ``grey`` / ``skin_grey`` (Rec. 709 luma of the linear image × 255, the sweep's grey value).
    """
    import torch

    from ..imaging.reader import classify_colours
    from ..tissue import load_phantom
    from ..tissue.lesion_types import compose_lesion, load_lesion_type

    model = load_phantom(phantom) if isinstance(phantom, str) else phantom
    lt = load_lesion_type(lesion_type) if isinstance(lesion_type, str) else lesion_type
    cam = camera or default_camera()
    mask = torch.tensor([[[1.0], [0.0]]], dtype=torch.float64)  # (1, 2, 1): core pixel, skin pixel
    ones = {
        c.name: torch.ones_like(mask) if components is None or c.name in components else torch.zeros_like(mask)
        for c in lt.components
    }
    comp = compose_lesion(model, lt, mask, profiles=ones, **parameters)
    res = _scope(cam, method).render(comp.model, comp.maps)
    img = res.image.detach()
    rgb = img[0, :, :, 0].T.numpy()  # (2, 3)
    grey = 255.0 * (res.linear.detach()[0, :, :, 0].T.clamp(0, 1).numpy() @ np.array([0.2125, 0.7154, 0.0721]))
    lab = _lab(rgb)
    read = classify_colours(img[:, :, :1], None, skin=img[:, :, 1:2], min_fraction=0.5)
    names = read.colours(0)
    from .. import imaging

    de = float(imaging.delta_e2000(torch.tensor(lab[0]), torch.tensor(lab[1]), dim=-1))
    return dict(
        phantom=model.name,
        lesion_type=lt.name,
        lab=[float(v) for v in lab[0]],
        skin_lab=[float(v) for v in lab[1]],
        hue_deg=_hue(lab[0]),
        chroma=float(math.hypot(lab[0][1], lab[0][2])),
        delta_e00=de,
        srgb=[int(round(255 * float(v))) for v in rgb[0]],
        skin_srgb=[int(round(255 * float(v))) for v in rgb[1]],
        reader=names[0] if names else "unclassified",
        expected=list(lt.expected_colours),
        grey=float(grey[0]),
        skin_grey=float(grey[1]),
        melanin_lesion=lt.melanin_lesion,
    )


def render_lesion_type(
    phantom,
    lesion_type,
    *,
    pixels: int = 240,
    field_of_view_mm: float = 6.0,
    seed: int = 0,
    camera=None,
    method: str = DEFAULT_IMAGE_SOLVER,
    min_fraction: float = 0.05,
    realism: bool = True,
    **parameters,
) -> dict:
    """Render one lesion type on a phantom and read its colours.

    Parameters
    ----------
    phantom, lesion_type : str or model
    pixels : int
        Image size (square) [pixels].
    field_of_view_mm : float
        Imaged width [mm] (pixel pitch = field / pixels).
    seed : int
        Seed of the border and of the structure generators.
    camera : Camera, optional
        Default :func:`default_camera` at this size.
    min_fraction : float
        Reader coverage threshold for a colour to count.
    realism : bool
        Skin micro-structure (seeded by ``seed``), device artefacts with the PH² profile and depolarisation, as
        ``skinoptics render`` (issue 20); False: the clean physics tile.
    **parameters
        Lesion-type parameters (e.g. ``breslow_mm``).

    Returns
    -------
    dict
        ``image`` ``(1, 3, H, W)`` sRGB, ``mask`` ``(1, 1, H, W)``, ``reader`` (:class:`ReaderResult`, white judged
        against the skin ring outside 1.3 × radius), ``core_lab`` (mean CIELAB of the central disk, 0.6 × radius),
        ``skin_lab``, ``pixel_pitch_mm``.
    """
    import torch

    from ..imaging import disk_mask, irregular_mask
    from ..imaging.reader import classify_colours
    from ..tissue import load_phantom
    from ..tissue.lesion_types import compose_lesion, load_lesion_type

    model = load_phantom(phantom) if isinstance(phantom, str) else phantom
    lt = load_lesion_type(lesion_type) if isinstance(lesion_type, str) else lesion_type
    pitch = field_of_view_mm / pixels
    cam = camera or default_camera((pixels, pixels), field_of_view_mm)
    r = lt.radius_mm
    if lt.shape == "irregular":
        mask = irregular_mask((pixels, pixels), pitch, r, irregularity=0.2, seed=seed)
    else:
        mask = disk_mask((pixels, pixels), pitch, r)
    comp = compose_lesion(model, lt, mask, pixel_pitch_mm=pitch, seed=seed, **parameters)
    maps = comp.maps
    if realism:
        from ..tissue.microstructure import skin_microstructure

        maps = skin_microstructure(comp.model, (pixels, pixels), pitch, seed=seed, maps=maps).render_maps()
    gen = torch.Generator().manual_seed(int(seed))
    res = _scope(cam, method, realism).render(comp.model, maps, generator=gen)
    img = res.image.detach().clamp(0, 1)
    core = disk_mask((pixels, pixels), pitch, 0.6 * r, edge_width_px=0)[0, 0] > 0
    ring = 1.0 - disk_mask((pixels, pixels), pitch, 1.3 * r, edge_width_px=0)
    read = classify_colours(img, mask, skin=ring, min_fraction=min_fraction)
    rgb = img[0].permute(1, 2, 0).numpy()
    lab = _lab(rgb)
    return dict(
        image=img,
        mask=mask,
        reader=read,
        core_lab=[float(v) for v in lab[core.numpy()].mean(0)],
        skin_lab=[float(v) for v in lab[(ring[0, 0] > 0.5).numpy()].mean(0)],
        pixel_pitch_mm=pitch,
        lesion_type=lt,
        phantom=model.name,
    )


def _atomic_write(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename (nothing written half)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial" + path.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        follow_umask(tmp)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def colour_codes(names) -> str:
    """The reader's colour names as the gallery's short codes (``LB+DB``; ``-`` for none)."""
    abbrev = {"white": "W", "red": "R", "light brown": "LB", "dark brown": "DB", "blue-grey": "BG", "black": "K"}
    return "+".join(abbrev[n] for n in names) or "-"


def run_gallery(
    out_dir,
    *,
    phantoms=GALLERY_PHANTOMS,
    lesion_types=None,
    pixels: int = 240,
    field_of_view_mm: float = 6.0,
    seed: int = 0,
    sweep_phantom: str | None = None,
    force: bool = False,
    progress: bool = True,
    realism: bool = True,
) -> dict:
    """Write the gallery, the core-colour table, the realistic sweep and a summary into ``out_dir``.

    Returns the summary dict (also written as ``summary.json``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..tissue.lesion_types import list_lesion_types
    from .sweep import PAPER_TABLE3, PAPER_TABLE4

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValidationError("--out", str(out), "a folder", source=_SRC)
    out.mkdir(parents=True, exist_ok=True)
    names = [
        "gallery.png",
        "structures.png",
        "core_colours.csv",
        "core_colours.md",
        "realistic_sweep.png",
        "realistic_sweep.csv",
        "summary.json",
    ]
    existing = [n for n in names if (out / n).exists()]
    if existing and not force:
        raise ValidationError("--out", str(out / existing[0]), "a new file (pass --force to replace)", source=_SRC)
    types = list(lesion_types or list_lesion_types(kind="layered"))
    t0 = time.time()
    cam_img = default_camera((pixels, pixels), field_of_view_mm)
    cam_core = default_camera()
    tiles, rows = {}, []
    for ph in phantoms:
        for lt in types:
            r = render_lesion_type(
                ph, lt, pixels=pixels, field_of_view_mm=field_of_view_mm, seed=seed, camera=cam_img, realism=realism
            )
            c = core_colour(ph, lt, camera=cam_core)
            parts = {}
            for (tname, comps), _ in READER_TARGETS.items():
                if tname == lt and comps is not None:
                    cc = core_colour(ph, lt, camera=cam_core, components=comps)
                    parts[f"core_reader:{'+'.join(comps)}"] = cc["reader"]
                    parts[f"core_lab:{'+'.join(comps)}"] = " ".join(f"{v:.1f}" for v in cc["lab"])
            tiles[(ph, lt)] = r
            rd = r["reader"]
            rows.append(
                dict(
                    lesion_type=lt,
                    phantom=r["phantom"],
                    core_L=c["lab"][0],
                    core_a=c["lab"][1],
                    core_b=c["lab"][2],
                    core_hue_deg=c["hue_deg"],
                    core_chroma=c["chroma"],
                    core_reader=c["reader"],
                    skin_L=c["skin_lab"][0],
                    skin_a=c["skin_lab"][1],
                    skin_b=c["skin_lab"][2],
                    delta_e00=c["delta_e00"],
                    image_core_L=r["core_lab"][0],
                    image_core_a=r["core_lab"][1],
                    image_core_b=r["core_lab"][2],
                    image_core_hue_deg=_hue(r["core_lab"]),
                    image_colours=" + ".join(rd.colours(0)),
                    colour_count=int(rd.count[0]),
                    expected=" + ".join(c["expected"]),
                    melanin_lesion=c["melanin_lesion"],
                    **parts,
                )
            )
            if progress:
                print(
                    f"  {ph:>16s} {lt:<32s} core L*a*b* ({c['lab'][0]:5.1f}, {c['lab'][1]:5.1f}, "
                    f"{c['lab'][2]:5.1f}) h {c['hue_deg']:5.1f}°  core: {c['reader']:<11s} image: "
                    f"{', '.join(rd.colours(0))}",
                    flush=True,
                )
    # gallery figure
    nr, nc = len(types), len(phantoms)
    fig, axes = plt.subplots(nr, nc, figsize=(2.3 * nc, 2.45 * nr), squeeze=False)
    for i, lt in enumerate(types):
        for j, ph in enumerate(phantoms):
            ax = axes[i, j]
            r = tiles[(ph, lt)]
            ax.imshow(r["image"][0].permute(1, 2, 0).numpy(), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            rd = r["reader"]
            ax.set_xlabel(f"{colour_codes(rd.colours(0))} (C={int(rd.count[0])})", fontsize=7)
            if i == 0:
                ax.set_title(Path(str(ph)).stem, fontsize=8)
            if j == 0:
                ax.set_ylabel(lt.replace("-", "\n", 1), fontsize=7)
    height_in = 2.45 * nr
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.9 / height_in))  # 0.9 inch on top for the two-line title
    fig.suptitle(
        f"lesion library on {field_of_view_mm:g} mm fields, {DEFAULT_IMAGE_SOLVER}, camera:12, polarised"
        f"{', micro-structure + PH² device' if realism else ' (clean)'}\nreader: W white, R red, "
        "LB light brown, DB dark brown, BG blue-grey, K black; C = colour count",
        fontsize=7,
        y=1 - 0.2 / height_in,
    )
    _atomic_write(out / "gallery.png", lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)
    _structures_figure(out / "structures.png", seed)
    # tables
    keys = list(dict.fromkeys(k for row in rows for k in row))

    def write_csv(p):
        with open(p, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            for row in rows:
                w.writerow({k: (f"{v:.2f}" if isinstance(v, float) else v) for k, v in row.items()})

    _atomic_write(out / "core_colours.csv", write_csv)
    md = [
        "| lesion type | phantom | core L* | a* | b* | h_ab [°] | C* | reader (core) | reader (image, ≥5 %) | "
        "count | expected |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['lesion_type']} | {r['phantom']} | {r['core_L']:.1f} | {r['core_a']:.1f} | {r['core_b']:.1f}"
            f" | {r['core_hue_deg']:.1f} | {r['core_chroma']:.1f} | {r['core_reader']} | {r['image_colours']}"
            f" | {r['colour_count']} | {r['expected']} |"
        )
        for k in r:
            if k.startswith("core_reader:"):
                part = k.split(":", 1)[1]
                md.append(f"| ↳ {part} only | {r['phantom']} | {r['core_lab:' + part]} | | | | | {r[k]} | | | |")
    _atomic_write(out / "core_colours.md", lambda p: p.write_text("\n".join(md) + "\n", encoding="utf-8"))
    # realistic sweep
    sph = sweep_phantom or phantoms[0]
    sweep = realistic_sweep(sph, camera=cam_core)
    write_sweep(out, sweep, sph, _atomic_write)
    summary = dict(
        phantoms=list(phantoms),
        lesion_types=types,
        pixels=pixels,
        field_of_view_mm=field_of_view_mm,
        seed=seed,
        realism=realism,
        seconds=round(time.time() - t0, 1),
        rows=rows,
        sweep_phantom=sph,
        sweep=sweep,
        sweep_crop_grey_std=float(np.std([r["crop_grey"] for r in sweep])),
        sweep_core_grey_std=float(np.std([r["grey"] for r in sweep])),
        paper_std={"table3": float(np.std(PAPER_TABLE3)), "table4": float(np.std(PAPER_TABLE4))},
        targets=_targets(rows),
    )
    _atomic_write(out / "summary.json", lambda p: p.write_text(json.dumps(summary, indent=1), encoding="utf-8"))
    return summary


#: Issue 12 reader targets: lesion type → the colour the reader must name on the core.
#: ``(lesion type, components in the core column or None for all) → colour``.
READER_TARGETS = {
    ("junctional-nevus-dense", None): "dark brown",
    ("junctional-nevus-light", None): "light brown",
    ("stratum-corneum-melanin", None): "black",
    ("blue-nevus", None): "blue-grey",
    ("vascular-lesion", None): "red",
    ("regression", ("fibrosis",)): "white",
    ("regression", ("melanophages",)): "blue-grey",
}


def _targets(rows) -> dict:
    hue = [
        dict(
            lesion_type=r["lesion_type"],
            phantom=r["phantom"],
            hue_deg=round(r["core_hue_deg"], 1),
            chroma=round(r["core_chroma"], 1),
            ok=20.0 <= r["core_hue_deg"] <= 80.0,
        )
        for r in rows
        if r["melanin_lesion"]
    ]
    names = []
    for r in rows:
        for (lt, comps), want in READER_TARGETS.items():
            if lt != r["lesion_type"]:
                continue
            core = r["core_reader"] if comps is None else r[f"core_reader:{'+'.join(comps)}"]
            got_image = r["image_colours"].split(" + ") if r["image_colours"] else []
            names.append(
                dict(
                    lesion_type=lt,
                    components=comps or "all",
                    phantom=r["phantom"],
                    want=want,
                    core=core,
                    image=got_image,
                    ok_core=core == want,
                    ok_image=want in got_image,
                )
            )
    produced = sorted({n for r in rows for n in (r["image_colours"].split(" + ") if r["image_colours"] else [])})
    return dict(
        hue_in_20_80=hue,
        hue_pass=sum(h["ok"] for h in hue),
        hue_total=len(hue),
        reader=names,
        reader_core_pass=sum(n["ok_core"] for n in names),
        reader_image_pass=sum(n["ok_image"] for n in names),
        reader_total=len(names),
        abcd_colours_produced=produced,
    )


def _structures_figure(path: Path, seed: int) -> None:
    """One panel per structure generator (default parameters, 6 mm field, lesion radius 2 mm)."""
    import matplotlib.pyplot as plt
    import torch

    from ..imaging import disk_mask
    from ..tissue.structures import STRUCTURES

    n, fov = 128, 6.0
    mask = disk_mask((n, n), fov / n, 2.0)
    panels = [(name, {}) for name in STRUCTURES if name != "vessels"]
    panels += [("vessels", {"kind": k}) for k in ("dotted", "linear", "arborising")]
    fig, axes = plt.subplots(2, (len(panels) + 1) // 2, figsize=(2.0 * ((len(panels) + 1) // 2), 4.3), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, (name, kw) in zip(axes.flat, panels):
        m = STRUCTURES[name]((n, n), fov / n, generator=torch.Generator().manual_seed(seed), mask=mask, **kw)
        ax.imshow(m[0, 0].numpy(), cmap="gray_r", vmin=0, vmax=1)
        ax.contour(mask[0, 0].numpy(), levels=[0.5], colors="tab:red", linewidths=0.5)
        ax.set_title(name.replace("_", " ") + (f" ({kw['kind']})" if kw else ""), fontsize=7)
    fig.suptitle("skinoptics.tissue.structures, default parameters, 6 mm field (red: lesion mask)", fontsize=8)
    fig.tight_layout()
    _atomic_write(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


def srgb_of_lab(lab) -> np.ndarray:
    """CIELAB (D65) → sRGB in [0, 1] for the gallery's colour swatches."""
    from ..imaging.colour import lab_to_srgb_array

    return lab_to_srgb_array(lab)


def add_parser(subparsers) -> None:
    """Register ``skinoptics gallery`` and ``skinoptics lesions``."""
    p = subparsers.add_parser(
        "gallery",
        help="render the lesion library on skin phantoms, read its colours, and the realistic sweep",
        description="Render every lesion type (models/lesions/*.toml) on each skin phantom with the default render "
        f"path (Dermatoscope, {DEFAULT_IMAGE_SOLVER}, camera:12), name the colours with the ABCD reader (white "
        "against the surrounding skin), and run the realistic VCT-Derma depth sweep. Writes gallery.png, "
        "core_colours.csv/.md, realistic_sweep.png/.csv and summary.json into --out.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument(
        "--phantoms",
        nargs="+",
        default=list(GALLERY_PHANTOMS),
        metavar="NAME",
        help="skin phantoms, names or .toml paths (default: %(default)s)",
    )
    p.add_argument("--lesions", nargs="+", metavar="TYPE", help="lesion types (default: all built-in)")
    p.add_argument("--pixels", type=int, default=240, help="tile size [pixels] (default 240: 0.025 mm/pixel)")
    p.add_argument("--field-of-view-mm", type=float, default=6.0, metavar="MM", help="tile width [mm] (default 6)")
    p.add_argument("--seed", type=int, default=0, help="border and structure seed (default 0)")
    p.add_argument("--sweep-phantom", metavar="NAME", help="patient of the realistic sweep (default: first phantom)")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.add_argument(
        "--clean", action="store_true", help="tiles without micro-structure, device artefacts or depolarisation"
    )
    p.set_defaults(func=_run_cli)
    q = subparsers.add_parser(
        "lesions", help="list the built-in lesion types", description="List the lesion types of models/lesions/*.toml."
    )
    q.set_defaults(func=_run_lesions)


def _run_lesions(args) -> int:
    from ..tissue.lesion_types import list_lesion_types
    from .options import print_listing

    return print_listing(list_lesion_types())


def _run_cli(args) -> int:
    try:
        s = run_gallery(
            args.out,
            phantoms=tuple(args.phantoms),
            lesion_types=args.lesions,
            pixels=args.pixels,
            field_of_view_mm=args.field_of_view_mm,
            seed=args.seed,
            sweep_phantom=args.sweep_phantom,
            force=args.force,
            realism=not args.clean,
        )
    except SkinOpticsError as exc:
        print(f"error: {exc}")
        return 2
    t = s["targets"]
    print(
        f"hue 20-80°: {t['hue_pass']}/{t['hue_total']}; reader names (core): {t['reader_core_pass']}/"
        f"{t['reader_total']}, (image): {t['reader_image_pass']}/{t['reader_total']}; ABCD colours produced: "
        f"{', '.join(t['abcd_colours_produced'])}; {s['seconds']} s -> {args.out}"
    )
    return 0
