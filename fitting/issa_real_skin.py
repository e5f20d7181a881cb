"""Real skin: fit the ISSA in-vivo spectra (../shared/data/skin_spectra/issa_dev.csv) with the layered model.

Run: ``python fitting/issa_real_skin.py [--limit N] [--data PATH]`` (the 4,247 spectra take several minutes on one
core). Writes ``fitting/issa_real_skin.md``, ``.json`` and ``issa_real_skin.png``. Without the data file it prints
a skip message and exits 0 (the data room is not part of a user's clone).

Model: VCT-Derma Model 2, Kubelka-Munk, collimated illumination, specular included (ISSA spectra are SCI: the
solver's normal-incidence Fresnel reflectance is added). Free: epidermal melanin, blood, SO2, a scale and a
power-law slope change on the scattering of every layer, and the dermis's baseline (background) absorption, in two
configurations (:data:`CONFIGS`). The free set was chosen on a 200-spectrum subset among about ten tried (melanin
type, carotene, epidermal and dermal thickness, offsets, diffuse illumination, diffusion solver): without a
scattering-slope change none reached RMSE 0.017.

Metrics per spectrum: RMSE of the reflectance over 400–700 nm, and CIEDE2000 between measured and fitted spectra
under D65 with the CIE 1931 2° observer (colour-science ``sd_to_XYZ`` integration, ``delta_E`` "CIE 2000").
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from common import HERE, environment, md_table, stats, write_json  # noqa: E402

#: Two configurations. "physical": every parameter inside its documented physiological range (scattering slope
#: change |Δb| ≤ 1, i.e. an effective power-law exponent that stays positive). "flexible": the scattering scale and
#: slope may leave it (down to 5 % of the phantom's scattering, Δb down to −3: scattering that *rises* with λ,
#: which tissue does not do). The flexible fit shows how far a spectral-shape correction closes the gap; its
#: parameters are not physiological.
CONFIGS = {
    "physical": dict(free=("epidermal_melanin", "blood", "so2", "scattering_scale", "scattering_slope",
                           "dermis.baseline"),
                     bounds={"dermis.baseline": (0.01, 10.0, "log"), "scattering_slope": (-1.0, 1.0)}),
    "flexible": dict(free=("epidermal_melanin", "blood", "so2", "scattering_scale", "scattering_slope",
                           "dermis.baseline"),
                     bounds={"dermis.baseline": (0.01, 10.0, "log"), "scattering_scale": (0.05, 3.0, "log"),
                             "scattering_slope": (-3.0, 3.0)}),
}
#: Literature ranges used for the plausibility check (epidermal melanosome volume fraction, Jacques 1998:
#: light 1.3–6.3 %, moderate 11–16 %, dark 18–43 %).
MELANIN_LITERATURE = {"CA": (0.013, 0.063), "CN": (0.013, 0.16), "AF": (0.11, 0.43)}


def delta_e00_d65(r1: np.ndarray, r2: np.ndarray, wavelengths: np.ndarray) -> np.ndarray:
    """CIEDE2000 between reflectance spectra ``(N, L)`` under D65, CIE 1931 2° (colour-science)."""
    import colour

    shape = colour.SpectralShape(float(wavelengths[0]), float(wavelengths[-1]),
                                 float(wavelengths[1] - wavelengths[0]))
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    ill = colour.SDS_ILLUMINANTS["D65"].copy().align(shape)
    wp = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    labs = []
    for r in (r1, r2):
        xyz = colour.msds_to_XYZ(np.asarray(r, float), cmfs, ill, method="Integration", shape=shape) / 100.0
        labs.append(colour.XYZ_to_Lab(xyz, wp))
    return np.asarray(colour.delta_E(labs[0], labs[1], method="CIE 2000"))


def main(argv=None) -> int:
    from skinoptics.inversion import fit_spectra
    from skinoptics.inversion.data import issa_path, load_issa
    from skinoptics.tissue import load_phantom

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="ISSA CSV (default ../shared/data/skin_spectra/issa_dev.csv)")
    ap.add_argument("--limit", type=int, default=0, help="fit only the first N spectra (0 = all)")
    ap.add_argument("--starts", type=int, default=1)
    ap.add_argument("--max-iter", type=int, default=30)
    ap.add_argument("--out", default=str(HERE), help="output folder")
    args = ap.parse_args(argv)
    if issa_path(args.data) is None:
        print(f"skipped: ISSA spectra not found ({args.data or '../shared/data/skin_spectra/issa_dev.csv'})")
        return 0
    torch.set_num_threads(1)
    d = load_issa(args.data)
    n = len(d.reflectance) if args.limit <= 0 else min(args.limit, len(d.reflectance))
    y = torch.tensor(d.reflectance[:n], dtype=torch.float64)
    wl = torch.tensor(d.wavelengths, dtype=torch.float64)
    model = load_phantom("vct-derma-model2")
    eth, site = d.ethnicity[:n], d.body_site[:n]
    head = ["group", "n", "RMSE median", "RMSE p95", "ΔE00 median", "ΔE00 p95"]
    lines = ["# Real skin: ISSA in-vivo spectra", "",
             f"Generated by `python fitting/issa_real_skin.py{'' if args.limit <= 0 else f' --limit {args.limit}'}` "
             "(do not edit by hand).", "",
             f"{n} spectra (400–700 nm, 10 nm, specular included). Model: VCT-Derma Model 2, Kubelka-Munk, "
             "collimated, solver specular added (normal-incidence Fresnel). Two configurations (see the script): "
             "**physical** keeps every parameter in its documented range; **flexible** lets the scattering scale "
             "and slope leave it (scattering that rises with wavelength), which tissue does not do.", ""]
    summaries, results = {}, {}
    for cname, cfg in CONFIGS.items():
        t0 = time.perf_counter()
        res = fit_spectra(y, wl, model, cfg["free"], bounds=cfg["bounds"], illumination="collimated",
                          specular="included", n_starts=args.starts, lut_size=4096, max_iter=args.max_iter,
                          chunk_size=1024, progress=True)
        seconds = time.perf_counter() - t0
        rmse = res.rmse.numpy()
        de = delta_e00_d65(d.reflectance[:n], res.spectra.numpy(), d.wavelengths)
        results[cname] = (res, rmse, de)

        def group_rows(keys, rmse=rmse, de=de):
            rows = []
            for g in ["all"] + sorted(set(keys)):
                m = np.ones(n, bool) if g == "all" else keys == g
                rm, rp = stats(rmse[m])
                dm, dp = stats(de[m])
                rows.append([g, int(m.sum()), rm, rp, dm, dp])
            return rows

        par_rows = []
        for g in sorted(set(eth)):
            m = eth == g
            mel = res.params["epidermal_melanin"].numpy()[m]
            bl = res.params["blood"].numpy()[m]
            lo, hi = MELANIN_LITERATURE.get(g, (float("nan"), float("nan")))
            inside = float(np.mean((mel >= lo) & (mel <= hi))) if np.isfinite(lo) else float("nan")
            par_rows.append([g, int(m.sum()), *(np.percentile(mel, [5, 50, 95]).round(4).tolist()),
                             f"{lo:g}–{hi:g}", f"{100 * inside:.0f} %",
                             *(np.percentile(bl, [5, 50, 95]).round(4).tolist())])
        ident = {k: float(v.double().mean()) for k, v in res.identifiable.items()}
        at_bound = {}
        for k, v in res.params.items():
            bd = _bound(k, cfg["bounds"])
            s_ = bd.to_unit(v)
            at_bound[k] = float(((s_ < 1e-3) | (s_ > 1 - 1e-3)).double().mean())
        summary = dict(n=n, seconds=seconds, rmse=stats(rmse), de00=stats(de), identifiable_fraction=ident,
                       at_bound_fraction=at_bound, median_residual=res.residual.median(0).values.tolist(),
                       free=cfg["free"], bounds=cfg["bounds"],
                       params_median={k: float(v.median()) for k, v in res.params.items()})
        summaries[cname] = summary
        ok = (summary["de00"][0] <= 1, summary["de00"][1] <= 3, summary["rmse"][0] <= 0.01)
        lines += [f"## Configuration '{cname}'", "",
                  f"Free: {', '.join(cfg['free'])}; bounds overridden: {cfg['bounds']}. Fitted in {seconds:.0f} s "
                  "on one thread.", "",
                  f"Targets: ΔE00 ≤ 1 median — {'met' if ok[0] else '**missed**'}; ΔE00 ≤ 3 p95 — "
                  f"{'met' if ok[1] else '**missed**'}; RMSE ≤ 0.01 median — {'met' if ok[2] else '**missed**'}.",
                  "", "### Fit residual by ethnicity", "", md_table(head, group_rows(eth)), "",
                  "### Fit residual by body site", "", md_table(head, group_rows(site)), "",
                  "### Recovered parameters by ethnicity", "",
                  md_table(["ethnicity", "n", "melanin p5", "melanin median", "melanin p95",
                            "literature (Jacques 1998)", "share inside", "blood p5", "blood median", "blood p95"],
                           par_rows), "",
                  "Share of spectra at a bound of the range (within 1e-3 in σ(u)): " +
                  ", ".join(f"{k} {100 * v:.0f} %" for k, v in at_bound.items()) + ".", "",
                  "Share flagged identifiable: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in ident.items()) + ".",
                  "", "Median residual (data − fit) per wavelength ×1000, 400→700 nm: " +
                  " ".join(f"{1000 * v:.0f}" for v in summary["median_residual"]) + ".", "",
                  "Parameter medians: " + ", ".join(f"{k} {v:.4g}" for k, v in summary["params_median"].items()) +
                  ".", ""]
    lines += ["Blood is the volume fraction of the phantom's two blood nets (80 µm + 170 µm), not a whole-dermis "
              "average; whole-dermis literature values (0.2–7 %) correspond to a net fraction a few times larger. "
              "The CN range is our choice (light to moderately pigmented, Jacques 1998 classes).", "",
              f"Environment: {environment()}.", "", "![ISSA fits (flexible configuration)](issa_real_skin.png)", ""]
    from pathlib import Path
    out = Path(args.out)
    (out / "issa_real_skin.md").write_text("\n".join(lines))
    write_json(out / "issa_real_skin.json", summaries)
    res, rmse, de = results["flexible"]
    _plot(out, d, res, rmse, de, n)
    print("\n".join(lines))
    return 0


def _bound(k, bounds):
    from skinoptics.inversion import PARAMETERS, Bound
    if k in bounds:
        return Bound(*bounds[k])
    return PARAMETERS[k]


def _plot(out, d, res, rmse, de, n):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    order = np.argsort(rmse)
    for q, c in ((0.5, "C0"), (0.95, "C3")):
        i = order[int(q * (n - 1))]
        ax[0].plot(d.wavelengths, d.reflectance[i], c + "-", label=f"data (RMSE p{int(q * 100)})")
        ax[0].plot(d.wavelengths, res.spectra[i].numpy(), c + "--", label="fit")
    ax[0].set_xlabel("wavelength [nm]")
    ax[0].set_ylabel("reflectance (SCI)")
    ax[0].legend(fontsize=7)
    ax[1].hist(de, bins=50)
    ax[1].set_xlabel("ΔE00 (D65)")
    eth = d.ethnicity[:n]
    for g in sorted(set(eth)):
        m = eth == g
        ax[2].loglog(res.params["epidermal_melanin"].numpy()[m], res.params["blood"].numpy()[m], ".", ms=2, label=g)
    ax[2].set_xlabel("epidermal melanin")
    ax[2].set_ylabel("blood (blood nets)")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "issa_real_skin.png", dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
