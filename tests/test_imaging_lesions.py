"""Lesion masks: areas against closed forms, reproducibility, geometry, gradients and bad inputs."""

import math

import numpy as np
import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError
from skinoptics.imaging.lesions import (
    border_radius,
    disk_mask,
    ellipse_mask,
    irregular_border_coefficients,
    irregular_mask,
    pixel_coordinates,
)

P = 0.02  # mm/pixel


def area(mask, pitch=P):
    return mask.sum(dim=(1, 2, 3)) * pitch**2


@pytest.mark.parametrize("radius", [0.3, 1.0, 1.7])
def test_disk_area(radius):
    m = disk_mask((200, 200), P, radius)
    assert m.shape == (1, 1, 200, 200) and m.dtype == torch.float64
    assert float(m.min()) >= 0 and float(m.max()) <= 1
    exact = math.pi * radius**2
    # antialiased edge: second-order in the pitch; |error| below 1e-3 of the area here (measured < 2e-4)
    assert float(area(m)) == pytest.approx(exact, rel=1e-3)
    # hard mask: error bounded by the boundary pixels, perimeter * pitch
    hard = disk_mask((200, 200), P, radius, edge_width_px=0.0)
    assert set(hard.unique().tolist()) <= {0.0, 1.0}
    assert abs(float(area(hard)) - exact) < 2 * math.pi * radius * P


def test_disk_centre_and_batch():
    m = disk_mask((50, 80), 0.1, torch.tensor([0.5, 1.0, 1.5], dtype=torch.float64), center_mm=(2.0, 3.0))
    assert m.shape == (3, 1, 50, 80)
    xx, yy = pixel_coordinates((50, 80), 0.1)
    for b in range(3):
        w = m[b, 0]
        cx = float((w * xx).sum() / w.sum())
        cy = float((w * yy).sum() / w.sum())
        assert cx == pytest.approx(2.0, abs=1e-9) and cy == pytest.approx(3.0, abs=1e-9)
    # default centre: the middle of the field; the mask is symmetric
    d = disk_mask((64, 64), 0.05, 0.8)
    torch.testing.assert_close(d, d.flip(-1), rtol=0, atol=1e-12)
    torch.testing.assert_close(d, d.flip(-2), rtol=0, atol=1e-12)


def test_pixel_coordinates():
    xx, yy = pixel_coordinates((2, 3), 0.5)
    assert xx[0].tolist() == [0.25, 0.75, 1.25] and yy[:, 0].tolist() == [0.25, 0.75]


@pytest.mark.parametrize("angle", [0.0, 30.0, 90.0])
def test_ellipse_area_and_orientation(angle):
    a, b = 1.6, 0.7
    m = ellipse_mask((200, 200), P, (a, b), angle_deg=angle)
    assert float(area(m)) == pytest.approx(math.pi * a * b, rel=1e-3)
    # second moments of a uniform ellipse: a²/4 along its major axis
    xx, yy = pixel_coordinates((200, 200), P)
    w = m[0, 0] / m[0, 0].sum()
    cx, cy = float((w * xx).sum()), float((w * yy).sum())
    th = math.radians(angle)
    u = (xx - cx) * math.cos(th) + (yy - cy) * math.sin(th)
    assert float((w * u**2).sum()) == pytest.approx(a * a / 4, rel=5e-3)


def test_ellipse_equal_axes_is_disk():
    e = ellipse_mask((100, 100), 0.03, (0.9, 0.9))
    d = disk_mask((100, 100), 0.03, 0.9)
    # first-order signed distance equals the exact one to O(d²/r) inside the one-pixel ramp
    assert float((e - d).abs().max()) < 0.02
    assert float(area(e, 0.03)) == pytest.approx(float(area(d, 0.03)), rel=1e-3)


def _area_from_border(coef, r0, n=20000):
    """Independent numpy evaluation of ½∫ r(θ)² dθ for r = r0 (1 + Σ_k a_k cos kθ + b_k sin kθ), k = 2..K+1."""
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c = coef.numpy()
    k = np.arange(2, c.shape[0] + 2)
    r = r0 * (1 + (c[:, 0, None] * np.cos(k[:, None] * theta) + c[:, 1, None] * np.sin(k[:, None] * theta)).sum(0))
    return 0.5 * np.mean(r**2) * 2 * np.pi, r


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_irregular_area_matches_border_integral(seed):
    r0 = 1.2
    coef = irregular_border_coefficients(1, n_harmonics=6, irregularity=0.3, seed=seed)
    exact, r = _area_from_border(coef[0], r0)
    assert np.abs(r / r0 - 1).max() == pytest.approx(0.3, rel=1e-3)  # irregularity honoured
    m = irregular_mask((240, 240), P, r0, coefficients=coef)
    assert float(area(m)) == pytest.approx(exact, rel=2e-3)
    torch.testing.assert_close(
        border_radius(torch.tensor([[0.0, 1.0]], dtype=torch.float64), r0, coef),
        torch.tensor(
            [
                [
                    r[0],
                    float(
                        r0
                        * (
                            1
                            + sum(
                                coef[0, i, 0] * math.cos((i + 2) * 1.0) + coef[0, i, 1] * math.sin((i + 2) * 1.0)
                                for i in range(6)
                            )
                        )
                    ),
                ]
            ],
            dtype=torch.float64,
        ),
    )


