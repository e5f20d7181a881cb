"""Lesion library (models/lesions/*.toml): loading, validation errors, composition into a phantom, and the colours
the default render path gives the lesion cores (issue 12 targets)."""

import math

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.experiments.gallery import core_colour, default_camera
from skinoptics.imaging.scene import reflectance_image
from skinoptics.tissue import load_phantom
from skinoptics.tissue.lesion_types import (
    compose_lesion,
    lesion_type_from_dict,
    list_lesion_types,
    load_lesion_type,
)

HOST = "fitzpatrick-ii"
LIBRARY = {
    "junctional-nevus-dense",
    "junctional-nevus-light",
    "compound-nevus",
    "dermal-nevus",
    "blue-nevus",
    "superficial-spreading-melanoma",
    "stratum-corneum-melanin",
    "regression",
    "vascular-lesion",
}


@pytest.fixture(scope="module")
def cam():
    torch.set_num_threads(1)
    return default_camera()


@pytest.fixture(scope="module")
def cores(cam):
    return {name: core_colour(HOST, name, camera=cam) for name in sorted(LIBRARY)}


def base(**comp):
    c = dict(name="band", anchor="dej", grow="up", thickness_mm=0.02, melanin=0.1)
    c.update(comp)
    return {"lesion": {"name": "t"}, "components": [c]}


def test_library_is_complete_and_loads():
    assert LIBRARY <= set(list_lesion_types())
    for name in LIBRARY:
        lt = load_lesion_type(name)
        assert lt.components and lt.references, name
        assert lt.source == f"models/lesions/{name}.toml"


