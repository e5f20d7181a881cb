"""``skinoptics trial plan|run|status|report``: the command line of :mod:`skinoptics.trials` (a thin layer)."""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

from ..errors import SkinOpticsError

__all__ = ["add_parser", "parse_resources", "worker_count"]

DEFAULT_SPEC = "demo"


def _default_run(spec: str) -> str:
    return f"trial-{Path(spec).stem}"


def _security(args):
    if not (args.tls_ca or args.tls_cert):
        return None
    from distributed.security import Security

    return Security(
        tls_ca_file=args.tls_ca, tls_client_cert=args.tls_cert, tls_client_key=args.tls_key, require_encryption=True
    )


def worker_count(text: str) -> int:
    """``--workers``: an integer in [1, MAX_WORKERS] (an argparse ``type``)."""
    from .engine import MAX_WORKERS

    try:
        n = int(text)
    except ValueError:
        n = None
    if n is None or not 1 <= n <= MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"value {text!r} is not allowed (allowed: an integer in [1, {MAX_WORKERS}])")
    return n


_RESOURCE = re.compile(r"\s*([A-Za-z_][\w.-]*)\s*=\s*([^,=\s]+)\s*")


def parse_resources(text: str) -> dict[str, float]:
    """``--resources NAME=AMOUNT[,NAME=AMOUNT…]`` (e.g. ``GPU=1``) → ``{name: amount}`` (an argparse ``type``)."""
    out = {}
    for item in text.split(","):
        m = _RESOURCE.fullmatch(item)
        try:
            amount = float(m.group(2)) if m else math.nan
        except ValueError:
            amount = math.nan
        if not m or not math.isfinite(amount) or amount <= 0:
            raise argparse.ArgumentTypeError(
                f"{item.strip()!r} in {text!r} is not allowed (allowed: NAME=AMOUNT[,NAME=AMOUNT…] with AMOUNT a "
                "number > 0, e.g. GPU=1)"
            )
        out[m.group(1)] = amount
    return out


def _plan(args) -> int:
    from . import load_spec, plan_trial

    spec = load_spec(args.spec)
    run = args.run or _default_run(args.spec)
    meta = plan_trial(spec, run, force=args.force)
    print(
        f"{run}: {meta['cases']} cases ({meta['patients']} patients × {len(meta['devices'])} devices, "
        f"{spec.data['trial']['design']}), {meta['shards']} shards, spec {meta['spec_hash'][:12]}"
    )
    return 0


def _run(args) -> int:
    from . import load_spec, plan_trial, run_trial
    from .manifest import META, read_meta

    spec = args.spec or DEFAULT_SPEC
    run = args.run or _default_run(spec)
    planned = (Path(run) / META).is_file()
    if args.spec or not planned:
        spec = load_spec(spec)
        if planned and read_meta(run)["spec_hash"] != spec.hash:  # refused, never mixed (`run` has no --force)
            from ..outputs import is_owned

            replan = (
                f"replan it with `skinoptics trial plan {args.spec} --run {run} --force`"
                if is_owned(run)
                else "remove it yourself (skinoptics did not create it, so it never replaces it)"
            )
            raise SkinOpticsError(
                f"{Path(run).resolve()}: planned from another spec (hash {read_meta(run)['spec_hash'][:12]} ≠ "
                f"{spec.hash[:12]}); resume it with `skinoptics trial run --run {run}` (no spec), run this spec in "
                f"another folder (--run), or {replan}"
            )
        plan_trial(spec, run)
    rec = run_trial(
        run,
        engine=args.engine,
        workers=args.workers,
        address=args.address,
        security=_security(args),
        resources=args.resources,
        progress=not args.quiet,
        limit_shards=args.limit_shards,
    )
    for q in rec["quarantined"]:
        print(f"{run}: a damaged result part was moved to {q} and its shard computed again")
    print(
        f"{run}: {rec['cases_done']} / {rec['cases']} cases done ({rec['cases_run']} now, {rec['errors']} errors) "
        f"in {rec['wall_s']:.1f} s on {args.engine} × {rec['workers']}; engine overhead "
        f"{rec['overhead_fraction'] * 100:.1f} % of compute per case"
    )
    return 0


def _status(args) -> int:
    from . import trial_status

    s = trial_status(args.run)
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        print(
            f"{args.run}: {s['name']}: {s['cases_done']} / {s['cases']} cases, {s['shards_done']} / {s['shards']} "
            f"shards, {s['errors']} case errors{' (complete)' if s['complete'] else ''}"
        )
        for shard, why in s["damaged"].items():
            print(f"{args.run}: shard {shard} is not done: {why}; `skinoptics trial run --run {args.run}` redoes it")
    return 0


def _report(args) -> int:
    from . import write_report

    r = write_report(args.run)
    print(Path(r["folder"], "summary.md").read_text())
    print(f"report: {r['folder']} ({len(r['files'])} files)")
    return 0


def add_parser(subparsers) -> None:
    """Register ``skinoptics trial``."""
    p = subparsers.add_parser(
        "trial",
        help="virtual clinical trials: population × devices → results table → report",
        description="Plan, run (process pool or Dask), follow and report a virtual clinical trial described by a "
        "TOML spec (built-ins: demo, vct-derma-sweep; or a path). Runs resume where they stopped.",
    )
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    pl = sub.add_parser("plan", help="write the manifest (one row per case) into the run folder")
    pl.add_argument("spec", nargs="?", default=DEFAULT_SPEC, help="built-in spec name or .toml path (default demo)")
    pl.add_argument("--run", default=None, help="run folder (default ./trial-SPEC)")
    pl.add_argument(
        "--force",
        action="store_true",
        help="replace a run folder of another spec (only one that `plan` created; never a folder of other files)",
    )
    pl.set_defaults(func=_plan)
    r = sub.add_parser("run", help="run or resume the cases (plans first when needed)")
    r.add_argument(
        "spec",
        nargs="?",
        default=None,
        help="spec (default demo); checked against the run folder's plan when both exist",
    )
    r.add_argument("--run", default=None, help="run folder (default ./trial-SPEC)")
    r.add_argument(
        "--engine",
        choices=("process", "dask", "serial"),
        default="process",
        help="process pool (default), Dask (local 127.0.0.1 cluster or --address) or serial",
    )
    r.add_argument("--workers", type=worker_count, default=2, help="worker processes, 1 torch thread each (default 2)")
    r.add_argument("--address", default=None, help="Dask scheduler address (tcp://host:8786 or tls://…)")
    r.add_argument("--tls-ca", default=None, help="TLS CA file for a tls:// scheduler")
    r.add_argument("--tls-cert", default=None, help="TLS client certificate file")
    r.add_argument("--tls-key", default=None, help="TLS client key file")
    r.add_argument(
        "--resources", type=parse_resources, default=None, help="Dask resources per shard, NAME=AMOUNT,… (e.g. GPU=1)"
    )
    r.add_argument("--limit-shards", type=int, default=None, help="stop after N shards (resume later)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_run)
    st = sub.add_parser("status", help="cases and shards done")
    st.add_argument("run", nargs="?", default=_default_run(DEFAULT_SPEC), help="run folder (default ./trial-demo)")
    st.add_argument("--json", action="store_true", help="print JSON")
    st.set_defaults(func=_status)
    rp = sub.add_parser("report", help="Markdown summary, plots, contact sheet, best device per subgroup")
    rp.add_argument("run", nargs="?", default=_default_run(DEFAULT_SPEC), help="run folder (default ./trial-demo)")
    rp.set_defaults(func=_report)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
