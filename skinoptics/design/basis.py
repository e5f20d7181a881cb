"""The illumination a design may use: an LED basis (CIE LED series + narrow-band LEDs) or N free narrow-band LEDs.

Every spectrum here is a relative spectral power distribution on the design's wavelength grid [nm], normalised to
unit radiant power (∫ E dλ = 1 on the grid, trapezoid rule), so a mix weight is a share of the total optical power.

- **CIE LED series** (CIE 015:2018 Table 11, shipped by colour-science as ``colour.SDS_ILLUMINANTS``): ``LED-B1`` …
  ``LED-B5`` (phosphor-converted blue), ``LED-BH1`` (hybrid), ``LED-RGB1`` (three-chip), ``LED-V1``, ``LED-V2``
  (violet-pumped).
- **Narrow-band LEDs** (:data:`NARROW_BAND_LEDS`): typical peak wavelength and spectral half-width (full width at
  half maximum) of the Lumileds LUXEON C Color Line, datasheet DS144 (Table 2a, 350 mA, Tj = 85 °C). A narrow-band
  LED's spectrum is modelled as a Gaussian of that FWHM (σ = FWHM / (2 √(2 ln 2))).
- **Free LEDs**: N Gaussian LEDs whose peak wavelengths [nm] are design variables (bounded to the grid), each of
  one FWHM [nm].
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..errors import ValidationError

__all__ = ["NARROW_BAND_LEDS", "CIE_LEDS", "basis_names", "led_basis", "gaussian_leds", "unit_power"]

#: Lumileds LUXEON C Color Line (DS144, Table 2a): name → (typical peak wavelength [nm], spectral half-width [nm]).
NARROW_BAND_LEDS: dict[str, tuple[float, float]] = {
    "luxeon-c-royal-blue": (447.5, 20.0),
    "luxeon-c-blue": (470.0, 25.0),
    "luxeon-c-cyan": (505.0, 30.0),
    "luxeon-c-green": (530.0, 30.0),
    "luxeon-c-red-orange": (617.0, 18.0),
    "luxeon-c-red": (627.0, 20.0),
    "luxeon-c-deep-red": (655.0, 20.0),
}
#: The CIE LED series (CIE 015:2018) as named in colour-science's ``SDS_ILLUMINANTS``.
CIE_LEDS = ("LED-B1", "LED-B2", "LED-B3", "LED-B4", "LED-B5", "LED-BH1", "LED-RGB1", "LED-V1", "LED-V2")

_FWHM_TO_SIGMA = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))


def basis_names() -> tuple[str, ...]:
    """Every name :func:`led_basis` accepts: the CIE LED series, then the narrow-band LEDs."""
    return CIE_LEDS + tuple(NARROW_BAND_LEDS)


def unit_power(E: Tensor, wavelengths: Tensor) -> Tensor:
    """``E (…, L)`` scaled to unit radiant power ∫ E dλ = 1 [1/nm] on ``wavelengths (L,)`` [nm] (trapezoid)."""
    power = torch.trapezoid(E, wavelengths, dim=-1)
    return E / power.unsqueeze(-1)


def gaussian_leds(peaks_nm: Tensor, fwhm_nm, wavelengths: Tensor) -> Tensor:
    """Gaussian LED spectra ``(K, L)`` of unit power for peaks ``(K,)`` [nm] and FWHM (float or ``(K,)``) [nm];
    differentiable in the peaks (and widths)."""
    fwhm = torch.as_tensor(fwhm_nm, dtype=wavelengths.dtype, device=wavelengths.device)
    sigma = (fwhm * _FWHM_TO_SIGMA).reshape(-1, 1) if fwhm.dim() else fwhm * _FWHM_TO_SIGMA
    E = torch.exp(-0.5 * ((wavelengths[None, :] - peaks_nm[:, None]) / sigma) ** 2)
    return unit_power(E, wavelengths)


def led_basis(names, wavelengths: Tensor) -> Tensor:
    """Unit-power spectra ``(K, L)`` of the named LEDs (:func:`basis_names`) on ``wavelengths (L,)`` [nm].

    Raises
    ------
    ValidationError
        A name that is neither a CIE LED nor a narrow-band LED of :data:`NARROW_BAND_LEDS`.
    """
    from ..imaging.camera.data import load_illuminant

    rows = []
    for name in names:
        if name in NARROW_BAND_LEDS:
            peak, fwhm = NARROW_BAND_LEDS[name]
            rows.append(gaussian_leds(wavelengths.new_tensor([peak]), fwhm, wavelengths)[0])
        elif name in CIE_LEDS:
            rows.append(unit_power(load_illuminant(name, wavelengths), wavelengths))
        else:
            raise ValidationError(
                "illumination.basis", name, "a CIE LED or narrow-band LED: " + ", ".join(basis_names())
            )
    return torch.stack(rows)
