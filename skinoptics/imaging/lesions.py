"""Lesion masks: disk, ellipse and irregular (smooth random border), on a physical pixel grid.

Coordinates
-----------
Pixel ``(i, j)`` (row, column) covers ``[j p, (j+1) p] × [i p, (i+1) p]`` [mm] with pitch ``p`` [mm/pixel]; its centre
is at ``x = (j + 0.5) p``, ``y = (i + 0.5) p``. The field of view is ``(H p, W p)`` [mm] and the default lesion centre
is the centre of the field. Masks are ``(B, 1, H, W)`` in [0, 1].

Soft edges (antialiasing)
-------------------------
With ``edge_width_px = w > 0`` the mask is ``clamp(0.5 − d / (w p), 0, 1)``, where ``d`` [mm] is the signed distance
to the border (negative inside), exact for the disk and first-order (``f / |∇f|`` of the implicit border function)
for the ellipse and the irregular border. For ``w = 1`` this approximates each pixel's area coverage and preserves the
area of a smooth shape to second order in the pitch; the mask is differentiable in radius, centre and axes.
``w = 0`` gives a hard binary mask (pixel centre inside).

Irregular border
----------------
``r(θ) = r0 · (1 + Σ_{k=2}^{K} (a_k cos kθ + b_k sin kθ))`` with ``a_k, b_k ~ N(0, 1/k²)`` (a 1/k amplitude spectrum:
smooth, low-order), drawn from a seeded generator and rescaled so that ``max_θ |r(θ)/r0 − 1| = irregularity``
(evaluated on 4096 angles). ``irregularity < 1`` keeps ``r > 0``. The k = 1 term is left out because it mostly
translates the shape. The area is ``½ ∫ r(θ)² dθ``.
"""

from __future__ import annotations

import math

import torch

from ..errors import ShapeError, ValidationError

__all__ = [
    "disk_mask",
    "ellipse_mask",
    "irregular_mask",
    "irregular_border_coefficients",
    "border_radius",
    "pixel_coordinates",
]

_N_THETA = 4096


def _check_grid(image_size, pixel_pitch_mm, source: str) -> tuple[int, int, float]:
    if isinstance(image_size, int):
        image_size = (image_size, image_size)
    try:
        h, w = image_size
    except (TypeError, ValueError):
        raise ValidationError("image_size", image_size, "an int or (H, W) of positive ints", source=source) from None
    if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in (h, w)):
        raise ValidationError("image_size", image_size, "an int or (H, W) of positive ints", source=source)
    p = float(pixel_pitch_mm)
    if not (math.isfinite(p) and p > 0):
        raise ValidationError("pixel_pitch_mm", pixel_pitch_mm, "(0, inf) mm/pixel", source=source)
    return h, w, p


def _as_batch(
    value, name: str, source: str, dtype, device, *, trailing: int = 0, allowed="(0, inf) mm", positive: bool = True
) -> torch.Tensor:
    """Scalar / (B,) (or (2,) / (B, 2) with trailing=2) → tensor (B, *trailing)."""
    t = value if isinstance(value, torch.Tensor) else torch.as_tensor(value, dtype=dtype)
    t = t.to(dtype=dtype, device=device)
    if trailing:
        if t.ndim == 1 and t.shape[0] == trailing:
            t = t[None]
        if t.ndim != 2 or t.shape[1] != trailing:
            raise ShapeError(f"{source}: {name} must be ({trailing},) or (B, {trailing}), got {tuple(t.shape)}")
    else:
        if t.ndim == 0:
            t = t[None]
        if t.ndim != 1:
            raise ShapeError(f"{source}: {name} must be a scalar or (B,), got {tuple(t.shape)}")
    v = t.detach()
    bad = ~torch.isfinite(v)
    if positive:
        bad |= v <= 0
    if bool(bad.any()):
        raise ValidationError(name, float(v[bad].flatten()[0]), allowed, source=source)
    return t


def pixel_coordinates(image_size, pixel_pitch_mm: float, *, dtype=torch.float64, device=None):
    """Pixel-centre coordinates ``(x, y)`` [mm], each ``(H, W)`` (x along W, y along H)."""
    h, w, p = _check_grid(image_size, pixel_pitch_mm, "pixel_coordinates")
    y = (torch.arange(h, dtype=dtype, device=device) + 0.5) * p
    x = (torch.arange(w, dtype=dtype, device=device) + 0.5) * p
    yy, xx = torch.meshgrid(y, x, indexing="ij")
    return xx, yy