def test_cli_lists_lesion_types(capsys):
    from skinoptics.cli import main

    assert main(["lesions"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in LIBRARY)


@pytest.mark.parametrize(
    "change, field, text",
    [
        (dict(melanin=1.5), "melanin", "[0, 1]"),
        (dict(melanin=0.3, melanin_range=[0.05, 0.2]), "melanin", "[0.05, 0.2]"),
        (dict(anchor="nowhere"), "anchor", "landmark"),
        (dict(colour="brown"), "colour", "a component field"),
        (dict(profile={"structure": "spirals"}), "profile.structure", "pigment_network"),
        (dict(profile={"structure": "dots_globules", "target": "hue"}), "profile.target", "density"),
        (dict(grow="sideways"), "grow", "'down' or 'up'"),
        (dict(melanin=0.7, blood=0.5), "melanin+blood", "sum"),
    ],
)
def test_bad_definition_names_file_component_field_value_range(change, field, text):
    with pytest.raises(ValidationError) as exc:
        lesion_type_from_dict(base(**change), "models/lesions/bad.toml")
    msg = str(exc.value)
    assert "models/lesions/bad.toml" in msg and "band" in msg and field in msg and text in msg


def test_bad_file_and_parameter(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text('[lesion]\nname = "x"\n[[components]]\nname = "a"\nanchor = "dej"\nthickness_mm = -0.1\n')
    with pytest.raises(ValidationError, match=r"broken\.toml.*thickness_mm.*-0\.1.*\[0, 10\] mm"):
        load_lesion_type(p)
    with pytest.raises(ValidationError, match=r"breslow_mm.*5.*cited range"):
        compose_lesion(HOST, "superficial-spreading-melanoma", breslow_mm=5.0)
    with pytest.raises(ValidationError, match="do not overlap"):
        compose_lesion(
            HOST,
            lesion_type_from_dict(
                {
                    "lesion": {"name": "o"},
                    "components": [
                        dict(name="a", anchor="papillary_dermis.top", thickness_mm=0.1, melanin=0.1),
                        dict(name="b", anchor="papillary_dermis.top", offset_mm=0.05, thickness_mm=0.1, melanin=0.1),
                    ],
                },
                "o.toml",
            ),
        )


def test_composition_keeps_depths_and_is_exact_outside_the_lesion():
    host = load_phantom(HOST)
    mask = torch.tensor([[[1.0, 0.5, 0.0]]], dtype=torch.float64)
    comp = compose_lesion(
        host,
        "superficial-spreading-melanoma",
        mask,
        profiles={c: torch.ones_like(mask) for c in ("junctional_melanin", "invasive_tumour")},
    )
    wl = torch.tensor([450.0, 550.0, 650.0], dtype=torch.float64)
    props = comp.model.optical_properties(wl, comp.maps)
    total = props.thickness[..., 0, :].sum(-1)
    torch.testing.assert_close(total, torch.full_like(total, host.total_thickness_mm))
    # Breslow depth 0.5 mm below the granular layer: the tumour's pieces add up to 0.5 - epidermis below granular.
    names = props.layer_names
    tumour = sum(props.thickness[0, 0, 0, 0, i] for i, n in enumerate(names) if n.endswith("+invasive_tumour"))
    granular = host.layers[0].thickness_mm
    dej = sum(layer.thickness_mm for layer in host.layers if layer.group == "epidermis")  # DEJ: below the epidermis
    assert float(tumour) == pytest.approx(granular + 0.5 - dej, abs=1e-12)
    deeper = compose_lesion(
        host,
        "superficial-spreading-melanoma",
        mask,
        breslow_mm=1.0,
        profiles={c: torch.ones_like(mask) for c in ("junctional_melanin", "invasive_tumour")},
    )
    p2 = deeper.model.optical_properties(wl, deeper.maps)
    t2 = sum(p2.thickness[0, 0, 0, 0, i] for i, n in enumerate(p2.layer_names) if n.endswith("+invasive_tumour"))
    assert float(t2 - tumour) == pytest.approx(0.5, abs=1e-12)
    # Outside the lesion (mask 0) the composed stack reflects exactly as the host.
    r = reflectance_image(comp.model, wl, comp.maps, method="km-calibrated").diffuse[0, :, 0, 2]
    ref = reflectance_image(
        host,
        wl,
        {
            "living_epidermis.melanin": torch.full(
                (1, 1, 1), host.layer("living_epidermis").melanin, dtype=torch.float64
            )
        },
        method="km-calibrated",
    ).diffuse[0, :, 0, 0]
    torch.testing.assert_close(r, ref, rtol=1e-12, atol=1e-12)


def test_table2_lesion_untouched():
    # vct-derma-model2's own single-slab lesion (Table 2) still comes out of optical_properties as before.
    m = load_phantom("vct-derma-model2")
    p = m.lesion_properties(torch.tensor([600.0], dtype=torch.float64))
    assert float(p.mua[0, 0]) == pytest.approx(10.0, rel=1e-3)  # absorption depth 0.1 mm (Table 2)
    assert m.lesion.n == 1.7 and m.lesion.thickness_mm == 1.0


MELANIN_TYPES = [
    "junctional-nevus-dense",
    "junctional-nevus-light",
    "compound-nevus",
    "dermal-nevus",
    "stratum-corneum-melanin",
    "blue-nevus",
]


@pytest.mark.parametrize("name", MELANIN_TYPES)
def test_melanin_core_hue_in_red_orange_range(cores, name):
    c = cores[name]
    assert 20.0 <= c["hue_deg"] <= 80.0, (name, c["lab"], c["hue_deg"])


def test_melanoma_hue_turns_blue_with_breslow_depth(cam):
    # Physics says otherwise for the invasive melanoma core: dermal melanin under the scattering dermis shifts the
    # hue out of 20-80 deg towards blue-grey as the Breslow depth grows (b* falls monotonically).
    b = [
        core_colour(HOST, "superficial-spreading-melanoma", camera=cam, breslow_mm=d)["lab"][2]
        for d in (0.15, 0.4, 0.8, 1.6)
    ]
    assert all(x > y for x, y in zip(b, b[1:])), b


def test_depth_order_of_melanin_colours(cores):
    # Clinical order (dermoscopedia "Colors"): stratum corneum darkest, junction brown, dermis grey-blue (lower b*).
    sc, dej, derm = (cores[n]["lab"] for n in ("stratum-corneum-melanin", "junctional-nevus-light", "blue-nevus"))
    assert sc[0] < dej[0] and sc[0] < derm[0]
    assert derm[2] < dej[2]
    assert cores["junctional-nevus-dense"]["lab"][0] < cores["junctional-nevus-light"]["lab"][0]


@pytest.mark.parametrize(
    "name, want",
    [("junctional-nevus-light", "light brown"), ("stratum-corneum-melanin", "black"), ("blue-nevus", "blue-grey")],
)
def test_reader_names_core(cores, name, want):
    assert cores[name]["reader"] == want, (name, cores[name]["lab"])


# The reader targets for the densest junctional melanin, blood lakes and fibrosis (judged against the
# surrounding calibrated skin).
def test_reader_dense_junctional_is_dark_brown(cores):
    assert cores["junctional-nevus-dense"]["reader"] == "dark brown"


def test_reader_blood_lakes_are_red(cores):
    assert cores["vascular-lesion"]["reader"] == "red"


def test_reader_fibrosis_is_white(cam):
    assert core_colour(HOST, "regression", camera=cam, components=["fibrosis"])["reader"] == "white"


def test_fibrosis_is_lighter_and_blood_redder_than_skin(cam, cores):
    fib = core_colour(HOST, "regression", camera=cam, components=["fibrosis"])
    assert fib["lab"][0] > fib["skin_lab"][0] + 1.0
    lake = cores["vascular-lesion"]
    assert lake["lab"][1] > lake["skin_lab"][1] + 5.0 and math.hypot(*lake["lab"][1:]) > 15


def test_gallery_command_writes_everything_atomically(tmp_path):
    from skinoptics.cli import main

    out = tmp_path / "g"
    argv = [
        "--threads",
        "1",
        "gallery",
        "--out",
        str(out),
        "--phantoms",
        HOST,
        "--lesions",
        "stratum-corneum-melanin",
        "--pixels",
        "32",
    ]
    assert main(argv) == 0
    names = {
        "gallery.png",
        "structures.png",
        "core_colours.csv",
        "core_colours.md",
        "realistic_sweep.png",
        "realistic_sweep.csv",
        "summary.json",
    }
    assert names == {p.name for p in out.iterdir()}
    import json

    s = json.loads((out / "summary.json").read_text())
    assert s["rows"][0]["core_reader"] == "black" and len(s["sweep"]) == 14
    assert main(argv) == 2  # refuses to overwrite without --force
    assert names == {p.name for p in out.iterdir()}, "nothing half-written left behind"
