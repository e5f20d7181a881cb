"""Gradient optimisation of a design over the training patients (Adam, one run per enumerated sensor, resumable).

The objective (lower is better) over the training patients' lesion-core and skin spectra (:mod:`.data`)::

    w_l · mean ΔE00_lesion + w_s · mean ΔE00_skin − w_c · mean contrast + w_crb · mean relative CRB

(ΔE00 against the ground-truth device, contrast = 1 − Y_lesion / Y_skin, the CRB of :mod:`.fisher` over
:data:`~skinoptics.design.data.CRB_PARAMETERS`). A mix is pruned to ``constraints.max_leds`` LEDs after
``optimiser.prune_at`` of the iterations. A checkpoint (variables, optimiser state, history) is written every
``optimiser.checkpoint_every`` iterations and at the end of each sensor; a rerun under the same spec hash resumes.
"""

from __future__ import annotations

from pathlib import Path

import torch

from .device import DesignVariables, colour_errors
from .fisher import crb, fisher_information

__all__ = ["objective_terms", "optimise_sensor", "make_variables"]


def make_variables(spec, sensor: str, wavelengths) -> DesignVariables:
    """The :class:`DesignVariables` of one sensor, started at the spec's start device."""
    start = spec.start_device
    return DesignVariables(
        wavelengths,
        sensor,
        spec.data["variables"],
        spec.data["constraints"],
        start["illuminant"],
        start["exposure"],
        start["extinction_ratio"],
    )


def _noise(spec) -> dict:
    n = spec.start_device["noise"]
    return n if isinstance(n, dict) else dict(full_well_electrons=20000.0, read_noise_electrons=5.0)


def objective_terms(spec, dv: DesignVariables, ps) -> dict:
    """Every term of the objective (tensors; ``total`` is the weighted sum)."""
    w = spec.data["objective"]
    dev = dv.device()
    err = colour_errors(dev, ps)
    out = {k: v.mean() for k, v in err.items()}
    if w["crb"] > 0 or ps.jac_skin is not None:
        rel = crb(fisher_information(dv.device(colour_correction=False), ps, _noise(spec)), ps.theta)
        out["crb"] = rel.mean()
    total = w["de00_lesion"] * out["de00_lesion"] + w["de00_skin"] * out["de00_skin"] - w["contrast"] * out["contrast"]
    if w["crb"] > 0:
        total = total + w["crb"] * out["crb"]
    out["total"] = total
    return out


def optimise_sensor(spec, sensor: str, ps, checkpoint: Path, *, state: dict | None = None, bar=None) -> dict:
    """Optimise the continuous variables for one sensor; returns ``{"sensor", "state", "history", "iteration"}``.

    ``state`` (a checkpoint of this sensor) resumes the run.
    """
    opt_cfg = spec.data["optimiser"]
    n_iter = opt_cfg["iterations"]
    dv = make_variables(spec, sensor, ps.wavelengths)
    opt = torch.optim.Adam([p for p in dv.parameters() if p.requires_grad], lr=opt_cfg["lr"])
    history, it = [], 0
    if state is not None:
        dv.load_state_dict(state["state"])
        opt.load_state_dict(state["optimizer"])
        history, it = list(state["history"]), int(state["iteration"])
    prune_it = int(round(opt_cfg["prune_at"] * n_iter))

    def save(done: bool):
        rec = dict(
            sensor=sensor,
            state=dv.state_dict(),
            optimizer=opt.state_dict(),
            history=history,
            iteration=it,
            done=done,
            spec_hash=spec.hash,
        )
        tmp = checkpoint.with_suffix(".tmp")
        torch.save(rec, tmp)
        tmp.replace(checkpoint)
        return rec

    while it < n_iter:
        if spec.data["variables"]["illumination"] == "mix" and it == prune_it:
            dv.prune(spec.data["constraints"]["max_leds"])
        opt.zero_grad()
        terms = objective_terms(spec, dv, ps)
        terms["total"].backward()
        opt.step()
        history.append({k: float(v.detach()) for k, v in terms.items()})
        it += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(sensor=sensor[:12], objective=f"{history[-1]['total']:.3f}")
        if it % opt_cfg["checkpoint_every"] == 0 and it < n_iter:
            save(False)
    if spec.data["variables"]["illumination"] == "mix":
        dv.prune(spec.data["constraints"]["max_leds"])  # iterations ≤ prune_at·n: enforce the count at the end
    with torch.no_grad():
        final = {k: float(v) for k, v in objective_terms(spec, dv, ps).items()}
    rec = save(True)
    rec["final"] = final
    rec["variables"] = dv
    return rec
