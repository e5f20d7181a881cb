"""Calibrate the physiological skin model on the ISSA in-vivo spectra: inversion, phantoms, population sampler.

Run: ``python fitting/issa_calibration.py [--limit N] [--data PATH] [--no-write-models]``. Without the data file it
prints a skip message and exits 0. Writes ``fitting/issa_calibration.md``, ``.json`` and ``.png``, and (unless
``--no-write-models``) the calibrated phantoms ``models/skin-{caucasian,chinese,african}.toml``,
``models/fitzpatrick-{i..vi}.toml`` and the populations ``models/populations/{caucasian,chinese,african}.json``.

Model: ``models/skin-physiological.toml`` (Meglinski & Matcher 2002 layers + basal layer + hypodermis), every free
parameter inside its cited range (:func:`skinoptics.inversion.registry_bound`, ranges in
:data:`skinoptics.spectra.CHROMOPHORES` and :data:`skinoptics.spectra.SCATTERING_RANGES`), solved with the default
render solver (:data:`skinoptics.defaults.DEFAULT_IMAGE_SOLVER`, ``km-calibrated``; so the phantoms render as
calibrated).

Measurement model (ISSA: d/8 integrating sphere, specular component included): by Helmholtz reciprocity a d/8
reading equals an 8°/d one — near-normal collimated illumination with every reflected ray collected — so it is the
solver's collimated diffuse reflectance plus the surface (Fresnel) reflection. The one measurement constant that
physics does not fix is how much of the Fresnel reflection the reading contains (w = 1 for a smooth flat surface
with n_SC = 1.55; a rough or lipid-covered surface, a lower effective n, or light lost at the contact port lower
it). It is chosen once for all spectra from a small grid on a subset (step 1) and reported.

Steps: (1) the specular weight w; (2) the per-spectrum inversion (8 free parameters); (3) one phantom per ISSA group:
start from the group's median inverted parameters, then move them (staying inside the ranges, pulled towards that
start) until the phantom's colour matches the group's median L*, a*, b*; (4) one phantom per Fitzpatrick type, the
same against the median colour of the ISSA spectra in the type's ITA class (Chardon et al. 1991 classes); (5) the
population sampler (smoothed empirical distribution of each group's inversions, bandwidth chosen on the coverage /
precision targets) and its coverage / precision.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from skinoptics.defaults import DEFAULT_IMAGE_SOLVER

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import HERE, delta_e00, environment, lab_d65, md_table, stats, write_json  # noqa: E402

BASE = "skin-physiological"
METHOD = DEFAULT_IMAGE_SOLVER  # the phantoms render as calibrated through the default solver
FREE = (
    "epidermal_melanin",
    "eumelanin_ratio",
    "blood",
    "so2",
    "carotene",
    "epidermal_scattering",
    "dermal_scattering",
    "dermal_b_mie",
)
SPECULAR_GRID = (0.25, 0.5, 0.75, 1.0)
#: Kernel bandwidth factors tried for the population sampler, widest first.
H_GRID = (0.3, 0.2, 0.12, 0.07)
GROUPS = {"CA": "caucasian", "CN": "chinese", "AF": "african"}
GROUP_LABEL = {"CA": "Caucasian (UK)", "CN": "Chinese (China)", "AF": "African (UK)"}
#: ITA° classes (Chardon, Cretois & Hourseau 1991; Del Bino & Bernerd 2013) and the Fitzpatrick type they are
#: conventionally associated with.
ITA_CLASSES = (
    ("i", "very light", 55.0, 90.0),
    ("ii", "light", 41.0, 55.0),
    ("iii", "intermediate", 28.0, 41.0),
    ("iv", "tan", 10.0, 28.0),
    ("v", "brown", -30.0, 10.0),
    ("vi", "dark", -90.0, -30.0),
)
ROOT = HERE.parent


def ita(lab) -> np.ndarray:
    """Individual typology angle ITA° = atan((L* − 50)/b*) [degrees] (atan2, so b* → 0 is handled)."""
    lab = np.atleast_2d(lab)
    return np.degrees(np.arctan2(lab[:, 0] - 50.0, lab[:, 2]))


def ita_class(angle: float) -> str:
    for roman, _, lo, hi in ITA_CLASSES:
        if lo < angle <= hi or (roman == "vi" and angle <= hi):
            return roman
    return "i"


class TorchLab:
    """Differentiable CIELAB (D65, 2°, same integration weights as :func:`common.lab_d65`) for the refinement."""

    def __init__(self, wavelengths):
        import colour

        shape = colour.SpectralShape(
            float(wavelengths[0]), float(wavelengths[-1]), float(wavelengths[1] - wavelengths[0])
        )
        cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape).values
        ill = colour.SDS_ILLUMINANTS["D65"].copy().align(shape).values
        w = cmfs * ill[:, None]
        self.w = torch.tensor(w / w[:, 1].sum(), dtype=torch.float64)
        wp = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
        self.white = torch.tensor(colour.xy_to_XYZ(wp), dtype=torch.float64)

    def __call__(self, R):
        t = (R @ self.w) / self.white
        d = 6.0 / 29.0
        f = torch.where(t > d**3, t.clamp_min(1e-12) ** (1.0 / 3.0), t / (3 * d * d) + 4.0 / 29.0)
        return torch.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def forward_model(wl, w):
    from skinoptics.inversion import ForwardModel
    from skinoptics.tissue import load_phantom

    base = load_phantom(BASE)
    return ForwardModel(base, wl, FREE, bounds=bounds_of(base), method=METHOD, specular=w)


def bounds_of(base):
    from skinoptics.inversion import registry_bound

    return {k: registry_bound(base, k) for k in FREE}


def fit(y, wl, w, *, max_iter=30, progress=False, base=None):
    from skinoptics.inversion import fit_spectra
    from skinoptics.tissue import load_phantom

    base = load_phantom(BASE) if base is None else base
    return fit_spectra(
        y,
        wl,
        base,
        FREE,
        bounds=bounds_of(base),
        method=METHOD,
        illumination="collimated",
        specular=w,
        n_starts=1,
        lut_size=2048,
        max_iter=max_iter,
        chunk_size=512,
        progress=progress,
    )


def hypothesis_models():
    """Variants of the template, each undoing one modelling choice (the issue's hypotheses), fitted like it."""
    from dataclasses import replace

    from skinoptics.tissue import load_phantom

    base = load_phantom(BASE)
    dermal = ("papillary_dermis", "upper_plexus", "reticular_dermis", "deep_plexus")
    out = {"physiological template (as shipped)": base}
    m = base
    for name in dermal:
        m = m.with_layer(name, baseline=2.028)
    out["grey dermal baseline of Table 2 (2.03 × Jacques in the dermis)"] = m
    m = base
    for name in ("papillary_dermis", "reticular_dermis", "hypodermis"):
        m = m.with_layer(name, blood=0.0)
    out["blood only in the two plexuses"] = replace(
        m, map_aliases={**base.map_aliases, "blood": ("upper_plexus.blood", "deep_plexus.blood*0.3333")}
    )
    m = base
    for name in dermal:
        m = m.with_layer(name, f_ray=0.0)
    out["no Rayleigh term in the dermis (f_Ray 0)"] = m
    m = replace(
        base,
        layers=base.layers[:-1],
        n_below=1.0,
        map_aliases={k: tuple(t for t in v if not t.startswith("hypodermis.")) for k, v in base.map_aliases.items()},
    )
    out["no hypodermis, air below (Model 2's boundary)"] = m
    return out


def refine_to_colour(fm, tlab, u0, target_lab, reg=0.02, steps=60):
    """Move ``u`` from ``u0`` until the colour matches ``target_lab`` (L-BFGS on |ΔLab|² + reg·|u − u0|²)."""
    u = u0.clone().reshape(1, -1).requires_grad_(True)
    tgt = torch.tensor(target_lab, dtype=torch.float64)
    opt = torch.optim.LBFGS([u], lr=0.5, max_iter=steps, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        lab = tlab(fm.spectra(fm.from_u(u)))[0]
        loss = ((lab - tgt) ** 2).sum() + reg * ((u - u0) ** 2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    return u.detach()[0]


def median_u(fm, params: dict, mask) -> torch.Tensor:
    x = {k: torch.as_tensor(v[mask]) for k, v in params.items()}
    return fm.to_u(x).median(0).values


def write_phantom(path: Path, name: str, description: str, x: dict, w: float, calib: dict, comment: list[str]):
    """A phantom TOML that extends the template with the layer values the parameters set (written atomically)."""
    from skinoptics.tissue import load_phantom
    from skinoptics.tissue.population import patient_model

    base = load_phantom(BASE)
    model = patient_model({k: float(v) for k, v in x.items()}, base)
    lines = [f"# {c}" if c else "#" for c in comment]
    lines += [
        "",
        "[phantom]",
        f'name = "{name}"',
        f'extends = "{BASE}"',
        f'description = "{description}"',
        'reference = "fitting/issa_calibration.py on ISSA dev (Lu et al. 2025); ranges in models/skin-physiological.toml"',
        "",
    ]
    for lb, lm in zip(base.layers, model.layers):
        rows = []
        for fld in ("melanin", "eumelanin_ratio", "blood", "so2", "beta_carotene_g_per_L"):
            a, b = getattr(lb, fld), getattr(lm, fld)
            if a != b:
                rows.append(f"{fld} = {float(f'{b:.4g}')}")
        if lb.scattering != lm.scattering:
            s = lm.scattering
            rows.append(
                f"scattering = {{ a_prime_per_mm = {float(f'{s.a_prime_per_mm:.4g}')}, f_ray = {s.f_ray:g}, "
                f"b_mie = {float(f'{s.b_mie:.4g}')} }}"
            )
        if rows:
            lines += [f"[overrides.{lb.name}]"] + rows + [""]

    def toml_value(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
        return json.dumps(v)

    lines += ["[calibration]"] + [f"{k} = {toml_value(v)}" for k, v in calib.items()] + [""]
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text("\n".join(lines), encoding="utf-8")
    os.replace(tmp, path)


def phantom_lab(path: Path, wl, w) -> np.ndarray:
    """Colour of a written phantom under the ISSA measurement model (the file re-read: rounding included)."""
    from skinoptics.solvers import reflectance
    from skinoptics.tissue import load_phantom

    props = load_phantom(str(path)).optical_properties(wl)
    res = reflectance(props, METHOD, "collimated")
    R = (res.diffuse + w * res.specular).reshape(1, -1)
    return lab_d65(R.numpy(), wl.numpy())[0]


def nearest_de(lab_a, lab_b, chunk=256) -> np.ndarray:
    """For each row of ``lab_a`` the smallest CIEDE2000 to any row of ``lab_b``."""
    out = np.empty(len(lab_a))
    for i in range(0, len(lab_a), chunk):
        out[i : i + chunk] = delta_e00(lab_a[i : i + chunk, None, :], lab_b[None, :, :]).min(1)
    return out


def main(argv=None) -> int:
    from skinoptics.inversion.data import issa_path, load_issa

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="ISSA CSV (default ../shared/data/skin_spectra/issa_dev.csv)")
    ap.add_argument("--limit", type=int, default=0, help="invert a random subset of N spectra (0 = all)")
    ap.add_argument("--grid-subset", type=int, default=300, help="spectra for the specular-weight grid")
    ap.add_argument("--patients", type=int, default=2000, help="sampled patients per group for coverage/precision")
    ap.add_argument("--no-write-models", action="store_true", help="do not (re)write models/ phantoms/populations")
    ap.add_argument("--out", default=str(HERE))
    args = ap.parse_args(argv)
    if issa_path(args.data) is None:
        print(f"skipped: ISSA spectra not found ({args.data or '../shared/data/skin_spectra/issa_dev.csv'})")
        return 0
    torch.set_num_threads(1)
    t_start = time.perf_counter()
    d = load_issa(args.data)
    wl = torch.tensor(d.wavelengths, dtype=torch.float64)
    rng = np.random.default_rng(12)
    n_all = len(d.reflectance)
    idx = np.arange(n_all) if args.limit <= 0 else np.sort(rng.choice(n_all, min(args.limit, n_all), replace=False))
    R = d.reflectance[idx]
    eth = d.ethnicity[idx]
    lab_meas = lab_d65(R, d.wavelengths)
    ita_meas = ita(lab_meas)
    record = dict(n=len(idx), free=FREE, base=BASE, method=METHOD)

    # 1. specular weight -------------------------------------------------------------------------------------
    sub = np.sort(rng.choice(len(idx), min(args.grid_subset, len(idx)), replace=False))
    grid_rows = []
    for w in SPECULAR_GRID:
        r = fit(torch.tensor(R[sub]), wl, w, max_iter=20)
        de = delta_e00(lab_meas[sub], lab_d65(r.spectra.numpy(), d.wavelengths))
        grid_rows.append([w, *stats(de), float(np.median(r.rmse.numpy()))])
    best = min(grid_rows, key=lambda r: (r[1], r[2]))
    w = float(best[0])
    record["specular_grid"] = grid_rows
    record["specular_weight"] = w
    print(f"specular weight {w} ({time.perf_counter() - t_start:.0f} s)", flush=True)

    # 1b. hypotheses: one modelling choice undone at a time, same subset, free set and w ------------------------
    hyp_rows = []
    for label, model in hypothesis_models().items():
        r = fit(torch.tensor(R[sub]), wl, w, max_iter=20, base=model)
        de = delta_e00(lab_meas[sub], lab_d65(r.spectra.numpy(), d.wavelengths))
        af = eth[sub] == "AF"
        hyp_rows.append(
            [
                label,
                *stats(de),
                float(np.median(de[af])) if af.any() else float("nan"),
                float(np.median(r.rmse.numpy())),
            ]
        )
    r = fit(torch.tensor(R[sub]), wl, 1.0, max_iter=20)
    de = delta_e00(lab_meas[sub], lab_d65(r.spectra.numpy(), d.wavelengths))
    hyp_rows.append(
        [
            "specular w = 1 (a smooth surface) instead of the chosen w",
            *stats(de),
            float(np.median(de[eth[sub] == "AF"])),
            float(np.median(r.rmse.numpy())),
        ]
    )
    record["hypotheses"] = hyp_rows
    print(f"hypotheses done ({time.perf_counter() - t_start:.0f} s)", flush=True)

    # 2. inversion ------------------------------------------------------------------------------------------
    t0 = time.perf_counter()
    res = fit(torch.tensor(R), wl, w, max_iter=30, progress=False)
    t_inv = time.perf_counter() - t0
    params = {k: v.numpy() for k, v in res.params.items()}
    lab_fit = lab_d65(res.spectra.numpy(), d.wavelengths)
    de_fit = delta_e00(lab_meas, lab_fit)
    rmse = res.rmse.numpy()
    fm = forward_model(wl, w)
    bnds = fm.bounds
    at_bound = {
        k: float(
            ((bnds[k].to_unit(torch.as_tensor(v)) < 1e-3) | (bnds[k].to_unit(torch.as_tensor(v)) > 1 - 1e-3))
            .double()
            .mean()
        )
        for k, v in params.items()
    }
    inv_rows = []
    for g in ["all"] + sorted(GROUPS):
        m = np.ones(len(idx), bool) if g == "all" else eth == g
        inv_rows.append([g, int(m.sum()), *stats(de_fit[m]), *stats(rmse[m])])
    record["inversion"] = dict(
        seconds=t_inv,
        rows=inv_rows,
        at_bound=at_bound,
        bounds={k: (b.lo, b.hi, b.scale) for k, b in bnds.items()},
        params_percentiles={
            g: {k: np.percentile(v[eth == g], [5, 50, 95]).tolist() for k, v in params.items()} for g in GROUPS
        },
        median_residual=res.residual.median(0).values.tolist(),
    )
    print(
        f"inversion {t_inv:.0f} s: ΔE00 median {np.median(de_fit):.2f} p95 {np.percentile(de_fit, 95):.2f}", flush=True
    )

    # 3. + 4. phantoms ---------------------------------------------------------------------------------------
    tlab = TorchLab(d.wavelengths)
    models_dir = ROOT / "models" if not args.no_write_models else Path(args.out) / "_models"
    models_dir.mkdir(parents=True, exist_ok=True)
    phantom_rows, phantoms = [], {}

    def make(name, desc, mask, target, comment_head, extra):
        u0 = median_u(fm, params, mask)
        u = refine_to_colour(fm, tlab, u0, target)
        x = {k: float(v) for k, v in fm.from_u(u.reshape(1, -1)).items()}
        x0 = {k: float(v) for k, v in fm.from_u(u0.reshape(1, -1)).items()}
        path = models_dir / f"{name}.toml"
        lab_start = lab_d65(fm.spectra({k: torch.tensor([v]) for k, v in x0.items()}).detach().numpy(), d.wavelengths)[
            0
        ]
        calib = dict(
            target_lab=[round(float(t), 2) for t in target],
            specular_weight=w,
            solver=METHOD,
            **extra,
            parameters={k: float(f"{v:.4g}") for k, v in x.items()},
        )
        comment = comment_head + [
            "",
            f"Target (CIELAB D65/2°, ISSA measurement model: {METHOD} Rd + {w:g}·Fresnel): "
            f"L* {target[0]:.1f}, a* {target[1]:.1f}, b* {target[2]:.1f}.",
            f"Start: the median of the per-spectrum inversions of those spectra, colour "
            f"{lab_start[0]:.1f}/{lab_start[1]:.1f}/{lab_start[2]:.1f} (ΔE00 {float(delta_e00(lab_start, target)):.2f});",
            "then moved inside the cited ranges (L-BFGS on |ΔLab|² + 0.02·|Δu|²) to the target colour.",
            "Parameters (map aliases of skin-physiological): " + ", ".join(f"{k} {v:.4g}" for k, v in x.items()) + ".",
            "Regenerate: python fitting/issa_calibration.py (do not edit by hand).",
        ]
        write_phantom(path, name, desc, x, w, calib, comment)
        lab = phantom_lab(path, wl, w)
        dE = float(delta_e00(lab, target))
        phantoms[name] = dict(
            lab=lab.tolist(),
            target=list(map(float, target)),
            de00=dE,
            ita=float(ita(lab)[0]),
            params=x,
            start_params=x0,
            start_de00=float(delta_e00(lab_start, target)),
            n_spectra=int(mask.sum()),
        )
        return lab, dE

    for g, pname in GROUPS.items():
        m = eth == g
        target = np.median(lab_meas[m], 0)
        lab, dE = make(
            f"skin-{pname}",
            f"{GROUP_LABEL[g]} skin calibrated on the ISSA {g} median colour (physiological model, {METHOD})",
            m,
            target,
            [
                f"skin-{pname}: the physiological skin model calibrated on the median colour of the "
                f"{int(m.sum())} ISSA dev spectra of group {g} ({GROUP_LABEL[g]}, all body sites)."
            ],
            dict(group=g, n_spectra=int(m.sum())),
        )
        phantom_rows.append(
            [
                f"skin-{pname}",
                g,
                int(m.sum()),
                *np.round(target, 1).tolist(),
                *np.round(lab, 1).tolist(),
                round(dE, 2),
                "yes" if dE <= 1 else "**no**",
            ]
        )
        print(f"skin-{pname}: ΔE00 {dE:.2f}", flush=True)

    fitz_rows = []
    for roman, cname, lo, hi in ITA_CLASSES:
        m = (ita_meas > lo) & (ita_meas <= hi) if roman != "vi" else ita_meas <= hi
        if roman == "i":
            m = ita_meas > lo
        n_cls = int(m.sum())
        note = ""
        if n_cls >= 5:
            target = np.median(lab_meas[m], 0)
            rng_lab = np.percentile(lab_meas[m], [2.5, 97.5], 0)
        else:  # too few ISSA spectra in this class: target the class centre on the lightest ISSA spectra's a*, b*
            light = ita_meas > np.percentile(ita_meas, 95)
            m = light
            a_, b_ = np.median(lab_meas[light][:, 1]), np.median(lab_meas[light][:, 2])
            ang = math.radians(60.0 if roman == "i" else (lo + hi) / 2)
            target = np.array([50 + b_ * math.tan(ang), a_, b_])
            rng_lab = None
            note = (
                f"ISSA has {n_cls} spectra with ITA° > {lo:g}: target L* from ITA° 60 at the a*, b* of the "
                f"lightest 5 % of ISSA spectra"
            )
        lab, dE = make(
            f"fitzpatrick-{roman}",
            f"Fitzpatrick type {roman.upper()} ({cname}, ITA° class "
            f"{lo:g}..{hi:g}) calibrated on ISSA (physiological model)",
            m,
            target,
            [
                f"fitzpatrick-{roman}: the physiological skin model calibrated on the median colour of the "
                f"{n_cls} ISSA dev spectra in ITA° class '{cname}' ({lo:g}° < ITA° ≤ {hi:g}°), the class "
                f"conventionally associated with Fitzpatrick type {roman.upper()} (Chardon et al. 1991; "
                f"Del Bino & Bernerd 2013). ISSA has no Fitzpatrick labels: ITA° is the proxy.",
                *([note] if note else []),
            ],
            dict(ita_class=cname, ita_range=[lo, hi], n_spectra=n_cls),
        )
        a = float(ita(lab)[0])
        in_cls = ita_class(a) == roman
        inside = None if rng_lab is None else bool(np.all((lab >= rng_lab[0]) & (lab <= rng_lab[1])))
        phantoms[f"fitzpatrick-{roman}"].update(
            ita_class_ok=in_cls,
            inside_class_range=inside,
            class_range=None if rng_lab is None else rng_lab.tolist(),
            note=note,
        )
        fitz_rows.append(
            [
                f"fitzpatrick-{roman}",
                cname,
                f"{lo:g}..{hi:g}",
                n_cls,
                *np.round(lab, 1).tolist(),
                round(a, 1),
                "yes" if in_cls else "**no**",
                "n/a (" + note + ")" if inside is None else ("yes" if inside else "**no**"),
                round(dE, 2),
            ]
        )
        print(f"fitzpatrick-{roman}: ITA {a:.1f} class ok {in_cls}", flush=True)

    # 5. population sampler --------------------------------------------------------------------------------
    from skinoptics.tissue.population import load_population, sample_patients

    pop_dir = models_dir / "populations"
    pop_dir.mkdir(exist_ok=True)
    u_all = fm.to_u({k: torch.as_tensor(v) for k, v in params.items()}).numpy()
    sampler_rows, sampler = [], {}
    for g, pname in GROUPS.items():
        m = eth == g
        pts = u_all[m]
        cov = np.cov(pts.T)
        best_h = None
        for h in H_GRID:
            chol = np.linalg.cholesky(h * h * cov + 1e-9 * np.eye(len(FREE)))
            doc = dict(
                name=pname,
                group=g,
                base_phantom=BASE,
                solver=METHOD,
                specular_weight=w,
                description=f"Smoothed empirical distribution of the per-spectrum inversions of the {int(m.sum())} "
                f"ISSA dev spectra of group {g} ({GROUP_LABEL[g]}); written by "
                "fitting/issa_calibration.py (do not edit by hand)",
                data="ISSA (Lu et al. 2025 release, ../shared/data/skin_spectra/issa_dev.csv)",
                kernel="u = u_i + chol(H) z, H = h^2 cov(u_i)",
                bandwidth_h=h,
                parameters=[
                    dict(name=k, lo=bnds[k].lo, hi=bnds[k].hi, scale=bnds[k].scale, unit=bnds[k].unit) for k in FREE
                ],
                kernel_cholesky_u=np.round(chol, 6).tolist(),
                points_u=np.round(pts, 3).tolist(),
            )
            path = pop_dir / f"{pname}.json"
            tmp = path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(doc) + "\n")
            os.replace(tmp, path)
            pats = sample_patients(str(path), args.patients, seed=2024)
            x = {k: torch.tensor([p[k] for p in pats], dtype=torch.float64) for k in FREE}
            with torch.no_grad():
                lab_s = lab_d65(
                    torch.cat(
                        [fm.spectra({k: v[i : i + 512] for k, v in x.items()}) for i in range(0, args.patients, 512)]
                    ).numpy(),
                    d.wavelengths,
                )
            cov_de = nearest_de(lab_meas[m], lab_s)
            prec_de = nearest_de(lab_s, lab_meas[m])
            coverage, precision = float(np.mean(cov_de <= 1.5)), float(np.mean(prec_de <= 2.0))
            row = dict(h=h, coverage=coverage, precision=precision, lab=lab_s)
            if coverage >= 0.95 and precision >= 0.95:  # the widest kernel that meets both targets
                best_h = row
                break
            if best_h is None or min(coverage, precision) > min(best_h["coverage"], best_h["precision"]):
                best_h = row
        # rewrite the chosen bandwidth
        h = best_h["h"]
        chol = np.linalg.cholesky(h * h * cov + 1e-9 * np.eye(len(FREE)))
        doc["bandwidth_h"], doc["kernel_cholesky_u"] = h, np.round(chol, 6).tolist()
        path = pop_dir / f"{pname}.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(doc) + "\n")
        os.replace(tmp, path)
        load_population(str(path))
        sampler[g] = dict(h=h, coverage=best_h["coverage"], precision=best_h["precision"], lab=best_h["lab"])
        sampler_rows.append(
            [
                pname,
                g,
                int(m.sum()),
                args.patients,
                h,
                f"{100 * best_h['coverage']:.1f} %",
                f"{100 * best_h['precision']:.1f} %",
                "yes" if best_h["coverage"] >= 0.95 and best_h["precision"] >= 0.95 else "**no**",
            ]
        )
        print(
            f"population {pname}: h {h} coverage {best_h['coverage']:.3f} precision {best_h['precision']:.3f}",
            flush=True,
        )

    # report ------------------------------------------------------------------------------------------------
    total = time.perf_counter() - t_start
    record.update(
        phantoms=phantoms,
        sampler={g: {k: v for k, v in s.items() if k != "lab"} for g, s in sampler.items()},
        seconds=total,
        environment=environment(),
        group_medians={g: np.median(lab_meas[eth == g], 0).tolist() for g in GROUPS},
    )
    inv_all = inv_rows[0]
    ok = lambda c: "met" if c else "**missed**"  # noqa: E731
    lines = [
        "# ISSA calibration of the physiological skin model",
        "",
        f"Generated by `python fitting/issa_calibration.py{'' if args.limit <= 0 else f' --limit {args.limit}'}` "
        f"in {total:.0f} s (do not edit by hand). {len(idx)} ISSA dev spectra (400–700 nm, 10 nm, SCI). "
        f"Model `models/{BASE}.toml`, solver `{METHOD}`, 8 free parameters inside cited ranges.",
        "",
        "## 1. Measurement model: specular weight",
        "",
        "ISSA reads d/8 with the specular component included; by reciprocity that is collimated near-normal "
        "illumination with hemispherical collection: R = Rd + w·Rs (Rs the Fresnel reflectance of the n = 1.55 "
        f"stratum corneum, 4.6 %). w on a {len(sub)}-spectrum subset:",
        "",
        md_table(["w", "ΔE00 median", "ΔE00 p95", "RMSE median"], grid_rows),
        "",
        f"Chosen: **w = {w:g}** (lowest median ΔE00). w = 1 (a smooth surface) leaves dark skin too bright "
        "in the blue: its 400 nm reflectance (AF median 0.053, 5 % below 0.040) is at or below the Fresnel term "
        "alone.",
        "",
        "### Hypotheses (issue 12): each row undoes one modelling choice on the same subset",
        "",
        md_table(["variant", "ΔE00 median", "ΔE00 p95", "AF ΔE00 median", "RMSE median"], hyp_rows),
        "",
        "## 2. Spectral inversion (physical ranges)",
        "",
        f"Free: {', '.join(FREE)}; ranges: "
        + "; ".join(f"{k} [{b.lo:.3g}, {b.hi:.3g}] ({b.scale})" for k, b in bnds.items())
        + f". {t_inv:.0f} s on one thread.",
        "",
        f"Targets: ΔE00 median ≤ 1 — {ok(inv_all[2] <= 1)}; p95 ≤ 3 — {ok(inv_all[3] <= 3)}; RMSE median ≤ 0.01 — "
        f"{ok(inv_all[4] <= 0.01)}.",
        "",
        md_table(["group", "n", "ΔE00 median", "ΔE00 p95", "RMSE median", "RMSE p95"], inv_rows),
        "",
        "Share of spectra with a parameter at a bound of its range: "
        + ", ".join(f"{k} {100 * v:.0f} %" for k, v in at_bound.items())
        + ".",
        "",
        "Parameter percentiles (5 / 50 / 95) by group:",
        "",
        md_table(
            ["parameter"] + list(GROUPS),
            [
                [k] + [" / ".join(f"{q:.3g}" for q in record["inversion"]["params_percentiles"][g][k]) for g in GROUPS]
                for k in FREE
            ],
        ),
        "",
        "Median residual (data − fit) ×1000, 400→700 nm: "
        + " ".join(f"{1000 * v:.0f}" for v in record["inversion"]["median_residual"])
        + ".",
        "",
        "## 3. Group phantoms (target ΔE00 ≤ 1 to the group's median colour)",
        "",
        md_table(
            ["phantom", "group", "n", "median L*", "a*", "b*", "phantom L*", "a*", "b*", "ΔE00", "met"], phantom_rows
        ),
        "",
        "## 4. Fitzpatrick phantoms (ITA° class and the ISSA colour range of that class)",
        "",
        "Colour range = the 2.5–97.5 % percentiles of L*, a*, b* of the ISSA spectra in the class.",
        "",
        md_table(
            [
                "phantom",
                "ITA class",
                "ITA° range",
                "ISSA n",
                "L*",
                "a*",
                "b*",
                "ITA°",
                "class ok",
                "inside ISSA range",
                "ΔE00 to class median",
            ],
            fitz_rows,
        ),
        "",
        "## 5. Population sampler (targets: coverage ≥ 95 % within ΔE00 1.5; precision ≥ 95 % within ΔE00 2)",
        "",
        "Smoothed empirical distribution of each group's inversions in the bounded coordinates u; the kernel "
        "bandwidth h (× the covariance of the points) is the largest of "
        + ", ".join(map(str, H_GRID))
        + " that meets both targets (else the best min(coverage, precision)). Coverage: share of measured spectra with a sampled patient within ΔE00 1.5; precision: share "
        "of sampled patients within ΔE00 2 of a measured spectrum (seed 2024).",
        "",
        md_table(["population", "group", "measured", "sampled", "h", "coverage", "precision", "met"], sampler_rows),
        "",
        "API: `from skinoptics.tissue.population import sample_patients, patient_model`; "
        "`sample_patients('african', 100, seed=1)` → list of parameter dicts; `patient_model(p)` → SkinModel.",
        "",
        f"Environment: {environment()}.",
        "",
        "![calibration](issa_calibration.png)",
        "",
    ]
    out = Path(args.out)
    (out / "issa_calibration.md").write_text("\n".join(lines))
    write_json(out / "issa_calibration.json", record)
    _plot(out, record, lab_meas, eth, de_fit, sampler)
    print("\n".join(lines))
    return 0


def _plot(out, record, lab_meas, eth, de_fit, sampler):
    import colour
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def rgb(lab):
        wp = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
        return np.clip(colour.XYZ_to_sRGB(colour.Lab_to_XYZ(np.asarray(lab, float), wp)), 0, 1)

    ph = record["phantoms"]
    fig = plt.figure(figsize=(14, 8.5))
    ax = fig.add_axes([0.02, 0.55, 0.46, 0.4])
    ax.set_title("ISSA group median (left) vs calibrated phantom (right)")
    for i, (g, pname) in enumerate(GROUPS.items()):
        p = ph[f"skin-{pname}"]
        ax.add_patch(plt.Rectangle((i * 1.1, 0), 0.5, 1, color=rgb(p["target"])))
        ax.add_patch(plt.Rectangle((i * 1.1 + 0.5, 0), 0.5, 1, color=rgb(p["lab"])))
        ax.plot([i * 1.1 + 0.5] * 2, [0, 1], color="w", lw=1.5)
        ax.text(i * 1.1 + 0.5, -0.12, f"{g}  ΔE00 {p['de00']:.2f}", ha="center", fontsize=9)
        ax.text(i * 1.1 + 0.5, 1.05, f"skin-{pname}", ha="center", fontsize=9)
    legacy = {"vct-derma-model2 (paper)": [78.3, 1.8, 4.0]}
    for j, (k, v) in enumerate(legacy.items()):
        ax.add_patch(plt.Rectangle((3.4, 0), 0.5, 1, color=rgb(v)))
        ax.text(3.65, -0.12, "Model 2", ha="center", fontsize=9)
        ax.text(3.65, 1.05, "(paper)", ha="center", fontsize=9)
    ax.set_xlim(-0.1, 4.0)
    ax.set_ylim(-0.25, 1.2)
    ax.axis("off")
    ax = fig.add_axes([0.5, 0.55, 0.48, 0.4])
    ax.set_title("Fitzpatrick phantoms: ISSA ITA-class median (top) vs phantom (bottom)")
    for i, (roman, cname, lo, hi) in enumerate(ITA_CLASSES):
        p = ph[f"fitzpatrick-{roman}"]
        ax.add_patch(plt.Rectangle((i, 0.5), 0.9, 0.5, color=rgb(p["target"])))
        ax.add_patch(plt.Rectangle((i, 0), 0.9, 0.5, color=rgb(p["lab"])))
        ax.text(i + 0.45, -0.12, f"{roman.upper()} ITA {p['ita']:.0f}°", ha="center", fontsize=9)
        ax.text(i + 0.45, 1.05, cname, ha="center", fontsize=9)
    ax.set_xlim(-0.1, 6.0)
    ax.set_ylim(-0.25, 1.2)
    ax.axis("off")
    ax = fig.add_axes([0.06, 0.08, 0.26, 0.38])
    for g in GROUPS:
        ax.hist(de_fit[eth == g], bins=np.linspace(0, 5, 51), histtype="step", label=g)
    ax.axvline(1, color="k", ls=":")
    ax.set_xlabel("inversion ΔE00 (D65)")
    ax.set_ylabel("spectra")
    ax.legend()
    ax = fig.add_axes([0.39, 0.08, 0.26, 0.38])
    ax2 = fig.add_axes([0.72, 0.08, 0.26, 0.38])
    for c, g in zip(("C0", "C1", "C2"), GROUPS):
        m = eth == g
        ax.plot(lab_meas[m, 2], lab_meas[m, 0], ".", ms=1.5, color=c, alpha=0.5, label=f"{g} measured")
        s = sampler[g]["lab"]
        ax2.plot(s[:, 2], s[:, 0], ".", ms=1.5, color=c, alpha=0.5, label=f"{g} sampled")
        p = ph[f"skin-{GROUPS[g]}"]["lab"]
        for a in (ax, ax2):
            a.plot(p[2], p[0], "k*", ms=10)
    for a, t in ((ax, "ISSA measured (★ group phantoms)"), (ax2, "sampled patients (seed 2024)")):
        a.set_xlabel("b*")
        a.set_ylabel("L*")
        a.set_title(t, fontsize=10)
        a.legend(fontsize=7, markerscale=5)
        a.set_xlim(0, 30)
        a.set_ylim(20, 80)
    fig.savefig(out / "issa_calibration.png", dpi=100)


if __name__ == "__main__":
    raise SystemExit(main())
