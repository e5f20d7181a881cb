"""Spectra: hand-computed values from the published tables and laws, unit conversions, ranges, gradients."""

import pytest
import torch

from skinoptics import spectra, units
from skinoptics.errors import ValidationError, WavelengthRangeError

LN10 = 2.302585092994046


def wl(*values):
    return torch.tensor(values, dtype=torch.float64)


# ---------------------------------------------------------------- units
def test_unit_conversions():
    assert units.per_cm_to_per_mm(10.0) == pytest.approx(1.0)
    assert units.per_mm_to_per_cm(1.0) == pytest.approx(10.0)
    assert units.per_m_to_per_mm(1000.0) == pytest.approx(1.0)
    assert units.cm_to_mm(0.1) == pytest.approx(1.0)
    assert units.mm_to_cm(1.0) == pytest.approx(0.1)
    assert units.um_to_mm(20.0) == pytest.approx(0.02)
    assert units.mm_to_um(0.0258) == pytest.approx(25.8)
    # ln(10)·eps·C/M in 1/cm, then /10: eps = 1000 cm^-1/M, C = 64.5 g/L, M = 64500 g/mol → ln10 /cm
    assert units.molar_decadic_to_mua_per_mm(1000.0, 64.5, 64500.0) == pytest.approx(LN10 / 10)


# ---------------------------------------------------------------- hand-computed reference values
def test_whole_blood_hbo2_576nm():
    # Prahl: eps_HbO2(576) = 55540 cm^-1/M → ln10·55540·150/64500 = 297.41 /cm = 29.741 /mm
    assert float(spectra.oxyhaemoglobin(wl(576.0))) == pytest.approx(29.741, rel=1e-4)


def test_whole_blood_hb_600nm():
    # Prahl: eps_Hb(600) = 14677.2 → ln10·14677.2·150/64500/10 = 7.8594 /mm
    assert float(spectra.deoxyhaemoglobin(wl(600.0))) == pytest.approx(7.8594, rel=1e-4)


def test_blood_so2_mixture():
    s = 0.3
    w = wl(450.0, 600.0)
    mix = spectra.blood(w, s)
    assert torch.allclose(mix, s * spectra.oxyhaemoglobin(w) + (1 - s) * spectra.deoxyhaemoglobin(w))


def test_melanosome_600nm():
    # Jacques 1998: 6.6e11·600^-3.33 /cm = 370.08 /cm = 37.008 /mm
    assert float(spectra.eumelanin(wl(600.0))) == pytest.approx(37.008, rel=1e-4)


def test_pheomelanin_600nm():
    # 2.9e15·600^-4.75 /cm = 184.58 /cm
    assert float(spectra.pheomelanin(wl(600.0))) == pytest.approx(18.458, rel=1e-3)


def test_skin_baseline_600nm():
    # 0.244 + 85.3·exp(-(600-154)/66.2) = 0.244 + 85.3·0.0011860 = 0.34517 /cm
    assert float(spectra.skin_baseline(wl(600.0))) == pytest.approx(0.034517, rel=1e-4)


def test_beta_carotene_450nm():
    # PhotochemCAD table: 138800 cm^-1/M at 450 nm → ln10·138800/536.9 per (g/L) /cm = 59.527 /mm per g/L
    assert float(spectra.beta_carotene(wl(450.0))) == pytest.approx(59.527, rel=1e-4)


def test_bilirubin_450nm():
    # PhotochemCAD: 54889 cm^-1/M at 450 nm, M = 585 g/mol → 21.604 /mm per g/L
    assert float(spectra.bilirubin(wl(450.0))) == pytest.approx(LN10 * 54889 / 585 / 10, rel=1e-6)
    assert float(spectra.bilirubin(wl(450.0))) == pytest.approx(21.604, rel=1e-4)


def test_water_600nm():
    # Hale & Querry: 0.0023 /cm at 600 nm
    assert float(spectra.water(wl(600.0))) == pytest.approx(0.00023, rel=1e-9)


