"""Monte Carlo image-reference cases (issue 14): the validation scene in air, under an immersion fluid, under a glass
contact plate, and library lesions in a realistic skin — one definition for the generator
(``benchmarks/mc_image_reference.py --case NAME``) and for the scoring of the fast path against the cached file.

A case is a host phantom with a cylindrical lesion (radius ``radius_mm``, axis at the field centre) at one or more
top depths, the media above the skin, and a seed base. Every case renders on the reference's grid (a 6 mm field of
24² pixels, 8 wavelengths 400-700 nm, wide-field collimated illumination).

Geometries above the skin
-------------------------
- **air** (``fluid_index=None``): the Table 2 validation scene (``mc_images_ref_v2.pt``).
- **immersion** (``fluid_index`` set, ``plate_index=None``): a semi-infinite, clear immersion medium of index
  ``fluid_index`` on the skin (``n_above`` of the MC, ``SkinModel.with_media(n_above=...)`` of the fast path). The MC
  image is the diffuse reflectance into the fluid (the skin-surface specular is the MC's separate ``specular``
  tally); the fast path is the Dermatoscope on ``model.with_media(n_above=fluid_index)`` without a plate.
- **contact plate** (``fluid_index`` and ``plate_index`` set): air | a clear glass plate (``plate_mm`` thick, index
  ``plate_index``) | a clear fluid film (``fluid_mm``, ``fluid_index``) | skin, traced as two non-scattering,
  non-absorbing MC layers on top of the skin (light trapped in the plate by total internal reflection travels
  sideways and re-enters the skin, which the MC follows). The fast path is the Dermatoscope with
  :class:`~skinoptics.imaging.ContactPlate` ``(plate_index, fluid_index, plate_mm, fluid_mm)``, which the
  solver sees as the same two clear layers with air above. Two conversions make the MC image the
  quantity the fast path returns (:func:`plate_terms`): (1) the ballistic (never scattered) reflections of the
  collimated beam at the plate's lower face and at the skin surface leave straight up and land in the MC image; a
  crossed polariser removes them (the fast path's ``a_s = ε = 0``), so their exact normal-incidence value (incoherent
  adding of the three Fresnel interfaces, minus the air/glass reflection that the MC already books as ``specular``)
  is subtracted; (2) the camera is white-balanced on a lossless white diffuser seen through the same plate, which
  returns all the light the plate lets in, ``1 − R_p`` (``R_p``: plate reflectance at normal incidence, fluid
  below), so the image is divided by it (the fast path's ``observed / white`` of
  :func:`~skinoptics.imaging.camera.optics.dermoscopy_reflectance`).

Library lesions
---------------
``lesion_type`` names a ``models/lesions/*.toml`` type composed into ``host`` (:func:`case_model`). The MC traces one
cylindrical inclusion, so the type must compose into a single piece (one component inside one host layer);
``components`` keeps a subset of the type's components and ``changes`` overrides component fields (within the
fields' cited ranges) to make it so; ``simplification`` says what was changed. The piece (host tissue plus the
component's additions, uniform: every profile at 1) becomes the model's :class:`~skinoptics.tissue.layers.Lesion`,
so the MC inclusion and the fast path's lesion slab have the same optics at every wavelength (the fast path renders
it through its Table 2 lesion path, with the lateral spread), and the piece's top depth is the case's depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np
import torch
from torch import Tensor

from ..defaults import DEFAULT_IMAGE_SOLVER
from ..errors import ValidationError
from .bench.config import REF_DEPTHS_MM
from .bench.scene import ReferenceScene

__all__ = [
    "MCCase",
    "CASES",
    "get_case",
    "FAST_PATH",
    "case_model",
    "case_lesion_type",
    "reference_path",
    "mc_stack",
    "plate_terms",
    "incoherent_reflectance",
    "CaseScene",
]


@dataclass(frozen=True)
class MCCase:
    """One MC reference case (see the module notes).

    Attributes
    ----------
    name : str
        Case name (``--case``); the file is ``skinoptics/data/mc_images_ref_<name>.pt`` (``table2``: the v2 file).
    host : str
        Host phantom (``models/*.toml``).
    lesion_type : str or None
        Library lesion type; None: the host's own ``[lesion]`` (VCT-Derma Table 2).
    depths_mm : tuple of float or None
        Lesion top depths below the skin surface [mm]; None: the composed piece's own depth.
    seed : int
        Seed base (part ``k`` of depth ``i`` uses ``seed + 100 i + k``).
    fluid_index, plate_index : float or None
        Immersion fluid and glass plate indices (see the module notes); None: air / no plate.
    plate_mm, fluid_mm : float
        Plate and fluid-film thicknesses [mm] (contact plate only).
    radius_mm : float
        Lesion radius [mm].
    margin_mm : float
        Illuminated footprint minus the field of view [mm] (light reaches a pixel from up to ``margin/2`` outside).
        The skin phantoms of ``models/skin-*.toml`` spread red light far: in ``skin-caucasian`` at 700 nm 11 % of
        a pencil beam's diffuse reflectance leaves > 2 mm from the entry, 2 % > 4 mm (measured), and with the 4 mm
        margin of the air reference the lesion-free skin ring came out 1.5-2 % low at 614-700 nm, so the library
        cases use 10 mm.
    focus_fraction : float
        Share of the photons launched inside the field of view (launch importance sampling, :func:`simulate`).
    components : tuple of str or None
        Components of the lesion type kept (None: all).
    changes : dict
        ``{component: {field: value}}`` overrides of the lesion type.
    simplification : str
        What differs from the library definition, and why.
    """

    name: str
    host: str
    lesion_type: str | None = None
    depths_mm: tuple[float, ...] | None = None
    seed: int = 1400
    fluid_index: float | None = None
    plate_index: float | None = None
    plate_mm: float = 1.0
    fluid_mm: float = 0.05
    radius_mm: float = 1.5
    margin_mm: float = 4.0
    focus_fraction: float = 0.8
    components: tuple[str, ...] | None = None
    changes: dict = field(default_factory=dict)
    simplification: str = ""

    @property
    def geometry(self) -> str:
        """``"air"``, ``"immersion"`` or ``"contact-plate"``."""
        if self.fluid_index is None:
            return "air"
        return "immersion" if self.plate_index is None else "contact-plate"

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


CASES: dict[str, MCCase] = {
    c.name: c
    for c in (
        MCCase("table2", "vct-derma-model2", depths_mm=REF_DEPTHS_MM, seed=1400),
        MCCase(
            "immersion",
            "vct-derma-model2",
            depths_mm=(0.0858, 0.2858),
            seed=2400,
            fluid_index=1.33,
        ),
        MCCase(
            "contact-plate",
            "vct-derma-model2",
            depths_mm=(0.0858,),
            seed=3400,
            fluid_index=1.47,
            plate_index=1.52,
            plate_mm=0.17,
            fluid_mm=0.05,
            margin_mm=8.0,
            simplification=(
                "a thin (0.17 mm, cover-glass) plate: light trapped in a plate by total internal reflection travels "
                "sideways, about 2 x thickness x tan(angle) per round trip; under a 1 mm plate 30 % of the diffuse "
                "light of a pencil beam leaves > 3 mm and 10 % > 7 mm from its entry (measured, 560 nm), which "
                "would need a footprint > 20 mm; at 0.17 mm 1.7 % leaves > 4 mm (the half-margin)"
            ),
        ),
        MCCase(
            "junctional",
            "skin-caucasian",
            lesion_type="junctional-nevus-dense",
            seed=4400,
            margin_mm=10.0,
            focus_fraction=0.6,
            components=("basal_melanin",),
            changes={"basal_melanin": {"thickness_mm": 0.012, "profile": None}},
            simplification=(
                "junctional-nevus-dense as one piece: the basal melanin band (melanin +0.35, eumelanin 0.9) only, "
                "12 µm thick (the host's basal layer; the type's 30 µm, cited range 10-50 µm, would span two host "
                "layers) and uniform (no pigment-network profile); the suprabasal component (+0.04 melanin above "
                "the band) is dropped (a second piece: the MC traces one inclusion)"
            ),
        ),
        MCCase(
            "blue-nevus",
            "skin-caucasian",
            lesion_type="blue-nevus",
            seed=5400,
            margin_mm=10.0,
            focus_fraction=0.6,
            simplification="blue-nevus as in the library (one piece: dermal melanin 0.04 in the reticular dermis, "
            "0.8 mm thick, 0.1 mm below its top); radius 1.5 mm instead of the type's 2 mm (the reference grid)",
        ),
    )
}

#: The fast path scored against every case: the default solver (:data:`~skinoptics.defaults.DEFAULT_IMAGE_SOLVER`) on
#: 12 camera-matched wavelengths, float32, every skip rule on, with the lateral spread.
FAST_PATH = (DEFAULT_IMAGE_SOLVER, "c12", "float32", "all")


def get_case(name: str) -> MCCase:
    """The case called ``name`` in :data:`CASES` (a :class:`ValidationError` naming the known cases otherwise)."""
    if name not in CASES:
        raise ValidationError("case", name, "one of " + ", ".join(CASES), source="mc_cases")
    return CASES[name]


def _lesion_from_piece(piece, top_mm: float):
    """A :class:`~skinoptics.tissue.layers.Lesion` with the optics of a composed piece (a Layer), at ``top_mm``."""
    from ..tissue.layers import Layer, Lesion

    vals = {f.name: getattr(piece, f.name) for f in fields(Layer)}
    vals.update(name="lesion", group="")
    return Lesion(**vals, default_depth_mm=float(top_mm)).validate("mc_cases")


def case_lesion_type(case: MCCase):
    """The case's library lesion type with its ``components`` subset and ``changes`` applied (None: Table 2)."""
    from ..tissue.lesion_types import load_lesion_type

    if case.lesion_type is None:
        return None
    lt = load_lesion_type(case.lesion_type)
    comps = [c for c in lt.components if case.components is None or c.name in case.components]
    return replace(lt, components=tuple(replace(c, **case.changes.get(c.name, {})) for c in comps))


def case_model(case: MCCase):
    """The case's host phantom with its lesion as ``model.lesion``, and the lesion top depths [mm].

    Returns
    -------
    (SkinModel, tuple of float)
    """
    from ..tissue import load_phantom
    from ..tissue.lesion_types import compose_lesion

    host = load_phantom(case.host)
    if case.lesion_type is None:
        if host.lesion is None:
            raise ValidationError("host", case.host, "a phantom with a [lesion] table", source=f"case {case.name}")
        return host, tuple(case.depths_mm)
    lt = case_lesion_type(case)
    ones = torch.ones(1, 1, 1, dtype=torch.float64)
    comp = compose_lesion(host, lt, ones, profiles={c.name: ones for c in lt.components})
    pieces = [
        (i, l)
        for i, l in enumerate(comp.model.layers)
        if "+" in l.name and float(comp.maps[f"{l.name}.thickness_mm"]) > 0
    ]
    if len(pieces) != 1:
        raise ValidationError(
            "components",
            [l.name for _, l in pieces],
            "one piece (one component inside one host layer) for the single-inclusion MC",
            source=f"case {case.name}",
        )
    i, piece = pieces[0]
    thick = [
        float(comp.maps[f"{l.name}.thickness_mm"]) if f"{l.name}.thickness_mm" in comp.maps else l.thickness_mm
        for l in comp.model.layers
    ]
    top = sum(thick[:i])
    lesion = _lesion_from_piece(piece.replace(thickness_mm=thick[i]), top)
    depths = tuple(case.depths_mm) if case.depths_mm is not None else (round(top, 6),)
    return replace(host, lesion=lesion), depths


def incoherent_reflectance(indices) -> Tensor:
    """Normal-incidence reflectance of a stack of clear, non-absorbing layers with incoherent multiple reflections.

    ``indices``: refractive indices top (incidence side) first, each a float or ``(L,)`` tensor; the interfaces are
    between neighbours. Adding from the bottom: ``R = r + (1 − r)² R' / (1 − r R')``, ``r`` the Fresnel reflectance
    of the upper interface and ``R'`` that of the rest (Hecht, Optics §4.6; the incoherent sum of the reflected
    beams) [dimensionless].
    """
    from ..fresnel import normal_incidence

    t = [torch.as_tensor(n, dtype=torch.float64) for n in indices]
    R = torch.zeros(())
    for a, b in reversed(list(zip(t[:-1], t[1:]))):
        r = normal_incidence(a, b)
        R = r + (1.0 - r) ** 2 * R / (1.0 - r * R)
    return R


def plate_terms(case: MCCase, skin_n) -> tuple[Tensor, Tensor]:
    """``(ballistic, white)`` of a contact-plate case, each ``(L,)`` [dimensionless] (module notes).

    ``ballistic``: the never-scattered reflections that reach the MC image (air | plate | fluid | skin surface,
    minus the air/plate reflection the MC books as ``specular``); ``white``: ``1 − R_p``, the light a lossless
    white diffuser under the plate returns. ``skin_n``: index of the top skin layer ``(L,)``.
    """
    skin_n = torch.as_tensor(skin_n, dtype=torch.float64)
    ones = torch.ones_like(skin_n)
    if case.geometry != "contact-plate":
        return torch.zeros_like(skin_n), ones
    from ..fresnel import normal_incidence

    pl, fl = case.plate_index * ones, case.fluid_index * ones
    r_top = normal_incidence(ones, pl)
    ballistic = incoherent_reflectance([ones, pl, fl, skin_n]) - r_top
    white = 1.0 - incoherent_reflectance([ones, pl, fl])
    return ballistic, white


def mc_stack(case: MCCase, model, wavelengths):
    """The MC's layered stack and the depth offset of the skin surface.

    Returns
    -------
    (OpticalProperties ``(L, N)``, float)
        The skin's optics with the case's media above (immersion: ``n_above``; contact plate: two clear layers,
        plate and fluid, on top and air above), and the depth [mm] of the skin surface in that stack.
    """
    from ..tissue import OpticalProperties

    geo = case.geometry
    if geo == "air":
        return model.optical_properties(wavelengths), 0.0
    skin = model.with_media(n_above=case.fluid_index).optical_properties(wavelengths)
    if geo == "immersion":
        return skin, 0.0
    L = skin.mua.shape[0]
    z = torch.zeros(L, 2, dtype=skin.mua.dtype)
    n = torch.tensor([case.plate_index, case.fluid_index], dtype=skin.mua.dtype).expand(L, 2)
    cat = lambda a, b: torch.cat([a, b], dim=-1)  # noqa: E731
    thick = cat(
        torch.tensor([case.plate_mm, case.fluid_mm], dtype=skin.thickness.dtype),
        skin.thickness.reshape(-1, skin.thickness.shape[-1])[0],
    )
    props = OpticalProperties.from_tensors(
        cat(z, skin.mua),
        cat(z, skin.mus),
        cat(z, skin.g),
        cat(n, skin.n),
        thick,
        1.0,
        skin.n_below,
        source=f"case {case.name}",
    )
    return props, case.plate_mm + case.fluid_mm


def reference_path(case: MCCase):
    """The cached reference file of a case (package data ``skinoptics/data``)."""
    from importlib import resources
    from pathlib import Path

    name = "mc_images_ref_v2.pt" if case.name == "table2" else f"mc_images_ref_{case.name}.pt"
    return Path(str(resources.files("skinoptics.data").joinpath(name)))


class CaseScene(ReferenceScene):
    """A cached case reference and the fast path rendered on its grid, in linear sRGB through the bench's camera
    (a :class:`~skinoptics.experiments.bench.scene.ReferenceScene`).

    ``errors(solver, grid, dtype, skip)`` scores a configuration at every depth of the file (ΔE00: lesion-core and
    skin-ring mean colours, per-pixel p95 over the lesion, with the reference's stated noise).

    Parameters
    ----------
    path : str or Path, optional
        The reference file; default: the case's file in ``skinoptics/data``.
    case : MCCase or str, optional
        The case (default: the one named in the file's ``key["case"]``).
    """

    def __init__(self, path=None, case: MCCase | str | None = None):
        from ..montecarlo.reference import load_mc_reference

        if path is None and case is None:
            raise ValidationError("case", None, "a case (name or MCCase) or a reference path", source="CaseScene")
        case = get_case(case) if isinstance(case, str) else case
        stored = load_mc_reference(path if path is not None else reference_path(case))
        self.case = get_case(stored["key"].get("case", "table2")) if case is None else case
        super().__init__(stored, case_model(self.case)[0])
        self.depths = sorted(self.images)
        self.mc = {}
        for d in self.depths:
            h = self.images[d]
            self.mc[d] = dict(
                lin=self._lin(0.5 * (h[0] + h[1])), halves=[self._lin(x) for x in h], noise=self.provenance["noise"][d]
            )

    def _lin(self, refl):
        return self.mc_linear(refl)[0].permute(1, 2, 0).numpy()

    def render(self, solver=FAST_PATH[0], grid="c12", dtype="float32", skip="all", depth=None):
        """Linear sRGB ``(H, W, 3)`` float64 of the fast path at one lesion depth [mm]."""
        dt = getattr(torch, dtype)
        plate = None
        model = self.model
        if self.case.geometry == "contact-plate":
            plate = dict(
                plate_index=self.case.plate_index,
                fluid_index=self.case.fluid_index,
                plate_mm=self.case.plate_mm,
                fluid_mm=self.case.fluid_mm,
            )
        elif self.case.geometry == "immersion":
            model = model.with_media(n_above=self.case.fluid_index)
        scope = self.scope(solver, grid, dt, skip, contact_plate=plate)
        out = scope.render(model, {"lesion_mask": self.mask.to(dtype=dt)}, lesion_depth_mm=depth)
        return out.linear.to(torch.float64)[0].permute(1, 2, 0).numpy()

    def render_composed(self, solver=FAST_PATH[0], grid="c12", dtype="float32", skip="all"):
        """Linear sRGB ``(H, W, 3)`` of a library case through :func:`~skinoptics.tissue.lesion_types.compose_lesion`
        (the lesion library's own path: per-pixel sub-layer maps, uniform profiles). The Dermatoscope applies its
        lateral spread only to a phantom's ``[lesion]``, so this path has none (``render`` has it)."""
        from ..tissue import load_phantom
        from ..tissue.lesion_types import compose_lesion

        lt = case_lesion_type(self.case)
        if lt is None:
            raise ValidationError("case", self.case.name, "a library-lesion case", source="CaseScene.render_composed")
        dt = getattr(torch, dtype)
        mask = self.mask.to(torch.float64)
        comp = compose_lesion(
            load_phantom(self.case.host), lt, mask, profiles={c.name: torch.ones_like(mask) for c in lt.components}
        )
        scope = self.scope(solver, grid, dt, skip)
        out = scope.render(comp.model, {k: v.to(dt) for k, v in comp.maps.items()})
        return out.linear.to(torch.float64)[0].permute(1, 2, 0).numpy()

    def errors(self, solver=FAST_PATH[0], grid="c12", dtype="float32", skip="all", composed=False) -> dict:
        """Per depth: ``core`` and ``skin`` (ΔE00 of the region's mean colour), ``pixel_p95`` (ΔE00 over the lesion
        pixels, p95) and ``pixel_median``, the MC's stated noise (``noise``). ``composed``: the library path
        (:meth:`render_composed`) instead of the fast path with its lateral spread."""
        from ..imaging.colour import delta_e2000_linear_srgb

        out = {}
        for d in self.depths:
            lin = (
                self.render_composed(solver, grid, dtype, skip)
                if composed
                else self.render(solver, grid, dtype, skip, d)
            )
            mc = self.mc[d]["lin"]
            px = delta_e2000_linear_srgb(lin, mc)[self.inside]
            out[d] = dict(
                core=float(delta_e2000_linear_srgb(lin[self.core].mean(0), mc[self.core].mean(0))),
                skin=float(delta_e2000_linear_srgb(lin[self.skin].mean(0), mc[self.skin].mean(0))),
                pixel_p95=float(np.percentile(px, 95)),
                pixel_median=float(np.median(px)),
                noise=self.mc[d]["noise"],
            )
        return out
