"""The dog that does not walk its planned route: one model of its deviation, two uses.

The dog walks its nominal route with its own progress (faster or slower than planned) and a
smooth sideways offset ``e`` along the route's left normal ``n``: it is at ``r(sigma) + e n
(sigma)``, the offset ramping in smoothly (:func:`ramp_in`) so it starts where planned.

* :class:`DeviatedRoute`: the offset a wave ``e = lateral_m ramp sin(2 pi sigma / period_s +
  phase)``, the progress ``sigma = speed_factor t``; a route with ``sample(t)`` and
  ``duration``, against which the receding-horizon planner is flown in closed loop
  (:func:`planner.optimise.mpc.closed_loop_trials`), seeded by :meth:`DeviatedRoute.random`.
* :class:`DogDeviation` with :func:`deviate_dog`: the offset and the speed error seeded
  smooth noise (:func:`smooth_noise`), for the simulated flight's disturbances
  (``planner.simulate.disturbances.Disturbances.dog``); the drones follow the dog as measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from environments.routes import DogState
from planner.errors import ConfigError
from planner.model.quintic import smoothstep
from planner.simulate.noise import smooth_noise
from planner.validation import number as _number

__all__ = ["DeviatedRoute", "DogDeviation", "deviate_dog", "ramp_in", "sideways"]


def ramp_in(t: np.ndarray, ramp_s: float) -> np.ndarray:
    """0 at ``t <= 0``, 1 from ``t >= ramp_s`` on, the quintic smoothstep between (C2).

    ``ramp_s <= 0`` is no ramp (ones).
    """
    t = np.asarray(t, float)
    if ramp_s <= 0.0:
        return np.ones_like(t)
    return smoothstep(t / ramp_s)


def sideways(planned: Any, offset: np.ndarray) -> np.ndarray:
    """``offset`` (m, shape ``(T,)``) along the left normal of the planned heading, shape
    ``(T, 2)``: the dog's displacement from where it was planned to be."""
    normal = np.stack([-np.sin(planned.heading), np.cos(planned.heading)], -1)
    return np.asarray(offset, float)[:, None] * normal


@dataclass(frozen=True)
class DogDeviation:
    """The dog walks its route with its own, seeded deviation from the plan.

    The deviation ramps in smoothly over ``ramp_s`` (the dog starts where planned). The drones
    follow the dog as it is measured (``p_i = d + R(theta0) s_i``), so their reference moves
    with it.
    """

    lateral_std_m: float = 0.10
    """Standard deviation of the sideways offset from the route, m."""
    speed_std: float = 0.05
    """Standard deviation of the relative speed error (0.05 = 5 %), dimensionless."""
    speed_bias: float = 0.0
    """Constant relative speed error (0.1: 10 % faster than planned), dimensionless, > -1."""
    period_s: float = 6.0
    """Typical period of the deviation, s."""
    ramp_s: float = 2.0
    """Duration of the smooth ramp-in, s."""
    seed: int | None = None
    """Seed of the deviation; ``None``: derived from the ``track`` seed."""

    def __post_init__(self) -> None:
        for name in ("lateral_std_m", "speed_std", "ramp_s"):
            object.__setattr__(self, name, _number(f"dog_deviation.{name}", getattr(self, name),
                                                   nonnegative=True))
        object.__setattr__(self, "period_s", _number("dog_deviation.period_s", self.period_s,
                                                     positive=True))
        bias = _number("dog_deviation.speed_bias", self.speed_bias)
        if bias <= -1.0:
            raise ConfigError(f"must be > -1, got {bias!r}", field="dog_deviation.speed_bias")
        object.__setattr__(self, "speed_bias", bias)
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or not isinstance(self.seed, (int, np.integer))):
            raise ConfigError(f"expected an integer or None, got {self.seed!r}",
                              field="dog_deviation.seed")


