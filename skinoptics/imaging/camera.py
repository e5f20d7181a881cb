"""Dermatoscope camera: spectral reflectance image → RGB image.

The model, in the order the light meets it::

    reflectance R(λ) (B, L, H, W)  [apparent reflectance: diffuse + whatever specular the optics let through,
        │                           see dermoscopy_reflectance]
        ▼  spectral integration       raw_c = Σ_λ w_λ E(λ) R(λ) S_c(λ)                (B, 3, H, W)
        ▼  lens blur (PSF)            Gaussian (kornia) or a given kernel, FFT above a size threshold
        ▼  white balance, exposure    lin_c = exposure · raw_c / raw_c[white]      (white diffuser → exposure)
           (optional colour correction: a white-preserving 3x3 matrix to linear sRGB, folded into S_c)
        ▼  sensor noise (optional)    Poisson-Gaussian shot + read noise, Gaussian approximation
        ▼  saturation                 clip to [0, 1]
        ▼  response curve             sRGB transfer (kornia), gamma, or linear
    image (B, 3, H, W) in [0, 1]

Spectral data (illuminants, camera sensitivities, colour-matching functions) come from colour-science, are
resampled once onto the wavelength grid with colour's own interpolator for each dataset (the one
:meth:`colour.SpectralDistribution.align` uses) and are then held as tensors.

Quadrature
----------
``raw_c = Σ_i w_i E(λ_i) R(λ_i) S_c(λ_i)``, with weights ``w`` [nm] from :func:`quadrature_weights`:

* ``"trapezoid"`` (default): ``w_0 = (λ_1-λ_0)/2``, ``w_i = (λ_{i+1}-λ_{i-1})/2``, ``w_{L-1} = (λ_{L-1}-λ_{L-2})/2``,
  the trapezoidal rule over ``[λ_0, λ_{L-1}]``, exact for piecewise-linear integrands; any increasing grid.
* ``"riemann"``: as trapezoid but the two end weights are the full neighbour spacing, so on a uniform grid every
  ``w_i = Δλ``: colour-science's ``"Integration"`` convention of :func:`colour.sd_to_XYZ`.

A single wavelength gets ``w = 1``. After white balance the overall scale of ``w`` cancels; only the relative weights
matter.

* ``"projected"`` (camera-matched): the reflectance is taken as piecewise linear between the nodes (constant beyond
  the outer ones) and integrated against the illuminant and sensitivities tabulated on a 1 nm grid over
  ``spectral_range_nm``: ``raw_c = Σ_i K_ci R(λ_i)`` with ``K_ci = ∫ E(λ) S_c(λ) φ_i(λ) dλ`` (``φ_i`` the hat
  function of node ``i``; :func:`projected_kernel`). The camera curves are then never undersampled, however few
  nodes are solved; only the reflectance is interpolated, linearly. Which rule is closer to the 1 nm result depends
  on the spectrum: on the bench's skin scene the projected rule wins at 3-8 uniform nodes and loses at 12-16, and
  on some ColorChecker patches the sampled rule wins at 4 nodes. With :func:`camera_matched_wavelengths` the nodes
  sit at quantiles of the camera's white signal. ``skinoptics bench`` measures the schemes against a 1 nm render.

Whatever the scheme, :attr:`Camera.kernel` ``(3, L)`` holds the per-node weights the camera applies
(``S_c(λ_i) E(λ_i) w_i`` for the sampled rules).

Camera geometry
---------------
The dermatoscope images the skin plane at the working distance ``d`` (6 mm in VCT-Derma). The field of view at the
skin ``FOV`` [mm] (its width) and the number of pixels ``W`` give the pixel pitch ``p = FOV / W`` [mm/pixel] (square
pixels); the full angular field is ``2·atan(FOV / (2 d))``. This is a pinhole model at a fixed focus: no distortion,
no vignetting (cos⁴ fall-off), no depth of field. Lens blur is given in mm at the skin plane and converted to pixels
with ``p``. The default field (10 mm over 256 pixels) is a choice of this package, not a VCT-Derma value.

References
----------
.. [Healey1994] G. E. Healey, R. Kondepudy, "Radiometric CCD camera calibration and noise estimation", IEEE TPAMI
   16(3), 267-276 (1994) (shot + read noise model).
.. [Foi2008] A. Foi et al., "Practical Poissonian-Gaussian noise modeling and fitting for single-image raw-data",
   IEEE TIP 17(10), 1737-1754 (2008) (Gaussian approximation with signal-dependent variance).
.. [IEC61966] IEC 61966-2-1:1999, sRGB transfer function.
.. [Hecht] E. Hecht, Optics, §8 (Malus's law, extinction ratio of polarisers) and §4.6 (Fresnel equations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import colour
import kornia
import numpy as np
import torch
from torch import nn

from ..errors import ShapeError, ValidationError, WavelengthRangeError
from ..fresnel import normal_incidence

__all__ = [
    "Camera",
    "CameraGeometry",
    "CameraOutput",
    "ContactPlate",
    "DEFAULT_ILLUMINANT",
    "DEFAULT_SENSITIVITIES",
    "FFT_MIN_KERNEL_PSF",
    "FFT_MIN_KERNEL_GAUSSIAN",
    "quadrature_weights",
    "projected_kernel",
    "camera_matched_wavelengths",
    "load_illuminant",
    "load_sensitivities",
    "spectral_to_raw",
    "white_balance_gains",
    "colour_correction_matrix",
    "lens_blur",
    "gaussian_psf_blur",
    "psf_blur",
    "add_sensor_noise",
    "apply_response",
    "srgb_encode",
    "gamma_encode",
    "dermoscopy_reflectance",
]

#: Default illuminant: CIE LED-B3, a phosphor-converted white LED (CIE 15:2018 LED series), CCT about 4100 K.
DEFAULT_ILLUMINANT = "LED-B3"
#: Default camera: Nikon D5100 spectral sensitivities measured by NPL (colour.MSDS_CAMERA_SENSITIVITIES).
DEFAULT_SENSITIVITIES = "Nikon 5100 (NPL)"
#: CIE observer names accepted as ``sensitivities``: colour-matching functions → XYZ → linear sRGB.
_OBSERVER_ALIASES = {
    "cie1931": "CIE 1931 2 Degree Standard Observer",
    "cie1964": "CIE 1964 10 Degree Standard Observer",
}
#: A general (non-separable) PSF switches from direct convolution to FFT at this kernel side [px]. Measured on the
#: 2-core CPU machine with kornia 0.9 (3-channel images): 256² direct/FFT 4.2/1.2 ms at 15 px; 1024² 95/56 ms at
#: 15 px, 68/63 ms at 9 px, 233/88 ms at 31 px.
FFT_MIN_KERNEL_PSF = 15
#: A Gaussian PSF uses kornia's separable filter (cost ∝ k) up to this kernel side [px], FFT above. Measured: 1024²
#: separable/FFT 41/88 ms at 31 px, 58/61 ms at 51 px, 107/71 ms at 101 px.
FFT_MIN_KERNEL_GAUSSIAN = 65

_SRGB_THRESHOLD = 0.0031308


# ---------------------------------------------------------------------------------------------------- validation
def _check_wavelengths(wavelengths) -> torch.Tensor:
    if not isinstance(wavelengths, torch.Tensor):
        wavelengths = torch.as_tensor(np.asarray(wavelengths, dtype=np.float64))
    if wavelengths.ndim != 1 or wavelengths.numel() == 0:
        raise ShapeError(f"wavelengths must be a non-empty 1-D tensor (L,) [nm], got shape {tuple(wavelengths.shape)}")
    if not torch.is_floating_point(wavelengths):
        wavelengths = wavelengths.to(torch.float64)
    if not bool(torch.isfinite(wavelengths).all()):
        raise ValidationError("wavelengths", "non-finite values", "finite values [nm]")
    if wavelengths.numel() > 1 and not bool((wavelengths[1:] > wavelengths[:-1]).all()):
        raise ValidationError("wavelengths", "not strictly increasing", "a strictly increasing grid [nm]")
    return wavelengths


def _positive(name: str, value, allowed: str = "(0, inf)", *, allow_zero: bool = False):
    v = value.detach() if isinstance(value, torch.Tensor) else torch.as_tensor(value, dtype=torch.float64)
    bad = ~torch.isfinite(v) | ((v < 0) if allow_zero else (v <= 0))
    if bool(bad.any()):
        shown = float(v[bad].flatten()[0]) if v.ndim else float(v)
        raise ValidationError(name, shown, allowed)


def _check_image(x: torch.Tensor, name: str, channels: int | None = None) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 4:
        raise ShapeError(f"{name} must have shape (B, C, H, W), got {tuple(x.shape)}")
    if channels is not None and x.shape[1] != channels:
        raise ShapeError(f"{name} must have {channels} channels (dim 1), got shape {tuple(x.shape)}")
    if not torch.is_floating_point(x):
        raise TypeError(f"{name} must be a floating tensor, got {x.dtype}")


def _finite_range(x: torch.Tensor) -> tuple[float, float]:
    """(min, max) of a tensor as floats; NaN anywhere gives NaN (torch min/max propagate NaN). One pass, cheap."""
    if x.numel() == 0:
        return 0.0, 0.0
    lo, hi = torch.aminmax(x.detach())
    return float(lo), float(hi)


# ------------------------------------------------------------------------------------------------ spectral data
def quadrature_weights(wavelengths: torch.Tensor, method: str = "trapezoid") -> torch.Tensor:
    """Quadrature weights ``w`` [nm] for ``Σ_i w_i f(λ_i) ≈ ∫ f dλ`` on an increasing grid (uniform or not).

    Parameters
    ----------
    wavelengths : torch.Tensor
        ``(L,)`` strictly increasing [nm].
    method : {"trapezoid", "riemann"}
        See the module docstring. ``"riemann"`` equals ``Δλ`` everywhere on a uniform grid (colour-science's
        ``"Integration"`` method).

    Returns
    -------
    torch.Tensor
        ``(L,)`` weights [nm], dtype/device of ``wavelengths``; ``[1]`` for a single wavelength.
    """
    wl = _check_wavelengths(wavelengths)
    if method not in ("trapezoid", "riemann"):
        raise ValidationError("method", method, "'trapezoid' or 'riemann'", source="quadrature_weights")
    if wl.numel() == 1:
        return torch.ones_like(wl)
    d = wl[1:] - wl[:-1]
    w = torch.zeros_like(wl)
    w[:-1] += 0.5 * d
    w[1:] += 0.5 * d
    if method == "riemann":
        w[0] = d[0]
        w[-1] = d[-1]
    return w


#: Step [nm] of the fine grid on which the projected quadrature integrates the camera curves.
PROJECTED_STEP_NM = 1.0
#: Default integration range [nm] of the projected quadrature (widened to the node span where needed).
DEFAULT_PROJECTED_RANGE_NM = (400.0, 700.0)


def _fine_grid(nodes: np.ndarray, lo: float, hi: float, step: float = PROJECTED_STEP_NM) -> np.ndarray:
    """1 nm grid over [lo, hi] with the nodes inside it added (so the hat functions are integrated exactly)."""
    grid = np.arange(lo, hi + 1e-9, step)
    inside = nodes[(nodes > lo) & (nodes < hi)]
    return np.unique(np.concatenate([grid, inside, [lo, hi]]))


def _hat_matrix(fine: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """``(F, L)`` linear-interpolation weights from the nodes to the fine grid; constant beyond the outer nodes."""
    F, L = fine.size, nodes.size
    P = np.zeros((F, L))
    if L == 1:
        P[:, 0] = 1.0
        return P
    j = np.clip(np.searchsorted(nodes, fine, side="right") - 1, 0, L - 2)
    t = np.clip((fine - nodes[j]) / (nodes[j + 1] - nodes[j]), 0.0, 1.0)
    rows = np.arange(F)
    P[rows, j] += 1.0 - t
    P[rows, j + 1] += t
    return P


def projected_kernel(wavelengths, illuminant_fine: np.ndarray, sensitivities_fine: np.ndarray,
                     fine: np.ndarray) -> np.ndarray:
    """Camera-matched (projected) quadrature kernel ``K (3, L)``: ``K_ci = ∫ E S_c φ_i dλ`` on the fine grid.

    Parameters
    ----------
    wavelengths : array ``(L,)``
        Nodes [nm] at which the reflectance is known (strictly increasing).
    illuminant_fine, sensitivities_fine : arrays ``(F,)`` and ``(3, F)``
        Illuminant and channel sensitivities on ``fine``.
    fine : array ``(F,)``
        Increasing fine grid [nm] spanning the integration range (trapezoidal rule on it).

    Returns
    -------
    numpy.ndarray
        ``(3, L)`` [units of E·S × nm]; ``raw_c = Σ_i K_ci R(λ_i)`` is exact for a reflectance piecewise linear
        between the nodes and constant beyond the outer ones (up to the fine trapezoidal rule).
    """
    nodes = np.asarray(wavelengths, dtype=np.float64)
    w = quadrature_weights(torch.as_tensor(fine, dtype=torch.float64)).numpy()
    return (np.asarray(sensitivities_fine) * (np.asarray(illuminant_fine) * w)[None]) @ _hat_matrix(fine, nodes)


def camera_matched_wavelengths(n: int, *, illuminant=None, sensitivities=None,
                               spectral_range_nm: tuple[float, float] = (400.0, 700.0),
                               dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``n`` wavelength nodes [nm] placed where the camera looks, for ``Camera(..., quadrature="projected")``.

    The white signal of each channel, ``E(λ) S_c(λ)``, is normalised to unit area and the three are averaged
    (each channel counts equally); the nodes are its ``(k + 1/2) / n`` quantiles, k = 0…n-1, so every node carries
    the same share of the camera's signal. Rounded to 0.1 nm.

    Parameters
    ----------
    n : int
        Number of nodes, >= 1.
    illuminant, sensitivities : str, optional
        Names as for :class:`Camera` (defaults ``DEFAULT_ILLUMINANT``, ``DEFAULT_SENSITIVITIES``). For a CIE observer
        the magnitude of the negative lobes counts as signal.
    spectral_range_nm : (float, float)
        Range [nm] the signal is taken over; give the camera the same range (its default, 400-700 nm, is this
        default).

    Returns
    -------
    torch.Tensor
        ``(n,)`` strictly increasing nodes [nm] inside ``spectral_range_nm``, of ``dtype``.
    """
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
        raise ValidationError("n", n, "an integer >= 1", source="camera_matched_wavelengths")
    for name, value in (("illuminant", illuminant), ("sensitivities", sensitivities)):
        if value is not None and not isinstance(value, str):
            raise ValidationError(name, type(value).__name__, "a name (str): the nodes are placed on a 1 nm grid "
                                  "resampled from colour-science's data", source="camera_matched_wavelengths")
    lo, hi = _check_range(spectral_range_nm, "camera_matched_wavelengths")
    fine = torch.as_tensor(_fine_grid(np.array([]), lo, hi))
    E = load_illuminant(DEFAULT_ILLUMINANT if illuminant is None else illuminant, fine)
    S = load_sensitivities(DEFAULT_SENSITIVITIES if sensitivities is None else sensitivities, fine, illuminant=E)
    sig = (S * E[None]).abs().numpy()
    w = quadrature_weights(fine).numpy()
    sig = (sig / (sig * w[None]).sum(-1, keepdims=True)).mean(0) * w
    cdf = np.cumsum(sig) - 0.5 * sig
    cdf = cdf / cdf[-1]
    nodes = np.round(np.interp((np.arange(n) + 0.5) / n, cdf, fine.numpy()), 1)
    if np.unique(nodes).size != n:
        raise ValidationError("n", n, f"at most the number of distinct 0.1 nm nodes in {lo:g}-{hi:g} nm",
                              source="camera_matched_wavelengths")
    return torch.as_tensor(nodes, dtype=dtype)


