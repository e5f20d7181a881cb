"""The forward model the inversion differentiates: named parameters ``(N,)`` → spectra ``(N, L)`` → observations.

:class:`ForwardModel` wraps :meth:`SkinModel.optical_properties` (maps of shape ``(1, 1, N)`` carry a batch of N
parameter sets) and :func:`skinoptics.solvers.reflectance`, then an observation operator: the identity for
spectra, sampled bands for multispectral data, or a :class:`~skinoptics.imaging.Camera` for RGB.

Apparent reflectance (what is compared with the data)::

    R(λ) = Rd(λ) + w_spec · Rs(λ) + specular_offset

with Rd the solver's diffuse reflectance (specular excluded), Rs the specular reflectance the solver returns
(normal-incidence Fresnel for collimated light, hemispherical for diffuse light) and ``w_spec`` 0 (specular
excluded, e.g. cross-polarised dermoscopy with an ideal analyser), 1 (specular included, e.g. ISSA's SCI
spectra) or ``2ε/(1+ε)`` (cross-polarised with extinction ratio ε, as :func:`dermoscopy_reflectance`).
``specular_offset`` is an optional free, spectrally flat term.

Speed: the refractive indices do not depend on the free parameters, so the stack's ``n`` is computed once and
broadcast (stride 0) over the batch: the solvers then evaluate the Fresnel integrals once per distinct index pair
instead of once per sample.
"""

from __future__ import annotations

from typing import Callable, Mapping

import torch
from torch import Tensor

from ..errors import ValidationError
from ..solvers import DEFAULT_IMAGE_SOLVER, reflectance
from ..solvers.table import interpolate_dense
from ..spectra.wavelengths import check_wavelengths
from ..tissue import OpticalProperties, SkinModel
from .parameters import EXTRA_PARAMETERS, Bound, resolve_bounds

__all__ = ["ForwardModel", "specular_weight", "camera_observation"]

_SRC = "inversion"


def specular_weight(specular) -> float:
    """Weight of the solver's specular reflectance in the apparent reflectance.

    ``"excluded"`` → 0, ``"included"`` → 1, ``"polarised"`` → 2ε/(1+ε) with ε the film polariser's
    :data:`~skinoptics.imaging.camera.optics.DEFAULT_EXTINCTION_RATIO` (1e-3, as
    :class:`~skinoptics.imaging.Dermatoscope`; :func:`~skinoptics.imaging.camera.optics.specular_fraction`), or a
    float in [0, 1].
    """
    from ..imaging.camera.optics import specular_fraction

    table = {"excluded": 0.0, "none": 0.0, "included": 1.0, "polarised": specular_fraction(polarised=True)}
    if isinstance(specular, str):
        if specular not in table:
            raise ValidationError(
                "specular", specular, "'excluded', 'included', 'polarised' or a float in [0, 1]", source=_SRC
            )
        return table[specular]
    v = float(specular)
    if not (0.0 <= v <= 1.0):
        raise ValidationError("specular", v, "[0, 1]", source=_SRC)
    return v


def camera_observation(camera) -> Callable[[Tensor], Tensor]:
    """Observation operator of a camera: spectra ``(N, L)`` (on the camera grid) → image values ``(N, 3)``.

    The pixels are independent (no lens blur: a camera with ``blur_sigma_mm`` or ``psf`` is refused) and noise
    free; the values are the camera's response curve applied to the clipped white-balanced linear values, as
    :meth:`Camera.capture` computes them.
    """
    from ..imaging.camera import apply_response

    if getattr(camera, "blur_sigma_mm", None) is not None or getattr(camera, "psf", None) is not None:
        raise ValidationError(
            "camera", "lens blur", "a camera without blur_sigma_mm/psf (pixel-wise inversion)", source=_SRC
        )

    def observe(spec: Tensor) -> Tensor:
        n, L = spec.shape
        lin = camera.linear(spec.transpose(0, 1).reshape(1, L, 1, n))  # (1, 3, 1, N)
        img = apply_response(lin.clamp(0.0, 1.0), camera.response, camera.gamma)
        return img.reshape(3, n).transpose(0, 1)

    return observe


