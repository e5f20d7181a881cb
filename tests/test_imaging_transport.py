"""Lateral transport of every per-pixel map (issue 21): library lesions, structures and skin texture go through
the same path as the Table 2 slab (:func:`skinoptics.imaging.lateral.lateral_transport`)."""

import pytest
import torch

import skinoptics as so
from skinoptics.errors import ShapeError
from skinoptics.imaging import Camera, CameraGeometry, disk_mask
from skinoptics.imaging.dermatoscope import Dermatoscope
from skinoptics.imaging.lateral import apply_lateral_spread, lateral_transport
from skinoptics.imaging.scene import reflectance_image
from skinoptics.tissue.lesion_types import compose_lesion, load_lesion_type

pytestmark = pytest.mark.usefixtures("one_thread")

WL = torch.linspace(420, 680, 5, dtype=torch.float64)


@pytest.fixture(scope="module")
def model2():
    return so.tissue.load_phantom("vct-derma-model2")


def uniform(mask):
    """Every component of the dense junctional nevus without its drawn profile (uniform)."""
    return {c.name: torch.ones_like(mask) for c in load_lesion_type("junctional-nevus-dense").components}


def camera(n, pitch):
    return Camera(WL, geometry=CameraGeometry(n * pitch, (n, n)))


def test_library_lesion_is_transported(model2):
    # before issue 21 a composed (library) lesion skipped the lateral spread: lateral=True equalled lateral=False
    n, pitch = 40, 0.02
    mask = disk_mask((n, n), pitch, 0.25, edge_width_px=0.0)[:, 0].double()
    cl = compose_lesion(model2, "junctional-nevus-dense", mask, pixel_pitch_mm=pitch, profiles=uniform(mask))
    flat = Dermatoscope(camera(n, pitch), lateral=False, band_tolerance=0.0).render(cl.model, cl.maps).reflectance
    lat = Dermatoscope(camera(n, pitch), lateral=True, band_tolerance=0.0).render(cl.model, cl.maps).reflectance
    c = n // 2
    edge = c + int(0.25 / pitch) + 2  # two pixels outside the edge
    # a 0.5 mm pigmented lesion fades (its centre is lighter than its 1-D column) and its contrast spreads into
    # the skin just outside it (darker than the 1-D skin column), at every wavelength
    assert bool((lat[0, :, c, c] > flat[0, :, c, c] * 1.01).all())
    assert bool((lat[0, :, c, edge] < flat[0, :, c, edge] * 0.995).all())


def test_uniform_maps_are_unchanged(model2):
    n, pitch = 16, 0.02
    ones = torch.ones(1, n, n, dtype=torch.float64)
    cl = compose_lesion(model2, "junctional-nevus-dense", ones, pixel_pitch_mm=pitch, profiles=uniform(ones))
    cam = camera(n, pitch)
    flat = Dermatoscope(cam, lateral=False).render(cl.model, cl.maps).reflectance
    out = Dermatoscope(cam, lateral=True).render(cl.model, cl.maps)
    assert out.stats["lateral"].startswith("skipped")
    assert torch.equal(out.reflectance, flat)


def test_table2_slab_renders_as_the_two_solve_path(model2):
    # an untextured Table 2 lesion: the one path gives the image of the former slab-only code (background solved
    # per pixel, apply_lateral_spread with the phantom's own kernel optics)
    n, pitch = 24, 0.1
    mask = disk_mask((n, n), pitch, 0.8, edge_width_px=0.0)[:, 0]
    maps = {"lesion_mask": mask}
    depth = 0.0858
    les = reflectance_image(model2, WL, maps, lesion_depth_mm=depth).diffuse
    got = lateral_transport(
        model2, WL, maps, les, lambda m: reflectance_image(model2, WL, m).diffuse, pitch, lesion_depth_mm=depth
    )
    bg = reflectance_image(model2, WL, {"lesion_mask": torch.zeros_like(mask)}).diffuse
    bg = torch.where(mask[:, None] > 0, bg, les)  # as the former code: the columns without the lesion are exact
    ref = apply_lateral_spread(
        les,
        bg,
        model2.optical_properties(WL),
        depth,
        pitch,
        lesion_mask=mask,
        lesion_props=model2.lesion_properties(WL),
        lesion_thickness_mm=model2.lesion.thickness_mm,
    )
    assert torch.allclose(got, ref, rtol=0, atol=1e-10)