def _check_range(spectral_range_nm, source: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in spectral_range_nm)
    except (TypeError, ValueError):
        raise ValidationError("spectral_range_nm", spectral_range_nm, "(lo, hi) in nm", source=source) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValidationError("spectral_range_nm", spectral_range_nm, "finite (lo, hi) with lo < hi [nm]",
                              source=source)
    return lo, hi


def _range_check(wl: np.ndarray, domain: np.ndarray, name: str) -> None:
    lo, hi = float(domain.min()), float(domain.max())
    tol = 1e-9 * max(1.0, hi)
    if wl.min() < lo - tol or wl.max() > hi + tol:
        raise WavelengthRangeError(
            "wavelengths", f"[{wl.min():g}, {wl.max():g}] nm", f"[{lo:g}, {hi:g}] nm (tabulated range of '{name}')",
            hint="choose a grid inside the data range; no extrapolation is done")


def _resample(data, wl: np.ndarray, name: str) -> np.ndarray:
    """Evaluate a colour (Multi)SpectralDistribution on ``wl`` with the dataset's own interpolator."""
    _range_check(wl, np.asarray(data.domain), name)
    return np.asarray(data[wl], dtype=np.float64)


def load_illuminant(name, wavelengths: torch.Tensor) -> torch.Tensor:
    """Illuminant relative spectral power ``E(λ)`` on ``wavelengths``.

    Parameters
    ----------
    name : str or colour.SpectralDistribution or torch.Tensor
        A key of :data:`colour.SDS_ILLUMINANTS` (e.g. ``"LED-B3"``, ``"D65"``, ``"E"``), a colour spectral
        distribution, or a tensor ``(L,)`` already on the grid (returned as is, after checks).
    wavelengths : torch.Tensor
        ``(L,)`` grid [nm]; the result takes its dtype and device.

    Returns
    -------
    torch.Tensor
        ``(L,)`` relative spectral power (arbitrary scale; white balance removes it).
    """
    wl = _check_wavelengths(wavelengths)
    if isinstance(name, torch.Tensor):
        if name.shape != wl.shape:
            raise ShapeError(f"illuminant tensor must have shape {tuple(wl.shape)} (L,), got {tuple(name.shape)}")
        out = name.to(dtype=wl.dtype, device=wl.device)
    else:
        if isinstance(name, str):
            if name not in colour.SDS_ILLUMINANTS:
                raise ValidationError("illuminant", name, "a key of colour.SDS_ILLUMINANTS, e.g. "
                                      + ", ".join(k for k in colour.SDS_ILLUMINANTS if "LED" in k) + ", D65, E")
            sd = colour.SDS_ILLUMINANTS[name]
        elif isinstance(name, colour.SpectralDistribution):
            sd = name
        else:
            raise TypeError(f"illuminant must be a name, a colour.SpectralDistribution or a tensor, got {type(name)}")
        vals = _resample(sd, wl.detach().cpu().numpy().astype(np.float64), str(getattr(sd, "name", name)))
        out = torch.as_tensor(vals, dtype=wl.dtype, device=wl.device)
    if not bool(torch.isfinite(out).all()) or bool((out < 0).any()) or not bool((out > 0).any()):
        raise ValidationError("illuminant", "negative, non-finite or all-zero values", "finite, >= 0, not all 0")
    return out


