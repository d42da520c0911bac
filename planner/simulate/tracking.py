"""Fly a desired trajectory in simulation: double-integrator drones under a PX4-style cascade
or an OSQP linear MPC, with seeded disturbances.

The whole team is one state array (``(N, 3)`` positions, velocities, accelerations), so every
step is a handful of vectorised NumPy operations whatever the number of drones.

Plug in your own parts (as in Gymnasium and do-mpc): anything with ``reset(state)``,
``step(command, dt, disturbance=None)`` and a ``state`` property is a :class:`DroneModel`;
anything with ``reset()`` and ``command(t, state, reference)`` is a :class:`Controller`
(optionally with ``horizon_s``, the preview it needs, and ``period_s``, how often it runs).

Units: SI throughout, positions in the global frame G (ENU, z up).

Example::

    from environments.registry import make
    from planner.model.smoothing import desired_trajectory
    from planner.simulate.tracking import Disturbances, track
    from planner.verification.checks import verify

    sc = make("paper-mixed-v0")
    desired = desired_trajectory(sc.team, sc.baseline, sc.route)
    tracked = track(desired, sc.team, "mpc", Disturbances.lab(seed=1))
    report = verify(sc.team, sc.scene, desired, tracked)
"""

from __future__ import annotations

import inspect
import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from planner.errors import ConfigError, SolverError
from planner.model.formation import Team, team_motion
from planner.simulate.dog import DogDeviation, deviate_dog, smooth_noise
from planner.validation import number as _number

__all__ = [
    "DroneState",
    "ReferenceWindow",
    "DroneModel",
    "Controller",
    "DoubleIntegrator",
    "PX4Gains",
    "PX4Cascade",
    "OSQPTracker",
    "DogDeviation",
    "Disturbances",
    "TrackedTrajectory",
    "track",
    "deviate_dog",
    "check_plugins",
]


# ----------------------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------------------
def _saturate_xy(vec: np.ndarray, limit: float) -> np.ndarray:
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


def _clamp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    # np.clip's dispatch costs several microseconds on these tiny arrays
    return np.minimum(np.maximum(x, lo), hi)


# ----------------------------------------------------------------------------------------------
# state, reference, protocols
# ----------------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------------
# the drone model
# ----------------------------------------------------------------------------------------------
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
            u = _saturate_xy(u, self.a_max)
        if self.a_max_z is not None:
            u = u.copy()
            u[:, 2] = _clamp(u[:, 2], -self.a_max_z, self.a_max_z)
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
            v1 = _saturate_xy(v1, self.v_max)
        if self.v_max_z is not None:
            v1[:, 2] = _clamp(v1[:, 2], -self.v_max_z, self.v_max_z)
        self._actuator = a1
        self._state = DroneState(p1, v1, total)
        return self._state


# ----------------------------------------------------------------------------------------------
# PX4-style cascade
# ----------------------------------------------------------------------------------------------
_PX4_NAMES = ("MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC",
              "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC")


@dataclass(frozen=True)
class PX4Gains:
    """Gains of PX4's multicopter position controller, under PX4's parameter names.

    Defaults are PX4's (``mc_pos_control`` gain parameters, PX4 v1.14 and later).
    """

    mpc_xy_p: float = 0.95
    """``MPC_XY_P``: horizontal position error to velocity setpoint, 1/s."""
    mpc_z_p: float = 1.0
    """``MPC_Z_P``: vertical position error to velocity setpoint, 1/s."""
    mpc_xy_vel_p_acc: float = 1.8
    """``MPC_XY_VEL_P_ACC``: horizontal velocity error to acceleration, 1/s."""
    mpc_xy_vel_i_acc: float = 0.4
    """``MPC_XY_VEL_I_ACC``: integral of horizontal velocity error to acceleration, 1/s^2."""
    mpc_xy_vel_d_acc: float = 0.2
    """``MPC_XY_VEL_D_ACC``: horizontal acceleration (velocity derivative) damping, s^0."""
    mpc_z_vel_p_acc: float = 4.0
    """``MPC_Z_VEL_P_ACC``: vertical velocity error to acceleration, 1/s."""
    mpc_z_vel_i_acc: float = 2.0
    """``MPC_Z_VEL_I_ACC``: integral of vertical velocity error to acceleration, 1/s^2."""
    mpc_z_vel_d_acc: float = 0.0
    """``MPC_Z_VEL_D_ACC``: vertical acceleration damping, s^0."""

    def __post_init__(self) -> None:
        for name in ("mpc_xy_p", "mpc_z_p", "mpc_xy_vel_p_acc", "mpc_z_vel_p_acc"):
            object.__setattr__(self, name, _number(f"px4.{name.upper()}", getattr(self, name),
                                                   positive=True))
        for name in ("mpc_xy_vel_i_acc", "mpc_xy_vel_d_acc", "mpc_z_vel_i_acc",
                     "mpc_z_vel_d_acc"):
            object.__setattr__(self, name, _number(f"px4.{name.upper()}", getattr(self, name),
                                                   nonnegative=True))

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> PX4Gains:
        """From a PX4 parameter mapping (``{"MPC_XY_P": 0.95, ...}``); other keys rejected."""
        kwargs = {}
        for key, value in params.items():
            if str(key).upper() not in _PX4_NAMES:
                raise ConfigError(f"unknown PX4 gain '{key}', expected one of "
                                  f"{', '.join(_PX4_NAMES)}", field=f"px4.{key}")
            kwargs[str(key).lower()] = value
        return cls(**kwargs)

    def to_params(self) -> dict[str, float]:
        """As PX4 parameters (upper-case names)."""
        return {n: float(getattr(self, n.lower())) for n in _PX4_NAMES}


