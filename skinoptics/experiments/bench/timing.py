"""The bench's timing side: machine record, fresh-subprocess scaling and compile runs, the fresh MC run."""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time

from .config import BENCH_DEVICE, progress_write
from .scene import het_scene, sync_device

__all__ = ["machine_info", "peak_mb", "timing_child", "compile_child", "run_child", "timing_rows", "mc_timing"]


def machine_info(threads: int = 1, device: str = "cpu") -> dict:
    """CPU model, logical cores, torch threads, torch/python versions, device and GPU (if any), UTC date."""
    import torch

    cpu = platform.processor() or "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    return dict(
        cpu=cpu,
        logical_cores=os.cpu_count(),
        torch_threads=threads,
        torch=torch.__version__,
        cuda=torch.version.cuda or "none",
        python=platform.python_version(),
        device=device,
        gpu=gpu,
        date_utc=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
    )


def peak_mb(device) -> float:
    import torch

    if str(device).startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2**20
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def timing_child(cfg: dict) -> list[dict]:
    """Run in a fresh process: time the heterogeneous render of one solver and mode at increasing sizes; report
    wall time and peak memory [MB] per size. The peak is the process's high-water mark after that size (VmHWM; on a
    GPU the peak allocation of that size); as the sizes increase it is the size's own peak. A size whose predicted
    time (the previous size's, scaled by the pixel count) exceeds ``cfg["budget_s"]`` is skipped."""
    import torch

    from ...imaging import Dermatoscope

    torch.set_num_threads(1)
    device = cfg.get("device", "cpu")
    backward, budget, out, prev = cfg["backward"], cfg.get("budget_s"), [], None
    for n in cfg["sizes"]:
        if budget is not None and prev is not None and prev[1] * (n / prev[0]) ** 2 > budget:
            pred = prev[1] * (n / prev[0]) ** 2
            out.append(
                dict(
                    n=n,
                    seconds=float("nan"),
                    peak_mb=float("nan"),
                    finite=False,
                    skipped=f"predicted {pred:.0f} s > {budget:.0f} s budget (run with --full)",
                )
            )
            continue
        model, cam, maps = het_scene(n, cfg["grid"], cfg["dtype"], device)
        scope = Dermatoscope.from_device(BENCH_DEVICE, camera=cam, method=cfg["solver"])
        if str(device).startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()
        times = []
        for _ in range(2 if n < 256 else 1):
            m = {k: (v.clone().requires_grad_() if backward and k != "lesion_mask" else v) for k, v in maps.items()}
            t0 = time.perf_counter()
            with torch.set_grad_enabled(backward):
                y = scope.render(model, m, lesion_depth_mm=0.1).linear
                if backward:
                    y.sum().backward()
            sync_device(device)
            times.append(time.perf_counter() - t0)
        prev = (n, min(times))
        out.append(dict(n=n, seconds=float(min(times)), peak_mb=peak_mb(device), finite=bool(torch.isfinite(y).all())))
        del y, m
    return out


def compile_child(cfg: dict) -> list[dict]:
    """Eager against compiled in one process, forward, at each size: the first compiled call (with compilation),
    the steady compiled time and the largest difference of the linear image."""
    import torch

    from ...imaging import Dermatoscope

    torch.set_num_threads(1)
    device = cfg.get("device", "cpu")
    out = []
    for n in cfg["sizes"]:
        model, cam, maps = het_scene(n, cfg["grid"], cfg["dtype"], device)
        res = {}
        for label, comp in (("eager", False), ("first", True), ("compiled", True)):
            scope = Dermatoscope.from_device(BENCH_DEVICE, camera=cam, method=cfg["solver"], compile=comp)
            reps = 1 if label == "first" else cfg["repeats"]
            ts = []
            for _ in range(reps):
                t0 = time.perf_counter()
                with torch.no_grad():
                    y = scope.render(model, maps, lesion_depth_mm=0.1).linear
                sync_device(device)
                ts.append(time.perf_counter() - t0)
            res[label] = (min(ts), y)
        diff = float((res["compiled"][1] - res["eager"][1]).abs().max())
        out.append(
            dict(
                size=f"{n}x{n}",
                pixels=n * n,
                eager_seconds=res["eager"][0],
                first_compiled_seconds=res["first"][0],
                compiled_seconds=res["compiled"][0],
                speedup=res["eager"][0] / res["compiled"][0],
                max_abs_diff_linear=diff,
            )
        )
    return out


def run_child(func: str, cfg: dict, timeout: float):
    code = (
        f"import json,sys; from skinoptics.experiments.bench.timing import {func}; "
        f"print('@@' + json.dumps({func}(json.loads(sys.argv[1]))))"
    )
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    try:
        p = subprocess.run(
            [sys.executable, "-c", code, json.dumps(cfg)], capture_output=True, text=True, env=env, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return None, f"timed out after {timeout:.0f} s"
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("@@")]
    if p.returncode != 0 or not line:
        return None, (p.stderr.strip().splitlines() or ["?"])[-1][:200]
    return json.loads(line[0][2:]), None


def timing_rows(plan, grid, dtype, machine, device, budget_s, progress):
    """``plan``: (solver, sizes, backward) in order; one fresh subprocess per entry (:func:`timing_child`)."""
    rows = []
    for solver, sizes, backward in plan:
        mode = "forward+backward" if backward else "forward"
        cfg = dict(
            solver=solver,
            sizes=list(sizes),
            grid=grid,
            dtype=dtype,
            backward=backward,
            device=device,
            budget_s=budget_s,
        )
        res, err = run_child("timing_child", cfg, 3600)
        if res is None:
            res = [dict(n=n, seconds=float("nan"), peak_mb=float("nan"), finite=False, error=err) for n in sizes]
        for r in res:
            n = r.pop("n")
            rows.append(
                dict(solver=solver, pixels=n * n, size=f"{n}x{n}", grid=grid, dtype=dtype, mode=mode, **r, **machine)
            )
            if progress:
                t = (
                    f"{r['seconds']:8.3f} s  peak {r['peak_mb']:7.0f} MB"
                    if math.isfinite(r["seconds"])
                    else r.get("skipped", r.get("error", "failed"))
                )
                progress_write(f"  {solver:<14} {n:>4}²  {mode:<17} {t}")
    return rows


def mc_timing(scene, photons):
    """Fresh short MC run of the scene at the deepest reference depth; returns its time per photon."""
    import torch

    from ...montecarlo import ImageGrid, simulate
    from ...montecarlo.inclusion import lesion_cylinder
    from ..sweep import SWEEP_LESION_TYPE

    d = scene.depths[-1]
    wl = torch.tensor(scene.key["wl"], dtype=torch.float64)
    bg = scene.model.optical_properties(wl)
    cyl = lesion_cylinder(scene.model, SWEEP_LESION_TYPE, wl, scene.radius, depth_mm=d)
    kw = dict(
        source="wide",
        inclusion=cyl,
        image=ImageGrid(scene.fov, scene.n),
        footprint_mm=scene.fov + 4.0,
        progress=False,
        num_threads=1,
    )
    simulate(bg, 100, seed=122, **kw)  # warm-up: the numba kernel's JIT compile / cache load is not photon time
    t0 = time.perf_counter()
    res = simulate(bg, photons, seed=123, **kw)
    wall = time.perf_counter() - t0
    return dict(
        mc_fresh_photons=photons,
        mc_fresh_seconds=wall,
        mc_fresh_elapsed_s=float(res.elapsed_s),
        mc_seconds_per_photon=wall / photons,
    )
