"""Check of the Cramér-Rao bound against the inversion: the empirical spread of :func:`fit_image` over noisy renders.

A uniform skin patch of a phantom is imaged by a device (its camera with shot + read noise, no blur: the pixel-wise
fit does not model blur) many times over; every pixel is inverted for (epidermal melanin, blood, SO2) with the
other parameters at their true values. The image model's Fisher information is ``J = ∂μ/∂θᵀ Σ⁻¹ ∂μ/∂θ`` with
``μ(θ) = camera.linear(R(θ))`` — the device's own colour-corrected linear values, whose noise
(:func:`~skinoptics.imaging.camera.sensor.add_sensor_noise`) has variance ``(N_fw μ + σ_r²) / N_fw²`` — and
``∂μ/∂θ`` is taken by :func:`torch.func.jacrev` through the image solver. The response curve is a per-channel
invertible map, so the bound in linear values is the bound for the encoded image too.
"""

from __future__ import annotations

import torch

from ..imaging.camera.optics import specular_fraction
from ..imaging.dermatoscope import camera_from_device
from ..inversion import fit_image
from ..solvers import DEFAULT_IMAGE_SOLVER, reflectance

__all__ = ["crb_vs_inversion", "CHECK_PARAMETERS"]

CHECK_PARAMETERS = ("epidermal_melanin", "blood", "so2")


def crb_vs_inversion(
    model,
    *,
    illuminant: str = "LED-B3",
    sensor: str = "Nikon 5100 (NPL)",
    colour_correction: bool = True,
    full_well_electrons: float = 20000.0,
    read_noise_electrons: float = 5.0,
    pixels: int = 20,
    seed: int = 0,
    wavelengths=None,
    method: str = DEFAULT_IMAGE_SOLVER,
    max_iter: int = 40,
) -> dict:
    """Empirical std of the per-pixel inversion over ``pixels²`` noisy pixels vs the CRB.

    Parameters
    ----------
    model : SkinModel
        The skin (its map values are the truth).
    illuminant, sensor, colour_correction, full_well_electrons, read_noise_electrons
        The device (the defaults: the demo trial's device A without blur).
    pixels : int
        Side of the noisy patch (``pixels²`` independent noise draws).
    wavelengths : Tensor (L,), optional
        Grid [nm] (default 400-700 nm, 31 nodes).

    Returns
    -------
    dict
        ``truth``, ``crb``, ``empirical_std``, ``ratio`` (empirical / CRB) and ``mean_bias`` per parameter
        (units of the parameter), and ``converged`` (fraction of pixels).
    """
    from .data import alias_value

    wl = wavelengths if wavelengths is not None else torch.linspace(400.0, 700.0, 31, dtype=torch.float64)
    kw = dict(illuminant=illuminant, camera=sensor, colour_correction=colour_correction)
    noise = dict(full_well_electrons=full_well_electrons, read_noise_electrons=read_noise_electrons)
    cam = camera_from_device({**kw, "noise": noise}, wavelengths=wl)
    cam_fit = camera_from_device(kw, wavelengths=wl)
    w_spec = specular_fraction(polarised=True)
    theta0 = torch.tensor([alias_value(model, k) for k in CHECK_PARAMETERS], dtype=wl.dtype)

    def apparent(theta):
        maps = {k: theta[i].reshape(1, 1, 1) for i, k in enumerate(CHECK_PARAMETERS)}
        res = reflectance(model.optical_properties(wl, maps), method, "collimated")
        return (res.diffuse + w_spec * res.specular).reshape(-1)

    def mu(theta):
        return cam_fit.linear(apparent(theta).reshape(1, -1, 1, 1)).reshape(-1)

    m0, G = mu(theta0).detach(), torch.func.jacrev(mu)(theta0).detach()  # (3,), (3, 3)
    var = (full_well_electrons * m0 + read_noise_electrons**2) / full_well_electrons**2
    J = G.T @ (G / var[:, None])
    bound = torch.linalg.inv(J).diagonal().sqrt()
    R = apparent(theta0).detach().reshape(1, -1, 1, 1).expand(1, wl.numel(), pixels, pixels).contiguous()
    image = cam.capture(R, torch.Generator().manual_seed(seed)).image
    fit = fit_image(image, model, camera=cam_fit, free=CHECK_PARAMETERS, method=method, max_iter=max_iter)
    out = dict(truth={}, crb={}, empirical_std={}, ratio={}, mean_bias={})
    for i, k in enumerate(CHECK_PARAMETERS):
        est = fit.params[k].reshape(-1)
        out["truth"][k] = float(theta0[i])
        out["crb"][k] = float(bound[i])
        out["empirical_std"][k] = float(est.std())
        out["ratio"][k] = float(est.std() / bound[i])
        out["mean_bias"][k] = float(est.mean() - theta0[i])
    out["converged"] = float(fit.converged.double().mean())
    out["pixels"] = pixels * pixels
    return out