def _constrain_xy(primary: np.ndarray, secondary: np.ndarray, limit: float) -> np.ndarray:
    """Horizontal ``primary + secondary`` limited to ``limit``, keeping as much of
    ``primary`` as fits and then as much of ``secondary`` (along its own direction) as is left,
    as PX4 prioritises the position correction over the velocity feed-forward. Rows ``(N, 2)``.
    """
    total = primary + secondary
    over = total[:, 0] * total[:, 0] + total[:, 1] * total[:, 1] > limit * limit
    if not over.any():
        return total
    n_p = np.hypot(primary[:, 0], primary[:, 1])
    out = total.copy()
    only_p = over & (n_p >= limit)
    out[only_p] = primary[only_p] * (limit / n_p[only_p])[:, None]
    mix = over & ~only_p
    if np.any(mix):
        s = secondary[mix]
        ns = np.maximum(np.linalg.norm(s, axis=1), 1e-12)
        u = s / ns[:, None]
        p = primary[mix]
        m = np.sum(u * p, axis=1)
        c = np.sum(p * p, axis=1) - limit * limit
        k = -m + np.sqrt(np.maximum(m * m - c, 0.0))
        out[mix] = p + u * k[:, None]
    return out


class PX4Cascade:
    """A cascade like PX4's multicopter position controller, for the whole team at once.

    Per drone: P on the position error to a velocity setpoint, plus the desired velocity as
    feed-forward, limited to ``v_max`` horizontally (the position correction has priority over
    the feed-forward, as in PX4) and ``v_max_z`` vertically; PID on the velocity error to an
    acceleration, plus the desired acceleration as feed-forward, the D term acting on the
    measured acceleration (PX4 differentiates the measurement, not the error), limited to
    ``a_max`` horizontally and ``a_max_z`` vertically, with tracking anti-windup of the
    horizontal integrator (gain ``2 / MPC_XY_VEL_P_ACC``) and conditional integration
    vertically. Finally the acceleration is shortened where needed so that the velocity one
    period ahead stays within the limits (the integrator and feed-forward could otherwise push
    it past ``v_max``). Not modelled: thrust/tilt mapping, the attitude and rate loops (the
    model's lag stands in for them), PX4's jerk-limited setpoint generator. PX4 itself applies
    ``MPC_ACC_HOR`` in that generator and limits the controller's output by tilt
    (``MPC_TILTMAX_AIR``); here the output is saturated at ``a_max`` directly, which is the
    role DESIGN.md gives ``MPC_ACC_HOR``.

    Parameters
    ----------
    gains
        :class:`PX4Gains` (PX4's defaults when omitted).
    v_max
        ``MPC_XY_VEL_MAX``, m/s.
    a_max
        ``MPC_ACC_HOR``, m/s^2 (the horizontal acceleration limit of the output).
    v_max_z, a_max_z
        Vertical limits, m/s and m/s^2; default ``v_max`` and ``a_max``.
    period_s
        Time between calls, s, or ``None`` for every simulation step.
    """

    name = "px4"
    horizon_s = 0.0

    def __init__(self, gains: PX4Gains | None = None, *, v_max: float = 1.0, a_max: float = 2.0,
                 v_max_z: float | None = None, a_max_z: float | None = None,
                 period_s: float | None = None) -> None:
        self.gains = gains if gains is not None else PX4Gains()
        if not isinstance(self.gains, PX4Gains):
            raise ConfigError(f"expected PX4Gains, got {type(gains).__name__}", field="px4.gains")
        self.v_max = _number("px4.MPC_XY_VEL_MAX", v_max, positive=True)
        self.a_max = _number("px4.MPC_ACC_HOR", a_max, positive=True)
        self.v_max_z = _number("px4.v_max_z", v_max_z if v_max_z is not None else self.v_max,
                               positive=True)
        self.a_max_z = _number("px4.a_max_z", a_max_z if a_max_z is not None else self.a_max,
                               positive=True)
        self.period_s = _number("px4.period_s", period_s, positive=True, optional=True)
        g = self.gains
        self._kp = np.array([g.mpc_xy_p, g.mpc_xy_p, g.mpc_z_p])
        self._kv = np.array([g.mpc_xy_vel_p_acc, g.mpc_xy_vel_p_acc, g.mpc_z_vel_p_acc])
        self._ki = np.array([g.mpc_xy_vel_i_acc, g.mpc_xy_vel_i_acc, g.mpc_z_vel_i_acc])
        self._kd = np.array([g.mpc_xy_vel_d_acc, g.mpc_xy_vel_d_acc, g.mpc_z_vel_d_acc])
        self.reset()

    @classmethod
    def from_params(cls, params: Mapping[str, Any], **kwargs: Any) -> PX4Cascade:
        """From PX4 parameters: the gains plus ``MPC_XY_VEL_MAX`` and ``MPC_ACC_HOR``.

        Example: ``PX4Cascade.from_params({"MPC_XY_P": 1.2, "MPC_XY_VEL_MAX": 1.5})``;
        parameters not given keep their defaults, unknown ones are rejected.
        """
        gains, limits = {}, {}
        for key, value in params.items():
            name = str(key).upper()
            if name == "MPC_XY_VEL_MAX":
                limits["v_max"] = value
            elif name == "MPC_ACC_HOR":
                limits["a_max"] = value
            else:
                gains[key] = value
        return cls(PX4Gains.from_params(gains), **{**limits, **kwargs})

    @classmethod
    def for_team(cls, team: Team, gains: PX4Gains | None = None, **kwargs: Any) -> PX4Cascade:
        """With the team's ``v_max`` (``MPC_XY_VEL_MAX``) and ``a_max`` (``MPC_ACC_HOR``)."""
        return cls(gains, v_max=team.v_max, a_max=team.a_max, **kwargs)

    def reset(self) -> None:
        self._integral: np.ndarray | None = None
        self._t_last: float | None = None

    def command(self, t: float, state: DroneState, reference: ReferenceWindow) -> np.ndarray:
        p, v, a = state.positions, state.velocities, state.accelerations
        p_ref = reference.positions[0]
        v_ff = reference.velocities[0]
        a_ff = reference.accelerations[0]
        if self._integral is None or self._integral.shape != p.shape:
            self._integral = np.zeros_like(p)
        dt = 0.0 if self._t_last is None else max(0.0, float(t) - self._t_last)
        self._t_last = float(t)

        vel_corr = self._kp * (p_ref - p)
        v_sp = np.empty_like(p)
        v_sp[:, :2] = _constrain_xy(vel_corr[:, :2], v_ff[:, :2], self.v_max)
        v_sp[:, 2] = _clamp(vel_corr[:, 2] + v_ff[:, 2], -self.v_max_z, self.v_max_z)

        v_err = v_sp - v
        acc = a_ff + self._kv * v_err + self._integral - self._kd * a
        acc_lim = _saturate_xy(acc, self.a_max).copy()
        acc_lim[:, 2] = _clamp(acc[:, 2], -self.a_max_z, self.a_max_z)

        # tracking anti-windup horizontally: bleed the integrator while the output saturates
        int_err = v_err.copy()
        int_err[:, :2] -= (2.0 / self._kv[0]) * (acc[:, :2] - acc_lim[:, :2])
        # conditional integration vertically: do not integrate further into the saturation
        sat_z = ((acc[:, 2] > self.a_max_z) & (v_err[:, 2] > 0.0)) | (
            (acc[:, 2] < -self.a_max_z) & (v_err[:, 2] < 0.0))
        int_err[sat_z, 2] = 0.0
        self._integral = self._integral + self._ki * int_err * dt

        if dt > 0.0:
            acc_lim = _velocity_guard(acc_lim, v, dt, self.v_max, self.v_max_z)
        return acc_lim


