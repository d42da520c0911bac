"""A PX4-style cascade controller: position P loop, velocity PID to an acceleration setpoint.

Gains are named and scaled as PX4's multicopter position controller parameters
(``MPC_XY_P``, ``MPC_XY_VEL_P_ACC``, ...), so a tuned vehicle's parameters can be used as they
are. A :class:`planner.simulate.drones.Controller`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import Team
from planner.simulate.drones import DroneState, ReferenceWindow, clamp, saturate_xy
from planner.validation import number as _number

__all__ = ["PX4Gains", "PX4Cascade", "acceleration_setpoint", "acceleration_scale",
           "feedforward_record"]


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


def acceleration_scale(gains: PX4Gains | None = None, d_compensation: bool = True
                       ) -> np.ndarray:
    """Per-axis factor from a planned acceleration to the offboard set-point's, shape ``(3,)``
    (ENU or NED: ``x, y`` horizontal, ``z`` vertical).

    ``1 + MPC_XY_VEL_D_ACC`` horizontally and ``1 + MPC_Z_VEL_D_ACC`` vertically with
    ``d_compensation`` (see :func:`acceleration_setpoint`), ones without.
    """
    g = gains if gains is not None else PX4Gains()
    if not isinstance(g, PX4Gains):
        raise ConfigError(f"expected PX4Gains, got {type(gains).__name__}", field="px4.gains")
    if not isinstance(d_compensation, bool):
        raise ConfigError(f"expected true or false, got {d_compensation!r}",
                          field="px4.d_compensation")
    if not d_compensation:
        return np.ones(3)
    return 1.0 + np.array([g.mpc_xy_vel_d_acc, g.mpc_xy_vel_d_acc, g.mpc_z_vel_d_acc])


def feedforward_record(gains: PX4Gains | None = None, d_compensation: bool = True
                       ) -> dict[str, object]:
    """The acceleration feed-forward as ``report.json`` (``tracker_feedforward``) and the PX4
    export's manifest (``acceleration_feedforward``) record it: whether the D term is
    cancelled, the per-axis scale (also as ``scale_horizontal``, ``scale_vertical``) and the
    gains it is for."""
    g = gains if gains is not None else PX4Gains()
    scale = acceleration_scale(g, d_compensation)
    return {"d_compensation": bool(d_compensation),
            "acceleration_scale": [float(v) for v in scale],
            "scale_horizontal": float(scale[0]), "scale_vertical": float(scale[2]),
            "MPC_XY_VEL_D_ACC": float(g.mpc_xy_vel_d_acc),
            "MPC_Z_VEL_D_ACC": float(g.mpc_z_vel_d_acc)}


def acceleration_setpoint(accelerations: np.ndarray, gains: PX4Gains | None = None,
                          d_compensation: bool = True) -> np.ndarray:
    """The acceleration feed-forward to send PX4 for planned ``accelerations`` (m/s^2, shape
    ``(..., 3)``, last axis ``x, y`` horizontal and ``z`` vertical).

    PX4's velocity loop computes ``a_ff + P e_v + I - MPC_*_VEL_D_ACC a_measured``: its D term
    acts on the measured acceleration, not on the velocity error. A drone that follows the
    plan exactly therefore gets ``(1 - kd) a`` and falls behind, about ``kd / (kp kv)`` =
    0.117 s^2 times the acceleration with PX4's default gains, until the integrator makes it
    up over seconds (:mod:`planner.simulate.tracking_error`). Sending ``(1 + kd) a`` cancels the
    D term on the plan, so the cascade's output is the planned acceleration and the drone flies
    the plan; off the plan the D term damps as before. With ``d_compensation=False`` the
    planned accelerations are returned as they are.

    On a vehicle the D term acts on PX4's estimate of the acceleration (``vehicle_local_position``
    ``ax, ay``), which lags the true one by its filtering; the cancellation is then exact up to
    that lag, where this model's cascade (which measures the last command) has it exactly. Pass
    the vehicles' own ``MPC_*_VEL_D_ACC`` in ``gains``.
    """
    return np.asarray(accelerations, float) * acceleration_scale(gains, d_compensation)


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

    The reference's accelerations are sent as :func:`acceleration_setpoint` makes them (the
    offboard set-point that cancels the D term on the plan; ``d_compensation``), as the PX4
    export (:mod:`planner.io.export.px4`) writes them.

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
    d_compensation
        Send the acceleration feed-forward scaled by ``1 + MPC_*_VEL_D_ACC``
        (:func:`acceleration_setpoint`); ``False`` sends the planned accelerations, and the
        drones lag the plan by the D term.
    """

    name = "px4"
    horizon_s = 0.0

    def __init__(self, gains: PX4Gains | None = None, *, v_max: float = 1.0, a_max: float = 2.0,
                 v_max_z: float | None = None, a_max_z: float | None = None,
                 period_s: float | None = None, d_compensation: bool = True) -> None:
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
        self._ff_scale = acceleration_scale(self.gains, d_compensation)
        self.d_compensation = bool(d_compensation)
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
        a_ff = reference.accelerations[0] * self._ff_scale
        if self._integral is None or self._integral.shape != p.shape:
            self._integral = np.zeros_like(p)
        dt = 0.0 if self._t_last is None else max(0.0, float(t) - self._t_last)
        self._t_last = float(t)

        vel_corr = self._kp * (p_ref - p)
        v_sp = np.empty_like(p)
        v_sp[:, :2] = _constrain_xy(vel_corr[:, :2], v_ff[:, :2], self.v_max)
        v_sp[:, 2] = clamp(vel_corr[:, 2] + v_ff[:, 2], -self.v_max_z, self.v_max_z)

        v_err = v_sp - v
        acc = a_ff + self._kv * v_err + self._integral - self._kd * a
        acc_lim = saturate_xy(acc, self.a_max).copy()
        acc_lim[:, 2] = clamp(acc[:, 2], -self.a_max_z, self.a_max_z)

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
