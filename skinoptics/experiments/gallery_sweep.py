"""The realistic variant of the VCT-Derma depth sweep for ``skinoptics gallery``: a realistic lesion (a melanocytic
nest, :data:`SWEEP_LESION`) lowered through a realistic patient at the paper's depths 25.8…285.8 µm, its grey value
beside the paper's Tables 3/4, and its colour and reader name at each depth (``realistic_sweep.png`` / ``.csv``).
Split from :mod:`skinoptics.experiments.gallery` (module size); same render path (1-D core columns, no realism
parts: the sweep compares with the paper's clean physics).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..solvers import DEFAULT_IMAGE_SOLVER

__all__ = ["realistic_sweep", "write_sweep", "SWEEP_LESION"]

#: Lesion lowered in the realistic sweep: a pigmented nest 0.1 mm thick with 5 % melanosomes (dermal-nevus-like).
SWEEP_LESION = {"thickness_mm": 0.1, "melanin": 0.05, "eumelanin_ratio": 0.9}


def realistic_sweep(
    phantom: str = "fitzpatrick-ii", *, depths_mm=None, camera=None, lesion=None, method: str = DEFAULT_IMAGE_SOLVER
) -> list[dict]:
    """The VCT-Derma depth sweep with a realistic patient and lesion (1-D core columns, default render path).

    A pigmented nest (:data:`SWEEP_LESION`: 0.1 mm thick, 5 % melanosomes, eu/pheo 0.9, a dermal-nevus-like nest
    added to the host tissue, not an opaque n = 1.7 slab) has its top at each of the paper's depths
    (:data:`skinoptics.experiments.sweep.DEFAULT_DEPTHS_MM`, 25.8…285.8 µm) in ``phantom``.

    Returns
    -------
    list of dict
        Per depth: ``depth_um``, ``crop_grey`` (the paper's metric: mean grey of a crop 1.25 × the lesion diameter
        around a 2 mm-radius lesion in a 10 mm field, :func:`skinoptics.experiments.sweep.measure_lesion`, 64²
        pixels, no lateral spread), ``grey`` (Rec. 709 luma of the linear image × 255, as the paper's grey value, of the
        lesion core), ``skin_grey``, ``lab``, ``hue_deg``, ``chroma``, ``reader`` (white judged against the skin).
    """
    from ..imaging import disk_mask
    from ..imaging.dermatoscope import Dermatoscope
    from ..tissue import load_phantom
    from ..tissue.lesion_types import compose_lesion, lesion_type_from_dict
    from .gallery import GALLERY_DEVICE, core_colour, default_camera
    from .sweep import DEFAULT_DEPTHS_MM, measure_lesion

    depths = DEFAULT_DEPTHS_MM if depths_mm is None else tuple(depths_mm)
    spec = dict(SWEEP_LESION if lesion is None else lesion)
    model = load_phantom(phantom) if isinstance(phantom, str) else phantom
    cam = camera or default_camera()
    npx, fov, radius = 64, 10.0, 2.0  # the paper's lesion (2 mm radius) in a 10 mm field, as skinoptics sweep
    cam_img = default_camera((npx, npx), fov)
    mask = disk_mask((npx, npx), fov / npx, radius)
    rows = []
    for d in depths:
        lt = lesion_type_from_dict(
            {
                "lesion": {"name": f"nest@{d * 1000:.1f}um"},
                "components": [dict(name="nest", anchor="surface", offset_mm=float(d), **spec)],
            },
            "realistic sweep",
        )
        c = core_colour(model, lt, camera=cam, method=method)
        comp = compose_lesion(model, lt, mask, pixel_pitch_mm=fov / npx)
        scope = Dermatoscope.from_device(GALLERY_DEVICE, camera=cam_img, method=method, lateral=False)
        img = scope.render(comp.model, comp.maps)
        crop = measure_lesion(img.linear, fov / npx, radius)["mean_grey"]
        rows.append(
            dict(
                depth_um=round(d * 1000, 1),
                crop_grey=crop,
                grey=c["grey"],
                skin_grey=c["skin_grey"],
                lab=c["lab"],
                hue_deg=c["hue_deg"],
                chroma=c["chroma"],
                delta_e00=c["delta_e00"],
                reader=c["reader"],
            )
        )
    return rows


def write_sweep(out: Path, sweep: list[dict], sph, atomic_write) -> None:
    """Write ``realistic_sweep.png`` and ``.csv`` of :func:`realistic_sweep` rows into ``out`` (through
    ``atomic_write(path, write)``)."""
    import matplotlib
    import matplotlib.pyplot as plt

    from .gallery import colour_codes, srgb_of_lab
    from .sweep import DEFAULT_DEPTHS_MM, PAPER_TABLE3, PAPER_TABLE4

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    du = [d * 1000 for d in DEFAULT_DEPTHS_MM]
    a1.plot(du, PAPER_TABLE3, "s--", label="paper Table 3 (Model 1, crop grey)")
    a1.plot(du, PAPER_TABLE4, "o--", label="paper Table 4 (Model 2, crop grey)")
    a1.plot(du, [r["crop_grey"] for r in sweep], "k^-", label=f"realistic nest, crop grey, {Path(str(sph)).stem}")
    a1.plot(du, [r["grey"] for r in sweep], "kv:", label="realistic nest, core column grey")
    a1.plot(du, [r["skin_grey"] for r in sweep], "k--", lw=0.8, label="skin grey")
    a1.set_xlabel("lesion top depth [µm]")
    a1.set_ylabel("grey value (linear, ×255)")
    a1.set_title("paper: opaque 1 mm slab, unpolarised; here: 0.1 mm nest, polarised", fontsize=8)
    a1.legend(fontsize=7)
    a2.axis("off")
    for k, r in enumerate(sweep):
        srgb = np.clip(srgb_of_lab(r["lab"]), 0, 1)
        a2.add_patch(matplotlib.patches.Rectangle((k / len(sweep), 0.45), 1 / len(sweep) * 0.9, 0.4, color=srgb))
        a2.text(k / len(sweep), 0.38, f"{r['depth_um']:.0f}", fontsize=6)
        a2.text(
            k / len(sweep),
            0.3 - 0.08 * (k % 2),
            colour_codes([r["reader"]]) if r["reader"] != "unclassified" else "?",
            fontsize=6,
        )
    a2.set_title("core colour vs depth (reader: LB/DB/BG/K), nest 0.1 mm, 5 % melanosomes", fontsize=8)
    fig.tight_layout()
    atomic_write(out / "realistic_sweep.png", lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)

    def write_sweep(p):
        with open(p, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(
                [
                    "depth_um",
                    "paper_table3",
                    "paper_table4",
                    "crop_grey",
                    "core_grey",
                    "skin_grey",
                    "L",
                    "a",
                    "b",
                    "hue_deg",
                    "chroma",
                    "delta_e00",
                    "reader",
                ]
            )
            for k, r in enumerate(sweep):
                w.writerow(
                    [
                        r["depth_um"],
                        PAPER_TABLE3[k],
                        PAPER_TABLE4[k],
                        f"{r['crop_grey']:.2f}",
                        f"{r['grey']:.2f}",
                        f"{r['skin_grey']:.2f}",
                        *(f"{v:.2f}" for v in r["lab"]),
                        f"{r['hue_deg']:.1f}",
                        f"{r['chroma']:.2f}",
                        f"{r['delta_e00']:.2f}",
                        r["reader"],
                    ]
                )

    atomic_write(out / "realistic_sweep.csv", write_sweep)
