"""Command-line interface: a thin layer over the Python API.

``skinoptics phantoms`` lists the built-in phantoms; ``skinoptics phantom show NAME --wavelength 600`` prints the
per-layer optics. Experiment commands (``validate``, …) register themselves through an ``add_parser(subparsers)``
function in their module.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import SkinOpticsError

#: Modules that add sub-commands (each exposes ``add_parser(subparsers)``).
COMMAND_MODULES = (
    "skinoptics.experiments.sweep",
    "skinoptics.experiments.lesion_image",
    "skinoptics.experiments.validate",
    "skinoptics.experiments.compare",
    "skinoptics.experiments.fit",
    "skinoptics.experiments.bench",
    "skinoptics.experiments.gallery",
    "skinoptics.trials.cli",
    "skinoptics.design.cli",
)


def _cmd_phantoms(args) -> int:
    from .experiments.options import print_listing
    from .tissue import list_phantoms

    return print_listing(list_phantoms())


def format_table(rows: list[dict], fmt: str = "text") -> str:
    """Render :meth:`SkinModel.table` rows as aligned text, Markdown or CSV."""
    cols = [
        ("layer", "layer", "{}"),
        ("thickness_um", "thickness [µm]", "{:.1f}"),
        ("mus_per_mm", "mus [1/mm]", "{:.4g}"),
        ("mua_per_mm", "mua [1/mm]", "{:.4g}"),
        ("g", "g", "{:.3f}"),
        ("n", "n", "{:.3f}"),
        ("musp_per_mm", "mus' [1/mm]", "{:.4g}"),
    ]
    data = [
        [fmtstr.format(r["thickness_mm"] * 1000 if key == "thickness_um" else r[key]) for key, _, fmtstr in cols]
        for r in rows
    ]
    heads = [h for _, h, _ in cols]
    if fmt == "csv":
        return "\n".join([",".join(k for k, _, _ in cols)] + [",".join(r) for r in data])
    widths = [max(len(h), *(len(r[i]) for r in data)) for i, h in enumerate(heads)]
    if fmt == "markdown":
        line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
        return "\n".join([line(heads), "|" + "|".join("-" * (w + 2) for w in widths) + "|"] + [line(r) for r in data])
    line = lambda cells: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))  # noqa: E731
    return "\n".join([line(heads), line(["-" * w for w in widths])] + [line(r) for r in data])


def _cmd_phantom_show(args) -> int:
    from .tissue import load_phantom

    model = load_phantom(args.name)
    print(f"{model.name}: {model.description}")
    print(
        f"optical properties at {args.wavelength:g} nm; medium above n = {model.n_above:g}, below n = {model.n_below:g}"
    )
    print(format_table(model.table(args.wavelength, lesion=not args.no_lesion), args.format))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="skinoptics",
        description="Virtual dermatoscope: layered skin optics, analytic reflectance and a Monte Carlo reference. "
        "Units: mm, 1/mm, nm.",
    )
    parser.add_argument("--version", action="version", version=f"skinoptics {__version__}")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="torch intra-op threads (default: torch's choice; 1 is often faster on a busy machine)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("phantoms", help="list the built-in phantoms", description="List the built-in phantoms.")
    p.set_defaults(func=_cmd_phantoms)

    p = sub.add_parser(
        "phantom", help="inspect a phantom", description="Inspect a phantom (built-in name or .toml path)."
    )
    psub = p.add_subparsers(dest="action", metavar="ACTION")
    show = psub.add_parser(
        "show",
        help="print the per-layer optical table",
        description="Print thickness, mus, mua, g, n and mus' of every layer at one wavelength.",
    )
    show.add_argument("name", help="built-in phantom name (see `skinoptics phantoms`) or a path to a .toml file")
    show.add_argument("--wavelength", type=float, default=600.0, metavar="NM", help="wavelength [nm] (default 600)")
    show.add_argument("--format", choices=("text", "markdown", "csv"), default="text", help="table format")
    show.add_argument("--no-lesion", action="store_true", help="leave the lesion row out")
    show.set_defaults(func=_cmd_phantom_show)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    for mod in COMMAND_MODULES:
        load_command_module(mod).add_parser(sub)
    return parser


class CommandImportError(SkinOpticsError, ImportError):
    """A module listed in :data:`COMMAND_MODULES` could not be imported: the error names it and the cause."""


def load_command_module(name: str):
    """Import one command module of :data:`COMMAND_MODULES`; any failure is a :class:`CommandImportError` naming the
    module and the original error (a command is never silently left out)."""
    try:
        module = importlib.import_module(name)
    except Exception as exc:
        raise CommandImportError(f"command module {name} failed to import: {type(exc).__name__}: {exc}") from exc
    if not callable(getattr(module, "add_parser", None)):
        raise CommandImportError(f"command module {name} has no add_parser(subparsers) function")
    return module


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if args.threads is not None:
        if args.threads < 1:
            parser.error("--threads must be ≥ 1")
        import torch

        torch.set_num_threads(args.threads)
    try:
        return int(args.func(args) or 0)
    except SkinOpticsError as exc:
        print(f"skinoptics: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
