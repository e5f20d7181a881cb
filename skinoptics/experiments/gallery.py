"""``skinoptics gallery``: the lesion library rendered on skin phantoms, read by the ABCD colour reader, and the
realistic variant of the VCT-Derma depth sweep.

One command writes everything (``skinoptics gallery --out docs/gallery [--phantoms NAME ...]``):

- ``gallery.png``: every lesion type (rows) on every skin phantom (columns), each tile labelled with the reader's
  colour names (those covering ≥ 5 % of the lesion) and the colour count;
- ``core_colours.csv`` / ``.md``: per lesion type and phantom the **lesion-core colour** (CIELAB D65, hue h_ab,
  chroma), the surrounding skin, ΔE00 and the reader's name of the core;
- ``realistic_sweep.png`` / ``.csv``: a realistic lesion (a melanocytic nest, :data:`SWEEP_LESION`) lowered through a
  realistic patient at the paper's depths 25.8…285.8 µm, its grey value beside the paper's Tables 3/4, and its
  colour and reader name at each depth;
- ``summary.json``: the targets of issue 12 and what was measured.

Render path: the default of ``skinoptics render`` (README): :class:`~skinoptics.imaging.render.Dermatoscope`, solver
``km-calibrated``, 12 camera-matched wavelengths with the projected quadrature, Nikon D5100 + LED-B3, colour
correction to sRGB, cross-polarised. Lesion types are composed into the phantom by
:func:`skinoptics.tissue.lesion_types.compose_lesion`; nothing is painted: every colour is rendered physics.

**Core colour**: the colour of one pixel column at the lesion type's nominal parameters (every profile at 1, mask 1)
against the phantom without lesion, rendered as a 2-pixel image with the same camera (no lateral spread).
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ..errors import SkinOpticsError, ValidationError

__all__ = ["default_camera", "core_colour", "render_lesion_type", "run_gallery", "realistic_sweep", "add_parser",
           "GALLERY_PHANTOMS", "SWEEP_LESION"]

#: Skin phantoms of the default gallery (regenerate on the calibrated skin with ``--phantoms``).
GALLERY_PHANTOMS = ("fitzpatrick-i", "fitzpatrick-iii", "fitzpatrick-v")
#: Lesion lowered in the realistic sweep: a pigmented nest 0.1 mm thick with 5 % melanosomes (dermal-nevus-like).
SWEEP_LESION = {"thickness_mm": 0.1, "melanin": 0.05, "eumelanin_ratio": 0.9}
_SRC = "skinoptics gallery"


def default_camera(pixels=(2, 1), field_of_view_mm: float = 1.0, wavelengths: int = 12, dtype=torch.float64):
    """The default render camera (as ``skinoptics render``): 12 camera-matched nodes, projected quadrature, sRGB."""
    from ..imaging import Camera, CameraGeometry, camera_matched_wavelengths
    from ..imaging.camera import DEFAULT_ILLUMINANT, DEFAULT_SENSITIVITIES
    from .render import CAMERA_GRID_RANGE_NM

    h, w = pixels
    wl = camera_matched_wavelengths(wavelengths, illuminant=DEFAULT_ILLUMINANT, sensitivities=DEFAULT_SENSITIVITIES,
                                    spectral_range_nm=CAMERA_GRID_RANGE_NM, dtype=dtype)
    geo = CameraGeometry(float(field_of_view_mm), (h, w), 6.0)
    return Camera(wl, illuminant=DEFAULT_ILLUMINANT, sensitivities=DEFAULT_SENSITIVITIES, response="srgb",
                  geometry=geo, colour_correction=True, quadrature="projected", spectral_range_nm=CAMERA_GRID_RANGE_NM)


def _scope(camera, method="km-calibrated"):
    from ..imaging.render import Dermatoscope

    return Dermatoscope(camera, method=method, polarised=True, lateral=False)


def _lab(srgb: torch.Tensor) -> np.ndarray:
    """sRGB (…, 3) in [0, 1] → CIELAB D65 via colour-science."""
    import colour

    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.asarray(srgb, dtype=np.float64), illuminant=d65), d65)


def _hue(lab) -> float:
    return float(math.degrees(math.atan2(lab[2], lab[1])) % 360.0)


def core_colour(phantom, lesion_type, *, camera=None, method: str = "km-calibrated", **parameters) -> dict:
    """Lesion-core and skin colour of a lesion type on a phantom, and the reader's name of the core.

    Parameters
    ----------
    phantom : str or SkinModel
    lesion_type : str or LesionType
    camera : Camera, optional
        Default :func:`default_camera` with 2 × 1 pixels.
    **parameters
        Lesion-type parameters (e.g. ``breslow_mm``).

    Returns
    -------
    dict
        ``lab``, ``skin_lab`` (L*, a*, b*), ``hue_deg`` h_ab [deg], ``chroma`` C*ab, ``delta_e00`` (core vs skin),
        ``srgb`` and ``skin_srgb`` (8-bit), ``reader`` (the core's colour name, white judged against the skin).
    """
    from ..imaging.reader import classify_colours
    from ..tissue import load_phantom
    from ..tissue.lesion_types import compose_lesion, load_lesion_type

    model = load_phantom(phantom) if isinstance(phantom, str) else phantom
    lt = load_lesion_type(lesion_type) if isinstance(lesion_type, str) else lesion_type
    cam = camera or default_camera()
    mask = torch.tensor([[[1.0], [0.0]]], dtype=torch.float64)  # (1, 2, 1): core pixel, skin pixel
    ones = {c.name: torch.ones_like(mask) for c in lt.components}
    comp = compose_lesion(model, lt, mask, profiles=ones, **parameters)
    res = _scope(cam, method).render(comp.model, comp.maps)
    img = res.image.detach()
    rgb = img[0, :, :, 0].T.numpy()  # (2, 3)
    lab = _lab(rgb)
    read = classify_colours(img[:, :, :1], None, skin=img[:, :, 1:2], min_fraction=0.5)
    names = read.colours(0)
    from .. import imaging

    de = float(imaging.delta_e2000(torch.tensor(lab[0]), torch.tensor(lab[1]), dim=-1))
    return dict(phantom=model.name, lesion_type=lt.name, lab=[float(v) for v in lab[0]],
                skin_lab=[float(v) for v in lab[1]], hue_deg=_hue(lab[0]), chroma=float(math.hypot(lab[0][1], lab[0][2])),
                delta_e00=de, srgb=[int(round(255 * float(v))) for v in rgb[0]],
                skin_srgb=[int(round(255 * float(v))) for v in rgb[1]],
                reader=names[0] if names else "unclassified", expected=list(lt.expected_colours),
                melanin_lesion=lt.melanin_lesion)
