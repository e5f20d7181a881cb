"""Dermoscopic structure generators: shapes, ranges, seeds, and that each documented parameter does what it says."""

import math

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.imaging import disk_mask
from skinoptics.tissue.structures import STRUCTURES, blue_white_veil, dots_globules, pigment_network, streaks, vessels

SIZE, PITCH = (64, 64), 0.05  # 3.2 mm field


def gen(seed):
    return torch.Generator().manual_seed(seed)


@pytest.fixture(scope="module")
def mask():
    return disk_mask(SIZE, PITCH, 1.2)


@pytest.mark.parametrize("name", sorted(STRUCTURES))
def test_seeded_shape_range_and_reproducible(name, mask):
    f = STRUCTURES[name]
    a = f(SIZE, PITCH, batch_size=2, generator=gen(1), mask=mask)
    b = f(SIZE, PITCH, batch_size=2, generator=gen(1), mask=mask)
    c = f(SIZE, PITCH, batch_size=2, generator=gen(2), mask=mask)
    assert a.shape == (2, 1, 64, 64) and a.dtype == torch.float64
    assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0 and bool(torch.isfinite(a).all())
    assert float(a.max()) > 0.5, "the structure is present"
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert not torch.equal(a[0], a[1]), "batch members are different draws"


def _period_px(m):
    """Dominant spatial period [pixels] of a map from the radially averaged power spectrum."""
    x = m[0, 0] - m[0, 0].mean()
    p = torch.fft.fft2(x).abs() ** 2
    h, w = x.shape
    fy = torch.fft.fftfreq(h).view(-1, 1)
    fx = torch.fft.fftfreq(w).view(1, -1)
    f = torch.sqrt(fx**2 + fy**2)
    bins = (f * h).round().long().flatten()
    power = torch.zeros(int(bins.max()) + 1, dtype=p.dtype).index_add_(0, bins, p.flatten())
    k = int(power[2:].argmax()) + 2
    return h / k


def test_pigment_network_mesh_sets_the_period():
    big = (128, 128)
    for mesh in (0.3, 0.6):
        m = pigment_network(big, PITCH, mesh_mm=mesh, line_width_mm=0.05, jitter=0.0, generator=gen(0))
        assert _period_px(m) * PITCH == pytest.approx(mesh, rel=0.15)
    # wider lines cover more of the field
    thin = pigment_network(big, PITCH, line_width_mm=0.03, generator=gen(0)).mean()
    thick = pigment_network(big, PITCH, line_width_mm=0.12, generator=gen(0)).mean()
    assert float(thick) > 2 * float(thin)


def test_dots_density_and_radius(mask):
    few = dots_globules(SIZE, PITCH, density_per_mm2=1.0, radius_mm=(0.05, 0.05), generator=gen(3), mask=mask)
    many = dots_globules(SIZE, PITCH, density_per_mm2=8.0, radius_mm=(0.05, 0.05), generator=gen(3), mask=mask)
    big = dots_globules(SIZE, PITCH, density_per_mm2=1.0, radius_mm=(0.15, 0.15), generator=gen(3), mask=mask)
    assert float(many.sum()) > 3 * float(few.sum())
    assert float(big.sum()) > 4 * float(few.sum())
    assert float((few * (1 - (mask > 0).double())).max()) == 0.0, "confined to the lesion"


def test_streaks_lie_at_the_periphery_and_count(mask):
    s = streaks(SIZE, PITCH, count=10, length_mm=0.4, start=1.0, generator=gen(0), mask=mask)
    yy, xx = torch.meshgrid(torch.arange(64) + 0.5, torch.arange(64) + 0.5, indexing="ij")
    r = torch.hypot(xx - 32, yy - 32) * PITCH
    assert float(s[0, 0][r < 1.0].max()) < 0.5, "nothing inside the start radius"
    assert float(s[0, 0][(r > 1.25) & (r < 1.5)].max()) > 0.9
    more = streaks(SIZE, PITCH, count=30, length_mm=0.4, start=1.0, generator=gen(0), mask=mask)
    assert float(more.sum()) > 2 * float(s.sum())


def test_veil_coverage(mask):
    for cov in (0.2, 0.6):
        v = blue_white_veil(SIZE, PITCH, coverage=cov, generator=gen(5), mask=mask)
        inside = mask[0, 0] > 0
        assert float((v[0, 0][inside] > 0.5).double().mean()) == pytest.approx(cov, abs=0.08)


def test_vessel_kinds_differ_and_arborising_branches(mask):
    dotted = vessels(SIZE, PITCH, kind="dotted", spacing_mm=0.25, radius_mm=0.03, generator=gen(0), mask=mask)
    denser = vessels(SIZE, PITCH, kind="dotted", spacing_mm=0.15, radius_mm=0.03, generator=gen(0), mask=mask)
    assert float(denser.sum()) > 2 * float(dotted.sum())
    lin = vessels(SIZE, PITCH, kind="linear", count=3, generator=gen(0), mask=mask)
    tree = vessels(SIZE, PITCH, kind="arborising", count=3, branch_levels=3, generator=gen(0), mask=mask)
    trunk = vessels(SIZE, PITCH, kind="arborising", count=3, branch_levels=0, generator=gen(0), mask=mask)
    assert float(tree.sum()) > 1.5 * float(trunk.sum())
    assert not torch.equal(lin, tree)


def test_bad_parameters_raise():
    with pytest.raises(ValidationError, match="mesh_mm"):
        pigment_network(SIZE, PITCH, mesh_mm=0.0)
    with pytest.raises(ValidationError, match="pixel_pitch_mm"):
        dots_globules(SIZE, -1.0)
    with pytest.raises(ValidationError, match="kind"):
        vessels(SIZE, PITCH, kind="glomerular")
    with pytest.raises(ValidationError, match="coverage"):
        blue_white_veil(SIZE, PITCH, coverage=1.5)
    assert math.isfinite(float(pigment_network(SIZE, PITCH, jitter=0.5).sum()))