def _centres(center_mm, h, w, p, batch, dtype, device, source):
    if center_mm is None:
        c = torch.tensor([[w * p / 2.0, h * p / 2.0]], dtype=dtype, device=device)
    else:
        c = _as_batch(
            center_mm, "center_mm", source, dtype, device, trailing=2, positive=False, allowed="finite (x, y) mm"
        )
    return c


def _soft(d: torch.Tensor, edge_width_px: float, p: float, source: str) -> torch.Tensor:
    ew = float(edge_width_px)
    if not (math.isfinite(ew) and ew >= 0):
        raise ValidationError("edge_width_px", edge_width_px, "[0, inf) pixels", source=source)
    if ew == 0:
        return (d <= 0).to(d.dtype)
    return (0.5 - d / (ew * p)).clamp(0.0, 1.0)


def _broadcast_batch(source, *tensors):
    sizes = {t.shape[0] for t in tensors}
    sizes.discard(1)
    if len(sizes) > 1:
        raise ShapeError(f"{source}: batch sizes of the parameters disagree: {sorted(sizes)}")
    b = sizes.pop() if sizes else 1
    return b, [t.expand(b, *t.shape[1:]) for t in tensors]


def _safe_norm(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """sqrt(dx² + dy²) with a zero gradient (not NaN) at the origin."""
    s = dx * dx + dy * dy
    pos = s > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, s, torch.ones_like(s))), torch.zeros_like(s))


def disk_mask(
    image_size,
    pixel_pitch_mm: float,
    radius_mm,
    *,
    center_mm=None,
    edge_width_px: float = 1.0,
    dtype=torch.float64,
    device=None,
) -> torch.Tensor:
    """Disk lesion mask.

    Parameters
    ----------
    image_size : int or (int, int)
        ``(H, W)`` pixels.
    pixel_pitch_mm : float
        Pixel pitch [mm/pixel].
    radius_mm : float or torch.Tensor
        Radius [mm], > 0; scalar or ``(B,)`` (may require grad).
    center_mm : sequence or torch.Tensor, optional
        ``(x, y)`` or ``(B, 2)`` [mm] in field coordinates (default: field centre).
    edge_width_px : float
        Soft-edge width [px] (1 = antialiased, 0 = hard).
    dtype, device
        Of the result (tensor parameters are cast to them).

    Returns
    -------
    torch.Tensor
        ``(B, 1, H, W)`` in [0, 1].
    """
    src = "disk_mask"
    h, w, p = _check_grid(image_size, pixel_pitch_mm, src)
    r = _as_batch(radius_mm, "radius_mm", src, dtype, device)
    c = _centres(center_mm, h, w, p, r.shape[0], dtype, device, src)
    _, (r, c) = _broadcast_batch(src, r, c)
    xx, yy = pixel_coordinates((h, w), p, dtype=dtype, device=device)
    d = _safe_norm(xx[None] - c[:, 0, None, None], yy[None] - c[:, 1, None, None]) - r[:, None, None]
    return _soft(d, edge_width_px, p, src)[:, None]


