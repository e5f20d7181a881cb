"""Radial profile across the lesion edge: the analytic image path with and without the side-wall (halo) term of
:mod:`skinoptics.imaging.lateral` against the converged Monte Carlo reference (issue 14, item 2).

Run (the recorded run, about 1 min on the 2-core machine, one thread; no MC is run, the reference file is only
read)::

    python benchmarks/rim_profile.py          # or: python tools/regenerate.py --only rim-profile

Writes ``docs/rim_profile.md`` (tables), ``docs/rim_profile.csv`` (every bin) and ``docs/rim_profile.png``.

Scene: the one of ``skinoptics bench`` / ``benchmarks/validate_images.py --reference``: VCT-Derma Model 2, the
Table 2 lesion (cylinder radius 1.5 mm, 1 mm thick, top at 25.8/85.8/145.8/285.8 µm), 6 mm field, 24² pixels,
cross-polarised (diffuse only). Two comparisons:

1. **Radial profile** of the spectral diffuse reflectance Rd at the reference's 8 wavelengths, in annuli 0.25 mm
   wide (by pixel centre). MC noise of an annulus mean: σ = √(Σ_pixels ((h₀ − h₁)/2)²)/N from the reference's two
   independent halves h₀, h₁ (the noise of their mean); the band is ±2σ. The *rim zone* is r ∈ [R − 0.5, R + 1.5]
   mm. Reported per depth and solver: the RMS and the largest |analytic − MC| over the rim zone's annuli and
   wavelengths, the fraction within ±2σ, and the same for the *rim shape*: each profile divided by its own mean
   beyond r > 3.25 mm (so the 1-D solver's absolute error of the skin Rd drops out and only the lateral model is
   compared).
2. **Colour**: lesion-core (r < 0.7 R) and surrounding-skin (r > 1.5 R) ΔE00 of the bench's default camera
   (``c12``: 12 camera-matched wavelengths, projected quadrature, skip rules on; float32, float64 for
   adding-doubling as the bench runs its reference solvers), as
   ``skinoptics bench`` computes them, with the halo term on and off, for ``km-calibrated`` (the default 1-D
   solver), ``adding-table`` (the fast mode with adding-doubling accuracy) and ``adding-doubling``. MC noise of the
   colours from the reference's provenance (8-part scatter).

It also times :func:`skinoptics.imaging.lateral.apply_lateral_spread` with and without the halo term on a
512² and a 1024² disc lesion (8 wavelengths, float64), and a whole default render at 256² and 1024² (medians of 3,
same run).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from skinoptics.experiments.bench import REF_DEPTHS_MM
from skinoptics.experiments.bench.config import MC_REF, REFERENCE_SOLVERS, skip_setting
from skinoptics.experiments.bench.scene import ErrorScene
from skinoptics.experiments.sweep import measure_lesion
from skinoptics.imaging import Camera, CameraGeometry, Dermatoscope, disk_mask
from skinoptics.imaging.colour import delta_e2000_linear_srgb
from skinoptics.imaging.lateral import apply_lateral_spread
from skinoptics.montecarlo.reference import load_mc_reference

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SOLVERS = ("km-calibrated", "adding-table", "adding-doubling")
BIN_MM = 0.25
PLOT_WL_NM = (486.0, 614.0, 700.0)
FAR_MM = 3.25  # the "own far field" of the rim-shape comparison: annuli beyond this radius
SUPERSAMPLE = 4  # analytic profile rendered on a 4× finer grid and averaged over each MC pixel


def radial_bins(n: int, pitch: float, width: float = BIN_MM):
    """Annulus index ``(H, W)`` of every pixel (by pixel-centre radius [mm]) and the annuli's mid radii [mm]."""
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot((xx + 0.5 - n / 2) * pitch, (yy + 0.5 - n / 2) * pitch)
    idx = np.floor(r / width).astype(int)
    return idx, (np.arange(idx.max() + 1) + 0.5) * width


