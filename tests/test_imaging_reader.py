"""Virtual ABCD colour reader: reference colours, colour counts, masks and input errors."""

import numpy as np
import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError
from skinoptics.imaging.reader import (
    COLOUR_NAMES,
    DEFAULT_MAX_DELTA_E,
    OUTSIDE,
    REFERENCE_LAB,
    REFERENCE_SRGB,
    REFERENCE_SRGB_8BIT,
    UNCLASSIFIED,
    ReaderResult,
    classify_colours,
)

LIGHT_BROWN, DARK_BROWN, BLUE_GREY = (COLOUR_NAMES.index(n) for n in ("light brown", "dark brown", "blue-grey"))


def patch(rgb, h=8, w=8, dtype=torch.float64):
    """A uniform (1, 3, h, w) sRGB patch."""
    return torch.tensor(rgb, dtype=dtype).view(1, 3, 1, 1).expand(1, 3, h, w).clone()


def test_reference_table_is_the_published_one():
    # Kasmi & Mokrani (2016) 8-bit sRGB values as independent implementations reproduce them (issue 12), ABCD order.
    expected = [[197, 188, 217], [118, 21, 17], [163, 82, 16], [135, 44, 5], [113, 108, 139], [41, 31, 30]]
    np.testing.assert_array_equal(REFERENCE_SRGB_8BIT, expected)
    np.testing.assert_array_equal(REFERENCE_SRGB, np.array(expected) / 255.0)
    assert COLOUR_NAMES == ("white", "red", "light brown", "dark brown", "blue-grey", "black")
    # CIELAB from colour-science's own sRGB conversion (independent of the module's table).
    import colour

    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    lab = colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.array(expected) / 255.0, illuminant=d65), d65)
    np.testing.assert_allclose(REFERENCE_LAB, lab, atol=1e-9)
    # Hue of the browns and red in the red-orange range, blue-grey and white bluish (sanity of the table).
    hue = np.degrees(np.arctan2(lab[:, 2], lab[:, 1])) % 360
    assert 30 < hue[1] < 40 and 45 < hue[3] < 60 and 55 < hue[2] < 65 and 290 < hue[4] < 310


