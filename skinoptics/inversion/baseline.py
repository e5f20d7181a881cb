"""Classical baseline: log-RGB linear unmixing of melanin and haemoglobin (Tsumura-style).

Model (Tsumura, Haneishi & Miyake 1999; Tsumura et al. 2003): under a modified Beer-Lambert law the optical density
of each camera channel, ``OD_c = −log(v_c)`` with ``v_c`` the white-balanced linear value, is linear in the
chromophore densities::

    OD = d_mel · a_mel + d_hb · a_hb + d_0 · 1

where ``a_k,c = Σ_λ w E(λ) S_c(λ) μ_k(λ) / Σ_λ w E S_c`` is chromophore k's absorption coefficient [1/mm] averaged
over channel c (Tsumura estimates these vectors by independent component analysis; here they are computed from the
same absorption spectra as the physical model, the most favourable choice for the baseline), ``1`` absorbs the
flat terms (shading, scattering). Solving the 3 × 3 system gives the densities ``d_mel``, ``d_hb`` [mm × volume
fraction]; they are turned into volume fractions by a linear calibration fitted on a separate calibration set
(:meth:`TsumuraUnmixing.calibrate`).

References
----------
- N. Tsumura, H. Haneishi & Y. Miyake, "Independent-component analysis of skin color image", J. Opt. Soc. Am. A
  16:2169 (1999).
- N. Tsumura et al., "Image-based skin color and texture analysis/synthesis by extracting hemoglobin and melanin
  information in the skin", ACM Trans. Graph. 22:770 (2003).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .. import spectra
from ..errors import ShapeError, ValidationError

__all__ = ["TsumuraUnmixing", "tsumura_unmix"]


def _band_vectors(camera, so2: float) -> Tensor:
    wl = camera.wavelengths
    mel = spectra.absorption("eumelanin", wl)
    hb = so2 * spectra.absorption("oxyhaemoglobin", wl) + (1 - so2) * spectra.absorption("deoxyhaemoglobin", wl)
    wgt = camera.kernel.clone()  # (3, L)
    wgt = wgt / wgt.sum(-1, keepdim=True)
    return torch.stack([wgt @ mel, wgt @ hb, torch.ones(3, dtype=wl.dtype, device=wl.device)], -1)  # (3, 3)


def tsumura_unmix(linear_rgb: Tensor, camera, so2: float = 0.75) -> tuple[Tensor, Tensor]:
    """Melanin and haemoglobin densities ``(N,)`` from white-balanced linear camera values ``(N, 3)`` (> 0)."""
    v = torch.as_tensor(linear_rgb)
    if v.dim() != 2 or v.shape[1] != 3:
        raise ShapeError(f"tsumura_unmix: linear_rgb must be (N, 3); got {tuple(v.shape)}")
    if not bool(torch.isfinite(v).all()) or bool((v <= 0).any()):
        raise ValidationError("linear_rgb", "values ≤ 0 or non-finite", "finite values > 0", source="tsumura_unmix")
    A = _band_vectors(camera, so2).to(v)
    d = torch.linalg.solve(A, (-torch.log(v)).T).T  # (N, 3)
    return d[:, 0], d[:, 1]


@dataclass
class TsumuraUnmixing:
    """Tsumura unmixing with a linear calibration of densities to volume fractions.

    ``fraction_k = β_k0 + β_k1 d_mel + β_k2 d_hb`` (least squares on a calibration set of known fractions).
    """

    camera: object
    so2: float = 0.75
    coef: Tensor | None = None  # (2, 3): melanin, blood

    def calibrate(self, linear_rgb: Tensor, melanin: Tensor, blood: Tensor) -> "TsumuraUnmixing":
        dm, dh = tsumura_unmix(linear_rgb, self.camera, self.so2)
        X = torch.stack([torch.ones_like(dm), dm, dh], -1)
        Y = torch.stack([torch.as_tensor(melanin).to(dm), torch.as_tensor(blood).to(dm)], -1)
        self.coef = torch.linalg.lstsq(X, Y).solution.T
        return self

    def predict(self, linear_rgb: Tensor) -> tuple[Tensor, Tensor]:
        """Melanin and blood volume fractions ``(N,)``."""
        if self.coef is None:
            raise ValidationError("coef", None, "a calibrated model (call calibrate first)", source="TsumuraUnmixing")
        dm, dh = tsumura_unmix(linear_rgb, self.camera, self.so2)
        X = torch.stack([torch.ones_like(dm), dm, dh], -1)
        out = X @ self.coef.T.to(X)
        return out[:, 0], out[:, 1]
