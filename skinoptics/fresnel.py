"""Fresnel reflection at a smooth interface between two dielectrics (unpolarised light).

Shared by the analytic solvers and the Monte Carlo renderer. Every function is written so that its
value *and its gradient* stay finite at normal incidence, grazing incidence, matched indices and beyond
the critical angle (total internal reflection).

References
----------
- M. Born & E. Wolf, *Principles of Optics*, §1.5 (Fresnel equations).
- L. Wang, S. L. Jacques & L. Zheng (1995), "MCML", Comput. Methods Programs Biomed. 47:131, eq. 3.36 form.
- R. C. Haskell et al. (1994), J. Opt. Soc. Am. A 11:2727 (hemispherical integrals of the Fresnel reflectance).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .numerics import gauss_legendre

__all__ = ["normal_incidence", "unpolarised", "diffuse_reflectivity", "critical_cosine"]


def _as_tensor(x, ref: Tensor | None = None) -> Tensor:
    if isinstance(x, Tensor):
        return x
    if ref is not None:
        return torch.as_tensor(x, dtype=ref.dtype, device=ref.device)
    return torch.as_tensor(x, dtype=torch.get_default_dtype())


def _pair(a, b):
    """Two tensors with the dtype/device of whichever argument is already a tensor (else the default dtype)."""
    ref = a if isinstance(a, Tensor) else b if isinstance(b, Tensor) else None
    a = _as_tensor(a, ref)
    return a, _as_tensor(b, a)


def normal_incidence(n1, n2) -> Tensor:
    """Fresnel reflectance at normal incidence, ((n1 − n2)/(n1 + n2))² [dimensionless]."""
    n1, n2 = _pair(n1, n2)
    return ((n1 - n2) / (n1 + n2)) ** 2


def critical_cosine(n1, n2) -> Tensor:
    """Cosine of the critical angle for light going from index n1 into n2.

    Returns 0 where n1 ≤ n2 (no total internal reflection), else sqrt(1 − (n2/n1)²).
    """
    n1, n2 = _pair(n1, n2)
    ratio = torch.where(n1 > n2, n2 / n1, torch.ones_like(n1 / n2))
    return torch.sqrt(torch.clamp(1.0 - ratio**2, min=0.0))


def unpolarised(cos_i, n1, n2) -> Tensor:
    """Unpolarised Fresnel reflectance for light hitting the n1→n2 interface at incidence cosine ``cos_i``.

    R = ½ (r_s² + r_p²) with r_s = (n1 cos_i − n2 cos_t)/(n1 cos_i + n2 cos_t),
    r_p = (n2 cos_i − n1 cos_t)/(n2 cos_i + n1 cos_t). R = 1 beyond the critical angle.

    Parameters
    ----------
    cos_i : Tensor
        Cosine of the angle of incidence, in [0, 1] (any shape).
    n1, n2 : Tensor or float
        Refractive indices on the incident and transmitted side (broadcastable to ``cos_i``).

    Returns
    -------
    Tensor
        Reflectance in [0, 1], broadcast shape.
    """
    cos_i = _as_tensor(cos_i)
    n1 = _as_tensor(n1, cos_i)
    n2 = _as_tensor(n2, cos_i)
    sin_t2 = (n1 / n2) ** 2 * (1.0 - cos_i**2)
    tir = sin_t2 >= 1.0
    # double-where: keep the sqrt argument strictly positive in the branch that is not selected
    cos_t = torch.sqrt(
        torch.where(tir, torch.ones_like(sin_t2), 1.0 - sin_t2).clamp_min(
            1e-300 if cos_i.dtype == torch.float64 else 1e-30
        )
    )
    a_s = n1 * cos_i
    b_s = n2 * cos_t
    a_p = n2 * cos_i
    b_p = n1 * cos_t
    den_s = a_s + b_s
    den_p = a_p + b_p
    # den is 0 only at cos_i = 0 with cos_t = 0 (grazing + critical): reflectance is 1 there
    zero = (den_s <= 0) | (den_p <= 0)
    safe_s = torch.where(zero, torch.ones_like(den_s), den_s)
    safe_p = torch.where(zero, torch.ones_like(den_p), den_p)
    r = 0.5 * (((a_s - b_s) / safe_s) ** 2 + ((a_p - b_p) / safe_p) ** 2)
    r = torch.where(zero, torch.ones_like(r), r)
    return torch.where(tir, torch.ones_like(r), r).clamp(0.0, 1.0)


def diffuse_reflectivity(n1, n2, order: int = 64) -> Tensor:
    """Hemispherical (Lambertian-weighted) reflectance of the n1→n2 interface for diffuse light.

    r_d = ∫₀¹ R(μ) 2μ dμ. The integral is computed by Gauss-Legendre quadrature on the side where light goes into
    the denser medium, whose integrand is smooth on [0, 1] (exponential convergence). For light leaving the denser
    medium (n1 > n2) the reciprocity relation 1 − r_int = (n2/n1)²·(1 − r_ext) is used; it is exact and equals
    the substitution μ → cos θ_t, which removes the square-root kink at the critical angle. Accurate to ~1e-12
    with the default order.

    Parameters
    ----------
    n1, n2 : Tensor or float
        Refractive indices (broadcastable). Light travels from n1 towards n2.
    order : int
        Number of Gauss-Legendre nodes.

    Returns
    -------
    Tensor
        r_d in [0, 1] [dimensionless], broadcast shape of n1 and n2.

    References
    ----------
    R. C. Haskell et al. (1994), J. Opt. Soc. Am. A 11:2727; reciprocity: e.g. Walsh (1926), Stern (1964).
    """
    n1, n2 = _pair(n1, n2)
    n1, n2 = torch.broadcast_tensors(n1, n2)
    if n1.numel() > 64 and not (n1.requires_grad or n2.requires_grad):
        # stacks repeat a handful of index pairs over pixels and wavelengths: integrate each distinct pair once
        u1, i1 = torch.unique(n1.reshape(-1), return_inverse=True)
        u2, i2 = torch.unique(n2.reshape(-1), return_inverse=True)
        keys, inverse = torch.unique(i1 * u2.numel() + i2, return_inverse=True)
        if keys.numel() < n1.numel():
            r = _diffuse_reflectivity_direct(u1[keys // u2.numel()], u2[keys % u2.numel()], order)
            return r[inverse].reshape(n1.shape)
    return _diffuse_reflectivity_direct(n1, n2, order)


def _diffuse_reflectivity_direct(n1: Tensor, n2: Tensor, order: int) -> Tensor:
    """Element-wise quadrature of :func:`diffuse_reflectivity` (broadcast tensors of one shape)."""
    lo, hi = torch.minimum(n1, n2), torch.maximum(n1, n2)
    x, w = gauss_legendre(order)
    x = torch.as_tensor(x, dtype=n1.dtype, device=n1.device)
    w = torch.as_tensor(w, dtype=n1.dtype, device=n1.device)
    mu = 0.5 * (x + 1.0)  # nodes on [0, 1]
    r = unpolarised(mu, lo.unsqueeze(-1), hi.unsqueeze(-1))
    r_ext = (0.5 * w * r * 2.0 * mu).sum(-1)
    r_int = 1.0 - (lo / hi) ** 2 * (1.0 - r_ext)
    return torch.where(n1 > n2, r_int, r_ext)
