"""The bench's figures: ``pareto.png`` (time vs error, two panels) and ``scaling.png`` (time vs pixels)."""

from __future__ import annotations

import math

import numpy as np

from ...solvers import image_solvers
from .config import HET_SIZE, SELF_TOLERANCE

__all__ = ["write_plots"]

#: One colour per image solver of the registry: the recorded ones keep theirs, a new solver gets the next free tab10
#: colour (so every solver the bench rows is in the legend).
_KNOWN = {"km": "tab:blue", "km-calibrated": "tab:green", "diffusion": "tab:red", "adding-table": "tab:purple"}
_FREE = [f"C{i}" for i in (1, 5, 6, 7, 8, 9)]
COLOURS = {
    **_KNOWN,
    **{s: _FREE[i % len(_FREE)] for i, s in enumerate(n for n in image_solvers() if n not in _KNOWN)},
}
MARKERS = {"u": "o", "p": "s", "c": "D"}


def write_plots(out, rows, front, front_self, timing, rec):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    for ax, ykey, fr, ylabel in (
        (axes[0], "de_lesion_mean", front, "ΔE00 lesion-core colour vs MC (mean of 4 depths)"),
        (axes[1], "de_self", front_self, "numerical error: p95 per-pixel ΔE00 vs converged render"),
    ):
        for i, r in enumerate(rows):
            ax.scatter(
                r["seconds_het"],
                max(r[ykey], 1e-4),
                c=COLOURS.get(r["solver"], "k"),
                marker=MARKERS.get(r["grid_kind"], "o"),
                s=14 + 3 * min(r["n_wl"], 31),
                alpha=0.9 if r["dtype"] == "float64" else 0.35,
                edgecolors="k" if i in fr else "none",
                linewidths=1.2,
            )
        pts = sorted((rows[i] for i in fr), key=lambda r: r["seconds_het"])
        ax.plot([r["seconds_het"] for r in pts], [max(r[ykey], 1e-4) for r in pts], "k--", lw=0.8, label="Pareto front")
        for r in pts:
            ax.annotate(
                r["config"].replace("/skip-", " s-"),
                (r["seconds_het"], max(r[ykey], 1e-4)),
                fontsize=5.5,
                xytext=(3, 3),
                textcoords="offset points",
            )
        ax.scatter(
            [rec["seconds_het"]],
            [max(rec[ykey], 1e-4)],
            marker="*",
            s=220,
            c="gold",
            edgecolors="k",
            zorder=5,
            label=f"recommended: {rec['config']}",
        )
        ax.set_xscale("log")
        ax.set_xlabel(f"wall time of one {HET_SIZE}² heterogeneous image [s] (1 thread, log)")
        ax.set_ylabel(ylabel, fontsize=8)
    axes[0].axhline(
        np.mean([r["mc_noise_core_mean"] for r in rows]),
        color="grey",
        lw=0.8,
        ls=":",
        label="MC noise of the lesion-core mean colour",
    )
    axes[1].set_yscale("log")
    axes[1].axhline(SELF_TOLERANCE, color="grey", lw=0.8, ls=":", label=f"tolerance {SELF_TOLERANCE}")
    for s, c in COLOURS.items():
        axes[0].scatter([], [], c=c, label=s)
    for k, m in MARKERS.items():
        axes[0].scatter(
            [],
            [],
            c="w",
            edgecolors="k",
            marker=m,
            label={"u": "uniform, trapezoid", "p": "uniform, projected", "c": "camera-matched"}[k],
        )
    axes[0].legend(fontsize=6, loc="upper right")
    axes[1].legend(fontsize=6, loc="upper right")
    fig.suptitle(
        "skinoptics bench: run time vs error (faint: float32; size: wavelengths; outlined: Pareto front)", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(out / "pareto.png", dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 5))
    for s in dict.fromkeys(r["solver"] for r in timing):
        for mode, ls in (("forward", "-"), ("forward+backward", "--")):
            pts = [
                (r["pixels"], r["seconds"])
                for r in timing
                if r["solver"] == s and r["mode"] == mode and math.isfinite(r["seconds"])
            ]
            if pts:
                ax.plot(*zip(*pts), ls, marker="o", color=COLOURS.get(s, "k"), label=f"{s} {mode}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("pixels")
    ax.set_ylabel("wall time [s]")
    if timing:
        t = timing[0]
        ax.set_title(
            f"scaling: heterogeneous scene, grid {t['grid']}, {t['dtype']}, skip rules on, {t['device']}", fontsize=9
        )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=120)
    plt.close(fig)
