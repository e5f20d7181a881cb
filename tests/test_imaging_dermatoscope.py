"""Scene rendering, lateral spread and the dermatoscope: skip rules leave the output unchanged, limits hold,
gradients flow end to end."""

import pytest
import torch

import skinoptics as so
from skinoptics.imaging import Camera, CameraGeometry, disk_mask
from skinoptics.imaging.dermatoscope import Dermatoscope
from skinoptics.imaging.lateral import apply_lateral_spread, kernel_rms_radius_mm, lesion_kernel
from skinoptics.imaging.scene import SkipRules, reflectance_image

from helpers import registry_solvers

pytestmark = pytest.mark.usefixtures("one_thread")

WL = torch.linspace(420, 680, 6, dtype=torch.float64)


def lesion_maps(n=24, pitch=0.1, radius=0.8):
    mask = disk_mask((n, n), pitch, radius, edge_width_px=0.0)[:, 0]
    blood = torch.full((1, n, n), 0.02, dtype=torch.float64)
    blood[..., : n // 2] = 0.04
    return {"lesion_mask": mask, "blood": blood, "carotene": torch.full((1, n, n), 5e-4, dtype=torch.float64)}


def test_skip_rules_exact(model2):
    maps = lesion_maps()
    fast = reflectance_image(model2, WL, maps, lesion_depth_mm=0.0658, skip=SkipRules.exact())
    slow = reflectance_image(model2, WL, maps, lesion_depth_mm=0.0658, skip=SkipRules.none())
    assert fast.stats["columns_solved"] < slow.stats["columns_solved"] == 24 * 24
    assert fast.stats["slabs_solved"] < slow.stats["slabs_solved"]
    assert "carotene" in fast.stats["constant_maps_folded"]
    assert torch.allclose(fast.diffuse, slow.diffuse, rtol=0, atol=1e-13)
    assert torch.allclose(fast.specular, slow.specular, rtol=0, atol=1e-13)


@pytest.mark.parametrize("phantom", ["vct-derma-model1", "vct-derma-model2"])
@pytest.mark.parametrize("method", registry_solvers(only=lambda s: not s.comparison_only))
def test_substrate_rule_within_tolerance(phantom, method):
    """Semi-infinite substrate: the whole image stays within the stated tolerance of the full solve."""
    model = so.load_phantom(phantom)
    gen = torch.Generator().manual_seed(5)
    n = 16 if method == "km" else 8  # every column differs; the diffusion solver is the slower one
    mask = disk_mask((n, n), 0.1, 0.5 if n == 16 else 0.3, edge_width_px=2.0)[
        :, 0
    ]  # hard core, soft (partial-volume) rim
    maps = {
        "lesion_mask": mask,
        "lesion_depth_mm": 0.0258 + 0.26 * torch.rand(1, n, n, generator=gen, dtype=torch.float64),
    }
    if phantom == "vct-derma-model2":
        maps["blood"] = 0.005 + 0.05 * torch.rand(1, n, n, generator=gen, dtype=torch.float64)
        maps["epidermal_melanin"] = 0.002 * torch.rand(1, n, n, generator=gen, dtype=torch.float64)
    tol = 1e-6
    cut = reflectance_image(model, WL, maps, method=method, skip=SkipRules(substrate_tolerance=tol))
    full = reflectance_image(model, WL, maps, method=method, skip=SkipRules.none())
    assert cut.stats["substrate_cut_columns"] > 0 and cut.stats["substrate_slabs_dropped"] > 0
    assert float((cut.diffuse - full.diffuse).abs().max()) <= tol
    assert torch.equal(cut.specular, full.specular)


def test_substrate_cut_keeps_background_and_cuts_under_lesion(model2):
    from skinoptics.imaging.scene import substrate_cut

    bg = model2.optical_properties(WL).reshape_batch(1)
    assert substrate_cut(bg).tolist() == [bg.n_layers - 1]  # light returns from the whole 2 mm at red wavelengths
    les = model2.optical_properties(WL, lesion_depth_mm=0.1458).reshape_batch(1)
    j = int(substrate_cut(les)[0])
    assert les.layer_names[j] == "lesion"  # a 1 mm melanin lesion stops the light: nothing below it matters
    with pytest.raises(so.errors.ValidationError):
        SkipRules(substrate_tolerance=0.0)


def test_pixels_equal_1d_solve(model2):
    maps = lesion_maps()
    out = reflectance_image(model2, WL, maps, lesion_depth_mm=0.0658)
    inside = model2.with_layer("upper_blood_net_dermis", blood=0.04).with_layer("deep_blood_net_dermis", blood=0.04)
    ref = so.solvers.reflectance(inside.optical_properties(WL, lesion_depth_mm=0.0658)).diffuse
    assert torch.allclose(out.diffuse[0, :, 12, 11], ref, atol=1e-12)  # inside the lesion, left half (blood 0.04)


def test_kernel_normalised_and_widens_with_depth(model2):
    bg = model2.optical_properties(WL)
    rms = []
    for z in (0.0258, 0.1258, 0.2858):
        k = lesion_kernel(bg, z, 0.02)
        assert torch.allclose(k.sum((-2, -1)), torch.ones(len(WL), dtype=torch.float64), atol=1e-12)
        assert bool((k >= 0).all())
        rms.append(kernel_rms_radius_mm(k, 0.02))
    assert bool((rms[0] < rms[1]).all()) and bool((rms[1] < rms[2]).all())


def test_wide_lesion_keeps_1d_value_and_small_one_fades(model2):
    bg_props = model2.optical_properties(WL)
    pitch, n = 0.05, 201
    for radius, expect_close in ((4.5, True), (0.3, False)):
        mask = disk_mask((n, n), pitch, radius, edge_width_px=0.0)[:, 0]
        les = reflectance_image(model2, WL, {"lesion_mask": mask}, lesion_depth_mm=0.2258).diffuse
        bg = reflectance_image(model2, WL, {"lesion_mask": torch.zeros_like(mask)}).diffuse
        out = apply_lateral_spread(les, bg, bg_props, 0.2258, pitch)
        c = n // 2
        err = ((out[0, :, c, c] - les[0, :, c, c]) / les[0, :, c, c]).abs().max()
        if expect_close:
            assert float(err) < 0.02
        else:  # a small buried lesion is fainter than its 1-D column says: ≥ 10 % of its contrast spreads away
            contrast = (bg[0, :, c, c] - out[0, :, c, c]) / (bg[0, :, c, c] - les[0, :, c, c])
            assert bool((contrast < 0.9).all()) and bool((contrast > 0).all())


def test_lateral_skipped_without_lesion(model2):
    x = torch.rand(1, len(WL), 8, 8, dtype=torch.float64)
    stats = {}
    assert apply_lateral_spread(x, x.clone(), model2.optical_properties(WL), 0.1, 0.05, stats=stats) is x
    assert "skipped" in stats["lateral"]


@pytest.fixture(scope="module")
def camera():
    return Camera(torch.linspace(400, 700, 31, dtype=torch.float64), geometry=CameraGeometry(2.4, (24, 24)))


def test_band_rule_within_bound(model2, camera):
    maps = lesion_maps()
    fast = Dermatoscope(camera, band_tolerance=2e-3).render(model2, maps, lesion_depth_mm=0.0458)
    full = Dermatoscope(camera, band_tolerance=0.0).render(model2, maps, lesion_depth_mm=0.0458)
    assert fast.stats["wavelengths_solved"] < full.stats["wavelengths_solved"] == 31
    bound = fast.stats["band_error_bound"]
    assert 0 < bound < 0.05
    assert float((fast.linear - full.linear).abs().max()) <= bound + 1e-12


def test_polarisation_and_plate(model2, camera):
    maps = {"lesion_mask": torch.zeros(1, 24, 24, dtype=torch.float64)}
    pol = Dermatoscope(camera).render(model2, maps)
    nonpol = Dermatoscope(camera, polarised=False).render(model2, maps)
    assert bool((nonpol.linear > pol.linear).all())  # the specular glare is added back
    plate = Dermatoscope(camera, contact_plate=so.imaging.ContactPlate()).render(model2, maps)
    assert bool(torch.isfinite(plate.image).all())


def test_end_to_end_gradient(model2):
    cam = Camera(torch.linspace(400, 700, 7, dtype=torch.float64), geometry=CameraGeometry(1.2, (12, 12)))
    b0 = torch.tensor(0.03, dtype=torch.float64, requires_grad=True)
    m0 = torch.tensor(0.02, dtype=torch.float64, requires_grad=True)
    ones = torch.ones(1, 12, 12, dtype=torch.float64)
    mask = torch.zeros(1, 12, 12, dtype=torch.float64)
    mask[:, 4:8, 4:8] = 1.0
    out = Dermatoscope(cam).render(
        model2, {"blood": b0 * ones, "epidermal_melanin": m0 * ones, "lesion_mask": mask}, lesion_depth_mm=0.1
    )
    out.linear.sum().backward()
    # more blood or more melanin everywhere makes the image darker
    assert torch.isfinite(b0.grad) and float(b0.grad) < 0
    assert torch.isfinite(m0.grad) and float(m0.grad) < 0


def test_gradcheck_through_the_pipeline(model2):
    cam = Camera(torch.linspace(450, 650, 3, dtype=torch.float64), geometry=CameraGeometry(0.3, (3, 3)))
    mask = torch.zeros(1, 3, 3, dtype=torch.float64)
    mask[:, 1, 1] = 1.0

    def f(blood, mel):
        return (
            Dermatoscope(cam, band_tolerance=0.0)
            .render(model2, {"blood": blood, "epidermal_melanin": mel, "lesion_mask": mask}, lesion_depth_mm=0.1)
            .linear
        )

    blood = (0.02 + 0.01 * torch.rand(1, 3, 3, dtype=torch.float64)).requires_grad_()
    mel = (0.02 + 0.01 * torch.rand(1, 3, 3, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(f, (blood, mel), eps=1e-6, atol=1e-6)


def test_fft_spread_equals_kornia_psf_blur():
    from skinoptics.imaging.camera import psf_blur
    from skinoptics.imaging.lateral import spread

    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 40, 37, generator=g, dtype=torch.float64)
    k = torch.rand(3, 33, 33, generator=g, dtype=torch.float64)
    k = k + k.flip(-1) + k.flip(-2) + k.flip(-1, -2)  # symmetric, as the lesion kernels are
    ref = psf_blur(x.reshape(6, 1, 40, 37), k.repeat(2, 1, 1), method="direct").reshape(2, 3, 40, 37)
    assert torch.allclose(spread(x, k), ref, rtol=0, atol=1e-11)


def test_background_is_a_few_columns(model2, camera):
    # lateral transport solves one background column and one secant column per mapped field with contrast (the
    # two blood targets, the lesion), not the image again; carotene is uniform and adds none
    maps = lesion_maps()
    out = Dermatoscope(camera).render(model2, maps, lesion_depth_mm=0.0458)
    assert out.stats["lateral_columns"] == 4
    assert {b["band"] for b in out.stats["lateral_bands"]} == {
        "lesion",
        "upper_blood_net_dermis",
        "deep_blood_net_dermis",
    }


def test_depth_map_interpolation_continuous_and_exact_at_nodes(model2):
    bg_props = model2.optical_properties(WL)
    n, pitch = 31, 0.05
    mask = disk_mask((n, n), pitch, 0.4, edge_width_px=0.0)[:, 0]
    les = reflectance_image(model2, WL, {"lesion_mask": mask}, lesion_depth_mm=0.1).diffuse
    bg = reflectance_image(model2, WL, {"lesion_mask": torch.zeros_like(mask)}).diffuse
    node = 0.1  # a node of the 5 µm grid
    out = {
        dz: apply_lateral_spread(les, bg, bg_props, torch.full_like(mask, node + dz), pitch, lesion_mask=mask)
        for dz in (-1e-8, 0.0, 1e-8, -0.002, 0.002)
    }
    scalar = apply_lateral_spread(les, bg, bg_props, node, pitch)
    assert torch.allclose(out[0.0], scalar, rtol=0, atol=1e-12)  # at a node: that node's kernel alone
    # no jump across the node: a 2e-8 mm step changes the image by O(step), far less than the kernel change
    # between neighbouring nodes (which a nearest-node rule would show as a jump)
    step = float((out[1e-8] - out[-1e-8]).abs().max())
    kernel_change = float((out[0.002] - out[-0.002]).abs().max())
    assert kernel_change > 1e-5 and step < 1e-5 * kernel_change


@pytest.mark.slow
def test_compiled_render_equals_eager():
    """torch.compile of the 1-D solver (compiles for tens of seconds, so marked slow)."""
    import torch

    from skinoptics.imaging import Camera, CameraGeometry, Dermatoscope, disk_mask
    from skinoptics.tissue import load_phantom

    n = 16
    wl = torch.linspace(400, 700, 4, dtype=torch.float64)
    cam = Camera(wl, response="linear", geometry=CameraGeometry(6.0, (n, n)))
    maps = {
        "epidermal_melanin": torch.linspace(0.01, 0.04, n * n, dtype=torch.float64).reshape(1, n, n),
        "lesion_mask": disk_mask((n, n), cam.pixel_pitch_mm, 1.5)[:, 0].double(),
    }
    model = load_phantom("vct-derma-model2")
    eager = Dermatoscope(cam, method="km").render(model, maps, lesion_depth_mm=0.1).linear
    comp = Dermatoscope(cam, method="km", compile=True).render(model, maps, lesion_depth_mm=0.1).linear
    torch.testing.assert_close(comp, eager, rtol=1e-10, atol=1e-12)
