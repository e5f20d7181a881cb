"""The ``adding-table`` solver: held-out error against the full adding-doubling, and speed (one run, one thread).

Run from the repository root::

    python benchmarks/adding_table.py        # writes benchmarks/adding_table.json and benchmarks/adding_table.md

Held-out set: random skin-like stacks drawn as in ``benchmarks/km_calibration_data.py`` (same distribution, other
seeds; half of them with the lesion-top geometry), solved by the full adding-doubling (8 Gauss nodes per index
segment), by ``adding-table`` and by ``km-calibrated``. The table was built from single homogeneous layers on a
grid (``fitting/adding_table.py``), never from stacks and never from MCML data, so every stack here is held out.

Speed: ``reflectance(...).diffuse`` of S stacks × 12 wavelengths × 6 layers (indices varying per stack), float32 and
float64, ``torch.set_num_threads(1)``, median of repeats, per stack × wavelength; adding-doubling on a subset (it
needs one index set per call; timed per call on a batch that shares it). All solvers timed in the same run.

MC check: the few held-out stacks where ``adding-table`` and adding-doubling disagree most are run by the project's
Monte Carlo (1e6 photons), to see which of the two is right there.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from km_calibration_data import draw_batch  # noqa: E402

from skinoptics.solvers import reflectance  # noqa: E402
from skinoptics.tissue.properties import OpticalProperties  # noqa: E402

OUT = ROOT / "benchmarks" / "adding_table"
METHODS = ("adding-table", "km-calibrated")


def props_of(arrs, dtype=torch.float64):
    t = [torch.tensor(a[:, None, :], dtype=dtype) for a in arrs]
    t[3] = t[3][:1]  # one index set per batch (adding-doubling needs it)
    return OpticalProperties.from_tensors(*t, n_above=1.0, n_below=1.0)


def held_out(seed: int, batches: int, batch: int):
    rng = np.random.default_rng(seed)
    rd = {m: [] for m in ("adding-doubling",) + METHODS}
    stacks = []
    for b in range(batches):
        arrs = draw_batch(rng, batch, lesion_top=bool(b % 2))
        p = props_of(arrs)
        for m in rd:
            rd[m].append(reflectance(p, m, "collimated").diffuse[:, 0].numpy())
        stacks += [[a[i] for a in arrs] for i in range(batch)]
    rd = {m: np.concatenate(v) for m, v in rd.items()}
    out = {}
    for m in METHODS:
        e = np.abs(rd[m] / rd["adding-doubling"] - 1)
        out[m] = dict(median=float(np.median(e)), p95=float(np.percentile(e, 95)), max=float(e.max()))
    return out, int(rd["adding-doubling"].size), rd, stacks


def mc_check(rd, stacks, count: int, photons: int, seed: int):
    """The ``count`` held-out stacks where adding-table and adding-doubling disagree most, run by the project's
    Monte Carlo (itself checked against MCML in tests/test_montecarlo_mcml_dev.py): who is right there."""
    from skinoptics.montecarlo import simulate

    worst = np.argsort(-np.abs(rd["adding-table"] / rd["adding-doubling"] - 1))[:count]
    rows = []
    for i in worst:
        a = stacks[i]
        q = OpticalProperties.from_tensors(
            *(torch.tensor(x[None, :], dtype=torch.float64) for x in a[:4]), torch.tensor(a[4], dtype=torch.float64)
        )
        r = simulate(q, photons, seed=seed, n_batches=20, progress=False)
        mc, se = float(r.diffuse_reflectance[0]), float(r.diffuse_reflectance_se[0])
        rows.append(dict(stack=int(i), mc=mc, mc_se=se, **{m: float(rd[m][i]) for m in ("adding-doubling",) + METHODS}))
    return rows


def speed_stacks(S: int, dtype, seed: int = 5):
    """S random 6-layer stacks (the lesion slot dropped) × 12 wavelengths: mua and mus scaled per wavelength."""
    rng = np.random.default_rng(seed)
    mua, mus, g, n, d = draw_batch(rng, S)
    keep = [0, 1, 2, 4, 5, 6]
    mua, mus, g, n, d = (x[:, keep] for x in (mua, mus, g, n, d))
    n = n + rng.uniform(-0.02, 0.02, n.shape)  # indices differ per stack
    fa = np.exp(rng.uniform(-1.5, 1.5, (S, 12, 1)))
    fs = np.exp(rng.uniform(-0.5, 0.5, (S, 12, 1)))
    t = lambda x: torch.tensor(x, dtype=dtype)  # noqa: E731
    return OpticalProperties.from_tensors(
        t(mua[:, None] * fa),
        t(mus[:, None] * fs),
        t(np.broadcast_to(g[:, None], (S, 12, 6)).copy()),
        t(np.broadcast_to(n[:, None], (S, 12, 6)).copy()),
        t(d[:, None, :]),
        n_above=1.0,
        n_below=1.0,
    )


def timed(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def speed(S: int, S_ad: int, repeats: int):
    rows = []
    for dtype in (torch.float32, torch.float64):
        p = speed_stacks(S, dtype)
        for m in METHODS:
            t = timed(lambda p=p, m=m: reflectance(p, m).diffuse, repeats)
            rows.append(dict(method=m, dtype=str(dtype).split(".")[1], stacks=S, seconds=t, per_stack_wl=t / (S * 12)))
    # adding-doubling: one index set per call; float64 only (its documented precision)
    rng = np.random.default_rng(6)
    arrs = draw_batch(rng, S_ad)
    arrs = tuple(x[:, [0, 1, 2, 4, 5, 6]] for x in arrs)
    p = props_of(arrs)
    t = timed(lambda: reflectance(p, "adding-doubling").diffuse, 1)
    rows.append(dict(method="adding-doubling", dtype="float64", stacks=S_ad, seconds=t, per_stack_wl=t / S_ad))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--batches", type=int, default=8)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--stacks", type=int, default=10000, help="stacks of the speed run (× 12 wavelengths)")
    ap.add_argument("--stacks-ad", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mc-stacks", type=int, default=3, help="worst-disagreement stacks checked by MC (0: none)")
    ap.add_argument("--mc-photons", type=int, default=1_000_000)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    err, count, rd, stacks = held_out(args.seed, args.batches, args.batch)
    mc_rows = mc_check(rd, stacks, args.mc_stacks, args.mc_photons, args.seed) if args.mc_stacks else []
    rows = speed(args.stacks, args.stacks_ad, args.repeats)
    res = dict(
        held_out=dict(seed=args.seed, stacks=count, reference="adding-doubling (8 nodes/segment)", errors=err),
        mc_check=dict(photons=args.mc_photons, seed=args.seed, rows=mc_rows),
        speed=rows,
        environment=f"Python {platform.python_version()}, torch {torch.__version__}, 1 thread, {platform.machine()}",
    )
    base = {(r["method"], r["dtype"]): r["per_stack_wl"] for r in rows}
    lines = [
        "# adding-table: held-out error and speed",
        "",
        "Generated by `python benchmarks/adding_table.py` (do not edit by hand). " + res["environment"] + ".",
        "",
        f"## Held-out Rd error against adding-doubling (8 nodes/segment), {count} random skin-like stacks",
        "",
        f"Drawn as in `benchmarks/km_calibration_data.py` (seed {args.seed}; every other batch with the lesion-top",
        "geometry); collimated, specular excluded. The table is built from single layers on a grid, never from",
        "stacks or MCML data.",
        "",
        "| solver | median | p95 | max |",
        "|---|---|---|---|",
    ]
    for m, e in err.items():
        lines.append(f"| `{m}` | {100 * e['median']:.2f} % | {100 * e['p95']:.2f} % | {100 * e['max']:.2f} % |")
    if mc_rows:
        lines += [
            "",
            f"### The {len(mc_rows)} stacks where adding-table and adding-doubling disagree most, by Monte Carlo",
            "",
            f"The project's MC (`skinoptics.montecarlo.simulate`, {args.mc_photons} photons, seed {args.seed}); "
            "relative error against it:",
            "",
            "| stack | MC Rd ± SE | adding-doubling | adding-table | km-calibrated |",
            "|---|---|---|---|---|",
        ]
        for r in mc_rows:
            cells = " | ".join(f"{r[m]:.5f} ({r[m] / r['mc'] - 1:+.1%})" for m in ("adding-doubling",) + METHODS)
            lines.append(f"| {r['stack']} | {r['mc']:.5f} ± {r['mc_se']:.5f} | {cells} |")
    lines += [
        "",
        f"## Speed (Rd only), 12 wavelengths × 6 layers, one thread, median of {args.repeats}",
        "",
        "| solver | dtype | stacks | s | µs per stack × wavelength | vs km-calibrated (same dtype) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        ref = base.get(("km-calibrated", r["dtype"]))
        ratio = f"{r['per_stack_wl'] / ref:.1f}×" if ref else "–"
        lines.append(
            f"| `{r['method']}` | {r['dtype']} | {r['stacks']} | {r['seconds']:.3f} | {1e6 * r['per_stack_wl']:.2f} | "
            f"{ratio} |"
        )
    lines += [
        "",
        "adding-doubling is timed on its own batch (one index set per call, float64, one wavelength per stack), so its",
        "per-stack × wavelength time is per stack of that call.",
        "",
    ]
    out = Path(args.out)
    for suffix, text in ((".json", json.dumps(res, indent=1) + "\n"), (".md", "\n".join(lines))):
        tmp = out.with_suffix(suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(out.with_suffix(suffix))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
