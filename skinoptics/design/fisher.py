"""Fisher information and the Cramér-Rao bound of chromophores under a device's noise model.

For a pixel whose linear camera values are ``μ(θ)`` (white-balanced, exposed; 1 = full well) the device's noise
model (:func:`skinoptics.imaging.camera.sensor.add_sensor_noise`, Gaussian approximation of Poisson + read noise)
gives independent channels of variance ``σ_c² = (N_fw μ_c + σ_r²) / N_fw²``. The Fisher information of θ is then

    J = Σ_regions Σ_c ∂μ_c/∂θᵀ ∂μ_c/∂θ / σ_c²            (the signal-dependence of σ adds a term of order 1/N_fw,
                                                           left out, as in the usual Gaussian CRB)

and the Cramér-Rao bound of any unbiased estimator is ``std(θ_i) ≥ sqrt((J⁻¹)_ii)``. ∂μ/∂θ is the camera's
linear operator applied to the reflectance Jacobians ``∂Rd/∂θ`` of :func:`skinoptics.design.data.spectra_jacobians`
(taken by :func:`torch.func.jacrev` through the image solver), so the bound is differentiable in the design.

The bound is per pixel (one skin pixel and one lesion-core pixel, sharing the skin parameters); the colour
correction is post-processing and is left out (``DesignVariables.device(colour_correction=False)``): an
invertible 3x3 map after the sensor cannot add information, and putting the noise after it would reward a matrix
that amplifies the signal.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["fisher_information", "crb", "band_crb"]


def _channel_fisher(mu: Tensor, dmu: Tensor, full_well: float, read_noise: float) -> Tensor:
    """``Σ_c dmu_cᵀ dmu_c / σ_c²`` for ``mu (…, C)`` and ``dmu (…, C, P)`` → ``(…, P, P)``."""
    var = (full_well * mu.clamp_min(0.0) + read_noise**2) / full_well**2
    return torch.einsum("...cp,...c,...cq->...pq", dmu, 1.0 / var, dmu)


def fisher_information(dev, ps, noise: dict) -> Tensor:
    """Fisher information ``(P_patients, 4, 4)`` of :data:`~skinoptics.design.data.CRB_PARAMETERS` for a device.

    Parameters
    ----------
    dev : DeviceCurves
        The device (its illuminant, sensitivities, exposure, extinction ratio).
    ps : PatientSet
        Patients with ``jac_skin`` ``(N, L, 3)`` and ``jac_lesion`` ``(N, L, 4)``.
    noise : dict
        ``full_well_electrons`` [e⁻], ``read_noise_electrons`` [e⁻].
    """
    fw, rn = float(noise["full_well_electrons"]), float(noise["read_noise_electrons"])
    K = dev.sensitivities * (dev.illuminant * _weights(dev.wavelengths))[None]
    A = dev.exposure * (1.0 / K.sum(-1))[:, None] * K  # (3, L): Rd → linear (the specular term is θ-free)
    mu_s = dev.linear(ps.skin, ps.specular)
    mu_l = dev.linear(ps.lesion, ps.specular)
    js = torch.nn.functional.pad(ps.jac_skin, (0, 1))  # the skin pixel does not see the lesion melanin
    J = _channel_fisher(mu_s, torch.einsum("cl,nlp->ncp", A, js), fw, rn)
    return J + _channel_fisher(mu_l, torch.einsum("cl,nlp->ncp", A, ps.jac_lesion), fw, rn)


def _weights(wl):
    from ..imaging.camera.quadrature import quadrature_weights

    return quadrature_weights(wl)


def crb(J: Tensor, theta: Tensor, *, relative: bool = True) -> Tensor:
    """Cramér-Rao bound ``sqrt(diag(J⁻¹))`` ``(N, P)`` (divided by θ when ``relative``); an ill-conditioned J
    gives a large, finite bound (a tiny ridge, 1e-12 of its trace, is added)."""
    ridge = 1e-12 * torch.diagonal(J, dim1=-2, dim2=-1).sum(-1)[..., None, None]
    eye = torch.eye(J.shape[-1], dtype=J.dtype, device=J.device)
    cov = torch.linalg.inv(J + ridge * eye)
    sd = torch.diagonal(cov, dim1=-2, dim2=-1).clamp_min(0.0).sqrt()
    return sd / theta.abs() if relative else sd


def band_crb(ps, sensitivities: Tensor, bands: Tensor, noise: dict, *, photon_budget: bool = False) -> Tensor:
    """Relative CRB ``(N, 4)`` of a sequential multispectral device: one frame per band ``bands (K, L)`` [1/nm],
    read by the panchromatic sum of ``sensitivities (3, L)``, each frame white-balanced with its white at the full
    well (``photon_budget=True``: the full well shared by the K frames, a fixed total photon budget)."""
    from ..imaging.camera.quadrature import quadrature_weights

    w = quadrature_weights(ps.wavelengths)
    pan = sensitivities.sum(0)
    A = bands * (pan * w)[None]  # (K, L)
    A = A / A.sum(-1, keepdim=True)
    fw = float(noise["full_well_electrons"]) / (bands.shape[0] if photon_budget else 1)
    rn = float(noise["read_noise_electrons"])
    mu_s, mu_l = ps.skin @ A.T, ps.lesion @ A.T
    js = torch.nn.functional.pad(ps.jac_skin, (0, 1))
    J = _channel_fisher(mu_s, torch.einsum("kl,nlp->nkp", A, js), fw, rn)
    J = J + _channel_fisher(mu_l, torch.einsum("kl,nlp->nkp", A, ps.jac_lesion), fw, rn)
    return crb(J, ps.theta)
