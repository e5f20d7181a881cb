"""The depth sweep's report folder: images, figure grids, tables beside the paper, plots, ``summary.md``.

:func:`write_sweep_report` is called by :func:`skinoptics.experiments.sweep.run_sweep` on a fresh temporary folder that is
renamed into place when complete; each part of the report is one function here.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

__all__ = ["write_sweep_report", "grey_table", "sweep_summary_markdown"]


def write_sweep_report(
    folder: Path,
    cfg,
    rows,
    summary,
    tyndall,
    images,
    mc_rows,
    analytic_seconds,
    seconds,
    *,
    paper_tables: dict,
    paper_depths_mm,
) -> list[str]:
    """Write the report into ``folder`` (which must exist and be empty); returns the file names relative to it.

    Parameters
    ----------
    cfg : SweepConfig
    rows, mc_rows : list of dict
        One row per analytic image (:func:`~skinoptics.experiments.sweep.measure_lesion` plus model, depth and ABCD
        colours) and per Monte Carlo image.
    summary, tyndall : dict
        Per-model grey statistics and Tyndall shift.
    images : dict
        ``(model, depth [mm]) → (H, W, 3)`` sRGB display image in [0, 1].
    analytic_seconds, seconds : float
        Wall time [s] of the analytic part and of the whole sweep.
    paper_tables : dict
        ``model → (grey per depth, std over depths, table name)`` of the paper.
    paper_depths_mm : sequence of float
        The depths [mm] of the paper's tables (the paper's columns are shown only on that grid).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = _write_images(folder, images)
    files += _figure_grids(folder, cfg, images, plt)
    _write_rows_csv(folder / "sweep.csv", rows)
    default_grid = tuple(cfg.depths_mm) == tuple(paper_depths_mm)
    grey_md, grey_csv = grey_table(cfg, rows, summary, paper_tables, default_grid)
    (folder / "grey_vs_depth.md").write_text(grey_md + "\n")
    with open(folder / "grey_vs_depth.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(grey_csv)
    _plot_grey_vs_depth(folder / "grey_vs_depth.png", cfg, rows, mc_rows, paper_tables, default_grid, plt)
    _plot_hue_lightness(folder / "hue_lightness_vs_depth.png", cfg, rows, plt)
    (folder / "summary.md").write_text(
        sweep_summary_markdown(cfg, rows, grey_md, tyndall, mc_rows, analytic_seconds, seconds)
    )
    (folder / "sweep.json").write_text(
        json.dumps(
            dict(config=asdict(cfg), rows=rows, summary=summary, tyndall=tyndall, mc=mc_rows, seconds=seconds), indent=1
        )
    )
    return files + [
        "sweep.csv",
        "grey_vs_depth.md",
        "grey_vs_depth.csv",
        "grey_vs_depth.png",
        "hue_lightness_vs_depth.png",
        "summary.md",
        "sweep.json",
    ]


def _write_images(folder: Path, images) -> list[str]:
    """One 8-bit PNG per model and depth under ``images/``."""
    from skimage.io import imsave

    files = []
    (folder / "images").mkdir()
    for (name, depth), img in images.items():
        f = f"images/{name}_depth_{depth * 1000:06.1f}um.png"
        imsave(folder / f, (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), check_contrast=False)
        files.append(f)
    return files


def _figure_grids(folder: Path, cfg, images, plt) -> list[str]:
    """One grid of the depth images per model (the paper's Figures 3 and 4)."""
    files = []
    for name in cfg.models:
        ds = [d for (m, d) in images if m == name]
        cols = min(7, len(ds))
        nrow = math.ceil(len(ds) / cols)
        fig, axes = plt.subplots(nrow, cols, figsize=(2.0 * cols, 2.2 * nrow), squeeze=False)
        for ax in axes.flat:
            ax.axis("off")
        for ax, d in zip(axes.flat, ds):
            ax.imshow(np.clip(images[(name, d)], 0, 1), interpolation="nearest")
            ax.set_title(f"{d * 1000:.1f} µm", fontsize=9)
        fig.suptitle(
            f"{name}: lesion top depth ({cfg.field_of_view_mm:g} mm field; sRGB display of the linear camera)",
            fontsize=10,
        )
        f = f"figure_grid_{name}.png"
        _save(fig, folder / f, plt, dpi=110)
        files.append(f)
    return files


def _write_rows_csv(path: Path, rows) -> None:
    """Every metric, one row per image (list-valued metrics as space-separated numbers)."""
    scalar_keys = [k for k in rows[0] if not isinstance(rows[0][k], list) and k != "abcd_colours"]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(scalar_keys + ["lesion_srgb", "skin_srgb", "abcd_colours"])
        for r in rows:
            w.writerow(
                [r[k] for k in scalar_keys]
                + [
                    " ".join(f"{v:.2f}" for v in r["lesion_srgb"]),
                    " ".join(f"{v:.2f}" for v in r["skin_srgb"]),
                    " ".join(r["abcd_colours"] or []),
                ]
            )


def grey_table(cfg, rows, summary, paper_tables: dict, default_grid: bool) -> tuple[str, list[list]]:
    """Mean grey of the lesion crop per depth beside the paper: ``(Markdown table, CSV rows)``."""
    heads, csv_head = ["depth [µm]"], ["depth_um"]
    for m in cfg.models:
        heads.append(f"{m} (ours)")
        csv_head.append(f"{m}_ours")
        if m in paper_tables:
            heads.append(f"{m} (paper {paper_tables[m][2]})")
            csv_head.append(f"{m}_paper")
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    grey_csv = [csv_head]
    for i, d in enumerate(cfg.depths_mm):
        cells, csv_row = [f"{d * 1000:.1f}"], [round(d * 1000, 3)]
        for m in cfg.models:
            ours = next(r["mean_grey"] for r in rows if r["model"] == m and r["depth_um"] == round(d * 1000, 3))
            cells.append(f"{ours:.2f}")
            csv_row.append(round(ours, 4))
            if m in paper_tables:
                paper = paper_tables[m][0][i] if default_grid else None
                cells.append(f"{paper:.2f}" if paper is not None else "–")
                csv_row.append(paper)
        lines.append("| " + " | ".join(cells) + " |")
        grey_csv.append(csv_row)
    std_cells = ["**std over depths**"]
    for m in cfg.models:
        std_cells.append(f"**{summary[m]['mean_grey_std']:.2f}**")
        if m in paper_tables:
            std_cells.append(f"**{paper_tables[m][1]:.2f}**")
    lines.append("| " + " | ".join(std_cells) + " |")
    return "\n".join(lines), grey_csv


def _plot_grey_vs_depth(path: Path, cfg, rows, mc_rows, paper_tables: dict, default_grid: bool, plt) -> None:
    """Mean grey vs depth: ours, the paper's (on its grid) and the Monte Carlo points."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for m, col in zip(cfg.models, ("tab:grey", "tab:brown", "tab:blue", "tab:green", "tab:red", "tab:purple")):
        rs = [r for r in rows if r["model"] == m]
        ax.plot([r["depth_um"] for r in rs], [r["mean_grey"] for r in rs], "o-", color=col, label=f"{m} (ours)")
        if m in paper_tables and default_grid:
            ax.plot(
                [d * 1000 for d in cfg.depths_mm],
                paper_tables[m][0],
                "s--",
                color=col,
                alpha=0.6,
                label=f"{m} (paper {paper_tables[m][2]})",
            )
        mc = [r for r in mc_rows if r["model"] == m]
        if mc:
            ax.plot(
                [r["depth_um"] for r in mc],
                [r["mean_grey"] for r in mc],
                "x",
                ms=10,
                mew=2,
                color=col,
                label=f"{m} (Monte Carlo)",
            )
    ax.set_xlabel("lesion top depth [µm]")
    ax.set_ylabel("mean grey of the lesion crop [0–255]")
    ax.set_title("Mean grey vs lesion depth")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    _save(fig, path, plt)


def _plot_hue_lightness(path: Path, cfg, rows, plt) -> None:
    """Lesion L*, a*/b* and hue angle vs depth."""
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(13, 4))
    for m in cfg.models:
        rs = [r for r in rows if r["model"] == m]
        dep = [r["depth_um"] for r in rs]
        a1.plot(dep, [r["lesion_L"] for r in rs], "o-", label=m)
        a2.plot(dep, [r["lesion_b"] for r in rs], "o-", label=f"{m}: b*")
        a2.plot(dep, [r["lesion_a"] for r in rs], "^:", label=f"{m}: a*")
        a3.plot(dep, [r["lesion_hue_deg"] for r in rs], "o-", label=m)
    a1.set_ylabel("lesion L*")
    a2.axhline(0, color="k", lw=0.8)
    a2.set_ylabel("lesion a*, b*  (b* < 0: bluish)")
    a3.set_ylabel("lesion hue angle h_ab [°]")
    for a in (a1, a2, a3):
        a.set_xlabel("lesion top depth [µm]")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    _save(fig, path, plt)


def _save(fig, path: Path, plt, dpi: int = 120) -> None:
    """Lay out, write and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def sweep_summary_markdown(cfg, rows, grey_md: str, tyndall, mc_rows, analytic_seconds: float, seconds: float) -> str:
    """The report's ``summary.md``: timing, configuration, grey table, lesion colours, Tyndall shift, MC overlay."""
    cfg_d = asdict(cfg)
    md = [
        "# VCT-Derma depth sweep\n",
        f"Simulation and measurement: {analytic_seconds:.1f} s analytic"
        + (f", {seconds - analytic_seconds:.1f} s Monte Carlo" if mc_rows else "")
        + ".\n",
        f"Configuration: `{json.dumps(cfg_d)}`\n",
        "## Mean grey of the lesion crop vs depth\n",
        grey_md,
        "",
        "## Lesion colour vs depth\n",
        "| model | depth [µm] | sRGB | L* | a* | b* | hue [°] | contrast | ΔE00 vs skin | ABCD colours |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['model']} | {r['depth_um']:.1f} | {' '.join(f'{v:.0f}' for v in r['lesion_srgb'])} | "
            f"{r['lesion_L']:.1f} | {r['lesion_a']:.1f} | {r['lesion_b']:.1f} | {r['lesion_hue_deg']:.0f} | "
            f"{r['contrast']:.3f} | {r['delta_e00_lesion_skin']:.1f} | {', '.join(r['abcd_colours'] or []) or '–'} |"
        )
    md += [
        "",
        "## Tyndall shift (lesion b* and hue from the shallowest to the deepest lesion)\n",
        "```json",
        json.dumps(tyndall, indent=1),
        "```",
    ]
    if mc_rows:
        md += [
            "",
            "## Monte Carlo overlay\n",
            "| model | depth [µm] | photons | mean grey (MC) | mean grey (analytic) |",
            "|---|---|---|---|---|",
        ]
        for r in mc_rows:
            ours = next(
                (x["mean_grey"] for x in rows if x["model"] == r["model"] and x["depth_um"] == r["depth_um"]),
                float("nan"),
            )
            md.append(f"| {r['model']} | {r['depth_um']:.1f} | {r['photons']} | {r['mean_grey']:.2f} | {ours:.2f} |")
    return "\n".join(md) + "\n"
