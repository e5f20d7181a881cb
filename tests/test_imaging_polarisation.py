"""Depth-dependent polarisation retention (issue 20), checked against the published forearm measurement."""

import pytest
import torch

from skinoptics import solvers
from skinoptics.errors import ValidationError
from skinoptics.imaging.polarisation import crossed_components, depolarisation_depth, polarised_backscatter
from skinoptics.tissue import load_phantom


def test_forearm_degree_of_polarisation_matches_jacques():
    # Q = (HH - HV)/(HH + HV) = R_pol / Rd of light skin; forearm measurement 0.046 +- 0.007 (Jacques et al.).
    # R_pol's level is Jacques's 2 % polarised backscatter; Rd is our ISSA-calibrated skin, never fitted to Q.
    m = load_phantom("skin-caucasian")
    wl = torch.tensor([630.0], dtype=torch.float64)
    rd = solvers.reflectance(m.optical_properties(wl), "km-calibrated").diffuse
    q = float(polarised_backscatter(m, wl) / rd)
    assert 0.046 - 0.007 <= q <= 0.046 + 0.007


def test_depolarisation_depth_of_a_homogeneous_slab_is_the_transport_length():
    m = load_phantom("vct-derma-model1")
    props = m.optical_properties(torch.tensor([600.0], dtype=torch.float64))
    one = type(props)(**{**props.__dict__, "thickness": torch.full_like(props.thickness, 10.0)})
    d = depolarisation_depth(one, 1.0)
    mut = float(one.mua[0, 0] + one.mus[0, 0] * (1 - one.g[0, 0]))
    assert float(d) == pytest.approx(1 / mut, rel=1e-12)


def test_polarised_light_is_superficial_and_shorter_where_absorbed():
    m = load_phantom("skin-caucasian")
    wl = torch.tensor([450.0, 550.0, 650.0], dtype=torch.float64)
    rp = polarised_backscatter(m, wl)
    assert bool((rp > 0).all()) and bool((rp[:-1] < rp[-1]).all())  # melanin and blood absorb the blue/green


def test_crossed_components_split_the_diffuse_light():
    d = torch.rand(1, 3, 4, 4, dtype=torch.float64)
    r = torch.tensor([0.02, 0.5, 2.0], dtype=torch.float64)
    dep, pol = crossed_components(d, r)
    assert torch.allclose(dep + pol, d) and bool((pol <= d).all()) and bool((dep >= 0).all())


def test_raise_exception_bad_fraction():
    with pytest.raises(ValidationError, match="fraction"):
        polarised_backscatter(load_phantom("skin-caucasian"), torch.tensor([600.0]), fraction=1.5)
