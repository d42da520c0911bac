"""The simulated drones and the two plug-in interfaces of the closed loop.

The whole team is one state array (``(N, 3)`` positions, velocities, accelerations), so every
step is a handful of vectorised NumPy operations whatever the number of drones. Anything with
``reset(state)``, ``step(command, dt, disturbance=None)`` and a ``state`` property is a
:class:`DroneModel`; anything with ``reset()`` and ``command(t, state, reference)`` is a
:class:`Controller` (optionally with ``horizon_s``, the preview it needs, and ``period_s``, how
often it runs). Units: SI throughout, positions in the global frame G (ENU, z up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import Team
from planner.validation import number as _number

__all__ = ["DroneState", "ReferenceWindow", "DroneModel", "Controller", "DoubleIntegrator",
           "saturate_xy", "clamp"]


def saturate_xy(vec: np.ndarray, limit: float) -> np.ndarray:
    """Scale the horizontal part of rows of ``vec`` (shape ``(N, 3)``) to norm <= ``limit``.

    Returns ``vec`` itself when nothing exceeds (the common case in the loop), else a copy.
    """
    n2 = vec[:, 0] * vec[:, 0] + vec[:, 1] * vec[:, 1]
    if n2.max() <= limit * limit:
        return vec
    scale = np.minimum(1.0, limit / np.sqrt(np.maximum(n2, 1e-300)))
    out = vec.copy()
    out[:, 0] *= scale
    out[:, 1] *= scale
    return out


def clamp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``x`` limited to ``[lo, hi]`` elementwise."""
    # np.clip's dispatch costs several microseconds on these tiny arrays
    return np.minimum(np.maximum(x, lo), hi)



@dataclass(frozen=True, eq=False)
class DroneState:
    """State of the whole team at one instant.

    Attributes
    ----------
    positions, velocities, accelerations
        Shape ``(N, 3)`` each; m, m/s, m/s^2 in G. ``accelerations`` is the acceleration the
        airframe actually has (actuator output plus disturbance).
    """

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray

    @property
    def n_agents(self) -> int:
        """Number of drones N."""
        return int(self.positions.shape[0])


