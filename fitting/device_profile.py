"""Device profile calibrated on the PH² dev patches (issue 20): the camera's colour rendering and lens blur only.

What is fitted, and on what:

- **colour rendering** (:class:`skinoptics.imaging.device_artefacts.ColourProfile`): a 3 × 3 matrix on linear RGB
  (white-balance gains folded in) and a tone exponent, so that the distributions of the patch-mean L*, a*, b* of our
  renders match those of the 1,996 real patches (squared differences of the 10 … 90 % quantiles, each feature
  scaled by the real inter-quartile range; Adam, 150 steps);
- **lens blur** ``mtf_sigma_px``: the value of a grid (0, 0.5, 1 px) whose renders best match the real medians of
  mean |∇L*|, L* std and the two finest power bands (with the colour profile refitted at each value).

Nothing of the tissue is fitted: our renders are the ``skinoptics render`` defaults (micro-structure from cited
anatomy, ISSA-calibrated skin, library lesions), and the noise, mosaic, illumination and JPEG keep their cited
defaults. The patches are cut as in ``benchmarks/realism.py`` (inside each lesion's bounding box).

Usage: ``python fitting/device_profile.py [--cache FILE.pt]`` (the renders kept in FILE for a rerun; writes ``models/devices/ph2_profile.json``, the result file the
default device reads, and ``fitting/device_profile.md``; skips without ../shared). About 10 minutes on the 2-core
machine.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
OUT_JSON = REPO / "models" / "devices" / "ph2_profile.json"
OUT_MD = REPO / "fitting" / "device_profile.md"
SIGMAS = (0.0, 0.5, 1.0)
QUANTILES = torch.linspace(0.1, 0.9, 9, dtype=torch.float64)


def _patch_rgb(lin_images, where, artefacts, seed=0):
    """Demosaiced linear patches ``(N, 3, 32, 32)`` through steps 1-3 of ``artefacts`` (per image, seeded)."""
    rgb = [artefacts.sensor_rgb(im, torch.Generator().manual_seed(seed + k)) for k, im in enumerate(lin_images)]
    return torch.stack([rgb[k][0, :, i : i + 32, j : j + 32] for k, i, j in where])


def _lab_means(profile_fn, rgb):
    from skinoptics.imaging.colour import srgb_to_lab

    return srgb_to_lab(profile_fn(rgb).clamp(0, 1)).mean((-2, -1))  # (N, 3)


def fit_colour(rgb, real_lab_means, steps: int = 150):
    """Matrix (9) and tone (1) matching the quantiles of the patch-mean Lab; returns (ColourProfile, loss)."""
    from skinoptics.imaging.camera.sensor import srgb_encode
    from skinoptics.imaging.device_artefacts import ColourProfile

    real = torch.as_tensor(real_lab_means, dtype=torch.float64)
    rq = torch.quantile(real, QUANTILES, dim=0)  # (9, 3)
    iqr = torch.quantile(real, 0.75, 0) - torch.quantile(real, 0.25, 0)
    M = torch.eye(3, dtype=torch.float64).reshape(-1).clone().requires_grad_(True)
    log_tone = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([M, log_tone], lr=0.01)

    def render(x):
        y = torch.einsum("ij,bjhw->bihw", M.view(3, 3), x)
        return srgb_encode(y.clamp(1e-6, 1.0)) ** log_tone.exp()

    sub = rgb[:, :, ::4, ::4]  # every fourth pixel: the patch mean barely changes, 16× faster
    for _ in range(steps):
        opt.zero_grad()
        q = torch.quantile(_lab_means(render, sub), QUANTILES, dim=0)
        loss = (((q - rq) / iqr) ** 2).mean()
        loss.backward()
        opt.step()
    prof = ColourProfile((1.0, 1.0, 1.0), tuple(float(v) for v in M.detach()), float(log_tone.exp()))
    return prof, float(loss)


def main() -> int:
    from skinoptics.experiments.realism import FEATURES, patch_features, real_patches, render_set
    from skinoptics.imaging.device_artefacts import ColourProfile, DeviceArtefacts

    data = real_patches()
    if data is None:
        print("skipped: the PH² dev patches are not in ../shared/data/dermoscopy")
        return 0
    real, _ = data
    t0 = time.time()
    Fr = patch_features(real)
    idx = {f: i for i, f in enumerate(FEATURES)}
    real_lab = Fr[:, [idx["L_mean"], idx["a_mean"], idx["b_mean"]]]
    cache = Path(sys.argv[sys.argv.index("--cache") + 1]) if "--cache" in sys.argv else None
    if cache is not None and cache.exists():
        lin, where = torch.load(cache)
    else:
        _, _, _, lin, where = render_set(1, progress=True, linear=True, device_artefacts=False)
        if cache is not None:
            torch.save((lin, where), cache)
    texture = ("grad_L", "L_std", "logP_2_4px", "logP_4_8px")
    q1, med, q3 = (np.percentile(Fr, q, axis=0) for q in (25, 50, 75))
    rows = []
    for sigma in SIGMAS:
        dev = DeviceArtefacts(mtf_sigma_px=sigma, profile=ColourProfile())
        rgb = _patch_rgb(lin, where, dev)
        prof, loss = fit_colour(rgb, real_lab)
        full = DeviceArtefacts(mtf_sigma_px=sigma, profile=prof)
        ours = torch.stack(
            [full.finish(p[None])[0] for p in rgb]
        )  # JPEG per patch: an approximation of the full-image codec
        u8 = (ours.permute(0, 2, 3, 1).detach().numpy() * 255 + 0.5).astype(np.uint8)
        Fo = np.median(patch_features(u8), 0)
        tex = float(sum(((Fo[idx[f]] - med[idx[f]]) / (q3[idx[f]] - q1[idx[f]])) ** 2 for f in texture))
        rows.append(dict(sigma=sigma, colour_loss=loss, texture_loss=tex, profile=prof, medians=Fo))
        print(f"sigma {sigma:.1f} px: colour loss {loss:.4f}, texture loss {tex:.3f}, tone {prof.tone:.3f}", flush=True)
    best = min(rows, key=lambda r: r["texture_loss"] + r["colour_loss"])
    prof = best["profile"]
    result = dict(
        profile=dict(gains=list(prof.gains), matrix=list(prof.matrix), tone=prof.tone),
        mtf_sigma_px=best["sigma"],
        fitted_on="../shared/data/dermoscopy/ph2_patches_dev.npz (1,996 PH² patches, Mendonça et al. 2013)",
        what="device colour rendering (3x3 matrix, tone exponent) and lens blur only; no tissue parameter",
        grid=[dict(sigma=r["sigma"], colour_loss=r["colour_loss"], texture_loss=r["texture_loss"]) for r in rows],
        medians_ours={f: float(best["medians"][i]) for f, i in idx.items()},
        medians_real={f: float(med[i]) for f, i in idx.items()},
        seconds=round(time.time() - t0, 1),
    )
    OUT_JSON.parent.mkdir(parents=True, exist_ok=True)
    OUT_JSON.write_text(json.dumps(result, indent=1) + "\n")
    m = np.asarray(prof.matrix).reshape(3, 3)
    md = [
        "# Device profile calibrated on the PH² dev patches",
        "",
        "`python fitting/device_profile.py` (colour rendering and blur only; never the tissue). Result file: "
        "`models/devices/ph2_profile.json`.",
        "",
        f"- lens blur: **σ = {best['sigma']:.1f} px** (grid {', '.join(f'{s:g}' for s in SIGMAS)})",
        f"- tone exponent: **{prof.tone:.3f}**",
        "- colour matrix (linear RGB, rows R, G, B):",
        "",
        "| | R | G | B |",
        "|---|---|---|---|",
        *[f"| {c} | {m[k, 0]:.3f} | {m[k, 1]:.3f} | {m[k, 2]:.3f} |" for k, c in enumerate("RGB")],
        "",
        "| σ [px] | colour loss (quantiles / IQR, mean square) | texture loss (4 medians / IQR, sum of squares) |",
        "|---|---|---|",
        *[f"| {r['sigma']:.1f} | {r['colour_loss']:.4f} | {r['texture_loss']:.3f} |" for r in rows],
        "",
        "| feature | real median | ours (calibrated device) |",
        "|---|---|---|",
        *[f"| {f} | {med[i]:.2f} | {best['medians'][i]:.2f} |" for f, i in idx.items()],
        "",
    ]
    OUT_MD.write_text("\n".join(md))
    print(f"wrote {OUT_JSON} and {OUT_MD} in {result['seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