def _observer_name(name: str) -> str | None:
    key = _OBSERVER_ALIASES.get(name.lower(), name)
    return key if key in colour.MSDS_CMFS else None


def load_sensitivities(name, wavelengths: torch.Tensor, illuminant: torch.Tensor | None = None,
                       quadrature: str = "trapezoid") -> torch.Tensor:
    """Effective channel sensitivities ``S_c(λ)`` ``(3, L)`` on ``wavelengths``.

    Parameters
    ----------
    name : str or torch.Tensor
        A key of :data:`colour.MSDS_CAMERA_SENSITIVITIES` (camera RGB, e.g. ``"Nikon 5100 (NPL)"``); or a CIE
        observer (``"cie1931"``, ``"cie1964"`` or a key of :data:`colour.MSDS_CMFS`), whose colour-matching
        functions are turned into *linear sRGB* sensitivities ``M_sRGB · M_CAT · x̄ȳz̄(λ)``, where ``M_CAT`` is the
        Bradford adaptation from the illuminant's white to the sRGB white (D65 xy 0.3127, 0.3290), so that a white
        diffuser lands on the sRGB neutral axis; or a tensor ``(3, L)`` (returned after checks).
    wavelengths : torch.Tensor
        ``(L,)`` grid [nm].
    illuminant : torch.Tensor, optional
        ``(L,)`` illuminant on the grid, needed for the observer path (white for the adaptation).
    quadrature : {"trapezoid", "riemann"}
        Quadrature for the illuminant's white point in the observer path (:func:`quadrature_weights`); use the
        camera's.

    Returns
    -------
    torch.Tensor
        ``(3, L)``, dtype/device of ``wavelengths``.
    """
    wl = _check_wavelengths(wavelengths)
    if isinstance(name, torch.Tensor):
        if name.shape != (3, wl.numel()):
            raise ShapeError(f"sensitivities tensor must have shape (3, {wl.numel()}), got {tuple(name.shape)}")
        return name.to(dtype=wl.dtype, device=wl.device)
    if not isinstance(name, str):
        raise TypeError(f"sensitivities must be a name or a (3, L) tensor, got {type(name).__name__}")
    wl_np = wl.detach().cpu().numpy().astype(np.float64)
    if name in colour.MSDS_CAMERA_SENSITIVITIES:
        vals = _resample(colour.MSDS_CAMERA_SENSITIVITIES[name], wl_np, name)  # (L, 3)
        return torch.as_tensor(vals.T.copy(), dtype=wl.dtype, device=wl.device)
    observer = _observer_name(name)
    if observer is None:
        raise ValidationError("sensitivities", name, "a key of colour.MSDS_CAMERA_SENSITIVITIES ("
                              + ", ".join(colour.MSDS_CAMERA_SENSITIVITIES) + "), 'cie1931', 'cie1964' or a key of "
                              "colour.MSDS_CMFS")
    if illuminant is None:
        raise ValidationError("illuminant", None, "an (L,) tensor, needed to white-adapt the observer path")
    cmfs = _resample(colour.MSDS_CMFS[observer], wl_np, observer).T  # (3, L)
    E = illuminant.detach().cpu().numpy().astype(np.float64)
    w = quadrature_weights(torch.as_tensor(wl_np), quadrature).numpy()
    xyz_w = (cmfs * (E * w)[None]).sum(-1)
    xyz_w = xyz_w / xyz_w[1]
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    xyz_wr = colour.xy_to_XYZ(srgb.whitepoint)
    m_cat = colour.adaptation.matrix_chromatic_adaptation_VonKries(xyz_w, xyz_wr, transform="Bradford")
    m = np.asarray(srgb.matrix_XYZ_to_RGB) @ m_cat
    return torch.as_tensor(m @ cmfs, dtype=wl.dtype, device=wl.device)


