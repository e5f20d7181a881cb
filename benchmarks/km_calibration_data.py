"""Training data for the calibrated Kubelka-Munk mapping: random skin-like stacks solved by adding-doubling.

Run from the repository root::

    python benchmarks/km_calibration_data.py --seed 2026 --max-batches 15
    python benchmarks/km_calibration_data.py --seed 2027 --max-batches 21 --lesion-top \
        --out benchmarks/data/km_calibration_train_lesion.npz

(the recorded files: 15 batches of 32 = 480 stacks and 21 batches = 672 stacks; counts also in
``benchmarks/data/km_calibration_fit.json``; the batches are deterministic given the seed, so ``--max-batches``
reproduces them; a run is otherwise time-boxed by ``--seconds``)

writes ``benchmarks/data/km_calibration_train.npz`` (rewritten after every batch, so a time-boxed run keeps what
it finished). Nothing here reads the external MCML dev set: the stacks are drawn from the distribution below and
the reference Rd (collimated, normal incidence, specular excluded) is the project's own adding-doubling solver
(8 Gauss nodes per index segment).

Distribution (per stack; U = uniform, LU = log-uniform; mm and 1/mm). Seven layer slots, top first:

==============  =================  ===============  ==============  ============  ===================
slot            thickness          mus              mua             g             n
==============  =================  ===============  ==============  ============  ===================
stratum c.      U(0.008, 0.035)    U(35, 190)       LU(0.01, 3)     U(0.78, 0.95) 1.53
epidermis       U(0.002, 0.16)     U(35, 95)        LU(0.01, 35)    U(0.74, 0.92) U(1.33, 1.46) / batch
papillary d.    U(.003, .16)        U(12, 55)        LU(0.02, 3)     U(0.70, 0.90) 1.40
lesion (p=.5)*  U(0.1, 1.0)        U(10, 60)        LU(0.3, 35)     U(0.70, 0.87) 1.4 or 1.7 / batch
upper blood     U(.003, .12)        U(15, 60)        LU(0.05, 10)    U(0.78, 0.96) 1.39
dermis          U(0.4, 1.7)        U(10, 42)        LU(0.02, 1.5)   U(0.68, 0.90) 1.40
deep blood      U(0.09, 0.26)      U(15, 62)        LU(0.05, 10)    U(0.74, 0.96) 1.39
==============  =================  ===============  ==============  ============  ===================

``--lesion-top`` (the VCT-Derma depth-sweep geometry): every stack has a lesion whose top lies U(0.005, 0.25) mm
below the stratum corneum; the epidermis takes a U(0.2, 1) share of that depth, the papillary dermis the rest
(at least 0.003 mm).

Air above and below. * Half the batches have a lesion; in the others the lesion slot has zero thickness (a
no-op). The refractive indices and the lesion's presence are shared within a batch because adding-doubling needs
one index set per call.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinoptics.solvers import reflectance  # noqa: E402
from skinoptics.tissue.properties import OpticalProperties  # noqa: E402

OUT = ROOT / "benchmarks" / "data" / "km_calibration_train.npz"

# (d lo, d hi), (mus lo, hi), (mua lo, hi) log-uniform, (g lo, hi)
SLOTS = [
    ((0.008, 0.035), (35, 190), (0.01, 3.0), (0.78, 0.95)),
    ((0.002, 0.16), (35, 95), (0.01, 35.0), (0.74, 0.92)),
    ((0.003, 0.16), (12, 55), (0.02, 3.0), (0.70, 0.90)),
    ((0.1, 1.0), (10, 60), (0.3, 35.0), (0.70, 0.87)),
    ((0.003, 0.12), (15, 60), (0.05, 10.0), (0.78, 0.96)),
    ((0.4, 1.7), (10, 42), (0.02, 1.5), (0.68, 0.90)),
    ((0.09, 0.26), (15, 62), (0.05, 10.0), (0.74, 0.96)),
]


def draw_batch(rng: np.random.Generator, B: int, lesion_top: bool = False):
    N = len(SLOTS)
    d, mus, mua, g = (np.empty((B, N)) for _ in range(4))
    for j, ((d0, d1), (s0, s1), (a0, a1), (g0, g1)) in enumerate(SLOTS):
        d[:, j] = rng.uniform(d0, d1, B)
        mus[:, j] = rng.uniform(s0, s1, B)
        mua[:, j] = np.exp(rng.uniform(np.log(a0), np.log(a1), B))
        g[:, j] = rng.uniform(g0, g1, B)
    if lesion_top:
        # a lesion in every stack, its top U(0.005, 0.25) mm below the stratum corneum (a depth sweep)
        depth = rng.uniform(0.005, 0.25, B)
        d[:, 1] = depth * rng.uniform(0.2, 1.0, B)
        d[:, 2] = np.maximum(depth - d[:, 1], 0.003)
    elif rng.uniform() < 0.5:
        d[:, 3] = 0.0  # no lesion in half the batches
    n = np.array([1.53, rng.uniform(1.33, 1.46), 1.40, rng.choice([1.4, 1.7]), 1.39, 1.40, 1.39])
    return mua, mus, g, np.broadcast_to(n, (B, N)).copy(), d


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--lesion-top", action="store_true", help="depth-sweep set: a lesion in every stack")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--max-batches", type=int, default=None, help="stop after this many batches")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    keys = ("mua", "mus", "g", "n", "thickness")
    acc = {k: [] for k in keys + ("rd_ad",)}
    t0 = time.time()
    nb = 0
    while time.time() - t0 < args.seconds and (args.max_batches is None or nb < args.max_batches):
        nb += 1
        arrs = draw_batch(rng, args.batch, args.lesion_top)
        t = [torch.tensor(a[:, None, :], dtype=torch.float64) for a in arrs]
        t[3] = t[3][:1]  # one index set, broadcast over the batch
        p = OpticalProperties.from_tensors(*t, n_above=1.0, n_below=1.0)
        rd = reflectance(p, "adding-doubling", "collimated").diffuse[:, 0].numpy()
        for k, a in zip(keys, arrs):
            acc[k].append(a)
        acc["rd_ad"].append(rd)
        np.savez(args.out, **{k: np.concatenate(v) for k, v in acc.items()})
        print(f"{sum(len(x) for x in acc['rd_ad'])} stacks, {time.time() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
