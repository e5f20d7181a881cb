"""``skinoptics render``: one lesion image from a phantom, written as an 8-bit PNG (plus, optionally, the linear
float image and the maps used).

The command is a thin layer over :func:`render_lesion_image`, which builds a lesion mask (disk, ellipse or an
irregular seeded border) on a pixel grid set by the pixel pitch or the field of view, renders it with
:class:`skinoptics.imaging.dermatoscope.Dermatoscope` and returns the result with the maps.

Files: every output path is checked before anything is computed (existing files are refused without
``--force``, directories must exist, suffixes must be known, paths must differ). The files are first written
beside their targets under temporary names and renamed into place only when all of them are written, so an error
leaves nothing behind.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import uuid
from pathlib import Path

import numpy as np

from .. import solvers
from ..defaults import DEFAULT_COLOUR_CORRECTION
from ..errors import SkinOpticsError, ValidationError

__all__ = ["render_lesion_image", "add_parser", "run", "SHAPES"]

SHAPES = ("disk", "ellipse", "irregular")
_SRC = "skinoptics render"


#: The default patient and lesion of ``skinoptics render``: the ISSA-calibrated Caucasian skin phantom with a compound
#: nevus from the lesion library (``models/lesions``).
DEFAULT_PHANTOM = "skin-caucasian"
DEFAULT_LESION_TYPE = "compound-nevus"


def render_lesion_image(
    phantom: str = DEFAULT_PHANTOM,
    *,
    lesion_type: str | None = None,
    shape: str = "disk",
    radius_mm: float = 1.0,
    semi_axes_mm=None,
    angle_deg: float = 0.0,
    irregularity: float = 0.25,
    seed: int = 0,
    depth_mm: float | None = None,
    thickness_mm: float | None = None,
    pixels=(256, 256),
    pixel_pitch_mm: float | None = None,
    field_of_view_mm: float | None = None,
    working_distance_mm: float = 6.0,
    method: str = solvers.DEFAULT_IMAGE_SOLVER,
    sensitivities: str | None = None,
    illuminant: str | None = None,
    colour_correction: bool = DEFAULT_COLOUR_CORRECTION,
    polarised: bool = True,
    contact_plate: bool = False,
    exposure: float = 1.0,
    blur_sigma_mm: float | None = None,
    lateral: bool = True,
    halo: bool = True,
    wavelengths="camera:12",
    response: str = "srgb",
    noise: bool = False,
    noise_seed: int = 0,
    edge_width_px: float = 1.0,
    quadrature: str | None = None,
    microstructure: bool = True,
    device_artefacts: bool = True,
    depolarisation: bool = True,
):
    """Render one lesion image.

    Parameters
    ----------
    phantom : str
        Built-in phantom name or ``.toml`` path (default :data:`DEFAULT_PHANTOM`).
    lesion_type : str, optional
        A lesion type of the library (``skinoptics lesions``; name or ``.toml`` path), composed into the phantom by
        :func:`skinoptics.tissue.lesion_types.compose_lesion` with its structures drawn from ``seed``. Default: the
        phantom's own ``[lesion]`` table where it has one (the VCT-Derma Table 2 lesion), else
        :data:`DEFAULT_LESION_TYPE`. ``depth_mm``/``thickness_mm`` apply only to a ``[lesion]`` table.
    shape : {"disk", "ellipse", "irregular"}
        Lesion outline. ``radius_mm`` [mm] is the disk radius and the irregular border's mean radius;
        ``semi_axes_mm`` ``(a, b)`` [mm] and ``angle_deg`` [deg] set the ellipse (default ``(radius, radius/2)``);
        ``irregularity`` (relative radius deviation in [0, 1)) and ``seed`` the irregular border.
    depth_mm, thickness_mm : float, optional
        Lesion top depth and thickness [mm] (default: the phantom's).
    pixels : int or (int, int)
        Image size ``(H, W)``.
    pixel_pitch_mm, field_of_view_mm : float, optional
        Pixel pitch [mm/pixel] or imaged width [mm]; at most one (default: a 10 mm field).
    working_distance_mm : float
        Lens-to-skin distance [mm].
    method : str
        Analytic solver, one of :func:`skinoptics.solvers.image_solvers` (default
        :data:`~skinoptics.solvers.DEFAULT_IMAGE_SOLVER`).
    sensitivities, illuminant : str, optional
        Camera curves and light (names from colour-science; default ``Nikon 5100 (NPL)`` and ``LED-B3``).
    colour_correction : bool
        ColorChecker colour correction to sRGB (camera sensitivities only; default
        :data:`~skinoptics.defaults.DEFAULT_COLOUR_CORRECTION`).
    polarised, contact_plate : bool
        Cross-polarised (specular removed) or not; contact plate with immersion fluid.
    exposure, blur_sigma_mm, response, noise, noise_seed :
        Camera settings (:class:`skinoptics.imaging.Camera`).
    lateral : bool
        Depth-dependent lateral spread of the lesion contrast.
    halo : bool
        With ``lateral``: the side-wall loss of an absorbing lesion, the dark halo just outside its edge
        (:mod:`skinoptics.imaging.lateral`, item 7); False for comparison.
    wavelengths : str or Tensor
        ``"start:stop:count"`` [nm], ``"camera:N"`` (N nodes matched to the camera over 400-700 nm,
        :func:`skinoptics.imaging.camera_matched_wavelengths`) or a ``(L,)`` tensor. The default ``camera:12`` with
        the projected quadrature is the configuration ``skinoptics bench`` recommends (numerical error about 0.1
        ΔE00 against a 1 nm render).
    quadrature : {"trapezoid", "projected"}, optional
        Spectral quadrature of the camera (:class:`skinoptics.imaging.Camera`); ``"projected"`` integrates the
        camera curves on a 1 nm grid against the linearly interpolated reflectance (on the bench's skin scene it
        beats the trapezoid at 3-8 uniform wavelengths and loses at 12-16; not in general). Default: projected for
        ``camera:N``, trapezoid otherwise.

    Returns
    -------
    result : DermoscopyResult
        ``image``, ``linear`` ``(1, 3, H, W)``, ``reflectance``, ``stats``.
    maps : dict of numpy arrays
        The maps and settings used (``lesion_mask`` ``(H, W)``, ``lesion_depth_mm``, ``pixel_pitch_mm``,
        ``wavelengths_nm``, …), ready for :func:`numpy.savez`.
    """
    import torch

    from ..imaging import CameraGeometry, disk_mask, ellipse_mask, irregular_mask
    from ..imaging.camera import DEFAULT_ILLUMINANT, DEFAULT_SENSITIVITIES
    from ..imaging.camera.grid import parse_wavelength_grid
    from ..imaging.dermatoscope import Dermatoscope
    from ..tissue import load_phantom
    from ..tissue.microstructure import skin_microstructure

    if shape not in SHAPES:
        raise ValidationError("shape", shape, "one of " + ", ".join(SHAPES), source=_SRC)
    if pixel_pitch_mm is not None and field_of_view_mm is not None:
        raise ValidationError(
            "pixel_pitch_mm", pixel_pitch_mm, "either a pixel pitch or a field of view, not both", source=_SRC
        )
    h, w = (pixels, pixels) if isinstance(pixels, int) else tuple(pixels)
    if pixel_pitch_mm is not None:
        if not (pixel_pitch_mm > 0 and np.isfinite(pixel_pitch_mm)):
            raise ValidationError("pixel_pitch_mm", pixel_pitch_mm, "(0, inf) mm/pixel", source=_SRC)
        field_of_view_mm = pixel_pitch_mm * w
    geometry = CameraGeometry(
        10.0 if field_of_view_mm is None else float(field_of_view_mm), (h, w), working_distance_mm
    )
    pitch = geometry.pixel_pitch_mm
    model = load_phantom(phantom)
    if lesion_type is None and model.lesion is None:
        lesion_type = DEFAULT_LESION_TYPE
    if lesion_type is not None:
        for name, value in (("depth_mm", depth_mm), ("thickness_mm", thickness_mm)):
            if value is not None:
                raise ValidationError(
                    name, value, f"unset with a lesion type ('{lesion_type}' sets its own depths)", source=_SRC
                )
        depth = None
    else:
        depth = model.lesion.default_depth_mm if depth_mm is None else float(depth_mm)
    sens = sensitivities or DEFAULT_SENSITIVITIES
    light = illuminant or DEFAULT_ILLUMINANT
    grid = parse_wavelength_grid(wavelengths, illuminant=light, sensitivities=sens, source=_SRC)
    if grid.quadrature == "projected" and quadrature not in (None, "projected"):
        raise ValidationError(
            "quadrature", quadrature, f"'projected' with camera-matched wavelengths ({wavelengths})", source=_SRC
        )
    quadrature = quadrature or grid.quadrature
    if quadrature not in ("trapezoid", "projected"):
        raise ValidationError("quadrature", quadrature, "'trapezoid' or 'projected'", source=_SRC)
    wl = grid.nodes
    device = dict(
        illuminant=light,
        camera=sens,
        exposure=exposure,
        response=response,
        blur_sigma_mm=blur_sigma_mm,
        noise=noise,
        colour_correction=colour_correction and not sens.lower().startswith("cie"),
        quadrature=quadrature,
        spectral_range_nm=grid.spectral_range_nm,
        polarised=polarised,
        contact_plate=contact_plate,
        depolarisation=depolarisation,
        artefacts=({"bubbles_per_mm2": 2.0} if contact_plate else True) if device_artefacts else False,
    )
    scope = Dermatoscope.from_device(
        device, wavelengths=grid, geometry=geometry, method=method, lateral=lateral, halo=halo
    )
    cam = scope.camera
    if shape == "disk":
        mask = disk_mask((h, w), pitch, radius_mm, edge_width_px=edge_width_px, dtype=wl.dtype)
    elif shape == "ellipse":
        axes = tuple(semi_axes_mm) if semi_axes_mm is not None else (radius_mm, radius_mm / 2)
        mask = ellipse_mask((h, w), pitch, axes, angle_deg=angle_deg, edge_width_px=edge_width_px, dtype=wl.dtype)
    else:
        mask = irregular_mask(
            (h, w), pitch, radius_mm, irregularity=irregularity, seed=seed, edge_width_px=edge_width_px, dtype=wl.dtype
        )
    mask = mask[:, 0]
    gen = torch.Generator().manual_seed(int(noise_seed)) if noise or device_artefacts else None
    from ..tissue.lesion_compose import PHANTOM_LESION_TYPE, compose_lesion

    if lesion_type is not None:
        comp = compose_lesion(model, lesion_type, mask, pixel_pitch_mm=pitch, seed=seed, dtype=wl.dtype)
    else:  # the phantom's own [lesion] slab
        comp = compose_lesion(model, PHANTOM_LESION_TYPE, mask, dtype=wl.dtype, depth_mm=depth)
    render_maps = dict(comp.maps)
    if thickness_mm is not None:
        render_maps["lesion_thickness_mm"] = torch.full_like(comp.mask, float(thickness_mm))
    maps = {"lesion_mask": comp.mask, **render_maps}
    if microstructure:  # the skin's own micro-structure (issue 20), over the lesion's maps
        render_maps = skin_microstructure(comp.model, (h, w), pitch, seed=seed, maps=render_maps).render_maps()
        maps = {**maps, **render_maps}
    result = scope.render(comp.model, render_maps, lesion_depth_mm=comp.lesion_depth_mm, generator=gen)
    saved = {k: v[0].detach().cpu().numpy() for k, v in maps.items()}
    saved.update(
        lesion_depth_mm=np.float64(np.nan if depth is None else depth),
        pixel_pitch_mm=np.float64(pitch),
        lesion_type=np.str_(lesion_type or "phantom [lesion]"),
        field_of_view_mm=np.float64(geometry.field_of_view_mm),
        working_distance_mm=np.float64(working_distance_mm),
        wavelengths_nm=wl.cpu().numpy(),
        phantom=np.str_(model.name),
        shape=np.str_(shape),
        seed=np.int64(seed),
        method=np.str_(method),
        sensitivities=np.str_(sens),
        illuminant=np.str_(cam.illuminant_name),
        polarised=np.bool_(polarised),
        exposure=np.float64(exposure),
        quadrature=np.str_(quadrature),
    )
    return result, saved


def _check_outputs(paths: dict[str, Path | None], force: bool) -> None:
    """Refuse existing files (without ``force``), missing folders, unknown suffixes and repeated paths."""
    suffixes = {"output": (".png",), "linear": (".npy", ".tif", ".tiff"), "maps": (".npz",)}
    seen: dict[Path, str] = {}
    for key, p in paths.items():
        if p is None:
            continue
        if p.suffix.lower() not in suffixes[key]:
            raise ValidationError(f"--{key}", str(p), "a path ending in " + " or ".join(suffixes[key]), source=_SRC)
        if not p.parent.is_dir():
            raise ValidationError(f"--{key}", str(p), "a path in an existing folder", source=_SRC)
        if p.exists() and not force:
            raise ValidationError(f"--{key}", str(p), "a new file (pass --force to replace it)", source=_SRC)
        if p.exists() and p.is_dir():
            raise ValidationError(f"--{key}", str(p), "a file path, not a folder", source=_SRC)
        real = p.resolve()
        if real in seen:
            raise ValidationError(f"--{key}", str(p), f"a path different from --{seen[real]}", source=_SRC)
        seen[real] = key


def _write_all(paths: dict[str, Path | None], result, maps) -> list[Path]:
    """Write every output under a temporary name beside its target, then rename them all into place."""
    from ..imaging.io import write_linear_image, write_png

    staged: list[tuple[Path, Path]] = []
    try:
        for key, p in paths.items():
            if p is None:
                continue
            tmp = p.parent / f".{p.stem}.{uuid.uuid4().hex[:12]}.partial{p.suffix}"  # same folder: rename is atomic
            staged.append((tmp, p))
            if key == "output":
                write_png(tmp, result.image, overwrite=True)
            elif key == "linear":
                write_linear_image(tmp, result.linear, overwrite=True)
            else:
                with open(tmp, "wb") as fh:
                    np.savez(fh, **maps)
        for tmp, p in staged:
            os.replace(tmp, p)
    except BaseException:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        raise
    return [p for _, p in staged]


def add_parser(subparsers):
    """Register ``skinoptics render`` on an argparse sub-parser collection."""
    p = subparsers.add_parser(
        "render",
        help="render a dermoscopy image of a lesion",
        description="Render a lesion of a phantom into a dermoscopy image: per-pixel maps -> analytic spectral "
        "reflectance -> depth-dependent lateral spread -> camera (illuminant, sensitivities, white "
        "balance, blur, response) -> 8-bit sRGB PNG. Optionally also writes the linear float image "
        "(.npy or .tif) and the maps used (.npz). Refuses to overwrite files without --force; on an "
        "error nothing is written. Units: mm, nm.",
    )
    p.add_argument("-o", "--output", required=True, metavar="IMAGE.png", help="output PNG (8-bit sRGB)")
    p.add_argument("--linear", metavar="FILE.npy|.tif", help="also write the linear float image (1, 3, H, W)")
    p.add_argument("--maps", metavar="FILE.npz", help="also write the maps and settings used")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    g = p.add_argument_group("scene")
    g.add_argument(
        "--phantom",
        default=DEFAULT_PHANTOM,
        help=f"built-in phantom name or .toml path (default {DEFAULT_PHANTOM}; see `skinoptics phantoms`)",
    )
    g.add_argument(
        "--lesion",
        dest="lesion_type",
        metavar="TYPE",
        help=f"lesion type (see `skinoptics lesions`; default: the phantom's own [lesion] table if it has "
        f"one, e.g. vct-derma-model2's Table 2 lesion, else {DEFAULT_LESION_TYPE})",
    )
    g.add_argument("--shape", choices=SHAPES, default="disk", help="lesion outline (default disk)")
    g.add_argument(
        "--radius-mm",
        type=float,
        default=1.0,
        metavar="MM",
        help="disk radius / irregular mean radius [mm] (default 1)",
    )
    g.add_argument(
        "--semi-axes-mm",
        type=float,
        nargs=2,
        metavar=("A", "B"),
        help="ellipse semi-axes [mm] (default RADIUS, RADIUS/2)",
    )
    g.add_argument("--angle-deg", type=float, default=0.0, metavar="DEG", help="ellipse rotation [deg]")
    g.add_argument(
        "--irregularity",
        type=float,
        default=0.25,
        help="irregular border: max relative radius deviation in [0, 1) (default 0.25)",
    )
    g.add_argument("--seed", type=int, default=0, help="irregular border seed (default 0)")
    g.add_argument("--depth-mm", type=float, metavar="MM", help="lesion top depth [mm] (default: the phantom's)")
    g.add_argument("--thickness-mm", type=float, metavar="MM", help="lesion thickness [mm] (default: the phantom's)")
    g = p.add_argument_group("geometry")
    g.add_argument(
        "--size",
        type=int,
        nargs="+",
        default=[256],
        metavar="N",
        help="image size in pixels: N (square) or H W (default 256)",
    )
    x = g.add_mutually_exclusive_group()
    x.add_argument("--pitch-mm", type=float, metavar="MM", help="pixel pitch at the skin [mm/pixel]")
    x.add_argument("--fov-mm", type=float, metavar="MM", help="imaged width [mm] (default 10)")
    g.add_argument("--working-distance-mm", type=float, default=6.0, metavar="MM", help="default 6")
    g = p.add_argument_group("optics and camera")
    g.add_argument(
        "--solver",
        choices=solvers.image_solvers(),
        default=solvers.DEFAULT_IMAGE_SOLVER,
        help=f"analytic solver (default {solvers.DEFAULT_IMAGE_SOLVER}): "
        + solvers.describe_solvers(solvers.image_solvers()),
    )
    g.add_argument(
        "--camera",
        metavar="NAME",
        help="camera sensitivities (colour-science name, e.g. "
        "'Nikon 5100 (NPL)', the default) or 'cie1931' (XYZ -> sRGB)",
    )
    g.add_argument("--illuminant", metavar="NAME", help="illuminant (colour-science name; default LED-B3, or D65 …)")
    g.add_argument(
        "--no-colour-correction",
        action="store_true",
        help="keep white-balanced camera RGB (no ColorChecker correction to sRGB)",
    )
    x = g.add_mutually_exclusive_group()
    x.add_argument(
        "--polarised",
        dest="polarised",
        action="store_true",
        default=True,
        help="cross-polarised dermoscopy: specular removed (default)",
    )
    x.add_argument(
        "--non-polarised", dest="polarised", action="store_false", help="non-polarised dermoscopy: specular glare added"
    )
    g.add_argument("--contact-plate", action="store_true", help="contact plate with immersion fluid")
    g.add_argument("--exposure", type=float, default=1.0, help="linear value of a white diffuser (default 1)")
    g.add_argument("--blur-sigma-mm", type=float, metavar="MM", help="Gaussian lens blur [mm at the skin]")
    g.add_argument("--response", choices=("srgb", "gamma", "linear"), default="srgb", help="default srgb")
    g.add_argument("--no-lateral", action="store_true", help="skip the lateral light spread")
    g.add_argument(
        "--no-halo",
        action="store_true",
        help="lateral spread without the side-wall loss (the dark halo outside an absorbing lesion), for comparison",
    )
    g.add_argument(
        "--wavelengths",
        default="camera:12",
        metavar="START:STOP:COUNT|camera:N",
        help="wavelength grid [nm]: uniform START:STOP:COUNT, or camera:N, N nodes matched to the camera "
        "over 400-700 nm (default camera:12, the configuration skinoptics bench recommends)",
    )
    g.add_argument(
        "--quadrature",
        choices=("trapezoid", "projected"),
        default=None,
        help="spectral quadrature of the camera: trapezoid on the grid, or projected (camera curves on a "
        "1 nm grid against the interpolated reflectance; see skinoptics bench for when it is the "
        "more accurate). Default: projected for camera:N, else trapezoid",
    )
    g.add_argument("--noise", action="store_true", help="add shot and read noise")
    g.add_argument("--noise-seed", type=int, default=0, help="noise seed (default 0; also the device's noise)")
    g = p.add_argument_group("realism (issue 20; each on by default)")
    g.add_argument("--no-microstructure", action="store_true", help="no skin micro-structure (rete, pores, hair, ...)")
    g.add_argument("--no-device", action="store_true", help="no device artefacts or PH² colour profile")
    g.add_argument("--no-depolarisation", action="store_true", help="treat all diffuse light as depolarised")
    g.add_argument("--clean", action="store_true", help="all three off: a clean physics image")
    p.set_defaults(func=run)
    return p


#: Peak memory of ``skinoptics render`` per pixel and wavelength [bytes]: max RSS at 256² minus 64², camera:12
#: wavelengths (10.2 kB per pixel), on the 2-core reference machine.
RENDER_BYTES_PER_SAMPLE = 850


def _check_render_memory(size, wavelengths: str) -> None:
    """Refuse ``--size`` (naming it) when the render's memory estimate exceeds this machine's memory."""
    h, w = size
    if min(size) < 1:
        raise ValidationError("--size", list(size), "N or H W, each ≥ 1 [pixels]", source=_SRC)
    tail = wavelengths.rsplit(":", 1)[-1]
    n_wl = max(int(tail) if tail.isdigit() else 12, 12)
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        memory = 16 * 1024**3
    per_pixel = RENDER_BYTES_PER_SAMPLE * n_wl
    if h * w * per_pixel > memory:
        raise ValidationError(
            "--size",
            list(size),
            f"H × W ≤ {memory // per_pixel} pixels here (e.g. {math.isqrt(memory // per_pixel)} square)",
            source=_SRC,
            hint=f"the render needs about {per_pixel / 1e3:.3g} kB per pixel at {n_wl} wavelengths: "
            f"{h * w * per_pixel / 1e9:.3g} GB, over this machine's {memory / 1e9:.3g} GB of memory",
        )


def run(args) -> int:
    """Run ``skinoptics render``; returns the exit status (0 ok, 2 bad input)."""
    paths = {
        "output": Path(args.output),
        "linear": Path(args.linear) if args.linear else None,
        "maps": Path(args.maps) if args.maps else None,
    }
    try:
        if len(args.size) not in (1, 2):
            raise ValidationError("--size", args.size, "N or H W [pixels]", source=_SRC)
        size = tuple(args.size) if len(args.size) == 2 else (args.size[0], args.size[0])
        _check_render_memory(size, args.wavelengths)
        _check_outputs(paths, args.force)
        result, maps = render_lesion_image(
            args.phantom,
            lesion_type=args.lesion_type,
            shape=args.shape,
            radius_mm=args.radius_mm,
            semi_axes_mm=args.semi_axes_mm,
            angle_deg=args.angle_deg,
            irregularity=args.irregularity,
            seed=args.seed,
            depth_mm=args.depth_mm,
            thickness_mm=args.thickness_mm,
            pixels=size,
            pixel_pitch_mm=args.pitch_mm,
            field_of_view_mm=args.fov_mm,
            working_distance_mm=args.working_distance_mm,
            method=args.solver,
            sensitivities=args.camera,
            illuminant=args.illuminant,
            colour_correction=not args.no_colour_correction,
            polarised=args.polarised,
            contact_plate=args.contact_plate,
            exposure=args.exposure,
            blur_sigma_mm=args.blur_sigma_mm,
            lateral=not args.no_lateral,
            halo=not args.no_halo,
            wavelengths=args.wavelengths,
            response=args.response,
            noise=args.noise,
            noise_seed=args.noise_seed,
            quadrature=args.quadrature,
            microstructure=not (args.no_microstructure or args.clean),
            device_artefacts=not (args.no_device or args.clean),
            depolarisation=not (args.no_depolarisation or args.clean),
        )
        written = _write_all(paths, result, maps)
    except (SkinOpticsError, OSError) as exc:
        print(f"skinoptics: error: {exc}", file=sys.stderr)
        return 2
    st = result.stats
    depth = float(maps["lesion_depth_mm"])
    where = f"at depth {depth:.4g} mm" if np.isfinite(depth) else f"({maps['lesion_type']})"
    solved = st["with_lesion"]["columns_solved"] if "with_lesion" in st else st.get("columns_solved", "?")
    print(
        f"rendered {maps['shape']} lesion of {maps['phantom']} {where}: "
        f"{size[0]}x{size[1]} px, pitch {float(maps['pixel_pitch_mm']):.4g} mm/px, "
        f"{st['wavelengths_solved']}/{st['wavelengths']} wavelengths, {solved} columns solved"
    )
    for f in written:
        print(f"wrote {f}")
    return 0


def main(argv=None) -> int:  # pragma: no cover - convenience for `python -m skinoptics.experiments.lesion_image`
    parser = argparse.ArgumentParser(prog="skinoptics")
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["render", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