@dataclass(frozen=True, eq=False)
class ReferenceWindow:
    """The reference from now over a preview window, sampled at the simulation step.

    Attributes
    ----------
    t
        Times, s, shape ``(H,)``; ``t[0]`` is now.
    positions, velocities, accelerations
        Desired motion of every drone at ``t``, shape ``(H, N, 3)`` each; m, m/s, m/s^2.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray


@runtime_checkable
class DroneModel(Protocol):
    """A simulated team: ``reset(state)``, ``step(command, dt, disturbance=None)``, ``state``."""

    def reset(self, state: DroneState) -> None:
        """Start from ``state``."""

    def step(self, command: np.ndarray, dt: float,
             disturbance: np.ndarray | None = None) -> DroneState:
        """Advance by ``dt`` s under the acceleration ``command`` (``(N, 3)``, m/s^2) and an
        external disturbance acceleration (``(N, 3)``, m/s^2); return the new state."""

    @property
    def state(self) -> DroneState:
        """The current state."""


@runtime_checkable
class Controller(Protocol):
    """A team controller: ``reset()`` and ``command(t, state, reference) -> (N, 3)``.

    Optional attributes read by :func:`track`: ``name`` (str), ``horizon_s`` (preview length
    the controller needs, s; default 0) and ``period_s`` (time between calls, s; default every
    simulation step; the command is held in between).
    """

    def reset(self) -> None:
        """Forget all internal state (integrators, warm starts)."""

    def command(self, t: float, state: DroneState, reference: ReferenceWindow) -> np.ndarray:
        """Acceleration command of every drone, shape ``(N, 3)``, m/s^2, from the measured
        ``state`` at time ``t`` (s) and the ``reference`` window starting at ``t``."""



class DoubleIntegrator:
    """Every drone a 3-D double integrator with limits and an optional first-order lag.

    ``p' = v``, ``v' = a + w``, ``a' = (sat(u) - a) / lag_s`` (``a = sat(u)`` when
    ``lag_s = 0``), with ``u`` the commanded and ``w`` a disturbance acceleration. The
    command is saturated to ``a_max`` in horizontal norm and ``a_max_z`` vertically (the
    airframe's authority); the velocity is clipped to ``v_max`` horizontally and ``v_max_z``
    vertically (the flight stack's hard limit). The lag and the integration over a step are
    exact for a command held over the step.

    Parameters
    ----------
    v_max, v_max_z
        Horizontal and vertical speed limits, m/s; ``None`` for none.
    a_max, a_max_z
        Horizontal and vertical acceleration limits, m/s^2; ``None`` for none.
    lag_s
        Time constant of the first-order lag between command and acceleration, s (>= 0).
    """

    def __init__(self, *, v_max: float | None = None, a_max: float | None = None,
                 v_max_z: float | None = None, a_max_z: float | None = None,
                 lag_s: float = 0.0) -> None:
        self.v_max = _number("model.v_max", v_max, positive=True, optional=True)
        self.a_max = _number("model.a_max", a_max, positive=True, optional=True)
        self.v_max_z = _number("model.v_max_z", v_max_z, positive=True, optional=True)
        self.a_max_z = _number("model.a_max_z", a_max_z, positive=True, optional=True)
        self.lag_s = _number("model.lag_s", lag_s, nonnegative=True)
        self._state: DroneState | None = None
        self._actuator: np.ndarray | None = None

    @classmethod
    def for_team(cls, team: Team, *, lag_s: float = 0.0, margin: float = 1.0) -> DoubleIntegrator:
        """The team's limits (``v_max``, ``a_max``, also used vertically) times ``margin``."""
        m = _number("model.margin", margin, positive=True)
        return cls(v_max=team.v_max * m, a_max=team.a_max * m, v_max_z=team.v_max * m,
                   a_max_z=team.a_max * m, lag_s=lag_s)

    def reset(self, state: DroneState) -> None:
        p = np.array(state.positions, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ConfigError(f"expected positions of shape (N, 3), got {p.shape}",
                              field="model.state")
        v = np.array(state.velocities, dtype=float).reshape(p.shape)
        a = np.array(state.accelerations, dtype=float).reshape(p.shape)
        self._actuator = a.copy()
        self._state = DroneState(p, v, a)

    @property
    def state(self) -> DroneState:
        if self._state is None:
            raise ConfigError("the model has not been reset with a start state",
                              field="model.state")
        return self._state

    def _limit_command(self, u: np.ndarray) -> np.ndarray:
        if self.a_max is not None:
            u = saturate_xy(u, self.a_max)
        if self.a_max_z is not None:
            u = u.copy()
            u[:, 2] = clamp(u[:, 2], -self.a_max_z, self.a_max_z)
        return u

    def step(self, command: np.ndarray, dt: float,
             disturbance: np.ndarray | None = None) -> DroneState:
        s = self.state
        u = self._limit_command(np.asarray(command, dtype=float).reshape(s.positions.shape))
        a0 = self._actuator
        if self.lag_s > 0.0:
            e = math.exp(-dt / self.lag_s)
            tau = self.lag_s
            a1 = u + (a0 - u) * e
            # exact integrals of a(s) = u + (a0 - u) exp(-s / tau) over the step
            int_a = u * dt + (a0 - u) * tau * (1.0 - e)
            int2_a = 0.5 * u * dt * dt + (a0 - u) * tau * (dt - tau * (1.0 - e))
        else:
            a1 = u
            int_a = u * dt
            int2_a = 0.5 * u * dt * dt
        v0 = s.velocities
        p1 = s.positions + v0 * dt + int2_a
        v1 = v0 + int_a
        total = a1
        if disturbance is not None:
            w = np.asarray(disturbance, dtype=float).reshape(s.positions.shape)
            p1 = p1 + 0.5 * w * dt * dt
            v1 = v1 + w * dt
            total = a1 + w
        if self.v_max is not None:
            v1 = saturate_xy(v1, self.v_max)
        if self.v_max_z is not None:
            v1[:, 2] = clamp(v1[:, 2], -self.v_max_z, self.v_max_z)
        self._actuator = a1
        self._state = DroneState(p1, v1, total)
        return self._state
