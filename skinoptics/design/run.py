"""``run_design``: training patients → gradient optimisation per sensor → held-out trial → report (resumable).

Run folder layout::

    design.json        spec hash, the chosen design (spectrum, weights/peaks, CCM, exposure, ε, sensor), timings
    train.pt           the rendered training patients (reused on resume)
    checkpoint-<i>.pt  the optimisation of sensor i (resumed where it stopped)
    heldout.json       per-case metrics of the held-out trial, ranking, paired gain, CRB tables
    REPORT/            summary.md and figures (:mod:`.report`)

A folder holding another spec's run is refused (never mixed).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from ..errors import SkinOpticsError
from .data import PatientSet, render_patients, spectra_jacobians
from .device import stock_curves
from .evaluate import evaluate_devices, paired_gain, ranking, stock_cameras
from .fisher import band_crb, crb, fisher_information
from .optimise import optimise_sensor

__all__ = ["run_design", "DESIGN_DEVICE", "BAND_COUNTS"]

#: Name of the optimised device in the held-out trial.
DESIGN_DEVICE = "optimised"
#: Band counts of the CRB-vs-bands study (31 = every node of the demo grid).
GAIN_METRICS = ("de00_lesion", "de00_skin", "contrast")
BAND_COUNTS = (1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 31)


def _tqdm(total, desc, enabled):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=False)


def _patients(path: Path, make) -> PatientSet:
    if path.is_file():
        d = torch.load(path, weights_only=False)
        return PatientSet(**d)
    ps = make()
    tmp = path.with_suffix(".tmp")
    torch.save(ps.__dict__, tmp)
    tmp.replace(path)
    return ps


def _write_json(path: Path, obj) -> None:
    """Write JSON through a temporary file and a rename, so a killed run never leaves it half-written."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    tmp.replace(path)


def _check_folder(run: Path, spec) -> dict:
    meta_p = run / "design.json"
    if meta_p.is_file():
        meta = json.loads(meta_p.read_text())
        if meta.get("spec_hash") != spec.hash:
            raise SkinOpticsError(
                f"{run}: holds the run of another design spec (hash {meta.get('spec_hash', '?')[:12]}, this spec "
                f"{spec.hash[:12]}); choose another --run folder"
            )
        return meta
    run.mkdir(parents=True, exist_ok=True)
    meta = dict(spec_hash=spec.hash, name=spec.name, source=spec.source, timings={})
    _write_json(meta_p, meta)
    return meta


def _band_study(ps, sensor_S, noise) -> dict:
    """Median relative CRB per parameter vs the number of equally spaced bands (tiling the grid)."""
    from .basis import gaussian_leds

    wl = ps.wavelengths
    lo, hi = float(wl[0]), float(wl[-1])
    out = {}
    for k in BAND_COUNTS:
        if k >= wl.numel():
            bands = torch.eye(wl.numel(), dtype=wl.dtype)  # one node per band (the grid's resolution)
        else:
            width = (hi - lo) / k
            peaks = lo + width * (torch.arange(k, dtype=wl.dtype) + 0.5)
            bands = gaussian_leds(peaks, width, wl)
        rows = {}
        for budget in (False, True):
            rel = band_crb(ps, sensor_S, bands, noise, photon_budget=budget)
            rows["fixed_photons" if budget else "per_band_full_well"] = rel.median(0).values.tolist()
        out[str(k)] = rows
    return out


