"""Trial engine throughput: one process-pool worker vs two, and a local Dask cluster (2 × 1 thread), same trial.

Runs the demo trial (``models/trials/demo.toml``) cut to ``--patients`` patients (3 devices each) on each engine,
``--rounds`` times with the engine order rotated per round (the box is shared, so interleaving spreads the load
noise over the engines), and records per run: wall time, cases/s, the sum of per-case compute (render + reader)
time, the engine overhead per case and the load average. Targets (issue 15): process pool with 2 workers ≥ 1.7× one
worker; Dask local cluster within 15 % of the process pool; engine overhead per case ≤ 5 % of the render time.

Two overheads are reported:

- ``task``: (Σ shard task wall − Σ case compute) / Σ case compute: reading the manifest row group, writing the PNGs
  and the Parquet part, renames — what the engine adds to each case inside the workers;
- ``run``: (wall × workers − Σ case compute) / Σ case compute: everything else too (worker start-up and imports,
  the driver, scheduling, the idle tail when one worker finishes first).

The worker's CPU time per case (``time.process_time``) beside its wall time per case tells the engine's cost apart
from waiting for a core that other programs hold: on a shared box the wall time per case grows with the number of
workers while the CPU time per case stays put.

Throughput is given on the whole wall time and "after the first shard" (cases after the first committed shard over
the time after it), which leaves out the engine's start-up (pool/cluster start, imports), a fixed cost per run.

Usage::

    python benchmarks/trial_engines.py --patients 48 --rounds 2     # writes benchmarks/trial_engines.{json,md}
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
CONFIGS = (("process", 1), ("process", 2), ("dask", 2))


def _burn(_):
    """A fixed pure-Python CPU load [s wall, s CPU]: the control for what the box gives two processes."""
    t, c, s = time.perf_counter(), time.process_time(), 0
    for i in range(6_000_000):
        s += i * i
    return time.perf_counter() - t, time.process_time() - c


def box_scaling() -> dict:
    """Throughput of 2 processes over 1 on the same fixed CPU load (2.0 on two free cores; no skinoptics code)."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(_burn, [0, 1])  # warm both
        one = [pool.map(_burn, [0])[0][0] for _ in range(2)]
        two = [max(w for w, _ in pool.map(_burn, [0, 1])) for _ in range(2)]
    return dict(one_s=one, two_s=two, scaling=2 * statistics.median(one) / statistics.median(two))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--patients", type=int, default=48)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default=str(HERE / "trial_engines"))
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from skinoptics.experiments.bench import machine_info
    from skinoptics.trials import plan_trial, run_trial, spec_from_dict
    from skinoptics.trials.spec import builtin_spec_path

    raw = tomllib.loads(builtin_spec_path("demo").read_text())
    raw["population"]["patients"] = args.patients
    spec = spec_from_dict(raw, "demo.toml (patients cut)")
    root = Path(tempfile.mkdtemp(prefix="trial-bench-"))
    runs, controls = [], []
    try:
        for r in range(args.rounds):
            controls.append(box_scaling())
            print(
                f"round {r} control: 2 processes / 1 on a fixed CPU load = {controls[-1]['scaling']:.2f}×", flush=True
            )
            order = CONFIGS[r % len(CONFIGS) :] + CONFIGS[: r % len(CONFIGS)]
            for engine, workers in order:
                folder = root / f"{engine}-{workers}-{r}"
                plan_trial(spec, folder)
                load0 = os.getloadavg()
                rec = run_trial(folder, engine=engine, workers=workers, progress=False)
                rec.update(
                    round=r,
                    load_before=load0,
                    cases_per_s=rec["cases_run"] / rec["wall_s"],
                    steady_cases_per_s=rec["cases_after_first"] / (rec["wall_s"] - rec["first_shard_s"]),
                )
                runs.append(rec)
                print(
                    f"round {r} {engine} × {workers}: {rec['wall_s']:.1f} s, {rec['cases_per_s']:.2f} cases/s, "
                    f"task overhead {100 * rec['task_overhead_fraction']:.2f} %, run overhead "
                    f"{100 * rec['overhead_fraction']:.1f} %, load {load0[0]:.1f}",
                    flush=True,
                )
                shutil.rmtree(folder)
    finally:
        shutil.rmtree(root, ignore_errors=True)

    def med(engine, workers, key):
        return statistics.median(x[key] for x in runs if x["engine"] == engine and x["workers"] == workers)

    p1, p2, d2 = (med(e, w, "cases_per_s") for e, w in CONFIGS)

    def ratios(key, num, den):
        return [
            a[key] / b[key]
            for a in runs
            for b in runs
            if a["round"] == b["round"] and (a["engine"], a["workers"]) == num and (b["engine"], b["workers"]) == den
        ]

    steady_speedup = ratios("steady_cases_per_s", ("process", 2), ("process", 1))
    steady_dask = ratios("steady_cases_per_s", ("dask", 2), ("process", 2))
    speedups = [
        a["cases_per_s"] / b["cases_per_s"]
        for a in runs
        for b in runs
        if a["round"] == b["round"]
        and (a["engine"], a["workers"]) == ("process", 2)
        and (b["engine"], b["workers"]) == ("process", 1)
    ]
    dask_ratio = [
        a["cases_per_s"] / b["cases_per_s"]
        for a in runs
        for b in runs
        if a["round"] == b["round"] and a["engine"] == "dask" and (b["engine"], b["workers"]) == ("process", 2)
    ]
    summary = dict(
        cases=runs[0]["cases_run"],
        patients=args.patients,
        rounds=args.rounds,
        box_scaling=dict(
            median=statistics.median(c["scaling"] for c in controls), per_round=[c["scaling"] for c in controls]
        ),
        median_cases_per_s={"process×1": p1, "process×2": p2, "dask×2": d2},
        speedup_process2_over_1=dict(median=statistics.median(speedups), per_round=speedups, target=1.7),
        dask_over_process=dict(median=statistics.median(dask_ratio), per_round=dask_ratio, target=0.85),
        median_steady_cases_per_s={f"{e}×{w}": med(e, w, "steady_cases_per_s") for e, w in CONFIGS},
        steady_speedup_process2_over_1=dict(median=statistics.median(steady_speedup), per_round=steady_speedup),
        steady_dask_over_process=dict(median=statistics.median(steady_dask), per_round=steady_dask),
        task_overhead_fraction={f"{e}×{w}": med(e, w, "task_overhead_fraction") for e, w in CONFIGS},
        run_overhead_fraction={f"{e}×{w}": med(e, w, "overhead_fraction") for e, w in CONFIGS},
        compute_s_per_case={f"{e}×{w}": med(e, w, "compute_s") / runs[0]["cases_run"] for e, w in CONFIGS},
        cpu_s_per_case={f"{e}×{w}": med(e, w, "cpu_s") / runs[0]["cases_run"] for e, w in CONFIGS},
        first_shard_s={f"{e}×{w}": med(e, w, "first_shard_s") for e, w in CONFIGS},
    )
    record = dict(
        controls=controls,
        machine=machine_info(),
        time=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        summary=summary,
        runs=runs,
    )
    Path(args.out + ".json").write_text(json.dumps(record, indent=1))
    s = summary
    md = [
        f"# Trial engine throughput ({s['cases']} cases: demo trial cut to {args.patients} patients × 3 devices; "
        f"{args.rounds} rounds, engine order rotated)",
        "",
        f"Recorded {record['time']} on a shared 2-core box (load averages per run below).",
        "",
        "| engine | median cases/s | after the first shard, cases/s | wall per case in the worker [s] | "
        "CPU per case [s] | task overhead | run overhead (start-up included) |",
        "|---|---|---|---|---|---|---|",
    ]
    for e, w in CONFIGS:
        k = f"{e}×{w}"
        md.append(
            f"| {k} | {s['median_cases_per_s'][k]:.2f} | {s['median_steady_cases_per_s'][k]:.2f} | "
            f"{s['compute_s_per_case'][k]:.3f} | {s['cpu_s_per_case'][k]:.3f} | "
            f"{100 * s['task_overhead_fraction'][k]:.2f} % | {100 * s['run_overhead_fraction'][k]:.1f} % |"
        )
    md += [
        "",
        f"- control (no skinoptics code): 2 processes / 1 on a fixed pure-Python CPU load: median "
        f"**{s['box_scaling']['median']:.2f}×** (per round "
        f"{', '.join(f'{v:.2f}' for v in s['box_scaling']['per_round'])}; 2.0 on two free cores)",
        f"- process pool 2 workers / 1 worker: median **{s['speedup_process2_over_1']['median']:.2f}×** "
        f"(per round {', '.join(f'{v:.2f}' for v in speedups)}; target ≥ 1.7)",
        f"- Dask local 2×1 / process pool 2: median **{s['dask_over_process']['median']:.2f}** "
        f"(per round {', '.join(f'{v:.2f}' for v in dask_ratio)}; target ≥ 0.85)",
        f"- after the first shard (start-up excluded): process 2/1 "
        f"**{s['steady_speedup_process2_over_1']['median']:.2f}×**, Dask/process "
        f"**{s['steady_dask_over_process']['median']:.2f}**",
        "",
        "| round | engine | wall [s] | cases/s | Σ compute [s] | first shard at [s] | load (1 min) before |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in runs:
        md.append(
            f"| {x['round']} | {x['engine']}×{x['workers']} | {x['wall_s']:.1f} | {x['cases_per_s']:.2f} | "
            f"{x['compute_s']:.1f} | {x['first_shard_s']:.1f} | {x['load_before'][0]:.1f} |"
        )
    Path(args.out + ".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
