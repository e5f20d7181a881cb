"""Fit the four coefficients of the calibrated Kubelka-Munk mapping to adding-doubling training data.

Run from the repository root, after ``python benchmarks/km_calibration_data.py``::

    python benchmarks/km_calibration_fit.py

reads ``benchmarks/data/km_calibration_train*.npz`` (self-generated; never the MCML dev set), fits θ by L-BFGS on
the mean squared log-ratio log(Rd_KM / Rd_AD) over 80 % of the stacks (a seeded permutation, :func:`split`),
reports the error on the held-out 20 %, and writes ``benchmarks/data/km_calibration_fit.json``. The constants are then copied by hand into
``skinoptics.solvers.kubelka_munk.CALIBRATED_PARAMS`` (the form is documented in that module).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinoptics.solvers.kubelka_munk import km_reflectance  # noqa: E402
from skinoptics.tissue.properties import OpticalProperties  # noqa: E402

DATA = [
    ROOT / "benchmarks" / "data" / "km_calibration_train.npz",
    ROOT / "benchmarks" / "data" / "km_calibration_train_lesion.npz",
]
OUT = ROOT / "benchmarks" / "data" / "km_calibration_fit.json"
F64 = torch.float64


def theta(p: torch.Tensor) -> torch.Tensor:
    """Unconstrained p → θ with θ₀ > 0, θ₃ > −1 and the others ≥ 0 (the validity conditions in the module)."""
    sp = torch.nn.functional.softplus
    return torch.stack([torch.exp(p[0]), sp(p[1]), sp(p[2]), torch.exp(p[3]) - 1.0, sp(p[4]), sp(p[5]), sp(p[6])])


def props_of(z, idx):
    t = lambda k: torch.tensor(z[k][idx][:, None, :], dtype=F64)  # noqa: E731
    return OpticalProperties.from_tensors(t("mua"), t("mus"), t("g"), t("n"), t("thickness"), 1.0, 1.0)


def stats(rd, ref):
    e = np.abs(rd / ref - 1)
    return dict(median=float(np.median(e)), p95=float(np.percentile(e, 95)), max=float(e.max()))


def load():
    """All training stacks, concatenated: dict of (M, 7) arrays mua, mus, g, n, thickness and (M,) rd_ad."""
    parts = [dict(np.load(f)) for f in DATA if f.exists()]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def split(M: int):
    """Training and held-out indices: a permutation seeded with 0, 80 % / 20 %."""
    perm = np.random.default_rng(0).permutation(M)
    n_train = int(0.8 * M)
    return np.sort(perm[:n_train]), np.sort(perm[n_train:])


def main():
    z = load()
    M = z["rd_ad"].shape[0]
    tr, te = split(M)
    n_train = tr.size
    p_tr, p_te = props_of(z, tr), props_of(z, te)
    ref_tr = torch.tensor(z["rd_ad"][tr], dtype=F64)
    star_tr = km_reflectance(p_tr, mapping="star").diffuse[:, 0].numpy()
    star_te = km_reflectance(p_te, mapping="star").diffuse[:, 0].numpy()
    # start near Star's mapping: θ = (3/4, 1/3, 0.5, 0, ~0, ~0, ~0)
    p = torch.tensor(
        [np.log(0.75), np.log(np.expm1(1 / 3)), np.log(np.expm1(0.5)), 0.0, -5.0, -5.0, -5.0],
        dtype=F64,
        requires_grad=True,
    )
    opt = torch.optim.LBFGS([p], lr=1.0, max_iter=200, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        rd = km_reflectance(p_tr, mapping="calibrated", params=theta(p)).diffuse[:, 0]
        loss = torch.mean(torch.log(rd / ref_tr) ** 2)
        loss.backward()
        return loss

    for _ in range(3):
        loss = opt.step(closure)
    th = theta(p).detach()
    cal_tr = km_reflectance(p_tr, mapping="calibrated", params=th).diffuse[:, 0].numpy()
    cal_te = km_reflectance(p_te, mapping="calibrated", params=th).diffuse[:, 0].numpy()
    rec = dict(
        theta=[float(v) for v in th],
        loss=float(loss.detach()),
        n_train=int(n_train),
        n_heldout=int(M - n_train),
        train=dict(star=stats(star_tr, z["rd_ad"][tr]), calibrated=stats(cal_tr, z["rd_ad"][tr])),
        heldout=dict(star=stats(star_te, z["rd_ad"][te]), calibrated=stats(cal_te, z["rd_ad"][te])),
    )
    OUT.write_text(json.dumps(rec, indent=1))
    print(json.dumps(rec, indent=1))


if __name__ == "__main__":
    main()
