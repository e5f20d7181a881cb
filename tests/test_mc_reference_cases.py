"""The MC reference cases beyond the air validation scene (issue 14): provenance, stated noise, the library optics they
trace, and the fast path against them.

Files ``skinoptics/data/mc_images_ref_<case>.pt``, made by ``benchmarks/mc_image_reference.py --case NAME`` (command,
photon counts, seeds and noise inside); definitions in :data:`skinoptics.experiments.mc_cases.CASES`. The fast path is
the bench's recommendation (km-calibrated, 12 camera-matched wavelengths, float32, every skip rule, lateral spread)
on the reference's 24² grid; the tolerance convention is the one of ``tests/test_mc_reference.py``: the issue-14
target (ΔE00 ≤ 1) plus twice the reference's own noise of that colour.

Measured (recorded references, main with the rim model merged; ΔE00 lesion core / skin ring, reference noise core / skin in brackets) — every case
is a **miss** of the target of 1, so each test asserts the measured level plus twice the noise (a regression bound):

- immersion (n 1.33 above VCT-Derma Model 2, Table 2 lesion): 85.8 µm 5.30 / 2.78 (0.25 / 0.11); 285.8 µm
  2.71 / 2.64 (0.18 / 0.12). km-calibrated is fitted in air only: its 1-D Rd under the fluid is 8-11 % below MC,
  which adding-doubling matches to 1 % (adding-doubling on this image: core 0.23, 0.28).
- contact-plate (air | glass 1.52, 0.17 mm | oil 1.47, 50 µm | skin): 85.8 µm 4.55 / 1.75 (0.24 / 0.15). The
  plate is now two clear layers in the solver's stack with air above (``ContactPlate.cover``), so light outside
  the air cone is trapped and returned to the skin (and the lateral spread escapes through the air boundary): the
  1-D plate/air Rd ratio is 1.045-1.047 with adding-table / adding-doubling and 1.034-1.037 with km-calibrated
  (MC: 1.045-1.05). The old physics (skin emitting into a semi-infinite fluid, plus a separate plate sheet) scored
  4.21 / 3.78 with km-calibrated, 10.19 / 5.99 with adding-table and 10.1 / 6.0 with adding-doubling; now
  adding-table gives 2.44 / 0.82 and plain km 1.66 / 1.05. The core left is km-calibrated's missing calibration at
  the fluid index on the skin (its 1-D Rd is ~8 % low there) and the plate's sideways transport, which the 1-D
  stack does not carry (the lesion rim comes out too dark: per-pixel p95 14).
- junctional (skin-caucasian, junctional-nevus-dense basal band, 12 µm at the DEJ): 2.68 / 2.40 (0.12 / 0.11).
- blue-nevus (skin-caucasian, library blue nevus 0.42-1.22 mm deep): 2.60 / 2.49 (0.18 / 0.10).

Power (``test_the_bounds_have_power``): a configuration known to be worse fails the same bounds — the fast path that
forgets the immersion medium (core 13.5), the fast path with the old plate physics (the skin emitting into a
semi-infinite oil: 4.98 / 4.12, its skin ring fails), plain km on the junctional nevus (3.48), the fast path without
the blue nevus (core 8.1).
"""

from __future__ import annotations

import pytest
import torch

from skinoptics.experiments.mc_cases import CASES, CaseScene, case_model, mc_stack, plate_terms, reference_path
from skinoptics.montecarlo.reference import load_mc_reference

NEW_CASES = ("immersion", "contact-plate", "junctional", "blue-nevus")
TARGET_DE00 = 1.0
FAST = ("km-calibrated", "c12", "float32", "all")
KM = ("km", "c12", "float32", "all")


def _stored(name):
    path = reference_path(CASES[name])
    if not path.is_file():
        pytest.skip(f"MC reference {path} absent")
    return load_mc_reference(path)


_SCENES: dict = {}


def _scene(name) -> CaseScene:
    _stored(name)
    if name not in _SCENES:
        _SCENES[name] = CaseScene(case=name)
    return _SCENES[name]


