"""The bench's configuration grammar: solver × grid × dtype × skip rules × eager/compiled, and the run constants."""

from __future__ import annotations

from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

from ... import solvers
from ...errors import ValidationError

__all__ = [
    "BenchConfig",
    "grid_nodes",
    "skip_setting",
    "bench_camera",
    "BENCH_DEVICE",
    "MC_DEVICE",
    "error_configs",
    "progress_bar",
    "progress_write",
]

#: Cached Monte Carlo reference images, shipped as package data (``skinoptics/data``) so an installed wheel has it:
#: the converged reference of issue 14 (2.4e6 photons per depth in 8 seeded parts, made by
#: ``benchmarks/mc_image_reference.py``; command, seeds, photon counts and noise stored in its ``provenance``).
MC_REF = Path(str(resources.files("skinoptics.data").joinpath("mc_images_ref_v2.pt")))
#: Default output folder, relative to the current directory.
DEFAULT_OUT = Path("bench_results")
#: Default record of the solvers' 1-D error on the MCML dev set (``dev_median``/``dev_p95`` columns), relative to the
#: current directory (the repository root when run there); absent → the columns are NaN.
DEFAULT_DEV_ACCURACY = Path("benchmarks") / "solvers_accuracy.json"
#: Solvers timed and compared on images: the registry's image solvers (:func:`skinoptics.solvers.image_solvers`).
BENCH_SOLVERS = solvers.image_solvers()
#: Reference solvers: compared with MC on the 24² validation scene only (too slow for images: adding-doubling
#: needs minutes for a 64² heterogeneous image), so they are neither timed on larger images nor recommended.
REFERENCE_SOLVERS = solvers.reference_solvers()
REFERENCE_GRIDS = ("u16", "c12")
#: Solver → the prefix of its rows in ``benchmarks/solvers_accuracy.json``'s ``dev_summary``.
DEV_KEYS = {name: s.label for name, s in solvers.SOLVERS.items()}
REF_DEPTHS_MM = (0.0258, 0.0858, 0.1458, 0.2858)
#: Photons per depth of ``--regenerate-mc`` (a quick uniform-launch reference written into the output folder; the
#: shipped converged reference is made by ``benchmarks/mc_image_reference.py``).
REF_PHOTONS = 200_000
SPECTRAL_RANGE_NM = (400.0, 700.0)
#: The bench's device (:meth:`skinoptics.imaging.Dermatoscope.from_device`): the default light and camera with
#: colour correction to linear sRGB, linear response (the error and timing scenes).
BENCH_DEVICE = {"response": "linear", "colour_correction": True}
#: The device compared with a Monte Carlo reference image: the bench device, cross-polarised with an ideal analyser
#: (the MC image holds the diffuse light only).
MC_DEVICE = {**BENCH_DEVICE, "polarised": True, "extinction_ratio": 0.0}
#: The converged spectral grid (1 nm) of the self-reference render.
CONVERGED_GRID = "u301"
#: Grids of the default run.
GRIDS = ("u3", "u4", "u8", "u12", "u16", "u31", "u81", "p3", "p4", "p8", "p12", "p16", "c3", "c4", "c8", "c12")
#: Grid and dtype of the scaling rows (the MC reference's grid; run time grows about linearly with the number of
#: wavelengths, which the ``seconds_het`` column of the error table shows for every grid).
SCALING_GRID, SCALING_DTYPE = "u8", "float64"
#: Side [px] of the heterogeneous image every error configuration is also timed on.
HET_SIZE = 64
#: Default per-row time budget [s] of the scaling run (``--full`` lifts it).
ROW_BUDGET_S = 100.0
SKIP_RULES = ("unique_columns", "constant_maps", "zero_slabs", "substrate", "band")
#: Negligible-wavelength threshold of the ``band`` rule (the Dermatoscope default).
BAND_TOLERANCE = 1e-4
#: A configuration's numerical error (``de_self``, ΔE00) must stay below this for it to be recommended: well under
#: the just-noticeable difference (about 1) and under the solvers' physics error against MC.
SELF_TOLERANCE = 0.5


