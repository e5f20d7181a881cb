"""Free parameters of the inversion: names, physiological ranges and the smooth bounded reparameterisation.

Every free parameter ``x`` is optimised through an unconstrained variable ``u`` and a sigmoid ``s = σ(u)``:

* ``scale="linear"``: ``x = lo + (hi − lo)·s``;
* ``scale="log"``: ``x = exp(log lo + (log hi − log lo)·s)`` (for concentrations that span decades).

``x`` therefore stays strictly inside ``(lo, hi)`` without clamping, and the gradient is smooth everywhere. The
optimiser keeps ``u`` in ``[−U_MAX, U_MAX]`` so that a parameter pushed against a bound can still come back.

Ranges (:data:`PARAMETERS`)
---------------------------
The ranges are the box the fit searches. They are chosen to contain the physiological values quoted in the
literature with margin, *for this phantom's layer structure* (the VCT-Derma Model 2 blood sits in two thin blood
nets, so its volume fractions are those of a blood net, not of the whole dermis):

================================  =====================  ======  ==============================================
name                              range                  scale   literature
================================  =====================  ======  ==============================================
``epidermal_melanin``             [1e-4, 0.5]            log     melanosome volume fraction in the epidermis:
                                                                 1.3–6.3 % light, 11–16 % moderately pigmented,
                                                                 18–43 % darkly pigmented skin (Jacques 1998)
``eumelanin_ratio``               [0, 1]                 linear  eumelanin share of melanin
``blood``                         [1e-4, 0.3]            log     blood volume fraction of the blood nets; dermal
                                                                 averages 0.2–7 % (Jacques 2013, Meglinski 2002
                                                                 give up to ≈ 20–30 % in the plexus layers)
``so2``                           [0, 1]                 linear  oxygen saturation; 0.4–0.9 in skin capillary
                                                                 blood (venous ≈ 0.7, arterial ≈ 0.97)
``carotene``                      [1e-6, 0.05]           log     β-carotene [g/L] in the epidermis
``epidermal_thickness_mm``        [0.02, 0.2]            linear  living epidermis [mm] (≈ 0.05–0.15 mm)
``lesion_depth_mm``               [0, 0.3]               linear  lesion top depth [mm] (VCT-Derma sweep
                                                                 0.0258–0.2858 mm)
``scattering_scale``              [0.3, 3]               log     factor on μs of every layer (inversion-level)
``scattering_slope``              [−1.5, 1.5]            linear  Δb: μs × (λ/500 nm)^(−Δb) on every layer
                                                                 (skin b ≈ 0.5–2, Jacques 2013)
``specular_offset``               [0, 0.15]              linear  additive spectrally flat reflectance
                                                                 (unmodelled specular / calibration offset)
================================  =====================  ======  ==============================================

The physiological phantoms (``models/skin-physiological.toml`` and the calibrated ``skin-*``/``fitzpatrick-*``
that extend it) keep the names above with their own meaning — ``epidermal_melanin`` the suprabasal melanosome
fraction (the basal layer carries 2×), ``blood`` the upper-plexus blood fraction (the other dermal layers carry
fixed shares, Meglinski & Matcher 2002) — and add ``epidermal_scattering``, ``dermal_scattering`` (a' = mus'(500
nm) [1/mm]), ``dermal_b_mie``, ``dermal_f_ray``, ``epidermal_b_mie`` and ``baseline``. Their cited ranges come from
:func:`registry_bound` (``fitting/issa_calibration.py`` passes them as ``bounds``):

================================  =====================  ======  ==============================================
``epidermal_melanin``             [0.005, 0.215]         log     melanin range 0.5–43 % (Jacques 1998), ÷2 for
                                                                 the basal layer's 2×
``eumelanin_ratio``               [0.5, 1]               linear  Thody 1991; Del Bino 2015
``blood``                         [0.015, 0.3]           log     upper plexus ≤ 30 % (M&M 2002); papillary share
                                                                 0.133× inside 0.2–4 %
``so2``                           [0.4, 0.98]            linear  venous–arterial
``carotene``                      [1e-5, 2e-3]           log     g/L (Donner & Jensen 2006; BioSpec)
``epidermal_scattering``          [3, 10]                log     a' [1/mm] (Salomatina 2006; Jacques 2013)
``dermal_scattering``             [2, 7]                 log     a' [1/mm] (Salomatina 2006; Jacques 2013;
                                                                 Bashkatov 2005)
``dermal_b_mie``                  [0.2, 2]               linear  Bashkatov 2005 (0.22) – Jacques 2013
================================  =====================  ======  ==============================================

Any other map of the phantom (an alias of its ``[maps]`` table or ``"layer.field"``) may be freed too: a chromophore
concentration, mixing fraction or scattering-law field takes its cited range from the registries
(:func:`registry_bound`); other fields need explicit ``bounds={name: (lo, hi)}``.

References
----------
- S. L. Jacques, "Skin optics", Oregon Medical Laser Center News, Jan 1998.
- S. L. Jacques, "Optical properties of biological tissues: a review", Phys. Med. Biol. 58:R37 (2013).
- I. V. Meglinski & S. J. Matcher, Physiol. Meas. 23:741 (2002) (blood content of the skin layers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import ValidationError

__all__ = ["Bound", "PARAMETERS", "EXTRA_PARAMETERS", "resolve_bounds", "registry_bound", "U_MAX"]

#: The unconstrained variable is kept in [−U_MAX, U_MAX] (σ(±12) = 6e-6 from the bound).
U_MAX = 12.0


@dataclass(frozen=True)
class Bound:
    """A bounded parameter: ``x = T(σ(u))`` strictly inside ``(lo, hi)``.

    Attributes
    ----------
    lo, hi : float
        Range (in the parameter's unit); ``lo > 0`` for ``scale="log"``.
    scale : {"linear", "log"}
        Reparameterisation (module docstring).
    unit : str
        Unit / meaning, for tables.
    """

    lo: float
    hi: float
    scale: str = "linear"
    unit: str = ""

    def __post_init__(self):
        if self.scale not in ("linear", "log"):
            raise ValidationError("scale", self.scale, "'linear' or 'log'", source="inversion.Bound")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo < self.hi):
            raise ValidationError("bounds", (self.lo, self.hi), "finite lo < hi", source="inversion.Bound")
        if self.scale == "log" and self.lo <= 0:
            raise ValidationError(
                "bounds", (self.lo, self.hi), "lo > 0 for a log-scaled parameter", source="inversion.Bound"
            )

    # u → s → x ------------------------------------------------------------------------------------------
    def from_unit(self, s: Tensor) -> Tensor:
        """``s ∈ (0, 1)`` → parameter value."""
        if self.scale == "linear":
            return self.lo + (self.hi - self.lo) * s
        return torch.exp(math.log(self.lo) + (math.log(self.hi) - math.log(self.lo)) * s)

    def to_unit(self, x: Tensor) -> Tensor:
        """Parameter value → ``s`` (inverse of :meth:`from_unit`)."""
        if self.scale == "linear":
            return (x - self.lo) / (self.hi - self.lo)
        return (torch.log(x) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))

    def forward(self, u: Tensor) -> Tensor:
        """Unconstrained ``u`` → parameter value."""
        return self.from_unit(torch.sigmoid(u))

    def inverse(self, x: Tensor) -> Tensor:
        """Parameter value (inside the bounds) → ``u``, clipped to ±U_MAX."""
        s = self.to_unit(x).clamp(1e-6, 1 - 1e-6)
        return torch.logit(s).clamp(-U_MAX, U_MAX)

    def derivative(self, u: Tensor) -> Tensor:
        """``dx/du`` at ``u``."""
        s = torch.sigmoid(u)
        ds = s * (1 - s)
        if self.scale == "linear":
            return (self.hi - self.lo) * ds
        return self.from_unit(s) * (math.log(self.hi) - math.log(self.lo)) * ds

    def relative_std(self, x: Tensor, std: Tensor) -> Tensor:
        """A scale-free uncertainty: ``std/x`` for log parameters, ``std/(hi − lo)`` for linear ones."""
        return std / x if self.scale == "log" else std / (self.hi - self.lo)


#: Documented ranges of the named parameters (module docstring).
PARAMETERS: dict[str, Bound] = {
    "epidermal_melanin": Bound(1e-4, 0.5, "log", "melanosome volume fraction"),
    "eumelanin_ratio": Bound(0.0, 1.0, "linear", "eumelanin share"),
    "blood": Bound(1e-4, 0.3, "log", "blood volume fraction"),
    "so2": Bound(0.0, 1.0, "linear", "oxygen saturation"),
    "carotene": Bound(1e-6, 0.05, "log", "g/L"),
    "epidermal_thickness_mm": Bound(0.02, 0.2, "linear", "mm"),
    "lesion_depth_mm": Bound(0.0, 0.3, "linear", "mm"),
    "scattering_scale": Bound(0.3, 3.0, "log", "factor on mus"),
    "specular_offset": Bound(0.0, 0.15, "linear", "reflectance"),
    "scattering_slope": Bound(-1.5, 1.5, "linear", "change of the scattering power-law exponent"),
}
#: Parameters that are not tissue maps (handled by the inversion's forward model itself).
EXTRA_PARAMETERS = ("scattering_scale", "scattering_slope", "specular_offset")


def registry_bound(model, name: str) -> Bound | None:
    """Default range of a map that the phantom defines (an alias or ``"layer.field"``), from the cited registries.

    The first target's field decides: a chromophore concentration takes its ``physiological`` range from
    :data:`skinoptics.spectra.CHROMOPHORES` (log scale when it spans more than a decade), a mixing fraction its
    ``mix_range``, a scattering-law field the :data:`skinoptics.spectra.SCATTERING_RANGES` of its layer's group
    (``epidermis`` or dermis). ``None`` when nothing applies (thickness, n, g: give explicit bounds).
    """
    from ..spectra import CHROMOPHORES, SCATTERING_RANGES

    try:
        targets = model.map_targets(name)
    except ValidationError:
        return None
    lo, hi, scale, unit = -math.inf, math.inf, "linear", ""
    for lname, fld, factor in targets:  # the range that keeps every target inside its own
        rng = None
        for c in CHROMOPHORES.values():
            if fld == c.field:
                rng, unit = c.physiological, c.unit
                scale = "log" if c.physiological[0] > 0 and c.physiological[1] / c.physiological[0] > 10 else scale
            elif fld == c.mix_field:
                rng, unit = c.mix_range, c.mix_unit
        if rng is None and lname != "lesion" and fld in ("a_prime_per_mm", "f_ray", "b_mie"):
            group = "epidermis" if model.layer(lname).group == "epidermis" else "dermis"
            rng, unit = SCATTERING_RANGES[group][fld], fld
            scale = "log" if fld == "a_prime_per_mm" else scale
        if rng is None:
            return None
        lo, hi = max(lo, rng[0] / factor), min(hi, rng[1] / factor)
    if not lo < hi:
        return None
    return Bound(lo, hi, scale if lo > 0 else "linear", unit)


def resolve_bounds(free, model, bounds=None) -> dict[str, Bound]:
    """Bounds of the free parameters, validated against the phantom's map names.

    Parameters
    ----------
    free : sequence of str
        Free parameter names (see :data:`PARAMETERS`, or any ``"layer.field"`` of the phantom with ``bounds``).
    model : SkinModel
        The phantom.
    bounds : dict, optional
        ``name → (lo, hi)`` or ``(lo, hi, scale)`` or :class:`Bound`, overriding :data:`PARAMETERS`.

    Raises
    ------
    ValidationError
        Unknown or duplicate names, a name without a range, a lesion parameter on a phantom without a lesion.
    """
    free = tuple(free)
    if not free:
        raise ValidationError("free", free, "at least one parameter name", source="inversion")
    if len(set(free)) != len(free):
        raise ValidationError("free", free, "distinct names", source="inversion")
    bounds = dict(bounds or {})
    unknown = set(bounds) - set(free)
    if unknown:
        raise ValidationError("bounds", sorted(unknown)[0], "a name listed in free", source="inversion")
    known = set(model.map_names()) | set(EXTRA_PARAMETERS)
    out = {}
    for name in free:
        if not isinstance(name, str) or name not in known:
            raise ValidationError(
                "free",
                name,
                "one of "
                + ", ".join(sorted(set(PARAMETERS) & known))
                + ", or a 'layer.field' map of the phantom (with bounds)",
                source="inversion",
            )
        if name.startswith("lesion") and model.lesion is None and name not in model.map_aliases:
            raise ValidationError("free", name, "a phantom with a lesion", source="inversion")
        b = bounds.get(name) or PARAMETERS.get(name) or registry_bound(model, name)
        if b is None:
            raise ValidationError(
                "bounds", name, "an explicit (lo, hi) range for a 'layer.field' parameter", source="inversion"
            )
        if not isinstance(b, Bound):
            b = Bound(float(b[0]), float(b[1]), *(b[2:3] or ("linear",)))
        out[name] = b
    return out
