"""Chromophore absorption spectra and scattering laws on any wavelength grid.

Every absorber returns an absorption coefficient in **[1/mm] per unit of its natural concentration**:

===================  ==============================  ===========================================
chromophore          concentration unit              source
===================  ==============================  ===========================================
eumelanin            melanosome volume fraction      Jacques (OMLC 1998) power law
pheomelanin          melanosome volume fraction      Jacques (OMLC 1998) power law
oxyhaemoglobin       whole-blood volume fraction     Prahl (OMLC 1998) table, 150 g/L Hb
deoxyhaemoglobin     whole-blood volume fraction     Prahl (OMLC 1998) table, 150 g/L Hb
beta_carotene        g/L                             PhotochemCAD (Prahl 2017), 536.9 g/mol
bilirubin            g/L                             PhotochemCAD, 585 g/mol
water                volume fraction                 Hale & Querry 1973
fat                  volume fraction                 van Veen et al. 2005
baseline             (absolute, [1/mm])              Jacques (OMLC 1998), bloodless skin
===================  ==============================  ===========================================

References
----------
- S. L. Jacques, "Skin optics", Oregon Medical Laser Center News, Jan 1998 (melanosome and baseline laws).
- S. L. Jacques, "Optical properties of biological tissues: a review", Phys. Med. Biol. 58:R37 (2013)
  (reduced scattering power law).
- S. Prahl, "Tabulated molar extinction coefficient for hemoglobin in water", OMLC 1998.
- G. M. Hale & M. R. Querry, Appl. Opt. 12:555 (1973).
- R. L. P. van Veen et al., J. Biomed. Opt. 10:054004 (2005).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import ValidationError
from ..units import (
    HB_MOLAR_MASS_G_PER_MOL,
    WHOLE_BLOOD_HB_G_PER_L,
    molar_decadic_to_mua_per_mm,
    per_cm_to_per_mm,
    per_m_to_per_mm,
)
from .tables import check_range, interpolate, load_table

__all__ = [
    "eumelanin", "pheomelanin", "melanin", "oxyhaemoglobin", "deoxyhaemoglobin", "blood", "beta_carotene",
    "bilirubin", "water", "fat", "skin_baseline", "absorption", "CHROMOPHORES", "ANALYTIC_RANGE_NM",
    "reduced_scattering", "ScatteringLaw", "AnisotropyLaw", "scattering_from_reduced", "BETA_CAROTENE_MOLAR_MASS",
    "BILIRUBIN_MOLAR_MASS", "load_table", "interpolate",
]

#: Validity range [nm] we attach to the analytic (power-law) spectra: the span of the data they were fitted to
#: (melanosome and bloodless-skin measurements, Jacques 1998, roughly the UV-A to the near infrared).
ANALYTIC_RANGE_NM = (300.0, 1100.0)
BETA_CAROTENE_MOLAR_MASS = 536.9  # g/mol
BILIRUBIN_MOLAR_MASS = 585.0  # g/mol


def _wl(wavelengths) -> Tensor:
    wl = torch.as_tensor(wavelengths)
    if not wl.is_floating_point():
        wl = wl.to(torch.get_default_dtype())
    return wl


def eumelanin(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Absorption of the melanosome interior, eumelanin, [1/mm] per unit melanosome volume fraction.

    mua = 6.6e11 · λ^−3.33 [1/cm] with λ in nm (Jacques 1998); ≈ 37 /mm at 600 nm.
    """
    wl = _wl(wavelengths)
    check_range(wl, *ANALYTIC_RANGE_NM, "eumelanin (Jacques 1998 power law)", extrapolate)
    return per_cm_to_per_mm(6.6e11 * wl ** (-3.33))