@dataclass(frozen=True)
class BenchConfig:
    """One forward configuration (see the module docstring for the grid and skip names)."""

    solver: str
    grid: str = "u8"
    dtype: str = "float64"
    skip: str = "all"
    compiled: bool = False

    @property
    def name(self) -> str:
        return f"{self.solver}/{self.grid}/{self.dtype}/skip-{self.skip}" + ("/compiled" if self.compiled else "")


def grid_nodes(grid: str, dtype=None):
    """``(wavelengths [nm] (L,), quadrature, spectral_range_nm or None)`` of a grid name ``u<n>``, ``p<n>``, ``c<n>``
    (the named grids of :func:`skinoptics.imaging.camera.grid.parse_wavelength_grid`)."""
    from ...imaging.camera.grid import parse_wavelength_grid

    if not isinstance(grid, str) or grid[:1] not in ("u", "p", "c") or not grid[1:].isdigit():
        raise ValidationError("grid", grid, "u<n> (n >= 1), p<n> or c<n> (n >= 2)", source="skinoptics bench")
    g = parse_wavelength_grid(grid, dtype=dtype, key="grid", source="skinoptics bench")
    return g.nodes, g.quadrature, g.spectral_range_nm


def skip_setting(skip: str):
    """``(SkipRules, band_tolerance)`` of a skip name: ``all``, ``none`` or ``no-<rule>``."""
    from ...imaging import SkipRules

    if skip == "all":
        return SkipRules(), BAND_TOLERANCE
    if skip == "none":
        return SkipRules.none(), 0.0
    rule = skip[3:] if skip.startswith("no-") else None
    if rule == "band":
        return SkipRules(), 0.0
    if rule in SKIP_RULES:
        return replace(SkipRules(), **{rule: False}), BAND_TOLERANCE
    raise ValidationError(
        "skip", skip, "'all', 'none' or 'no-<rule>' with <rule> in " + ", ".join(SKIP_RULES), source="skinoptics bench"
    )


def bench_camera(grid, dtype, fov, n, device):
    """The bench device's camera (:data:`BENCH_DEVICE`) on a named grid, ``n``² pixels over ``fov`` [mm]."""
    from ...imaging import CameraGeometry
    from ...imaging.dermatoscope import camera_from_device

    grid_nodes(grid)  # the bench's grid names only
    return camera_from_device(
        BENCH_DEVICE, wavelengths=grid, geometry=CameraGeometry(fov, (n, n)), dtype=dtype, torch_device=device
    )


def error_configs(quick: bool, solver: str | None = None):
    """Error-side configurations. Phase 1 (``solver=None``): every solver × grid in float64 with the skip rules on.
    Phase 2 (the solver phase 1 recommends): that solver in float32 on every grid, float32 u8 for the other solvers,
    and each skip rule off alone (u8, float64) for every solver."""
    if quick:
        if solver is None:
            return [BenchConfig(s, "u8") for s in BENCH_SOLVERS] + [BenchConfig(solvers.DEFAULT_IMAGE_SOLVER, "p12")]
        return [BenchConfig(solver, "p12", "float32"), BenchConfig(solver, "u8", skip="none")]
    if solver is None:
        return [BenchConfig(s, g) for s in BENCH_SOLVERS for g in GRIDS] + [
            BenchConfig(s, g) for s in REFERENCE_SOLVERS for g in REFERENCE_GRIDS
        ]
    errs = [BenchConfig(solver, g, "float32") for g in GRIDS]
    errs += [BenchConfig(s, "u8", "float32") for s in BENCH_SOLVERS if s != solver]
    errs += [
        BenchConfig(s, "u8", skip=k) for s in BENCH_SOLVERS for k in ("none",) + tuple(f"no-{r}" for r in SKIP_RULES)
    ]
    return errs


def progress_bar(items, progress, desc):
    if not progress:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc=desc, leave=False)


def progress_write(text):
    from tqdm.auto import tqdm

    tqdm.write(text)
