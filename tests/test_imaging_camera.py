"""Camera model: spectral integration against colour-science, white balance, blur, response, noise, optics."""

import math

import colour
import numpy as np
import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError, WavelengthRangeError
from skinoptics.imaging.camera import (
    Camera,
    CameraGeometry,
    ContactPlate,
    add_sensor_noise,
    apply_response,
    dermoscopy_reflectance,
    gamma_encode,
    gaussian_psf_blur,
    lens_blur,
    load_illuminant,
    load_sensitivities,
    psf_blur,
    quadrature_weights,
    spectral_to_raw,
    srgb_encode,
)

WL5 = torch.arange(380.0, 781.0, 5.0, dtype=torch.float64)  # 81 wavelengths
SHAPE5 = colour.SpectralShape(380, 780, 5)


def checker_sds(n=6):
    sds = list(colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"].values())[:n]
    return [sd.copy().align(SHAPE5) for sd in sds]


def as_image(values: np.ndarray) -> torch.Tensor:
    """(N, L) spectra → (1, L, 1, N) spectral image."""
    return torch.tensor(values.T, dtype=torch.float64)[None, :, None, :]


# ------------------------------------------------------------------------------------------- spectral integration
def test_quadrature_weights():
    wl = torch.tensor([400.0, 410.0, 430.0, 460.0], dtype=torch.float64)
    assert quadrature_weights(wl).tolist() == [5.0, 15.0, 25.0, 15.0]
    assert quadrature_weights(wl, "riemann").tolist() == [10.0, 15.0, 25.0, 30.0]
    assert quadrature_weights(WL5, "riemann").eq(5.0).all()
    # trapezoid integrates a linear function exactly on a non-uniform grid
    f = 2.0 * wl + 1.0
    assert float((quadrature_weights(wl) * f).sum()) == pytest.approx((460**2 - 400**2) + 60.0, rel=1e-14)
    assert quadrature_weights(torch.tensor([550.0])).tolist() == [1.0]


@pytest.mark.parametrize("illuminant", ["D65", "LED-B3"])
def test_xyz_against_colour_sd_to_xyz(illuminant):
    """Our tensor path (CIE 1931 CMFs, riemann weights) equals colour.sd_to_XYZ(method='Integration')."""
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(SHAPE5)
    ill = colour.SDS_ILLUMINANTS[illuminant]
    E = load_illuminant(illuminant, WL5)
    xbar = torch.tensor(cmfs.values.T.copy())
    w = quadrature_weights(WL5, "riemann")
    sds = checker_sds()
    R = as_image(np.stack([sd.values for sd in sds]))
    raw = spectral_to_raw(R, E, xbar, w)[0, :, 0, :].T  # (N, 3)
    k = 100.0 / float((E * xbar[1] * w).sum())
    ours = (k * raw).numpy()
    ref = np.stack([colour.sd_to_XYZ(sd, cmfs, ill.copy().align(SHAPE5), method="Integration") for sd in sds])
    np.testing.assert_allclose(ours, ref, rtol=1e-10)
    # trapezoid weights differ only at the two end points: still within 1e-4 relative
    wt = quadrature_weights(WL5)
    kt = 100.0 / float((E * xbar[1] * wt).sum())
    ours_t = (kt * spectral_to_raw(R, E, xbar, wt)[0, :, 0, :].T).numpy()
    np.testing.assert_allclose(ours_t, ref, rtol=1e-4)


def test_perfect_reflector_gives_y_100():
    cmfs = load_sensitivities(
        torch.tensor(colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(SHAPE5).values.T.copy()), WL5
    )
    E = load_illuminant("D65", WL5)
    w = quadrature_weights(WL5)
    raw = spectral_to_raw(torch.ones(1, WL5.numel(), 1, 1, dtype=torch.float64), E, cmfs, w)
    assert float(100 * raw[0, 1] / (E * cmfs[1] * w).sum()) == pytest.approx(100.0, abs=1e-12)


def test_camera_rgb_against_colour_training_data():
    """White-balanced Nikon D5100 RGB against colour.characterisation.training_data_sds_to_RGB."""
    sens = colour.MSDS_CAMERA_SENSITIVITIES["Nikon 5100 (NPL)"].copy().align(SHAPE5)
    ill = colour.SDS_ILLUMINANTS["D65"].copy().align(SHAPE5)
    sds = checker_sds(24)
    training = colour.MultiSpectralDistributions(np.stack([sd.values for sd in sds], axis=1), SHAPE5)
    rgb, rgb_w = colour.characterisation.training_data_sds_to_RGB(training, sens, ill)
    white = (sens.values * ill.values[:, None]).sum(0) * rgb_w  # the white diffuser under the same multipliers
    ref = rgb / white
    cam = Camera(
        WL5,
        illuminant="D65",
        sensitivities="Nikon 5100 (NPL)",
        response="linear",
        quadrature="riemann",
        colour_correction=False,  # raw white-balanced camera RGB, as colour's training data
    )
    R = as_image(np.stack([sd.values for sd in sds]))
    ours = cam.capture(R).linear[0, :, 0, :].T.numpy()
    np.testing.assert_allclose(ours, ref, rtol=1e-10)


def test_cie1931_path_against_colour_xyz_to_srgb():
    """Observer path: XYZ → Bradford adaptation to the sRGB white → linear sRGB, white balanced."""
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(SHAPE5)
    for name in ("D65", "LED-B3"):
        ill = colour.SDS_ILLUMINANTS[name].copy().align(SHAPE5)
        sds = checker_sds(24)
        xyz = np.stack([colour.sd_to_XYZ(sd, cmfs, ill, method="Integration") for sd in sds]) / 100.0
        xyz_w = colour.sd_to_XYZ(colour.sd_ones(SHAPE5), cmfs, ill, method="Integration") / 100.0
        kw = dict(
            colourspace=colour.RGB_COLOURSPACES["sRGB"],
            illuminant=colour.XYZ_to_xy(xyz_w),
            chromatic_adaptation_transform="Bradford",
            apply_cctf_encoding=False,
        )
        ref = colour.XYZ_to_RGB(xyz, **kw) / colour.XYZ_to_RGB(xyz_w, **kw)
        cam = Camera(WL5, illuminant=name, sensitivities="cie1931", response="linear", quadrature="riemann")
        ours = cam.capture(as_image(np.stack([sd.values for sd in sds]))).linear[0, :, 0, :].T.numpy()
        np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("sens", ["Nikon 5100 (NPL)", "cie1931"])
@pytest.mark.parametrize("ill", ["LED-B3", "D65", "E"])
@pytest.mark.parametrize("response", ["srgb", "gamma", "linear"])
def test_white_diffuser_is_white(sens, ill, response):
    wl = torch.tensor([400.0, 417.0, 450.0, 500.0, 523.0, 560.0, 610.0, 660.0, 700.0], dtype=torch.float64)
    for exposure in (1.0, 0.6):
        cam = Camera(wl, illuminant=ill, sensitivities=sens, exposure=exposure, response=response)
        out = cam.capture(torch.ones(1, wl.numel(), 2, 3, dtype=torch.float64))
        torch.testing.assert_close(out.linear, torch.full_like(out.linear, exposure), rtol=0, atol=1e-12)
        expected = {"srgb": 1.055 * exposure ** (1 / 2.4) - 0.055, "gamma": exposure ** (1 / 2.2), "linear": exposure}[
            response
        ]
        torch.testing.assert_close(out.image, torch.full_like(out.image, expected), rtol=0, atol=1e-12)


def test_without_white_balance_white_keeps_colour_cast():
    cam = Camera(WL5, illuminant="D65", white_balance=False, response="linear")
    lin = cam.capture(torch.ones(1, WL5.numel(), 1, 1, dtype=torch.float64)).linear.flatten()
    assert float(lin.max()) == pytest.approx(1.0, abs=1e-12)
    assert float(lin.min()) < 0.9


def test_linear_in_reflectance_and_exposure():
    cam = Camera(WL5, response="linear", exposure=0.5)
    R = torch.rand(2, WL5.numel(), 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 0.5
    a = cam.capture(R).linear
    b = cam.capture(0.5 * R).linear
    torch.testing.assert_close(b, 0.5 * a, rtol=1e-13, atol=0)
    cam.exposure = torch.tensor([0.5, 0.25], dtype=torch.float64)
    c = cam.capture(R).linear
    torch.testing.assert_close(c[1], 0.5 * a[1], rtol=1e-13, atol=0)


# ------------------------------------------------------------------------------------------------------- blur
def test_fft_equals_direct_asymmetric_psf():
    g = torch.Generator().manual_seed(1)
    img = torch.rand(2, 3, 40, 33, dtype=torch.float64, generator=g)
    k = torch.rand(1, 21, 17, dtype=torch.float64, generator=g)
    k = k / k.sum()
    d = psf_blur(img, k, method="direct")
    f = psf_blur(img, k, method="fft")
    torch.testing.assert_close(f, d, rtol=0, atol=1e-12)
    # true convolution: an impulse reproduces the kernel itself (not its mirror)
    imp = torch.zeros(1, 1, 41, 41, dtype=torch.float64)
    imp[0, 0, 20, 20] = 1.0
    for method in ("direct", "fft"):
        out = psf_blur(imp, k, method=method)
        torch.testing.assert_close(out[0, 0, 10:31, 12:29], k[0], rtol=0, atol=1e-12)


def test_kernel_larger_than_image():
    g = torch.Generator().manual_seed(4)
    img = torch.rand(1, 3, 10, 12, dtype=torch.float64, generator=g)
    k = torch.rand(1, 25, 31, dtype=torch.float64, generator=g)
    torch.testing.assert_close(psf_blur(img, k, method="fft"), psf_blur(img, k, method="direct"), rtol=0, atol=1e-11)
    torch.testing.assert_close(
        gaussian_psf_blur(img, 6.0, method="fft"), gaussian_psf_blur(img, 6.0, method="direct"), rtol=0, atol=1e-12
    )


def test_gaussian_fft_equals_direct_and_has_the_right_width():
    imp = torch.zeros(1, 3, 81, 81, dtype=torch.float64)
    imp[..., 40, 40] = 1.0
    sigma = 3.0
    d = gaussian_psf_blur(imp, sigma, method="direct")
    f = gaussian_psf_blur(imp, sigma, method="fft")
    torch.testing.assert_close(f, d, rtol=0, atol=1e-12)
    assert float(d.sum()) == pytest.approx(3.0, abs=1e-12)  # energy conserved (impulse far from the border)
    x = torch.arange(81, dtype=torch.float64) - 40
    var = float((d[0, 0] * x[None, :] ** 2).sum())
    # sampled, normalised Gaussian truncated at 4 sigma: variance sigma² to within 1e-3 relative
    assert var == pytest.approx(sigma**2, rel=1e-3)


def test_lens_blur_mm_to_pixels():
    imp = torch.zeros(1, 3, 61, 61, dtype=torch.float64)
    imp[..., 30, 30] = 1.0
    a = lens_blur(imp, sigma_mm=0.1, pixel_pitch_mm=0.05)
    b = gaussian_psf_blur(imp, 2.0)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert lens_blur(imp) is imp
    with pytest.raises(ValidationError):
        lens_blur(imp, sigma_mm=0.1)
    with pytest.raises(ValidationError):
        lens_blur(imp, sigma_mm=0.1, pixel_pitch_mm=0.05, psf=torch.ones(3, 3))
    with pytest.raises(ValidationError):
        lens_blur(imp, sigma_mm=-0.1, pixel_pitch_mm=0.05)


def test_psf_bad_inputs():
    img = torch.rand(1, 3, 10, 10, dtype=torch.float64)
    with pytest.raises(ShapeError):
        psf_blur(img, torch.ones(4, 3))
    with pytest.raises(ShapeError):
        psf_blur(img, torch.ones(3, 3, 3))
    with pytest.raises(ValidationError):
        psf_blur(img, torch.full((3, 3), float("nan")))
    with pytest.raises(ShapeError):
        psf_blur(img[0], torch.ones(3, 3))


# --------------------------------------------------------------------------------------------------- response
def test_srgb_encode_against_colour_and_safe_gradients():
    x = torch.tensor([0.0, 1e-5, 0.002, 0.0031308, 0.004, 0.1, 0.5, 1.0], dtype=torch.float64)
    img = x.reshape(1, 1, 1, -1).expand(1, 3, 1, -1).clone().requires_grad_(True)
    y = srgb_encode(img)
    np.testing.assert_allclose(y[0, 0, 0].detach().numpy(), colour.cctf_encoding(x.numpy(), "sRGB"), atol=1e-12)
    y.sum().backward()
    assert torch.isfinite(img.grad).all()
    assert float(img.grad[0, 0, 0, 0]) == pytest.approx(12.92)
    neg = torch.full((1, 3, 1, 1), -0.01, dtype=torch.float64, requires_grad=True)
    srgb_encode(neg).sum().backward()
    assert torch.isfinite(neg.grad).all()


def test_gamma_encode_and_safe_gradient_at_zero():
    x = torch.tensor([0.0, 1e-7, 1e-3, 0.25, 1.0], dtype=torch.float64).reshape(1, 1, 1, -1).requires_grad_(True)
    y = gamma_encode(x, 2.2)
    np.testing.assert_allclose(
        y[0, 0, 0, 2:].detach().numpy(), x[0, 0, 0, 2:].detach().numpy() ** (1 / 2.2), rtol=1e-12
    )
    assert float(y[0, 0, 0, 0].detach()) == 0.0
    y.sum().backward()
    assert torch.isfinite(x.grad).all()
    with pytest.raises(ValidationError):
        apply_response(x.detach(), "log")


# ------------------------------------------------------------------------------------------------------ noise
def test_noise_reproducible_and_statistics():
    lin = torch.full((1, 3, 200, 200), 0.25, dtype=torch.float64)
    a = add_sensor_noise(lin, generator=torch.Generator().manual_seed(7))
    b = add_sensor_noise(lin, generator=torch.Generator().manual_seed(7))
    c = add_sensor_noise(lin, generator=torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)
    fw, rn = 10000.0, 5.0
    expected_var = (0.25 * fw + rn**2) / fw**2
    # 120 000 samples: the sample variance has a relative standard error sqrt(2/n) = 0.4 %; allow 5 sigma
    assert float(a.var()) == pytest.approx(expected_var, rel=0.02)
    assert float(a.mean()) == pytest.approx(0.25, abs=5 * math.sqrt(expected_var / a.numel()))


def test_noise_gradient_finite_at_zero_signal():
    lin = torch.zeros(1, 3, 4, 4, dtype=torch.float64, requires_grad=True)
    add_sensor_noise(lin, read_noise_electrons=0.0, generator=torch.Generator().manual_seed(0)).sum().backward()
    assert torch.isfinite(lin.grad).all()
    with pytest.raises(ValidationError):
        add_sensor_noise(lin, full_well_electrons=0.0)
    with pytest.raises(ValidationError):
        add_sensor_noise(lin, read_noise_electrons=-1.0)


def test_camera_noise_seeded():
    cam = Camera(WL5, noise=True, exposure=0.8)
    R = torch.full((1, WL5.numel(), 8, 8), 0.4, dtype=torch.float64)
    a = cam(R, torch.Generator().manual_seed(3))
    b = cam(R, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    assert float((a - Camera(WL5, exposure=0.8)(R)).abs().max()) > 0


# ------------------------------------------------------------------------------------------------- saturation
def test_saturation_clips_and_exposes_linear():
    cam = Camera(WL5, exposure=1.5)
    out = cam.capture(torch.ones(1, WL5.numel(), 2, 2, dtype=torch.float64))
    torch.testing.assert_close(out.linear, torch.full_like(out.linear, 1.5), rtol=0, atol=1e-12)
    assert out.saturated.all()
    torch.testing.assert_close(out.image, torch.ones_like(out.image), rtol=0, atol=1e-12)
    assert float(out.image.max()) <= 1.0 and float(out.image.min()) >= 0.0


# ----------------------------------------------------------------------------------------- autograd and dtype
def test_gradcheck_pipeline_interior():
    wl = torch.tensor([420.0, 480.0, 540.0, 600.0, 660.0], dtype=torch.float64)
    g = torch.Generator().manual_seed(5)
    R = (0.2 + 0.4 * torch.rand(1, 5, 5, 5, dtype=torch.float64, generator=g)).requires_grad_(True)
    exposure = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
    sigma = torch.tensor(0.06, dtype=torch.float64, requires_grad=True)
    cam = Camera(wl, geometry=CameraGeometry(0.25, (5, 5)))

    def f(R, exposure, sigma):
        cam.exposure, cam.blur_sigma_mm = exposure, sigma
        return cam(R)

    assert torch.autograd.gradcheck(f, (R, exposure, sigma), fast_mode=True)
    # full Jacobian in the camera parameters (few inputs)
    assert torch.autograd.gradcheck(lambda e, s: f(R.detach(), e, s), (exposure, sigma))
    noisy = Camera(wl, noise=True)

    def f_noise(R, exposure):
        noisy.exposure = exposure
        return noisy(R, torch.Generator().manual_seed(11))

    assert torch.autograd.gradcheck(f_noise, (R, exposure), fast_mode=True)
    gam = Camera(
        wl,
        response="gamma",
        psf=torch.tensor([[0.0, 0.1, 0.0], [0.1, 0.5, 0.15], [0.0, 0.15, 0.0]], dtype=torch.float64),
    )
    assert torch.autograd.gradcheck(gam, (R,), fast_mode=True)


def test_float32_matches_float64():
    g = torch.Generator().manual_seed(9)
    R = 0.05 + 0.6 * torch.rand(2, WL5.numel(), 16, 16, dtype=torch.float64, generator=g)
    kw = dict(blur_sigma_mm=0.08, geometry=CameraGeometry(0.8, (16, 16)), exposure=0.9)
    y64 = Camera(WL5, **kw)(R)
    cam32 = Camera(WL5.float(), **kw)
    y32 = cam32(R.float())
    assert y32.dtype == torch.float32 and cam32.sensitivities.dtype == torch.float32
    torch.testing.assert_close(y32.double(), y64, rtol=0, atol=1e-5)
    # moving a float64 camera to float32 gives the same buffers
    torch.testing.assert_close(Camera(WL5, **kw).float()(R.float()), y32, rtol=0, atol=1e-6)


# ---------------------------------------------------------------------------------------------------- errors
def test_raise_exception_wavelengths():
    with pytest.raises(WavelengthRangeError):
        Camera(torch.arange(360.0, 800.0, 10.0, dtype=torch.float64))
    with pytest.raises(WavelengthRangeError):
        Camera(torch.arange(400.0, 701.0, 10.0, dtype=torch.float64), sensitivities="Sigma SDMerill (NPL)")
    with pytest.raises(ValidationError):
        Camera(torch.tensor([500.0, 450.0, 600.0]))
    with pytest.raises(ValidationError):
        Camera(torch.tensor([500.0, float("nan")]))
    with pytest.raises(ShapeError):
        Camera(torch.zeros(2, 3))
    # the observer covers 360-830 nm, but the default LED-B3 illuminant only 380-780 nm
    Camera(torch.arange(360.0, 831.0, 10.0, dtype=torch.float64), illuminant="E", sensitivities="cie1931")


def test_raise_exception_names_and_params():
    with pytest.raises(ValidationError, match="illuminant"):
        Camera(WL5, illuminant="LED-XYZ")
    with pytest.raises(ValidationError, match="sensitivities"):
        Camera(WL5, sensitivities="Canon 5D")
    with pytest.raises(ValidationError):
        Camera(WL5, response="log")
    with pytest.raises(ValidationError):
        Camera(WL5, exposure=0.0)
    with pytest.raises(ValidationError):
        Camera(WL5, blur_sigma_mm=0.01, psf=torch.ones(3, 3))
    with pytest.raises(ShapeError):
        load_illuminant(torch.ones(5), WL5)
    with pytest.raises(ShapeError):
        load_sensitivities(torch.ones(2, WL5.numel()), WL5)
    with pytest.raises(ValidationError):
        load_illuminant(-torch.ones(WL5.numel()), WL5)


def test_raise_exception_reflectance():
    cam = Camera(WL5)
    with pytest.raises(ShapeError):
        cam(torch.ones(1, 10, 2, 2, dtype=torch.float64))
    with pytest.raises(ShapeError):
        cam(torch.ones(WL5.numel(), 2, 2, dtype=torch.float64))
    bad = torch.ones(1, WL5.numel(), 2, 2, dtype=torch.float64)
    bad[0, 3, 0, 0] = float("nan")
    with pytest.raises(ValidationError):
        cam(bad)
    with pytest.raises(ValidationError):
        cam(-torch.ones(1, WL5.numel(), 2, 2, dtype=torch.float64))


# ---------------------------------------------------------------------------------------------------- geometry
def test_geometry():
    g = CameraGeometry(12.0, (300, 400), working_distance_mm=6.0)
    assert g.pixel_pitch_mm == pytest.approx(0.03)
    assert g.field_of_view_height_mm == pytest.approx(9.0)
    assert g.angular_field_of_view_deg == pytest.approx(2 * math.degrees(math.atan(1.0)))
    h = CameraGeometry.from_angle(90.0, 400, working_distance_mm=6.0)
    assert h.field_of_view_mm == pytest.approx(12.0) and h.image_size == (400, 400)
    assert Camera(WL5, geometry=g).pixel_pitch_mm == pytest.approx(0.03)
    for bad in (
        dict(field_of_view_mm=0.0),
        dict(working_distance_mm=-1.0),
        dict(image_size=(0, 4)),
        dict(image_size=(2.5, 4)),
    ):
        with pytest.raises(ValidationError):
            CameraGeometry(**bad)
    with pytest.raises(ValidationError):
        CameraGeometry.from_angle(180.0)


# ------------------------------------------------------------------------------------------- dermoscopy optics
def test_dermoscopy_white_diffuser_is_one_in_every_mode():
    # a lossless white diffuser under the plate: the stack returns the plate's normal-incidence reflection R_p
    # (specular, the incoherent air/glass + glass/fluid sum, written out here) and 1 − R_p diffuse
    ones = torch.ones(1, 4, 2, 2, dtype=torch.float64)
    for polarised in (True, False):
        for plate, (n1, n2) in (
            (None, (1.0, 1.0)),
            (ContactPlate(), (1.52, 1.33)),
            (ContactPlate(1.6, 1.47), (1.6, 1.47)),
        ):
            r1, r2 = ((1.0 - n1) / (1.0 + n1)) ** 2, ((n1 - n2) / (n1 + n2)) ** 2
            rp = r1 + (1 - r1) ** 2 * r2 / (1 - r1 * r2)
            r = dermoscopy_reflectance((1.0 - rp) * ones, rp, polarised=polarised, contact_plate=plate)
            torch.testing.assert_close(r, ones, rtol=0, atol=1e-14)


def test_dermoscopy_limits():
    g = torch.Generator().manual_seed(2)
    rd = 0.6 * torch.rand(2, 4, 3, 3, dtype=torch.float64, generator=g)
    rs = torch.tensor([0.02, 0.03, 0.04, 0.05], dtype=torch.float64)
    full = rs[None, :, None, None].expand_as(rd)
    torch.testing.assert_close(dermoscopy_reflectance(rd, rs, polarised=False), rd + full, rtol=0, atol=1e-15)
    torch.testing.assert_close(dermoscopy_reflectance(rd, rs, extinction_ratio=0.0), rd, rtol=0, atol=1e-15)
    eps = 1e-3
    torch.testing.assert_close(
        dermoscopy_reflectance(rd, rs, extinction_ratio=eps), rd + 2 * eps / (1 + eps) * full, rtol=0, atol=1e-15
    )
    # a plate index-matched to air and fluid has no interfaces: same as no plate
    torch.testing.assert_close(
        dermoscopy_reflectance(rd, rs, polarised=False, contact_plate=ContactPlate(1.0, 1.0)),
        rd + full,
        rtol=0,
        atol=1e-15,
    )
    # contact plate: the stack's Rd, Rs already hold the plate; only the white reference (1 − R_p diffuse) changes
    dark = torch.full((1, 4, 1, 1), 0.05, dtype=torch.float64)
    rp, _ = ContactPlate().reflectance_transmittance()
    torch.testing.assert_close(
        dermoscopy_reflectance(dark, 0.0, extinction_ratio=0.0, contact_plate=ContactPlate()),
        dark / (1.0 - rp),
        rtol=1e-14,
        atol=0,
    )


def test_contact_plate_against_series_of_reflections():
    """R_p and T_p from summing the incoherent reflections inside the plate term by term."""
    plate = ContactPlate(1.52, 1.33)
    r1 = ((1.0 - 1.52) / (1.0 + 1.52)) ** 2
    r2 = ((1.52 - 1.33) / (1.52 + 1.33)) ** 2
    R = r1 + sum((1 - r1) ** 2 * r2 * (r1 * r2) ** n for n in range(60))
    T = sum((1 - r1) * (1 - r2) * (r1 * r2) ** n for n in range(60))
    rp, tp = plate.reflectance_transmittance()
    assert rp == pytest.approx(R, rel=1e-14) and tp == pytest.approx(T, rel=1e-14)
    assert rp + tp == pytest.approx(1.0, rel=1e-14)  # non-absorbing


def test_dermoscopy_raise_exception():
    rd = torch.full((1, 4, 2, 2), 0.3, dtype=torch.float64)
    with pytest.raises(ShapeError):
        dermoscopy_reflectance(rd, torch.zeros(3))
    with pytest.raises(ValidationError):
        dermoscopy_reflectance(rd, 1.5)
    with pytest.raises(ValidationError):
        dermoscopy_reflectance(rd * float("nan"), 0.0)
    with pytest.raises(ValidationError):
        dermoscopy_reflectance(rd, 0.0, extinction_ratio=2.0)
    with pytest.raises(ValidationError):
        ContactPlate(0.9, 1.33)
    for field, value in (
        ("plate_mm", 0.0),
        ("plate_mm", -1.0),
        ("plate_mm", float("nan")),
        ("fluid_mm", -0.01),
        ("fluid_mm", 6.0),
        ("plate_mua", 0.0),
        ("fluid_index", float("inf")),
    ):
        with pytest.raises(ValidationError, match=field):
            ContactPlate(**{field: value})


# ------------------------------------------------------------------------------------------- colour correction
def test_colour_correction_matrix_against_colour_science_fit():
    """Same fit from colour-science's own camera RGB (training_data_sds_to_RGB) and sRGB (sd_to_XYZ, XYZ_to_RGB)."""
    sens = colour.MSDS_CAMERA_SENSITIVITIES["Nikon 5100 (NPL)"].copy().align(SHAPE5)
    ill = colour.SDS_ILLUMINANTS["D65"].copy().align(SHAPE5)
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(SHAPE5)
    sds = checker_sds(24)
    training = colour.MultiSpectralDistributions(np.stack([sd.values for sd in sds], axis=1), SHAPE5)
    rgb, rgb_w = colour.characterisation.training_data_sds_to_RGB(training, sens, ill)
    cam_rgb = rgb / ((sens.values * ill.values[:, None]).sum(0) * rgb_w)
    xyz = np.stack([colour.sd_to_XYZ(sd, cmfs, ill, method="Integration") for sd in sds]) / 100.0
    xyz_w = colour.sd_to_XYZ(colour.sd_ones(SHAPE5), cmfs, ill, method="Integration") / 100.0
    kw = dict(
        colourspace=colour.RGB_COLOURSPACES["sRGB"],
        illuminant=colour.XYZ_to_xy(xyz_w),
        chromatic_adaptation_transform="Bradford",
        apply_cctf_encoding=False,
    )
    ref = colour.XYZ_to_RGB(xyz, **kw) / colour.XYZ_to_RGB(xyz_w, **kw)
    m_ref = colour.characterisation.matrix_colour_correction_Cheung2004(cam_rgb, ref, terms=3)
    m_ref = m_ref / m_ref.sum(axis=1, keepdims=True)
    cam = Camera(WL5, illuminant="D65", quadrature="riemann", colour_correction=True)
    np.testing.assert_allclose(cam.colour_correction_matrix.numpy(), m_ref, rtol=1e-8, atol=1e-10)


def test_colour_correction_keeps_white_and_reduces_delta_e():
    from skinoptics.imaging.colour import delta_e2000, srgb_to_lab

    R = as_image(np.stack([sd.values for sd in checker_sds(24)]))
    for ill in ("D65", "LED-B3"):
        ref = Camera(WL5, illuminant=ill, sensitivities="cie1931", exposure=0.9)(R)
        plain = Camera(WL5, illuminant=ill, exposure=0.9, colour_correction=False)
        cc = Camera(WL5, illuminant=ill, exposure=0.9, colour_correction=True)
        torch.testing.assert_close(cc.white_image(), plain.white_image(), rtol=0, atol=1e-12)
        de_plain = float(delta_e2000(srgb_to_lab(plain(R)), srgb_to_lab(ref)).mean())
        de_cc = float(delta_e2000(srgb_to_lab(cc(R)), srgb_to_lab(ref)).mean())
        # measured: D65 6.62 -> 0.85, LED-B3 6.26 -> 0.71 (mean CIEDE2000 over the 24 patches)
        assert de_cc < 1.0 < 5.0 < de_plain
    with pytest.raises(ValidationError):
        Camera(WL5, sensitivities="cie1931", colour_correction=True)
    with pytest.raises(ValidationError):
        Camera(WL5, white_balance=False, colour_correction=True)
