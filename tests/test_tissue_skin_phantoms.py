"""Calibrated skin phantoms: colour against the ISSA group medians, Fitzpatrick ITA° classes, cited ranges, errors.

Colour = CIELAB (D65, CIE 1931 2°, colour-science) of the ISSA measurement model the phantoms were calibrated with
(``fitting/issa_calibration.py``): ``km-calibrated`` collimated diffuse reflectance + w × the Fresnel reflectance,
w recorded in each phantom's ``[calibration]`` table. The targets are the ISSA dev group medians in
``tests/data/issa_group_medians.json`` (data statistics of ../shared/data/skin_spectra/issa_dev.csv; the CA/CN/AF
values are also those quoted in issue 12).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import colour
import numpy as np
import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.solvers import reflectance
from skinoptics.spectra import CHROMOPHORES
from skinoptics.tissue import list_phantoms, load_phantom

DATA = Path(__file__).parent / "data" / "issa_group_medians.json"
MODELS = Path(__file__).resolve().parents[1] / "models"
WL = np.arange(400.0, 701.0, 10.0)
ROMAN = ("i", "ii", "iii", "iv", "v", "vi")
#: ITA° classes (Chardon et al. 1991): type → (lo, hi]
ITA_CLASS = {"i": (55, 90), "ii": (41, 55), "iii": (28, 41), "iv": (10, 28), "v": (-30, 10), "vi": (-90, -30)}


def lab_of(R) -> np.ndarray:
    shape = colour.SpectralShape(400, 700, 10)
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    ill = colour.SDS_ILLUMINANTS["D65"].copy().align(shape)
    xyz = colour.msds_to_XYZ(np.atleast_2d(R), cmfs, ill, method="Integration", shape=shape) / 100
    return colour.XYZ_to_Lab(xyz, colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"])


def calibration(name) -> dict:
    return tomllib.loads((MODELS / f"{name}.toml").read_text())["calibration"]


def phantom_lab(name) -> np.ndarray:
    w = calibration(name)["specular_weight"]
    props = load_phantom(name).optical_properties(torch.tensor(WL, dtype=torch.float64))
    res = reflectance(props, "km-calibrated", "collimated")
    return lab_of((res.diffuse + w * res.specular).reshape(1, -1).numpy())[0]


def ita(lab) -> float:
    return math.degrees(math.atan2(lab[0] - 50.0, lab[2]))


def test_listed():
    names = list_phantoms()
    for n in ["skin-physiological", "skin-caucasian", "skin-chinese", "skin-african"] + [
        f"fitzpatrick-{r}" for r in ROMAN
    ]:
        assert n in names


@pytest.mark.parametrize("group,name", [("CA", "skin-caucasian"), ("CN", "skin-chinese"), ("AF", "skin-african")])
def test_group_phantom_within_1_de00_of_the_issa_median(group, name):
    target = json.loads(DATA.read_text())["groups"][group]["median_lab"]
    de = float(colour.delta_E(phantom_lab(name), np.array(target), method="CIE 2000"))
    assert de <= 1.0, (name, de)


def test_group_medians_file_matches_the_issue_values():
    """The stored medians agree with the values quoted in issue 12 (rounded to 0.1)."""
    quoted = {"CA": (60.5, 10.1, 14.7), "CN": (58.8, 9.7, 15.9), "AF": (38.9, 10.2, 14.7)}
    groups = json.loads(DATA.read_text())["groups"]
    for g, q in quoted.items():
        assert np.allclose(groups[g]["median_lab"], q, atol=0.06), g


@pytest.mark.parametrize("roman", ROMAN)
def test_fitzpatrick_ita_in_its_class(roman):
    lo, hi = ITA_CLASS[roman]
    a = ita(phantom_lab(f"fitzpatrick-{roman}"))
    assert lo < a <= hi, (roman, a)


def test_fitzpatrick_melanin_rises_with_type():
    mel = [load_phantom(f"fitzpatrick-{r}").layer("living_epidermis").melanin for r in ROMAN]
    assert mel == sorted(mel) and mel[-1] > 4 * mel[0]


def test_fitzpatrick_colour_inside_the_issa_class_range(shared_dir):
    """Each phantom's L*, a*, b* lie inside the 2.5–97.5 % range of the ISSA spectra of its ITA° class (II–VI;
    ISSA has too few spectra in class I, see the phantom's [calibration] note)."""
    from skinoptics.inversion.data import load_issa

    d = load_issa(shared_dir / "data" / "skin_spectra" / "issa_dev.csv")
    lab = lab_of(d.reflectance)
    angles = np.degrees(np.arctan2(lab[:, 0] - 50, lab[:, 2]))
    for roman in ROMAN[1:]:
        lo, hi = ITA_CLASS[roman]
        sel = lab[(angles > lo) & (angles <= hi)] if roman != "vi" else lab[angles <= hi]
        p_lo, p_hi = np.percentile(sel, [2.5, 97.5], 0)
        ph = phantom_lab(f"fitzpatrick-{roman}")
        assert np.all((ph >= p_lo) & (ph <= p_hi)), (roman, ph, p_lo, p_hi)


@pytest.mark.parametrize(
    "name", ["skin-caucasian", "skin-chinese", "skin-african"] + [f"fitzpatrick-{r}" for r in ROMAN]
)
def test_calibrated_concentrations_inside_cited_ranges(name):
    """Every chromophore of the calibrated phantoms is inside its registry range (the papillary-dermis blood inside
    Jacques 2013's 0.2–7 % dermal average), and the scattering inside the cited law ranges."""
    from skinoptics.spectra import SCATTERING_RANGES

    m = load_phantom(name)
    mel = m.layer("living_epidermis").melanin
    lo, hi = CHROMOPHORES["melanin"].physiological
    assert lo <= mel <= hi and lo <= m.layer("basal_layer").melanin <= hi
    assert 0.002 <= m.layer("papillary_dermis").blood <= 0.07
    assert 0.4 <= m.layer("papillary_dermis").so2 <= 0.98
    for layer in m.layers:
        if layer.group in SCATTERING_RANGES:
            for k, (a, b) in SCATTERING_RANGES[layer.group].items():
                assert a <= getattr(layer.scattering, k) <= b, (layer.name, k)


def _write(tmp_path, text) -> str:
    f = tmp_path / "bad-phantom.toml"
    f.write_text(text)
    return str(f)


def test_bad_definitions_name_file_and_field(tmp_path):
    cases = [
        ('[phantom]\nextends = "skin-physiological"\n[overrides.living_epidermis]\nmelanine = 0.1\n', "melanine"),
        ('[phantom]\nextends = "skin-physiological"\n[overrides.living_epidermis]\nmelanin = 1.5\n', "melanin"),
        ('[phantom]\nextends = "skin-physiological"\n[overrides.papillary_dermis]\nso2 = -0.1\n', "so2"),
        ('[phantom]\nextends = "skin-physiological"\ncolour = "pink"\n', "colour"),
        (
            '[phantom]\nname = "x"\n[[layers]]\nname = "a"\nthickness_mm = 0.1\nmus_per_mm = 1.0\n'
            "beta_carotene_g_per_L = -1.0\n",
            "beta_carotene_g_per_L",
        ),
    ]
    for text, field in cases:
        with pytest.raises(ValidationError) as exc:
            load_phantom(_write(tmp_path, text))
        msg = str(exc.value)
        assert "bad-phantom.toml" in msg and field in msg, msg
