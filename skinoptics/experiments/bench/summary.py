"""The bench's records: Pareto fronts, the recommended configuration, CSV rows and the Markdown summary."""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from pathlib import Path

from ...outputs import follow_umask
from .config import HET_SIZE, REF_DEPTHS_MM, REF_PHOTONS, REFERENCE_SOLVERS, SELF_TOLERANCE

__all__ = ["pareto_front", "recommend", "markdown_table", "summary_markdown", "write_csv", "write_text"]


def pareto_front(rows, x="seconds", y="de_lesion_mean") -> list[int]:
    """Indices of the non-dominated rows (lower ``x`` and lower ``y`` are better; rows with a NaN are left out)."""
    front = []
    rows = [r if math.isfinite(r[x]) and math.isfinite(r[y]) else dict(r, **{x: math.inf, y: math.inf}) for r in rows]
    for i, a in enumerate(rows):
        if not math.isfinite(a[x]):
            continue
        dominated = any(
            (b[x] <= a[x] and b[y] <= a[y]) and (b[x] < a[x] or b[y] < a[y]) for j, b in enumerate(rows) if j != i
        )
        if not dominated:
            front.append(i)
    return front


def recommend(rows):
    """The recommended configuration and its solver.

    Solver: the lowest ΔE00 against MC among the float64, skip-all, eager rows on the finest grid (u81). Then, of
    that solver's float64 skip-all rows whose numerical error ``de_self`` is at most :data:`SELF_TOLERANCE`, the one
    with the fewest wavelengths (run time grows about linearly with them from 64² up; ties: the lower error); its
    float32 twin replaces it when that has the same error (within 0.01) and is faster. Counting wavelengths instead
    of ranking by the measured times keeps the choice stable between runs (the times of equal-size grids differ by
    less than the run-to-run noise).
    """
    base = [r for r in rows if r["skip"] == "all" and not r["compiled"] and r["solver"] not in REFERENCE_SOLVERS]
    cand = [r for r in base if r["grid"] == "u81" and r["dtype"] == "float64"] or base or rows
    solver = min(cand, key=lambda r: r["de_lesion_mean"])["solver"]
    mine = [r for r in base if r["solver"] == solver and r["dtype"] == "float64"] or [
        r for r in rows if r["solver"] == solver
    ]
    ok = [r for r in mine if r["de_self"] <= SELF_TOLERANCE] or [min(mine, key=lambda r: r["de_self"])]
    rec = min(ok, key=lambda r: (r["n_wl"], r["de_self"]))
    twin = next((r for r in base if r["config"] == rec["config"].replace("/float64/", "/float32/")), None)
    if (
        twin is not None
        and abs(twin["de_self"] - rec["de_self"]) <= 0.01
        and twin["seconds_het"] < 0.9 * rec["seconds_het"]
    ):  # faster by more than the run-to-run noise
        rec = twin
    return rec, solver


