"""``skinoptics trial report RUN/``: Markdown summary, metric plots, a contact sheet and the best device per subgroup.

The best-device table ranks the devices by the spec's ``metrics.metric`` (default ``de00_lesion``: lower is better;
``contrast`` and ``abcd_agree``: higher is better) in every subgroup (all patients, each skin type, each lesion
type). Intervals are a percentile bootstrap over *patients* (resampled with replacement, ``outputs.bootstrap``
times, seeded from the trial seed): every device's mean, the gap between the best and the runner-up (paired: the
same resampled patients for every device), and P(best), the share of resamples in which the best device stays best.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np

from ..errors import SkinOpticsError
from .files import staged_folder
from .manifest import read_meta
from .population import derive_seed
from .results import output_folders, read_results, trial_status

__all__ = ["write_report", "best_device_table", "HIGHER_IS_BETTER"]

HIGHER_IS_BETTER = {"de00_lesion": False, "de00_skin": False, "contrast": True, "abcd_agree": True}
_LABELS = {
    "de00_lesion": "ΔE00 lesion vs truth",
    "de00_skin": "ΔE00 skin vs truth",
    "contrast": "lesion contrast",
    "abcd_agree": "ABCD count agrees with truth",
    "mean_grey": "mean grey of the lesion crop [0-255]",
    "abcd_count": "ABCD colour count",
}


def _matrix(patients: np.ndarray, devices: np.ndarray, values: np.ndarray, dev_names: list[str]):
    """(patients × devices) matrix of a metric (NaN where a patient has no such case)."""
    pid, inv = np.unique(patients, return_inverse=True)
    m = np.full((len(pid), len(dev_names)), np.nan)
    col = {d: i for i, d in enumerate(dev_names)}
    m[inv, [col[d] for d in devices]] = values
    return m


def best_device_table(
    patients, devices, values, groups, dev_names, *, higher_is_better=False, n_boot=1000, seed=0
) -> list[dict]:
    """Best device per subgroup with bootstrap-over-patients intervals (see the module docstring).

    Parameters
    ----------
    patients, devices, values, groups : array_like
        One entry per case: patient id, device name, metric value, subgroup label (a dict label → array of group
        names per case; ``"all"`` → one group).
    dev_names : list of str
        Devices in spec order.

    Returns
    -------
    list of dict
        ``grouping``, ``group``, ``patients``, ``best``, ``mean`` and ``ci`` per device, ``gap`` and ``gap_ci``
        (runner-up − best, in the "worse" direction, so > 0 means the best is better), ``p_best``.
    """
    patients, devices, values = map(np.asarray, (patients, devices, values))
    out = []
    sign = -1.0 if higher_is_better else 1.0
    for grouping, labels in groups.items():
        labels = np.asarray(labels)
        for g in sorted(set(labels.tolist())):
            sel = (labels == g) & np.isfinite(values)
            if not sel.any():
                continue
            m = _matrix(patients[sel], devices[sel], values[sel], dev_names)
            n = m.shape[0]
            rng = np.random.default_rng(derive_seed(seed, "bootstrap", grouping, g))
            idx = rng.integers(0, n, size=(n_boot, n))
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns (a device absent from a group)
                boot = np.nanmean(m[idx], axis=1)  # (B, D)
                mean = np.nanmean(m, axis=0)
            score = sign * mean
            order = [i for i in np.argsort(np.where(np.isfinite(score), score, np.inf)) if np.isfinite(score[i])]
            if not order:
                continue
            b = order[0]
            row = dict(
                grouping=grouping,
                group=g,
                patients=n,
                best=dev_names[b],
                mean={d: float(mean[i]) for i, d in enumerate(dev_names)},
                ci={
                    d: [float(np.nanpercentile(boot[:, i], 2.5)), float(np.nanpercentile(boot[:, i], 97.5))]
                    for i, d in enumerate(dev_names)
                    if np.isfinite(boot[:, i]).any()
                },
                p_best=float(np.mean(np.argmin(np.where(np.isfinite(boot), sign * boot, np.inf), axis=1) == b)),
            )
            if len(order) > 1:
                r = order[1]
                gap = sign * (boot[:, r] - boot[:, b])
                row.update(
                    runner_up=dev_names[r],
                    gap=float(sign * (mean[r] - mean[b])),
                    gap_ci=[float(np.nanpercentile(gap, 2.5)), float(np.nanpercentile(gap, 97.5))],
                )
            out.append(row)
    return out


def _box(ax, data, labels, title, ylabel):
    ax.boxplot([d[np.isfinite(d)] for d in data], showfliers=True, widths=0.6)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(axis="x", labelsize=7, rotation=20)
    ax.grid(alpha=0.3, axis="y")


def _grouped(ax, cols, metric, group_col, dev_names, title):
    groups = sorted(set(cols[group_col].tolist()))
    width = 0.8 / len(dev_names)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:grey")
    for j, d in enumerate(dev_names):
        data, pos = [], []
        for i, g in enumerate(groups):
            v = cols[metric][(cols[group_col] == g) & (cols["device"] == d)]
            data.append(v[np.isfinite(v)])
            pos.append(i + (j - (len(dev_names) - 1) / 2) * width)
        bp = ax.boxplot(
            data, positions=pos, widths=width * 0.9, patch_artist=True, showfliers=False, manage_ticks=False
        )
        for patch in bp["boxes"]:
            patch.set_facecolor(colours[j % len(colours)])
            patch.set_alpha(0.6)
        ax.plot([], [], "s", color=colours[j % len(colours)], alpha=0.6, label=d)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups, fontsize=7, rotation=20)
    ax.set_ylabel(_LABELS.get(metric, metric), fontsize=8)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)


def _columns(table) -> dict:
    cols = {}
    for name in table.column_names:
        arr = table.column(name).to_numpy(zero_copy_only=False)
        cols[name] = arr.astype(float) if arr.dtype.kind in "fiu" else np.asarray(arr, dtype=object).astype(str)
    return cols


def write_report(run_dir, *, out: str | None = None) -> dict:
    """Write the report of a (partly) finished run into ``RUN/report/`` (atomic: a temporary folder, renamed).

    Returns
    -------
    dict
        ``files`` (relative to the report folder), ``best`` (the best-device rows) and ``status``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(run_dir).resolve()
    meta = read_meta(run)
    spec = meta["spec"]
    status = trial_status(run)
    if status["cases_done"] == 0:
        raise SkinOpticsError(f"{run}: no finished cases yet; run `skinoptics trial run --run {run_dir}` first")
    rep = (run / (out or spec["outputs"]["report"])).resolve()
    if run not in rep.parents:
        raise SkinOpticsError(f"{rep}: report folder outside the run folder {run}")
    cols = _columns(read_results(run))
    ok = cols["status"] == "ok"
    if not ok.any():
        first = next(iter(cols["status"]), "")
        raise SkinOpticsError(
            f"{run}: every one of the {len(ok)} finished cases failed, nothing to report; the first "
            f"case's status: {first[:300]}"
        )
    dev_names = [d["name"] for d in spec["devices"]]
    metric = spec["metrics"]["metric"]
    higher = HIGHER_IS_BETTER[metric]
    files = []
    with staged_folder(rep, prefix=".report-", kind="trial-report") as tmp:
        # metric distributions by device
        shown = [m for m in ("de00_lesion", "de00_skin", "contrast", "mean_grey") if np.isfinite(cols[m]).any()]
        fig, axes = plt.subplots(1, len(shown), figsize=(3.3 * len(shown), 3.4), squeeze=False)
        for ax, m in zip(axes[0], shown):
            _box(ax, [cols[m][ok & (cols["device"] == d)] for d in dev_names], dev_names, _LABELS[m], m)
        fig.suptitle(f"{meta['name']}: metric distributions by device ({int(ok.sum())} cases)", fontsize=10)
        fig.tight_layout()
        fig.savefig(tmp / "metrics_by_device.png", dpi=110)
        plt.close(fig)
        files.append("metrics_by_device.png")
        # by skin type and by lesion type
        for group_col, fname, what in (
            ("skin_type", "by_skin_type.png", "skin type"),
            ("lesion_type", "by_lesion_type.png", "lesion type"),
        ):
            sub = {k: v[ok] for k, v in cols.items()}
            fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
            _grouped(axes[0], sub, metric, group_col, dev_names, f"{_LABELS[metric]} by {what}")
            second = "de00_skin" if metric != "de00_skin" else "contrast"
            _grouped(axes[1], sub, second, group_col, dev_names, f"{_LABELS[second]} by {what}")
            fig.tight_layout()
            fig.savefig(tmp / fname, dpi=110)
            plt.close(fig)
            files.append(fname)
        # metric vs lesion depth
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
        for ax, m in zip(axes, (metric, "mean_grey")):
            for d in dev_names:
                sel = ok & (cols["device"] == d)
                ax.plot(cols["lesion_depth_mm"][sel] * 1000, cols[m][sel], "o", ms=3, alpha=0.6, label=d)
            ax.set_xlabel("lesion top depth [µm]")
            ax.set_ylabel(_LABELS[m], fontsize=8)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(tmp / "by_depth.png", dpi=110)
        plt.close(fig)
        files.append("by_depth.png")
        # contact sheet: reference + each device for sample patients (spread over the run)
        n_sheet = spec["outputs"]["contact_sheet"]
        if spec["outputs"]["images"] == "png" and n_sheet:
            f = _contact_sheet(run, spec, cols, ok, dev_names, n_sheet, tmp / "contact_sheet.png")
            if f:
                files.append("contact_sheet.png")
        # best device per subgroup
        groups = {
            "all": np.array(["all"] * len(cols["case_index"])),
            "skin type": cols["skin_type"],
            "lesion type": cols["lesion_type"],
        }
        vals = np.where(ok, cols[metric], np.nan)
        best = best_device_table(
            cols["patient_id"],
            cols["device"],
            vals,
            groups,
            dev_names,
            higher_is_better=higher,
            n_boot=spec["outputs"]["bootstrap"],
            seed=meta["seed"],
        )
        (tmp / "best_device.json").write_text(json.dumps(best, indent=1))
        files.append("best_device.json")
        if best:
            _best_figure(best, dev_names, metric, tmp / "best_device.png")
            files.append("best_device.png")
        md = _markdown(meta, spec, status, cols, ok, dev_names, metric, higher, best, files)
        (tmp / "summary.md").write_text(md)
        files.append("summary.md")
        _write_csv(tmp / "results.csv", cols)
        files.append("results.csv")
    return dict(files=files, best=best, status=status, folder=str(rep))


