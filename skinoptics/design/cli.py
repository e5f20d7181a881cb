"""``skinoptics design [SPEC]``: the command line of :mod:`skinoptics.design` (a thin layer)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["add_parser"]

DEFAULT_DESIGN_SPEC = "demo"


def _run(args) -> int:
    from . import load_design, run_design

    spec = load_design(args.spec)
    run = args.run or f"design-{Path(args.spec).stem}"
    meta = run_design(spec, run, progress=not args.quiet)
    print(
        f"{run}: sensor {meta['sensor']}, exposure {meta['exposure']:.3f}, extinction {meta['extinction_ratio']:.2e}; "
        f"{meta['timings']['total_s']:.0f} s"
    )
    if "report" in meta:
        print(Path(meta["report"]["folder"], "summary.md").read_text())
    return 0


def add_parser(subparsers) -> None:
    """Register ``skinoptics design``."""
    p = subparsers.add_parser(
        "design",
        help="optimise a dermatoscope by gradient and prove it on held-out patients",
        description="Optimise the illumination, colour correction, exposure and polariser (and pick a sensor) over "
        "a training population, then compare the design with the trial's stock devices on held-out patients. "
        "Specs: built-in names (demo) or a .toml path. Runs resume from their checkpoints.",
    )
    p.add_argument(
        "spec", nargs="?", default=DEFAULT_DESIGN_SPEC, help="built-in design spec or .toml path (default demo)"
    )
    p.add_argument("--run", default=None, help="run folder (default ./design-SPEC)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
