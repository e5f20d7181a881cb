"""One way to render: ``Dermatoscope.from_device`` builds every camera and dermatoscope of the package (issue 24)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.imaging import Camera, CameraGeometry, ContactPlate, Dermatoscope, disk_mask
from skinoptics.imaging.dermatoscope import camera_from_device, device_table
from skinoptics.tissue import load_phantom

PACKAGE = Path(__file__).resolve().parents[1] / "skinoptics"
FACTORY = PACKAGE / "imaging" / "dermatoscope.py"

#: A trial spec's device table (every key of ``trials.spec.DEVICE_DEFAULTS``), with a plate, noise and blur.
DEVICE = dict(
    name="plate-noisy",
    illuminant="D65",
    camera="Nikon 5100 (NPL)",
    colour_correction=True,
    polarised=False,
    contact_plate={"plate_index": 1.5, "fluid_index": 1.4},
    blur_sigma_mm=0.05,
    exposure=0.9,
    response="gamma",
    gamma=2.0,
    noise={"full_well_electrons": 5000.0, "read_noise_electrons": 3.0},
    extinction_ratio=0.01,
)


def _constructions(path: Path) -> list[tuple[str, str, int]]:
    """(called name, enclosing function, line) of every ``Camera(...)`` / ``Dermatoscope(...)`` call in a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []

    def visit(node, func):
        for child in ast.iter_child_nodes(node):
            f = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else func
            if isinstance(child, ast.Call):
                name = getattr(child.func, "id", getattr(child.func, "attr", None))
                if name in ("Camera", "Dermatoscope"):
                    out.append((name, func, child.lineno))
            visit(child, f)

    visit(tree, "<module>")
    return out


def test_one_camera_and_dermatoscope_recipe_in_the_package():
    """Only the factory constructs a Camera; nothing calls ``Dermatoscope(...)`` (``from_device`` builds it)."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        for name, func, line in _constructions(path):
            found.setdefault(name, []).append(f"{path.relative_to(PACKAGE.parent)}:{line} in {func}")
    assert found.get("Dermatoscope", []) == [], "a second Dermatoscope recipe: use Dermatoscope.from_device"
    cams = found.get("Camera", [])
    assert (
        len(cams) == 1 and cams[0].startswith("skinoptics/imaging/dermatoscope.py") and "camera_from_device" in cams[0]
    ), f"a second Camera recipe (use camera_from_device / Dermatoscope.from_device): {cams}"


def test_from_device_matches_the_hand_built_recipe():
    """The factory builds what the trial cases built by hand (same camera kernel, optics and image)."""
    wl = torch.linspace(420.0, 680.0, 6, dtype=torch.float64)
    geo = CameraGeometry(3.0, (12, 12), 6.0)
    scope = Dermatoscope.from_device(DEVICE, wavelengths="420:680:6", geometry=geo, method="km", lateral=True)
    cam = Camera(
        wl,
        illuminant="D65",
        sensitivities="Nikon 5100 (NPL)",
        response="gamma",
        gamma=2.0,
        exposure=0.9,
        blur_sigma_mm=0.05,
        colour_correction=True,
        geometry=geo,
        noise=True,
        full_well_electrons=5000.0,
        read_noise_electrons=3.0,
    )
    torch.testing.assert_close(scope.camera.wavelengths, wl, rtol=0, atol=0)
    torch.testing.assert_close(scope.camera.kernel, cam.kernel, rtol=0, atol=0)
    assert scope.contact_plate == ContactPlate(plate_index=1.5, fluid_index=1.4)
    assert (scope.polarised, scope.extinction_ratio, scope.method) == (False, 0.01, "km")
    model = load_phantom("vct-derma-model2")
    mask = disk_mask((12, 12), geo.pixel_pitch_mm, 0.8)[:, 0]
    by_hand = Dermatoscope(
        cam, method="km", polarised=False, contact_plate=ContactPlate(1.5, 1.4), extinction_ratio=0.01
    )
    a = scope.render(model, {"lesion_mask": mask}, lesion_depth_mm=0.1, generator=torch.Generator().manual_seed(3))
    b = by_hand.render(model, {"lesion_mask": mask}, lesion_depth_mm=0.1, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(a.image, b.image, rtol=0, atol=0)


def test_device_sources_and_errors(tmp_path):
    toml = tmp_path / "dev.toml"
    toml.write_text('[device]\nilluminant = "D65"\ncamera = "cie1931"\nresponse = "linear"\n')
    assert device_table(toml.as_posix()) == {"illuminant": "D65", "camera": "cie1931", "response": "linear"}
    assert device_table('{"exposure": 0.5}') == {"exposure": 0.5}
    with pytest.raises(ValidationError) as e:
        device_table({"exposur": 0.5})
    assert e.value.field == "exposur" and "exposure" in e.value.allowed
    with pytest.raises(ValidationError) as e:
        Dermatoscope.from_device({}, wavelengths="u3", methd="km")
    assert e.value.field == "methd"
    with pytest.raises(ValidationError) as e:
        camera_from_device({}, wavelengths="400:700")
    assert e.value.field == "wavelengths"


def test_camera_matched_grid_sets_the_projected_quadrature():
    cam = camera_from_device({"illuminant": "D65"}, wavelengths="camera:5")
    assert cam.quadrature == "projected" and cam.wavelengths.numel() == 5
    explicit = camera_from_device({"illuminant": "D65", "quadrature": "trapezoid"}, wavelengths="camera:5")
    assert explicit.quadrature == "trapezoid"


def test_with_options_keeps_the_camera():
    scope = Dermatoscope.from_device({}, wavelengths="u3", geometry={"field_of_view_mm": 2.0, "pixels": 4})
    other = scope.with_options(method="diffusion", lateral=False)
    assert other.camera is scope.camera and (other.method, other.lateral) == ("diffusion", False)
    assert scope.camera.geometry.image_size == (4, 4)
    with pytest.raises(ValidationError):
        scope.with_options(camera=None)
