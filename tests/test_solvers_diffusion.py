"""Diffusion solvers: Farrell dipole, Fresnel moments (published table), layered δ-P1 against an independent
boundary-value solution (scipy), limits, radial profile consistency."""

import math

import numpy as np
import pytest
import torch

from skinoptics.errors import ShapeError, ValidationError
from skinoptics.solvers import radial_profile, reflectance
from skinoptics.solvers.diffusion import (
    _solve,
    boundary_factor,
    diffusion_radial_binned,
    dipole_radial_profile,
    dipole_total_reflectance,
    reflection_moment_j,
)
from skinoptics.tissue.properties import OpticalProperties

F64 = torch.float64


def _props(mua, mus, g, n, d, n_above=1.0, n_below=1.0):
    t = lambda x: torch.as_tensor(x, dtype=F64)  # noqa: E731
    return OpticalProperties.from_tensors(t(mua), t(mus), t(g), t(n), t(d), n_above, n_below)


@pytest.mark.parametrize("ratio,r2", [(0.5, 0.134), (0.7, 0.053), (0.9, 0.011)])
def test_reflection_moment_prahl_table_b1(ratio, r2):
    # Prahl (1988) "Light transport in tissue", table B.1, R2 = 3∫μ²R dμ, n_i/n_t, accurate to 0.001
    got = float(reflection_moment_j(torch.tensor(ratio, dtype=F64), torch.tensor(1.0, dtype=F64)))
    assert abs(got - r2) <= 0.0015


def test_boundary_factor_haskell():
    # Haskell et al. (1994): R_eff = 0.493 for n = 1.4 (tissue/air), A ≈ 2.95
    r_eff, A = boundary_factor(torch.tensor(1.4, dtype=F64), torch.tensor(1.0, dtype=F64))
    assert abs(float(r_eff) - 0.493) < 0.002
    assert abs(float(A) - 2.95) < 0.02
    r_eff, A = boundary_factor(torch.tensor(1.0, dtype=F64), torch.tensor(1.0, dtype=F64))
    assert abs(float(A) - 1.0) < 1e-12


def test_dipole_radial_integrates_to_total():
    # Farrell (1992) eq. (21) integrated over the plane equals eq. (25) (two independent expressions)
    mua, musp = torch.tensor(0.01, dtype=F64), torch.tensor(1.0, dtype=F64)
    rho = torch.logspace(-5, 3, 20001, dtype=F64)
    prof = dipole_radial_profile(mua, musp, 1.4, rho)
    total = torch.trapezoid(prof * 2 * math.pi * rho, rho)
    assert abs(float(total) / float(dipole_total_reflectance(mua, musp, 1.4)) - 1) < 1e-4


