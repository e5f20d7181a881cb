"""The side-wall (halo) term of the lateral model (issue 14, item 2): limits that must hold by physics, the closed
form against an independent finite-difference solution, the coarse-grid numerics, and clear errors.

The halo term (:mod:`skinoptics.imaging.lateral`, module docstring item 7) adds the light that enters beside an
absorbing lesion and is captured by its walls: R = R_bg + K ∗ [ΔR + (1 − m) W ΔR_local].
"""

import math

import numpy as np
import pytest
import torch

import skinoptics.imaging.halo as halo_module
from skinoptics.errors import ShapeError, ValidationError
from skinoptics.imaging import disk_mask
from skinoptics.imaging.lateral import WallModel, apply_lateral_spread, wall_model
from skinoptics.tissue import OpticalProperties, load_phantom

WL = torch.tensor([450.0, 550.0, 650.0], dtype=torch.float64)


@pytest.fixture(scope="module")
def optics():
    model = load_phantom("vct-derma-model2")
    return model.optical_properties(WL), model.lesion_properties(WL)


def scene(n, pitch, radius, contrast=0.4, level=0.5):
    """A flat background and a disc lesion of 1-D contrast −``contrast`` (columns with any mask are lesion)."""
    mask = disk_mask((n, n), pitch, radius)[:, 0]
    bg = torch.full((1, len(WL), n, n), level, dtype=torch.float64)
    return mask, bg, bg - contrast * (mask > 0)[:, None].to(bg)


def test_wide_lesion_has_no_halo_at_its_centre_and_keeps_its_1d_value(optics):
    bg_p, les_p = optics
    n, pitch = 161, 0.075  # a 12 mm field, lesion radius 5 mm: its centre is ≫ the kernels' reach from the edge
    mask, bg, les = scene(n, pitch, 5.0)
    kw = dict(lesion_mask=mask, lesion_props=les_p, lesion_thickness_mm=1.0)
    on = apply_lateral_spread(les, bg, bg_p, 0.1458, pitch, **kw)
    off = apply_lateral_spread(les, bg, bg_p, 0.1458, pitch, halo=False, **kw)
    c = n // 2
    assert float((on[..., c, c] - les[..., c, c]).abs().max()) < 1e-4  # the 1-D limit
    assert float((on[..., c, c] - off[..., c, c]).abs().max()) < 1e-5  # no halo term at the centre
    assert float((off - on).max()) > 0.05  # ... but there is one at the edge


def test_non_absorbing_lesion_has_no_halo(optics):
    bg_p, les_p = optics
    weak = OpticalProperties.from_tensors(
        0.01 * les_p.musp, les_p.mus, les_p.g, les_p.n, les_p.thickness, wavelengths=WL
    )  # μa = 0.01 μs′: scattering, not absorbing
    assert wall_model(bg_p, 0.1, 0.05, weak) is None
    assert wall_model(bg_p, 0.1, 0.05, None) is None
    n, pitch = 64, 0.05
    mask, bg, les = scene(n, pitch, 0.8, contrast=-0.05)
    kw = dict(lesion_mask=mask, lesion_props=weak)
    assert torch.equal(
        apply_lateral_spread(les, bg, bg_p, 0.1, pitch, **kw),
        apply_lateral_spread(les, bg, bg_p, 0.1, pitch, halo=False, **kw),
    )


@pytest.mark.parametrize("depth_mm", [0.0258, 0.1458, 0.2858])
def test_loss_is_non_negative_bounded_and_decays_with_distance(optics, depth_mm):
    bg_p, les_p = optics
    n, pitch, radius = 128, 0.05, 1.0
    mask, bg, les = scene(n, pitch, radius)
    kw = dict(lesion_mask=mask, lesion_props=les_p, lesion_thickness_mm=1.0)
    on = apply_lateral_spread(les, bg, bg_p, depth_mm, pitch, **kw)
    off = apply_lateral_spread(les, bg, bg_p, depth_mm, pitch, halo=False, **kw)
    extra = off - on  # the halo's extra loss [Rd]
    assert float(extra.min()) > -1e-5  # a loss, never a gain, for an absorbing lesion with ΔR ≤ 0 (FFT noise)
    assert float(on.min()) >= float(les.min()) - 1e-5  # never darker than the lesion's own 1-D column
    c = n // 2
    row = extra[0, :, c, c:]  # (L, n/2) from the centre outwards
    r = (torch.arange(row.shape[-1], dtype=torch.float64) + 0.5) * pitch
    outside = r > radius + 2 * pitch
    prof = row[:, outside]
    assert bool((prof[:, 1:] <= prof[:, :-1] + 1e-9).all())  # decays monotonically with distance
    assert bool((prof[:, 0] > 10 * prof[:, -1]).all())  # and falls by > 10× over the 2 mm to the field edge
    assert float(prof[:, 0].min()) > 1e-3


