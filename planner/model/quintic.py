"""The quintic polynomials every smooth blend in the planner is made of.

Two ideas, each defined once here:

* the paper's blend ``beta(x) = 6 x^5 - 15 x^4 + 10 x^3`` (the *smoothstep*), which goes from
  0 to 1 on ``x in [0, 1]`` with zero first and second derivatives at both ends. The phase
  schedule, the dog's speed ramps, the NLP's initial guess, the deviated dog and the MPC's
  dog model all use it.
* the quintic Hermite segment: on ``s in [0, 1]`` the unique quintic with given value, first
  and second derivative at both ends. The C2 plans (:mod:`planner.model.smoothing`), the NLP
  transcription and the export resampler are built of it. The smoothstep is its basis function
  for the end value.

Everything here is dimensionless in ``x`` / ``s``; the callers scale by the segment length.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "smoothstep",
    "smoothstep_derivatives",
    "smoothstep_integral",
    "hermite_coefficient_matrix",
    "hermite_basis",
    "quintic_hermite_coefficients",
]


def smoothstep(x: np.ndarray | float) -> np.ndarray:
    """``beta(x) = 6 x^5 - 15 x^4 + 10 x^3`` with ``x`` clipped to ``[0, 1]``.

    Parameters
    ----------
    x
        Any shape, dimensionless.

    Returns
    -------
    The shape of ``x``: 0 for ``x <= 0``, 1 for ``x >= 1``.
    """
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def smoothstep_derivatives(x: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``beta`` and its first two derivatives with respect to ``x``.

    Outside ``(0, 1)`` ``beta`` is held at 0 or 1 and both derivatives are 0.

    Returns
    -------
    beta, dbeta/dx, d2beta/dx2
        Each the shape of ``x``.
    """
    x = np.asarray(x, dtype=float)
    inside = (x > 0.0) & (x < 1.0)
    c = np.clip(x, 0.0, 1.0)
    dbeta = np.where(inside, 30.0 * c * c * (c - 1.0) ** 2, 0.0)
    ddbeta = np.where(inside, 60.0 * c * (c - 1.0) * (2.0 * c - 1.0), 0.0)
    return smoothstep(x), dbeta, ddbeta


def smoothstep_integral(x: np.ndarray | float) -> np.ndarray:
    """``integral_0^x beta(u) du = x^6 - 3 x^5 + 2.5 x^4``, with ``x`` clipped to ``[0, 1]``.

    The distance walked during a speed ramp ``v(t) = v_max beta(t / T)`` is
    ``v_max T smoothstep_integral(t / T)``.
    """
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return x**4 * (x * (x - 3.0) + 2.5)


def hermite_coefficient_matrix() -> np.ndarray:
    """The map from end conditions to the quintic's coefficients on ``s in [0, 1]``.

    Returns
    -------
    Shape ``(6, 6)``: ``c = M @ (p0, h v0, h^2 a0, p1, h v1, h^2 a1)`` gives the ascending
    coefficients ``c_0 .. c_5`` of ``x(s) = sum_i c_i s^i`` for a segment of duration ``h``
    (``v``, ``a``: first and second time derivatives). Column ``j`` is the ``j``-th Hermite
    basis function; column 3 is the smoothstep. A fresh array on every call.
    """
    return np.array([
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.5, 0.0, 0.0, 0.0],
        [-10.0, -6.0, -1.5, 10.0, -4.0, 0.5],
        [15.0, 8.0, 1.5, -15.0, 7.0, -1.0],
        [-6.0, -3.0, -0.5, 6.0, -3.0, 0.5],
    ])


def hermite_basis(s: np.ndarray | float, derivative: int = 0) -> np.ndarray:
    """The six quintic Hermite basis functions (or a derivative in ``s``) at ``s``.

    Parameters
    ----------
    s
        Shape ``(n,)`` (a scalar is taken as ``(1,)``), dimensionless, normally in ``[0, 1]``.
    derivative
        0 to 5: which derivative with respect to ``s``.

    Returns
    -------
    Shape ``(n, 6)``: applied to ``(p0, h v0, h^2 a0, p1, h v1, h^2 a1)`` it gives the
    ``derivative``-th derivative in ``s`` (divide by ``h**derivative`` for the time derivative).
    """
    s = np.atleast_1d(np.asarray(s, dtype=float))
    k = int(derivative)
    powers = np.arange(6)
    # d^k/ds^k s^i = i! / (i - k)! s^(i - k) for i >= k, else 0.
    falling = np.array([np.prod(np.arange(i - k + 1, i + 1)) if i >= k else 0.0
                        for i in powers])
    monomials = np.where(powers >= k, s[:, None] ** np.maximum(powers - k, 0), 0.0)
    return (monomials * falling) @ hermite_coefficient_matrix()


def quintic_hermite_coefficients(h: np.ndarray, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray,
                                 p1: np.ndarray, v1: np.ndarray, a1: np.ndarray) -> np.ndarray:
    """Coefficients of the quintics that match value, rate and acceleration at both ends.

    The segment is parametrised by ``s = (t - t_start) / h`` in ``[0, 1]`` and
    ``x(s) = sum_i c_i s^i``.

    Parameters
    ----------
    h
        Segment durations, s, shape ``(S,)``.
    p0, v0, a0, p1, v1, a1
        Value, rate and acceleration at the start and at the end, shape ``(S, n)`` each
        (units of the variable, per s, per s^2).

    Returns
    -------
    Shape ``(S, 6, n)``: ``c_0 .. c_5`` (units of the variable).
    """
    h = np.asarray(h, float)[:, None]
    ends = np.stack([p0, h * v0, h * h * a0, p1, h * v1, h * h * a1], axis=1)  # (S, 6, n)
    return np.einsum("ij,sjn->sin", hermite_coefficient_matrix(), ends)