def _dp1_bvp(layers, n_above, n_below, k, interface="aronson"):
    """δ-P1 in (φ, F) form solved by scipy.integrate.solve_bvp on each layer with matching conditions.

    Independent of the two-flux/adding machinery: integrates φ' = −F/D + 3 g* μs* E, F' = −(μa + D k²) φ + μs* E
    in every layer, with φ/n² and F continuous ("aronson") or partial currents j± = φ/4 ± F/2 coupled by the
    hemispherical Fresnel reflectivities ("fresnel"), and φ = −2A F at the top, φ = 2A F at the bottom. The part
    r of the collimated beam reflected at an index step (normal-incidence Fresnel) is an upward diffuse
    source there: it adds 2rE to φ and −rE to F just above the step (and 4rE/(1 − R_eff) at the bottom).
    """
    from scipy.integrate import solve_bvp

    N = len(layers)
    par, E_bottom, r_step = [], [], []
    z0 = 0.0
    E0 = 1.0 - ((n_above - layers[0]["n"]) / (n_above + layers[0]["n"])) ** 2
    n_next = [l["n"] for l in layers[1:]] + [n_below]
    for l, n2 in zip(layers, n_next):
        mus_s = l["mus"] * (1 - l["g"] ** 2)
        gs = l["g"] / (1 + l["g"])
        mut = l["mua"] + mus_s
        D = 1 / (3 * (l["mua"] + l["mus"] * (1 - l["g"])))
        par.append((mus_s, gs, mut, D, l["mua"], z0, l["d"], E0))
        E_h = E0 * math.exp(-mut * l["d"])
        r = ((l["n"] - n2) / (l["n"] + n2)) ** 2
        E_bottom.append(E_h)
        r_step.append(r)
        E0 = E_h * (1 - r)
        z0 += l["d"]

    def rhs(t, y):
        out = []
        for i, (mus_s, gs, mut, D, mua, zt, d, Et) in enumerate(par):
            z = zt + t * d
            E = Et * np.exp(-mut * (z - zt))
            phi, F = y[2 * i], y[2 * i + 1]
            out.append(d * (-F / D + 3 * gs * mus_s * E))
            out.append(d * (-(mua + D * k * k) * phi + mus_s * E))
        return np.vstack(out)

    A_top = float(boundary_factor(torch.tensor(layers[0]["n"], dtype=F64), torch.tensor(n_above, dtype=F64))[1])
    from skinoptics import fresnel

    r_pairs = [
        (
            float(fresnel.diffuse_reflectivity(torch.tensor(a["n"], dtype=F64), torch.tensor(b["n"], dtype=F64))),
            float(fresnel.diffuse_reflectivity(torch.tensor(b["n"], dtype=F64), torch.tensor(a["n"], dtype=F64))),
        )
        for a, b in zip(layers[:-1], layers[1:])
    ]
    R_bot, A_bot = (
        float(x) for x in boundary_factor(torch.tensor(layers[-1]["n"], dtype=F64), torch.tensor(n_below, dtype=F64))
    )

    def bc(ya, yb):
        res = [ya[0] + 2 * A_top * ya[1]]
        for i in range(N - 1):
            n1, n2 = layers[i]["n"], layers[i + 1]["n"]
            rE = r_step[i] * E_bottom[i]
            if interface == "aronson":
                res.append((yb[2 * i] - 2 * rE) / n1**2 - ya[2 * i + 2] / n2**2)
                res.append(yb[2 * i + 1] + rE - ya[2 * i + 3])
            else:
                r12, r21 = r_pairs[i]
                jp_a, jm_a = yb[2 * i] / 4 + yb[2 * i + 1] / 2, yb[2 * i] / 4 - yb[2 * i + 1] / 2
                jp_b, jm_b = ya[2 * i + 2] / 4 + ya[2 * i + 3] / 2, ya[2 * i + 2] / 4 - ya[2 * i + 3] / 2
                res.append(jm_a - (r12 * jp_a + (1 - r21) * jm_b + rE))
                res.append(jp_b - ((1 - r12) * jp_a + r21 * jm_b))
        res.append(yb[2 * N - 2] - 2 * A_bot * yb[2 * N - 1] - 4 * r_step[-1] * E_bottom[-1] / (1 - R_bot))
        return np.array(res)

    t = np.linspace(0, 1, 401)
    sol = solve_bvp(rhs, bc, t, np.zeros((2 * N, t.size)), tol=1e-10, max_nodes=200000)
    assert sol.success
    phi0 = sol.sol(0.0)[0]
    return phi0 / (2 * A_top)


