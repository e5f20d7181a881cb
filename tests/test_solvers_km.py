"""Kubelka-Munk solver: closed forms and limits (tier 1), an independent ODE solution, Saunderson's formula."""

import math

import numpy as np
import pytest
import torch

from skinoptics import fresnel
from skinoptics.errors import ValidationError
from skinoptics.solvers import reflectance
from skinoptics.solvers.kubelka_munk import km_coefficients, km_layer, km_layer_collimated
from skinoptics.tissue.properties import OpticalProperties

F64 = torch.float64


def _props(mua, mus, g, n, d, n_above=1.0, n_below=1.0):
    t = lambda x: torch.as_tensor(x, dtype=F64)  # noqa: E731
    return OpticalProperties.from_tensors(t(mua), t(mus), t(g), t(n), t(d), n_above, n_below)


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_zero_thickness_layer_is_noop(ill):
    full = _props([[0.1, 3.0, 0.2]], [[20.0, 50.0, 10.0]], [[0.9, 0.5, 0.8]], [[1.5, 1.9, 1.4]], [0.1, 0.0, 0.5])
    ref = _props([[0.1, 0.2]], [[20.0, 10.0]], [[0.9, 0.8]], [[1.5, 1.4]], [0.1, 0.5])
    a, b = reflectance(full, "km", ill), reflectance(ref, "km", ill)
    for f in ("diffuse", "specular", "transmittance"):
        torch.testing.assert_close(getattr(a, f), getattr(b, f), rtol=0, atol=1e-14)
    assert a.absorbed[..., 1].abs().max() < 1e-15


def test_zero_thickness_top_layer_uses_next_index():
    full = _props([[3.0, 0.2]], [[50.0, 10.0]], [[0.5, 0.8]], [[1.9, 1.4]], [0.0, 0.5])
    ref = _props([[0.2]], [[10.0]], [[0.8]], [[1.4]], [0.5])
    torch.testing.assert_close(reflectance(full, "km").specular, reflectance(ref, "km").specular, rtol=0, atol=1e-15)


def test_beer_lambert_collimated():
    mua, d = 0.7, 1.3
    r = reflectance(_props([[mua]], [[0.0]], [[0.0]], [[1.0]], [d]), "km", "collimated")
    assert abs(float(r.transmittance) - math.exp(-mua * d)) < 1e-14
    assert abs(float(r.diffuse)) < 1e-15


def test_beer_lambert_diffuse_is_exp_minus_Kd():
    # KM diffuse flux through a pure absorber: T = exp(-K d) with K = 2 mua (diffuse path-length factor 2)
    mua, d = 0.3, 0.9
    r = reflectance(_props([[mua]], [[0.0]], [[0.0]], [[1.0]], [d]), "km", "diffuse")
    assert abs(float(r.transmittance) - math.exp(-2 * mua * d)) < 1e-14


def test_sinh_cosh_form():
    # Kubelka's original hyperbolic form at moderate arguments (independent expression)
    K = torch.tensor([0.1, 2.0, 0.5], dtype=F64)
    S = torch.tensor([3.0, 0.5, 9.0], dtype=F64)
    d = torch.tensor([0.7, 1.5, 0.05], dtype=F64)
    b = torch.sqrt(K * (K + 2 * S))
    R_ref = S * torch.sinh(b * d) / ((K + S) * torch.sinh(b * d) + b * torch.cosh(b * d))
    T_ref = b / ((K + S) * torch.sinh(b * d) + b * torch.cosh(b * d))
    R, T = km_layer(K, S, d)
    torch.testing.assert_close(R, R_ref, rtol=1e-13, atol=0)
    torch.testing.assert_close(T, T_ref, rtol=1e-13, atol=0)


def test_layer_limits():
    z = torch.zeros(1, dtype=F64)
    S, K, d = torch.tensor([4.0], dtype=F64), torch.tensor([0.5], dtype=F64), torch.tensor([0.3], dtype=F64)
    R, T = km_layer(z, S, d)  # K -> 0
    assert abs(float(R) - 1.2 / 2.2) < 1e-15 and abs(float(T) - 1 / 2.2) < 1e-15
    R, T = km_layer(K, z, d)  # S -> 0
    assert float(R) == 0.0 and abs(float(T) - math.exp(-0.15)) < 1e-15
    R, T = km_layer(K, S, z)  # d -> 0
    assert float(R) == 0.0 and abs(float(T) - 1.0) < 1e-15
    R, T = km_layer(K, S, torch.tensor([1e12], dtype=F64))  # d -> inf: R = 1 + K/S - sqrt(K^2/S^2 + 2K/S)
    a = 0.5 / 4.0
    assert abs(float(R) - (1 + a - math.sqrt(a * a + 2 * a))) < 1e-15 and float(T) == 0.0


