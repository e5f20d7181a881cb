"""Design specs: a TOML file (``models/designs/*.toml``) → a validated, plain-data :class:`DesignSpec`.

A design spec is data only, in the style of the trial specs (:mod:`skinoptics.trials.spec`): every choice is a
string from a fixed vocabulary, every error (:class:`~skinoptics.trials.spec.SpecError`) names the file, the dotted
key, the value and what is allowed, and is raised before anything runs or is written.

Schema (see ``models/designs/demo.toml``)::

    [design]       name, description, seed (int ≥ 0), trial (a trial spec: built-in name or .toml path relative to
                   the design spec; it gives the population, imaging, ground truth and the stock devices),
                   start (the stock device the design starts from and inherits blur, noise, polariser from)
    [population]   train_patients, test_patients (ints ≥ 1): patients drawn from the trial's population with two
                   seeds derived from the design seed (the held-out patients and noise seeds are never seen by the
                   optimiser)
    [variables]    illumination ("mix" | "free-leds"), basis (LED names of :func:`~skinoptics.design.basis.basis_names`,
                   mix only), leds (free-leds: number), fwhm_nm (free-leds: width [nm]), colour_correction,
                   exposure, extinction_ratio (booleans: optimise them or keep the start device's), sensors (camera
                   names enumerated; default the start device's)
    [objective]    weights ≥ 0 of de00_lesion, de00_skin, contrast (subtracted), crb (mean relative CRB of melanin,
                   blood, SO2 and lesion melanin); ``metric`` the one column the held-out trial ranks by
    [constraints]  power (total optical power relative to the start device's LED, > 0), max_leds (int ≥ 1: LEDs
                   of the mix kept after pruning), exposure [lo, hi], extinction_ratio [lo, hi]
    [optimiser]    iterations, lr, prune_at (fraction of the iterations after which the mix is pruned to
                   max_leds), checkpoint_every
    [outputs]      bootstrap (resamples), report (sub-folder of the run folder)
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from ..errors import SkinOpticsError
from ..trials.spec import SpecError, TrialSpec, load_spec
from ..trials.spec_checks import list_model_specs, read_spec_file
from .basis import basis_names

__all__ = ["DesignSpec", "load_design", "design_from_dict", "list_designs", "ILLUMINATIONS", "OBJECTIVES"]

ILLUMINATIONS = ("mix", "free-leds")
OBJECTIVES = ("de00_lesion", "de00_skin", "contrast", "crb")
_SECTIONS = {
    "design": dict(name=None, description="", seed=None, trial="demo", start=None),
    "population": dict(train_patients=32, test_patients=60),
    "variables": dict(
        illumination="mix",
        basis=None,
        leds=3,
        fwhm_nm=20.0,
        colour_correction=True,
        exposure=True,
        extinction_ratio=True,
        sensors=None,
    ),
    "objective": dict(de00_lesion=1.0, de00_skin=0.5, contrast=0.0, crb=0.0, metric="de00_lesion"),
    "constraints": dict(power=1.0, max_leds=4, exposure=[0.5, 1.2], extinction_ratio=[1e-4, 1e-2]),
    "optimiser": dict(iterations=120, lr=0.05, prune_at=0.5, checkpoint_every=20),
    "outputs": dict(bootstrap=1000, report="report"),
}


@dataclass(frozen=True)
class DesignSpec:
    """A validated design spec.

    Attributes
    ----------
    data : dict
        Every section with its defaults filled in (plain JSON-able data).
    trial : TrialSpec
        The trial spec it builds on (population, imaging, ground truth, stock devices).
    source : str
        File the spec came from.
    hash : str
        SHA-256 of the canonical JSON of ``data`` and the trial spec's hash (a checkpoint is only resumed under the
        same hash).
    """

    data: dict
    trial: TrialSpec
    source: str = "<dict>"
    hash: str = ""

    @property
    def name(self) -> str:
        return self.data["design"]["name"]

    @property
    def start_device(self) -> dict:
        return next(d for d in self.trial.devices if d["name"] == self.data["design"]["start"])


def _err(source, key, value, allowed, hint=None):
    return SpecError(key, value, allowed, source=source, hint=hint)


def _section(raw, name, source):
    sec = raw.get(name, {})
    if not isinstance(sec, dict):
        raise _err(source, name, sec, "a TOML table")
    defaults = _SECTIONS[name]
    unknown = sorted(set(sec) - set(defaults))
    if unknown:
        raise _err(source, f"{name}.{unknown[0]}", sec[unknown[0]], "one of " + ", ".join(defaults), "unknown key")
    return dict(defaults, **sec)


def _number(source, key, v, lo, hi, allowed, *, integer=False, lo_open=False):
    ok = not isinstance(v, bool) and isinstance(v, int if integer else (int, float))
    if ok and math.isfinite(v):
        ok = (v > lo if lo_open else v >= lo) and (hi is None or v <= hi)
    else:
        ok = False
    if not ok:
        raise _err(source, key, v, allowed)
    return v if integer else float(v)


def _flag(source, key, v):
    if not isinstance(v, bool):
        raise _err(source, key, v, "true or false")
    return v


def _interval(source, key, v, lo, hi, allowed):
    if not (isinstance(v, list) and len(v) == 2):
        raise _err(source, key, v, f"[lo, hi] in {allowed}")
    a, b = (_number(source, key, x, lo, hi, allowed, lo_open=True) for x in v)
    if a > b:
        raise _err(source, key, v, "lo ≤ hi", "impossible range")
    return [a, b]


def _names(source, key, v, options, what):
    if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
        raise _err(source, key, v, f"a non-empty list of {what}")
    for i, x in enumerate(v):
        if x not in options:
            raise _err(source, f"{key}[{i}]", x, f"one of {', '.join(options)}")
    if len(set(v)) != len(v):
        raise _err(source, key, v, "names without repeats")
    return list(v)


def _trial(source, key, name, base_dir: Path) -> TrialSpec:
    if not isinstance(name, str) or not name:
        raise _err(source, key, name, "a built-in trial spec name or a .toml path")
    p = Path(name)
    target = str(p if p.is_absolute() or not name.endswith(".toml") else (base_dir / p).resolve())
    try:
        return _load_trial(target, Path(target).stat().st_mtime_ns if Path(target).is_file() else 0)
    except SkinOpticsError as exc:
        raise _err(source, key, name, "a valid trial spec", hint=str(exc)[:300]) from exc


@lru_cache(maxsize=8)
def _load_trial(target: str, mtime_ns: int) -> TrialSpec:
    """:func:`load_spec`, cached per file version (validating a trial spec builds its cameras)."""
    return load_spec(target)


def _sensors(source, key, v, trial: TrialSpec, start: dict):
    import torch

    from ..imaging.dermatoscope import camera_from_device

    if v is None:
        return [start["camera"]]
    if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
        raise _err(source, key, v, "a non-empty list of colour-science camera names")
    lo, hi, n = trial.data["imaging"]["wavelengths_nm"]
    grid = torch.linspace(lo, hi, n, dtype=torch.float64)
    for i, name in enumerate(v):
        if name.lower().startswith("cie"):
            raise _err(source, f"{key}[{i}]", name, "a camera's sensitivities (not a CIE observer)")
        try:
            camera_from_device({"illuminant": start["illuminant"], "camera": name}, wavelengths=grid)
        except (SkinOpticsError, KeyError, ValueError) as exc:
            raise _err(source, f"{key}[{i}]", name, "a colour.MSDS_CAMERA_SENSITIVITIES name", str(exc)[:200]) from exc
    return list(v)


def design_from_dict(raw: dict, source: str = "<dict>", *, base_dir: Path | None = None) -> DesignSpec:
    """Validate a parsed design spec and fill in the defaults (see the module docstring for the schema)."""
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    if not isinstance(raw, dict):
        raise _err(source, "", raw, "a TOML document")
    unknown = sorted(set(raw) - set(_SECTIONS))
    if unknown:
        raise _err(source, unknown[0], "…", "a section: " + ", ".join(_SECTIONS), "unknown section")
    d = {name: _section(raw, name, source) for name in _SECTIONS}
    des = d["design"]
    if not isinstance(des["name"], str) or not des["name"] or "/" in des["name"]:
        raise _err(source, "design.name", des["name"], "a non-empty name without '/'")
    if des["seed"] is None:
        raise _err(source, "design.seed", None, "an integer in [0, 2**63)", "missing key")
    _number(source, "design.seed", des["seed"], 0, 2**63 - 1, "an integer in [0, 2**63)", integer=True)
    trial = _trial(source, "design.trial", des["trial"], base_dir)
    stock = [dev["name"] for dev in trial.devices]
    if des["start"] is None:
        des["start"] = stock[0]
    if des["start"] not in stock:
        raise _err(source, "design.start", des["start"], "a device of the trial: " + ", ".join(stock))
    start = next(dev for dev in trial.devices if dev["name"] == des["start"])
    if not start["polarised"] or start["contact_plate"]:
        raise _err(source, "design.start", des["start"], "a cross-polarised device without a contact plate")

    pop = d["population"]
    for k in ("train_patients", "test_patients"):
        _number(source, f"population.{k}", pop[k], 1, 100_000, "an integer in [1, 100000]", integer=True)

    var = d["variables"]
    if var["illumination"] not in ILLUMINATIONS:
        raise _err(source, "variables.illumination", var["illumination"], "one of " + ", ".join(ILLUMINATIONS))
    for k in ("colour_correction", "exposure", "extinction_ratio"):
        _flag(source, f"variables.{k}", var[k])
    if var["illumination"] == "mix":
        if var["basis"] is None:
            raise _err(source, "variables.basis", None, "a list of LED names for illumination 'mix'", "missing key")
        var["basis"] = _names(source, "variables.basis", var["basis"], basis_names(), "LED names")
    elif var["basis"] is not None:
        raise _err(source, "variables.basis", var["basis"], "absent for illumination 'free-leds'")
    _number(source, "variables.leds", var["leds"], 1, 64, "an integer in [1, 64]", integer=True)
    _number(source, "variables.fwhm_nm", var["fwhm_nm"], 1.0, 200.0, "[1, 200] nm")
    var["fwhm_nm"] = float(var["fwhm_nm"])
    var["sensors"] = _sensors(source, "variables.sensors", var["sensors"], trial, start)

    obj = d["objective"]
    for k in OBJECTIVES:
        obj[k] = _number(source, f"objective.{k}", obj[k], 0.0, 100.0, "a weight in [0, 100]")
    if not any(obj[k] > 0 for k in OBJECTIVES):
        raise _err(source, "objective", obj, "at least one weight > 0")
    if obj["metric"] not in ("de00_lesion", "de00_skin", "contrast"):
        raise _err(source, "objective.metric", obj["metric"], "one of de00_lesion, de00_skin, contrast")

    con = d["constraints"]
    con["power"] = _number(source, "constraints.power", con["power"], 0.0, 100.0, "(0, 100]", lo_open=True)
    _number(source, "constraints.max_leds", con["max_leds"], 1, 64, "an integer in [1, 64]", integer=True)
    con["exposure"] = _interval(source, "constraints.exposure", con["exposure"], 0.0, 10.0, "(0, 10]")
    con["extinction_ratio"] = _interval(
        source, "constraints.extinction_ratio", con["extinction_ratio"], 0.0, 1.0, "(0, 1]"
    )
    if var["illumination"] == "free-leds" and var["leds"] > con["max_leds"]:
        raise _err(source, "variables.leds", var["leds"], f"≤ constraints.max_leds = {con['max_leds']}")

    opt = d["optimiser"]
    _number(source, "optimiser.iterations", opt["iterations"], 1, 100_000, "an integer in [1, 100000]", integer=True)
    opt["lr"] = _number(source, "optimiser.lr", opt["lr"], 0.0, 10.0, "(0, 10]", lo_open=True)
    opt["prune_at"] = _number(source, "optimiser.prune_at", opt["prune_at"], 0.0, 1.0, "[0, 1]")
    _number(source, "optimiser.checkpoint_every", opt["checkpoint_every"], 1, 100_000, "an integer ≥ 1", integer=True)

    out = d["outputs"]
    _number(source, "outputs.bootstrap", out["bootstrap"], 100, 100_000, "an integer in [100, 100000]", integer=True)
    rep = out["report"]
    if not isinstance(rep, str) or not rep or rep.startswith(("/", "~")) or ".." in Path(rep).parts or ":" in rep:
        raise _err(source, "outputs.report", rep, "a relative folder inside the run folder (no '..')")

    canonical = json.dumps(dict(d, trial_hash=trial.hash), sort_keys=True, separators=(",", ":"))
    return DesignSpec(data=d, trial=trial, source=source, hash=hashlib.sha256(canonical.encode()).hexdigest())


def list_designs() -> list[str]:
    """Names of the built-in design specs (``models/designs/*.toml``)."""
    return list_model_specs("designs")


def load_design(name_or_path) -> DesignSpec:
    """Read and validate a design spec: a built-in name (``demo``) or a ``.toml`` path.

    Raises
    ------
    SpecError
        Naming the file and the dotted key, the value and what is allowed.
    """
    p, _, raw = read_spec_file(name_or_path, "designs", "design spec")
    return design_from_dict(raw, str(p), base_dir=p.parent)