@pytest.mark.parametrize("interface", ["fresnel", "aronson"])
@pytest.mark.parametrize("k", [0.0, 3.0])
def test_dp1_layered_vs_independent_bvp(k, interface):
    pytest.importorskip("scipy")
    layers = [
        dict(mua=0.05, mus=20.0, g=0.8, n=1.5, d=0.3),
        dict(mua=0.5, mus=10.0, g=0.5, n=1.34, d=0.5),
        dict(mua=0.02, mus=15.0, g=0.9, n=1.45, d=1.0),
    ]
    ref = _dp1_bvp(layers, 1.0, 1.2, k, interface)
    p = _props(
        [[l["mua"] for l in layers]],
        [[l["mus"] for l in layers]],
        [[l["g"] for l in layers]],
        [[l["n"] for l in layers]],
        [l["d"] for l in layers],
        1.0,
        1.2,
    )
    if k:
        u0 = _solve(p, torch.tensor([k * k], dtype=F64), True, interface)[0][..., 0]
    else:
        u0 = reflectance(p, "diffusion", interface=interface).diffuse
    assert abs(float(u0) / ref - 1) < 1e-7


@pytest.mark.parametrize("k", [0.0, 2.0])
def test_dp1_matched_index_vs_bvp_exact(k):
    pytest.importorskip("scipy")
    layers = [
        dict(mua=0.05, mus=20.0, g=0.8, n=1.4, d=0.3),
        dict(mua=0.5, mus=10.0, g=0.5, n=1.4, d=0.5),
        dict(mua=0.02, mus=15.0, g=0.9, n=1.4, d=1.0),
    ]
    ref = _dp1_bvp(layers, 1.0, 1.0, k)
    p = _props(
        [[l["mua"] for l in layers]],
        [[l["mus"] for l in layers]],
        [[l["g"] for l in layers]],
        [[l["n"] for l in layers]],
        [l["d"] for l in layers],
    )
    got = _solve(p, torch.tensor([k * k], dtype=F64), True)[0][..., 0]
    assert abs(float(got) / ref - 1) < 1e-7


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_split_layer_is_invariant(ill):
    a = _props([[0.1, 1.0, 0.05]], [[20.0, 30.0, 10.0]], [[0.9, 0.7, 0.8]], [[1.5, 1.34, 1.4]], [0.1, 0.3, 2.0])
    b = _props(
        [[0.1, 1.0, 1.0, 0.05]],
        [[20.0, 30.0, 30.0, 10.0]],
        [[0.9, 0.7, 0.7, 0.8]],
        [[1.5, 1.34, 1.34, 1.4]],
        [0.1, 0.12, 0.18, 2.0],
    )
    ra, rb = reflectance(a, "diffusion", ill), reflectance(b, "diffusion", ill)
    torch.testing.assert_close(ra.diffuse, rb.diffuse, rtol=1e-12, atol=0)
    torch.testing.assert_close(ra.transmittance, rb.transmittance, rtol=1e-12, atol=1e-15)


def test_zero_thickness_noop_and_semi_infinite():
    a = _props([[0.1, 3.0, 0.2]], [[20.0, 50.0, 10.0]], [[0.9, 0.5, 0.8]], [[1.5, 1.9, 1.4]], [0.1, 0.0, math.inf])
    b = _props([[0.1, 0.2]], [[20.0, 10.0]], [[0.9, 0.8]], [[1.5, 1.4]], [0.1, math.inf])
    c = _props([[0.1, 0.2]], [[20.0, 10.0]], [[0.9, 0.8]], [[1.5, 1.4]], [0.1, 1e3])
    ra, rb, rc = (reflectance(x, "diffusion") for x in (a, b, c))
    torch.testing.assert_close(ra.diffuse, rb.diffuse, rtol=0, atol=1e-15)
    torch.testing.assert_close(rb.diffuse, rc.diffuse, rtol=0, atol=1e-15)


def test_pure_absorber_beer_lambert():
    r = reflectance(_props([[0.4]], [[0.0]], [[0.0]], [[1.0]], [2.0]), "diffusion")
    assert abs(float(r.transmittance) - math.exp(-0.8)) < 1e-14 and abs(float(r.diffuse)) < 1e-15


