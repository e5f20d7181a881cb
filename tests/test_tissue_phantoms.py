"""Built-in phantoms: the VCT-Derma Table 2 calibration at 600 nm, the variants, and loader errors on bad files."""

import pytest
import torch

from skinoptics import list_phantoms, load_phantom
from skinoptics.errors import SkinOpticsError, ValidationError

# VCT-Derma paper, Table 2 (ARCHITECTURE.md §3): thickness [µm], mus [1/mm], mua [1/mm], g, n at 600 nm
TABLE2 = {
    "stratum_corneum": (20, 100, 0.02, 0.90, 1.53),
    "living_epidermis": (80, 40, 0.015, 0.85, 1.34),
    "papillary_dermis": (150, 30, 0.07, 0.80, 1.40),
    "upper_blood_net_dermis": (80, 35, 0.10, 0.90, 1.39),
    "dermis": (1500, 20, 0.07, 0.76, 1.40),
    "deep_blood_net_dermis": (170, 35, 0.10, 0.95, 1.39),
}
LESION = dict(thickness_um=1000, n=1.70, mua=1 / 0.1)  # absorption depth 0.1 mm


def test_builtins_listed():
    names = list_phantoms()
    for n in ["vct-derma-model1", "vct-derma-model2"] + [
        f"fitzpatrick-{r}" for r in ("i", "ii", "iii", "iv", "v", "vi")
    ]:
        assert n in names and names[n]


@pytest.mark.parametrize("name", ["vct-derma-model1", "vct-derma-model2"])
def test_table2_at_600nm_within_5_percent(name):
    rows = {r["layer"]: r for r in load_phantom(name).table(600.0)}
    for layer, (t_um, mus, mua, g, n) in TABLE2.items():
        r = rows[layer]
        assert r["thickness_mm"] * 1000 == pytest.approx(t_um, rel=1e-12)
        assert r["mus_per_mm"] == pytest.approx(mus, rel=0.05), layer
        assert r["mua_per_mm"] == pytest.approx(mua, rel=0.05), layer
        assert r["g"] == pytest.approx(g, rel=0.05), layer
        assert r["n"] == pytest.approx(n, rel=1e-12), layer
    les = rows["lesion"]
    assert les["thickness_mm"] * 1000 == pytest.approx(LESION["thickness_um"])
    assert les["n"] == pytest.approx(LESION["n"])
    assert les["mua_per_mm"] == pytest.approx(LESION["mua"], rel=0.05)


def test_model1_is_grey_and_model2_is_not():
    w = torch.linspace(400, 700, 7, dtype=torch.float64)
    p1 = load_phantom("vct-derma-model1").optical_properties(w)
    assert torch.allclose(p1.mua, p1.mua[:1].expand_as(p1.mua)) and torch.allclose(p1.mus, p1.mus[:1].expand_as(p1.mus))
    p2 = load_phantom("vct-derma-model2").optical_properties(w)
    # melanin and blood make the epidermis and the blood nets absorb more in the blue than in the red
    assert bool((p2.mua[0, [0, 1, 3, 5]] > 3 * p2.mua[-1, [0, 1, 3, 5]]).all())
    assert bool((p2.mus[0] > p2.mus[-1]).all())  # scattering falls with wavelength


def test_model2_lesion_is_eumelanin():
    m = load_phantom("vct-derma-model2")
    assert m.lesion.eumelanin_ratio == 1.0 and m.lesion.melanin == pytest.approx(0.2702)


def test_load_by_path(tmp_path):
    src = (load_phantom.__globals__["_builtin_dir"]() / "vct-derma-model1.toml").read_text()
    f = tmp_path / "mine.toml"
    f.write_text(src)
    assert load_phantom(str(f)).layer_names == load_phantom("vct-derma-model1").layer_names


GOOD_LAYER = """
[[layers]]
name = "epi"
thickness_mm = 0.1
n = 1.4
g = 0.8
mus_per_mm = 10.0
"""


@pytest.mark.parametrize(
    "body,match",
    [
        (
            GOOD_LAYER.replace("thickness_mm = 0.1", "thickness_mm = -0.1"),
            r"layer 'epi': field 'thickness_mm': value -0\.1",
        ),
        (GOOD_LAYER.replace("thickness_mm = 0.1", "thickness_mm = nan"), r"field 'thickness_mm': value nan"),
        (GOOD_LAYER.replace("g = 0.8", "g = 1.2"), r"field 'g': value 1\.2.*\(-1, 1\)"),
        (GOOD_LAYER.replace("n = 1.4", "n = 0.8"), r"field 'n': value 0\.8.*\[1, inf\)"),
        (GOOD_LAYER + "melanin = 1.5\n", r"field 'melanin': value 1\.5.*\[0, 1\]"),
        (GOOD_LAYER + "melanin = 0.6\nblood = 0.6\n", r"sum ≤ 1"),
        (GOOD_LAYER + "melanine = 0.1\n", r"field 'melanine'.*unknown"),
        (GOOD_LAYER + "[maps]\nm = ['nolayer.melanin']\n", r"nolayer"),
        (
            GOOD_LAYER.replace("mus_per_mm = 10.0", "scattering = { a_prime_per_mm = 1.0, f_ray = 1.5, b_mie = 1.0 }"),
            r"scattering\.f_ray",
        ),
        ("[phantom]\nextends = 'vct-derma-model2'\n[overrides.dermiss]\nblood = 0.1\n", r"overrides.*dermiss"),
        (
            "[phantom]\nextends = 'vct-derma-model2'\n[overrides.dermis]\nblood = 2.0\n",
            r"layer 'dermis': field 'blood'",
        ),
        ("[[layers]]\nname = 'x'\n", r"thickness_mm.*required"),
        ("[layerz]\n", r"layerz"),
    ],
)
def test_loader_errors_name_file_layer_field(tmp_path, body, match):
    f = tmp_path / "bad_phantom.toml"
    f.write_text(body)
    with pytest.raises(ValidationError, match=match) as info:
        load_phantom(str(f))
    assert "bad_phantom.toml" in str(info.value)


def test_loader_rejects_invalid_toml_and_missing(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("[[layers]\nname=")
    with pytest.raises(SkinOpticsError, match="broken.toml"):
        load_phantom(str(f))
    with pytest.raises(ValidationError, match="built-in phantom"):
        load_phantom("no-such-phantom")
