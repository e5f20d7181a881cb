"""Small numerical helpers shared across the pipeline (no physics): quadrature nodes."""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["gauss_legendre"]


@functools.lru_cache(maxsize=32)
def gauss_legendre(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1] (:func:`numpy.polynomial.legendre.leggauss`), cached per order.

    ``Σ_i w_i f(x_i)`` integrates polynomials of degree ``2·order − 1`` exactly. Map to ``[a, b]`` with
    ``(b − a)/2 · (x + 1) + a`` and weights ``(b − a)/2 · w``. The arrays are shared between callers: do not modify
    them in place.

    Parameters
    ----------
    order : int
        Number of nodes, >= 1.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Nodes ``(order,)`` and weights ``(order,)``, float64.
    """
    return np.polynomial.legendre.leggauss(order)
