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

from importlib import import_module

#: Public name → sub-module; imported on first use, so ``skinoptics --help`` (which imports :mod:`.cli`) does not
#: import torch.
_LAZY = {
    "DesignSpec": "spec",
    "load_design": "spec",
    "design_from_dict": "spec",
    "list_designs": "spec",
    "run_design": "run",
    "led_basis": "basis",
    "basis_names": "basis",
    "NARROW_BAND_LEDS": "basis",
}
__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