def lesion_round_trip(
    host,
    lesion_type,
    *,
    pixels: int = 48,
    field_of_view_mm: float = 8.0,
    radius_mm: float = 2.5,
    rgb: bool = False,
    seed: int = 0,
):
    """Round trip of the lesion parameters (:func:`skinoptics.inversion.lesion.lesion_column`) on a rendered
    library lesion.

    The lesion type is composed into ``host`` under a disk of ``radius_mm`` with every structure profile at 1 and
    rendered by the :class:`~skinoptics.imaging.Dermatoscope` (image solver, lateral transport on, ε = 0, every
    wavelength solved); the mean diffuse reflectance of the central 4×4 pixels is fitted by
    :func:`~skinoptics.inversion.fit_spectra` with every lesion parameter of the column free. ``rgb=True``: the
    central 8×8 pixels are instead imaged by the demo's device A without blur (LED-B3, Nikon D5100 + ColorChecker
    matrix, 20000 e⁻ / 5 e⁻ noise, seed ``seed``) and fitted pixel by pixel by
    :func:`~skinoptics.inversion.fit_image` with the lesion's chromophores free (collagen scattering held at the
    host's: three RGB values), the estimate being the mean over the 64 pixels.

    Returns
    -------
    dict
        ``truth``, ``fit``, ``std`` and ``relative_error`` per lesion parameter.
    """
    from ..imaging import CameraGeometry, disk_mask
    from ..imaging.dermatoscope import Dermatoscope
    from ..inversion import fit_spectra
    from ..inversion.lesion import LESION_PARAMETERS, lesion_bounds, lesion_column
    from ..tissue.lesion_types import compose_lesion, load_lesion_type

    wl = torch.linspace(400.0, 700.0, 31, dtype=torch.float64)
    geom = CameraGeometry(field_of_view_mm, (pixels, pixels))
    scope = Dermatoscope.from_device(
        {"extinction_ratio": 0.0}, wavelengths=wl, geometry=geom, method=DEFAULT_IMAGE_SOLVER, band_tolerance=0.0
    )
    lt = load_lesion_type(lesion_type) if isinstance(lesion_type, str) else lesion_type
    mask = disk_mask((pixels, pixels), geom.pixel_pitch_mm, radius_mm)[:, 0].double()
    ones = {c.name: torch.ones(1, pixels, pixels, dtype=torch.float64) for c in lt.components}
    comp = compose_lesion(host, lt, mask, pixel_pitch_mm=geom.pixel_pitch_mm, profiles=ones)
    R = scope.render(comp.model, comp.maps).reflectance[0]
    c = pixels // 2
    spectrum = R[:, c - 2 : c + 2, c - 2 : c + 2].reshape(wl.numel(), -1).mean(-1)[None]
    col = lesion_column(host, lt)
    free = tuple(k for k in LESION_PARAMETERS if k in col.map_aliases and not (rgb and k == "collagen_scattering"))
    if rgb:
        kw = dict(illuminant="LED-B3", camera="Nikon 5100 (NPL)", colour_correction=True)
        cam = camera_from_device(
            {**kw, "noise": dict(full_well_electrons=20000.0, read_noise_electrons=5.0)}, wavelengths=wl
        )
        crop = R[:, c - 4 : c + 4, c - 4 : c + 4][None].contiguous()
        image = cam.capture(crop, torch.Generator().manual_seed(seed)).image
        fit = fit_image(
            image, col, camera=camera_from_device(kw, wavelengths=wl), free=free, bounds=lesion_bounds(col, free),
            method=DEFAULT_IMAGE_SOLVER, specular=0.0, n_starts=3,
        )  # fmt: skip
        est = {k: v.reshape(-1).mean() for k, v in fit.params.items()}
        spread = {k: v.reshape(-1).std() for k, v in fit.params.items()}
    else:
        fit = fit_spectra(
            spectrum, wl, col, free, bounds=lesion_bounds(col, free), method=DEFAULT_IMAGE_SOLVER, n_starts=3
        )
        est = {k: v[0] for k, v in fit.params.items()}
        spread = {k: v[0] for k, v in fit.std.items()}
    out = dict(truth={}, fit={}, std={}, relative_error={})
    for k in free:
        lname, fld, factor = col.map_targets(k)[0]
        layer = col.layer(lname)
        truth = (layer.scattering.a_prime_per_mm if fld == "a_prime_per_mm" else getattr(layer, fld)) / factor
        out["truth"][k] = float(truth)
        out["fit"][k] = float(est[k])
        out["std"][k] = float(spread[k])
        out["relative_error"][k] = float(est[k] / truth - 1.0)
    return out
