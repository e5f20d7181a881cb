"""The design report: optimised spectrum, objective vs iterations, held-out trial, CRB per device and vs bands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .data import CRB_PARAMETERS

__all__ = ["write_design_report"]

_LIT = (
    "Literature: 10-20 bands reproduce the oxygenation maps of 101-band hyperspectral data (Ayala et al. 2022); "
    "about 5 selected wavelengths suffice for oxygenation (Appl. Sci. 2022)."
)


def _fmt(m, ci):
    return f"{m:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def _save(fig, path: Path, files: list) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path.name)


def _figures(meta, held, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    wl = np.array(meta["wavelengths_nm"])
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    E = np.array(meta["illuminant"])
    for spec_k, w in zip(np.array(meta["led_spectra"]), meta["weights"]):
        if w > 1e-4:
            ax.plot(wl, w * spec_k, lw=0.8, alpha=0.6)
    ax.plot(wl, E, "k", lw=2, label="optimised illuminant")
    start = np.array(meta["start_illuminant"])
    ax.plot(wl, start, "--", color="grey", label=f"start ({meta['start_name']})")
    ax.set_xlabel("wavelength [nm]")
    ax.set_ylabel("relative power [1/nm] (unit total power)")
    ax.legend(fontsize=8)
    ax.set_title(f"optimised spectrum, sensor {meta['sensor']}")
    _save(fig, out / "spectrum.png", files)

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for sensor, hist in meta["history"].items():
        ax.plot([h["total"] for h in hist], label=f"{sensor}: objective")
        ax.plot([h["de00_lesion"] for h in hist], ":", label=f"{sensor}: ΔE00 lesion")
    ax.set_xlabel("iteration")
    ax.set_ylabel("training objective")
    ax.legend(fontsize=7)
    _save(fig, out / "objective.png", files)

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ks = [int(k) for k in held["bands"]]
    for budget, style in (("per_band_full_well", "-o"), ("fixed_photons", "--s")):
        vals = np.array([held["bands"][str(k)][budget] for k in ks])
        for j, name in enumerate(CRB_PARAMETERS[:3]):
            ax.semilogy(ks, vals[:, j], style, ms=3, color=f"C{j}", label=f"{name} ({budget.replace('_', ' ')})")
    ax.axvspan(10, 20, color="0.9", zorder=0)
    ax.axvline(5, color="0.6", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("number of bands (sequential frames, panchromatic sensor)")
    ax.set_ylabel("median relative CRB per pixel")
    ax.legend(fontsize=6)
    _save(fig, out / "crb_bands.png", files)

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    cols = held["cases"]
    names = list(dict.fromkeys(cols["device"]))
    data = [[v for v, d in zip(cols[held["metric"]], cols["device"]) if d == n] for n in names]
    ax.boxplot(data, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, fontsize=7)
    labels = {"de00_lesion": "lesion ΔE00 vs ground truth (CIEDE2000)", "de00_skin": "skin ΔE00 vs ground truth"}
    ax.set_ylabel(labels.get(held["metric"], held["metric"]))
    ax.set_title("held-out patients (one box per device; lower is better)")
    _save(fig, out / "heldout.png", files)
    return files


def write_design_report(run_dir, spec, out: Path | None = None) -> dict:
    """Write ``summary.md`` and the figures into ``run_dir/<outputs.report>`` (or ``out``); returns the files."""
    import torch

    from ..imaging.camera.data import load_illuminant
    from .basis import unit_power

    run = Path(run_dir)
    meta = json.loads((run / "design.json").read_text())
    held = json.loads((run / "heldout.json").read_text())
    folder = Path(out) if out is not None else run / spec.data["outputs"]["report"]
    folder.mkdir(parents=True, exist_ok=True)
    wl = torch.tensor(meta["wavelengths_nm"], dtype=torch.float64)
    start = spec.start_device
    meta["start_illuminant"] = unit_power(load_illuminant(start["illuminant"], wl), wl).tolist()
    meta["start_name"] = start["illuminant"]
    files = _figures(meta, held, folder)
    metric = held["metric"]
    rows = [r for r in held["ranking"] if r["grouping"] == "all"]
    lines = [
        f"# Design `{spec.name}`: {spec.data['design']['description']}",
        "",
        f"Trained on {spec.data['population']['train_patients']} patients, evaluated on "
        f"{spec.data['population']['test_patients']} held-out patients and noise seeds (trial "
        f"`{spec.trial.name}`, its stock devices). Chosen sensor: {meta['sensor']}; exposure "
        f"{meta['exposure']:.3f}; extinction ratio {meta['extinction_ratio']:.2e}. Run time "
        f"{meta['timings']['total_s']:.0f} s.",
        "",
        "## Held-out trial (mean; for the ranking metric with its 95 % bootstrap interval over patients)",
        "",
        "| device | " + " | ".join(["ΔE00 lesion", "ΔE00 skin", "contrast"]) + " |",
        "|---|---|---|---|",
    ]
    cols = held["cases"]
    ci = rows[0]["ci"] if rows else {}
    for name in dict.fromkeys(cols["device"]):
        cells = []
        for m in ("de00_lesion", "de00_skin", "contrast"):
            v = np.array([x for x, d in zip(cols[m], cols["device"]) if d == name])
            cells.append(_fmt(v.mean(), ci[name]) if m == metric and name in ci else f"{v.mean():.3f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", f"Ranking by {metric}: " + ", ".join(f"{r['best']} best (p_best {r['p_best']:.2f})" for r in rows)]
    lines += ["", f"Paired gain of the optimised design over the best stock device ({held['best_stock']}):", ""]
    for m, g in held["gain"].items():
        verdict = "interval excludes 0" if g["ci"][0] > 0 or g["ci"][1] < 0 else "interval includes 0"
        lines.append(f"- {m}: {_fmt(g['gain'], g['ci'])} ({'> 0 = better'}; {verdict})")
    lines += [
        "",
        "Best device per subgroup:",
        "",
        "| grouping | group | best | gap to runner-up |",
        "|---|---|---|---|",
    ]
    for r in held["ranking"]:
        gap = _fmt(r["gap"], r["gap_ci"]) if "gap" in r else "–"
        lines.append(f"| {r['grouping']} | {r['group']} | {r['best']} | {gap} |")
    lines += [
        "",
        "## Estimability: median relative Cramér-Rao bound per pixel (held-out patients)",
        "",
        "| device | " + " | ".join(CRB_PARAMETERS) + " |",
        "|---|" + "---|" * len(CRB_PARAMETERS),
    ]
    for name, v in held["crb_median"].items():
        lines.append(f"| {name} | " + " | ".join(f"{x:.3g}" for x in v) + " |")
    lines += ["", "## CRB vs number of bands", "", _LIT, "", "| bands | " + " | ".join(CRB_PARAMETERS[:3]) + " |"]
    lines.append("|---|---|---|---|")
    for k, v in held["bands"].items():
        lines.append(f"| {k} | " + " | ".join(f"{x:.3g}" for x in v["per_band_full_well"][:3]) + " |")
    lines += ["", "Figures: " + ", ".join(f"[{f}]({f})" for f in files), ""]
    (folder / "summary.md").write_text("\n".join(lines))
    return dict(folder=str(folder), files=files + ["summary.md"])