def _bvp_reference(K, S, sig, S1, S2, d):
    """Two-flux + collimated source by the transfer matrix expm(M d) (scipy), an independent solution."""
    from scipy.linalg import expm

    M = np.array([[-(K + S), S, S1], [-S, K + S, -S2], [0.0, 0.0, -sig]])
    P = expm(M * d)
    y = -P[1, 2] / P[1, 1]
    yd = P @ np.array([0.0, y, 1.0])
    return y, yd[0], yd[2]


@pytest.mark.parametrize(
    "K,S,sig,d",
    [
        (0.1, 2.0, 1.5, 0.7),
        (0.0, 3.0, 3.0, 1.0),
        (1.0, 0.0, 2.0, 0.3),
        (2.0, 5.0, math.sqrt(2 * 12.0), 0.4),
        (0.5, 1.0, 3.0, 2.0),
        (0.0, 0.0, 1.0, 1.0),
    ],
)
def test_collimated_layer_vs_transfer_matrix(K, S, sig, d):
    pytest.importorskip("scipy")
    ref = _bvp_reference(K, S, sig, 0.3 * sig, 0.2 * sig, d)
    t = lambda x: torch.tensor([float(x)], dtype=F64)  # noqa: E731
    got = km_layer_collimated(t(K), t(S), t(sig), t(0.3 * sig), t(0.2 * sig), t(d))
    for a, b in zip(got, ref):
        assert abs(float(a) - b) < 1e-12 * max(1.0, abs(b))