def write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename (never half written)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
        follow_umask(tmp)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_csv(path, rows) -> None:
    """Rows (dicts) as CSV, the union of their keys as columns in first-seen order (written atomically)."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    write_text(path, buf.getvalue())


def markdown_table(rows, cols) -> list[str]:
    """Markdown table lines: ``cols`` is a list of ``(header, row → cell text)``."""
    head = "| " + " | ".join(c for c, _ in cols) + " |"
    lines = [head, "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(f(r) for _, f in cols) + " |")
    return lines


def _ms(r) -> str:
    """Time of the 4 validation images [ms]."""
    return f"{r['seconds'] * 1000:.1f}"


def _mh(r) -> str:
    """Time of one heterogeneous image [ms]."""
    return f"{r['seconds_het'] * 1000:.0f}"


def summary_markdown(
    rows,
    front,
    front_self,
    skip_rows,
    timing,
    compiled,
    mc,
    machine,
    quick,
    rec,
    solver,
    ref_key,
    device,
    compile_error=None,
    mc_ref_name: str = "skinoptics/data/mc_images_ref_v2.pt",
):
    """The bench's ``summary.md``: headline, then one section per table. Returns ``(text, speed-up over MC, MC
    reference time [s] extrapolated from the fresh MC run)``."""
    by = {r["config"]: r for r in rows}
    L, speedup, mc_ref_s = _headline(rows, rec, solver, mc, machine, quick, ref_key, device, mc_ref_name)
    L += _grid_section(rows, by)
    L += _reference_section(rows, by, solver)
    L += _float32_section(rows, by)
    L += _skip_sections(rows, skip_rows)
    L += _pareto_sections(rows, front, front_self)
    L += _scaling_section(timing, device)
    L += _compiled_section(compiled)
    L += _not_covered(timing, device, compile_error)
    return "\n".join(L) + "\n", speedup, mc_ref_s


def _headline(rows, rec, solver, mc, machine, quick, ref_key, device, mc_ref_name):
    """Title, machine, scene and the headline paragraph; also returns the speed-up over MC and the MC time [s]."""
    L: list[str] = []
    n_img = rec["images"]
    ms, mh = _ms, _mh
    p8 = next((r for r in rows if r["config"] == f"{solver}/p8/float64/skip-all"), None)
    mc_floor = (
        ""
        if p8 is None
        else (
            f" The MC colour is taken with the projected quadrature on the MC's 8 uniform wavelengths (grid p8), whose "
            f"numerical error on this scene is {p8['de_self']:.2f} ΔE00 for {solver} (p95): every ΔE00 against MC "
            "carries up to about that much from the MC's own spectral sampling."
        )
    )
    mc_ref_s = mc["mc_seconds_per_photon"] * ref_key["photons"] * n_img  # the reference's own photon count
    speedup = mc_ref_s / rec["seconds"]
    gpu = machine["gpu"] if device != "cpu" else f"{machine['gpu']} (CPU run; no GPU rows were made)"
    L += [
        f"# skinoptics bench{' (--quick)' if quick else ''}",
        "",
        f"Machine: {machine['cpu']}, {machine['logical_cores']} logical cores, torch {machine['torch']} on "
        f"{machine['torch_threads']} thread(s), device {device}, GPU: {gpu}, Python {machine['python']}, "
        f"{machine['date_utc']} UTC.",
        "",
        "Scene: the image-validation lesion (Model 2, 6 mm field, "
        f"{ref_key['px']}² px, lesion radius {ref_key['r']} mm, depths "
        f"{', '.join(f'{d * 1000:.1f}' for d in REF_DEPTHS_MM)} µm, cross-polarised), MC reference "
        f"`{mc_ref_name}` ({ref_key['photons']} photons per depth, 8 wavelengths). Grid names: "
        "`u<n>` uniform + trapezoid, `p<n>` uniform + projected quadrature, `c<n>` camera-matched nodes + projected "
        "(see `skinoptics bench --help` / the module docstring).",
        "",
        "## Headline",
        "",
        f"Recommended default: **{rec['config']}** ({rec['n_wl']} wavelengths). Against the MC images: ΔE00 of the "
        f"lesion-core mean colour {rec['de_lesion_mean']:.2f} (mean of the depths; max {rec['de_lesion_max']:.2f}), "
        f"per-pixel p95 {rec['de_pixel_p95_max']:.2f} (MC per-pixel noise floor, p95: {rec['mc_noise_mean']:.2f}), "
        f"mean-grey error {rec['grey_abs_err_mean']:.2f}/255. Its numerical error against the converged "
        f"{solver} render (1 nm, float64, no skip rules): p95 ΔE00 {rec['de_self']:.3f} (max "
        f"{rec['de_self_max']:.3f}). The {n_img} validation images (24²) take {ms(rec)} ms; one {HET_SIZE}² heterogeneous "
        f"image {mh(rec)} ms.",
        "",
        f"Speed-up over MC: **{speedup:,.0f}×**, measured in this run: a fresh MC run of {mc['mc_fresh_photons']} "
        f"photons ({mc['mc_fresh_seconds']:.1f} s, 1 thread), extrapolated linearly to the reference's "
        f"{n_img} × {ref_key['photons']} photons = {mc_ref_s:.0f} s, against {ms(rec)} ms (at the "
        f"{REF_PHOTONS} photons per depth of `--regenerate-mc`: {speedup * REF_PHOTONS / ref_key['photons']:,.0f}×).",
        "",
        f"Why: the solver {solver} has the lowest ΔE00 against MC at the finest grid (u81, float64); among its "
        f"grids this one needs the fewest wavelengths for a numerical error (p95 per-pixel ΔE00 against the "
        f"converged render) of at most {SELF_TOLERANCE}, well below a just-noticeable difference and below the "
        f"solver's own error against MC (run time grows about linearly with the wavelengths); float32 is taken where "
        f"it gives the same error more than 10 % faster. Caveats: the MC noise of the lesion-core mean colour is {rec['mc_noise_core_mean']:.2f} ΔE00 "
        "(two independent MC halves / √2, mean over depths), so the MC comparison ranks the solvers but cannot rank "
        f"spectral grids or dtypes; those are ranked by the numerical error. Speed is ranked by the time of one "
        f"{HET_SIZE}² heterogeneous image (per-pixel costs dominate from this size up; the 24² validation scene is "
        "collapsed by the skip rules to a few columns); times vary by ~10 % run to run." + mc_floor,
        "",
    ]
    return L, speedup, mc_ref_s


def _grid_section(rows, by) -> list[str]:
    """ΔE00 vs MC / numerical error / time per spectral grid and solver (float64, skip rules on)."""
    mh = _mh
    L: list[str] = []
    solvers = [s for s in dict.fromkeys(r["solver"] for r in rows) if s not in REFERENCE_SOLVERS]
    grids = list(
        dict.fromkeys(
            r["grid"]
            for r in rows
            if r["skip"] == "all" and r["dtype"] == "float64" and r["solver"] not in REFERENCE_SOLVERS
        )
    )
    L += [
        f"## Spectral sampling (float64, skip rules on): ΔE00 vs MC / numerical error p95 / {HET_SIZE}² time [ms]",
        "",
        "| grid | λ | " + " | ".join(solvers) + " |",
        "|---|---|" + "---|" * len(solvers),
    ]
    for g in grids:
        cells = []
        for s in solvers:
            r = by.get(f"{s}/{g}/float64/skip-all")
            cells.append(f"{r['de_lesion_mean']:.2f} / {r['de_self']:.3f} / {mh(r)}" if r else "–")
        nwl = next(r["n_wl"] for r in rows if r["grid"] == g)
        L.append(f"| {g} | {nwl} | " + " | ".join(cells) + " |")
    L.append("")
    return L


def _reference_section(rows, by, solver) -> list[str]:
    """The reference 1-D solver(s) on the validation scene, against the recommended solver."""
    ms = _ms
    L: list[str] = []
    refs = [r for r in rows if r["solver"] in REFERENCE_SOLVERS]
    if refs:
        L += [
            "## Reference 1-D solver on the 24² validation scene (not timed on images: a 64² heterogeneous image "
            "takes minutes)",
            "",
            "Radiative transport by adding-doubling in each pixel column, with the same lateral-spread and camera "
            "model: its distance to MC bounds what a better 1-D solver alone could gain.",
            "",
        ]
        L += markdown_table(
            refs,
            [
                ("config", lambda r: r["config"]),
                ("4×24² time [ms]", ms),
                ("ΔE00 vs MC", lambda r: f"{r['de_lesion_mean']:.2f}"),
                ("max", lambda r: f"{r['de_lesion_max']:.2f}"),
                ("|grey err|", lambda r: f"{r['grey_abs_err_mean']:.2f}"),
                (
                    f"{solver} on the same grid",
                    lambda r: (lambda t: f"{t['de_lesion_mean']:.2f}" if t else "–")(
                        by.get(r["config"].replace(r["solver"], solver, 1))
                    ),
                ),
            ],
        )
        L.append("")
    return L


def _float32_section(rows, by) -> list[str]:
    """float32 rows against their float64 twins."""
    mh = _mh
    L: list[str] = []
    f32 = [r for r in rows if r["dtype"] == "float32"]
    if f32:
        L += ["## float32 against float64 (skip rules on)", ""]
        L += markdown_table(
            f32,
            [
                ("config", lambda r: r["config"]),
                (f"{HET_SIZE}² time [ms]", mh),
                (
                    "float64 time [ms]",
                    lambda r: (
                        mh(by[r["config"].replace("float32", "float64")])
                        if r["config"].replace("float32", "float64") in by
                        else "–"
                    ),
                ),
                ("ΔE00 vs MC", lambda r: f"{r['de_lesion_mean']:.2f}"),
                ("numerical p95", lambda r: f"{r['de_self']:.3f}"),
            ],
        )
        L.append("")
    return L


def _skip_sections(rows, skip_rows) -> list[str]:
    """Skip rules at 24² and one at a time on the larger scene."""
    ms, mh = _ms, _mh
    L: list[str] = []
    sk = [r for r in rows if r["skip"] != "all"]
    if sk:
        L += ["## Skip rules at 24² (the validation scene, float64)", ""]
        L += markdown_table(
            sk,
            [
                ("config", lambda r: r["config"]),
                ("4×24² time [ms]", ms),
                (f"{HET_SIZE}² time [ms]", mh),
                ("ΔE00 vs MC", lambda r: f"{r['de_lesion_mean']:.2f}"),
                ("max ΔE00 vs skip-all", lambda r: f"{r.get('de_vs_skip_all_max', float('nan')):.1e}"),
            ],
        )
        L.append("")
    if skip_rows:
        t = skip_rows[0]
        L += [
            f"## Skip rules one at a time at {t['size']} ({t['solver']}, {t['grid']}, {t['dtype']}, the "
            "validation scene at the deepest depth)",
            "",
        ]
        L += markdown_table(
            skip_rows,
            [
                ("skip", lambda r: r["skip"]),
                ("time [s]", lambda r: f"{r['seconds']:.3f}"),
                ("max ΔE00 vs all off", lambda r: f"{r['de_vs_all_off_max']:.2e}"),
                ("columns", lambda r: str(r["columns_solved"])),
                ("slabs", lambda r: f"{r['slabs_solved']}/{r['slabs']}"),
                ("wavelengths", lambda r: str(r["wavelengths_solved"])),
            ],
        )
        L.append("")
    return L


def _pareto_sections(rows, front, front_self) -> list[str]:
    """The two Pareto fronts (time vs ΔE00 vs MC, time vs numerical error)."""
    ms, mh = _ms, _mh
    L: list[str] = []
    L += ["## Pareto front (time vs ΔE00 vs MC)", ""]
    cols = [
        ("config", lambda r: r["config"]),
        (f"{HET_SIZE}² time [ms]", mh),
        ("4×24² time [ms]", ms),
        ("ΔE00 lesion mean", lambda r: f"{r['de_lesion_mean']:.2f}"),
        ("max", lambda r: f"{r['de_lesion_max']:.2f}"),
        ("per-pixel p95", lambda r: f"{r['de_pixel_p95_max']:.2f}"),
        ("|grey err|", lambda r: f"{r['grey_abs_err_mean']:.2f}"),
        ("numerical p95", lambda r: f"{r['de_self']:.3f}"),
        ("dev Rd median", lambda r: f"{r['dev_median']:.3f}"),
        ("dev Rd p95", lambda r: f"{r['dev_p95']:.3f}"),
    ]
    L += markdown_table(sorted((rows[i] for i in front), key=lambda r: r["seconds_het"]), cols)
    L += ["", "## Pareto front (time vs numerical error)", ""]
    L += markdown_table(sorted((rows[i] for i in front_self), key=lambda r: r["seconds_het"]), cols)
    L += ["", "All rows: `bench_errors.csv` (per depth: `bench_errors_per_depth.csv`).", ""]
    return L


def _scaling_section(timing, device) -> list[str]:
    """Scaling rows: time and peak memory per solver, size and mode."""
    L: list[str] = []
    if timing:
        t = timing[0]
        L += [
            f"## Scaling (heterogeneous scene, grid {t['grid']}, {t['dtype']}, skip rules on, {device}; one fresh "
            "process per solver and mode, sizes in increasing order, peak = the process's high-water mark)",
            "",
        ]
        L += markdown_table(
            timing,
            [
                ("solver", lambda r: r["solver"]),
                ("size", lambda r: r["size"]),
                ("mode", lambda r: r["mode"]),
                (
                    "time [s]",
                    lambda r: (
                        f"{r['seconds']:.3f}"
                        if math.isfinite(r["seconds"])
                        else r.get("skipped", r.get("error", "failed"))
                    ),
                ),
                ("peak memory [MB]", lambda r: f"{r['peak_mb']:.0f}" if math.isfinite(r["peak_mb"]) else "–"),
            ],
        )
        L.append("")
    return L


def _compiled_section(compiled) -> list[str]:
    """Eager against compiled."""
    L: list[str] = []
    if compiled:
        c = compiled[0]
        L += [
            f"## Eager against compiled (torch.compile of the 1-D solver; {c['solver']}, grid {c['grid']}, "
            f"{c['dtype']}, forward, one process)",
            "",
        ]
        L += markdown_table(
            compiled,
            [
                ("size", lambda r: r["size"]),
                ("eager [s]", lambda r: f"{r['eager_seconds']:.3f}"),
                ("first compiled call [s]", lambda r: f"{r['first_compiled_seconds']:.1f}"),
                ("compiled [s]", lambda r: f"{r['compiled_seconds']:.3f}"),
                ("eager/compiled", lambda r: f"{r['speedup']:.2f}×"),
                ("max |Δ linear|", lambda r: f"{r['max_abs_diff_linear']:.1e}"),
            ],
        )
        L += [
            "",
            "The first compiled call includes compilation (once per process and layer count); compiled rows "
            "are not in the error table (compiling each 24² configuration would cost more than the whole error "
            "side); the result equals eager to the difference shown.",
            "",
        ]
    return L


def _not_covered(timing, device, compile_error) -> list[str]:
    """What the run did not cover."""
    L: list[str] = []
    L += [
        "## Not covered",
        "",
        "- GPU rows: no GPU was available to this run (`skinoptics bench --device cuda` runs the same benchmark "
        "on one)."
        if device == "cpu"
        else f"- Device: {device}.",
        "- The dev-set Rd errors are read from `benchmarks/solvers_accuracy.json`, not re-measured.",
        "- The error side compares 24² images (the size of the MC reference); larger images are timed, not "
        "compared with MC.",
        "- Compiled configurations are timed (eager against compiled above), not in the error table."
        if compile_error is None
        else f"- The eager-against-compiled run failed: {compile_error}.",
    ]
    skipped = [r for r in timing if r.get("skipped")]
    if skipped:
        L.append(
            "- Scaling rows skipped by the per-row budget of the default run: "
            + "; ".join(f"{r['solver']} {r['size']} {r['mode']} ({r['skipped']})" for r in skipped)
            + "."
        )
    L += [
        "",
        "Regenerate: `skinoptics bench --out benchmarks/bench_results` (the converged MC reference: "
        "`python benchmarks/mc_image_reference.py`, ~14 min of one core; `--regenerate-mc` makes a quick "
        f"{REF_PHOTONS}-photon one in the output folder instead).",
    ]
    return L
