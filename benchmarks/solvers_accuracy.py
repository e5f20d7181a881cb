"""Accuracy of the analytic solvers against Monte Carlo: MCML's published cases and the 20 layered dev stacks.

Run from the repository root::

    python benchmarks/solvers_accuracy.py            # writes docs/accuracy.md and benchmarks/solvers_accuracy.json

Nothing is fitted here: every model is evaluated as implemented and compared with the reference values.
The dev set (../shared/data/reference/mcml_layered_dev.json) is a test set; it is skipped with a note if absent.
"""

from __future__ import annotations

import json
import math
import platform
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinoptics.solvers import reflectance  # noqa: E402
from skinoptics.solvers.diffusion import diffusion_radial_binned, dipole_total_reflectance  # noqa: E402
from skinoptics.solvers.labels import DIFFUSION_BAR, FAST_BAR, SOLVER_LABELS  # noqa: E402
from skinoptics.tissue.properties import OpticalProperties  # noqa: E402

F64 = torch.float64
DEV = ROOT.parent / "shared" / "data" / "reference" / "mcml_layered_dev.json"

# (label, method, options)
MODELS = [
    ("KM, Star mapping (default)", "km", {}),
    ("KM, path-length mapping", "km", {"mapping": "pathlength"}),
    ("KM, classic mapping", "km", {"mapping": "classic"}),
    ("KM, calibrated mapping (fit to own adding-doubling)", "km", {"mapping": "calibrated"}),
    ("δ-P1 diffusion, Fresnel steps (default)", "diffusion", {}),
    ("δ-P1 diffusion, Aronson steps", "diffusion", {"interface": "aronson"}),
    ("adding-doubling (8 nodes/segment)", "adding-doubling", {}),
    ("adding-table (6 streams, tabulated)", "adding-table", {}),
]

# MCML manual (Wang & Jacques 1992/1995), verification section; lengths in mm, coefficients in 1/mm.
PUBLISHED = [
    dict(
        name="MCML table 6.1: slab (van de Hulst)",
        layers=[(1.0, 9.0, 0.75, 1.0, 0.2)],
        n_above=1.0,
        n_below=1.0,
        Rd=0.09734,
        Rd_se=0.00035,
        Tt=0.66096,
        Tt_se=0.0002,
    ),
    dict(
        name="MCML table 6.2: semi-infinite, n=1.5, g=0 (Giovanelli 0.2600), Rd + specular",
        layers=[(1.0, 9.0, 0.0, 1.5, math.inf)],
        n_above=1.0,
        n_below=1.0,
        Rd=0.2600,
        Rd_se=0.0008,
        Tt=None,
        Tt_se=None,
        total=True,
    ),
    dict(
        name="MCML table 6.6/6.7: three layers",
        layers=[(0.1, 10.0, 0.9, 1.37, 1.0), (0.1, 1.0, 0.0, 1.37, 1.0), (0.2, 1.0, 0.7, 1.37, 2.0)],
        n_above=1.0,
        n_below=1.0,
        Rd=0.2375,
        Rd_se=None,
        Tt=0.0965,
        Tt_se=None,
    ),
]


def label_key(method, opt):
    """The user-selectable solver name a MODELS row is (None for a non-default option)."""
    if method == "km" and opt == {"mapping": "calibrated"}:
        return "km-calibrated"
    return method if not opt else None


def stack(layers, n_above, n_below):
    arr = np.array(layers, dtype=float)
    t = lambda c: torch.tensor(arr[None, :, c], dtype=F64)  # noqa: E731
    return OpticalProperties.from_tensors(t(0), t(1), t(2), t(3), torch.tensor(arr[:, 4], dtype=F64), n_above, n_below)


def dev_stack(case):
    L = case["layers"]
    return stack(
        [(l["mua_per_mm"], l["mus_per_mm"], l["g"], l["n"], l["thickness_mm"]) for l in L],
        case["n_above"],
        case["n_below"],
    )


def published_rows():
    rows = []
    for c in PUBLISHED:
        p = stack(c["layers"], c["n_above"], c["n_below"])
        for label, method, opt in MODELS:
            r = reflectance(p, method, "collimated", **opt)
            rd = float(r.diffuse + r.specular) if c.get("total") else float(r.diffuse)
            rows.append(
                dict(case=c["name"], model=label, Rd=rd, Rd_ref=c["Rd"], Tt=float(r.transmittance), Tt_ref=c["Tt"])
            )
        if len(c["layers"]) == 1 and math.isinf(c["layers"][0][4]):
            mua, mus, g, n, _ = c["layers"][0]
            rd = float(
                dipole_total_reflectance(torch.tensor(mua, dtype=F64), torch.tensor(mus * (1 - g), dtype=F64), n)
            )
            if c.get("total"):
                rd += ((n - 1) / (n + 1)) ** 2
            rows.append(
                dict(
                    case=c["name"],
                    model="Farrell dipole (semi-infinite only)",
                    Rd=rd,
                    Rd_ref=c["Rd"],
                    Tt=None,
                    Tt_ref=None,
                )
            )
    return rows