def deviate_dog(planned_at: Any, t: np.ndarray, deviation: DogDeviation,
                rng: np.random.Generator) -> Any:
    """The dog's state as flown, with a lateral and a speed deviation from the plan.

    Parameters
    ----------
    planned_at
        Callable ``times (T,) -> DogState`` of the planned route.
    t
        Evenly spaced times, s, shape ``(T,)``.

    Returns
    -------
    An :class:`environments.routes.DogState` at ``t``; velocity and acceleration by finite
    differences of the deviated path (second-order accurate), heading the planned heading at
    the dog's own progress.
    """
    ramp = ramp_in(t, deviation.ramp_s)
    speed_err = deviation.speed_bias + deviation.speed_std * smooth_noise(rng, t,
                                                                           deviation.period_s)
    rate = 1.0 + ramp * speed_err
    rate = np.maximum(rate, 0.05)
    # progress along the planned timeline: tau' = 1 + speed error
    tau = np.concatenate([[t[0]], t[0] + np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    planned = planned_at(tau)
    lateral = deviation.lateral_std_m * ramp * smooth_noise(rng, t, deviation.period_s)
    pos = planned.position + sideways(planned, lateral)
    if t.size > 2:
        vel = np.gradient(pos, t, axis=0, edge_order=2)
        acc = np.gradient(vel, t, axis=0, edge_order=2)
    else:
        vel = planned.velocity.copy()
        acc = planned.acceleration.copy()
    return DogState(t=t, position=pos, velocity=vel, acceleration=acc, heading=planned.heading,
                    heading_rate=planned.heading_rate * rate,
                    heading_accel=planned.heading_accel * rate * rate)


@dataclass(frozen=True)
class DeviatedRoute:
    """The nominal route walked at a different speed with a smooth lateral offset.

    The dog is at ``r(sigma) + e(sigma) n(sigma)`` at time ``t`` with ``sigma = speed_factor
    t`` (the nominal route's own time), ``n`` the left normal of the route and ``e(sigma) =
    lateral_m * ramp(sigma) * sin(2 pi sigma / period_s + phase)``, ``ramp`` rising smoothly
    from 0 over the first ``ramp_s`` seconds and falling back to 0 over the last ones (the dog
    starts and stops on its route). The nominal part is analytic; derivatives of the offset are
    taken by central differences (this is the simulated "true" dog).

    Attributes
    ----------
    nominal
        The planned route.
    lateral_m
        Amplitude of the lateral offset, m, ``|lateral_m| <= 1``.
    speed_factor
        Actual speed over planned speed, in [0.5, 1.5].
    period_s
        Period of the lateral wave in the route's time, s, > 0.
    phase
        Phase of the wave, rad.
    ramp_s
        Time over which the offset grows from zero, s, > 0.
    """

    nominal: Any
    lateral_m: float = 0.0
    speed_factor: float = 1.0
    period_s: float = 30.0
    phase: float = 0.0
    ramp_s: float = 3.0

    def __post_init__(self) -> None:
        if abs(float(self.lateral_m)) > 1.0:
            raise ConfigError(f"must be at most 1 m, got {self.lateral_m!r}",
                              field="deviation.lateral_m")
        if not 0.5 <= float(self.speed_factor) <= 1.5:
            raise ConfigError(f"must be in [0.5, 1.5], got {self.speed_factor!r}",
                              field="deviation.speed_factor")
        for name in ("period_s", "ramp_s"):
            _number(f"deviation.{name}", getattr(self, name), positive=True)

    @classmethod
    def random(cls, nominal: Any, seed: int, *, lateral_max: float = 0.3,
               speed_off: float = 0.3) -> DeviatedRoute:
        """A seeded deviation: amplitude up to ``lateral_max`` (m), speed off by up to
        ``speed_off`` (fraction), random period (12-40 s) and phase."""
        rng = np.random.default_rng(seed)
        return cls(nominal=nominal, lateral_m=float(rng.uniform(-lateral_max, lateral_max)),
                   speed_factor=float(1.0 + rng.uniform(-speed_off, speed_off)),
                   period_s=float(rng.uniform(12.0, 40.0)),
                   phase=float(rng.uniform(0.0, 2.0 * math.pi)))

    @property
    def duration(self) -> float:
        return float(self.nominal.duration) / float(self.speed_factor)

    def _offset(self, sigma: np.ndarray) -> np.ndarray:
        T = float(self.nominal.duration)
        ramp = ramp_in(np.minimum(sigma, T - sigma), self.ramp_s)
        return self.lateral_m * ramp * np.sin(2.0 * math.pi * sigma / self.period_s + self.phase)

    def _offset_xy(self, sigma: np.ndarray) -> np.ndarray:
        return sideways(self.nominal.sample(sigma), self._offset(sigma))

    def sample(self, t: Any) -> DogState:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        f = float(self.speed_factor)
        T = float(self.nominal.duration)
        sigma = np.clip(f * t, 0.0, T)
        nom = self.nominal.sample(sigma)
        moving = (f * t > 0.0) & (f * t < T)
        # the nominal part is analytic (a route may start and stop without a ramp); only the
        # smooth lateral offset is differentiated numerically, in the route's own time
        eps = 1e-3
        off = self._offset_xy(sigma)
        d_off = (self._offset_xy(sigma + eps) - self._offset_xy(sigma - eps)) / (2 * eps)
        dd_off = (self._offset_xy(sigma + eps) - 2 * off + self._offset_xy(sigma - eps)) / eps**2
        m = moving[:, None]
        return DogState(t=t, position=nom.position + off,
                        velocity=f * nom.velocity + np.where(m, f * d_off, 0.0),
                        acceleration=f * f * nom.acceleration + np.where(m, f * f * dd_off, 0.0),
                        heading=nom.heading, heading_rate=f * nom.heading_rate,
                        heading_accel=f * f * nom.heading_accel)
