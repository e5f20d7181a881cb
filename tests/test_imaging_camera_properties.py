"""Property tests (hypothesis) over the parameter box: camera output range and gradients, CIEDE2000 metric axioms."""

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from skinoptics.imaging.camera import Camera, CameraGeometry, dermoscopy_reflectance
from skinoptics.imaging.colour import delta_e2000

WL = torch.arange(400.0, 701.0, 20.0, dtype=torch.float64)
CAMERAS = {}


def camera(response, sens):
    key = (response, sens)
    if key not in CAMERAS:
        CAMERAS[key] = Camera(WL, response=response, sensitivities=sens, geometry=CameraGeometry(0.16, (4, 4)))
    return CAMERAS[key]


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    scale=st.floats(0.0, 1.5),
    exposure=st.floats(0.05, 3.0),
    response=st.sampled_from(["srgb", "gamma", "linear"]),
    sens=st.sampled_from(["Nikon 5100 (NPL)", "cie1931"]),
    sigma=st.one_of(st.none(), st.floats(0.005, 0.2)),
)
def test_camera_output_in_unit_range_with_finite_gradients(seed, scale, exposure, response, sens, sigma):
    g = torch.Generator().manual_seed(seed)
    R = (scale * torch.rand(1, WL.numel(), 4, 4, dtype=torch.float64, generator=g)).requires_grad_(True)
    cam = camera(response, sens)
    cam.exposure, cam.blur_sigma_mm = exposure, sigma
    out = cam.capture(R)
    assert torch.isfinite(out.image).all()
    img = out.image.detach()
    assert float(img.min()) >= 0.0 and float(img.max()) <= 1.0
    out.image.sum().backward()
    assert torch.isfinite(R.grad).all()


@settings(max_examples=40, deadline=None)
@given(rd=st.floats(0.0, 1.0), rs=st.floats(0.0, 1.0), polarised=st.booleans(), eps=st.floats(0.0, 1.0))
def test_dermoscopy_monotone_and_bounded(rd, rs, polarised, eps):
    d = torch.tensor([rd, min(rd + 0.1, 1.0)], dtype=torch.float64).reshape(1, 2, 1, 1)
    out = dermoscopy_reflectance(d, rs, polarised=polarised, extinction_ratio=eps)
    assert torch.isfinite(out).all() and float(out.min()) >= 0.0
    assert float(out[0, 1]) >= float(out[0, 0])  # more diffuse reflectance never looks darker


lab = st.tuples(st.floats(0, 100), st.floats(-120, 120), st.floats(-120, 120))


@settings(max_examples=200, deadline=None)
@given(a=lab, b=lab)
@example(a=(0.0, 0.0, 0.0), b=(0.0, 0.0, 2.8e-162))  # found by hypothesis: atan2's gradient overflowed (NaN)
@example(a=(50.0, 0.0, 1e-160), b=(50.0, 30.0, 20.0))  # one hue from a chroma below sqrt(tiny)
def test_delta_e2000_axioms_and_finite_gradients(a, b):
    ta = torch.tensor([a], dtype=torch.float64, requires_grad=True)
    tb = torch.tensor([b], dtype=torch.float64, requires_grad=True)
    d = delta_e2000(ta, tb, dim=-1)
    d.sum().backward()
    d = float(d.detach())
    assert d >= 0.0
    assert d == pytest.approx(float(delta_e2000(tb, ta, dim=-1).detach()), rel=1e-12, abs=1e-12)
    assert float(delta_e2000(ta, ta, dim=-1).detach()) == 0.0
    assert torch.isfinite(ta.grad).all() and torch.isfinite(tb.grad).all()
    import colour

    assert d == pytest.approx(float(colour.delta_E(np.array(a), np.array(b), method="CIE 2000")), rel=1e-9, abs=1e-9)
