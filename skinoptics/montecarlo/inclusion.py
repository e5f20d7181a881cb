"""Finite inclusions (lesions) embedded in the layered stack for the Monte Carlo renderer.

A :class:`Cylinder` is a right circular cylinder with its axis along +z (depth), filled with its own
optical properties. It replaces whatever tissue it overlaps. Photons meet its top face, bottom face and
curved side as smooth dielectric interfaces (Fresnel reflection/refraction about the local surface normal).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import ShapeError, ValidationError

__all__ = ["Cylinder", "lesion_cylinder"]


@dataclass(frozen=True)
class Cylinder:
    """A cylindrical inclusion, axis along z (depth).

    Attributes
    ----------
    radius_mm : float
        Radius [mm], > 0 (``inf`` allowed: a laterally infinite slab).
    top_mm : float
        Depth of the top face below the tissue surface [mm], ≥ 0.
    thickness_mm : float
        Height of the cylinder [mm], > 0. The bottom face must not lie below the stack (``top + thickness``
        ≤ total thickness of the stack).
    mua, mus : Tensor or float
        Absorption and scattering coefficients of the inclusion material [1/mm], per wavelength ``(L,)``
        or scalar.
    g : Tensor or float
        Henyey-Greenstein anisotropy of the inclusion [dimensionless], in (−1, 1).
    n : Tensor or float
        Refractive index of the inclusion [dimensionless], ≥ 1.
    x0_mm, y0_mm : float
        Lateral position of the axis [mm] (the pencil beam enters at x = y = 0).
    """

    radius_mm: float
    top_mm: float
    thickness_mm: float
    mua: Tensor | float
    mus: Tensor | float
    g: Tensor | float
    n: Tensor | float
    x0_mm: float = 0.0
    y0_mm: float = 0.0

    @classmethod
    def from_properties(
        cls,
        lesion,
        radius_mm: float,
        top_mm: float,
        *,
        x0_mm: float = 0.0,
        y0_mm: float = 0.0,
        thickness_mm: float | None = None,
    ) -> "Cylinder":
        """Build from an :class:`~skinoptics.tissue.OpticalProperties` of the lesion material alone.

        ``lesion`` has shapes ``(L, 1)`` (e.g. ``SkinModel.lesion_properties(wavelengths)``); its thickness
        [mm] is the cylinder height unless ``thickness_mm`` is given.
        """
        if lesion.mua.dim() != 2 or lesion.mua.shape[-1] != 1:
            raise ShapeError(
                f"Cylinder.from_properties: lesion properties must have shape (L, 1); got {tuple(lesion.mua.shape)}"
            )
        th = float(lesion.thickness[..., 0].reshape(-1)[0]) if thickness_mm is None else float(thickness_mm)
        return cls(
            radius_mm=float(radius_mm),
            top_mm=float(top_mm),
            thickness_mm=th,
            mua=lesion.mua[:, 0],
            mus=lesion.mus[:, 0],
            g=lesion.g[:, 0],
            n=lesion.n[:, 0],
            x0_mm=float(x0_mm),
            y0_mm=float(y0_mm),
        )

    # ------------------------------------------------------------------
    def optics(self, n_wavelengths: int, like: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The inclusion's (mua, mus, g, n), each ``(L,)``, validated, dtype/device of ``like``."""
        out = []
        for name, v in (("mua", self.mua), ("mus", self.mus), ("g", self.g), ("n", self.n)):
            t = torch.as_tensor(v, dtype=like.dtype, device=like.device).reshape(-1)
            if t.numel() == 1:
                t = t.expand(n_wavelengths)
            if t.numel() != n_wavelengths:
                raise ShapeError(
                    f"Cylinder.{name}: expected a scalar or ({n_wavelengths},) per wavelength; "
                    f"got {tuple(torch.as_tensor(v).shape)}"
                )
            out.append(t.contiguous())
        mua, mus, g, n = out
        for name, t, ok, allowed in (
            ("mua", mua, (mua >= 0) & torch.isfinite(mua), "[0, inf) 1/mm"),
            ("mus", mus, (mus >= 0) & torch.isfinite(mus), "[0, inf) 1/mm"),
            ("g", g, (g > -1) & (g < 1), "(-1, 1)"),
            ("n", n, (n >= 1) & torch.isfinite(n), "[1, inf)"),
        ):
            if not bool(ok.all()):
                raise ValidationError(name, float(t[~ok][0]), allowed, layer="inclusion", source="Cylinder")
        return mua, mus, g, n

    def validate_geometry(self, total_thickness: float) -> None:
        """Raise :class:`ValidationError` unless the cylinder lies inside the stack."""
        if not (self.radius_mm > 0):
            raise ValidationError("radius_mm", self.radius_mm, "(0, inf] mm", layer="inclusion", source="Cylinder")
        if not (self.top_mm >= 0 and self.top_mm < float("inf")):
            raise ValidationError("top_mm", self.top_mm, "[0, inf) mm", layer="inclusion", source="Cylinder")
        if not (self.thickness_mm > 0 and self.thickness_mm < float("inf")):
            raise ValidationError(
                "thickness_mm", self.thickness_mm, "(0, inf) mm", layer="inclusion", source="Cylinder"
            )
        bottom = self.top_mm + self.thickness_mm
        if bottom > total_thickness * (1 + 1e-12):
            raise ValidationError(
                "top_mm + thickness_mm",
                bottom,
                f"[0, {total_thickness}] mm (inside the stack)",
                layer="inclusion",
                source="Cylinder",
            )