def _velocity_guard(acc: np.ndarray, v: np.ndarray, dt: float, v_max: float,
                    v_max_z: float) -> np.ndarray:
    """Shorten accelerations whose velocity one step ahead would leave the limits.

    Horizontally, below the limit the acceleration is scaled so the speed reaches at most
    ``v_max`` in one step; at or above it, the part along the velocity that would speed the
    drone up is removed (braking and turning stay). Vertically by clipping.
    """
    v_next = v + acc * dt
    over = v_next[:, 0] * v_next[:, 0] + v_next[:, 1] * v_next[:, 1] > v_max * v_max
    any_xy = bool(over.any())
    if not any_xy and float(np.abs(v_next[:, 2]).max()) <= v_max_z:
        return acc
    out = acc.copy()
    if any_xy:
        vv, aa = v[over, :2], acc[over, :2] * dt
        speed = np.hypot(vv[:, 0], vv[:, 1])
        inside = speed < v_max
        # inside the limit: the largest s in [0, 1] with |v + s a dt| = v_max
        qa = np.sum(aa * aa, axis=1)
        qb = 2.0 * np.sum(vv * aa, axis=1)
        qc = speed * speed - v_max * v_max
        disc = np.maximum(qb * qb - 4.0 * qa * qc, 0.0)
        s = np.clip((-qb + np.sqrt(disc)) / np.maximum(2.0 * qa, 1e-300), 0.0, 1.0)
        scaled = aa * s[:, None]
        # at or over the limit: drop the part of a that speeds up (keep braking and turning)
        unit = vv / np.maximum(speed, 1e-12)[:, None]
        along = np.sum(aa * unit, axis=1)
        cut = aa - np.maximum(along, 0.0)[:, None] * unit
        out[over, :2] = np.where(inside[:, None], scaled, cut) / dt
    vz_next = v[:, 2] + acc[:, 2] * dt
    out[:, 2] = np.where(vz_next > v_max_z, np.minimum(acc[:, 2], (v_max_z - v[:, 2]) / dt),
                         out[:, 2])
    out[:, 2] = np.where(vz_next < -v_max_z, np.maximum(acc[:, 2], (-v_max_z - v[:, 2]) / dt),
                         out[:, 2])
    return out


# ----------------------------------------------------------------------------------------------
# OSQP linear MPC
# ----------------------------------------------------------------------------------------------
_OCTAGON = np.array([[math.cos(k * math.pi / 4.0), math.sin(k * math.pi / 4.0)]
                     for k in range(4)])
# An octagon of apothem r cos(pi/8) lies inside the disc of radius r: the linear stand-in for
# the horizontal norm limits.
_OCT_APOTHEM = math.cos(math.pi / 8.0)