def test_white_is_judged_against_the_skin():
    skin = [0.45, 0.30, 0.22]  # dark skin (CIELAB ~ (36, 12, 16))
    paler = [0.55, 0.42, 0.36]  # lighter and less saturated than the skin: a scar-like area
    img = torch.cat([patch(paler, w=4), patch(skin, w=4)], dim=-1)
    lesion = torch.zeros(1, 1, 8, 8, dtype=torch.bool)
    lesion[..., :4] = True
    absolute = classify_colours(img, lesion)
    assert "white" not in absolute.colours()  # absolute palette: the pale area is far from (197, 188, 217)
    relative = classify_colours(img, lesion, skin=~lesion)
    assert relative.colours() == ["white"]
    # The same patch as skin: not white (no L* step); a small step below the threshold: not white either.
    same = classify_colours(patch(skin), skin=patch(skin))
    assert "white" not in same.colours()
    with pytest.raises(ValidationError, match="white_delta_l"):
        classify_colours(img, lesion, skin=~lesion, white_delta_l=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_reference_colours_classify_as_themselves(dtype):
    img = torch.tensor(REFERENCE_SRGB, dtype=dtype).T.reshape(1, 3, 1, 6)
    res = classify_colours(img, min_fraction=0.1)
    assert isinstance(res, ReaderResult)
    assert res.labels.shape == (1, 1, 6) and res.labels.dtype == torch.int64
    assert res.labels[0, 0].tolist() == list(range(6))
    assert float(res.delta_e.max()) < 0.05  # kornia's sRGB→Lab vs colour-science's table
    assert int(res.count[0]) == 6
    torch.testing.assert_close(res.fractions[0], torch.full((6,), 1 / 6, dtype=dtype))


def test_lab_input_space():
    lab = torch.tensor(REFERENCE_LAB).T.reshape(1, 3, 1, 6)
    res = classify_colours(lab, space="lab", min_fraction=0.1)
    assert res.labels[0, 0].tolist() == list(range(6))
    assert float(res.delta_e.max()) < 1e-9


def test_pure_brown_patch_counts_one_colour():
    # A mid brown, not the reference value itself (CIELAB ~ (43, 17, 31)).
    res = classify_colours(patch([0.55, 0.35, 0.20]))
    assert res.count.tolist() == [1]
    assert res.colours() == res.colour_names() == ["light brown"]
    assert bool((res.labels == LIGHT_BROWN).all())
    assert float(res.fractions[0, LIGHT_BROWN]) == 1.0
    assert float(res.unclassified_fraction[0]) == 0.0


def test_half_dark_brown_half_blue_grey_counts_two():
    img = torch.cat([patch([0.50, 0.20, 0.05], w=4), patch([0.42, 0.41, 0.52], w=4)], dim=-1)
    res = classify_colours(img)
    assert res.count.tolist() == [2]
    assert set(res.colours()) == {"dark brown", "blue-grey"}
    assert bool((res.labels[0, :, :4] == DARK_BROWN).all()) and bool((res.labels[0, :, 4:] == BLUE_GREY).all())
    torch.testing.assert_close(res.fractions[0, [DARK_BROWN, BLUE_GREY]], torch.tensor([0.5, 0.5], dtype=torch.float64))


def test_min_fraction_threshold():
    # 2 of 64 pixels blue-grey (3.1 %): below the default 5 %, counted at 3 %.
    img = patch([0.55, 0.35, 0.20])
    img[..., 0, :2] = torch.tensor([0.42, 0.41, 0.52], dtype=img.dtype).view(1, 3, 1)
    assert classify_colours(img).count.tolist() == [1]
    assert classify_colours(img, min_fraction=0.03).count.tolist() == [2]


def test_out_of_palette_is_unclassified():
    res = classify_colours(patch([0.0, 0.8, 0.0]))  # saturated green: ~43 ΔE00 from every reference
    assert bool((res.labels == UNCLASSIFIED).all())
    assert res.count.tolist() == [0]
    assert float(res.unclassified_fraction[0]) == 1.0
    assert float(res.delta_e.min()) > DEFAULT_MAX_DELTA_E
    # a wider cutoff takes it in
    assert classify_colours(patch([0.0, 0.8, 0.0]), max_delta_e=45).count.tolist() == [1]


def test_mask_excludes_skin_and_broadcasts():
    # lesion (dark brown) in the middle of skin-coloured pixels; batch of 2 with one (H, W) mask
    img = patch([0.90, 0.72, 0.65], w=8).repeat(2, 1, 1, 1)
    img[0, :, 2:6, 2:6] = torch.tensor([0.50, 0.20, 0.05], dtype=img.dtype).view(3, 1, 1)
    img[1, :, 2:6, 2:6] = torch.tensor([0.55, 0.35, 0.20], dtype=img.dtype).view(3, 1, 1)
    mask = torch.zeros(8, 8, dtype=torch.bool)
    mask[2:6, 2:6] = True
    unmasked = classify_colours(img)
    assert unmasked.count.tolist() == [2, 2]  # skin reads as white without a mask
    res = classify_colours(img, mask)
    assert res.count.tolist() == [1, 1]
    assert res.colours(0) == ["dark brown"] and res.colours(1) == ["light brown"]
    assert bool((res.labels[:, ~mask] == OUTSIDE).all())
    # same answer for (B, 1, H, W) and (B, H, W) masks, and for float weights
    for m in (mask[None, None].expand(2, 1, 8, 8), mask[None].expand(2, 8, 8), mask.double()):
        r = classify_colours(img, m)
        assert torch.equal(r.labels, res.labels) and torch.equal(r.fractions, res.fractions)


def test_soft_mask_weights_fractions():
    img = torch.cat([patch([0.50, 0.20, 0.05], h=1, w=1), patch([0.42, 0.41, 0.52], h=1, w=1)], dim=-1)
    res = classify_colours(img, torch.tensor([[0.75, 0.25]], dtype=torch.float64), min_fraction=0.3)
    torch.testing.assert_close(
        res.fractions[0, [DARK_BROWN, BLUE_GREY]], torch.tensor([0.75, 0.25], dtype=torch.float64)
    )
    assert res.colours() == ["dark brown"]


def test_to_dict_is_json_ready():
    import json

    d = classify_colours(patch([0.55, 0.35, 0.20])).to_dict()
    assert d["count"] == 1 and d["colours"] == ["light brown"]
    json.dumps(d)


def test_raise_exception_shape():
    with pytest.raises(ShapeError, match=r"\(B, 3, H, W\)"):
        classify_colours(torch.rand(3, 4, 4, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"\(B, 3, H, W\)"):
        classify_colours(torch.rand(1, 4, 4, 4, dtype=torch.float64))
    with pytest.raises(ShapeError, match="mask"):
        classify_colours(torch.rand(1, 3, 4, 4), torch.ones(1, 4, 5, dtype=torch.bool))
    with pytest.raises(ShapeError, match="mask"):
        classify_colours(torch.rand(2, 3, 4, 4), torch.ones(3, 4, 4, dtype=torch.bool))
    with pytest.raises(ShapeError, match="references"):
        classify_colours(torch.rand(1, 3, 4, 4), references=np.zeros((5, 3)))


def test_raise_exception_range():
    with pytest.raises(ValidationError, match="field 'image'.*\\[0, 1\\]"):
        classify_colours(patch([0.5, 1.2, 0.5]))
    with pytest.raises(ValidationError, match="field 'image'"):
        classify_colours(patch([-0.1, 0.5, 0.5]))
    with pytest.raises(ValidationError, match="field 'image L\\*'"):
        classify_colours(patch([120.0, 0.0, 0.0]), space="lab")
    with pytest.raises(ValidationError, match="field 'mask'"):
        classify_colours(patch([0.5, 0.5, 0.5]), torch.full((8, 8), 2.0))
    with pytest.raises(ValidationError, match="field 'mask'.*no lesion pixels"):
        classify_colours(patch([0.5, 0.5, 0.5]), torch.zeros(8, 8, dtype=torch.bool))
    with pytest.raises(ValidationError, match="field 'min_fraction'"):
        classify_colours(patch([0.5, 0.5, 0.5]), min_fraction=0.0)
    with pytest.raises(ValidationError, match="field 'max_delta_e'"):
        classify_colours(patch([0.5, 0.5, 0.5]), max_delta_e=-1.0)
    with pytest.raises(ValidationError, match="field 'space'"):
        classify_colours(patch([0.5, 0.5, 0.5]), space="hsv")


def test_nan_image_and_mask():
    img = patch([0.5, 0.5, 0.5])
    img[0, 1, 2, 3] = float("nan")
    with pytest.raises(ValidationError, match="field 'image'.*non-finite"):
        classify_colours(img)
    m = torch.ones(8, 8, dtype=torch.float64)
    m[0, 0] = float("nan")
    with pytest.raises(ValidationError, match="field 'mask'.*non-finite"):
        classify_colours(patch([0.5, 0.5, 0.5]), m)


def test_against_colour_science_nearest_reference():
    # Independent path: colour-science sRGB → Lab and colour.delta_E, brute force over all pixels and references.
    import colour

    rng = np.random.default_rng(3)
    rgb = rng.uniform(0, 1, (2, 3, 24, 24))
    rgb[:, :, :4] = np.round(rgb[:, :, :4] * 4) / 4  # some repeated colours (exercise the de-duplication)
    res = classify_colours(torch.tensor(rgb))
    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    lab = colour.XYZ_to_Lab(colour.sRGB_to_XYZ(rgb.transpose(0, 2, 3, 1), illuminant=d65), d65)
    de = colour.delta_E(lab[..., None, :], REFERENCE_LAB, method="CIE 2000")  # (B, H, W, 6)
    expected = np.where(de.min(-1) <= DEFAULT_MAX_DELTA_E, de.argmin(-1), UNCLASSIFIED)
    srt = np.sort(de, axis=-1)
    # kornia's and colour's sRGB → Lab differ by ~0.01: allow disagreement only within 0.1 ΔE00 of a boundary
    near = (srt[..., 1] - srt[..., 0] < 0.1) | (np.abs(srt[..., 0] - DEFAULT_MAX_DELTA_E) < 0.1)
    agree = res.labels.numpy() == expected
    assert agree[~near].all()
    assert agree.mean() > 0.99
    np.testing.assert_allclose(res.delta_e.numpy(), de.min(-1), atol=0.05)


def test_delta_e_is_nan_outside_mask():
    mask = torch.zeros(8, 8, dtype=torch.bool)
    mask[:2] = True
    res = classify_colours(patch([0.55, 0.35, 0.20]), mask)
    assert bool(torch.isnan(res.delta_e[0, 2:]).all()) and bool(torch.isfinite(res.delta_e[0, :2]).all())
