"""Spectral data of the camera: illuminants, camera sensitivities, CIE observers, camera-matched nodes.

Spectral data (illuminants, camera sensitivities, colour-matching functions) come from colour-science, are
resampled once onto the wavelength grid with colour's own interpolator for each dataset (the one
:meth:`colour.SpectralDistribution.align` uses) and are then held as tensors.

colour-science is imported inside the functions that need it, so that ``import skinoptics`` stays fast.
"""

from __future__ import annotations

import numpy as np
import torch

from ...defaults import DEFAULT_COLOUR_CORRECTION
from ...errors import ShapeError, ValidationError, WavelengthRangeError
from .checks import check_spectral_range, check_wavelengths
from .quadrature import fine_grid, quadrature_weights

__all__ = [
    "DEFAULT_ILLUMINANT",
    "DEFAULT_SENSITIVITIES",
    "DEFAULT_COLOUR_CORRECTION",
    "default_colour_correction",
    "load_illuminant",
    "load_sensitivities",
    "observer_name",
    "resample",
    "camera_matched_wavelengths",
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


def _range_check(wl: np.ndarray, domain: np.ndarray, name: str) -> None:
    lo, hi = float(domain.min()), float(domain.max())
    tol = 1e-9 * max(1.0, hi)
    if wl.min() < lo - tol or wl.max() > hi + tol:
        raise WavelengthRangeError(
            "wavelengths",
            f"[{wl.min():g}, {wl.max():g}] nm",
            f"[{lo:g}, {hi:g}] nm (tabulated range of '{name}')",
            hint="choose a grid inside the data range; no extrapolation is done",
        )


def resample(data, wl: np.ndarray, name: str) -> np.ndarray:
    """Evaluate a colour (Multi)SpectralDistribution on ``wl`` [nm] with the dataset's own interpolator.

    Raises :class:`WavelengthRangeError` naming ``name`` when ``wl`` leaves the tabulated range (no extrapolation).
    """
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
    import colour

    wl = check_wavelengths(wavelengths)
    if isinstance(name, torch.Tensor):
        if name.shape != wl.shape:
            raise ShapeError(f"illuminant tensor must have shape {tuple(wl.shape)} (L,), got {tuple(name.shape)}")
        out = name.to(dtype=wl.dtype, device=wl.device)
    else:
        if isinstance(name, str):
            if name not in colour.SDS_ILLUMINANTS:
                raise ValidationError(
                    "illuminant",
                    name,
                    "a key of colour.SDS_ILLUMINANTS, e.g. "
                    + ", ".join(k for k in colour.SDS_ILLUMINANTS if "LED" in k)
                    + ", D65, E",
                )
            sd = colour.SDS_ILLUMINANTS[name]
        elif isinstance(name, colour.SpectralDistribution):
            sd = name
        else:
            raise TypeError(f"illuminant must be a name, a colour.SpectralDistribution or a tensor, got {type(name)}")
        vals = resample(sd, wl.detach().cpu().numpy().astype(np.float64), str(getattr(sd, "name", name)))
        out = torch.as_tensor(vals, dtype=wl.dtype, device=wl.device)
    if not bool(torch.isfinite(out).all()) or bool((out < 0).any()) or not bool((out > 0).any()):
        raise ValidationError("illuminant", "negative, non-finite or all-zero values", "finite, >= 0, not all 0")
    return out


def observer_name(name: str) -> str | None:
    """The :data:`colour.MSDS_CMFS` key of a CIE observer name or alias (``"cie1931"``, ``"cie1964"``), else None."""
    import colour

    key = _OBSERVER_ALIASES.get(name.lower(), name)
    return key if key in colour.MSDS_CMFS else None


def default_colour_correction(sensitivities=DEFAULT_SENSITIVITIES, white_balance: bool = True) -> bool:
    """The default ``colour_correction`` of a camera with these sensitivities.

    :data:`DEFAULT_COLOUR_CORRECTION` for camera sensitivities (a name of ``colour.MSDS_CAMERA_SENSITIVITIES`` or a
    ``(3, L)`` tensor) with white balance; False for a CIE observer (its output already is sRGB) or without white
    balance (the correction is fitted on white-balanced values).
    """
    if not (DEFAULT_COLOUR_CORRECTION and white_balance):
        return False
    return not (isinstance(sensitivities, str) and observer_name(sensitivities) is not None)


def load_sensitivities(
    name, wavelengths: torch.Tensor, illuminant: torch.Tensor | None = None, quadrature: str = "trapezoid"
) -> torch.Tensor:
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
    wl = check_wavelengths(wavelengths)
    if isinstance(name, torch.Tensor):
        if name.shape != (3, wl.numel()):
            raise ShapeError(f"sensitivities tensor must have shape (3, {wl.numel()}), got {tuple(name.shape)}")
        return name.to(dtype=wl.dtype, device=wl.device)
    if not isinstance(name, str):
        raise TypeError(f"sensitivities must be a name or a (3, L) tensor, got {type(name).__name__}")
    import colour

    wl_np = wl.detach().cpu().numpy().astype(np.float64)
    if name in colour.MSDS_CAMERA_SENSITIVITIES:
        vals = resample(colour.MSDS_CAMERA_SENSITIVITIES[name], wl_np, name)  # (L, 3)
        return torch.as_tensor(vals.T.copy(), dtype=wl.dtype, device=wl.device)
    observer = observer_name(name)
    if observer is None:
        raise ValidationError(
            "sensitivities",
            name,
            "a key of colour.MSDS_CAMERA_SENSITIVITIES ("
            + ", ".join(colour.MSDS_CAMERA_SENSITIVITIES)
            + "), 'cie1931', 'cie1964' or a key of "
            "colour.MSDS_CMFS",
        )
    if illuminant is None:
        raise ValidationError("illuminant", None, "an (L,) tensor, needed to white-adapt the observer path")
    cmfs = resample(colour.MSDS_CMFS[observer], wl_np, observer).T  # (3, L)
    E = illuminant.detach().cpu().numpy().astype(np.float64)
    w = quadrature_weights(torch.as_tensor(wl_np), quadrature).numpy()
    xyz_w = (cmfs * (E * w)[None]).sum(-1)
    xyz_w = xyz_w / xyz_w[1]
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    xyz_wr = colour.xy_to_XYZ(srgb.whitepoint)
    m_cat = colour.adaptation.matrix_chromatic_adaptation_VonKries(xyz_w, xyz_wr, transform="Bradford")
    m = np.asarray(srgb.matrix_XYZ_to_RGB) @ m_cat
    return torch.as_tensor(m @ cmfs, dtype=wl.dtype, device=wl.device)


def camera_matched_wavelengths(
    n: int,
    *,
    illuminant=None,
    sensitivities=None,
    spectral_range_nm: tuple[float, float] = (400.0, 700.0),
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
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
            raise ValidationError(
                name,
                type(value).__name__,
                "a name (str): the nodes are placed on a 1 nm grid resampled from colour-science's data",
                source="camera_matched_wavelengths",
            )
    lo, hi = check_spectral_range(spectral_range_nm, "camera_matched_wavelengths")
    fine = torch.as_tensor(fine_grid(np.array([]), lo, hi))
    E = load_illuminant(DEFAULT_ILLUMINANT if illuminant is None else illuminant, fine)
    S = load_sensitivities(DEFAULT_SENSITIVITIES if sensitivities is None else sensitivities, fine, illuminant=E)
    sig = (S * E[None]).abs().numpy()
    w = quadrature_weights(fine).numpy()
    sig = (sig / (sig * w[None]).sum(-1, keepdims=True)).mean(0) * w
    cdf = np.cumsum(sig) - 0.5 * sig
    cdf = cdf / cdf[-1]
    nodes = np.round(np.interp((np.arange(n) + 0.5) / n, cdf, fine.numpy()), 1)
    if np.unique(nodes).size != n:
        raise ValidationError(
            "n",
            n,
            f"at most the number of distinct 0.1 nm nodes in {lo:g}-{hi:g} nm",
            source="camera_matched_wavelengths",
        )
    return torch.as_tensor(nodes, dtype=dtype)