def test_saunderson_semi_infinite_diffuse():
    # Saunderson (1942): R = r_e + (1 - r_e)(1 - r_i) R_inf / (1 - r_i R_inf), with r_e, r_i hemispherical
    n, mua, mus, g = 1.4, 0.05, 10.0, 0.8
    p = _props([[mua]], [[mus]], [[g]], [[n]], [math.inf])
    r = reflectance(p, "km", "diffuse")
    K, S = km_coefficients(torch.tensor(mua, dtype=F64), torch.tensor(mus * (1 - g), dtype=F64))
    a = float(K / S)
    R_inf = 1 + a - math.sqrt(a * a + 2 * a)
    r_e = float(fresnel.diffuse_reflectivity(torch.tensor(1.0, dtype=F64), torch.tensor(n, dtype=F64)))
    r_i = float(fresnel.diffuse_reflectivity(torch.tensor(n, dtype=F64), torch.tensor(1.0, dtype=F64)))
    ref = r_e + (1 - r_e) * (1 - r_i) * R_inf / (1 - r_i * R_inf)
    assert abs(float(r.total) - ref) < 1e-12
    assert abs(float(r.specular) - r_e) < 1e-15


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_no_absorption_conserves_flux(ill):
    p = _props([[0.0, 0.0, 0.0]], [[30.0, 5.0, 80.0]], [[0.9, 0.0, 0.7]], [[1.5, 1.3, 1.45]], [0.2, 0.7, 0.1], 1.0, 1.2)
    r = reflectance(p, "km", ill)
    # with μa = 0 no layer may take flux: the net flux into each layer vanishes (a property of the solution)
    assert r.absorbed.abs().max() < 1e-14


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_random_stacks_give_physical_fractions(ill):
    # (energy_balance() is 1 by construction here: absorption is the net flux in minus out; the absorption itself is
    # checked against independent references in test_solvers_absorption.py)
    g = torch.Generator().manual_seed(1)
    mua = torch.rand(5, 3, 4, generator=g, dtype=F64) * 3
    mus = torch.rand(5, 3, 4, generator=g, dtype=F64) * 50
    n = 1 + torch.rand(5, 3, 4, generator=g, dtype=F64)
    d = torch.rand(5, 1, 4, generator=g, dtype=F64)
    p = OpticalProperties.from_tensors(mua, mus, 0.8, n, d, 1.0, 1.3)
    r = reflectance(p, "km", ill)
    assert r.diffuse.shape == (5, 3) and r.absorbed.shape == (5, 3, 4)
    for x in (r.diffuse, r.transmittance, r.specular, r.absorbed):
        assert bool(((x >= -1e-15) & (x <= 1)).all())


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_thick_slab_equals_semi_infinite(ill):
    a = reflectance(_props([[0.1, 0.5]], [[20.0, 10.0]], [[0.9, 0.8]], [[1.5, 1.4]], [0.1, 1e3]), "km", ill)
    b = reflectance(_props([[0.1, 0.5]], [[20.0, 10.0]], [[0.9, 0.8]], [[1.5, 1.4]], [0.1, math.inf]), "km", ill)
    torch.testing.assert_close(a.diffuse, b.diffuse, rtol=0, atol=1e-15)


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_layer_split_invariance_exact(ill):
    a = _props([[0.1, 1.0, 0.05]], [[20.0, 30.0, 10.0]], [[0.9, 0.7, 0.8]], [[1.5, 1.34, 1.4]], [0.1, 0.3, 2.0])
    b = _props(
        [[0.1, 1.0, 1.0, 0.05]],
        [[20.0, 30.0, 30.0, 10.0]],
        [[0.9, 0.7, 0.7, 0.8]],
        [[1.5, 1.34, 1.34, 1.4]],
        [0.1, 0.12, 0.18, 2.0],
    )
    ra, rb = reflectance(a, "km", ill), reflectance(b, "km", ill)
    for f in ("diffuse", "specular", "transmittance"):
        torch.testing.assert_close(getattr(ra, f), getattr(rb, f), rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(ra.absorbed[..., 1], rb.absorbed[..., 1] + rb.absorbed[..., 2], rtol=1e-12, atol=1e-15)


def test_mappings():
    mua, musp = torch.tensor([0.1, 4.0], dtype=F64), torch.tensor([1.0, 1.0], dtype=F64)
    K, S = km_coefficients(mua, musp, "star")
    torch.testing.assert_close(K, 2 * mua)
    torch.testing.assert_close(S, torch.tensor([0.725, 0.0], dtype=F64))  # 3/4 - 1/40; clipped where mua > 3 mus'
    K, S = km_coefficients(mua, musp, "pathlength")
    torch.testing.assert_close(S, musp)
    K, S = km_coefficients(mua, musp, "classic")
    torch.testing.assert_close(K, mua)
    p = _props([[0.1]], [[10.0]], [[0.8]], [[1.4]], [math.inf])
    values = {m: float(reflectance(p, "km", mapping=m).diffuse) for m in ("star", "pathlength", "classic")}
    assert len(set(values.values())) == 3 and all(0 < v < 1 for v in values.values())


def test_raise_exception():
    p = _props([[0.1]], [[10.0]], [[0.8]], [[1.4]], [1.0])
    with pytest.raises(ValidationError, match="method"):
        reflectance(p, "kmm")
    with pytest.raises(ValidationError, match="illumination"):
        reflectance(p, "km", "sideways")
    with pytest.raises(ValidationError, match="mapping"):
        reflectance(p, "km", mapping="nope")
    with pytest.raises(TypeError):
        reflectance({"mua": 1}, "km")


def test_nan_input_rejected():
    with pytest.raises(ValidationError):
        _props([[math.nan]], [[10.0]], [[0.8]], [[1.4]], [1.0])


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_gradcheck(ill):
    g = torch.Generator().manual_seed(3)
    mua = (0.05 + torch.rand(2, 3, generator=g, dtype=F64)).requires_grad_()
    mus = (5 + 20 * torch.rand(2, 3, generator=g, dtype=F64)).requires_grad_()
    gg = (0.5 + 0.4 * torch.rand(2, 3, generator=g, dtype=F64)).requires_grad_()
    n = (1.3 + 0.3 * torch.rand(2, 3, generator=g, dtype=F64)).requires_grad_()
    d = (0.05 + torch.rand(3, generator=g, dtype=F64)).requires_grad_()

    def f(mua, mus, gg, n, d):
        r = reflectance(OpticalProperties.from_tensors(mua, mus, gg, n, d, 1.0, 1.2, validate=False), "km", ill)
        return r.diffuse, r.transmittance, r.absorbed

    assert torch.autograd.gradcheck(f, (mua, mus, gg, n, d))


def test_dtype_follows_input():
    p = _props([[0.1]], [[10.0]], [[0.8]], [[1.4]], [1.0]).to(torch.float32)
    r = reflectance(p, "km")
    assert r.diffuse.dtype == torch.float32 and r.absorbed.dtype == torch.float32
