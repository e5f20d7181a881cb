"""Analytic 1-D reflectance of layered skin: Kubelka-Munk and diffusion (δ-P1), differentiable in torch.

Public API
----------
:func:`reflectance`
    Diffuse reflectance Rd (specular excluded), specular reflectance, total transmittance and absorbed fraction
    per layer of a ``(*batch, L, N)`` stack, for collimated (dermatoscope) or diffuse (ambient) illumination.
:func:`radial_profile`
    Radially resolved diffuse reflectance Rd(ρ) [1/mm²] of a layered stack under a normally incident pencil beam.
:class:`ReflectanceResult`
    The output container of :func:`reflectance`.

Accuracy against Monte Carlo is tabulated in ``docs/accuracy.md`` (``python benchmarks/solvers_accuracy.py``).
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
import torch.utils.checkpoint
from torch import Tensor

from ..errors import ValidationError
from ._common import ReflectanceResult, check_props
from .kubelka_munk import km_reflectance

__all__ = ["reflectance", "radial_profile", "ReflectanceResult", "METHODS", "CHUNK_ELEMENTS"]

METHODS = ("km", "km-calibrated", "diffusion", "adding-doubling")


#: Default chunk of :func:`reflectance`: stacks × wavelengths × layers solved at once (≈ 0.5 MB per float32
#: temporary, so the ~100 temporaries of a chunk stay in cache-friendly, re-used allocator blocks instead of
#: page-faulting fresh memory). ``skinoptics bench --suite speed`` measures the choice.
CHUNK_ELEMENTS = 2 ** 17

_CHUNKED = ("km", "km-calibrated", "diffusion")


def reflectance(props, method: str = "km", illumination: str = "collimated", *, chunk_elements: int | None = None,
                **options) -> ReflectanceResult:
    """Reflectance, transmittance and absorption of a layered slab stack.

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)`` optical properties: mua, mus [1/mm], g, n, thickness [mm] (``inf`` allowed for the
        last layer), with n_above, n_below ``(*batch, L)``. A zero-thickness layer is a no-op.
    method : {"km", "km-calibrated", "diffusion", "adding-doubling"}
        ``"km"``: Kubelka-Munk two-flux with collimated first pass and Fresnel interface terms
        (:mod:`skinoptics.solvers.kubelka_munk`). ``"km-calibrated"``: the same with the K, S mapping fitted to
        adding-doubling on self-generated stacks (collimated light only). ``"diffusion"``: layered δ-P1 diffusion with the exact
        collimated beam (:mod:`skinoptics.solvers.diffusion`). ``"adding-doubling"``: radiative transport by
        adding-doubling (:mod:`skinoptics.solvers.adding_doubling`): the accurate, slow reference (collimated
        light only; the indices must not vary over batch and wavelength).
    illumination : {"collimated", "diffuse"}
        Normally incident beam (dermatoscope LEDs) or Lambertian illumination (ambient light).
    chunk_elements : int, optional
        The analytic methods (all but adding-doubling) solve the flattened batch in chunks of about this many
        stack × wavelength × layer elements (default :data:`CHUNK_ELEMENTS`; 0 solves everything at once). Results
        equal the unchunked solve to rounding. When an input requires grad each chunk is checkpointed
        (:func:`torch.utils.checkpoint.checkpoint`): the backward pass recomputes it, so memory stays that of one
        chunk's graph.
    **options
        Passed to the method (e.g. ``mapping="calibrated"`` for ``"km"``: the K, S mapping fitted to
        adding-doubling, see :mod:`skinoptics.solvers.kubelka_munk`; the default stays ``"star"``;
        ``full=True`` for the KM methods solves every output eagerly instead of Rd first).

    Returns
    -------
    ReflectanceResult
        ``diffuse``, ``specular``, ``transmittance`` ``(*batch, L)`` and ``absorbed`` ``(*batch, L, N)``
        [dimensionless]. All methods conserve energy: the four add up to 1 to rounding. The KM methods compute
        ``diffuse`` and ``specular`` by one adding sweep and solve ``transmittance`` / ``absorbed`` only when one
        of them is read (see :class:`ReflectanceResult`).

    Raises
    ------
    ValidationError
        Unknown method or illumination, or a chunk size < 0.
    ShapeError
        Inconsistent tensor shapes.
    """
    if method not in METHODS:
        raise ValidationError("method", method, f"one of {METHODS}", source="solvers.reflectance")
    if method == "km-calibrated" and illumination != "collimated":
        raise ValidationError("illumination", illumination, "'collimated' (the calibrated K, S mapping was "
                              "fitted for collimated light only)", source="solvers.reflectance")
    chunk_elements = CHUNK_ELEMENTS if chunk_elements is None else chunk_elements
    if not (isinstance(chunk_elements, int) and chunk_elements >= 0):
        raise ValidationError("chunk_elements", chunk_elements, "an integer ≥ 0", source="solvers.reflectance")
    props = check_props(props, "solvers.reflectance")
    batch = props.batch_shape
    n_stacks = math.prod(batch)
    per_stack = props.n_wavelengths * props.n_layers
    step = max(1, chunk_elements // per_stack)
    if method not in _CHUNKED or chunk_elements == 0 or n_stacks <= step:
        return _solve(props, method, illumination, options)
    return _solve_chunked(props, method, illumination, options, step)


def _solve(props, method, illumination, options) -> ReflectanceResult:
    if method in ("km", "km-calibrated"):
        if method == "km-calibrated":  # shorthand for method="km", mapping="calibrated" (collimated light)
            options = dict(options, mapping="calibrated")
        return km_reflectance(props, illumination=illumination, **options)
    if method == "diffusion":
        from .diffusion import diffusion_reflectance
        return diffusion_reflectance(props, illumination=illumination, **options)
    from .adding_doubling import adding_doubling_reflectance
    return adding_doubling_reflectance(props, illumination=illumination, **options)


_FIELDS = ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")


def _flat_batch(x: Tensor, nb: int, n: int) -> Tensor:
    """``x`` ``(*batch, …)`` as ``(n, …)``; a tensor broadcast over the whole batch stays a stride-0 view (so the
    solvers still evaluate its Fresnel terms once)."""
    if nb == 1:
        return x
    if all(st == 0 or sz == 1 for st, sz in zip(x.stride()[:nb], x.shape[:nb])):
        return x[(0,) * nb].expand(n, *x.shape[nb:])
    return x.reshape(n, *x.shape[nb:])


def _solve_chunked(props, method, illumination, options, step: int) -> ReflectanceResult:
    """:func:`_solve` over chunks of ``step`` stacks of the flattened batch (checkpointed under autograd)."""
    batch, nb = props.batch_shape, len(props.batch_shape)
    n = math.prod(batch)
    flat = {k: _flat_batch(getattr(props, k), nb, n) for k in _FIELDS}
    grad = torch.is_grad_enabled() and any(v.requires_grad for v in flat.values())

    def one(*tensors):
        res = _solve(replace(props, **dict(zip(_FIELDS, tensors))), method, illumination, options)
        return res.diffuse, res.specular

    outs = []
    for s in range(0, n, step):
        part = [v[s:s + step] for v in flat.values()]
        if grad:
            outs.append(torch.utils.checkpoint.checkpoint(one, *part, use_reentrant=False))
        else:
            outs.append(one(*part))
    shape = (*batch, props.n_wavelengths)
    diffuse = torch.cat([o[0] for o in outs]).reshape(shape)
    specular = torch.cat([o[1] for o in outs]).reshape(shape)
    grad_mode = torch.is_grad_enabled()

    def rest():
        tr, ab = [], []
        with torch.set_grad_enabled(grad_mode):
            for s in range(0, n, step):
                part = {k: v[s:s + step] for k, v in flat.items()}
                res = _solve(replace(props, **part), method, illumination, dict(options, full=True)
                             if method in ("km", "km-calibrated") else options)
                tr.append(res.transmittance)
                ab.append(res.absorbed)
        return torch.cat(tr).reshape(shape), torch.cat(ab).reshape(*shape, props.n_layers)

    return ReflectanceResult(diffuse, specular, rest=rest)


def radial_profile(props, rho_mm, method: str = "diffusion", **options):
    """Radially resolved diffuse reflectance Rd(ρ) [1/mm²] for a normally incident pencil beam.

    Parameters
    ----------
    props : OpticalProperties
        ``(*batch, L, N)`` stack.
    rho_mm : Tensor
        ``(R,)`` radial distances from the beam axis [mm], > 0.
    method : {"diffusion"}
        Only the layered δ-P1 diffusion model gives a radial profile.
    **options
        Passed to :func:`skinoptics.solvers.diffusion.diffusion_radial_profile`.

    Returns
    -------
    Tensor
        ``(*batch, L, R)`` [1/mm²]; ∫ Rd(ρ) 2πρ dρ equals ``reflectance(props, "diffusion").diffuse``.
    """
    if method != "diffusion":
        raise ValidationError("method", method, "'diffusion'", source="solvers.radial_profile")
    from .diffusion import diffusion_radial_profile
    return diffusion_radial_profile(props, rho_mm, **options)
