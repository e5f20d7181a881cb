"""Photons/s of the Monte Carlo reference on the VCT-Derma Table 2 stack at 600 nm, against MCML in the same run.

Usage::

    SKINOPTICS_MCML=/path/to/mcml python benchmarks/montecarlo_speed.py [--photons 100000] [--repeats 3]

Kernels timed (pencil beam, air above and below, one wavelength, one CPU thread each):

- ``default``: what ``simulate(props, n)`` runs (``backend="auto"``: the numba kernel when numba is installed);
- ``torch eager`` float32 and float64 (``backend="torch"``), and ``torch compiled`` float32 (``compile=True``;
  its one-off compilation time is reported separately, ``--no-compile`` skips it).

When ``SKINOPTICS_MCML`` (or ``--mcml``) names an MCML executable (Wang & Jacques, MCML 1.2.2; build it
outside this repository), the same stack is written as an MCML ``.mci`` input and MCML runs interleaved with
ours, ``--repeats`` times, so the ratio is taken in one run under the same load. Each rate is given on CPU time
(``time.thread_time`` of the tracing thread; ``getrusage`` of the MCML child) — the per-core rate, robust to
the other jobs sharing the machine — and on wall-clock time. Ratios are medians over the repeats of
(ours / MCML) taken pairwise. Writes ``montecarlo_speed.md`` and ``montecarlo_speed.json`` beside this script
(temp file, then rename).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import torch

from skinoptics import OpticalProperties
from skinoptics.experiments.bench import machine_info
from skinoptics.montecarlo import scalar, simulate

# Table 2 of the VCT-Derma paper at 600 nm: thickness [mm], mus [1/mm], mua [1/mm], g, n
TABLE2 = [
    (0.020, 100.0, 0.020, 0.90, 1.53),
    (0.080, 40.0, 0.015, 0.85, 1.34),
    (0.150, 30.0, 0.070, 0.80, 1.40),
    (0.080, 35.0, 0.100, 0.90, 1.39),
    (1.500, 20.0, 0.070, 0.76, 1.40),
    (0.170, 35.0, 0.100, 0.95, 1.39),
]
HERE = Path(__file__).resolve().parent


def table2(dtype) -> OpticalProperties:
    """The Table 2 stack as OpticalProperties of shape (1, 6), air above and below."""
    col = lambda i: torch.tensor([[row[i] for row in TABLE2]], dtype=dtype)  # noqa: E731
    return OpticalProperties.from_tensors(col(2), col(1), col(3), col(4), col(0)[0], 1.0, 1.0)


def mci_text(n_photons: int, out_name: str = "t2.mco") -> str:
    """The Table 2 stack as an MCML 1.2.2 input file (lengths in cm, coefficients in 1/cm)."""
    lines = ["1.0", "1", f"{out_name} A", str(n_photons), "0.01 0.01", "40 50 1", str(len(TABLE2)), "1.0"]
    for d, mus, mua, g, n in TABLE2:
        lines.append(f"{n} {mua * 10:.6g} {mus * 10:.6g} {g} {d / 10:.6g}")
    lines.append("1.0")
    return "\n".join(lines) + "\n"


def run_mcml(exe: str, n_photons: int, workdir: Path) -> dict:
    """Run MCML once on the Table 2 stack; returns wall and CPU time [s] and its Rd."""
    (workdir / "t2.mci").write_text(mci_text(n_photons))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([exe, "t2.mci"], cwd=workdir, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    text = (workdir / "t2.mco").read_text()
    m = re.search(r"([0-9.eE+-]+)\s+#Diffuse reflectance", text)
    return dict(wall_s=wall, cpu_s=cpu, rd=float(m.group(1)) if m else float("nan"))


def run_ours(kind: str, n_photons: int, seed: int) -> dict:
    """One timed run of our kernel ``kind``; CPU time of this thread and the transport wall time."""
    kw = dict(
        default={},
        torch_f32=dict(backend="torch"),
        torch_f64=dict(backend="torch"),
        compiled_f32=dict(backend="torch", compile=True),
    )[kind]
    dtype = torch.float64 if kind in ("default", "torch_f64") else torch.float32
    p = table2(dtype)
    c0 = time.thread_time()
    r = simulate(p, n_photons, seed=seed, progress=False, num_threads=1, **kw)
    cpu = time.thread_time() - c0 - r.extra.get("jit_s", 0.0)
    return dict(
        wall_s=r.elapsed_s,
        cpu_s=cpu,
        rd=float(r.diffuse_reflectance[0]),
        rd_se=float(r.diffuse_reflectance_se[0]),
        backend=r.extra["backend"],
        packet_steps=r.extra["packet_steps"],
    )


def _write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photons", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats of MCML and the fast kernels")
    ap.add_argument(
        "--mcml", default=os.environ.get("SKINOPTICS_MCML"), help="MCML executable (default: $SKINOPTICS_MCML)"
    )
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile row")
    ap.add_argument("--out", default=str(HERE / "montecarlo_speed.md"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    n = args.photons
    kinds = ["default", "torch_f32", "torch_f64"] + ([] if args.no_compile else ["compiled_f32"])
    slow = {"torch_f32", "torch_f64", "compiled_f32"}  # timed once (each takes ~10× longer)

    # one-off costs: numba JIT (or loading its on-disk cache) and torch.compile, in this process
    t0 = time.perf_counter()
    simulate(table2(torch.float64), 200, seed=1, progress=False)
    jit_s = time.perf_counter() - t0
    compile_s = None
    if not args.no_compile:
        t0 = time.perf_counter()
        simulate(table2(torch.float32), 2000, seed=1, progress=False, backend="torch", compile=True)
        compile_s = time.perf_counter() - t0

    load = [os.getloadavg()[0]]
    runs: dict[str, list[dict]] = {k: [] for k in kinds + (["mcml"] if args.mcml else [])}
    with tempfile.TemporaryDirectory() as td:
        for rep in range(args.repeats):
            if args.mcml:
                runs["mcml"].append(run_mcml(args.mcml, n, Path(td)))
            for k in kinds:
                if k in slow and rep > 0:
                    continue
                runs[k].append(run_ours(k, n, seed=rep))
                print(k, runs[k][-1], flush=True)
            load.append(os.getloadavg()[0])

    def rate(rs, key):
        return statistics.median(n / r[key] for r in rs)

    rows = []
    for k, rs in runs.items():
        row = dict(
            kernel=k,
            runs=len(rs),
            photons=n,
            cpu_photons_per_s=rate(rs, "cpu_s"),
            wall_photons_per_s=rate(rs, "wall_s"),
            rd=rs[0]["rd"],
            rd_se=rs[0].get("rd_se"),
            backend=rs[0].get("backend", "mcml"),
        )
        if args.mcml and k != "mcml":
            m = runs["mcml"]
            row["ratio_cpu"] = statistics.median(m[i]["cpu_s"] / rs[i]["cpu_s"] for i in range(len(rs)))
            row["ratio_wall"] = statistics.median(m[i]["wall_s"] / rs[i]["wall_s"] for i in range(len(rs)))
        rows.append(row)
    info = machine_info(1)
    info.update(
        numba=(scalar.numba.__version__ if scalar.HAVE_NUMBA else "not installed"),
        mcml=args.mcml or "not given",
        load_avg_1min=load,
        numba_jit_or_cache_s=jit_s,
        torch_compile_s=compile_s,
    )
    record = dict(
        command=f"python benchmarks/montecarlo_speed.py --photons {n} --repeats {args.repeats}"
        + (" --no-compile" if args.no_compile else ""),
        machine=info,
        rows=rows,
    )
    out = Path(args.out)
    _write(out.with_suffix(".json"), json.dumps(record, indent=1) + "\n")

    names = dict(
        default="ours, default (`simulate(props, n)`)",
        torch_f32="ours, torch eager float32",
        torch_f64="ours, torch eager float64",
        compiled_f32="ours, torch compiled float32",
        mcml="MCML 1.2.2 (gcc -O2)",
    )
    lines = [
        "# Monte Carlo speed: VCT-Derma Table 2 stack at 600 nm, same run as MCML",
        "",
        f"Generated by `{'SKINOPTICS_MCML=... ' if args.mcml else ''}{record['command']}` (no hand edits).",
        "",
        f"- CPU: {info['cpu']} ({info['logical_cores']} logical cores, shared); one thread per kernel",
        f"- torch {info['torch']}, numba {info['numba']}, Python {info['python']}; date {info['date_utc']} UTC",
        f"- 1-min load average during the run: {', '.join(f'{x:.1f}' for x in load)}",
        f"- one-off costs in this process: numba JIT or cache load {jit_s:.1f} s"
        + (f", torch.compile {compile_s:.1f} s" if compile_s is not None else ""),
        "- pencil beam, air above and below, 1 wavelength; a photon counts once traced to escape or roulette death",
        "- photons/s on CPU time (per core; robust to the other jobs) and on wall time; ratio = MCML time / our "
        "time, median of pairwise same-run repeats",
        "",
        "| kernel | backend | runs | photons/s (CPU) | photons/s (wall) | ratio vs MCML (CPU) | ratio (wall) | Rd ± SE |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        se = f" ± {r['rd_se']:.4f}" if r.get("rd_se") is not None else ""
        ratio = (
            (f"{r['ratio_cpu']:.2f}×", f"{r['ratio_wall']:.2f}×")
            if "ratio_cpu" in r
            else ("1×" if r["kernel"] == "mcml" else "—", "1×" if r["kernel"] == "mcml" else "—")
        )
        lines.append(
            f"| {names[r['kernel']]} | {r['backend']} | {r['runs']} | {r['cpu_photons_per_s']:.3g} | "
            f"{r['wall_photons_per_s']:.3g} | {ratio[0]} | {ratio[1]} | {r['rd']:.4f}{se} |"
        )
    lines += ["", "MCML 1.2.2 (dev set, 4e5 photons) gives Rd = 0.5610 ± 0.0010 for this stack.", ""]
    _write(out, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
