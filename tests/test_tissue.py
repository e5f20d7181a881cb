"""Tissue model: optical-property assembly, maps, lesion insertion, validation of bad input."""

import math

import pytest
import torch

from skinoptics import spectra
from skinoptics.errors import ShapeError, ValidationError, WavelengthRangeError
from skinoptics.spectra import ScatteringLaw
from skinoptics.tissue import Layer, Lesion, OpticalProperties, SkinModel, load_phantom

W = torch.tensor([450.0, 550.0, 600.0, 650.0], dtype=torch.float64)


def two_layer(**kw):
    top = Layer(
        "top",
        0.1,
        n=1.4,
        g=0.8,
        scattering=ScatteringLaw(5.0, 0.3, 0.7),
        melanin=0.05,
        eumelanin_ratio=0.7,
        beta_carotene_g_per_L=1e-3,
        **kw,
    )
    bot = Layer("bottom", 1.0, n=1.38, g=0.85, mus_per_mm=20.0, blood=0.04, so2=0.6, baseline=1.0, water=0.6)
    les = Lesion("lesion", 0.3, n=1.6, g=0.8, mus_per_mm=15.0, melanin=0.2)
    return SkinModel(
        "test",
        (top, bot),
        lesion=les,
        n_above=1.0,
        n_below=1.45,
        map_aliases={"melanin": ("top.melanin",), "blood": ("bottom.blood",)},
    )


def test_mua_is_the_sum_of_chromophores():
    m = two_layer()
    p = m.optical_properties(W)
    assert p.mua.shape == (4, 2) and p.mua.dtype == torch.float64
    top = 0.05 * (0.7 * spectra.eumelanin(W) + 0.3 * spectra.pheomelanin(W)) + 1e-3 * spectra.beta_carotene(W)
    bot = 0.04 * spectra.blood(W, 0.6) + spectra.skin_baseline(W) + 0.6 * spectra.water(W)
    assert torch.allclose(p.mua[:, 0], top, rtol=1e-12)
    assert torch.allclose(p.mua[:, 1], bot, rtol=1e-12)
    assert torch.allclose(p.mus[:, 0], spectra.reduced_scattering(W, 5.0, 0.3, 0.7) / 0.2, rtol=1e-12)
    assert torch.allclose(p.mus[:, 1], torch.full_like(W, 20.0))
    assert torch.equal(p.thickness[0], torch.tensor([0.1, 1.0], dtype=torch.float64))
    assert float(p.n_below[0]) == 1.45 and p.layer_names == ("top", "bottom")


def test_dtype_follows_wavelengths():
    p = two_layer().optical_properties(W.float())
    assert p.mua.dtype == torch.float32


def test_maps_override_per_pixel_and_are_differentiable():
    m = two_layer()
    blood = torch.full((2, 3, 4), 0.04, dtype=torch.float64, requires_grad=True)
    p = m.optical_properties(W, {"blood": blood})
    assert p.mua.shape == (2, 3, 4, 4, 2)
    ref = m.optical_properties(W)
    assert torch.allclose(p.mua[1, 2, 3], ref.mua)
    p.mua[..., 1].sum().backward()
    # d mua / d blood = whole-blood absorption at so2 = 0.6, summed over the wavelengths
    assert torch.allclose(blood.grad, torch.full_like(blood, float(spectra.blood(W, 0.6).sum())))


def test_maps_tensor_with_names_equals_dict():
    m = two_layer()
    t = torch.rand(1, 2, 2, 3, dtype=torch.float64) * 0.05
    a = m.optical_properties(W, t, map_names=["melanin", "blood"])
    b = m.optical_properties(W, {"melanin": t[:, 0], "blood": t[:, 1]})
    assert torch.equal(a.mua, b.mua)


