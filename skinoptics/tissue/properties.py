"""The optical-property tensors that every solver consumes.

:class:`OpticalProperties` is the hand-off between the tissue model and the solvers (Kubelka-Munk,
diffusion and the Monte Carlo reference). It holds per-layer, per-wavelength coefficients of a stack of
slabs, top layer first, with the media above and below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import torch
from torch import Tensor

from ..errors import ShapeError, ValidationError

__all__ = ["OpticalProperties"]


def _t(x, like: Tensor | None, dtype=None, device=None) -> Tensor:
    if isinstance(x, Tensor):
        return x
    if like is not None:
        return torch.as_tensor(x, dtype=like.dtype, device=like.device)
    return torch.as_tensor(x, dtype=dtype or torch.get_default_dtype(), device=device)


@dataclass(frozen=True)
class OpticalProperties:
    """Optical properties of a layered slab stack, per wavelength.

    All layer tensors have shape ``(*batch, L, N)``: ``L`` wavelengths, ``N`` layers ordered top (light
    entrance) first. ``n_above`` and ``n_below`` have shape ``(*batch, L)``.

    Attributes
    ----------
    mua : Tensor
        Absorption coefficient [1/mm], ≥ 0.
    mus : Tensor
        Scattering coefficient [1/mm], ≥ 0 (not the reduced one; see :attr:`musp`).
    g : Tensor
        Scattering anisotropy (mean cosine) [dimensionless], in (−1, 1).
    n : Tensor
        Refractive index of each layer [dimensionless], ≥ 1.
    thickness : Tensor
        Layer thickness [mm], ≥ 0; ``inf`` is allowed for a semi-infinite last layer.
    n_above, n_below : Tensor
        Refractive index of the media above the first and below the last layer, ≥ 1.
    wavelengths : Tensor or None
        The wavelength grid ``(L,)`` [nm] when the properties come from spectra.
    layer_names : tuple of str
        Names of the ``N`` layers (for error messages and tables).
    """

    mua: Tensor
    mus: Tensor
    g: Tensor
    n: Tensor
    thickness: Tensor
    n_above: Tensor
    n_below: Tensor
    wavelengths: Tensor | None = None
    layer_names: tuple[str, ...] = field(default=())

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_tensors(
        cls,
        mua,
        mus,
        g,
        n,
        thickness,
        n_above=1.0,
        n_below=1.0,
        *,
        wavelengths=None,
        layer_names=None,
        validate: bool = True,
        source: str = "OpticalProperties",
    ) -> "OpticalProperties":
        """Build from anything broadcastable to ``(*batch, L, N)``.

        ``thickness`` may be ``(N,)`` or ``(*batch, 1, N)``; it is broadcast over wavelengths. ``n_above`` and
        ``n_below`` may be floats or tensors broadcastable to ``(*batch, L)``. Inputs are validated unless
        ``validate=False`` (for trusted internal callers); a bad value raises :class:`ValidationError` naming
        the field, the layer and the allowed range. Nothing is clamped.
        """
        like = next((x for x in (mua, mus, g, n, thickness) if isinstance(x, Tensor)), None)
        if like is None:
            like = torch.as_tensor(0.0, dtype=torch.get_default_dtype())
        if not like.is_floating_point():
            like = like.to(torch.get_default_dtype())
        mua, mus, g, n, thickness = (_t(x, like).to(like.dtype) for x in (mua, mus, g, n, thickness))
        try:
            shape = torch.broadcast_shapes(mua.shape, mus.shape, g.shape, n.shape, thickness.shape)
        except RuntimeError as exc:
            raise ShapeError(
                f"{source}: mua {tuple(mua.shape)}, mus {tuple(mus.shape)}, g {tuple(g.shape)}, "
                f"n {tuple(n.shape)}, thickness {tuple(thickness.shape)} do not broadcast to (*batch, L, N)"
            ) from exc
        if len(shape) == 0:
            raise ShapeError(f"{source}: at least one of mua, mus, g, n, thickness needs a layer axis (*batch, L, N)")
        if len(shape) < 2:
            shape = (1,) + tuple(shape)
        shape = torch.Size(shape)
        mua, mus, g, n, thickness = (x.expand(shape) for x in (mua, mus, g, n, thickness))
        na = _t(n_above, like).to(like.dtype)
        nb = _t(n_below, like).to(like.dtype)
        try:
            na = na.expand(shape[:-1])
            nb = nb.expand(shape[:-1])
        except RuntimeError as exc:
            raise ShapeError(
                f"{source}: n_above {tuple(na.shape)} / n_below {tuple(nb.shape)} must broadcast to "
                f"(*batch, L) = {tuple(shape[:-1])}"
            ) from exc
        names = tuple(layer_names) if layer_names is not None else tuple(f"layer{i}" for i in range(shape[-1]))
        if len(names) != shape[-1]:
            raise ShapeError(f"{source}: {len(names)} layer names for {shape[-1]} layers")
        if wavelengths is not None:
            wavelengths = _t(wavelengths, like)
            if wavelengths.dim() != 1 or wavelengths.shape[0] != shape[-2]:
                raise ShapeError(f"{source}: wavelengths must be (L,) = ({shape[-2]},); got {tuple(wavelengths.shape)}")
        props = cls(mua, mus, g, n, thickness, na, nb, wavelengths, names)
        if validate:
            props.validate(source)
        return props

    # ------------------------------------------------------------------ checks
    def validate(self, source: str = "OpticalProperties") -> "OpticalProperties":
        """Raise :class:`ValidationError` if any value is outside its physical range; return ``self``."""
        checks = (
            ("mua", self.mua, lambda x: (x >= 0) & torch.isfinite(x), "[0, inf) 1/mm"),
            ("mus", self.mus, lambda x: (x >= 0) & torch.isfinite(x), "[0, inf) 1/mm"),
            ("g", self.g, lambda x: (x > -1) & (x < 1), "(-1, 1)"),
            ("n", self.n, lambda x: (x >= 1) & torch.isfinite(x), "[1, inf)"),
            ("thickness", self.thickness, lambda x: (x >= 0) & ~torch.isnan(x), "[0, inf] mm"),
        )
        # fast path: one min/max pass per field (NaN propagates through aminmax and fails every comparison, so
        # this passes exactly when the element-wise checks below do); the element-wise pass runs only on failure,
        # to name the offending value
        bounds = {"mua": (0.0, True), "mus": (0.0, True), "n": (1.0, True)}
        with torch.no_grad():
            for name, x, ok, allowed in checks:
                if x.numel():
                    # a broadcast (stride-0) dimension repeats one slice: check that slice once
                    base = x[tuple(slice(0, 1) if st == 0 else slice(None) for st in x.stride())]
                    lo, hi = (float(v) for v in torch.aminmax(base))
                    if name in bounds and lo >= bounds[name][0] and hi < math.inf:
                        continue
                    if name == "g" and lo > -1.0 and hi < 1.0:
                        continue
                    if name == "thickness" and lo >= 0.0 and not math.isnan(hi):
                        continue
                good = ok(x)
                if not bool(good.all()):
                    bad = (~good).nonzero()[0]
                    layer = self.layer_names[int(bad[-1])] if self.layer_names else None
                    raise ValidationError(name, float(x[tuple(bad)]), allowed, layer=layer, source=source)
            for name, x in (("n_above", self.n_above), ("n_below", self.n_below)):
                good = (x >= 1) & torch.isfinite(x)
                if not bool(good.all()):
                    raise ValidationError(name, float(x[~good].flatten()[0]), "[1, inf)", source=source)
            if self.thickness.shape[-1] > 1:
                inner = self.thickness[..., :-1]
                if bool(torch.isinf(inner).any()):
                    raise ValidationError(
                        "thickness",
                        math.inf,
                        "finite for every layer but the last",
                        source=source,
                        layer=self.layer_names[int(torch.isinf(inner).nonzero()[0][-1])],
                    )
        return self

    # ------------------------------------------------------------------ derived
    @property
    def musp(self) -> Tensor:
        """Reduced scattering coefficient mus' = mus·(1 − g) [1/mm]."""
        return self.mus * (1.0 - self.g)

    @property
    def batch_shape(self) -> torch.Size:
        """The ``*batch`` part of the shape."""
        return self.mua.shape[:-2]

    @property
    def n_wavelengths(self) -> int:
        return self.mua.shape[-2]

    @property
    def n_layers(self) -> int:
        return self.mua.shape[-1]

    @property
    def dtype(self) -> torch.dtype:
        return self.mua.dtype

    @property
    def device(self) -> torch.device:
        return self.mua.device

    def to(self, *args, **kwargs) -> "OpticalProperties":
        """Move/cast every tensor (as :meth:`torch.Tensor.to`)."""
        conv = {
            k: getattr(self, k).to(*args, **kwargs) for k in ("mua", "mus", "g", "n", "thickness", "n_above", "n_below")
        }
        wl = self.wavelengths.to(*args, **kwargs) if self.wavelengths is not None else None
        return replace(self, wavelengths=wl, **conv)

    def reshape_batch(self, *shape: int) -> "OpticalProperties":
        """Reshape the batch dimensions (e.g. flatten pixels ``(B, H, W)`` to ``(B·H·W,)``)."""
        L, N = self.n_wavelengths, self.n_layers
        conv = {k: getattr(self, k).reshape(*shape, L, N) for k in ("mua", "mus", "g", "n", "thickness")}
        conv.update({k: getattr(self, k).reshape(*shape, L) for k in ("n_above", "n_below")})
        return replace(self, **conv)

    def select_layers(self, index) -> "OpticalProperties":
        """A new stack made of the layers ``index`` (int list or slice)."""
        idx = list(range(self.n_layers))[index] if isinstance(index, slice) else list(index)
        if isinstance(index, slice) or not idx:
            conv = {k: getattr(self, k)[..., index] for k in ("mua", "mus", "g", "n", "thickness")}
        else:  # runs of consecutive layers: narrow views joined by one cat (~3x faster than advanced indexing)
            n_l = self.n_layers
            idx = [i + n_l if -n_l <= i < 0 else i for i in idx]
            if not all(0 <= i < n_l for i in idx):
                raise IndexError(f"select_layers: index {index} out of range for {n_l} layers")
            runs, start = [], 0
            for j in range(1, len(idx) + 1):
                if j == len(idx) or idx[j] != idx[j - 1] + 1:
                    runs.append((idx[start], j - start))
                    start = j
            pick = (
                (lambda x: x.narrow(-1, *runs[0]))
                if len(runs) == 1
                else (lambda x: torch.cat([x.narrow(-1, a, m) for a, m in runs], -1))
            )
            conv = {k: pick(getattr(self, k)) for k in ("mua", "mus", "g", "n", "thickness")}
        names = tuple(self.layer_names[i] for i in range(self.n_layers))
        return replace(self, layer_names=tuple(names[i] for i in idx), **conv)

    def select_wavelengths(self, index) -> "OpticalProperties":
        """A new stack at the wavelengths ``index`` (int list, slice or bool mask)."""
        conv = {k: getattr(self, k)[..., index, :] for k in ("mua", "mus", "g", "n", "thickness")}
        conv.update({k: getattr(self, k)[..., index] for k in ("n_above", "n_below")})
        wl = self.wavelengths[index] if self.wavelengths is not None else None
        return replace(self, wavelengths=wl, **conv)
