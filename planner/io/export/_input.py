"""The one input every exporter reads: a checked copy of the desired trajectory's arrays.

The exporters accept any object with ``t``, ``dog`` and ``motion`` attributes (the
``DesiredTrajectory`` of :mod:`planner.model.smoothing`, or one built by hand from
:func:`planner.model.formation.team_motion`), check it once here and work on plain arrays.
Resampling between the plan's samples uses quintic Hermite interpolation of position, velocity
and acceleration, so resampled setpoints are C2 and agree
with the plan exactly at its own samples.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from planner.errors import ConfigError, InputError
from planner.model.quintic import hermite_coefficient_matrix

__all__ = ["DesiredLike", "ExportTrajectory", "as_export_trajectory", "hermite_matrix",
           "hermite_resample", "limit_summary", "yaw_profile"]


@runtime_checkable
class DesiredLike(Protocol):
    """What the exporters need from a desired trajectory.

    ``t`` (T,) s; ``dog`` an :class:`environments.routes.DogState` at those times; ``motion``
    a :class:`planner.model.formation.AgentMotion` (positions, velocities, accelerations of shape
    ``(T, N, 3)`` in G, agents ``q1..qN``).
    """

    t: Any
    dog: Any
    motion: Any


@dataclass(frozen=True)
class ExportTrajectory:
    """Checked arrays of a desired trajectory, all in the global ENU frame G.

    Attributes
    ----------
    t
        Sample times, s, strictly increasing, shape ``(T,)``, ``T >= 2``.
    positions, velocities, accelerations
        Drones, shape ``(T, N, 3)``; m, m/s, m/s^2.
    dog_position, dog_velocity, dog_acceleration
        The dog, shape ``(T, 2)``; m, m/s, m/s^2.
    heading, heading_rate, heading_accel
        The dog's heading ``theta0`` (continuous, not wrapped) and its derivatives, shape
        ``(T,)``; rad, rad/s, rad/s^2.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    dog_position: np.ndarray
    dog_velocity: np.ndarray
    dog_acceleration: np.ndarray
    heading: np.ndarray
    heading_rate: np.ndarray
    heading_accel: np.ndarray

    @property
    def n_agents(self) -> int:
        """Number of drones N."""
        return int(self.positions.shape[1])

    @property
    def agent_names(self) -> tuple[str, ...]:
        """``q1``, ``q2``, ... as in ``trajectory.csv``."""
        return tuple(f"q{i + 1}" for i in range(self.n_agents))

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]``, s."""
        return float(self.t[-1] - self.t[0])

    def jerks(self) -> np.ndarray:
        """Drone jerks, m/s^3, shape ``(T, N, 3)``.

        The desired trajectory carries no jerk, so it is the second-order finite difference of
        the accelerations on the (possibly non-uniform) sample grid.
        """
        return np.gradient(self.accelerations, self.t, axis=0, edge_order=2)

    def kinematic_residual(self) -> np.ndarray:
        """How far the samples are from being one smooth motion, per drone, m, shape ``(N,)``.

        Over each sample interval of length ``h`` the change in position must equal the
        integral of the velocity, which the trapezoid rule with its end correction gives to
        ``O(h^5)``: ``h (v0 + v1) / 2 - h^2 (a1 - a0) / 12``. The largest difference over the
        mission is returned; a step in velocity (a route that starts walking at full speed)
        shows up here as ``h * dv / 2``, and no interpolation can then follow the samples.
        """
        h = np.diff(self.t)[:, None, None]
        p, v, a = self.positions, self.velocities, self.accelerations
        predicted = 0.5 * h * (v[1:] + v[:-1]) - h**2 / 12.0 * (a[1:] - a[:-1])
        residual = np.linalg.norm(np.diff(p, axis=0) - predicted, axis=2)
        return residual.max(axis=0)

    def resample(self, t_new: np.ndarray) -> ExportTrajectory:
        """The trajectory at new times inside ``[t[0], t[-1]]``, by quintic Hermite interpolation.

        Parameters
        ----------
        t_new
            Strictly increasing times, s, shape ``(M,)``.
        """
        t_new = np.asarray(t_new, dtype=float)
        if t_new.ndim != 1 or t_new.size < 1:
            raise InputError("expected a 1-D array of times", field="t_new")
        if t_new[0] < self.t[0] - 1e-9 or t_new[-1] > self.t[-1] + 1e-9:
            raise InputError(f"times must lie in [{self.t[0]}, {self.t[-1]}] s", field="t_new")
        t_new = np.clip(t_new, self.t[0], self.t[-1])

        def interp(x: np.ndarray, dx: np.ndarray, ddx: np.ndarray) -> tuple[np.ndarray, ...]:
            return hermite_resample(self.t, t_new, x, dx, ddx)

        p, v, a = interp(self.positions, self.velocities, self.accelerations)
        dp, dv, da = interp(self.dog_position, self.dog_velocity, self.dog_acceleration)
        h, hr, ha = interp(self.heading, self.heading_rate, self.heading_accel)
        return ExportTrajectory(t=t_new, positions=p, velocities=v, accelerations=a,
                                dog_position=dp, dog_velocity=dv, dog_acceleration=da,
                                heading=h, heading_rate=hr, heading_accel=ha)

    def uniform(self, rate_hz: float) -> ExportTrajectory:
        """Resampled at ``rate_hz`` from ``t[0]``: every step one period, the last included.

        When ``t[-1]`` is off the grid, the last sample is the next grid point after it and
        carries the end state (the plan at ``t[-1]``, less than one period earlier): a flight
        stack sees an even stream, not a last setpoint a few milliseconds after the one before.
        """
        step = 1.0 / rate_hz
        n = int(math.ceil(self.duration / step - 1e-9))
        t_new = self.t[0] + step * np.arange(n + 1)
        res = self.resample(np.minimum(t_new, self.t[-1]))
        return dataclasses.replace(res, t=t_new)


def hermite_matrix(n_derivatives: int) -> np.ndarray:
    """The Hermite interpolation matrix on the unit interval.

    Rows: derivatives ``0 .. n-1`` at ``u = 0``, then at ``u = 1``, of the monomials
    ``u^0 .. u^(2n-1)``; shape ``(2n, 2n)``. Solving ``M c = [x(0), x'(0), ..., x(1), x'(1),
    ...]`` gives the ascending coefficients ``c`` of the unique polynomial of degree ``2n - 1``
    with those end values.
    """
    n = int(n_derivatives)
    m = np.zeros((2 * n, 2 * n))
    for d in range(n):
        m[d, d] = math.factorial(d)
        for k in range(d, 2 * n):
            m[n + d, k] = math.factorial(k) / math.factorial(k - d)
    return m


def hermite_resample(t: np.ndarray, t_new: np.ndarray, x: np.ndarray, dx: np.ndarray,
                     ddx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic Hermite interpolation of samples with their first two derivatives.

    Between two samples the interpolant is the quintic that matches value, first and second
    derivative at both (what SciPy's ``BPoly.from_derivatives`` builds, vectorised here because
    that one loops over the intervals in Python).

    Parameters
    ----------
    t
        Sample times, s, strictly increasing, shape ``(T,)``.
    t_new
        Query times inside ``[t[0], t[-1]]``, s, shape ``(M,)``.
    x, dx, ddx
        Values and their first and second time derivatives, shape ``(T, ...)``.

    Returns
    -------
    Value, first and second derivative at ``t_new``, shape ``(M, ...)`` each.
    """
    t = np.asarray(t, float)
    t_new = np.asarray(t_new, float)
    shape = np.shape(x)[1:]
    x, dx, ddx = (np.asarray(a, float).reshape(t.size, -1) for a in (x, dx, ddx))
    k = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, t.size - 2)
    h = (t[k + 1] - t[k])[:, None]
    u = ((t_new - t[k])[:, None]) / h
    rhs = np.stack([x[k], h * dx[k], h**2 * ddx[k], x[k + 1], h * dx[k + 1], h**2 * ddx[k + 1]])
    c = np.einsum("ij,jmc->imc", hermite_coefficient_matrix(), rhs)  # (6, M, C)
    powers = u[None] ** np.arange(6)[:, None, None]  # (6, M, 1)
    j = np.arange(6)[:, None, None]
    value = np.sum(c * powers, axis=0)
    first = np.sum((j * c)[1:] * powers[:-1], axis=0) / h
    second = np.sum((j * (j - 1) * c)[2:] * powers[:-2], axis=0) / h**2
    return tuple(a.reshape((t_new.size, *shape))  # type: ignore[return-value]
                 for a in (value, first, second))


