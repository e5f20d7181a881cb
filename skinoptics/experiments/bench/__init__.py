"""``skinoptics bench``: run time against error of the analytic forward configurations (issue 8).

A configuration is *solver × spectral grid × dtype × skip rules × eager/compiled*
(:class:`BenchConfig`, named e.g. ``km-calibrated/c6/float64/skip-all``).

Spectral grids (all over 400–700 nm):

- ``u<n>``: n uniform wavelengths, the camera integrates with the trapezoidal rule on them (the camera curves are
  sampled at the n wavelengths);
- ``p<n>``: n uniform wavelengths, camera-matched *projected* quadrature (the reflectance is interpolated linearly
  between the nodes and integrated against the 1 nm camera curves, :class:`skinoptics.imaging.Camera`);
- ``c<n>``: n nodes at quantiles of the camera's white signal (:func:`skinoptics.imaging.camera_matched_wavelengths`)
  with the projected quadrature.

Skip rules: ``all`` (every rule on, the default of :class:`skinoptics.imaging.Dermatoscope`), ``none`` (every rule
off, ``band_tolerance=0``), or ``no-<rule>`` with one rule off: ``unique_columns``, ``constant_maps``, ``zero_slabs``,
``substrate`` (:class:`skinoptics.imaging.SkipRules`) or ``band`` (negligible wavelengths).

Error side (the image-validation scene of :mod:`skinoptics.experiments.validate_images`: Model 2, 6 mm field of
view, 24² pixels, 1.5 mm lesion at 4 depths, cross-polarised). Each configuration renders the 4 images with its own
camera and is compared with

1. the cached converged Monte Carlo images ``skinoptics/data/mc_images_ref_v2.pt`` (2.4e6 photons per depth in 8
   seeded parts stored as two independent halves, 8 wavelengths, made by ``benchmarks/mc_image_reference.py``;
   their colour is taken with the projected quadrature on those 8 wavelengths, the best estimate of the MC's
   continuous-spectrum colour):

   - ``de_lesion``: CIEDE2000 (D65) of the lesion-core (r < 0.7 R) mean colour, analytic vs MC;
   - ``de_pixel_p95``: p95 of the per-pixel ΔE00 over the lesion (r < R), with ``mc_noise`` the p95 of the
     per-pixel ΔE00 between the two independent MC halves / √2 (the noise floor of that statistic);
   - ``grey_err``: mean grey value [0–255] of the lesion crop (:func:`skinoptics.experiments.sweep.measure_lesion`),
     analytic minus MC;
   - ``dev_median`` / ``dev_p95``: relative 1-D Rd error of the solver on the external MCML dev set, read from
     ``benchmarks/solvers_accuracy.json`` (not re-measured here);

2. the *converged* render of the same solver: 301 wavelengths (1 nm), float64, every skip rule off. ``de_self`` is
   the p95 over all pixels and depths of the per-pixel ΔE00 against it: the numerical error the configuration adds
   (spectral sampling, dtype, skip rules, compilation), separate from the solver's physics error. The MC reference
   cannot resolve this part: its own lesion-core colour noise is about 1.8 ΔE00.

Speed side: per configuration, the wall time [s] of the 4 validation images (median of 3; 24² images, which the
skip rules collapse to a few columns) and of one 64² heterogeneous image (``seconds_het``, median of 2: random
per-pixel melanin, blood, SO2 plus the lesion disk, so the unique-column rule cannot collapse it; per-pixel costs
dominate from this size up, so this time ranks the configurations); the skip rules one at a time on the validation
scene at 256²; a scaling run of each solver at 64²…1024² on the heterogeneous scene, forward and forward+backward,
one fresh subprocess per solver and mode reporting its peak resident memory (VmHWM); and eager against compiled in
one subprocess. The
MC time is a fresh short MC run timed in the same bench run, extrapolated linearly in photons to the reference's
4 × 200 000 photons.

All CPU timings use one torch thread. ``--device cuda`` runs the same benchmark on a GPU (not yet run: no GPU was
available to this project when it was written).

Outputs go to ``--out`` (default ``./bench_results``; the recorded run is ``benchmarks/bench_results``). The bench
reads the MC reference from package data (or ``--mc-ref``) and the dev-set record from ``--dev-accuracy``; it never
reads or writes the source tree by itself.

Modules: :mod:`.config` (configuration grammar and constants), :mod:`.scene` (error scene, heterogeneous scene, error
rows), :mod:`.timing` (machine record, subprocess timing, MC timing), :mod:`.summary` (Pareto fronts, recommendation,
``summary.md``, CSV), :mod:`.plots` (figures), :mod:`.runner` (:func:`run_bench`), :mod:`.cli` (the command).
"""

from .cli import add_parser, run
from .config import (
    BAND_TOLERANCE,
    BENCH_SOLVERS,
    CONVERGED_GRID,
    DEFAULT_DEV_ACCURACY,
    DEFAULT_OUT,
    DEV_KEYS,
    GRIDS,
    HET_SIZE,
    MC_REF,
    REF_DEPTHS_MM,
    REF_PHOTONS,
    REFERENCE_GRIDS,
    REFERENCE_SOLVERS,
    ROW_BUDGET_S,
    SELF_TOLERANCE,
    SKIP_RULES,
    SPECTRAL_RANGE_NM,
    BenchConfig,
    grid_nodes,
    skip_setting,
)
from .runner import run_bench
from .summary import pareto_front
from .timing import machine_info

__all__ = [
    "run_bench",
    "add_parser",
    "run",
    "machine_info",
    "BenchConfig",
    "grid_nodes",
    "skip_setting",
    "pareto_front",
    "BAND_TOLERANCE",
    "CONVERGED_GRID",
    "DEFAULT_DEV_ACCURACY",
    "DEFAULT_OUT",
    "DEV_KEYS",
    "GRIDS",
    "HET_SIZE",
    "MC_REF",
    "REF_DEPTHS_MM",
    "REF_PHOTONS",
    "REFERENCE_GRIDS",
    "REFERENCE_SOLVERS",
    "ROW_BUDGET_S",
    "SELF_TOLERANCE",
    "SKIP_RULES",
    "BENCH_SOLVERS",
    "SPECTRAL_RANGE_NM",
]
