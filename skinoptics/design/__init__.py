"""Dermatoscope design by gradient through the pipeline, proved in a trial on held-out patients.

The last stage of the pipeline (after :mod:`skinoptics.trials`): a design spec (``models/designs/*.toml``,
:mod:`.spec`) names a trial (population, imaging, ground truth, stock devices) and the design variables — the
illumination as a non-negative mix of an LED basis or N free narrow-band LEDs (:mod:`.basis`), the
colour-correction matrix, the exposure and the polariser extinction (:mod:`.device`), and a sensor chosen by
enumeration. :func:`run_design` renders the training patients once (:mod:`.data`), optimises the objective —
colour fidelity (ΔE00), estimability (Cramér-Rao bound, :mod:`.fisher`) and contrast — by Adam per sensor
(:mod:`.optimise`), then runs the optimised design against the stock devices on held-out patients with bootstrap
intervals (:mod:`.evaluate`) and writes a report (:mod:`.report`).
"""

from .basis import NARROW_BAND_LEDS, basis_names, led_basis
from .run import run_design
from .spec import DesignSpec, design_from_dict, list_designs, load_design

__all__ = [
    "DesignSpec",
    "load_design",
    "design_from_dict",
    "list_designs",
    "run_design",
    "led_basis",
    "basis_names",
    "NARROW_BAND_LEDS",
]
