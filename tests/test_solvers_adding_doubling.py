"""Adding-doubling reference solver against published transport results (van de Hulst / MCML manual)."""

import math

import pytest
import torch

from skinoptics.errors import ValidationError
from skinoptics.solvers import reflectance
from skinoptics.tissue.properties import OpticalProperties

F64 = torch.float64


def _props(mua, mus, g, n, d, n_above=1.0, n_below=1.0):
    t = lambda x: torch.as_tensor(x, dtype=F64)  # noqa: E731
    return OpticalProperties.from_tensors(t(mua), t(mus), t(g), t(n), t(d), n_above, n_below)


def test_van_de_hulst_slab():
    # MCML manual table 6.1: van de Hulst (1980) Rd 0.09739, Tt 0.66096 (μa 1, μs 9 /mm, g 0.75, 0.2 mm, n 1)
    r = reflectance(_props([[1.0]], [[9.0]], [[0.75]], [[1.0]], [0.2]), "adding-doubling")
    assert abs(float(r.diffuse) / 0.09739 - 1) < 1e-3
    assert abs(float(r.transmittance) / 0.66096 - 1) < 2e-4


def test_giovanelli_semi_infinite_n15():
    # MCML manual table 6.2: Giovanelli (1955) 0.2600 for a semi-infinite medium, albedo 0.9, g 0, n 1.5;
    # the value includes the specular reflection (0.04), as the comparison with Rd alone (0.22) shows
    r = reflectance(_props([[1.0]], [[9.0]], [[0.0]], [[1.5]], [math.inf]), "adding-doubling")
    assert abs(float(r.diffuse + r.specular) / 0.2600 - 1) < 3e-3


def test_mcml_three_layers():
    # MCML manual tables 6.6/6.7 (its three-layer sample): Rd 0.2375, Tt 0.0965 (Monte Carlo)
    p = _props([[0.1, 0.1, 0.2]], [[10.0, 1.0, 1.0]], [[0.9, 0.0, 0.7]], [[1.37] * 3], [1.0, 1.0, 2.0])
    r = reflectance(p, "adding-doubling")
    assert abs(float(r.diffuse) / 0.2375 - 1) < 0.01
    assert abs(float(r.transmittance) / 0.0965 - 1) < 0.01


def test_zero_thickness_and_split():
    a = _props([[0.1, 1.0, 0.05]], [[20.0, 30.0, 10.0]], [[0.9, 0.7, 0.8]], [[1.5, 1.34, 1.4]], [0.05, 0.3, 1.0])
    b = _props(
        [[0.1, 1.0, 1.0, 3.0, 0.05]],
        [[20.0, 30.0, 30.0, 5.0, 10.0]],
        [[0.9, 0.7, 0.7, 0.2, 0.8]],
        [[1.5, 1.34, 1.34, 1.9, 1.4]],
        [0.05, 0.1, 0.2, 0.0, 1.0],
    )
    ra, rb = reflectance(a, "adding-doubling"), reflectance(b, "adding-doubling")
    # the split halves start their doubling from different thin layers (first-order start, error ~1e-6):
    # invariance holds to that level, not to rounding
    assert abs(float(ra.diffuse) / float(rb.diffuse) - 1) < 1e-5


def test_raise_exception():
    p = _props([[0.1]], [[10.0]], [[0.8]], [[1.4]], [1.0])
    with pytest.raises(ValidationError):
        reflectance(p, "adding-doubling", "diffuse")
    q = _props([[0.1], [0.1]], [[10.0], [10.0]], [[0.8], [0.8]], [[1.4], [1.5]], [1.0])
    with pytest.raises(ValidationError):
        reflectance(q, "adding-doubling")


def test_stacks_with_different_empty_layers_in_one_call():
    """A batch whose stacks have different zero-thickness layers (the lesion slab layout): each stack's result equals
    the same stack solved alone with its empty layers removed."""
    mua, mus, g, n = [0.1, 2.0, 0.05], [20.0, 30.0, 10.0], [0.9, 0.7, 0.8], [1.5, 1.5, 1.4]
    d = [[0.05, 0.1, 1.0], [0.05, 0.0, 1.0], [0.0, 0.1, 1.0]]
    t = lambda x: torch.tensor(x, dtype=F64)  # noqa: E731
    batch = OpticalProperties.from_tensors(t([[mua]]), t([[mus]]), t([[g]]), t([[n]]), t(d)[:, None, :])
    rb = reflectance(batch, "adding-doubling")
    assert rb.diffuse.shape == (3, 1)
    for i, keep in enumerate(([0, 1, 2], [0, 2], [1, 2])):
        pick = lambda v, keep=keep: [[v[j] for j in keep]]
        r = reflectance(_props(pick(mua), pick(mus), pick(g), pick(n), [d[i][j] for j in keep]), "adding-doubling")
        torch.testing.assert_close(rb.diffuse[i], r.diffuse.reshape(1), rtol=1e-12, atol=1e-14)
        torch.testing.assert_close(rb.transmittance[i], r.transmittance.reshape(1), rtol=1e-12, atol=1e-14)