def dev_results(cases):
    out = {}
    for label, method, opt in MODELS:
        rd = np.array([float(reflectance(dev_stack(c), method, "collimated", **opt).diffuse) for c in cases])
        out[label] = rd
    return out


def radial_errors(cases, scale_to=None):
    """Diffusion radial profile vs MCML, per case: L1 error fraction and median |rel| error over 0.1–2 mm.

    ``scale_to``: optional per-case totals; the δ-P1 profile is then rescaled to integrate to them (shape test).
    """
    res = []
    for i, c in enumerate(cases):
        mc = np.array(c["radial_reflectance_per_mm2"])
        dr = c["radial_bin_mm"]
        nb = mc.size - 1  # MCML's last radial bin collects everything beyond the grid
        edges = torch.arange(nb + 1, dtype=F64) * dr
        prof = diffusion_radial_binned(dev_stack(c), edges)[0].numpy()
        if scale_to is not None:
            prof = prof * scale_to[i] / float(reflectance(dev_stack(c), "diffusion").diffuse)
        mc = mc[:nb]
        area = np.pi * (edges[1:] ** 2 - edges[:-1] ** 2).numpy()
        l1 = float(np.sum(np.abs(prof - mc) * area) / np.sum(mc * area))
        rho_mid = (edges[1:] + edges[:-1]).numpy() / 2
        sel = (rho_mid >= 0.1) & (rho_mid <= 2.0) & (mc > 0)
        med = float(np.median(np.abs(prof[sel] / mc[sel] - 1)))
        first = (float(prof[0]), float(mc[0]))
        res.append(dict(case=c["name"], l1=l1, median_rel_0p1_2mm=med, first_bin=first))
    return res


def fmt(x, nd=4):
    return "–" if x is None else f"{x:.{nd}f}"


