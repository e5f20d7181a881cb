"""Dermoscopy optics in front of the camera: contact plate, cross-polariser, apparent reflectance.

References
----------
.. [Hecht] E. Hecht, Optics, §8 (Malus's law, extinction ratio of polarisers) and §4.6 (Fresnel equations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ...errors import ShapeError, ValidationError
from ...fresnel import normal_incidence
from .checks import check_image, finite_range

__all__ = [
    "ContactPlate",
    "dermoscopy_reflectance",
    "analyser_factors",
    "specular_fraction",
    "DEFAULT_EXTINCTION_RATIO",
]

#: Extinction ratio ε of a common film polariser (crossed-analyser transmittance of polarised light).
DEFAULT_EXTINCTION_RATIO = 1e-3


def analyser_factors(polarised: bool = True, extinction_ratio: float = DEFAULT_EXTINCTION_RATIO):
    """Analyser transmittances ``(a_d, a_s)`` of depolarised (diffuse) and polarised (specular) light.

    Cross-polarised: ``a_d = (1 + ε)/2`` (half of the depolarised light, plus the leak ε of the other half) and
    ``a_s = ε`` (Malus's law for crossed polarisers, [Hecht]_); non-polarised: ``(1, 1)``.
    ``extinction_ratio`` ε must lie in [0, 1].
    """
    if not (0.0 <= float(extinction_ratio) <= 1.0):
        raise ValidationError("extinction_ratio", extinction_ratio, "[0, 1]", source="dermoscopy_reflectance")
    eps = float(extinction_ratio)
    return ((1.0 + eps) / 2.0, eps) if polarised else (1.0, 1.0)


def specular_fraction(polarised: bool = True, extinction_ratio: float = DEFAULT_EXTINCTION_RATIO) -> float:
    """Weight ``a_s / a_d`` of the skin's specular reflectance relative to the diffuse one without a contact plate:
    ``2ε/(1+ε)`` cross-polarised, 1 non-polarised (see :func:`dermoscopy_reflectance`)."""
    a_d, a_s = analyser_factors(polarised, extinction_ratio)
    return a_s / a_d


#: Contact dermatoscope plates are glass a millimetre or two thick; the immersion film under the pressed plate is
#: some tens of µm (oil, gel, alcohol). Defaults: 1.5 mm glass, 50 µm fluid — assumed typical values, not taken from
#: a manufacturer's data sheet. In the 1-D solve the thicknesses only set the glass absorption (and make a film of
#: 0 mm a no-op); the plate's sideways transport, which grows with thickness, is not modelled.
DEFAULT_PLATE_MM = 1.5
DEFAULT_FLUID_MM = 0.05
#: Internal absorption of optical crown glass [1/mm]: N-BK7's internal transmittance is about 0.998 over 10 mm at
#: 400-700 nm (SCHOTT N-BK7 data sheet), μa = −ln(0.998)/10 ≈ 2e-4 /mm. Besides being real, it keeps the directions
#: that are totally reflected at *both* plate faces (s = n sin θ between the fluid's index and the glass's, which no
#: light from the skin can reach) from making the adding solvers' (I − R R) singular.
DEFAULT_PLATE_MUA = 2e-4


@dataclass(frozen=True)
class ContactPlate:
    """A glass contact plate with an immersion fluid film between plate and skin (contact dermoscopy).

    Physics. The plate and the film are clear layers with parallel faces and air above. Snell invariance
    (s = n sin θ is conserved across parallel interfaces) means only light with s < 1 can leave into the air: the
    plate does *not* widen the skin's escape cone the way a semi-infinite immersion medium would. Light leaving the
    skin into the fluid outside the air cone is totally reflected at the glass/air face and sent back into the skin.
    So the plate is given to the solver as two clear layers (:meth:`cover`: glass, fluid; μs = 0, μa the glass's
    :data:`DEFAULT_PLATE_MUA` / 0) on top of the skin, with air above, and the solver's own interface algebra
    handles the refraction, the total internal reflection and the multiple reflections in 1-D. The lateral offset
    of the trapped light (about 2 × thickness × tan θ per round trip) is not modelled (1-D).

    Solver support (measured on VCT-Derma Model 2 under 0.17 mm glass 1.52 + 50 µm oil 1.47, MC: 1.045-1.05 × the
    skin in air, white-normalised): ``adding-table`` (per-cell Fresnel with TIR, s² cells) 1.045-1.046;
    ``km`` / ``km-calibrated`` (Lambertian two-flux interfaces; a Lambertian flux in a clear layer stays Lambertian,
    so the trapped light is returned as diffuse flux, which is what the skin makes of it anyway) 1.030-1.037.
    ``adding-doubling`` (float64, one wavelength per call) 1.047. In float32 the adding-doubling solve of the
    plate's nearly lossless trapped directions is singular (a torch LinAlgError; use float64 with that reference).
    The MC's 1-D plate/air ratio lies between the two families, so the KM closed form needs no separate branch: the
    same clear layers go to every solver.

    Attributes
    ----------
    plate_index : float
        Refractive index of the plate (BK7 about 1.52), in [1, 3].
    fluid_index : float
        Refractive index of the immersion fluid (water/ultrasound gel about 1.33, 70 % ethanol about 1.36,
        immersion oil about 1.47-1.52), in [1, 3]. The skin's own surface (specular and diffuse) meets this index.
    plate_mm : float
        Plate thickness [mm], in (0, 20] (default :data:`DEFAULT_PLATE_MM`).
    fluid_mm : float
        Immersion film thickness [mm], in [0, 5] (default :data:`DEFAULT_FLUID_MM`).
    plate_mua : float
        Absorption coefficient of the glass [1/mm], in (0, 1] (default :data:`DEFAULT_PLATE_MUA`).
    """

    plate_index: float = 1.52
    fluid_index: float = 1.33
    plate_mm: float = DEFAULT_PLATE_MM
    fluid_mm: float = DEFAULT_FLUID_MM
    plate_mua: float = DEFAULT_PLATE_MUA

    def __post_init__(self):
        ranges = {
            "plate_index": (1.0, 3.0, "[1, 3]", False),
            "fluid_index": (1.0, 3.0, "[1, 3]", False),
            "plate_mm": (0.0, 20.0, "(0, 20] mm", True),
            "fluid_mm": (0.0, 5.0, "[0, 5] mm", False),
            "plate_mua": (0.0, 1.0, "(0, 1] 1/mm", True),
        }
        for f, (lo, hi, text, open_lo) in ranges.items():
            v = getattr(self, f)
            ok = isinstance(v, (int, float)) and math.isfinite(v) and (v > lo if open_lo else v >= lo) and v <= hi
            if not ok:
                raise ValidationError(f, v, text, source="ContactPlate")

    def reflectance_transmittance(self) -> tuple[float, float]:
        """Normal-incidence reflectance and transmittance of the plate (air/glass and glass/fluid interfaces,
        glass absorption neglected here, incoherent multiple reflections):
        ``R_p = r1 + (1-r1)² r2 / (1 - r1 r2)``, ``T_p = (1-r1)(1-r2) / (1 - r1 r2)``."""
        r1 = float(
            normal_incidence(
                torch.tensor(1.0, dtype=torch.float64), torch.tensor(self.plate_index, dtype=torch.float64)
            )
        )
        r2 = float(
            normal_incidence(
                torch.tensor(self.plate_index, dtype=torch.float64), torch.tensor(self.fluid_index, dtype=torch.float64)
            )
        )
        den = 1.0 - r1 * r2
        return r1 + (1.0 - r1) ** 2 * r2 / den, (1.0 - r1) * (1.0 - r2) / den

    def cover(self, props):
        """The stack the solver sees: glass and fluid as clear layers on top of ``props``, air above.

        Parameters
        ----------
        props : OpticalProperties
            ``(*batch, L, N)`` skin optics (their ``n_above`` is ignored: the fluid is above the skin).

        Returns
        -------
        OpticalProperties
            ``(*batch, L, N + 2)``: glass (μa = ``plate_mua``, μs = 0, g = 0, ``plate_index``, ``plate_mm``), fluid
            (μa = μs = 0, ``fluid_index``, ``fluid_mm``; a zero-thickness film is a no-op), then the skin;
            ``n_above`` 1 (air), ``n_below`` unchanged.
        """
        from ...tissue import OpticalProperties

        z = props.mua.new_zeros(*props.mua.shape[:-1], 2)
        one = torch.ones_like(z[..., :1])
        top = {
            "mua": torch.cat([one * self.plate_mua, z[..., 1:]], dim=-1),
            "mus": z,
            "g": z,
            "n": torch.cat([one * self.plate_index, one * self.fluid_index], dim=-1),
            "thickness": torch.cat([one * self.plate_mm, one * self.fluid_mm], dim=-1),
        }
        return OpticalProperties.from_tensors(
            *(torch.cat([top[k], getattr(props, k).expand_as(props.mua)], dim=-1) for k in top),
            1.0,
            props.n_below,
            wavelengths=props.wavelengths,
            layer_names=("plate", "immersion_fluid", *props.layer_names) if props.layer_names else None,
            source="ContactPlate.cover",
        )


def dermoscopy_reflectance(
    diffuse: torch.Tensor,
    specular,
    *,
    polarised: bool = True,
    extinction_ratio: float = DEFAULT_EXTINCTION_RATIO,
    contact_plate: ContactPlate | None = None,
) -> torch.Tensor:
    """Apparent reflectance seen by the camera in polarised or non-polarised dermoscopy.

    Combines the diffuse reflectance ``Rd`` (the solver's, specular excluded) and the specular reflectance ``Rs``
    of the skin surface (given by the caller, e.g. the Fresnel reflection at normal incidence) into the reflectance
    that the camera sees, *relative to a perfect white (depolarising, Lambertian) diffuser seen through the same
    optics*, so that the camera's white balance maps that diffuser to white.

    Model (normal incidence, incoherent):

    * Non-polarised: everything reaches the camera, analyser factors ``a_d = a_s = 1``.
    * Cross-polarised (``polarised=True``): source polariser and crossed analyser. The diffuse light is assumed fully
      depolarised, so the analyser passes ``a_d = (1 + ε)/2`` of it; specular light keeps its polarisation and passes
      ``a_s = ε`` (the analyser's extinction ratio, Malus's law for crossed polarisers).
    * Contact plate: the plate and its fluid film are part of the solver's stack (:meth:`ContactPlate.cover`), so
      ``Rd`` and ``Rs`` here are those of the whole stack air | glass | fluid | skin: ``Rs`` (the collimated,
      never-scattered reflections: the plate's faces and the skin surface under the fluid) keeps its polarisation,
      ``Rd`` is depolarised. The plate is therefore *not* added again here; only the white reference changes: a
      lossless white diffuser under the same plate returns the plate's normal-incidence reflection ``R_p``
      (specular) and all the light the plate lets in, ``1 − R_p`` (diffuse)::

          observed = (a_d Rd + a_s Rs) / (a_d (1 − R_p) + a_s R_p)

      Without a plate ``R_p = 0`` and the result is ``Rd + (a_s / a_d) Rs``: ``Rd + Rs`` non-polarised,
      ``Rd + 2ε/(1+ε) Rs`` cross-polarised.

    Parameters
    ----------
    diffuse : torch.Tensor
        ``(B, L, H, W)`` diffuse reflectance Rd (specular excluded), in [0, 1].
    specular : torch.Tensor or float
        Specular reflectance Rs of the skin surface: ``(B, L, H, W)``, ``(L,)`` or a scalar, in [0, 1].
    polarised : bool
        Cross-polarised (specular suppressed) if True, non-polarised otherwise.
    extinction_ratio : float
        ``ε`` in [0, 1]: transmittance of the crossed analyser for polarised light (1e-3 for a common film
        polariser; 0 is ideal).
    contact_plate : ContactPlate, optional
        Contact plate and immersion fluid (already in the stack that gave ``diffuse`` and ``specular``; only the
        white reference uses it); None for non-contact dermoscopy.

    Returns
    -------
    torch.Tensor
        ``(B, L, H, W)`` apparent reflectance (1 for the white diffuser).
    """
    check_image(diffuse, "diffuse")
    if not isinstance(specular, torch.Tensor):
        specular = torch.tensor(float(specular), dtype=diffuse.dtype, device=diffuse.device)
    if specular.ndim == 1:
        if specular.shape[0] != diffuse.shape[1]:
            raise ShapeError(f"specular (L,) must have L={diffuse.shape[1]}, got {tuple(specular.shape)}")
        specular = specular[None, :, None, None]
    elif specular.ndim not in (0, 4):
        raise ShapeError(f"specular must be a scalar, (L,) or (B, L, H, W), got {tuple(specular.shape)}")
    for name, t in (("diffuse", diffuse), ("specular", specular)):
        lo, hi = finite_range(t)
        if not (0.0 <= lo and hi <= 1.0):  # also false for NaN
            raise ValidationError(
                name, f"range [{lo:.4g}, {hi:.4g}]", "finite values in [0, 1]", source="dermoscopy_reflectance"
            )
    a_d, a_s = analyser_factors(polarised, extinction_ratio)
    rd, rs = torch.broadcast_tensors(diffuse, specular.to(diffuse))
    if contact_plate is None:
        return rd + (a_s / a_d) * rs
    r_p, _ = contact_plate.reflectance_transmittance()
    return (a_d * rd + a_s * rs) / (a_d * (1.0 - r_p) + a_s * r_p)
