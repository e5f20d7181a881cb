"""One lesion abstraction (issue 24 item 2): the VCT-Derma Table 2 slab is a library lesion type, every lesion comes
out of ``compose_lesion`` saying what it is, and one helper turns any lesion into the Monte Carlo's inclusion."""

from __future__ import annotations

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.montecarlo.inclusion import lesion_cylinder
from skinoptics.tissue import load_phantom
from skinoptics.tissue.lesion_compose import compose_lesion
from skinoptics.tissue.lesion_types import lesion_type_from_dict, list_lesion_types, load_lesion_type

WL600 = torch.tensor([600.0], dtype=torch.float64)


def test_the_slab_is_a_library_type():
    lt = load_lesion_type("vct-derma-slab")
    assert lt.kind == "slab" and lt.components == ()
    assert lt.parameters["depth_mm"][0] == pytest.approx(0.0258)  # the sweep's first depth, 25.8 µm
    assert "vct-derma-slab" in list_lesion_types(kind="slab")
    assert "vct-derma-slab" not in list_lesion_types(kind="layered")


def test_slab_cylinder_has_the_table2_lesion():
    """VCT-Derma Table 2: the lesion is 1000 µm thick, n = 1.70, absorption depth 0.1 mm (mua = 10 /mm at 600 nm)."""
    for depth in (0.0258, 0.1458):
        cyl = lesion_cylinder("vct-derma-model2", "vct-derma-slab", WL600, 2.0, depth_mm=depth)
        assert cyl.top_mm == pytest.approx(depth, abs=1e-12)
        assert cyl.thickness_mm == pytest.approx(1.0, abs=1e-12)
        assert float(cyl.n[0]) == pytest.approx(1.70, abs=1e-12)
        assert float(cyl.mua[0]) == pytest.approx(10.0, rel=2e-3)
        assert cyl.radius_mm == 2.0


def test_slab_renders_through_the_phantom_lesion_path():
    model = load_phantom("vct-derma-model1")
    mask = torch.zeros(1, 4, 4, dtype=torch.float64)
    mask[:, 1:3, 1:3] = 1.0
    comp = compose_lesion(model, "vct-derma-slab", mask, depth_mm=0.0858)
    assert comp.model is model and comp.model.lesion is not None  # the Dermatoscope applies its lateral spread
    assert set(comp.maps) == {"lesion_mask"} and torch.equal(comp.maps["lesion_mask"], mask)
    assert (comp.lesion_depth_mm, comp.depth_mm, comp.thickness_mm) == (0.0858, 0.0858, 1.0)


def test_layered_lesion_reports_its_depth_and_thickness():
    """blue-nevus: dermal melanin 0.8 mm thick, 0.1 mm below the top of the reticular dermis (its TOML)."""
    host = load_phantom("skin-caucasian")
    z, top = 0.0, None
    for layer in host.layers:
        if layer.name in ("reticular_dermis", "dermis"):
            top = z
            break
        z += layer.thickness_mm
    comp = compose_lesion(host, "blue-nevus")
    assert comp.lesion_depth_mm is None and comp.model.lesion is None
    assert comp.depth_mm == pytest.approx(top + 0.1, abs=1e-9)
    assert comp.thickness_mm == pytest.approx(0.8, abs=1e-9)


def test_slab_errors_name_the_field():
    with pytest.raises(ValidationError) as e:
        compose_lesion("skin-caucasian", "vct-derma-slab")  # no [lesion] table to be the slab
    assert e.value.field == "host"
    with pytest.raises(ValidationError) as e:
        compose_lesion("vct-derma-model2", "vct-derma-slab", depth_mm=2.5)  # outside the cited range
    assert e.value.field == "parameters.depth_mm"
    with pytest.raises(ValidationError) as e:
        compose_lesion("vct-derma-model2", "vct-derma-slab", depth_mm=1.5)  # 1 mm slab below the 2 mm stack
    assert e.value.field == "parameters.depth_mm" and "inside the host stack" in e.value.allowed
    head = {"name": "s", "kind": "slab"}
    depth = {"depth_mm": {"value": 0.1, "range": [0.0, 1.0]}}
    with pytest.raises(ValidationError) as e:
        lesion_type_from_dict({"lesion": head}, "s.toml")
    assert e.value.field == "parameters.depth_mm"
    comp = [{"name": "a", "anchor": "dej", "thickness_mm": 0.01}]
    with pytest.raises(ValidationError) as e:
        lesion_type_from_dict({"lesion": head, "parameters": depth, "components": comp}, "s.toml")
    assert e.value.field == "components"
    with pytest.raises(ValidationError) as e:
        lesion_type_from_dict({"lesion": {"kind": "blob"}, "components": comp}, "s.toml")
    assert e.value.field == "lesion.kind" and "slab" in e.value.allowed
