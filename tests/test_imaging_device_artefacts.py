"""Device artefacts (issue 20): each step against its closed form, switchable, differentiable where stated."""

import math

import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError
from skinoptics.imaging import srgb_encode
from skinoptics.imaging.device_artefacts import ColourProfile, DeviceArtefacts, load_device_profile


def flat(value, h=32, w=32):
    return torch.as_tensor(value, dtype=torch.float64).view(1, 3, 1, 1).expand(1, 3, h, w).clone()


def test_off_is_the_plain_srgb_image():
    lin = torch.rand(1, 3, 16, 16, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    out = DeviceArtefacts.off().apply(lin)
    assert float((out - srgb_encode(lin)).abs().max()) <= 0.5 / 255 + 1e-12


def test_vignetting_follows_the_quadratic_falloff():
    dev = DeviceArtefacts(led_ripple=0.0, vignetting=0.2, field_of_view_px=100.0)
    f = dev.illumination(101, 101, torch.float64, None)[0, 0]
    assert float(f[50, 50]) == pytest.approx(1.0, abs=1e-12)
    r = 50 / (100 * math.hypot(1.0, 0.73) / 2)  # the edge midpoint, as a fraction of the half-diagonal
    assert float(f[50, 100]) == pytest.approx(1 - 0.2 * r * r, rel=1e-12)


def test_mosaic_and_demosaic_keep_a_flat_colour():
    dev = DeviceArtefacts.off().with_(bayer=True)
    out = dev.sensor_rgb(flat([0.7, 0.4, 0.2]))
    assert float((out[..., 2:-2, 2:-2] - flat([0.7, 0.4, 0.2])[..., 2:-2, 2:-2]).abs().max()) < 1e-6


def test_photon_and_read_noise_variance():
    n_fw, read = 2000.0, 4.0
    dev = DeviceArtefacts.off().with_(noise=True, full_well_electrons=n_fw, read_noise_electrons=read)
    out = dev.sensor_rgb(flat([0.5, 0.5, 0.5], 128, 128), torch.Generator().manual_seed(1))
    expect = 0.5 / n_fw + (read / n_fw) ** 2  # Poisson (e = N lin) plus Gaussian read noise, in linear units
    assert float(out.var()) == pytest.approx(expect, rel=0.1)


def test_blur_keeps_the_mean_and_chromatic_aberration_magnifies_red():
    x = torch.zeros(1, 3, 64, 64, dtype=torch.float64)
    x[..., :, 48:] = 1.0  # an edge to the right of the centre
    dev = DeviceArtefacts.off().with_(mtf_sigma_px=1.0)
    assert float(dev.optics(x).mean()) == pytest.approx(float(x.mean()), rel=1e-3)
    ca = DeviceArtefacts.off().with_(chromatic_px=3.0, field_of_view_px=64.0)
    y = ca.optics(x)
    # red is magnified about the centre: its edge moves outwards (less red right of the centre), blue inwards
    assert float(y[0, 0, 32, 40:56].sum()) < float(y[0, 1, 32, 40:56].sum()) < float(y[0, 2, 32, 40:56].sum())


def test_jpeg_quality_orders_the_error():
    lin = torch.rand(1, 3, 32, 32, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 0.5 + 0.2
    ref = srgb_encode(lin)
    err = [
        float((DeviceArtefacts.off().with_(jpeg_quality=q).apply(lin) - ref).abs().mean()) for q in (95.0, 50.0, 10.0)
    ]
    assert err[0] < err[1] < err[2]


def test_colour_profile_identity_and_matrix():
    lin = flat([0.3, 0.2, 0.1], 4, 4)
    assert torch.allclose(ColourProfile().apply(lin), srgb_encode(lin))
    swap = ColourProfile(matrix=(0, 0, 1, 0, 1, 0, 1, 0, 0))
    assert torch.allclose(swap.apply(lin), srgb_encode(flat([0.1, 0.2, 0.3], 4, 4)))


def test_gradient_flows_through_the_device():
    lin = (torch.rand(1, 3, 32, 32, dtype=torch.float64) * 0.5 + 0.2).requires_grad_(True)
    out = DeviceArtefacts(profile=ColourProfile()).apply(lin, torch.Generator().manual_seed(0))
    out.mean().backward()
    assert bool(torch.isfinite(lin.grad).all()) and float(lin.grad.abs().sum()) > 0


def test_calibrated_profile_loads():
    prof, sigma = load_device_profile()
    assert isinstance(prof, ColourProfile) and 0 <= sigma <= 2


@pytest.mark.parametrize(
    "kw,name",
    [({"vignetting": 1.0}, "vignetting"), ({"jpeg_quality": 0.0}, "jpeg_quality"), ({"mtf_sigma_px": -1.0}, "mtf")],
)
def test_raise_exception_bad_option(kw, name):
    with pytest.raises(ValidationError, match=name):
        DeviceArtefacts(**kw)


def test_raise_exception_bad_shape():
    with pytest.raises(ShapeError):
        DeviceArtefacts.off().apply(torch.zeros(1, 4, 8, 8))
