"""The VCT-Derma experiment: a 1 mm melanin lesion lowered through the skin, imaged by a virtual dermatoscope.

Defaults reproduce the paper's set-up (ARCHITECTURE.md §3): depths 25.8 → 285.8 µm in 20 µm steps (14 depths),
Model 1 (grey optics) and Model 2 (chromophores), a camera 6 mm above the skin under white light with a linear
response. For every model and depth it records the image, the mean grey value of a crop around the lesion, the
lesion's mean sRGB, CIELAB, hue and its contrast against the surrounding skin, and writes figures and tables.

Measurement choices (documented, all parameters of :class:`SweepConfig`):

- **Solver**: Kubelka-Munk with the calibrated K, S mapping (``km-calibrated``), the most accurate fast solver
  for collimated light (docs/accuracy.md).
- **Camera**: white LED (CIE LED-B3), Nikon D5100 sensitivities with a ColorChecker colour-correction matrix to
  linear sRGB, white-balanced on a perfect white diffuser, exposure 1 (white = 255), linear response (the paper's
  linear camera model), non-polarised, collimated normal illumination, 10 mm field of view, 128² pixels.
- **Grey value**: scikit-image's :func:`skimage.color.rgb2gray` (Rec. 709 luma weights 0.2125, 0.7154, 0.0721)
  of the linear image, × 255, averaged over a square crop centred on the lesion of side 1.25 × the lesion
  diameter (the lesion plus a rim of skin, as the paper's "crop around the lesion").
- **Lesion colour**: mean linear RGB over the central disk (0.8 × radius), converted to sRGB (IEC 61966-2-1) and
  CIELAB (D65) with colour-science; hue h_ab = atan2(b*, a*). Skin: pixels beyond 1.3 × radius.
  Contrast = 1 − Y_lesion / Y_skin (Weber, luminance), and ΔE00(lesion, skin).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import solvers
from ..errors import SkinOpticsError, ValidationError
from ..outputs import check_replaceable, staged_folder
from .options import float_list, name_list
from .sweep_report import write_report

if TYPE_CHECKING:
    import torch

__all__ = ["SweepConfig", "run_sweep", "PAPER_TABLE3", "PAPER_TABLE4", "DEFAULT_DEPTHS_MM", "add_parser"]

#: Lesion top depths [mm]: 25.8, 45.8, …, 285.8 µm (the paper writes "nm").
DEFAULT_DEPTHS_MM = tuple(round((25.8 + 20 * k) / 1000, 6) for k in range(14))
#: Paper Table 3 (Model 1) and Table 4 (Model 2): mean grey value of the lesion crop per depth.
PAPER_TABLE3 = (
    148.54,
    151.42,
    151.32,
    151.06,
    148.39,
    150.31,
    150.31,
    150.32,
    150.28,
    148.71,
    150.03,
    149.96,
    149.92,
    149.59,
)
PAPER_TABLE4 = (
    147.12,
    146.79,
    146.93,
    146.89,
    147.17,
    147.29,
    147.33,
    147.22,
    147.44,
    147.65,
    147.33,
    147.46,
    147.72,
    147.88,
)
PAPER = {"vct-derma-model1": (PAPER_TABLE3, 0.92, "Table 3"), "vct-derma-model2": (PAPER_TABLE4, 0.31, "Table 4")}


@dataclass
class SweepConfig:
    """Parameters of the depth sweep (defaults: the VCT-Derma experiment). Lengths in mm, wavelengths in nm."""

    models: tuple[str, ...] = ("vct-derma-model1", "vct-derma-model2")
    depths_mm: tuple[float, ...] = DEFAULT_DEPTHS_MM
    lesion_radius_mm: float = 2.0
    field_of_view_mm: float = 10.0
    pixels: int = 128
    working_distance_mm: float = 6.0
    wavelengths_nm: tuple[float, float, int] = (400.0, 700.0, 31)
    illuminant: str = "LED-B3"
    sensitivities: str = "Nikon 5100 (NPL)"
    response: str = "linear"
    method: str = solvers.DEFAULT_IMAGE_SOLVER
    polarised: bool = False
    lateral: bool = True
    crop_factor: float = 1.25
    mc_depths_mm: tuple[float, ...] = ()
    mc_photons: int = 100_000

    def validate(self) -> "SweepConfig":
        src = "SweepConfig"
        if not self.depths_mm:
            raise ValidationError("depths_mm", self.depths_mm, "at least one depth", source=src)
        for d in tuple(self.depths_mm) + tuple(self.mc_depths_mm):
            if not (0 <= d < 2.0):
                raise ValidationError("depths_mm", d, "[0, 2) mm (inside the phantom)", source=src)
        if not (0 < self.lesion_radius_mm < self.field_of_view_mm / 2):
            raise ValidationError(
                "lesion_radius_mm",
                self.lesion_radius_mm,
                f"(0, {self.field_of_view_mm / 2:g}) mm (inside the field of view)",
                source=src,
            )
        if not (16 <= self.pixels <= 2048):
            raise ValidationError("pixels", self.pixels, "[16, 2048]", source=src)
        if not (self.field_of_view_mm > 0):
            raise ValidationError("field_of_view_mm", self.field_of_view_mm, "(0, inf) mm", source=src)
        if self.mc_photons < 1000:
            raise ValidationError("mc_photons", self.mc_photons, "≥ 1000", source=src)
        return self


def measure_lesion(linear: torch.Tensor, pitch_mm: float, radius_mm: float, crop_factor: float = 1.25) -> dict:
    """Metrics of one ``(1, 3, H, W)`` linear-sRGB image with a centred lesion of ``radius_mm`` (see module doc)."""
    from skimage.color import rgb2gray

    from ..imaging.colour import delta_e2000_array, encode_srgb_array, relative_luminance, srgb_to_lab_array

    img = linear[0].detach().clamp(0, 1).permute(1, 2, 0).cpu().numpy()  # (H, W, 3)
    H, W, _ = img.shape
    yy, xx = np.mgrid[0:H, 0:W]
    r_mm = np.hypot((xx + 0.5 - W / 2) * pitch_mm, (yy + 0.5 - H / 2) * pitch_mm)
    half = crop_factor * radius_mm / pitch_mm
    r0, r1 = max(int(round(H / 2 - half)), 0), int(round(H / 2 + half))
    c0, c1 = max(int(round(W / 2 - half)), 0), int(round(W / 2 + half))
    grey = rgb2gray(img) * 255.0
    crop = grey[r0:r1, c0:c1]
    core = r_mm < 0.8 * radius_mm
    skin = r_mm > 1.3 * radius_mm
    les_lin, skin_lin = img[core].mean(0), img[skin].mean(0)
    les_srgb, skin_srgb = encode_srgb_array(les_lin), encode_srgb_array(skin_lin)
    les_lab, skin_lab = srgb_to_lab_array(les_srgb), srgb_to_lab_array(skin_srgb)
    hue = math.degrees(math.atan2(les_lab[2], les_lab[1])) % 360.0
    return dict(
        mean_grey=float(crop.mean()),
        crop_grey_std=float(crop.std()),
        lesion_srgb=[float(v * 255) for v in les_srgb],
        skin_srgb=[float(v * 255) for v in skin_srgb],
        lesion_L=float(les_lab[0]),
        lesion_a=float(les_lab[1]),
        lesion_b=float(les_lab[2]),
        lesion_chroma=float(math.hypot(les_lab[1], les_lab[2])),
        lesion_hue_deg=hue,
        skin_L=float(skin_lab[0]),
        skin_a=float(skin_lab[1]),
        skin_b=float(skin_lab[2]),
        contrast=float(1.0 - relative_luminance(les_lin) / relative_luminance(skin_lin)),
        delta_e00_lesion_skin=float(delta_e2000_array(les_lab, skin_lab)),
    )


def _reader_colours(image_srgb: torch.Tensor, mask: torch.Tensor):
    """ABCD colour names and count of the lesion (the virtual reader, :mod:`skinoptics.imaging.reader`)."""
    from ..imaging.reader import classify_colours

    res = classify_colours(image_srgb, mask)
    return res.colours(0), int(res.count[0])


def run_sweep(out_dir, config: SweepConfig | None = None, *, force: bool = False, progress: bool = True) -> dict:
    """Run the depth sweep and write the report folder.

    Parameters
    ----------
    out_dir : path
        Output folder. It must not exist unless ``force``; the report is written to a temporary folder beside it
        and moved into place at the end, so an interrupted run leaves nothing half-written.
    config : SweepConfig
        Parameters (defaults: the VCT-Derma experiment).
    force : bool
        Replace an existing output folder; only one that skinoptics wrote (it holds the
        :data:`skinoptics.outputs.MARKER` file) or an empty one: any other folder is refused.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    dict
        ``rows`` (one per model and depth), ``summary`` per model, ``tyndall``, ``mc`` rows, ``files`` and
        ``seconds`` (wall time of the simulation and measurement, before writing).
    """
    import torch
    from tqdm.auto import tqdm

    from ..imaging import Camera, CameraGeometry, disk_mask, srgb_encode
    from ..imaging.dermatoscope import Dermatoscope
    from ..tissue import load_phantom

    cfg = (config or SweepConfig()).validate()
    out = Path(out_dir)
    if out.exists() and not force:
        raise SkinOpticsError(f"{out}: output folder exists; pass --force (force=True) to replace it")
    check_replaceable(out, what="sweep output folder")  # --force never deletes a folder skinoptics did not write
    models = {m: load_phantom(m) for m in cfg.models}
    t0 = time.perf_counter()
    wl = torch.linspace(cfg.wavelengths_nm[0], cfg.wavelengths_nm[1], int(cfg.wavelengths_nm[2]), dtype=torch.float64)
    cam = Camera(
        wl,
        illuminant=cfg.illuminant,
        sensitivities=cfg.sensitivities,
        response=cfg.response,
        colour_correction=not cfg.sensitivities.lower().startswith("cie"),
        geometry=CameraGeometry(cfg.field_of_view_mm, (cfg.pixels, cfg.pixels), cfg.working_distance_mm),
    )
    scope = Dermatoscope(cam, method=cfg.method, polarised=cfg.polarised, lateral=cfg.lateral)
    pitch = cam.pixel_pitch_mm
    mask = disk_mask((cfg.pixels, cfg.pixels), pitch, cfg.lesion_radius_mm)[:, 0]
    core = disk_mask((cfg.pixels, cfg.pixels), pitch, 0.8 * cfg.lesion_radius_mm, edge_width_px=0.0)[:, 0]
    rows, images = [], {}
    jobs = [(m, d) for m in cfg.models for d in cfg.depths_mm]
    for name, depth in tqdm(jobs, desc="sweep", disable=not progress, unit="image"):
        res = scope.render(models[name], {"lesion_mask": mask}, lesion_depth_mm=depth)
        row = dict(
            model=name,
            depth_um=round(depth * 1000, 3),
            **measure_lesion(res.linear, pitch, cfg.lesion_radius_mm, cfg.crop_factor),
        )
        display = srgb_encode(res.linear.clamp(0, 1))
        row["abcd_colours"], row["abcd_count"] = _reader_colours(display, core)
        rows.append(row)
        images[(name, depth)] = display[0].permute(1, 2, 0).cpu().numpy()
    summary = {}
    for name in cfg.models:
        grey = np.array([r["mean_grey"] for r in rows if r["model"] == name])
        summary[name] = dict(
            mean_grey_mean=float(grey.mean()),
            mean_grey_std=float(grey.std(ddof=1)) if len(grey) > 1 else 0.0,
            mean_grey_min=float(grey.min()),
            mean_grey_max=float(grey.max()),
        )
    tyndall = tyndall_shift(rows, cfg.models)
    analytic_seconds = time.perf_counter() - t0
    mc_rows = _mc_overlay(cfg, models, cam, pitch, progress) if cfg.mc_depths_mm else []
    seconds = time.perf_counter() - t0
    with staged_folder(out, prefix=out.name + ".tmp-", kind="sweep-report") as tmp:
        files = write_report(
            tmp,
            cfg,
            rows,
            summary,
            tyndall,
            images,
            mc_rows,
            analytic_seconds,
            seconds,
            paper_tables=PAPER,
            paper_depths_mm=DEFAULT_DEPTHS_MM,
        )
    return dict(
        rows=rows,
        summary=summary,
        tyndall=tyndall,
        mc=mc_rows,
        seconds=seconds,
        analytic_seconds=analytic_seconds,
        files=[str(out / f) for f in files],
    )


def tyndall_shift(rows: list[dict], models) -> dict:
    """Per model: lesion b* and hue at the first and last depth, and the first depth [µm] where b* < 0 (the
    lesion turns from yellow-brown to bluish), or None."""
    out = {}
    for name in models:
        rs = [r for r in rows if r["model"] == name]
        bs = [r["lesion_b"] for r in rs]
        crossing = next((r["depth_um"] for r in rs if r["lesion_b"] < 0), None)
        out[name] = dict(
            b_first=bs[0],
            b_last=bs[-1],
            hue_first=rs[0]["lesion_hue_deg"],
            hue_last=rs[-1]["lesion_hue_deg"],
            chroma_first=rs[0]["lesion_chroma"],
            chroma_last=rs[-1]["lesion_chroma"],
            blue_from_depth_um=crossing,
            abcd_first=rs[0].get("abcd_colours"),
            abcd_last=rs[-1].get("abcd_colours"),
        )
    return out


def _mc_overlay(cfg, models, cam, pitch, progress) -> list[dict]:
    """Monte Carlo reference images at a few depths (wide-field, cylindrical lesion), measured like the analytic ones.

    The MC image is traced on a coarser grid (at most 64² pixels over the field of view) and upsampled (nearest)."""
    import torch

    from ..montecarlo import Cylinder, ImageGrid, simulate

    rows = []
    n_mc = min(cfg.pixels, 64)
    wl = cam.wavelengths
    for name in cfg.models:
        model = models[name]
        bg = model.optical_properties(wl)
        les = model.lesion_properties(wl)
        for depth in cfg.mc_depths_mm:
            cyl = Cylinder(
                radius_mm=cfg.lesion_radius_mm,
                top_mm=depth,
                thickness_mm=model.lesion.thickness_mm,
                mua=les.mua[:, 0],
                mus=les.mus[:, 0],
                g=les.g[:, 0],
                n=les.n[:, 0],
            )
            res = simulate(
                bg,
                cfg.mc_photons,
                source="wide",
                inclusion=cyl,
                image=ImageGrid(cfg.field_of_view_mm, n_mc),
                footprint_mm=cfg.field_of_view_mm + 4.0,
                progress=progress,
            )
            up = torch.nn.functional.interpolate(
                res.image.reshape(1, len(wl), n_mc, n_mc), size=(cfg.pixels, cfg.pixels), mode="nearest"
            )
            if not cfg.polarised:
                up = up + res.specular.reshape(1, -1, 1, 1)
            linear = cam.linear(up.clamp_min(0))
            rows.append(
                dict(
                    model=name,
                    depth_um=round(depth * 1000, 3),
                    photons=cfg.mc_photons,
                    **measure_lesion(linear, pitch, cfg.lesion_radius_mm, cfg.crop_factor),
                )
            )
    return rows


def add_parser(subparsers) -> None:
    """Register ``skinoptics sweep``."""
    p = subparsers.add_parser(
        "sweep",
        help="the VCT-Derma lesion-depth sweep (Model 1 vs Model 2): images, tables, plots",
        description="Lower a 1 mm melanin lesion from 25.8 to 285.8 µm in 20 µm steps under a virtual dermatoscope "
        "and report mean grey, colour, contrast and the Tyndall shift per depth, beside the paper's "
        "Tables 3 and 4. Writes a report folder (images, figure grids, CSV/Markdown tables, plots).",
    )
    p.add_argument("--out", default="vct-derma-sweep", help="output folder (default: ./vct-derma-sweep)")
    p.add_argument("--force", action="store_true", help="replace the output folder if it exists")
    p.add_argument(
        "--models", default=",".join(SweepConfig.models), help="comma-separated phantom names or .toml paths"
    )
    p.add_argument(
        "--depths-um",
        type=float_list,
        default=None,
        help="comma-separated lesion top depths [µm] (default 25.8, 45.8 … 285.8)",
    )
    names = solvers.image_solvers()
    p.add_argument(
        "--method",
        default=solvers.DEFAULT_IMAGE_SOLVER,
        choices=names,
        help=f"analytic solver (default {solvers.DEFAULT_IMAGE_SOLVER}; 2.6 %% median Rd error on the "
        "external MCML dev stacks): " + solvers.describe_solvers(names).replace("%", "%%"),
    )
    p.add_argument("--pixels", type=int, default=128, help="image side [pixels] (default 128)")
    p.add_argument("--fov-mm", type=float, default=10.0, help="field of view [mm] (default 10)")
    p.add_argument("--radius-mm", type=float, default=2.0, help="lesion radius [mm] (default 2)")
    p.add_argument("--illuminant", default="LED-B3", help="colour-science illuminant (default LED-B3, a white LED)")
    p.add_argument("--camera", default="Nikon 5100 (NPL)", help="camera sensitivities (colour-science name or cie1931)")
    p.add_argument("--polarised", action="store_true", help="cross-polarised dermoscopy (default non-polarised)")
    p.add_argument("--no-lateral", action="store_true", help="turn the lateral light spread off (1-D columns only)")
    p.add_argument(
        "--mc-depths-um", type=float_list, default="", help="also run the Monte Carlo reference at these depths [µm]"
    )
    p.add_argument("--mc-photons", type=int, default=100_000, help="photons per wavelength for --mc-depths-um")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_cli)


def _run_cli(args) -> int:
    cfg = SweepConfig(
        models=name_list(args.models),
        depths_mm=tuple(d / 1000 for d in args.depths_um) if args.depths_um else DEFAULT_DEPTHS_MM,
        method=args.method,
        pixels=args.pixels,
        field_of_view_mm=args.fov_mm,
        lesion_radius_mm=args.radius_mm,
        illuminant=args.illuminant,
        sensitivities=args.camera,
        polarised=args.polarised,
        lateral=not args.no_lateral,
        mc_depths_mm=tuple(d / 1000 for d in args.mc_depths_um),
        mc_photons=args.mc_photons,
    )
    res = run_sweep(args.out, cfg, force=args.force, progress=not args.quiet)
    print((Path(args.out) / "grey_vs_depth.md").read_text())
    for m, s in res["summary"].items():
        print(f"{m}: mean grey {s['mean_grey_mean']:.2f}, std over depths {s['mean_grey_std']:.2f}")
    for m, t in res["tyndall"].items():
        where = f"b* < 0 from {t['blue_from_depth_um']} µm" if t["blue_from_depth_um"] is not None else "b* stays ≥ 0"
        print(
            f"{m}: lesion b* {t['b_first']:.1f} → {t['b_last']:.1f}, hue {t['hue_first']:.0f}° → "
            f"{t['hue_last']:.0f}° ({where})"
        )
    print(f"report: {args.out}/ ({len(res['files'])} files; {res['seconds']:.1f} s)")
    return 0