def profile(img: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Annulus means ``(L, nbins)`` of an ``(L, H, W)`` image."""
    return np.stack([img[:, idx == b].mean(-1) for b in range(idx.max() + 1)], -1)


def profile_noise(h0: np.ndarray, h1: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """σ of the annulus means of (h0 + h1)/2 ``(L, nbins)``, from the two halves' per-pixel difference."""
    d2 = ((h0 - h1) / 2.0) ** 2
    return np.stack([np.sqrt(d2[:, idx == b].sum(-1)) / (idx == b).sum() for b in range(idx.max() + 1)], -1)


def render_reflectance(model, wl, n, fov, radius, depth, solver, halo, supersample=1):
    """Diffuse reflectance ``(L, n, n)`` at the reference's wavelengths (no band rule), rendered on an
    ``n·supersample`` grid and averaged over each MC pixel (the MC tallies exits over the pixel's area; on the
    native grid a pixel the edge crosses is a whole partial-volume lesion column instead)."""
    m = n * supersample
    cam = Camera(wl, response="linear", geometry=CameraGeometry(fov, (m, m)))
    mask = disk_mask((m, m), fov / m, radius)[:, 0]
    scope = Dermatoscope(cam, method=solver, halo=halo, polarised=True, extinction_ratio=0.0, band_tolerance=0.0)
    a = scope.render(model, {"lesion_mask": mask}, lesion_depth_mm=depth).reflectance[0].numpy()
    return a.reshape(len(wl), n, supersample, n, supersample).mean((2, 4))


def render_colour(scene, depth, solver, halo):
    """Linear sRGB ``(H, W, 3)`` by the bench's default camera (c12, skip rules on; float32, but float64 for the
    reference solvers, as the bench runs them: adding-doubling is not float32-safe)."""
    skip, band = skip_setting("all")
    dtype = torch.float64 if solver in REFERENCE_SOLVERS else torch.float32
    scope = Dermatoscope(
        scene.camera("c12", dtype),
        method=solver,
        lateral=True,
        halo=halo,
        polarised=True,
        extinction_ratio=0.0,
        band_tolerance=band,
        skip=skip,
    )
    out = scope.render(scene.model, {"lesion_mask": scene.mask.to(dtype)}, lesion_depth_mm=depth)
    return out.linear.to(torch.float64)


def time_lateral(n: int, repeats: int = 3) -> dict:
    """Median seconds of apply_lateral_spread on an n² disc lesion (8 wavelengths, pitch 6 mm / n), halo off/on."""
    from skinoptics.tissue import load_phantom

    model = load_phantom("vct-derma-model2")
    wl = torch.linspace(400, 700, 8, dtype=torch.float64)
    bg_p, les_p = model.optical_properties(wl), model.lesion_properties(wl)
    pitch = 6.0 / n
    mask = disk_mask((n, n), pitch, 1.5)[:, 0]
    bg = torch.full((1, 8, n, n), 0.5, dtype=torch.float64)
    les = bg - 0.4 * (mask > 0)[:, None]
    out = {}
    for halo in (False, True):
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            apply_lateral_spread(les, bg, bg_p, 0.1458, pitch, lesion_mask=mask, lesion_props=les_p, halo=halo)
            ts.append(time.perf_counter() - t0)
        out[halo] = float(np.median(ts))
    return out


def time_render(n: int, repeats: int = 3) -> dict:
    """Median seconds of a whole ``Dermatoscope.render`` (the bench default: km-calibrated, c12, float32, skip
    rules on) of an n² disc-lesion scene (6 mm field, lesion at 145.8 µm), halo off/on."""
    from skinoptics.experiments.bench.config import bench_camera
    from skinoptics.tissue import load_phantom

    model = load_phantom("vct-derma-model2")
    cam = bench_camera("c12", torch.float32, 6.0, n, "cpu")
    mask = disk_mask((n, n), 6.0 / n, 1.5, dtype=torch.float32)[:, 0]
    skip, band = skip_setting("all")
    out = {}
    for halo in (False, True):
        scope = Dermatoscope(cam, method="km-calibrated", halo=halo, band_tolerance=band, skip=skip)
        scope.render(model, {"lesion_mask": mask}, lesion_depth_mm=0.1458)  # warm-up
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            scope.render(model, {"lesion_mask": mask}, lesion_depth_mm=0.1458)
            ts.append(time.perf_counter() - t0)
        out[halo] = float(np.median(ts))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=str(MC_REF), help="cached MC reference (read only)")
    ap.add_argument("--out", default=str(DOCS), help="output folder")
    ap.add_argument("--no-timing", action="store_true", help="skip the 512²/1024² timing")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    stored = load_mc_reference(args.reference)
    key, prov = stored["key"], stored.get("provenance", {})
    scene = ErrorScene(args.reference, REF_DEPTHS_MM)
    n, pitch, R = scene.n, scene.pitch, scene.radius
    wl = torch.tensor(key["wl"], dtype=torch.float64)
    idx, r_mid = radial_bins(n, pitch)
    rim = (r_mid >= R - 0.5) & (r_mid <= R + 1.5)
    far = r_mid > FAR_MM
    yy, xx = np.mgrid[0:n, 0:n]
    rr = np.hypot((xx + 0.5 - n / 2) * pitch, (yy + 0.5 - n / 2) * pitch)
    skin = rr > 1.5 * R
    variants = [(s, h) for s in SOLVERS for h in (False, True)]
    bins, rim_rows, colour_rows, profiles = [], [], [], {}
    for depth in scene.depths:
        h0, h1 = (h[0].numpy() for h in stored["images"][depth])
        mc = profile(0.5 * (h0 + h1), idx)
        sig = profile_noise(h0, h1, idx)
        mc_far = mc[:, far].mean(-1, keepdims=True)
        sig_shape = sig / mc_far  # the far-field mean's own noise is ≪ one annulus's (many pixels)
        profiles[depth] = dict(mc=mc, sig=sig)
        noise = prov.get("noise", {}).get(depth, {})
        for solver, halo in variants:
            native = profile(render_reflectance(scene.model, wl, n, scene.fov, R, depth, solver, halo), idx)
            a = profile(render_reflectance(scene.model, wl, n, scene.fov, R, depth, solver, halo, SUPERSAMPLE), idx)
            profiles[depth][(solver, halo)] = a
            diff = (a - mc)[:, rim]
            shape = (a / a[:, far].mean(-1, keepdims=True) - mc / mc_far)[:, rim]
            rim_rows.append(
                dict(
                    depth_um=round(depth * 1000, 1),
                    solver=solver,
                    halo=halo,
                    rim_rms_native=float(np.sqrt(((native - mc)[:, rim] ** 2).mean())),
                    rim_rms=float(np.sqrt((diff**2).mean())),
                    rim_max=float(np.abs(diff).max()),
                    rim_within_2sigma=float((np.abs(diff) <= 2 * sig[:, rim]).mean()),
                    shape_rms=float(np.sqrt((shape**2).mean())),
                    shape_max=float(np.abs(shape).max()),
                    shape_within_2sigma=float((np.abs(shape) <= 2 * sig_shape[:, rim]).mean()),
                    mc_sigma_median=float(np.median(sig[:, rim])),
                )
            )
            for li in range(len(wl)):
                for b in range(len(r_mid)):
                    bins.append(
                        dict(
                            depth_um=round(depth * 1000, 1),
                            wl_nm=round(float(wl[li]), 1),
                            r_mm=float(r_mid[b]),
                            solver=solver,
                            halo=halo,
                            rd_analytic=float(a[li, b]),
                            rd_analytic_native=float(native[li, b]),
                            rd_mc=float(mc[li, b]),
                            mc_sigma=float(sig[li, b]),
                        )
                    )
            lin_t = render_colour(scene, depth, solver, halo)
            lin = lin_t[0].permute(1, 2, 0).numpy()
            m = scene.mc[depth]["lin"]
            grey = (
                measure_lesion(lin_t, pitch, R)["mean_grey"]
                - measure_lesion(scene.mc[depth]["lin_t"], pitch, R)["mean_grey"]
            )
            colour_rows.append(
                dict(
                    depth_um=round(depth * 1000, 1),
                    solver=solver,
                    halo=halo,
                    de_core=float(delta_e2000_linear_srgb(lin[scene.core].mean(0), m[scene.core].mean(0))),
                    de_skin=float(delta_e2000_linear_srgb(lin[skin].mean(0), m[skin].mean(0))),
                    grey_err=float(grey),
                    mc_noise_core=float(noise.get("core_de00", float("nan"))),
                    mc_noise_skin=float(noise.get("skin_de00", float("nan"))),
                )
            )
        print(f"depth {depth * 1000:.1f} µm done", flush=True)
    timing = {} if args.no_timing else {f"lateral step, {s}²": time_lateral(s) for s in (512, 1024)}
    if not args.no_timing:
        timing.update({f"whole render, {s}²": time_render(s) for s in (256, 1024)})

    with open(out_dir / "rim_profile.csv.tmp", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(bins[0]))
        w.writeheader()
        w.writerows(bins)
    os.replace(out_dir / "rim_profile.csv.tmp", out_dir / "rim_profile.csv")
    figure(profiles, r_mid, wl, R, out_dir / "rim_profile.png")
    shown = Path(args.reference).resolve()
    shown = shown.relative_to(ROOT) if shown.is_relative_to(ROOT) else shown
    md = report(rim_rows, colour_rows, timing, shown, prov, r_mid, rim)
    (out_dir / "rim_profile.md.tmp").write_text(md)
    os.replace(out_dir / "rim_profile.md.tmp", out_dir / "rim_profile.md")
    print(md)
    return 0


