"""Speed and peak memory of the analytic solvers: 1e6 stacks × 31 wavelengths × 7 layers.

Run from the repository root::

    python benchmarks/solvers_speed.py                 # all configurations -> benchmarks/solvers_speed.{md,json}
    python benchmarks/solvers_speed.py --stacks 100000 # quicker
    python benchmarks/solvers_speed.py --one km float32 eager fwd   # a single configuration (prints JSON)

Every configuration runs in its own subprocess, so its peak resident memory (VmHWM from /proc/self/status) is
its own. Inputs: a pool of 65 536 random skin-like stacks (μa 0–3 /mm, μs 10–60 /mm, g 0.7–0.95, per-stack
thicknesses, fixed per-layer n) is built once; the 1e6 stacks are chunks cycled through it (views, no copies),
so the timed loop is the solver alone. Results go into one preallocated (1e6, 31) output buffer.
"fwd" = ``reflectance(...).diffuse``; "fwd+bwd" = that plus the gradient of its sum w.r.t. μa, μs, g and d.
Times are medians over ``--repeat`` full passes (after one warm-up chunk, which for torch.compile includes
compilation; compile time is reported separately).

Allocator: glibc returns large freed blocks to the OS, so every fresh intermediate tensor page-faults. The
subprocesses run with MALLOC_MMAP_THRESHOLD_/MALLOC_TRIM_THRESHOLD_ raised so freed blocks are reused (the
portable equivalent of reusing buffers; ``--no-malloc-tuning`` shows the default behaviour).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
L, N, POOL = 31, 7, 65536
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(2**32), "MALLOC_TRIM_THRESHOLD_": str(2**32)}


def _status(key: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0  # MB
    return float("nan")


def run_one(method: str, dtype_name: str, mode: str, grad: str, stacks: int, chunk: int, repeat: int) -> dict:
    sys.path.insert(0, str(ROOT))
    import torch

    from skinoptics.solvers import reflectance
    from skinoptics.tissue.properties import OpticalProperties

    dt = getattr(torch, dtype_name)
    base_rss = _status("VmRSS")
    gen = torch.Generator().manual_seed(0)
    mua = torch.rand(POOL, L, N, generator=gen, dtype=dt) * 3
    mus = 10 + torch.rand(POOL, L, N, generator=gen, dtype=dt) * 50
    g = 0.7 + 0.25 * torch.rand(POOL, L, N, generator=gen, dtype=dt)
    d = 0.01 + torch.rand(POOL, 1, N, generator=gen, dtype=dt) * 0.3
    n = torch.tensor([1.53, 1.34, 1.4, 1.39, 1.4, 1.39, 1.7], dtype=dt)
    out = torch.empty(stacks, L, dtype=dt)

    def forward(mua, mus, g, d):
        p = OpticalProperties.from_tensors(
            mua, mus, g, n.expand(mua.shape), d.expand(mua.shape), 1.0, 1.0, validate=False
        )
        return reflectance(p, method).diffuse

    fn = torch.compile(forward, dynamic=False) if mode == "compile" else forward

    def step(s, e):
        i0 = s % POOL
        sl = slice(i0, i0 + (e - s))
        args = [mua[sl], mus[sl], g[sl], d[sl]]
        if grad == "fwd+bwd":
            args = [a.detach().requires_grad_() for a in args]
            rd = fn(*args)
            rd.sum().backward()
            out[s:e] = rd.detach()
        else:
            with torch.no_grad():
                out[s:e] = fn(*args)

    assert POOL % chunk == 0 and stacks % chunk == 0
    t0 = time.perf_counter()
    step(0, chunk)  # warm-up (and compilation)
    warm = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for s in range(0, stacks, chunk):
            step(s, s + chunk)
        times.append(time.perf_counter() - t0)
    return dict(
        method=method,
        dtype=dtype_name,
        mode=mode,
        grad=grad,
        stacks=stacks,
        chunk=chunk,
        times_s=times,
        median_s=statistics.median(times),
        warmup_s=warm,
        peak_rss_mb=_status("VmHWM"),
        baseline_rss_mb=base_rss,
        threads=torch.get_num_threads(),
        finite=bool(torch.isfinite(out).all()),
    )


def machine_info() -> dict:
    import torch

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(
        cpu=cpu,
        cores=os.cpu_count(),
        torch=torch.__version__,
        threads=torch.get_num_threads(),
        python=platform.python_version(),
        load_avg=os.getloadavg(),
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--one", nargs=4, metavar=("METHOD", "DTYPE", "MODE", "GRAD"))
    ap.add_argument("--stacks", type=int, default=1_000_000 // 8192 * 8192 + 8192 * (1_000_000 % 8192 > 0))
    ap.add_argument("--chunk", type=int, default=8192)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-malloc-tuning", action="store_true")
    ap.add_argument("--tag", default="", help="suffix of the result files (solvers_speed<tag>.md/json)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads in each run (0: torch's default)")
    ap.add_argument("--configs", default="all", help="'all' or comma list like km:float32:eager:fwd")
    a = ap.parse_args()
    if a.one:
        if a.threads:
            import torch

            torch.set_num_threads(a.threads)
        print(json.dumps(run_one(*a.one, a.stacks, a.chunk, a.repeat)))
        return
    if a.configs == "all":
        configs = [
            (m, dt, mode, gr)
            for dt in ("float32", "float64")
            for m in ("km", "diffusion")
            for mode in ("eager", "compile")
            for gr in ("fwd", "fwd+bwd")
        ]
    else:
        configs = [tuple(c.split(":")) for c in a.configs.split(",")]
    env = dict(os.environ)
    if not a.no_malloc_tuning:
        env.update(MALLOC_ENV)
    info = machine_info()
    results = []
    for c in configs:
        cmd = [
            sys.executable,
            __file__,
            "--one",
            *c,
            "--stacks",
            str(a.stacks),
            "--chunk",
            str(a.chunk),
            "--repeat",
            str(a.repeat),
            "--threads",
            str(a.threads),
        ]
        t0 = time.time()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            results.append(dict(method=c[0], dtype=c[1], mode=c[2], grad=c[3], error=proc.stderr[-2000:]))
        else:
            results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        results[-1]["load_avg_after"] = os.getloadavg()
        print(
            c,
            f"{time.time() - t0:.0f} s",
            {k: results[-1].get(k) for k in ("median_s", "peak_rss_mb", "error")},
            flush=True,
        )
        write(a, info, results, len(configs))


def write(a, info, results, n_configs):
    info["load_avg_end"] = os.getloadavg()
    info["malloc_tuning"] = not a.no_malloc_tuning
    record = dict(machine=info, results=results)
    (ROOT / "benchmarks" / f"solvers_speed{a.tag}.json").write_text(json.dumps(record, indent=1))
    lines = [
        "# Solver speed and memory",
        "",
        f"Generated by `python benchmarks/solvers_speed.py {' '.join(sys.argv[1:])}` ({a.stacks} stacks × {L} wavelengths × {N} layers, "
        f"chunks of {a.chunk} stacks, median of {a.repeat} full passes).",
        "",
        f"Machine: {info['cpu']}, {info['cores']} cores, torch {info['torch']} ({info['threads']} threads), "
        f"Python {info['python']}. torch threads per run: {a.threads or 'default'}. "
        f"glibc malloc tuning: {'on' if info['malloc_tuning'] else 'off'}.",
        f"Load average at start {tuple(round(x, 2) for x in info['load_avg'])}, at end "
        f"{tuple(round(x, 2) for x in info['load_avg_end'])} — other jobs shared the 2 cores, so the times "
        "are upper bounds of what an idle machine gives.",
        "",
        f"Configurations done: {len(results)} of {n_configs}.",
        "",
        "Targets (float32): forward ≤ 0.2 s, forward+backward ≤ 1 s, peak memory ≤ 2 GB.",
        "",
        "| method | dtype | mode | pass | median time [s] | per 1e6 stacks [s] | warm-up/compile [s] | peak RSS [MB] "
        "| meets target |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        if "error" in r:
            lines.append(f"| {r['method']} | {r['dtype']} | {r['mode']} | {r['grad']} | error | – | – | – |")
            continue
        tgt = 0.2 if r["grad"] == "fwd" else 1.0
        per_m = r["median_s"] * 1e6 / r["stacks"]
        ok = "yes" if (per_m <= tgt and r["peak_rss_mb"] <= 2048) else "**no**"
        if r["dtype"] != "float32":
            ok = "(float64)"
        lines.append(
            f"| {r['method']} | {r['dtype']} | {r['mode']} | {r['grad']} | {r['median_s']:.2f} | "
            f"{per_m:.1f} | {r['warmup_s']:.1f} | {r['peak_rss_mb']:.0f} | {ok} |"
        )
    lines += [
        "",
        '"per 1e6 stacks" scales the measured time linearly (the loop is over fixed-size chunks, so time is '
        "proportional to the number of chunks); it equals the measurement when --stacks is ≥ 1e6.",
        "",
        "Peak RSS includes the Python/torch baseline "
        f"(~{min((r.get('baseline_rss_mb', 1e9) for r in results)):.0f} MB), the input pool and the "
        "output buffer.",
        "",
    ]
    (ROOT / "benchmarks" / f"solvers_speed{a.tag}.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
