"""The defaults every entry point shares: one solver and one camera colour correction (issue 22).

:class:`~skinoptics.imaging.dermatoscope.Dermatoscope`, :func:`~skinoptics.imaging.scene.reflectance_image`,
:class:`~skinoptics.imaging.Camera`, :func:`~skinoptics.inversion.fit_spectra`/``fit_image``,
:class:`~skinoptics.inversion.forward.ForwardModel`, ``skinoptics render``/``fit``/``sweep``, the trial specs, the
gallery, the bench and the calibration scripts take their default from here, and ``tests/test_defaults.py`` fails
when one of them drifts. This module imports nothing (``skinoptics --help`` and the trial spec reader stay free of
torch); :mod:`skinoptics.solvers` and :mod:`skinoptics.imaging.camera` re-export the names.
"""

from __future__ import annotations

__all__ = ["DEFAULT_IMAGE_SOLVER", "DEFAULT_COLOUR_CORRECTION"]

#: The solver images and fits use by default (a name of :data:`skinoptics.solvers.SOLVERS`). ``km-calibrated``
#: (2.6 % median / 7.8 % p95 relative Rd error on the MCML dev stacks, ``benchmarks/solvers_accuracy.json``) rather
#: than the more accurate ``adding-table`` (0.6 % / 2.8 %): ``adding-table`` costs about 120-140× more per column
#: (``docs/default_solver.md``),
#: and the virtual patients' skin calibration (``fitting/issa_calibration.py``) was fitted through
#: ``km-calibrated``. Pass ``method="adding-table"`` where colour accuracy matters more than time.
DEFAULT_IMAGE_SOLVER = "km-calibrated"

#: Default colour correction of a camera: the ColorChecker 3x3 matrix from white-balanced camera RGB to linear sRGB
#: (:func:`skinoptics.imaging.camera.colour_correction_matrix`). It applies where it can
#: (:func:`skinoptics.imaging.camera.default_colour_correction`): camera sensitivities with white balance; a CIE
#: observer already gives sRGB.
DEFAULT_COLOUR_CORRECTION = True
