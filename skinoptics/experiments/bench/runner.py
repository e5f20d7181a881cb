"""``run_bench``: the whole benchmark, error side then speed side, and its records."""

from __future__ import annotations

import json
import time
from pathlib import Path

from ...errors import SkinOpticsError, ValidationError
from .config import (
    BENCH_SOLVERS,
    DEFAULT_DEV_ACCURACY,
    DEFAULT_OUT,
    MC_REF,
    REF_DEPTHS_MM,
    REF_PHOTONS,
    ROW_BUDGET_S,
    SCALING_DTYPE,
    SCALING_GRID,
    error_configs,
    progress_write,
)
from .plots import write_plots
from .scene import ErrorScene, dev_errors, error_rows, skip_rule_rows
from .summary import pareto_front, recommend, summary_markdown, write_csv, write_text
from .timing import machine_info, mc_timing, run_child, timing_rows

__all__ = ["run_bench"]


def _shown_path(path: Path) -> str:
    """How the summary names the MC reference: the shipped copy by its place in the package, else the path."""
    return f"skinoptics/data/{MC_REF.name}" if Path(path) == MC_REF else str(path)


def run_bench(
    quick: bool = False,
    out_dir=DEFAULT_OUT,
    *,
    mc_ref=None,
    regenerate_mc: bool = False,
    device: str = "cpu",
    full: bool = False,
    progress: bool = True,
    dev_accuracy=DEFAULT_DEV_ACCURACY,
) -> dict:
    """Run the benchmark and write CSV/JSON rows, ``pareto.png``, ``scaling.png`` and ``summary.md`` to ``out_dir``.

    Parameters
    ----------
    quick : bool
        Smoke run (< 1 min): 2 depths, 6 configurations, one 64² scaling row per mode, no compilation.
    out_dir : path
        Output folder (created); default ``bench_results`` in the current directory.
    mc_ref : path, optional
        Cached MC reference (``.pt`` written by :func:`run_image_validation`). Default: the copy shipped as package
        data (:data:`MC_REF`), or ``out_dir/mc_images_ref.pt`` with ``regenerate_mc``. Installed code never writes
        into the package: to update the shipped copy, copy the regenerated file there by hand.
    regenerate_mc : bool
        Re-run the MC reference (~25 min) into ``mc_ref`` first.
    device : str
        Torch device of the analytic renders (``"cpu"``, ``"cuda"``); the MC always runs on the CPU.
    full : bool
        Run every scaling row even where its predicted time exceeds the default run's per-row budget
        (:data:`ROW_BUDGET_S`).
    dev_accuracy : path, optional
        JSON record of the solvers' 1-D error on the MCML dev set (its ``dev_summary``), read for the ``dev_median`` /
        ``dev_p95`` columns; default ``benchmarks/solvers_accuracy.json`` in the current directory. Absent or None:
        those columns are NaN.

    Returns
    -------
    dict
        ``rows``, ``per_depth``, ``skip_rows``, ``timing``, ``compiled``, ``mc``, ``machine``, ``recommended``,
        ``speedup_vs_mc``, ``files``.
    """
    import torch

    torch.set_num_threads(1)
    if device != "cpu" and not (device.startswith("cuda") and torch.cuda.is_available()):
        raise ValidationError(
            "device", device, "'cpu', or 'cuda[:i]' on a machine with a CUDA GPU", source="skinoptics bench"
        )
    out = Path(out_dir)
    mc_ref = _mc_reference(mc_ref, out, regenerate_mc, progress)
    machine = machine_info(1, device)
    out.mkdir(parents=True, exist_ok=True)
    dev = dev_errors(Path(dev_accuracy)) if dev_accuracy is not None else {}
    t_start = time.perf_counter()
    scene = ErrorScene(mc_ref, REF_DEPTHS_MM[::3] if quick else REF_DEPTHS_MM, device)
    rows, per_depth = _error_side(scene, quick, dev, machine, progress)
    phases = dict(error_side=time.perf_counter() - t_start)
    front = pareto_front(rows, x="seconds_het")
    front_self = pareto_front(rows, x="seconds_het", y="de_self")
    for i, r in enumerate(rows):
        r["pareto"], r["pareto_numerical"] = i in front, i in front_self
    rec, solver = recommend(rows)
    if progress:
        print(f"recommended: {rec['config']}\nskip rules one at a time:", flush=True)
    skip_rows = skip_rule_rows(scene, solver, rec["grid"], rec["dtype"], 64 if quick else 256, machine, progress)
    timing = _scaling_rows(solver, quick, full, machine, device, progress)
    compiled, compile_error = ([], None) if quick else _compiled_rows(solver, machine, device, progress)
    phases["skip_scaling_compiled"] = time.perf_counter() - t_start - phases["error_side"]
    mc = mc_timing(scene, 2000 if quick else 10_000)
    text, speedup, mc_ref_s = summary_markdown(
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
        scene.key,
        device,
        compile_error,
        mc_ref_name=_shown_path(mc_ref),
    )
    mc.update(mc_reference_seconds_extrapolated=mc_ref_s)
    result = dict(
        machine=machine,
        quick=quick,
        rows=rows,
        per_depth=per_depth,
        skip_rows=skip_rows,
        timing=timing,
        compiled=compiled,
        compile_error=compile_error,
        mc=mc,
        recommended=rec["config"],
        speedup_vs_mc=speedup,
        bench_seconds=time.perf_counter() - t_start,
        phase_seconds=phases,
    )
    result["files"] = _write_records(out, result, text, front, front_self, rec)
    if progress:
        print(text)
        print(f"bench took {result['bench_seconds']:.0f} s; wrote {out}")
    return result


