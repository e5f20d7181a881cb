"""CIEDE2000 (torch) against Sharma, Wu & Dalal (2005) Table 1 and against colour-science; CIELAB helper."""

from pathlib import Path

import colour
import numpy as np
import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError
from skinoptics.imaging.colour import delta_e2000, safe_sqrt, srgb_to_lab

DATA = Path(__file__).parent / "data" / "camera_ciede2000_sharma2005.txt"


@pytest.fixture(scope="module")
def sharma():
    return np.loadtxt(DATA)


def test_sharma_table_34_pairs(sharma):
    assert sharma.shape == (34, 7)
    t = torch.tensor(sharma, dtype=torch.float64)
    de = delta_e2000(t[:, :3], t[:, 3:6], dim=-1).numpy()
    # The table gives dE00 to 4 decimals: agreement to rounding (5e-5).
    np.testing.assert_allclose(de, sharma[:, 6], rtol=0, atol=5.0001e-5)


def test_sharma_table_symmetric(sharma):
    t = torch.tensor(sharma, dtype=torch.float64)
    np.testing.assert_allclose(delta_e2000(t[:, 3:6], t[:, :3], dim=-1).numpy(), sharma[:, 6], atol=5.0001e-5)


def test_against_colour_science_random_pairs():
    rng = np.random.default_rng(1)
    lab1 = np.column_stack([rng.uniform(0, 100, 2000), rng.uniform(-100, 100, 2000), rng.uniform(-100, 100, 2000)])
    lab2 = lab1 + rng.normal(0, 8, lab1.shape)
    ref = colour.delta_E(lab1, lab2, method="CIE 2000")
    ours = delta_e2000(torch.tensor(lab1), torch.tensor(lab2), dim=-1).numpy()
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-10)


def test_image_layout_and_float32():
    rng = np.random.default_rng(2)
    lab1 = torch.tensor(
        np.stack([rng.uniform(10, 90, (2, 4, 5)), rng.normal(0, 30, (2, 4, 5)), rng.normal(0, 30, (2, 4, 5))], axis=1)
    )
    lab2 = lab1 + torch.tensor(rng.normal(0, 3, lab1.shape))
    d64 = delta_e2000(lab1, lab2)
    assert d64.shape == (2, 4, 5)
    d32 = delta_e2000(lab1.float(), lab2.float())
    assert d32.dtype == torch.float32
    torch.testing.assert_close(d32.double(), d64, rtol=1e-4, atol=1e-4)


def test_zero_for_identical_and_finite_gradients_at_degenerate_points():
    lab = torch.tensor([[50.0, 0.0, 0.0], [50.0, 10.0, -5.0], [0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    d = delta_e2000(lab, lab.detach().clone(), dim=-1)
    assert torch.all(d == 0)
    d.sum().backward()
    assert torch.isfinite(lab.grad).all()
    # neutral vs chromatic: atan2(0, 0) and sqrt(C1'C2' = 0) branches
    a = torch.tensor([[50.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    b = torch.tensor([[55.0, 3.0, 4.0]], dtype=torch.float64, requires_grad=True)
    delta_e2000(a, b, dim=-1).sum().backward()
    assert torch.isfinite(a.grad).all() and torch.isfinite(b.grad).all()


def test_gradcheck_interior():
    lab1 = torch.tensor([[60.0, 20.0, -10.0], [40.0, -15.0, 30.0]], dtype=torch.float64, requires_grad=True)
    lab2 = torch.tensor([[62.0, 18.0, -6.0], [43.0, -10.0, 27.0]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, y: delta_e2000(x, y, dim=-1), (lab1, lab2))


def test_raise_exception():
    with pytest.raises(ShapeError):
        delta_e2000(torch.zeros(4, 2), torch.zeros(4, 2), dim=-1)
    with pytest.raises(TypeError):
        delta_e2000(np.zeros((4, 3)), torch.zeros(4, 3), dim=-1)
    with pytest.raises(ShapeError):
        srgb_to_lab(torch.zeros(1, 4, 2, 2))
    with pytest.raises(ValidationError):
        srgb_to_lab(torch.full((1, 3, 2, 2), 1.5))
    with pytest.raises(ValidationError):
        srgb_to_lab(torch.full((1, 3, 2, 2), float("nan")))


def test_srgb_to_lab_against_colour():
    rng = np.random.default_rng(3)
    rgb = rng.uniform(0.05, 0.95, (1, 3, 3, 4))
    lab = srgb_to_lab(torch.tensor(rgb)).numpy()
    # colour-science: sRGB → XYZ (D65) → Lab with the D65 white of the sRGB space
    ref = colour.XYZ_to_Lab(
        colour.sRGB_to_XYZ(rgb[0].transpose(1, 2, 0)), illuminant=colour.RGB_COLOURSPACES["sRGB"].whitepoint
    )
    # kornia uses a 4-decimal sRGB matrix, the white (0.95047, 1, 1.08883) and the rounded 7.787 slope of the
    # CIELAB toe, colour-science the exact constants: measured max difference 0.017 L*a*b* units.
    np.testing.assert_allclose(lab[0].transpose(1, 2, 0), ref, atol=0.02)


def test_safe_sqrt_zero_gradient():
    x = torch.tensor([0.0, -1.0, 4.0], dtype=torch.float64, requires_grad=True)
    y = safe_sqrt(x)
    y.sum().backward()
    assert y.tolist() == [0.0, 0.0, 2.0]
    assert x.grad.tolist() == [0.0, 0.0, 0.25]


def test_numpy_twins_against_the_torch_path_and_sharma(sharma):
    # numpy (colour-science) sRGB → CIELAB against the torch path (kornia): two independent implementations
    from skinoptics.imaging.colour import delta_e2000_array, linear_srgb_to_lab_array, srgb_to_lab_array

    rgb = np.random.default_rng(3).uniform(0, 1, (1, 3, 4, 5))
    lab_np = srgb_to_lab_array(rgb[0].transpose(1, 2, 0))
    lab_t = srgb_to_lab(torch.tensor(rgb)).numpy()[0].transpose(1, 2, 0)
    np.testing.assert_allclose(lab_np, lab_t, atol=0.05)
    # linear sRGB: white → L* 100, a* = b* = 0; negatives clipped to black
    np.testing.assert_allclose(linear_srgb_to_lab_array([1.0, 1.0, 1.0]), [100.0, 0.0, 0.0], atol=0.02)
    np.testing.assert_allclose(linear_srgb_to_lab_array([-0.1, 0.0, 0.0]), [0.0, 0.0, 0.0], atol=1e-9)
    # ΔE00 on Sharma's published pairs
    np.testing.assert_allclose(delta_e2000_array(sharma[:, :3], sharma[:, 3:6]), sharma[:, 6], rtol=0, atol=5.0001e-5)


def test_relative_luminance_rec709():
    from skinoptics.imaging.colour import relative_luminance

    # ITU-R BT.709 luminance of the primaries and of white (Y of white = 1)
    np.testing.assert_allclose(relative_luminance(np.eye(3)), [0.2126, 0.7152, 0.0722])
    assert relative_luminance([1.0, 1.0, 1.0]) == pytest.approx(1.0, abs=1e-12)
