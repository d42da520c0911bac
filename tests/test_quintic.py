"""The one smoothstep and the one quintic Hermite segment, against their defining conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.interpolate import BPoly

from planner.model.quintic import (
    hermite_basis,
    hermite_coefficient_matrix,
    quintic_hermite_coefficients,
    smoothstep,
    smoothstep_derivatives,
    smoothstep_integral,
)


def test_smoothstep_is_the_papers_polynomial_held_outside_the_unit_interval():
    x = np.linspace(-0.5, 1.5, 41)
    c = np.clip(x, 0.0, 1.0)
    np.testing.assert_allclose(smoothstep(x), 6 * c**5 - 15 * c**4 + 10 * c**3, atol=1e-15)
    b, db, ddb = smoothstep_derivatives(x)
    inside = (x > 0) & (x < 1)
    np.testing.assert_allclose(db, np.where(inside, 30 * c**4 - 60 * c**3 + 30 * c**2, 0.0),
                               atol=1e-13)
    np.testing.assert_allclose(ddb, np.where(inside, 120 * c**3 - 180 * c**2 + 60 * c, 0.0),
                               atol=1e-12)
    assert float(smoothstep(0.5)) == 0.5


@pytest.mark.parametrize("x", [0.0, 0.3, 0.75, 1.0])
def test_smoothstep_integral_matches_quadrature(x):
    assert float(smoothstep_integral(x)) == pytest.approx(quad(smoothstep, 0.0, x)[0], abs=1e-13)


def test_the_matrix_inverts_the_hermite_end_conditions():
    # Rows: value, first and second derivative at s = 0 and s = 1 of s^0 .. s^5.
    conditions = np.array([[math.factorial(i) / math.factorial(i - k) * e ** (i - k)
                            if i >= k else 0.0 for i in range(6)]
                           for e in (0.0, 1.0) for k in (0, 1, 2)])
    np.testing.assert_allclose(conditions @ hermite_coefficient_matrix(), np.eye(6), atol=1e-12)
    # ... and the basis functions meet those conditions: identity at the ends.
    at_ends = np.stack([hermite_basis(np.array([0.0, 1.0]), k) for k in (0, 1, 2)], axis=1)
    np.testing.assert_allclose(at_ends.reshape(6, 6), np.eye(6), atol=1e-12)
    # The end-value basis function is the smoothstep.
    s = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(hermite_basis(s)[:, 3], smoothstep(s), atol=1e-14)


def test_segments_agree_with_scipy_and_their_derivatives_with_finite_differences():
    rng = np.random.default_rng(3)
    h = np.array([0.7, 2.0])
    p0, v0, a0, p1, v1, a1 = rng.normal(size=(6, 2, 1))
    c = quintic_hermite_coefficients(h, p0, v0, a0, p1, v1, a1)
    for k in range(2):
        ref = BPoly.from_derivatives([0.0, h[k]], [[p0[k, 0], v0[k, 0], a0[k, 0]],
                                                   [p1[k, 0], v1[k, 0], a1[k, 0]]])
        t = np.linspace(0.0, h[k], 9)
        ours = np.polynomial.polynomial.polyval(t / h[k], c[k, :, 0])
        np.testing.assert_allclose(ours, ref(t), atol=1e-12)
    s, eps = np.linspace(0.1, 0.9, 5), 1e-5
    for k in range(1, 4):
        fd = (hermite_basis(s + eps, k - 1) - hermite_basis(s - eps, k - 1)) / (2 * eps)
        np.testing.assert_allclose(hermite_basis(s, k), fd, atol=1e-5)
