"""Realism measures (issue 20): 13 transparent statistics of 32 × 32 dermoscopy patches, a classifier two-sample
test grouped by source image, and the render set of ``benchmarks/realism.py`` and ``fitting/device_profile.py``.

The real reference is the PH² dev set (``../shared/data/dermoscopy/ph2_patches_dev.npz``; Mendonça et al., "PH² - A
dermoscopic image database for research and benchmarking", IEEE EMBC 2013), used to *measure* only (and to calibrate
the device's colour profile, never the tissue). Features (:func:`patch_features`, CIELAB D65 of 8-bit sRGB): mean
and std of L*, a*, b*; mean |∇L*|; log10 power of L* in four bands of period 2-4, 4-8, 8-16, 16-32 px;
corr(L*, a*), corr(L*, b*). Classifier (:func:`two_sample_score`): scikit-learn ``HistGradientBoostingClassifier``,
five folds grouped by source image (``StratifiedGroupKFold``), out-of-fold ROC AUC and accuracy (0.5: the two sets
cannot be told apart; 1: always). scikit-learn is imported only there (the ``test`` extra installs it).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

__all__ = [
    "FEATURES",
    "COLOUR",
    "TEXTURE",
    "PHANTOMS",
    "PITCH_MM",
    "patch_features",
    "two_sample_score",
    "evaluate",
    "render_set",
    "real_patches",
]

#: The PH² dev patches (beside the repository, in ../shared).
DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "dermoscopy" / "ph2_patches_dev.npz"


def real_patches(path=DATA):
    """``(patches (N, 32, 32, 3) uint8, image_id (N,))`` of the PH² dev set, or None where it is absent."""
    p = Path(path)
    if not p.exists():
        return None
    d = np.load(p)
    return d["patches"], d["image_id"]


PHANTOMS = ("skin-caucasian", "fitzpatrick-ii", "fitzpatrick-iii")
PITCH_MM = 0.025
PATCH = 32
FEATURES = (
    "L_mean",
    "a_mean",
    "b_mean",
    "L_std",
    "a_std",
    "b_std",
    "grad_L",
    "logP_2_4px",
    "logP_4_8px",
    "logP_8_16px",
    "logP_16_32px",
    "corr_L_a",
    "corr_L_b",
)
COLOUR = ("L_mean", "a_mean", "b_mean")
TEXTURE = tuple(f for f in FEATURES if f not in COLOUR)


def _lab(patches_u8: np.ndarray) -> np.ndarray:
    """(N, H, W, 3) uint8 sRGB → CIELAB D65 (N, H, W, 3) (colour-science, via the project's helper)."""
    from ..imaging.colour import srgb_to_lab_array

    return srgb_to_lab_array(patches_u8.astype(np.float64) / 255.0)


def _corr(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    xc = x - x.mean(1, keepdims=True)
    yc = y - y.mean(1, keepdims=True)
    den = np.sqrt((xc**2).sum(1) * (yc**2).sum(1))
    return np.where(den > 1e-9, (xc * yc).sum(1) / np.maximum(den, 1e-300), 0.0)  # flat patch: 0


def patch_features(patches_u8: np.ndarray) -> np.ndarray:
    """The 13 statistics :data:`FEATURES` of each patch ``(N, 32, 32, 3)`` uint8 sRGB → ``(N, 13)``.

    Power: the squared modulus of FFT(L* − mean), divided by H W, averaged over the radial frequencies whose period lies in the band [px];
    log10 of (power + 1e-4) so that a flat patch reads as the floor −4.
    """
    lab = _lab(patches_u8)
    n, h, w, _ = lab.shape
    flat = lab.reshape(n, h * w, 3)
    mean = flat.mean(1)
    std = flat.std(1)
    L = lab[..., 0]
    gy, gx = np.gradient(L, axis=(1, 2))
    grad = np.hypot(gx, gy).mean((1, 2))
    F = np.fft.fft2(L - L.mean((1, 2), keepdims=True))
    P = np.abs(F) ** 2 / (h * w)
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    fr = np.hypot(fy, fx)
    bands = []
    for lo, hi in ((2, 4), (4, 8), (8, 16), (16, 32)):
        sel = (fr > 1.0 / hi) & (fr <= 1.0 / lo)
        bands.append(np.log10(P[:, sel].mean(1) + 1e-4))
    cla = _corr(flat[..., 0], flat[..., 1])
    clb = _corr(flat[..., 0], flat[..., 2])
    return np.column_stack([mean, std, grad, *bands, cla, clb])


def render_set(
    seeds: int = 1,
    pixels: int = 160,
    patches_per_image: int = 20,
    progress: bool = True,
    linear: bool = False,
    **options,
):
    """Our patches ``(N, 32, 32, 3)`` uint8 and their image ids, and the render seconds per image.

    Each image: one lesion type, one phantom, one seed, through ``render_lesion_image`` defaults except the
    lesion type, the irregular outline (the type's radius), a seed of its own (outline, structures, micro-structure,
    noise) and 0.025 mm/pixel; ``options`` go to
    ``render_lesion_image`` (e.g. ``microstructure=False``). ``linear=True``: also return the full linear camera
    images ``(1, 3, H, W)`` and each patch's ``(image index, row, column)`` (for ``fitting/device_profile.py``).
    """
    from ..tissue.lesion_types import list_lesion_types, load_lesion_type
    from .lesion_image import render_lesion_image

    rng = np.random.default_rng(0)
    out, ids, secs, lin, where = [], [], [], [], []
    k = 0
    for ph in PHANTOMS:
        for lt in list_lesion_types():
            radius = min(load_lesion_type(lt).radius_mm, 0.4 * pixels * PITCH_MM)
            for s in range(seeds):
                t0 = time.perf_counter()
                res, maps = render_lesion_image(
                    ph,
                    lesion_type=lt,
                    shape="irregular",
                    radius_mm=radius,
                    seed=1000 * s + k,  # each image its own outline and micro-structure
                    pixels=(pixels, pixels),
                    pixel_pitch_mm=PITCH_MM,
                    noise_seed=1000 * s + k,
                    **options,
                )
                secs.append(time.perf_counter() - t0)
                img = (res.image[0].detach().clamp(0, 1).permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
                m = maps["lesion_mask"] > 0.5
                rows, cols = np.nonzero(m)
                r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
                cand = [
                    (i, j) for i in range(r0, r1 - PATCH + 1, 8) for j in range(c0, c1 - PATCH + 1, 8)
                ]  # inside the lesion's bounding box, as the PH² patches
                pick = rng.choice(len(cand), size=min(patches_per_image, len(cand)), replace=False)
                for q in pick:
                    i, j = cand[q]
                    out.append(img[i : i + PATCH, j : j + PATCH])
                    ids.append(k)
                    where.append((k, i, j))
                if linear:
                    lin.append(res.linear.detach())
                k += 1
                if progress:
                    print(f"  {ph:>16s} {lt:<32s} seed {s}: {secs[-1]:.1f} s", flush=True)
    if linear:
        return np.stack(out), np.asarray(ids), secs, lin, where
    return np.stack(out), np.asarray(ids), secs


def two_sample_score(Xa, ga, Xb, gb, columns, seed: int = 0) -> dict:
    """Out-of-fold ROC AUC and accuracy of a gradient-boosting classifier telling set a from set b, five folds
    grouped by source image."""
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.metrics import accuracy_score, roc_auc_score
    from sklearn.model_selection import StratifiedGroupKFold

    X = np.vstack([Xa[:, columns], Xb[:, columns]])
    y = np.r_[np.zeros(len(Xa)), np.ones(len(Xb))]
    g = np.r_[ga, gb + ga.max() + 1]
    w = np.where(y == 1, len(Xa) / len(Xb), 1.0)  # balanced classes
    prob = np.zeros(len(y))
    for tr, te in StratifiedGroupKFold(5, shuffle=True, random_state=seed).split(X, y, g):
        clf = HistGradientBoostingClassifier(max_iter=200, learning_rate=0.05, random_state=seed)
        clf.fit(X[tr], y[tr], sample_weight=w[tr])
        prob[te] = clf.predict_proba(X[te])[:, 1]
    return dict(
        auc=float(roc_auc_score(y, prob, sample_weight=w)),
        accuracy=float(accuracy_score(y, prob > 0.5, sample_weight=w)),
    )


def evaluate(real, real_ids, ours, our_ids) -> dict:
    """Two-sample scores (all / texture / colour features, and real vs real) and the per-feature medians."""
    Fr, Fo = patch_features(real), patch_features(ours)
    idx = {f: i for i, f in enumerate(FEATURES)}
    cols = {"all": list(range(len(FEATURES))), "texture": [idx[f] for f in TEXTURE], "colour": [idx[f] for f in COLOUR]}
    scores = {k: two_sample_score(Fr, real_ids, Fo, our_ids, c) for k, c in cols.items()}
    perm = np.random.default_rng(0).permutation(int(real_ids.max()) + 1)
    half = np.isin(real_ids, perm[: len(perm) // 2])  # two random halves of the real images
    scores["real_vs_real"] = two_sample_score(Fr[half], real_ids[half], Fr[~half], real_ids[~half], cols["all"])
    per = {}
    for f, i in idx.items():
        q1, med, q3 = np.percentile(Fr[:, i], [25, 50, 75])
        mo = float(np.median(Fo[:, i]))
        per[f] = dict(
            real_q1=float(q1), real_median=float(med), real_q3=float(q3), ours_median=mo, inside=bool(q1 <= mo <= q3)
        )
    return dict(scores=scores, features=per, n_real=int(len(real)), n_ours=int(len(ours)))