def pheomelanin(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Absorption of pheomelanin [1/mm] per unit melanosome volume fraction.

    mua = 2.9e15 · λ^−4.75 [1/cm] with λ in nm (Jacques 1998).
    """
    wl = _wl(wavelengths)
    check_range(wl, *ANALYTIC_RANGE_NM, "pheomelanin (Jacques 1998 power law)", extrapolate)
    return per_cm_to_per_mm(2.9e15 * wl ** (-4.75))


def melanin(wavelengths, eumelanin_ratio=1.0, *, extrapolate: bool = False) -> Tensor:
    """Mixed melanosome absorption [1/mm] per unit volume fraction: r·eumelanin + (1 − r)·pheomelanin."""
    return eumelanin_ratio * eumelanin(wavelengths, extrapolate=extrapolate) + (1.0 - eumelanin_ratio) * pheomelanin(
        wavelengths, extrapolate=extrapolate)


def _haemoglobin(column: str, wavelengths, hb_g_per_L: float, extrapolate: bool) -> Tensor:
    eps = interpolate("hemoglobin_prahl.csv", column, _wl(wavelengths), extrapolate=extrapolate)
    return molar_decadic_to_mua_per_mm(eps, hb_g_per_L, HB_MOLAR_MASS_G_PER_MOL)


def oxyhaemoglobin(wavelengths, *, hb_g_per_L: float = WHOLE_BLOOD_HB_G_PER_L, extrapolate: bool = False) -> Tensor:
    """Absorption of fully oxygenated whole blood [1/mm] per unit blood volume fraction.

    mua = ln(10)·ε_HbO2·C/64500 [1/cm], C = ``hb_g_per_L`` (150 g/L for whole blood). ≈ 29.7 /mm at 576 nm.
    """
    return _haemoglobin("eps_hbo2_per_cm_per_M", wavelengths, hb_g_per_L, extrapolate)


def deoxyhaemoglobin(wavelengths, *, hb_g_per_L: float = WHOLE_BLOOD_HB_G_PER_L, extrapolate: bool = False) -> Tensor:
    """Absorption of fully deoxygenated whole blood [1/mm] per unit blood volume fraction (Prahl table)."""
    return _haemoglobin("eps_hb_per_cm_per_M", wavelengths, hb_g_per_L, extrapolate)


def blood(wavelengths, so2=0.75, *, hb_g_per_L: float = WHOLE_BLOOD_HB_G_PER_L, extrapolate: bool = False) -> Tensor:
    """Whole-blood absorption [1/mm] per unit blood volume fraction at oxygen saturation ``so2`` ∈ [0, 1]."""
    return so2 * oxyhaemoglobin(wavelengths, hb_g_per_L=hb_g_per_L, extrapolate=extrapolate) + (1.0 - so2) * \
        deoxyhaemoglobin(wavelengths, hb_g_per_L=hb_g_per_L, extrapolate=extrapolate)


def beta_carotene(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Absorption of β-carotene [1/mm] per g/L (PhotochemCAD molar extinction, 536.9 g/mol, decadic)."""
    eps = interpolate("beta_carotene_photochemcad.csv", "eps_per_cm_per_M", _wl(wavelengths), extrapolate=extrapolate)
    return molar_decadic_to_mua_per_mm(eps, 1.0, BETA_CAROTENE_MOLAR_MASS)


def bilirubin(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Absorption of bilirubin [1/mm] per g/L (PhotochemCAD molar extinction, 585 g/mol, decadic)."""
    eps = interpolate("bilirubin_photochemcad.csv", "eps_per_cm_per_M", _wl(wavelengths), extrapolate=extrapolate)
    return molar_decadic_to_mua_per_mm(eps, 1.0, BILIRUBIN_MOLAR_MASS)


def water(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Absorption of pure water [1/mm] per unit volume fraction (Hale & Querry 1973, table in 1/cm)."""
    return per_cm_to_per_mm(interpolate("water_hale_querry.csv", "mua_per_cm", _wl(wavelengths), extrapolate=extrapolate))


def fat(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Absorption of mammalian fat (lard) [1/mm] per unit volume fraction (van Veen 2005, table in 1/m; 429–1098 nm)."""
    return per_m_to_per_mm(interpolate("fat_van_veen.csv", "mua_per_m", _wl(wavelengths), extrapolate=extrapolate))


def skin_baseline(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Baseline absorption of bloodless skin [1/mm]: 0.244 + 85.3·exp(−(λ − 154)/66.2) [1/cm] (Jacques 1998)."""
    wl = _wl(wavelengths)
    check_range(wl, *ANALYTIC_RANGE_NM, "skin baseline (Jacques 1998)", extrapolate)
    return per_cm_to_per_mm(0.244 + 85.3 * torch.exp(-(wl - 154.0) / 66.2))


#: Registry: chromophore name → (absorption function, concentration unit).
CHROMOPHORES = {
    "eumelanin": (eumelanin, "melanosome volume fraction"),
    "pheomelanin": (pheomelanin, "melanosome volume fraction"),
    "oxyhaemoglobin": (oxyhaemoglobin, "whole-blood volume fraction"),
    "deoxyhaemoglobin": (deoxyhaemoglobin, "whole-blood volume fraction"),
    "beta_carotene": (beta_carotene, "g/L"),
    "bilirubin": (bilirubin, "g/L"),
    "water": (water, "volume fraction"),
    "fat": (fat, "volume fraction"),
    "baseline": (skin_baseline, "dimensionless scale on the bloodless-skin baseline"),
}


def absorption(name: str, wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Absorption [1/mm] per unit concentration of chromophore ``name`` (see :data:`CHROMOPHORES`)."""
    if name not in CHROMOPHORES:
        raise ValidationError("chromophore", name, "one of " + ", ".join(sorted(CHROMOPHORES)), source="spectra.absorption")
    return CHROMOPHORES[name][0](wavelengths, extrapolate=extrapolate)


# ---------------------------------------------------------------------------------------------- scattering
def reduced_scattering(wavelengths, a_prime_per_mm, f_ray, b_mie) -> Tensor:
    """Reduced scattering coefficient mus'(λ) [1/mm] as Rayleigh plus Mie power laws (Jacques 2013, eq. 2).

    mus'(λ) = a'·[f_Ray·(λ/500 nm)^−4 + (1 − f_Ray)·(λ/500 nm)^−b_Mie], with a' = mus'(500 nm) [1/mm].
    Generic skin: a' = 4.6 /mm, b = 1.421 (Jacques 2013, Table 2).
    """
    x = _wl(wavelengths) / 500.0
    return a_prime_per_mm * (f_ray * x ** (-4.0) + (1.0 - f_ray) * x ** (-b_mie))


def scattering_from_reduced(musp, g) -> Tensor:
    """Scattering coefficient mus = mus'/(1 − g) [1/mm]."""
    return musp / (1.0 - g)


@dataclass(frozen=True)
class ScatteringLaw:
    """Per-layer reduced-scattering law (see :func:`reduced_scattering`).

    Attributes
    ----------
    a_prime_per_mm : float
        mus' at 500 nm [1/mm].
    f_ray : float
        Rayleigh fraction of mus' at 500 nm, in [0, 1].
    b_mie : float
        Mie power exponent [dimensionless], ≥ 0.
    """

    a_prime_per_mm: float
    f_ray: float
    b_mie: float

    def musp(self, wavelengths) -> Tensor:
        """mus'(λ) [1/mm]."""
        return reduced_scattering(wavelengths, self.a_prime_per_mm, self.f_ray, self.b_mie)


@dataclass(frozen=True)
class AnisotropyLaw:
    """Anisotropy g(λ) = g0 + slope·(λ − λ0), e.g. van Gemert et al. 1989 for dermis (g = 0.62 + 2.9e-4·λ).

    Attributes
    ----------
    g0 : float
        g at ``wavelength0_nm``.
    slope_per_nm : float
        dg/dλ [1/nm].
    wavelength0_nm : float
        Reference wavelength [nm].
    """

    g0: float
    slope_per_nm: float = 0.0
    wavelength0_nm: float = 0.0

    def g(self, wavelengths) -> Tensor:
        """g(λ) [dimensionless]."""
        return self.g0 + self.slope_per_nm * (_wl(wavelengths) - self.wavelength0_nm)
