"""skinoptics/numerics.py: Gauss-Legendre nodes (the one helper fresnel, diffusion and adding-doubling use)."""

import math

import numpy as np
import pytest

from skinoptics.numerics import gauss_legendre


@pytest.mark.parametrize("order", [1, 4, 16, 64])
def test_exact_for_degree_2n_minus_1(order):
    x, w = gauss_legendre(order)
    assert x.shape == w.shape == (order,)
    k = 2 * order - 1
    # ∫_{-1}^{1} x^k dx = 0 for odd k; ∫ x^(k-1) dx = 2/k for even k-1 (closed forms)
    assert float(np.sum(w * x**k)) == pytest.approx(0.0, abs=1e-13)
    assert float(np.sum(w * x ** (k - 1))) == pytest.approx(2.0 / k, rel=1e-12)


def test_cos_on_0_1():
    x, w = gauss_legendre(16)
    mu, wm = 0.5 * (x + 1), 0.5 * w
    assert float(np.sum(wm * np.cos(mu))) == pytest.approx(math.sin(1.0), rel=1e-14)
