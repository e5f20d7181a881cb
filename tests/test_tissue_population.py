"""Population sampler: reproducible by seed, inside the cited ranges, patients as SkinModels, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from skinoptics.errors import SkinOpticsError, ValidationError
from skinoptics.tissue import SkinModel
from skinoptics.tissue.population import list_populations, load_population, patient_model, sample_patients

POPS = ("caucasian", "chinese", "african")


def test_shipped_populations():
    assert set(POPS) <= set(list_populations())


@pytest.mark.parametrize("pop", POPS)
def test_same_seed_same_patients_other_seed_differs(pop):
    a = sample_patients(pop, 20, seed=7)
    b = sample_patients(pop, 20, seed=7)
    c = sample_patients(pop, 20, seed=8)
    assert a == b
    assert a != c
    assert len({p["epidermal_melanin"] for p in a}) == 20  # a distribution, not one point repeated


@pytest.mark.parametrize("pop", POPS)
def test_draws_inside_the_ranges(pop):
    p = load_population(pop)
    pats = sample_patients(pop, 500, seed=3)
    for name, (lo, hi, _) in zip(p.names, p.bounds):
        v = np.array([q[name] for q in pats])
        assert np.all((v > lo) & (v < hi)), name


def test_population_melanin_order():
    """African patients carry more epidermal melanin than Caucasian and Chinese ones (median of 400 draws)."""
    med = {pop: np.median([q["epidermal_melanin"] for q in sample_patients(pop, 400, seed=1)]) for pop in POPS}
    assert med["african"] > 2 * max(med["caucasian"], med["chinese"])


def test_issa_codes_are_aliases():
    assert sample_patients("AF", 5, seed=2) == [dict(p) for p in sample_patients("african", 5, seed=2)]


def test_patient_model_sets_the_layers():
    p = sample_patients("chinese", 1, seed=11)[0]
    m = patient_model(p)
    assert isinstance(m, SkinModel)
    assert m.layer("living_epidermis").melanin == pytest.approx(p["epidermal_melanin"])
    assert m.layer("basal_layer").melanin == pytest.approx(2 * p["epidermal_melanin"])  # the alias factor
    assert m.layer("upper_plexus").blood == pytest.approx(p["blood"])
    assert m.layer("papillary_dermis").blood == pytest.approx(0.1333 * p["blood"])
    assert m.layer("reticular_dermis").scattering.a_prime_per_mm == pytest.approx(p["dermal_scattering"])


def test_bad_arguments_and_files(tmp_path):
    with pytest.raises(ValidationError, match="population"):
        sample_patients("martian", 3, seed=1)
    with pytest.raises(ValidationError, match="'n'"):
        sample_patients("african", 0, seed=1)
    with pytest.raises(ValidationError, match="seed"):
        sample_patients("african", 2, seed=1.5)
    doc = json.loads(load_population.__globals__["_dir"]().joinpath("african.json").read_text())
    del doc["points_u"]
    f = tmp_path / "broken.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(ValidationError, match=r"broken\.json.*points_u"):
        load_population(str(f))
    f.write_text("{not json")
    with pytest.raises(SkinOpticsError, match="broken.json"):
        load_population(str(f))
