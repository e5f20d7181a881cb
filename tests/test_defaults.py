"""Issue 22: one default solver and one default colour correction, and every entry point uses them.

The drift tests walk the whole package (every public function, class and dataclass field of every module) and
the whole CLI (every sub-command's argparse defaults) instead of a hand-kept list, so a new entry point with its
own default fails here too.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest
import torch

import skinoptics
from skinoptics import defaults, solvers

ROOT = Path(__file__).resolve().parents[1]
#: Parameters that name a 1-D solver.
SOLVER_PARAMETERS = ("method", "solver")
#: Entry points whose solver default is deliberately not the image default, with the reason.
NOT_IMAGE_SOLVER = {
    # the radial profile exists for one solver only (``SOLVERS[...].radial_profile``)
    "skinoptics.solvers.radial_profile": "diffusion",
    "skinoptics.solvers.diffusion.diffusion_radial_profile": None,
}


def _modules():
    for info in pkgutil.walk_packages(skinoptics.__path__, "skinoptics."):
        yield importlib.import_module(info.name)


def _public_callables():
    """``(qualified name, callable)`` of every public function and class defined in the package."""
    seen = set()
    for mod in _modules():
        for name, obj in vars(mod).items():
            if name.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            if not getattr(obj, "__module__", "").startswith("skinoptics") or id(obj) in seen:
                continue
            seen.add(id(obj))
            yield f"{obj.__module__}.{obj.__qualname__}", obj
            if inspect.isclass(obj):
                for mname, meth in vars(obj).items():
                    if inspect.isfunction(meth) and (not mname.startswith("_") or mname == "__init__"):
                        yield f"{obj.__module__}.{obj.__qualname__}.{mname}", meth


def _defaults(obj) -> dict:
    """Parameter name → default of a function, or of a class's ``__init__`` (dataclass fields included)."""
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return {}
    return {k: p.default for k, p in sig.parameters.items() if p.default is not inspect.Parameter.empty}


def test_the_default_solver_is_a_registered_image_solver():
    assert defaults.DEFAULT_IMAGE_SOLVER in solvers.image_solvers()
    assert solvers.DEFAULT_IMAGE_SOLVER == defaults.DEFAULT_IMAGE_SOLVER
    assert isinstance(defaults.DEFAULT_COLOUR_CORRECTION, bool)


def test_every_entry_point_defaults_to_the_default_solver():
    checked, drifted = [], []
    for qual, obj in _public_callables():
        for name, value in _defaults(obj).items():
            if name not in SOLVER_PARAMETERS or not (isinstance(value, str) and value in solvers.SOLVERS):
                continue
            checked.append(qual)
            if qual in NOT_IMAGE_SOLVER:
                continue
            if value != defaults.DEFAULT_IMAGE_SOLVER:
                drifted.append(f"{qual}({name}={value!r})")
    assert not drifted, f"entry points off the default {defaults.DEFAULT_IMAGE_SOLVER!r}: {drifted}"
    # the walk found the entry points the issue names (so it cannot pass by finding nothing)
    for must in (
        "skinoptics.solvers.reflectance",
        "skinoptics.imaging.dermatoscope.Dermatoscope",
        "skinoptics.imaging.scene.reflectance_image",
        "skinoptics.inversion.core.fit_spectra",
        "skinoptics.inversion.core.fit_image",
        "skinoptics.inversion.forward.ForwardModel",
        "skinoptics.experiments.lesion_image.render_lesion_image",
        "skinoptics.experiments.gallery.render_lesion_type",
    ):
        assert must in checked, must


def test_every_entry_point_defaults_to_the_default_colour_correction():
    checked, drifted = [], []
    for qual, obj in _public_callables():
        value = _defaults(obj).get("colour_correction", inspect.Parameter.empty)
        if value is inspect.Parameter.empty:
            continue
        checked.append(qual)
        # None: resolved by default_colour_correction (the constant wherever a correction applies)
        if value is not None and value != defaults.DEFAULT_COLOUR_CORRECTION:
            drifted.append(f"{qual}(colour_correction={value!r})")
    assert not drifted, drifted
    assert "skinoptics.imaging.camera.camera.Camera" in checked


def test_camera_default_colour_correction_follows_the_constant():
    from skinoptics.imaging import Camera, default_colour_correction

    wl = torch.linspace(400, 700, 31, dtype=torch.float64)
    cam = Camera(wl)
    assert (cam.colour_correction_matrix is not None) == defaults.DEFAULT_COLOUR_CORRECTION
    # the same camera built with the constant spelled out is the same camera
    explicit = Camera(wl, colour_correction=defaults.DEFAULT_COLOUR_CORRECTION)
    torch.testing.assert_close(cam.kernel, explicit.kernel, rtol=0, atol=0)
    # a CIE observer already gives sRGB: no correction, and no error for the default
    assert Camera(wl, sensitivities="cie1931").colour_correction_matrix is None
    assert default_colour_correction("cie1931") is False
    assert default_colour_correction("Nikon 5100 (NPL)", white_balance=False) is False