def test_irregular_reproducible_by_seed():
    a = irregular_mask((64, 64), 0.05, 1.0, seed=42, batch_size=3)
    b = irregular_mask((64, 64), 0.05, 1.0, seed=42, batch_size=3)
    c = irregular_mask((64, 64), 0.05, 1.0, seed=43, batch_size=3)
    assert a.shape == (3, 1, 64, 64)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert not torch.equal(a[0], a[1])  # each batch member has its own border
    # a generator continues its stream
    g = torch.Generator().manual_seed(42)
    first = irregular_mask((64, 64), 0.05, 1.0, generator=g)
    second = irregular_mask((64, 64), 0.05, 1.0, generator=g)
    assert not torch.equal(first, second)
    # irregularity 0 gives the disk
    z = irregular_mask((64, 64), 0.05, 1.0, irregularity=0.0)
    torch.testing.assert_close(z, disk_mask((64, 64), 0.05, 1.0), rtol=0, atol=1e-12)


def test_float32_and_gradients():
    m32 = disk_mask((40, 40), 0.05, 0.6, dtype=torch.float32)
    assert m32.dtype == torch.float32
    torch.testing.assert_close(m32.double(), disk_mask((40, 40), 0.05, 0.6), rtol=0, atol=1e-5)
    # d(area)/dr of the antialiased mask counts the pixel centres in the one-pixel ramp around the border, times
    # the pitch: a lattice-point count whose expectation over the centre's sub-pixel position is the perimeter
    # 2 π r. Single positions scatter by about 2.5 % (r = 12 px); the mean over an 8 x 8 stratified set of offsets
    # is within 1.5 % (about 5 standard errors).
    grads = []
    for i in range(8):
        for j in range(8):
            r = torch.tensor(0.6, dtype=torch.float64, requires_grad=True)
            centre = (1.5 + i * 0.05 / 8, 1.5 + j * 0.05 / 8)
            area(disk_mask((60, 60), 0.05, r, center_mm=centre), 0.05).sum().backward()
            grads.append(float(r.grad))
    assert np.mean(grads) == pytest.approx(2 * math.pi * 0.6, rel=1.5e-2)
    ax = torch.tensor([0.8, 0.5], dtype=torch.float64, requires_grad=True)
    ellipse_mask((40, 40), 0.05, ax, angle_deg=20.0).sum().backward()
    assert torch.isfinite(ax.grad).all()
    r0 = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
    irregular_mask((40, 40), 0.05, r0, seed=1).sum().backward()  # the field centre is a pixel corner here
    assert torch.isfinite(r0.grad).all()
    r1 = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
    irregular_mask((41, 41), 0.05, r1, seed=1).sum().backward()  # ... and a pixel centre here (ρ = 0)
    assert torch.isfinite(r1.grad).all()


def test_raise_exception():
    with pytest.raises(ValidationError, match="radius_mm"):
        disk_mask(32, 0.05, 0.0)
    with pytest.raises(ValidationError, match="radius_mm"):
        disk_mask(32, 0.05, -1.0)
    with pytest.raises(ValidationError, match="radius_mm"):
        disk_mask(32, 0.05, float("nan"))
    with pytest.raises(ValidationError, match="pixel_pitch_mm"):
        disk_mask(32, 0.0, 1.0)
    with pytest.raises(ValidationError, match="image_size"):
        disk_mask((32, 0), 0.05, 1.0)
    with pytest.raises(ValidationError, match="image_size"):
        disk_mask((32.5, 3), 0.05, 1.0)
    with pytest.raises(ValidationError, match="edge_width_px"):
        disk_mask(32, 0.05, 1.0, edge_width_px=-1)
    with pytest.raises(ShapeError):
        disk_mask(32, 0.05, 1.0, center_mm=(1.0, 2.0, 3.0))
    with pytest.raises(ShapeError):
        disk_mask(32, 0.05, torch.ones(2), center_mm=torch.ones(3, 2))
    with pytest.raises(ValidationError, match="semi_axes_mm"):
        ellipse_mask(32, 0.05, (1.0, 0.0))
    with pytest.raises(ShapeError):
        ellipse_mask(32, 0.05, 1.0)
    with pytest.raises(ValidationError, match="irregularity"):
        irregular_mask(32, 0.05, 1.0, irregularity=1.0)
    with pytest.raises(ValidationError, match="n_harmonics"):
        irregular_mask(32, 0.05, 1.0, n_harmonics=0)
    with pytest.raises(ValidationError, match="mean_radius_mm"):
        irregular_mask(32, 0.05, 0.0)
    with pytest.raises(ShapeError):
        irregular_mask(32, 0.05, 1.0, coefficients=torch.zeros(1, 3))
