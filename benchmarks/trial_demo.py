"""Record the README's demo trial: plan, run and report ``models/trials/demo.toml`` in a fresh run folder and copy
its report (plus the run log) to ``docs/trial_demo/``.

    python benchmarks/trial_demo.py [--workers 2] [--out docs/trial_demo]

The run folder is a temporary directory (removed afterwards); the report is copied under a temporary name and
renamed, so ``--out`` is never left half-written.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spec", default="demo", help="trial spec (default demo)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument(
        "--out", type=Path, default=REPO / "docs" / "trial_demo", help="report copy (default docs/trial_demo)"
    )
    args = p.parse_args(argv)

    from skinoptics.trials import load_spec, plan_trial, run_trial, write_report

    with tempfile.TemporaryDirectory(prefix="trial-demo-") as tmp:
        run = Path(tmp) / "run"
        plan_trial(load_spec(args.spec), run)
        run_trial(run, workers=args.workers, progress=False)
        write_report(run)
        staged = args.out.with_name(f".{args.out.name}.tmp")
        shutil.rmtree(staged, ignore_errors=True)
        shutil.copytree(run / "report", staged)
        shutil.copy2(run / "runs.jsonl", staged / "runs.jsonl")
        shutil.rmtree(args.out, ignore_errors=True)
        staged.rename(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
