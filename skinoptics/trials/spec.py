"""Trial specs: a TOML file (``models/trials/*.toml``) → a validated, plain-data :class:`TrialSpec`.

A spec is data only: it never executes code and names no Python callables (every choice is a string from a fixed
vocabulary listed below). Every error names the file and the dotted key, the value and what is allowed, and is
raised before any case runs or anything is written.

Schema (see ``models/trials/demo.toml``)::

    [trial]          name, description, seed (int ≥ 0), design ("paired": every patient × every device; "zip":
                     patient i ↔ device i mod D)
    [population]     sampler ("phantom-mix"), patients (int), sampling ("random" | "sobol" | "grid" | "table"),
                     mix = {phantom = weight, …} (built-in name or a .toml path relative to the spec),
                     grid_levels = {key = levels} (grid sampling; default 3 for ranges, 1 for jitter)
    [population.jitter]         map alias (e.g. epidermal_melanin, blood) = [lo, hi]: a per-patient relative factor
                                on the phantom's value, uniform in [lo, hi]
    [population.lesions.NAME]   a lesion type: weight, shape ("disk" | "ellipse" | "irregular"), depth_mm,
                                radius_mm, melanin_scale, aspect (ellipse: minor/major), irregularity (irregular),
                                thickness_mm, structures ([]: from the library type); a number or a [lo, hi] range
    [[population.cases]]        sampling = "table": one row per patient (phantom, lesion, depth_mm, radius_mm, …)
    [imaging]        pixels, field_of_view_mm, working_distance_mm, wavelengths_nm = [lo, hi, n], method, lateral
    [reference]      the ground-truth device (device keys; default: CIE 1931 observer, D65, cross-polarised,
                     no blur, no noise)
    [[devices]]      name, illuminant, camera, colour_correction, polarised, contact_plate (false or
                     {plate_index, fluid_index}), blur_sigma_mm, exposure, response, gamma, noise (false or
                     {full_well_electrons, read_noise_electrons}), extinction_ratio
    [metrics]        colour, abcd, contrast, mean_grey (booleans), inversion (false; not available yet), crop_factor,
                     core_factor, skin_factor, metric (the ranking metric of the report)
    [outputs]        images ("png" | "none"), shard_size, contact_sheet (cases), bootstrap (resamples),
                     parts/images/report (sub-folders of the run folder; may not escape it)
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path, PurePosixPath

from ..errors import SkinOpticsError, ValidationError
from ..solvers import image_solvers
from .population import SAMPLERS

__all__ = [
    "TrialSpec",
    "load_spec",
    "spec_from_dict",
    "builtin_spec_path",
    "list_specs",
    "DEVICE_DEFAULTS",
    "REFERENCE_DEVICE",
    "LESION_SHAPES",
    "SAMPLINGS",
    "METRIC_NAMES",
    "SpecError",
]

SAMPLINGS = ("random", "sobol", "grid", "table")
DESIGNS = ("paired", "zip")
LESION_SHAPES = ("disk", "ellipse", "irregular")
#: Structures a spec may list itself: none yet (the library lesion type brings its own, from tissue.structures).
SPEC_STRUCTURES: tuple[str, ...] = ()
#: The image solvers of the registry (:func:`skinoptics.solvers.image_solvers`; reading it does not import torch).
IMAGE_METHODS = image_solvers()
RESPONSES = ("srgb", "gamma", "linear")
#: Columns the report can rank devices by (lower is better for ΔE, higher for contrast/agreement).
METRIC_NAMES = ("de00_lesion", "de00_skin", "abcd_agree", "contrast")

#: A device's defaults: the `skinoptics sweep` dermatoscope (white LED, Nikon D5100 + colour correction).
DEVICE_DEFAULTS = dict(
    illuminant="LED-B3",
    camera="Nikon 5100 (NPL)",
    colour_correction=True,
    polarised=True,
    contact_plate=False,
    blur_sigma_mm=0.0,
    exposure=1.0,
    response="srgb",
    gamma=2.2,
    noise=False,
    extinction_ratio=1e-3,
)
#: The default ground truth: colorimetric (CIE 1931 observer → sRGB) under D65, specular removed, ideal optics.
REFERENCE_DEVICE = dict(
    DEVICE_DEFAULTS,
    name="reference",
    illuminant="D65",
    camera="cie1931",
    colour_correction=False,
    polarised=True,
    extinction_ratio=0.0,
)
IMAGING_DEFAULTS = dict(
    pixels=64,
    field_of_view_mm=10.0,
    working_distance_mm=6.0,
    wavelengths_nm=[400.0, 700.0, 31],
    method="km-calibrated",
    lateral=True,
)
METRIC_DEFAULTS = dict(
    colour=True,
    abcd=True,
    contrast=True,
    mean_grey=True,
    inversion=False,
    crop_factor=1.25,
    core_factor=0.8,
    skin_factor=1.3,
    metric="de00_lesion",
)
OUTPUT_DEFAULTS = dict(
    images="png", shard_size=16, contact_sheet=24, bootstrap=1000, parts="parts", images_dir="images", report="report"
)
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
_LESION_LIMITS = dict(
    depth_mm=(0.0, 2.0, "[0, 2) mm (inside the phantom)"),
    radius_mm=(0.0, None, "(0, field_of_view/2) mm"),
    melanin_scale=(0.0, 20.0, "(0, 20]"),
    aspect=(0.0, 1.0, "(0, 1] (minor/major axis)"),
    angle_deg=(-360.0, 360.0, "[-360, 360] deg"),
    irregularity=(0.0, 1.0, "[0, 1)"),
    thickness_mm=(0.0, 2.0, "(0, 2) mm"),
)


class SpecError(ValidationError):
    """A bad trial spec: names the file and the dotted key."""


def _err(source, key, value, allowed, hint=None):
    return SpecError(key, value, allowed, source=source, hint=hint)


@dataclass(frozen=True)
class TrialSpec:
    """A validated trial spec (plain JSON-able data; :attr:`data` is what the manifest records).

    Attributes
    ----------
    data : dict
        The resolved spec with every default filled in (phantom paths made absolute).
    source : str
        File the spec came from.
    text : str
        The spec text as read (hashed into :attr:`hash`).
    """

    data: dict
    source: str = "<dict>"
    text: str = ""
    hash: str = field(default="")

    @property
    def name(self) -> str:
        return self.data["trial"]["name"]

    @property
    def seed(self) -> int:
        return int(self.data["trial"]["seed"])

    @property
    def devices(self) -> list[dict]:
        return self.data["devices"]

    @property
    def population(self) -> dict:
        return self.data["population"]


def _check_keys(raw, allowed, source, prefix):
    if not isinstance(raw, dict):
        raise _err(source, prefix, raw, "a TOML table")
    unknown = sorted(set(raw) - set(allowed))
    if unknown:
        k = unknown[0]
        raise _err(
            source,
            f"{prefix}.{k}" if prefix else k,
            raw[k],
            "a known key: " + ", ".join(sorted(allowed)),
            hint="unknown key",
        )


def _num(source, key, v, lo=None, hi=None, allowed="", *, lo_open=False, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise _err(source, key, v, allowed or ("an integer" if integer else "a number"))
    if not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
        raise _err(source, key, v, allowed)
    return v


def _bool(source, key, v):
    if not isinstance(v, bool):
        raise _err(source, key, v, "true or false")
    return v


def _choice(source, key, v, options):
    if v not in options:
        raise _err(source, key, v, "one of " + ", ".join(repr(o) for o in options))
    return v


def _range(source, key, v, lo, hi, allowed):
    """A number or a [lo, hi] range → [lo, hi] (lo ≤ hi, both inside the limits)."""
    vals = v if isinstance(v, list) else [v, v]
    if len(vals) != 2:
        raise _err(source, key, v, f"a number or a [lo, hi] range in {allowed}")
    for x in vals:
        _num(
            source,
            key,
            x,
            lo,
            hi,
            allowed,
            lo_open=lo is not None
            and lo == 0.0
            and key.endswith(("radius_mm", "melanin_scale", "aspect", "thickness_mm")),
        )
    if vals[0] > vals[1]:
        raise _err(source, key, v, "lo ≤ hi", hint="impossible range")
    return [float(vals[0]), float(vals[1])]


def _resolve_phantom(source, key, name, base_dir):
    """A built-in phantom name, or a .toml path relative to the spec → (name as written, resolved, skin type)."""
    from ..tissue import list_phantoms, load_phantom

    if not isinstance(name, str) or not name:
        raise _err(source, key, name, "a phantom name or .toml path")
    if name.endswith(".toml"):
        p = Path(name)
        if not p.is_absolute():
            p = (base_dir / p).resolve()
        if not p.is_file():
            raise _err(source, key, name, "an existing phantom .toml file", hint="missing phantom")
        resolved = str(p)
    else:
        if name not in list_phantoms():
            raise _err(source, key, name, "a built-in phantom: " + ", ".join(list_phantoms()), hint="missing phantom")
        resolved = name
    try:
        load_phantom(resolved)
    except SkinOpticsError as exc:
        raise _err(source, key, name, "a valid phantom", hint=str(exc)) from exc
    return resolved


def _switch_table(source, key: str, value, fields: dict):
    """A device option that is ``false`` (off), ``true`` (on with defaults) or a table of some of ``fields``
    (name → (default, lo, hi, lo_open, allowed text)); returns False or the checked table of floats."""
    if value is False:
        return False
    if value is True:
        value = {}
    if not isinstance(value, dict):
        raise _err(source, key, value, "false, true or {" + ", ".join(fields) + "}")
    _check_keys(value, set(fields), source, key)
    out = {}
    for name, (default, lo, hi, lo_open, allowed) in fields.items():
        v = value.get(name, default)
        _num(source, f"{key}.{name}", v, lo, hi, allowed, lo_open=lo_open)
        out[name] = float(v)
    return out


def _device(source, prefix, raw, defaults, fov_mm):
    allowed = set(DEVICE_DEFAULTS) | {"name"}
    _check_keys(raw, allowed, source, prefix)
    d = dict(defaults)
    d.update(raw)
    if not isinstance(d.get("name"), str) or not d["name"] or "/" in d["name"]:
        raise _err(source, f"{prefix}.name", d.get("name"), "a non-empty name without '/'")
    for k in ("illuminant", "camera"):
        if not isinstance(d[k], str):
            raise _err(source, f"{prefix}.{k}", d[k], "a colour-science name (string)")
    for k in ("colour_correction", "polarised"):
        _bool(source, f"{prefix}.{k}", d[k])
    _num(source, f"{prefix}.blur_sigma_mm", d["blur_sigma_mm"], 0.0, fov_mm / 4, f"[0, {fov_mm / 4:g}] mm")
    _num(source, f"{prefix}.exposure", d["exposure"], 0.0, 100.0, "(0, 100]", lo_open=True)
    _num(source, f"{prefix}.gamma", d["gamma"], 0.0, 10.0, "(0, 10]", lo_open=True)
    _num(source, f"{prefix}.extinction_ratio", d["extinction_ratio"], 0.0, 1.0, "[0, 1]")
    _choice(source, f"{prefix}.response", d["response"], RESPONSES)
    d["contact_plate"] = _switch_table(
        source,
        f"{prefix}.contact_plate",
        d["contact_plate"],
        dict(plate_index=(1.52, 1.0, 3.0, False, "[1, 3]"), fluid_index=(1.33, 1.0, 3.0, False, "[1, 3]")),
    )
    d["noise"] = _switch_table(
        source,
        f"{prefix}.noise",
        d["noise"],
        dict(
            full_well_electrons=(10000.0, 0.0, None, True, "(0, inf) e-"),
            read_noise_electrons=(5.0, 0.0, None, False, "[0, inf) e-"),
        ),
    )
    if d["colour_correction"] and d["camera"].lower().startswith("cie"):
        raise _err(source, f"{prefix}.colour_correction", True, "false for a CIE observer (already sRGB)")
    for k in ("blur_sigma_mm", "exposure", "gamma", "extinction_ratio"):
        d[k] = float(d[k])
    return d


def _check_camera_names(source, prefix, d, wl):
    """Build the camera once so a bad illuminant/camera name fails at validation, naming the key."""
    import torch

    from ..imaging import Camera

    grid = torch.linspace(float(wl[0]), float(wl[1]), int(wl[2]), dtype=torch.float64)
    try:
        Camera(grid, illuminant=d["illuminant"], sensitivities=d["camera"], colour_correction=d["colour_correction"])
    except (SkinOpticsError, KeyError, ValueError) as exc:
        raise _err(
            source,
            prefix,
            f"illuminant={d['illuminant']!r}, camera={d['camera']!r}",
            "colour-science illuminant and camera names covering the wavelength grid",
            hint=str(exc)[:200],
        ) from exc


def _sub_path(source, key, v):
    if not isinstance(v, str) or not v:
        raise _err(source, key, v, "a relative folder name inside the run folder")
    p = PurePosixPath(v.replace("\\", "/"))
    if p.is_absolute() or ".." in p.parts or v.startswith("~") or ":" in v:
        raise _err(
            source,
            key,
            v,
            "a relative folder inside the run folder (no '..', no absolute path)",
            hint="path escapes the run folder",
        )
    return str(p)


def spec_from_dict(
    raw: dict, source: str = "<dict>", *, text: str | None = None, base_dir: Path | None = None
) -> TrialSpec:
    """Validate a parsed spec and fill in the defaults (see the module docstring for the schema)."""
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    _check_keys(raw, {"trial", "population", "imaging", "reference", "devices", "metrics", "outputs"}, source, "")
    for k in ("trial", "population", "devices"):
        if k not in raw:
            raise _err(source, k, None, "present", hint="missing section")
    trial = raw["trial"]
    _check_keys(trial, {"name", "description", "seed", "design"}, source, "trial")
    trial = dict(dict(description="", design="paired"), **trial)
    if not isinstance(trial.get("name"), str) or not trial["name"]:
        raise _err(source, "trial.name", trial.get("name"), "a non-empty string")
    if "seed" not in trial:
        raise _err(source, "trial.seed", None, "an integer in [0, 2**63)", hint="missing key")
    _num(source, "trial.seed", trial["seed"], 0, 2**63 - 1, "an integer in [0, 2**63)", integer=True)
    _choice(source, "trial.design", trial["design"], DESIGNS)

    imaging = raw.get("imaging", {})
    _check_keys(imaging, set(IMAGING_DEFAULTS), source, "imaging")
    imaging = dict(IMAGING_DEFAULTS, **imaging)
    _num(source, "imaging.pixels", imaging["pixels"], 16, 1024, "an integer in [16, 1024]", integer=True)
    _num(source, "imaging.field_of_view_mm", imaging["field_of_view_mm"], 0.0, 100.0, "(0, 100] mm", lo_open=True)
    _num(
        source, "imaging.working_distance_mm", imaging["working_distance_mm"], 0.0, 1000.0, "(0, 1000] mm", lo_open=True
    )
    wl = imaging["wavelengths_nm"]
    if (
        not isinstance(wl, list)
        or len(wl) != 3
        or not all(isinstance(x, (int, float)) for x in wl)
        or not isinstance(wl[2], int)
        or not (360 <= wl[0] < wl[1] <= 830)
        or not (2 <= wl[2] <= 401)
    ):
        raise _err(source, "imaging.wavelengths_nm", wl, "[lo, hi, n] with 360 ≤ lo < hi ≤ 830 nm, 2 ≤ n ≤ 401")
    imaging["wavelengths_nm"] = [float(wl[0]), float(wl[1]), int(wl[2])]
    _choice(source, "imaging.method", imaging["method"], IMAGE_METHODS)
    _bool(source, "imaging.lateral", imaging["lateral"])
    fov = float(imaging["field_of_view_mm"])
    imaging["field_of_view_mm"] = fov

    ref = _device(source, "reference", dict(raw.get("reference", {}), name="reference"), REFERENCE_DEVICE, fov)
    _check_camera_names(source, "reference", ref, imaging["wavelengths_nm"])
    devs = raw["devices"]
    if not isinstance(devs, list) or not devs:
        raise _err(source, "devices", devs, "at least one [[devices]] table")
    devices, names, checked = [], set(), set()
    for i, d in enumerate(devs):
        dev = _device(source, f"devices[{i}]", d, DEVICE_DEFAULTS, fov)
        if dev["name"] in names:
            raise _err(source, f"devices[{i}].name", dev["name"], "a unique device name")
        names.add(dev["name"])
        key = (dev["illuminant"], dev["camera"], dev["colour_correction"])
        if key not in checked:
            _check_camera_names(source, f"devices[{i}]", dev, imaging["wavelengths_nm"])
            checked.add(key)
        devices.append(dev)

    pop = _population(source, raw["population"], base_dir, fov)
    if trial["design"] == "zip" and pop["patients"] < len(devices):
        raise _err(
            source, "population.patients", pop["patients"], f"≥ {len(devices)} (one per device) for design 'zip'"
        )

    metrics = raw.get("metrics", {})
    _check_keys(metrics, set(METRIC_DEFAULTS), source, "metrics")
    metrics = dict(METRIC_DEFAULTS, **metrics)
    for k in ("colour", "abcd", "contrast", "mean_grey", "inversion"):
        _bool(source, f"metrics.{k}", metrics[k])
    if metrics["inversion"]:
        raise _err(source, "metrics.inversion", True, "false", hint="the inversion-error metric is not implemented yet")
    _num(source, "metrics.crop_factor", metrics["crop_factor"], 0.5, 5.0, "[0.5, 5]")
    _num(source, "metrics.core_factor", metrics["core_factor"], 0.0, 1.0, "(0, 1]", lo_open=True)
    _num(source, "metrics.skin_factor", metrics["skin_factor"], 1.0, 5.0, "[1, 5]")
    _choice(source, "metrics.metric", metrics["metric"], METRIC_NAMES)
    max_r = max(pop["max_radius_mm"] * metrics["skin_factor"], 0)
    if max_r >= fov / 2 * math.sqrt(2) * 0.98:
        raise _err(
            source,
            "population.lesions.*.radius_mm",
            pop["max_radius_mm"],
            f"small enough that skin_factor × radius < {fov / 2 * math.sqrt(2) * 0.98:.3g} mm (skin visible)",
            hint="impossible range",
        )

    outputs = raw.get("outputs", {})
    _check_keys(outputs, set(OUTPUT_DEFAULTS), source, "outputs")
    outputs = dict(OUTPUT_DEFAULTS, **outputs)
    _choice(source, "outputs.images", outputs["images"], ("png", "none"))
    _num(source, "outputs.shard_size", outputs["shard_size"], 1, 100_000, "an integer in [1, 100000]", integer=True)
    _num(source, "outputs.contact_sheet", outputs["contact_sheet"], 0, 400, "an integer in [0, 400]", integer=True)
    _num(source, "outputs.bootstrap", outputs["bootstrap"], 100, 100_000, "an integer in [100, 100000]", integer=True)
    for k in ("parts", "images_dir", "report"):
        outputs[k] = _sub_path(source, f"outputs.{k}", outputs[k])
    if len({outputs["parts"], outputs["images_dir"], outputs["report"]}) < 3:
        raise _err(source, "outputs", outputs, "distinct parts, images_dir and report folders")

    data = dict(
        trial=trial, population=pop, imaging=imaging, reference=ref, devices=devices, metrics=metrics, outputs=outputs
    )
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"))
    h = hashlib.sha256(canonical.encode()).hexdigest()
    return TrialSpec(data=data, source=source, text=text if text is not None else canonical, hash=h)


def _population(source, raw, base_dir, fov):
    allowed = {"sampler", "patients", "sampling", "mix", "groups", "jitter", "lesions", "cases", "grid_levels"}
    _check_keys(raw, allowed, source, "population")
    pop = dict(dict(sampler="phantom-mix", sampling="random", jitter={}, grid_levels={}), **raw)
    _choice(source, "population.sampler", pop["sampler"], tuple(SAMPLERS))
    _choice(source, "population.sampling", pop["sampling"], SAMPLINGS)
    if pop["sampler"] == "issa":
        from ..tissue.population import list_populations, load_population

        groups = pop.get("groups")
        if not isinstance(groups, dict) or not groups:
            raise _err(
                source,
                "population.groups",
                groups,
                "a table population = weight (" + ", ".join(list_populations()) + ")",
            )
        bases = set()
        for g, w in groups.items():
            _num(source, f"population.groups.{g}", w, 0.0, None, "a weight > 0", lo_open=True)
            try:
                bases.add(load_population(g).base_phantom)
            except (SkinOpticsError, OSError) as exc:
                raise _err(
                    source,
                    f"population.groups.{g}",
                    g,
                    "a calibrated population: " + ", ".join(list_populations()),
                    hint=str(exc)[:200],
                ) from exc
        if "mix" in raw:
            raise _err(source, "population.mix", raw["mix"], "absent for sampler 'issa' (the groups' base phantom)")
        if pop["sampling"] not in ("random", "sobol"):
            raise _err(source, "population.sampling", pop["sampling"], "'random' or 'sobol' for sampler 'issa'")
        pop["groups"] = {g: float(w) for g, w in groups.items()}
        pop["mix"] = {b: 1.0 for b in sorted(bases)}
    elif "groups" in raw:
        raise _err(source, "population.groups", raw["groups"], "absent unless sampler = 'issa'")
    mix = pop.get("mix")
    if not isinstance(mix, dict) or not mix:
        raise _err(source, "population.mix", mix, "a table phantom = weight with at least one phantom")
    resolved_mix = {}
    for name, w in mix.items():
        _num(source, f"population.mix.{name}", w, 0.0, None, "a weight > 0", lo_open=True)
        resolved_mix[_resolve_phantom(source, f"population.mix.{name}", name, base_dir)] = float(w)
    pop["mix"] = resolved_mix
    from ..tissue import load_phantom

    aliases = set.intersection(*(set(load_phantom(p).map_aliases) for p in resolved_mix))
    jit = pop["jitter"]
    if not isinstance(jit, dict):
        raise _err(source, "population.jitter", jit, "a table alias = [lo, hi]")
    for k, v in jit.items():
        if k not in aliases:
            raise _err(
                source,
                f"population.jitter.{k}",
                v,
                "a map alias every phantom of the mix has: " + ", ".join(sorted(aliases)),
                hint="unknown key",
            )
        jit[k] = _range(source, f"population.jitter.{k}", v, 0.0, 10.0, "(0, 10] (relative factor)")
    lesions = pop.get("lesions")
    if not isinstance(lesions, dict) or not lesions:
        raise _err(source, "population.lesions", lesions, "at least one [population.lesions.NAME] table")
    out_les, max_r = {}, 0.0
    for lname, lraw in lesions.items():
        pre = f"population.lesions.{lname}"
        _check_keys(lraw, set(LESION_DEFAULTS), source, pre)
        les = dict(LESION_DEFAULTS, **lraw)
        _num(source, f"{pre}.weight", les["weight"], 0.0, None, "a weight > 0", lo_open=True)
        _choice(source, f"{pre}.shape", les["shape"], LESION_SHAPES)
        if les["library"] is not None:
            from ..tissue.lesion_types import list_lesion_types, load_lesion_type

            try:
                load_lesion_type(les["library"])
            except (SkinOpticsError, OSError) as exc:
                raise _err(
                    source,
                    f"{pre}.library",
                    les["library"],
                    "a lesion type of the library: " + ", ".join(list_lesion_types()),
                    hint=str(exc)[:200],
                ) from exc
        else:
            bare = [p for p in resolved_mix if load_phantom(p).lesion is None]
            if bare:
                raise _err(
                    source,
                    f"{pre}.library",
                    None,
                    "a lesion type of the library (models/lesions/*.toml)",
                    hint=f"phantom {bare[0]!r} has no [lesion] table of its own",
                )
        st = les["structures"]
        if not isinstance(st, list) or any(s not in SPEC_STRUCTURES for s in st):
            raise _err(
                source,
                f"{pre}.structures",
                st,
                "a list of "
                + (", ".join(SPEC_STRUCTURES) or "nothing yet: the library lesion type brings its own structures"),
            )
        for k in LESION_RANGES:
            if k == "thickness_mm" and les[k] is None:
                continue
            lo, hi, allowed = _LESION_LIMITS[k]
            if k == "radius_mm":
                hi, allowed = fov / 2, f"(0, {fov / 2:g}) mm (inside the field of view)"
            les[k] = _range(source, f"{pre}.{k}", les[k], lo, hi, allowed)
        if les["depth_mm"][1] >= 2.0:
            raise _err(
                source, f"{pre}.depth_mm", les["depth_mm"], "[0, 2) mm (inside the phantom)", hint="impossible range"
            )
        if les["shape"] == "irregular" and les["irregularity"][1] >= 1.0:
            raise _err(source, f"{pre}.irregularity", les["irregularity"], "[0, 1)", hint="impossible range")
        les["weight"] = float(les["weight"])
        max_r = max(max_r, les["radius_mm"][1])
        out_les[lname] = les
    pop["lesions"] = out_les
    pop["max_radius_mm"] = max_r
    levels = pop["grid_levels"]
    if not isinstance(levels, dict):
        raise _err(source, "population.grid_levels", levels, "a table key = levels")
    for k, v in levels.items():
        if k not in LESION_RANGES and k not in jit:
            raise _err(
                source,
                f"population.grid_levels.{k}",
                v,
                "a lesion range or jitter key: " + ", ".join(LESION_RANGES + tuple(jit)),
                hint="unknown key",
            )
        _num(source, f"population.grid_levels.{k}", v, 1, 1000, "an integer in [1, 1000]", integer=True)
    if pop["sampling"] == "table":
        cases = pop.get("cases")
        if not isinstance(cases, list) or not cases:
            raise _err(source, "population.cases", cases, "at least one [[population.cases]] row for sampling 'table'")
        rows = []
        for i, c in enumerate(cases):
            pre = f"population.cases[{i}]"
            _check_keys(c, {"phantom", "lesion", *LESION_RANGES, *jit}, source, pre)
            for req in ("phantom", "lesion"):
                if req not in c:
                    raise _err(source, f"{pre}.{req}", None, "present", hint="missing key")
            ph = _resolve_phantom(source, f"{pre}.phantom", c["phantom"], base_dir)
            if ph not in resolved_mix:
                raise _err(
                    source, f"{pre}.phantom", c["phantom"], "a phantom of population.mix: " + ", ".join(resolved_mix)
                )
            _choice(source, f"{pre}.lesion", c["lesion"], tuple(out_les))
            row = dict(phantom=ph, lesion=c["lesion"])
            for k in (*LESION_RANGES, *jit):
                if k in c:
                    rng = out_les[c["lesion"]].get(k) if k in LESION_RANGES else jit[k]
                    lo, hi = rng if rng is not None else _LESION_LIMITS[k][:2]
                    _num(source, f"{pre}.{k}", c[k], lo, hi, f"[{lo:g}, {hi:g}] (the type's range)")
                    row[k] = float(c[k])
            rows.append(row)
        pop["cases"] = rows
        if "patients" in raw and raw["patients"] != len(rows):
            raise _err(source, "population.patients", raw["patients"], f"{len(rows)} (the number of case rows)")
        pop["patients"] = len(rows)
    else:
        if "cases" in raw:
            raise _err(source, "population.cases", "…", "absent unless sampling = 'table'")
        if pop["sampling"] == "grid":
            from .population import grid_size

            n = grid_size(pop)
            if "patients" in raw and raw["patients"] != n:
                raise _err(source, "population.patients", raw["patients"], f"{n} (the grid size) or absent")
            pop["patients"] = n
        if "patients" not in pop:
            raise _err(source, "population.patients", None, "an integer in [1, 10**8]", hint="missing key")
        _num(source, "population.patients", pop["patients"], 1, 10**8, "an integer in [1, 10**8]", integer=True)
    return pop


def builtin_spec_path(name: str) -> Path:
    """Path of a built-in spec (``models/trials/NAME.toml``, shipped as ``skinoptics.models/trials``)."""
    p = resources.files("skinoptics.models").joinpath("trials", f"{name}.toml")
    return Path(str(p))


def list_specs() -> list[str]:
    """Names of the built-in trial specs."""
    d = resources.files("skinoptics.models").joinpath("trials")
    return sorted(e.name[:-5] for e in d.iterdir() if e.name.endswith(".toml"))


def load_spec(name_or_path) -> TrialSpec:
    """Read and validate a spec: a built-in name (``demo``, ``vct-derma-sweep``) or a ``.toml`` path.

    Raises
    ------
    SpecError
        Naming the file and the dotted key, the value and what is allowed.
    """
    s = str(name_or_path)
    p = Path(s)
    if not s.endswith(".toml") and not p.exists():
        if s not in list_specs():
            raise SkinOpticsError(f"{s}: not a built-in trial spec ({', '.join(list_specs())}) nor a .toml file")
        p = builtin_spec_path(s)
    if not p.is_file():
        raise SkinOpticsError(f"{p}: trial spec file not found")
    text = p.read_text(encoding="utf-8")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SkinOpticsError(f"{p}: not valid TOML: {exc}") from exc
    return spec_from_dict(raw, str(p), text=text, base_dir=p.parent)
