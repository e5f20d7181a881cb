"""Colorimetry of the camera: spectral → raw channel values, white balance, colour correction to linear sRGB."""

from __future__ import annotations

import numpy as np
import torch

from ...errors import ShapeError, ValidationError
from .checks import check_image, check_wavelengths
from .data import load_sensitivities, resample

__all__ = ["spectral_to_raw", "white_balance_gains", "colour_correction_matrix"]


def spectral_to_raw(
    reflectance: torch.Tensor, illuminant: torch.Tensor, sensitivities: torch.Tensor, weights: torch.Tensor
) -> torch.Tensor:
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
    check_image(reflectance, "reflectance")
    L = reflectance.shape[1]
    if illuminant.shape != (L,) or weights.shape != (L,) or sensitivities.shape != (3, L):
        raise ShapeError(
            f"reflectance has L={L} wavelengths; illuminant {tuple(illuminant.shape)} and weights "
            f"{tuple(weights.shape)} must be ({L},), sensitivities {tuple(sensitivities.shape)} (3, {L})"
        )
    kernel = sensitivities * (illuminant * weights)[None, :]  # (3, L)
    return torch.einsum("cl,blhw->bchw", kernel.to(reflectance), reflectance)


def white_balance_gains(
    illuminant: torch.Tensor, sensitivities: torch.Tensor, weights: torch.Tensor, per_channel: bool = True
) -> torch.Tensor:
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
        raise ValidationError(
            "white response",
            white.tolist(),
            "> 0 in every channel",
            hint="illuminant and sensitivities do not overlap on this grid",
        )
    if per_channel:
        return 1.0 / white
    return (1.0 / white.max()).expand(3).clone()


def colour_correction_matrix(
    sensitivities: torch.Tensor,
    illuminant: torch.Tensor,
    weights: torch.Tensor,
    wavelengths: torch.Tensor,
    quadrature: str = "trapezoid",
) -> torch.Tensor:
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
    import colour

    wl = check_wavelengths(wavelengths)
    wl_np = wl.detach().cpu().numpy().astype(np.float64)
    checker = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    patches = np.stack([resample(sd, wl_np, "ColorChecker N Ohta") for sd in checker.values()])  # (24, L)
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
