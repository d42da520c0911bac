"""Seeded disturbances of a simulated flight: wind, gusts, turbulence, noise, delay, the dog.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.errors import ConfigError
from planner.simulate.dog import DogDeviation, WaveDeviation
from planner.simulate.noise import smooth_noise
from planner.validation import number as _number

__all__ = ["Disturbances"]


@dataclass(frozen=True)
class Disturbances:
    """Seeded disturbances of a simulated flight.

    Wind acts as an acceleration on every airframe: a constant part, gusts (shared by the
    team, as wind is correlated over a few metres) arriving at random with a ``1 - cos``
    profile in a random horizontal direction, and per-drone turbulence. The controllers see
    positions and velocities with motion-capture-like Gaussian noise, and their commands act
    ``delay_steps`` simulation steps late.
    """

    wind_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant disturbance acceleration, m/s^2, in G."""
    gust_mps2: float = 0.0
    """Peak acceleration of one gust, m/s^2."""
    gust_rate_hz: float = 0.1
    """Mean number of gusts per second (Poisson arrivals), 1/s."""
    gust_duration_s: float = 2.0
    """Duration of one gust, s."""
    turbulence_mps2: float = 0.0
    """Standard deviation of each drone's turbulence acceleration per axis, m/s^2."""
    turbulence_period_s: float = 1.5
    """Typical period of the turbulence, s."""
    position_noise_m: float = 0.0
    """Standard deviation of the measured position per axis, m (Vicon: about 0.0005)."""
    velocity_noise_mps: float = 0.0
    """Standard deviation of the measured velocity per axis, m/s."""
    delay_steps: int = 0
    """Commands act this many simulation steps after they are computed."""
    dog: DogDeviation | WaveDeviation | None = None
    """The dog's own deviation from its route (seeded noise or a wave), or ``None`` (walked as
    planned)."""
    seed: int | None = None
    """Seed of all random draws; ``None``: the ``seed`` given to :func:`track`."""

    def __post_init__(self) -> None:
        w = self.wind_mps2
        try:
            w = tuple(float(x) for x in w)
        except (TypeError, ValueError):
            raise ConfigError(f"expected [ax, ay, az], got {self.wind_mps2!r}",
                              field="disturbances.wind_mps2") from None
        if len(w) != 3 or not all(math.isfinite(x) for x in w):
            raise ConfigError(f"expected 3 finite numbers, got {self.wind_mps2!r}",
                              field="disturbances.wind_mps2")
        object.__setattr__(self, "wind_mps2", w)
        for name in ("gust_mps2", "gust_rate_hz", "turbulence_mps2", "position_noise_m",
                     "velocity_noise_mps"):
            object.__setattr__(self, name, _number(f"disturbances.{name}", getattr(self, name),
                                                   nonnegative=True))
        for name in ("gust_duration_s", "turbulence_period_s"):
            object.__setattr__(self, name, _number(f"disturbances.{name}", getattr(self, name),
                                                   positive=True))
        if isinstance(self.delay_steps, bool) or not isinstance(self.delay_steps,
                                                                (int, np.integer)) \
                or self.delay_steps < 0:
            raise ConfigError(f"must be an integer >= 0, got {self.delay_steps!r}",
                              field="disturbances.delay_steps")
        if self.dog is not None and not isinstance(self.dog, (DogDeviation, WaveDeviation)):
            raise ConfigError(f"expected a DogDeviation, a WaveDeviation or None, got "
                              f"{type(self.dog).__name__}", field="disturbances.dog")
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or not isinstance(self.seed, (int, np.integer))):
            raise ConfigError(f"expected an integer or None, got {self.seed!r}",
                              field="disturbances.seed")

    @classmethod
    def lab(cls, seed: int | None = None) -> Disturbances:
        """A plausible indoor flight: Vicon-like noise, 20 ms latency, light gusts."""
        return cls(gust_mps2=0.5, gust_rate_hz=0.1, turbulence_mps2=0.1,
                   position_noise_m=0.0005, velocity_noise_mps=0.01, delay_steps=2, seed=seed)

    def wind(self, rng: np.random.Generator, t: np.ndarray, n: int) -> np.ndarray:
        """Disturbance acceleration of every drone at ``t``, shape ``(T, N, 3)``, m/s^2."""
        out = np.broadcast_to(np.asarray(self.wind_mps2), (t.size, n, 3)).copy()
        if self.gust_mps2 > 0.0 and self.gust_rate_hz > 0.0 and t.size > 1:
            span = float(t[-1] - t[0])
            count = rng.poisson(self.gust_rate_hz * span)
            starts = t[0] + rng.uniform(0.0, span, size=count)
            dirs = rng.uniform(0.0, 2.0 * math.pi, size=count)
            amps = self.gust_mps2 * rng.uniform(0.5, 1.0, size=count)
            for t0, th, amp in zip(starts, dirs, amps, strict=True):
                x = (t - t0) / self.gust_duration_s
                inside = (x >= 0.0) & (x <= 1.0)
                prof = np.where(inside, 0.5 * (1.0 - np.cos(2.0 * math.pi * x)), 0.0) * amp
                out[:, :, 0] += prof[:, None] * math.cos(th)
                out[:, :, 1] += prof[:, None] * math.sin(th)
        if self.turbulence_mps2 > 0.0:
            out += self.turbulence_mps2 * smooth_noise(rng, t, self.turbulence_period_s,
                                                        shape=(n, 3))
        return out