def spectral_to_raw(reflectance: torch.Tensor, illuminant: torch.Tensor, sensitivities: torch.Tensor,
                    weights: torch.Tensor) -> torch.Tensor:
    """Linear camera model, ``raw_c = Σ_λ w_λ E(λ) R(λ) S_c(λ)``.

    Parameters
    ----------
    reflectance : torch.Tensor
        ``(B, L, H, W)`` spectral reflectance (dimensionless, >= 0).
    illuminant : torch.Tensor
        ``(L,)`` illuminant relative spectral power.
    sensitivities : torch.Tensor
        ``(3, L)`` channel sensitivities.
    weights : torch.Tensor
        ``(L,)`` quadrature weights [nm] (:func:`quadrature_weights`).

    Returns
    -------
    torch.Tensor
        ``(B, 3, H, W)`` raw channel values (arbitrary units; see :func:`white_balance_gains`).
    """
    _check_image(reflectance, "reflectance")
    L = reflectance.shape[1]
    if illuminant.shape != (L,) or weights.shape != (L,) or sensitivities.shape != (3, L):
        raise ShapeError(f"reflectance has L={L} wavelengths; illuminant {tuple(illuminant.shape)} and weights "
                         f"{tuple(weights.shape)} must be ({L},), sensitivities {tuple(sensitivities.shape)} (3, {L})")
    kernel = sensitivities * (illuminant * weights)[None, :]  # (3, L)
    return torch.einsum("cl,blhw->bchw", kernel.to(reflectance), reflectance)


def white_balance_gains(illuminant: torch.Tensor, sensitivities: torch.Tensor, weights: torch.Tensor,
                        per_channel: bool = True) -> torch.Tensor:
    """Gains ``g_c`` that map a perfect white diffuser (R = 1) to 1: ``g_c = 1 / Σ_λ w E S_c``.

    With ``per_channel=False`` a single gain ``1 / max_c Σ w E S_c`` is used, so the white keeps the colour cast
    of the illuminant-camera pair (its largest channel is 1).

    Returns
    -------
    torch.Tensor
        ``(3,)`` gains.
    """
    white = (sensitivities * (illuminant * weights)[None, :]).sum(-1)
    if bool((white <= 0).any()):
        raise ValidationError("white response", white.tolist(), "> 0 in every channel",
                              hint="illuminant and sensitivities do not overlap on this grid")
    if per_channel:
        return 1.0 / white
    return (1.0 / white.max()).expand(3).clone()


def colour_correction_matrix(sensitivities: torch.Tensor, illuminant: torch.Tensor, weights: torch.Tensor,
                             wavelengths: torch.Tensor, quadrature: str = "trapezoid") -> torch.Tensor:
    """3x3 colour-correction matrix from white-balanced camera RGB to linear sRGB, fitted on the ColorChecker.

    The 24 patches of colour's ``"ColorChecker N Ohta"`` reflectances (tabulated 380-780 nm) are imaged under the
    camera's illuminant by (a) the camera (white balanced) and (b) the CIE 1931 observer path of
    :func:`load_sensitivities` (Bradford-adapted linear sRGB, white balanced). The matrix is the least-squares fit
    of (b) on (a) by :func:`colour.characterisation.matrix_colour_correction_Cheung2004` (3 terms, no offset),
    then each row is rescaled so that the white (1, 1, 1) is preserved.

    Parameters
    ----------
    sensitivities : torch.Tensor
        ``(3, L)`` camera sensitivities on the grid.
    illuminant, weights : torch.Tensor
        ``(L,)`` illuminant and quadrature weights [nm].
    wavelengths : torch.Tensor
        ``(L,)`` grid [nm], inside 380-780 nm (the ColorChecker data).
    quadrature : {"trapezoid", "riemann"}
        The quadrature ``weights`` came from (used for the white point of the observer path).

    Returns
    -------
    torch.Tensor
        ``(3, 3)`` matrix ``M`` with ``rgb_sRGB = M @ rgb_camera``, dtype/device of ``sensitivities``.

    References
    ----------
    .. [Cheung2004] V. Cheung, S. Westland, D. Connah, C. Ripamonti, "A comparative study of the characterisation of
       colour cameras by means of neural networks and polynomial transforms", Coloration Technol. 120, 19-25 (2004).
    """
    wl = _check_wavelengths(wavelengths)
    wl_np = wl.detach().cpu().numpy().astype(np.float64)
    checker = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    patches = np.stack([_resample(sd, wl_np, "ColorChecker N Ohta") for sd in checker.values()])  # (24, L)
    S = sensitivities.detach().cpu().double()
    E = illuminant.detach().cpu().double()
    w = weights.detach().cpu().double()
    R = torch.as_tensor(patches).T[None, :, None, :]  # (1, L, 1, 24)
    cam = spectral_to_raw(R, E, S, w)[0, :, 0, :] * white_balance_gains(E, S, w)[:, None]
    S_ref = load_sensitivities("cie1931", wl.detach().cpu().double(), illuminant=E, quadrature=quadrature)
    ref = spectral_to_raw(R, E, S_ref, w)[0, :, 0, :] * white_balance_gains(E, S_ref, w)[:, None]
    m = colour.characterisation.matrix_colour_correction_Cheung2004(cam.T.numpy(), ref.T.numpy(), terms=3)
    m = m / m.sum(axis=1, keepdims=True)
    return torch.as_tensor(m, dtype=sensitivities.dtype, device=sensitivities.device)


# ------------------------------------------------------------------------------------------------------- blur
def psf_blur(image: torch.Tensor, kernel: torch.Tensor, *, method: str = "auto",
             border_type: str = "reflect") -> torch.Tensor:
    """Convolve an image with a point-spread function (true convolution: the kernel is flipped).

    Parameters
    ----------
    image : torch.Tensor
        ``(B, C, H, W)``.
    kernel : torch.Tensor
        ``(kH, kW)``, ``(1, kH, kW)`` or ``(B, kH, kW)`` PSF in pixels, odd sides (centred). It is used as given
        (normalise it to sum 1 to conserve energy).
    method : {"auto", "direct", "fft"}
        ``"direct"``: :func:`kornia.filters.filter2d`; ``"fft"``: :func:`kornia.filters.fft_conv`; ``"auto"``: FFT
        when the larger kernel side is >= :data:`FFT_MIN_KERNEL_PSF`.
    border_type : str
        Padding mode (kornia names); ``"reflect"`` mirrors about the edge pixel (kornia repeats the reflection
        periodically for kernels larger than the image).

    Returns
    -------
    torch.Tensor
        ``(B, C, H, W)``.
    """
    _check_image(image, "image")
    if kernel.ndim == 2:
        kernel = kernel[None]
    if kernel.ndim != 3 or kernel.shape[0] not in (1, image.shape[0]):
        raise ShapeError(f"kernel must be (kH, kW), (1, kH, kW) or (B, kH, kW) with B={image.shape[0]}, "
                         f"got {tuple(kernel.shape)}")
    kh, kw = kernel.shape[-2:]
    if kh % 2 == 0 or kw % 2 == 0:
        raise ShapeError(f"kernel sides must be odd so that the PSF is centred, got {kh}x{kw}")
    if not bool(torch.isfinite(kernel).all()):
        raise ValidationError("kernel", "non-finite values", "finite values")
    if method == "auto":
        method = "fft" if max(kh, kw) >= FFT_MIN_KERNEL_PSF else "direct"
    kernel = kernel.to(image)
    if method == "direct":
        return kornia.filters.filter2d(image, kernel, border_type=border_type, behaviour="conv")
    if method == "fft":
        return kornia.filters.fft_conv(image, kernel, border_type=border_type, behaviour="conv")
    raise ValidationError("method", method, "'auto', 'direct' or 'fft'", source="psf_blur")


