"""``skinoptics bench`` on the command line."""

from __future__ import annotations

import sys

from .config import DEFAULT_DEV_ACCURACY, DEFAULT_OUT, ROW_BUDGET_S
from .runner import run_bench

__all__ = ["add_parser", "run"]


def run(args) -> int:
    if args.suite == "speed":
        from .speed import run_speed

        run_speed(args.out, baseline=args.baseline, quick=args.quick)
        return 0
    run_bench(
        quick=args.quick,
        out_dir=args.out,
        mc_ref=args.mc_ref,
        regenerate_mc=args.regenerate_mc,
        device=args.device,
        full=args.full,
        dev_accuracy=args.dev_accuracy or None,
    )
    return 0


def add_parser(subparsers):
    import argparse

    p = subparsers.add_parser(
        "bench",
        help="run time against error of the forward configurations vs Monte Carlo",
        description=sys.modules[__package__].__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--quick", action="store_true", help="smoke run (< 1 min)")
    p.add_argument(
        "--out",
        default=str(DEFAULT_OUT),
        help=f"output folder (default: ./{DEFAULT_OUT}; the recorded run is benchmarks/bench_results)",
    )
    p.add_argument("--device", default="cpu", help="torch device of the analytic renders: cpu (default) or cuda")
    p.add_argument(
        "--full",
        action="store_true",
        help=f"also run the scaling rows predicted to take over {ROW_BUDGET_S:.0f} s each (e.g. 1024² "
        "forward+backward)",
    )
    p.add_argument(
        "--mc-ref",
        default=None,
        metavar="PATH",
        help="cached MC reference images (default: the converged copy shipped with the package, "
        "skinoptics/data/mc_images_ref_v2.pt; with "
        "--regenerate-mc: OUT/mc_images_ref.pt)",
    )
    p.add_argument("--regenerate-mc", action="store_true", help="re-run the MC reference into --mc-ref first (~25 min)")
    p.add_argument(
        "--dev-accuracy",
        default=str(DEFAULT_DEV_ACCURACY),
        metavar="PATH",
        help=f"JSON record of the solvers' MCML dev-set error (default: ./{DEFAULT_DEV_ACCURACY}; "
        "'' to leave those columns out)",
    )
    p.add_argument(
        "--suite",
        choices=("default", "speed"),
        default="default",
        help="'speed': the megapixel speed levers of issue 13 in T_ref units (skinoptics.experiments.bench.speed)",
    )
    p.add_argument(
        "--baseline",
        default=None,
        metavar="PATH",
        help="with --suite speed: a checkout of older code to time and compare against in the same run",
    )
    p.set_defaults(func=run)
    return p
