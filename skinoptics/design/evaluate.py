"""Held-out evaluation: the optimised design against the stock devices of the trial, on patients and noise seeds
the optimiser never saw, with bootstrap-over-patients intervals (:func:`skinoptics.trials.report.best_device_table`).

Every device captures the same rendered diffuse reflectance image of each held-out patient (paired design), with
its own polariser leak ``2ε/(1+ε)·Rs``, lens blur and sensor noise (seed ``derive_seed(seed, "design-noise",
patient, device)``); the reader is the trial's (:mod:`skinoptics.trials.cases`): mean of the clipped linear values
over the lesion core and the skin, CIELAB, ΔE00 against the ground truth, luminance contrast.
"""

from __future__ import annotations

import json

import numpy as np
import torch

from ..imaging.colour import delta_e2000_array, linear_srgb_to_lab_array, relative_luminance
from ..trials.cases import make_dermatoscope
from ..trials.population import derive_seed
from ..trials.report import HIGHER_IS_BETTER, best_device_table

__all__ = ["evaluate_devices", "paired_gain"]


def _read(linear: torch.Tensor, core: torch.Tensor, skin: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    img = linear[0].detach().clamp(0, 1).permute(1, 2, 0).numpy()
    return img[core.numpy()].mean(0), img[skin.numpy()].mean(0)


def evaluate_devices(trial, ps, cameras: dict, extinction: dict, seed: int) -> dict:
    """Metric rows of every ``(patient, device)`` pair.

    Parameters
    ----------
    trial : TrialSpec
    ps : PatientSet
        Held-out patients with their ``images``.
    cameras : dict name → Camera
        The devices' cameras (stock ones from the trial's device tables, the design's from its curves).
    extinction : dict name → float
        Each device's extinction ratio ε.
    seed : int
        The design seed (noise seeds are derived from it).

    Returns
    -------
    dict of lists
        ``patient_id``, ``device``, ``skin_type``, ``lesion_type``, ``de00_lesion``, ``de00_skin``, ``contrast``.
    """
    cols = {k: [] for k in ("patient_id", "device", "skin_type", "lesion_type", "de00_lesion", "de00_skin")}
    cols["contrast"] = []
    Rs = ps.specular[None, :, None, None]
    for i, row in enumerate(ps.rows):
        R = ps.images[i : i + 1]
        for name, cam in cameras.items():
            eps = float(extinction[name])
            gen = torch.Generator().manual_seed(derive_seed(seed, "design-noise", row["patient_id"], name) % 2**63)
            out = cam.capture(R + (2 * eps / (1 + eps)) * Rs, gen)
            les, skin = _read(out.linear, ps.core[i], ps.skin_mask[i])
            cols["patient_id"].append(row["patient_id"])
            cols["device"].append(name)
            cols["skin_type"].append(row["skin_type"])
            cols["lesion_type"].append(row["lesion_type"])
            cols["de00_lesion"].append(
                float(delta_e2000_array(linear_srgb_to_lab_array(les), ps.truth_lesion[i].numpy()))
            )
            cols["de00_skin"].append(float(delta_e2000_array(linear_srgb_to_lab_array(skin), ps.truth_skin[i].numpy())))
            cols["contrast"].append(float(1.0 - relative_luminance(les) / relative_luminance(skin)))
    return cols


def stock_cameras(trial) -> tuple[dict, dict]:
    """The trial's devices as cameras (:func:`skinoptics.trials.cases.make_dermatoscope`) and their ε."""
    im = json.dumps(trial.data["imaging"], sort_keys=True)
    cams, eps = {}, {}
    for d in trial.devices:
        cams[d["name"]] = make_dermatoscope(json.dumps(d, sort_keys=True), im).camera
        eps[d["name"]] = d["extinction_ratio"] if d["polarised"] else 1.0
    return cams, eps


def paired_gain(cols: dict, metric: str, a: str, b: str, *, n_boot: int, seed: int) -> dict:
    """Mean paired gain of device ``a`` over ``b`` on ``metric`` (positive = ``a`` better) with a 95 % bootstrap
    interval over patients."""
    sign = -1.0 if HIGHER_IS_BETTER[metric] else 1.0
    dev, pid, v = (np.asarray(cols[k]) for k in ("device", "patient_id", metric))
    va = {p: x for p, d, x in zip(pid, dev, v) if d == a}
    vb = {p: x for p, d, x in zip(pid, dev, v) if d == b}
    keys = sorted(set(va) & set(vb))
    diff = sign * (np.array([vb[k] for k in keys]) - np.array([va[k] for k in keys]))
    rng = np.random.default_rng(derive_seed(seed, "design-gain", a, b, metric))
    boot = diff[rng.integers(0, len(diff), size=(n_boot, len(diff)))].mean(1)
    return dict(
        metric=metric,
        design=a,
        against=b,
        patients=len(keys),
        gain=float(diff.mean()),
        ci=[float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))],
    )


def ranking(cols: dict, metric: str, dev_names: list, *, n_boot: int, seed: int) -> list:
    """:func:`best_device_table` over all patients, per skin type and per lesion type."""
    groups = dict(all=["all"] * len(cols["device"]), skin_type=cols["skin_type"], lesion_type=cols["lesion_type"])
    return best_device_table(
        cols["patient_id"],
        cols["device"],
        cols[metric],
        groups,
        dev_names,
        higher_is_better=HIGHER_IS_BETTER[metric],
        n_boot=n_boot,
        seed=seed,
    )