def lesion_cylinder(
    host, lesion_type, wavelengths, radius_mm: float, *, x0_mm: float = 0.0, y0_mm: float = 0.0, **parameters
) -> Cylinder:
    """The Monte Carlo inclusion of a lesion type (``models/lesions/*.toml``) composed into a host phantom: the one
    conversion of a lesion to the MC's geometry.

    A ``slab`` type (``vct-derma-slab``) is the host's ``[lesion]`` material (``SkinModel.lesion_properties``) with
    its top at the ``depth_mm`` parameter and the lesion's thickness [mm].

    The lesion type is composed at its nominal parameters (every profile at 1,
    :func:`skinoptics.tissue.lesion_types.compose_lesion`); each component piece is host tissue with the component's
    additions, so a piece *replaces the tissue it overlaps* exactly as a :class:`Cylinder` does. The MC kernel
    traces one inclusion, so the lesion type must compose into a single piece (one component inside one host
    layer, e.g. ``blue-nevus``, ``vascular-lesion``); otherwise a :class:`ValidationError` names the pieces.

    Parameters
    ----------
    host : SkinModel or str
    lesion_type : LesionType or str
    wavelengths : Tensor (L,)
        Wavelength grid [nm] (dtype/device of the optics).
    radius_mm : float
        Cylinder radius [mm] (``inf``: a laterally infinite slab, which must match the composed 1-D column).
    **parameters
        Lesion-type parameters (e.g. ``breslow_mm``).
    """
    from ..tissue.lesion_types import compose_lesion, load_lesion_type

    lt = load_lesion_type(lesion_type) if isinstance(lesion_type, str) else lesion_type
    wl = torch.as_tensor(wavelengths)
    mask = torch.ones(1, 1, 1, dtype=wl.dtype)
    comp = compose_lesion(host, lt, mask, profiles={c.name: torch.ones_like(mask) for c in lt.components}, **parameters)
    if comp.lesion_depth_mm is not None:  # a slab type: the host's own [lesion] at its depth
        les = comp.model.lesion_properties(wl)
        return Cylinder.from_properties(les, radius_mm, comp.lesion_depth_mm, x0_mm=x0_mm, y0_mm=y0_mm)
    props = comp.model.optical_properties(wl, comp.maps)
    thick = props.thickness[0, 0, 0, 0]  # (N,)
    pieces = [i for i, name in enumerate(props.layer_names) if "+" in name and float(thick[i]) > 0]
    if len(pieces) != 1:
        raise ValidationError(
            "components",
            [props.layer_names[i] for i in pieces],
            "a lesion type that composes into one piece (one component in one host layer) for "
            "the single-inclusion Monte Carlo kernel",
            source=lt.source or lt.name,
        )
    i = pieces[0]
    top = float(thick[:i].sum())
    sel = lambda x: x[0, 0, 0, :, i]  # noqa: E731  (L,)
    return Cylinder(
        radius_mm=float(radius_mm),
        top_mm=top,
        thickness_mm=float(thick[i]),
        mua=sel(props.mua),
        mus=sel(props.mus),
        g=sel(props.g),
        n=sel(props.n),
        x0_mm=float(x0_mm),
        y0_mm=float(y0_mm),
    )
