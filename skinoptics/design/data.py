"""Patients of a design: the trial population rendered once into the spectra every candidate design acts on.

The design variables (illumination, colour correction, exposure, polariser) act after the tissue: the apparent
reflectance of a cross-polarised device is ``Rd + 2ε/(1+ε)·Rs`` whatever the LED. So each patient is rendered once
through the trial's physics (:class:`~skinoptics.imaging.Dermatoscope` of the start device with ε = 0, every
wavelength solved, lateral transport on) into its diffuse reflectance image ``Rd (1, L, H, W)``; ``Rs (L,)`` is the
surface's normal-incidence specular reflectance of the solver. The optimiser then works on two spectra per patient,
the mean ``Rd`` of the lesion core and of the skin (the trial reader's regions, :mod:`skinoptics.trials.cases`),
which is exact for the noise-free, unblurred linear camera values the trial reader averages; the held-out
evaluation captures the full images with blur and noise.

Estimability (:func:`spectra_jacobians`): for the Cramér-Rao bound each patient also gets the 1-D reflectance
Jacobians ``∂Rd/∂θ (L, P)`` of its skin column (θ = epidermal melanin, blood, SO2) and of its lesion-core column
(the same three plus the lesion's melanin scale), by :func:`torch.func.jacrev` through the image solver.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from ..solvers import DEFAULT_IMAGE_SOLVER, reflectance
from ..trials.cases import make_dermatoscope
from ..trials.population import build_patient, derive_seed, lesion_geometry, sample_trial_patients

__all__ = ["PatientSet", "render_patients", "spectra_jacobians", "CRB_PARAMETERS"]

#: Parameters of the Cramér-Rao bound: (name, column) — skin-column map aliases, then the lesion's melanin scale.
CRB_PARAMETERS = ("epidermal_melanin", "blood", "so2", "lesion_melanin")


@dataclass
class PatientSet:
    """Rendered patients (one entry per patient along the first axis).

    Attributes
    ----------
    rows : list of dict
        The trial population's patient rows.
    wavelengths : Tensor (L,) [nm]
    lesion, skin : Tensor (P, L)
        Mean diffuse reflectance Rd of the lesion core and of the skin.
    specular : Tensor (L,)
        Specular reflectance Rs of the skin surface (normal incidence).
    truth_lesion, truth_skin : Tensor (P, 3)
        CIELAB D65 of the same regions seen by the trial's ground-truth device.
    images : Tensor (P, L, H, W) or None
        Diffuse reflectance images (kept for the held-out evaluation).
    core, skin_mask : Tensor (P, H, W) bool
        The reader's regions.
    jac_skin, jac_lesion : Tensor (P, L, 3), (P, L, 4) or None
        ``∂Rd/∂θ`` of the skin and lesion-core columns (:data:`CRB_PARAMETERS`).
    theta : Tensor (P, 4) or None
        The parameter values θ the Jacobians are taken at.
    """

    rows: list
    wavelengths: Tensor
    lesion: Tensor
    skin: Tensor
    specular: Tensor
    truth_lesion: Tensor
    truth_skin: Tensor
    images: Tensor | None
    core: Tensor
    skin_mask: Tensor
    jac_skin: Tensor | None = None
    jac_lesion: Tensor | None = None
    theta: Tensor | None = None


def _physics_scope(trial, start: dict):
    """The start device's dermatoscope with ε = 0 (pure Rd), no noise, no blur, every wavelength solved."""
    dev = dict(start, extinction_ratio=0.0, noise=False, blur_sigma_mm=0.0, colour_correction=False)
    scope = make_dermatoscope(json.dumps(dev, sort_keys=True), json.dumps(trial.data["imaging"], sort_keys=True))
    return replace(scope, band_tolerance=0.0)


def _render_row(scope, row, pixels, metrics):
    from ..tissue.lesion_types import compose_lesion

    pitch = scope.camera.pixel_pitch_mm
    mask = lesion_geometry(row, pixels, pitch)
    model = build_patient(row["phantom"], row["overrides"])
    if row.get("lesion_library"):
        comp = compose_lesion(
            model, row["lesion_library"], mask, pixel_pitch_mm=pitch, seed=int(row["lesion_shape_seed"]) % (2**31)
        )
        res = scope.render(comp.model, comp.maps)
    else:
        res = scope.render(model, {"lesion_mask": mask}, lesion_depth_mm=row["lesion_depth_mm"])
    core = lesion_geometry(row, pixels, pitch, metrics["core_factor"], edge_width_px=0.0)[0] > 0.5
    skin = lesion_geometry(row, pixels, pitch, metrics["skin_factor"], edge_width_px=0.0)[0] < 0.5
    return res.reflectance.detach(), core, skin, model


