"""Reach of real dermoscopy colours with physical lesion parameters (issue 23): ``python fitting/design_dermoscopy_reach.py
[N]``.

Each PH² dev patch (../shared/data/dermoscopy/ph2_patches_dev.npz; Mendonça et al., IEEE EMBC 2013) is reduced to
its mean sRGB colour and inverted by :func:`skinoptics.inversion.fit_image` through the demo trial's device A
(LED-B3, Nikon D5100 + ColorChecker matrix, sRGB response; the appearance issue's device profile is not on this
branch) with three models, each inside its cited ranges: the skin alone (epidermal melanin, eumelanin ratio, blood, SO2,
dermal scattering), and the compound and blue naevus columns of :func:`skinoptics.inversion.lesion.lesion_column`
(DEJ melanin, dermal melanin, lesion blood, collagen scattering, and the host's epidermal melanin, blood and SO2). The reach of a patch is the smallest ΔE00 (CIEDE2000, colour-science) between
its colour and a model's fitted colour. The physics is not tuned to the patches. Writes
docs/design/dermoscopy_reach.json. ``N``: patches used (every ⌈1996/N⌉-th; default all).
"""

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from skinoptics.imaging import Camera
from skinoptics.imaging.colour import delta_e2000_array, srgb_to_lab_array
from skinoptics.inversion import fit_image
from skinoptics.inversion.lesion import lesion_bounds, lesion_column
from skinoptics.solvers import DEFAULT_IMAGE_SOLVER
from skinoptics.tissue import load_phantom

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "dermoscopy" / "ph2_patches_dev.npz"
OUT = ROOT / "docs" / "design" / "dermoscopy_reach.json"


def main(n=None) -> int:
    if not DATA.is_file():
        print(f"skipped: {DATA} not found")
        return 0
    d = np.load(DATA)
    patches = d["patches"]
    step = 1 if n is None else max(1, int(np.ceil(len(patches) / n)))
    srgb = patches[::step].reshape(-1 if step else 0, 32 * 32, 3).mean(1) / 255.0
    lab = srgb_to_lab_array(srgb)
    wl = torch.linspace(400.0, 700.0, 31, dtype=torch.float64)
    cam = Camera(wl, illuminant="LED-B3", sensitivities="Nikon 5100 (NPL)", colour_correction=True)
    image = torch.as_tensor(srgb.T[None, :, :, None].copy())  # (1, 3, N, 1)
    host = load_phantom("skin-physiological")
    skin_free = ("epidermal_melanin", "eumelanin_ratio", "blood", "so2", "dermal_scattering")
    models = {"skin": (host, skin_free, None)}
    for lt in ("compound-nevus", "blue-nevus"):
        col = lesion_column(host, lt)
        free = tuple(k for k in ("dej_melanin", "dermal_melanin", "lesion_blood") if k in col.map_aliases)
        free = free + ("collagen_scattering",)
        host_free = tuple(k for k in ("epidermal_melanin", "blood", "so2") if k in col.map_aliases)
        models[lt] = (col, free + host_free, lesion_bounds(col, free))
    de = {}
    for name, (model, free, bounds) in models.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            fit = fit_image(
                image,
                model,
                camera=cam,
                free=free,
                bounds=bounds,
                method=DEFAULT_IMAGE_SOLVER,
                n_starts=4,
                lut_size=4096,
                max_iter=60,
            )
        fitted = fit.fitted.reshape(-1, 3).numpy()
        de[name] = delta_e2000_array(srgb_to_lab_array(fitted), lab)
        print(name, f"median {np.median(de[name]):.2f} p95 {np.percentile(de[name], 95):.2f}", flush=True)
    best = np.min(np.stack(list(de.values())), 0)
    rec = dict(
        patches=int(len(lab)),
        step=step,
        device="LED-B3 + Nikon 5100 (NPL) + ColorChecker matrix, sRGB",
        per_model={k: dict(median=float(np.median(v)), p95=float(np.percentile(v, 95))) for k, v in de.items()},
        reach=dict(
            median=float(np.median(best)),
            p95=float(np.percentile(best, 95)),
            within_3=float(np.mean(best <= 3.0)),
        ),
    )
    OUT.write_text(json.dumps(rec, indent=1))
    print(json.dumps(rec["reach"]))
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else None))
