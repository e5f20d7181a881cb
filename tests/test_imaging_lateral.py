"""The radially interpolated lateral kernel (issue 13) against direct evaluation at every pixel centre."""

import pytest
import torch

from skinoptics.imaging.lateral import lesion_kernel
from skinoptics.tissue import load_phantom

WL = torch.tensor([420.0, 480.0, 540.0, 600.0, 660.0], dtype=torch.float64)


@pytest.mark.parametrize("depth_mm", [0.03, 0.1, 0.3])
@pytest.mark.parametrize("with_lesion", [True, False])
def test_radial_kernel_matches_direct(depth_mm, with_lesion):
    model = load_phantom("vct-derma-model2")
    bg = model.optical_properties(WL)
    lesion = model.lesion_properties(WL) if with_lesion else None
    kw = dict(max_radius_px=200, lesion=lesion)
    direct = lesion_kernel(bg, depth_mm, 0.01, radial_samples_per_px=0, **kw)
    fast = lesion_kernel(bg, depth_mm, 0.01, **kw)
    assert fast.shape == direct.shape and direct.shape[-1] > 2 * 8 + 1
    # both sum to 1; the difference moves less than 1e-4 of the contrast and no pixel is off by 1e-5 of the peak
    assert float((fast - direct).abs().sum((-2, -1)).max()) < 1e-4
    assert float(((fast - direct).abs().amax((-2, -1)) / direct.amax((-2, -1))).max()) < 1e-5


# ---------------------------------------------------------------- the frequency-domain path (issue 13, speed2)
from skinoptics.imaging.lateral import apply_lateral_spread, kernel_model, pixel_transfer  # noqa: E402


@pytest.mark.parametrize(
    "depth_mm,with_lesion,radius_px",
    [(0.05, True, 300), (0.1, True, 300), (0.2, True, 300), (0.05, False, 800), (0.4, False, 800)],
)
def test_transfer_matches_transformed_direct_kernel(depth_mm, with_lesion, radius_px):
    """The closed-form transfer function against the DFT of the real-space image-source sum (64 slab image pairs,
    so converged; not truncated: 50 lateral scales, capped where the tail mass is < 1e-5)."""
    wl = WL[::2]
    model = load_phantom("vct-derma-model2")
    bg = model.optical_properties(wl)
    lesion = model.lesion_properties(wl) if with_lesion else None
    direct = lesion_kernel(bg, depth_mm, 0.01, max_radius_px=radius_px, lesion=lesion, truncate=50.0, images=64)
    n = direct.shape[-1]
    dft = torch.fft.rfft2(torch.fft.ifftshift(direct, dim=(-2, -1))).real  # symmetric kernel: real spectrum
    closed = pixel_transfer(kernel_model(bg, depth_mm, 0.01, lesion=lesion), n, n)
    assert closed.shape == dft.shape
    assert float((closed - dft).abs().max()) < 4e-4
    back = torch.fft.fftshift(torch.fft.irfft2(closed, s=(n, n)), dim=(-2, -1))
    assert float((back - direct).abs().sum((-2, -1)).max()) < 1e-3  # L1: moves < 0.1 % of the contrast


@pytest.mark.parametrize("depth_mm", [0.06, 0.15])
def test_frequency_domain_image_matches_real_space_kernel(depth_mm):
    """apply_lateral_spread through the transfer function (FFT window padded by the tail radius) against the
    real-space convolution with the converged direct kernel (64 slab image pairs, truncated at half the image) on
    a disc lesion, the top kernel alone (halo=False). (The default real-space path, 8 pairs, is itself 1.2e-4 off this reference at 0.06 mm.)"""
    from skinoptics.imaging import disk_mask
    from skinoptics.imaging.lateral import spread

    model = load_phantom("vct-derma-model2")
    bg_props, les_props = model.optical_properties(WL), model.lesion_properties(WL)
    n, pitch = 400, 0.01
    mask = disk_mask((n, n), pitch, 0.3, edge_width_px=0.0)[:, 0].to(torch.float64)
    bg = torch.full((1, len(WL), n, n), 0.4, dtype=torch.float64) + 0.05 * torch.linspace(0, 1, n, dtype=torch.float64)
    les = bg - 0.3 * mask[:, None]
    stats = {}
    new = apply_lateral_spread(
        les, bg, bg_props, depth_mm, pitch, stats=stats, lesion_props=les_props, lesion_mask=mask, halo=False
    )
    kernel = lesion_kernel(bg_props, depth_mm, pitch, max_radius_px=(n - 1) // 2, lesion=les_props, images=64)
    ref = bg + spread(les - bg, kernel)
    assert stats["lateral_bins"][0]["path"] == "transfer"
    assert float((ref - les).abs().max()) > 0.01  # the spread does something here
    assert float((new - ref).abs().max()) < 1e-4  # Rd, with a lesion contrast of 0.3


@pytest.mark.parametrize("frequency_domain", [True, False])
def test_lesion_at_the_surface_is_not_spread_and_stays_finite(frequency_domain):
    """A lesion top at depth 0 has no tissue above it: its contrast is seen in place (δ kernel). The kernel was NaN
    there (0/0 normalisation of a vanishing diffuse part), and a depth map with a node at 0 propagated it."""
    from skinoptics.imaging import disk_mask

    model = load_phantom("vct-derma-model2")
    bg_props, les_props = model.optical_properties(WL), model.lesion_properties(WL)
    k = lesion_kernel(bg_props, 0.0, 0.02, lesion=les_props)
    assert torch.equal(k, torch.ones(len(WL), 1, 1, dtype=torch.float64))
    n, pitch = 64, 0.02
    mask = disk_mask((n, n), pitch, 0.3, edge_width_px=0.0)[:, 0].to(torch.float64)
    bg = torch.full((1, len(WL), n, n), 0.4, dtype=torch.float64)
    les = bg - 0.3 * mask[:, None]
    kw = dict(lesion_props=les_props, lesion_mask=mask, frequency_domain=frequency_domain)
    out = apply_lateral_spread(les, bg, bg_props, 0.0, pitch, halo=False, **kw)
    assert torch.equal(out, les)
    halo = apply_lateral_spread(les, bg, bg_props, 0.0, pitch, **kw)  # the wall term still darkens the skin
    assert torch.isfinite(halo).all() and torch.equal(halo[..., mask[0] == 1], les[..., mask[0] == 1])
    assert bool((halo <= les + 1e-12).all()) and float((les - halo).max()) > 0.01
    depth = 0.004 * torch.linspace(0, 1, n, dtype=torch.float64).expand(1, n, n)  # nodes at 0 and 0.005 mm
    out = apply_lateral_spread(
        les, bg, bg_props, depth, pitch, lesion_props=les_props, lesion_mask=mask, frequency_domain=frequency_domain
    )
    assert torch.isfinite(out).all()
