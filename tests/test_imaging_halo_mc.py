"""The halo (side-wall) term against the converged Monte Carlo image reference (issue 14, item 2).

Reference: ``skinoptics/data/mc_images_ref_v2.pt`` (the bench's ``MC_REF``; 2.4e6 photons per depth, two
independent halves, made by ``benchmarks/mc_image_reference.py``), the VCT-Derma Table 2 lesion at 4 depths. The
full comparison (every wavelength and annulus, the figure) is ``benchmarks/rim_profile.py`` →
``docs/rim_profile.md``; these are its CI-sized checks, each with a tolerance the old model (halo off) fails.
"""

import numpy as np
import pytest
import torch

from skinoptics.experiments.bench import REF_DEPTHS_MM
from skinoptics.experiments.bench.config import MC_REF, skip_setting
from skinoptics.experiments.bench.scene import ErrorScene
from skinoptics.imaging import Camera, CameraGeometry, Dermatoscope
from skinoptics.imaging.colour import delta_e2000_linear_srgb
from skinoptics.montecarlo.reference import load_mc_reference

#: Rim-shape tolerance: RMS over the rim zone (annuli of mid radius R − 0.5 … R + 1.5 mm) and the 8 wavelengths
#: of (profile / its own mean beyond 3.25 mm), analytic − MC. Measured (docs/rim_profile.md, km-calibrated):
#: halo on 0.021–0.056, off 0.048–0.089.
SHAPE_TOL = 0.065


@pytest.fixture(scope="module")
def ref():
    stored = load_mc_reference(MC_REF)
    return stored, ErrorScene(MC_REF, REF_DEPTHS_MM)


def rim_shape_rms(a, mc, scene):
    n, pitch, R = scene.n, scene.pitch, scene.radius
    yy, xx = np.mgrid[0:n, 0:n]
    idx = np.floor(np.hypot((xx + 0.5 - n / 2) * pitch, (yy + 0.5 - n / 2) * pitch) / 0.25).astype(int)
    mid = (np.arange(idx.max() + 1) + 0.5) * 0.25

    def prof(img):
        p = np.stack([img[:, idx == b].mean(-1) for b in range(idx.max() + 1)], -1)
        return p / p[:, mid > 3.25].mean(-1, keepdims=True)

    rim = (mid >= R - 0.5) & (mid <= R + 1.5)
    return float(np.sqrt(((prof(a) - prof(mc))[:, rim] ** 2).mean()))


def test_rim_profile_shape_against_mc(ref):
    """The radial Rd profile across the edge (8 wavelengths), each normalised to its own far skin so that the 1-D
    solver's skin-level error drops out: within SHAPE_TOL at every depth with the halo term; the
    contrast-conserving kernel alone misses it at 3 of the 4 depths."""
    stored, scene = ref
    wl = torch.tensor(stored["key"]["wl"], dtype=torch.float64)
    cam = Camera(wl, response="linear", geometry=CameraGeometry(scene.fov, (scene.n, scene.n)))
    on, off = {}, {}
    for d in scene.depths:
        h0, h1 = (h[0].numpy() for h in stored["images"][d])
        mc = 0.5 * (h0 + h1)
        for halo, res in ((True, on), (False, off)):
            scope = Dermatoscope(cam, method="km-calibrated", halo=halo, extinction_ratio=0.0, band_tolerance=0.0)
            a = scope.render(scene.model, {"lesion_mask": scene.mask}, lesion_depth_mm=d).reflectance[0].numpy()
            res[d] = rim_shape_rms(a, mc, scene)
    assert all(v <= SHAPE_TOL for v in on.values()), on
    assert sum(v > SHAPE_TOL for v in off.values()) >= 3, off  # the tolerance has power
    assert all(on[d] < 0.75 * off[d] for d in scene.depths), (on, off)


def test_surrounding_skin_colour_with_adding_doubling_columns(ref):
    """Surrounding-skin (r > 1.5 R) ΔE00 by the bench's camera (c12) with adding-doubling 1-D columns (the 1-D
    accuracy of a fast adding-doubling-class solver; km-calibrated's own skin-Rd bias is not the lateral model's):
    within 1 + 2σ (σ: the reference's stated skin-colour noise) at every depth with the halo term; without it
    1.57 at 145.8 µm."""
    stored, scene = ref
    skip, band = skip_setting("all")
    n = scene.n
    yy, xx = np.mgrid[0:n, 0:n]
    skin = np.hypot((xx + 0.5 - n / 2) * scene.pitch, (yy + 0.5 - n / 2) * scene.pitch) > 1.5 * scene.radius
    cam = scene.camera("c12", torch.float64)

    def de_skin(d, halo):
        scope = Dermatoscope(
            cam, method="adding-doubling", halo=halo, extinction_ratio=0.0, band_tolerance=band, skip=skip
        )
        lin = scope.render(scene.model, {"lesion_mask": scene.mask}, lesion_depth_mm=d).linear[0]
        lin = lin.permute(1, 2, 0).numpy()
        return float(delta_e2000_linear_srgb(lin[skin].mean(0), scene.mc[d]["lin"][skin].mean(0)))

    noise = stored["provenance"]["noise"]
    for d in scene.depths:
        assert de_skin(d, True) <= 1.0 + 2 * noise[d]["skin_de00"], d
    assert de_skin(0.1458, False) > 1.0 + 2 * noise[0.1458]["skin_de00"]