def figure(profiles, r_mid, wl, R, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    depths = sorted(profiles)
    rows = [int(np.argmin(np.abs(wl.numpy() - w))) for w in PLOT_WL_NM]
    fig, axes = plt.subplots(len(rows), len(depths), figsize=(4.0 * len(depths), 3.1 * len(rows)), sharex=True)
    style = {
        ("adding-doubling", True): dict(color="C3", ls="-", label="adding-doubling + halo"),
        ("adding-doubling", False): dict(color="C3", ls=":", label="adding-doubling, no halo"),
        ("adding-table", True): dict(color="C2", ls="-", label="adding-table + halo"),
        ("adding-table", False): dict(color="C2", ls=":", label="adding-table, no halo"),
        ("km-calibrated", True): dict(color="C0", ls="-", label="km-calibrated + halo"),
        ("km-calibrated", False): dict(color="C0", ls=":", label="km-calibrated, no halo"),
    }
    for j, d in enumerate(depths):
        p = profiles[d]
        for i, li in enumerate(rows):
            ax = axes[i, j]
            mc, s = p["mc"][li], p["sig"][li]
            ax.fill_between(r_mid, mc - 2 * s, mc + 2 * s, color="0.6", alpha=0.5, lw=0, label="MC ±2σ")
            ax.plot(r_mid, mc, "k.", ms=5, label="MC reference")
            for k, st in style.items():
                ax.plot(r_mid, p[k][li], lw=1.4, **st)
            ax.axvline(R, color="0.4", lw=0.8, ls="--")
            ax.axvspan(R - 0.5, R + 1.5, color="goldenrod", alpha=0.08)
            ax.set_xlim(0, 4.25)
            if i == 0:
                ax.set_title(f"lesion top {d * 1000:.1f} µm")
            if j == 0:
                ax.set_ylabel(f"Rd at {float(wl[li]):.0f} nm")
            if i == len(rows) - 1:
                ax.set_xlabel("radius [mm] (edge at 1.5 mm; shaded: rim zone)")
    axes[0, 0].legend(fontsize=7, loc="lower right")
    fig.suptitle(
        "Diffuse reflectance across the lesion edge: analytic (with/without the side-wall halo term) vs the converged "
        "MC reference (2.4e6 photons/depth)",
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def report(rim_rows, colour_rows, timing, ref, prov, r_mid, rim) -> str:
    on = lambda h: "on" if h else "off"  # noqa: E731
    lines = [
        "# Lesion rim: radial profile and colour against the converged MC reference",
        "",
        "Generated by `python benchmarks/rim_profile.py` on "
        f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC "
        f"({platform.processor() or platform.machine()}, torch {torch.__version__}). Reference: `{ref}` "
        f"({prov.get('photons_per_depth', '?')} photons per depth, two independent halves; made by "
        f"`{prov.get('command', '?')}`). Figure: `docs/rim_profile.png`; every annulus: `docs/rim_profile.csv`.",
        "",
        "## Radial profile of Rd (8 wavelengths 400–700 nm, annuli 0.25 mm)",
        "",
        f"Rim zone: annuli with mid radius {r_mid[rim].min():.3f}–{r_mid[rim].max():.3f} mm (edge at 1.5 mm). "
        "σ: MC noise of an annulus mean (two halves). 'abs': analytic − MC Rd; 'shape': each profile divided by its "
        f"own mean beyond {FAR_MM} mm (the 1-D solver's skin-Rd error removed; the lateral model alone). The "
        f"analytic profiles are rendered on a {SUPERSAMPLE}× finer grid and averaged over each MC pixel (the MC "
        "tallies exits over the pixel area); 'native' is the 24² grid itself, where a pixel the edge crosses is a "
        "whole partial-volume lesion column (black for this lesion).",
        "",
        "| depth [µm] | 1-D solver | halo | abs RMS, native 24² | abs RMS | abs max | abs within ±2σ | shape RMS | "
        "shape max | shape within ±2σ | MC σ (median) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rim_rows:
        lines.append(
            f"| {r['depth_um']:.1f} | {r['solver']} | {on(r['halo'])} | {r['rim_rms_native']:.4f} | "
            f"{r['rim_rms']:.4f} | {r['rim_max']:.4f} | "
            f"{100 * r['rim_within_2sigma']:.0f} % | {r['shape_rms']:.4f} | {r['shape_max']:.4f} | "
            f"{100 * r['shape_within_2sigma']:.0f} % | {r['mc_sigma_median']:.4f} |"
        )
    lines += [
        "",
        "## Colour: lesion core (r < 0.7 R) and surrounding skin (r > 1.5 R), ΔE00, bench default camera (c12)",
        "",
        "Mean-grey error: the bench's statistic (analytic − MC mean grey of the ±1.25 R crop, which holds the rim).",
        "",
        "| depth [µm] | 1-D solver | halo | core ΔE00 | skin ΔE00 | mean-grey error [/255] | MC noise core | "
        "MC noise skin |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in colour_rows:
        lines.append(
            f"| {r['depth_um']:.1f} | {r['solver']} | {on(r['halo'])} | {r['de_core']:.2f} | {r['de_skin']:.2f} | "
            f"{r['grey_err']:+.2f} | "
            f"{r['mc_noise_core']:.2f} | {r['mc_noise_skin']:.2f} |"
        )
    if timing:
        lines += [
            "",
            "## Cost of the halo term (one thread, median of 3, same run)",
            "",
            "Lateral step: apply_lateral_spread on a disc lesion at 145.8 µm, 8 wavelengths, float64. Whole render: "
            "Dermatoscope.render of a disc-lesion scene in the bench's default configuration (km-calibrated, c12, "
            "float32, skip rules on).",
            "",
            "| what | halo off [s] | halo on [s] | ratio |",
            "|---|---|---|---|",
        ]
        for what, t in timing.items():
            lines.append(f"| {what} | {t[False]:.3f} | {t[True]:.3f} | {t[True] / t[False]:.2f}× |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
