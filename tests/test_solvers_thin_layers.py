"""Optically thin layers in the two-flux solvers (issue 25 item 2): zero-thickness and clear (μa = μs = 0) layers
gave NaN gradients in float32 with ``km``, ``km-calibrated`` and ``diffusion`` (the closed forms are 0/0 there, and
the float64-sized optical-depth floor overflowed the float32 gradient). Thin layers now use the second-order series.
"""

import math

import pytest
import torch

from skinoptics.solvers import reflectance
from skinoptics.solvers.kubelka_munk import km_layer_all, series_depth
from skinoptics.tissue.properties import OpticalProperties

F32, F64 = torch.float32, torch.float64
TWO_FLUX = ["km", "km-calibrated", "diffusion"]


def _series(K, S, sigma, S1, S2, d):
    # second-order Picard expansion of the two-flux equations (derived independently of the closed forms)
    k, s, sg, s1, s2 = K * d, S * d, sigma * d, S1 * d, S2 * d
    h = (k + s + sg) / 2
    return (
        s - s * (k + s),
        1 - (k + s) + k * k / 2 + k * s + s * s,
        s2 - h * s2 + s * s1 / 2,
        s1 - h * s1 + s * s2 / 2,
    )


def test_closed_form_approaches_the_series_with_cubic_error():
    # the closed forms (thick branch) against the independent series: the gap shrinks as τ³
    g = torch.Generator().manual_seed(0)
    K, S = (3 * torch.rand(500, generator=g, dtype=F64) for _ in range(2))
    sigma = K / 2 + S + torch.rand(500, generator=g, dtype=F64)
    gaps = []
    for depth in (1e-2, 1e-3):
        d = torch.full((500,), depth, dtype=F64)
        got = km_layer_all(K, S, sigma, 0.3 * sigma, 0.2 * sigma, d)[:4]
        gaps.append(
            max(float((a - b).abs().max()) for a, b in zip(got, _series(K, S, sigma, 0.3 * sigma, 0.2 * sigma, d)))
        )
    assert gaps[0] < 1e-3
    assert 5e2 < gaps[0] / gaps[1] < 2e3  # third order


@pytest.mark.parametrize("dtype", [F32, F64])
def test_series_branch_matches_the_series_and_its_derivative(dtype):
    # below series_depth the layer is the series; at d = 0 dR/dd = S, dT/dd = −(K + S), dRc/dd = S2, dTcd/dd = S1
    K, S, sigma, S1, S2 = (torch.tensor([v], dtype=dtype) for v in (0.7, 2.0, 3.0, 1.2, 0.8))
    d = torch.zeros(1, dtype=dtype, requires_grad=True)
    R, T, Rc, Tcd, Tcc = km_layer_all(K, S, sigma, S1, S2, d)
    assert [float(x.detach()) for x in (R, T, Rc, Tcd, Tcc)] == [0.0, 1.0, 0.0, 0.0, 1.0]
    for out, want in ((R, 2.0), (T, -2.7), (Rc, 0.8), (Tcd, 1.2), (Tcc, -3.0)):
        (gd,) = torch.autograd.grad(out.sum(), d, retain_graph=True)
        assert float(gd) == pytest.approx(want, rel=1e-6)
    assert series_depth(dtype) ** 3 < torch.finfo(dtype).eps / 10


def _edge_stacks(seed: int, B: int, N: int) -> OpticalProperties:
    """Random 1-wavelength stacks where about a third of the layers are clear and a third have zero thickness."""
    g = torch.Generator().manual_seed(seed)
    u = lambda lo, hi: lo + (hi - lo) * torch.rand(B, 1, N, generator=g, dtype=F64)  # noqa: E731
    mua, mus = 10 ** u(-2, 1.5), 10 ** u(-1, 2.5)
    clear = torch.rand(B, 1, N, generator=g) < 0.3
    mua, mus = torch.where(clear, 0.0, mua), torch.where(clear, 0.0, mus)
    d = torch.where(torch.rand(B, 1, N, generator=g) < 0.3, 0.0, 10 ** u(-3, 0))
    return OpticalProperties.from_tensors(mua, mus, u(0, 0.95), u(1.3, 1.6), d, 1.0, 1.0)


@pytest.mark.parametrize("method", TWO_FLUX)
@pytest.mark.parametrize("illumination", ["collimated", "diffuse"])
def test_float32_gradients_finite_at_thin_layers_and_equal_to_float64(method, illumination):
    if method == "km-calibrated" and illumination == "diffuse":
        pytest.skip("km-calibrated is collimated only")
    p = _edge_stacks(3, 400, 5)
    grads = {}
    for dt in (F32, F64):
        q = p.to(dt)
        leaves = [x.clone().requires_grad_() for x in (q.mua, q.mus, q.g, q.thickness)]
        r = reflectance(OpticalProperties.from_tensors(*leaves[:3], q.n, leaves[3], 1.0, 1.0), method, illumination)
        r.diffuse.sum().backward()
        grads[dt] = [x.grad for x in leaves]
        for x in grads[dt]:
            assert int((~torch.isfinite(x)).sum()) == 0, (method, dt)
    for a, b in zip(grads[F32], grads[F64]):  # float32 rounding of O(1) sums: relative 1e-3 of the largest entry
        assert float((a.double() - b).abs().max()) <= 1e-3 * max(1.0, float(b.abs().max()))


def test_readme_model2_example_float32_blood_gradient_finite():
    # README "Python example" (vct-derma-model2 with its lesion, default solver), in float32 on a 16² image, 16 wavelengths:
    # d(image)/d(blood) was NaN at 8 of 256 rim pixels (16 of 576 at 24²)
    import skinoptics as so
    from skinoptics.imaging import Camera, CameraGeometry, Dermatoscope, disk_mask

    model = so.load_phantom("vct-derma-model2")
    wl = torch.linspace(400, 700, 16, dtype=F32)
    cam = Camera(wl, colour_correction=True, geometry=CameraGeometry(field_of_view_mm=8.0, image_size=(16, 16)))
    mask = disk_mask((16, 16), cam.pixel_pitch_mm, 1.5)[:, 0].to(F32)
    blood = torch.full_like(mask, 0.03, requires_grad=True)
    image = Dermatoscope(cam).render(model, {"lesion_mask": mask, "blood": blood}, lesion_depth_mm=0.1058).image
    assert image.dtype == F32
    image.sum().backward()
    assert int((~torch.isfinite(blood.grad)).sum()) == 0
    assert float(blood.grad.abs().max()) > 0 and math.isfinite(float(image.sum()))