def main():
    lines = [
        "# Accuracy of the analytic solvers",
        "",
        "Generated by `python benchmarks/solvers_accuracy.py` (do not edit by hand). All numbers: collimated normal",
        "incidence, Rd = diffuse reflectance with the specular reflection excluded (MCML's convention),",
        "Tt = total transmittance. Relative error = model/MC − 1. Nothing in the solvers is fitted to any of these",
        'references. The one fitted model, KM\'s `mapping="calibrated"`, was fitted only to random skin-like stacks',
        "solved by the project's own adding-doubling solver (`benchmarks/km_calibration_data.py`,",
        "`benchmarks/km_calibration_fit.py`; form, coefficients, training box and validity range in",
        "`skinoptics/solvers/kubelka_munk.py`); the dev stacks below are a test set for it.",
        "",
        f"Environment: Python {platform.python_version()}, torch {torch.__version__}, float64.",
        "",
        "## MCML published verification cases",
        "",
        "Parameters (mm, 1/mm): 6.1 μa 1, μs 9, g 0.75, d 0.2, n 1 (matched); 6.2 semi-infinite μa 1, μs 9, g 0,",
        "n 1.5 (albedo 0.9, Giovanelli's value 0.2600, MCML 0.2608) — compared as Rd + specular (0.04): with that",
        "reading adding-doubling gives 0.2599, with Rd alone 0.2199, so the published figure includes the specular",
        "reflection; 6.6/6.7 the three-layer sample of the MCML",
        "distribution (n 1.37; μa 0.1/0.1/0.2, μs 10/1/1, g 0.9/0/0.7, d 1/1/2 mm; air above and below). The Rd",
        "and Tt figures of 6.6/6.7 are quoted from the project brief; we could not re-read the table itself.",
        "",
        "| case | model | Rd | MC Rd | rel. err | Tt | MC Tt | rel. err |",
        "|---|---|---|---|---|---|---|---|",
    ]
    pub = published_rows()
    for r in pub:
        e_rd = r["Rd"] / r["Rd_ref"] - 1
        e_t = None if r["Tt"] is None or r["Tt_ref"] is None else r["Tt"] / r["Tt_ref"] - 1
        lines.append(
            f"| {r['case']} | {r['model']} | {fmt(r['Rd'])} | {fmt(r['Rd_ref'])} | {e_rd:+.1%} | "
            f"{fmt(r['Tt'])} | {fmt(r['Tt_ref'])} | {'–' if e_t is None else f'{e_t:+.1%}'} |"
        )
    record = dict(published=pub)
    if DEV.exists():
        cases = json.loads(DEV.read_text())["cases"]
        mc = np.array([c["diffuse_reflectance"] for c in cases])
        se = np.array([c["diffuse_reflectance_se"] for c in cases])
        dev = dev_results(cases)
        lines += [
            "",
            "## The 20 layered dev stacks (MCML 1.2.2, per-layer n, air above and below)",
            "",
            f"Source: `../shared/data/reference/mcml_layered_dev.json`. MC standard error of Rd: median "
            f"{np.median(se / mc):.2%} relative. Bars (issue 14): diffusion ≤ {DIFFUSION_BAR[0]:.0%} median, "
            f"≤ {DIFFUSION_BAR[1]:.0%} p95; fast modes and the reference ≤ {FAST_BAR[0]:.0%} / {FAST_BAR[1]:.0%}. "
            "A solver that misses its bar is labelled *comparison only* in the CLI help "
            "(`skinoptics.solvers.labels`), except km-calibrated, the best Kubelka-Munk mode and default (*below bar*). "
            "adding-table's layer operators are tabulated from the project's own doubling of single layers "
            "(`fitting/adding_table.py`), never from stacks or MCML data; its held-out error against adding-doubling "
            "is in `benchmarks/adding_table.md`.",
            "",
            "| model | median abs. rel. err Rd | p95 | max | mean signed | meets bar | label |",
            "|---|---|---|---|---|---|---|",
        ]
        summary = {}
        methods = {label: label_key(m, o) for label, m, o in MODELS}
        for label, rd in dev.items():
            e = rd / mc - 1
            a = np.abs(e)
            med, p95 = float(np.median(a)), float(np.percentile(a, 95))
            key = methods[label]
            tgt = DIFFUSION_BAR if label.startswith("δ-P1") else FAST_BAR
            ok = "yes" if (med <= tgt[0] and p95 <= tgt[1]) else "**no**"
            tag = SOLVER_LABELS[key].status if key in SOLVER_LABELS else "option (comparison only)"
            summary[label] = dict(median=med, p95=p95, max=float(a.max()), mean=float(e.mean()), method=key)
            lines.append(f"| {label} | {med:.1%} | {p95:.1%} | {a.max():.1%} | {e.mean():+.1%} | {ok} | {tag} |")
        lines += [
            "",
            "Per stack (relative error of Rd):",
            "",
            "| stack | MC Rd | " + " | ".join(l for l, _, _ in MODELS) + " |",
            "|---|---|" + "---|" * len(MODELS),
        ]
        for i, c in enumerate(cases):
            lines.append(
                f"| {c['name']} | {mc[i]:.4f} | "
                + " | ".join(f"{dev[l][i] / mc[i] - 1:+.1%}" for l, _, _ in MODELS)
                + " |"
            )
        rad = radial_errors(cases)
        l1 = np.array([r["l1"] for r in rad])
        med = np.array([r["median_rel_0p1_2mm"] for r in rad])
        ad_label = [l for l, m, _ in MODELS if m == "adding-doubling"][0]
        rad_s = radial_errors(cases, scale_to=dev[ad_label])
        l1_s = np.array([r["l1"] for r in rad_s])
        med_s = np.array([r["median_rel_0p1_2mm"] for r in rad_s])
        lines += [
            "",
            "### Radial profile Rd(ρ) (δ-P1 diffusion, default)",
            "",
            "Annulus averages over MCML's 0.05 mm bins (0–4.95 mm; MCML's overflow bin dropped). L1 = ∫|ΔRd| 2πρ dρ / Rd_MC.",
            "",
            f"- L1 error: median {np.median(l1):.1%}, p95 {np.percentile(l1, 95):.1%}.",
            f"- median |relative error| over bins with 0.1 ≤ ρ ≤ 2 mm: median over stacks {np.median(med):.1%}, "
            f"p95 {np.percentile(med, 95):.1%}.",
            f"- the same δ-P1 profile rescaled to integrate to the adding-doubling total (a shape test; "
            f"`radial_profile` itself is not rescaled): L1 median {np.median(l1_s):.1%}, p95 "
            f"{np.percentile(l1_s, 95):.1%}; median |rel| 0.1–2 mm: median {np.median(med_s):.1%}, "
            f"p95 {np.percentile(med_s, 95):.1%}.",
            f"- first bin (0–0.05 mm), model vs MC, first stack: {rad[0]['first_bin'][0]:.2f} vs {rad[0]['first_bin'][1]:.2f} /mm²: "
            "δ-P1 cannot reproduce the near-source peak and goes negative there (see known limits).",
            "",
            "| stack | L1 | median rel. 0.1–2 mm |",
            "|---|---|---|",
        ]
        for r in rad:
            lines.append(f"| {r['case']} | {r['l1']:.1%} | {r['median_rel_0p1_2mm']:.1%} |")
        record.update(
            dev_summary=summary,
            dev_rd={k: v.tolist() for k, v in dev.items()},
            mc_rd=mc.tolist(),
            radial=rad,
            radial_scaled_to_ad=rad_s,
        )
    else:
        lines += ["", f"_Dev set not found at {DEV}; skipped._"]
    fit_file = ROOT / "benchmarks" / "data" / "km_calibration_fit.json"
    if fit_file.exists():
        fit = json.loads(fit_file.read_text())
        h, t = fit["heldout"], fit["train"]
        lines += [
            "",
            "## Calibrated KM mapping: its own training data",
            "",
            f"Fitted on {fit['n_train']} random skin-like stacks solved by adding-doubling, checked on "
            f"{fit['n_heldout']} held-out ones of the same distribution (`benchmarks/data/km_calibration_fit.json`;",
            "distribution in `benchmarks/km_calibration_data.py`). |Rd/Rd_AD − 1|:",
            "",
            "| subset | mapping | median | p95 | max |",
            "|---|---|---|---|---|",
        ]
        for name, part in (("training", t), ("held-out", h)):
            for m in ("star", "calibrated"):
                lines.append(
                    f"| {name} | {m} | {part[m]['median']:.1%} | {part[m]['p95']:.1%} | {part[m]['max']:.1%} |"
                )
        lines += ["", "θ = (" + ", ".join(f"{v:.4g}" for v in fit["theta"]) + ")."]
    lines += [
        "",
        "## Known limits",
        "",
        "- Both models are two-stream/diffusion approximations. They degrade where the albedo is low",
        "  (μa ≳ μs', e.g. a melanin-rich epidermis or the 10/mm lesion) and in thin, forward-scattering top",
        "  layers (optical depth ≲ 1 in μs'): the large errors above are all in stacks with such layers.",
        "- In P1 the diffuse scattering coefficient S = ¾μtr − μa is negative where μa > 3μs'; we clip it",
        "  (the layer becomes a pure absorber for diffuse light) so that Rd stays in [0, 1]; this is a source of",
        "  error in exactly those layers.",
        "- The δ-P1 radial profile is wrong within about one transport mean free path of the beam (it can be",
        "  negative in the first 50 µm); it agrees best in the far field of weakly absorbing stacks (see the",
        "  per-stack table). It integrates to the δ-P1 total Rd, so it inherits that total's error.",
        '- Adding-doubling (method="adding-doubling") solves the transport equation and removes most of these',
        "  errors; its remaining error comes from the angular quadrature (8 Gauss nodes per index segment) and",
        "  δ-M truncation, largest in very absorbing, strongly forward-scattering thin layers. It is the slow,",
        "  collimated-only reference (seconds per stack on 2 cores), not a per-pixel solver; it has no radial profile.",
        "- The targets are for the *diffusion* method; it misses them. Adding-doubling meets them (see table);",
        "  it is offered as the accurate third mode.",
        '- KM `mapping="calibrated"` (opt-in; the default stays Star\'s mapping) is a fit of Rd under',
        "  collimated light to the project's own adding-doubling on skin-like stacks; the dev stacks are a",
        "  test set for it (see the tables for how it does). Its K, S are an effective pair for that task,",
        "  not a physical K, S: under diffuse illumination only its K, S part applies, it is not calibrated",
        "  there and its accuracy is unmeasured (use Star's mapping). Only Rd was fitted: its transmittance",
        "  can be worse than Star's (MCML 6.6/6.7 Tt above), and outside the skin-like training box (e.g. the",
        "  g = 0, μs' = 1 /mm layers of 6.6/6.7) it is an extrapolation.",
        "",
    ]
    (ROOT / "docs").mkdir(exist_ok=True)
    (ROOT / "docs" / "accuracy.md").write_text("\n".join(lines))
    (ROOT / "benchmarks" / "solvers_accuracy.json").write_text(json.dumps(record, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
