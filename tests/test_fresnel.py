"""Fresnel reflectance: textbook values; the hemispherical integrals against Stern's closed form and a direct
adaptive integral (not the reciprocity relation the code itself uses); finite gradients."""

import math

import pytest
import torch

from skinoptics import fresnel


def test_normal_incidence_glass():
    one, glass = torch.tensor(1.0, dtype=torch.float64), torch.tensor(1.5, dtype=torch.float64)
    assert float(fresnel.normal_incidence(one, glass)) == pytest.approx(0.04, abs=1e-12)
    assert float(fresnel.unpolarised(torch.tensor(1.0, dtype=torch.float64), 1.0, 1.5)) == pytest.approx(
        0.04, abs=1e-12
    )


def test_brewster_angle_p_vanishes():
    # at Brewster's angle r_p = 0, so R = r_s²/2 with r_s = cos(θi + θt)... use sin form: r_s = -sin(θi-θt)/sin(θi+θt)
    n = 1.5
    ti = math.atan(n)
    tt = math.asin(math.sin(ti) / n)
    rs = math.sin(ti - tt) / math.sin(ti + tt)
    r = fresnel.unpolarised(torch.tensor(math.cos(ti), dtype=torch.float64), 1.0, n)
    assert float(r) == pytest.approx(rs**2 / 2, rel=1e-10)


def test_total_internal_reflection():
    mu_c = math.sqrt(1 - (1 / 1.4) ** 2)
    cos = torch.tensor([0.0, 0.5 * mu_c, 0.999 * mu_c], dtype=torch.float64)
    assert torch.equal(fresnel.unpolarised(cos, 1.4, 1.0), torch.ones(3, dtype=torch.float64))
    assert float(fresnel.critical_cosine(1.4, 1.0)) == pytest.approx(mu_c)
    assert float(fresnel.critical_cosine(1.0, 1.4)) == 0.0


@pytest.mark.parametrize("n", [1.33, 1.37, 1.4, 1.45, 1.5])
def test_diffuse_reflectivity_against_egan_hilgeman(n):
    # Egan & Hilgeman (1979) fit of the internal diffuse reflectivity, accurate to about 1e-3 over n 1.3–1.5
    eh = -1.440 / n**2 + 0.710 / n + 0.668 + 0.0636 * n
    assert float(fresnel.diffuse_reflectivity(torch.tensor(n, dtype=torch.float64), 1.0)) == pytest.approx(eh, abs=3e-3)


def _stern_external(n):
    """Closed form of the hemispherical reflectance of a smooth air→n interface for diffuse unpolarised light
    (Walsh 1926; Stern 1964, Appl. Opt. 3:111, eq. 4; written out e.g. in Egan & Hilgeman 1979, §3.3)."""
    return (
        0.5
        + (n - 1) * (3 * n + 1) / (6 * (n + 1) ** 2)
        + n**2 * (n**2 - 1) ** 2 / (n**2 + 1) ** 3 * math.log((n - 1) / (n + 1))
        - 2 * n**3 * (n**2 + 2 * n - 1) / ((n**2 + 1) * (n**4 - 1))
        + 8 * n**4 * (n**4 + 1) / ((n**2 + 1) * (n**4 - 1) ** 2) * math.log(n)
    )


def _fresnel_np(mu, n1, n2):
    """Textbook unpolarised Fresnel reflectance, written out here independently of skinoptics (1 beyond the critical
    angle)."""
    s2 = (n1 / n2) ** 2 * (1 - mu**2)
    if s2 >= 1:
        return 1.0
    mt = math.sqrt(1 - s2)
    rs = (n1 * mu - n2 * mt) / (n1 * mu + n2 * mt)
    rp = (n1 * mt - n2 * mu) / (n1 * mt + n2 * mu)
    return 0.5 * (rs * rs + rp * rp)


@pytest.mark.parametrize("n", [1.2, 1.33, 1.4, 1.53, 2.0])
def test_diffuse_reflectivity_external_closed_form(n):
    # light entering the denser medium: the code's quadrature against Stern's closed form
    r_ext = float(fresnel.diffuse_reflectivity(torch.tensor(1.0, dtype=torch.float64), n))
    assert r_ext == pytest.approx(_stern_external(n), abs=1e-10)


@pytest.mark.parametrize("n", [1.2, 1.33, 1.4, 1.53, 2.0])
def test_diffuse_reflectivity_internal_direct_integral(n):
    # light leaving the denser medium: the code uses reciprocity; here the integral 2∫R(μ)μ dμ is done directly by
    # adaptive quadrature split at the critical cosine (total reflection below it), without reciprocity
    from scipy.integrate import quad

    mu_c = math.sqrt(1 - 1 / n**2)
    direct = mu_c**2 + quad(lambda mu: 2 * mu * _fresnel_np(mu, n, 1.0), mu_c, 1.0, epsabs=1e-13, epsrel=1e-13)[0]
    r_int = float(fresnel.diffuse_reflectivity(torch.tensor(n, dtype=torch.float64), 1.0))
    assert r_int == pytest.approx(direct, abs=1e-9)


def test_diffuse_reflectivity_published_values():
    # the published hemispherical reflectance of air→glass, n 1.5: 0.0918 (Stern 1964; Duntley 1942: 0.092)
    one = torch.tensor(1.0, dtype=torch.float64)
    assert float(fresnel.diffuse_reflectivity(one, 1.5)) == pytest.approx(0.0918, abs=5e-4)


def test_gradients_finite_everywhere():
    cos = torch.tensor([0.0, 1e-9, 0.3, 0.5, 1.0], dtype=torch.float64, requires_grad=True)
    n2 = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    n1 = torch.tensor(1.4, dtype=torch.float64, requires_grad=True)
    fresnel.unpolarised(cos, n1, n2).sum().backward()
    for t in (cos, n1, n2):
        assert bool(torch.isfinite(t.grad).all())
    n = torch.tensor([1.0, 1.0 + 1e-12, 1.4, 2.0], dtype=torch.float64, requires_grad=True)
    fresnel.diffuse_reflectivity(n, 1.0).sum().backward()
    assert bool(torch.isfinite(n.grad).all())


def test_diffuse_reflectivity_repeated_pairs_path_equals_direct():
    # large inputs integrate each distinct (n1, n2) pair once; the values must equal the element-wise integral
    n1 = torch.tensor([1.0, 1.4, 1.53, 1.34] * 40, dtype=torch.float64)
    n2 = torch.tensor([1.53, 1.0, 1.34, 1.4] * 40, dtype=torch.float64)
    fast = fresnel.diffuse_reflectivity(n1, n2)
    direct = torch.stack([fresnel.diffuse_reflectivity(a, b) for a, b in zip(n1[:4], n2[:4])])
    assert torch.allclose(fast, direct.repeat(40), rtol=0, atol=1e-15)


def test_diffuse_reflectivity_many_distinct_pairs():
    # more distinct pairs than the repeated-pair shortcut can merge (regression: no recursion)
    n1 = torch.linspace(1.0, 2.0, 5000, dtype=torch.float64)
    r = fresnel.diffuse_reflectivity(n1, torch.ones_like(n1))
    assert r.shape == (5000,) and bool(torch.isfinite(r).all())
    assert float(r[-1]) == pytest.approx(
        float(fresnel.diffuse_reflectivity(n1[-1:], torch.ones(1, dtype=torch.float64)))
    )
