"""Virtual dermoscopy reader: the six ABCD colours of a lesion and its colour count (the "C" of the ABCD rule).

The ABCD rule of dermoscopy [Stolz1994]_ scores the colour of a melanocytic lesion by how many of six colours it
shows: white, red, light brown, dark brown, blue-grey and black (1 point each, 1-6). This module reads a simulated
(or real) dermoscopic image the way automatic ABCD implementations do [Kasmi2016]_: every lesion pixel is given the
colour of the nearest *reference colour*, and a colour counts when it covers at least ``min_fraction`` of the lesion.

Design (the CIELAB boundaries)
------------------------------
* Reference colours: the six 8-bit sRGB values of Kasmi & Mokrani [Kasmi2016]_ as independent public
  implementations of their automatic ABCD rule reproduce them (e.g. the colour modules of several PH2/ISIC
  dermoscopy projects on GitHub, found by exact search for the table, which quote "colors from
  KASMI2015CLASSIFICATION", doi:10.1049/iet-ipr.2015.0385, and agree value for value), converted once to CIELAB with
  colour-science (sRGB, D65 white, CIE 1931 2° observer); see :data:`REFERENCE_SRGB_8BIT`, :data:`REFERENCE_SRGB`
  and :data:`REFERENCE_LAB`. (An earlier table here, (1,1,1), (0.8,0.2,0.2), … was never checked against the
  paper and was replaced; ``tests/test_reader.py`` pins the cited values.)

  ============  ===============  ===============================  ======
  colour        sRGB (8-bit)     CIELAB (L*, a*, b*), D65          h_ab
  ============  ===============  ===============================  ======
  white         (197, 188, 217)  (77.78,   8.68, -13.36)          303.0°
  red           (118,  21,  17)  (25.04,  40.76,  29.27)           35.7°
  light brown   (163,  82,  16)  (44.03,  29.53,  48.99)           58.9°
  dark brown    (135,  44,   5)  (31.72,  37.37,  41.65)           48.1°
  blue-grey     (113, 108, 139)  (47.11,   8.78, -16.29)          298.3°
  black         ( 41,  31,  30)  (12.89,   4.64,   2.52)           28.5°
  ============  ===============  ===============================  ======

* Metric: CIEDE2000 [Sharma2005]_ (:func:`skinoptics.imaging.colour.delta_e2000`), so the class boundaries are the
  CIEDE2000 Voronoi cells of the references in CIELAB. (Kasmi & Mokrani use a Euclidean RGB distance; CIEDE2000
  in CIELAB is closer to perceived colour, which is what a human reader counts.)
* Cutoff: a pixel farther than ``max_delta_e`` (default :data:`DEFAULT_MAX_DELTA_E` = 25 ΔE00) from every reference
  is *unclassified* (label :data:`UNCLASSIFIED`); our choice, not a published value.
* **White relative to the skin** (``skin=``): clinicians call an area "white" when it is lighter than the
  surrounding skin (scar-like depigmentation, regression), not when it matches an absolute white. Given the
  surrounding skin (a mask over the image, or an image of skin pixels), a pixel is white when its L* exceeds the
  skin's mean L* by at least ``white_delta_l`` (default :data:`WHITE_DELTA_L` = 3 L* units, our choice: about
  1.5-2 ΔE00, just above a visible step) and its chroma is not above the skin's; the other pixels take the nearest
  of the five other references (the absolute white reference is then not used). Without ``skin`` the absolute
  palette is used (skin itself may read as white or light brown: mask the lesion).
* The pixels are sRGB-encoded display values in [0, 1] (the camera output with ``response="srgb"``), converted with
  :func:`skinoptics.imaging.colour.srgb_to_lab` (kornia; agrees with colour-science to ~0.01 ΔE), or CIELAB given
  directly (``space="lab"``).

References
----------
.. [Stolz1994] W. Stolz et al., "ABCD rule of dermatoscopy: a new practical method for early recognition of
   malignant melanoma", Eur. J. Dermatol. 4, 521-527 (1994).
.. [Kasmi2016] R. Kasmi, K. Mokrani, "Classification of malignant melanoma and benign skin lesions: implementation
   of automatic ABCD rule", IET Image Processing 10(6), 448-455 (2016), doi:10.1049/iet-ipr.2015.0385 (colour
   reference values, 8-bit RGB, as reproduced by independent implementations).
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
    "COLOUR_NAMES",
    "REFERENCE_SRGB_8BIT",
    "REFERENCE_SRGB",
    "REFERENCE_LAB",  # noqa: F822
    "WHITE_DELTA_L",
    "DEFAULT_MAX_DELTA_E",
    "UNCLASSIFIED",
    "OUTSIDE",
    "ReaderResult",
    "classify_colours",
    "reference_lab",
]

#: The six ABCD dermoscopic colours, in label order (label ``k`` is ``COLOUR_NAMES[k]``).
COLOUR_NAMES: tuple[str, ...] = ("white", "red", "light brown", "dark brown", "blue-grey", "black")

#: Reference 8-bit sRGB values of the six colours, Kasmi & Mokrani (2016) as reproduced by independent
#: implementations, shape ``(6, 3)``.
REFERENCE_SRGB_8BIT = np.array(
    [
        [197, 188, 217],  # white
        [118, 21, 17],  # red
        [163, 82, 16],  # light brown
        [135, 44, 5],  # dark brown
        [113, 108, 139],  # blue-grey
        [41, 31, 30],  # black
    ],
    dtype=np.int64,
)
#: :data:`REFERENCE_SRGB_8BIT` / 255, sRGB-encoded in [0, 1].
REFERENCE_SRGB = REFERENCE_SRGB_8BIT.astype(np.float64) / 255.0
#: Minimum L* step above the surrounding skin for a pixel to read "white" (relative judgement; our choice).
WHITE_DELTA_L = 3.0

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
        raise ValidationError(
            "image", f"{int((~finite).sum())} non-finite values", "finite values", source="classify_colours"
        )
    if image.numel() == 0:
        raise ShapeError(f"classify_colours: image is empty, shape {tuple(image.shape)}")
    if space == "srgb":
        lo, hi = float(image.min()), float(image.max())
        if lo < 0.0 or hi > 1.0:
            raise ValidationError(
                "image", f"range [{lo:.6g}, {hi:.6g}]", "sRGB values in [0, 1]", source="classify_colours"
            )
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
            raise ShapeError(
                f"classify_colours: mask must have shape (B, 1, H, W), (B, H, W) or (H, W), got {tuple(mask.shape)}"
            )
        m = m[:, 0]
    elif m.ndim == 2:
        m = m[None]
    elif m.ndim != 3:
        raise ShapeError(
            f"classify_colours: mask must have shape (B, 1, H, W), (B, H, W) or (H, W), got {tuple(mask.shape)}"
        )
    if m.shape[-2:] != (h, w) or m.shape[0] not in (1, b):
        raise ShapeError(
            f"classify_colours: mask shape {tuple(mask.shape)} does not match image "
            f"{tuple(image.shape)} (need batch {b} or 1 and H, W = {h}, {w})"
        )
    m = m.to(device=image.device, dtype=image.dtype) if m.dtype == torch.bool else m.to(device=image.device)
    if not torch.is_floating_point(m):
        raise TypeError(f"classify_colours: mask must be bool or floating, got {mask.dtype}")
    finite = torch.isfinite(m)
    if not bool(finite.all()):
        raise ValidationError(
            "mask", f"{int((~finite).sum())} non-finite values", "finite values in [0, 1]", source="classify_colours"
        )
    lo, hi = float(m.min()), float(m.max())
    if lo < 0.0 or hi > 1.0:
        raise ValidationError("mask", f"range [{lo:.6g}, {hi:.6g}]", "[0, 1]", source="classify_colours")
    m = m.to(image.dtype).expand(b, h, w)
    empty = (m.sum(dim=(-2, -1)) <= 0).nonzero().flatten().tolist()
    if empty:
        raise ValidationError(
            "mask",
            f"no lesion pixels in image(s) {empty}",
            "at least one pixel with weight > 0",
            source="classify_colours",
        )
    return m


def classify_colours(
    image_srgb: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    min_fraction: float = 0.05,
    max_delta_e: float = DEFAULT_MAX_DELTA_E,
    space: str = "srgb",
    references=None,
    skin: torch.Tensor | None = None,
    white_delta_l: float = WHITE_DELTA_L,
) -> ReaderResult:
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
    skin : torch.Tensor, optional
        The surrounding skin, for the relative "white": a mask over ``image_srgb`` (``(B, 1, H, W)``, ``(B, H, W)``
        or ``(H, W)``, bool or [0, 1] weights) or an image of skin pixels ``(B, 3, h, w)`` in the same ``space``.
        A lesion pixel then reads white when ``L* ≥ L*_skin + white_delta_l`` and ``C* ≤ C*_skin`` (the skin's
        mean L*, C*); the absolute white reference is not used.
    white_delta_l : float
        L* step [CIELAB L* units] above the skin for "white" (default :data:`WHITE_DELTA_L`), > 0.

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
        raise ValidationError(
            "references", "values outside [0, 1] or non-finite", "sRGB values in [0, 1]", source="classify_colours"
        )
    ref_lab = _default_reference_lab() if references is None else reference_lab(ref_srgb)

    _check_image(image_srgb, space)
    weights = _mask_weights(mask, image_srgb)
    if not (isinstance(white_delta_l, (int, float)) and 0.0 < float(white_delta_l) < 100.0):
        raise ValidationError("white_delta_l", white_delta_l, "(0, 100) L* units", source="classify_colours")
    skin_lab = None
    with torch.no_grad():
        image = image_srgb.detach()
        lab = srgb_to_lab(image) if space == "srgb" else image
        if skin is not None:
            if isinstance(skin, torch.Tensor) and skin.ndim == 4 and skin.shape[1] == 3:
                _check_image(skin, space)
                s_lab = srgb_to_lab(skin.detach()) if space == "srgb" else skin.detach()
                skin_lab = s_lab.mean((-2, -1))  # (B, 3)
            else:
                sw = _mask_weights(skin, image_srgb)
                skin_lab = (lab * sw[:, None]).sum((-2, -1)) / sw.sum((-2, -1))[:, None]
            if skin_lab.shape[0] not in (1, lab.shape[0]):
                raise ShapeError(
                    f"classify_colours: skin batch {skin_lab.shape[0]} does not match image batch {lab.shape[0]}"
                )
            skin_lab = skin_lab.to(lab.dtype).expand(lab.shape[0], 3)
        refs = torch.as_tensor(ref_lab, dtype=lab.dtype, device=lab.device)
        inside = weights > 0
        # Only lesion pixels, and each distinct colour once (exact; a big saving for 8-bit or flat images).
        colours_in, inverse = torch.unique(lab.permute(0, 2, 3, 1)[inside], dim=0, return_inverse=True)
        # One reference at a time keeps the CIEDE2000 intermediates at (U,).
        dist = torch.stack([delta_e2000(colours_in, refs[k], dim=-1) for k in range(refs.shape[0])], dim=1)
        if skin_lab is not None:  # white is judged against the skin, not the absolute reference
            dist[:, COLOUR_NAMES.index("white")] = float("inf")
        d_min_u, nearest_u = dist.min(dim=1)
        label_u = torch.where(d_min_u <= max_delta_e, nearest_u, torch.full_like(nearest_u, UNCLASSIFIED))
        labels = torch.full(inside.shape, OUTSIDE, dtype=torch.int64, device=lab.device)
        labels[inside] = label_u[inverse]
        if skin_lab is not None:
            d_min = torch.full(inside.shape, float("nan"), dtype=lab.dtype, device=lab.device)
            d_min[inside] = d_min_u[inverse]
            sk = skin_lab[:, :, None, None]
            chroma = torch.sqrt(lab[:, 1] ** 2 + lab[:, 2] ** 2)
            whiter = (
                (lab[:, 0] >= sk[:, 0] + float(white_delta_l))
                & (chroma <= torch.sqrt(sk[:, 1] ** 2 + sk[:, 2] ** 2))
                & inside
            )
            labels[whiter] = COLOUR_NAMES.index("white")
            d_min[whiter] = 0.0
        if skin_lab is None:
            d_min = torch.full(inside.shape, float("nan"), dtype=lab.dtype, device=lab.device)
            d_min[inside] = d_min_u[inverse]
        total = weights.sum(dim=(-2, -1))
        onehot = labels[:, None] == torch.arange(len(COLOUR_NAMES), device=labels.device).view(1, -1, 1, 1)
        fractions = (onehot.to(weights.dtype) * weights[:, None]).sum(dim=(-2, -1)) / total[:, None]
        unclassified = ((labels == UNCLASSIFIED).to(weights.dtype) * weights).sum(dim=(-2, -1)) / total
        present = fractions >= min_fraction
        count = present.sum(dim=1)
    return ReaderResult(
        labels=labels,
        fractions=fractions,
        unclassified_fraction=unclassified,
        count=count,
        present=present,
        delta_e=d_min,
        names=COLOUR_NAMES,
        reference_srgb=ref_srgb.copy(),
        reference_lab=np.array(ref_lab, copy=True),
        max_delta_e=float(max_delta_e),
        min_fraction=float(min_fraction),
    )