def _subparsers(parser: argparse.ArgumentParser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _subparsers(sub, path + (name,))


def test_every_cli_command_defaults_to_the_default_solver_and_colour_correction():
    from skinoptics.cli import build_parser

    solver_flags, drifted = [], []
    for path, parser in _subparsers(build_parser()):
        for action in parser._actions:
            flags = set(action.option_strings)
            if flags & {"--solver", "--method"} and action.default in solvers.SOLVERS:
                solver_flags.append(" ".join(path))
                if action.default != defaults.DEFAULT_IMAGE_SOLVER:
                    drifted.append(f"skinoptics {' '.join(path)} {action.option_strings[0]}={action.default}")
            if "--no-colour-correction" in flags and (not action.default) != defaults.DEFAULT_COLOUR_CORRECTION:
                drifted.append(f"skinoptics {' '.join(path)} --no-colour-correction default {action.default}")
    assert not drifted, drifted
    for cmd in ("render", "fit", "sweep"):
        assert cmd in solver_flags, cmd


def test_trial_spec_and_bench_defaults_follow_the_constants():
    from skinoptics.experiments.bench import speed
    from skinoptics.experiments.mc_cases import FAST_PATH
    from skinoptics.trials import spec

    assert spec.IMAGING_DEFAULTS["method"] == defaults.DEFAULT_IMAGE_SOLVER
    assert spec.DEVICE_DEFAULTS["colour_correction"] == defaults.DEFAULT_COLOUR_CORRECTION
    assert FAST_PATH[0] == defaults.DEFAULT_IMAGE_SOLVER
    for name, task, *_ in speed._plan(quick=True, baseline=None):
        if task["kind"] in ("column", "patient"):
            assert task["method"] == defaults.DEFAULT_IMAGE_SOLVER, name


def test_shipped_trial_specs_and_calibration_use_the_default_solver():
    """The shipped trial specs spell the solver out; they must spell the default."""
    for toml in sorted((ROOT / "models" / "trials").glob("*.toml")):
        for m in re.findall(r'^method\s*=\s*"([^"]+)"', toml.read_text(), flags=re.M):
            assert m == defaults.DEFAULT_IMAGE_SOLVER, f"{toml.name}: method = {m!r}"
    text = (ROOT / "fitting" / "issa_calibration.py").read_text()
    assert "METHOD = DEFAULT_IMAGE_SOLVER" in text


README_EXAMPLE_START = "scope = Dermatoscope.from_device("


def _readme_first_example() -> str:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    block = next((b for b in blocks if README_EXAMPLE_START in b), None)
    if block is None:
        pytest.fail(f"the README's render example (a python block with {README_EXAMPLE_START!r}) is gone")
    return block


def test_readme_python_example_renders_what_the_cli_renders(tmp_path):
    """Issue 22: the README's Python example gave Lab (59.4, 6.2, 9.3) and ``skinoptics render`` (59.1, 12.0, 14.4)
    for the same skin (``km`` against ``km-calibrated``, no colour correction against colour correction). The CLI
    runs with only the scene options the example sets; everything else is each side's default."""
    import numpy as np

    from skinoptics.cli import main
    from skinoptics.imaging import srgb_encode

    ns: dict = {}
    exec(compile(_readme_first_example(), "README.md", "exec"), ns)  # noqa: S102
    cam = ns["cam"]
    h, w = cam.geometry.image_size
    out = tmp_path / "lesion.png"
    # the example is the clean physics image: the CLI's micro-structure, polariser depth model and device look off
    argv = ["render", "-o", str(out), "--linear", str(tmp_path / "lin.npy"), "--phantom", "skin-caucasian", "--clean"]
    argv += ["--lesion", "junctional-nevus-dense", "--seed", "1", "--radius-mm", "1.5", "--size", str(h), str(w)]
    argv += ["--fov-mm", f"{cam.geometry.field_of_view_mm:g}"]
    assert main(argv) == 0
    cli = srgb_encode(torch.as_tensor(np.load(tmp_path / "lin.npy")).clamp(0, 1))
    readme = ns["image"]
    assert readme.shape == cli.shape
    torch.testing.assert_close(readme.to(cli.dtype), cli, rtol=0, atol=1e-5)
