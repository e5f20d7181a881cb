"""Virtual dermoscopy reader: the six ABCD colours of a lesion and its colour count (the "C" of the ABCD rule).

The ABCD rule of dermoscopy [Stolz1994]_ scores the colour of a melanocytic lesion by how many of six colours it
shows: white, red, light brown, dark brown, blue-grey and black (1 point each, 1-6). This module reads a simulated
(or real) dermoscopic image the way automatic ABCD implementations do [Kasmi2016]_: every lesion pixel is given the
colour of the nearest *reference colour*, and a colour counts when it covers at least ``min_fraction`` of the lesion.

Design (the CIELAB boundaries)
------------------------------
* Reference colours: the six sRGB reference values tabulated by Kasmi & Mokrani [Kasmi2016]_ (normalised RGB),
  converted once to CIELAB with colour-science (sRGB, D65 white, CIE 1931 2° observer); see
  :data:`REFERENCE_SRGB` and :data:`REFERENCE_LAB`. (The values are the table as it is commonly reproduced from
  that paper; they were not re-checked against the original text when this module was written. Pass
  ``references=`` to use another published set.)

  ============  ===================  ===============================
  colour        sRGB [0, 1]          CIELAB (L*, a*, b*), D65
  ============  ===================  ===============================
  white         (1.0, 1.0, 1.0)      (100.00,   0.01,   0.00)
  red           (0.8, 0.2, 0.2)      ( 46.24,  59.13,  37.12)
  light brown   (0.6, 0.4, 0.0)      ( 47.33,  13.55,  54.74)
  dark brown    (0.2, 0.0, 0.0)      (  6.36,  25.17,  10.05)
  blue-grey     (0.2, 0.6, 0.6)      ( 57.83, -28.45,  -8.56)
  black         (0.0, 0.0, 0.0)      (  0.00,   0.00,   0.00)
  ============  ===================  ===============================

* Metric: CIEDE2000 [Sharma2005]_ (:func:`skinoptics.imaging.colour.delta_e2000`), so the class boundaries are the
  CIEDE2000 Voronoi cells of the six references in CIELAB. (Kasmi & Mokrani use a Euclidean RGB distance; CIEDE2000
  in CIELAB is closer to perceived colour, which is what a human reader counts.)
* Cutoff: a pixel farther than ``max_delta_e`` (default :data:`DEFAULT_MAX_DELTA_E` = 25 ΔE00) from every reference
  is *unclassified* (label :data:`UNCLASSIFIED`). This value is our choice, not a published one: the closest pair of
  references (dark brown / black) is 20.7 ΔE00 apart and typical shades of the six colours (tan, chocolate, neutral
  grey, steel blue) fall 12-22 ΔE00 from their reference, whereas hues that are none of the six (saturated green,
  yellow, purple) lie ≥ 28 ΔE00 from all of them.
* Limits of this palette (measured with the default table and cutoff): the reference set has no mid grey, so
  neutral greys of L* ≈ 37-45 are > 25 ΔE00 from every reference and read as unclassified (their nearest
  reference is light brown, because CIEDE2000 discounts chroma differences at high chroma); light neutral greys
  from L* ≈ 66.3 up read as white. The palette is absolute: a clinician judges "white" relative to the surrounding
  skin, this reader does not (mask the lesion; skin itself reads as white or light brown).
* The pixels are sRGB-encoded display values in [0, 1] (the camera output with ``response="srgb"``), converted with
  :func:`skinoptics.imaging.colour.srgb_to_lab` (kornia; agrees with colour-science to ~0.01 ΔE), or CIELAB given
  directly (``space="lab"``).

References
----------
.. [Stolz1994] W. Stolz et al., "ABCD rule of dermatoscopy: a new practical method for early recognition of
   malignant melanoma", Eur. J. Dermatol. 4, 521-527 (1994).
.. [Kasmi2016] R. Kasmi, K. Mokrani, "Classification of malignant melanoma and benign skin lesions: implementation
   of automatic ABCD rule", IET Image Processing 10(6), 448-455 (2016), doi:10.1049/iet-ipr.2015.0385 (colour
   reference values, normalised RGB).
.. [Sharma2005] G. Sharma, W. Wu, E. N. Dalal, Color Res. Appl. 30(1), 21-30 (2005).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import ShapeError, ValidationError
from .colour import delta_e2000, srgb_to_lab, srgb_to_lab_array

__all__ = [
    "COLOUR_NAMES", "REFERENCE_SRGB", "REFERENCE_LAB", "DEFAULT_MAX_DELTA_E", "UNCLASSIFIED", "OUTSIDE",  # noqa: F822
    "ReaderResult", "classify_colours", "reference_lab",
]

#: The six ABCD dermoscopic colours, in label order (label ``k`` is ``COLOUR_NAMES[k]``).
COLOUR_NAMES: tuple[str, ...] = ("white", "red", "light brown", "dark brown", "blue-grey", "black")

#: Reference sRGB values (normalised, [0, 1]) of the six colours, Kasmi & Mokrani (2016), shape ``(6, 3)``.
REFERENCE_SRGB = np.array([
    [1.0, 1.0, 1.0],  # white
    [0.8, 0.2, 0.2],  # red
    [0.6, 0.4, 0.0],  # light brown
    [0.2, 0.0, 0.0],  # dark brown
    [0.2, 0.6, 0.6],  # blue-grey
    [0.0, 0.0, 0.0],  # black
], dtype=np.float64)

#: Default CIEDE2000 cutoff beyond which a pixel is unclassified (our choice; see the module notes).
DEFAULT_MAX_DELTA_E = 25.0

#: Label of a lesion pixel farther than ``max_delta_e`` from every reference colour.
UNCLASSIFIED = -1
#: Label of a pixel outside the lesion mask (mask weight 0).
OUTSIDE = -2

def reference_lab(srgb=REFERENCE_SRGB) -> np.ndarray:
    """CIELAB (D65, 2° observer) of sRGB reference colours, via colour-science (sRGB → XYZ → L*a*b*).

    Parameters
    ----------
    srgb : array_like
        ``(K, 3)`` sRGB-encoded values in [0, 1].

    Returns
    -------
    numpy.ndarray
        ``(K, 3)`` L* in [0, 100], a*, b*.
    """
    return srgb_to_lab_array(np.asarray(srgb, dtype=np.float64))


@functools.cache
def _default_reference_lab() -> np.ndarray:
    return reference_lab(REFERENCE_SRGB)


def __getattr__(name: str):
    """:data:`REFERENCE_LAB`, the CIELAB (D65) of :data:`REFERENCE_SRGB` ``(6, 3)``, computed on first use (so that
    importing the reader does not import colour-science)."""
    if name == "REFERENCE_LAB":
        return _default_reference_lab()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class ReaderResult:
    """Output of :func:`classify_colours`.

    Attributes
    ----------
    labels : torch.Tensor
        ``(B, H, W)`` int64: the colour index ``k`` (``COLOUR_NAMES[k]``) of each pixel, :data:`UNCLASSIFIED` (-1)
        for lesion pixels beyond the cutoff, :data:`OUTSIDE` (-2) for pixels outside the mask.
    fractions : torch.Tensor
        ``(B, 6)`` fraction of the lesion (mask-weighted pixel count) given each colour; with
        ``unclassified_fraction`` they sum to 1.
    unclassified_fraction : torch.Tensor
        ``(B,)`` fraction of the lesion that is unclassified.
    count : torch.Tensor
        ``(B,)`` int64: number of colours with ``fractions >= min_fraction`` (the ABCD "C" score, 1-6; 0 when no
        colour reaches ``min_fraction``).
    present : torch.Tensor
        ``(B, 6)`` bool, ``fractions >= min_fraction``.
    delta_e : torch.Tensor
        ``(B, H, W)`` CIEDE2000 distance of each lesion pixel to its nearest reference colour; NaN outside the
        mask (not computed).
    names : tuple of str
        The colour names in label order.
    reference_srgb, reference_lab : numpy.ndarray
        ``(6, 3)`` the reference table used (sRGB [0, 1] and CIELAB D65).
    max_delta_e : float
        The cutoff used [ΔE00].
    min_fraction : float
        The coverage threshold used.
    """

    labels: torch.Tensor
    fractions: torch.Tensor
    unclassified_fraction: torch.Tensor
    count: torch.Tensor
    present: torch.Tensor
    delta_e: torch.Tensor
    names: tuple[str, ...]
    reference_srgb: np.ndarray
    reference_lab: np.ndarray
    max_delta_e: float
    min_fraction: float

    def colours(self, index: int = 0) -> list[str]:
        """Names of the colours counted in image ``index``."""
        return [n for n, p in zip(self.names, self.present[index].tolist()) if p]

    def colour_names(self, index: int = 0) -> list[str]:
        """Alias of :meth:`colours` (the name :mod:`skinoptics.experiments.sweep` looks up)."""
        return self.colours(index)

    def to_dict(self, index: int = 0) -> dict:
        """JSON-ready summary of image ``index``: count, colours present, fractions, and the table used."""
        return {
            "count": int(self.count[index]),
            "colours": self.colours(index),
            "fractions": {n: float(f) for n, f in zip(self.names, self.fractions[index].tolist())},
            "unclassified_fraction": float(self.unclassified_fraction[index]),
            "min_fraction": self.min_fraction,
            "max_delta_e": self.max_delta_e,
            "reference_lab": {n: [float(v) for v in lab] for n, lab in zip(self.names, self.reference_lab)},
        }


def _check_image(image: torch.Tensor, space: str) -> None:
    if not isinstance(image, torch.Tensor):
        raise TypeError(f"image must be a torch.Tensor, got {type(image).__name__}")
    if image.ndim != 4 or image.shape[1] != 3:
        raise ShapeError(f"classify_colours: image must have shape (B, 3, H, W), got {tuple(image.shape)}")
    if not torch.is_floating_point(image):
        raise TypeError(f"classify_colours: image must be a floating tensor, got {image.dtype}")
    finite = torch.isfinite(image)
    if not bool(finite.all()):
        raise ValidationError("image", f"{int((~finite).sum())} non-finite values", "finite values",
                              source="classify_colours")
    if image.numel() == 0:
        raise ShapeError(f"classify_colours: image is empty, shape {tuple(image.shape)}")
    if space == "srgb":
        lo, hi = float(image.min()), float(image.max())
        if lo < 0.0 or hi > 1.0:
            raise ValidationError("image", f"range [{lo:.6g}, {hi:.6g}]", "sRGB values in [0, 1]",
                                  source="classify_colours")
    else:
        lo, hi = float(image[:, 0].min()), float(image[:, 0].max())
        if lo < 0.0 or hi > 100.0:
            raise ValidationError("image L*", f"range [{lo:.6g}, {hi:.6g}]", "[0, 100]", source="classify_colours")


def _mask_weights(mask, image: torch.Tensor) -> torch.Tensor:
    """Mask → ``(B, H, W)`` weights in [0, 1] (bool, or float e.g. an antialiased lesion mask)."""
    b, _, h, w = image.shape
    if mask is None:
        return torch.ones((b, h, w), dtype=image.dtype, device=image.device)
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"mask must be a torch.Tensor, got {type(mask).__name__}")
    m = mask
    if m.ndim == 4:
        if m.shape[1] != 1:
            raise ShapeError(f"classify_colours: mask must have shape (B, 1, H, W), (B, H, W) or (H, W), "
                             f"got {tuple(mask.shape)}")
        m = m[:, 0]
    elif m.ndim == 2:
        m = m[None]
    elif m.ndim != 3:
        raise ShapeError(f"classify_colours: mask must have shape (B, 1, H, W), (B, H, W) or (H, W), "
                         f"got {tuple(mask.shape)}")
    if m.shape[-2:] != (h, w) or m.shape[0] not in (1, b):
        raise ShapeError(f"classify_colours: mask shape {tuple(mask.shape)} does not match image "
                         f"{tuple(image.shape)} (need batch {b} or 1 and H, W = {h}, {w})")
    m = m.to(device=image.device, dtype=image.dtype) if m.dtype == torch.bool else m.to(device=image.device)
    if not torch.is_floating_point(m):
        raise TypeError(f"classify_colours: mask must be bool or floating, got {mask.dtype}")
    finite = torch.isfinite(m)
    if not bool(finite.all()):
        raise ValidationError("mask", f"{int((~finite).sum())} non-finite values", "finite values in [0, 1]",
                              source="classify_colours")
    lo, hi = float(m.min()), float(m.max())
    if lo < 0.0 or hi > 1.0:
        raise ValidationError("mask", f"range [{lo:.6g}, {hi:.6g}]", "[0, 1]", source="classify_colours")
    m = m.to(image.dtype).expand(b, h, w)
    empty = (m.sum(dim=(-2, -1)) <= 0).nonzero().flatten().tolist()
    if empty:
        raise ValidationError("mask", f"no lesion pixels in image(s) {empty}", "at least one pixel with weight > 0",
                              source="classify_colours")
    return m


def classify_colours(image_srgb: torch.Tensor, mask: torch.Tensor | None = None, *, min_fraction: float = 0.05,
                     max_delta_e: float = DEFAULT_MAX_DELTA_E, space: str = "srgb",
                     references=None) -> ReaderResult:
    """Classify lesion pixels into the six ABCD dermoscopic colours and count the colours present.

    Parameters
    ----------
    image_srgb : torch.Tensor
        ``(B, 3, H, W)`` sRGB-encoded image in [0, 1] (``space="srgb"``), or CIELAB (D65; L* in [0, 100]) when
        ``space="lab"``.
    mask : torch.Tensor, optional
        Lesion mask, ``(B, 1, H, W)``, ``(B, H, W)`` or ``(H, W)`` (batch 1 broadcasts), bool or float weights in
        [0, 1] (an antialiased mask weights its edge pixels). Default: the whole image is the lesion.
    min_fraction : float
        A colour counts when it covers at least this fraction of the lesion, in (0, 1].
    max_delta_e : float
        CIEDE2000 cutoff: pixels farther than this from every reference are unclassified [ΔE00], > 0.
    space : {"srgb", "lab"}
        What ``image_srgb`` holds.
    references : array_like, optional
        ``(6, 3)`` alternative sRGB reference values in :data:`COLOUR_NAMES` order (default
        :data:`REFERENCE_SRGB`, Kasmi & Mokrani 2016).

    Returns
    -------
    ReaderResult
        Per-pixel labels ``(B, H, W)``, fractions ``(B, 6)``, colour count ``(B,)`` and the table used.

    Raises
    ------
    ShapeError
        Image not ``(B, 3, H, W)``, or a mask that does not match it.
    ValidationError
        NaN/inf, sRGB outside [0, 1] (or L* outside [0, 100]), a mask outside [0, 1] or without lesion pixels, and
        out-of-range ``min_fraction`` / ``max_delta_e`` / ``references``.

    Notes
    -----
    Labels are the nearest reference in CIEDE2000 (ties go to the lower label); no gradient flows (the result is a
    classification). Pixels outside the mask are labelled :data:`OUTSIDE` and do not enter the fractions.

    References
    ----------
    .. [Kasmi2016] Kasmi & Mokrani, IET Image Processing 10(6), 448-455 (2016).
    .. [Sharma2005] Sharma, Wu & Dalal, Color Res. Appl. 30(1), 21-30 (2005).
    """
    if space not in ("srgb", "lab"):
        raise ValidationError("space", space, "'srgb' or 'lab'", source="classify_colours")
    if not (isinstance(min_fraction, (int, float)) and 0.0 < float(min_fraction) <= 1.0):
        raise ValidationError("min_fraction", min_fraction, "(0, 1]", source="classify_colours")
    if not (isinstance(max_delta_e, (int, float)) and float(max_delta_e) > 0.0 and np.isfinite(max_delta_e)):
        raise ValidationError("max_delta_e", max_delta_e, "(0, inf) ΔE00", source="classify_colours")
    ref_srgb = REFERENCE_SRGB if references is None else np.asarray(references, dtype=np.float64)
    if ref_srgb.shape != (len(COLOUR_NAMES), 3):
        raise ShapeError(f"classify_colours: references must have shape (6, 3), got {ref_srgb.shape}")
    if not np.isfinite(ref_srgb).all() or ref_srgb.min() < 0.0 or ref_srgb.max() > 1.0:
        raise ValidationError("references", "values outside [0, 1] or non-finite", "sRGB values in [0, 1]",
                              source="classify_colours")
    ref_lab = _default_reference_lab() if references is None else reference_lab(ref_srgb)

    _check_image(image_srgb, space)
    weights = _mask_weights(mask, image_srgb)
    with torch.no_grad():
        image = image_srgb.detach()
        lab = srgb_to_lab(image) if space == "srgb" else image
        refs = torch.as_tensor(ref_lab, dtype=lab.dtype, device=lab.device)
        inside = weights > 0
        # Only lesion pixels, and each distinct colour once (exact; a big saving for 8-bit or flat images).
        colours_in, inverse = torch.unique(lab.permute(0, 2, 3, 1)[inside], dim=0, return_inverse=True)
        # One reference at a time keeps the CIEDE2000 intermediates at (U,).
        dist = torch.stack([delta_e2000(colours_in, refs[k], dim=-1) for k in range(refs.shape[0])], dim=1)
        d_min_u, nearest_u = dist.min(dim=1)
        label_u = torch.where(d_min_u <= max_delta_e, nearest_u, torch.full_like(nearest_u, UNCLASSIFIED))
        labels = torch.full(inside.shape, OUTSIDE, dtype=torch.int64, device=lab.device)
        labels[inside] = label_u[inverse]
        d_min = torch.full(inside.shape, float("nan"), dtype=lab.dtype, device=lab.device)
        d_min[inside] = d_min_u[inverse]
        total = weights.sum(dim=(-2, -1))
        onehot = (labels[:, None] == torch.arange(len(COLOUR_NAMES), device=labels.device).view(1, -1, 1, 1))
        fractions = (onehot.to(weights.dtype) * weights[:, None]).sum(dim=(-2, -1)) / total[:, None]
        unclassified = ((labels == UNCLASSIFIED).to(weights.dtype) * weights).sum(dim=(-2, -1)) / total
        present = fractions >= min_fraction
        count = present.sum(dim=1)
    return ReaderResult(labels=labels, fractions=fractions, unclassified_fraction=unclassified, count=count,
                        present=present, delta_e=d_min, names=COLOUR_NAMES, reference_srgb=ref_srgb.copy(),
                        reference_lab=np.array(ref_lab, copy=True), max_delta_e=float(max_delta_e),
                        min_fraction=float(min_fraction))