def _mc_reference(mc_ref, out: Path, regenerate: bool, progress: bool) -> Path:
    """The MC reference path (shipped package data by default); regenerated first (~25 min) when asked."""
    mc_ref = Path(mc_ref) if mc_ref is not None else (out / "mc_images_ref.pt" if regenerate else MC_REF)
    if regenerate:
        from ..validate_images import ImageValidationConfig, run_image_validation

        mc_ref.parent.mkdir(parents=True, exist_ok=True)
        if mc_ref.exists():
            mc_ref.unlink()
        run_image_validation(
            ImageValidationConfig(depths_mm=REF_DEPTHS_MM, photons=REF_PHOTONS, pixels=24),
            mc_cache=mc_ref,
            progress=progress,
            verbose=False,
        )
    if not mc_ref.is_file():
        raise SkinOpticsError(f"MC reference {mc_ref} is missing; run `skinoptics bench --regenerate-mc`")
    return mc_ref


def _error_side(scene, quick: bool, dev: dict, machine: dict, progress: bool):
    """Phase 1: every solver × grid; phase 2: the variants of the solver phase 1 recommends. ``(rows, per_depth)``."""
    repeats = 1 if quick else 3
    configs = error_configs(quick)
    if progress:
        print(f"error side, phase 1: {len(configs)} configurations × {len(scene.depths)} depths", flush=True)
    rows, per_depth = error_rows(scene, configs, repeats, dev, machine, progress)
    _, solver = recommend(rows)
    configs = error_configs(quick, solver)
    if progress:
        print(f"error side, phase 2 ({solver}): {len(configs)} configurations", flush=True)
    rows2, per_depth2 = error_rows(scene, configs, repeats, dev, machine, progress)
    return rows + rows2, per_depth + per_depth2


def _scaling_rows(solver: str, quick: bool, full: bool, machine: dict, device: str, progress: bool) -> list[dict]:
    """The recommended solver at 64²…1024² and the others at 64², 256², 1024², forward and forward+backward."""
    if progress:
        print("scaling:", flush=True)
    if quick:
        plan = [(solver, (64,), False), (solver, (64,), True)]
    else:
        others = [s for s in BENCH_SOLVERS if s != solver]
        plan = [(solver, (64, 128, 256, 512, 1024), b) for b in (False, True)]
        plan += [(s, (64, 256, 1024), b) for s in others for b in (False, True)]  # budget-guarded
    return timing_rows(plan, SCALING_GRID, SCALING_DTYPE, machine, device, None if full else ROW_BUDGET_S, progress)


def _compiled_rows(solver: str, machine: dict, device: str, progress: bool):
    """Eager against compiled at 256² in a fresh process: ``(rows, error text or None)``."""
    if progress:
        print("eager vs compiled:", flush=True)
    res, err = run_child(
        "compile_child",
        dict(solver=solver, grid=SCALING_GRID, dtype=SCALING_DTYPE, sizes=[256], repeats=2, device=device),
        1800,
    )
    compiled = [dict(solver=solver, grid=SCALING_GRID, dtype=SCALING_DTYPE, **r, **machine) for r in (res or [])]
    if progress:
        if err:
            print(f"  compiled run failed: {err}", flush=True)
        for r in compiled:
            progress_write(
                f"  {r['size']:<9} eager {r['eager_seconds']:.3f} s  compiled {r['compiled_seconds']:.3f} s"
                f" (first call {r['first_compiled_seconds']:.1f} s)  max |Δ| {r['max_abs_diff_linear']:.1e}"
            )
    return compiled, err or None


def _write_records(out: Path, result: dict, text: str, front, front_self, rec) -> list[str]:
    """CSV rows, ``bench.json``, the figures and ``summary.md`` (each written atomically); returns the paths."""
    rows, compiled = result["rows"], result["compiled"]
    write_csv(out / "bench_errors.csv", rows)
    write_csv(out / "bench_errors_per_depth.csv", result["per_depth"])
    write_csv(out / "bench_skip_rules.csv", result["skip_rows"])
    write_csv(out / "bench_scaling.csv", result["timing"])
    if compiled:
        write_csv(out / "bench_compiled.csv", compiled)
    elif (out / "bench_compiled.csv").exists():
        (out / "bench_compiled.csv").unlink()
    write_text(out / "bench.json", json.dumps(result, indent=1, default=str))
    write_plots(out, rows, front, front_self, result["timing"], rec)
    write_text(out / "summary.md", text)
    names = [
        "bench_errors.csv",
        "bench_errors_per_depth.csv",
        "bench_skip_rules.csv",
        "bench_scaling.csv",
        "bench.json",
        "pareto.png",
        "scaling.png",
        "summary.md",
    ] + (["bench_compiled.csv"] if compiled else [])
    return [str(out / f) for f in names]
