"""What a Monte Carlo run returns: the :class:`MCResult` tallies, and the :class:`ImageGrid` an image is binned on.

Lengths in mm; reflectances dimensionless (Rd(ρ) and point-source images per mm²); tallies per wavelength ``(L,)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import Tensor

__all__ = ["MCResult", "ImageGrid"]


@dataclass(frozen=True)
class ImageGrid:
    """A pixel grid on the tissue surface for the reflectance image.

    Attributes
    ----------
    fov_mm : float or (float, float)
        Field of view (x, y) [mm], centred on ``center_mm``.
    pixels : int or (int, int)
        Number of pixels (nx, ny).
    center_mm : (float, float)
        Centre of the field of view [mm].
    """

    fov_mm: float | tuple[float, float]
    pixels: int | tuple[int, int]
    center_mm: tuple[float, float] = (0.0, 0.0)

    @property
    def fov_xy(self) -> tuple[float, float]:
        f = self.fov_mm
        return (float(f), float(f)) if not isinstance(f, (tuple, list)) else (float(f[0]), float(f[1]))

    @property
    def pixels_xy(self) -> tuple[int, int]:
        p = self.pixels
        return (int(p), int(p)) if not isinstance(p, (tuple, list)) else (int(p[0]), int(p[1]))

    @property
    def pixel_area_mm2(self) -> float:
        (fx, fy), (nx, ny) = self.fov_xy, self.pixels_xy
        return (fx / nx) * (fy / ny)


@dataclass
class MCResult:
    """Tallies of a Monte Carlo run, per wavelength. All reflectances exclude the specular part unless named so.

    Attributes
    ----------
    diffuse_reflectance, diffuse_reflectance_se : Tensor (L,)
        Diffuse reflectance Rd (weight escaping through the top surface per photon) and its standard error
        (standard deviation of the sub-run means / sqrt(number of sub-runs)) [dimensionless].
    transmittance, transmittance_se : Tensor (L,)
        Total transmittance through the bottom of the stack and its standard error [dimensionless].
    specular : Tensor (L,)
        Specular reflectance at entry [dimensionless].
    absorbed : Tensor (L, N)
        Fraction absorbed per layer (zero-thickness layers absorb nothing) [dimensionless].
    absorbed_inclusion : Tensor (L,) or None
        Fraction absorbed in the inclusion.
    roulette_gain : Tensor (L,)
        Net weight per photon created by Russian roulette (zero on average). ``specular + Rd + Tt + ΣA −
        roulette_gain − lost == 1`` to float rounding.
    lost : Tensor (L,)
        Weight per photon that left to infinity sideways (only possible in non-scattering media) [dimensionless].
    radial_edges_mm : Tensor (B+1,) or None
        Bin edges of the radial profile [mm].
    radial_reflectance, radial_reflectance_se : Tensor (L, B) or None
        Rd(ρ): weight escaping in each annulus per annulus area per photon [1/mm²] (MCML convention).
    image, image_se : Tensor (L, ny, nx) or None
        Reflectance image. For an extended source (``wide``, or ``diffuse`` with a footprint) it is the local
        diffuse reflectance under the incident fluence [dimensionless]; for a point source it is weight per pixel
        area per photon [1/mm²].
    n_photons : int
        Photons traced (each at every wavelength).
    elapsed_s : float
        Wall-clock time of the transport [s].
    photons_per_second : float
        ``n_photons / elapsed_s`` (photons traced at all L wavelengths each).
    packets_per_second : float
        ``n_photons · L / elapsed_s`` (photon-wavelength packets).
    """

    diffuse_reflectance: Tensor
    diffuse_reflectance_se: Tensor
    transmittance: Tensor
    transmittance_se: Tensor
    specular: Tensor
    absorbed: Tensor
    absorbed_inclusion: Tensor | None
    roulette_gain: Tensor
    lost: Tensor
    radial_edges_mm: Tensor | None
    radial_reflectance: Tensor | None
    radial_reflectance_se: Tensor | None
    image: Tensor | None
    image_se: Tensor | None
    n_photons: int
    elapsed_s: float
    wavelengths: Tensor | None = None
    source: str = "pencil"
    n_batches: int = 1
    extra: dict = field(default_factory=dict)

    @property
    def photons_per_second(self) -> float:
        return self.n_photons / max(self.elapsed_s, 1e-12)

    @property
    def packets_per_second(self) -> float:
        return self.n_photons * self.diffuse_reflectance.shape[-1] / max(self.elapsed_s, 1e-12)

    @property
    def total_reflectance(self) -> Tensor:
        """Rd + specular [dimensionless]."""
        return self.diffuse_reflectance + self.specular

    @property
    def energy_balance(self) -> Tensor:
        """specular + Rd + Tt + absorbed − roulette gain − lost: equals 1 to float rounding (L,)."""
        a = self.absorbed.sum(-1)
        if self.absorbed_inclusion is not None:
            a = a + self.absorbed_inclusion
        return self.specular + self.diffuse_reflectance + self.transmittance + a - self.roulette_gain - self.lost