def test_old_model_conserves_contrast_and_the_halo_only_adds_loss_outside(optics):
    """Contrast accounting: with the halo off the spread conserves Σ ΔR (Σ K = 1); with it on the extra loss is
    outside the lesion's columns (up to the top kernel's spread back over the edge) and positive."""
    bg_p, les_p = optics
    n, pitch = 160, 0.05
    mask, bg, les = scene(n, pitch, 1.0)
    kw = dict(lesion_mask=mask, lesion_props=les_p, lesion_thickness_mm=1.0)
    off = apply_lateral_spread(les, bg, bg_p, 0.0858, pitch, halo=False, **kw)
    on = apply_lateral_spread(les, bg, bg_p, 0.0858, pitch, **kw)
    total = (les - bg).sum((-2, -1))
    assert torch.allclose((off - bg).sum((-2, -1)), total, rtol=2e-3, atol=0)
    extra = (off - on).sum((-2, -1))
    assert bool((extra > 0.2 * -total).all())  # a real extra loss: ≥ 20 % of the 1-D contrast here
    inside = (mask[0] > 0) & (disk_mask((n, n), pitch, 0.7)[0, 0] > 0)
    assert float((off - on)[..., inside].abs().max()) < 0.01 * 0.4  # the core keeps its colour


def test_concave_mask_gap_is_never_darker_than_the_lesion(optics):
    """In the hole of a ring lesion the walls on every side would take more than all the light (2 G ∗ m > 1):
    the capture saturates at the local lesion contrast."""
    bg_p, les_p = optics
    n, pitch = 96, 0.05
    ring = disk_mask((n, n), pitch, 1.5)[:, 0] * (1 - disk_mask((n, n), pitch, 0.3)[:, 0])
    bg = torch.full((1, len(WL), n, n), 0.5, dtype=torch.float64)
    les = bg - 0.4 * (ring > 0)[:, None].to(bg)
    on = apply_lateral_spread(les, bg, bg_p, 0.0258, pitch, lesion_mask=ring, lesion_props=les_p)
    c = n // 2
    hole = on[0, :, c, c]
    assert bool((hole >= les.min() - 1e-9).all())
    assert bool((hole < on[0, :, 2, 2] - 0.05).all())  # the hole is much darker than the far skin