def test_radial_profile_integrates_to_total():
    p = _props(
        [[0.02, 0.1, 0.05]], [[100.0, 40.0, 20.0]], [[0.9, 0.85, 0.8]], [[1.53, 1.34, 1.4]], [0.02, 0.08, math.inf]
    )
    edges = torch.cat([torch.linspace(0, 2, 81, dtype=F64), torch.logspace(math.log10(2.05), 2, 200, dtype=F64)])
    prof = diffusion_radial_binned(p, edges)
    area = math.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    total = float((prof * area).sum())
    assert abs(total / float(reflectance(p, "diffusion").diffuse) - 1) < 2e-3
    pts = radial_profile(p, torch.tensor([0.5, 1.0, 2.0], dtype=F64))
    mid = diffusion_radial_binned(p, torch.tensor([0.49, 0.51, 0.99, 1.01, 1.99, 2.01], dtype=F64))[..., ::2]
    torch.testing.assert_close(pts, mid, rtol=2e-3, atol=0)
    assert pts.shape == (1, 3)


def test_radial_semi_infinite_close_to_dipole_far_field():
    # far from the source the δ-P1 profile and Farrell's dipole share the diffusion asymptote (same μeff)
    mua, mus, g, n = 0.02, 10.0, 0.0, 1.0
    p = _props([[mua]], [[mus]], [[g]], [[n]], [math.inf])
    rho = torch.tensor([3.0, 5.0], dtype=F64)
    ours = radial_profile(p, rho)[0]
    dip = dipole_radial_profile(torch.tensor(mua, dtype=F64), torch.tensor(mus, dtype=F64), n, rho)
    ratio = ours / dip
    assert bool(((ratio > 0.8) & (ratio < 1.25)).all())


def test_raise_exception():
    p = _props([[0.1]], [[10.0]], [[0.8]], [[1.4]], [1.0])
    with pytest.raises(ValidationError):
        radial_profile(p, torch.tensor([0.0, 1.0], dtype=F64))
    with pytest.raises(ShapeError):
        radial_profile(p, torch.ones(2, 2, dtype=F64))
    with pytest.raises(ValidationError):
        radial_profile(p, torch.tensor([1.0], dtype=F64), method="km")
    with pytest.raises(ValidationError):
        reflectance(p, "diffusion", "sideways")
    with pytest.raises(ValidationError):
        diffusion_radial_binned(p, torch.tensor([1.0, 0.5], dtype=F64))


@pytest.mark.parametrize("ill", ["collimated", "diffuse"])
def test_gradcheck(ill):
    g = torch.Generator().manual_seed(5)
    mua = (0.05 + torch.rand(1, 3, generator=g, dtype=F64)).requires_grad_()
    mus = (5 + 20 * torch.rand(1, 3, generator=g, dtype=F64)).requires_grad_()
    gg = (0.5 + 0.4 * torch.rand(1, 3, generator=g, dtype=F64)).requires_grad_()
    n = (1.3 + 0.3 * torch.rand(1, 3, generator=g, dtype=F64)).requires_grad_()
    d = (0.05 + torch.rand(3, generator=g, dtype=F64)).requires_grad_()

    def f(mua, mus, gg, n, d):
        r = reflectance(OpticalProperties.from_tensors(mua, mus, gg, n, d, 1.0, 1.2, validate=False), "diffusion", ill)
        return r.diffuse, r.transmittance, r.absorbed

    assert torch.autograd.gradcheck(f, (mua, mus, gg, n, d))


def test_gradcheck_radial():
    mua = torch.tensor([[0.05, 0.2]], dtype=F64, requires_grad=True)
    mus = torch.tensor([[20.0, 10.0]], dtype=F64, requires_grad=True)

    def f(mua, mus):
        p = OpticalProperties.from_tensors(mua, mus, 0.8, 1.4, torch.tensor([0.2, math.inf], dtype=F64))
        return radial_profile(p, torch.tensor([0.3, 1.0], dtype=F64), k_max=50.0)

    assert torch.autograd.gradcheck(f, (mua, mus))