def _array(obj: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    field = f"desired.{name}"
    try:
        arr = np.asarray(obj, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"expected an array of numbers, got {type(obj).__name__}",
                         field=field) from None
    want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape,
                                                                               strict=True)):
        raise InputError(f"expected shape {want}, got {arr.shape}", field=field)
    if not np.all(np.isfinite(arr)):
        k = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise InputError(f"contains a non-finite value at sample {k}", field=field)
    return arr


def as_export_trajectory(desired: Any) -> ExportTrajectory:
    """Check a desired trajectory and copy its arrays into an :class:`ExportTrajectory`.

    Raises
    ------
    InputError
        Naming the attribute (``desired.motion.positions``, ...) and what is wrong with it.
    """
    if isinstance(desired, ExportTrajectory):
        return desired
    for attr in ("t", "dog", "motion"):
        if not hasattr(desired, attr):
            raise InputError(f"a desired trajectory needs 't', 'dog' and 'motion'; "
                             f"{type(desired).__name__} has no '{attr}'", field="desired")
    t = _array(desired.t, "t", (None,))
    if t.size < 2:
        raise InputError(f"need at least 2 samples, got {t.size}", field="desired.t")
    if np.any(np.diff(t) <= 0.0):
        k = int(np.argmax(np.diff(t) <= 0.0))
        raise InputError(f"times must be strictly increasing; t[{k + 1}] = {t[k + 1]} s "
                         f"follows t[{k}] = {t[k]} s", field="desired.t")
    T = t.size
    motion, dog = desired.motion, desired.dog
    for attr in ("positions", "velocities", "accelerations"):
        if not hasattr(motion, attr):
            raise InputError(f"motion has no '{attr}'", field="desired.motion")
    for attr in ("position", "velocity", "acceleration", "heading", "heading_rate",
                 "heading_accel"):
        if not hasattr(dog, attr):
            raise InputError(f"dog state has no '{attr}'", field="desired.dog")
    p = _array(motion.positions, "motion.positions", (T, None, 3))
    if p.shape[1] < 1:
        raise InputError("no drones in the trajectory", field="desired.motion.positions")
    n = p.shape[1]
    v = _array(motion.velocities, "motion.velocities", (T, n, 3))
    a = _array(motion.accelerations, "motion.accelerations", (T, n, 3))
    return ExportTrajectory(
        t=t, positions=p, velocities=v, accelerations=a,
        dog_position=_array(dog.position, "dog.position", (T, 2)),
        dog_velocity=_array(dog.velocity, "dog.velocity", (T, 2)),
        dog_acceleration=_array(dog.acceleration, "dog.acceleration", (T, 2)),
        heading=_array(dog.heading, "dog.heading", (T,)),
        heading_rate=_array(dog.heading_rate, "dog.heading_rate", (T,)),
        heading_accel=_array(dog.heading_accel, "dog.heading_accel", (T,)),
    )