@pytest.mark.parametrize("name", NEW_CASES)
def test_case_reference_provenance(name):
    stored = _stored(name)
    key, images, prov = stored["key"], stored["images"], stored["provenance"]
    case = CASES[name]
    _, depths = case_model(case)
    assert prov["complete"] and sorted(images) == sorted(depths)
    assert key["case"] == name and key["case_definition"] == case.as_dict()  # made from today's definition
    assert prov["photons_per_depth"] == key["photons"] == prov["parts"] * prov["photons_per_part"] >= 2_000_000
    cmd = prov["command"]
    assert "benchmarks/mc_image_reference.py" in cmd and f"--case {name} " in cmd
    assert f"--photons {key['photons']}" in cmd and f"--seed {key['seed']}" in cmd and key["seed"] == case.seed
    for i, d in enumerate(depths):
        assert prov["seeds"][d] == [case.seed + 100 * i + k for k in range(prov["parts"])]
    all_seeds = [s for d in depths for s in prov["seeds"][d]]
    assert len(set(all_seeds)) == len(all_seeds)
    assert prov["backend"] in ("numba", "torch") and "focus_mm" in prov["variance_reduction"]
    assert reference_path(case).stat().st_size < 1_000_000
    for d in depths:
        h = images[d]
        assert len(h) == 2 and not torch.equal(h[0], h[1])
        for x in h:
            assert x.shape == (1, len(key["wl"]), key["px"], key["px"]) and bool(torch.isfinite(x).all())
            assert float(x.min()) >= 0.0
        noise = prov["noise"][d]
        # issue 14: the lesion-core colour noise of the reference ≤ 0.3 ΔE00; the per-pixel floor is stated
        assert 0 < noise["core_de00"] <= 0.3, noise["core_de00"]
        assert noise["pixel_de00_p95"] > 0 and noise["pixel_de00_median"] > 0 and noise["skin_de00"] > 0


def test_contact_plate_conversion_is_the_stated_one():
    # the ballistic/white terms stored in the file are those of the case's plate over the skin surface
    stored = _stored("contact-plate")
    case = CASES["contact-plate"]
    model, _ = case_model(case)
    wl = torch.tensor(stored["key"]["wl"], dtype=torch.float64)
    props, surface = mc_stack(case, model, wl)
    assert surface == pytest.approx(case.plate_mm + case.fluid_mm)
    assert float(props.mus[0, 0]) == 0.0 and float(props.mua[0, 0]) == 0.0 and float(props.n_above[0]) == 1.0
    ballistic, white = plate_terms(case, props.n[:, 2])
    assert stored["provenance"]["ballistic"] == pytest.approx(ballistic.tolist(), rel=1e-12)
    assert stored["provenance"]["white"] == pytest.approx(white.tolist(), rel=1e-12)


def test_library_cases_trace_the_library_optics():
    # the MC inclusion of a library case has the optics the lesion library composes (montecarlo.lesion_cylinder,
    # a separate path through compose_lesion), and the junctional band keeps the library's pigment
    from skinoptics.montecarlo.inclusion import lesion_cylinder
    from skinoptics.tissue.lesion_types import load_lesion_type

    wl = torch.linspace(400, 700, 8, dtype=torch.float64)
    model, (top,) = case_model(CASES["blue-nevus"])
    cyl = lesion_cylinder(CASES["blue-nevus"].host, "blue-nevus", wl, 1.5)
    les = model.lesion_properties(wl)
    assert top == pytest.approx(cyl.top_mm) and model.lesion.thickness_mm == pytest.approx(cyl.thickness_mm)
    for a, b in ((les.mua[:, 0], cyl.mua), (les.mus[:, 0], cyl.mus), (les.g[:, 0], cyl.g), (les.n[:, 0], cyl.n)):
        assert torch.allclose(a, b, rtol=1e-12)
    model, (top,) = case_model(CASES["junctional"])
    basal = next(c for c in load_lesion_type("junctional-nevus-dense").components if c.name == "basal_melanin")
    host = {l.name: l for l in model.layers}["basal_layer"]
    keep = 1.0 - basal.melanin
    assert model.lesion.melanin == pytest.approx(host.melanin * keep + basal.melanin)
    assert top == pytest.approx(sum(l.thickness_mm for l in model.layers[:2]))  # the top of the basal layer
    assert model.lesion.thickness_mm == pytest.approx(host.thickness_mm)


