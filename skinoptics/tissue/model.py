"""The layered skin model: a stack of :class:`Layer` with a lesion, turned into optical-property tensors."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import torch
from torch import Tensor

from .. import spectra
from ..errors import ShapeError, ValidationError
from ..spectra import AnisotropyLaw
from .layers import LAYER_FIELDS, SCATTER_FIELDS, VOLUME_FRACTIONS, Layer, Lesion
from .properties import OpticalProperties

__all__ = ["SkinModel", "LESION_MAPS"]

#: Per-pixel map names that describe the lesion geometry (not layer fields).
LESION_MAPS = {
    "lesion_mask": "lesion presence in [0, 1]; fractional values scale the lesion thickness (partial volume)",
    "lesion_depth_mm": "lesion top depth below the skin surface [mm]",
    "lesion_thickness_mm": "lesion thickness [mm]",
    "lesion_melanin": "lesion melanosome volume fraction (alias of lesion.melanin)",
}
#: Per-pixel map fields: every layer field but grey scattering, and the parameters of a layer's scattering law.
_MAP_FIELDS = tuple(k for k in LAYER_FIELDS if k != "mus_per_mm") + tuple(SCATTER_FIELDS)
_SRC = "SkinModel.optical_properties"


def _range_check(x: Tensor, key: str, target: str, lo, hi, lo_inc, hi_inc, unit) -> None:
    with torch.no_grad():
        bad = torch.isnan(x) | ((x < lo) if lo_inc else (x <= lo)) | ((x > hi) if hi_inc else (x >= hi))
        if bool(bad.any()):
            v = float(x[bad].flatten()[0])
            rng = f"{'[' if lo_inc else '('}{lo:g}, {hi:g}{']' if hi_inc else ')'} {unit}"
            raise ValidationError(f"maps['{key}'] → {target}", v, rng, source=_SRC)


@dataclass(frozen=True)
class SkinModel:
    """An ordered stack of layers, top (skin surface) first, with the media above and below and an optional lesion.

    Attributes
    ----------
    name : str
        Phantom name.
    layers : tuple of Layer
        The slabs, top first.
    lesion : Lesion or None
        The lesion material and thickness; inserted by :meth:`optical_properties` when a depth is given.
    n_above : float
        Refractive index above the skin: 1.0 for air, or the immersion fluid under a dermatoscope contact plate.
    n_below : float
        Refractive index below the last layer.
    map_aliases : dict
        Map name → list of ``"layer.field"`` targets, e.g. ``{"blood": ["upper_blood_net_dermis.blood", ...]}``.
    description, source : str
        Human-readable description and the file it came from.
    """

    name: str
    layers: tuple[Layer, ...]
    lesion: Lesion | None = None
    n_above: float = 1.0
    n_below: float = 1.0
    map_aliases: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    description: str = ""
    source: str = ""

    def __post_init__(self):
        src = self.source or f"SkinModel '{self.name}'"
        if not self.layers:
            raise ValidationError("layers", 0, "at least one layer", source=src)
        names = [l.name for l in self.layers]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValidationError("name", sorted(dup)[0], "unique layer names", source=src)
        for fld in ("n_above", "n_below"):
            v = getattr(self, fld)
            if not (isinstance(v, (int, float)) and v >= 1.0 and v < float("inf")):
                raise ValidationError(fld, v, "[1, inf)", source=src)
        for alias, targets in self.map_aliases.items():
            for t in targets:
                self._resolve_target(t, f"{src}: maps.{alias}")

    # ------------------------------------------------------------------ helpers
    @property
    def layer_names(self) -> tuple[str, ...]:
        return tuple(l.name for l in self.layers)

    @property
    def total_thickness_mm(self) -> float:
        """Sum of the layer thicknesses [mm]."""
        return float(sum(l.thickness_mm for l in self.layers))

    def layer(self, name: str) -> Layer:
        for l in self.layers:
            if l.name == name:
                return l
        raise ValidationError("layer", name, "one of " + ", ".join(self.layer_names), source=self.source or self.name)

    def with_layer(self, name: str, **changes) -> "SkinModel":
        """A copy with the fields of layer ``name`` changed (validated)."""
        layers = tuple(l.replace(**changes) if l.name == name else l for l in self.layers)
        self.layer(name)
        return replace(self, layers=layers)

    def with_media(self, n_above: float | None = None, n_below: float | None = None) -> "SkinModel":
        """A copy with other media above (e.g. immersion fluid n ≈ 1.33–1.47 under a contact plate) and below."""
        return replace(
            self,
            n_above=self.n_above if n_above is None else n_above,
            n_below=self.n_below if n_below is None else n_below,
        )

    def map_names(self) -> list[str]:
        """Every name accepted in ``maps``: aliases, lesion maps, ``layer.field`` and ``lesion.field``."""
        names = list(self.map_aliases) + list(LESION_MAPS)
        names += [f"{l.name}.{f}" for l in self.layers for f in _MAP_FIELDS]
        if self.lesion is not None:
            names += [f"lesion.{f}" for f in _MAP_FIELDS if f != "thickness_mm"]
        return names

    def _resolve_target(self, target: str, where: str) -> tuple[str, str, float]:
        """``"layer.field"`` or ``"layer.field*factor"`` → (layer, field, factor)."""
        factor = 1.0
        if "*" in target:
            target, _, ftxt = target.partition("*")
            try:
                factor = float(ftxt)
            except ValueError:
                factor = float("nan")
            if not (factor > 0.0 and factor < float("inf")):
                raise ValidationError("map target factor", ftxt, "a positive number ('layer.field*2')", source=where)
        if "." not in target:
            raise ValidationError("map target", target, "'layer.field'", source=where)
        lname, fld = target.split(".", 1)
        if lname != "lesion" and lname not in self.layer_names:
            raise ValidationError("map target", target, "a layer of " + ", ".join(self.layer_names), source=where)
        if fld not in _MAP_FIELDS:
            raise ValidationError("map target", target, "a field of " + ", ".join(_MAP_FIELDS), source=where)
        return lname, fld, factor

    def map_targets(self, key: str) -> list[tuple[str, str, float]]:
        """The targets of map ``key``: ``(layer, field, factor)``; the field is set to ``factor × map value``.

        ``key`` is an alias of :attr:`map_aliases`, ``"lesion_melanin"`` or ``"layer.field"``; an alias target may
        carry a factor (``"basal_layer.melanin*2"``), so that one map sets a profile. An unknown name raises
        :class:`ValidationError` listing the allowed ones.
        """
        if key in self.map_aliases:
            return [self._resolve_target(t, _SRC) for t in self.map_aliases[key]]
        if key == "lesion_melanin":
            return [("lesion", "melanin", 1.0)]
        if "." in key:
            return [self._resolve_target(key, _SRC)]
        raise ValidationError(
            "maps",
            key,
            "one of " + ", ".join(list(self.map_aliases) + list(LESION_MAPS)) + ", or 'layer.field'",
            source=_SRC,
        )

    def resolve_map(self, key: str) -> list[tuple[str, str]]:
        """The ``(layer, field)`` targets of a map name (:meth:`map_targets` without the factors)."""
        return [(lname, fld) for lname, fld, _ in self.map_targets(key)]

    def with_map_value(self, key: str, value: float) -> "SkinModel":
        """A copy with the scalar map ``key`` folded into the layers (factors applied, validated)."""
        from dataclasses import replace as _replace

        model = self
        for lname, fld, factor in self.map_targets(key):
            v = float(value) * factor
            if lname == "lesion":
                if model.lesion is None:
                    raise ValidationError("maps", key, "a phantom with a lesion", source=_SRC)
                model = _replace(model, lesion=model.lesion.replace(**{fld: v}))
            else:
                model = model.with_layer(lname, **{fld: v})
        return model

    # ------------------------------------------------------------------ maps
    @staticmethod
    def maps_to_dict(maps, map_names=None) -> dict[str, Tensor]:
        """Normalise maps to a dict of ``(B, H, W)`` tensors: accepts that dict, ``(B, 1, H, W)`` values, or a
        ``(B, K, H, W)`` tensor with ``map_names`` (K names); None → ``{}``."""
        if maps is None:
            return {}
        if isinstance(maps, Mapping):
            out = {}
            for k, v in maps.items():
                v = torch.as_tensor(v)
                if v.dim() == 4:
                    if v.shape[1] != 1:
                        raise ShapeError(f"{_SRC}: maps['{k}'] must be (B, H, W) or (B, 1, H, W); got {tuple(v.shape)}")
                    v = v[:, 0]
                if v.dim() != 3:
                    raise ShapeError(f"{_SRC}: maps['{k}'] must be (B, H, W) or (B, 1, H, W); got {tuple(v.shape)}")
                out[k] = v
            shapes = {tuple(v.shape) for v in out.values()}
            if len(shapes) > 1:
                raise ShapeError(f"{_SRC}: all maps must share one (B, H, W) shape; got {sorted(shapes)}")
            return out
        maps = torch.as_tensor(maps)
        if maps.dim() != 4:
            raise ShapeError(
                f"{_SRC}: maps must be a (B, K, H, W) tensor (or a dict of (B, H, W)); got {tuple(maps.shape)}"
            )
        if map_names is None or len(map_names) != maps.shape[1]:
            raise ShapeError(
                f"{_SRC}: a (B, K, H, W) maps tensor needs map_names with K = {maps.shape[1]} names; "
                f"got {None if map_names is None else len(map_names)}"
            )
        return {k: maps[:, i] for i, k in enumerate(map_names)}

    # ------------------------------------------------------------------ optics
    def _layer_params(self, maps: dict[str, Tensor], dtype, device) -> tuple[list[dict], dict]:
        """Per-layer field values (floats or (*batch) tensors) after the per-pixel overrides."""
        params = [{f: getattr(l, f) for f in LAYER_FIELDS} for l in self.layers]
        for p, l in zip(params, self.layers):
            p["g"] = l.g
            p["scattering"] = l.scattering
        lesion = None
        if self.lesion is not None:
            lesion = {f: getattr(self.lesion, f) for f in LAYER_FIELDS}
            lesion["g"], lesion["scattering"] = self.lesion.g, self.lesion.scattering
        index = {l.name: i for i, l in enumerate(self.layers)}
        for key, value in maps.items():
            if key in LESION_MAPS and key != "lesion_melanin":
                continue
            value = value.to(dtype=dtype, device=device)
            for lname, fld, factor in self.map_targets(key):
                target = params[index[lname]] if lname != "lesion" else lesion
                if target is None:
                    raise ValidationError("maps", key, "a phantom with a lesion", source=_SRC)
                if fld in SCATTER_FIELDS and target["scattering"] is None:
                    raise ValidationError(
                        f"maps['{key}']", fld, "a layer with a scattering law", layer=lname, source=_SRC
                    )
                lo, hi, lo_inc, hi_inc, unit = LAYER_FIELDS.get(fld) or SCATTER_FIELDS[fld]
                _range_check(value, key, f"{lname}.{fld}", lo, hi, lo_inc, hi_inc, unit)
                if fld == "g" and isinstance(target["g"], AnisotropyLaw):
                    raise ValidationError(
                        f"maps['{key}']", "g map", "layers with a constant g", layer=lname, source=_SRC
                    )
                target[fld] = value if factor == 1.0 else value * factor
        for name, p in zip(self.layer_names + (("lesion",) if lesion else ()), params + ([lesion] if lesion else [])):
            total = sum(p[k] for k in VOLUME_FRACTIONS)
            if isinstance(total, Tensor):
                with torch.no_grad():
                    if bool((total > 1.0 + 1e-9).any()):
                        raise ValidationError(
                            "+".join(VOLUME_FRACTIONS),
                            float(total.max()),
                            "sum ≤ 1 (volume fractions)",
                            layer=name,
                            source=_SRC,
                        )
        return params, lesion

    @staticmethod
    def _coefficients(p: dict, wl: Tensor, basis, batch_ndim: int) -> tuple[Tensor, Tensor, Tensor]:
        """mua, mus, g of one layer: (*batch, L) tensors or (L,) when nothing is mapped."""

        def col(v):  # scalar or (*batch) → broadcastable against (L,)
            return v.unsqueeze(-1) if isinstance(v, Tensor) else v

        mua = torch.zeros_like(wl) + col(p["mua_per_mm"])
        for chrom in spectra.CHROMOPHORES.values():  # the registry is the one list of absorbers
            conc = p[chrom.field]
            if not _nonzero(conc):
                continue
            first = basis(chrom.spectra[0])
            if chrom.mix_field is not None:
                m = p[chrom.mix_field]
                if _nonzero(m - 1.0) if not isinstance(m, Tensor) else True:
                    m = col(m)
                    first = m * first + (1.0 - m) * basis(chrom.spectra[1])
            mua = mua + col(conc) * first
        g = p["g"].g(wl) if isinstance(p["g"], AnisotropyLaw) else torch.zeros_like(wl) + col(p["g"])
        if isinstance(p["g"], AnisotropyLaw):
            with torch.no_grad():
                if bool(((g <= -1) | (g >= 1)).any()):
                    raise ValidationError("g", float(g.abs().max()), "(-1, 1) at every wavelength", source=_SRC)
        if p["scattering"] is not None:
            law = p["scattering"]
            a, fr, b = (p.get(k, getattr(law, k)) for k in SCATTER_FIELDS)
            if any(isinstance(v, Tensor) for v in (a, fr, b)):
                musp = spectra.reduced_scattering(wl, col(a), col(fr), col(b))
            else:
                musp = law.musp(wl)
            mus = musp / (1.0 - g)
        else:
            mus = torch.zeros_like(wl) + col(p["mus_per_mm"])
        return mua, mus, g

    def optical_properties(
        self,
        wavelengths,
        maps=None,
        *,
        map_names: Sequence[str] | None = None,
        lesion_depth_mm=None,
        lesion_thickness_mm=None,
        extrapolate: bool = False,
        compact: bool = True,
    ) -> OpticalProperties:
        """Optical properties of the stack on a wavelength grid, optionally per pixel and with the lesion.

        Parameters
        ----------
        wavelengths : Tensor (L,)
            Wavelength grid [nm]. Its dtype/device set those of the result (float64 recommended for physics).
        maps : Tensor (B, K, H, W) or dict of (B, H, W) / (B, 1, H, W), optional
            Per-pixel overrides. Names (``map_names`` for a tensor, keys for a dict) are the phantom's aliases
            (e.g. ``epidermal_melanin``, ``blood``, ``so2``), ``"layer.field"`` (e.g. ``"dermis.baseline"``),
            ``"lesion.field"``, or the lesion geometry maps ``lesion_mask`` [0–1], ``lesion_depth_mm`` [mm],
            ``lesion_thickness_mm`` [mm], ``lesion_melanin`` [volume fraction]. Values are range-checked.
        lesion_depth_mm : float or Tensor, optional
            Lesion top depth below the skin surface [mm] (scalar, or ``(B, H, W)``). With a lesion map present and
            no depth, the lesion's ``default_depth_mm`` is used.
        lesion_thickness_mm : float or Tensor, optional
            Lesion thickness [mm]; defaults to the lesion's.
        extrapolate : bool
            Allow wavelengths outside the chromophore data ranges (end values held).
        compact : bool
            Without maps, drop slabs of zero thickness that the lesion insertion creates.

        Returns
        -------
        OpticalProperties
            Shapes ``(L, N)`` without maps, ``(B, H, W, L, N)`` with maps. Without a lesion, N is the number of
            layers. With a lesion the stack is ``[layers above the lesion] + [lesion] + [layers below]`` (2N + 1
            slabs, some of zero thickness; a lesion replaces the tissue it occupies and is cut at the stack bottom).
        """
        wl = torch.as_tensor(wavelengths)
        if not wl.is_floating_point():
            wl = wl.to(torch.get_default_dtype())
        if wl.dim() != 1 or wl.numel() == 0:
            raise ShapeError(f"{_SRC}: wavelengths must be a non-empty 1-D tensor [nm]; got shape {tuple(wl.shape)}")
        if bool(torch.isnan(wl).any()) or bool((wl <= 0).any()):
            raise ValidationError("wavelengths", float(wl.min()), "(0, inf) nm, no NaN", source=_SRC)
        dtype, device = wl.dtype, wl.device
        md = self.maps_to_dict(maps, map_names)
        batch_shape = next(iter(md.values())).shape if md else torch.Size()
        for k in md:
            if k not in LESION_MAPS:
                self.resolve_map(k)
        params, lesion_p = self._layer_params(md, dtype, device)

        cache: dict[str, Tensor] = {}

        def basis(name):
            if name not in cache:
                cache[name] = spectra.absorption(name, wl, extrapolate=extrapolate)
            return cache[name]

        coeffs = [self._coefficients(p, wl, basis, len(batch_shape)) for p in params]
        full = tuple(batch_shape) + (wl.shape[0],)

        def stack(i):
            return torch.stack([c[i].expand(full) for c in coeffs], dim=-1)

        mua, mus, g = stack(0), stack(1), stack(2)
        n = torch.stack(
            [
                torch.full(full, l.n, dtype=dtype, device=device)
                if not isinstance(p["n"], Tensor)
                else p["n"].to(dtype).unsqueeze(-1).expand(full)
                for l, p in zip(self.layers, params)
            ],
            -1,
        )
        thk = torch.stack(
            [torch.as_tensor(p["thickness_mm"], dtype=dtype, device=device).expand(batch_shape) for p in params], -1
        )  # (*batch, N)
        names = self.layer_names

        want_lesion = lesion_depth_mm is not None or any(
            k in md for k in ("lesion_mask", "lesion_depth_mm", "lesion_thickness_mm")
        )
        if want_lesion:
            if self.lesion is None:
                raise ValidationError(
                    "lesion_depth_mm",
                    lesion_depth_mm,
                    "a phantom with a [lesion] table",
                    source=self.source or self.name,
                )
            lmua, lmus, lg = self._coefficients(lesion_p, wl, basis, len(batch_shape))
            d = md.get(
                "lesion_depth_mm", lesion_depth_mm if lesion_depth_mm is not None else self.lesion.default_depth_mm
            )
            t = md.get(
                "lesion_thickness_mm",
                lesion_thickness_mm if lesion_thickness_mm is not None else self.lesion.thickness_mm,
            )
            d = torch.as_tensor(d, dtype=dtype, device=device)
            t = torch.as_tensor(t, dtype=dtype, device=device)
            mask = md.get("lesion_mask")
            mask = torch.ones((), dtype=dtype, device=device) if mask is None else mask.to(dtype=dtype, device=device)
            _range_check(mask, "lesion_mask", "lesion presence", 0.0, 1.0, True, True, "")
            _range_check(t, "lesion_thickness_mm", "lesion thickness", 0.0, float("inf"), True, False, "mm")
            total = thk.sum(-1)
            _range_check(
                d - total,
                "lesion_depth_mm",
                "lesion top depth − stack thickness",
                -float("inf"),
                0.0,
                False,
                False,
                "mm (the top must lie inside the stack)",
            )
            _range_check(d, "lesion_depth_mm", "lesion top depth", 0.0, float("inf"), True, False, "mm")
            d, t_eff, total = torch.broadcast_tensors(d.expand(batch_shape) if d.dim() == 0 else d, mask * t, total)
            t_eff = torch.minimum(d + t_eff, total) - d
            z_bot = torch.cumsum(thk, -1)
            z_top = z_bot - thk
            above = (torch.minimum(z_bot, d.unsqueeze(-1)) - z_top).clamp_min(0.0)
            below = (z_bot - torch.maximum(z_top, (d + t_eff).unsqueeze(-1))).clamp_min(0.0)
            thk = torch.cat([above, t_eff.unsqueeze(-1), below], -1)
            expand = lambda x: x.expand(full).unsqueeze(-1)  # noqa: E731
            mua = torch.cat([mua, expand(lmua), mua], -1)
            mus = torch.cat([mus, expand(lmus), mus], -1)
            g = torch.cat([g, expand(lg), g], -1)
            ln = torch.full(full + (1,), self.lesion.n, dtype=dtype, device=device)
            n = torch.cat([n, ln, n], -1)
            names = names + ("lesion",) + tuple(f"{x}:below_lesion" for x in names)
            if compact and not batch_shape:
                keep = [i for i in range(thk.shape[-1]) if float(thk[..., i]) > 0.0]
                mua, mus, g, n, thk = (x[..., keep] for x in (mua, mus, g, n, thk))
                names = tuple(names[i] for i in keep)
        thickness = thk.unsqueeze(-2).expand(full + (thk.shape[-1],))
        return OpticalProperties.from_tensors(
            mua,
            mus,
            g,
            n,
            thickness,
            self.n_above,
            self.n_below,
            wavelengths=wl,
            layer_names=names,
            source=self.source or self.name,
        )

    def lesion_properties(self, wavelengths, *, extrapolate: bool = False) -> OpticalProperties:
        """Optical properties ``(L, 1)`` of the lesion material alone (thickness = lesion thickness [mm])."""
        if self.lesion is None:
            raise ValidationError("lesion", None, "a phantom with a [lesion] table", source=self.source or self.name)
        probe = SkinModel(
            name=self.name + ":lesion",
            layers=(replace(self.lesion, name="lesion"),),
            n_above=self.n_above,
            n_below=self.n_below,
            source=self.source,
        )
        return probe.optical_properties(wavelengths, extrapolate=extrapolate)

    def table(self, wavelength_nm: float = 600.0, *, lesion: bool = True) -> list[dict]:
        """Per-layer optics at one wavelength: name, thickness [mm], mus, mua, mus' [1/mm], g, n."""
        wl = torch.tensor([float(wavelength_nm)], dtype=torch.float64)
        props = self.optical_properties(wl)
        rows = []
        for i, name in enumerate(props.layer_names):
            rows.append(
                dict(
                    layer=name,
                    thickness_mm=float(props.thickness[0, i]),
                    mus_per_mm=float(props.mus[0, i]),
                    mua_per_mm=float(props.mua[0, i]),
                    musp_per_mm=float(props.musp[0, i]),
                    g=float(props.g[0, i]),
                    n=float(props.n[0, i]),
                )
            )
        if lesion and self.lesion is not None:
            lp = self.lesion_properties(wl)
            rows.append(
                dict(
                    layer="lesion",
                    thickness_mm=self.lesion.thickness_mm,
                    mus_per_mm=float(lp.mus[0, 0]),
                    mua_per_mm=float(lp.mua[0, 0]),
                    musp_per_mm=float(lp.musp[0, 0]),
                    g=float(lp.g[0, 0]),
                    n=self.lesion.n,
                )
            )
        return rows


def _nonzero(v) -> bool:
    return isinstance(v, Tensor) or v != 0.0
