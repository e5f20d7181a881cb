"""Sensor: shot + read noise and the response curve (sRGB transfer, gamma, linear).

References
----------
.. [Healey1994] G. E. Healey, R. Kondepudy, "Radiometric CCD camera calibration and noise estimation", IEEE TPAMI
   16(3), 267-276 (1994) (shot + read noise model).
.. [Foi2008] A. Foi et al., "Practical Poissonian-Gaussian noise modeling and fitting for single-image raw-data",
   IEEE TIP 17(10), 1737-1754 (2008) (Gaussian approximation with signal-dependent variance).
.. [IEC61966] IEC 61966-2-1:1999, sRGB transfer function.
"""

from __future__ import annotations

import kornia
import torch

from ...errors import ValidationError
from .checks import check_image, check_positive

__all__ = ["add_sensor_noise", "srgb_encode", "gamma_encode", "apply_response"]

_SRGB_THRESHOLD = 0.0031308


def add_sensor_noise(
    linear: torch.Tensor,
    *,
    full_well_electrons: float = 10000.0,
    read_noise_electrons: float = 5.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Shot and read noise in the Gaussian approximation of the Poisson-Gaussian model.

    A linear value of 1 is the full well ``N_fw`` [electrons]. The signal ``e = N_fw · lin`` [e⁻] is Poisson
    (shot noise, variance ``e``) plus Gaussian read noise (variance ``σ_r²``); for the ``e ≳ 10`` electrons of any
    useful exposure the sum is well approximated by a Gaussian with signal-dependent variance ([Foi2008]_),
    ``e_noisy = e + sqrt(max(e, 0) + σ_r²) · z``, ``z ~ N(0, 1)``. This form is differentiable in ``lin``
    (reparameterisation). The result may be negative or exceed 1; saturation is applied afterwards.

    Parameters
    ----------
    linear : torch.Tensor
        ``(B, 3, H, W)`` white-balanced, exposed linear values.
    full_well_electrons : float
        Electrons at a linear value of 1 [e⁻], > 0.
    read_noise_electrons : float
        Read-noise standard deviation [e⁻], >= 0.
    generator : torch.Generator, optional
        Seeded generator on ``linear``'s device for reproducible noise.

    Returns
    -------
    torch.Tensor
        ``(B, 3, H, W)`` noisy linear values.
    """
    check_image(linear, "linear")
    check_positive("full_well_electrons", full_well_electrons, "(0, inf) electrons")
    check_positive("read_noise_electrons", read_noise_electrons, "[0, inf) electrons", allow_zero=True)
    z = torch.randn(linear.shape, generator=generator, dtype=linear.dtype, device=linear.device)
    e = linear * full_well_electrons
    var = e.clamp_min(0.0) + float(read_noise_electrons) ** 2
    pos = var > 0
    std = torch.where(pos, torch.sqrt(torch.where(pos, var, torch.ones_like(var))), torch.zeros_like(var))
    return (e + std * z) / full_well_electrons


def srgb_encode(linear: torch.Tensor) -> torch.Tensor:
    """sRGB transfer function ([IEC61966]_) via :func:`kornia.color.linear_rgb_to_rgb`, finite gradients at 0.

    ``12.92·x`` for ``x <= 0.0031308``, ``1.055·x^(1/2.4) − 0.055`` above. The power branch is evaluated on
    ``max(x, 0.0031308)`` only (double-where), so neither 0 nor negative inputs produce NaN gradients.
    """
    check_image(linear, "linear", channels=3)
    upper = kornia.color.linear_rgb_to_rgb(linear.clamp_min(_SRGB_THRESHOLD))
    return torch.where(linear > _SRGB_THRESHOLD, upper, 12.92 * linear)


def gamma_encode(linear: torch.Tensor, gamma: float = 2.2, toe: float = 1e-6) -> torch.Tensor:
    """Gamma curve ``x^(1/γ)`` via :func:`kornia.enhance.adjust_gamma`, with a linear toe below ``toe``.

    The exact curve has an infinite slope at 0; below ``toe`` it is replaced by the chord ``x · toe^(1/γ − 1)``
    (continuous at ``toe``), which keeps gradients finite at 0. The deviation from ``x^(1/γ)`` is at most
    ``toe^(1/γ)`` (about 2e-3 for γ = 2.2, toe = 1e-6), only for ``x < toe``.
    """
    check_image(linear, "linear")
    check_positive("gamma", gamma)
    check_positive("toe", toe)
    inv = 1.0 / float(gamma)
    mask = linear > toe
    x_safe = torch.where(mask, linear, torch.full_like(linear, toe))
    upper = kornia.enhance.adjust_gamma(x_safe, inv)
    return torch.where(mask, upper, linear * toe ** (inv - 1.0))


def apply_response(linear: torch.Tensor, response: str = "srgb", gamma: float = 2.2) -> torch.Tensor:
    """Camera response curve: ``"srgb"`` (:func:`srgb_encode`), ``"gamma"`` (:func:`gamma_encode`) or ``"linear"``."""
    if response == "srgb":
        return srgb_encode(linear)
    if response == "gamma":
        return gamma_encode(linear, gamma)
    if response == "linear":
        return linear
    raise ValidationError("response", response, "'srgb', 'gamma' or 'linear'")
