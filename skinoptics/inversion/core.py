"""Gradient-based inversion: spectra or images → chromophore maps, with Gauss-Newton uncertainties.

Algorithm
---------
1. **Bounded parameters.** Each free parameter is a sigmoid of an unconstrained variable ``u``
   (:mod:`skinoptics.inversion.parameters`), so the fit can never leave the documented range.
2. **Look-up initialisation (multi-start).** The forward model is evaluated once on a regular grid in
   ``σ(u)``-space (``lut_size`` entries in all); each observation starts from its ``n_starts`` nearest grid entries
   (weighted squared distance), and the best final fit is kept.
3. **Optimisation through the differentiable forward model.** ``optimizer="lm"`` (default): batched
   Levenberg-Marquardt (Marquardt's diagonal scaling, per-sample damping), the Jacobian from forward-mode
   automatic differentiation (one dual pass with P tangents). ``"adam"`` and ``"lbfgs"``: :mod:`torch.optim` on
   the summed chi-square (reverse mode). Images with ``tv_weight > 0`` add a total-variation term and are refined
   with Adam after the per-pixel fit.
4. **Stopping.** Per sample: relative decrease of the chi-square below ``tol``, a step below 1e-7 in ``u``, or
   damping above 1e10; globally ``max_iter``. A tqdm bar shows progress (``progress=True``).
5. **Uncertainty.** At the solution, the Jacobian ``J`` with respect to the physical parameters gives the
   Gauss-Newton covariance ``C = σ² (JᵀJ)⁻¹`` (σ: the given ``noise_sigma``, or the residual estimate
   ``RSS/(C − P)`` when the data have more values than parameters). Standard deviations and correlations follow.
   A parameter is flagged *not identifiable* when its relative standard deviation (``std/x`` for log-scaled,
   ``std/(hi − lo)`` for linear ones) exceeds ``max_relative_std`` or when it correlates with another parameter
   beyond ``max_correlation``.

Identifiability (measured in ``fitting/synthetic_round_trip.md``, VCT-Derma Model 2, 1 % noise): three RGB values
pin the epidermal melanin (and the lesion depth where a lesion is present) but not the blood of the phantom's thin
blood nets (flagged in ~100 % of samples) nor SO2; eight narrow bands add blood in light skin and SO2 in about half
the samples. Epidermal melanin and epidermal thickness enter nearly as their product (strong correlation), and
carotene absorbs only below ≈ 520 nm where melanin dominates. ``fitting/README.md`` has the table.

References
----------
- K. Levenberg (1944), Q. Appl. Math. 2:164; D. W. Marquardt (1963), J. SIAM 11:431.
- A. Tarantola, *Inverse Problem Theory* (SIAM 2005), §3.2 (Gauss-Newton posterior covariance).
- L. I. Rudin, S. Osher & E. Fatemi (1992), Physica D 60:259 (total variation).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Mapping

import torch
import torch.autograd.forward_ad as fwAD
from torch import Tensor

from ..errors import ShapeError, ValidationError
from ..solvers import DEFAULT_IMAGE_SOLVER
from ..tissue import SkinModel
from .forward import ForwardModel, camera_observation, check_wavelengths
from .parameters import U_MAX

__all__ = ["FitResult", "fit_spectra", "fit_image", "fit_observations", "OPTIMIZERS"]

OPTIMIZERS = ("lm", "adam", "lbfgs")
_SRC = "inversion"


@dataclass
class FitResult:
    """Output of :func:`fit_spectra` / :func:`fit_image`.

    Shapes: ``(N,)`` per spectrum (or ``(B, H, W)`` per pixel for images); ``C`` observed values per sample.

    Attributes
    ----------
    params : dict of Tensor
        Recovered parameters by name (units of :data:`PARAMETERS`).
    std : dict of Tensor
        Gauss-Newton standard deviation of each parameter (``inf`` where the data do not constrain it).
    identifiable : dict of Tensor (bool)
        False where the parameter is flagged not identifiable.
    correlation : Tensor ``(*shape, P, P)``
        Posterior correlation matrix.
    fitted : Tensor ``(*shape, C)``
        Model observation at the solution; ``residual`` = data − fitted.
    spectra : Tensor ``(*shape, L)``
        Model apparent reflectance at the solution.
    rmse : Tensor ``(*shape,)``
        Root-mean-square residual per sample.
    converged : Tensor ``(*shape,)`` bool
        Whether the stopping test was met before ``max_iter``.
    names : tuple of str
        Free parameter names (order of ``correlation``).
    info : dict
        Iterations, optimiser, noise level used, timings.
    """

    params: dict
    std: dict
    identifiable: dict
    correlation: Tensor
    fitted: Tensor
    residual: Tensor
    spectra: Tensor
    rmse: Tensor
    converged: Tensor
    names: tuple
    info: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """Per parameter: median value, median std and the fraction of samples flagged identifiable."""
        return {
            k: dict(
                median=float(self.params[k].median()),
                median_std=float(self.std[k].median()),
                identifiable_fraction=float(self.identifiable[k].double().mean()),
            )
            for k in self.names
        }


# ------------------------------------------------------------------------------------------------ helpers
def _fd_step(dtype) -> float:
    return 1e-4 if dtype == torch.float64 else 3e-2


def _rj(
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
        h = _fd_step(u.dtype)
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


def _residual(fm: ForwardModel, u: Tensor, y: Tensor, w: Tensor) -> Tensor:
    with torch.no_grad():
        return (fm(fm.from_u(u)) - y) * w


def _lookup_starts(fm: ForwardModel, y: Tensor, w: Tensor, lut_size: int, n_starts: int, chunk: int) -> Tensor:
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


def _levenberg_marquardt(fm, y, w, u, max_iter, tol, bar=None, jacobian="fd"):
    """Batched Levenberg-Marquardt in u-space; returns (u, converged, iterations)."""
    n, P = u.shape
    lam = torch.full((n,), 1e-2, dtype=u.dtype, device=u.device)
    active = torch.ones(n, dtype=torch.bool, device=u.device)
    converged = torch.zeros(n, dtype=torch.bool, device=u.device)
    r, J = _rj(fm, u, y, w, jacobian, central=False)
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
        r_new = _residual(fm.slice_fixed(ia), u_new, y[ia], w[ia])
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
            r[upd], J[upd] = _rj(fm.slice_fixed(upd), u[upd], y[upd], w[upd], jacobian, central=False)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(active=int(active.sum()), chi2=f"{float(loss.median()):.3g}")
    return u, converged, it


def _tv(s: Tensor) -> Tensor:
    """Isotropic total variation of ``(B, H, W, P)`` maps, mean over pixels (smoothed at 0 by 1e-12)."""
    dx = torch.nn.functional.pad(s[:, :, 1:] - s[:, :, :-1], (0, 0, 0, 1))
    dy = torch.nn.functional.pad(s[:, 1:] - s[:, :-1], (0, 0, 0, 0, 0, 1))
    return torch.sqrt(dx * dx + dy * dy + 1e-12).sum(-1).mean()


def _gradient_fit(fm, y, w, u, optimizer, max_iter, tol, lr, bar=None, tv_weight=0.0, image_shape=None):
    """Adam or L-BFGS on the mean chi-square (+ TV); returns (u, converged, iterations)."""
    u = u.clone().requires_grad_(True)
    n = u.shape[0]

    def objective():
        r = (fm(fm.from_u(u.clamp(-U_MAX, U_MAX))) - y) * w
        loss = (r * r).sum(-1).mean()
        if tv_weight > 0:
            loss = loss + tv_weight * _tv(torch.sigmoid(u).reshape(*image_shape, -1))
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


def _uncertainty(fm, u: Tensor, y, w, sigma_known: bool, max_relative_std, max_correlation, jacobian="fd"):
    """Gauss-Newton std, correlation and identifiability flags at the solution ``u``."""
    names = fm.names
    P = len(names)
    n = u.shape[0]
    x = fm.from_u(u)
    X = torch.stack([x[k] for k in names], -1)
    r, Ju = _rj(fm, u, y, w, jacobian)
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


def _check_observations(y: Tensor, C: int, name: str) -> Tensor:
    if y.dim() != 2 or y.shape[1] != C or y.shape[0] == 0:
        raise ShapeError(f"{_SRC}: {name} must be (N, {C}) with N ≥ 1; got {tuple(y.shape)}")
    if not bool(torch.isfinite(y).all()):
        bad = (~torch.isfinite(y)).nonzero()[0].tolist()
        raise ValidationError(name, f"non-finite value at index {bad}", "finite values (no NaN/inf)", source=_SRC)
    return y


def fit_observations(
    fm: ForwardModel,
    y: Tensor,
    *,
    noise_sigma=None,
    optimizer: str = "lm",
    max_iter: int = 50,
    tol: float = 1e-6,
    n_starts: int = 1,
    lut_size: int = 512,
    chunk_size: int = 4096,
    progress: bool = False,
    lr: float = 0.05,
    max_relative_std: float = 0.25,
    max_correlation: float = 0.99,
    tv_weight: float = 0.0,
    tv_iter: int = 50,
    image_shape=None,
    init: Mapping[str, Tensor] | None = None,
    jacobian: str = "fd",
) -> FitResult:
    """Fit observations ``y`` ``(N, C)`` with a :class:`ForwardModel` (the engine of the public functions).

    Parameters are those of :func:`fit_spectra`; ``image_shape = (B, H, W)`` enables ``tv_weight``.
    """
    import time

    from tqdm.auto import tqdm

    if optimizer not in OPTIMIZERS:
        raise ValidationError("optimizer", optimizer, f"one of {OPTIMIZERS}", source=_SRC)
    if jacobian not in ("fd", "ad"):
        raise ValidationError("jacobian", jacobian, "'fd' or 'ad'", source=_SRC)
    for nm, v, lo in (
        ("max_iter", max_iter, 1),
        ("n_starts", n_starts, 1),
        ("lut_size", lut_size, 1),
        ("chunk_size", chunk_size, 1),
    ):
        if int(v) != v or v < lo:
            raise ValidationError(nm, v, f"an integer ≥ {lo}", source=_SRC)
    if tv_weight < 0 or (tv_weight > 0 and image_shape is None):
        raise ValidationError("tv_weight", tv_weight, "≥ 0, and > 0 only for images", source=_SRC)
    t0 = time.perf_counter()
    N, C = y.shape
    P = len(fm.names)
    if noise_sigma is None:
        w = torch.ones_like(y)
        sigma_known = False
        if C <= P:
            warnings.warn(
                f"inversion: {C} observed values per sample for {P} parameters and no noise_sigma; "
                "the uncertainty assumes noise_sigma = 0.01",
                stacklevel=3,
            )
            w = torch.full_like(y, 100.0)
            sigma_known = True
    else:
        sig = torch.as_tensor(noise_sigma, dtype=y.dtype, device=y.device)
        if not bool(torch.isfinite(sig).all()) or bool((sig <= 0).any()):
            raise ValidationError("noise_sigma", "non-positive or non-finite", "finite values > 0", source=_SRC)
        w = (1.0 / sig).expand_as(y).clone()
        sigma_known = True

    # 1) starts
    if init is not None:
        starts = fm.to_u({k: torch.as_tensor(init[k], dtype=y.dtype).reshape(-1).expand(N) for k in fm.names})[:, None]
        n_starts = 1
    else:
        starts = _lookup_starts(fm, y, w, lut_size, n_starts, chunk_size)
    t_lut = time.perf_counter() - t0

    # 2) per-sample optimisation, chunk by chunk (memory), all starts of a chunk in one batch
    u_best = torch.empty(N, P, dtype=y.dtype, device=y.device)
    conv = torch.zeros(N, dtype=torch.bool, device=y.device)
    iters = 0
    chunk = max(1, chunk_size // n_starts)
    total = max_iter * ((N + chunk - 1) // chunk)
    with tqdm(total=total, disable=not progress, desc=f"fit ({optimizer})", leave=False) as bar:
        for i0 in range(0, N, chunk):
            idx = torch.arange(i0, min(N, i0 + chunk), device=y.device)
            n = idx.numel()
            rep = idx.repeat_interleave(n_starts)
            fmc = fm.slice_fixed(rep)
            u0 = starts[idx].reshape(n * n_starts, P).clone()
            yc, wc = y[rep], w[rep]
            if optimizer == "lm":
                u, cv, it = _levenberg_marquardt(fmc, yc, wc, u0, max_iter, tol, bar, jacobian)
            else:
                u, cv, it = _gradient_fit(fmc, yc, wc, u0, optimizer, max_iter, tol, lr, bar)
            iters = max(iters, it)
            r = _residual(fmc, u, yc, wc)
            loss = (r * r).sum(-1).reshape(n, n_starts)
            best = loss.nan_to_num(float("inf")).argmin(-1)
            sel = torch.arange(n, device=y.device) * n_starts + best
            u_best[idx], conv[idx] = u[sel], cv[sel]
    # 3) optional TV refinement (images)
    if tv_weight > 0:
        with tqdm(total=tv_iter, disable=not progress, desc="TV refinement", leave=False) as bar:
            u_best, _, _ = _gradient_fit(fm, y, w, u_best, "adam", tv_iter, 0.0, lr, bar, tv_weight, image_shape)
    t_fit = time.perf_counter() - t0
    # 4) outputs
    x = {k: v.detach() for k, v in fm.from_u(u_best).items()}
    with torch.no_grad():
        spectra = torch.cat(
            [
                fm.slice_fixed(torch.arange(i, min(N, i + chunk_size))).spectra(
                    {k: v[i : i + chunk_size] for k, v in x.items()}
                )
                for i in range(0, N, chunk_size)
            ]
        )
        fitted = (
            spectra
            if fm.observe is None
            else torch.cat([fm.observe(spectra[i : i + chunk_size]) for i in range(0, N, chunk_size)])
        )
    std, ident, corr = {}, {}, []
    for i in range(0, N, chunk_size):
        sl = slice(i, min(N, i + chunk_size))
        s, f, c = _uncertainty(
            fm.slice_fixed(torch.arange(sl.start, sl.stop)),
            u_best[sl],
            y[sl],
            w[sl],
            sigma_known,
            max_relative_std,
            max_correlation,
            jacobian,
        )
        for k in fm.names:
            std.setdefault(k, []).append(s[k])
            ident.setdefault(k, []).append(f[k])
        corr.append(c)
    std = {k: torch.cat(v) for k, v in std.items()}
    ident = {k: torch.cat(v) for k, v in ident.items()}
    corr = torch.cat(corr)
    residual = y - fitted
    rmse = residual.pow(2).mean(-1).sqrt()
    info = dict(
        optimizer=optimizer,
        iterations=iters,
        n_starts=n_starts,
        lut_size=lut_size,
        noise_sigma=None if noise_sigma is None else noise_sigma,
        seconds_lookup=t_lut,
        seconds_fit=t_fit,
        seconds_total=time.perf_counter() - t0,
        method=fm.method,
        illumination=fm.illumination,
        specular_weight=fm.specular,
        tv_weight=tv_weight,
        forward=type(fm).__name__,
    )
    return FitResult(x, std, ident, corr, fitted, residual, spectra, rmse, conv, fm.names, info)


def _forward(fm: ForwardModel, forward: str, levels: int):
    if forward == "exact":
        return fm
    if forward == "table":
        from .forward import TableForward

        return TableForward(fm, levels)
    raise ValidationError("forward", forward, "'exact' or 'table'", source=_SRC)


def _model(model) -> SkinModel:
    if isinstance(model, str):
        from ..tissue import load_phantom

        return load_phantom(model)
    if not isinstance(model, SkinModel):
        raise ValidationError("model", type(model).__name__, "a SkinModel or a phantom name", source=_SRC)
    return model


def fit_spectra(
    spectra,
    wavelengths,
    model,
    free=("epidermal_melanin", "blood", "so2"),
    *,
    fixed=None,
    bounds=None,
    method: str = DEFAULT_IMAGE_SOLVER,
    illumination: str = "collimated",
    specular="excluded",
    noise_sigma=None,
    optimizer: str = "lm",
    max_iter: int = 50,
    tol: float = 1e-6,
    n_starts: int = 1,
    lut_size: int = 512,
    chunk_size: int = 4096,
    progress: bool = False,
    lr: float = 0.05,
    max_relative_std: float = 0.25,
    max_correlation: float = 0.99,
    init=None,
    jacobian: str = "fd",
    forward: str = "exact",
    table_levels: int = 64,
) -> FitResult:
    """Fit reflectance spectra ``(N, L)`` with the layered skin model.

    Parameters
    ----------
    spectra : Tensor ``(N, L)``
        Measured apparent reflectance [0–1] on ``wavelengths``. Its floating dtype sets the computation's
        (float64 recommended; float32 is faster).
    wavelengths : Tensor ``(L,)``
        Grid [nm], strictly increasing, inside the chromophore data ranges.
    model : SkinModel or str
        Phantom (e.g. ``load_phantom("vct-derma-model2")``); parameters not freed keep its values.
    free : sequence of str
        Free parameters by name (:data:`skinoptics.inversion.PARAMETERS`; ``"layer.field"`` with ``bounds``).
    fixed : dict, optional
        Maps held at given values: ``name → float`` or ``(N,)`` tensor.
    bounds : dict, optional
        ``name → (lo, hi[, scale])`` overriding the documented ranges.
    method, illumination : str
        Solver (default :data:`~skinoptics.solvers.DEFAULT_IMAGE_SOLVER`, collimated light only; ``"km"`` or
        ``"diffusion"`` also take ``"diffuse"``) and illumination (``"collimated"``, ``"diffuse"``).
    specular : {"excluded", "included", "polarised"} or float
        How much of the solver's specular reflectance the data contain (1 for specular-included spectra such as
        ISSA's). Free ``"specular_offset"`` adds a flat term on top.
    noise_sigma : float or Tensor, optional
        Noise standard deviation of the data (scalar, ``(L,)`` or ``(N, L)``) [reflectance]: weights the
        residual and scales the covariance. Default: unweighted, σ² estimated from the residual.
    optimizer : {"lm", "adam", "lbfgs"}
        Levenberg-Marquardt (forward-mode Jacobian) or a torch optimiser through the forward model.
    max_iter, tol : int, float
        Iteration cap and relative chi-square decrease that stops a sample.
    n_starts, lut_size : int
        Multi-start from the ``n_starts`` nearest entries of a ``lut_size`` look-up table.
    chunk_size : int
        Samples (× starts) solved together; bounds memory.
    progress : bool
        Show a tqdm progress bar.
    lr : float
        Adam learning rate (in u-space).
    max_relative_std, max_correlation : float
        Thresholds of the non-identifiability flag (module docstring).
    init : dict, optional
        Explicit starting values ``name → float or (N,)`` instead of the look-up table.
    jacobian : {"fd", "ad"}
        Jacobian of the LM steps and of the uncertainty: central differences in u (default, fastest on CPU) or
        forward-mode automatic differentiation.
    forward : {"exact", "table"}
        ``"exact"`` solves the layered model at every step; ``"table"`` fits a multilinear interpolation of a
        ``table_levels**P`` table of the exact model (:class:`~skinoptics.inversion.forward.TableForward`), for
        throughput with P ≤ 4 parameters; its interpolation error is ``result.info["table_max_error"]``.
    table_levels : int
        Grid points per parameter of the table.

    Returns
    -------
    FitResult
        Parameters, std, identifiability flags, correlation, fitted spectra, residual, RMSE, convergence.

    Raises
    ------
    ShapeError
        ``spectra`` not ``(N, L)`` with L = len(wavelengths).
    ValidationError
        NaN/inf data, unknown parameter names, bad options; WavelengthRangeError outside the data ranges.
    """
    model = _model(model)
    y = torch.as_tensor(spectra)
    if not y.is_floating_point():
        y = y.to(torch.get_default_dtype())
    wl = check_wavelengths(wavelengths, y.dtype)
    _check_observations(y, wl.numel(), "spectra")
    fm = _forward(
        ForwardModel(
            model, wl, free, fixed=fixed, bounds=bounds, method=method, illumination=illumination, specular=specular
        ),
        forward,
        table_levels,
    )
    return fit_observations(
        fm,
        y,
        noise_sigma=noise_sigma,
        optimizer=optimizer,
        max_iter=max_iter,
        tol=tol,
        n_starts=n_starts,
        lut_size=lut_size,
        chunk_size=chunk_size,
        progress=progress,
        lr=lr,
        max_relative_std=max_relative_std,
        max_correlation=max_correlation,
        init=init,
        jacobian=jacobian,
    )


def fit_image(
    image,
    model,
    *,
    camera=None,
    wavelengths=None,
    free=("epidermal_melanin", "blood"),
    fixed=None,
    bounds=None,
    method: str = DEFAULT_IMAGE_SOLVER,
    illumination: str = "collimated",
    specular="polarised",
    noise_sigma=None,
    optimizer: str = "lm",
    max_iter: int = 30,
    tol: float = 1e-6,
    n_starts: int = 1,
    lut_size: int = 512,
    chunk_size: int = 16384,
    progress: bool = False,
    lr: float = 0.05,
    tv_weight: float = 0.0,
    tv_iter: int = 50,
    max_relative_std: float = 0.25,
    max_correlation: float = 0.99,
    jacobian: str = "fd",
    forward: str = "exact",
    table_levels: int = 64,
) -> FitResult:
    """Fit an RGB image (with the camera that took it) or a multispectral image ``(B, L, H, W)`` pixel by pixel.

    Parameters
    ----------
    image : Tensor ``(B, 3, H, W)`` or ``(B, L, H, W)``
        Camera image in [0, 1] (as :meth:`Camera.capture` gives it, response curve applied) when ``camera`` is
        given; otherwise apparent reflectance at ``wavelengths`` (a multispectral image).
    model : SkinModel or str
        Phantom.
    camera : Camera, optional
        The camera (wavelength grid, illuminant, sensitivities, white balance, exposure, response). Lens blur is
        not modelled by the pixel-wise fit and is refused.
    wavelengths : Tensor ``(L,)``, optional
        Band centres [nm] of a multispectral image (narrow bands), when no camera is given.
    free, fixed, bounds, method, illumination, noise_sigma, optimizer, max_iter, tol, n_starts, lut_size, \
