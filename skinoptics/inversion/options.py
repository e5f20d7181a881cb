"""The data types of the inversion API: :class:`FitOptions` (how to solve) and :class:`FitResult` (what came out)."""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import Tensor

from ..errors import ValidationError
from .optimisers import OPTIMIZERS

__all__ = ["FitOptions", "FitResult"]

_SRC = "inversion"


@dataclass(frozen=True)
class FitOptions:
    """Solver settings of :func:`~skinoptics.inversion.fit_spectra`, :func:`~skinoptics.inversion.fit_image` and
    :func:`~skinoptics.inversion.fit_observations` (validated on construction; the meaning of each field is that
    of the keyword argument of the same name in :func:`~skinoptics.inversion.fit_spectra`).

    Passing ``options=FitOptions(...)`` to a fit replaces its solver keyword arguments (the defaults here are those
    of :func:`~skinoptics.inversion.fit_observations`).
    """

    optimizer: str = "lm"
    max_iter: int = 50
    tol: float = 1e-6
    n_starts: int = 1
    lut_size: int = 512
    chunk_size: int = 4096
    progress: bool = False
    lr: float = 0.05
    max_relative_std: float = 0.25
    max_correlation: float = 0.99
    tv_weight: float = 0.0
    tv_iter: int = 50
    jacobian: str = "fd"

    def __post_init__(self):
        if self.optimizer not in OPTIMIZERS:
            raise ValidationError("optimizer", self.optimizer, f"one of {OPTIMIZERS}", source=_SRC)
        if self.jacobian not in ("fd", "ad"):
            raise ValidationError("jacobian", self.jacobian, "'fd' or 'ad'", source=_SRC)
        for nm, lo in (("max_iter", 1), ("n_starts", 1), ("lut_size", 1), ("chunk_size", 1)):
            v = getattr(self, nm)
            if int(v) != v or v < lo:
                raise ValidationError(nm, v, f"an integer ≥ {lo}", source=_SRC)
        if self.tv_weight < 0:
            raise ValidationError("tv_weight", self.tv_weight, "≥ 0, and > 0 only for images", source=_SRC)

    def solver_kwargs(self) -> dict:
        """The fields as keyword arguments of :func:`~skinoptics.inversion.fit_observations`."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class FitResult:
    """Output of :func:`fit_spectra` / :func:`fit_image`.

    Shapes: ``(N,)`` per spectrum (or ``(B, H, W)`` per pixel for images); ``C`` observed values per sample.

    Attributes
    ----------
    params : dict of Tensor
        Recovered parameters by name (units of :data:`PARAMETERS`).
    std : dict of Tensor
        Gauss-Newton standard deviation of each parameter (``inf`` where the data do not constrain it).
    identifiable : dict of Tensor (bool)
        False where the parameter is flagged not identifiable.
    correlation : Tensor ``(*shape, P, P)``
        Posterior correlation matrix.
    fitted : Tensor ``(*shape, C)``
        Model observation at the solution; ``residual`` = data − fitted.
    spectra : Tensor ``(*shape, L)``
        Model apparent reflectance at the solution.
    rmse : Tensor ``(*shape,)``
        Root-mean-square residual per sample.
    converged : Tensor ``(*shape,)`` bool
        Whether the stopping test was met before ``max_iter``.
    names : tuple of str
        Free parameter names (order of ``correlation``).
    info : dict
        Iterations, optimiser, noise level used, timings.
    """

    params: dict
    std: dict
    identifiable: dict
    correlation: Tensor
    fitted: Tensor
    residual: Tensor
    spectra: Tensor
    rmse: Tensor
    converged: Tensor
    names: tuple
    info: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """Per parameter: median value, median std and the fraction of samples flagged identifiable."""
        return {
            k: dict(
                median=float(self.params[k].median()),
                median_std=float(self.std[k].median()),
                identifiable_fraction=float(self.identifiable[k].double().mean()),
            )
            for k in self.names
        }
