"""The differentiable device a design optimises: illumination, colour correction, exposure and polariser → colours.

:class:`DesignVariables` holds the unconstrained variables; :meth:`DesignVariables.device` turns them into a
:class:`DeviceCurves` (illuminant ``E (L,)``, colour-corrected sensitivities, exposure, extinction ratio) that acts
on apparent reflectance spectra exactly as :class:`~skinoptics.imaging.Camera` does on an image (trapezoid
quadrature, white balance, colour correction, white balance again, exposure), so the optimised design is exported
as a plain :class:`~skinoptics.imaging.Camera` with tensor illuminant and sensitivities (:meth:`DeviceCurves.camera`).

Constraints, by construction (no penalty terms):

- the illumination is a non-negative mix ``E = Σ_k w_k B_k`` of unit-power spectra [1/nm] (:mod:`.basis`), with
  ``Σ_k w_k = power`` (the total optical power relative to the start device's LED at unit power);
- the exposure (white level after white balance, 1 = saturation) is ``t = t_max · s`` with ``s`` in the spec's
  exposure interval and ``t_max = min(1, power · min_c W_c(E) / min_c W_c(E_start))``, where ``W_c(E) = ∫ E S_c dλ``
  is channel c's raw white signal: a spectrum that starves a channel cannot reach the same white level without
  more light;
- the extinction ratio is log-uniform in the spec's interval; the LED count is enforced by pruning the mix to its
  ``max_leds`` largest weights (:meth:`DesignVariables.prune`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..imaging.camera.colorimetry import colour_correction_matrix
from ..imaging.camera.data import load_illuminant, load_sensitivities
from ..imaging.camera.quadrature import quadrature_weights
from ..imaging.colour import delta_e2000
from .basis import gaussian_leds, led_basis, unit_power

__all__ = ["DesignVariables", "DeviceCurves", "linear_to_lab", "raw_white"]


def raw_white(E: Tensor, S: Tensor, w: Tensor) -> Tensor:
    """Raw white signal ``(3,)`` of sensitivities ``S (3, L)`` under ``E (L,)`` with quadrature weights ``w`` [nm]."""
    return (S * (E * w)[None]).sum(-1)


def linear_to_lab(linear: Tensor) -> Tensor:
    """Linear sRGB ``(…, 3)`` (clipped to [0, 1] as a sensor saturates) → CIELAB D65 ``(…, 3)``, differentiable
    (the sRGB transfer, then :func:`kornia.color.rgb_to_lab`, as :func:`skinoptics.imaging.colour.srgb_to_lab`)."""
    import kornia

    x = linear.clamp(1e-6, 1.0)
    srgb = torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return kornia.color.rgb_to_lab(srgb.reshape(-1, 3, 1, 1)).reshape(linear.shape)


@dataclass
class DeviceCurves:
    """One device's spectral curves on the design grid.

    Attributes
    ----------
    wavelengths : Tensor (L,) [nm]
    illuminant : Tensor (L,) [1/nm]
        Relative spectral power (unit power × the mix's total power).
    sensitivities : Tensor (3, L)
        Colour-corrected (or raw) camera sensitivities, white-balanced once (what :class:`Camera` folds in).
    exposure : Tensor ()
        White level after white balance (1 = saturation).
    extinction_ratio : Tensor ()
        Crossed-polariser extinction ε: the specular weight is 2ε/(1+ε) (:func:`dermoscopy_reflectance`).
    """

    wavelengths: Tensor
    illuminant: Tensor
    sensitivities: Tensor
    exposure: Tensor
    extinction_ratio: Tensor

    def linear(self, diffuse: Tensor, specular: Tensor) -> Tensor:
        """White-balanced, exposed linear values ``(…, 3)`` of diffuse ``Rd (…, L)`` and specular ``Rs (L,)``
        reflectance, as :meth:`Camera.linear` of the cross-polarised apparent reflectance (no blur, no noise)."""
        eps = self.extinction_ratio
        R = diffuse + (2 * eps / (1 + eps)) * specular
        K = self.sensitivities * (self.illuminant * quadrature_weights(self.wavelengths))[None]
        gains = 1.0 / K.sum(-1)
        return self.exposure * gains * torch.einsum("cl,...l->...c", K, R)

    def camera(self, geometry, *, blur_sigma_mm=None, noise=None):
        """This device as a :class:`~skinoptics.imaging.Camera` (tensor illuminant and sensitivities)."""
        from ..imaging.dermatoscope import camera_from_device

        device = dict(
            illuminant=self.illuminant.detach(),
            camera=self.sensitivities.detach(),
            exposure=float(self.exposure),
            colour_correction=False,  # the design's curves already hold its colour-correction matrix
            blur_sigma_mm=blur_sigma_mm,
            noise=dict(noise) if noise else False,
        )
        return camera_from_device(device, wavelengths=self.wavelengths, geometry=geometry)


class DesignVariables(torch.nn.Module):
    """The continuous design variables of one sensor (unconstrained parameters; see the module docstring).

    Parameters
    ----------
    wavelengths : Tensor (L,) [nm]
    sensor : str
        Camera sensitivities (a ``colour.MSDS_CAMERA_SENSITIVITIES`` name).
    variables, constraints : dict
        The spec's ``[variables]`` and ``[constraints]`` sections.
    start_illuminant : str
        The start device's illuminant: the unit-power reference of ``power`` and of the exposure limit, and the
        illuminant the colour-correction matrix is first fitted under.
    start_exposure, start_extinction : float
        Values kept when the spec does not free them.
    """

    def __init__(self, wavelengths, sensor, variables, constraints, start_illuminant, start_exposure, start_extinction):
        super().__init__()
        wl = wavelengths
        self.wl, self.var, self.con = wl, variables, constraints
        self.w = quadrature_weights(wl)
        self.S = load_sensitivities(sensor, wl)
        E0 = unit_power(load_illuminant(start_illuminant, wl), wl)
        self.white_ref = float(raw_white(E0, self.S, self.w).min())
        if variables["illumination"] == "mix":
            self.basis = led_basis(variables["basis"], wl)
            K = self.basis.shape[0]
            # start: the mix closest (least squares, non-negative by clipping) to the start LED
            sol = torch.linalg.lstsq(self.basis.T, E0[:, None]).solution[:, 0].clamp_min(1e-3)
            self.logit_w = torch.nn.Parameter(torch.log(sol / sol.sum()))
            self.register_buffer("keep", torch.ones(K, dtype=torch.bool))
        else:
            K = variables["leds"]
            lo, hi = float(wl[0]) + 10.0, float(wl[-1]) - 10.0
            self.peak_lo, self.peak_hi = lo, hi
            frac = (torch.arange(K, dtype=wl.dtype) + 0.5) / K
            self.u_peak = torch.nn.Parameter(torch.logit(frac))
            self.logit_w = torch.nn.Parameter(torch.zeros(K, dtype=wl.dtype))
            self.register_buffer("keep", torch.ones(K, dtype=torch.bool))
        # colour correction: the ColorChecker fit under the start illuminant, then free (9 entries)
        M = colour_correction_matrix(self.S, E0, self.w, wl, "trapezoid")
        self.M = torch.nn.Parameter(M.clone(), requires_grad=variables["colour_correction"])
        lo, hi = constraints["exposure"]
        s0 = min(max(start_exposure, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
        self.u_exp = torch.nn.Parameter(
            torch.logit(torch.tensor((s0 - lo) / (hi - lo), dtype=wl.dtype)), requires_grad=variables["exposure"]
        )
        lo, hi = (math.log(x) for x in constraints["extinction_ratio"])
        e0 = min(max(math.log(start_extinction), lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
        self.u_ext = torch.nn.Parameter(
            torch.logit(torch.tensor((e0 - lo) / (hi - lo), dtype=wl.dtype)),
            requires_grad=variables["extinction_ratio"],
        )

    # ------------------------------------------------------------------------------------------------ pieces
    def spectra(self) -> Tensor:
        """Unit-power LED spectra ``(K, L)`` [1/nm] of the mix (fixed basis, or Gaussians at the free peaks)."""
        if self.var["illumination"] == "mix":
            return self.basis
        peaks = self.peak_lo + (self.peak_hi - self.peak_lo) * torch.sigmoid(self.u_peak)
        return gaussian_leds(peaks, self.var["fwhm_nm"], self.wl)

    def peaks_nm(self) -> Tensor | None:
        """Free LED peak wavelengths ``(K,)`` [nm] (None for a basis mix)."""
        if self.var["illumination"] == "mix":
            return None
        return self.peak_lo + (self.peak_hi - self.peak_lo) * torch.sigmoid(self.u_peak)

    def weights(self) -> Tensor:
        """Non-negative mix weights ``(K,)`` summing to ``constraints.power`` (pruned LEDs are 0)."""
        logits = self.logit_w.masked_fill(~self.keep, -math.inf)
        return self.con["power"] * torch.softmax(logits, 0)

    def illuminant(self) -> Tensor:
        """``E (L,)`` [1/nm] = Σ_k w_k B_k."""
        return self.weights() @ self.spectra()

    def prune(self, max_leds: int) -> None:
        """Keep the ``max_leds`` largest weights of the mix (the LED-count constraint)."""
        with torch.no_grad():
            w = self.weights()
            if int(self.keep.sum()) <= max_leds:
                return
            keep = torch.zeros_like(self.keep)
            keep[torch.topk(w, max_leds).indices] = True
            self.keep.copy_(keep)

    def device(self, colour_correction: bool = True) -> DeviceCurves:
        """The :class:`DeviceCurves` of the current variables (``colour_correction=False``: camera RGB, M = I)."""
        E = self.illuminant()
        g = 1.0 / raw_white(E, self.S, self.w)
        S = g[:, None] * self.S
        if colour_correction:
            S = self.M @ S
        lo, hi = self.con["exposure"]
        t_max = (self.con["power"] * raw_white(E / self.con["power"], self.S, self.w).min() / self.white_ref).clamp(
            max=1.0
        )
        exposure = t_max * (lo + (hi - lo) * torch.sigmoid(self.u_exp))
        elo, ehi = (math.log(x) for x in self.con["extinction_ratio"])
        eps = torch.exp(elo + (ehi - elo) * torch.sigmoid(self.u_ext))
        return DeviceCurves(self.wl, E, S, exposure, eps)


def colour_errors(dev: DeviceCurves, data) -> dict[str, Tensor]:
    """ΔE00 of lesion core and skin colours ``(P,)`` against the ground truth, and the luminance contrast."""
    from ..imaging.colour import REC709_LUMINANCE

    les = dev.linear(data.lesion, data.specular)
    skin = dev.linear(data.skin, data.specular)
    lab_l, lab_s = linear_to_lab(les), linear_to_lab(skin)
    y = torch.as_tensor(REC709_LUMINANCE, dtype=les.dtype)
    contrast = 1.0 - (les.clamp(0, 1) @ y) / (skin.clamp(0, 1) @ y)
    return dict(
        de00_lesion=delta_e2000(lab_l, data.truth_lesion, dim=-1),
        de00_skin=delta_e2000(lab_s, data.truth_skin, dim=-1),
        contrast=contrast,
    )


def stock_curves(device: dict, wavelengths: Tensor) -> DeviceCurves:
    """A trial device table (illuminant, camera, exposure, ε) as raw white-balanced :class:`DeviceCurves` (no
    colour correction: what its sensor records, for the Cramér-Rao bound)."""
    wl = wavelengths
    w = quadrature_weights(wl)
    E = unit_power(load_illuminant(device["illuminant"], wl), wl)
    S = load_sensitivities(device["camera"], wl)
    eps = device["extinction_ratio"] if device["polarised"] else 1.0
    return DeviceCurves(
        wl, E, S / raw_white(E, S, w)[:, None], wl.new_tensor(float(device["exposure"])), wl.new_tensor(float(eps))
    )