def test_fat_table_units():
    # van Veen: 8.28 /m at 429 nm → 0.00828 /mm
    assert float(spectra.fat(wl(429.0))) == pytest.approx(0.00828, rel=1e-9)


def test_linear_interpolation_between_rows():
    # Prahl HbO2: 55540 at 576 nm and 54728 at 578 nm → mean at 577 nm
    expected = LN10 * (55540 + 54728) / 2 * 150 / 64500 / 10
    assert float(spectra.oxyhaemoglobin(wl(577.0))) == pytest.approx(expected, rel=1e-12)


def test_reduced_scattering_law():
    w = wl(500.0, 600.0, 800.0)
    musp = spectra.reduced_scattering(w, 4.6, 0.0, 1.421)  # Jacques 2013 generic skin
    assert float(musp[0]) == pytest.approx(4.6)
    assert float(musp[1]) == pytest.approx(4.6 * 1.2**-1.421, rel=1e-12)
    ray = spectra.reduced_scattering(w, 2.0, 1.0, 1.0)
    assert float(ray[2]) == pytest.approx(2.0 * 1.6**-4, rel=1e-12)
    assert float(spectra.scattering_from_reduced(torch.tensor(10.0), 0.9)) == pytest.approx(100.0)


def test_anisotropy_law():
    law = spectra.AnisotropyLaw(0.62, 2.9e-4, 0.0)  # van Gemert 1989 dermis
    assert float(law.g(wl(600.0))) == pytest.approx(0.62 + 0.174)


# ---------------------------------------------------------------- grids, dtype, gradients, errors
def test_any_grid_and_dtype():
    for dtype in (torch.float32, torch.float64):
        w = torch.linspace(400, 700, 31, dtype=dtype)
        for name in spectra.CHROMOPHORES:
            if name == "fat":
                continue  # the fat table starts at 429 nm
            y = spectra.absorption(name, w)
            assert y.dtype == dtype and y.shape == (31,) and bool(torch.isfinite(y).all()) and bool((y >= 0).all())


def test_out_of_range_raises_and_extrapolate_holds_end():
    with pytest.raises(WavelengthRangeError, match="fat_van_veen.csv"):
        spectra.fat(wl(400.0))
    with pytest.raises(WavelengthRangeError, match=r"\[250, 1000\] nm"):
        spectra.oxyhaemoglobin(wl(1100.0))
    with pytest.raises(WavelengthRangeError):
        spectra.eumelanin(wl(200.0))
    assert float(spectra.fat(wl(400.0), extrapolate=True)) == pytest.approx(0.00828)


def test_unknown_chromophore():
    with pytest.raises(ValidationError, match="melanine"):
        spectra.absorption("melanine", wl(500.0))


def test_differentiable_in_concentration():
    c = torch.tensor(0.02, dtype=torch.float64, requires_grad=True)
    w = wl(420.0, 560.0)
    mua = c * spectra.blood(w, 0.8)
    mua.sum().backward()
    assert float(c.grad) == pytest.approx(float(spectra.blood(w, 0.8).sum()))


@pytest.mark.parametrize(
    "law,table,tol",
    [(spectra.eumelanin, "eumelanin_sarna.csv", 0.15), (spectra.pheomelanin, "pheomelanin_sarna.csv", 0.35)],
)
def test_melanin_law_shape_matches_sarna_measurement(law, table, tol):
    """Independent check: the Jacques power laws follow the spectral shape of Sarna & Swartz's measured synthetic
    melanins (normalised at 600 nm) over 400–700 nm. The tolerance is the scatter between the two sources in the
    literature (in-vivo melanosomes vs. solutions), not a fit."""
    w = torch.linspace(400, 700, 13, dtype=torch.float64)
    meas = spectra.interpolate(table, "ext_per_cm_per_mg_per_mL", w)
    ours = law(w)
    ratio = (ours / ours[8]) / (meas / meas[8])  # w[8] = 600 nm
    assert float((ratio - 1).abs().max()) < tol
