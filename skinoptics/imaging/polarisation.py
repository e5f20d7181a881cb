"""Depth-dependent polarisation retention: what a crossed analyser removes besides the surface glare (issue 20).

Light scattered back from a shallow depth keeps its linear polarisation; light from deeper is depolarised. With a
source polariser and a crossed analyser the depolarised part passes (half of it, as for the white diffuser the
camera is balanced on) and the polarised part is rejected like the surface glare. Model:

- the polarisation survives within one **depolarisation length**, of the order of the transport mean free path
  ``ℓ_t = 1/(µa + µs')`` (Jacques, Ramella-Roman & Lee, J Biomed Opt 7:329, 2002; Jacques, "Optical properties of
  biological tissues: a review", Phys Med Biol 58:R37, 2013): the depth ``d(λ)`` where the transport optical depth
  ``∫₀^d (µa + µs') dz`` reaches ``transport_depths`` (default 1);
- the **polarised backscatter** ``R_pol(λ)``: its level is Jacques's measured superficial polarised backscatter,
  about 2 % of the incident light (``fraction``, at ``reference_nm`` = 630 nm, the red band of the polarised-light
  camera of Jacques et al. 2002, an assumption stated here); its spectral shape is that of the diffuse reflectance of
  the superficial slab that keeps the polarisation (the tissue cut at ``d(λ)``, index-matched below, solved by the
  image solver): more absorption in that slab (blue light, epidermal melanin) means less polarised backscatter;
- the crossed image sees ``Rd − R_pol`` depolarised and ``R_pol`` with the polarised glare
  (:func:`crossed_components`).

Check (``tests/test_imaging_polarisation.py``, ``docs/realism.md``): the degree of polarisation
``Q = (HH − HV)/(HH + HV) = R_pol/Rd`` of forearm skin, measured 0.046 ± 0.007 (Jacques et al., the brief's
JBO 2016 value), against the model on ``skin-caucasian``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
from torch import Tensor

from ..errors import ValidationError

__all__ = [
    "POLARISED_FRACTION",
    "REFERENCE_NM",
    "depolarisation_depth",
    "polarised_backscatter",
    "crossed_components",
    "degree_of_polarisation",
]

_SRC = "skinoptics.imaging.polarisation"


def depolarisation_depth(props, transport_depths: float = 1.0) -> Tensor:
    """Depth ``d(λ)`` [mm] ``(*batch, L)`` where ``∫₀^d (µa + µs') dz = transport_depths`` (capped at the stack)."""
    if not (math.isfinite(transport_depths) and transport_depths > 0):
        raise ValidationError("transport_depths", transport_depths, "(0, inf) transport lengths", source=_SRC)
    mut = props.mua + props.mus * (1 - props.g)  # (*, L, N) [1/mm]
    t = torch.nan_to_num(props.thickness.expand_as(mut), posinf=1e3)
    tau = mut * t
    cum = torch.cumsum(tau, -1)
    before = cum - tau
    inside = ((transport_depths - before) / mut.clamp_min(1e-12)).clamp(min=torch.zeros_like(t), max=t)
    return inside.sum(-1)


#: Superficial polarised backscatter, fraction of the incident light (Jacques et al., J Biomed Opt 7:329, 2002).
POLARISED_FRACTION = 0.02
#: Wavelength [nm] at which :data:`POLARISED_FRACTION` applies (assumption: the red band of that camera).
REFERENCE_NM = 630.0


def polarised_backscatter(
    model,
    wavelengths: Tensor,
    *,
    fraction: float = POLARISED_FRACTION,
    reference_nm: float = REFERENCE_NM,
    transport_depths: float = 1.0,
    method: str = "km-calibrated",
    maps=None,
):
    """``R_pol(λ)`` ``(L,)``: the polarisation-keeping backscatter, ``fraction`` at ``reference_nm`` [nm] with the
    spectral shape of the superficial slab's diffuse reflectance. ``maps``: optional per-pixel maps of one pixel
    ``(1, 1, 1)`` (a composed lesion's skin pixel, whose layer thicknesses live in its maps).

    ``model`` a :class:`~skinoptics.tissue.SkinModel` (its plain layers; the lesion maps do not reach the top
    transport length for the lesions of the library except stratum-corneum melanin, where the bound
    ``R_pol ≤ Rd`` of :func:`crossed_components` applies); ``wavelengths`` ``(L,)`` [nm].
    """
    from .. import solvers

    if not (math.isfinite(fraction) and 0 <= fraction < 1):
        raise ValidationError("fraction", fraction, "[0, 1)", source=_SRC)
    wl = torch.cat([wavelengths.reshape(-1), wavelengths.new_tensor([float(reference_nm)])])
    props = model.optical_properties(wl, maps) if maps else model.optical_properties(wl)
    d = depolarisation_depth(props, transport_depths)  # (L,)
    t = torch.nan_to_num(props.thickness.expand_as(props.mua), posinf=1e3)
    top = torch.cumsum(t, -1) - t
    cut = (d[..., None] - top).clamp(min=torch.zeros_like(t), max=t)
    n_last = props.n[..., -1]
    slab = replace(props, thickness=cut, n_below=n_last.expand_as(props.n_below))
    shape = solvers.reflectance(slab, method).diffuse.reshape(-1)
    return fraction * shape[:-1] / shape[-1].clamp_min(1e-12)


def crossed_components(diffuse: Tensor, r_pol: Tensor) -> tuple[Tensor, Tensor]:
    """Split the diffuse reflectance ``(B, L, H, W)`` into depolarised ``Rd − R_pol`` and polarised ``R_pol``
    parts (``r_pol`` ``(L,)``, bounded by ``Rd`` pixel by pixel: the polarised light is part of the remitted)."""
    rp = torch.minimum(r_pol.to(diffuse).view(1, -1, 1, 1).expand_as(diffuse), diffuse)
    return diffuse - rp, rp


def degree_of_polarisation(diffuse: Tensor, r_pol: Tensor) -> Tensor:
    """``Q = (HH − HV)/(HH + HV)`` with HH = R_pol + (Rd − R_pol)/2, HV = (Rd − R_pol)/2: ``R_pol/Rd``."""
    return r_pol / diffuse.clamp_min(1e-12)
