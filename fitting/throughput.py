"""Throughput: 10,000 spectra and a 512² RGB image, exact and tabulated forward model.

Run: ``python fitting/throughput.py [--repeats 3]`` (a few minutes). Writes ``fitting/throughput.md`` and ``.json``.

Workloads (float32, one thread, VCT-Derma Model 2, KM, LM with one look-up start, ``max_iter`` 20):

* **10,000 spectra**: 400–700 nm at 10 nm (31 values), free melanin, blood, SO2, 1 % noise.
* **512² RGB image**: smooth melanin (1–20 %) and blood (1–10 %) ramps, Nikon D5100 + LED-B3 camera, sRGB
  response, cross-polarised, 1 % noise; free melanin and blood. Every pixel is distinct (noise), so the unique-pixel
  shortcut does not apply.

``forward="exact"`` solves the layered model at every LM step; ``forward="table"`` fits a multilinear interpolation
of a table of the exact model (built once per configuration; the build time is reported separately and the
table's largest interpolation error on random points beside it). Times are medians of ``--repeats`` runs (the
exact 10,000-spectrum fit and the exact image fit once each: they take minutes); the machine is shared, so the load
average at the start is recorded.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np
import torch

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from common import HERE, environment, md_table, rel_err, stats, write_json  # noqa: E402

from skinoptics.imaging import Camera  # noqa: E402
from skinoptics.inversion import ForwardModel, camera_observation, fit_image, fit_spectra  # noqa: E402
from skinoptics.inversion.forward import TableForward  # noqa: E402
from skinoptics.tissue import load_phantom  # noqa: E402

DT = torch.float32


def timed(fn, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out, ts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--exact-size", type=int, default=128, help="image side for the exact-model image timing")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    load = os.getloadavg()
    model = load_phantom("vct-derma-model2")
    g = torch.Generator().manual_seed(0)
    rows, out = [], {}

    # -------------------------------------------------------------------------------- 10,000 spectra
    wl = torch.arange(400.0, 701.0, 10.0, dtype=DT)
    free3 = ("epidermal_melanin", "blood", "so2")
    fm = ForwardModel(model, wl, free3)
    n = args.n
    u = torch.rand(n, 3, generator=g, dtype=torch.float64)
    truth = {
        "epidermal_melanin": (0.005 * (60 ** u[:, 0])).to(DT),
        "blood": (0.005 * (30 ** u[:, 1])).to(DT),
        "so2": (0.4 + 0.55 * u[:, 2]).to(DT),
    }
    with torch.no_grad():
        y = torch.cat([fm.spectra({k: v[i : i + 2000] for k, v in truth.items()}) for i in range(0, n, 2000)])
    y = y * (1 + 0.01 * torch.randn(y.shape, generator=g, dtype=DT))

    def errs(res):
        return {
            k: stats(rel_err(res.params[k].reshape(-1), truth[k]) * 100)[0]
            if k != "so2"
            else float(np.median(np.abs(res.params[k].reshape(-1).numpy() - truth[k].numpy())))
            for k in truth
        }

    t_build, table, _ = timed(lambda: TableForward(fm, 32), 1)
    table_err = table.max_error()
    tt, res_t, ts = timed(
        lambda: fit_spectra(y, wl, model, free3, forward="table", table_levels=32, max_iter=20, noise_sigma=0.01 * y),
        args.repeats,
    )
    out["spectra_table"] = dict(seconds=tt, all=ts, build_s=t_build, table_max_error=table_err, errors=errs(res_t))
    rows.append(
        [
            f"{n} spectra (31 λ, 3 params)",
            "table (32³)",
            f"{tt:.2f}",
            f"{t_build:.2f}",
            f"{table_err:.2g}",
            "yes" if tt + t_build < 10 else "**no**",
            _fmt(errs(res_t)),
        ]
    )
    print(rows[-1], flush=True)
    te, res_e, _ = timed(
        lambda: fit_spectra(y, wl, model, free3, max_iter=20, noise_sigma=0.01 * y, chunk_size=10000), 1
    )
    out["spectra_exact"] = dict(seconds=te, errors=errs(res_e))
    rows.append(
        [
            f"{n} spectra (31 λ, 3 params)",
            "exact",
            f"{te:.1f}",
            "–",
            "–",
            "yes" if te < 10 else "**no**",
            _fmt(errs(res_e)),
        ]
    )
    print(rows[-1], flush=True)

    # -------------------------------------------------------------------------------- 512² RGB image
    cam = Camera(wl)
    free2 = ("epidermal_melanin", "blood")
    fmi = ForwardModel(model, wl, free2, observe=camera_observation(cam), specular="polarised")

    def image(H):
        yy, xx = torch.meshgrid(torch.linspace(0, 1, H, dtype=DT), torch.linspace(0, 1, H, dtype=DT), indexing="ij")
        x = {"epidermal_melanin": (0.01 * 20**xx).reshape(-1), "blood": (0.01 * 10**yy).reshape(-1)}
        with torch.no_grad():
            obs = torch.cat([fmi({k: v[i : i + 16384] for k, v in x.items()}) for i in range(0, H * H, 16384)])
        obs = (obs * (1 + 0.01 * torch.randn(obs.shape, generator=g, dtype=DT))).clamp(0, 1)
        return x, obs.T.reshape(1, 3, H, H)

    def img_errs(res, x):
        return {k: stats(rel_err(res.params[k].reshape(-1), x[k]) * 100)[0] for k in x}

    H = args.size
    x_img, img = image(H)
    t_build_i, table_i, _ = timed(lambda: TableForward(fmi, 64), 1)
    err_i = table_i.max_error()
    ti, res_i, tsi = timed(
        lambda: fit_image(
            img, model, camera=cam, free=free2, forward="table", table_levels=64, max_iter=20, noise_sigma=0.01
        ),
        args.repeats,
    )
    out["image_table"] = dict(
        seconds=ti, all=tsi, build_s=t_build_i, table_max_error=err_i, errors=img_errs(res_i, x_img)
    )
    rows.append(
        [
            f"{H}² RGB image (2 params)",
            "table (64²)",
            f"{ti:.2f}",
            f"{t_build_i:.2f}",
            f"{err_i:.2g}",
            "yes" if ti + t_build_i < 60 else "**no**",
            _fmt(img_errs(res_i, x_img)),
        ]
    )
    print(rows[-1], flush=True)
    He = args.exact_size
    x_small, img_small = image(He)
    tie, res_ie, _ = timed(
        lambda: fit_image(img_small, model, camera=cam, free=free2, max_iter=20, noise_sigma=0.01), 1
    )
    scale = (H * H) / (He * He)
    out["image_exact"] = dict(size=He, seconds=tie, extrapolated_512_s=tie * scale, errors=img_errs(res_ie, x_small))
    rows.append(
        [
            f"{He}² RGB image (2 params)",
            "exact",
            f"{tie:.1f} (×{scale:.0f} → {tie * scale:.0f} for {H}²)",
            "–",
            "–",
            "**no**" if tie * scale >= 60 else "yes",
            _fmt(img_errs(res_ie, x_small)),
        ]
    )
    print(rows[-1], flush=True)

    text = [
        "# Throughput",
        "",
        f"Generated by `python fitting/throughput.py --repeats {args.repeats}` (do not edit by hand).",
        "",
        "Targets: 10,000 spectra in < 10 s; a 512² RGB image in < 60 s (this 2-core machine, shared). "
        f"Load average at start: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}. Times: median of "
        f"{args.repeats} runs (table mode), one run (exact). 'meets' counts the table build.",
        "",
        md_table(
            [
                "workload",
                "forward model",
                "fit time [s]",
                "table build [s]",
                "table max error",
                "meets target",
                "median error (mel %, blood %, SO2 abs)",
            ],
            rows,
        ),
        "",
        "The table's max error is the largest |interpolated − exact| observation value over 256 random "
        "parameter sets (reflectance for spectra, encoded image value for RGB); the noise is 1 %, i.e. "
        "0.001–0.007 in these units.",
        "",
        f"Environment: {environment()}.",
        "",
    ]
    (HERE / "throughput.md").write_text("\n".join(text))
    write_json(HERE / "throughput.json", dict(results=out, load_average=load, repeats=args.repeats))
    print("\n".join(text))
    return 0


def _fmt(e):
    return ", ".join(f"{k}: {v:.3g}" for k, v in e.items())


if __name__ == "__main__":
    raise SystemExit(main())