def test_background_is_the_surrounding_skin_for_a_field_filling_lesion(model2):
    # a lesion covering 70 % of the field: the background column is the skin at the border, not the lesion
    n, pitch = 20, 0.05
    mask = disk_mask((n, n), pitch, 0.48, edge_width_px=0.0)[:, 0].double()
    assert float(mask.mean()) > 0.6
    cl = compose_lesion(model2, "junctional-nevus-dense", mask, pixel_pitch_mm=pitch, profiles=uniform(mask))
    flat = reflectance_image(cl.model, WL, cl.maps).diffuse
    stats = {}
    lateral_transport(
        cl.model, WL, cl.maps, flat, lambda m: reflectance_image(cl.model, WL, m).diffuse, pitch, stats=stats
    )
    bg = stats["lateral_background"]
    # the lesion pieces are absent from the background (an image-wide median would have taken the lesion's)
    assert bg["living_epidermis+basal_melanin.thickness_mm"] == 0.0
    assert bg["living_epidermis+suprabasal_melanin.thickness_mm"] == 0.0
    host = sum(v for k, v in bg.items() if k.startswith("living_epidermis") and k.endswith(".thickness_mm"))
    assert host == pytest.approx(model2.layer("living_epidermis").thickness_mm)
    walls = [b for band in stats["lateral_bands"] for b in band["lateral_bins"] if "halo_window" in b]
    assert walls, "the absorbing basal band carries the side-wall term"


def test_texture_step_is_blurred_and_contrast_conserved(model2):
    n, pitch = 48, 0.05
    blood = torch.full((1, n, n), 0.02, dtype=torch.float64)
    blood[..., 12:36, 12:36] = 0.08
    maps = {"blood": blood}
    flat = reflectance_image(model2, WL, maps).diffuse
    stats = {}
    out = lateral_transport(
        model2, WL, maps, flat, lambda m: reflectance_image(model2, WL, m).diffuse, pitch, halo=False, stats=stats
    )
    bands = {b["band"] for b in stats["lateral_bands"]}
    assert bands == {"upper_blood_net_dermis", "deep_blood_net_dermis"}
    # the step is smoothed: just inside the blood patch lighter, just outside darker than the 1-D columns
    assert bool((out[0, :, 24, 12] > flat[0, :, 24, 12]).all()) and bool((out[0, :, 24, 11] < flat[0, :, 24, 11]).all())
    # the kernels hold unit mass: with the patch well inside the field the total contrast is kept (reflect borders)
    r_bg = flat[0, :, 0, 0]
    tot_in = (flat[0] - r_bg[:, None, None]).sum((-2, -1))
    tot_out = (out[0] - r_bg[:, None, None]).sum((-2, -1))
    assert torch.allclose(tot_out, tot_in, rtol=2e-2)


def test_moved_interface_sits_at_the_junction(model2):
    # an undulating epidermis (thickness map only): its band sits at top + min(t_bg, t), the junction
    n, pitch = 16, 0.05
    t = torch.full((1, n, n), 0.08, dtype=torch.float64)
    t[..., :, : n // 2] = 0.04
    maps = {"epidermal_thickness_mm": t}
    flat = reflectance_image(model2, WL, maps).diffuse
    stats = {}
    lateral_transport(model2, WL, maps, flat, lambda m: reflectance_image(model2, WL, m).diffuse, pitch, stats=stats)
    (band,) = stats["lateral_bands"]
    assert band["band"] == "living_epidermis"
    depths = sorted(b["depth_mm"] for b in band["lateral_bins"])
    sc = model2.layer("stratum_corneum").thickness_mm
    # the nodes bracket sc + 0.04 (the border median is 0.04: the thicker half leaves the junction at sc + 0.04)
    assert depths[0] <= sc + 0.04 + 1e-9 and depths[-1] >= sc + 0.04 - 1e-9
    assert depths[-1] <= sc + 0.08 + 0.02


def test_bad_solve_shape_is_refused(model2):
    maps = {"blood": torch.rand(1, 4, 4, dtype=torch.float64) * 0.05}
    flat = reflectance_image(model2, WL, maps).diffuse
    with pytest.raises(ShapeError):
        lateral_transport(model2, WL, maps, flat[:, :2], lambda m: reflectance_image(model2, WL, m).diffuse, 0.05)
