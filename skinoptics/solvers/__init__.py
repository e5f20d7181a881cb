"""Analytic 1-D reflectance of layered skin: Kubelka-Munk and diffusion (δ-P1), differentiable in torch.

Public API
----------
:func:`reflectance`
    Diffuse reflectance Rd (specular excluded), specular reflectance, total transmittance and absorbed fraction
    per layer of a ``(*batch, L, N)`` stack, for collimated (dermatoscope) or diffuse (ambient) illumination.
:func:`radial_profile`
    Radially resolved diffuse reflectance Rd(ρ) [1/mm²] of a layered stack under a normally incident pencil beam.
:class:`ReflectanceResult`
    The output container of :func:`reflectance`.
:data:`SOLVERS`
    The registry: every method name → :class:`Solver` (function, one-line description, illuminations, radial
    profile, whether it is a comparison-only reference). The dispatch, the CLI choices and help, ``skinoptics
    validate`` and ``skinoptics bench`` all iterate over it. **A new solver is one entry here** (and its module).

Accuracy against Monte Carlo is tabulated in ``docs/accuracy.md`` (``python benchmarks/solvers_accuracy.py``).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

from ..defaults import DEFAULT_IMAGE_SOLVER
from ..errors import ValidationError

if TYPE_CHECKING:
    from ._common import ReflectanceResult

__all__ = [
    "reflectance",
    "radial_profile",
    "ReflectanceResult",
    "METHODS",
    "SOLVERS",
    "Solver",
    "get_solver",
    "image_solvers",
    "reference_solvers",
    "describe_solvers",
    "DEFAULT_IMAGE_SOLVER",
    "CHUNK_ELEMENTS",
]

#: Default chunk of :func:`reflectance`: stacks × wavelengths × layers solved at once (≈ 0.5 MB per float32
#: temporary; :mod:`skinoptics.solvers.chunking`). ``skinoptics bench --suite speed`` measures the choice.
CHUNK_ELEMENTS = 2**17


@dataclass(frozen=True)
class Solver:
    """One registered 1-D reflectance method.

    Attributes
    ----------
    name : str
        The ``method`` name (``reflectance(props, method=name)``, CLI ``--solver``/``--method``).
    function : str
        ``"module:function"`` of the solver, called as ``function(props, illumination=..., **options)`` →
        :class:`ReflectanceResult`. Imported on first use (:meth:`load`), so that reading the registry (CLI help)
        does not import torch.
    description : str
        One line for the CLI help and the docs.
    label : str
        The name of its rows in the recorded accuracy tables (``benchmarks/solvers_accuracy.json``: the prefix of
        the ``dev_summary`` keys).
    options : dict
        Fixed options passed to ``function`` (e.g. the calibrated K, S mapping); the caller may not give them.
    illuminations : tuple of str
        Illuminations it supports; others raise :class:`ValidationError` with ``illumination_note``.
    illumination_note : str
        Why the others are refused (shown in the error).
    radial_profile : str, optional
        ``"module:function"`` of ``f(props, rho_mm, **options)`` → Rd(ρ) [1/mm²] for :func:`radial_profile`, or
        None.
    comparison_only : bool
        A slow reference: compared with Monte Carlo on small scenes (``skinoptics validate``, ``skinoptics bench``'s
        reference rows), never offered for images, timed or recommended.
    float32_tolerance : float
        The largest |Rd(float32) − Rd(float64)| over the stress box (``tests/test_stress_solvers.py``, on inputs
        representable in float32). 1e-4 for every solver: the two-flux solvers agree to ~1e-6 in float32; the
        adding solvers compute in float64 whatever the input dtype and return the input dtype.
    """

    name: str
    function: str
    description: str
    label: str
    options: dict = field(default_factory=dict)
    illuminations: tuple[str, ...] = ("collimated", "diffuse")
    illumination_note: str = ""
    radial_profile: str | None = None
    comparison_only: bool = False
    float32_tolerance: float = 1e-4

    def __call__(self, props, illumination: str = "collimated", **options) -> "ReflectanceResult":
        if illumination not in self.illuminations:
            allowed = " or ".join(repr(i) for i in self.illuminations)
            raise ValidationError(
                "illumination",
                illumination,
                allowed + (f" ({self.illumination_note})" if self.illumination_note else ""),
                source="solvers.reflectance",
            )
        fixed = sorted(set(self.options) & set(options))
        if fixed:
            raise ValidationError(
                fixed[0],
                options[fixed[0]],
                f"not given: {self.name!r} fixes it to {self.options[fixed[0]]!r}",
                source="solvers.reflectance",
            )
        return self.load()(props, illumination=illumination, **self.options, **options)

    def load(self) -> Callable:
        """The solver function (imported once, then cached)."""
        return _resolve(self.function)

    @property
    def supports_radial_profile(self) -> bool:
        return self.radial_profile is not None


_RESOLVED: dict[str, Callable] = {}


def _resolve(path: str) -> Callable:
    fn = _RESOLVED.get(path)
    if fn is None:
        module, name = path.split(":")
        fn = _RESOLVED[path] = getattr(importlib.import_module(module), name)
    return fn


def __getattr__(name: str):
    if name == "ReflectanceResult":  # imported lazily: the registry is read without torch (CLI help)
        from ._common import ReflectanceResult

        return ReflectanceResult
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: The registry, in the order the CLI and the records list the methods.
SOLVERS: dict[str, Solver] = {
    s.name: s
    for s in (
        Solver(
            "km",
            "skinoptics.solvers.kubelka_munk:km_reflectance",
            "Kubelka-Munk two-flux, Star et al. K, S mapping, Fresnel interface terms (fast)",
            label="KM, Star mapping",
        ),
        Solver(
            "km-calibrated",
            "skinoptics.solvers.kubelka_munk:km_reflectance",
            "Kubelka-Munk with the K, S mapping fitted to adding-doubling (fast; the default, the skin calibration uses it)",
            label="KM, calibrated mapping",
            options={"mapping": "calibrated"},
            illuminations=("collimated",),
            illumination_note="the calibrated K, S mapping was fitted for collimated light only",
        ),
        Solver(
            "adding-table",
            "skinoptics.solvers.adding_table:adding_table_reflectance",
            "six-stream adding with tabulated layer operators (fast; adding-doubling accuracy, any indices)",
            label="adding-table (6 streams, tabulated)",
        ),
        Solver(
            "diffusion",
            "skinoptics.solvers.diffusion:diffusion_reflectance",
            "layered δ-P1 diffusion with the exact collimated beam; gives the radial profile Rd(ρ)",
            label="δ-P1 diffusion, Fresnel steps",
            radial_profile="skinoptics.solvers.diffusion:diffusion_radial_profile",
        ),
        Solver(
            "adding-doubling",
            "skinoptics.solvers.adding_doubling:adding_doubling_reflectance",
            "radiative transport by adding-doubling: the accurate, slow reference (indices fixed over the batch)",
            label="adding-doubling",
            illuminations=("collimated",),
            comparison_only=True,
            illumination_note="the adding-doubling reference is implemented for collimated light",
        ),
    )
}
#: Every method name (kept for callers of the former tuple).
METHODS = tuple(SOLVERS)


def get_solver(method: str) -> Solver:
    """The registered :class:`Solver` of ``method``; an unknown name raises :class:`ValidationError` listing them."""
    try:
        return SOLVERS[method]
    except (KeyError, TypeError):
        raise ValidationError("method", method, f"one of {METHODS}", source="solvers.reflectance") from None


def image_solvers() -> tuple[str, ...]:
    """Names of the solvers offered for images (not ``comparison_only``), in registry order."""
    return tuple(n for n, s in SOLVERS.items() if not s.comparison_only)


def reference_solvers() -> tuple[str, ...]:
    """Names of the comparison-only reference solvers, in registry order."""
    return tuple(n for n, s in SOLVERS.items() if s.comparison_only)


def describe_solvers(names=None) -> str:
    """``"name: description [accuracy label]; ..."`` for CLI help (default: every solver; references marked).

    The accuracy label (issue 14, :mod:`skinoptics.solvers.labels`) says whether the solver meets its bar on the
    MCML dev set or is *comparison only*, with the recorded numbers.
    """
    from .labels import accuracy_tag

    names = METHODS if names is None else names
    return "; ".join(
        f"{n}: {SOLVERS[n].description}" + (" [slow reference]" if SOLVERS[n].comparison_only else "") + accuracy_tag(n)
        for n in names
    )


def reflectance(
    props,
    method: str = DEFAULT_IMAGE_SOLVER,
    illumination: str = "collimated",
    *,
    chunk_elements: int | None = None,
    **options,
) -> "ReflectanceResult":
    """Reflectance, transmittance and absorption of a layered slab stack.

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)`` optical properties: mua, mus [1/mm], g, n, thickness [mm] (``inf`` allowed for the
        last layer), with n_above, n_below ``(*batch, L)``. A zero-thickness layer is a no-op.
    method : str
        A name of :data:`SOLVERS` (default :data:`DEFAULT_IMAGE_SOLVER`, collimated light only): ``"km"``: Kubelka-Munk two-flux with collimated first pass and Fresnel interface
        terms (:mod:`skinoptics.solvers.kubelka_munk`). ``"km-calibrated"``: the same with the K, S mapping fitted to
        adding-doubling on self-generated stacks (collimated light only). ``"adding-table"``: six-stream adding with
        layer operators tabulated from the project's doubling (:mod:`skinoptics.solvers.adding_table`): close to
        adding-doubling, any indices per stack, collimated or diffuse light, ~25× the cost of KM. ``"diffusion"``: layered δ-P1 diffusion
        with the exact collimated beam (:mod:`skinoptics.solvers.diffusion`). ``"adding-doubling"``: radiative
        transport by adding-doubling (:mod:`skinoptics.solvers.adding_doubling`): the accurate, slow reference
        (collimated light only; the indices must not vary over batch and wavelength).
    illumination : {"collimated", "diffuse"}
        Normally incident beam (dermatoscope LEDs) or Lambertian illumination (ambient light).
    chunk_elements : int, optional
        The image solvers (all but the comparison-only references) solve the flattened batch in chunks of about
        this many stack × wavelength × layer elements (default :data:`CHUNK_ELEMENTS`; 0: everything at once;
        :mod:`skinoptics.solvers.chunking`). Results equal the unchunked solve to rounding; under autograd each
        chunk is checkpointed, so memory stays that of one chunk's graph.
    **options
        Passed to the method (e.g. ``mapping="calibrated"`` for ``"km"``: the K, S mapping fitted to
        adding-doubling, see :mod:`skinoptics.solvers.kubelka_munk`; the default stays ``"star"``; ``full=True``
        for the KM methods solves every output eagerly instead of Rd first).

    Returns
    -------
    ReflectanceResult
        ``diffuse``, ``specular``, ``transmittance`` ``(*batch, L)`` and ``absorbed`` ``(*batch, L, N)``
        [dimensionless]. All methods conserve energy: the four add up to 1 to rounding. The KM methods compute
        ``diffuse`` and ``specular`` by one adding sweep and solve ``transmittance`` and ``absorbed`` only when one
        of them is read (:class:`ReflectanceResult`).

    Raises
    ------
    ValidationError
        Unknown method, an illumination the method does not support, or a chunk size < 0.
    ShapeError
        Inconsistent tensor shapes.
    """
    solver = get_solver(method)
    chunk_elements = CHUNK_ELEMENTS if chunk_elements is None else chunk_elements
    if not (isinstance(chunk_elements, int) and chunk_elements >= 0):
        raise ValidationError("chunk_elements", chunk_elements, "an integer ≥ 0", source="solvers.reflectance")
    shape = getattr(getattr(props, "mua", None), "shape", None)
    if solver.comparison_only or chunk_elements == 0 or shape is None or len(shape) < 2:
        return solver(props, illumination=illumination, **options)
    n_stacks = 1
    for s in shape[:-2]:
        n_stacks *= s
    step = max(1, chunk_elements // (shape[-1] * shape[-2]))
    if n_stacks <= step:
        return solver(props, illumination=illumination, **options)
    from .chunking import solve_chunked

    return solve_chunked(lambda p: solver(p, illumination=illumination, **options), props, step)


def radial_profile(props, rho_mm, method: str = "diffusion", **options):
    """Radially resolved diffuse reflectance Rd(ρ) [1/mm²] for a normally incident pencil beam.

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)`` stack.
    rho_mm : Tensor
        ``(R,)`` radial distances from the beam axis [mm], > 0.
    method : str
        A solver of :data:`SOLVERS` with a radial profile (today only ``"diffusion"``, the layered δ-P1 model).
    **options
        Passed to the solver's profile (:func:`skinoptics.solvers.diffusion.diffusion_radial_profile`).

    Returns
    -------
    Tensor
        ``(*batch, L, R)`` [1/mm²]; ∫ Rd(ρ) 2πρ dρ equals ``reflectance(props, "diffusion").diffuse``.
    """
    solver = SOLVERS.get(method) if isinstance(method, str) else None
    if solver is None or solver.radial_profile is None:
        allowed = " or ".join(repr(n) for n, s in SOLVERS.items() if s.radial_profile is not None)
        raise ValidationError("method", method, allowed, source="solvers.radial_profile")
    return _resolve(solver.radial_profile)(props, rho_mm, **options)
