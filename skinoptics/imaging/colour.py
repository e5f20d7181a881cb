"""Colour conversions and colour difference: the one home of sRGB → CIELAB, luminance and CIEDE2000.

Two backends, one implementation each:

* torch (differentiable, used inside losses and the reader): :func:`srgb_to_lab` (kornia) and :func:`delta_e2000`
  (tested against Sharma's published table and against colour-science);
* numpy (no gradient; records and reports): :func:`srgb_to_xyz_array`, :func:`xyz_to_lab_array`,
  :func:`srgb_to_lab_array`, :func:`linear_srgb_to_lab_array` and :func:`delta_e2000_array`, thin wrappers over
  colour-science (imported when first called, so that ``import skinoptics`` stays fast).

Both use the D65 white of the CIE 1931 2° observer. :func:`relative_luminance` gives Y of linear sRGB (Rec. 709).

References
----------
.. [Sharma2005] G. Sharma, W. Wu, E. N. Dalal, "The CIEDE2000 color-difference formula: implementation notes,
   supplementary test data, and mathematical observations", Color Res. Appl. 30(1), 21-30 (2005).
.. [CIE142] CIE 142-2001, Improvement to industrial colour-difference evaluation.
"""

from __future__ import annotations

import kornia
import numpy as np
import torch

from ..errors import ShapeError, ValidationError

__all__ = [
    "delta_e2000",
    "srgb_to_lab",
    "safe_sqrt",
    "REC709_LUMINANCE",
    "relative_luminance",
    "encode_srgb_array",
    "srgb_to_xyz_array",
    "xyz_to_srgb_array",
    "xyz_to_lab_array",
    "srgb_to_lab_array",
    "linear_srgb_to_lab_array",
    "lab_to_srgb_array",
    "delta_e2000_array",
    "delta_e2000_linear_srgb",
]

#: Rec. 709 / sRGB weights of linear R, G, B in the relative luminance Y (ITU-R BT.709-6, IEC 61966-2-1).
REC709_LUMINANCE = (0.2126, 0.7152, 0.0722)

_25_POW_7 = 25.0**7


def safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """``sqrt(max(x, 0))`` with a zero (not NaN/inf) gradient at ``x <= 0`` (double-where idiom)."""
    positive = x > 0
    x_safe = torch.where(positive, x, torch.ones_like(x))
    return torch.where(positive, torch.sqrt(x_safe), torch.zeros_like(x))


