"""Virtual patients: a seeded sampler over the physiological skin parameters of a population.

A population (``models/populations/NAME.json``, written by ``python fitting/issa_calibration.py``) is a smoothed
empirical distribution: the per-spectrum inversions of the ISSA in-vivo spectra of that group, each a point in the
unconstrained coordinates ``u`` of the inversion (``x = T(σ(u))``, :class:`skinoptics.inversion.Bound` — so every
drawn value lies strictly inside its cited range, nothing is clamped), plus a Gaussian kernel ``N(0, H)`` with
``H = h²·Σ`` (``Σ`` the covariance of the points, ``h`` the bandwidth factor stored in the file). A patient is
``u = u_i + chol(H)·z`` with ``i`` uniform over the points and ``z ~ N(0, I)``, drawn from a
:class:`numpy.random.Generator` seeded by the caller (no global random state).

>>> pats = sample_patients("caucasian", 3, seed=1)            # doctest: +SKIP
>>> model = patient_model(pats[0])                           # a SkinModel (skin-physiological + the draw)

Parameter names are map aliases of the base phantom (``models/skin-physiological.toml``): ``epidermal_melanin``
[melanosome volume fraction of the suprabasal epidermis; the basal layer carries twice], ``eumelanin_ratio``,
``blood`` [blood volume fraction of the upper plexus; the other dermal layers carry fixed shares], ``so2``,
``carotene`` [g/L], ``epidermal_scattering`` and ``dermal_scattering`` [mus' at 500 nm, 1/mm], ``dermal_b_mie``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import SkinOpticsError, ValidationError
from ..schema import array, check, choice, number, table, text
from .model import SkinModel
from .phantoms import load_phantom

__all__ = ["Population", "GROUP_CODES", "list_populations", "load_population", "sample_patients", "patient_model"]

_SRC = "tissue.population"


#: ISSA group codes accepted as population names.
GROUP_CODES = {"CA": "caucasian", "CN": "chinese", "AF": "african"}


_MATRIX = array(array(number(), min_items=1), min_items=1, description="a list of rows of numbers")
#: The shape of a population file (:mod:`skinoptics.schema`); the loader checks bounds and matrix sizes.
POPULATION_SCHEMA = table(
    {
        "name": text(),
        "base_phantom": text("a phantom name or .toml path"),
        "parameters": array(
            table(
                {"name": text(), "lo": number(), "hi": number(), "scale": choice("linear", "log")},
                required=("name", "lo", "hi", "scale"),
                extra=True,
                description="a table {name, lo, hi, scale}",
            ),
            min_items=1,
        ),
        "points_u": _MATRIX,
        "kernel_cholesky_u": _MATRIX,
        "specular_weight": number(0.0, 1.0),
    },
    required=("name", "base_phantom", "parameters", "points_u", "kernel_cholesky_u", "specular_weight"),
    extra=True,
    description="a JSON object",
)


def _dir():
    return resources.files("skinoptics.models").joinpath("populations")


def list_populations() -> list[str]:
    """Names of the shipped populations (``models/populations/*.json``)."""
    d = _dir()
    if not d.is_dir():
        return []
    return sorted(e.name[:-5] for e in d.iterdir() if e.name.endswith(".json"))


@dataclass(frozen=True)
class Population:
    """A population's parameter distribution (module docstring).

    Attributes
    ----------
    name : str
        Population name (``"caucasian"``, ``"chinese"``, ``"african"``).
    base_phantom : str
        Phantom whose map aliases the parameters set.
    names : tuple of str
        Parameter (map alias) names.
    bounds : tuple of (lo, hi, scale)
        Range and reparameterisation of each parameter (the inversion's).
    points : ndarray (M, P)
        Inversion points in ``u`` coordinates.
    chol : ndarray (P, P)
        Cholesky factor of the kernel covariance ``H`` in ``u``.
    specular_weight : float
        Weight of the surface (Fresnel) reflectance in the ISSA measurement model the points were fitted with.
    source : str
        File it came from.
    """

    name: str
    base_phantom: str
    names: tuple[str, ...]
    bounds: tuple[tuple[float, float, str], ...]
    points: np.ndarray
    chol: np.ndarray
    specular_weight: float
    source: str

    def to_values(self, u: np.ndarray) -> np.ndarray:
        """``u`` ``(n, P)`` → parameter values ``(n, P)`` strictly inside their ranges."""
        s = 1.0 / (1.0 + np.exp(-np.asarray(u, float)))
        out = np.empty_like(s)
        for j, (lo, hi, scale) in enumerate(self.bounds):
            out[:, j] = (
                lo + (hi - lo) * s[:, j]
                if scale == "linear"
                else np.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * s[:, j])
            )
        return out

    def sample_u(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` draws in ``u`` coordinates ``(n, P)``."""
        idx = rng.integers(0, self.points.shape[0], size=n)
        z = rng.standard_normal((n, self.points.shape[1]))
        return self.points[idx] + z @ self.chol.T


def load_population(name_or_path) -> Population:
    """Load a shipped population by name (:func:`list_populations`) or a JSON file by path.

    Raises
    ------
    ValidationError
        Unknown name, or a file with missing/inconsistent fields (the error names the file and field).
    """
    s = str(name_or_path)
    s = GROUP_CODES.get(s, s)
    if s.endswith(".json") or Path(s).exists():
        path = Path(s)
        if not path.is_file():
            raise SkinOpticsError(f"{s}: population file not found")
        text, src = path.read_text(encoding="utf-8"), str(path)
    else:
        entry = _dir().joinpath(f"{s}.json")
        if not entry.is_file():
            raise ValidationError(
                "population", s, "one of " + ", ".join(list_populations()) + " or a .json path", source=_SRC
            )
        text, src = entry.read_text(encoding="utf-8"), f"models/populations/{s}.json"
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SkinOpticsError(f"{src}: not valid JSON: {exc}") from exc
    check(raw, POPULATION_SCHEMA, source=src)
    names = tuple(p["name"] for p in raw["parameters"])
    bounds = tuple((float(p["lo"]), float(p["hi"]), str(p["scale"])) for p in raw["parameters"])
    for (lo, hi, scale), nm in zip(bounds, names):
        if not lo < hi or scale not in ("linear", "log") or (scale == "log" and lo <= 0):
            raise ValidationError(
                f"parameters.{nm}", (lo, hi, scale), "lo < hi, scale linear/log (lo > 0 for log)", source=src
            )
    pts = np.asarray(raw["points_u"], float)
    chol = np.asarray(raw["kernel_cholesky_u"], float)
    P = len(names)
    if pts.ndim != 2 or pts.shape[1] != P or pts.shape[0] == 0:
        raise ValidationError("points_u", f"shape {pts.shape}", f"(M ≥ 1, {P})", source=src)
    if chol.shape != (P, P):
        raise ValidationError("kernel_cholesky_u", f"shape {chol.shape}", f"({P}, {P})", source=src)
    return Population(
        name=raw["name"],
        base_phantom=raw["base_phantom"],
        names=names,
        bounds=bounds,
        points=pts,
        chol=chol,
        specular_weight=float(raw["specular_weight"]),
        source=src,
    )


def sample_patients(population: str, n: int, seed: int) -> list[dict]:
    """Draw ``n`` virtual patients of ``population``, reproducibly by ``seed``.

    Parameters
    ----------
    population : str
        A shipped population (:func:`list_populations`: ``"caucasian"``, ``"chinese"``, ``"african"``, or the ISSA
        codes ``"CA"``, ``"CN"``, ``"AF"``) or a JSON path.
    n : int
        Number of patients, ≥ 1.
    seed : int
        Seed of a fresh :class:`numpy.random.Generator` (PCG64); the same seed gives the same patients.

    Returns
    -------
    list of dict
        One dict per patient: parameter name → value (units in the module docstring), plus ``"population"`` and
        ``"base_phantom"``. Pass one to :func:`patient_model`.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValidationError("n", n, "an integer ≥ 1", source=_SRC)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValidationError("seed", seed, "an integer", source=_SRC)
    pop = load_population(population)
    rng = np.random.Generator(np.random.PCG64(seed))
    vals = pop.to_values(pop.sample_u(n, rng))
    return [dict(zip(pop.names, map(float, row)), population=pop.name, base_phantom=pop.base_phantom) for row in vals]


def patient_model(params: dict, base: SkinModel | str | None = None) -> SkinModel:
    """The :class:`SkinModel` of one patient: ``base`` (default the patient's ``base_phantom``) with its parameters.

    Each parameter is a map alias of the base phantom, folded into the layers with its factors
    (:meth:`SkinModel.with_map_value`); values are validated against the layer ranges.
    """
    base = base if base is not None else params.get("base_phantom", "skin-physiological")
    model = load_phantom(base) if isinstance(base, str) else base
    for k, v in params.items():
        if k in ("population", "base_phantom"):
            continue
        model = model.with_map_value(k, v)
    return model