def test_lesion_insertion_replaces_tissue():
    m = two_layer()
    p = m.optical_properties(W, lesion_depth_mm=0.05)
    # top spans 0–0.1 mm, bottom 0.1–1.1 mm; the lesion spans 0.05–0.35 mm: 0.05 of top stays above it, the
    # rest of top and 0.25 of bottom are replaced, 0.75 of bottom stays below
    assert p.layer_names == ("top", "lesion", "bottom:below_lesion")
    assert torch.allclose(p.thickness[0], torch.tensor([0.05, 0.3, 0.75], dtype=torch.float64))
    assert float(p.n[0, 1]) == 1.6
    assert float(p.thickness[0].sum()) == pytest.approx(m.total_thickness_mm)


def test_lesion_cut_at_stack_bottom():
    m = two_layer()
    p = m.optical_properties(W, lesion_depth_mm=0.9, lesion_thickness_mm=1.0)
    assert float(p.thickness[0].sum()) == pytest.approx(1.1)
    assert float(p.thickness[0, p.layer_names.index("lesion")]) == pytest.approx(0.2)


def test_lesion_mask_map():
    m = two_layer()
    mask = torch.tensor([[[0.0, 1.0]]], dtype=torch.float64)
    depth = torch.full((1, 1, 2), 0.2, dtype=torch.float64)
    p = m.optical_properties(W, {"lesion_mask": mask, "lesion_depth_mm": depth})
    assert p.thickness.shape == (1, 1, 2, 4, 5)
    assert float(p.thickness[0, 0, 0, 0, 2]) == 0.0  # no lesion where the mask is 0
    assert float(p.thickness[0, 0, 1, 0, 2]) == pytest.approx(0.3)
    assert torch.allclose(p.thickness[..., 0, :].sum(-1), torch.full((1, 1, 2), 1.1, dtype=torch.float64))


def test_lesion_depth_gradient():
    m = two_layer()
    d = torch.tensor(0.2, dtype=torch.float64, requires_grad=True)
    p = m.optical_properties(W, lesion_depth_mm=d, compact=False)
    # the slab of 'bottom' above the lesion grows one-for-one with the depth
    p.thickness[0, 1].backward()
    assert float(d.grad) == pytest.approx(1.0)


def test_lesion_properties():
    lp = two_layer().lesion_properties(W)
    assert lp.mua.shape == (4, 1)
    assert torch.allclose(lp.mua[:, 0], 0.2 * spectra.eumelanin(W))


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "field,value,match",
    [
        ("thickness_mm", -0.1, "thickness_mm"),
        ("thickness_mm", math.nan, "thickness_mm"),
        ("g", 1.0, r"\(-1, 1\)"),
        ("g", -1.2, "'g'"),
        ("n", 0.9, "'n'"),
        ("melanin", 1.2, r"\[0, 1\]"),
        ("blood", -0.01, "'blood'"),
        ("so2", 1.5, "'so2'"),
        ("water", 2.0, "'water'"),
        ("eumelanin_ratio", -0.1, "eumelanin_ratio"),
    ],
)
def test_layer_rejects_bad_values(field, value, match):
    kw = dict(name="epi", thickness_mm=0.1, n=1.4, g=0.8, mus_per_mm=10.0)
    kw[field] = value
    with pytest.raises(ValidationError, match=match) as info:
        Layer(**kw)
    assert "epi" in str(info.value)


def test_volume_fractions_must_not_exceed_one():
    with pytest.raises(ValidationError, match="sum"):
        Layer("x", 0.1, mus_per_mm=10.0, melanin=0.5, blood=0.3, water=0.3)


def test_scattering_required():
    with pytest.raises(ValidationError, match="scattering"):
        Layer("x", 0.1)


