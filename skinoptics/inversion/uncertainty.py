"""Uncertainty of an inversion at its solution: Gauss-Newton covariance, correlations, identifiability flags.

``C = σ² (JᵀJ)⁻¹`` with J the Jacobian with respect to the physical parameters (Tarantola 2005, §3.2); see
:mod:`skinoptics.inversion.core` (step 5 of the algorithm).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .optimisers import residual_and_jacobian

__all__ = ["gauss_newton_uncertainty"]


def gauss_newton_uncertainty(fm, u: Tensor, y, w, sigma_known: bool, max_relative_std, max_correlation, jacobian="fd"):
    """Gauss-Newton std, correlation and identifiability flags at the solution ``u``."""
    names = fm.names
    P = len(names)
    n = u.shape[0]
    x = fm.from_u(u)
    X = torch.stack([x[k] for k in names], -1)
    r, Ju = residual_and_jacobian(fm, u, y, w, jacobian)
    dxdu = torch.stack([fm.bounds[k].derivative(u[:, i]) for i, k in enumerate(names)], -1)  # (n, P)
    # chain rule J_x = J_u / (dx/du); a parameter pinned at its bound (dx/du = 0) is left unconstrained (inf std)
    pinned = dxdu <= 0
    J = Ju / torch.where(pinned, torch.ones_like(dxdu), dxdu).unsqueeze(1)
    J = torch.where(pinned.unsqueeze(1), torch.zeros_like(J), J)
    C = y.shape[-1]
    if sigma_known:
        s2 = torch.ones(n, dtype=X.dtype, device=X.device)
    else:
        dof = C - P
        s2 = (r * r).sum(-1) / dof
    JTJ = J.transpose(1, 2) @ J
    d = torch.sqrt(torch.diagonal(JTJ, dim1=1, dim2=2))  # (n, P)
    dz = d > 0
    dsafe = torch.where(dz, d, torch.ones_like(d))
    Cn = JTJ / (dsafe[:, :, None] * dsafe[:, None, :])
    Cn = torch.where(dz[:, :, None] & dz[:, None, :], Cn, torch.eye(P, dtype=X.dtype, device=X.device).expand_as(Cn))
    evals, evecs = torch.linalg.eigh(Cn)
    floor = 1e-14 * evals.abs().amax(-1, keepdim=True).clamp_min(1e-300)
    inv_e = torch.where(evals > floor, 1.0 / evals.clamp_min(1e-300), torch.full_like(evals, float("inf")))
    # covariance of the normalised variables; an infinite eigen-direction gives inf variance to all it touches
    cov_n = torch.einsum(
        "nij,nj,nkj->nik", evecs, torch.where(torch.isinf(inv_e), torch.zeros_like(inv_e), inv_e), evecs
    )
    blind = (evecs * evecs * torch.isinf(inv_e).unsqueeze(1)).sum(-1) > 1e-6  # (n, P)
    var = torch.diagonal(cov_n, dim1=1, dim2=2) / (dsafe * dsafe) * s2[:, None]
    var = torch.where(dz & ~blind, var, torch.full_like(var, float("inf")))
    std = torch.sqrt(var.clamp_min(0.0))
    sd_n = torch.sqrt(torch.diagonal(cov_n, dim1=1, dim2=2).clamp_min(1e-300))
    corr = cov_n / (sd_n[:, :, None] * sd_n[:, None, :])
    corr = torch.where((dz & ~blind)[:, :, None] & (dz & ~blind)[:, None, :], corr, torch.full_like(corr, float("nan")))
    eye = torch.eye(P, dtype=torch.bool, device=X.device)
    offdiag = corr.abs().masked_fill(eye, 0.0).nan_to_num(0.0).amax(-1) if P > 1 else torch.zeros(n, P, dtype=X.dtype)
    stds, flags = {}, {}
    for i, k in enumerate(names):
        rel = fm.bounds[k].relative_std(X[:, i], std[:, i])
        stds[k] = std[:, i]
        flags[k] = torch.isfinite(rel) & (rel <= max_relative_std) & (offdiag[:, i] <= max_correlation)
    return stds, flags, corr
