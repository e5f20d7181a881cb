"""Synthetic round trip: forward model → 1 % noise → inversion, for 8-band spectra and RGB camera values.

Run: ``python fitting/synthetic_round_trip.py [--n 300] [--seed 0]`` (about a minute on the 2-core machine).
Writes ``fitting/synthetic_round_trip.md``, ``.json`` and ``synthetic_round_trip.png``.

Cases (VCT-Derma Model 2, KM solver, collimated light, specular excluded; truth drawn per sample):

* ``8-band, mel+blood+SO2``: melanin log-uniform [0.5 %, 30 %], blood log-uniform [0.5 %, 15 %], SO2 uniform
  [0.4, 0.95]; reflectance at the 8 bands of :data:`common.BANDS_8`; noise σ = 1 % of each value.
* ``RGB, mel+blood``: the same melanin and blood, SO2 at the phantom's 0.75; Camera (Nikon D5100, LED-B3, sRGB
  response); noise σ = 1 % of each encoded value.
* ``RGB, mel+blood+SO2``: SO2 varying and free: shows what three values cannot pin.
* ``8-band / RGB, lesion depth``: the Model 2 lesion (1 mm, 27 % melanin) at a top depth uniform in
  [0.01, 0.25] mm, epidermal melanin varying; free: lesion depth and epidermal melanin.
* Baseline: Tsumura log-RGB unmixing with a linear calibration fitted on a separate calibration set of 200
  samples (same distribution, same noise), on the ``RGB, mel+blood`` test set.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from common import BANDS_8, HERE, abs_err, environment, md_table, rel_err, stats, write_json  # noqa: E402

from skinoptics.imaging import Camera  # noqa: E402
from skinoptics.inversion import ForwardModel, TsumuraUnmixing, camera_observation, fit_image, fit_spectra  # noqa: E402
from skinoptics.tissue import load_phantom  # noqa: E402

DT = torch.float64


def draw(n, g, lesion=False, so2=True):
    u = lambda: torch.rand(n, generator=g, dtype=DT)  # noqa: E731
    t = {"epidermal_melanin": torch.exp(np.log(0.005) + (np.log(0.3) - np.log(0.005)) * u())}
    if lesion:
        t["lesion_depth_mm"] = 0.01 + 0.24 * u()
        return t
    t["blood"] = torch.exp(np.log(0.005) + (np.log(0.15) - np.log(0.005)) * u())
    if so2:
        t["so2"] = 0.4 + 0.55 * u()
    return t


def _identity(y):
    return y


def noisy(y, g, level=0.01):
    return y * (1 + level * torch.randn(y.shape, generator=g, dtype=y.dtype))


def errors(res_params, truth, flags=None):
    out = {}
    for k, v in truth.items():
        est = res_params[k].reshape(-1).numpy()
        tv = v.numpy()
        if k in ("so2",):
            e = abs_err(est, tv)
            unit = "abs"
        elif k == "lesion_depth_mm":
            e = abs_err(est, tv) * 1000
            unit = "µm"
        else:
            e = rel_err(est, tv) * 100
            unit = "%"
        med, p95 = stats(e)
        ident = float(flags[k].double().mean()) if flags is not None else float("nan")
        out[k] = dict(median=med, p95=p95, unit=unit, identifiable_fraction=ident)
    return out


TARGETS = {"epidermal_melanin": ("%", 5.0), "blood": ("%", 5.0), "so2": ("abs", 0.05), "lesion_depth_mm": ("µm", 20.0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--starts", type=int, default=3)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(args.seed)
    model = load_phantom("vct-derma-model2")
    bands = torch.tensor(BANDS_8, dtype=DT)
    cam = Camera(torch.arange(400.0, 701.0, 10.0, dtype=DT))
    results, timings, plots = {}, {}, {}

    def run(name, truth, clean, fit_fn, to_input=_identity):
        """clean: noise-free observations (N, C); noise is added here; to_input shapes them for fit_fn."""
        y = noisy(clean, g)
        if to_input is not _identity:
            y = y.clamp(1e-4, 1.0)
        t0 = time.perf_counter()
        res = fit_fn(to_input(y))
        timings[name] = time.perf_counter() - t0
        results[name] = errors(res.params, truth, res.identifiable)
        sig = 0.01 * y
        chi_fit = (((y - res.fitted.reshape(y.shape)) / sig) ** 2).sum(-1)
        chi_true = (((y - clean) / sig) ** 2).sum(-1)
        for k in truth:
            z = ((res.params[k].reshape(-1) - truth[k]) / res.std[k].reshape(-1)).abs()
            results[name][k]["median_abs_z"] = float(z.median())
        results[name]["_global"] = dict(
            share_chi2_fit_le_truth=float((chi_fit <= chi_true * (1 + 1e-6) + 1e-9).double().mean())
        )
        plots[name] = (truth, res.params)
        print(name, results[name], f"{timings[name]:.1f}s", flush=True)
        return res

    # 8-band mel+blood+so2
    free3 = ("epidermal_melanin", "blood", "so2")
    fm8 = ForwardModel(model, bands, free3)
    t8 = draw(args.n, g)
    run(
        "8-band, mel+blood+SO2",
        t8,
        fm8.spectra(t8),
        lambda y: fit_spectra(y, bands, model, free3, noise_sigma=0.01 * y, n_starts=args.starts),
    )

    # RGB mel+blood (SO2 at the phantom value)
    free2 = ("epidermal_melanin", "blood")
    obs = camera_observation(cam)
    fm_rgb2 = ForwardModel(model, cam.wavelengths, free2, observe=obs)
    trgb = draw(args.n, g, so2=False)

    def rgb_image(fm, t):
        v = noisy(fm(t), g).clamp(1e-4, 1.0)
        return v.T.reshape(1, 3, 1, -1)

    def as_image(v):
        return v.T.reshape(1, 3, 1, -1)

    def fit_rgb(free):
        return lambda img: fit_image(
            img,
            model,
            camera=cam,
            free=free,
            specular="excluded",
            noise_sigma=0.01 * img.permute(0, 2, 3, 1).reshape(-1, 3),
            n_starts=args.starts,
        )

    run("RGB, mel+blood", trgb, fm_rgb2(trgb), fit_rgb(free2), as_image)

    # RGB mel+blood+so2
    fm_rgb3 = ForwardModel(model, cam.wavelengths, free3, observe=obs)
    trgb3 = draw(args.n, g)
    run("RGB, mel+blood+SO2", trgb3, fm_rgb3(trgb3), fit_rgb(free3), as_image)

    # lesion depth
    freeL = ("lesion_depth_mm", "epidermal_melanin")
    fmL8 = ForwardModel(model, bands, freeL)
    tL = draw(max(60, args.n // 3), g, lesion=True)
    run(
        "8-band, lesion depth+mel",
        tL,
        fmL8.spectra(tL),
        lambda y: fit_spectra(y, bands, model, freeL, noise_sigma=0.01 * y, n_starts=args.starts),
    )
    fmLr = ForwardModel(model, cam.wavelengths, freeL, observe=obs)
    tLr = draw(max(60, args.n // 3), g, lesion=True)
    run("RGB, lesion depth+mel", tLr, fmLr(tLr), fit_rgb(freeL), as_image)

    # Tsumura baseline on the RGB mel+blood data: linear values from the noisy sRGB-encoded image
    from kornia.color import rgb_to_linear_rgb

    def lin_from(fm, t):
        img = rgb_image(fm, t)
        return rgb_to_linear_rgb(img).reshape(3, -1).T.clamp_min(1e-6)

    tcal = draw(200, g, so2=False)
    base = TsumuraUnmixing(cam).calibrate(lin_from(fm_rgb2, tcal), tcal["epidermal_melanin"], tcal["blood"])
    g_state = g.get_state()
    g.manual_seed(args.seed + 1000)
    lin_test = lin_from(fm_rgb2, trgb)
    g.set_state(g_state)
    t0 = time.perf_counter()
    mel_b, bl_b = base.predict(lin_test)
    timings["Tsumura baseline (RGB, mel+blood)"] = time.perf_counter() - t0
    mel_b, bl_b = mel_b.clamp_min(1e-5), bl_b.clamp_min(1e-5)
    results["Tsumura baseline (RGB, mel+blood)"] = errors(
        {"epidermal_melanin": mel_b, "blood": bl_b}, {k: trgb[k] for k in free2}
    )
    plots["Tsumura baseline (RGB, mel+blood)"] = (
        {k: trgb[k] for k in free2},
        {"epidermal_melanin": mel_b, "blood": bl_b},
    )
    print("baseline", results["Tsumura baseline (RGB, mel+blood)"])

    # ---------------------------------------------------------------------------------------------- outputs
    rows = []
    for case, per in results.items():
        glob = per.get("_global", {})
        for k, e in per.items():
            if k == "_global":
                continue
            unit, target = TARGETS[k]
            ok = "yes" if e["median"] <= target else "**no**"
            rows.append(
                [
                    case,
                    k,
                    f"{e['median']:.3g} {e['unit']}",
                    f"{e['p95']:.3g} {e['unit']}",
                    f"≤ {target:g} {unit}",
                    ok,
                    "–" if not np.isfinite(e["identifiable_fraction"]) else f"{100 * e['identifiable_fraction']:.0f} %",
                    f"{e['median_abs_z']:.2f}" if "median_abs_z" in e else "–",
                    f"{100 * glob['share_chi2_fit_le_truth']:.0f} %" if glob else "–",
                ]
            )
    text = [
        "# Synthetic round trip",
        "",
        "Generated by `python fitting/synthetic_round_trip.py"
        f" --n {args.n} --seed {args.seed} --starts {args.starts}` (do not edit by hand).",
        "",
        "Forward model: VCT-Derma Model 2, Kubelka-Munk, collimated light, specular excluded; the same model "
        "generates and inverts (no model error). Noise: Gaussian, σ = 1 % of each value. Melanin and blood "
        "errors are relative (|x̂ − x|/x), SO2 absolute, lesion depth absolute [µm]. 'flagged identifiable' is "
        "the share of samples whose Gauss-Newton relative std is ≤ 0.25 and |correlation| ≤ 0.99.",
        "",
        md_table(
            [
                "case",
                "parameter",
                "median error",
                "p95 error",
                "target (median)",
                "meets",
                "flagged identifiable",
                "median abs(z)",
                "χ²(fit) ≤ χ²(truth)",
            ],
            rows,
        ),
        "",
        "Calibration columns: z = (x̂ − x)/std with the Gauss-Newton std; for Gaussian errors the median of |z| "
        "is 0.67. 'χ²(fit) ≤ χ²(truth)' is the share of samples whose fitted χ² is not above the χ² of the true "
        "parameters: 100 % means the optimiser found the best fit every time, so the remaining error is the "
        "information limit of the data at this noise level, not an optimisation failure.",
        "",
        "Fit time per case [s] (n samples, "
        + str(args.starts)
        + " starts each, single thread): "
        + ", ".join(f"{k}: {v:.1f}" for k, v in timings.items()),
        "",
        f"Environment: {environment()}.",
        "",
        "![truth vs recovered](synthetic_round_trip.png)",
        "",
    ]
    (HERE / "synthetic_round_trip.md").write_text("\n".join(text))
    write_json(
        HERE / "synthetic_round_trip.json",
        dict(results=results, timings_s=timings, n=args.n, seed=args.seed, starts=args.starts),
    )
    _plot(plots)
    print("\n".join(text))
    return 0


def _plot(plots):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = [(c, k) for c, (t, _) in plots.items() for k in t]
    ncol = 4
    nrow = (len(pairs) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 3.0 * nrow))
    for ax, (case, k) in zip(axes.flat, pairs):
        t, est = plots[case]
        tv, ev = t[k].numpy(), est[k].reshape(-1).numpy()
        ax.plot(tv, ev, ".", ms=3)
        lo, hi = min(tv.min(), ev.min()), max(tv.max(), ev.max())
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.6)
        if k in ("epidermal_melanin", "blood"):
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_title(f"{case}\n{k}", fontsize=7)
        ax.set_xlabel("truth", fontsize=7)
        ax.set_ylabel("recovered", fontsize=7)
        ax.tick_params(labelsize=6)
    for ax in list(axes.flat)[len(pairs) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(HERE / "synthetic_round_trip.png", dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
