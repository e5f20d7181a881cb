"""``skinoptics validate``: the analytic solvers against the Monte Carlo reference on a small test grid.

Default grid: the VCT-Derma Model 2 phantom at 8 wavelengths across 400–700 nm, without the lesion and with the
1 mm lesion (a laterally infinite layer, as the 1-D solvers see it) at 4 depths; plus the grey Model 1 at 600 nm
with the same depths. Every stack is solved by each analytic method (``skinoptics.solvers.METHODS``) and traced by
:func:`skinoptics.montecarlo.simulate` (pencil beam, collimated normal incidence, specular excluded from Rd).

Outputs: a CSV with one row per (model, depth, wavelength, method), a plot of the relative Rd error
(analytic − MC)/MC per method, wavelength and depth, a printed summary, and the run-time ratio MC / analytic
measured in the same run.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import solvers
from ..errors import SkinOpticsError, ValidationError
from .options import float_list, name_list

__all__ = ["run_validation", "ValidationReport", "add_parser", "VALIDATION_DEPTHS_MM"]

#: Lesion top depths [mm] of the default grid (the first, fourth, seventh and fourteenth of the paper's sweep)
VALIDATION_DEPTHS_MM = (0.0258, 0.0858, 0.1458, 0.2858)


@dataclass
class ValidationReport:
    """What :func:`run_validation` measured.

    Attributes
    ----------
    rows : list of dict
        One per (model, lesion depth, wavelength, method): ``mc_rd``, ``mc_rd_se``, ``rd``, ``rel_error``
        (analytic − MC)/MC, ``z`` = (analytic − MC)/SE, ``note`` (the error message where a method refused the
        stack; its ``rd`` is then NaN).
    mc_seconds, analytic_seconds : float, dict
        Wall-clock time of all MC runs and of each analytic method over the same stacks [s].
    summary : dict
        Per method: mean and max |relative error|, and the MC/analytic time ratio.
    csv_path, plot_path : Path or None
    """

    rows: list[dict]
    mc_seconds: float
    analytic_seconds: dict
    summary: dict
    csv_path: Path | None = None
    plot_path: Path | None = None
    config: dict = field(default_factory=dict)


def _methods(requested):
    available = tuple(solvers.SOLVERS)
    if requested is None:
        return available
    bad = [m for m in requested if m not in available]
    if bad:
        raise ValidationError("methods", bad, f"a subset of {available}", source="validate")
    return tuple(requested)


def _grid(models, wavelengths, depths, grey_model, grey_wavelength, dtype):
    """Yield (model name, depth or None, OpticalProperties (L, N))."""
    import torch

    from ..tissue import load_phantom

    for name in models:
        m = load_phantom(name)
        wl = torch.as_tensor(wavelengths, dtype=dtype)
        yield name, None, m.optical_properties(wl)
        for d in depths:
            yield name, float(d), m.optical_properties(wl, lesion_depth_mm=float(d))
    if grey_model:
        m = load_phantom(grey_model)
        wl = torch.tensor([float(grey_wavelength)], dtype=dtype)
        yield grey_model, None, m.optical_properties(wl)
        for d in depths:
            yield grey_model, float(d), m.optical_properties(wl, lesion_depth_mm=float(d))


def run_validation(
    *,
    models=("vct-derma-model2",),
    wavelengths=None,
    n_wavelengths: int = 8,
    depths_mm=VALIDATION_DEPTHS_MM,
    grey_model: str | None = "vct-derma-model1",
    grey_wavelength_nm: float = 600.0,
    n_photons: int = 10_000,
    methods=None,
    seed: int = 0,
    out_dir: str | Path | None = "validate_out",
    plot: bool = True,
    progress: bool = True,
    compile: bool = False,
    verbose: bool = True,
) -> ValidationReport:
    """Compare every analytic solver with the Monte Carlo reference on a small grid of stacks.

    Parameters
    ----------
    models : sequence of str
        Phantoms evaluated at all wavelengths (default VCT-Derma Model 2).
    wavelengths : sequence of float, optional
        Wavelength grid [nm]; default ``n_wavelengths`` points evenly spaced over 400–700 nm.
    depths_mm : sequence of float
        Lesion top depths [mm]; each adds a stack with the lesion inserted as a laterally infinite layer.
        The lesion-free stack is always included.
    grey_model : str or None
        The grey phantom (Model 1) evaluated at ``grey_wavelength_nm`` [nm] only, with the same depths.
    n_photons : int
        Photons per stack (each traced at all wavelengths of the stack).
    methods : sequence of str, optional
        Analytic methods; default all of ``skinoptics.solvers.METHODS``.
    seed : int
        Seed of the first MC run (each stack adds its index).
    out_dir : path or None
        Where the CSV (``validate.csv``) and the plot (``validate_rd_error.png``) go; None writes nothing.
    compile : bool
        Use the torch.compile MC kernel (faster for large photon counts; compiles once).

    Returns
    -------
    ValidationReport
    """
    import torch

    from ..montecarlo import simulate

    methods = _methods(methods)
    if not isinstance(n_photons, int) or n_photons < 2:
        raise ValidationError("n_photons", n_photons, "an integer ≥ 2", source="validate")
    if wavelengths is None:
        if n_wavelengths < 1:
            raise ValidationError("n_wavelengths", n_wavelengths, "≥ 1", source="validate")
        wavelengths = torch.linspace(400.0, 700.0, n_wavelengths, dtype=torch.float64).tolist()
    depths = tuple(float(d) for d in depths_mm)
    dtype = torch.float64
    rows: list[dict] = []
    t_mc = 0.0
    t_an = {m: 0.0 for m in methods}
    stacks = list(_grid(models, wavelengths, depths, grey_model, grey_wavelength_nm, dtype))
    for k, (name, depth, props) in enumerate(stacks):
        an, notes = {}, {}
        for m in methods:
            t0 = time.perf_counter()
            try:
                res = solvers.reflectance(props, method=m)
            except SkinOpticsError as exc:  # a method that does not support this stack: recorded, not fatal
                notes[m] = str(exc)
                an[m] = None
                if verbose:
                    print(f"  {m} skipped on {name} (depth {depth}): {exc}", flush=True)
                continue
            finally:
                t_an[m] += time.perf_counter() - t0
            an[m] = res.diffuse.detach()
        t0 = time.perf_counter()
        mc = simulate(props, n_photons, seed=seed + k, progress=progress, compile=compile)
        t_mc += time.perf_counter() - t0
        for j, wl in enumerate(props.wavelengths.tolist()):
            ref, se = float(mc.diffuse_reflectance[j]), float(mc.diffuse_reflectance_se[j])
            for m in methods:
                rd = float(an[m][j]) if an[m] is not None else math.nan
                rows.append(
                    dict(
                        model=name,
                        lesion_depth_mm="" if depth is None else depth,
                        wavelength_nm=wl,
                        method=m,
                        rd=rd,
                        mc_rd=ref,
                        mc_rd_se=se,
                        rel_error=(rd - ref) / ref if ref > 0 else math.nan,
                        z=(rd - ref) / se if se > 0 else math.nan,
                        note=notes.get(m, ""),
                    )
                )
        if verbose:
            label = "no lesion" if depth is None else f"lesion at {depth:g} mm"
            print(
                f"[{k + 1}/{len(stacks)}] {name}, {label}: MC {mc.elapsed_s:.1f} s "
                f"({mc.photons_per_second:.3g} photons/s)",
                flush=True,
            )
    summary = {}
    for m in methods:
        errs = [abs(r["rel_error"]) for r in rows if r["method"] == m and math.isfinite(r["rel_error"])]
        failed = sum(1 for r in rows if r["method"] == m and r["note"])
        summary[m] = dict(
            failed_rows=failed,
            mean_abs_rel_error=sum(errs) / len(errs) if errs else math.nan,
            max_abs_rel_error=max(errs) if errs else math.nan,
            analytic_seconds=t_an[m],
            mc_over_analytic=t_mc / max(t_an[m], 1e-12),
        )
    report = ValidationReport(
        rows=rows,
        mc_seconds=t_mc,
        analytic_seconds=t_an,
        summary=summary,
        config=dict(
            models=list(models),
            wavelengths=list(wavelengths),
            depths_mm=list(depths),
            grey_model=grey_model,
            n_photons=n_photons,
            methods=list(methods),
            seed=seed,
        ),
    )
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        report.csv_path = out / "validate.csv"
        with report.csv_path.open("w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
            wr.writeheader()
            wr.writerows(rows)
        if plot:
            report.plot_path = out / "validate_rd_error.png"
            _plot(rows, methods, report.plot_path)
    if verbose:
        print(format_summary(report))
    return report


def _plot(rows, methods, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(methods), figsize=(5.0 * len(methods), 4.0), squeeze=False, sharey=True)
    for ax, m in zip(axes[0], methods):
        groups: dict = {}
        for r in rows:
            if r["method"] != m:
                continue
            key = (r["model"], r["lesion_depth_mm"])
            groups.setdefault(key, []).append(r)
        for (model, depth), rs in groups.items():
            rs.sort(key=lambda r: r["wavelength_nm"])
            label = f"{model.replace('vct-derma-', '')}, " + ("no lesion" if depth == "" else f"lesion {depth:g} mm")
            x = [r["wavelength_nm"] for r in rs]
            y = [100.0 * r["rel_error"] for r in rs]
            yerr = [100.0 * r["mc_rd_se"] / r["mc_rd"] if r["mc_rd"] > 0 else 0.0 for r in rs]
            ax.errorbar(x, y, yerr=yerr, marker="o" if len(x) > 1 else "s", ms=3, capsize=2, label=label)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"{m} vs Monte Carlo")
        ax.set_xlabel("wavelength [nm]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("relative Rd error (analytic − MC)/MC [%]")
    axes[0][-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_summary(report: ValidationReport) -> str:
    """The summary table: per method and lesion depth, mean and max |relative Rd error|; the timing ratio."""
    lines = []
    methods = list(report.summary)
    keys = []
    for r in report.rows:
        k = (r["model"], r["lesion_depth_mm"])
        if k not in keys:
            keys.append(k)
    head = f"{'model':<18} {'lesion [mm]':>11} " + " ".join(
        f"{m + ' mean|e|':>15} {m + ' max|e|':>14}" for m in methods
    )
    lines += [
        "Relative diffuse-reflectance error (analytic − MC)/MC, pencil beam, specular excluded",
        head,
        "-" * len(head),
    ]
    for model, depth in keys:
        cells = []
        for m in methods:
            e = [
                abs(r["rel_error"])
                for r in report.rows
                if r["model"] == model
                and r["lesion_depth_mm"] == depth
                and r["method"] == m
                and math.isfinite(r["rel_error"])
            ]
            cells.append(f"{100 * sum(e) / len(e):>14.2f}% {100 * max(e):>13.2f}%" if e else f"{'n/a':>15} {'n/a':>14}")
        lines.append(f"{model:<18} {'none' if depth == '' else f'{depth:g}':>11} " + " ".join(cells))
    lines.append("-" * len(head))
    for m, s in report.summary.items():
        lines.append(
            f"{m}: mean |e| {100 * s['mean_abs_rel_error']:.2f} %, max |e| {100 * s['max_abs_rel_error']:.2f} %, "
            f"time {s['analytic_seconds']:.3g} s; MC/analytic run-time ratio {s['mc_over_analytic']:.3g}"
            + (f"; not run on {s['failed_rows']} rows (see the CSV 'note')" if s.get("failed_rows") else "")
        )
    lines.append(
        f"MC: {report.mc_seconds:.1f} s for {len(set((r['model'], r['lesion_depth_mm']) for r in report.rows))} "
        f"stacks at {report.config.get('n_photons')} photons each"
    )
    if report.csv_path:
        lines.append(f"wrote {report.csv_path}" + (f" and {report.plot_path}" if report.plot_path else ""))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------- CLI
def add_parser(subparsers):
    """Register ``skinoptics validate`` (CLI contract: ``run(args) -> int``)."""
    p = subparsers.add_parser(
        "validate",
        help="compare the analytic solvers with the Monte Carlo reference",
        description="Run every analytic solver and the Monte Carlo reference on a small grid (VCT-Derma Model 2 at "
        "several wavelengths × lesion depths, with and without the lesion, plus the grey Model 1), "
        "write a CSV and a plot of the relative Rd error, and print a summary with the MC/analytic "
        "run-time ratio.",
    )
    p.add_argument("--photons", type=int, default=10_000, help="photons per stack (default 10000)")
    p.add_argument(
        "--wavelengths",
        type=float_list,
        default=None,
        metavar="NM,...",
        help="wavelength list [nm] (default: --n-wavelengths points over 400-700 nm)",
    )
    p.add_argument("--n-wavelengths", type=int, default=8, help="number of wavelengths over 400-700 nm (default 8)")
    p.add_argument(
        "--depths",
        type=float_list,
        default=list(VALIDATION_DEPTHS_MM),
        metavar="MM,...",
        help="lesion top depths [mm] (default 0.0258,0.0858,0.1458,0.2858); the lesion-free stack is always included",
    )
    p.add_argument("--models", default="vct-derma-model2", help="comma-separated phantoms (default vct-derma-model2)")
    p.add_argument("--grey-model", default="vct-derma-model1", help="grey phantom at 600 nm ('none' to skip)")
    p.add_argument(
        "--methods", default=None, help="comma-separated analytic methods (default: all): " + solvers.describe_solvers()
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="validate_out", help="output directory (default ./validate_out)")
    p.add_argument("--no-plot", action="store_true", help="skip the plot")
    p.add_argument("--compile", action="store_true", help="use the torch.compile MC kernel")
    p.add_argument(
        "--images",
        action="store_true",
        help="also compare whole dermoscopy images of a finite lesion (analytic pipeline with lateral "
        "spread vs Monte Carlo images; CIEDE2000), see skinoptics.experiments.validate_images",
    )
    p.add_argument("--image-photons", type=int, default=100_000, help="photons per depth for --images (default 1e5)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Entry point of ``skinoptics validate``."""
    run_validation(
        models=name_list(args.models),
        wavelengths=args.wavelengths,
        n_wavelengths=args.n_wavelengths,
        depths_mm=args.depths,
        grey_model=None if str(args.grey_model).lower() == "none" else args.grey_model,
        n_photons=args.photons,
        methods=None if args.methods is None else list(name_list(args.methods)),
        seed=args.seed,
        out_dir=args.out,
        plot=not args.no_plot,
        compile=args.compile,
    )
    if args.images:
        from .validate_images import ImageValidationConfig, run_image_validation

        depths = tuple(d for d in args.depths if d > 0) or ImageValidationConfig.depths_mm
        methods = name_list(args.methods) if args.methods else ImageValidationConfig.methods
        run_image_validation(
            ImageValidationConfig(depths_mm=depths, photons=args.image_photons, methods=methods, seed=args.seed),
            out_dir=args.out,
        )
    return 0