def straight_wall_fd(h, mu, T, dx=0.025, left=-2.0, right=6.0, bottom=6.0):
    """Independent check: finite-difference (5-point) solution of ∇²u = μ² u around a straight black wall, the
    half-space Z > 0 (u = 0 at the extrapolated surface Z = 0) minus the lesion X ≤ 0, h ≤ Z ≤ h + T, with wall
    data e^{−μ (Z − h)} (escape-weighted hits); returns u(d, h) at d > 0 as a function."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    xs = np.arange(left, right + dx / 2, dx)
    zs = np.arange(0.0, bottom + dx / 2, dx)
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    les = (X <= 1e-12) & (Z >= h - 1e-12) & (Z <= h + T + 1e-12)
    fixed = les | (Z == 0) | (X == xs[0]) | (X == xs[-1]) | (Z == zs[-1])
    val = np.where(les, np.exp(-mu * np.clip(Z - h, 0, None)), 0.0)
    channel = (X == xs[0]) & (Z < h)  # far into the slab above the lesion: its 1-D solution
    val[channel] = np.sinh(mu * Z[channel]) / np.sinh(mu * h)
    free = ~fixed
    idx = -np.ones(X.shape, int)
    idx[free] = np.arange(free.sum())
    fi = np.argwhere(free)
    k = idx[fi[:, 0], fi[:, 1]]
    rows, cols, data = [k], [k], [np.full(len(k), -4.0 - (mu * dx) ** 2)]
    b = np.zeros(len(k))
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        a, c = fi[:, 0] + di, fi[:, 1] + dj
        f = free[a, c]
        rows.append(k[f])
        cols.append(idx[a[f], c[f]])
        data.append(np.ones(f.sum()))
        np.subtract.at(b, k[~f], val[a[~f], c[~f]])
    A = sp.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(len(k),) * 2)
    u = val.copy()
    u[free] = spl.spsolve(A.tocsc(), b)
    jz = int(round(h / dx))
    return lambda d: np.interp(d, xs, u[:, jz])


@pytest.mark.parametrize("h,mu", [(0.45, 0.77), (0.3, 2.0)])
def test_closed_form_matches_finite_difference_straight_wall(h, mu):
    """The transfer function's straight-edge capture profile W(d) (inverse transform) against the FD solution of
    the same diffusion problem: within 0.06 at the edge, 12 % (or 0.003) from 0.5 mm on."""
    pytest.importorskip("scipy")
    t = torch.tensor
    wm = WallModel(0.05, t([h], dtype=torch.float64), t([mu], dtype=torch.float64), 1.0, t([True]))
    d = np.array([0.1, 0.25, 0.5, 1.0, 2.0])
    cf = wm.profile_1d(torch.tensor(d))[0].numpy()
    fd = straight_wall_fd(h, mu, 1.0)(d)
    assert np.all(np.abs(cf - fd) < 0.06)
    far = d >= 0.5
    assert np.all(np.abs(cf[far] - fd[far]) < np.maximum(0.12 * fd[far], 0.003))
    # without absorption and with an infinitely deep wall: the quarter-plane with the ramp Z/h on the gap, whose
    # trace is the mean of (2/π) atan(b/d) over wall heights b ∈ (0, 2h) (derived by hand, module docstring)
    wm0 = WallModel(0.05, t([h], dtype=torch.float64), t([1e-5], dtype=torch.float64), 1e7, t([True]))
    quarter = 2 / math.pi * np.arctan(2 * h / d) - d / (2 * math.pi * h) * np.log1p(4 * h**2 / d**2)
    assert np.allclose(wm0.profile_1d(torch.tensor(d))[0].numpy(), quarter, atol=2e-3)


def test_image_of_a_straight_edge_is_the_closed_form_profile(optics):
    """A half-plane lesion at the surface (the top kernel is a δ there): outside the edge the image's extra loss
    is W(d) ΔR, the 1-D profile of the transfer function (FFT on the pixel grid vs a 1-D inverse transform)."""
    bg_p, les_p = optics
    n, pitch = 256, 0.02
    m = torch.zeros(1, n, n, dtype=torch.float64)
    m[..., : n // 2] = 1.0  # lesion columns x < 0
    bg = torch.full((1, len(WL), n, n), 0.5, dtype=torch.float64)
    les = bg - 0.4 * m[:, None]
    on = apply_lateral_spread(les, bg, bg_p, 0.0, pitch, lesion_mask=m, lesion_props=les_p, lesion_thickness_mm=1.0)
    d = (torch.arange(n // 2, dtype=torch.float64) + 0.5) * pitch  # pixel centres outside the edge
    w_img = (bg - on)[0, :, n // 2, n // 2 :] / 0.4
    w_cf = wall_model(bg_p, 0.0, pitch, les_p, thickness_mm=1.0).profile_1d(d)
    sel = (d > 0.05) & (d < 1.5)  # beyond the first pixel (pixel-box averaging of the cusp), within the window
    assert float((w_img[:, sel] - w_cf[:, sel]).abs().max()) < 0.02
    assert float(w_img[:, 0].min()) > 0.4  # the light at the wall is mostly taken


def test_coarse_grid_matches_full_resolution(optics, monkeypatch):
    bg_p, les_p = optics
    n, pitch = 256, 6.0 / 256
    mask, bg, les = scene(n, pitch, 1.5)
    kw = dict(lesion_mask=mask, lesion_props=les_p, lesion_thickness_mm=1.0)
    stats = {}
    coarse = apply_lateral_spread(les, bg, bg_p, 0.2858, pitch, stats=stats, **kw)
    assert stats["lateral_bins"][0]["halo_coarsening"] > 1
    monkeypatch.setattr(halo_module, "HALO_SAMPLES_PER_H", 10**6)
    stats = {}
    fine = apply_lateral_spread(les, bg, bg_p, 0.2858, pitch, stats=stats, **kw)
    assert stats["lateral_bins"][0]["halo_coarsening"] == 1
    assert float((coarse - fine).abs().max()) < 5e-3  # Rd, with a 0.4 contrast
    assert float((coarse - fine).abs().mean()) < 5e-4


def test_depth_gradient_flows_through_the_halo(optics):
    bg_p, les_p = optics
    n, pitch = 48, 0.05
    mask, bg, les = scene(n, pitch, 0.6)
    les = les.clone().requires_grad_(True)
    out = apply_lateral_spread(les, bg, bg_p, 0.1, pitch, lesion_mask=mask, lesion_props=les_p)
    ring = disk_mask((n, n), pitch, 1.0)[0, 0] * (1 - disk_mask((n, n), pitch, 0.7)[0, 0])
    (out[..., ring > 0].sum()).backward()
    g = les.grad[..., mask[0] > 0]  # the lesion columns' contrast darkens the ring: a positive sensitivity
    assert torch.isfinite(les.grad).all() and float(g.sum()) > 0


def test_bad_input_is_a_clear_error(optics):
    bg_p, les_p = optics
    with pytest.raises(ValidationError, match="lesion_thickness_mm"):
        wall_model(bg_p, 0.1, 0.05, les_p, thickness_mm=0.0)
    with pytest.raises(ValidationError, match="depth_mm"):
        wall_model(bg_p, -0.1, 0.05, les_p)
    with pytest.raises(ValidationError, match="pixel_pitch_mm"):
        wall_model(bg_p, 0.1, float("nan"), les_p)
    with pytest.raises(ShapeError, match="wavelengths"):
        wall_model(bg_p, 0.1, 0.05, les_p.select_wavelengths(torch.tensor([0, 1])))
    mask, bg, les = scene(32, 0.05, 0.5)
    with pytest.raises(ValidationError, match="lesion_thickness_mm"):
        apply_lateral_spread(les, bg, bg_p, 0.1, 0.05, lesion_mask=mask, lesion_props=les_p, lesion_thickness_mm=-1)


def test_switch_in_the_image_path():
    """``Dermatoscope(halo=False)`` and ``skinoptics render --no-halo`` turn the term off; on by default it darkens
    the skin just outside an absorbing lesion and leaves the far skin alone."""
    import argparse

    from skinoptics.experiments import lesion_image
    from skinoptics.imaging import Camera, CameraGeometry, Dermatoscope

    model = load_phantom("vct-derma-model2")
    n, fov = 32, 4.0
    cam = Camera(WL, response="linear", geometry=CameraGeometry(fov, (n, n)))
    mask = disk_mask((n, n), fov / n, 0.8)[:, 0]
    out = {
        h: Dermatoscope(cam, method="km", halo=h, band_tolerance=0.0).render(
            model, {"lesion_mask": mask}, lesion_depth_mm=0.1
        )
        for h in (True, False)
    }
    assert Dermatoscope(cam).halo is True
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot(xx + 0.5 - n / 2, yy + 0.5 - n / 2) * fov / n
    near, far = torch.tensor((r > 0.95) & (r < 1.2)), torch.tensor(r > 1.9)
    diff = out[False].reflectance[0] - out[True].reflectance[0]
    assert float(diff[:, near].min()) > 0.01 and float(diff[:, far].abs().max()) < float(diff[:, near].min())
    p = argparse.ArgumentParser()
    lesion_image.add_parser(p.add_subparsers(dest="command"))
    assert p.parse_args(["render", "-o", "x.png", "--no-halo"]).no_halo
    assert not p.parse_args(["render", "-o", "x.png"]).no_halo