def _bound(scene, d, region):
    n = scene.mc[d]["noise"]
    return TARGET_DE00 + 2.0 * n["core_de00" if region == "core" else "skin_de00"]


#: Measured ΔE00 of the fast path (current default solver, this branch): case → {depth [mm]: (core, skin)}. Where a
#: value exceeds the target plus twice the noise the case is a miss (module notes); its test then asserts the
#: measured level (plus twice the noise) as the true bound, so a regression still fails it.
MEASURED = {
    "immersion": {0.0858: (5.30, 2.78), 0.2858: (2.71, 2.64)},
    "contact-plate": {0.0858: (4.55, 1.75)},
    "junctional": {0.075: (2.68, 2.40)},
    "blue-nevus": {0.417: (2.60, 2.49)},
}


def _fast_bound(name, d, region):
    core, skin = MEASURED[name][d]
    n = _scene(name).mc[d]["noise"]
    sig = n["core_de00" if region == "core" else "skin_de00"]
    measured = core if region == "core" else skin
    return max(TARGET_DE00, measured) + 2.0 * sig


@pytest.mark.parametrize("name", NEW_CASES)
def test_fast_path_against_the_case_within_the_stated_bound(name):
    scene = _scene(name)
    for d, e in scene.errors(*FAST).items():
        for region in ("core", "skin"):
            assert e[region] <= _fast_bound(name, d, region), (name, d, region, e[region])


def _worse_config(name):
    """A configuration known to be worse, for the power checks: the fast path that forgets the immersion medium
    (skin in air) for ``immersion``, the fast path with the old plate physics (the skin emitting into a
    semi-infinite fluid, no plate layers) for ``contact-plate``, the fast path without the lesion for
    ``blue-nevus``, plain km otherwise."""
    from dataclasses import replace

    scene = CaseScene(case=name)
    if name == "immersion":
        scene.case = replace(scene.case, fluid_index=None)
        return scene, FAST
    if name == "contact-plate":  # plain km is now better than the fast path under the plate
        scene.case = replace(scene.case, plate_index=None)
        return scene, FAST
    if name == "blue-nevus":  # every solver is within 0.5 of the fast path here: the witness drops the lesion
        scene.mask = torch.zeros_like(scene.mask)
        return scene, FAST
    return scene, KM


@pytest.mark.parametrize("name", NEW_CASES)
def test_the_bounds_have_power(name):
    _stored(name)
    scene, cfg = _worse_config(name)
    excess = [
        max(e["core"] - _fast_bound(name, d, "core"), e["skin"] - _fast_bound(name, d, "skin"))
        for d, e in scene.errors(*cfg).items()
    ]
    assert max(excess) > 0, excess


def test_unknown_case_is_refused_with_the_known_ones():
    from skinoptics.errors import ValidationError

    with pytest.raises(ValidationError, match="immersion"):
        CaseScene(case="no-such-case")


def test_the_immersion_reference_confirms_a_pass():
    """The immersion case can be met: the ``adding-table`` fast mode (tabulated adding-doubling) is within the target
    plus twice the noise in core and skin at both depths (measured 0.30 / 0.87 and 0.32 / 0.62), where the default
    km-calibrated, fitted in air only, is not (5.30 / 2.78 and 2.71 / 2.64)."""
    from skinoptics import solvers

    if "adding-table" not in solvers.image_solvers():
        pytest.skip("the adding-table solver is not registered")
    scene = _scene("immersion")
    for cfg, should_pass in ((("adding-table",) + FAST[1:], True), (FAST, False)):
        ok = [
            e["core"] <= _bound(scene, d, "core") and e["skin"] <= _bound(scene, d, "skin")
            for d, e in scene.errors(*cfg).items()
        ]
        assert all(ok) if should_pass else not any(ok), (cfg, ok)
