"""imaging/camera/optics.py (polariser weight) and imaging/camera/blur.py (the LensBlur Module twin)."""

import math

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.imaging.camera import LensBlur, analyser_factors, dermoscopy_reflectance, lens_blur, specular_fraction
from skinoptics.imaging.camera.optics import DEFAULT_EXTINCTION_RATIO
from skinoptics.inversion import specular_weight


@pytest.mark.parametrize("eps", [0.0, 1e-3, 0.2, 1.0])
def test_specular_fraction_is_malus_for_crossed_polarisers(eps):
    # cross-polarised: depolarised light passes (1 + ε)/2, polarised light ε (Malus's law, Hecht §8)
    assert analyser_factors(True, eps) == pytest.approx(((1 + eps) / 2, eps))
    assert specular_fraction(True, eps) == pytest.approx(2 * eps / (1 + eps), abs=1e-15)
    assert specular_fraction(False, eps) == 1.0
    rd = torch.full((1, 2, 1, 1), 0.3, dtype=torch.float64)
    out = dermoscopy_reflectance(rd, 0.04, polarised=True, extinction_ratio=eps)
    torch.testing.assert_close(out, rd + 2 * eps / (1 + eps) * 0.04)


def test_inversion_uses_the_camera_polariser_weight():
    e = DEFAULT_EXTINCTION_RATIO
    assert specular_weight("polarised") == pytest.approx(2 * e / (1 + e), abs=1e-15)
    with pytest.raises(ValidationError, match="extinction_ratio"):
        specular_fraction(True, 1.5)


def test_lens_blur_module_twin():
    img = torch.rand(2, 3, 17, 19, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    sigma = torch.tensor(0.03, dtype=torch.float64, requires_grad=True)
    mod = LensBlur(sigma_mm=sigma, pixel_pitch_mm=0.01)
    out = mod(img)
    torch.testing.assert_close(out, lens_blur(img, sigma_mm=sigma, pixel_pitch_mm=0.01), rtol=0, atol=0)
    # a normalised blur keeps a constant image constant (reflect border) and is differentiable in sigma
    const = torch.full((1, 3, 9, 9), 0.7, dtype=torch.float64)
    torch.testing.assert_close(mod(const), const)
    out.square().sum().backward()
    assert sigma.grad is not None and math.isfinite(float(sigma.grad)) and float(sigma.grad) != 0.0
    assert LensBlur()(img) is img  # neither sigma nor psf: identity
    with pytest.raises(ValidationError, match="one of sigma_mm or psf"):
        LensBlur(sigma_mm=0.1, psf=torch.ones(3, 3))
    with pytest.raises(ValidationError, match="sigma_mm"):
        LensBlur(sigma_mm=-1.0)
