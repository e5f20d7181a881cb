"""Dermoscopic structures with and without lateral transport (issue 21): library lesions rendered at a dermoscopic
pixel size through :func:`skinoptics.imaging.lateral.lateral_transport`, the one path every patient now takes.

Run (about 1 min on the 2-core machine, one thread; no MC is run)::

    python benchmarks/lateral_structures.py

Writes ``docs/lateral_transport.png`` (each structure: the 1-D columns, the transported image, the difference) and
``docs/lateral_transport.json`` (the numbers quoted in ``docs/lateral_transport.md``).

Scene: VCT-Derma Model 2 host, 3.2 mm field at 0.02 mm/pixel (160²), a disc lesion of radius 1.3 mm, the camera of
the speed bench (12 camera-matched wavelengths, projected quadrature, linear response), cross-polarised, the
Dermatoscope's default solver. Lesion types (``models/lesions``, drawn profiles, seed 0): the dense junctional
nevus (a basal-melanin pigment network, mesh 0.3 mm), the compound nevus (that network plus melanin nests at the
papillary-dermis top, dots/globules 0.05-0.1 mm) and the vascular lesion (blood lakes in the papillary dermis).

Measures, inside the lesion (distance from the edge > 0.2 mm):

- **line-to-hole contrast** ΔL* = mean L* of the holes − mean L* of the lines, lines/holes from the structure's own
  profile map (profile value ≥ 0.9 / ≤ 0.1 of its range);
- **L* power at the structure's spatial frequency**: the power of the lesion-interior L* (mean removed, Hann
  window) in the ring of radial frequencies 0.7-1.4 × 1/mesh (network) or 1/(2 × globule radius).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinoptics.imaging import Camera, CameraGeometry, Dermatoscope, camera_matched_wavelengths, disk_mask  # noqa: E402
from skinoptics.imaging.colour import linear_srgb_to_lab_array  # noqa: E402
from skinoptics.tissue import load_phantom  # noqa: E402
from skinoptics.tissue.lesion_types import compose_lesion  # noqa: E402

N, PITCH, RADIUS = 160, 0.02, 1.3
#: (lesion type, component whose profile is the structure, structure frequency [1/mm])
CASES = (
    ("junctional-nevus-dense", "basal_melanin", 1 / 0.3),
    ("compound-nevus", "dermal_nests", 1 / 0.15),
    ("vascular-lesion", None, 1 / 0.5),
)


def ring_power(lstar: np.ndarray, inside: np.ndarray, f0: float) -> float:
    """Power of the lesion-interior L* (mean removed, Hann-windowed) in radial frequencies 0.7-1.4 f0 [1/mm]."""
    x = np.where(inside, lstar - lstar[inside].mean(), 0.0) * np.outer(np.hanning(N), np.hanning(N))
    p = np.abs(np.fft.fftshift(np.fft.fft2(x))) ** 2
    f = np.fft.fftshift(np.fft.fftfreq(N, d=PITCH))
    fr = np.hypot(f[:, None], f[None, :])
    return float(p[(fr >= 0.7 * f0) & (fr <= 1.4 * f0)].sum() / inside.sum())


def main() -> None:
    torch.set_num_threads(1)
    wl = camera_matched_wavelengths(12, spectral_range_nm=(400.0, 700.0), dtype=torch.float64)
    cam = Camera(
        wl,
        response="linear",
        colour_correction=True,
        quadrature="projected",
        spectral_range_nm=(400.0, 700.0),
        geometry=CameraGeometry(N * PITCH, (N, N)),
    )
    host = load_phantom("vct-derma-model2")
    mask = disk_mask((N, N), PITCH, RADIUS)[:, 0].double()
    yy, xx = np.mgrid[:N, :N]
    r = np.hypot(yy - (N - 1) / 2, xx - (N - 1) / 2) * PITCH
    inside = r < RADIUS - 0.2
    rows, out = [], {}
    for name, comp, f0 in CASES:
        cl = compose_lesion(host, name, mask, pixel_pitch_mm=PITCH, seed=0)
        prof = cl.profiles[comp].numpy()[0] if comp else None
        if prof is None:  # the first component with a drawn profile
            prof = next(p for p in cl.profiles.values() if float(p.min()) < float(p.max())).numpy()[0]
        lo, hi = prof[inside].min(), prof[inside].max()
        line = inside & (prof >= lo + 0.9 * (hi - lo))
        hole = inside & (prof <= lo + 0.1 * (hi - lo))
        res = {}
        for lateral in (False, True):
            img = Dermatoscope(cam, lateral=lateral).render(cl.model, cl.maps)
            lin = img.linear[0].permute(1, 2, 0).double().numpy()
            lab = linear_srgb_to_lab_array(np.clip(lin, 0, None))
            L = lab[..., 0]
            res[lateral] = dict(
                image=np.clip(lin, 0, 1) ** (1 / 2.2),
                line_to_hole_dL=float(L[hole].mean() - L[line].mean()),
                ring_power=ring_power(L, inside, f0),
                core_L=float(L[inside].mean()),
                skin_L=float(L[r > RADIUS + 0.2].mean()),
            )
        out[name] = {
            "structure_frequency_per_mm": f0,
            "columns_1d": {k: v for k, v in res[False].items() if k != "image"},
            "lateral": {k: v for k, v in res[True].items() if k != "image"},
            "contrast_ratio": res[True]["line_to_hole_dL"] / res[False]["line_to_hole_dL"],
            "power_ratio": res[True]["ring_power"] / res[False]["ring_power"],
        }
        rows.append((name, res))
        print(name, json.dumps(out[name]), flush=True)
    (ROOT / "docs").mkdir(exist_ok=True)
    (ROOT / "docs" / "lateral_transport.json").write_text(json.dumps(out, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(len(rows), 3, figsize=(9, 3.1 * len(rows)))
    ext = [0, N * PITCH, 0, N * PITCH]
    for i, (name, res) in enumerate(rows):
        d = res[True]["image"].mean(-1) - res[False]["image"].mean(-1)
        ax[i, 0].imshow(res[False]["image"], extent=ext)
        ax[i, 1].imshow(res[True]["image"], extent=ext)
        v = max(1e-6, float(np.abs(d).max()))
        im = ax[i, 2].imshow(d, cmap="RdBu", vmin=-v, vmax=v, extent=ext)
        fig.colorbar(im, ax=ax[i, 2], fraction=0.046)
        o = out[name]
        ax[i, 0].set_title(f"{name}\n1-D columns, ΔL* line-hole {o['columns_1d']['line_to_hole_dL']:.1f}", fontsize=8)
        ax[i, 1].set_title(f"lateral transport\nΔL* line-hole {o['lateral']['line_to_hole_dL']:.1f}", fontsize=8)
        ax[i, 2].set_title("transported − 1-D (grey level)", fontsize=8)
        for a in ax[i]:
            a.set_xlabel("mm", fontsize=7)
            a.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "lateral_transport.png", dpi=110)
    print("wrote docs/lateral_transport.png, docs/lateral_transport.json")


if __name__ == "__main__":
    main()