class ForwardModel:
    """Named parameters ``(N,)`` → apparent reflectance ``(N, L)`` → observation ``(N, C)``.

    Parameters
    ----------
    model : SkinModel
        The phantom; parameters not listed in ``free`` or ``fixed`` keep its values.
    wavelengths : Tensor (L,)
        Spectral grid [nm] of the reflectance (its dtype sets the computation's).
    free : sequence of str
        Free parameter names (:data:`skinoptics.inversion.PARAMETERS`, or ``"layer.field"`` with ``bounds``).
    fixed : dict, optional
        ``name → float or (N,) tensor``: other maps held at given values (e.g. a known ``lesion_depth_mm``).
    bounds : dict, optional
        Range overrides (:func:`resolve_bounds`).
    method, illumination : str
        Solver and illumination (:func:`skinoptics.solvers.reflectance`).
    specular : str or float
        Specular weight (:func:`specular_weight`).
    observe : callable, optional
        ``(N, L) → (N, C)`` observation operator; identity when None.
    """

    def __init__(
        self,
        model: SkinModel,
        wavelengths,
        free,
        *,
        fixed: Mapping | None = None,
        bounds=None,
        method: str = DEFAULT_IMAGE_SOLVER,
        illumination: str = "collimated",
        specular="excluded",
        observe: Callable[[Tensor], Tensor] | None = None,
    ):
        if isinstance(model, str):
            from ..tissue import load_phantom

            model = load_phantom(model)
        if not isinstance(model, SkinModel):
            raise ValidationError("model", type(model).__name__, "a SkinModel or a phantom name", source=_SRC)
        self.model = model
        floating = isinstance(wavelengths, Tensor) and wavelengths.is_floating_point()
        self.wavelengths = check_wavelengths(wavelengths, None if floating else torch.get_default_dtype(), source=_SRC)
        self.bounds: dict[str, Bound] = resolve_bounds(free, model, bounds)
        self.names = tuple(self.bounds)
        self.fixed = dict(fixed or {})
        known = set(model.map_names()) | set(EXTRA_PARAMETERS)
        for k in self.fixed:
            if k not in known:
                raise ValidationError("fixed", k, "a map name of the phantom", source=_SRC)
            if k in self.bounds:
                raise ValidationError("fixed", k, "a name that is not also free", source=_SRC)
        self.method, self.illumination = method, illumination
        self.specular = specular_weight(specular)
        self.observe = observe
        self.lesion = "lesion_depth_mm" in self.bounds or "lesion_depth_mm" in self.fixed
        # Reference stack at mid-range values: checks the wavelengths against the data ranges and gives the
        # (parameter-independent) refractive indices, broadcast over the batch later.
        probe = {k: b.forward(torch.zeros(1, dtype=self.wavelengths.dtype)) for k, b in self.bounds.items()}
        probe.update(
            {k: torch.as_tensor(v, dtype=self.wavelengths.dtype).reshape(-1)[:1] for k, v in self.fixed.items()}
        )
        props = self._props(probe, 1)
        self._n = None
        if not any(k.endswith(".n") for k in list(self.bounds) + list(self.fixed)):
            n_ref = props.n.reshape(props.n.shape[-2:])
            # constant over wavelength (the usual case): a stride-0 view, so the Fresnel integrals run once per
            # distinct index pair, not once per wavelength
            self._n = n_ref[:1].expand_as(n_ref) if bool((n_ref == n_ref[:1]).all()) else n_ref

    # --------------------------------------------------------------------------------------------- internals
    def _props(self, x: Mapping[str, Tensor], n: int) -> OpticalProperties:
        wl = self.wavelengths
        maps = {}
        for k, v in list(x.items()) + [(k, v) for k, v in self.fixed.items() if k not in x]:
            if k in EXTRA_PARAMETERS:
                continue
            v = torch.as_tensor(v, dtype=wl.dtype, device=wl.device)
            maps[k] = (v.expand(n) if v.dim() == 0 else v.reshape(n)).reshape(1, 1, n)
        if self.lesion:
            maps["lesion_mask"] = torch.ones(1, 1, n, dtype=wl.dtype, device=wl.device)
        props = self.model.optical_properties(wl, maps if maps else None)
        if not maps:  # nothing per sample in the tissue: broadcast the one stack over the batch
            shape = (1, 1, n) + tuple(props.mua.shape)
            props = OpticalProperties.from_tensors(
                props.mua.expand(shape),
                props.mus,
                props.g,
                props.n,
                props.thickness,
                props.n_above,
                props.n_below,
                validate=False,
            )
        mus = props.mus
        scale = x.get("scattering_scale", self.fixed.get("scattering_scale"))
        if scale is not None:
            scale = torch.as_tensor(scale, dtype=wl.dtype, device=wl.device)
            mus = mus * (scale.reshape(1, 1, n, 1, 1) if scale.dim() else scale)
        slope = x.get("scattering_slope", self.fixed.get("scattering_slope"))
        if slope is not None:
            # mus · (λ/500 nm)^(−Δb): a change Δb of the scattering power-law exponent (Jacques 2013, eq. 2 form)
            slope = torch.as_tensor(slope, dtype=wl.dtype, device=wl.device)
            lw = torch.log(wl / 500.0)
            fac = torch.exp(-(slope.reshape(1, 1, n, 1) if slope.dim() else slope) * lw)
            mus = mus * fac.unsqueeze(-1)
        nn = props.n if getattr(self, "_n", None) is None else self._n
        return OpticalProperties.from_tensors(
            props.mua,
            mus,
            props.g,
            nn,
            props.thickness,
            props.n_above,
            props.n_below,
            wavelengths=wl,
            layer_names=props.layer_names,
            validate=False,
        )

    # --------------------------------------------------------------------------------------------- public
    def spectra(self, x: Mapping[str, Tensor]) -> Tensor:
        """Apparent reflectance ``(N, L)`` [dimensionless] for parameter values ``x[name]`` of shape ``(N,)``."""
        n = next(iter(x.values())).shape[0]
        props = self._props(x, n)
        res = reflectance(props, self.method, self.illumination)
        R = res.diffuse
        if self.specular:
            R = R + self.specular * res.specular
        off = x.get("specular_offset", self.fixed.get("specular_offset"))
        if off is not None:
            off = torch.as_tensor(off, dtype=R.dtype, device=R.device)
            R = R + (off.reshape(1, 1, n, 1) if off.dim() else off)
        return R.reshape(n, -1)

    def __call__(self, x: Mapping[str, Tensor]) -> Tensor:
        """Observation ``(N, C)`` for parameter values ``x[name]`` ``(N,)``."""
        spec = self.spectra(x)
        return spec if self.observe is None else self.observe(spec)

    def from_u(self, u: Tensor) -> dict[str, Tensor]:
        """Unconstrained ``(N, P)`` → ``{name: (N,)}``."""
        return {k: b.forward(u[:, i]) for i, (k, b) in enumerate(self.bounds.items())}

    def to_u(self, x: Mapping[str, Tensor]) -> Tensor:
        """``{name: (N,)}`` → unconstrained ``(N, P)``."""
        return torch.stack(
            [b.inverse(torch.as_tensor(x[k], dtype=self.wavelengths.dtype)) for k, b in self.bounds.items()], -1
        )

    def slice_fixed(self, index: Tensor) -> "ForwardModel":
        """A shallow copy whose per-sample ``fixed`` tensors are restricted to ``index`` (for chunking)."""
        out = object.__new__(ForwardModel)
        out.__dict__.update(self.__dict__)
        out.fixed = {k: (v[index] if isinstance(v, Tensor) and v.dim() > 0 else v) for k, v in self.fixed.items()}
        return out


