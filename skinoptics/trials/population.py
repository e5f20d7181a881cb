"""Virtual patients of a trial: the one place where a population turns into per-patient parameters.

Today a population is a *phantom mix* (the built-in ``fitzpatrick-i`` … ``fitzpatrick-vi``, ``vct-derma-model1/2``
or any phantom ``.toml``) + a per-patient jitter (relative factors on the phantom's map aliases, e.g.
``epidermal_melanin``, ``blood``) + lesion types with depth/size/shape ranges. :func:`sample_trial_patients` returns plain
rows (JSON-able dicts); :func:`build_patient` turns a row into a :class:`~skinoptics.tissue.SkinModel` on a worker.

The row contract (what any sampler must return, one dict per patient)::

    skin_type     label used by the report's subgroups (e.g. "fitzpatrick-iii", an ISSA group)
    phantom       base phantom (built-in name or absolute .toml path)
    overrides     {"layer.field" or "lesion.field": absolute value} applied on the base phantom
    lesion_*      lesion_type, lesion_library (a models/lesions type composed into the phantom, or "" for the
                  phantom's own [lesion] table), lesion_shape, lesion_depth_mm, lesion_radius_mm, lesion_aspect,
                  lesion_angle_deg, lesion_irregularity, lesion_shape_seed

Plugging in other samplers (one place): add an entry to :data:`SAMPLERS` (the spec's ``population.sampler``; the spec
validates against the same table) that returns rows of this form. The skin engineer's
``skinoptics.tissue.population.sample_patients(population, n, seed)`` fits as a sampler returning, per patient, a base
phantom plus the calibrated layer values as ``overrides``; a lesion type from the lesion library
(``models/lesions/*.toml``) fits as a ``lesion_type`` whose material goes into ``lesion.*`` overrides and whose
geometry/structures go into the ``lesion_*`` fields (extend :func:`lesion_geometry` for new shapes/structures).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import ValidationError

__all__ = [
    "derive_seed",
    "sample_trial_patients",
    "build_patient",
    "grid_size",
    "SAMPLERS",
    "skin_type_label",
    "lesion_geometry",
    "patient_key",
]

#: Lesion range keys in the order of the sampling dimensions.
_RANGE_KEYS = ("depth_mm", "radius_mm", "melanin_scale", "aspect", "angle_deg", "irregularity", "thickness_mm")


def derive_seed(trial_seed: int, *labels) -> int:
    """A 63-bit seed from the trial seed and labels (BLAKE2b of ``"seed:label:…"``); no wall clock, no state."""
    text = ":".join([str(int(trial_seed)), *map(str, labels)])
    return int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest(), "little") >> 1


def skin_type_label(phantom: str) -> str:
    """Report label of a phantom: its name (a path's file stem)."""
    return Path(phantom).stem if phantom.endswith(".toml") else phantom


@lru_cache(maxsize=64)
def _phantom(name: str):
    from ..tissue import load_phantom

    return load_phantom(name)


def _pick(weights: dict, u: float) -> str:
    names = list(weights)
    w = np.array([weights[n] for n in names], dtype=np.float64)
    c = np.cumsum(w) / w.sum()
    return names[min(int(np.searchsorted(c, u, side="right")), len(names) - 1)]


def _levels(pop: dict, key: str, rng: list, jitter: bool) -> list[float]:
    lo, hi = rng
    n = pop["grid_levels"].get(key, 1 if jitter else 3)
    if lo == hi or n == 1:
        return [round((lo + hi) / 2, 10)]
    return [round(float(v), 10) for v in np.linspace(lo, hi, n)]


def _grid_points(pop: dict):
    jit = pop["jitter"]
    for ph in pop["mix"]:
        for lname, les in pop["lesions"].items():
            keys = [k for k in _RANGE_KEYS if les.get(k) is not None]
            axes = [_levels(pop, k, les[k], False) for k in keys] + [_levels(pop, k, jit[k], True) for k in jit]
            for combo in itertools.product(*axes):
                vals = dict(zip(keys + list(jit), combo))
                yield ph, lname, vals


def grid_size(pop: dict) -> int:
    """Number of patients of a grid population (phantoms × lesion types × levels of every range), counted without
    enumerating the grid (a spec may ask for far too many)."""
    jit = pop["jitter"]
    per_phantom = 0
    for les in pop["lesions"].values():
        keys = [k for k in _RANGE_KEYS if les.get(k) is not None]
        sizes = [len(_levels(pop, k, les[k], False)) for k in keys] + [len(_levels(pop, k, jit[k], True)) for k in jit]
        per_phantom += math.prod(sizes)
    return per_phantom * len(pop["mix"])


def _uniform(pop: dict, n: int, seed: int) -> np.ndarray:
    d = 2 + len(_RANGE_KEYS) + len(pop["jitter"])
    if pop["sampling"] == "sobol":
        import warnings

        from scipy.stats import qmc

        eng = qmc.Sobol(d, scramble=True, seed=np.random.default_rng(seed))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # balance warning when n is not a power of 2
            return eng.random(n)
    return np.random.default_rng(seed).random((n, d))


def _phantom_mix(pop: dict, n: int, seed: int) -> list[dict]:
    """Rows of a phantom-mix population (random, Sobol, grid or an explicit table)."""
    jit = pop["jitter"]
    if pop["sampling"] == "grid":
        points = list(_grid_points(pop))
    elif pop["sampling"] == "table":
        points = []
        for c in pop["cases"]:
            les = pop["lesions"][c["lesion"]]
            vals = {k: c.get(k, (les[k][0] + les[k][1]) / 2) for k in _RANGE_KEYS if les.get(k) is not None}
            vals.update({k: c.get(k, (jit[k][0] + jit[k][1]) / 2) for k in jit})
            points.append((c["phantom"], c["lesion"], vals))
    else:
        u = _uniform(pop, n, seed)
        lw = {k: v["weight"] for k, v in pop["lesions"].items()}
        points = []
        for row in u:
            ph, lname = _pick(pop["mix"], row[0]), _pick(lw, row[1])
            les = pop["lesions"][lname]
            vals = {}
            for j, k in enumerate(_RANGE_KEYS):
                if les.get(k) is not None:
                    lo, hi = les[k]
                    vals[k] = lo + float(row[2 + j]) * (hi - lo)
            for j, k in enumerate(jit):
                lo, hi = jit[k]
                vals[k] = lo + float(row[2 + len(_RANGE_KEYS) + j]) * (hi - lo)
            points.append((ph, lname, vals))
    rows = []
    for i, (ph, lname, vals) in enumerate(points):
        les = pop["lesions"][lname]
        model = _phantom(ph)
        overrides = {}
        for alias in jit:
            for layer, fld, _factor in model.map_targets(alias):
                base = model.lesion if layer == "lesion" else model.layer(layer)
                overrides[f"{layer}.{fld}"] = float(getattr(base, fld)) * vals[alias]
        if model.lesion is not None:
            if vals.get("melanin_scale", 1.0) != 1.0:
                overrides["lesion.melanin"] = float(model.lesion.melanin) * vals["melanin_scale"]
            if "thickness_mm" in vals:
                overrides["lesion.thickness_mm"] = float(vals["thickness_mm"])
        rows.append(
            dict(
                skin_type=skin_type_label(ph),
                phantom=ph,
                overrides=overrides,
                lesion_type=lname,
                lesion_library=les["library"] or "",
                lesion_shape=les["shape"],
                lesion_depth_mm=float(vals["depth_mm"]),
                lesion_radius_mm=float(vals["radius_mm"]),
                lesion_melanin_scale=float(vals.get("melanin_scale", 1.0)),
                lesion_aspect=float(vals.get("aspect", 1.0)),
                lesion_angle_deg=float(vals.get("angle_deg", 0.0)),
                lesion_irregularity=float(vals.get("irregularity", 0.0)),
                lesion_shape_seed=derive_seed(seed, "shape", i) >> 32,
                jitter={k: float(vals[k]) for k in jit},
            )
        )
    return rows


def _issa(pop: dict, n: int, seed: int) -> list[dict]:
    """Rows of ISSA-calibrated patients (:func:`skinoptics.tissue.population.sample_patients`), groups by weight.

    Each patient's skin parameters come from its group's calibrated distribution; they become ``overrides`` of the
    group's base phantom (the map aliases folded in with their factors, as
    :func:`~skinoptics.tissue.population.patient_model` does). ``skin_type`` is the group. The lesion part is the
    phantom-mix one (same sampling dimensions); the jitter multiplies the drawn values.
    """
    from ..tissue.population import load_population
    from ..tissue.population import sample_patients as draw

    u = _uniform(pop, n, seed)
    groups = [_pick(pop["groups"], row[0]) for row in u]
    draws = {g: iter(draw(g, groups.count(g), derive_seed(seed, "issa", g) >> 1)) for g in set(groups)}
    base_pop = dict(pop, mix={load_population(g).base_phantom: 1.0 for g in pop["groups"]})
    rows = _phantom_mix(base_pop, n, seed)
    for row, g in zip(rows, groups):
        params = next(draws[g])
        model = _phantom(params["base_phantom"])
        overrides = {}
        for alias, value in params.items():
            if alias in ("population", "base_phantom"):
                continue
            factor_j = row["jitter"].get(alias, 1.0)
            for layer, fld, factor in model.map_targets(alias):
                overrides[f"{layer}.{fld}"] = float(value) * factor * factor_j
        overrides.update({k: v for k, v in row["overrides"].items() if k.startswith("lesion.")})
        row.update(skin_type=params["population"], phantom=params["base_phantom"], overrides=overrides)
    return rows


#: population.sampler → function(population dict, n, seed) → patient rows (see the module docstring).
SAMPLERS = {"phantom-mix": _phantom_mix, "issa": _issa}


def sample_trial_patients(population: dict, n: int, seed: int) -> list[dict]:
    """Patient rows of a validated population (``TrialSpec.population``), deterministic in ``seed``.

    Each row gets ``patient_index`` and ``patient_id`` (``p000000``…) on top of the sampler's fields.
    """
    rows = SAMPLERS[population["sampler"]](population, n, seed)
    for i, r in enumerate(rows):
        r["patient_index"] = i
        r["patient_id"] = f"p{i:06d}"
    return rows


def build_patient(phantom: str, overrides: dict):
    """The patient's :class:`~skinoptics.tissue.SkinModel`: the base phantom with ``overrides`` applied.

    Parameters
    ----------
    phantom : str
        Built-in name or .toml path.
    overrides : dict
        ``{"layer.field": value, "lesion.field": value}`` (absolute values, the layer's units).
    """
    from dataclasses import replace

    model = _phantom(phantom)
    by_layer: dict[str, dict] = {}
    for target, v in overrides.items():
        layer, fld = target.split(".", 1)
        by_layer.setdefault(layer, {})[fld] = v
    for layer, changes in by_layer.items():
        if layer == "lesion":
            if model.lesion is None:
                raise ValidationError("overrides", target, "a phantom with a lesion", source=phantom)
            model = replace(model, lesion=model.lesion.replace(**changes))
        else:
            model = model.with_layer(layer, **changes)
    return model


def lesion_geometry(row: dict, pixels: int, pitch_mm: float, scale: float = 1.0, edge_width_px: float = 1.0):
    """Lesion mask ``(1, H, W)`` of a patient row, its outline scaled by ``scale`` (core/skin regions).

    ``disk``: :func:`~skinoptics.imaging.disk_mask`; ``ellipse``: semi-axes (r, aspect·r) at ``angle_deg``;
    ``irregular``: a Fourier border of mean radius r (:func:`~skinoptics.imaging.irregular_mask`) from the patient's
    shape seed. Lengths in mm.
    """
    from ..imaging import disk_mask, ellipse_mask, irregular_border_coefficients, irregular_mask

    size, r = (pixels, pixels), row["lesion_radius_mm"] * scale
    shape = row["lesion_shape"]
    if shape == "disk":
        return disk_mask(size, pitch_mm, r, edge_width_px=edge_width_px)[:, 0]
    if shape == "ellipse":
        return ellipse_mask(
            size,
            pitch_mm,
            (r, r * row["lesion_aspect"]),
            angle_deg=row["lesion_angle_deg"],
            edge_width_px=edge_width_px,
        )[:, 0]
    coef = irregular_border_coefficients(
        1, irregularity=row["lesion_irregularity"], seed=int(row["lesion_shape_seed"]) % (2**31)
    )
    return irregular_mask(size, pitch_mm, r, coefficients=coef, edge_width_px=edge_width_px)[:, 0]


def patient_key(row: dict) -> str:
    """Canonical JSON of a patient's parameters (cache key; identical patients render identically)."""
    keys = (
        "phantom",
        "overrides",
        "lesion_library",
        "lesion_shape",
        "lesion_depth_mm",
        "lesion_radius_mm",
        "lesion_aspect",
        "lesion_angle_deg",
        "lesion_irregularity",
        "lesion_shape_seed",
    )
    return json.dumps({k: row[k] for k in keys}, sort_keys=True)