def render_patients(trial, start: dict, n: int, seed_label: str, seed: int, *, keep_images=False, progress=None):
    """Sample ``n`` patients of the trial population (seed ``derive_seed(seed, seed_label)``) and render them.

    Returns a :class:`PatientSet` (Jacobians not yet filled; see :func:`spectra_jacobians`).
    """
    from ..imaging.colour import linear_srgb_to_lab_array

    rows = sample_trial_patients(trial.population, n, derive_seed(seed, seed_label))
    scope = _physics_scope(trial, start)
    ref = make_dermatoscope(
        json.dumps(trial.data["reference"], sort_keys=True), json.dumps(trial.data["imaging"], sort_keys=True)
    )
    im, metrics = trial.data["imaging"], trial.data["metrics"]
    wl = scope.camera.wavelengths
    les, skin, tl, ts, imgs, cores, skins = [], [], [], [], [], [], []
    Rs = None
    for row in rows:
        R, core, sk, model = _render_row(scope, row, im["pixels"], metrics)
        if Rs is None:
            res = reflectance(model.optical_properties(wl), DEFAULT_IMAGE_SOLVER, "collimated")
            Rs = res.specular.reshape(-1, wl.numel())[0].detach()
        les.append(R[0][:, core].mean(-1))
        skin.append(R[0][:, sk].mean(-1))
        truth = ref.camera.linear(R)[0].clamp(0, 1)  # the ground truth's ε = 0: the same Rd
        tl.append(linear_srgb_to_lab_array(truth[:, core].mean(-1).numpy()))
        ts.append(linear_srgb_to_lab_array(truth[:, sk].mean(-1).numpy()))
        cores.append(core)
        skins.append(sk)
        if keep_images:
            imgs.append(R[0])
        if progress is not None:
            progress.update(1)
    as_t = lambda xs: torch.as_tensor(__import__("numpy").stack(xs), dtype=wl.dtype)  # noqa: E731
    return PatientSet(
        rows=rows,
        wavelengths=wl,
        lesion=torch.stack(les),
        skin=torch.stack(skin),
        specular=Rs,
        truth_lesion=as_t(tl),
        truth_skin=as_t(ts),
        images=torch.stack(imgs) if keep_images else None,
        core=torch.stack(cores),
        skin_mask=torch.stack(skins),
    )


def _column_jacobian(model, wl, fixed: dict, names, theta0, method, scaled: dict | None = None):
    """``∂Rd/∂θ (L, P)`` of one column: maps ``names[i] = θ_i`` (``(1, 1, 1)``) on top of ``fixed``, and, when
    ``scaled`` (``{"layer.field": value}``) is given, one more θ that scales those fields."""

    def f(theta):
        m = dict(fixed, **{k: theta[i].reshape(1, 1, 1) for i, k in enumerate(names)})
        for k, v in (scaled or {}).items():
            m[k] = (v * theta[len(names)]).reshape(1, 1, 1)
        return reflectance(model.optical_properties(wl, m), method, "collimated").diffuse.reshape(-1)

    return torch.func.jacrev(f)(theta0).detach()


def alias_value(model, key: str) -> float:
    """Value of a map alias: its first target's field over the target's factor."""
    lname, fld, factor = model.map_targets(key)[0]
    return float(getattr(model.layer(lname), fld)) / factor


def spectra_jacobians(ps: PatientSet, *, method: str = DEFAULT_IMAGE_SOLVER) -> PatientSet:
    """Fill ``jac_skin``, ``jac_lesion`` and ``theta`` of a :class:`PatientSet` (:data:`CRB_PARAMETERS`).

    The skin column is the patient's phantom (no lesion) with its map aliases; the lesion column is the lesion
    type composed into it at a core pixel (every profile 1), the melanin of its component layers scaled by one
    factor ``lesion_melanin`` (θ = 1 at the patient's values).
    """
    from ..tissue.lesion_types import compose_lesion

    wl = ps.wavelengths
    skin_names = CRB_PARAMETERS[:3]
    js, jl, th = [], [], []
    for row in ps.rows:
        model = build_patient(row["phantom"], row["overrides"])
        theta = torch.tensor([alias_value(model, k) for k in skin_names], dtype=wl.dtype)
        js.append(_column_jacobian(model, wl, {}, skin_names, theta, method))
        comp = compose_lesion(model, row["lesion_library"], None, dtype=wl.dtype)
        fixed = {k: v.reshape(1, 1, 1) for k, v in comp.maps.items()}
        mel = {f"{l.name}.melanin": l.melanin for l in comp.model.layers if "+" in l.name and l.melanin > 0}
        t0 = torch.cat([theta, theta.new_ones(1)])
        jl.append(_column_jacobian(comp.model, wl, fixed, skin_names, t0, method, scaled=mel))
        th.append(t0)
    ps.jac_skin, ps.jac_lesion, ps.theta = torch.stack(js), torch.stack(jl), torch.stack(th)
    return ps
