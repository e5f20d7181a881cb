"""skinoptics: a differentiable virtual dermatoscope (VCT-Derma).

The package reads top-down as the pipeline::

    spectra → tissue → solvers → imaging → inversion → experiments → trials

:mod:`skinoptics.spectra` (chromophores, scattering laws), :mod:`skinoptics.tissue` (layers, phantoms, lesion types,
structures, populations), :mod:`skinoptics.solvers` (1-D reflectance, the solver registry), :mod:`skinoptics.imaging`
(scene, lateral spread, camera, :class:`~skinoptics.imaging.dermatoscope.Dermatoscope`, reader),
:mod:`skinoptics.inversion` (chromophore maps from images or spectra), :mod:`skinoptics.experiments` (sweep,
gallery, validation, bench) and :mod:`skinoptics.trials` (virtual clinical trials: spec, manifest, engine, report),
with :mod:`skinoptics.montecarlo` as the photon-transport reference that takes the same tissue description and
:mod:`skinoptics.cli` as the thin ``skinoptics`` command. No module imports from a later stage.
Units: mm, 1/mm, nm throughout (see :mod:`skinoptics.units`).
"""

__version__ = "0.1.0"

from .errors import ShapeError, SkinOpticsError, ValidationError, WavelengthRangeError  # noqa: E402

#: Names re-exported from :mod:`skinoptics.tissue`, imported on first use (PEP 562) so that ``import skinoptics``
#: and ``skinoptics --help`` do not import torch.
_TISSUE_NAMES = ("Layer", "Lesion", "OpticalProperties", "SkinModel", "list_phantoms", "load_phantom")

__all__ = [
    "__version__",
    "OpticalProperties",
    "Layer",
    "Lesion",
    "SkinModel",
    "load_phantom",
    "list_phantoms",
    "ValidationError",
    "ShapeError",
    "SkinOpticsError",
    "WavelengthRangeError",
]


#: Sub-packages reachable as attributes (``skinoptics.solvers``) without an explicit import, as before.
_SUBMODULES = (
    "spectra",
    "tissue",
    "fresnel",
    "numerics",
    "solvers",
    "montecarlo",
    "imaging",
    "inversion",
    "experiments",
    "units",
    "cli",
)


def __getattr__(name: str):
    import importlib

    if name in _TISSUE_NAMES:
        return getattr(importlib.import_module(".tissue", __name__), name)
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