def _safe_atan2_deg(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Hue angle ``atan2(y, x)`` in degrees in [0, 360); 0, with a zero gradient, where the chroma is 0 or so small
    that the gradient of atan2 overflows.

    The gradient of ``atan2`` is ``(-y, x) / (x² + y²)``: for ``x² + y²`` below the smallest normal number of the
    dtype (``torch.finfo.tiny``, e.g. ``|y| ≈ 3e-162`` in float64 with ``x = 0``) ``1 / (x² + y²)`` is inf and the
    gradient inf or NaN. Those points are masked *inside* the branch (double-where): the hue of a colour whose
    chroma is below ``sqrt(tiny)`` (1.5e-154 in float64) is taken as 0, as for an exactly neutral colour. The
    CIEDE2000 value changes by terms of the order of that chroma (its hue enters only multiplied by the chroma).
    """
    zero = (x * x + y * y) < torch.finfo(x.dtype).tiny
    x_safe = torch.where(zero, torch.ones_like(x), x)
    h = torch.rad2deg(torch.atan2(y, x_safe))
    h = torch.where(h < 0, h + 360.0, h)
    return torch.where(zero, torch.zeros_like(h), h)


def _split_lab(lab: torch.Tensor, dim: int, name: str):
    if not isinstance(lab, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(lab).__name__}")
    if lab.ndim == 0 or lab.shape[dim] != 3:
        raise ShapeError(f"{name} must have size 3 (L*, a*, b*) along dim {dim}, got shape {tuple(lab.shape)}")
    if not torch.is_floating_point(lab):
        raise TypeError(f"{name} must be a floating tensor, got {lab.dtype}")
    L, a, b = lab.unbind(dim)
    return L, a, b


def delta_e2000(
    lab1: torch.Tensor, lab2: torch.Tensor, *, dim: int = -3, k_l: float = 1.0, k_c: float = 1.0, k_h: float = 1.0
) -> torch.Tensor:
    r"""CIEDE2000 colour difference :math:`\Delta E_{00}` between two CIELAB tensors, differentiable.

    Parameters
    ----------
    lab1, lab2 : torch.Tensor
        CIELAB values (L* in [0, 100], a*, b*), size 3 along ``dim``; the two inputs broadcast. Images from
        :func:`srgb_to_lab` are ``(B, 3, H, W)`` (the default ``dim=-3``); a table of colours ``(N, 3)`` needs
        ``dim=-1``.
    dim : int
        The channel dimension.
    k_l, k_c, k_h : float
        Parametric weighting factors (1 for the reference conditions).

    Returns
    -------
    torch.Tensor
        :math:`\Delta E_{00}` with ``dim`` removed (dimensionless).

    Notes
    -----
    Follows equations (1)-(22) of [Sharma2005]_, including its conventions for the hue of neutral colours
    (h' = 0 where a' = b = 0) and for the mean hue and hue difference when one chroma is zero. The formula has
    discontinuities in the hue branches (see [Sharma2005]_ §4); gradients are those of the branch taken. Square
    roots and ``atan2`` are guarded so that gradients stay finite at identical colours and at neutral colours.

    References
    ----------
    .. [Sharma2005] Sharma, Wu & Dalal, Color Res. Appl. 30(1), 21-30 (2005).
    """
    L1, a1, b1 = _split_lab(lab1, dim, "lab1")
    L2, a2, b2 = _split_lab(lab2, dim, "lab2")
    L1, a1, b1, L2, a2, b2 = torch.broadcast_tensors(L1, a1, b1, L2, a2, b2)

    # Sharma eq. (2)-(3): chroma and the mean chroma of the pair.
    c1 = safe_sqrt(a1 * a1 + b1 * b1)
    c2 = safe_sqrt(a2 * a2 + b2 * b2)
    c_bar = 0.5 * (c1 + c2)
    c_bar7 = c_bar**7
    # eq. (4): G, the a* rescaling that improves the behaviour of neutral colours.
    g = 0.5 * (1.0 - safe_sqrt(c_bar7 / (c_bar7 + _25_POW_7)))
    # eq. (5)-(7): a', C', h'.
    a1p = (1.0 + g) * a1
    a2p = (1.0 + g) * a2
    c1p = safe_sqrt(a1p * a1p + b1 * b1)
    c2p = safe_sqrt(a2p * a2p + b2 * b2)
    h1p = _safe_atan2_deg(b1, a1p)
    h2p = _safe_atan2_deg(b2, a2p)

    # eq. (8)-(10): differences in lightness, chroma and hue.
    d_lp = L2 - L1
    d_cp = c2p - c1p
    cc = c1p * c2p
    chroma_zero = cc == 0
    dh = h2p - h1p
    d_hp = torch.where(dh > 180.0, dh - 360.0, torch.where(dh < -180.0, dh + 360.0, dh))
    d_hp = torch.where(chroma_zero, torch.zeros_like(d_hp), d_hp)
    d_Hp = 2.0 * safe_sqrt(cc) * torch.sin(torch.deg2rad(d_hp) / 2.0)

    # eq. (11)-(14): means of L', C' and h'.
    l_bar = 0.5 * (L1 + L2)
    c_bar_p = 0.5 * (c1p + c2p)
    h_sum = h1p + h2p
    h_far = (h1p - h2p).abs() > 180.0
    h_bar = torch.where(h_far, torch.where(h_sum < 360.0, (h_sum + 360.0) / 2.0, (h_sum - 360.0) / 2.0), h_sum / 2.0)
    h_bar = torch.where(chroma_zero, h_sum, h_bar)

    # eq. (15)-(22): weighting functions and the rotation term.
    t = (
        1.0
        - 0.17 * torch.cos(torch.deg2rad(h_bar - 30.0))
        + 0.24 * torch.cos(torch.deg2rad(2.0 * h_bar))
        + 0.32 * torch.cos(torch.deg2rad(3.0 * h_bar + 6.0))
        - 0.20 * torch.cos(torch.deg2rad(4.0 * h_bar - 63.0))
    )
    d_theta = 30.0 * torch.exp(-(((h_bar - 275.0) / 25.0) ** 2))
    c_bar_p7 = c_bar_p**7
    r_c = 2.0 * safe_sqrt(c_bar_p7 / (c_bar_p7 + _25_POW_7))
    l50 = (l_bar - 50.0) ** 2
    s_l = 1.0 + 0.015 * l50 / torch.sqrt(20.0 + l50)
    s_c = 1.0 + 0.045 * c_bar_p
    s_h = 1.0 + 0.015 * c_bar_p * t
    r_t = -torch.sin(torch.deg2rad(2.0 * d_theta)) * r_c

    tl = d_lp / (k_l * s_l)
    tc = d_cp / (k_c * s_c)
    th = d_Hp / (k_h * s_h)
    return safe_sqrt(tl * tl + tc * tc + th * th + r_t * tc * th)


def srgb_to_lab(image: torch.Tensor) -> torch.Tensor:
    """CIELAB (D65 white, 2° observer) of an sRGB-encoded image in [0, 1], via :func:`kornia.color.rgb_to_lab`.

    Parameters
    ----------
    image : torch.Tensor
        ``(B, 3, H, W)`` (or ``(*, 3, H, W)``) sRGB values in [0, 1] (the camera output with ``response="srgb"``).

    Returns
    -------
    torch.Tensor
        ``(*, 3, H, W)`` L* in [0, 100], a*, b*.
    """
    if not isinstance(image, torch.Tensor):
        raise TypeError(f"image must be a torch.Tensor, got {type(image).__name__}")
    if image.ndim < 3 or image.shape[-3] != 3:
        raise ShapeError(f"image must have shape (*, 3, H, W), got {tuple(image.shape)}")
    if not bool(torch.isfinite(image).all()):
        raise ValidationError("image", "non-finite values", "finite values in [0, 1]", source="srgb_to_lab")
    if image.numel() and (float(image.min()) < 0.0 or float(image.max()) > 1.0):
        lo, hi = float(image.min()), float(image.max())
        raise ValidationError("image", f"range [{lo:.4g}, {hi:.4g}]", "[0, 1]", source="srgb_to_lab")
    return kornia.color.rgb_to_lab(image)


# ------------------------------------------------------------------------------------ numpy (colour-science)
def relative_luminance(linear) -> np.ndarray:
    """Relative luminance ``Y = 0.2126 R + 0.7152 G + 0.0722 B`` of linear sRGB ``(…, 3)`` → ``(…)``
    (:data:`REC709_LUMINANCE`)."""
    return np.asarray(linear, dtype=np.float64) @ np.asarray(REC709_LUMINANCE)


def encode_srgb_array(linear) -> np.ndarray:
    """Linear sRGB ``(…, 3)`` → sRGB-encoded values (IEC 61966-2-1 transfer, colour-science), negatives clipped to 0."""
    import colour

    return colour.cctf_encoding(np.clip(linear, 0, None), function="sRGB")


def srgb_to_xyz_array(srgb) -> np.ndarray:
    """sRGB-encoded ``(…, 3)`` in [0, 1] → CIE XYZ (D65, Y of white = 1): IEC 61966-2-1 decoding and the sRGB
    primaries (:func:`colour.sRGB_to_XYZ`)."""
    import colour

    return colour.sRGB_to_XYZ(srgb, illuminant=_d65())


def xyz_to_lab_array(xyz) -> np.ndarray:
    """CIE XYZ ``(…, 3)`` → CIE 1976 L*a*b* relative to the D65 white (CIE 15:2004; :func:`colour.XYZ_to_Lab`)."""
    import colour

    return colour.XYZ_to_Lab(xyz, _d65())


def xyz_to_srgb_array(xyz) -> np.ndarray:
    """CIE XYZ (D65) ``(…, 3)`` → sRGB-encoded values (:func:`colour.XYZ_to_sRGB`; not clipped)."""
    import colour

    return colour.XYZ_to_sRGB(xyz, illuminant=_d65())


def srgb_to_lab_array(srgb) -> np.ndarray:
    """sRGB-encoded ``(…, 3)`` in [0, 1] → CIELAB (D65): the numpy twin of :func:`srgb_to_lab`."""
    return xyz_to_lab_array(srgb_to_xyz_array(srgb))


def lab_to_srgb_array(lab) -> np.ndarray:
    """CIELAB (D65) ``(…, 3)`` → sRGB-encoded values (not clipped): the inverse of :func:`srgb_to_lab_array`."""
    import colour

    return xyz_to_srgb_array(colour.Lab_to_XYZ(np.asarray(lab), _d65()))


def linear_srgb_to_lab_array(linear) -> np.ndarray:
    """Linear sRGB ``(…, 3)`` (negatives clipped to 0) → CIELAB (D65), via :func:`encode_srgb_array`."""
    return srgb_to_lab_array(encode_srgb_array(linear))


def delta_e2000_array(lab1, lab2) -> np.ndarray:
    """CIEDE2000 between CIELAB arrays ``(…, 3)`` (broadcast) → ``(…)``: :func:`colour.delta_E`, ``"CIE 2000"``."""
    import colour

    return np.asarray(colour.delta_E(lab1, lab2, method="CIE 2000"))


def delta_e2000_linear_srgb(linear1, linear2) -> np.ndarray:
    """CIEDE2000 between two linear-sRGB arrays ``(…, 3)`` (each through :func:`linear_srgb_to_lab_array`)."""
    return delta_e2000_array(linear_srgb_to_lab_array(linear1), linear_srgb_to_lab_array(linear2))


def _d65() -> np.ndarray:
    """xy chromaticity of D65, CIE 1931 2° observer (colour-science's table)."""
    import colour

    return colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
