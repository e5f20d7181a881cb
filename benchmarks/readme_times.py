"""The times the README quotes, measured by running the commands it gives (issue 25 item 11).

Three jobs, each run as the README says, in a fresh temporary folder, ``--repeats`` times (median reported):

- ``main``: the main job, ``skinoptics trial run && skinoptics trial report`` (the demo trial: 720 cases on the
  process pool, then its report);
- ``tests``: the default test suite, ``python -m pytest`` from the repository root (what ``.ci/run`` runs); pytest's
  own reported time is recorded beside the wall time (the difference is collection and interpreter start-up);
- ``sweep``: ``skinoptics sweep`` (the VCT-Derma lesion-depth sweep).

Each run records its wall time [s], the children's CPU time [s], the load average before and after and the machine,
so a time measured on a loaded box says so. The README quotes these numbers between record markers
(``tools/regenerate.py --readme``).

Usage::

    python benchmarks/readme_times.py                      # all three, writes benchmarks/readme_times.json
    python benchmarks/readme_times.py --only sweep,tests --pytest-args "tests/test_fresnel.py -q" --out /tmp/t.json
    python benchmarks/readme_times.py --only main --trial-spec tests/some-small-spec.toml --out /tmp/t.json

``--pytest-args`` and ``--trial-spec`` are for trying the script on a small subset; the recorded run uses neither.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "benchmarks" / "readme_times.json"
JOBS = ("main", "tests", "sweep")
_PYTEST_TIME = re.compile(r" in (\d+(?:\.\d+)?)s")


def _skinoptics(*args: str) -> list[str]:
    return [sys.executable, "-m", "skinoptics.cli", *args]


def _commands(job: str, workdir: Path, args) -> list[list[str]]:
    """The command lines of one job (run in order, in ``workdir``; the tests run from the repository root)."""
    if job == "main":
        spec = [str(Path(args.trial_spec).resolve())] if args.trial_spec else []
        run = ["--run", str(workdir / "trial-demo")] if args.trial_spec else []
        return [_skinoptics("trial", "run", *spec, *run, "--quiet"), _skinoptics("trial", "report", *(run[1:] or []))]
    if job == "tests":
        return [[sys.executable, "-m", "pytest", *shlex.split(args.pytest_args or "")]]
    if job == "sweep":
        return [_skinoptics("sweep", "--out", str(workdir / "vct-derma-sweep"))]
    raise ValueError(job)


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def time_job(job: str, args) -> dict:
    """One run of ``job``: wall and CPU time [s], pytest's own time for the tests, load before and after."""
    workdir = Path(tempfile.mkdtemp(prefix=f"readme-times-{job}-"))
    cmds = _commands(job, workdir, args)
    env = dict(os.environ)
    load0, cpu0, t0 = os.getloadavg(), _children_cpu(), time.perf_counter()
    reported = None
    try:
        for cmd in cmds:
            r = subprocess.run(
                cmd, cwd=REPO if job == "tests" else workdir, env=env, capture_output=True, text=True, check=False
            )
            if r.returncode:
                tail = (r.stdout + r.stderr)[-2000:]
                raise SystemExit(f"readme_times: {job}: `{shlex.join(cmd)}` exited {r.returncode}:\n{tail}")
            if job == "tests":
                found = _PYTEST_TIME.findall(r.stdout.strip().splitlines()[-1] if r.stdout.strip() else "")
                reported = float(found[-1]) if found else None
    finally:
        wall = time.perf_counter() - t0
        shutil.rmtree(workdir, ignore_errors=True)
    return dict(
        wall_s=wall,
        cpu_s=_children_cpu() - cpu0,
        pytest_s=reported,
        load_before=load0,
        load_after=os.getloadavg(),
        commands=[shlex.join(c) for c in cmds],
    )


def summarise(runs: list[dict]) -> dict:
    """Median wall time [s] and [min] over the runs, with the runs themselves."""
    wall = statistics.median(r["wall_s"] for r in runs)
    out = dict(wall_s=wall, wall_min=wall / 60, runs=runs)
    pyt = [r["pytest_s"] for r in runs if r["pytest_s"] is not None]
    if pyt:
        out["pytest_s"] = statistics.median(pyt)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default=",".join(JOBS), help=f"comma-separated jobs (default {','.join(JOBS)})")
    p.add_argument("--repeats", type=int, default=1, help="runs per job; the median is reported (default 1)")
    p.add_argument("--pytest-args", default=None, help="arguments for pytest (default: none, the whole default suite)")
    p.add_argument("--trial-spec", default=None, help="spec for the main job (default: the built-in demo)")
    p.add_argument("--out", type=Path, default=OUT, help=f"JSON output (default {OUT.relative_to(REPO)})")
    args = p.parse_args(argv)
    jobs = [j.strip() for j in args.only.split(",") if j.strip()]
    bad = [j for j in jobs if j not in JOBS]
    if bad or not jobs:
        p.error(f"--only: {bad or jobs} not allowed (allowed: a comma-separated subset of {', '.join(JOBS)})")
    if args.repeats < 1:
        p.error(f"--repeats: {args.repeats} not allowed (allowed: an integer ≥ 1)")
    from skinoptics.experiments.bench import machine_info

    result = dict(
        machine=machine_info(),
        subset=dict(pytest_args=args.pytest_args, trial_spec=args.trial_spec),
        complete=args.pytest_args is None and args.trial_spec is None and set(jobs) == set(JOBS),
    )
    for job in jobs:
        result[job] = summarise([time_job(job, args) for _ in range(args.repeats)])
        print(f"{job}: {result[job]['wall_s']:.1f} s", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
