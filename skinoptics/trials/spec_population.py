"""The ``[population]`` table of a trial spec: sampler, patients, phantom mix, jitter, lesion types, case table.

See :mod:`skinoptics.trials.spec` for the whole schema. Every error names the file and the dotted key.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import SkinOpticsError
from .population import SAMPLERS
from .spec_checks import check_choice, check_keys, err, num, value_range

__all__ = [
    "validate_population",
    "resolve_phantom",
    "SAMPLINGS",
    "LESION_SHAPES",
    "SPEC_STRUCTURES",
    "LESION_DEFAULTS",
    "LESION_RANGES",
    "LESION_LIMITS",
    "MAX_PATIENTS",
    "PLAN_BYTES_PER_PATIENT",
    "PLAN_MEMORY_BYTES",
]

SAMPLINGS = ("random", "sobol", "grid", "table")
LESION_SHAPES = ("disk", "ellipse", "irregular")
#: Structure names a spec may list itself: none yet. The eight generators of
#: :data:`skinoptics.tissue.structures.STRUCTURES` reach a trial through the library lesion type that names them
#: (``models/lesions/*.toml``).
SPEC_STRUCTURES: tuple[str, ...] = ()
LESION_DEFAULTS = dict(
    weight=1.0,
    library=None,
    shape="disk",
    depth_mm=0.05,
    radius_mm=1.5,
    melanin_scale=1.0,
    aspect=1.0,
    angle_deg=0.0,
    irregularity=0.25,
    thickness_mm=None,
    structures=[],
)
#: Lesion keys that may be a [lo, hi] range (sampled per patient).
LESION_RANGES = ("depth_mm", "radius_mm", "melanin_scale", "aspect", "angle_deg", "irregularity", "thickness_mm")
LESION_LIMITS = dict(
    depth_mm=(0.0, 2.0, "[0, 2) mm (inside the phantom)"),
    radius_mm=(0.0, None, "(0, field_of_view/2) mm"),
    melanin_scale=(0.0, 20.0, "(0, 20]"),
    aspect=(0.0, 1.0, "(0, 1] (minor/major axis)"),
    angle_deg=(-360.0, 360.0, "[-360, 360] deg"),
    irregularity=(0.0, 1.0, "[0, 1)"),
    thickness_mm=(0.0, 2.0, "(0, 2) mm"),
)


#: Memory one sampled patient takes while a plan is written (every patient is held at once): tracemalloc peak of
#: ``sample_patients`` on the tiny test spec, 1.7 kB (random) and 5.7 kB (sobol) per patient, rounded up [bytes].
PLAN_BYTES_PER_PATIENT = 8 * 1024
#: Memory a plan may take [bytes]; with :data:`PLAN_BYTES_PER_PATIENT` it bounds ``population.patients``.
PLAN_MEMORY_BYTES = 2 * 1024**3
MAX_PATIENTS = PLAN_MEMORY_BYTES // PLAN_BYTES_PER_PATIENT


def _plan_memory(n: int) -> str:
    return (
        f"the plan holds every patient in memory, about {PLAN_BYTES_PER_PATIENT // 1024} KiB each: {n} patients "
        f"need about {n * PLAN_BYTES_PER_PATIENT / 1024**3:.3g} GiB, over the {PLAN_MEMORY_BYTES / 1024**3:g} GiB "
        "plan budget; split the trial into several specs (trial.seed apart)"
    )


def resolve_phantom(source, key, name, base_dir):
    """A built-in phantom name, or a .toml path relative to the spec → (name as written, resolved, skin type)."""
    from ..tissue import list_phantoms, load_phantom

    if not isinstance(name, str) or not name:
        raise err(source, key, name, "a phantom name or .toml path")
    if name.endswith(".toml"):
        p = Path(name)
        if not p.is_absolute():
            p = (base_dir / p).resolve()
        if not p.is_file():
            raise err(source, key, name, "an existing phantom .toml file", hint="missing phantom")
        resolved = str(p)
    else:
        if name not in list_phantoms():
            raise err(source, key, name, "a built-in phantom: " + ", ".join(list_phantoms()), hint="missing phantom")
        resolved = name
    try:
        load_phantom(resolved)
    except SkinOpticsError as exc:
        raise err(source, key, name, "a valid phantom", hint=str(exc)) from exc
    return resolved


def validate_population(source, raw, base_dir, fov):
    """Check ``[population]`` and fill in its defaults (``fov``: the field of view [mm], bounding lesion radii)."""
    allowed = {"sampler", "patients", "sampling", "mix", "groups", "jitter", "lesions", "cases", "grid_levels"}
    check_keys(raw, allowed, source, "population")
    pop = dict(dict(sampler="phantom-mix", sampling="random", jitter={}, grid_levels={}), **raw)
    check_choice(source, "population.sampler", pop["sampler"], tuple(SAMPLERS))
    check_choice(source, "population.sampling", pop["sampling"], SAMPLINGS)
    if pop["sampler"] == "issa":
        from ..tissue.population import list_populations, load_population

        groups = pop.get("groups")
        if not isinstance(groups, dict) or not groups:
            raise err(
                source,
                "population.groups",
                groups,
                "a table population = weight (" + ", ".join(list_populations()) + ")",
            )
        bases = set()
        for g, w in groups.items():
            num(source, f"population.groups.{g}", w, 0.0, None, "a weight > 0", lo_open=True)
            try:
                bases.add(load_population(g).base_phantom)
            except (SkinOpticsError, OSError) as exc:
                raise err(
                    source,
                    f"population.groups.{g}",
                    g,
                    "a calibrated population: " + ", ".join(list_populations()),
                    hint=str(exc)[:200],
                ) from exc
        if "mix" in raw:
            raise err(source, "population.mix", raw["mix"], "absent for sampler 'issa' (the groups' base phantom)")
        if pop["sampling"] not in ("random", "sobol"):
            raise err(source, "population.sampling", pop["sampling"], "'random' or 'sobol' for sampler 'issa'")
        pop["groups"] = {g: float(w) for g, w in groups.items()}
        pop["mix"] = {b: 1.0 for b in sorted(bases)}
    elif "groups" in raw:
        raise err(source, "population.groups", raw["groups"], "absent unless sampler = 'issa'")
    mix = pop.get("mix")
    if not isinstance(mix, dict) or not mix:
        raise err(source, "population.mix", mix, "a table phantom = weight with at least one phantom")
    resolved_mix = {}
    for name, w in mix.items():
        num(source, f"population.mix.{name}", w, 0.0, None, "a weight > 0", lo_open=True)
        resolved_mix[resolve_phantom(source, f"population.mix.{name}", name, base_dir)] = float(w)
    pop["mix"] = resolved_mix
    from ..tissue import load_phantom

    aliases = set.intersection(*(set(load_phantom(p).map_aliases) for p in resolved_mix))
    jit = pop["jitter"]
    if not isinstance(jit, dict):
        raise err(source, "population.jitter", jit, "a table alias = [lo, hi]")
    for k, v in jit.items():
        if k not in aliases:
            raise err(
                source,
                f"population.jitter.{k}",
                v,
                "a map alias every phantom of the mix has: " + ", ".join(sorted(aliases)),
                hint="unknown key",
            )
        jit[k] = value_range(source, f"population.jitter.{k}", v, 0.0, 10.0, "(0, 10] (relative factor)")
    lesions = pop.get("lesions")
    if not isinstance(lesions, dict) or not lesions:
        raise err(source, "population.lesions", lesions, "at least one [population.lesions.NAME] table")
    out_les, max_r = {}, 0.0
    for lname, lraw in lesions.items():
        pre = f"population.lesions.{lname}"
        check_keys(lraw, set(LESION_DEFAULTS), source, pre)
        les = dict(LESION_DEFAULTS, **lraw)
        num(source, f"{pre}.weight", les["weight"], 0.0, None, "a weight > 0", lo_open=True)
        check_choice(source, f"{pre}.shape", les["shape"], LESION_SHAPES)
        if les["library"] is not None:
            from ..tissue.lesion_types import list_lesion_types, load_lesion_type

            try:
                load_lesion_type(les["library"])
            except (SkinOpticsError, OSError) as exc:
                raise err(
                    source,
                    f"{pre}.library",
                    les["library"],
                    "a lesion type of the library: " + ", ".join(list_lesion_types()),
                    hint=str(exc)[:200],
                ) from exc
        else:
            bare = [p for p in resolved_mix if load_phantom(p).lesion is None]
            if bare:
                raise err(
                    source,
                    f"{pre}.library",
                    None,
                    "a lesion type of the library (models/lesions/*.toml)",
                    hint=f"phantom {bare[0]!r} has no [lesion] table of its own",
                )
        st = les["structures"]
        if not isinstance(st, list) or any(s not in SPEC_STRUCTURES for s in st):
            raise err(
                source,
                f"{pre}.structures",
                st,
                "a list of "
                + (", ".join(SPEC_STRUCTURES) or "nothing yet: the library lesion type brings its own structures"),
            )
        for k in LESION_RANGES:
            if k == "thickness_mm" and les[k] is None:
                continue
            lo, hi, allowed = LESION_LIMITS[k]
            if k == "radius_mm":
                hi, allowed = fov / 2, f"(0, {fov / 2:g}) mm (inside the field of view)"
            les[k] = value_range(source, f"{pre}.{k}", les[k], lo, hi, allowed)
        if les["depth_mm"][1] >= 2.0:
            raise err(
                source, f"{pre}.depth_mm", les["depth_mm"], "[0, 2) mm (inside the phantom)", hint="impossible range"
            )
        if les["shape"] == "irregular" and les["irregularity"][1] >= 1.0:
            raise err(source, f"{pre}.irregularity", les["irregularity"], "[0, 1)", hint="impossible range")
        les["weight"] = float(les["weight"])
        max_r = max(max_r, les["radius_mm"][1])
        out_les[lname] = les
    pop["lesions"] = out_les
    pop["max_radius_mm"] = max_r
    levels = pop["grid_levels"]
    if not isinstance(levels, dict):
        raise err(source, "population.grid_levels", levels, "a table key = levels")
    for k, v in levels.items():
        if k not in LESION_RANGES and k not in jit:
            raise err(
                source,
                f"population.grid_levels.{k}",
                v,
                "a lesion range or jitter key: " + ", ".join(LESION_RANGES + tuple(jit)),
                hint="unknown key",
            )
        num(source, f"population.grid_levels.{k}", v, 1, 1000, "an integer in [1, 1000]", integer=True)
    if pop["sampling"] == "table":
        cases = pop.get("cases")
        if not isinstance(cases, list) or not cases:
            raise err(source, "population.cases", cases, "at least one [[population.cases]] row for sampling 'table'")
        rows = []
        for i, c in enumerate(cases):
            pre = f"population.cases[{i}]"
            check_keys(c, {"phantom", "lesion", *LESION_RANGES, *jit}, source, pre)
            for req in ("phantom", "lesion"):
                if req not in c:
                    raise err(source, f"{pre}.{req}", None, "present", hint="missing key")
            ph = resolve_phantom(source, f"{pre}.phantom", c["phantom"], base_dir)
            if ph not in resolved_mix:
                raise err(
                    source, f"{pre}.phantom", c["phantom"], "a phantom of population.mix: " + ", ".join(resolved_mix)
                )
            check_choice(source, f"{pre}.lesion", c["lesion"], tuple(out_les))
            row = dict(phantom=ph, lesion=c["lesion"])
            for k in (*LESION_RANGES, *jit):
                if k in c:
                    rng = out_les[c["lesion"]].get(k) if k in LESION_RANGES else jit[k]
                    lo, hi = rng if rng is not None else LESION_LIMITS[k][:2]
                    num(source, f"{pre}.{k}", c[k], lo, hi, f"[{lo:g}, {hi:g}] (the type's range)")
                    row[k] = float(c[k])
            rows.append(row)
        pop["cases"] = rows
        if "patients" in raw and raw["patients"] != len(rows):
            raise err(source, "population.patients", raw["patients"], f"{len(rows)} (the number of case rows)")
        pop["patients"] = len(rows)
    else:
        if "cases" in raw:
            raise err(source, "population.cases", "…", "absent unless sampling = 'table'")
        if pop["sampling"] == "grid":
            from .population import grid_size

            n = grid_size(pop)
            if n > MAX_PATIENTS:
                raise err(
                    source,
                    "population.grid_levels",
                    dict(pop["grid_levels"]),
                    f"levels whose grid has at most {MAX_PATIENTS} patients",
                    hint=f"this grid has {n} patients; {_plan_memory(n)}",
                )
            if "patients" in raw and raw["patients"] != n:
                raise err(source, "population.patients", raw["patients"], f"{n} (the grid size) or absent")
            pop["patients"] = n
        allowed = f"an integer in [1, {MAX_PATIENTS}]"
        if "patients" not in pop:
            raise err(source, "population.patients", None, allowed, hint="missing key")
        num(source, "population.patients", pop["patients"], 1, None, allowed, integer=True)
        if pop["patients"] > MAX_PATIENTS:
            raise err(source, "population.patients", pop["patients"], allowed, hint=_plan_memory(pop["patients"]))
    return pop
