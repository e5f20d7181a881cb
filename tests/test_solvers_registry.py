"""The solver registry (``skinoptics.solvers.SOLVERS``) is the single place the dispatch, the CLI and the
experiments read: every entry dispatches to its own function, fixed options cannot be overridden, illuminations
outside an entry's list are refused, and the consumers list exactly the registry's names."""

import pytest
import torch

from skinoptics import load_phantom, solvers
from skinoptics.errors import ValidationError
from skinoptics.solvers.kubelka_munk import km_reflectance

WL = torch.tensor([450.0, 600.0], dtype=torch.float64)


@pytest.fixture(scope="module")
def props():
    return load_phantom("vct-derma-model2").optical_properties(WL)


def test_registry_names_and_flags():
    assert solvers.METHODS == tuple(solvers.SOLVERS)
    assert set(solvers.image_solvers()) | set(solvers.reference_solvers()) == set(solvers.SOLVERS)
    assert not set(solvers.image_solvers()) & set(solvers.reference_solvers())
    assert solvers.DEFAULT_IMAGE_SOLVER in solvers.image_solvers()
    for name, s in solvers.SOLVERS.items():
        assert s.name == name and s.description and s.label
        assert callable(s.load())


def test_km_calibrated_is_km_with_the_calibrated_mapping(props):
    # independent path: the KM module called directly with the mapping, not through the registry
    direct = km_reflectance(props, illumination="collimated", mapping="calibrated").diffuse
    torch.testing.assert_close(solvers.reflectance(props, "km-calibrated").diffuse, direct, rtol=0, atol=0)
    assert not torch.allclose(solvers.reflectance(props, "km").diffuse, direct)


def test_fixed_option_and_illumination_are_refused(props):
    with pytest.raises(ValidationError, match="mapping"):
        solvers.reflectance(props, "km-calibrated", mapping="star")
    with pytest.raises(ValidationError, match="collimated light only"):
        solvers.reflectance(props, "km-calibrated", illumination="diffuse")
    with pytest.raises(ValidationError, match="one of"):
        solvers.reflectance(props, "monte-carlo")
    with pytest.raises(ValidationError, match="'diffusion'"):
        solvers.radial_profile(props, torch.tensor([0.5], dtype=torch.float64), method="km")


def test_consumers_iterate_over_the_registry():
    from skinoptics.cli import build_parser
    from skinoptics.experiments import bench
    from skinoptics.experiments.validate import _methods

    assert bench.BENCH_SOLVERS == solvers.image_solvers()
    assert bench.REFERENCE_SOLVERS == solvers.reference_solvers()
    assert set(bench.DEV_KEYS) == set(solvers.SOLVERS)
    assert _methods(None) == solvers.METHODS
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for cmd, dest in (("sweep", "method"), ("render", "solver"), ("fit", "solver")):
        action = next(a for a in sub.choices[cmd]._actions if a.dest == dest)
        assert tuple(action.choices) == solvers.image_solvers()
        for name in solvers.image_solvers():
            assert name in action.help
