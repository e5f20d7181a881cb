"""Optimisers of the inversion, in the unconstrained u-space of :mod:`skinoptics.inversion.parameters`.

- :func:`residual_and_jacobian`: weighted residual and its Jacobian (finite differences or forward-mode AD);
- :func:`lookup_starts`: multi-start initialisation from a regular grid in σ(u)-space;
- :func:`levenberg_marquardt`: batched Levenberg-Marquardt (Marquardt's diagonal scaling, per-sample damping);
- :func:`gradient_fit`: Adam or L-BFGS on the mean chi-square, with an optional total-variation term for images.

See :mod:`skinoptics.inversion.core` for the algorithm and its references.
"""

from __future__ import annotations

import math

import torch
import torch.autograd.forward_ad as fwAD
from torch import Tensor

from .forward import ForwardModel
from .parameters import U_MAX

__all__ = [
    "OPTIMIZERS",
    "fd_step",
    "residual_and_jacobian",
    "weighted_residual",
    "lookup_starts",
    "levenberg_marquardt",
    "total_variation",
    "gradient_fit",
]

OPTIMIZERS = ("lm", "adam", "lbfgs")


def fd_step(dtype) -> float:
    return 1e-4 if dtype == torch.float64 else 3e-2


def residual_and_jacobian(
    fm: ForwardModel, u: Tensor, y: Tensor, w: Tensor, jacobian: str = "fd", central: bool = True
) -> tuple[Tensor, Tensor]:
    """Weighted residual ``(n, C)`` and its Jacobian ``(n, C, P)`` in u-space.

    ``jacobian="fd"``: finite differences in u (step 1e-4 in float64, 3e-2 in float32): central (2P + 1 batched
    forward passes, truncation error ~1e-8 relative in float64; used for the uncertainty) or one-sided (P + 1
    passes; used for the LM steps, whose convergence does not need an exact Jacobian). ``"ad"``: forward-mode
    automatic differentiation (exact, one dual pass with P tangents; slower on CPU because several ops fall back
    to Python decompositions).
    """
    n, P = u.shape
    if jacobian == "fd":
        h = fd_step(u.dtype)
        eye = torch.eye(P, dtype=u.dtype, device=u.device) * h
        shifts = [u + eye[p] for p in range(P)] + ([u - eye[p] for p in range(P)] if central else [])
        ux = torch.cat([u] + shifts)
        fmr = fm.slice_fixed(torch.arange(n, device=u.device).repeat(1 + len(shifts)))
        with torch.no_grad():
            out = fmr(fmr.from_u(ux))
        r = (out[:n] - y) * w
        if central:
            J = torch.stack(
                [(out[(1 + p) * n : (2 + p) * n] - out[(1 + P + p) * n : (2 + P + p) * n]) / (2 * h) for p in range(P)],
                -1,
            )
        else:
            J = torch.stack([(out[(1 + p) * n : (2 + p) * n] - out[:n]) / h for p in range(P)], -1)
        return r, J * w.unsqueeze(-1)
    urep = u.repeat(P, 1)
    tang = torch.zeros_like(urep)
    for p in range(P):
        tang[p * n : (p + 1) * n, p] = 1.0
    fmr = fm.slice_fixed(torch.arange(n, device=u.device).repeat(P))
    with fwAD.dual_level():
        out = fmr(fmr.from_u(fwAD.make_dual(urep, tang)))
        prim, tan = fwAD.unpack_dual(out)
    r = (prim[:n] - y) * w
    J = torch.stack([tan[p * n : (p + 1) * n] for p in range(P)], -1) * w.unsqueeze(-1)
    return r.detach(), J.detach()


def weighted_residual(fm: ForwardModel, u: Tensor, y: Tensor, w: Tensor) -> Tensor:
    with torch.no_grad():
        return (fm(fm.from_u(u)) - y) * w


def lookup_starts(fm: ForwardModel, y: Tensor, w: Tensor, lut_size: int, n_starts: int, chunk: int) -> Tensor:
    """``(N, n_starts, P)`` starting points: the nearest entries of a regular grid in σ(u)-space."""
    P = len(fm.names)
    k = max(2, int(math.floor(lut_size ** (1.0 / P) + 1e-9)))
    levels = (torch.arange(k, dtype=y.dtype, device=y.device) + 0.5) / k
    grid = torch.cartesian_prod(*([levels] * P)).reshape(-1, P)
    u_grid = torch.logit(grid)
    if fm.fixed and any(isinstance(v, Tensor) and v.dim() > 0 for v in fm.fixed.values()):
        # per-sample fixed maps: the table depends on the sample; fall back to the grid centre
        return torch.zeros(y.shape[0], n_starts, P, dtype=y.dtype, device=y.device)
    with torch.no_grad():
        obs = torch.cat([fm(fm.from_u(u_grid[i : i + chunk])) for i in range(0, u_grid.shape[0], chunk)])
    w2 = w * w
    # Σ w²(y − o)² = Σ w² y² − 2 Σ (w² y) o + Σ w² o²
    d = (w2 * y * y).sum(-1, keepdim=True) - 2 * (w2 * y) @ obs.T + w2 @ (obs * obs).T
    idx = d.topk(min(n_starts, obs.shape[0]), dim=-1, largest=False).indices
    starts = u_grid[idx]
    if starts.shape[1] < n_starts:
        starts = torch.cat([starts, starts[:, :1].expand(-1, n_starts - starts.shape[1], -1)], 1)
    return starts