def run_design(spec, run_dir, *, progress: bool = True, report: bool = True) -> dict:
    """Run (or resume) a design spec in ``run_dir``; returns the ``design.json`` record (see the module docstring)."""
    run = Path(run_dir)
    meta = _check_folder(run, spec)
    seed = spec.data["design"]["seed"]
    trial, start = spec.trial, spec.start_device
    pop = spec.data["population"]
    t0 = time.perf_counter()

    def make_train():
        with _tqdm(pop["train_patients"], "training patients", progress) as bar:
            ps = render_patients(trial, start, pop["train_patients"], "design-train", seed, progress=bar)
        return spectra_jacobians(ps)

    train = _patients(run / "train.pt", make_train)
    t_train = time.perf_counter() - t0

    sensors = spec.data["variables"]["sensors"]
    results = []
    with _tqdm(len(sensors) * spec.data["optimiser"]["iterations"], "design", progress) as bar:
        for i, sensor in enumerate(sensors):
            ck = run / f"checkpoint-{i}.pt"
            state = torch.load(ck, weights_only=False) if ck.is_file() else None
            if state is not None and (state.get("spec_hash") != spec.hash or state.get("sensor") != sensor):
                state = None
            if state is not None:
                bar.update(int(state["iteration"]))
            results.append(optimise_sensor(spec, sensor, train, ck, state=state, bar=bar))
    best = min(results, key=lambda r: r["final"]["total"])
    dv = best["variables"]
    t_opt = time.perf_counter() - t0 - t_train

    def make_test():
        with _tqdm(pop["test_patients"], "held-out patients", progress) as bar:
            ps = render_patients(
                trial, start, pop["test_patients"], "design-test", seed, keep_images=True, progress=bar
            )
        return spectra_jacobians(ps)

    test = _patients(run / "heldout.pt", make_test)
    cams, eps = stock_cameras(trial)
    noise = start["noise"] if isinstance(start["noise"], dict) else None
    with torch.no_grad():
        dev = dv.device()
        geom = cams[start["name"]].geometry
        cams[DESIGN_DEVICE] = dev.camera(geom, blur_sigma_mm=start["blur_sigma_mm"] or None, noise=noise)
        eps[DESIGN_DEVICE] = float(dev.extinction_ratio)
        cols = evaluate_devices(trial, test, cams, eps, seed)
        noise_d = noise or dict(full_well_electrons=20000.0, read_noise_electrons=5.0)
        crb_rows = {}
        for d in trial.devices:
            dnoise = d["noise"] if isinstance(d["noise"], dict) else noise_d
            J = fisher_information(stock_curves(d, test.wavelengths), test, dnoise)
            crb_rows[d["name"]] = crb(J, test.theta).median(0).values.tolist()
        crb_rows[DESIGN_DEVICE] = (
            crb(fisher_information(dv.device(colour_correction=False), test, noise_d), test.theta)
            .median(0)
            .values.tolist()
        )
        bands = _band_study(test, dv.S, noise_d)
    metric = spec.data["objective"]["metric"]
    dev_names = [d["name"] for d in trial.devices] + [DESIGN_DEVICE]
    nb = spec.data["outputs"]["bootstrap"]
    stock_means = {
        d: sum(v for v, dd in zip(cols[metric], cols["device"]) if dd == d) / len(test.rows) for d in dev_names[:-1]
    }
    higher = metric == "contrast"
    best_stock = (max if higher else min)(stock_means, key=stock_means.get)
    held = dict(
        metric=metric,
        cases=cols,
        ranking=ranking(cols, metric, dev_names, n_boot=nb, seed=seed),
        gain={m: paired_gain(cols, m, DESIGN_DEVICE, best_stock, n_boot=nb, seed=seed) for m in GAIN_METRICS},
        best_stock=best_stock,
        crb_median=crb_rows,
        bands=bands,
    )
    _write_json(run / "heldout.json", held)
    with torch.no_grad():
        peaks = dv.peaks_nm()
        meta.update(
            sensor=best["sensor"],
            sensors={r["sensor"]: r["final"] for r in results},
            history={r["sensor"]: r["history"] for r in results},
            wavelengths_nm=test.wavelengths.tolist(),
            illuminant=dev.illuminant.tolist(),
            led_spectra=dv.spectra().tolist(),
            weights=dv.weights().tolist(),
            basis=spec.data["variables"]["basis"],
            peaks_nm=None if peaks is None else peaks.tolist(),
            colour_correction_matrix=dv.M.tolist(),
            exposure=float(dev.exposure),
            extinction_ratio=float(dev.extinction_ratio),
        )
    meta["timings"] = dict(
        train_patients_s=t_train, optimise_s=t_opt, total_s=time.perf_counter() - t0, patients_cached=True
    )
    _write_json(run / "design.json", meta)
    if report:
        from .report import write_design_report

        meta["report"] = write_design_report(run, spec)
    return meta
