"""One trial case: a patient under a device, rendered, read and compared with the ground-truth reference rendering.

The reader metrics (all from the white-balanced linear camera values, clipped to [0, 1], read as linear sRGB, as
``skinoptics sweep`` measures; the device's response curve only changes the written image):

- ``mean_grey``: scikit-image ``rgb2gray`` × 255 over a square crop of side 2 · crop_factor · r centred on the lesion
  (the sweep's "crop around the lesion"); ``contrast`` = 1 − Y_lesion / Y_skin (Weber, luminance);
- ``lesion_L/a/b``, ``skin_L/a/b``: CIELAB (D65) of the mean colour of the lesion core (the outline scaled by
  core_factor) and of the skin (outside the outline scaled by skin_factor);
- ``de00_lesion``, ``de00_skin``: CIEDE2000 (:func:`skinoptics.imaging.colour.delta_e2000_array`) of the
  lesion/skin colour against the same patient rendered by the reference device (ground truth, default
  colorimetric CIE 1931 → sRGB under D65, no specular, ideal optics); ``de00_lesion_skin``: lesion against skin in
  this image;
- ``abcd_count``, ``abcd_colours``: the virtual reader's ABCD colours of the lesion core
  (:func:`skinoptics.imaging.reader.classify_colours` on the sRGB-encoded image); ``truth_abcd_*`` the same on the
  reference rendering; ``abcd_agree``: 1.0 when the counts agree, else 0.0.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache

import numpy as np

__all__ = ["render_case", "make_dermatoscope", "METRIC_COLUMNS", "STRING_COLUMNS"]

#: Float metric columns of a result part (NaN where a case failed or a metric is switched off).
METRIC_COLUMNS = (
    "mean_grey",
    "contrast",
    "lesion_L",
    "lesion_a",
    "lesion_b",
    "skin_L",
    "skin_a",
    "skin_b",
    "de00_lesion",
    "de00_skin",
    "de00_lesion_skin",
    "abcd_count",
    "truth_abcd_count",
    "abcd_agree",
)
STRING_COLUMNS = ("abcd_colours", "truth_abcd_colours")


@lru_cache(maxsize=16)
def make_dermatoscope(device_json: str, imaging_json: str):
    """A :class:`~skinoptics.imaging.dermatoscope.Dermatoscope` for a device (JSON of the spec's device table).

    Cached per process: building the camera (colour-science resampling, colour-correction fit) is done once per
    worker and device.
    """
    from ..imaging.dermatoscope import Dermatoscope

    d, im = json.loads(device_json), json.loads(imaging_json)
    return Dermatoscope.from_device(
        d, wavelengths=im["wavelengths_nm"], geometry=im, method=im["method"], lateral=im["lateral"]
    )


@lru_cache(maxsize=32)
def _geometry(pkey: str, pixels: int, pitch: float, core: float, skin: float):
    from .population import lesion_geometry

    row = json.loads(pkey)
    mask = lesion_geometry(row, pixels, pitch)
    core_m = lesion_geometry(row, pixels, pitch, core, edge_width_px=0.0)
    skin_m = lesion_geometry(row, pixels, pitch, skin, edge_width_px=0.0)
    return mask, core_m, skin_m


def _crop(pixels: int, pitch: float, radius_mm: float, crop_factor: float):
    """Crop rows/columns around the centred lesion, as :func:`skinoptics.experiments.sweep.measure_lesion`."""
    half = crop_factor * radius_mm / pitch
    r0, r1 = max(int(round(pixels / 2 - half)), 0), int(round(pixels / 2 + half))
    return slice(r0, r1), slice(r0, r1)


def _measure(linear, core_m, skin_m, crop, metrics: dict) -> dict:
    """Reader metrics of one ``(1, 3, H, W)`` linear image (see the module docstring)."""
    from skimage.color import rgb2gray

    from ..imaging import srgb_encode
    from ..imaging.colour import delta_e2000_array, linear_srgb_to_lab_array, relative_luminance
    from ..imaging.reader import classify_colours

    img = linear[0].detach().clamp(0, 1).permute(1, 2, 0).cpu().numpy()
    core, skin = core_m[0].numpy() > 0.5, skin_m[0].numpy() < 0.5
    les_lin, skin_lin = img[core].mean(0), img[skin].mean(0)
    les_lab, skin_lab = linear_srgb_to_lab_array(les_lin), linear_srgb_to_lab_array(skin_lin)
    out = dict(
        lesion_L=float(les_lab[0]),
        lesion_a=float(les_lab[1]),
        lesion_b=float(les_lab[2]),
        skin_L=float(skin_lab[0]),
        skin_a=float(skin_lab[1]),
        skin_b=float(skin_lab[2]),
        de00_lesion_skin=float(delta_e2000_array(les_lab, skin_lab)),
    )
    if metrics["mean_grey"]:
        out["mean_grey"] = float((rgb2gray(img) * 255.0)[crop].mean())
    if metrics["contrast"]:
        out["contrast"] = float(1.0 - relative_luminance(les_lin) / relative_luminance(skin_lin))
    if metrics["abcd"]:
        res = classify_colours(srgb_encode(linear.clamp(0, 1)), core_m)
        out["abcd_count"] = float(res.count[0])
        out["abcd_colours"] = ",".join(res.colours(0))
    return out, les_lab, skin_lab


@lru_cache(maxsize=8)
def _composed(pkey: str, pixels: int, pitch: float, core: float, skin: float):
    """The patient's lesion composed into the patient (cached per worker: shared by the reference and devices): a
    library type, or the phantom's own slab at ``lesion_depth_mm``."""
    from ..tissue.lesion_compose import PHANTOM_LESION_TYPE, compose_lesion
    from .population import build_patient

    row = json.loads(pkey)
    mask = _geometry(pkey, pixels, pitch, core, skin)[0]
    model = build_patient(row["phantom"], row["overrides"])
    if not row.get("lesion_library"):
        return compose_lesion(model, PHANTOM_LESION_TYPE, mask, depth_mm=row["lesion_depth_mm"])
    return compose_lesion(
        model, row["lesion_library"], mask, pixel_pitch_mm=pitch, seed=int(row["lesion_shape_seed"]) % (2**31)
    )


#: The device fields that set the apparent spectral reflectance a camera sees (with the spec's imaging section);
#: devices that agree on them share one spectral solve of a patient (:func:`_apparent_reflectance`).
OPTICS_FIELDS = ("polarised", "contact_plate", "extinction_ratio")
#: Patients × optics whose apparent spectral reflectance a worker keeps (each ``(1, L, H, W)``: 65 MB in float64
#: at 512² × 31 wavelengths).
SHARED_SOLVES = 4
_SHARED: dict = {}


def _optics_key(device_json: str) -> str:
    d = json.loads(device_json)
    return json.dumps({k: d[k] for k in OPTICS_FIELDS}, sort_keys=True)


def _render_scope(scope, row: dict, pkey: str, pixels: int, metrics: dict, generator=None):
    """``scope.render`` of a patient through its composed lesion (:func:`_composed`)."""
    pitch = scope.camera.pixel_pitch_mm
    comp = _composed(pkey, pixels, pitch, metrics["core_factor"], metrics["skin_factor"])
    return scope.render(comp.model, comp.maps, lesion_depth_mm=comp.lesion_depth_mm, generator=generator)


def _apparent_reflectance(scope, row: dict, pkey: str, pixels: int, metrics: dict, optics: str, imaging_json: str):
    """The patient's apparent spectral reflectance ``(1, L, H, W)`` under this optics, solved once per worker for
    every device that shares it (the solve, the lateral spread and the polariser do not depend on the camera).

    Devices share a solve when their cameras also keep the same wavelengths under the dermatoscope's band rule
    (:func:`~skinoptics.imaging.dermatoscope.camera_band`), so every device gets exactly the reflectance its own
    ``render`` would have solved."""
    import torch

    from ..imaging.dermatoscope import camera_band

    keep = camera_band(scope.camera, scope.band_tolerance)[0] if scope.band_tolerance > 0 else None
    band = None if keep is None else tuple(bool(k) for k in keep.tolist())
    key = (pkey, optics, band, imaging_json, metrics["core_factor"], metrics["skin_factor"])
    hit = _SHARED.pop(key, None)
    if hit is None:
        with torch.no_grad():
            hit = _render_scope(scope, row, pkey, pixels, metrics).reflectance
        while len(_SHARED) >= SHARED_SOLVES:
            _SHARED.pop(next(iter(_SHARED)))
    _SHARED[key] = hit  # most recent last
    return hit


def _render(scope, row: dict, pkey: str, pixels: int, metrics: dict, generator=None, device_json=None, imaging=None):
    """Render a patient through a device: its camera captures the apparent reflectance that it shares with every
    device of the same optics (:func:`_apparent_reflectance`), or, without ``device_json``, ``scope.render``."""
    if device_json is None:
        return _render_scope(scope, row, pkey, pixels, metrics, generator)
    from ..imaging.dermatoscope import DermoscopyResult

    full = _apparent_reflectance(scope, row, pkey, pixels, metrics, _optics_key(device_json), imaging)
    out = scope.camera.capture(full, generator)
    return DermoscopyResult(out.image, out.linear, full, {"shared_optics": _optics_key(device_json)})


@lru_cache(maxsize=8)
def _reference(pkey: str, ref_json: str, imaging_json: str, metrics_json: str):
    """Ground-truth rendering of a patient (cached per worker: every device of a patient shares it)."""
    from ..imaging import srgb_encode

    row, im, metrics = json.loads(pkey), json.loads(imaging_json), json.loads(metrics_json)
    scope = make_dermatoscope(ref_json, imaging_json)
    pitch = scope.camera.pixel_pitch_mm
    _, core_m, skin_m = _geometry(pkey, im["pixels"], pitch, metrics["core_factor"], metrics["skin_factor"])
    res = _render(scope, row, pkey, im["pixels"], metrics, device_json=ref_json, imaging=imaging_json)
    crop = _crop(im["pixels"], pitch, row["lesion_radius_mm"], metrics["crop_factor"])
    meas, les_lab, skin_lab = _measure(res.linear, core_m, skin_m, crop, metrics)
    image = srgb_encode(res.linear.clamp(0, 1))[0].permute(1, 2, 0).numpy()
    return meas, les_lab, skin_lab, image


def render_case(case: dict, ctx: dict) -> tuple[dict, np.ndarray | None, np.ndarray | None]:
    """Render and read one case.

    Parameters
    ----------
    case : dict
        A manifest row (patient parameters, ``device_json``, ``seed``).
    ctx : dict
        ``imaging_json``, ``reference_json``, ``metrics`` (the spec's sections).

    Returns
    -------
    (dict, ndarray or None, ndarray or None)
        Metric columns, the device's displayed image ``(H, W, 3)`` in [0, 1] and the reference image.
    """
    import torch

    from ..imaging.colour import delta_e2000_array
    from .population import patient_key

    metrics = ctx["metrics"]
    pkey = patient_key(case)
    scope = make_dermatoscope(case["device_json"], ctx["imaging_json"])
    pitch = scope.camera.pixel_pitch_mm
    pixels = json.loads(ctx["imaging_json"])["pixels"]
    _, core_m, skin_m = _geometry(pkey, pixels, pitch, metrics["core_factor"], metrics["skin_factor"])
    gen = torch.Generator().manual_seed(int(case["seed"]))
    res = _render(scope, case, pkey, pixels, metrics, gen, case["device_json"], ctx["imaging_json"])
    crop = _crop(pixels, pitch, case["lesion_radius_mm"], metrics["crop_factor"])
    out, les_lab, skin_lab = _measure(res.linear, core_m, skin_m, crop, metrics)
    ref_image = None
    if metrics["colour"] or metrics["abcd"]:
        ref, ref_les, ref_skin, ref_image = _reference(
            pkey, ctx["reference_json"], ctx["imaging_json"], json.dumps(metrics, sort_keys=True)
        )
        if metrics["colour"]:
            out["de00_lesion"] = float(delta_e2000_array(les_lab, ref_les))
            out["de00_skin"] = float(delta_e2000_array(skin_lab, ref_skin))
        if metrics["abcd"]:
            out["truth_abcd_count"] = ref["abcd_count"]
            out["truth_abcd_colours"] = ref["abcd_colours"]
            out["abcd_agree"] = float(ref["abcd_count"] == out["abcd_count"])
    image = res.image[0].detach().clamp(0, 1).permute(1, 2, 0).numpy()
    return out, image, ref_image


def empty_metrics() -> dict:
    """NaN/empty metric columns (a failed case)."""
    return {**{k: math.nan for k in METRIC_COLUMNS}, **{k: "" for k in STRING_COLUMNS}}
