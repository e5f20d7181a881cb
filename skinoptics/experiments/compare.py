"""ΔE tool: CIEDE2000 between regions of two images (the paper's simulated-vs-clinical lesion comparison).

``compare_images(a, b, roi_a, roi_b)`` and the CLI ``skinoptics compare A.png B.png --roi-a ... --roi-b ...``
report the CIEDE2000 colour difference [Sharma2005]_ between the *mean colours* of two regions of interest, and,
when both regions have the same size, per-pixel statistics (mean, median, 95th percentile, max) of the ΔE00 between
corresponding pixels.

Measurement choices (documented):

- Images are sRGB-encoded (IEC 61966-2-1) display values: 8-bit PNGs read with
  :func:`skinoptics.imaging.io.read_png` (value / 255), or float arrays in [0, 1].
- Colour conversion with colour-science: sRGB → CIE XYZ (:func:`colour.sRGB_to_XYZ`, D65) → CIELAB
  (:func:`colour.XYZ_to_Lab`, D65 white, CIE 1931 2° observer); ΔE00 with ``colour.delta_E(..., method="CIE 2000")``
  (k_L = k_C = k_H = 1).
- The mean colour of a region is the mean of its CIE XYZ values, i.e. of the linear light, as a spot
  colorimeter over that region would measure it, then converted to CIELAB. (The mean of per-pixel CIELAB differs
  slightly for non-uniform regions.) ``mean_srgb_*`` is that mean colour sRGB-encoded, in [0, 1].
- ROI syntax ``"x0:x1,y0:y1"``: half-open pixel ranges as in Python slicing, x along columns (width) and y along
  rows (height), origin at the top-left pixel; ``roi = image[y0:y1, x0:x1]``.

References
----------
.. [Sharma2005] G. Sharma, W. Wu, E. N. Dalal, "The CIEDE2000 color-difference formula: implementation notes,
   supplementary test data, and mathematical observations", Color Res. Appl. 30(1), 21-30 (2005).
.. [CIE142] CIE 142-2001, Improvement to industrial colour-difference evaluation.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np

from ..errors import ShapeError, SkinOpticsError, ValidationError

__all__ = ["compare_images", "parse_roi", "format_report", "add_parser", "run"]

_ROI_RE = re.compile(r"^\s*(-?\d+)\s*:\s*(-?\d+)\s*,\s*(-?\d+)\s*:\s*(-?\d+)\s*$")
_ROI_ALLOWED = "'x0:x1,y0:y1' with integers 0 <= x0 < x1 <= width, 0 <= y0 < y1 <= height [pixels]"
METHOD = (
    "CIEDE2000 (colour-science colour.delta_E, method 'CIE 2000'); sRGB -> XYZ -> CIELAB, D65, 2 deg "
    "observer; mean colour = mean XYZ over the ROI"
)


def parse_roi(roi, *, field: str = "roi") -> tuple[int, int, int, int]:
    """Parse an ROI ``"x0:x1,y0:y1"`` (or a 4-sequence) into ``(x0, x1, y0, y1)`` pixel bounds.

    Parameters
    ----------
    roi : str or sequence of 4 int
        Half-open pixel ranges, x along columns, y along rows [pixels].
    field : str
        Name used in error messages (e.g. ``"roi_a"``).

    Returns
    -------
    tuple of int
        ``(x0, x1, y0, y1)``.

    Raises
    ------
    ValidationError
        Malformed text, non-integers, negative bounds or empty ranges (``x1 <= x0`` or ``y1 <= y0``).
    """
    if isinstance(roi, str):
        m = _ROI_RE.match(roi)
        if not m:
            raise ValidationError(field, roi, _ROI_ALLOWED, source="compare")
        x0, x1, y0, y1 = (int(g) for g in m.groups())
    else:
        try:
            vals = list(roi)
        except TypeError:
            raise ValidationError(field, roi, _ROI_ALLOWED, source="compare") from None
        if len(vals) != 4 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in vals):
            raise ValidationError(field, roi, _ROI_ALLOWED, source="compare")
        x0, x1, y0, y1 = (int(v) for v in vals)
    if min(x0, x1, y0, y1) < 0:
        raise ValidationError(field, roi, _ROI_ALLOWED, source="compare", hint="negative bound")
    if x1 <= x0 or y1 <= y0:
        raise ValidationError(field, roi, _ROI_ALLOWED, source="compare", hint="empty range")
    return x0, x1, y0, y1


def _load(image, name: str) -> tuple[np.ndarray, str]:
    """Image (path, tensor or array) → ``(H, W, 3)`` float64 sRGB in [0, 1] and a label for reports."""
    import torch

    from ..imaging.io import read_png

    if isinstance(image, (str, Path)):
        path = Path(image)
        if not path.is_file():
            raise FileNotFoundError(f"image {name}: file not found: {path}")
        try:
            arr = read_png(path, dtype=torch.float64)
        except (OSError, ValueError, SyntaxError, EOFError) as exc:  # PIL: truncated or broken files
            raise ValidationError(
                f"image {name}", str(path), "a complete, readable image file", source="compare", hint=str(exc)[:120]
            ) from None
        label = str(path)
    else:
        arr = image
        label = "array"
    if isinstance(arr, torch.Tensor):
        arr = arr.detach().cpu().numpy()
    arr = np.asarray(arr)
    if arr.ndim == 4:
        if arr.shape[0] != 1:
            raise ShapeError(
                f"compare: image {name} must be a single image (1, 3, H, W) or (3, H, W), got batch shape {arr.shape}"
            )
        arr = arr[0]
    if arr.ndim != 3 or arr.shape[0] != 3:
        raise ShapeError(f"compare: image {name} must have shape (3, H, W) or (1, 3, H, W), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise TypeError(f"compare: image {name} must be floating sRGB in [0, 1], got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        raise ValidationError(
            f"image {name}",
            f"{int((~np.isfinite(arr)).sum())} non-finite values",
            "finite sRGB values in [0, 1]",
            source="compare",
        )
    lo, hi = float(arr.min()), float(arr.max())
    if lo < 0.0 or hi > 1.0:
        raise ValidationError(f"image {name}", f"range [{lo:.6g}, {hi:.6g}]", "sRGB values in [0, 1]", source="compare")
    return np.ascontiguousarray(arr.transpose(1, 2, 0)), label


def _crop(img: np.ndarray, roi, field: str) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    h, w = img.shape[:2]
    if roi is None:
        bounds = (0, w, 0, h)
    else:
        bounds = parse_roi(roi, field=field)
        x0, x1, y0, y1 = bounds
        if x1 > w or y1 > h:
            raise ValidationError(
                field,
                roi,
                f"within the image: x1 <= {w}, y1 <= {h} (width x height {w} x {h} pixels)",
                source="compare",
            )
    x0, x1, y0, y1 = bounds
    return img[y0:y1, x0:x1], bounds


def _roi_text(b) -> str:
    return f"{b[0]}:{b[1]},{b[2]}:{b[3]}"


def compare_images(a, b, roi_a=None, roi_b=None) -> dict:
    """CIEDE2000 between the mean colours of two image regions, plus per-pixel ΔE00 statistics.

    Parameters
    ----------
    a, b : str or Path or torch.Tensor or numpy.ndarray
        8-bit PNG files (read with :func:`skinoptics.imaging.io.read_png`), or sRGB-encoded images in [0, 1] of
        shape ``(3, H, W)`` or ``(1, 3, H, W)``.
    roi_a : str or sequence of 4 int, optional
        Region of ``a``, ``"x0:x1,y0:y1"`` in pixels (half-open, x = column, y = row). Default: the whole image.
    roi_b : str or sequence of 4 int, optional
        Region of ``b``. Default: ``roi_a`` (when given), else the whole image.

    Returns
    -------
    dict
        JSON-ready: ``delta_e2000`` (ΔE00 of the mean colours), ``mean_lab_a/b`` (L*, a*, b*), ``mean_xyz_a/b``
        (Y of white = 1), ``mean_srgb_a/b`` ([0, 1]), ``roi_a/b`` (``[x0, x1, y0, y1]``), ``pixels_a/b``,
        ``source_a/b``, ``method``, and ``per_pixel``: ``{"n", "mean", "median", "p95", "max"}`` of the ΔE00
        between corresponding pixels when the two regions have the same size, else ``None`` (with
        ``per_pixel_note`` saying why).

    Raises
    ------
    FileNotFoundError
        A path that does not exist.
    ValidationError
        A malformed ROI or one outside its image; NaN or values outside [0, 1].
    ShapeError
        An image that is not ``(3, H, W)`` / ``(1, 3, H, W)``.

    References
    ----------
    .. [Sharma2005] Sharma, Wu & Dalal, Color Res. Appl. 30(1), 21-30 (2005).
    """
    from ..imaging.colour import delta_e2000_array, srgb_to_xyz_array, xyz_to_lab_array, xyz_to_srgb_array

    img_a, src_a = _load(a, "A")
    img_b, src_b = _load(b, "B")
    if roi_b is None:
        roi_b = roi_a
    crop_a, bounds_a = _crop(img_a, roi_a, "roi_a")
    crop_b, bounds_b = _crop(img_b, roi_b, "roi_b")

    xyz_a = srgb_to_xyz_array(crop_a)
    xyz_b = srgb_to_xyz_array(crop_b)
    mean_xyz_a = xyz_a.reshape(-1, 3).mean(axis=0)
    mean_xyz_b = xyz_b.reshape(-1, 3).mean(axis=0)
    lab_a, lab_b = xyz_to_lab_array(mean_xyz_a), xyz_to_lab_array(mean_xyz_b)
    de_mean = float(delta_e2000_array(lab_a, lab_b))

    out = {
        "delta_e2000": de_mean,
        "mean_lab_a": [float(v) for v in lab_a],
        "mean_lab_b": [float(v) for v in lab_b],
        "mean_xyz_a": [float(v) for v in mean_xyz_a],
        "mean_xyz_b": [float(v) for v in mean_xyz_b],
        "mean_srgb_a": [float(v) for v in np.clip(xyz_to_srgb_array(mean_xyz_a), 0.0, 1.0)],
        "mean_srgb_b": [float(v) for v in np.clip(xyz_to_srgb_array(mean_xyz_b), 0.0, 1.0)],
        "roi_a": list(bounds_a),
        "roi_b": list(bounds_b),
        "pixels_a": int(crop_a.shape[0] * crop_a.shape[1]),
        "pixels_b": int(crop_b.shape[0] * crop_b.shape[1]),
        "source_a": src_a,
        "source_b": src_b,
        "method": METHOD,
        "per_pixel": None,
    }
    if crop_a.shape == crop_b.shape:
        de = delta_e2000_array(xyz_to_lab_array(xyz_a), xyz_to_lab_array(xyz_b)).reshape(-1)
        out["per_pixel"] = {
            "n": int(de.size),
            "mean": float(de.mean()),
            "median": float(np.median(de)),
            "p95": float(np.percentile(de, 95)),
            "max": float(de.max()),
        }
    else:
        out["per_pixel_note"] = (
            f"ROI sizes differ ({crop_a.shape[1]}x{crop_a.shape[0]} vs "
            f"{crop_b.shape[1]}x{crop_b.shape[0]} pixels): no per-pixel statistics"
        )
    return out


def format_report(result: dict) -> str:
    """A plain-text table of a :func:`compare_images` result."""
    rows = []
    for key in ("a", "b"):
        lab = result[f"mean_lab_{key}"]
        rgb8 = tuple(int(round(255 * v)) for v in result[f"mean_srgb_{key}"])
        rows.append(
            [
                key.upper(),
                result[f"source_{key}"],
                _roi_text(result[f"roi_{key}"]),
                str(result[f"pixels_{key}"]),
                f"{lab[0]:.2f}",
                f"{lab[1]:.2f}",
                f"{lab[2]:.2f}",
                "({}, {}, {})".format(*rgb8),
            ]
        )
    heads = ["", "image", "ROI x0:x1,y0:y1", "pixels", "L*", "a*", "b*", "mean sRGB (0-255)"]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(heads)]
    line = lambda cells: "  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))  # noqa: E731
    lines = [f"Colour difference: {result['method']}", "", line(heads), line(["-" * w for w in widths])]
    lines += [line(r) for r in rows]
    lines += ["", f"ΔE00 of the mean colours: {result['delta_e2000']:.3f}"]
    pp = result.get("per_pixel")
    if pp:
        lines.append(
            f"per-pixel ΔE00 over {pp['n']} pixel pairs: mean {pp['mean']:.3f}  median {pp['median']:.3f}"
            f"  p95 {pp['p95']:.3f}  max {pp['max']:.3f}"
        )
    else:
        lines.append(f"per-pixel ΔE00: {result.get('per_pixel_note', 'not available')}")
    return "\n".join(lines)


def add_parser(subparsers):
    """Register ``skinoptics compare`` on an argparse sub-parser collection."""
    p = subparsers.add_parser(
        "compare",
        help="CIEDE2000 between regions of two images",
        description="CIEDE2000 colour difference (colour-science; sRGB -> XYZ -> CIELAB, D65) between the mean "
        "colours of a region of image A and a region of image B, with per-pixel ΔE00 statistics "
        "(mean, median, p95, max) when the regions have the same size. ROIs are 'x0:x1,y0:y1' in "
        "pixels (half-open, x = column, y = row); default: the whole image.",
    )
    p.add_argument("image_a", metavar="A.png", help="first image (8-bit sRGB PNG)")
    p.add_argument("image_b", metavar="B.png", help="second image (8-bit sRGB PNG)")
    p.add_argument("--roi", metavar="X0:X1,Y0:Y1", help="ROI for both images (overridden by --roi-a/--roi-b)")
    p.add_argument("--roi-a", metavar="X0:X1,Y0:Y1", help="ROI of A (default --roi, else the whole image)")
    p.add_argument("--roi-b", metavar="X0:X1,Y0:Y1", help="ROI of B (default the ROI of A)")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``skinoptics compare``; returns the exit status (0 ok, 2 bad input or missing file)."""
    roi_a = args.roi_a if args.roi_a is not None else args.roi
    roi_b = args.roi_b if args.roi_b is not None else roi_a
    try:
        result = compare_images(args.image_a, args.image_b, roi_a=roi_a, roi_b=roi_b)
    except (SkinOpticsError, OSError) as exc:
        print(f"skinoptics: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2) if args.json else format_report(result))
    return 0
