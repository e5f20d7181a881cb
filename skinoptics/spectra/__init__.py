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

import math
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
from .tables import check_range, interpolate, load_spectrum_table

__all__ = [
    "eumelanin",
    "pheomelanin",
    "melanin",
    "oxyhaemoglobin",
    "deoxyhaemoglobin",
    "blood",
    "beta_carotene",
    "bilirubin",
    "water",
    "fat",
    "skin_baseline",
    "absorption",
    "CHROMOPHORES",
    "ANALYTIC_RANGE_NM",
    "reduced_scattering",
    "ScatteringLaw",
    "SPECTRA",
    "Chromophore",
    "SCATTERING_RANGES",
    "AnisotropyLaw",
    "scattering_from_reduced",
    "BETA_CAROTENE_MOLAR_MASS",
    "BILIRUBIN_MOLAR_MASS",
    "load_spectrum_table",
    "interpolate",
]

#: Validity range [nm] we attach to the analytic (power-law) spectra: the span of the data they were fitted to
#: (melanosome and bloodless-skin measurements, Jacques 1998, roughly the UV-A to the near infrared).
ANALYTIC_RANGE_NM = (300.0, 1100.0)
BETA_CAROTENE_MOLAR_MASS = 536.9  # g/mol
BILIRUBIN_MOLAR_MASS = 585.0  # g/mol
_INF = math.inf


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
        wavelengths, extrapolate=extrapolate
    )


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
    return so2 * oxyhaemoglobin(wavelengths, hb_g_per_L=hb_g_per_L, extrapolate=extrapolate) + (
        1.0 - so2
    ) * deoxyhaemoglobin(wavelengths, hb_g_per_L=hb_g_per_L, extrapolate=extrapolate)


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
    return per_cm_to_per_mm(
        interpolate("water_hale_querry.csv", "mua_per_cm", _wl(wavelengths), extrapolate=extrapolate)
    )


