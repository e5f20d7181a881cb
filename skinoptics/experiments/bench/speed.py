"""``skinoptics bench --suite speed``: the megapixel speed levers of issue 13, in units of T_ref.

T_ref is one ``torch.exp`` pass over a float32 tensor of shape (2^20, 12, 7) (streaming every layer-wavelength
input of the column solve once), measured in the same subprocess as each timed row (median of 3), so every time
is also given as a multiple of T_ref and rows from different machines or loads compare.

Rows (each in a fresh subprocess with one torch thread; peak memory = the process's VmHWM after the row):

- ``column``: ``solvers.reflectance(props, DEFAULT_IMAGE_SOLVER).diffuse`` on S stacks × 12 wavelengths × 7 layers,
  float32 (random skin-like μa 0.01–3 /mm, μs 5–35 /mm, per-stack thicknesses, shared g and n), forward and
  forward+backward (gradients to μa, μs and the thicknesses). The levers one at a time: Rd-only sweep against
  ``full=True``, the solver's chunk size (``chunk_elements``), and the numeric core through ``torch.compile``
  (static chunk shape; compile time, steady time and the float32 error against float64 recorded).
- ``patient``: a textured virtual patient — smooth random ``epidermal_melanin`` (0.01–0.06) and ``blood``
  (0.01–0.05) fields (bicubic from a 16² random grid, so every pixel is its own column) and a 1.5 mm disk lesion at
  0.1 mm on Model 2 — through ``Dermatoscope(cam)`` (the default solver) on the 12 camera-matched wavelengths
  (``c12``, the render default), 10 mm field of view; forward and forward+backward (gradients to both maps);
  the seconds spent in the lateral spread are reported beside the total. Modes: the exact default, and the
  opt-in ``table_levels`` mode.
- ``baseline``: with ``--baseline PATH`` (a checkout of the code before issue 13, e.g. ``git worktree add
  /tmp/base main``) the same column and patient rows run with that code in the same bench run, and the patient
  images of every mode are compared with the baseline's exact image: ΔE00 p95 per pixel (CIEDE2000 of the
  sRGB-encoded linear camera values, D65) and the largest |ΔR| of the apparent reflectance.

Sizes: the column rows at 2^20 stacks except the slow ones (baseline, fwd+bwd, lever sweeps: 2^18, scaled ×4 to
2^20 and marked); the patient rows at 1024² except exact forward+backward (512², scaled ×4 and marked). The whole
suite takes about 5 minutes on a quiet 2-core box (13 minutes at a load average of 8) (``--quick``: small sizes, < 1 min, for a smoke test).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["run_speed", "CHILD"]

#: The subprocess body: self-contained (it only uses public API that existed before issue 13, so it also runs
#: against a ``--baseline`` checkout). argv[1] is a JSON task; it prints one ``@@``-prefixed JSON line.
CHILD = r"""
import json, statistics, sys, time
import torch
torch.set_num_threads(1)
task = json.loads(sys.argv[1])

def peak_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")

def t_ref():
    x = torch.rand(2 ** 20, 12, 7)
    ts = []
    for _ in range(3):
        t = time.perf_counter(); torch.exp(x); ts.append(time.perf_counter() - t)
    del x
    return statistics.median(ts)

def column_props(S, grad=False, dtype=torch.float32):
    from skinoptics.tissue import OpticalProperties
    g = torch.Generator().manual_seed(0)
    L, N = 12, 7
    mua = torch.rand(S, L, N, generator=g, dtype=dtype) * 3 + 0.01
    mus = torch.rand(S, L, N, generator=g, dtype=dtype) * 30 + 5
    th = torch.rand(S, 1, N, generator=g, dtype=dtype) * 0.2 + 0.01
    th[..., -1] = 2.0
    gg = torch.tensor([0.9, 0.8, 0.8, 0.85, 0.85, 0.8, 0.8], dtype=dtype).expand(S, L, N)
    n = torch.tensor([1.5, 1.4, 1.4, 1.4, 1.4, 1.4, 1.4], dtype=dtype).expand(S, L, N)
    if grad:
        mua, mus, th = mua.requires_grad_(), mus.requires_grad_(), th.requires_grad_()
    return OpticalProperties.from_tensors(mua, mus, gg, n, th.expand(S, L, N), 1.0, 1.0, validate=False), (mua, mus, th)

