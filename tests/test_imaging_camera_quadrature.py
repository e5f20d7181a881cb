"""Camera-matched ("projected") spectral quadrature and camera-matched wavelength nodes."""

import colour
import numpy as np
import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.imaging import Camera, camera_matched_wavelengths

pytestmark = pytest.mark.filterwarnings("ignore::colour.utilities.ColourRuntimeWarning")

FINE = torch.arange(400.0, 701.0, 1.0, dtype=torch.float64)


def _img(values):
    return values[None, :, None, None]


def test_projected_on_the_fine_grid_is_the_trapezoid_camera():
    a = Camera(FINE, response="linear", colour_correction=True)
    b = Camera(FINE, response="linear", colour_correction=True, quadrature="projected")
    torch.testing.assert_close(b.kernel * b.gains[:, None], a.kernel * a.gains[:, None], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("nodes", [[400.0, 520.0, 610.0, 700.0], [400.0, 700.0], [400.0, 433.3, 455.5, 700.0]])
def test_projected_is_exact_for_piecewise_linear_reflectance(nodes):
    """A reflectance linear between the nodes: 1 nm trapezoid camera of the interpolated spectrum = projected camera
    on the nodes. The fine reference is built independently with numpy interpolation."""
    nodes_t = torch.tensor(nodes, dtype=torch.float64)
    r_nodes = torch.linspace(0.2, 0.7, len(nodes), dtype=torch.float64) ** 2
    fine = torch.as_tensor(np.unique(np.concatenate([FINE.numpy(), nodes])))
    r_fine = torch.as_tensor(np.interp(fine.numpy(), nodes, r_nodes.numpy()))
    ref = Camera(fine, response="linear", colour_correction=True).linear(_img(r_fine))
    got = Camera(
        nodes_t, response="linear", colour_correction=True, quadrature="projected", spectral_range_nm=(400, 700)
    ).linear(_img(r_nodes))
    torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-12)


def test_projected_holds_the_reflectance_constant_beyond_the_outer_nodes():
    nodes = torch.tensor([500.0, 600.0], dtype=torch.float64)
    r = torch.tensor([0.3, 0.6], dtype=torch.float64)
    fine = FINE
    r_fine = torch.as_tensor(np.interp(fine.numpy(), nodes.numpy(), r.numpy()))  # np.interp holds the end values
    ref = Camera(fine, response="linear").linear(_img(r_fine))
    got = Camera(nodes, response="linear", quadrature="projected", spectral_range_nm=(400, 700)).linear(_img(r))
    torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-12)


def test_camera_matched_nodes_split_the_signal_evenly():
    n = 5
    nodes = camera_matched_wavelengths(n).numpy()
    assert np.all(np.diff(nodes) > 0) and nodes[0] > 400 and nodes[-1] < 700
    # independent check on a 0.1 nm grid straight from colour-science's tables
    wl = np.arange(400.0, 700.05, 0.1)
    E = np.asarray(colour.SDS_ILLUMINANTS["LED-B3"].copy().align(colour.SpectralShape(400, 700, 0.1)).values)
    S = np.asarray(
        colour.MSDS_CAMERA_SENSITIVITIES["Nikon 5100 (NPL)"].copy().align(colour.SpectralShape(400, 700, 0.1)).values
    ).T
    sig = (S * E / (S * E).sum(-1, keepdims=True)).mean(0)
    cdf = np.cumsum(sig) / sig.sum()
    share_below = np.interp(nodes, wl, cdf)
    np.testing.assert_allclose(share_below, (np.arange(n) + 0.5) / n, atol=0.01)


def test_projected_default_range_covers_400_to_700_nm():
    """Camera-matched nodes lie inside 400-700 nm; without an explicit range the camera still integrates the whole
    400-700 nm (constant reflectance beyond the outer nodes), like giving the range explicitly."""
    wl = camera_matched_wavelengths(6)
    a = Camera(wl, response="linear", quadrature="projected")
    b = Camera(wl, response="linear", quadrature="projected", spectral_range_nm=(400, 700))
    assert a.spectral_range_nm == (400.0, 700.0)
    torch.testing.assert_close(a.kernel, b.kernel)


def test_projected_float32_and_single_gain():
    wl = torch.linspace(400, 700, 5)
    cam = Camera(wl, response="linear", colour_correction=True, quadrature="projected")
    assert cam.kernel.dtype == torch.float32
    torch.testing.assert_close(cam.white_image(), torch.ones(1, 3, 1, 1))
    cam = Camera(wl.double(), response="linear", white_balance=False, quadrature="projected")
    white = cam.white_image()[0, :, 0, 0]
    assert float(white.max()) == pytest.approx(1.0) and float(white.min()) < 1.0  # the LED's colour cast stays


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(wavelengths=torch.tensor([550.0]), quadrature="projected"), "wavelengths"),
        (dict(wavelengths=torch.tensor([450.0, 550.0]), spectral_range_nm=(400, 700)), "spectral_range_nm"),
        (
            dict(wavelengths=torch.tensor([450.0, 550.0]), quadrature="projected", spectral_range_nm=(700, 400)),
            "spectral_range_nm",
        ),
        (dict(wavelengths=torch.tensor([450.0, 550.0]), quadrature="simpson"), "quadrature"),
        (
            dict(wavelengths=torch.tensor([350.0, 550.0]), quadrature="projected", spectral_range_nm=(400, 700)),
            "wavelengths",
        ),
    ],
)
def test_bad_quadrature_arguments(kwargs, field):
    wl = kwargs.pop("wavelengths")
    with pytest.raises(ValidationError) as e:
        Camera(wl, **kwargs)
    assert e.value.field == field


def test_camera_matched_bad_arguments():
    with pytest.raises(ValidationError) as e:
        camera_matched_wavelengths(0)
    assert e.value.field == "n"
    with pytest.raises(ValidationError) as e:
        camera_matched_wavelengths(4, illuminant=torch.ones(301))
    assert e.value.field == "illuminant"
