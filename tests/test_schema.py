"""The one validation layer of the data files (skinoptics.schema): every loader reports file, dotted key, value and
the allowed range through it."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from skinoptics.errors import ValidationError
from skinoptics.schema import array, check, choice, integer, number, table

SCHEMA = table(
    {
        "n": number(1.0, 3.0),
        "pixels": integer(16, 1024),
        "kind": choice("disk", "ellipse"),
        "layers": array(table({"mua": number(0.0, None, unit="1/mm")}, extra=True)),
    },
    required=("n",),
)


@pytest.mark.parametrize(
    "data, field, value, allowed",
    [
        ({"n": 0.5}, "n", 0.5, "[1, 3]"),
        ({"n": 1.4, "pixels": 8}, "pixels", 8, "an integer in [16, 1024]"),
        ({"n": 1.4, "kind": "blob"}, "kind", "blob", "one of 'disk', 'ellipse'"),
        ({"n": 1.4, "layers": [{"mua": 1.0}, {"mua": -2.0}]}, "layers[1].mua", -2.0, "[0, inf) 1/mm"),
        ({"n": 1.4, "colour": 1}, "colour", 1, "a known key: kind, layers, n, pixels"),
        ({}, "n", None, "[1, 3]"),
        ({"n": True}, "n", True, "[1, 3]"),
    ],
)
def test_errors_name_key_value_and_range(data, field, value, allowed):
    with pytest.raises(ValidationError) as e:
        check(data, SCHEMA, source="x.toml", prefix="")
    assert (e.value.field, e.value.value, e.value.allowed, e.value.source) == (field, value, allowed, "x.toml")


def test_prefix_and_valid_data():
    check({"n": 1.4, "layers": [{"mua": 0.0, "other": 1}]}, SCHEMA, source="x.toml")
    with pytest.raises(ValidationError) as e:
        check({"n": 9}, SCHEMA, source="x.toml", prefix="imaging")
    assert e.value.field == "imaging.n"


def test_every_loader_goes_through_the_layer(tmp_path):
    """A phantom, a lesion type, a population and a trial spec with a bad key: each error names the file and key."""
    from skinoptics.tissue.lesion_types import load_lesion_type
    from skinoptics.tissue.phantoms import load_phantom
    from skinoptics.tissue.population import load_population
    from skinoptics.trials.spec import load_spec

    ph = tmp_path / "p.toml"
    ph.write_text('[phantom]\nextends = "vct-derma-model2"\nn_abov = 1.0\n')
    with pytest.raises(ValidationError) as e:
        load_phantom(ph)
    assert e.value.field == "phantom.n_abov" and str(ph) in str(e.value)
    lt = tmp_path / "l.toml"
    lt.write_text(
        '[lesion]\nname = "l"\nradius_mm = 50\n[[components]]\nname = "a"\nanchor = "dej"\nthickness_mm = 0.01\n'
    )
    with pytest.raises(ValidationError) as e:
        load_lesion_type(lt)
    assert (e.value.field, e.value.value, e.value.allowed) == ("lesion.radius_mm", 50, "[0.05, 20] mm")
    pop = tmp_path / "pop.json"
    rest = dict(points_u=[[0.5]], kernel_cholesky_u=[[0.1]], specular_weight=0.5)
    pop.write_text(
        json.dumps(dict(name="x", base_phantom="skin-caucasian", parameters=[{"name": "a", "lo": 0}], **rest))
    )
    with pytest.raises(ValidationError) as e:
        load_population(pop)
    assert e.value.field == "parameters[0].hi" and str(pop) in str(e.value)
    spec = tmp_path / "s.toml"
    sys.path.insert(0, str(Path(__file__).parent))
    from trial_helpers import tiny_text

    spec.write_text(tiny_text().replace("seed = 7\n", "seed = 7\ncolour = 3\n"))
    with pytest.raises(ValidationError) as e:
        load_spec(spec)
    assert e.value.field == "trial.colour" and "a known key" in e.value.allowed