def patient(n):
    from skinoptics.imaging import Camera, CameraGeometry, camera_matched_wavelengths, disk_mask
    from skinoptics.tissue import load_phantom
    dt = torch.float32
    wl = camera_matched_wavelengths(12, spectral_range_nm=(400.0, 700.0), dtype=dt)
    cam = Camera(wl, response="linear", colour_correction=task.get("colour_correction", True), quadrature="projected",
                 spectral_range_nm=(400.0, 700.0), geometry=CameraGeometry(10.0, (n, n)))
    g = torch.Generator().manual_seed(0)
    def smooth(lo, hi):
        x = torch.rand(1, 1, 16, 16, generator=g, dtype=torch.float64)
        x = torch.nn.functional.interpolate(x, size=(n, n), mode="bicubic", align_corners=True)[:, 0].clamp(0, 1)
        return (lo + (hi - lo) * x).to(dt)
    maps = {"epidermal_melanin": smooth(0.01, 0.06), "blood": smooth(0.01, 0.05),
            "lesion_mask": disk_mask((n, n), cam.pixel_pitch_mm, 1.5)[:, 0].to(dt)}
    return load_phantom("vct-derma-model2"), cam, maps

out = dict(task=task)
kind = task["kind"]
if kind == "column":
    from skinoptics import solvers
    grad = task["mode"] == "fwd+bwd"
    props, leaves = column_props(task["stacks"], grad)
    kw = task.get("options", {})
    method = task.get("method", "km-calibrated")  # a baseline checkout's default
    solvers.reflectance(column_props(64)[0], method, **kw).diffuse  # warm-up (allocator, lazy imports)
    t = time.perf_counter()
    with torch.set_grad_enabled(grad):
        rd = solvers.reflectance(props, method, **kw).diffuse
        if grad:
            rd.square().sum().backward()
    out["seconds"] = time.perf_counter() - t
    out["finite"] = bool(torch.isfinite(rd).all())
elif kind == "compile":
    from skinoptics.solvers import kubelka_munk as km
    from skinoptics.solvers._common import interface_terms
    S = task["stacks"]
    props = column_props(S)[0]
    r_down, r_up, r_norm = (x.contiguous() for x in interface_terms(props))
    def core(mua, mus, g, d, r_down, r_up, r_norm):
        K, Sc, sigma, S1, S2 = km._coefficients(mua, mus, g, "calibrated", None, True)
        return km.solve_rd(km.km_layer_all(K, Sc, sigma, S1, S2, d), (r_down, r_up), r_norm)
    args = [props.mua, props.mus, props.g.contiguous(), props.thickness.contiguous(), r_down, r_up, r_norm]
    def steady(f, a, reps=5):
        f(*a); ts = []
        for _ in range(reps):
            t = time.perf_counter(); f(*a); ts.append(time.perf_counter() - t)
        return statistics.median(ts)
    out["eager_chunk_s"] = steady(core, args)
    t = time.perf_counter()
    cc = torch.compile(core, dynamic=False)
    y = cc(*args)
    out["compile_s"] = time.perf_counter() - t
    out["compiled_chunk_s"] = steady(cc, args)
    ref = core(*[a.double() for a in args])
    out["compiled_err_vs_f64"] = float((y.double() - ref).abs().max())
    out["eager_err_vs_f64"] = float((core(*args).double() - ref).abs().max())
    out["seconds"] = out["compiled_chunk_s"]
elif kind == "patient":
    try:
        import skinoptics.imaging.dermatoscope as render_mod
    except ImportError:  # code before the rename (a --baseline checkout)
        import skinoptics.imaging.render as render_mod
    from skinoptics.imaging import Dermatoscope
    model, cam, maps = patient(task["size"])
    lateral = [0.0]
    spread = render_mod.apply_lateral_spread
    def timed_spread(*a, **k):
        t0 = time.perf_counter(); r = spread(*a, **k); lateral[0] += time.perf_counter() - t0; return r
    render_mod.apply_lateral_spread = timed_spread
    scope = Dermatoscope(cam, method=task.get("method", "km-calibrated"), **task.get("options", {}))
    grad = task["mode"] == "fwd+bwd"
    small = patient(64)
    with torch.no_grad():
        scope.render(small[0], small[2], lesion_depth_mm=0.1)  # warm-up
    lateral[0] = 0.0
    m = {k: (v.clone().requires_grad_() if grad and k != "lesion_mask" else v) for k, v in maps.items()}
    t = time.perf_counter()
    with torch.set_grad_enabled(grad):
        res = scope.render(model, m, lesion_depth_mm=0.1)
        if grad:
            res.linear.sum().backward()
    out["seconds"] = time.perf_counter() - t
    out["lateral_s"] = lateral[0]
    out["finite"] = bool(torch.isfinite(res.linear).all())
    if task.get("save"):
        torch.save(dict(linear=res.linear.detach(), reflectance=res.reflectance.detach()), task["save"])
