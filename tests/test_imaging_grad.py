"""End-to-end differentiability of the virtual dermatoscope (issue 5, item 6).

An image loss is differentiated with respect to every per-pixel map, the camera exposure and the lens-blur sigma,
through the spectral solve, the depth-dependent lateral spread, the camera integration, the blur and the sRGB
response. ``torch.autograd.gradcheck`` compares the analytic Jacobian with central finite differences in float64.

Depth and the lateral kernel: a depth map is interpolated linearly between the kernels of depth nodes 5 µm apart
(:func:`skinoptics.imaging.lateral.apply_lateral_spread`), so the depth gradient flows through the 1-D columns
(the lesion's position in each column) and through the interpolation weights; the kernel shapes are held at the
nodes. The image is continuous at the nodes and smooth between them, where the test points sit.
"""

import pytest
import torch

from skinoptics.imaging import Camera, CameraGeometry
from skinoptics.imaging.dermatoscope import Dermatoscope
from skinoptics.imaging.scene import SkipRules

pytestmark = pytest.mark.usefixtures("one_thread")

MAPS = (
    "epidermal_melanin",
    "blood",
    "so2",
    "carotene",
    "lesion_depth_mm",
    "lesion_thickness_mm",
    "lesion_mask",
    "lesion_melanin",
)
N = 3  # 3×3 pixels


@pytest.fixture(scope="module")
def camera():
    return Camera(
        torch.tensor([450.0, 550.0, 650.0], dtype=torch.float64),
        geometry=CameraGeometry(0.3, (N, N)),
        blur_sigma_mm=0.05,
    )


def interior_maps(seed=0):
    """Interior points of every map's range (depths at 5 µm-bin centres + 1 µm, masks in (0, 1))."""
    g = torch.Generator().manual_seed(seed)
    u = lambda lo, hi: lo + (hi - lo) * torch.rand(1, N, N, generator=g, dtype=torch.float64)  # noqa: E731
    depth_bins = torch.randint(6, 50, (1, N, N), generator=g).to(torch.float64)
    return {
        "epidermal_melanin": u(0.01, 0.05),
        "blood": u(0.01, 0.05),
        "so2": u(0.5, 0.9),
        "carotene": u(2e-4, 8e-4),
        "lesion_depth_mm": depth_bins * 0.005 + 0.001,
        "lesion_thickness_mm": u(0.02, 0.08),  # thin: the light passes the lesion, so what is below matters
        "lesion_mask": u(0.3, 0.9),
        "lesion_melanin": u(0.002, 0.01),
    }


def render(model, camera, maps, exposure, sigma, **kw):
    camera.exposure = exposure
    camera.blur_sigma_mm = sigma
    return Dermatoscope(camera, band_tolerance=0.0, **kw).render(model, maps)


def test_gradcheck_every_map_exposure_and_blur(model2, camera):
    maps0 = interior_maps()
    inputs = tuple(maps0[k].clone().requires_grad_() for k in MAPS)
    exposure = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
    sigma = torch.tensor(0.043, dtype=torch.float64, requires_grad=True)  # 0.43 px: kernel radius 2 on both sides

    def image(*args):
        maps = dict(zip(MAPS, args[: len(MAPS)]))
        return render(model2, camera, maps, args[-2], args[-1]).image

    out = image(*inputs, exposure, sigma)
    assert (
        float(out.detach().min()) > 0.01 and float(out.detach().max()) < 0.99
    )  # no clipping: the response is smooth here
    assert torch.autograd.gradcheck(image, inputs + (exposure, sigma), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_gradients_finite_and_nonzero_for_every_input(model2, camera):
    maps = {k: v.clone().requires_grad_() for k, v in interior_maps(1).items()}
    exposure = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
    sigma = torch.tensor(0.043, dtype=torch.float64, requires_grad=True)  # 0.43 px: kernel radius 2 on both sides
    target = torch.full((1, 3, N, N), 0.5, dtype=torch.float64)
    loss = ((render(model2, camera, maps, exposure, sigma).image - target) ** 2).mean()
    loss.backward()
    for name, x in list(maps.items()) + [("exposure", exposure), ("blur_sigma", sigma)]:
        assert x.grad is not None, name
        assert bool(torch.isfinite(x.grad).all()), name
        assert float(x.grad.abs().max()) > 0, name


def test_gradients_with_the_substrate_rule_match_the_full_solve(model2, camera):
    """The substrate cut is chosen without gradients; where it applies, the gradient agrees with the full solve."""
    base = interior_maps(2)
    base["lesion_thickness_mm"] = torch.full((1, N, N), 1.0, dtype=torch.float64)  # thick: cut below it
    base["lesion_mask"] = torch.ones(1, N, N, dtype=torch.float64)
    grads = []
    for skip in (SkipRules(), SkipRules.none()):
        maps = {k: v.clone().requires_grad_() for k, v in base.items()}
        out = render(model2, camera, maps, 0.8, 0.05, skip=skip)
        out.image.sum().backward()
        grads.append({k: v.grad for k, v in maps.items()})
    for k in MAPS:
        if k == "lesion_thickness_mm":
            continue  # the cut makes the lesion semi-infinite: its thickness gradient is dropped (< tolerance)
        assert torch.allclose(grads[0][k], grads[1][k], rtol=1e-6, atol=1e-9), k


def test_chunked_checkpointed_gradients_equal_unchunked(model2):
    """Chunking with gradient checkpointing gives the same values and gradients as one chunk."""
    from skinoptics.imaging.scene import reflectance_image

    wl = torch.tensor([450.0, 550.0, 650.0], dtype=torch.float64)
    results = []
    for chunk in (4, 10**6):
        maps = {k: v.clone().requires_grad_() for k, v in interior_maps(3).items()}
        out = reflectance_image(model2, wl, maps, chunk_columns=chunk)
        assert out.stats["checkpointed"] == (chunk == 4)
        (out.diffuse**2).sum().backward()
        results.append((out.diffuse.detach(), {k: v.grad for k, v in maps.items()}))
    assert torch.allclose(results[0][0], results[1][0], rtol=0, atol=1e-14)
    for k in MAPS:
        assert torch.allclose(results[0][1][k], results[1][1][k], rtol=1e-12, atol=1e-14), k
