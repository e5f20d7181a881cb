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


@dataclass(frozen=True)
class ContactPlate:
    """A glass contact plate with an immersion fluid between plate and skin (contact dermoscopy).

    Attributes
    ----------
    plate_index : float
        Refractive index of the plate (BK7 about 1.52).
    fluid_index : float
        Refractive index of the immersion fluid (water/ultrasound gel about 1.33, 70 % ethanol about 1.36,
        immersion oil about 1.47-1.52). The caller must compute the skin's specular reflection and the diffuse
        reflectance with this index above the skin.
    """

    plate_index: float = 1.52
    fluid_index: float = 1.33

    def __post_init__(self):
        for f in ("plate_index", "fluid_index"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 1.0):
                raise ValidationError(f, v, "[1, inf)", source="ContactPlate")

    def reflectance_transmittance(self) -> tuple[float, float]:
        """Normal-incidence reflectance and transmittance of the plate (air/glass and glass/fluid interfaces,
        non-absorbing glass, incoherent multiple reflections):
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
    * Contact plate: a non-absorbing plate of reflectance ``R_p`` and transmittance ``T_p``
      (:meth:`ContactPlate.reflectance_transmittance`) above the skin. The plate's own reflection is specular; light
      reflected back and forth between plate and skin is counted as depolarised. With ``R = Rd + Rs``::

          observed = a_s R_p + T_p² (a_d Rd + a_s Rs + a_d R · R_p R / (1 − R_p R))

      and the white reference is the same with ``Rd = 1, Rs = 0``. Without a plate ``R_p = 0, T_p = 1`` and the
      result is ``Rd + (a_s / a_d) Rs``: ``Rd + Rs`` non-polarised, ``Rd + 2ε/(1+ε) Rs`` cross-polarised.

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
        Contact plate and immersion fluid; None for non-contact dermoscopy.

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
    r_p, t_p = contact_plate.reflectance_transmittance()
    r = rd + rs
    multiple = r * (r_p * r) / (1.0 - r_p * r)
    observed = a_s * r_p + t_p**2 * (a_d * rd + a_s * rs + a_d * multiple)
    white = a_s * r_p + t_p**2 * a_d / (1.0 - r_p)
    return observed / white
