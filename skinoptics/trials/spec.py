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
    [imaging]        pixels, field_of_view_mm, working_distance_mm, wavelengths_nm = [lo, hi, n] or {camera = N}
                     (N nodes matched to each device's light and camera, projected quadrature), method, lateral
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
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ..defaults import DEFAULT_COLOUR_CORRECTION, DEFAULT_IMAGE_SOLVER
from ..errors import SkinOpticsError
from ..solvers import image_solvers
from .spec_checks import SpecError, check_choice, check_keys, err, flag, list_model_specs, num, read_spec_file, sub_path
from .spec_population import LESION_SHAPES, SAMPLINGS, validate_population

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

DESIGNS = ("paired", "zip")
#: The image solvers of the registry (:func:`skinoptics.solvers.image_solvers`; reading it does not import torch).
IMAGE_METHODS = image_solvers()
RESPONSES = ("srgb", "gamma", "linear")
#: Columns the report can rank devices by (lower is better for ΔE, higher for contrast/agreement).
METRIC_NAMES = ("de00_lesion", "de00_skin", "abcd_agree", "contrast")

#: A device's defaults: the `skinoptics sweep` dermatoscope (white LED, Nikon D5100 + colour correction).
DEVICE_DEFAULTS = dict(
    illuminant="LED-B3",
    camera="Nikon 5100 (NPL)",
    colour_correction=DEFAULT_COLOUR_CORRECTION,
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
    method=DEFAULT_IMAGE_SOLVER,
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


def _switch_table(source, key: str, value, fields: dict):
    """A device option that is ``false`` (off), ``true`` (on with defaults) or a table of some of ``fields``
    (name → (default, lo, hi, lo_open, allowed text)); returns False or the checked table of floats."""
    if value is False:
        return False
    if value is True:
        value = {}
    if not isinstance(value, dict):
        raise err(source, key, value, "false, true or {" + ", ".join(fields) + "}")
    check_keys(value, set(fields), source, key)
    out = {}
    for name, (default, lo, hi, lo_open, allowed) in fields.items():
        v = value.get(name, default)
        num(source, f"{key}.{name}", v, lo, hi, allowed, lo_open=lo_open)
        out[name] = float(v)
    return out


def _device(source, prefix, raw, defaults, fov_mm):
    allowed = set(DEVICE_DEFAULTS) | {"name"}
    check_keys(raw, allowed, source, prefix)
    d = dict(defaults)
    d.update(raw)
    if not isinstance(d.get("name"), str) or not d["name"] or "/" in d["name"]:
        raise err(source, f"{prefix}.name", d.get("name"), "a non-empty name without '/'")
    for k in ("illuminant", "camera"):
        if not isinstance(d[k], str):
            raise err(source, f"{prefix}.{k}", d[k], "a colour-science name (string)")
    for k in ("colour_correction", "polarised"):
        flag(source, f"{prefix}.{k}", d[k])
    num(source, f"{prefix}.blur_sigma_mm", d["blur_sigma_mm"], 0.0, fov_mm / 4, f"[0, {fov_mm / 4:g}] mm")
    num(source, f"{prefix}.exposure", d["exposure"], 0.0, 100.0, "(0, 100]", lo_open=True)
    num(source, f"{prefix}.gamma", d["gamma"], 0.0, 10.0, "(0, 10]", lo_open=True)
    num(source, f"{prefix}.extinction_ratio", d["extinction_ratio"], 0.0, 1.0, "[0, 1]")
    check_choice(source, f"{prefix}.response", d["response"], RESPONSES)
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
        raise err(source, f"{prefix}.colour_correction", True, "false for a CIE observer (already sRGB)")
    for k in ("blur_sigma_mm", "exposure", "gamma", "extinction_ratio"):
        d[k] = float(d[k])
    return d


def _check_camera_names(source, prefix, d, wl):
    """Build the camera once so a bad illuminant/camera name fails at validation, naming the key."""
    from ..imaging.dermatoscope import camera_from_device

    try:
        camera_from_device({k: d[k] for k in ("illuminant", "camera", "colour_correction")}, wavelengths=wl)
    except (SkinOpticsError, KeyError, ValueError) as exc:
        raise err(
            source,
            prefix,
            f"illuminant={d['illuminant']!r}, camera={d['camera']!r}",
            "colour-science illuminant and camera names covering the wavelength grid",
            hint=str(exc)[:200],
        ) from exc


def spec_from_dict(
    raw: dict, source: str = "<dict>", *, text: str | None = None, base_dir: Path | None = None
) -> TrialSpec:
    """Validate a parsed spec and fill in the defaults (see the module docstring for the schema)."""
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    check_keys(raw, {"trial", "population", "imaging", "reference", "devices", "metrics", "outputs"}, source, "")
    for k in ("trial", "population", "devices"):
        if k not in raw:
            raise err(source, k, None, "present", hint="missing section")
    trial = raw["trial"]
    check_keys(trial, {"name", "description", "seed", "design"}, source, "trial")
    trial = dict(dict(description="", design="paired"), **trial)
    if not isinstance(trial.get("name"), str) or not trial["name"]:
        raise err(source, "trial.name", trial.get("name"), "a non-empty string")
    if "seed" not in trial:
        raise err(source, "trial.seed", None, "an integer in [0, 2**63)", hint="missing key")
    num(source, "trial.seed", trial["seed"], 0, 2**63 - 1, "an integer in [0, 2**63)", integer=True)
    check_choice(source, "trial.design", trial["design"], DESIGNS)

    imaging = raw.get("imaging", {})
    check_keys(imaging, set(IMAGING_DEFAULTS), source, "imaging")
    imaging = dict(IMAGING_DEFAULTS, **imaging)
    num(source, "imaging.pixels", imaging["pixels"], 16, 1024, "an integer in [16, 1024]", integer=True)
    num(source, "imaging.field_of_view_mm", imaging["field_of_view_mm"], 0.0, 100.0, "(0, 100] mm", lo_open=True)
    num(
        source, "imaging.working_distance_mm", imaging["working_distance_mm"], 0.0, 1000.0, "(0, 1000] mm", lo_open=True
    )
    wl = imaging["wavelengths_nm"]
    grid_text = "[lo, hi, n] with 360 ≤ lo < hi ≤ 830 nm, 2 ≤ n ≤ 401, or {camera = N} / 'camera:N' (2 ≤ N ≤ 401)"
    if isinstance(wl, (dict, str)):  # a camera-matched (or named) grid of the one grid parser, matched per device
        from ..imaging.camera.grid import parse_wavelength_grid

        try:
            n_wl = parse_wavelength_grid(wl, key="imaging.wavelengths_nm", source=source).nodes.numel()
        except SkinOpticsError as exc:
            raise err(source, "imaging.wavelengths_nm", wl, grid_text, hint=str(exc)[:200]) from exc
        if not 2 <= n_wl <= 401:
            raise err(source, "imaging.wavelengths_nm", wl, grid_text)
    elif (
        not isinstance(wl, list)
        or len(wl) != 3
        or not all(isinstance(x, (int, float)) for x in wl)
        or not isinstance(wl[2], int)
        or not (360 <= wl[0] < wl[1] <= 830)
        or not (2 <= wl[2] <= 401)
    ):
        raise err(source, "imaging.wavelengths_nm", wl, grid_text)
    else:
        imaging["wavelengths_nm"] = [float(wl[0]), float(wl[1]), int(wl[2])]
    check_choice(source, "imaging.method", imaging["method"], IMAGE_METHODS)
    flag(source, "imaging.lateral", imaging["lateral"])
    fov = float(imaging["field_of_view_mm"])
    imaging["field_of_view_mm"] = fov

    ref = _device(source, "reference", dict(raw.get("reference", {}), name="reference"), REFERENCE_DEVICE, fov)
    _check_camera_names(source, "reference", ref, imaging["wavelengths_nm"])
    devs = raw["devices"]
    if not isinstance(devs, list) or not devs:
        raise err(source, "devices", devs, "at least one [[devices]] table")
    devices, names, checked = [], set(), set()
    for i, d in enumerate(devs):
        dev = _device(source, f"devices[{i}]", d, DEVICE_DEFAULTS, fov)
        if dev["name"] in names:
            raise err(source, f"devices[{i}].name", dev["name"], "a unique device name")
        names.add(dev["name"])
        key = (dev["illuminant"], dev["camera"], dev["colour_correction"])
        if key not in checked:
            _check_camera_names(source, f"devices[{i}]", dev, imaging["wavelengths_nm"])
            checked.add(key)
        devices.append(dev)

    pop = validate_population(source, raw["population"], base_dir, fov)
    if trial["design"] == "zip" and pop["patients"] < len(devices):
        raise err(source, "population.patients", pop["patients"], f"≥ {len(devices)} (one per device) for design 'zip'")

    metrics = raw.get("metrics", {})
    check_keys(metrics, set(METRIC_DEFAULTS), source, "metrics")
    metrics = dict(METRIC_DEFAULTS, **metrics)
    for k in ("colour", "abcd", "contrast", "mean_grey", "inversion"):
        flag(source, f"metrics.{k}", metrics[k])
    if metrics["inversion"]:
        raise err(source, "metrics.inversion", True, "false", hint="the inversion-error metric is not implemented yet")
    num(source, "metrics.crop_factor", metrics["crop_factor"], 0.5, 5.0, "[0.5, 5]")
    num(source, "metrics.core_factor", metrics["core_factor"], 0.0, 1.0, "(0, 1]", lo_open=True)
    num(source, "metrics.skin_factor", metrics["skin_factor"], 1.0, 5.0, "[1, 5]")
    check_choice(source, "metrics.metric", metrics["metric"], METRIC_NAMES)
    max_r = max(pop["max_radius_mm"] * metrics["skin_factor"], 0)
    if max_r >= fov / 2 * math.sqrt(2) * 0.98:
        raise err(
            source,
            "population.lesions.*.radius_mm",
            pop["max_radius_mm"],
            f"small enough that skin_factor × radius < {fov / 2 * math.sqrt(2) * 0.98:.3g} mm (skin visible)",
            hint="impossible range",
        )

    outputs = raw.get("outputs", {})
    check_keys(outputs, set(OUTPUT_DEFAULTS), source, "outputs")
    outputs = dict(OUTPUT_DEFAULTS, **outputs)
    check_choice(source, "outputs.images", outputs["images"], ("png", "none"))
    num(source, "outputs.shard_size", outputs["shard_size"], 1, 100_000, "an integer in [1, 100000]", integer=True)
    num(source, "outputs.contact_sheet", outputs["contact_sheet"], 0, 400, "an integer in [0, 400]", integer=True)
    num(source, "outputs.bootstrap", outputs["bootstrap"], 100, 100_000, "an integer in [100, 100000]", integer=True)
    for k in ("parts", "images_dir", "report"):
        outputs[k] = sub_path(source, f"outputs.{k}", outputs[k])
    if len({outputs["parts"], outputs["images_dir"], outputs["report"]}) < 3:
        raise err(source, "outputs", outputs, "distinct parts, images_dir and report folders")

    data = dict(
        trial=trial, population=pop, imaging=imaging, reference=ref, devices=devices, metrics=metrics, outputs=outputs
    )
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"))
    h = hashlib.sha256(canonical.encode()).hexdigest()
    return TrialSpec(data=data, source=source, text=text if text is not None else canonical, hash=h)


def builtin_spec_path(name: str) -> Path:
    """Path of a built-in spec (``models/trials/NAME.toml``, shipped as ``skinoptics.models/trials``)."""
    p = resources.files("skinoptics.models").joinpath("trials", f"{name}.toml")
    return Path(str(p))


def list_specs() -> list[str]:
    """Names of the built-in trial specs."""
    return list_model_specs("trials")


def load_spec(name_or_path) -> TrialSpec:
    """Read and validate a spec: a built-in name (``demo``, ``vct-derma-sweep``) or a ``.toml`` path.

    Raises
    ------
    SpecError
        Naming the file and the dotted key, the value and what is allowed.
    """
    p, text, raw = read_spec_file(name_or_path, "trials", "trial spec")
    return spec_from_dict(raw, str(p), text=text, base_dir=p.parent)