def _sample_patients(cols, ok, rows: int) -> list[str]:
    """Patients for the contact sheet: skin types in turn, each with the lesion type least shown so far."""
    first: dict = {}
    for p, st, lt in zip(cols["patient_id"][ok], cols["skin_type"][ok], cols["lesion_type"][ok]):
        first.setdefault((st, lt), [])
        if p not in first[(st, lt)]:
            first[(st, lt)].append(p)
    skins, lesions = sorted({k[0] for k in first}), sorted({k[1] for k in first})
    pick, shown = [], {lt: 0 for lt in lesions}
    for i in range(rows * len(skins) * len(lesions)):
        if len(pick) == rows:
            break
        st = skins[i % len(skins)]
        for lt in sorted(lesions, key=lambda x: shown[x]):
            free = [p for p in first.get((st, lt), []) if p not in pick]
            if free:
                pick.append(free[0])
                shown[lt] += 1
                break
    return pick


def _best_figure(best, dev_names, metric, path) -> None:
    """Mean and 95 % bootstrap interval of every device in every subgroup (the trial's result figure)."""
    import matplotlib.pyplot as plt

    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:grey")
    labels = [f"{r['group']}" if r["grouping"] != "all" else "all patients" for r in best]
    fig, ax = plt.subplots(figsize=(7.5, 0.42 * len(best) + 1.4))
    for j, d in enumerate(dev_names):
        y = np.arange(len(best)) + (j - (len(dev_names) - 1) / 2) * 0.22
        m = np.array([r["mean"][d] for r in best])
        lo = np.array([r["ci"].get(d, [np.nan, np.nan])[0] for r in best])
        hi = np.array([r["ci"].get(d, [np.nan, np.nan])[1] for r in best])
        ax.errorbar(m, y, xerr=[m - lo, hi - m], fmt="o", ms=4, capsize=2, color=colours[j % len(colours)], label=d)
    for i, r in enumerate(best):
        ax.text(
            1.01,
            i,
            f"best: {r['best']} (P {r['p_best']:.2f})",
            transform=ax.get_yaxis_transform(),
            fontsize=6,
            va="center",
        )
    ax.set_yticks(range(len(best)), [f"{lab} (n={r['patients']})" for lab, r in zip(labels, best)], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel(f"{_LABELS[metric]}: mean and 95 % bootstrap CI over patients")
    ax.grid(alpha=0.3, axis="x")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=len(dev_names))
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def _contact_sheet(run, spec, cols, ok, dev_names, n_sheet, path) -> bool:
    import matplotlib.pyplot as plt
    from skimage.io import imread

    pick = _sample_patients(cols, ok, max(1, math.ceil(n_sheet / len(dev_names))))
    _, images = output_folders(run, spec)
    fig, axes = plt.subplots(
        len(pick), len(dev_names) + 1, figsize=(1.6 * (len(dev_names) + 1), 1.75 * len(pick)), squeeze=False
    )
    for ax in axes.flat:
        ax.axis("off")
    any_image = False
    for i, p in enumerate(pick):
        for j, d in enumerate(dev_names):
            sel = np.nonzero((cols["patient_id"] == p) & (cols["device"] == d) & ok)[0]
            if not len(sel) or not cols["image"][sel[0]]:
                continue
            img_path = run / cols["image"][sel[0]]
            ax = axes[i, j + 1]
            ax.imshow(imread(img_path), interpolation="nearest")
            de = cols["de00_lesion"][sel[0]]
            ax.set_title(f"{d}\nΔE {de:.1f}" if np.isfinite(de) else d, fontsize=6)
            any_image = True
            ref = img_path.parent / f"reference-{p}.png"
            if ref.is_file():
                axes[i, 0].imshow(imread(ref), interpolation="nearest")
                k = sel[0]
                lib = cols["lesion_library"][k]
                what = lib if lib else f"{cols['lesion_type'][k]} {cols['lesion_depth_mm'][k] * 1000:.0f} µm"
                axes[i, 0].set_title(
                    f"truth {p}\n{cols['skin_type'][k].replace('fitzpatrick-', 'FP ')}, {what}", fontsize=6
                )
    fig.suptitle("Contact sheet: ground truth (left) and each device", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return any_image


def _fmt_ci(m, ci):
    return f"{m:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else f"{m:.2f}"


def _markdown(meta, spec, status, cols, ok, dev_names, metric, higher, best, files) -> str:
    lines = [
        f"# Trial report: {meta['name']}",
        "",
        spec["trial"]["description"],
        "",
        f"- spec hash `{meta['spec_hash'][:16]}`, seed {meta['seed']}, design {spec['trial']['design']}",
        f"- cases done {status['cases_done']} / {status['cases']} (shards {status['shards_done']} / "
        f"{status['shards']}), case errors {status['errors']}",
        f"- patients {meta['patients']}, devices {', '.join(dev_names)}",
        f"- software: {', '.join(f'{k} {v}' for k, v in sorted(meta['versions'].items()))}",
        "",
        "## Metrics by device (mean over cases)",
        "",
        "| device | cases | ΔE00 lesion | ΔE00 skin | ABCD agreement | contrast | mean grey |",
        "|---|---|---|---|---|---|---|",
    ]
    for d in dev_names:
        sel = ok & (cols["device"] == d)
        f = lambda k, sel=sel: f"{np.nanmean(cols[k][sel]):.2f}" if np.isfinite(cols[k][sel]).any() else "–"  # noqa: E731
        lines.append(
            f"| {d} | {int(sel.sum())} | {f('de00_lesion')} | {f('de00_skin')} | {f('abcd_agree')} | "
            f"{f('contrast')} | {f('mean_grey')} |"
        )
    word = "highest" if higher else "lowest"
    lines += [
        "",
        f"## Best device per subgroup ({_LABELS[metric]}, {word} wins)",
        "",
        f"Mean [95 % bootstrap CI over patients, {spec['outputs']['bootstrap']} resamples]; gap = runner-up − "
        "best in the losing direction (CI excluding 0: the ranking holds); P(best): share of resamples where "
        "the best stays best.",
        "",
        "| grouping | group | patients | best | " + " | ".join(dev_names) + " | gap to runner-up | P(best) |",
        "|---|---|---|---|" + "---|" * len(dev_names) + "---|---|",
    ]
    for r in best:
        cells = [_fmt_ci(r["mean"][d], r["ci"].get(d)) if math.isfinite(r["mean"][d]) else "–" for d in dev_names]
        gap = _fmt_ci(r["gap"], r["gap_ci"]) + f" ({r['runner_up']})" if "gap" in r else "–"
        lines.append(
            f"| {r['grouping']} | {r['group']} | {r['patients']} | **{r['best']}** | "
            + " | ".join(cells)
            + f" | {gap} | {r['p_best']:.2f} |"
        )
    errs = cols["status"][~ok]
    if len(errs):
        lines += ["", "## Case errors", ""] + [
            f"- {cols['case_id'][i]}: {cols['status'][i]}" for i in np.nonzero(~ok)[0][:20]
        ]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in files if f.endswith(".png")] + [""]
    return "\n".join(lines)


def _write_csv(path, cols) -> None:
    import csv

    keys = [k for k in cols if k not in ("versions_json", "spec_hash")]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for i in range(len(cols["case_index"])):
            w.writerow([cols[k][i] for k in keys])