def fat(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Absorption of mammalian fat (lard) [1/mm] per unit volume fraction (van Veen 2005, table in 1/m; 429–1098 nm)."""
    return per_m_to_per_mm(interpolate("fat_van_veen.csv", "mua_per_m", _wl(wavelengths), extrapolate=extrapolate))


def skin_baseline(wavelengths, *, extrapolate: bool = False) -> Tensor:
    """Baseline absorption of bloodless skin [1/mm]: 0.244 + 85.3·exp(−(λ − 154)/66.2) [1/cm] (Jacques 1998)."""
    wl = _wl(wavelengths)
    check_range(wl, *ANALYTIC_RANGE_NM, "skin baseline (Jacques 1998)", extrapolate)
    return per_cm_to_per_mm(0.244 + 85.3 * torch.exp(-(wl - 154.0) / 66.2))


#: Basis spectra: name → (absorption function, concentration unit). The layer absorbers of :data:`CHROMOPHORES`
#: are built from these (a mixture such as melanin combines two of them).
SPECTRA = {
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


@dataclass(frozen=True)
class Chromophore:
    """One layer absorber: the **single place** that defines a chromophore for the whole library.

    An entry of :data:`CHROMOPHORES` gives the tissue layers a field ``field`` (validated against ``allowed``;
    :data:`skinoptics.tissue.LAYER_FIELDS` and the :class:`~skinoptics.tissue.Layer` dataclass are generated from
    the registry), adds ``concentration × spectrum(λ)`` to every layer's absorption
    (:meth:`~skinoptics.tissue.SkinModel.optical_properties`), makes ``"layer.<field>"`` a per-pixel map and an
    inversion parameter whose default range is ``physiological`` (:func:`skinoptics.inversion.resolve_bounds`),
    and lets phantom TOML files use the field.

    Attributes
    ----------
    name : str
        Registry key (also accepted by :func:`absorption`).
    field : str
        Layer field holding the concentration (e.g. ``"melanin"``, ``"beta_carotene_g_per_L"``).
    unit : str
        Concentration unit (e.g. ``"melanosome volume fraction"``, ``"g/L"``).
    spectra : tuple of str
        Basis spectra (:data:`SPECTRA`): one, or two for a mixture ``m·A + (1 − m)·B``.
    citation : str
        Source of the spectrum.
    allowed : tuple of float
        Validation range ``[lo, hi]`` of the concentration (``hi`` may be ``inf``).
    physiological : tuple of float
        Cited in-vivo range of the concentration in skin (default inversion bound).
    physiological_source : str
        Citation of ``physiological``.
    volume_fraction : bool
        The concentration is a volume fraction: it counts in the per-layer sum ≤ 1.
    mix_field, mix_default, mix_range, mix_unit, mix_source : optional
        For a two-spectrum mixture: the layer field of ``m`` (e.g. ``"eumelanin_ratio"``), its default, its cited
        physiological range, meaning and source.
    """

    name: str
    field: str
    unit: str
    spectra: tuple[str, ...]
    citation: str
    allowed: tuple[float, float]
    physiological: tuple[float, float]
    physiological_source: str
    volume_fraction: bool = False
    mix_field: str | None = None
    mix_default: float = 1.0
    mix_range: tuple[float, float] = (0.0, 1.0)
    mix_unit: str = ""
    mix_source: str = ""

    def __post_init__(self):
        for s in self.spectra:
            if s not in SPECTRA:
                raise ValidationError("spectra", s, "a name of spectra.SPECTRA", source=f"Chromophore '{self.name}'")
        if len(self.spectra) not in (1, 2) or (len(self.spectra) == 2) != (self.mix_field is not None):
            raise ValidationError(
                "spectra", self.spectra, "one spectrum, or two with a mix_field", source=f"Chromophore '{self.name}'"
            )

    def absorption(self, wavelengths, mix=None, *, extrapolate: bool = False) -> Tensor:
        """Absorption [1/mm] per unit concentration; ``mix`` (default ``mix_default``) weights a mixture."""
        first = SPECTRA[self.spectra[0]][0](wavelengths, extrapolate=extrapolate)
        if len(self.spectra) == 1:
            return first
        m = self.mix_default if mix is None else mix
        return m * first + (1.0 - m) * SPECTRA[self.spectra[1]][0](wavelengths, extrapolate=extrapolate)


_JACQUES98 = "S. L. Jacques, 'Skin optics', OMLC News, Jan 1998"
_MEGLINSKI = "I. V. Meglinski & S. J. Matcher, Physiol. Meas. 23:741 (2002), Table 1"
#: Registry of the layer absorbers, in the order their absorption is summed. Adding a chromophore = one entry here
#: (its basis spectrum in :data:`SPECTRA` when it is a new table).
CHROMOPHORES: dict[str, Chromophore] = {
    c.name: c
    for c in (
        Chromophore(
            "baseline",
            "baseline",
            "scale on the bloodless-skin baseline",
            ("baseline",),
            _JACQUES98 + " (bloodless-skin baseline absorption)",
            (0.0, _INF),
            (0.5, 2.0),
            "Jacques 1998 baseline ×0.5–2: the spread of bloodless-tissue absorption (Jacques 2013, Fig. 4)",
        ),
        Chromophore(
            "melanin",
            "melanin",
            "melanosome volume fraction",
            ("eumelanin", "pheomelanin"),
            _JACQUES98 + " (melanosome power laws)",
            (0.0, 1.0),
            (0.005, 0.43),
            _JACQUES98 + ": epidermal melanosome fraction 1.3–6.3 % light, 11–16 % moderate, 18–43 % dark "
            "(lower end extended to 0.5 % for very light skin)",
            volume_fraction=True,
            mix_field="eumelanin_ratio",
            mix_default=1.0,
            mix_range=(0.5, 1.0),
            mix_unit="eumelanin share of melanin",
            mix_source="Thody et al., J. Invest. Dermatol. 97:340 (1991); Del Bino et al., Pigment Cell Melanoma "
            "Res. 28:707 (2015): eumelanin ≈ 70–95 % of epidermal melanin",
        ),
        Chromophore(
            "blood",
            "blood",
            "whole-blood volume fraction",
            ("oxyhaemoglobin", "deoxyhaemoglobin"),
            "S. Prahl, OMLC 1998 haemoglobin table, 150 g/L",
            (0.0, 1.0),
            (0.002, 0.30),
            _MEGLINSKI
            + ": 4 % papillary and reticular dermis, 30 % upper and 10 % deep plexus; Jacques 2013: dermal average "
            "0.2–7 %",
            volume_fraction=True,
            mix_field="so2",
            mix_default=0.75,
            mix_range=(0.4, 0.98),
            mix_unit="oxygen saturation",
            mix_source="Jacques 2013 §3 / Meglinski & Matcher 2002: skin capillary "
            "blood SO2 between venous (≈ 0.7) and arterial (≈ 0.97); 0.4 as a low-perfusion margin",
        ),
        Chromophore(
            "beta_carotene",
            "beta_carotene_g_per_L",
            "g/L",
            ("beta_carotene",),
            "PhotochemCAD (Prahl 2017), 536.9 g/mol",
            (0.0, _INF),
            (1e-5, 2e-3),
            "Donner & Jensen 2006 (2.1e-4 g/L epidermis, 7e-5 g/L dermis); Krishnaswamy & Baranoski BioSpec "
            "(up to ≈ 1–2 mg/L with a carotene-rich diet)",
        ),
        Chromophore(
            "bilirubin",
            "bilirubin_g_per_L",
            "g/L",
            ("bilirubin",),
            "PhotochemCAD, 585 g/mol",
            (0.0, _INF),
            (1e-5, 5e-3),
            "Krishnaswamy & Baranoski BioSpec: 0.003 g/L normal to ≈ 0.5 g/L jaundice in blood; "
            "tissue ≈ blood fraction × serum level",
        ),
        Chromophore(
            "water",
            "water",
            "volume fraction",
            ("water",),
            "Hale & Querry 1973",
            (0.0, 1.0),
            (0.05, 0.7),
            _MEGLINSKI + ": 5 % stratum corneum to 70 % deep dermis",
            volume_fraction=True,
        ),
        Chromophore(
            "fat",
            "fat",
            "volume fraction",
            ("fat",),
            "van Veen et al. 2005",
            (0.0, 1.0),
            (0.0, 0.9),
            "subcutaneous fat up to ≈ 90 % lipid (van Veen 2005)",
            volume_fraction=True,
        ),
    )
}


def absorption(name: str, wavelengths, *, mix=None, extrapolate: bool = False) -> Tensor:
    """Absorption [1/mm] per unit concentration of ``name``: a :data:`CHROMOPHORES` entry or a :data:`SPECTRA` basis."""
    if name in CHROMOPHORES:
        return CHROMOPHORES[name].absorption(wavelengths, mix, extrapolate=extrapolate)
    if name in SPECTRA:
        return SPECTRA[name][0](wavelengths, extrapolate=extrapolate)
    raise ValidationError(
        "chromophore",
        name,
        "one of " + ", ".join(sorted(set(CHROMOPHORES) | set(SPECTRA))),
        source="spectra.absorption",
    )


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


#: Cited ranges of the reduced-scattering law per tissue type (:func:`reduced_scattering`), used as the phantom
#: calibration and inversion bounds of ``a_prime_per_mm`` [1/mm], ``f_ray`` and ``b_mie``:
#:
#: - epidermis: a' = mus'(500 nm) 7.0 ± 0.7 /mm ex vivo (Salomatina et al. 2006, J. Biomed. Opt. 11:064026),
#:   Jacques 2013 Table 2 epidermis/skin entries ≈ 3–7 /mm; range [3, 10] /mm.
#: - dermis: a' 4.5 ± 0.4 /mm (Salomatina 2006), 4.6 /mm (Jacques 2013, generic skin), 3.6 /mm (Bashkatov et al.
#:   2005, J. Phys. D 38:2543: mus' = 1.1e12·λ^−4 + 73.7·λ^−0.22 [1/cm]); range [2, 7] /mm.
#: - f_Ray: 0.41 dermis, 0.29 epidermis (Jacques 2013 split), 0.48 (Bashkatov 2005); range [0, 0.6].
#: - b_Mie: 0.22 (Bashkatov 2005) to ≈ 2 (Jacques 2013 Table 2 spread); range [0.2, 2.0].
SCATTERING_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "epidermis": {"a_prime_per_mm": (3.0, 10.0), "f_ray": (0.0, 0.6), "b_mie": (0.2, 2.0)},
    "dermis": {"a_prime_per_mm": (2.0, 7.0), "f_ray": (0.0, 0.6), "b_mie": (0.2, 2.0)},
}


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