class OSQPTracker:
    """Linear MPC of the whole team on OSQP, set up once and updated every solve.

    The prediction model is every drone's double integrator (plus the first-order lag of the
    acceleration when ``lag_s > 0``), discretised exactly at ``step_s`` over ``horizon_steps``
    stages. Cost: weighted squared errors to the reference position and velocity at every
    stage (``terminal_weight`` times at the last), and to the reference acceleration as the
    input's feed-forward. Constraints: the commanded acceleration inside an octagon inscribed
    in the ``a_max`` disc (and ``|a_z| <= a_max_z``); the predicted velocity inside the octagon
    of ``v_max`` (and ``|v_z| <= v_max_z``), softened by one slack per drone and stage with
    an L1 penalty so the problem stays feasible after a gust. All drones are stacked in one
    sparse QP (block diagonal), solved by ``osqp.OSQP`` set up once with
    ``warm_starting=True, polishing=False``. The unknowns are the deviations from the
    reference (state minus reference state, input minus reference acceleration), so the cost
    never changes and each solve only moves the bounds (``update(l=, u=)``): the measured
    state, the reference's own defect against the model, and the limits shifted by the
    reference. Warm-started from the previous solution, a solve typically converges in one
    or a few iterations.

    When a solve does not return a usable solution, the command falls back to the PX4
    cascade for that period (counted in :attr:`stats`). Per solve it records the wall time of
    the whole step (``solve_times_s``: updates, solve, extraction), OSQP's own solve time
    (``osqp_times_s``) and the iterations (``iterations``).

    Parameters
    ----------
    v_max, a_max, v_max_z, a_max_z
        Limits, m/s and m/s^2 (vertical default: the horizontal ones).
    step_s
        Length of one prediction stage, s.
    horizon_steps
        Number of stages (horizon ``horizon_steps * step_s``, 1-2 s is sensible).
    period_s
        Time between solves, s; the first input is held in between.
    weight_position, weight_velocity, weight_accel
        Cost weights, 1/m^2, s^2/m^2, s^4/m^2.
    terminal_weight
        Multiplier of the last stage's state weights.
    slack_weight
        L1 penalty of the velocity-limit slack, s/m.
    lag_s
        Actuator lag in the prediction model, s (match the plant's).
    eps
        OSQP's ``eps_abs`` and ``eps_rel`` (on the deviations from the reference: m, m/s).
    max_iter, check_termination
        OSQP's iteration limit and how often it checks convergence (warm-started solves
        converge in a few iterations, so check often).
    """

    name = "mpc"

    def __init__(self, *, v_max: float = 1.0, a_max: float = 2.0, v_max_z: float | None = None,
                 a_max_z: float | None = None, step_s: float = 0.1, horizon_steps: int = 15,
                 period_s: float = 0.02, weight_position: float = 100.0,
                 weight_velocity: float = 10.0, weight_accel: float = 1.0,
                 terminal_weight: float = 5.0, slack_weight: float = 1000.0, lag_s: float = 0.0,
                 eps: float = 1e-3, max_iter: int = 4000, check_termination: int = 1) -> None:
        self.v_max = _number("mpc.v_max", v_max, positive=True)
        self.a_max = _number("mpc.a_max", a_max, positive=True)
        self.v_max_z = _number("mpc.v_max_z", self.v_max if v_max_z is None else v_max_z,
                               positive=True)
        self.a_max_z = _number("mpc.a_max_z", self.a_max if a_max_z is None else a_max_z,
                               positive=True)
        self.step_s = _number("mpc.step_s", step_s, positive=True)
        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, (int, np.integer)) \
                or horizon_steps < 1:
            raise ConfigError(f"must be an integer >= 1, got {horizon_steps!r}",
                              field="mpc.horizon_steps")
        self.horizon_steps = int(horizon_steps)
        self.period_s = _number("mpc.period_s", period_s, positive=True)
        self.weight_position = _number("mpc.weight_position", weight_position, positive=True)
        self.weight_velocity = _number("mpc.weight_velocity", weight_velocity, nonnegative=True)
        self.weight_accel = _number("mpc.weight_accel", weight_accel, positive=True)
        self.terminal_weight = _number("mpc.terminal_weight", terminal_weight, positive=True)
        self.slack_weight = _number("mpc.slack_weight", slack_weight, positive=True)
        self.lag_s = _number("mpc.lag_s", lag_s, nonnegative=True)
        self.eps = _number("mpc.eps", eps, positive=True)
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) \
                or max_iter < 1:
            raise ConfigError(f"must be an integer >= 1, got {max_iter!r}", field="mpc.max_iter")
        self.max_iter = int(max_iter)
        if isinstance(check_termination, bool) or not isinstance(check_termination,
                                                                 (int, np.integer)) \
                or check_termination < 1:
            raise ConfigError(f"must be an integer >= 1, got {check_termination!r}",
                              field="mpc.check_termination")
        self.check_termination = int(check_termination)
        self._fallback = PX4Cascade(v_max=self.v_max, a_max=self.a_max, v_max_z=self.v_max_z,
                                    a_max_z=self.a_max_z)
        self._n: int | None = None
        self.reset()

    @classmethod
    def for_team(cls, team: Team, **kwargs: Any) -> OSQPTracker:
        """With the team's ``v_max`` and ``a_max``."""
        return cls(v_max=team.v_max, a_max=team.a_max, **kwargs)

    @property
    def horizon_s(self) -> float:
        """Length of the prediction, s."""
        return self.horizon_steps * self.step_s

    def reset(self) -> None:
        self._fallback.reset()
        self.solve_times_s: list[float] = []
        self.osqp_times_s: list[float] = []
        self.iterations: list[int] = []
        self.stats: dict[str, Any] = {"solves": 0, "fallbacks": 0, "statuses": {}}
        # set the problem up afresh at the next command: OSQP's adapted step size and warm
        # start would otherwise carry over, and a run would depend on the previous one
        self._n = None

    # -- problem structure --------------------------------------------------------------------
    def _discrete_model(self) -> tuple[np.ndarray, np.ndarray]:
        nx = 9 if self.lag_s > 0.0 else 6
        Ac = np.zeros((nx, nx))
        Bc = np.zeros((nx, 3))
        Ac[0:3, 3:6] = np.eye(3)
        if self.lag_s > 0.0:
            Ac[3:6, 6:9] = np.eye(3)
            Ac[6:9, 6:9] = -np.eye(3) / self.lag_s
            Bc[6:9, :] = np.eye(3) / self.lag_s
        else:
            Bc[3:6, :] = np.eye(3)
        # exact zero-order-hold discretisation via the augmented matrix exponential
        M = np.zeros((nx + 3, nx + 3))
        M[:nx, :nx] = Ac
        M[:nx, nx:] = Bc
        E = scipy.linalg.expm(M * self.step_s)
        return E[:nx, :nx], E[:nx, nx:]

    def _setup(self, n: int) -> None:
        H = self.horizon_steps
        Ad, Bd = self._discrete_model()
        nx = Ad.shape[0]
        nX, nU, nS = nx * (H + 1), 3 * H, H
        nz = nX + nU + nS  # per drone
        # cost
        qx = np.zeros(nx)
        qx[0:3] = self.weight_position
        qx[3:6] = self.weight_velocity
        qdiag = np.concatenate([np.tile(qx, H), self.terminal_weight * qx])
        P1 = sp.diags(np.concatenate([qdiag, np.full(nU, self.weight_accel), np.zeros(nS)]))
        # dynamics: -x_{k+1} + A x_k + B u_k = 0, x_0 = x_meas
        Ax = sp.kron(sp.eye(H + 1), -sp.eye(nx)) + sp.kron(sp.eye(H + 1, k=-1), sp.csc_matrix(Ad))
        Bu = sp.kron(sp.vstack([sp.csc_matrix((1, H)), sp.eye(H)]), sp.csc_matrix(Bd))
        Aeq = sp.hstack([Ax, Bu, sp.csc_matrix((nX, nS))])
        # input octagon and z box
        Gu = np.zeros((5, 3))
        Gu[:4, :2] = _OCTAGON
        Gu[4, 2] = 1.0
        Ain_u = sp.hstack([sp.csc_matrix((5 * H, nX)), sp.kron(sp.eye(H), Gu),
                           sp.csc_matrix((5 * H, nS))])
        # velocity octagon and z box at stages 1..H, softened: |g v| <= vmax + s
        Gv = np.zeros((5, nx))
        Gv[:4, 3:5] = _OCTAGON
        Gv[4, 5] = 1.0
        Vk = sp.hstack([sp.csc_matrix((5 * H, nx)), sp.kron(sp.eye(H), Gv)])
        ones5 = sp.csc_matrix(np.ones((5, 1)))
        Sv = sp.kron(sp.eye(H), ones5)
        A_vup = sp.hstack([Vk, sp.csc_matrix((5 * H, nU)), -Sv])   # g v - s <= vmax
        A_vlo = sp.hstack([Vk, sp.csc_matrix((5 * H, nU)), Sv])    # g v + s >= -vmax
        A_s = sp.hstack([sp.csc_matrix((nS, nX + nU)), sp.eye(nS)])
        A1 = sp.vstack([Aeq, Ain_u, A_vup, A_vlo, A_s]).tocsc()
        P = sp.kron(sp.eye(n), P1, format="csc")
        A = sp.kron(sp.eye(n), A1, format="csc")
        # The decision variables are the deviations from the reference (x - x_ref, u - a_ref):
        # the cost is then constant (q only carries the slack penalty), the solution is near
        # zero and changes little between solves, and only the bounds move with the reference.
        q1 = np.concatenate([np.zeros(nX + nU), np.full(nS, self.slack_weight)])
        self._q = np.tile(q1, n)
        self._Ad, self._Bd = Ad, Bd
        self._Gu, self._Gv = Gu, Gv[:, 3:6]
        self._ub_u = np.r_[np.full(4, self.a_max * _OCT_APOTHEM), self.a_max_z]      # (5,)
        self._vlim = np.r_[np.full(4, self.v_max * _OCT_APOTHEM), self.v_max_z]      # (5,)
        self._lo = np.zeros((n, A1.shape[0]))
        self._up = np.zeros((n, A1.shape[0]))
        # row blocks: dynamics (nX), input (5H), g v - s <= . (5H), g v + s >= . (5H), s >= 0
        self._lo[:, nX + 5 * H:nX + 10 * H] = -np.inf
        self._up[:, nX + 10 * H:nX + 15 * H] = np.inf
        self._up[:, nX + 15 * H:] = np.inf
        self._dims = dict(nx=nx, nX=nX, nU=nU, nS=nS, nz=nz, m1=A1.shape[0], H=H)
        prob = osqp.OSQP()
        prob.setup(P, self._q, A, self._lo.ravel(), self._up.ravel(), warm_starting=True,
                   polishing=False, eps_abs=self.eps, eps_rel=self.eps, max_iter=self.max_iter,
                   verbose=False, check_termination=self.check_termination)
        self._prob = prob
        self._n = n
        self._idx_u0 = np.arange(n)[:, None] * nz + nX + np.arange(3)[None, :]       # (n, 3)

    # -- control ------------------------------------------------------------------------------
    def command(self, t: float, state: DroneState, reference: ReferenceWindow) -> np.ndarray:
        n = state.n_agents
        if self._n != n:
            self._setup(n)
        d = self._dims
        H, nx, nX = d["H"], d["nx"], d["nX"]
        t0 = time.perf_counter()
        # reference at the stage times (nearest window sample)
        tw = reference.t
        dtw = (tw[-1] - tw[0]) / max(tw.size - 1, 1) if tw.size > 1 else self.step_s
        idx = np.minimum(np.rint(np.arange(H + 1) * self.step_s / max(dtw, 1e-12)).astype(int),
                         tw.size - 1)
        pr = reference.positions[idx].transpose(1, 0, 2)      # (n, H+1, 3)
        vr = reference.velocities[idx].transpose(1, 0, 2)
        ar = reference.accelerations[idx].transpose(1, 0, 2)
        xr = np.concatenate([pr, vr] + ([ar] if nx == 9 else []), axis=2)   # (n, H+1, nx)
        ur = ar[:, :H]                                                    # (n, H, 3)
        x0 = np.concatenate([state.positions, state.velocities]
                            + ([state.accelerations] if nx == 9 else []), axis=1)
        # dynamics rows in deviations: -dx_k + A dx_{k-1} + B du_{k-1} = x_ref,k - A x_ref,k-1
        # - B u_ref,k-1 (zero for a reference that obeys the model); row 0: -dx_0 = x_ref,0 - x0
        rhs = np.empty((n, H + 1, nx))
        rhs[:, 0] = xr[:, 0] - x0
        rhs[:, 1:] = xr[:, 1:] - xr[:, :-1] @ self._Ad.T - ur @ self._Bd.T
        lo, up = self._lo, self._up
        lo[:, :nX] = rhs.reshape(n, -1)
        up[:, :nX] = lo[:, :nX]
        gu = (ur @ self._Gu.T).reshape(n, -1)                             # (n, 5H)
        ub = np.tile(self._ub_u, H)
        lo[:, nX:nX + 5 * H] = -ub - gu
        up[:, nX:nX + 5 * H] = ub - gu
        gv = (vr[:, 1:] @ self._Gv.T).reshape(n, -1)                      # (n, 5H)
        vl = np.tile(self._vlim, H)
        up[:, nX + 5 * H:nX + 10 * H] = vl - gv
        lo[:, nX + 10 * H:nX + 15 * H] = -vl - gv
        self._prob.update(l=lo.ravel(), u=up.ravel())
        res = self._prob.solve(raise_error=False)
        status = str(res.info.status)
        self.stats["solves"] += 1
        self.stats["statuses"][status] = self.stats["statuses"].get(status, 0) + 1
        self.iterations.append(int(res.info.iter))
        self.osqp_times_s.append(float(res.info.solve_time))
        x = res.x
        usable = x is not None and np.all(np.isfinite(x)) and status in (
            "solved", "solved inaccurate", "maximum iterations reached")
        if usable:
            u = np.asarray(x)[self._idx_u0] + ur[:, 0]
            # the octagon is an inner bound; clip anyway against round-off of the solver
            u = _saturate_xy(u, self.a_max).copy()
            u[:, 2] = _clamp(u[:, 2], -self.a_max_z, self.a_max_z)
            self._fallback._t_last = float(t)
        else:
            self.stats["fallbacks"] += 1
            u = self._fallback.command(t, state, reference)
        self.solve_times_s.append(time.perf_counter() - t0)
        return u