def ellipse_mask(
    image_size,
    pixel_pitch_mm: float,
    semi_axes_mm,
    *,
    angle_deg=0.0,
    center_mm=None,
    edge_width_px: float = 1.0,
    dtype=torch.float64,
    device=None,
) -> torch.Tensor:
    """Ellipse lesion mask.

    Parameters
    ----------
    image_size, pixel_pitch_mm, center_mm, edge_width_px, dtype, device
        As :func:`disk_mask`.
    semi_axes_mm : sequence or torch.Tensor
        ``(a, b)`` or ``(B, 2)`` semi-axes [mm], > 0; ``a`` lies along x before rotation.
    angle_deg : float or torch.Tensor
        Rotation of the ``a`` axis from +x towards +y (image rows down) [deg]; scalar or ``(B,)``.

    Returns
    -------
    torch.Tensor
        ``(B, 1, H, W)`` in [0, 1]. Signed distance approximated by ``f / |∇f|`` with ``f = (u/a)² + (v/b)² − 1``.
    """
    src = "ellipse_mask"
    h, w, p = _check_grid(image_size, pixel_pitch_mm, src)
    ax = _as_batch(semi_axes_mm, "semi_axes_mm", src, dtype, device, trailing=2)
    ang = _as_batch(angle_deg, "angle_deg", src, dtype, device, positive=False, allowed="finite degrees")
    c = _centres(center_mm, h, w, p, ax.shape[0], dtype, device, src)
    _, (ax, ang, c) = _broadcast_batch(src, ax, ang, c)
    xx, yy = pixel_coordinates((h, w), p, dtype=dtype, device=device)
    dx = xx[None] - c[:, 0, None, None]
    dy = yy[None] - c[:, 1, None, None]
    th = torch.deg2rad(ang)[:, None, None]
    cos, sin = torch.cos(th), torch.sin(th)
    u = cos * dx + sin * dy
    v = -sin * dx + cos * dy
    a, b = ax[:, 0, None, None], ax[:, 1, None, None]
    f = (u / a) ** 2 + (v / b) ** 2 - 1.0
    grad = 2.0 * _safe_norm(u / a**2, v / b**2)
    # Deep inside (near the centre) |∇f| → 0 and f → −1: the mask is 1 there; keep the division finite.
    tiny = torch.finfo(dtype).tiny ** 0.5
    d = f / grad.clamp_min(tiny)
    return _soft(d, edge_width_px, p, src)[:, None]


def irregular_border_coefficients(
    batch_size: int = 1,
    *,
    n_harmonics: int = 8,
    irregularity: float = 0.25,
    seed: int | None = 0,
    generator: torch.Generator | None = None,
    dtype=torch.float64,
    device=None,
) -> torch.Tensor:
    """Random Fourier coefficients of a smooth lesion border, ``(B, K, 2)`` for harmonics ``k = 2..K+1``.

    Parameters
    ----------
    batch_size : int
        Number of borders B.
    n_harmonics : int
        Number of harmonics K >= 1 (orders 2 to K+1).
    irregularity : float
        Maximum relative radial deviation ``max_θ |r/r0 − 1|``, in [0, 1).
    seed : int, optional
        Seed of a fresh CPU generator (ignored when ``generator`` is given).
    generator : torch.Generator, optional
        Generator to draw from (CPU).

    Returns
    -------
    torch.Tensor
        ``(B, K, 2)``: ``[..., 0]`` cosine and ``[..., 1]`` sine coefficients (relative to r0).
    """
    src = "irregular_border_coefficients"
    if not (isinstance(batch_size, int) and batch_size >= 1):
        raise ValidationError("batch_size", batch_size, "a positive int", source=src)
    if not (isinstance(n_harmonics, int) and n_harmonics >= 1):
        raise ValidationError("n_harmonics", n_harmonics, "a positive int", source=src)
    irr = float(irregularity)
    if not (math.isfinite(irr) and 0.0 <= irr < 1.0):
        raise ValidationError("irregularity", irregularity, "[0, 1) (relative radius deviation)", source=src)
    if generator is None:
        if seed is None:
            raise ValidationError("seed", None, "an int, or pass a generator", source=src)
        generator = torch.Generator().manual_seed(int(seed))
    k = torch.arange(2, n_harmonics + 2, dtype=torch.float64)
    coef = torch.randn(batch_size, n_harmonics, 2, generator=generator, dtype=torch.float64) / k[None, :, None]
    theta = torch.linspace(0.0, 2.0 * math.pi, _N_THETA + 1, dtype=torch.float64)[:-1]
    dev = _fourier(theta[None], coef)  # (B, T)
    peak = dev.abs().amax(-1).clamp_min(1e-300)
    coef = coef * (irr / peak)[:, None, None]
    return coef.to(dtype=dtype, device=device)


def _fourier(theta: torch.Tensor, coef: torch.Tensor) -> torch.Tensor:
    """Σ_k a_k cos kθ + b_k sin kθ for harmonics k = 2..K+1; theta (B or 1, *S), coef (B, K, 2) → (B, *S)."""
    n = coef.shape[1]
    k = torch.arange(2, n + 2, dtype=theta.dtype, device=theta.device)
    extra = (1,) * (theta.ndim - 1)
    kt = theta[..., None] * k  # (B, *S, K)
    a = coef[..., 0].reshape(coef.shape[0], *extra, n)
    b = coef[..., 1].reshape(coef.shape[0], *extra, n)
    return (a * torch.cos(kt) + b * torch.sin(kt)).sum(-1)


