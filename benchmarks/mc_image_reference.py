"""The image-level Monte Carlo references of issue 14, with provenance: ``skinoptics/data/mc_images_ref_v2.pt`` (the
validation scene in air) and the cases ``mc_images_ref_<case>.pt`` (immersion, contact plate, library lesions).

The air reference is what ``skinoptics bench`` (its default ``MC_REF``) and ``benchmarks/validate_images.py
--reference`` score against (same ``key``/``images`` format as ``run_image_validation``'s MC cache, plus
``provenance``); it replaced the 2e5-photon ``mc_images_ref.pt``. The cases
(:data:`skinoptics.experiments.mc_cases.CASES`, definitions and the conversions of the contact-plate image in that
module's notes) are scored by ``--score`` (and ``tests/test_mc_reference_cases.py``).

Usage (the recorded references, numba kernel, one core each)::

    OMP_NUM_THREADS=1 python benchmarks/mc_image_reference.py --photons 2400000 --parts 8            # ~14 min
    OMP_NUM_THREADS=1 python benchmarks/mc_image_reference.py --case immersion --photons 3200000 --parts 8
    OMP_NUM_THREADS=1 python benchmarks/mc_image_reference.py --case contact-plate --photons 3200000 --parts 8
    OMP_NUM_THREADS=1 python benchmarks/mc_image_reference.py --case junctional --photons 2400000 --parts 8
    OMP_NUM_THREADS=1 python benchmarks/mc_image_reference.py --case blue-nevus --photons 2400000 --parts 8
    python benchmarks/mc_image_reference.py --score        # the fast path against every case file (no MC run)

The scene is the one of ``skinoptics validate --images`` and ``skinoptics bench``: a 6 mm field of 24² pixels,
8 wavelengths 400-700 nm, wide-field collimated illumination over a footprint ``margin_mm`` (4 mm; contact plate
8 mm) wider than the field, a cylindrical lesion of radius 1.5 mm on the field centre. ``table2``: VCT-Derma
Model 2 with the validation lesion (1 mm thick) with its top at each depth of ``REF_DEPTHS_MM``; the other cases
as :data:`~skinoptics.experiments.mc_cases.CASES` defines them. Each depth is traced in ``--parts`` independent
runs (seeds ``seed + 100·i_depth + part``, ``seed`` the case's seed base); the file keeps two halves per depth (the
sums of the even and the odd parts), as the bench reads them.

Variance reduction: the launch position is importance-sampled (``simulate(focus_mm=fov, focus_fraction=0.8)``):
80 % of the photons start inside the field of view, weighted by uniform/mixture density, so every pixel stays
unbiased and the field gets 2.4× the photon density of a uniform launch at the same cost.

Noise stated in the file (``provenance["noise"]``, per depth), in CIEDE2000 through the bench's camera:

- ``core_de00``: the noise of the lesion-core (r < 0.7 R) mean colour of the full run, from the scatter of the
  parts: sqrt(Σ_k ΔE00(part_k, mean)² / (P (P − 1)));
- ``core_de00_bench``: what ``skinoptics bench`` reports as the MC noise of the lesion-core colour: ΔE00
  between the two halves / √2, i.e. the noise of one half (√2 × the noise of the full run, from a single pair);
- ``pixel_de00_p95`` / ``pixel_de00_median``: the per-pixel noise floor over the lesion (r < R): ΔE00 between the
  two halves / 2 (the noise of their mean), p95 and median;
- the same for the skin ring (r > 1.5 R).

``--score`` writes ``benchmarks/mc_reference_cases.json`` and ``.md``: per case and depth the ΔE00 of the
lesion-core and skin-ring mean colours and the per-pixel p95 over the lesion, for the fast path (the bench's
recommendation), plain ``km`` (comparison) and the ``adding-table`` fast mode where registered, next to the
reference's stated noise.

The file is written after every depth (temp file, then rename), so an interrupted run leaves the depths it
finished; ``provenance["complete"]`` says whether all depths are there.
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from skinoptics.experiments.bench import SPECTRAL_RANGE_NM, machine_info
from skinoptics.experiments.mc_cases import (
    CASES,
    FAST_PATH,
    CaseScene,
    case_model,
    mc_stack,
    plate_terms,
    reference_path,
)
from skinoptics.imaging import Camera, CameraGeometry
from skinoptics.montecarlo import Cylinder, ImageGrid, simulate
from skinoptics.montecarlo.reference import save_mc_reference
from skinoptics.solvers import image_solvers

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "skinoptics" / "data" / "mc_images_ref_v2.pt"
WAVELENGTHS = tuple(float(x) for x in np.linspace(400, 700, 8))
FOV_MM, PIXELS = 6.0, 24


def reference_camera(key: dict) -> Camera:
    """The camera the bench scores the reference with (linear, colour-corrected, projected quadrature)."""
    wl = torch.tensor(key["wl"], dtype=torch.float64)
    return Camera(
        wl,
        response="linear",
        colour_correction=True,
        quadrature="projected",
        spectral_range_nm=SPECTRAL_RANGE_NM,
        geometry=CameraGeometry(key["fov"], (key["px"],) * 2),
    )


def _lab(lin: np.ndarray) -> np.ndarray:
    """(…, 3) linear sRGB → CIELAB (D65), with colour-science."""
    import colour

    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(colour.cctf_encoding(np.clip(lin, 0, None), function="sRGB")))


def linear_rgb(cam: Camera, refl: torch.Tensor) -> np.ndarray:
    """(1, L, H, W) reflectance → (H, W, 3) linear sRGB through ``cam``."""
    return cam.linear(refl.clamp_min(0))[0].permute(1, 2, 0).numpy()


def region_masks(key: dict):
    """Lesion core (r < 0.7 R), lesion (r < R) and skin ring (r > 1.5 R) pixel masks, (H, W) booleans."""
    n, pitch = key["px"], key["fov"] / key["px"]
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot((xx + 0.5 - n / 2) * pitch, (yy + 0.5 - n / 2) * pitch)
    return r < 0.7 * key["r"], r < key["r"], r > 1.5 * key["r"]


def noise_stats(key, parts: list[torch.Tensor], halves: list[torch.Tensor]) -> dict:
    """Noise of the reference at one depth (module docstring), ΔE00."""
    import colour

    cam = reference_camera(key)
    core, inside, skin = region_masks(key)
    full = sum(parts) / len(parts)
    P = len(parts)
    de = lambda a, b: np.asarray(colour.delta_E(a, b, method="CIE 2000"))  # noqa: E731
    out = {}
    lin_full, lin_parts = linear_rgb(cam, full), [linear_rgb(cam, p) for p in parts]
    for name, m in (("core", core), ("skin", skin)):
        ref = _lab(lin_full[m].mean(0))
        d2 = sum(float(de(_lab(lp[m].mean(0)), ref)) ** 2 for lp in lin_parts)
        out[f"{name}_de00"] = math.sqrt(d2 / (P * (P - 1)))
        # the bench's statistic: ΔE00 between the two halves' mean colours / √2 (noise of one half)
        out[f"{name}_de00_bench"] = float(
            de(_lab(linear_rgb(cam, halves[0])[m].mean(0)), _lab(linear_rgb(cam, halves[1])[m].mean(0)))
        ) / math.sqrt(2.0)
    per_px = de(_lab(linear_rgb(cam, halves[0])), _lab(linear_rgb(cam, halves[1]))) / 2.0
    for name, m in (("pixel", inside), ("skin_pixel", skin)):
        out[f"{name}_de00_p95"] = float(np.percentile(per_px[m], 95))
        out[f"{name}_de00_median"] = float(np.median(per_px[m]))
    return out


SCORE_OUT = ROOT / "benchmarks" / "mc_reference_cases"
#: Configurations scored by ``--score``: the fast path (the bench's recommendation) and plain km (comparison only).
SCORED = {"fast path (km-calibrated, c12, float32, skip all)": FAST_PATH, "km (comparison)": ("km",) + FAST_PATH[1:]}
if "adding-table" in image_solvers():  # the tabulated adding-doubling fast mode, where registered
    SCORED["adding-table (c12, float32, skip all)"] = ("adding-table",) + FAST_PATH[1:]


def score(out_stem: Path = SCORE_OUT) -> int:
    """Score the fast path against every case file present (module notes); write ``<out_stem>.json`` and ``.md``."""
    import json

    rows = []
    for name, case in CASES.items():
        if name == "table2" or not reference_path(case).is_file():
            continue
        scene = CaseScene(case=case)
        prov = scene.provenance
        scored = [(label, cfg, False) for label, cfg in SCORED.items()]
        if case.lesion_type is not None:  # the lesion library's own path (compose_lesion: no lateral spread)
            scored.append(("fast path via compose_lesion (no lateral spread)", FAST_PATH, True))
        for label, cfg, composed in scored:
            for d, e in scene.errors(*cfg, composed=composed).items():
                n = e["noise"]
                rows.append(
                    dict(
                        case=name,
                        geometry=case.geometry,
                        host=case.host,
                        lesion=case.lesion_type or "VCT-Derma Table 2",
                        depth_um=round(d * 1000, 1),
                        config=label,
                        core_de00=e["core"],
                        skin_de00=e["skin"],
                        pixel_p95_de00=e["pixel_p95"],
                        pixel_median_de00=e["pixel_median"],
                        mc_core_noise=n["core_de00"],
                        mc_skin_noise=n["skin_de00"],
                        mc_pixel_noise_p95=n["pixel_de00_p95"],
                        mc_pixel_noise_median=n["pixel_de00_median"],
                        photons=prov["photons_per_depth"],
                    )
                )
    if not rows:
        print("no case reference files found", file=sys.stderr)
        return 1
    tmp = out_stem.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(dict(rows=rows), indent=1) + "\n")
    tmp.replace(out_stem.with_suffix(".json"))
    lines = [
        "# The fast path against the MC reference cases (issue 14)",
        "",
        "ΔE00 of the lesion-core (r < 0.7 R) and skin-ring (r > 1.5 R) mean colours and the per-pixel p95 over the "
        "lesion; `noise`: the reference's own (core / skin mean colour; per-pixel p95). Made by "
        "`python benchmarks/mc_image_reference.py --score`.",
        "",
        "| case | depth µm | configuration | core | skin | pixel p95 | noise core / skin / pixel p95 | photons |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['depth_um']:.1f} | {r['config']} | {r['core_de00']:.2f} | {r['skin_de00']:.2f} | "
            f"{r['pixel_p95_de00']:.2f} | {r['mc_core_noise']:.2f} / {r['mc_skin_noise']:.2f} / "
            f"{r['mc_pixel_noise_p95']:.2f} | {r['photons']:.1e} |"
        )
    tmp = out_stem.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(out_stem.with_suffix(".md"))
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--score", action="store_true", help="score the fast path against the case files (no MC run)")
    ap.add_argument(
        "--case",
        default="table2",
        choices=sorted(CASES),
        help="reference case (skinoptics.experiments.mc_cases.CASES); table2: the air validation scene",
    )
    ap.add_argument("--photons", type=int, default=2_400_000, help="photons per depth (all parts)")
    ap.add_argument("--parts", type=int, default=8, help="independent runs per depth (even, ≥ 4)")
    ap.add_argument("--seed", type=int, default=None, help="seed base (default: the case's)")
    ap.add_argument("--out", default=None, help="output file (default: the case's file in skinoptics/data)")
    args = ap.parse_args(argv)
    if args.score:
        torch.set_num_threads(1)
        return score()
    if args.parts < 4 or args.parts % 2:
        ap.error("--parts must be even and ≥ 4")
    torch.set_num_threads(1)
    case = CASES[args.case]
    seed = case.seed if args.seed is None else args.seed
    out = Path(args.out) if args.out else (OUT if case.name == "table2" else reference_path(case))
    command = (
        "OMP_NUM_THREADS=1 python benchmarks/mc_image_reference.py "
        + ("" if case.name == "table2" else f"--case {case.name} ")
        + f"--photons {args.photons} --parts {args.parts} --seed {seed}"
    )
    model, depths = case_model(case)
    wl = torch.tensor(WAVELENGTHS, dtype=torch.float64)
    bg, surface_mm = mc_stack(case, model, wl)
    les = model.lesion_properties(wl)
    ballistic, white = plate_terms(case, bg.n[:, 2] if case.geometry == "contact-plate" else bg.n[:, 0])
    key = dict(
        model=case.host,
        wl=list(WAVELENGTHS),
        fov=FOV_MM,
        px=PIXELS,
        r=case.radius_mm,
        photons=args.photons,
        seed=seed,
    )
    if case.name != "table2":
        key.update(case=case.name, case_definition=case.as_dict(), geometry=case.geometry)
    footprint = FOV_MM + case.margin_mm
    per_part = args.photons // args.parts
    images, seeds, noise, cpu_s, backend = {}, {}, {}, {}, None
    for i, depth in enumerate(depths):
        cyl = Cylinder.from_properties(les, case.radius_mm, surface_mm + depth)  # the lesion's own thickness
        parts, seeds[depth] = [], [seed + 100 * i + k for k in range(args.parts)]
        c0 = time.process_time()
        for s in seeds[depth]:
            res = simulate(
                bg,
                per_part,
                seed=s,
                source="wide",
                inclusion=cyl,
                image=ImageGrid(FOV_MM, PIXELS),
                footprint_mm=footprint,
                focus_mm=FOV_MM,
                focus_fraction=case.focus_fraction,
                progress=False,
            )
            backend = res.extra["backend"]
            img = (res.image - ballistic[:, None, None]) / white[:, None, None]  # contact plate: module notes
            parts.append(img.reshape(1, len(wl), PIXELS, PIXELS))
        cpu_s[depth] = time.process_time() - c0
        halves = [sum(parts[0::2]) / (args.parts // 2), sum(parts[1::2]) / (args.parts // 2)]
        images[depth] = halves
        noise[depth] = noise_stats(key, parts, halves)
        print(f"depth {depth * 1000:.1f} µm: {cpu_s[depth]:.0f} s CPU, noise {noise[depth]}", flush=True)
        prov = dict(
            command=command,
            photons_per_depth=per_part * args.parts,
            parts=args.parts,
            photons_per_part=per_part,
            seeds=seeds,
            backend=backend,
            variance_reduction=f"launch importance sampling: focus_mm={FOV_MM}, "
            f"focus_fraction={case.focus_fraction}, footprint {footprint} mm",
            source="wide",
            footprint_mm=footprint,
            noise=noise,
            cpu_seconds=cpu_s,
            depths_done=list(images),
            complete=len(images) == len(depths),
            machine={k: str(v) if not isinstance(v, (int, float)) else v for k, v in machine_info(1).items()},
            load_avg_1min=os.getloadavg()[0],
            date_utc=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
        )
        if case.name != "table2":
            prov.update(
                geometry=case.geometry,
                simplification=case.simplification,
                lesion_top_mm=list(depths),
                lesion_thickness_mm=model.lesion.thickness_mm,
                image_conversion=(
                    "(MC image − ballistic) / white per wavelength (contact plate: ballistic plate/skin-surface "
                    "reflections removed, white = 1 − R_p); identity otherwise"
                ),
                ballistic=ballistic.tolist(),
                white=white.tolist(),
            )
        save_mc_reference(out, key, images, prov)
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
