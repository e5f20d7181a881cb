"""The device's own look: what a real dermatoscope does to the camera's linear image (issue 20).

:class:`DeviceArtefacts` holds one option per effect (0, ``None`` or ``False`` switches it off) and
:meth:`DeviceArtefacts.apply` runs them in the order of a real capture, on a white-balanced linear image
``(B, 3, H, W)`` (1 = the white diffuser), returning the rendered 8-bit-range image ``(B, 3, H, W)`` in [0, 1]:

1. **illumination and vignetting**: the ring of ``led_count`` LEDs lights the field unevenly (a ripple of relative
   amplitude ``led_ripple`` with the LED count around the ring, rising towards the rim), and the lens falls off
   with the natural cos⁴ law plus mechanical vignetting, ``vignetting`` at the field corner (a relative loss of
   10-30 % at the corner is typical of dermoscopy optics; Quigley et al., "Dermoscopy: a review of the optics",
   2015, and the flat-field corrections of Kittler et al.);
2. **lens MTF and lateral chromatic aberration**: a Gaussian PSF of ``mtf_sigma_px`` [pixels] (MTF50 at
   0.187/σ cycles/pixel) and a red/blue magnification difference ``chromatic_px`` [pixels at the field corner]
   (kornia ops; differentiable);
3. **sensor**: a Bayer RGGB mosaic with photon and read noise (``full_well_electrons``, ``read_noise_electrons``;
   small-pixel CMOS sensors hold 5,000-10,000 e⁻ at full well with 2-5 e⁻ read noise, EMVA 1288 datasheets),
   then bilinear demosaicing (:func:`kornia.color.raw_to_rgb`);
4. **colour rendering**: the device profile (:class:`ColourProfile`): white-balance gains and a 3 × 3 colour
   matrix on the linear values, the sRGB curve and a tone exponent;
5. **compression**: JPEG at ``jpeg_quality`` (:func:`kornia.enhance.jpeg_codec_differentiable`, a differentiable
   JPEG approximation; the 8-bit quantisation before it is non-differentiable: a straight-through rounding);
6. **contact devices**: ``bubbles_per_mm2`` air bubbles in the immersion fluid, bright-rimmed discs.

Everything runs on the input's dtype and device; the random parts draw only from the ``generator`` given.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path

import torch
from torch import Tensor

from ..errors import ShapeError, ValidationError
from .camera.sensor import add_sensor_noise, srgb_encode

__all__ = ["ColourProfile", "DeviceArtefacts", "load_device_profile", "DEVICE_PROFILE"]

_SRC = "skinoptics.imaging.device_artefacts"
#: The device profile calibrated on the PH² dev patches by ``fitting/device_profile.py`` (its result file,
#: ``models/devices/ph2_profile.json``, shipped as package data of ``skinoptics.models``).
DEVICE_PROFILE = Path(str(resources.files("skinoptics.models").joinpath("devices", "ph2_profile.json")))


@dataclass(frozen=True)
class ColourProfile:
    """The camera's colour rendering: ``out = srgb(M · diag(gains) · lin) ** tone``.

    Attributes
    ----------
    gains : tuple of 3 float
        White-balance gains (R, G, B), dimensionless.
    matrix : tuple of 9 float
        Row-major 3 × 3 colour matrix on linear RGB (identity: no change).
    tone : float
        Exponent of the tone curve on the encoded values (1: the plain sRGB curve; < 1 brightens the mid-tones).
    """

    gains: tuple = (1.0, 1.0, 1.0)
    matrix: tuple = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    tone: float = 1.0

    def __post_init__(self):
        if len(self.gains) != 3 or not all(math.isfinite(g) and g > 0 for g in self.gains):
            raise ValidationError("gains", self.gains, "3 positive finite numbers", source=_SRC)
        if len(self.matrix) != 9 or not all(math.isfinite(m) for m in self.matrix):
            raise ValidationError("matrix", self.matrix, "9 finite numbers (row-major 3 × 3)", source=_SRC)
        if not (math.isfinite(self.tone) and 0.2 <= self.tone <= 5.0):
            raise ValidationError("tone", self.tone, "[0.2, 5]", source=_SRC)

    def apply(self, linear: Tensor) -> Tensor:
        """Linear ``(B, 3, H, W)`` → encoded ``(B, 3, H, W)`` in [0, 1]."""
        g = linear.new_tensor(self.gains).view(1, 3, 1, 1)
        M = linear.new_tensor(self.matrix).view(3, 3)
        x = torch.einsum("ij,bjhw->bihw", M, linear * g)
        y = srgb_encode(x.clamp(0.0, 1.0))
        return y.clamp_min(1e-6) ** self.tone


def load_device_profile(path=DEVICE_PROFILE) -> tuple["ColourProfile", float]:
    """The calibrated ``(ColourProfile, mtf_sigma_px)`` from a result file of ``fitting/device_profile.py``."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
        prof = data["profile"]
        return ColourProfile(tuple(prof["gains"]), tuple(prof["matrix"]), float(prof["tone"])), float(
            data["mtf_sigma_px"]
        )
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ValidationError("device profile", str(p), f"a fitting/device_profile.py result file ({exc})") from None