def border_radius(theta: torch.Tensor, mean_radius_mm, coefficients: torch.Tensor) -> torch.Tensor:
    """Border radius ``r(θ)`` [mm] of an irregular lesion; ``theta`` ``(B or 1, *S)`` [rad] → ``(B, *S)``."""
    r0 = mean_radius_mm if isinstance(mean_radius_mm, torch.Tensor) else torch.as_tensor(mean_radius_mm)
    r0 = r0.to(theta).reshape(-1, *((1,) * (theta.ndim - 1)))
    return r0 * (1.0 + _fourier(theta, coefficients.to(theta)))


def irregular_mask(
    image_size,
    pixel_pitch_mm: float,
    mean_radius_mm,
    *,
    batch_size: int = 1,
    n_harmonics: int = 8,
    irregularity: float = 0.25,
    seed: int | None = 0,
    generator: torch.Generator | None = None,
    coefficients: torch.Tensor | None = None,
    center_mm=None,
    edge_width_px: float = 1.0,
    dtype=torch.float64,
    device=None,
) -> torch.Tensor:
    """Irregular lesion mask with a smooth random border (seeded low-order Fourier series of the radius).

    Parameters
    ----------
    image_size, pixel_pitch_mm, center_mm, edge_width_px, dtype, device
        As :func:`disk_mask`.
    mean_radius_mm : float or torch.Tensor
        ``r0`` [mm], > 0; scalar or ``(B,)``.
    batch_size, n_harmonics, irregularity, seed, generator
        Passed to :func:`irregular_border_coefficients` (the same seed gives the same borders).
    coefficients : torch.Tensor, optional
        ``(B, K, 2)`` coefficients from :func:`irregular_border_coefficients` instead of drawing new ones.

    Returns
    -------
    torch.Tensor
        ``(B, 1, H, W)`` in [0, 1]. Signed distance approximated by ``(ρ − r(θ)) / sqrt(1 + (r'(θ)/ρ)²)``.
    """
    src = "irregular_mask"
    h, w, p = _check_grid(image_size, pixel_pitch_mm, src)
    r0 = _as_batch(mean_radius_mm, "mean_radius_mm", src, dtype, device)
    if coefficients is None:
        coefficients = irregular_border_coefficients(
            batch_size,
            n_harmonics=n_harmonics,
            irregularity=irregularity,
            seed=seed,
            generator=generator,
            dtype=dtype,
            device=device,
        )
    if coefficients.ndim != 3 or coefficients.shape[-1] != 2:
        raise ShapeError(f"{src}: coefficients must be (B, K, 2), got {tuple(coefficients.shape)}")
    coefficients = coefficients.to(dtype=dtype, device=device)
    c = _centres(center_mm, h, w, p, 1, dtype, device, src)
    _, (r0, c, coefficients) = _broadcast_batch(src, r0, c, coefficients)
    xx, yy = pixel_coordinates((h, w), p, dtype=dtype, device=device)
    dx = xx[None] - c[:, 0, None, None]
    dy = yy[None] - c[:, 1, None, None]
    rho = _safe_norm(dx, dy)
    centre = rho == 0
    theta = torch.atan2(dy, torch.where(centre, torch.ones_like(dx), dx))
    n = coefficients.shape[1]
    k = torch.arange(2, n + 2, dtype=dtype, device=device)
    kt = theta[..., None] * k
    a = coefficients[:, None, None, :, 0]
    b = coefficients[:, None, None, :, 1]
    r0b = r0[:, None, None]
    r = r0b * (1.0 + (a * torch.cos(kt) + b * torch.sin(kt)).sum(-1))
    dr = r0b * (k * (-a * torch.sin(kt) + b * torch.cos(kt))).sum(-1)
    rho_safe = torch.where(centre, r, rho)
    d = (rho - r) / torch.sqrt(1.0 + (dr / rho_safe) ** 2)
    return _soft(d, edge_width_px, p, src)[:, None]
