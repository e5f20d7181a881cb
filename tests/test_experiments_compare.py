"""ΔE tool: CIEDE2000 between image ROIs against Sharma et al. (2005) Table 1; ROI parsing; CLI."""

import argparse
import json
from pathlib import Path

import colour
import numpy as np
import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError
from skinoptics.experiments.compare import add_parser, compare_images, parse_roi
from skinoptics.imaging.io import write_png

SHARMA = Path(__file__).parent / "data" / "camera_ciede2000_sharma2005.txt"
D65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
# Table 1 pairs (1-based) whose two colours both lie inside the sRGB gamut (checked below); pairs 1-6 (saturated
# blue at L* 50) and 28 (green-cyan at L* 35) do not.
IN_GAMUT = [7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 29, 30, 31, 32, 33, 34]
# Pairs 10 and 14 sit exactly on the 180° hue-difference discontinuity that Sharma's pairs 9-16 probe (|h1' - h2'|
# = 180° to the table's 4 decimals): a round trip through sRGB with ~1e-13 rounding may land on either side, so for
# them the tool must give one of the two published values on either side of the boundary (pairs 9/11, 13/15).
BOUNDARY = {10: (7.1792, 7.2195), 14: (4.8045, 4.7461)}


def lab_to_srgb(lab):
    """CIELAB (D65) → sRGB in [0, 1] through colour-science, the exact inverse of the tool's sRGB → XYZ → Lab.

    colour's ``XYZ_to_sRGB`` uses IEC 61966-2-1's 4-decimal XYZ→RGB matrix, which is not the exact inverse of its
    RGB→XYZ matrix (a ~1e-3 L*a*b* round-trip error that flips the hue branch of Sharma's pairs 9-15), so the test
    inverts the forward matrix itself.
    """
    xyz = colour.Lab_to_XYZ(np.asarray(lab, float), D65)
    linear = np.linalg.solve(colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ, xyz)
    return colour.cctf_encoding(linear, function="sRGB")


def uniform(rgb, h=4, w=5):
    return torch.tensor(rgb, dtype=torch.float64).view(1, 3, 1, 1).expand(1, 3, h, w).clone()


@pytest.fixture(scope="module")
def sharma():
    return np.loadtxt(SHARMA)


def cli(argv):
    parser = argparse.ArgumentParser(prog="skinoptics")
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_identical_images_zero():
    rng = np.random.default_rng(0)
    img = torch.tensor(rng.uniform(0, 1, (1, 3, 6, 7)))
    r = compare_images(img, img.clone())
    assert r["delta_e2000"] == 0.0
    assert r["per_pixel"] == {"n": 42, "mean": 0.0, "median": 0.0, "p95": 0.0, "max": 0.0}
    assert r["roi_a"] == r["roi_b"] == [0, 7, 0, 6]
    json.dumps(r)


@pytest.mark.parametrize("pair", IN_GAMUT)
def test_sharma_pairs_through_srgb(sharma, pair):
    row = sharma[pair - 1]
    rgb1, rgb2 = lab_to_srgb(row[:3]), lab_to_srgb(row[3:6])
    for rgb in (rgb1, rgb2):
        assert (rgb >= 0).all() and (rgb <= 1).all(), f"pair {pair} is not in the sRGB gamut"
    r = compare_images(uniform(rgb1), uniform(rgb2))
    if pair in BOUNDARY:
        assert min(abs(r["delta_e2000"] - v) for v in BOUNDARY[pair]) < 1e-3
        return
    assert r["delta_e2000"] == pytest.approx(row[6], abs=1e-3)
    assert r["per_pixel"]["mean"] == pytest.approx(row[6], abs=1e-3)
    assert r["per_pixel"]["p95"] == pytest.approx(row[6], abs=1e-3)
    np.testing.assert_allclose(r["mean_lab_a"], row[:3], atol=1e-6)
    np.testing.assert_allclose(r["mean_lab_b"], row[3:6], atol=1e-6)


def test_rois_select_the_right_region(sharma):
    # A: left half colour 1 of pair 17, right half colour 2; B: uniform colour 2 of a different size.
    row = sharma[16]
    rgb1, rgb2 = lab_to_srgb(row[:3]), lab_to_srgb(row[3:6])
    a = torch.cat([uniform(rgb1, 4, 3), uniform(rgb2, 4, 3)], dim=-1)  # W = 6, H = 4
    b = uniform(rgb2, 5, 9)
    right = compare_images(a, b, roi_a="3:6,0:4", roi_b="0:3,1:5")
    assert right["delta_e2000"] == pytest.approx(0.0, abs=1e-9)
    left = compare_images(a, b, roi_a="0:3,0:4", roi_b="2:5,0:4")
    assert left["delta_e2000"] == pytest.approx(row[6], abs=1e-3)
    assert left["per_pixel"]["median"] == pytest.approx(row[6], abs=1e-3)
    # different ROI sizes: mean colour only
    whole = compare_images(a, b, roi_a="0:3,0:4", roi_b="0:9,0:5")
    assert whole["delta_e2000"] == pytest.approx(row[6], abs=1e-3)
    assert whole["per_pixel"] is None and "differ" in whole["per_pixel_note"]
    # roi_b defaults to roi_a
    assert compare_images(a, a, roi_a="0:3,0:4")["roi_b"] == [0, 3, 0, 4]


