"""Monte Carlo reference renderer (MCML-grade photon transport in layered skin with a finite inclusion).

Use :func:`simulate` with an :class:`~skinoptics.tissue.OpticalProperties` of shapes ``(L, N)``; see
:class:`MCResult` for the tallies (diffuse reflectance, transmittance, absorption per layer, radial profile,
reflectance image, with batch standard errors). On CPU the default transport is the compiled packet-serial
kernel of :mod:`skinoptics.montecarlo.scalar` (needs numba, extra ``mc``); the vectorised torch kernel runs on
other devices and as its independent check.
"""

from .inclusion import Cylinder
from .result import ImageGrid, MCResult
from .simulate import BACKENDS, SOURCES, resolve_backend, simulate

__all__ = ["simulate", "MCResult", "Cylinder", "ImageGrid", "SOURCES", "BACKENDS", "resolve_backend"]
