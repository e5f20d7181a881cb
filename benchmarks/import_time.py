"""Start-up time of ``import skinoptics`` and ``skinoptics --help`` (issue 24 target: each ≤ 1 s).

A speed target, so it is measured here and not in a timed test (``tests/test_cli.py`` checks instead that neither
loads torch, colour-science, matplotlib or kornia). Each of the two commands runs ``--rounds`` times in a fresh
interpreter, interleaved so that the load of a shared machine falls on both alike; a plain ``python -c pass`` runs
beside them as the interpreter's own start-up, so the package's share can be read off on a loaded box. It reports
the median and the minimum wall time of each, the load average, and the ten most expensive imports of
``import skinoptics`` from ``python -X importtime`` (cumulative microseconds).

Usage::

    python benchmarks/import_time.py                 # writes benchmarks/import_time.{json,md}
    python benchmarks/import_time.py --rounds 5 --out /tmp/it
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
TARGET_S = 1.0


def commands() -> dict[str, list[str]]:
    """The timed commands: the bare interpreter, ``import skinoptics`` and ``skinoptics --help``."""
    exe = shutil.which("skinoptics")
    help_cmd = [exe, "--help"] if exe else [sys.executable, "-m", "skinoptics.cli", "--help"]
    return {
        "python -c pass": [sys.executable, "-c", "pass"],
        "import skinoptics": [sys.executable, "-c", "import skinoptics"],
        "skinoptics --help": help_cmd,
    }


def run_once(cmd: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system of the child) [s] of one run of ``cmd`` (output discarded; a failure
    raises). The CPU time is what the command costs itself; the wall time adds waiting for a core on a busy box."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def top_imports(n: int = 10) -> list[dict]:
    """The ``n`` imports with the largest cumulative time under ``python -X importtime -c 'import skinoptics'``."""
    r = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import skinoptics"], capture_output=True, text=True, check=True
    )
    rows = []
    for line in r.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line or "cumulative" in line:
            continue
        self_us, cum_us, name = (p.strip() for p in line[len("import time:") :].split("|"))
        rows.append({"module": name, "self_us": int(self_us), "cumulative_us": int(cum_us)})
    return sorted(rows, key=lambda d: -d["cumulative_us"])[:n]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15, help="runs of each command (interleaved); default 15")
    ap.add_argument("--out", type=Path, default=HERE / "import_time", help="output stem (.json and .md)")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds {args.rounds}: must be ≥ 1")
    cmds = commands()
    for cmd in cmds.values():  # warm the file cache and the bytecode caches once
        run_once(cmd)
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in cmds}
    load_before = os.getloadavg()[0]
    for _ in range(args.rounds):
        for name, cmd in cmds.items():
            times[name].append(run_once(cmd))
    load_after = os.getloadavg()[0]
    rows = []
    for name, ts in times.items():
        walls, cpus = [w for w, _ in ts], [c for _, c in ts]
        med = statistics.median(walls)
        rows.append(
            dict(
                command=name,
                runs=len(ts),
                median_s=med,
                min_s=min(walls),
                max_s=max(walls),
                cpu_median_s=statistics.median(cpus),
                target_s=None if name == "python -c pass" else TARGET_S,
                met=None if name == "python -c pass" else med <= TARGET_S,
            )
        )
    result = dict(
        rounds=args.rounds,
        python=sys.version.split()[0],
        logical_cores=os.cpu_count(),
        load_avg_1min=[load_before, load_after],
        rows=rows,
        top_imports=top_imports(),
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    md = [
        "# Start-up time: `import skinoptics` and `skinoptics --help`",
        "",
        f"`python benchmarks/import_time.py --rounds {args.rounds}`: each command in a fresh interpreter, "
        f"interleaved, {args.rounds} runs each; load average {load_before:.1f} before, {load_after:.1f} after "
        f"({os.cpu_count()} logical cores). Target ≤ {TARGET_S:g} s (median).",
        "",
        "| command | wall median [s] | wall min [s] | wall max [s] | CPU median [s] | target | met |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        target = "–" if r["target_s"] is None else f"≤ {r['target_s']:g} s"
        met = "–" if r["met"] is None else ("yes" if r["met"] else "**no**")
        md.append(
            f"| `{r['command']}` | {r['median_s']:.3f} | {r['min_s']:.3f} | {r['max_s']:.3f} | "
            f"{r['cpu_median_s']:.3f} | {target} | {met} |"
        )
    md += ["", "The ten most expensive imports of `import skinoptics` (`python -X importtime`, cumulative):", ""]
    md += ["| module | cumulative [ms] | self [ms] |", "|---|---|---|"]
    md += [
        f"| `{t['module']}` | {t['cumulative_us'] / 1e3:.1f} | {t['self_us'] / 1e3:.1f} |"
        for t in result["top_imports"]
    ]
    args.out.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
