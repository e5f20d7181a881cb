"""Image-level validation: analytic dermoscopy images of a finite lesion against Monte Carlo images.

The 1-D check in :mod:`skinoptics.experiments.validate` tests the solvers column by column. This one tests what a
user sees: the whole image pipeline. It compares the per-column solve, the lateral spread of a buried lesion
(:mod:`skinoptics.imaging.lateral`) and the camera with the Monte Carlo reflectance image of a *finite* cylindrical
lesion under wide-field illumination, seen by the same camera.

For each lesion depth it reports, in CIEDE2000 under D65 (linear sRGB from the colour-corrected camera → CIELAB with
colour-science):

- ``de_lesion``: ΔE00 between the mean colours of the lesion core (r < 0.7 R), analytic vs MC;
- ``de_skin``: the same for the skin ring (r > 1.5 R);
- ``de_pixel_mean`` / ``de_pixel_p95``: per-pixel ΔE00 over the lesion (r < R), which includes the MC's own
  noise. ``de_pixel_mc_noise`` is the per-pixel ΔE00 between two independent MC halves divided by √2, the noise
  floor of that statistic;
- ``contrast_analytic`` / ``contrast_mc``: the luminance contrast 1 − Y_lesion/Y_skin.

Both sides use cross-polarised dermoscopy with an ideal analyser (specular removed), so only diffuse light is
compared. The MC illuminates a footprint 4 mm wider than the field of view so that the image is not darkened at its
edges by missing lateral light.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .. import solvers
from ..errors import ValidationError

__all__ = ["run_image_validation", "ImageValidationConfig"]


@dataclass
class ImageValidationConfig:
    """Grid of the image validation (lengths in mm, wavelengths in nm)."""

    model: str = "vct-derma-model2"
    depths_mm: tuple[float, ...] = (0.0258, 0.1458, 0.2858)
    wavelengths_nm: tuple[float, ...] = tuple(float(x) for x in np.linspace(400, 700, 8))
    field_of_view_mm: float = 6.0
    pixels: int = 24
    lesion_radius_mm: float = 1.5
    photons: int = 100_000
    #: The image solvers of the registry, the default one first.
    methods: tuple[str, ...] = (solvers.DEFAULT_IMAGE_SOLVER,) + tuple(
        s for s in solvers.image_solvers() if s != solvers.DEFAULT_IMAGE_SOLVER
    )
    seed: int = 0

    @classmethod
    def from_reference(cls, stored: dict, **changes) -> "ImageValidationConfig":
        """The grid a cached Monte Carlo reference was made on (its ``key``: model, wavelengths [nm], field [mm],
        pixels, lesion radius [mm], photons, seed; its depths [mm]), with ``changes`` (e.g. ``methods``)."""
        key = stored["key"]
        return cls(
            model=key["model"],
            depths_mm=tuple(sorted(stored["images"])),
            wavelengths_nm=tuple(key["wl"]),
            field_of_view_mm=key["fov"],
            pixels=key["px"],
            lesion_radius_mm=key["r"],
            photons=key["photons"],
            seed=key["seed"],
            **changes,
        )

    def validate(self) -> "ImageValidationConfig":
        src = "ImageValidationConfig"
        if not (0 < self.lesion_radius_mm < self.field_of_view_mm / 2):
            raise ValidationError(
                "lesion_radius_mm", self.lesion_radius_mm, f"(0, {self.field_of_view_mm / 2:g}) mm", source=src
            )
        if self.photons < 1000:
            raise ValidationError("photons", self.photons, "≥ 1000", source=src)
        if len(self.wavelengths_nm) < 3:
            raise ValidationError("wavelengths_nm", self.wavelengths_nm, "at least 3 wavelengths", source=src)
        return self


def run_image_validation(
    config: ImageValidationConfig | None = None,
    *,
    out_dir=None,
    progress: bool = True,
    verbose: bool = True,
    mc_cache=None,
) -> dict:
    """Render the validation lesion analytically and by Monte Carlo and compare the images.

    ``mc_cache``: optional path of a ``.pt`` file holding the MC images of this exact configuration; it is read when
    it matches and written otherwise, so analytic variants can be compared against one (slow) MC run.

    Returns
    -------
    dict
        ``rows`` (one per depth and method), ``mc_seconds``, ``analytic_seconds`` per method, and the files written.
    """
    from ..imaging import CameraGeometry, Dermatoscope, disk_mask
    from ..imaging.colour import (
        delta_e2000_array,
        delta_e2000_linear_srgb,
        linear_srgb_to_lab_array,
        relative_luminance,
    )
    from ..montecarlo import ImageGrid, simulate
    from ..montecarlo.inclusion import lesion_cylinder
    from ..montecarlo.reference import load_mc_reference, save_mc_reference
    from ..tissue import load_phantom
    from .bench.config import MC_DEVICE
    from .sweep import SWEEP_LESION_TYPE

    cfg = (config or ImageValidationConfig()).validate()
    model = load_phantom(cfg.model)
    wl = torch.tensor(cfg.wavelengths_nm, dtype=torch.float64)
    base = Dermatoscope.from_device(
        MC_DEVICE,
        wavelengths=wl,
        geometry=CameraGeometry(cfg.field_of_view_mm, (cfg.pixels, cfg.pixels)),
        band_tolerance=0.0,
    )
    cam = base.camera
    pitch = cam.pixel_pitch_mm
    n = cfg.pixels
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot((xx + 0.5 - n / 2) * pitch, (yy + 0.5 - n / 2) * pitch)
    core, inside, skin = r < 0.7 * cfg.lesion_radius_mm, r < cfg.lesion_radius_mm, r > 1.5 * cfg.lesion_radius_mm
    mask = disk_mask((n, n), pitch, cfg.lesion_radius_mm)[:, 0]
    bg = model.optical_properties(wl)
    rows, analytic_seconds, mc_seconds = [], {m: 0.0 for m in cfg.methods}, 0.0
    key = dict(
        model=cfg.model,
        wl=list(cfg.wavelengths_nm),
        fov=cfg.field_of_view_mm,
        px=n,
        r=cfg.lesion_radius_mm,
        photons=cfg.photons,
        seed=cfg.seed,
    )
    cache = {}
    if mc_cache is not None and Path(mc_cache).is_file():
        stored = load_mc_reference(mc_cache)
        if stored["key"] == key:
            cache = stored["images"]
    for i, depth in enumerate(cfg.depths_mm):
        cyl = lesion_cylinder(model, SWEEP_LESION_TYPE, wl, cfg.lesion_radius_mm, depth_mm=depth)
        halves = cache.get(depth)
        if halves is None:
            halves = []
            for h in range(2):
                res = simulate(
                    bg,
                    cfg.photons // 2,
                    seed=cfg.seed + 2 * i + h,
                    source="wide",
                    inclusion=cyl,
                    image=ImageGrid(cfg.field_of_view_mm, n),
                    footprint_mm=cfg.field_of_view_mm + 4.0,
                    progress=progress,
                )
                mc_seconds += res.elapsed_s
                halves.append(res.image.reshape(1, len(wl), n, n))
            cache[depth] = halves
            if mc_cache is not None:
                save_mc_reference(mc_cache, key, cache)
        mc_refl = 0.5 * (halves[0] + halves[1])
        mc_lin = cam.linear(mc_refl.clamp_min(0))[0].permute(1, 2, 0).numpy()
        half_lin = [cam.linear(h.clamp_min(0))[0].permute(1, 2, 0).numpy() for h in halves]
        mc_lab = linear_srgb_to_lab_array(mc_lin)
        noise = delta_e2000_linear_srgb(half_lin[0], half_lin[1])[inside] / math.sqrt(2.0)
        for method in cfg.methods:
            for lateral in (True, False):
                t0 = time.perf_counter()
                out = base.with_options(method=method, lateral=lateral).render(
                    model, {"lesion_mask": mask}, lesion_depth_mm=depth
                )
                if lateral:
                    analytic_seconds[method] += time.perf_counter() - t0
                lin = out.linear[0].permute(1, 2, 0).numpy()
                lab = linear_srgb_to_lab_array(lin)
                per_pixel = delta_e2000_array(lab, mc_lab)[inside]
                row = dict(
                    depth_um=round(depth * 1000, 3),
                    method=method,
                    lateral=lateral,
                    de_lesion=float(delta_e2000_linear_srgb(lin[core].mean(0), mc_lin[core].mean(0))),
                    de_skin=float(delta_e2000_linear_srgb(lin[skin].mean(0), mc_lin[skin].mean(0))),
                    de_pixel_mean=float(per_pixel.mean()),
                    de_pixel_p95=float(np.percentile(per_pixel, 95)),
                    de_pixel_mc_noise=float(noise.mean()),
                    contrast_analytic=float(
                        1 - relative_luminance(lin[core].mean(0)) / relative_luminance(lin[skin].mean(0))
                    ),
                    contrast_mc=float(
                        1 - relative_luminance(mc_lin[core].mean(0)) / relative_luminance(mc_lin[skin].mean(0))
                    ),
                )
                rows.append(row)
    result = dict(rows=rows, mc_seconds=mc_seconds, analytic_seconds=analytic_seconds, config=cfg, files=[])
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "validate_images.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        (out / "validate_images.md").write_text(format_validation_table(rows) + "\n")
        result["files"] = [str(out / "validate_images.csv"), str(out / "validate_images.md")]
    if verbose:
        print(format_validation_table(rows))
        print(f"MC {mc_seconds:.1f} s; analytic " + ", ".join(f"{m} {s:.2f} s" for m, s in analytic_seconds.items()))
    return result


def format_validation_table(rows: list[dict]) -> str:
    """Markdown table of :func:`run_image_validation` rows."""
    head = (
        "| depth [µm] | method | lateral spread | ΔE00 lesion mean | ΔE00 skin mean | ΔE00 per pixel mean | p95 | "
        "MC noise floor | contrast analytic | contrast MC |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        lines.append(
            f"| {r['depth_um']:.1f} | {r['method']} | {'on' if r['lateral'] else 'off'} | {r['de_lesion']:.2f} | "
            f"{r['de_skin']:.2f} | {r['de_pixel_mean']:.2f} | {r['de_pixel_p95']:.2f} | "
            f"{r['de_pixel_mc_noise']:.2f} | {r['contrast_analytic']:.3f} | {r['contrast_mc']:.3f} |"
        )
    return "\n".join(lines)
