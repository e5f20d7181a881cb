"""Generate the layer-operator table of the ``adding-table`` solver (:mod:`skinoptics.solvers.adding_table`).

Run from the repository root::

    python fitting/adding_table.py            # writes skinoptics/data/adding_table_k6.pt (about 2 s)

Nothing is fitted: every node is computed by the project's own doubling
(:func:`skinoptics.solvers.adding_doubling.doubled_layer`, δ-M with 2K Legendre terms, starting layer of optical
thickness 1e-7 μ_min; the absorbed fraction is exactly 0 at a' = 1) for one homogeneous Henyey-Greenstein layer with K = 6 Gauss-Legendre directions per
hemisphere. No MCML data is read. The grid (δ-M scaled albedo a', scaled optical thickness τ', g):

- a' = 1 − (1 − x)², x uniform on [0, 1] (16 nodes; dense towards a' = 1, where thick layers are sensitive);
- τ' = 0, then 8 log-spaced nodes from 1e-4 to τ0/2, then 8 uniform nodes on (τ0/2, τ0], τ0 = 1 (thicker layers
  are read in (τ0/2, τ0] and doubled exactly);
- g = 0.98 (1 − (1 − x)^1.5), x uniform on [0, 1] (15 nodes; dense towards high g, where the δ-M scaled phase
  function changes fastest).

Stored in float32 (the interpolation error, ~1e-4 relative, dominates the storage rounding) with its provenance:
this command, the grid, K, the code version (``git describe``) and the time.
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinoptics.solvers.adding_table import TABLE_FILE, build_table  # noqa: E402

K = 6
TAU0 = 1.0


def grid(na: int = 16, nt: int = 16, ng: int = 15, tau0: float = TAU0, g_max: float = 0.98):
    """The (a', τ', g) nodes (float64)."""
    x = torch.linspace(0, 1, na, dtype=torch.float64)
    a_nodes = 1 - (1 - x) ** 2
    n_log = nt // 2
    tau_nodes = torch.cat(
        [
            torch.zeros(1, dtype=torch.float64),
            torch.logspace(-4, torch.log10(torch.tensor(tau0 / 2)).item(), n_log, dtype=torch.float64),
            torch.linspace(tau0 / 2, tau0, nt - n_log + 1, dtype=torch.float64)[1:],
        ]
    )
    g_nodes = g_max * (1 - (1 - torch.linspace(0, 1, ng, dtype=torch.float64)) ** 1.5)
    return a_nodes, tau_nodes, g_nodes


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(TABLE_FILE))
    ap.add_argument("--K", type=int, default=K, help="directions per hemisphere (the shipped table: 6)")
    args = ap.parse_args(argv)
    k = args.K
    a_nodes, tau_nodes, g_nodes = grid()
    values = build_table(k, a_nodes, tau_nodes, g_nodes)
    try:
        version = subprocess.run(
            ["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        version = "unknown"
    provenance = {
        "command": "python fitting/adding_table.py" + (f" --K {k}" if k != K else ""),
        "generator": "skinoptics.solvers.adding_table.build_table (doubling of skinoptics.solvers.adding_doubling)",
        "K": k,
        "delta_m_terms": 2 * k,
        "grid": {
            "a_scaled": "1 - (1 - x)^2, x = linspace(0, 1, 16)",
            "tau_scaled": f"0, logspace(-4, log10({TAU0 / 2}), 8), linspace({TAU0 / 2}, {TAU0}, 9)[1:]",
            "g": "0.98 * (1 - (1 - x)^1.5), x = linspace(0, 1, 15)",
        },
        "columns": "R_ij/W_i and (T - diag(exp(-tau'/mu)))_ij/W_i, upper triangles (K(K+1)/2 each, row-major), "
        "Rc (K), Tc (K), absorbed per direction (K), absorbed (beam)",
        "dtype": "float32 (computed in float64)",
        "code_version": version,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "mcml_data_used": False,
    }
    out = Path(args.out)
    tmp = out.with_suffix(".tmp")
    torch.save(
        {
            "K": k,
            "a_nodes": a_nodes,
            "tau_nodes": tau_nodes,
            "g_nodes": g_nodes,
            "values": values.to(torch.float32),
            "provenance": provenance,
        },
        tmp,
    )
    tmp.replace(out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB): {tuple(values.shape)}")


if __name__ == "__main__":
    main()