def _calibrated():
    return load_device_profile() if DEVICE_PROFILE.exists() else (ColourProfile(), 0.6)


@dataclass(frozen=True)
class DeviceArtefacts:
    """Options of the device's rendering (see the module docstring); lengths in pixels of the rendered image.

    ``field_of_view_px`` is the device's full field (the rendered image is its centre), so that illumination and
    vignetting vary as they would across the whole dermatoscope image (768 px: the Tuebinger Mole Analyzer of PH²).
    The defaults are the cited typical values and the PH²-calibrated profile (:data:`DEVICE_PROFILE`).
    """

    led_count: int = 8
    led_ripple: float = 0.04
    vignetting: float = 0.2
    field_of_view_px: float = 768.0
    mtf_sigma_px: float | None = None
    chromatic_px: float = 0.5
    noise: bool = True
    full_well_electrons: float = 6000.0
    read_noise_electrons: float = 3.0
    bayer: bool = True
    jpeg_quality: float | None = 92.0
    bubbles_per_mm2: float = 0.0
    pixel_pitch_mm: float = 0.025
    profile: ColourProfile | None = None

    def __post_init__(self):
        for f in ("led_ripple", "vignetting"):
            v = getattr(self, f)
            if not (math.isfinite(v) and 0.0 <= v < 1.0):
                raise ValidationError(f, v, "[0, 1)", source=_SRC)
        for f in ("chromatic_px", "bubbles_per_mm2", "read_noise_electrons"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 0):
                raise ValidationError(f, v, "[0, inf)", source=_SRC)
        for f in ("field_of_view_px", "full_well_electrons", "pixel_pitch_mm"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0):
                raise ValidationError(f, v, "(0, inf)", source=_SRC)
        if self.mtf_sigma_px is not None and not (math.isfinite(self.mtf_sigma_px) and self.mtf_sigma_px >= 0):
            raise ValidationError(
                "mtf_sigma_px", self.mtf_sigma_px, "[0, inf) pixels or None (calibrated)", source=_SRC
            )
        if self.jpeg_quality is not None and not (1 <= self.jpeg_quality <= 100):
            raise ValidationError("jpeg_quality", self.jpeg_quality, "[1, 100] or None (no compression)", source=_SRC)
        if not (isinstance(self.led_count, int) and self.led_count >= 0):
            raise ValidationError("led_count", self.led_count, "a non-negative int", source=_SRC)
        if self.profile is None or self.mtf_sigma_px is None:
            prof, sigma = _calibrated()
            object.__setattr__(self, "profile", self.profile or prof)
            object.__setattr__(self, "mtf_sigma_px", sigma if self.mtf_sigma_px is None else self.mtf_sigma_px)

    @classmethod
    def off(cls) -> "DeviceArtefacts":
        """Every effect off and the identity colour rendering: a clean sRGB image of the linear values."""
        return cls(
            led_ripple=0.0,
            vignetting=0.0,
            mtf_sigma_px=0.0,
            chromatic_px=0.0,
            full_well_electrons=1.0,
            read_noise_electrons=0.0,
            bayer=False,
            jpeg_quality=None,
            noise=False,
            profile=ColourProfile(),
        )

    def with_(self, **changes) -> "DeviceArtefacts":
        """A copy with some options changed (:func:`dataclasses.replace`)."""
        return replace(self, **changes)

    # ------------------------------------------------------------------ the steps
    def illumination(self, h: int, w: int, dtype, device) -> Tensor:
        """Relative irradiance × vignetting ``(1, 1, H, W)`` of the centred ``(H, W)`` crop of the device field."""
        y = torch.arange(h, dtype=dtype, device=device) - (h - 1) / 2
        x = torch.arange(w, dtype=dtype, device=device) - (w - 1) / 2
        yy, xx = torch.meshgrid(y, x, indexing="ij")
        half_diag = self.field_of_view_px * math.hypot(1.0, 0.73) / 2  # 768 × 560 field
        r = torch.hypot(xx, yy) / half_diag
        ring = 1 + self.led_ripple * r**2 * torch.cos(self.led_count * torch.atan2(yy, xx))
        vig = 1 - self.vignetting * r**2
        return (ring * vig)[None, None]

    def optics(self, img: Tensor) -> Tensor:
        """Lens blur (Gaussian PSF) and lateral chromatic aberration (R magnified, B reduced) of ``(B, 3, H, W)``."""
        import kornia

        if self.chromatic_px > 0:
            h, w = img.shape[-2:]
            half_diag = self.field_of_view_px * math.hypot(1.0, 0.73) / 2
            s = self.chromatic_px / half_diag
            scales = img.new_tensor([[1 + s, 1 + s], [1.0, 1.0], [1 - s, 1 - s]])
            chans = [
                kornia.geometry.transform.scale(
                    img[:, c : c + 1], scales[c : c + 1].expand(img.shape[0], 2), padding_mode="reflection"
                )
                for c in range(3)
            ]
            img = torch.cat(chans, 1)
        if self.mtf_sigma_px > 0:
            k = 2 * int(math.ceil(3 * self.mtf_sigma_px)) + 1
            img = kornia.filters.gaussian_blur2d(img, (k, k), (self.mtf_sigma_px, self.mtf_sigma_px), "reflect")
        return img

    def sensor(self, img: Tensor, generator: torch.Generator | None) -> Tensor:
        """Bayer RGGB mosaic, photon + read noise, bilinear demosaic ``(B, 3, H, W)`` (even H, W for the mosaic)."""
        import kornia

        if self.bayer:
            B, _, H, W = img.shape
            raw = torch.zeros(B, 1, H, W, dtype=img.dtype, device=img.device)
            raw[:, 0, 0::2, 0::2] = img[:, 0, 0::2, 0::2]
            raw[:, 0, 0::2, 1::2] = img[:, 1, 0::2, 1::2]
            raw[:, 0, 1::2, 0::2] = img[:, 1, 1::2, 0::2]
            raw[:, 0, 1::2, 1::2] = img[:, 2, 1::2, 1::2]
            if self.noise:
                raw = add_sensor_noise(
                    raw,
                    full_well_electrons=self.full_well_electrons,
                    read_noise_electrons=self.read_noise_electrons,
                    generator=generator,
                )
            return kornia.color.raw_to_rgb(raw, kornia.color.CFA.BG)  # kornia names RGGB "BG"
        if self.noise:
            img = add_sensor_noise(
                img,
                full_well_electrons=self.full_well_electrons,
                read_noise_electrons=self.read_noise_electrons,
                generator=generator,
            )
        return img

    def bubbles(self, img: Tensor, generator: torch.Generator | None) -> Tensor:
        """Air bubbles in the contact fluid: discs of 0.05-0.4 mm radius, a bright rim and a slightly dark core."""
        B, _, H, W = img.shape
        area = H * W * self.pixel_pitch_mm**2
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        n = int(torch.poisson(torch.tensor([self.bubbles_per_mm2 * area], dtype=torch.float64), generator=gen))
        yy, xx = torch.meshgrid(
            torch.arange(H, dtype=img.dtype, device=img.device),
            torch.arange(W, dtype=img.dtype, device=img.device),
            indexing="ij",
        )
        f = torch.ones_like(xx)
        for _ in range(n):
            cy, cx = (torch.rand(2, generator=gen, dtype=torch.float64) * torch.tensor([H, W])).tolist()
            r = float(0.05 + 0.35 * torch.rand((), generator=gen, dtype=torch.float64)) / self.pixel_pitch_mm
            d = torch.hypot(xx - cx, yy - cy) / r
            rim = torch.exp(-0.5 * ((d - 1) / 0.08) ** 2)
            f = f * (1 + 0.6 * rim) * torch.where(d < 1, 0.93, 1.0)
        return img * f

    def sensor_rgb(self, linear: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Steps 1-3 (illumination, bubbles, optics, sensor): linear ``(B, 3, H, W)`` → demosaiced linear RGB."""
        if linear.dim() != 4 or linear.shape[1] != 3:
            raise ShapeError(f"{_SRC}: linear image must be (B, 3, H, W); got {tuple(linear.shape)}")
        B, _, H, W = linear.shape
        img = linear * self.illumination(H, W, linear.dtype, linear.device)
        if self.bubbles_per_mm2 > 0:
            img = self.bubbles(img, generator)
        img = self.optics(img)
        return self.sensor(img, generator)

    def finish(self, rgb: Tensor) -> Tensor:
        """Steps 4-5: demosaiced linear RGB ``(B, 3, H, W)`` → colour-rendered, 8-bit, compressed image in [0, 1]."""
        B = rgb.shape[0]
        out = self.profile.apply(rgb)
        q = torch.round(out * 255) / 255
        out = out + (q - out).detach()  # 8-bit quantisation, straight-through (non-differentiable step)
        if self.jpeg_quality is not None:
            import kornia

            H, W = out.shape[-2:]
            ph, pw = (-H) % 16, (-W) % 16  # the codec works on whole 16 × 16 macro-blocks
            x = torch.nn.functional.pad(out.float(), (0, pw, 0, ph), mode="replicate")
            q = x.new_full((B,), float(self.jpeg_quality))
            out = kornia.enhance.jpeg_codec_differentiable(x, q)[..., :H, :W].to(out.dtype).clamp(0, 1)
        return out

    def apply(self, linear: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Linear white-balanced image ``(B, 3, H, W)`` → the device's rendered image ``(B, 3, H, W)`` in [0, 1]."""
        return self.finish(self.sensor_rgb(linear, generator))


def artefact_fields() -> tuple[str, ...]:
    """The option names of :class:`DeviceArtefacts` (for device descriptions)."""
    return tuple(f.name for f in fields(DeviceArtefacts) if not f.name.startswith("_"))