chunk_size, progress, lr, max_relative_std, max_correlation, jacobian, forward, table_levels
        As :func:`fit_spectra`.
    specular : str or float
        Specular weight (default ``"polarised"``: cross-polarised dermoscopy, as the default Dermatoscope).
    tv_weight, tv_iter : float, int
        Total-variation weight on the σ(u) maps and the number of Adam steps that refine the per-pixel fit.

    Notes
    -----
    ``noise_sigma`` for an image is a scalar, ``(C,)`` or ``(B·H·W, C)`` (pixels in row-major order). Without
    TV, a per-pixel σ or per-pixel ``fixed`` maps, identical pixels are solved once (exact). The fit treats each
    pixel as a laterally infinite 1-D stack: the lateral light spread that :class:`Dermatoscope` applies at lesion
    borders and lens blur are not modelled.

    Returns
    -------
    FitResult
        Per-pixel maps ``(B, H, W)``; ``fitted``/``residual`` ``(B, H, W, C)``, ``spectra`` ``(B, H, W, L)``.
    """
    model = _model(model)
    img = torch.as_tensor(image)
    if not img.is_floating_point():
        img = img.to(torch.get_default_dtype())
    if img.dim() != 4:
        raise ShapeError(f"{_SRC}: image must be (B, C, H, W); got {tuple(img.shape)}")
    if (camera is None) == (wavelengths is None):
        raise ValidationError(
            "camera/wavelengths", "both or neither", "exactly one of camera or wavelengths", source=_SRC
        )
    if camera is not None:
        if img.shape[1] != 3:
            raise ShapeError(f"{_SRC}: an RGB image must be (B, 3, H, W); got {tuple(img.shape)}")
        wl = camera.wavelengths.to(img.dtype)
        observe = camera_observation(camera.to(img.dtype))
    else:
        wl = check_wavelengths(wavelengths, img.dtype)
        if img.shape[1] != wl.numel():
            raise ShapeError(
                f"{_SRC}: a multispectral image must be (B, L, H, W) with L = {wl.numel()}; got {tuple(img.shape)}"
            )
        observe = None
    B, C, H, W = img.shape
    y = _check_observations(img.permute(0, 2, 3, 1).reshape(-1, C), C, "image")
    fixed = _flatten_fixed(fixed, B, H, W)
    # Identical pixels (same values, same noise level, no TV coupling, no per-pixel fixed maps) have identical
    # fits: solve each distinct pixel once and scatter back (exact).
    sig = None if noise_sigma is None else torch.as_tensor(noise_sigma, dtype=y.dtype)
    per_pixel_sigma = sig is not None and sig.dim() > 0 and sig.numel() != C
    dedupe = (
        tv_weight == 0
        and not per_pixel_sigma
        and not any(isinstance(v, Tensor) and v.dim() > 0 for v in (fixed or {}).values())
    )
    inverse = None
    if dedupe:
        uniq, inverse = torch.unique(y, dim=0, return_inverse=True)
        if uniq.shape[0] < y.shape[0]:
            y = uniq
        else:
            inverse = None
    fm = _forward(
        ForwardModel(
            model,
            wl,
            free,
            fixed=fixed,
            bounds=bounds,
            method=method,
            illumination=illumination,
            specular=specular,
            observe=observe,
        ),
        forward,
        table_levels,
    )
    res = fit_observations(
        fm,
        y,
        noise_sigma=noise_sigma,
        optimizer=optimizer,
        max_iter=max_iter,
        tol=tol,
        n_starts=n_starts,
        lut_size=lut_size,
        chunk_size=chunk_size,
        progress=progress,
        lr=lr,
        max_relative_std=max_relative_std,
        max_correlation=max_correlation,
        tv_weight=tv_weight,
        tv_iter=tv_iter,
        image_shape=(B, H, W),
        jacobian=jacobian,
    )
    if inverse is not None:
        g = lambda t: t[inverse]  # noqa: E731
        res = FitResult(
            {k: g(v) for k, v in res.params.items()},
            {k: g(v) for k, v in res.std.items()},
            {k: g(v) for k, v in res.identifiable.items()},
            g(res.correlation),
            g(res.fitted),
            g(res.residual),
            g(res.spectra),
            g(res.rmse),
            g(res.converged),
            res.names,
            {**res.info, "distinct_pixels": int(y.shape[0])},
        )
    sh = (B, H, W)
    return FitResult(
        {k: v.reshape(sh) for k, v in res.params.items()},
        {k: v.reshape(sh) for k, v in res.std.items()},
        {k: v.reshape(sh) for k, v in res.identifiable.items()},
        res.correlation.reshape(*sh, *res.correlation.shape[-2:]),
        res.fitted.reshape(*sh, -1),
        res.residual.reshape(*sh, -1),
        res.spectra.reshape(*sh, -1),
        res.rmse.reshape(sh),
        res.converged.reshape(sh),
        res.names,
        res.info,
    )


def _flatten_fixed(fixed, B, H, W):
    if not fixed:
        return fixed
    out = {}
    for k, v in fixed.items():
        v = torch.as_tensor(v)
        if v.dim() == 0:
            out[k] = v
        elif v.shape == (B, H, W):
            out[k] = v.reshape(-1)
        else:
            raise ShapeError(f"{_SRC}: fixed['{k}'] must be a scalar or (B, H, W) = {(B, H, W)}; got {tuple(v.shape)}")
    return out