out["peak_mb"] = peak_mb()  # before T_ref, whose own 2 × 352 MB tensors would otherwise set the peak
out["t_ref_s"] = t_ref()
print("@@" + json.dumps(out))
"""


def _child(task: dict, baseline: str | None, timeout: float) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if baseline:
        env["PYTHONPATH"] = str(Path(baseline).resolve()) + os.pathsep + env.get("PYTHONPATH", "")
    try:
        p = subprocess.run(
            [sys.executable, "-c", CHILD, json.dumps(task)],
            capture_output=True,
            text=True,
            env=env,
            timeout=timeout,
            cwd=str(Path(baseline).resolve()) if baseline else None,
        )
    except subprocess.TimeoutExpired:
        return dict(task=task, error=f"timed out after {timeout:.0f} s")
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("@@")]
    if p.returncode != 0 or not line:
        return dict(task=task, error=(p.stderr.strip().splitlines() or ["?"])[-1][:300])
    return json.loads(line[0][2:])


def _image_errors(path: Path, ref_path: Path) -> dict:
    import torch

    from ...imaging import delta_e2000, srgb_encode, srgb_to_lab

    a, b = torch.load(path, weights_only=True), torch.load(ref_path, weights_only=True)  # plain tensors
    lab = lambda lin: srgb_to_lab(srgb_encode(lin.double().clamp(0, 1)))  # noqa: E731
    de = delta_e2000(lab(a["linear"]), lab(b["linear"])).flatten()
    return dict(
        de00_p95=float(de.quantile(0.95)),
        de00_max=float(de.max()),
        max_abs_dR=float((a["reflectance"].double() - b["reflectance"].double()).abs().max()),
    )


def _plan(quick: bool, baseline: str | None):
    big, small = (2**14, 2**12) if quick else (2**20, 2**18)
    px, px_small = (128, 64) if quick else (1024, 512)
    rows = []
    from ...defaults import DEFAULT_COLOUR_CORRECTION, DEFAULT_IMAGE_SOLVER

    at = dict(method=DEFAULT_IMAGE_SOLVER, colour_correction=DEFAULT_COLOUR_CORRECTION)
    col = lambda name, S, mode, opts=None, base=False, m=at: rows.append(  # noqa: E731
        (name, dict(kind="column", stacks=S, mode=mode, options=opts or {}, **m), base, 2**20 / S)
    )
    pat = lambda name, n, mode, opts=None, base=False, save=None, m=at: rows.append(  # noqa: E731
        (name, dict(kind="patient", size=n, mode=mode, options=opts or {}, save=save, **m), base, (1024 / n) ** 2)
    )
    if baseline:
        col("column/baseline", small, "fwd", base=True)
    col("column/default", big, "fwd")
    col("column/default", small, "fwd+bwd")
    col("lever/full-solve (Rd-only off)", small, "fwd", dict(full=True))
    for c in (0, 2**17, 2**19, 2**21):
        col(f"lever/chunk_elements={c}", small, "fwd", dict(chunk_elements=c))
    if not quick:  # compiling takes ~10-40 s
        rows.append(("lever/compiled core (chunk)", dict(kind="compile", stacks=2**13), False, 2**20 / 2**13))
    if baseline:
        pat("patient/baseline", px, "fwd", base=True, save="baseline")
    pat("patient/default", px, "fwd", save="default")
    pat("patient/default", px_small, "fwd+bwd")
    for lv in (17, 33):
        pat(f"patient/table_levels={lv}", px, "fwd", dict(table_levels=lv), save=f"table{lv}")
    pat("patient/table_levels=33", px, "fwd+bwd", dict(table_levels=33))
    return rows


def _fmt(rows):
    cols = [
        "row",
        "mode",
        "size",
        "seconds",
        "t_ref_s",
        "T_ref",
        "T_ref@full",
        "peak_mb",
        "lateral_share",
        "de00_p95",
        "max_abs_dR",
        "note",
    ]
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:

        def f(k, r=r):
            v = r.get(k, "")
            return f"{v:.3g}" if isinstance(v, float) else str(v)

        out.append("| " + " | ".join(f(k) for k in cols) + " |")
    return "\n".join(out)


def run_speed(out_dir, *, baseline: str | None = None, quick: bool = False, progress=print) -> list[dict]:
    """Run the speed suite; write ``speed.json`` and ``speed_summary.md`` to ``out_dir`` (atomically)."""
    from .timing import machine_info

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    load_before = os.getloadavg()
    rows = []
    for name, task, base, scale in _plan(quick, baseline):
        if task.get("save"):
            task["save"] = str((out / f"_img_{task['save']}.pt").resolve())
        progress(f"speed: {name} {task.get('mode', '')} ...")
        r = _child(task, baseline if base else None, timeout=600)
        row = dict(
            row=name,
            mode=task.get("mode", "fwd"),
            size=task.get("stacks") or f"{task['size']}²",
            code="baseline" if base else "this",
        )
        if "error" in r:
            row["note"] = "failed: " + r["error"]
            rows.append(row)
            progress(f"  {row['note']}")
            continue
        row.update(seconds=r["seconds"], t_ref_s=r["t_ref_s"], T_ref=r["seconds"] / r["t_ref_s"], peak_mb=r["peak_mb"])
        row["T_ref@full"] = row["T_ref"] * scale
        if scale != 1:
            row["note"] = f"measured at {row['size']}, ×{scale:g} to the full size"
        if "lateral_s" in r:
            row["lateral_s"] = r["lateral_s"]
            row["lateral_share"] = r["lateral_s"] / r["seconds"]
        for k in ("compile_s", "eager_chunk_s", "compiled_chunk_s", "compiled_err_vs_f64", "eager_err_vs_f64"):
            if k in r:
                row[k] = r[k]
        if task["kind"] == "compile":
            row["note"] = (
                f"per 8192-stack chunk: eager {r['eager_chunk_s']:.3f} s, compiled "
                f"{r['compiled_chunk_s']:.3f} s after {r['compile_s']:.0f} s compile; max |ΔRd| vs float64: "
                f"compiled {r['compiled_err_vs_f64']:.1e}, eager {r['eager_err_vs_f64']:.1e}"
            )
        row["save"] = task.get("save")
        rows.append(row)
        progress(
            f"  {row['seconds']:.2f} s = {row['T_ref']:.1f} T_ref (T_ref {row['t_ref_s'] * 1e3:.0f} ms), "
            f"peak {row['peak_mb']:.0f} MB"
        )
    ref = next((r.get("save") for r in rows if r["row"] == "patient/baseline" and r.get("save")), None)
    ref = ref or next((r.get("save") for r in rows if r["row"] == "patient/default" and r.get("save")), None)
    for r in rows:
        if r.get("save") and ref and Path(r["save"]).exists() and Path(ref).exists():
            r.update(_image_errors(Path(r["save"]), Path(ref)))
            r["error_reference"] = "baseline exact" if baseline else "this code's exact default"
    for r in rows:
        if r.get("save"):
            Path(r.pop("save")).unlink(missing_ok=True)
        else:
            r.pop("save", None)
    record = dict(
        machine=machine_info(threads=1),
        loadavg_before=load_before,
        loadavg_after=os.getloadavg(),
        wall_s=time.time() - t_start,
        baseline=baseline,
        quick=quick,
        rows=rows,
    )
    tmp = out / "speed.json.tmp"
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(out / "speed.json")
    md = [
        f"# skinoptics bench --suite speed{' --quick' if quick else ''}",
        "",
        f"Machine: {record['machine']['cpu']}, {record['machine']['logical_cores']} cores, 1 torch thread, "
        f"torch {record['machine']['torch']}, {record['machine']['date_utc']} UTC. Load average (1/5/15 min) "
        f"before {tuple(round(x, 2) for x in load_before)}, after {tuple(round(x, 2) for x in record['loadavg_after'])}. "
        f"Suite wall time {record['wall_s']:.0f} s. T_ref = one torch.exp over float32 (2^20, 12, 7), measured in "
        "each row's own process; `T_ref@full` scales rows measured at a smaller size to 2^20 stacks / 1024².",
        "",
        _fmt(rows),
        "",
    ]
    tmp = out / "speed_summary.md.tmp"
    tmp.write_text("\n".join(md))
    tmp.replace(out / "speed_summary.md")
    return rows