class TableForward:
    """A tabulated twin of a :class:`ForwardModel` for fast fits of many samples (``forward="table"``).

    The exact model is evaluated once on a regular grid of ``levels`` points per free parameter in the unit
    variable ``s = σ(u)`` (endpoints included, so the table spans the whole documented range), and observations and
    spectra are then **multilinear interpolations** of that table: differentiable, and a few microseconds per
    sample instead of a layered solve. The interpolation error is second order in the grid step; it is reported by
    :meth:`max_error` on random points and must be small against the data noise for the fit to be faithful (the
    throughput study measures it). Only for P ≤ 4 free parameters and no per-sample ``fixed`` maps.

    Parameters
    ----------
    fm : ForwardModel
        The exact model.
    levels : int
        Grid points per parameter (table size ``levels**P``).
    chunk : int
        Samples per exact evaluation while building the table.
    """

    def __init__(self, fm: ForwardModel, levels: int = 64, chunk: int = 8192):
        P = len(fm.names)
        if P > 4:
            raise ValidationError("forward", "table", "at most 4 free parameters", source=_SRC)
        if any(isinstance(v, Tensor) and v.dim() > 0 for v in fm.fixed.values()):
            raise ValidationError("forward", "table", "no per-sample fixed maps", source=_SRC)
        if int(levels) != levels or levels < 2:
            raise ValidationError("table_levels", levels, "an integer ≥ 2", source=_SRC)
        self.exact = fm
        self.names, self.bounds, self.fixed = fm.names, fm.bounds, {}
        self.method, self.illumination, self.specular = fm.method, fm.illumination, fm.specular
        self.wavelengths, self.observe = fm.wavelengths, fm.observe
        self.levels = int(levels)
        dt = fm.wavelengths.dtype
        s = torch.linspace(0.0, 1.0, self.levels, dtype=dt)
        s = s.clamp(1e-7, 1 - 1e-7)
        grid = torch.cartesian_prod(*([s] * P)).reshape(-1, P)
        with torch.no_grad():
            specs = []
            for i in range(0, grid.shape[0], chunk):
                g = grid[i : i + chunk]
                specs.append(fm.spectra({k: b.from_unit(g[:, j]) for j, (k, b) in enumerate(self.bounds.items())}))
            spec = torch.cat(specs)
            obs = (
                spec
                if fm.observe is None
                else torch.cat([fm.observe(spec[i : i + chunk]) for i in range(0, spec.shape[0], chunk)])
            )
        shape = (self.levels,) * P
        self._spec = spec.reshape(*shape, -1)
        self._obs = obs.reshape(*shape, -1)

    def _interp(self, table: Tensor, x) -> Tensor:
        s = torch.stack([b.to_unit(x[name]) for name, b in self.bounds.items()], -1)
        nodes = [torch.linspace(0.0, 1.0, self.levels, dtype=s.dtype, device=s.device)] * len(self.names)
        return interpolate_dense(table, s, nodes)

    def spectra(self, x) -> Tensor:
        """Interpolated apparent reflectance ``(N, L)``."""
        return self._interp(self._spec, x)

    def __call__(self, x) -> Tensor:
        """Interpolated observation ``(N, C)``."""
        return self._interp(self._obs, x)

    def max_error(self, n: int = 256, seed: int = 0) -> float:
        """Largest |table − exact| observation over ``n`` random parameter sets (uniform in s)."""
        g = torch.Generator().manual_seed(seed)
        s = torch.rand(n, len(self.names), generator=g, dtype=self.wavelengths.dtype).clamp(1e-6, 1 - 1e-6)
        x = {k: b.from_unit(s[:, j]) for j, (k, b) in enumerate(self.bounds.items())}
        with torch.no_grad():
            return float((self(x) - self.exact(x)).abs().max())

    from_u = ForwardModel.from_u
    to_u = ForwardModel.to_u

    def slice_fixed(self, index) -> "TableForward":
        return self
