"""PNG / linear image writers: round trip, quantisation, refusal of bad input and of overwriting."""

import numpy as np
import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError
from skinoptics.imaging.io import read_png, to_uint8, write_linear_image, write_png


def test_png_round_trip(tmp_path):
    img = torch.rand(3, 7, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    (p,) = write_png(tmp_path / "a.png", img)
    back = read_png(p)
    assert back.shape == (1, 3, 7, 5)
    # 8-bit rounding: at most half a level
    assert float((back[0] - img).abs().max()) <= 0.5 / 255 + 1e-12
    torch.testing.assert_close(back[0] * 255, torch.round(img * 255), rtol=0, atol=1e-9)


def test_quantisation_levels():
    img = torch.tensor([0.0, 0.5 / 255 - 1e-9, 0.5 / 255 + 1e-9, 1.0]).reshape(1, 1, 1, 4).expand(1, 3, 1, 4)
    q = to_uint8(img)
    assert q.shape == (1, 1, 4, 3) and q.dtype == np.uint8
    assert q[0, 0, :, 0].tolist() == [0, 0, 1, 255]


def test_batch_needs_one_path_each(tmp_path):
    img = torch.rand(2, 3, 4, 4)
    with pytest.raises(ShapeError):
        write_png(tmp_path / "a.png", img)
    paths = write_png([tmp_path / "a.png", tmp_path / "b.png"], img)
    assert all(p.exists() for p in paths)


def test_refuses_bad_input(tmp_path):
    with pytest.raises(ValidationError, match=r"\[0, 1\]"):
        write_png(tmp_path / "x.png", torch.full((3, 2, 2), 1.01))
    with pytest.raises(ValidationError):
        write_png(tmp_path / "x.png", torch.full((3, 2, 2), -0.01))
    nan = torch.zeros(3, 2, 2)
    nan[1, 0, 0] = float("nan")
    with pytest.raises(ValidationError, match="non-finite"):
        write_png(tmp_path / "x.png", nan)
    with pytest.raises(ShapeError):
        write_png(tmp_path / "x.png", torch.zeros(4, 2, 2))
    with pytest.raises(TypeError):
        write_png(tmp_path / "x.png", torch.zeros(3, 2, 2, dtype=torch.uint8))
    with pytest.raises(FileNotFoundError):
        write_png(tmp_path / "missing" / "x.png", torch.zeros(3, 2, 2))
    assert not (tmp_path / "x.png").exists()


def test_refuses_overwrite(tmp_path):
    p = tmp_path / "a.png"
    write_png(p, torch.zeros(3, 2, 2))
    with pytest.raises(FileExistsError):
        write_png(p, torch.ones(3, 2, 2))
    write_png(p, torch.ones(3, 2, 2), overwrite=True)
    assert float(read_png(p).min()) == 1.0


def test_linear_image(tmp_path):
    lin = torch.tensor([[[[1.5, -0.01], [0.2, 0.3]]]], dtype=torch.float64).expand(1, 3, 2, 2)
    p = write_linear_image(tmp_path / "lin.npy", lin)
    np.testing.assert_array_equal(np.load(p), lin.numpy())
    t = write_linear_image(tmp_path / "lin.tif", lin)
    import skimage.io

    back = skimage.io.imread(str(t))
    np.testing.assert_allclose(back, lin[0].numpy().transpose(1, 2, 0), rtol=1e-7)
    with pytest.raises(FileExistsError):
        write_linear_image(p, lin)
    with pytest.raises(ValidationError):
        write_linear_image(tmp_path / "lin.jpg", lin)
    with pytest.raises(ValidationError):
        write_linear_image(tmp_path / "nan.npy", lin * float("nan"))


def test_public_api_exports():
    import skinoptics.imaging as im

    for name in im.__all__:
        assert hasattr(im, name), name
    assert {"Camera", "delta_e2000", "disk_mask", "irregular_mask", "write_png"} <= set(im.__all__)
