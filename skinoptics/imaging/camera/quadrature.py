"""Spectral quadrature of the camera model: weights, the projected (camera-matched) kernel.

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

The camera-matched nodes (:func:`~skinoptics.imaging.camera.data.camera_matched_wavelengths`) need the camera's
curves and live in :mod:`~skinoptics.imaging.camera.data`.
"""

from __future__ import annotations

import numpy as np
import torch

from ...errors import ValidationError
from .checks import check_wavelengths

__all__ = [
    "quadrature_weights",
    "projected_kernel",
    "fine_grid",
    "hat_matrix",
    "PROJECTED_STEP_NM",
    "DEFAULT_PROJECTED_RANGE_NM",
]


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
    wl = check_wavelengths(wavelengths)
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


def fine_grid(nodes: np.ndarray, lo: float, hi: float, step: float = PROJECTED_STEP_NM) -> np.ndarray:
    """1 nm grid over [lo, hi] with the nodes inside it added (so the hat functions are integrated exactly)."""
    grid = np.arange(lo, hi + 1e-9, step)
    inside = nodes[(nodes > lo) & (nodes < hi)]
    return np.unique(np.concatenate([grid, inside, [lo, hi]]))


def hat_matrix(fine: np.ndarray, nodes: np.ndarray) -> np.ndarray:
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


def projected_kernel(
    wavelengths, illuminant_fine: np.ndarray, sensitivities_fine: np.ndarray, fine: np.ndarray
) -> np.ndarray:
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
    return (np.asarray(sensitivities_fine) * (np.asarray(illuminant_fine) * w)[None]) @ hat_matrix(fine, nodes)
