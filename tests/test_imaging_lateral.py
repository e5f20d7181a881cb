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