def yaw_profile(traj: ExportTrajectory, yaw: str | Sequence[float] | np.ndarray,
                *, field: str, allow_none: bool = False
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Yaw of every drone in G (ENU, rad, continuous) and its first two derivatives.

    Parameters
    ----------
    yaw
        ``"heading"``: every drone faces the dog's heading ``theta0(t)``; ``"zero"``: every
        drone faces G's +x axis; ``"none"`` (when ``allow_none``): not controlled (NaN);
        or an array of ENU yaws, rad, shape ``(T,)`` (all drones) or ``(T, N)``, at the
        trajectory's samples (derivatives by finite differences of the unwrapped angle).

    Returns
    -------
    yaw, yaw_rate, yaw_accel
        Shape ``(T, N)`` each; rad, rad/s, rad/s^2.
    """
    T, n = traj.t.size, traj.n_agents
    if isinstance(yaw, str):
        if yaw == "heading":
            cols = (traj.heading, traj.heading_rate, traj.heading_accel)
            return tuple(np.repeat(c[:, None], n, axis=1) for c in cols)  # type: ignore[return-value]
        if yaw == "zero":
            z = np.zeros((T, n))
            return z, z.copy(), z.copy()
        if yaw == "none" and allow_none:
            nan = np.full((T, n), np.nan)
            return nan, nan.copy(), nan.copy()
        choices = "'heading', 'zero'" + (", 'none'" if allow_none else "")
        raise ConfigError(f"unknown yaw mode {yaw!r}; expected {choices} or an array of "
                          "yaws in rad", field=field)
    try:
        arr = np.asarray(yaw, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"expected a yaw mode or an array of yaws in rad, got {yaw!r}",
                          field=field) from None
    if arr.shape == (T,):
        arr = np.repeat(arr[:, None], n, axis=1)
    if arr.shape != (T, n):
        raise ConfigError(f"expected yaws of shape ({T},) or ({T}, {n}), got {arr.shape}",
                          field=field)
    if not np.all(np.isfinite(arr)):
        raise ConfigError("yaw array contains a non-finite value", field=field)
    arr = np.unwrap(arr, axis=0)
    rate = np.gradient(arr, traj.t, axis=0, edge_order=2)
    accel = np.gradient(rate, traj.t, axis=0, edge_order=2)
    return arr, rate, accel


def limit_summary(velocities: np.ndarray, accelerations: np.ndarray,
                  team: Any | None) -> dict[str, Any]:
    """Largest horizontal speed and acceleration of what an export writes, against the limits.

    PX4 clips setpoints at ``MPC_XY_VEL_MAX`` / ``MPC_ACC_HOR`` (the team's ``v_max``,
    ``a_max``), so an export that exceeds them will not be flown as planned. The values must be
    the written ones (the setpoints, the polynomials evaluated), not the plan's samples: a
    velocity step in the plan becomes a large acceleration in any smooth export of it.

    Parameters
    ----------
    velocities, accelerations
        Shape ``(..., 3)`` (or ``(..., 2)``), m/s and m/s^2, in any frame whose first two axes
        are horizontal (ENU or NED).

    Returns
    -------
    JSON-ready dict: ``max_horizontal_speed_mps``, ``max_horizontal_accel_mps2`` and, with a
    team, ``v_max_mps``, ``a_max_mps2``, ``within_limits``.
    """
    speed = float(np.nanmax(np.linalg.norm(np.asarray(velocities)[..., :2], axis=-1)))
    accel = float(np.nanmax(np.linalg.norm(np.asarray(accelerations)[..., :2], axis=-1)))
    out: dict[str, Any] = {"max_horizontal_speed_mps": speed,
                           "max_horizontal_accel_mps2": accel}
    if team is not None:
        if not all(hasattr(team, a) for a in ("v_max", "a_max")):
            raise ConfigError(f"expected a Team, got {type(team).__name__}", field="team")
        out.update(v_max_mps=float(team.v_max), a_max_mps2=float(team.a_max),
                   within_limits=bool(speed <= team.v_max + 1e-9
                                      and accel <= team.a_max + 1e-9))
    return out
