"""Realism benchmark (issue 20): a classifier two-sample test between 32 × 32 patches of our default renders and
the real PH² dermoscopy dev patches, on 13 transparent patch statistics.

Protocol
--------
- **Ours**: :func:`skinoptics.experiments.lesion_image.render_lesion_image` (the ``skinoptics render`` defaults, so
  whatever the default render path is, is measured) of every library lesion type with an irregular outline on
  ``skin-caucasian``, ``fitzpatrick-ii`` and ``fitzpatrick-iii``, at 0.025 mm/pixel (the PH² pixel size is not
  published; 0.02-0.03 mm is plausible, ../shared/data/dermoscopy/README.md). Patches are cut, as the PH² patches
  were, inside the lesion's bounding box (skin and lesion mixed).
- **Real**: ``../shared/data/dermoscopy/ph2_patches_dev.npz`` (Mendonça et al., IEEE EMBC 2013; 1,996 patches of
  100 images).
- **Features** (:func:`patch_features`, CIELAB D65 of the 8-bit sRGB): mean and std of L*, a*, b*; mean |∇L*|;
  log10 power of L* in four bands of period 2-4, 4-8, 8-16, 16-32 px; corr(L*, a*), corr(L*, b*).
- **Classifier**: scikit-learn ``HistGradientBoostingClassifier``, five folds grouped by source image
  (``StratifiedGroupKFold``); out-of-fold ROC AUC and accuracy. 0.5: the two sets cannot be told apart; 1: always.
  Real against real (the 100 images split in two halves) is the floor.

Usage: ``python benchmarks/realism.py [--label NAME] [--seeds 2] [--out benchmarks/realism.json]``. The JSON keeps one
entry per label (e.g. ``before`` and ``after``) so the before/after table of docs/realism.md reads from one file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from skinoptics.experiments.realism import DATA, PHANTOMS, PITCH_MM, evaluate, render_set

REPO = Path(__file__).resolve().parents[1]


def _tile(patches, n=8, seed=1):
    pick = np.random.default_rng(seed).choice(len(patches), n * n, replace=False)
    p = patches[pick]
    rows = [np.concatenate(list(p[r * n : (r + 1) * n]), 1) for r in range(n)]
    return np.concatenate(rows, 0)


def figure(path: Path, real, ours, label, res) -> None:
    """Real PH² dev patches (left) beside ours (right), 64 random patches each, and the two-sample score."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 4.9))
    s = res["scores"]["all"]
    for ax, img, title in (
        (axes[0], _tile(real), "real: PH² dev patches (Mendonça et al. 2013)"),
        (
            axes[1],
            _tile(ours),
            f"ours ({label}{', --clean' if res.get('clean') else ': skinoptics render defaults'}), 0.025 mm/px",
        ),
    ):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    fig.suptitle(
        f"32 x 32 patches; classifier two-sample test (13 statistics, grouped 5-fold): AUC {s['auc']:.2f}, "
        f"accuracy {s['accuracy']:.2f} (0.5 = indistinguishable)",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


NOTES = """## What the default render now adds (each switchable off: `skinoptics render --clean`)

- **Skin micro-structure** (`skinoptics/tissue/microstructure.py`, cited scales): the dermo-epidermal junction's rete
  ridges (papilla spacing 0.1 mm, rete depth 0.04 mm) set the epidermal thickness and basal melanin per pixel, so
  the faint network of normal skin and the junctional network follow from it; a capillary loop per papilla and a
  subpapillary plexus net; follicular openings with keratin plugs; surface furrows with their shading; hairs
  (melanised shaft and shadow); mm-scale mottling of melanin and blood.
- **Lesion structures drawn by biology** (`skinoptics/tissue/structures.py`): the pigment network lies on the
  rete with a nest field varying its strength; globules have soft raised-cosine profiles and log-uniform sizes;
  streaks wander and taper.
- **The device** (`skinoptics/imaging/device_artefacts.py`): ring-LED ripple and vignetting, Gaussian MTF and
  lateral chromatic aberration (kornia), Bayer RGGB mosaic with photon + read noise and bilinear demosaicing
  (kornia), the colour profile calibrated on the dev patches (`fitting/device_profile.py`: colour matrix, tone
  exponent and blur only, never the tissue), JPEG (kornia's differentiable codec); air bubbles for contact devices.
- **Cross-polarised physics** (`skinoptics/imaging/polarisation.py`, `docs/polarisation.md`): the superficial
  backscatter that keeps its polarisation is rejected with the glare.

Seen in the figure (after): the hairs carry a magenta/green zipper fringe (bilinear demosaicing of a 2-3 px dark
line plus the chromatic aberration), stronger than in the PH² images; lesion borders stay sharp (no lateral
transport yet); our skin lacks the fine grain and keratin specks of real skin (mean |∇L*| 1.2 against 2.2, the
2-4 px band 0.2 against 0.7), and the classifier still separates the sets almost perfectly. The very first
measurement, before this work (old painted structures, clean render), read AUC 1.000, accuracy 0.987.

Not covered here: the lateral light transport of the structures (engineer `lateral`), and the real dermoscopy
outside shared/ that the issue keeps for the final check. The per-pixel maps make every column distinct, so a
render solves every pixel: a 512² compound nevus at 0.025 mm/pixel (skin-caucasian, km-calibrated, camera:12) took
a median 28.6 s by default against 8.5 s `--clean` (3 runs each, one session, 2-core machine under other load:
3.4×; 262,144 against 65,801 columns solved). The per-image column above comes from two concurrent runs.
"""


def write_doc(results: dict, path: Path) -> None:
    """docs/realism.md: the before/after table of every label in ``results`` (realism.json)."""
    labels = [k for k in results if k != "provenance"]
    L = [
        "# Realism: our dermoscopy patches against real PH² dermoscopy",
        "",
        "![real vs ours](realism.png)",
        "",
        "Classifier two-sample test (issue 20): 32 × 32 patches of the `skinoptics render` defaults (every library",
        "lesion type, irregular outline, on skin-caucasian, fitzpatrick-ii and -iii, 0.025 mm/pixel, patches inside",
        "the lesion's bounding box) against the 1,996 PH² dev patches (Mendonça et al., IEEE EMBC 2013; their pixel",
        "size is not published, 0.02-0.03 mm is assumed). Gradient boosting on 13 transparent statistics, five folds",
        "grouped by source image; AUC 0.5 = indistinguishable. `before` is `--clean` (no micro-structure, no device",
        "artefacts, no depolarisation: the previous default); `after` the new default. Regenerate:",
        "`python benchmarks/realism.py --label before --clean` then `--label after --figure docs/realism.png`,",
        "and `--doc`.",
        "",
        "| run | AUC all | accuracy all | AUC texture | AUC colour | real vs real (AUC) | medians in real IQR | "
        "patches ours / real | render s/image (median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for k in labels:
        r = results[k]
        sc = r["scores"]
        L.append(
            f"| {k} | {sc['all']['auc']:.3f} | {sc['all']['accuracy']:.3f} | {sc['texture']['auc']:.3f} | "
            f"{sc['colour']['auc']:.3f} | {sc['real_vs_real']['auc']:.3f} | "
            f"{sum(v['inside'] for v in r['features'].values())}/13 | {r['n_ours']} / {r['n_real']} | "
            f"{r['render_seconds_median']:.1f} |"
        )
    L += ["", "Per-feature medians (real: median [inter-quartile range]):", ""]
    L.append("| feature | real | " + " | ".join(labels) + " |")
    L.append("|---|---|" + "---|" * len(labels))
    first = results[labels[0]]["features"]
    for f, v in first.items():
        cells = []
        for k in labels:
            w = results[k]["features"][f]
            cells.append(f"{w['ours_median']:.2f}{'' if w['inside'] else ' ✗'}")
        L.append(
            f"| {f} | {v['real_median']:.2f} [{v['real_q1']:.2f}, {v['real_q3']:.2f}] | " + " | ".join(cells) + " |"
        )
    L += ["", "✗: outside the real inter-quartile range.", ""]
    last = results[labels[-1]]
    auc = last["scores"]["all"]["auc"]
    miss = [f for f, v in last["features"].items() if not v["inside"]]
    L += [
        f"## Targets ({labels[-1]})",
        "",
        f"- two-sample score ≤ 0.70 with all features (moonshot ≤ 0.60): AUC **{auc:.3f}**, accuracy "
        f"{last['scores']['all']['accuracy']:.3f}: {'met' if auc <= 0.70 else 'missed'}"
        f"{' (moonshot met)' if auc <= 0.60 else ''}.",
        f"- every feature median inside the real IQR: {13 - len(miss)}/13"
        + (f"; missed: {', '.join(miss)}." if miss else ": met."),
        "",
        NOTES,
    ]
    path.write_text("\n".join(L) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--label", default="current", help="entry name in the JSON (e.g. before, after)")
    ap.add_argument("--seeds", type=int, default=1, help="seeds per lesion type and phantom (default 1)")
    ap.add_argument("--pixels", type=int, default=160, help="render size [pixels] (default 160: 4 mm)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "realism.json"))
    ap.add_argument(
        "--clean",
        action="store_true",
        help="switch the realism parts off (no micro-structure, device artefacts or depolarisation): the 'before'",
    )
    ap.add_argument("--figure", help="also write a PNG: 64 real patches beside 64 of ours (8 x 8 tiles)")
    ap.add_argument("--doc", action="store_true", help="only (re)write docs/realism.md from the JSON")
    args = ap.parse_args(argv)
    if args.doc:
        write_doc(json.loads(Path(args.out).read_text()), REPO / "docs" / "realism.md")
        return 0
    if not DATA.exists():
        print(f"skipped: the PH² dev patches are not at {DATA}")
        return 0
    d = np.load(DATA)
    real, real_ids = d["patches"], d["image_id"]
    t0 = time.time()
    off = dict(microstructure=False, device_artefacts=False, depolarisation=False) if args.clean else {}
    ours, our_ids, secs = render_set(args.seeds, args.pixels, **off)
    res = evaluate(real, real_ids, ours, our_ids)
    res.update(
        render_seconds_median=float(np.median(secs)),
        images=int(our_ids.max() + 1),
        pixels=args.pixels,
        pixel_pitch_mm=PITCH_MM,
        phantoms=list(PHANTOMS),
        seconds=round(time.time() - t0, 1),
        clean=bool(args.clean),
    )
    out = Path(args.out)
    allres = json.loads(out.read_text()) if out.exists() else {}
    allres.pop("provenance", None)
    allres[args.label] = res
    out.write_text(json.dumps(allres, indent=1) + "\n")
    if args.figure:
        figure(Path(args.figure), real, ours, args.label, res)
    s = res["scores"]
    print(
        f"{args.label}: AUC all {s['all']['auc']:.3f} (acc {s['all']['accuracy']:.3f}), texture {s['texture']['auc']:.3f}, "
        f"colour {s['colour']['auc']:.3f}, real vs real {s['real_vs_real']['auc']:.3f}; "
        f"{sum(v['inside'] for v in res['features'].values())}/13 medians in the real IQR; {res['seconds']} s"
    )
    for f, v in res["features"].items():
        print(
            f"  {f:<14s} real {v['real_median']:7.2f} [{v['real_q1']:7.2f}, {v['real_q3']:7.2f}]  ours {v['ours_median']:7.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