def levenberg_marquardt(fm, y, w, u, max_iter, tol, bar=None, jacobian="fd"):
    """Batched Levenberg-Marquardt in u-space; returns (u, converged, iterations)."""
    n, P = u.shape
    lam = torch.full((n,), 1e-2, dtype=u.dtype, device=u.device)
    active = torch.ones(n, dtype=torch.bool, device=u.device)
    converged = torch.zeros(n, dtype=torch.bool, device=u.device)
    r, J = residual_and_jacobian(fm, u, y, w, jacobian, central=False)
    loss = (r * r).sum(-1)
    eye = torch.eye(P, dtype=u.dtype, device=u.device)
    it = 0
    for it in range(1, max_iter + 1):
        ia = active.nonzero().squeeze(1)
        if ia.numel() == 0:
            break
        Ja, ra = J[ia], r[ia]
        JTJ = Ja.transpose(1, 2) @ Ja
        g = (Ja.transpose(1, 2) @ ra.unsqueeze(-1)).squeeze(-1)
        diag = torch.diagonal(JTJ, dim1=1, dim2=2)
        A = JTJ + lam[ia, None, None] * (
            torch.diag_embed(diag) + 1e-12 * diag.sum(-1)[:, None, None] * eye + 1e-30 * eye
        )
        du = -torch.linalg.solve(A, g.unsqueeze(-1)).squeeze(-1)
        du = du.clamp(-4.0, 4.0)
        u_new = (u[ia] + du).clamp(-U_MAX, U_MAX)
        r_new = weighted_residual(fm.slice_fixed(ia), u_new, y[ia], w[ia])
        loss_new = (r_new * r_new).sum(-1)
        ok = torch.isfinite(loss_new) & (loss_new < loss[ia])
        small = (loss[ia] - loss_new).abs() <= tol * loss[ia].clamp_min(1e-300)
        tiny_step = (u_new - u[ia]).abs().amax(-1) < 1e-7
        acc = ia[ok]
        u[acc] = u_new[ok]
        loss[acc] = loss_new[ok]
        lam[ia] = torch.where(ok, lam[ia] * 0.3, lam[ia] * 10.0).clamp(1e-12, 1e12)
        done = (ok & small) | tiny_step | (lam[ia] >= 1e10) | (loss_new <= 1e-28)
        converged[ia[done]] = True
        active[ia[done]] = False
        upd = acc[active[acc]]
        if upd.numel():
            r[upd], J[upd] = residual_and_jacobian(fm.slice_fixed(upd), u[upd], y[upd], w[upd], jacobian, central=False)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(active=int(active.sum()), chi2=f"{float(loss.median()):.3g}")
    return u, converged, it


def total_variation(s: Tensor) -> Tensor:
    """Isotropic total variation of ``(B, H, W, P)`` maps, mean over pixels (smoothed at 0 by 1e-12)."""
    dx = torch.nn.functional.pad(s[:, :, 1:] - s[:, :, :-1], (0, 0, 0, 1))
    dy = torch.nn.functional.pad(s[:, 1:] - s[:, :-1], (0, 0, 0, 0, 0, 1))
    return torch.sqrt(dx * dx + dy * dy + 1e-12).sum(-1).mean()


def gradient_fit(fm, y, w, u, optimizer, max_iter, tol, lr, bar=None, tv_weight=0.0, image_shape=None):
    """Adam or L-BFGS on the mean chi-square (+ TV); returns (u, converged, iterations)."""
    u = u.clone().requires_grad_(True)
    n = u.shape[0]

    def objective():
        r = (fm(fm.from_u(u.clamp(-U_MAX, U_MAX))) - y) * w
        loss = (r * r).sum(-1).mean()
        if tv_weight > 0:
            loss = loss + tv_weight * total_variation(torch.sigmoid(u).reshape(*image_shape, -1))
        return loss

    if optimizer == "adam":
        opt = torch.optim.Adam([u], lr=lr)
    else:
        opt = torch.optim.LBFGS([u], lr=1.0, max_iter=1, history_size=20, line_search_fn="strong_wolfe")
    prev, it, conv = None, 0, False
    for it in range(1, max_iter + 1):

        def closure():
            opt.zero_grad()
            loss = objective()
            loss.backward()
            return loss

        loss = float(opt.step(closure).detach())
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.4g}")
        if prev is not None and abs(prev - loss) <= tol * max(abs(prev), 1e-300):
            conv = True
            break
        prev = loss
    u = u.detach().clamp(-U_MAX, U_MAX)
    return u, torch.full((n,), conv, dtype=torch.bool, device=u.device), it
