"""``skinoptics render``: the API behind it, the files it writes, and that it refuses to overwrite or half-write."""

import argparse

import numpy as np
import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.experiments import lesion_image as render_cmd
from skinoptics.imaging.io import read_png

pytestmark = pytest.mark.usefixtures("one_thread")

FAST = ["--size", "24", "--fov-mm", "3", "--wavelengths", "400:700:7"]


def cli(argv):
    """Parse and run through the module's own ``add_parser`` (the contract the main CLI uses)."""
    parser = argparse.ArgumentParser(prog="skinoptics")
    render_cmd.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["render", *argv])
    return args.func(args)


def files(folder):
    return sorted(p.name for p in folder.iterdir())


@pytest.mark.parametrize("shape", ["disk", "ellipse", "irregular"])
def test_api_shapes_make_a_dark_lesion(shape):
    res, maps = render_lesion_image(shape)
    img = res.image
    assert img.shape == (1, 3, 24, 24) and float(img.min()) >= 0 and float(img.max()) <= 1
    mask = maps["lesion_mask"]
    assert mask.shape == (24, 24) and mask[12, 12] == 1.0 and mask[0, 0] == 0.0
    # a melanin lesion just under the surface is darker than the skin around it, in every channel
    assert bool((img[0, :, 12, 12] < img[0, :, 0, 0]).all())


def render_lesion_image(shape, **kw):
    return render_cmd.render_lesion_image(
        shape=shape, pixels=24, field_of_view_mm=3.0, wavelengths="400:700:7", radius_mm=0.8, **kw
    )


def test_irregular_seed_reproducible():
    a = render_lesion_image("irregular", seed=1, lateral=False)[1]["lesion_mask"]
    b = render_lesion_image("irregular", seed=1, lateral=False)[1]["lesion_mask"]
    c = render_lesion_image("irregular", seed=2, lateral=False)[1]["lesion_mask"]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_pitch_or_field_of_view():
    _, m = render_cmd.render_lesion_image(pixels=(20, 30), pixel_pitch_mm=0.05, wavelengths="450:650:3", lateral=False)
    assert float(m["pixel_pitch_mm"]) == pytest.approx(0.05) and float(m["field_of_view_mm"]) == pytest.approx(1.5)
    assert m["lesion_mask"].shape == (20, 30)
    with pytest.raises(ValidationError):
        render_cmd.render_lesion_image(pixel_pitch_mm=0.05, field_of_view_mm=1.0)
    with pytest.raises(ValidationError):
        render_cmd.render_lesion_image(shape="star")


def test_cli_writes_png_linear_and_maps(tmp_path, capsys):
    out, lin, mp = tmp_path / "a.png", tmp_path / "a.npy", tmp_path / "a.npz"
    assert (
        cli(
            [
                "-o",
                str(out),
                "--linear",
                str(lin),
                "--maps",
                str(mp),
                "--phantom",
                "vct-derma-model2",
                "--depth-mm",
                "0.1",
                "--shape",
                "ellipse",
                "--semi-axes-mm",
                "1.0",
                "0.6",
                "--angle-deg",
                "30",
                "--clean",
                *FAST,
            ]
        )
        == 0
    )
    assert files(tmp_path) == ["a.npy", "a.npz", "a.png"]
    assert "wrote" in capsys.readouterr().out
    png = read_png(out)
    linear = np.load(lin)
    assert png.shape == (1, 3, 24, 24) and linear.shape == (1, 3, 24, 24) and linear.dtype == np.float64
    with np.load(mp) as z:
        assert z["lesion_mask"].shape == (24, 24)
        assert float(z["lesion_depth_mm"]) == 0.1 and str(z["shape"]) == "ellipse"
        assert z["wavelengths_nm"].shape == (7,)
    # the PNG is the sRGB encoding of the (clipped) linear image, to 8-bit rounding
    from skinoptics.imaging import srgb_encode

    expect = srgb_encode(torch.from_numpy(linear).clamp(0, 1))
    assert float((png - expect).abs().max()) <= 0.5 / 255 + 1e-9


def test_cli_tif_and_polarisation(tmp_path):
    a, b = tmp_path / "pol.png", tmp_path / "nonpol.png"
    assert cli(["-o", str(a), "--linear", str(tmp_path / "pol.tif"), *FAST]) == 0
    assert cli(["-o", str(b), "--non-polarised", *FAST]) == 0
    assert float(read_png(b).mean()) > float(read_png(a).mean())  # specular glare is added back
    assert (tmp_path / "pol.tif").stat().st_size > 0


def test_cli_refuses_to_overwrite_without_force(tmp_path, capsys):
    out, lin = tmp_path / "a.png", tmp_path / "a.npy"
    out.write_bytes(b"keep me")
    assert cli(["-o", str(out), "--linear", str(lin), *FAST]) == 2
    assert "--force" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me" and files(tmp_path) == ["a.png"]  # nothing written, not even a.npy
    assert cli(["-o", str(out), "--linear", str(lin), "--force", *FAST]) == 0
    assert read_png(out).shape == (1, 3, 24, 24) and lin.exists()