def _gaussian_kernel_1d(sigma: torch.Tensor, radius: int) -> torch.Tensor:
    x = torch.arange(-radius, radius + 1, dtype=sigma.dtype, device=sigma.device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def gaussian_psf_blur(image: torch.Tensor, sigma_px, *, truncate: float = 4.0, method: str = "auto",
                      border_type: str = "reflect") -> torch.Tensor:
    """Gaussian lens blur with standard deviation ``sigma_px`` [pixels] (differentiable in ``sigma_px``).

    Parameters
    ----------
    image : torch.Tensor
        ``(B, C, H, W)``.
    sigma_px : float or torch.Tensor
        Scalar standard deviation [px] (isotropic), > 0.
    truncate : float
        Kernel half-width ``ceil(truncate·σ)`` [px].
    method : {"auto", "direct", "fft"}
        ``"direct"``: :func:`kornia.filters.gaussian_blur2d` (separable); ``"fft"``: the same sampled, normalised
        kernel through :func:`kornia.filters.fft_conv`; ``"auto"``: FFT when the kernel side is
        >= :data:`FFT_MIN_KERNEL_GAUSSIAN`.

    Returns
    -------
    torch.Tensor
        ``(B, C, H, W)``.
    """
    _check_image(image, "image")
    _positive("sigma_px", sigma_px)
    _positive("truncate", truncate)
    sigma = sigma_px if isinstance(sigma_px, torch.Tensor) else torch.tensor(float(sigma_px))
    sigma = sigma.to(image)
    if sigma.numel() != 1:
        raise ShapeError(f"sigma_px must be a scalar, got shape {tuple(sigma.shape)}")
    sigma = sigma.reshape(())
    radius = max(1, int(math.ceil(truncate * float(sigma.detach()))))
    size = 2 * radius + 1
    if method == "auto":
        method = "fft" if size >= FFT_MIN_KERNEL_GAUSSIAN else "direct"
    if method == "direct":
        s = sigma.reshape(1, 1).expand(image.shape[0], 2)
        return kornia.filters.gaussian_blur2d(image, (size, size), s, border_type=border_type)
    if method == "fft":
        k1 = _gaussian_kernel_1d(sigma, radius)
        return kornia.filters.fft_conv(image, (k1[:, None] * k1[None, :])[None], border_type=border_type,
                                       behaviour="conv")
    raise ValidationError("method", method, "'auto', 'direct' or 'fft'", source="gaussian_psf_blur")


def lens_blur(image: torch.Tensor, *, sigma_mm=None, pixel_pitch_mm: float | None = None,
              psf: torch.Tensor | None = None, method: str = "auto") -> torch.Tensor:
    """Lens blur: a Gaussian of ``sigma_mm`` [mm at the skin plane], or a given PSF kernel [px]; or nothing.

    ``sigma_mm`` is converted to pixels with ``pixel_pitch_mm`` [mm/pixel]. Exactly one of ``sigma_mm`` and ``psf``
    may be given; with neither the image is returned unchanged.
    """
    if sigma_mm is not None and psf is not None:
        raise ValidationError("psf", "both sigma_mm and psf", "one of sigma_mm or psf")
    if psf is not None:
        return psf_blur(image, psf, method=method)
    if sigma_mm is None:
        return image
    if pixel_pitch_mm is None:
        raise ValidationError("pixel_pitch_mm", None, "(0, inf) mm/pixel, needed to convert sigma_mm")
    _positive("pixel_pitch_mm", pixel_pitch_mm, "(0, inf) mm/pixel")
    _positive("sigma_mm", sigma_mm, "(0, inf) mm")
    return gaussian_psf_blur(image, sigma_mm / pixel_pitch_mm, method=method)


# ---------------------------------------------------------------------------------------------- noise, response
def add_sensor_noise(linear: torch.Tensor, *, full_well_electrons: float = 10000.0, read_noise_electrons: float = 5.0,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """Shot and read noise in the Gaussian approximation of the Poisson-Gaussian model.

    A linear value of 1 is the full well ``N_fw`` [electrons]. The signal ``e = N_fw · lin`` [e⁻] is Poisson
    (shot noise, variance ``e``) plus Gaussian read noise (variance ``σ_r²``); for the ``e ≳ 10`` electrons of any
    useful exposure the sum is well approximated by a Gaussian with signal-dependent variance ([Foi2008]_),
    ``e_noisy = e + sqrt(max(e, 0) + σ_r²) · z``, ``z ~ N(0, 1)``. This form is differentiable in ``lin``
    (reparameterisation). The result may be negative or exceed 1; saturation is applied afterwards.

    Parameters
    ----------
    linear : torch.Tensor
        ``(B, 3, H, W)`` white-balanced, exposed linear values.
    full_well_electrons : float
        Electrons at a linear value of 1 [e⁻], > 0.
    read_noise_electrons : float
        Read-noise standard deviation [e⁻], >= 0.
    generator : torch.Generator, optional
        Seeded generator on ``linear``'s device for reproducible noise.

    Returns
    -------
    torch.Tensor
        ``(B, 3, H, W)`` noisy linear values.
    """
    _check_image(linear, "linear")
    _positive("full_well_electrons", full_well_electrons, "(0, inf) electrons")
    _positive("read_noise_electrons", read_noise_electrons, "[0, inf) electrons", allow_zero=True)
    z = torch.randn(linear.shape, generator=generator, dtype=linear.dtype, device=linear.device)
    e = linear * full_well_electrons
    var = e.clamp_min(0.0) + float(read_noise_electrons) ** 2
    pos = var > 0
    std = torch.where(pos, torch.sqrt(torch.where(pos, var, torch.ones_like(var))), torch.zeros_like(var))
    return (e + std * z) / full_well_electrons


def srgb_encode(linear: torch.Tensor) -> torch.Tensor:
    """sRGB transfer function ([IEC61966]_) via :func:`kornia.color.linear_rgb_to_rgb`, finite gradients at 0.

    ``12.92·x`` for ``x <= 0.0031308``, ``1.055·x^(1/2.4) − 0.055`` above. The power branch is evaluated on
    ``max(x, 0.0031308)`` only (double-where), so neither 0 nor negative inputs produce NaN gradients.
    """
    _check_image(linear, "linear", channels=3)
    upper = kornia.color.linear_rgb_to_rgb(linear.clamp_min(_SRGB_THRESHOLD))
    return torch.where(linear > _SRGB_THRESHOLD, upper, 12.92 * linear)


def gamma_encode(linear: torch.Tensor, gamma: float = 2.2, toe: float = 1e-6) -> torch.Tensor:
    """Gamma curve ``x^(1/γ)`` via :func:`kornia.enhance.adjust_gamma`, with a linear toe below ``toe``.

    The exact curve has an infinite slope at 0; below ``toe`` it is replaced by the chord ``x · toe^(1/γ − 1)``
    (continuous at ``toe``), which keeps gradients finite at 0. The deviation from ``x^(1/γ)`` is at most
    ``toe^(1/γ)`` (about 2e-3 for γ = 2.2, toe = 1e-6), only for ``x < toe``.
    """
    _check_image(linear, "linear")
    _positive("gamma", gamma)
    _positive("toe", toe)
    inv = 1.0 / float(gamma)
    mask = linear > toe
    x_safe = torch.where(mask, linear, torch.full_like(linear, toe))
    upper = kornia.enhance.adjust_gamma(x_safe, inv)
    return torch.where(mask, upper, linear * toe ** (inv - 1.0))


def apply_response(linear: torch.Tensor, response: str = "srgb", gamma: float = 2.2) -> torch.Tensor:
    """Camera response curve: ``"srgb"`` (:func:`srgb_encode`), ``"gamma"`` (:func:`gamma_encode`) or ``"linear"``."""
    if response == "srgb":
        return srgb_encode(linear)
    if response == "gamma":
        return gamma_encode(linear, gamma)
    if response == "linear":
        return linear
    raise ValidationError("response", response, "'srgb', 'gamma' or 'linear'")


# ---------------------------------------------------------------------------------------- dermoscopy optics
@dataclass(frozen=True)
class ContactPlate:
    """A glass contact plate with an immersion fluid between plate and skin (contact dermoscopy).

    Attributes
    ----------
    plate_index : float
        Refractive index of the plate (BK7 about 1.52).
    fluid_index : float
        Refractive index of the immersion fluid (water/ultrasound gel about 1.33, 70 % ethanol about 1.36,
        immersion oil about 1.47-1.52). The caller must compute the skin's specular reflection and the diffuse
        reflectance with this index above the skin.
    """

    plate_index: float = 1.52
    fluid_index: float = 1.33

    def __post_init__(self):
        for f in ("plate_index", "fluid_index"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 1.0):
                raise ValidationError(f, v, "[1, inf)", source="ContactPlate")

    def reflectance_transmittance(self) -> tuple[float, float]:
        """Normal-incidence reflectance and transmittance of the plate (air/glass and glass/fluid interfaces,
        non-absorbing glass, incoherent multiple reflections):
        ``R_p = r1 + (1-r1)² r2 / (1 - r1 r2)``, ``T_p = (1-r1)(1-r2) / (1 - r1 r2)``."""
        r1 = float(normal_incidence(torch.tensor(1.0, dtype=torch.float64),
                                    torch.tensor(self.plate_index, dtype=torch.float64)))
        r2 = float(normal_incidence(torch.tensor(self.plate_index, dtype=torch.float64),
                                    torch.tensor(self.fluid_index, dtype=torch.float64)))
        den = 1.0 - r1 * r2
        return r1 + (1.0 - r1) ** 2 * r2 / den, (1.0 - r1) * (1.0 - r2) / den


def dermoscopy_reflectance(diffuse: torch.Tensor, specular, *, polarised: bool = True,
                           extinction_ratio: float = 1e-3, contact_plate: ContactPlate | None = None) -> torch.Tensor:
    """Apparent reflectance seen by the camera in polarised or non-polarised dermoscopy.

    Combines the diffuse reflectance ``Rd`` (the solver's, specular excluded) and the specular reflectance ``Rs``
    of the skin surface (given by the caller, e.g. the Fresnel reflection at normal incidence) into the reflectance
    that the camera sees, *relative to a perfect white (depolarising, Lambertian) diffuser seen through the same
    optics*, so that the camera's white balance maps that diffuser to white.

    Model (normal incidence, incoherent):

    * Non-polarised: everything reaches the camera, analyser factors ``a_d = a_s = 1``.
    * Cross-polarised (``polarised=True``): source polariser and crossed analyser. The diffuse light is assumed fully
      depolarised, so the analyser passes ``a_d = (1 + ε)/2`` of it; specular light keeps its polarisation and passes
      ``a_s = ε`` (the analyser's extinction ratio, Malus's law for crossed polarisers).
    * Contact plate: a non-absorbing plate of reflectance ``R_p`` and transmittance ``T_p``
      (:meth:`ContactPlate.reflectance_transmittance`) above the skin. The plate's own reflection is specular; light
      reflected back and forth between plate and skin is counted as depolarised. With ``R = Rd + Rs``::

          observed = a_s R_p + T_p² (a_d Rd + a_s Rs + a_d R · R_p R / (1 − R_p R))

      and the white reference is the same with ``Rd = 1, Rs = 0``. Without a plate ``R_p = 0, T_p = 1`` and the
      result is ``Rd + (a_s / a_d) Rs``: ``Rd + Rs`` non-polarised, ``Rd + 2ε/(1+ε) Rs`` cross-polarised.

    Parameters
    ----------
    diffuse : torch.Tensor
        ``(B, L, H, W)`` diffuse reflectance Rd (specular excluded), in [0, 1].
    specular : torch.Tensor or float
        Specular reflectance Rs of the skin surface: ``(B, L, H, W)``, ``(L,)`` or a scalar, in [0, 1].
    polarised : bool
        Cross-polarised (specular suppressed) if True, non-polarised otherwise.
    extinction_ratio : float
        ``ε`` in [0, 1]: transmittance of the crossed analyser for polarised light (1e-3 for a common film
        polariser; 0 is ideal).
    contact_plate : ContactPlate, optional
        Contact plate and immersion fluid; None for non-contact dermoscopy.

    Returns
    -------
    torch.Tensor
        ``(B, L, H, W)`` apparent reflectance (1 for the white diffuser).
    """
    _check_image(diffuse, "diffuse")
    if not isinstance(specular, torch.Tensor):
        specular = torch.tensor(float(specular), dtype=diffuse.dtype, device=diffuse.device)
    if specular.ndim == 1:
        if specular.shape[0] != diffuse.shape[1]:
            raise ShapeError(f"specular (L,) must have L={diffuse.shape[1]}, got {tuple(specular.shape)}")
        specular = specular[None, :, None, None]
    elif specular.ndim not in (0, 4):
        raise ShapeError(f"specular must be a scalar, (L,) or (B, L, H, W), got {tuple(specular.shape)}")
    for name, t in (("diffuse", diffuse), ("specular", specular)):
        lo, hi = _finite_range(t)
        if not (0.0 <= lo and hi <= 1.0):  # also false for NaN
            raise ValidationError(name, f"range [{lo:.4g}, {hi:.4g}]", "finite values in [0, 1]",
                                  source="dermoscopy_reflectance")
    if not (0.0 <= float(extinction_ratio) <= 1.0):
        raise ValidationError("extinction_ratio", extinction_ratio, "[0, 1]", source="dermoscopy_reflectance")
    eps = float(extinction_ratio)
    a_d, a_s = ((1.0 + eps) / 2.0, eps) if polarised else (1.0, 1.0)
    rd, rs = torch.broadcast_tensors(diffuse, specular.to(diffuse))
    if contact_plate is None:
        return rd + (a_s / a_d) * rs
    r_p, t_p = contact_plate.reflectance_transmittance()
    r = rd + rs
    multiple = r * (r_p * r) / (1.0 - r_p * r)
    observed = a_s * r_p + t_p ** 2 * (a_d * rd + a_s * rs + a_d * multiple)
    white = a_s * r_p + t_p ** 2 * a_d / (1.0 - r_p)
    return observed / white


# ----------------------------------------------------------------------------------------------------- Camera
@dataclass(frozen=True)
class CameraGeometry:
    """Imaging geometry: working distance, field of view at the skin and pixel count → pixel pitch.

    Attributes
    ----------
    field_of_view_mm : float
        Width of the imaged skin area [mm] (along W).
    image_size : tuple[int, int]
        ``(H, W)`` pixels.
    working_distance_mm : float
        Lens-to-skin distance [mm] (6 mm in VCT-Derma).
    """

    field_of_view_mm: float = 10.0
    image_size: tuple[int, int] = (256, 256)
    working_distance_mm: float = 6.0

    def __post_init__(self):
        size = self.image_size
        if isinstance(size, int):
            object.__setattr__(self, "image_size", (size, size))
            size = self.image_size
        if len(size) != 2 or any((not isinstance(s, (int, np.integer))) or s < 1 for s in size):
            raise ValidationError("image_size", size, "(H, W) positive integers", source="CameraGeometry")
        for f in ("field_of_view_mm", "working_distance_mm"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0):
                raise ValidationError(f, v, "(0, inf) mm", source="CameraGeometry")

    @classmethod
    def from_angle(cls, full_angle_deg: float, image_size=(256, 256), working_distance_mm: float = 6.0):
        """Geometry from the full angular field of view [deg]: ``FOV = 2 d tan(θ/2)``."""
        if not (0.0 < full_angle_deg < 180.0):
            raise ValidationError("full_angle_deg", full_angle_deg, "(0, 180) deg", source="CameraGeometry")
        fov = 2.0 * working_distance_mm * math.tan(math.radians(full_angle_deg) / 2.0)
        return cls(fov, image_size, working_distance_mm)

    @property
    def pixel_pitch_mm(self) -> float:
        """Pixel pitch at the skin plane [mm/pixel] = FOV / W."""
        return self.field_of_view_mm / self.image_size[1]

    @property
    def field_of_view_height_mm(self) -> float:
        """Height of the imaged area [mm] = pitch · H."""
        return self.pixel_pitch_mm * self.image_size[0]

    @property
    def angular_field_of_view_deg(self) -> float:
        """Full angular field of view (width) [deg] = 2 atan(FOV / 2d)."""
        return math.degrees(2.0 * math.atan(self.field_of_view_mm / (2.0 * self.working_distance_mm)))


class CameraOutput(NamedTuple):
    """What :meth:`Camera.capture` returns.

    Attributes
    ----------
    image : torch.Tensor
        ``(B, 3, H, W)`` in [0, 1], after saturation and the response curve.
    linear : torch.Tensor
        ``(B, 3, H, W)`` linear, white-balanced, exposed (and noisy) values *before* the saturation clip.
    saturated : torch.Tensor
        ``(B, 3, H, W)`` bool, where ``linear`` was outside [0, 1].
    """

    image: torch.Tensor
    linear: torch.Tensor
    saturated: torch.Tensor


class Camera(nn.Module):
    """Dermatoscope camera: spectral reflectance image ``(B, L, H, W)`` → RGB image ``(B, 3, H, W)`` in [0, 1].

    Parameters
    ----------
    wavelengths : torch.Tensor
        ``(L,)`` grid [nm], strictly increasing, inside the data range of the illuminant and sensitivities
        (380-780 nm for the defaults). Its dtype/device set those of the held spectral tensors; :meth:`to` moves them.
    illuminant : str or torch.Tensor
        Name in :data:`colour.SDS_ILLUMINANTS` (default ``"LED-B3"``, a white LED; ``"D65"`` etc.) or an ``(L,)``
        tensor.
    sensitivities : str or torch.Tensor
        ``"Nikon 5100 (NPL)"`` (default) or another key of :data:`colour.MSDS_CAMERA_SENSITIVITIES` (camera RGB), a
        CIE observer (``"cie1931"``: XYZ → linear sRGB, see :func:`load_sensitivities`) or a ``(3, L)`` tensor.
    exposure : float or torch.Tensor
        Linear value of a perfect white diffuser after white balance (1 puts it at saturation). A tensor (scalar or
        ``(B,)``) may require grad.
    white_balance : bool
        Per-channel gains so that the white diffuser is neutral; otherwise one gain (white's largest channel = 1).
    response : {"srgb", "gamma", "linear"}
        Response curve after saturation.
    gamma : float
        Exponent for ``response="gamma"`` (output = linear^(1/gamma)).
    blur_sigma_mm : float or torch.Tensor, optional
        Gaussian lens blur [mm at the skin plane].
    psf : torch.Tensor, optional
        Lens PSF kernel ``(kH, kW)`` [px] instead of the Gaussian.
    geometry : CameraGeometry, optional
        Sets the pixel pitch for ``blur_sigma_mm``; default ``CameraGeometry()`` (10 mm field, 256², 6 mm).
    noise : bool
        Add shot + read noise (:func:`add_sensor_noise`).
    full_well_electrons, read_noise_electrons : float
        Noise parameters [e⁻].
    quadrature : {"trapezoid", "riemann", "projected"}
        Spectral quadrature (module docstring): the sampled rules of :func:`quadrature_weights`, or ``"projected"``
        (camera curves integrated on a 1 nm grid against the piecewise-linear reflectance; needs L >= 2 nodes).
    spectral_range_nm : (float, float), optional
        Integration range [nm] of ``"projected"``: default 400-700 nm, widened to the first and last node where
        they lie outside it; the reflectance is held constant beyond the outer nodes. Every node must lie inside
        the range. Only for ``"projected"``.
    colour_correction : bool
        Map white-balanced camera RGB to linear sRGB with a 3x3 matrix fitted on the ColorChecker
        (:func:`colour_correction_matrix`); folded into :attr:`sensitivities`. Camera sensitivities only.

    Notes
    -----
    Colour space of the output: with a camera's sensitivities and no colour correction the image is white-balanced
    *camera RGB* with the chosen response curve (what a linear camera model gives; the ColorChecker then differs from
    colorimetric sRGB by a mean ΔE00 of about 6); with ``colour_correction=True`` (mean ΔE00 about 0.7-0.9 on the
    ColorChecker) or ``sensitivities="cie1931"`` it is sRGB, which :func:`skinoptics.imaging.colour.srgb_to_lab`
    expects.

    Saturation: the linear values are clipped to [0, 1] before the response curve because a sensor pixel saturates at
    its full well (and cannot record negative charge); the gradient is zero where a pixel is clipped.
    :meth:`capture` also returns the pre-clip linear values.
    """

    def __init__(self, wavelengths, *, illuminant=DEFAULT_ILLUMINANT, sensitivities=DEFAULT_SENSITIVITIES,
                 exposure=1.0, white_balance: bool = True, response: str = "srgb", gamma: float = 2.2,
                 blur_sigma_mm=None, psf: torch.Tensor | None = None, geometry: CameraGeometry | None = None,
                 noise: bool = False, full_well_electrons: float = 10000.0, read_noise_electrons: float = 5.0,
                 quadrature: str = "trapezoid", colour_correction: bool = False,
                 spectral_range_nm: tuple[float, float] | None = None):
        super().__init__()
        wl = _check_wavelengths(wavelengths)
        if quadrature not in ("trapezoid", "riemann", "projected"):
            raise ValidationError("quadrature", quadrature, "'trapezoid', 'riemann' or 'projected'", source="Camera")
        if spectral_range_nm is not None and quadrature != "projected":
            raise ValidationError("spectral_range_nm", spectral_range_nm, "None unless quadrature='projected'",
                                  source="Camera")
        if quadrature == "projected" and wl.numel() < 2:
            raise ValidationError("wavelengths", f"{wl.numel()} node", ">= 2 nodes for quadrature='projected'",
                                  source="Camera")
        if response not in ("srgb", "gamma", "linear"):
            raise ValidationError("response", response, "'srgb', 'gamma' or 'linear'", source="Camera")
        _positive("exposure", exposure, "(0, inf)")
        if blur_sigma_mm is not None:
            _positive("blur_sigma_mm", blur_sigma_mm, "(0, inf) mm")
        if blur_sigma_mm is not None and psf is not None:
            raise ValidationError("psf", "both blur_sigma_mm and psf", "one of blur_sigma_mm or psf", source="Camera")
        _positive("full_well_electrons", full_well_electrons, "(0, inf) electrons")
        _positive("read_noise_electrons", read_noise_electrons, "[0, inf) electrons", allow_zero=True)
        self.geometry = geometry if geometry is not None else CameraGeometry()
        self.illuminant_name = illuminant if isinstance(illuminant, str) else "custom"
        self.sensitivities_name = sensitivities if isinstance(sensitivities, str) else "custom"
        self.quadrature = quadrature
        projected = quadrature == "projected"
        if projected:
            if isinstance(illuminant, torch.Tensor) or isinstance(sensitivities, torch.Tensor):
                raise ValidationError("quadrature", quadrature, "'trapezoid' or 'riemann' with tensor illuminant or "
                                      "sensitivities (the projected rule resamples them on a 1 nm grid)",
                                      source="Camera")
            nodes = wl.detach().cpu().double().numpy()
            if spectral_range_nm is None:
                lo, hi = min(DEFAULT_PROJECTED_RANGE_NM[0], float(nodes[0])), max(DEFAULT_PROJECTED_RANGE_NM[1],
                                                                                  float(nodes[-1]))
            else:
                lo, hi = _check_range(spectral_range_nm, "Camera")
                if nodes[0] < lo or nodes[-1] > hi:
                    raise ValidationError("wavelengths", f"[{nodes[0]:g}, {nodes[-1]:g}] nm",
                                          f"nodes inside spectral_range_nm [{lo:g}, {hi:g}] nm", source="Camera")
            self.spectral_range_nm = (lo, hi)
            fine = torch.as_tensor(_fine_grid(nodes, lo, hi))
            grid = fine.to(wl.dtype)  # everything below (white balance, colour correction) is done on the fine grid
        else:
            self.spectral_range_nm = (float(wl[0]), float(wl[-1]))
            grid = wl
        q = "trapezoid" if projected else quadrature
        E = load_illuminant(illuminant, grid)
        S = load_sensitivities(sensitivities, grid, illuminant=E, quadrature=q)
        w = quadrature_weights(grid, q)
        self.colour_correction_matrix = None
        if colour_correction:
            if not white_balance:
                raise ValidationError("colour_correction", True, "False when white_balance=False", source="Camera")
            if isinstance(sensitivities, str) and _observer_name(sensitivities) is not None:
                raise ValidationError("colour_correction", True, "False for a CIE observer (already sRGB)",
                                      source="Camera")
            m = colour_correction_matrix(S, E, w, grid, q)
            self.colour_correction_matrix = m.to(wl.device)
            S = m @ (white_balance_gains(E, S, w)[:, None] * S)
        if projected:
            kernel = torch.as_tensor(projected_kernel(nodes, E.double().numpy(), S.double().numpy(),
                                                      fine.numpy()), dtype=wl.dtype, device=wl.device)
            fn = fine.numpy()
            at_nodes = lambda x: torch.as_tensor(np.interp(nodes, fn, x), dtype=wl.dtype, device=wl.device)  # noqa: E731
            E = at_nodes(E.double().numpy())
            S = torch.stack([at_nodes(c) for c in S.double().numpy()])
            w = quadrature_weights(wl)
        else:
            kernel = S * (E * w)[None, :]
        self.register_buffer("wavelengths", wl)
        self.register_buffer("illuminant", E)  # (L,) on the nodes (informative for "projected")
        self.register_buffer("sensitivities", S)  # (3, L) after colour correction, on the nodes
        self.register_buffer("weights", w)
        #: (3, L) weights [E·S units × nm] applied to R(λ_i): raw_c = Σ_i kernel[c, i] R(λ_i)
        self.register_buffer("kernel", kernel)
        white = kernel.sum(-1)
        if bool((white <= 0).any()):
            raise ValidationError("white response", white.tolist(), "> 0 in every channel", source="Camera",
                                  hint="illuminant and sensitivities do not overlap on this grid")
        self.register_buffer("gains", 1.0 / white if white_balance else (1.0 / white.max()).expand(3).clone())
        self.exposure = exposure
        self.response = response
        self.gamma = gamma
        self.blur_sigma_mm = blur_sigma_mm
        self.psf = psf
        self.noise = noise
        self.full_well_electrons = full_well_electrons
        self.read_noise_electrons = read_noise_electrons

    @property
    def pixel_pitch_mm(self) -> float:
        """Pixel pitch at the skin [mm/pixel] from :attr:`geometry`."""
        return self.geometry.pixel_pitch_mm

    def linear(self, reflectance: torch.Tensor) -> torch.Tensor:
        """Noise-free linear image ``(B, 3, H, W)``: spectral integration, lens blur, white balance, exposure."""
        _check_image(reflectance, "reflectance")
        L = self.wavelengths.numel()
        if reflectance.shape[1] != L:
            raise ShapeError(f"reflectance must be (B, L, H, W) with L={L} (the camera's wavelength grid), "
                             f"got {tuple(reflectance.shape)}")
        lo, hi = _finite_range(reflectance)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValidationError("reflectance", "non-finite values", "finite values >= 0", source="Camera")
        if lo < 0:
            raise ValidationError("reflectance", f"min {lo:.4g}", "[0, inf)", source="Camera")
        raw = torch.einsum("cl,blhw->bchw", self.kernel.to(reflectance), reflectance)
        raw = lens_blur(raw, sigma_mm=self.blur_sigma_mm, pixel_pitch_mm=self.pixel_pitch_mm, psf=self.psf)
        exposure = self.exposure
        if isinstance(exposure, torch.Tensor) and exposure.ndim == 1:
            exposure = exposure[:, None, None, None]
        gains = self.gains.to(raw)[None, :, None, None]
        return raw * gains * exposure

    def capture(self, reflectance: torch.Tensor, generator: torch.Generator | None = None) -> CameraOutput:
        """Full pipeline; returns the image, the pre-clip linear values and the saturation mask.

        Parameters
        ----------
        reflectance : torch.Tensor
            ``(B, L, H, W)`` apparent spectral reflectance (>= 0), e.g. from :func:`dermoscopy_reflectance`.
        generator : torch.Generator, optional
            Seeded generator for the noise (only used when ``noise=True``).
        """
        lin = self.linear(reflectance)
        if self.noise:
            lin = add_sensor_noise(lin, full_well_electrons=self.full_well_electrons,
                                   read_noise_electrons=self.read_noise_electrons, generator=generator)
        saturated = (lin < 0) | (lin > 1)
        image = apply_response(lin.clamp(0.0, 1.0), self.response, self.gamma)
        return CameraOutput(image, lin, saturated)

    def forward(self, reflectance: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(B, L, H, W)`` reflectance → ``(B, 3, H, W)`` image in [0, 1] (see :meth:`capture`)."""
        return self.capture(reflectance, generator).image

    def white_image(self, height: int = 1, width: int = 1) -> torch.Tensor:
        """Image of a perfect white diffuser (R = 1 at every wavelength), ``(1, 3, height, width)``."""
        ones = torch.ones(1, self.wavelengths.numel(), height, width, dtype=self.wavelengths.dtype,
                          device=self.wavelengths.device)
        return self(ones)

    def extra_repr(self) -> str:
        return (f"L={self.wavelengths.numel()}, quadrature={self.quadrature!r}, illuminant={self.illuminant_name!r}, "
                f"sensitivities={self.sensitivities_name!r}, response={self.response!r}, "
                f"pitch={self.pixel_pitch_mm:.4g} mm/px")

