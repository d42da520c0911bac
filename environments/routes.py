"""Routes of the dog: ``d(t)``, ``theta0(t)`` and their derivatives.

Every route implements :class:`DogTrajectory`: ``sample(t)`` returns a :class:`DogState` and
``duration`` is the time the dog needs for the whole route.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from planner.errors import ConfigError

__all__ = ["DogState", "DogTrajectory", "StraightRoute"]


@dataclass(frozen=True)
class DogState:
    """The dog's state at times ``t`` in the global frame G.

    Attributes
    ----------
    t
        Times, s, shape ``(T,)``.
    position, velocity, acceleration
        ``d, d', d''``, shape ``(T, 2)``; m, m/s, m/s^2.
    heading, heading_rate, heading_accel
        ``theta0, theta0', theta0''``, shape ``(T,)``; rad, rad/s, rad/s^2 (heading is
        continuous, not wrapped).
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    heading: np.ndarray
    heading_rate: np.ndarray
    heading_accel: np.ndarray


@runtime_checkable
class DogTrajectory(Protocol):
    """What every route offers."""

    @property
    def duration(self) -> float:
        """Time the dog needs for the route, s."""

    def sample(self, t: np.ndarray) -> DogState:
        """The state at times ``t`` (shape ``(T,)``, s); held at the end after ``duration``."""


@dataclass(frozen=True)
class StraightRoute:
    """The dog walks a straight line at constant speed (the paper's mixed run).

    Attributes
    ----------
    start
        ``(x, y)`` at ``t = 0``, m.
    heading
        Direction of travel, rad.
    speed
        m/s, > 0.
    length
        Length walked, m, > 0.
    t_start
        The dog stands at ``start`` until this time, s (then walks without a speed ramp).
    """

    start: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    speed: float = 0.3
    length: float = 10.5
    t_start: float = 0.0

    def __post_init__(self) -> None:
        for name in ("heading", "speed", "length", "t_start"):
            v = getattr(self, name)
            if not math.isfinite(float(v)):
                raise ConfigError(f"expected a finite number, got {v!r}", field=f"route.{name}")
        if self.speed <= 0.0:
            raise ConfigError(f"must be > 0 m/s, got {self.speed!r}", field="route.speed")
        if self.length <= 0.0:
            raise ConfigError(f"must be > 0 m, got {self.length!r}", field="route.length")
        object.__setattr__(self, "start", (float(self.start[0]), float(self.start[1])))

    @property
    def duration(self) -> float:
        return self.t_start + self.length / self.speed

    def sample(self, t: np.ndarray) -> DogState:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        walked = np.clip((t - self.t_start) * self.speed, 0.0, self.length)
        moving = (t > self.t_start) & (t < self.duration)
        u = np.array([math.cos(self.heading), math.sin(self.heading)])
        pos = np.asarray(self.start)[None, :] + walked[:, None] * u[None, :]
        vel = np.where(moving[:, None], self.speed * u[None, :], 0.0)
        zeros = np.zeros(t.size)
        return DogState(t=t, position=pos, velocity=vel, acceleration=np.zeros_like(pos),
                        heading=np.full(t.size, self.heading), heading_rate=zeros,
                        heading_accel=zeros.copy())
