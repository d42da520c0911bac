"""The dog's own deviation from its planned route during a simulated flight.

(Only :class:`DogDeviation` and :func:`deviate_dog` are left here: the closed loop is
:mod:`planner.simulate.closed_loop`, the drones :mod:`planner.simulate.drones`, the controllers
:mod:`planner.simulate.px4` and :mod:`planner.simulate.osqp_tracker`, the disturbances
:mod:`planner.simulate.disturbances`.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.model.quintic import smoothstep
from planner.simulate.noise import smooth_noise
from planner.validation import number as _number

__all__ = ["DogDeviation", "deviate_dog"]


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


def _ramp(t: np.ndarray, ramp_s: float) -> np.ndarray:
    if ramp_s <= 0.0:
        return np.ones_like(t)
    return smoothstep(t / ramp_s)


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
    from environments.routes import DogState

    ramp = _ramp(t, deviation.ramp_s)
    speed_err = deviation.speed_bias + deviation.speed_std * smooth_noise(rng, t,
                                                                            deviation.period_s)
    rate = 1.0 + ramp * speed_err
    rate = np.maximum(rate, 0.05)
    # progress along the planned timeline: tau' = 1 + speed error
    tau = np.concatenate([[t[0]], t[0] + np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    planned = planned_at(tau)
    lateral = deviation.lateral_std_m * ramp * smooth_noise(rng, t, deviation.period_s)
    normal = np.stack([-np.sin(planned.heading), np.cos(planned.heading)], -1)
    pos = planned.position + lateral[:, None] * normal
    if t.size > 2:
        vel = np.gradient(pos, t, axis=0, edge_order=2)
        acc = np.gradient(vel, t, axis=0, edge_order=2)
    else:
        vel = planned.velocity.copy()
        acc = planned.acceleration.copy()
    return DogState(t=t, position=pos, velocity=vel, acceleration=acc, heading=planned.heading,
                    heading_rate=planned.heading_rate * rate,
                    heading_accel=planned.heading_accel * rate * rate)
