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

import warnings
from typing import Mapping

import torch
from torch import Tensor

from ..errors import ShapeError, ValidationError
from ..solvers import DEFAULT_IMAGE_SOLVER
from ..tissue import SkinModel
from .forward import ForwardModel, camera_observation, check_wavelengths
from .optimisers import OPTIMIZERS, gradient_fit, levenberg_marquardt, lookup_starts, weighted_residual
from .options import FitOptions, FitResult
from .uncertainty import gauss_newton_uncertainty

__all__ = ["FitResult", "FitOptions", "fit_spectra", "fit_image", "fit_observations", "OPTIMIZERS"]

_SRC = "inversion"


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
    options: FitOptions | None = None,
) -> FitResult:
    """Fit observations ``y`` ``(N, C)`` with a :class:`ForwardModel` (the engine of the public functions).

    Parameters are those of :func:`fit_spectra`; ``image_shape = (B, H, W)`` enables ``tv_weight``; ``options``
    (a :class:`FitOptions`), when given, replaces the solver keyword arguments.
    """
    import time

    from tqdm.auto import tqdm

    if options is None:  # the keyword arguments, validated as one FitOptions
        given = locals()
        options = FitOptions(**{k: given[k] for k in FitOptions.__dataclass_fields__})
    o = options
    optimizer, max_iter, tol, n_starts, lut_size, chunk_size = (
        o.optimizer, o.max_iter, o.tol, o.n_starts, o.lut_size, o.chunk_size
    )  # fmt: skip
    progress, lr, max_relative_std, max_correlation = o.progress, o.lr, o.max_relative_std, o.max_correlation
    tv_weight, tv_iter, jacobian = o.tv_weight, o.tv_iter, o.jacobian
    if tv_weight > 0 and image_shape is None:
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
        starts = lookup_starts(fm, y, w, lut_size, n_starts, chunk_size)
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
                u, cv, it = levenberg_marquardt(fmc, yc, wc, u0, max_iter, tol, bar, jacobian)
            else:
                u, cv, it = gradient_fit(fmc, yc, wc, u0, optimizer, max_iter, tol, lr, bar)
            iters = max(iters, it)
            r = weighted_residual(fmc, u, yc, wc)
            loss = (r * r).sum(-1).reshape(n, n_starts)
            best = loss.nan_to_num(float("inf")).argmin(-1)
            sel = torch.arange(n, device=y.device) * n_starts + best
            u_best[idx], conv[idx] = u[sel], cv[sel]
    # 3) optional TV refinement (images)
    if tv_weight > 0:
        with tqdm(total=tv_iter, disable=not progress, desc="TV refinement", leave=False) as bar:
            u_best, _, _ = gradient_fit(fm, y, w, u_best, "adam", tv_iter, 0.0, lr, bar, tv_weight, image_shape)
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
        s, f, c = gauss_newton_uncertainty(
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
    options: FitOptions | None = None,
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
    options : FitOptions, optional
        Solver settings as one validated object; when given it replaces ``optimizer`` … ``jacobian``.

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
        options=options,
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
    options: FitOptions | None = None,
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
    if options is not None:
        tv_weight = options.tv_weight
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
        options=options,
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