def test_map_errors():
    m = two_layer()
    ok = torch.full((1, 2, 2), 0.01, dtype=torch.float64)
    with pytest.raises(ValidationError, match="unknown|one of"):
        m.optical_properties(W, {"melanine": ok})
    with pytest.raises(ValidationError, match="dermis"):
        m.optical_properties(W, {"dermis.blood": ok})
    with pytest.raises(ValidationError, match=r"maps\['blood'\].*1\.5"):
        m.optical_properties(W, {"blood": torch.full((1, 2, 2), 1.5, dtype=torch.float64)})
    with pytest.raises(ValidationError, match="nan"):
        m.optical_properties(W, {"blood": torch.full((1, 2, 2), math.nan, dtype=torch.float64)})
    with pytest.raises(ShapeError, match=r"\(B, H, W\)"):
        m.optical_properties(W, {"blood": torch.zeros(2, 2)})
    with pytest.raises(ShapeError, match="share"):
        m.optical_properties(W, {"blood": ok, "melanin": torch.zeros(1, 3, 3)})
    with pytest.raises(ShapeError, match="map_names"):
        m.optical_properties(W, torch.zeros(1, 2, 3, 3))
    with pytest.raises(ValidationError, match="sum"):
        m.optical_properties(W, {"blood": torch.full((1, 2, 2), 0.5, dtype=torch.float64)})  # + water 0.6
    with pytest.raises(ValidationError, match="lesion_depth_mm"):
        m.optical_properties(W, lesion_depth_mm=5.0)
    with pytest.raises(ValidationError, match="lesion_depth_mm"):
        m.optical_properties(W, lesion_depth_mm=-0.1)


def test_wavelength_errors():
    m = two_layer()
    with pytest.raises(WavelengthRangeError, match="wavelength"):
        m.optical_properties(torch.tensor([200.0, 500.0], dtype=torch.float64))
    with pytest.raises(ShapeError):
        m.optical_properties(torch.zeros(2, 2, dtype=torch.float64) + 500)
    with pytest.raises(ValidationError):
        m.optical_properties(torch.tensor([math.nan], dtype=torch.float64))
    # explicit extrapolation is allowed
    m.optical_properties(torch.tensor([1050.0], dtype=torch.float64), extrapolate=True)


def test_model_level_errors():
    lay = Layer("a", 0.1, mus_per_mm=1.0)
    with pytest.raises(ValidationError, match="unique"):
        SkinModel("x", (lay, lay))
    with pytest.raises(ValidationError, match="n_above"):
        SkinModel("x", (lay,), n_above=0.5)
    with pytest.raises(ValidationError, match="map target"):
        SkinModel("x", (lay,), map_aliases={"m": ("nolayer.melanin",)})
    with pytest.raises(ValidationError, match="lesion"):
        SkinModel("x", (lay,)).optical_properties(W, lesion_depth_mm=0.05)


def test_optical_properties_contract_validation():
    with pytest.raises(ValidationError, match="mua"):
        OpticalProperties.from_tensors(torch.tensor([[-1.0]]), 1.0, 0.5, 1.4, torch.tensor([1.0]))
    with pytest.raises(ValidationError, match="n_below"):
        OpticalProperties.from_tensors(torch.tensor([[1.0]]), 1.0, 0.5, 1.4, torch.tensor([1.0]), n_below=0.5)
    with pytest.raises(ValidationError, match="thickness"):
        OpticalProperties.from_tensors(torch.ones(1, 2), 1.0, 0.5, 1.4, torch.tensor([math.inf, 1.0]))
    with pytest.raises(ShapeError):
        OpticalProperties.from_tensors(torch.ones(3, 2), 1.0, 0.5, 1.4, torch.ones(3))
    p = OpticalProperties.from_tensors(torch.ones(1, 2), 1.0, 0.5, 1.4, torch.tensor([1.0, math.inf]))
    assert p.musp.shape == (1, 2)


def test_immersion_medium():
    m = load_phantom("vct-derma-model2").with_media(n_above=1.47)
    assert float(m.optical_properties(W).n_above[0]) == 1.47
    with pytest.raises(ValidationError):
        m.with_media(n_above=0.9)
