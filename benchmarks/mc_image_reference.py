"""The image-level Monte Carlo reference ``skinoptics/data/mc_images_ref_v2.pt`` (issue 14), with provenance.

The reference ``skinoptics bench`` (its default ``MC_REF``) and ``benchmarks/validate_images.py --reference`` score
against (same ``key``/``images`` format as ``run_image_validation``'s MC cache, plus ``provenance``); it replaced the
2e5-photon ``mc_images_ref.pt``.

Usage (the recorded reference: about 14 min of one core with the numba kernel)::

    OMP_NUM_THREADS=1 python benchmarks/mc_image_reference.py --photons 2400000 --parts 8

The scene is the one of ``skinoptics validate --images`` and ``skinoptics bench``: VCT-Derma Model 2, the
validation lesion (radius 1.5 mm, 1 mm thick) with its top at each depth of ``REF_DEPTHS_MM``, a 6 mm field of
24² pixels, 8 wavelengths 400-700 nm, wide-field collimated illumination over a footprint 4 mm wider than the
field. Each depth is traced in ``--parts`` independent runs (seeds ``seed + 100·i_depth + part``); the file keeps
two halves per depth (the sums of the even and the odd parts), as the bench reads them.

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

from skinoptics.experiments.bench import REF_DEPTHS_MM, SPECTRAL_RANGE_NM, machine_info
from skinoptics.imaging import Camera, CameraGeometry
from skinoptics.montecarlo import Cylinder, ImageGrid, simulate
from skinoptics.tissue import load_phantom

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "skinoptics" / "data" / "mc_images_ref_v2.pt"
WAVELENGTHS = tuple(float(x) for x in np.linspace(400, 700, 8))
FOV_MM, PIXELS, RADIUS_MM, MARGIN_MM = 6.0, 24, 1.5, 4.0
FOCUS_FRACTION = 0.8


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photons", type=int, default=2_400_000, help="photons per depth (all parts)")
    ap.add_argument("--parts", type=int, default=8, help="independent runs per depth (even, ≥ 4)")
    ap.add_argument("--seed", type=int, default=1400)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    if args.parts < 4 or args.parts % 2:
        ap.error("--parts must be even and ≥ 4")
    torch.set_num_threads(1)
    out = Path(args.out)
    command = (
        f"OMP_NUM_THREADS=1 python benchmarks/mc_image_reference.py --photons {args.photons} "
        f"--parts {args.parts} --seed {args.seed}"
    )
    model = load_phantom("vct-derma-model2")
    wl = torch.tensor(WAVELENGTHS, dtype=torch.float64)
    bg, les = model.optical_properties(wl), model.lesion_properties(wl)
    key = dict(
        model="vct-derma-model2",
        wl=list(WAVELENGTHS),
        fov=FOV_MM,
        px=PIXELS,
        r=RADIUS_MM,
        photons=args.photons,
        seed=args.seed,
    )
    per_part = args.photons // args.parts
    images, seeds, noise, cpu_s, backend = {}, {}, {}, {}, None
    for i, depth in enumerate(REF_DEPTHS_MM):
        cyl = Cylinder(
            radius_mm=RADIUS_MM,
            top_mm=depth,
            thickness_mm=model.lesion.thickness_mm,
            mua=les.mua[:, 0],
            mus=les.mus[:, 0],
            g=les.g[:, 0],
            n=les.n[:, 0],
        )
        parts, seeds[depth] = [], [args.seed + 100 * i + k for k in range(args.parts)]
        c0 = time.process_time()
        for s in seeds[depth]:
            res = simulate(
                bg,
                per_part,
                seed=s,
                source="wide",
                inclusion=cyl,
                image=ImageGrid(FOV_MM, PIXELS),
                footprint_mm=FOV_MM + MARGIN_MM,
                focus_mm=FOV_MM,
                focus_fraction=FOCUS_FRACTION,
                progress=False,
            )
            backend = res.extra["backend"]
            parts.append(res.image.reshape(1, len(wl), PIXELS, PIXELS))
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
            f"focus_fraction={FOCUS_FRACTION}, footprint {FOV_MM + MARGIN_MM} mm",
            source="wide",
            footprint_mm=FOV_MM + MARGIN_MM,
            noise=noise,
            cpu_seconds=cpu_s,
            depths_done=list(images),
            complete=len(images) == len(REF_DEPTHS_MM),
            machine={k: str(v) if not isinstance(v, (int, float)) else v for k, v in machine_info(1).items()},
            load_avg_1min=os.getloadavg()[0],
            date_utc=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
        )
        tmp = out.with_suffix(".tmp")
        torch.save(dict(key=key, images=images, provenance=prov), tmp)
        tmp.replace(out)
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