def test_mean_colour_is_mean_xyz():
    # Half black, half white: the mean colour is Y = 0.5 (linear light), L* = 116·0.5^(1/3) − 16 = 76.07.
    a = torch.cat([uniform([0.0, 0.0, 0.0], 2, 2), uniform([1.0, 1.0, 1.0], 2, 2)], dim=-1)
    r = compare_images(a, a)
    assert r["mean_lab_a"][0] == pytest.approx(116 * 0.5 ** (1 / 3) - 16, abs=1e-3)
    assert r["mean_xyz_a"][1] == pytest.approx(0.5, abs=1e-4)


def test_parse_roi():
    assert parse_roi("10:20,5:15") == (10, 20, 5, 15)
    assert parse_roi(" 0 : 4 , 1 : 3 ") == (0, 4, 1, 3)
    assert parse_roi((1, 2, 3, 4)) == (1, 2, 3, 4)


@pytest.mark.parametrize(
    "bad", ["10:20", "10-20,5:15", "a:b,c:d", "1.5:3,0:2", "20:10,0:5", "0:5,3:3", "-1:4,0:2", "", "1:2,3:4,5:6"]
)
def test_raise_exception_roi_parse(bad):
    with pytest.raises(ValidationError, match="field 'roi_a'.*x0:x1,y0:y1"):
        parse_roi(bad, field="roi_a")


def test_raise_exception_roi_outside_image():
    img = uniform([0.5, 0.5, 0.5], 4, 5)
    with pytest.raises(ValidationError, match="field 'roi_b'.*x1 <= 5, y1 <= 4"):
        compare_images(img, img, roi_a="0:2,0:2", roi_b="0:6,0:2")
    with pytest.raises(ValidationError, match="field 'roi_a'"):
        compare_images(img, img, roi_a=(0, 2, 0))


def test_raise_exception_missing_file(tmp_path):
    img = uniform([0.5, 0.5, 0.5])
    write_png(tmp_path / "a.png", img)
    with pytest.raises(FileNotFoundError, match="image B: file not found.*nope.png"):
        compare_images(tmp_path / "a.png", tmp_path / "nope.png")


@pytest.mark.parametrize("keep", [0, 8, 20, 40, 200])
def test_raise_exception_truncated_png(tmp_path, keep, capsys):
    """Issue 25 item 10: a truncated PNG gets an error naming the image and the file, never a raw traceback."""
    from skinoptics.experiments.compare import run

    img = uniform([0.5, 0.4, 0.3])
    write_png(tmp_path / "a.png", img)
    data = (tmp_path / "a.png").read_bytes()
    (tmp_path / "b.png").write_bytes(data[: min(keep, len(data) // 2)])
    with pytest.raises(ValidationError, match=r"field 'image B'.*b\.png.*a complete, readable image file"):
        compare_images(tmp_path / "a.png", tmp_path / "b.png")
    args = argparse.Namespace(
        image_a=str(tmp_path / "a.png"), image_b=str(tmp_path / "b.png"), roi=None, roi_a=None, roi_b=None, json=False
    )
    assert run(args) == 2 and "b.png" in capsys.readouterr().err


def test_raise_exception_bad_images():
    good = uniform([0.5, 0.5, 0.5])
    with pytest.raises(ShapeError, match="image B"):
        compare_images(good, torch.zeros(2, 3, 4, 5, dtype=torch.float64))
    with pytest.raises(ShapeError, match="image A"):
        compare_images(torch.zeros(4, 4, 5, dtype=torch.float64), good)
    with pytest.raises(ValidationError, match="field 'image A'.*\\[0, 1\\]"):
        compare_images(good * 3, good)
    nan = good.clone()
    nan[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValidationError, match="field 'image B'.*non-finite"):
        compare_images(good, nan)


def test_png_files_and_cli(tmp_path, capsys, sharma):
    row = sharma[19]  # pair 20, ΔE00 19.4535
    a = torch.cat([uniform(lab_to_srgb(row[:3]), 4, 4), uniform(lab_to_srgb(row[3:6]), 4, 4)], dim=-1)
    write_png(tmp_path / "a.png", a)
    write_png(tmp_path / "b.png", a)
    assert cli(["compare", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["delta_e2000"] == 0.0 and r["per_pixel"]["max"] == 0.0
    # Left half of A vs right half of B: ΔE of the pair up to 8-bit quantisation (about 0.2 ΔE00 at most here).
    assert (
        cli(["compare", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--roi-a", "0:4,0:4", "--roi-b", "4:8,0:4"])
        == 0
    )
    out = capsys.readouterr().out
    assert "ΔE00 of the mean colours" in out and "per-pixel" in out and "0:4,0:4" in out and "4:8,0:4" in out
    value = float(out.split("ΔE00 of the mean colours:")[1].split()[0])
    assert value == pytest.approx(row[6], abs=0.3)
    # --roi sets both ROIs
    assert cli(["compare", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--roi", "0:4,0:4", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["delta_e2000"] == 0.0


def test_cli_errors(tmp_path, capsys):
    write_png(tmp_path / "a.png", uniform([0.5, 0.5, 0.5]))
    assert cli(["compare", str(tmp_path / "a.png"), str(tmp_path / "missing.png")]) == 2
    assert "missing.png" in capsys.readouterr().err
    assert cli(["compare", str(tmp_path / "a.png"), str(tmp_path / "a.png"), "--roi-a", "3:1,0:2"]) == 2
    assert "roi_a" in capsys.readouterr().err
