"""The virtual dermatoscope: phantom + per-pixel maps → spectral reflectance → lateral spread → camera image.

:class:`Dermatoscope` ties the pieces together and is end-to-end differentiable (maps, exposure and concentrations
may require grad). Its skip rules are exact or carry a stated bound:

- the rules of :func:`skinoptics.imaging.scene.reflectance_image` (unique columns, constant maps, empty slabs);
- **negligible wavelengths** (:func:`camera_band`): wavelengths whose share of every channel's white signal is
  below ``band_tolerance`` are not solved. Since 0 ≤ R ≤ 1 the error of each white-balanced linear channel is at
  most the summed share of the dropped wavelengths (reported as ``stats["band_error_bound"]``);
- **lateral spread** is skipped where there is no lesion contrast or where the kernel's RMS radius is below half
  a pixel (:func:`skinoptics.imaging.lateral.apply_lateral_spread`);
- the **background** (no-lesion) reflectance the lateral spread needs is solved only where ``lesion_mask > 0``;
  elsewhere the with-lesion column already is the background column (exact).

Gradients: every map (including the lesion depth, through the 1-D columns and the depth-node interpolation of
the lateral kernel), the camera exposure and the blur sigma are differentiable (``tests/test_imaging_grad.py``
checks them against finite differences). Large images are solved in chunks with gradient checkpointing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..tissue import SkinModel
from .camera import DEFAULT_EXTINCTION_RATIO, Camera, ContactPlate, dermoscopy_reflectance
from .device_artefacts import DeviceArtefacts
from .lateral import apply_lateral_spread
from .scene import SkipRules, reflectance_image

__all__ = ["camera_band", "Dermatoscope", "DermoscopyResult"]

_LESION_GEOMETRY = ("lesion_mask", "lesion_depth_mm", "lesion_thickness_mm")


def camera_band(camera: Camera, tolerance: float = 1e-4) -> tuple[Tensor, float]:
    """Wavelengths that matter to the camera.

    Returns ``(keep, bound)``: a bool mask ``(L,)`` of wavelengths whose share of some channel's white signal,
    |K_ci| / Σ_i |K_ci| (dimensionless; ``K = camera.kernel``, which is E(λ_i) S_c(λ_i) w_i for the sampled
    quadratures), is at least ``tolerance``, and the worst channel's summed share of the dropped ones, which bounds
    the relative error of that channel for any reflectance in [0, 1].
    """
    contrib = camera.kernel.abs()  # (3, L): what each wavelength contributes to each channel
    share = contrib / contrib.sum(-1, keepdim=True)
    keep = (share >= tolerance).any(0)
    bound = float((share * (~keep)[None]).sum(-1).max())
    return keep, bound


@dataclass(frozen=True)
class DermoscopyResult:
    """Output of :meth:`Dermatoscope.render`.

    Attributes
    ----------
    image : Tensor ``(B, 3, H, W)``
        Camera image in [0, 1] (after the response curve).
    linear : Tensor ``(B, 3, H, W)``
        White-balanced linear camera values before clipping (1 = the white diffuser at exposure 1).
    reflectance : Tensor ``(B, L, H, W)``
        Apparent spectral reflectance the camera integrated (diffuse after lateral spread, plus the specular
        part the polariser lets through); zero at wavelengths skipped by the band rule.
    stats : dict
        What was computed and skipped.
    """

    image: Tensor
    linear: Tensor
    reflectance: Tensor
    stats: dict = field(default_factory=dict)


@dataclass
class Dermatoscope:
    """A virtual dermatoscope.

    A ``surface_shading`` map ``(B, H, W)`` in (0, 1] among the maps (the skin relief's shading,
    :func:`skinoptics.tissue.microstructure.skin_microstructure`) multiplies the apparent reflectance.

    Attributes
    ----------
    camera : Camera
        Wavelength grid, illuminant, sensitivities, response, geometry (pixel pitch [mm/pixel]).
    method : str
        Solver (``"km"`` or ``"diffusion"``).
    polarised : bool
        Cross-polarised (specular removed) or non-polarised (specular added) dermoscopy.
    contact_plate : ContactPlate or None
        Contact plate with immersion fluid: the skin sees the fluid's index above it, and the plate and fluid film
        are solved as clear layers on top of the skin with air above (:meth:`ContactPlate.cover`), so light outside
        the air escape cone is trapped and returned to the skin.
    lateral : bool
        Apply the depth-dependent lateral spread of the lesion contrast.
    halo : bool
        With ``lateral``: add the side-wall loss of an absorbing lesion, the dark halo just outside its edge
        (:mod:`skinoptics.imaging.lateral`, item 7). False: the contrast-conserving spread alone (for comparison).
    skip : SkipRules
        Exact shortcuts of the spectral solve.
    band_tolerance : float
        Negligible-wavelength threshold (0 solves every wavelength).
    extinction_ratio : float
        Crossed-polariser extinction.
    chunk_columns : int, optional
        Columns solved at once (memory bound; gradient checkpointing per chunk when maps require grad); default
        as :func:`skinoptics.imaging.scene.reflectance_image`.
    compile : bool
        Run the 1-D solver through :func:`torch.compile` (see :func:`skinoptics.imaging.scene.reflectance_image`).
    table_levels : int, optional
        Opt-in tabulated mode of :func:`skinoptics.imaging.scene.reflectance_image` (exact solves on the needed
        nodes of a grid over the varying maps, multilinear interpolation per pixel; its error is measured by
        ``skinoptics bench --suite speed``). None (default): every column is solved exactly.
    depolarisation : bool
        Cross-polarised only: the superficial backscatter that keeps its polarisation is rejected with the glare
        (:mod:`skinoptics.imaging.polarisation`, depth-dependent retention). False (default): all diffuse light is
        taken as depolarised.
    artefacts : DeviceArtefacts, optional
        The device's own rendering of the linear image (:mod:`skinoptics.imaging.device_artefacts`: illumination,
        vignetting, MTF, chromatic aberration, mosaic, noise, demosaicing, colour profile, JPEG); ``image`` is then
        its output. None (default): the camera's response curve alone (a clean physics image).
    """

    camera: Camera
    method: str = "km"
    polarised: bool = True
    contact_plate: ContactPlate | None = None
    lateral: bool = True
    halo: bool = True
    skip: SkipRules = field(default_factory=SkipRules)
    band_tolerance: float = 1e-4
    extinction_ratio: float = DEFAULT_EXTINCTION_RATIO
    chunk_columns: int | None = None
    compile: bool = False
    table_levels: int | None = None
    depolarisation: bool = False
    artefacts: DeviceArtefacts | None = None

    @staticmethod
    def _thickness(model, md) -> float:
        """Lesion thickness [mm] for the side-wall term: the phantom's, or the mean of a ``lesion_thickness_mm``
        map over the lesion (``lesion_mask`` > 0, or thickness > 0)."""
        t = md.get("lesion_thickness_mm")
        if not isinstance(t, Tensor):
            return float(model.lesion.thickness_mm if t is None else t)
        with torch.no_grad():
            mask = md.get("lesion_mask")
            where = (mask > 0) if isinstance(mask, Tensor) else (t > 0)
            where = where & (t > 0)
            return float(t[where].mean()) if bool(where.any()) else float(model.lesion.thickness_mm)

    def _solve(self, model, wl, maps, lesion_depth_mm=None):
        """:func:`reflectance_image` of ``maps`` with this dermatoscope's solver, skip rules, chunking, compile,
        table and contact-plate settings."""
        return reflectance_image(
            model,
            wl,
            maps,
            method=self.method,
            skip=self.skip,
            lesion_depth_mm=lesion_depth_mm,
            chunk_columns=self.chunk_columns,
            compile=self.compile,
            table_levels=self.table_levels,
            cover=self.contact_plate,
        )

    def _background(self, model, wl, md, diffuse, stats):
        """1-D reflectance without the lesion ``(B, L, H, W)``.

        Where ``lesion_mask`` is 0 the lesion has zero thickness, so the with-lesion column already is the
        background column (exact: splitting a layer at the lesion depth is a no-op) and only the pixels with
        a lesion are solved again.
        """
        B, L, H, W = diffuse.shape
        bg_maps = {k: v for k, v in md.items() if k not in _LESION_GEOMETRY}
        mask = md.get("lesion_mask")
        if mask is None:
            idx = None
        else:
            with torch.no_grad():
                idx = (mask.reshape(-1) > 0).nonzero().squeeze(1)
            if idx.numel() == B * H * W:
                idx = None
        if idx is None:  # the lesion is everywhere: solve the whole background
            if not bg_maps:
                bg_maps = {"lesion_mask": torch.zeros(B, H, W, dtype=wl.dtype, device=wl.device)}
            bg = self._solve(model, wl, bg_maps)
            stats["background"] = dict(bg.stats, pixels_solved=B * H * W)
            return bg.diffuse
        flat = diffuse.permute(1, 0, 2, 3).reshape(L, B * H * W)
        if idx.numel() == 0:
            stats["background"] = dict(pixels_solved=0)
            return diffuse
        P = idx.numel()
        sub = {k: v.to(dtype=wl.dtype, device=wl.device).reshape(1, 1, -1)[..., idx] for k, v in bg_maps.items()}
        if not sub:
            sub = {"lesion_mask": torch.zeros(1, 1, P, dtype=wl.dtype, device=wl.device)}
        bg = self._solve(model, wl, sub)
        stats["background"] = dict(bg.stats, pixels_solved=P)
        flat = flat.index_copy(1, idx, bg.diffuse.reshape(L, P))
        return flat.reshape(L, B, H, W).permute(1, 0, 2, 3)

    def render(
        self, model: SkinModel, maps, *, map_names=None, lesion_depth_mm=None, generator: torch.Generator | None = None
    ) -> DermoscopyResult:
        """Render per-pixel maps ``(B, H, W)`` of a phantom into a dermoscopy image.

        Parameters
        ----------
        model : SkinModel
            The phantom.
        maps : dict or Tensor
            Per-pixel maps (e.g. ``{"lesion_mask": mask}``), see :meth:`SkinModel.optical_properties`.
        lesion_depth_mm : float, optional
            Scalar lesion top depth [mm] where no ``lesion_depth_mm`` map is given (default: the phantom's).
        generator : torch.Generator, optional
            Seeded noise generator (when the camera adds noise).
        """
        cam = self.camera
        wl_all = cam.wavelengths
        md = dict(SkinModel.maps_to_dict(maps, map_names))
        shading = md.pop("surface_shading", None)
        # the lateral spread's escape boundary: under a plate with air above the diffuse light escapes through the
        # air cone (the rest is trapped and returned), so its boundary is the phantom's own (air), not the fluid's
        escape_model = model
        if self.contact_plate is not None:
            # the skin meets the fluid; the plate's clear layers (air above) are put on top of every column's stack
            # by reflectance_image(cover=...), so the solver handles the air escape cone (TIR in the plate) itself
            model = model.with_media(n_above=self.contact_plate.fluid_index)
        stats: dict = {}
        if self.band_tolerance > 0:
            keep, bound = camera_band(cam, self.band_tolerance)
        else:
            keep, bound = torch.ones_like(wl_all, dtype=torch.bool), 0.0
        stats.update(wavelengths=int(wl_all.numel()), wavelengths_solved=int(keep.sum()), band_error_bound=bound)
        wl = wl_all[keep]
        has_lesion = any(k in md for k in _LESION_GEOMETRY) or lesion_depth_mm is not None
        spec = self._solve(model, wl, md, lesion_depth_mm=lesion_depth_mm)
        stats["with_lesion"] = spec.stats
        diffuse = spec.diffuse
        if self.lateral and has_lesion and model.lesion is not None:
            bg_diffuse = self._background(model, wl, md, diffuse, stats)
            depth = md.get(
                "lesion_depth_mm", lesion_depth_mm if lesion_depth_mm is not None else model.lesion.default_depth_mm
            )
            if isinstance(depth, Tensor):
                depth = depth.to(dtype=wl.dtype, device=wl.device)  # differentiable (node interpolation)
            diffuse = apply_lateral_spread(
                diffuse,
                bg_diffuse,
                escape_model.optical_properties(wl),
                depth,
                cam.pixel_pitch_mm,
                lesion_mask=md.get("lesion_mask"),
                stats=stats,
                lesion_props=model.lesion_properties(wl),
                halo=self.halo,
                lesion_thickness_mm=self._thickness(model, md),
            )
        specular = spec.specular
        if self.polarised and self.depolarisation:
            from .polarisation import crossed_components, polarised_backscatter

            corner = {k: v[:1, :1, :1] for k, v in md.items() if isinstance(v, Tensor)}  # a skin pixel
            r_pol = polarised_backscatter(model, wl, method=self.method, maps=corner)
            diffuse, kept = crossed_components(diffuse, r_pol)
            specular = kept + specular
            stats["polarised_backscatter"] = [float(v) for v in r_pol]
        apparent = dermoscopy_reflectance(
            diffuse,
            specular,
            polarised=self.polarised,
            extinction_ratio=self.extinction_ratio,
            contact_plate=self.contact_plate,
        )
        if shading is not None:
            apparent = apparent * shading.to(apparent)[:, None]
        if bool(keep.all()):
            full = apparent
        else:
            B, _, H, W = apparent.shape
            full = apparent.new_zeros(B, wl_all.numel(), H, W)
            full = full.index_copy(1, keep.nonzero().squeeze(1), apparent)
        out = cam.capture(full, generator)
        image = out.image if self.artefacts is None else self.artefacts.apply(out.linear, generator)
        return DermoscopyResult(image, out.linear, full, stats)