# ----------------------------------------------------------------------------------------------
# disturbances and the dog's own deviation
# ----------------------------------------------------------------------------------------------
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
    dog: DogDeviation | None = None
    """The dog's own deviation from its route, or ``None`` (flown as planned)."""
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
        if self.dog is not None and not isinstance(self.dog, DogDeviation):
            raise ConfigError(f"expected a DogDeviation or None, got {type(self.dog).__name__}",
                              field="disturbances.dog")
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


# ----------------------------------------------------------------------------------------------
# the result and the simulation loop
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TrackedTrajectory:
    """The simulated flight, at the desired trajectory's sample times.

    Attributes
    ----------
    t
        Sample times, s, shape ``(T,)`` (those of the desired trajectory).
    positions, velocities, accelerations
        True (not measured) motion of every drone, shape ``(T, N, 3)``; m, m/s, m/s^2, in G.
    dog_position
        The dog as flown, m, shape ``(T, 2)``.
    dog_heading
        Its heading, rad, shape ``(T,)``.
    controller
        Name of the controller (``px4``, ``mpc`` or the plugged-in one's ``name``).
    step_times_s
        Wall time of every controller call, s, shape ``(C,)``.
    reference_positions
        The reference the drones were asked to follow (the plan around the dog as flown),
        shape ``(T, N, 3)``; equal to the desired positions when the dog walks as planned.
    dt
        Integration step used, s.
    stats
        Controller statistics (e.g. OSQP solves, fallbacks, iterations), JSON-serialisable.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    dog_position: np.ndarray
    dog_heading: np.ndarray
    controller: str
    step_times_s: np.ndarray
    reference_positions: np.ndarray | None = None
    dt: float = 0.01
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def tracking_error(self) -> np.ndarray:
        """Distance of each drone from its reference, m, shape ``(T, N)``."""
        ref = self.reference_positions
        if ref is None:
            raise ConfigError("this tracked trajectory has no reference positions",
                              field="tracked.reference_positions")
        return np.linalg.norm(self.positions - ref, axis=-1)


def _make_controller(controller: Any, team: Team) -> Any:
    if isinstance(controller, str):
        if controller == "px4":
            return PX4Cascade.for_team(team)
        if controller == "mpc":
            return OSQPTracker.for_team(team)
        raise ConfigError(f"unknown controller '{controller}', expected px4 or mpc (or a "
                          "Controller instance)", field="tracker")
    if not (callable(getattr(controller, "command", None))
            and callable(getattr(controller, "reset", None))):
        raise ConfigError(f"{type(controller).__name__} is not a Controller (needs reset() and "
                          "command(t, state, reference))", field="tracker")
    return controller


def _accepts_disturbance(model: Any) -> bool:
    """Whether ``model.step`` takes a third (disturbance) argument."""
    try:
        sig = inspect.signature(model.step)
    except (TypeError, ValueError, AttributeError):
        return True
    params = list(sig.parameters.values())
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        return True
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 3


def check_plugins(*, model: Any = None, controller: Any = None, n_agents: int = 3,
                  dt: float = 0.01) -> None:
    """Check a user's :class:`DroneModel` and/or :class:`Controller` before a long run.

    Like Gymnasium's environment checker: the model is reset to a hover of ``n_agents``
    drones and stepped; the controller is reset and asked for a command towards a reference
    1 m away. Shapes must be ``(N, 3)`` and every number finite.

    Raises
    ------
    ConfigError
        Naming the plug-in and what is wrong.
    """
    p0 = np.column_stack([np.arange(n_agents, dtype=float), np.zeros(n_agents),
                          np.full(n_agents, 1.5)])
    hover = DroneState(p0, np.zeros_like(p0), np.zeros_like(p0))

    def ok(arr: Any, what: str, field_name: str) -> None:
        a = np.asarray(arr, dtype=float) if arr is not None else None
        if a is None or a.shape != (n_agents, 3):
            shape = None if a is None else a.shape
            raise ConfigError(f"{what} has shape {shape}, expected ({n_agents}, 3)",
                              field=field_name)
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{what} is not finite", field=field_name)

    if model is not None:
        name = type(model).__name__
        for attr in ("reset", "step"):
            if not callable(getattr(model, attr, None)):
                raise ConfigError(f"{name} has no {attr}() (a DroneModel needs reset(state), "
                                  "step(command, dt[, disturbance]) and state)", field="model")
        model.reset(hover)
        cmd = np.zeros((n_agents, 3))
        s = model.step(cmd, dt, np.zeros_like(cmd)) if _accepts_disturbance(model) \
            else model.step(cmd, dt)
        for label, st in (("step()", s), ("state", model.state)):
            for f in ("positions", "velocities", "accelerations"):
                ok(getattr(st, f, None), f"{name}.{label}.{f}", "model")
    if controller is not None:
        ctrl = _make_controller(controller, Team())
        name = type(ctrl).__name__
        ctrl.reset()
        ref_p = (p0 + np.array([1.0, 0.0, 0.0]))[None]
        window = ReferenceWindow(np.array([0.0]), ref_p, np.zeros_like(ref_p),
                                 np.zeros_like(ref_p))
        u = ctrl.command(0.0, hover, window)
        ok(u, f"{name}.command()", "tracker")
        if not np.all(np.asarray(u, float)[:, 0] > 0.0):
            raise ConfigError(f"{name}.command() does not accelerate towards a reference 1 m "
                              "ahead in +x", field="tracker")


def _resamplers(desired: Any) -> tuple[Any, Any]:
    """``(dog_at, formation_at)`` of a desired trajectory, also for look-alikes without them
    (anything with ``t``, ``dog`` and ``formation``): then interpolated from the samples."""
    from planner.model.smoothing import DesiredTrajectory

    if all(callable(getattr(desired, name, None)) for name in ("dog_at", "formation_at")):
        return desired.dog_at, desired.formation_at
    try:
        proxy = DesiredTrajectory(t=np.asarray(desired.t, float), dog=desired.dog,
                                  formation=desired.formation, motion=desired.motion)
    except AttributeError as exc:
        raise ConfigError(f"not a desired trajectory ({exc})", field="desired") from None
    return proxy.dog_at, proxy.formation_at


def track(desired: Any, team: Team, controller: Any = "px4", disturbances: Disturbances | None
          = None, dt: float = 0.01, seed: int = 0, *, model: Any = None) -> TrackedTrajectory:
    """Fly ``desired`` with simulated drones and return what they did.

    Parameters
    ----------
    desired
        A :class:`planner.model.smoothing.DesiredTrajectory`.
    team
        The team (limits and geometry).
    controller
        ``"px4"`` (:class:`PX4Cascade` with the team's limits), ``"mpc"``
        (:class:`OSQPTracker`) or any :class:`Controller`.
    disturbances
        Seeded wind, measurement noise, delay and the dog's deviation; ``None`` for none.
    dt
        Largest integration step, s; the step actually used divides the spacing of the
        desired samples (so results come out at exactly those times).
    seed
        Seed of the random draws when ``disturbances.seed`` is ``None``.
    model
        A :class:`DroneModel`; default :meth:`DoubleIntegrator.for_team` (the team's limits,
        no lag).

    Returns
    -------
    TrackedTrajectory
        At the desired trajectory's sample times. The drones start on the reference (its
        position, velocity and acceleration at ``t = 0``).

    Raises
    ------
    ConfigError
        Unknown controller, bad ``dt``.
    SolverError
        The simulation diverged (non-finite state).
    """
    dt = _number("track.dt", dt, positive=True)
    ctrl = _make_controller(controller, team)
    dist = disturbances if disturbances is not None else Disturbances()
    if not isinstance(dist, Disturbances):
        raise ConfigError(f"expected Disturbances or None, got {type(disturbances).__name__}",
                          field="track.disturbances")
    rng = np.random.default_rng(dist.seed if dist.seed is not None else seed)
    t_out = np.asarray(desired.t, dtype=float)
    n = int(desired.motion.positions.shape[1])
    if t_out.size < 2:
        raise ConfigError("the desired trajectory needs at least 2 samples", field="desired.t")
    if n != team.n_agents:
        raise ConfigError(f"the desired trajectory has {n} drones, the team {team.n_agents}",
                          field="desired.motion")

    # integration grid: subdivide each desired interval so outputs land on grid points
    gaps = np.diff(t_out)
    uniform = np.allclose(gaps, gaps[0], rtol=1e-9, atol=1e-12)
    if uniform:
        sub = max(1, int(math.ceil(gaps[0] / dt - 1e-9)))
        h = float(gaps[0]) / sub
        n_fine = (t_out.size - 1) * sub + 1
        t_fine = t_out[0] + h * np.arange(n_fine)
        out_idx = np.arange(t_out.size) * sub
    else:
        h = dt
        n_fine = int(math.ceil((t_out[-1] - t_out[0]) / h - 1e-9)) + 1
        t_fine = t_out[0] + h * np.arange(n_fine)
        out_idx = None
    horizon = float(getattr(ctrl, "horizon_s", 0.0) or 0.0)
    n_pre = int(math.ceil(horizon / h - 1e-9)) + 1
    t_ext = t_out[0] + h * np.arange(n_fine + n_pre)

    # the dog as flown and the reference around it
    dog_at, formation_at = _resamplers(desired)
    if dist.dog is not None:
        dog_rng = (np.random.default_rng(dist.dog.seed) if dist.dog.seed is not None
                   else rng)
        dog = deviate_dog(dog_at, t_ext, dist.dog, dog_rng)
    else:
        dog = dog_at(t_ext)
    ref = team_motion(team, formation_at(t_ext), dog)
    ref_p, ref_v, ref_a = ref.positions, ref.velocities, ref.accelerations
    wind = dist.wind(rng, t_fine, n)
    noise_p = (rng.normal(0.0, dist.position_noise_m, size=(n_fine, n, 3))
               if dist.position_noise_m > 0.0 else None)
    noise_v = (rng.normal(0.0, dist.velocity_noise_mps, size=(n_fine, n, 3))
               if dist.velocity_noise_mps > 0.0 else None)

    mdl = model if model is not None else DoubleIntegrator.for_team(team)
    takes_wind = _accepts_disturbance(mdl)
    calm = not np.any(wind)
    if not takes_wind and not calm:
        raise ConfigError(f"{type(mdl).__name__}.step(command, dt) takes no disturbance, but "
                          "the disturbances include wind", field="track.model")
    start = DroneState(ref_p[0].copy(), ref_v[0].copy(), ref_a[0].copy())
    mdl.reset(start)
    ctrl.reset()
    period = getattr(ctrl, "period_s", None)
    every = 1 if not period else max(1, int(round(float(period) / h)))

    P = np.empty((n_fine, n, 3))
    V = np.empty((n_fine, n, 3))
    A = np.empty((n_fine, n, 3))
    P[0], V[0], A[0] = start.positions, start.velocities, start.accelerations
    step_times: list[float] = []
    queue: deque[np.ndarray] = deque([ref_a[0].copy()] * dist.delay_steps)
    state = start
    cmd = ref_a[0].copy()
    for k in range(n_fine - 1):
        if k % every == 0:
            meas = state
            if noise_p is not None or noise_v is not None:
                meas = DroneState(
                    state.positions + (noise_p[k] if noise_p is not None else 0.0),
                    state.velocities + (noise_v[k] if noise_v is not None else 0.0),
                    state.accelerations)
            window = ReferenceWindow(t_ext[k:k + n_pre], ref_p[k:k + n_pre],
                                     ref_v[k:k + n_pre], ref_a[k:k + n_pre])
            c0 = time.perf_counter()
            cmd = np.asarray(ctrl.command(float(t_fine[k]), meas, window), dtype=float)
            step_times.append(time.perf_counter() - c0)
        if dist.delay_steps:
            queue.append(cmd)
            applied = queue.popleft()
        else:
            applied = cmd
        state = mdl.step(applied, h, wind[k]) if takes_wind else mdl.step(applied, h)
        P[k + 1], V[k + 1], A[k + 1] = state.positions, state.velocities, state.accelerations
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(V))):
        raise SolverError("the simulated flight diverged (non-finite drone state)")

    if out_idx is not None:
        Po, Vo, Ao = P[out_idx], V[out_idx], A[out_idx]
        Ro = ref_p[out_idx]
        dpos, dhead = dog.position[out_idx], dog.heading[out_idx]
    else:
        def lin(y: np.ndarray) -> np.ndarray:
            flat = y.reshape(y.shape[0], -1)
            return np.stack([np.interp(t_out, t_ext[:y.shape[0]], c) for c in flat.T],
                            -1).reshape((t_out.size,) + y.shape[1:])
        Po, Vo, Ao = lin(P), lin(V), lin(A)
        Ro = lin(ref_p)
        dpos, dhead = lin(dog.position), lin(dog.heading)
    stats = dict(getattr(ctrl, "stats", {}) or {})
    iters = getattr(ctrl, "iterations", None)
    if iters:
        stats["iterations_median"] = float(np.median(iters))
        stats["iterations_max"] = int(np.max(iters))
    osqp_times = getattr(ctrl, "osqp_times_s", None)
    if osqp_times:
        stats["osqp_solve_time_median_s"] = float(np.median(osqp_times))
        stats["osqp_solve_time_p99_s"] = float(np.percentile(osqp_times, 99))
    return TrackedTrajectory(t=t_out, positions=Po, velocities=Vo, accelerations=Ao,
                             dog_position=dpos, dog_heading=dhead,
                             controller=str(getattr(ctrl, "name", type(ctrl).__name__)),
                             step_times_s=np.asarray(step_times), reference_positions=Ro,
                             dt=h, stats=stats)