@pytest.mark.parametrize(
    "bad",
    [
        ["--wavelengths", "700:400:5"],
        ["--phantom", "vct-derma-model2", "--depth-mm", "5.0"],  # below the 2 mm stack
        ["--depth-mm", "0.1"],  # a lesion type sets its own depths
        ["--lesion", "no-such-lesion"],
        ["--linear", "{tmp}/x.txt"],
        ["--maps", "{tmp}/missing/m.npz"],
        ["--linear", "{tmp}/a.png"],  # same path as the PNG
        ["--size", "1", "2", "3"],
        ["--camera", "no such camera"],
    ],
)
def test_cli_errors_write_nothing(tmp_path, capsys, bad):
    argv = ["-o", str(tmp_path / "a.png"), *FAST] + [x.format(tmp=tmp_path) for x in bad]
    assert cli(argv) == 2
    assert "error" in capsys.readouterr().err
    assert files(tmp_path) == []


def test_cli_failed_write_leaves_nothing(tmp_path, monkeypatch):
    import skinoptics.imaging.io as io

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(io, "write_linear_image", broken)
    assert cli(["-o", str(tmp_path / "a.png"), "--linear", str(tmp_path / "a.npy"), *FAST]) == 2
    assert files(tmp_path) == []


def test_pitch_and_fov_are_exclusive(tmp_path):
    with pytest.raises(SystemExit):
        cli(["-o", str(tmp_path / "a.png"), "--pitch-mm", "0.1", "--fov-mm", "3"])


def test_registered_in_main_cli():
    from skinoptics import cli as main_cli

    assert render_cmd.__name__ in main_cli.COMMAND_MODULES, "the render command is not registered in skinoptics.cli"
    parser = main_cli.build_parser()
    args = parser.parse_args(["render", "-o", "x.png"])
    assert args.func is render_cmd.run


def test_default_grid_is_camera_matched_with_projected_quadrature():
    res, m = render_cmd.render_lesion_image(pixels=16, field_of_view_mm=3.0, lateral=False)
    assert m["wavelengths_nm"].shape == (12,) and str(m["quadrature"]) == "projected"
    assert str(m["method"]) == "km-calibrated"
    assert np.all(np.diff(m["wavelengths_nm"]) > 0)


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(wavelengths="camera:1"), "wavelengths"),
        (dict(wavelengths="camera:x"), "wavelengths"),
        (dict(wavelengths="camera:6", quadrature="trapezoid"), "quadrature"),
        (dict(wavelengths="400:700:5", quadrature="simpson"), "quadrature"),
    ],
)
def test_bad_camera_grid(kw, field):
    with pytest.raises(ValidationError) as e:
        render_cmd.render_lesion_image(pixels=8, field_of_view_mm=3.0, lateral=False, **kw)
    assert e.value.field == field


def test_default_render_is_calibrated_skin_with_a_library_lesion(tmp_path):
    """The default patient is the ISSA-calibrated skin with a compound nevus: brown (h_ab in the red-orange range,
    as objective colour extraction of pigmented lesions finds; Sakai et al. 2017) and darker than the skin."""
    from skinoptics.imaging.colour import srgb_to_lab_array

    out, mp = tmp_path / "d.png", tmp_path / "d.npz"
    assert cli(["-o", str(out), "--maps", str(mp), "--size", "32", "--fov-mm", "4"]) == 0
    with np.load(mp) as z:
        assert str(z["phantom"]) == "skin-caucasian" and str(z["lesion_type"]) == "compound-nevus"
        mask = z["lesion_mask"]
    rgb = np.asarray(read_png(out))[0].transpose(1, 2, 0).reshape(-1, 3)
    lab = srgb_to_lab_array(rgb)
    core, skin = lab[mask.reshape(-1) > 0.99].mean(0), lab[mask.reshape(-1) < 0.01].mean(0)
    hue = np.degrees(np.arctan2(core[2], core[1]))
    assert 20.0 <= hue <= 80.0 and core[0] < skin[0] - 10.0, (core, skin)


@pytest.mark.parametrize("size", [["100000"], ["1", "100000000"], ["0"]])
def test_cli_refuses_a_size_beyond_memory_before_allocating(tmp_path, capsys, size):
    """Issue 25 item 8: `render --size 100000` tried to allocate 80 GB; it is refused by name, with the range."""
    assert cli(["-o", str(tmp_path / "a.png"), "--size", *size]) == 2
    err = capsys.readouterr().err
    assert "field '--size'" in err and "allowed: " in err and "pixels" in err
    assert not (tmp_path / "a.png").exists()
