"""Spectral rendering of a scene: per-pixel maps → optical properties → reflectance per wavelength.

:func:`reflectance_image` solves the 1-D transport of every pixel column with an analytic solver and returns
spectral images ``(B, L, H, W)``. It skips what a scene does not need (each rule is tested to leave the output
unchanged and benchmarked in ``benchmarks/imaging_skip.py``):

- **unique columns**: pixels whose map values are identical are solved once and scattered back (exact). It is
  turned off automatically when a map requires a gradient, because a shared column would hand one pixel's
  gradient to its duplicates;
- **constant maps**: a map that has one value everywhere (and needs no gradient) becomes a scalar parameter, so
  it costs nothing per pixel and a zero concentration drops its chromophore from the sum (exact);
- **zero-thickness slabs**: slabs that are empty in every pixel (e.g. the lesion slab where there is no lesion,
  the parts of layers above or below a lesion) are removed before the solve (exact: a zero-thickness layer is a
  no-op in the solvers);
- **semi-infinite substrate** (``substrate``, within ``substrate_tolerance``): in each column, the stack below the
  depth from which light no longer returns is replaced by a semi-infinite copy of the slab at that depth, and the
  slabs below it are not solved (see :func:`substrate_cut`);
- **negligible wavelengths**: handled by the camera (:func:`skinoptics.imaging.dermatoscope.camera_band`), with its
  bound.

Optical properties are built chunk by chunk (``chunk_columns`` columns at a time), so memory stays bounded for
fully heterogeneous maps.

Semi-infinite substrate: the criterion
--------------------------------------
Light that reaches a depth z and comes back is attenuated, on its way down, at least as fast as the slower of the
collimated beam (σ = μa + μs′) and the diffuse flux (μ_eff = √(3 μa (μa + μs′)), which is also the Kubelka-Munk
β = √(K(K + 2S)) of the Star mapping), and, on its way up, as the diffuse flux. The two-way attenuation of the
slabs down to the bottom of slab j is therefore

    A_j = exp(−Σ_{i ≤ j} (min(σ_i, μ_eff,i) + μ_eff,i) d_i),

the largest over wavelengths. A homogeneous KM slab transmits at most e^{−βd} of a diffuse flux (exactly:
T = b / (a sinh(bSd) + b cosh(bSd)) ≤ e^{−bSd}), so the change of Rd caused by *any* change below the bottom of slab
j is at most A_j times the multiple-reflection gain between the top and bottom parts, 1 / (1 − R_top R_bottom)²,
which is ≤ 4 for skin (R ≤ 0.5). The rule cuts a column at the first slab j with ``A_j ≤ safety · tolerance``
(``safety = 1e-2``, i.e. it allows a gain of 100): slab j becomes semi-infinite and the slabs below are dropped.
This is an estimate with a wide margin, not a proof for every conceivable stack; the tests check the whole image
against the full solve to ``substrate_tolerance`` (absolute, in Rd). In the VCT-Derma phantoms light returns from
the whole 2 mm stack at red wavelengths where there is no lesion (no cut there), while under a 1 mm melanin
lesion (μa ≈ 10 /mm) nothing below the lesion matters (A < 1e-14): those columns lose every slab below it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
import torch.utils.checkpoint
from torch import Tensor

from .. import solvers
from ..errors import ShapeError, ValidationError
from ..tissue import LESION_MAPS, SkinModel

__all__ = ["SkipRules", "SpectralImage", "reflectance_image", "substrate_cut", "unique_rows"]

#: Margin of the semi-infinite-substrate criterion (allowed multiple-reflection gain = 1 / SUBSTRATE_SAFETY).
SUBSTRATE_SAFETY = 1e-2


@dataclass(frozen=True)
class SkipRules:
    """Which shortcuts :func:`reflectance_image` may take (see the module docstring).

    Attributes
    ----------
    unique_columns, constant_maps, zero_slabs : bool
        Exact rules.
    substrate : bool
        Semi-infinite substrate below the depth light no longer returns from (:func:`substrate_cut`); changes Rd by
        at most ``substrate_tolerance`` (absolute) in the tested scenes.
    substrate_tolerance : float
        Target bound on the absolute change of Rd [dimensionless], > 0.
    """

    unique_columns: bool = True
    constant_maps: bool = True
    zero_slabs: bool = True
    substrate: bool = True
    substrate_tolerance: float = 1e-6

    def __post_init__(self):
        t = self.substrate_tolerance
        if not (isinstance(t, (int, float)) and 0.0 < t < 1.0):
            raise ValidationError("substrate_tolerance", t, "(0, 1) (absolute Rd)", source="SkipRules")

    @classmethod
    def none(cls) -> "SkipRules":
        """No shortcut at all (the reference)."""
        return cls(False, False, False, False)

    @classmethod
    def exact(cls) -> "SkipRules":
        """Only the exact rules (no semi-infinite substrate)."""
        return cls(substrate=False)


@dataclass(frozen=True)
class SpectralImage:
    """Spectral reflectance images.

    Attributes
    ----------
    diffuse : Tensor
        Diffuse reflectance Rd (specular excluded) ``(B, L, H, W)`` [dimensionless].
    specular : Tensor
        Specular reflectance of the first surface ``(B, L, H, W)``.
    wavelengths : Tensor
        ``(L,)`` [nm].
    stats : dict
        What was solved: pixels, unique columns, slabs before/after dropping, constant maps folded.
    """

    diffuse: Tensor
    specular: Tensor
    wavelengths: Tensor
    stats: dict = field(default_factory=dict)


def _fold_constant_maps(model: SkinModel, md: dict[str, Tensor]) -> tuple[SkinModel, dict, dict, list[str]]:
    """Turn maps with a single value (and no gradient) into scalar model parameters."""
    folded, kwargs, varying = [], {}, {}
    for key, value in md.items():
        if value.requires_grad or value.numel() == 0:
            varying[key] = value
            continue
        v0 = value.reshape(-1)[0]
        if not bool((value == v0).all()):
            varying[key] = value
            continue
        v = float(v0)
        if key in LESION_MAPS and key != "lesion_melanin":
            if key == "lesion_depth_mm":
                kwargs["lesion_depth_mm"] = v
            elif key == "lesion_thickness_mm":
                kwargs["lesion_thickness_mm"] = v
            else:  # lesion_mask
                kwargs["lesion_mask"] = v
            folded.append(key)
            continue
        if model.lesion is None and any(lname == "lesion" for lname, _ in model.resolve_map(key)):
            varying[key] = value  # let optical_properties raise its clear error
        else:
            model = model.with_map_value(key, v)  # alias factors and scattering-law fields applied
            folded.append(key)
    return model, varying, kwargs, folded


def reflectance_image(
    model: SkinModel,
    wavelengths: Tensor,
    maps=None,
    *,
    map_names=None,
    method: str = solvers.DEFAULT_IMAGE_SOLVER,
    illumination: str = "collimated",
    skip: SkipRules = SkipRules(),
    chunk_columns: int | None = None,
    lesion_depth_mm=None,
    checkpoint: bool | None = None,
    compile: bool = False,
    table_levels: int | None = None,
    cover=None,
    **solver_options,
) -> SpectralImage:
    """Spectral reflectance images of a phantom with per-pixel maps.

    Parameters
    ----------
    model : SkinModel
        The phantom.
    wavelengths : Tensor ``(L,)``
        Wavelength grid [nm]; its dtype/device set those of the result.
    maps : dict of ``(B, H, W)`` tensors or a ``(B, K, H, W)`` tensor with ``map_names``
        Per-pixel maps (see :meth:`SkinModel.optical_properties` for the names). At least one map is needed to
        define the image size; use e.g. ``{"lesion_mask": mask}``.
    method, illumination :
        Passed to :func:`skinoptics.solvers.reflectance`.
    skip : SkipRules
        Shortcuts to take (see the module docstring).
    chunk_columns : int, optional
        Columns whose optical properties are built and solved at once (bounds memory). Default 8192, or 4096
        when maps require grad (a chunk's autograd graph holds of the order of 100 tensors of the chunk's size:
        about 0.7 GB at 4096 columns × 31 wavelengths × 13 slabs in float32, twice that in float64).
    checkpoint : bool, optional
        Gradient checkpointing per chunk (:func:`torch.utils.checkpoint.checkpoint`): the backward pass rebuilds
        each chunk's graph instead of keeping all of them, so forward + backward memory stays that of one chunk.
        Default: on when maps require grad and there is more than one chunk.
    lesion_depth_mm : float, optional
        Scalar lesion depth [mm] used where a ``lesion_mask`` is given without a depth map.
    compile : bool
        Run the 1-D solver through :func:`torch.compile` (dynamic shapes; one compiled function per method and
        illumination, cached for the process). The first call of each new layer count compiles (tens of seconds
        on a CPU, needs a C++ compiler); later calls are faster for large images (``skinoptics bench`` measures the
        ratio). Results equal the eager ones to rounding.
    table_levels : int, optional
        Opt-in tabulated mode (not exact; its error is measured by ``skinoptics bench --suite speed``): each map
        that varies gets nodes — its distinct values if it has at most ``table_levels`` of them (that axis is then
        exact), else ``table_levels`` uniform nodes over its range; the columns are solved exactly only at the
        corner nodes of the cells some pixel falls in, and every pixel is the multilinear interpolation of its
        cell (:func:`skinoptics.solvers.table.interpolate_sparse`). Gradients flow to the maps through the
        interpolation weights (piecewise-linear in each map), not to the tabulated values.
    cover : object with a ``cover(props)`` method, optional
        Clear layers put on top of every column's stack before it is solved, e.g. a
        :class:`~skinoptics.imaging.ContactPlate` (glass and immersion film, air above); None: the phantom as is.

    Returns
    -------
    SpectralImage
        ``diffuse`` and ``specular`` ``(B, L, H, W)`` (of the covered stack when ``cover`` is given).
    """
    if not isinstance(compile, bool):
        raise ValidationError("compile", compile, "True or False", source="reflectance_image")
    wl = torch.as_tensor(wavelengths)
    md = SkinModel.maps_to_dict(maps, map_names)
    if md and table_levels is not None:
        return _render_table(
            model,
            wl,
            md,
            int(table_levels),
            dict(
                method=method,
                illumination=illumination,
                skip=skip,
                chunk_columns=chunk_columns,
                lesion_depth_mm=lesion_depth_mm,
                checkpoint=checkpoint,
                compile=compile,
                cover=cover,
                **solver_options,
            ),
        )
    if not md:
        raise ShapeError(
            "reflectance_image: give at least one (B, H, W) map (e.g. {'lesion_mask': mask}) to set the image size"
        )
    B, H, W = next(iter(md.values())).shape
    md = {k: v.to(dtype=wl.dtype, device=wl.device) for k, v in md.items()}
    stats = dict(pixels=B * H * W, method=method)
    kwargs: dict = {}
    if lesion_depth_mm is not None:
        kwargs["lesion_depth_mm"] = lesion_depth_mm
    folded: list[str] = []
    if skip.constant_maps:
        model, md, extra, folded = _fold_constant_maps(model, md)
        mask_value = extra.pop("lesion_mask", None)
        kwargs.update(extra)
        if mask_value is not None:
            if mask_value == 0.0:
                kwargs.pop("lesion_depth_mm", None)
                kwargs.pop("lesion_thickness_mm", None)
                md = {k: v for k, v in md.items() if k not in ("lesion_depth_mm", "lesion_thickness_mm")}
            elif "lesion_depth_mm" not in kwargs and "lesion_depth_mm" not in md:
                kwargs["lesion_depth_mm"] = model.lesion.default_depth_mm if model.lesion else None
            if mask_value not in (0.0, 1.0):
                kwargs["lesion_thickness_mm"] = mask_value * kwargs.get(
                    "lesion_thickness_mm", model.lesion.thickness_mm if model.lesion else 0.0
                )
    stats["constant_maps_folded"] = folded
    if not md:
        # every map was constant: one column for the whole image
        cols = {"_one": torch.zeros(1, 1, 1, dtype=wl.dtype, device=wl.device)}
        inverse = torch.zeros(B * H * W, dtype=torch.long, device=wl.device)
        names: list[str] = []
    else:
        names = list(md)
        flat = torch.stack([md[k].reshape(-1) for k in names], dim=-1)  # (P, K)
        needs_grad = any(v.requires_grad for v in md.values())
        if skip.unique_columns and not needs_grad:
            uniq, inverse = unique_rows(flat)
        else:
            uniq, inverse = flat, None  # every pixel is its own column
        cols = {k: uniq[:, i].reshape(1, 1, -1) for i, k in enumerate(names)}
    stats["columns_solved"] = int(next(iter(cols.values())).shape[-1])
    if "lesion_mask" in md and "lesion_depth_mm" not in md and "lesion_depth_mm" not in kwargs and model.lesion:
        kwargs["lesion_depth_mm"] = model.lesion.default_depth_mm
    U, L = stats["columns_solved"], wl.shape[0]
    stats.update(slabs=0, slabs_solved=0, substrate_cut_columns=0, substrate_slabs_dropped=0)

    def solve(*values):
        if names:
            props = model.optical_properties(wl, dict(zip(names, values)), **kwargs).reshape_batch(-1)
        else:
            props = model.optical_properties(wl, **kwargs).reshape_batch(1)
        if cover is not None:
            props = cover.cover(props)
        stats["slabs"] = max(stats["slabs"], props.n_layers)
        if skip.zero_slabs:
            props = _drop_empty_slabs(props)
        groups = [(None, props)]
        if skip.substrate:
            groups = _substrate_groups(props, skip.substrate_tolerance, stats, drop_empty=skip.zero_slabs)
        n_cols = props.batch_shape[0]
        d_part = s_part = None
        for idx, sub in groups:
            stats["slabs_solved"] = max(stats["slabs_solved"], sub.n_layers)
            sub = _broadcast_indices(sub)
            if compile:
                fn = _compiled_solver(method, illumination, tuple(sorted(solver_options.items())))
                with warnings.catch_warnings():  # dynamo traces through the lru_cache of the quadrature nodes
                    warnings.filterwarnings("ignore", message=".*lru_cache.*")
                    res = fn(sub.mua, sub.mus, sub.g, sub.n, sub.thickness, sub.n_above, sub.n_below)
            else:
                res = solvers.reflectance(sub, method=method, illumination=illumination, **solver_options)
            if idx is None:
                d_part, s_part = res.diffuse, res.specular
                continue
            if d_part is None:
                d_part = res.diffuse.new_zeros(n_cols, L)
                s_part = res.specular.new_zeros(n_cols, L)
            d_part = d_part.index_copy(0, idx, res.diffuse)
            s_part = s_part.index_copy(0, idx, res.specular)
        return d_part, s_part

    needs_graph = torch.is_grad_enabled() and any(v.requires_grad for v in cols.values())
    if chunk_columns is None:
        chunk_columns = 4096 if needs_graph else 8192
    n_chunks = -(-U // chunk_columns)
    if checkpoint is None:
        checkpoint = n_chunks > 1 and needs_graph
    stats["checkpointed"] = bool(checkpoint)
    diffuse, specular = [], []
    for start in range(0, U, chunk_columns):
        part = [cols[k][..., start : start + chunk_columns] for k in names]
        if checkpoint:
            # keep only the chunk's result; its graph is rebuilt chunk by chunk in the backward pass
            d_part, s_part = torch.utils.checkpoint.checkpoint(solve, *part, use_reentrant=False)
        else:
            d_part, s_part = solve(*part)
        diffuse.append(d_part)
        specular.append(s_part)
    diffuse = torch.cat(diffuse, 0)  # (U, L)
    specular = torch.cat(specular, 0)
    if inverse is not None:
        diffuse, specular = diffuse[inverse], specular[inverse]  # scatter the unique columns back: (P, L)
    to_img = lambda x: x.reshape(B, H, W, L).permute(0, 3, 1, 2)  # noqa: E731
    return SpectralImage(to_img(diffuse), to_img(specular), wl, stats)


def _render_table(model: SkinModel, wl: Tensor, md: dict, levels: int, options: dict) -> SpectralImage:
    """The ``table_levels`` mode of :func:`reflectance_image` (exact solves at the needed nodes, interpolated)."""
    from ..solvers.table import axis_nodes, interpolate_sparse

    B, H, W = next(iter(md.values())).shape
    L = wl.shape[0]
    names = list(md)
    x = torch.stack([md[k].to(dtype=wl.dtype, device=wl.device).reshape(-1) for k in names], -1)  # (P, K)
    nodes = [axis_nodes(x[:, j], levels) for j in range(len(names))]
    inner: dict = {}

    def exact(pts):  # (M, K) node coordinates → (M, 2L): Rd then specular
        res = reflectance_image(model, wl, {k: pts[:, j].reshape(1, 1, -1) for j, k in enumerate(names)}, **options)
        inner.update(res.stats)
        return torch.cat([res.diffuse.reshape(L, -1).T, res.specular.reshape(L, -1).T], -1)

    vals, n_nodes = interpolate_sparse(exact, x, nodes)
    to_img = lambda v: v.reshape(B, H, W, L).permute(0, 3, 1, 2)  # noqa: E731
    stats = dict(
        inner,
        pixels=B * H * W,
        table_levels=levels,
        table_nodes_solved=n_nodes,
        table_axes={k: int(nd.numel()) for k, nd in zip(names, nodes)},
    )
    return SpectralImage(to_img(vals[:, :L]), to_img(vals[:, L:]), wl, stats)


_COMPILED: dict = {}


def _compiled_solver(method: str, illumination: str, options: tuple):
    """A cached ``torch.compile``d 1-D solve taking the raw property tensors (validated upstream)."""
    key = (method, illumination, options)
    if key not in _COMPILED:
        from ..tissue.properties import OpticalProperties

        opts = dict(options)
        solvers.get_solver(method).load()  # import the solver before tracing (the registry imports on first use)

        def solve(mua, mus, g, n, thickness, n_above, n_below):
            props = OpticalProperties.from_tensors(mua, mus, g, n, thickness, n_above, n_below, validate=False)
            res = solvers.reflectance(props, method=method, illumination=illumination, **opts)
            return _Solved(res.diffuse, res.specular)

        _COMPILED[key] = torch.compile(solve, dynamic=True)
    return _COMPILED[key]


class _Solved(NamedTuple):
    diffuse: Tensor
    specular: Tensor


def unique_rows(flat: Tensor) -> tuple[Tensor, Tensor]:
    """Unique rows of a ``(P, K)`` tensor and the inverse index ``(P,)`` (``uniq[inverse] == flat``).

    Same result as ``torch.unique(flat, dim=0, return_inverse=True)`` up to the order of the unique rows, but
    much faster for many rows: each column is reduced to integer codes by a 1-D unique, the codes are combined into
    one int64 key per row (mixed radix), and the keys are made unique.
    """
    P, K = flat.shape
    key = torch.zeros(P, dtype=torch.long, device=flat.device)
    stride = 1
    for k in range(K):
        values, codes = torch.unique(flat[:, k], return_inverse=True)
        if stride * values.numel() >= 2**62:  # the mixed-radix key would overflow: fall back
            return torch.unique(flat, dim=0, return_inverse=True)
        key += codes * stride
        stride *= values.numel()
    ukey, inverse = torch.unique(key, return_inverse=True)
    rep = torch.empty(ukey.numel(), dtype=torch.long, device=flat.device)
    rep.scatter_(0, inverse, torch.arange(P, device=flat.device))  # one row (any) of each key
    return flat[rep], inverse


def _shared(x: Tensor) -> Tensor:
    """``x`` ``(U, L, …)`` as a stride-0 view when it is the same in every column (and every wavelength)."""
    if x.requires_grad or x.dim() < 2:
        return x
    with torch.no_grad():
        for ref in (x[:1, :1], x[:1]):
            if bool((x == ref).all()):
                return ref.expand(x.shape)
    return x


def _broadcast_indices(props):
    """Refractive indices shared by all columns become broadcast views, so the solvers evaluate the Fresnel
    integrals once per distinct index pair instead of once per column (they compact stride-0 dimensions)."""
    from dataclasses import replace

    return replace(props, n=_shared(props.n), n_above=_shared(props.n_above), n_below=_shared(props.n_below))


def _drop_empty_slabs(props):
    """Remove slabs of zero thickness in every column and wavelength (exact: a zero-thickness slab is a no-op)."""
    with torch.no_grad():
        keep = (props.thickness > 0).reshape(-1, props.n_layers).any(0)
    if bool(keep.all()):
        return props
    return props.select_layers(keep.nonzero().squeeze(1).tolist())


def substrate_cut(props, tolerance: float = 1e-6, safety: float = SUBSTRATE_SAFETY) -> Tensor:
    """Per column, the slab that can become a semi-infinite substrate (the module docstring gives the criterion).

    Parameters
    ----------
    props : OpticalProperties
        ``(U, L, N)`` columns.
    tolerance : float
        Target bound on the absolute change of Rd.
    safety : float
        Margin for the multiple-reflection gain: cut where the two-way attenuation A_j ≤ ``safety · tolerance``.

    Returns
    -------
    Tensor ``(U,)`` long
        Index j of the first slab whose bottom satisfies the criterion at every wavelength, or ``N − 1`` (no cut)
        where none does.
    """
    if len(props.batch_shape) != 1:
        raise ShapeError(f"substrate_cut: needs (U, L, N) columns; got batch {tuple(props.batch_shape)}")
    with torch.no_grad():
        mua, musp = props.mua, props.musp
        d = props.thickness
        mueff = torch.sqrt(3.0 * mua * (mua + musp))
        rate = torch.minimum(mua + musp, mueff) + mueff
        # inf thickness: a semi-infinite slab returns nothing from below it; 0·inf must not give NaN
        depth = torch.where(d > 0, rate * d, torch.zeros_like(d))
        optical = torch.cumsum(depth, -1).amin(-2)  # (U, N): the least attenuated wavelength
        ok = optical >= -torch.log(torch.as_tensor(safety * tolerance, dtype=optical.dtype))
        ok[:, -1] = True
        return torch.argmax(ok.to(torch.int8), -1)


def _substrate_groups(props, tolerance: float, stats: dict, *, drop_empty: bool):
    """Split ``(U, L, N)`` columns into groups sharing a cut slab; each group's stack ends in a semi-infinite slab."""
    from dataclasses import replace

    n = props.n_layers
    cut = substrate_cut(props, tolerance)
    values = torch.unique(cut).tolist()
    if values == [n - 1]:
        return [(None, props)]
    groups = []
    for j in values:
        idx = (cut == j).nonzero().squeeze(1)
        sub = _slice_batch(props, idx).select_layers(list(range(j + 1)))
        if j < n - 1:
            thk = sub.thickness.clone()
            thk[..., j] = float("inf")
            sub = replace(sub, thickness=thk)
            stats["substrate_cut_columns"] += int(idx.numel())
        if drop_empty:
            sub = _drop_empty_slabs(sub)
        stats["substrate_slabs_dropped"] = max(stats["substrate_slabs_dropped"], n - sub.n_layers)
        groups.append((idx, sub))
    return groups


def _slice_batch(props, sl):
    from dataclasses import replace

    conv = {k: getattr(props, k)[sl] for k in ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")}
    return replace(props, **conv)
