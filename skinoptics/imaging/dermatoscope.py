"""The virtual dermatoscope: phantom + per-pixel maps → spectral reflectance → lateral spread → camera image.

:class:`Dermatoscope` ties the pieces together and is end-to-end differentiable (maps, exposure and concentrations
may require grad). Its skip rules are exact or carry a stated bound:

- the rules of :func:`skinoptics.imaging.scene.reflectance_image` (unique columns, constant maps, empty slabs);
- **negligible wavelengths** (:func:`camera_band`): wavelengths whose share of every channel's white signal is
  below ``band_tolerance`` are not solved. Since 0 ≤ R ≤ 1 the error of each white-balanced linear channel is at
  most the summed share of the dropped wavelengths (reported as ``stats["band_error_bound"]``);
- **lateral transport** of every per-pixel map (:func:`skinoptics.imaging.lateral.lateral_transport`) solves one
  background column plus one column per mapped field, and skips a depth band where there is no contrast or where
  its kernel's RMS radius is below half a pixel;

Gradients: every map (including the lesion depth, through the 1-D columns and the depth-node interpolation of
the lateral kernel), the camera exposure and the blur sigma are differentiable (``tests/test_imaging_grad.py``
checks them against finite differences). Large images are solved in chunks with gradient checkpointing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
from torch import Tensor

from ..errors import ValidationError
from ..solvers import DEFAULT_IMAGE_SOLVER
from ..tissue import SkinModel
from .camera import DEFAULT_EXTINCTION_RATIO, Camera, CameraGeometry, ContactPlate, dermoscopy_reflectance
from .camera.grid import parse_wavelength_grid
from .device_artefacts import DeviceArtefacts
from .lateral import lateral_transport
from .scene import SkipRules, reflectance_image

__all__ = ["camera_band", "camera_from_device", "device_table", "Dermatoscope", "DermoscopyResult", "DEVICE_KEYS"]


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
        Solver: any name of the registry that renders images (:func:`skinoptics.solvers.image_solvers`; default
        :data:`~skinoptics.solvers.DEFAULT_IMAGE_SOLVER`; see ``skinoptics render --help``).
    polarised : bool
        Cross-polarised (specular removed) or non-polarised (specular added) dermoscopy.
    contact_plate : ContactPlate or None
        Contact plate with immersion fluid: the skin sees the fluid's index above it, and the plate and fluid film
        are solved as clear layers on top of the skin with air above (:meth:`ContactPlate.cover`), so light outside
        the air escape cone is trapped and returned to the skin.
    lateral : bool
        Lateral light transport of every per-pixel map (Table 2 slab, library lesions, structures, texture):
        the contrast of each depth band spread by the kernel of its depth
        (:func:`skinoptics.imaging.lateral.lateral_transport`).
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
    method: str = DEFAULT_IMAGE_SOLVER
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
        spec = self._solve(model, wl, md, lesion_depth_mm=lesion_depth_mm)
        stats["with_lesion"] = spec.stats
        diffuse = spec.diffuse
        if self.lateral and md:  # every per-pixel map: Table 2 slabs, library lesions, structures, texture
            diffuse = lateral_transport(
                model,
                wl,
                md,
                diffuse,
                lambda m: self._solve(model, wl, m).diffuse,
                cam.pixel_pitch_mm,
                escape_model=escape_model,
                lesion_depth_mm=lesion_depth_mm,
                halo=self.halo,
                stats=stats,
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

    @classmethod
    def from_device(
        cls,
        device: dict | str,
        *,
        wavelengths="400:700:31",
        geometry=None,
        dtype=None,
        torch_device=None,
        camera: Camera | None = None,
        **options,
    ) -> Dermatoscope:
        """The one way to build a dermatoscope: from a device description (a trial spec's device table).

        Parameters
        ----------
        device : dict or str
            Device keys (:data:`DEVICE_KEYS`; missing keys take the :class:`Camera` / :class:`Dermatoscope`
            defaults), JSON text of them, or a ``.toml`` / ``.json`` file holding them (:func:`device_table`).
        wavelengths : str, list, dict or Tensor
            Any spelling of :func:`~skinoptics.imaging.camera.grid.parse_wavelength_grid` (``"400:700:31"``,
            ``"camera:12"``, ``"c12"``, ``"u8"``, ``[lo, hi, n]``, ``{camera = 12}``, a tensor [nm]); a named or
            camera-matched grid also sets the quadrature and integration range unless the device sets them.
        geometry : CameraGeometry or dict, optional
            Field of view [mm], image size [px] and working distance [mm]; a dict with ``field_of_view_mm``,
            ``pixels`` (int or (H, W)) and ``working_distance_mm`` (a trial spec's ``[imaging]`` table).
        dtype, torch_device : optional
            dtype and torch device of the wavelength nodes (and so of the camera's tensors).
        camera : Camera, optional
            This device's camera, already built by :func:`camera_from_device` (reused: building one resamples
            colour-science data and fits the colour correction); the device's camera keys are then not read.
        **options
            Render settings of :class:`Dermatoscope` that are not device hardware: ``method``, ``lateral``,
            ``halo``, ``skip``, ``band_tolerance``, ``chunk_columns``, ``compile``, ``table_levels``.
        """
        d = device_table(device)
        if camera is None:
            camera = camera_from_device(
                d, wavelengths=wavelengths, geometry=geometry, dtype=dtype, torch_device=torch_device
            )
        plate = d.get("contact_plate", False)
        if plate is True:
            plate = {}
        scope = {k: d[k] for k in ("polarised", "extinction_ratio", "depolarisation") if k in d}
        art = d.get("artefacts", False)
        if art is not False:  # the device's own look (issue 20): True for the cited defaults, or their fields
            fields = art if isinstance(art, dict) else {}
            scope["artefacts"] = DeviceArtefacts(**{"pixel_pitch_mm": camera.pixel_pitch_mm, **fields})
        bad = sorted(set(options) - _RENDER_OPTIONS)
        if bad:
            raise ValidationError(bad[0], options[bad[0]], ", ".join(sorted(_RENDER_OPTIONS)), source="from_device")
        return cls(camera, contact_plate=ContactPlate(**plate) if isinstance(plate, dict) else None, **scope, **options)

    def with_options(self, **options) -> Dermatoscope:
        """The same device (camera, optics) with other render settings (``method``, ``lateral``, ``skip``, …)."""
        bad = sorted(set(options) - _RENDER_OPTIONS - {"polarised", "extinction_ratio"})
        if bad:
            raise ValidationError(bad[0], options[bad[0]], ", ".join(sorted(_RENDER_OPTIONS)), source="with_options")
        return replace(self, **options)


_RENDER_OPTIONS = {"method", "lateral", "halo", "skip", "band_tolerance", "chunk_columns", "compile", "table_levels"}
#: Device keys of :meth:`Dermatoscope.from_device` → what they set (the trial spec's device table, plus the
#: camera's quadrature settings).
DEVICE_KEYS = {
    "name": "the device's name (not used to render)",
    "illuminant": "Camera illuminant (colour-science name)",
    "camera": "Camera sensitivities (colour-science camera or CIE observer name)",
    "colour_correction": "Camera colour correction to linear sRGB (bool)",
    "white_balance": "Camera per-channel white balance (bool)",
    "response": "Camera response curve ('srgb', 'gamma', 'linear')",
    "gamma": "Camera gamma of response 'gamma'",
    "exposure": "Camera exposure (white diffuser's linear value)",
    "blur_sigma_mm": "Camera Gaussian lens blur [mm] (0: none)",
    "noise": "false, true or {full_well_electrons, read_noise_electrons} [e-]",
    "quadrature": "Camera spectral quadrature (default: the wavelength grid's)",
    "spectral_range_nm": "Camera projected integration range [nm] (default: the wavelength grid's)",
    "polarised": "cross-polarised (true) or non-polarised dermoscopy",
    "contact_plate": "false, true or {plate_index, fluid_index, plate_mm, fluid_mm}",
    "extinction_ratio": "crossed-polariser extinction",
    "depolarisation": "cross-polarised: also reject the superficial light that keeps its polarisation (bool)",
    "artefacts": "false, true or DeviceArtefacts fields: LED ripple, vignetting, MTF, noise, Bayer, JPEG, bubbles",
}
_CAMERA_ARGS = {
    "illuminant": "illuminant",
    "camera": "sensitivities",
    "colour_correction": "colour_correction",
    "white_balance": "white_balance",
    "response": "response",
    "gamma": "gamma",
    "exposure": "exposure",
    "quadrature": "quadrature",
    "spectral_range_nm": "spectral_range_nm",
}


def device_table(device: dict | str) -> dict:
    """A device description as a dict: a dict (checked), JSON text, or a ``.toml`` / ``.json`` file whose top level
    (or ``[device]`` table) holds the :data:`DEVICE_KEYS`. Unknown keys raise a :class:`ValidationError`."""
    source = "device"
    if isinstance(device, str):
        text = device.strip()
        if text.startswith("{"):
            device = json.loads(text)
        else:
            path = Path(device)
            if not path.is_file():
                raise ValidationError("device", device, "a device dict, JSON text or a .toml/.json file", source=source)
            source = str(path)
            if path.suffix.lower() == ".toml":
                import tomllib

                device = tomllib.loads(path.read_text())
            else:
                device = json.loads(path.read_text())
            device = device.get("device", device)
    if not isinstance(device, dict):
        raise ValidationError("device", type(device).__name__, "a device dict, JSON text or a file", source=source)
    for k in device:
        if k not in DEVICE_KEYS:
            raise ValidationError(k, device[k], "a device key: " + ", ".join(DEVICE_KEYS), source=source)
    return dict(device)


def camera_from_device(device: dict | str, *, wavelengths="400:700:31", geometry=None, dtype=None, torch_device=None):
    """The :class:`Camera` of a device description (the camera half of :meth:`Dermatoscope.from_device`, for
    callers that need a camera alone, e.g. to read a Monte Carlo reflectance image or to fit a photograph)."""
    d = device_table(device)
    kw = {arg: d[k] for k, arg in _CAMERA_ARGS.items() if k in d}
    grid = parse_wavelength_grid(
        wavelengths,
        illuminant=d.get("illuminant"),
        sensitivities=d.get("camera"),
        dtype=dtype,
        device=torch_device,
        source="device wavelengths",
    )
    kw.setdefault("quadrature", grid.quadrature)
    if kw["quadrature"] == "projected":
        kw.setdefault("spectral_range_nm", grid.spectral_range_nm)
    blur = d.get("blur_sigma_mm")
    if blur is not None and not (isinstance(blur, (int, float)) and blur == 0):
        kw["blur_sigma_mm"] = blur
    noise = d.get("noise", False)
    if noise is not False:
        kw.update(noise=True, **(noise if isinstance(noise, dict) else {}))
    if isinstance(geometry, dict):
        px = geometry["pixels"]
        geometry = CameraGeometry(
            float(geometry["field_of_view_mm"]),
            (px, px) if isinstance(px, int) else tuple(px),
            float(geometry.get("working_distance_mm", 6.0)),
        )
    return Camera(grid.nodes, geometry=geometry, **kw)
