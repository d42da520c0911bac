"""Smooth seeded random signals, the common ingredient of turbulence and the dog's deviation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Sinusoids", "smooth_noise"]


def smooth_noise(rng: np.random.Generator, t: np.ndarray, period_s: float, n_waves: int = 4,
                  shape: tuple[int, ...] = ()) -> np.ndarray:
    """A smooth zero-mean random signal of unit standard deviation, shape ``(T,) + shape``.

    A sum of ``n_waves`` sinusoids with periods drawn around ``period_s`` and random phases
    (:meth:`Sinusoids.noise`, evaluated at ``t``).
    """
    return Sinusoids.noise(rng, period_s, n_waves, shape)(t)


@dataclass(frozen=True, eq=False)
class Sinusoids:
    """``f(x) = sum_k a_k sin(2 pi x / P_k + phi_k)``, evaluated with its derivatives.

    Attributes
    ----------
    amplitudes
        ``a_k``, in the signal's unit, shape ``(K,) + shape``.
    periods
        ``P_k``, in the unit of ``x``, > 0, shape ``(K,) + shape``.
    phases
        ``phi_k``, rad, shape ``(K,) + shape``.
    """

    amplitudes: np.ndarray
    periods: np.ndarray
    phases: np.ndarray

    @classmethod
    def noise(cls, rng: np.random.Generator, period_s: float, n_waves: int = 4,
              shape: tuple[int, ...] = (), std: float = 1.0) -> Sinusoids:
        """Seeded smooth zero-mean noise of standard deviation ``std``: ``n_waves`` waves of
        periods drawn uniformly in ``[0.5, 1.5] period_s`` with uniform random phases."""
        periods = period_s * rng.uniform(0.5, 1.5, size=(n_waves,) + shape)
        phases = rng.uniform(0.0, 2.0 * math.pi, size=(n_waves,) + shape)
        # each unit sinusoid has variance 1/2
        return cls(np.full(periods.shape, std * math.sqrt(2.0 / n_waves)), periods, phases)

    @property
    def peak(self) -> np.ndarray:
        """``sum_k |a_k|``, a bound of ``|f|``, shape ``shape``."""
        return np.sum(np.abs(self.amplitudes), axis=0)

    def __call__(self, x: np.ndarray, order: int = 0) -> np.ndarray:
        """The ``order``-th derivative of ``f`` at ``x`` (``-1``: the antiderivative that is a
        sum of sinusoids), shape ``(X,) + shape``."""
        x = np.asarray(x, float)
        lead = (-1,) + (1,) * self.periods.ndim
        arg = 2.0 * math.pi * x.reshape(lead) / self.periods[None] + self.phases[None]
        if order:
            # d/dx sin(w x + phi) = w sin(w x + phi + pi / 2)
            arg = arg + order * 0.5 * math.pi
        gain = self.amplitudes * (2.0 * math.pi / self.periods) ** order
        return np.sum(gain[None] * np.sin(arg), axis=1)
