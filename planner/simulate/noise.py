"""Smooth seeded random signals, the common ingredient of turbulence and the dog's deviation.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["smooth_noise"]


def smooth_noise(rng: np.random.Generator, t: np.ndarray, period_s: float, n_waves: int = 4,
                  shape: tuple[int, ...] = ()) -> np.ndarray:
    """A smooth zero-mean random signal of unit standard deviation, shape ``(T,) + shape``.

    A sum of ``n_waves`` sinusoids with periods drawn around ``period_s`` and random phases.
    """
    periods = period_s * rng.uniform(0.5, 1.5, size=(n_waves,) + shape)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=(n_waves,) + shape)
    arg = 2.0 * math.pi * t.reshape((-1, 1) + (1,) * len(shape)) / periods[None] + phases[None]
    # each unit sinusoid has variance 1/2
    return np.sum(np.sin(arg), axis=1) * math.sqrt(2.0 / n_waves)
