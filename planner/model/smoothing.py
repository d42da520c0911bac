"""From a planner's knots to C2 desired trajectories of every drone.

A :class:`SmoothedPlan` joins knots of the design variables ``(l2, l3, theta2, theta3, z_d)``
with quintic polynomials that match value, rate and acceleration at both ends of every
segment (quintic Hermite interpolation), so each design variable is C2 in time and exact at
the knots. :func:`desired_trajectory` samples any :class:`planner.results.FormationPlan`
densely together with the dog's route and turns it into the global desired position,
velocity and acceleration of every drone (including the terms from the dog's own motion and
turning, via :func:`planner.model.formation.team_motion`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import (
    DESIGN_VARIABLES,
    AgentMotion,
    FormationSample,
    Team,
    team_motion,
)
from planner.model.quintic import quintic_hermite_coefficients
from planner.validation import number

__all__ = [
    "SmoothedPlan",
    "DesiredTrajectory",
    "desired_trajectory",
    "sample_times",
    "MAX_SAMPLE_SPACING_S",
    "VERIFY_SAMPLE_SPACING_S",
]

_NVAR = len(DESIGN_VARIABLES)
#: The user contract: consecutive samples of any trajectory the tool writes are at most this
#: far apart, s (DESIGN.md section 4).
MAX_SAMPLE_SPACING_S = 0.05
#: Verification samples the desired and the tracked motion at least this densely, s (DESIGN.md:
#: swept checks between samples at most 0.02 s apart); also the default spacing of
#: :func:`desired_trajectory`.
VERIFY_SAMPLE_SPACING_S = 0.02

RateMethod = Literal["spline", "pchip", "zero"]


def _as_knot_array(name: str, value: Any, k: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == _NVAR and k == 1:
        arr = arr[None, :]
    if arr.shape != (k, _NVAR):
        raise ConfigError(f"expected shape ({k}, {_NVAR}) (knots x (l2, l3, theta2, theta3, "
                          f"z_d)), got {arr.shape}", field=f"smoothing.{name}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError("contains a non-finite value", field=f"smoothing.{name}")
    return arr


@dataclass(frozen=True, eq=False)
class SmoothedPlan:
    """Quintic (C2) segments through knots of the design variables; a ``FormationPlan``.

    Build it with :meth:`from_knots` (or :meth:`from_plan`). Between two knots every design
    variable is the unique quintic matching value, rate and acceleration at both knots, so the
    plan is exact at the knots and C2 on ``[t0, tf]``. Outside ``[t0, tf]`` the end values are
    held with zero rate and acceleration (C2 across ``t0`` and ``tf`` too when the end rates
    and accelerations are zero, which is what :meth:`from_knots` chooses unless told
    otherwise).

    Attributes
    ----------
    t_knots
        Knot times, s, strictly increasing, shape ``(K,)``, ``K >= 2``.
    values, rates, accels
        Design variables ``(l2, l3, theta2, theta3, z_d)`` at the knots and their first and
        second time derivatives, shape ``(K, 5)`` each; m and rad, per s, per s^2.
    """

    t_knots: np.ndarray
    values: np.ndarray
    rates: np.ndarray
    accels: np.ndarray
    _coeffs: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t_knots, dtype=float).reshape(-1)
        if t.size < 2:
            raise ConfigError(f"need at least 2 knots, got {t.size}", field="smoothing.t_knots")
        if not np.all(np.isfinite(t)):
            raise ConfigError("contains a non-finite time", field="smoothing.t_knots")
        if np.any(np.diff(t) <= 0.0):
            k = int(np.nonzero(np.diff(t) <= 0.0)[0][0])
            raise ConfigError(f"knot times must increase strictly; t[{k}] = {t[k]!r} s, "
                              f"t[{k + 1}] = {t[k + 1]!r} s", field="smoothing.t_knots")
        vals = _as_knot_array("values", self.values, t.size)
        rates = _as_knot_array("rates", self.rates, t.size)
        accs = _as_knot_array("accels", self.accels, t.size)
        for name, arr in (("t_knots", t), ("values", vals), ("rates", rates), ("accels", accs)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        coeffs = quintic_hermite_coefficients(np.diff(t), vals[:-1], rates[:-1], accs[:-1],
                                              vals[1:], rates[1:], accs[1:])
        coeffs.setflags(write=False)
        object.__setattr__(self, "_coeffs", coeffs)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_knots(cls, t_knots: Any, values: Any, rates: Any = None, accels: Any = None, *,
                   method: RateMethod = "spline") -> SmoothedPlan:
        """Quintic segments through ``values`` at ``t_knots``.

        Parameters
        ----------
        t_knots
            Knot times, s, strictly increasing, shape ``(K,)``.
        values
            Design variables at the knots, shape ``(K, 5)``.
        rates, accels
            Their first and second derivatives at the knots, shape ``(K, 5)``. When not given
            they are chosen by ``method``.
        method
            How to choose rates/accelerations that were not given:

            - ``"spline"`` (default): from the C2 cubic spline through the values with zero
              rate at both ends (clamped); the accelerations at the two end knots are then set
              to zero so the hold outside ``[t0, tf]`` joins in C2. With both taken from the
              spline the interior segments reproduce that cubic spline exactly. Like any
              spline it can overshoot the knot values slightly between knots; the dense
              verification sees that.
            - ``"pchip"``: rates from the shape-preserving PCHIP interpolant (zero at flat
              knots and local extrema, the sign of the data's trend elsewhere), accelerations
              the mean of its one-sided second derivatives at each knot (zero at the ends).
              Overshoots far less than the spline on step-like data, though a quintic
              between knots is not guaranteed monotone.
            - ``"zero"``: zero rate and acceleration at every knot: each segment is the
              paper's quintic blend ``6 tau^5 - 15 tau^4 + 10 tau^3`` (stop at every knot).

        Raises
        ------
        ConfigError
            Bad shapes, non-finite numbers, knot times not increasing, unknown method.
        """
        t = np.asarray(t_knots, dtype=float).reshape(-1)
        k = t.size
        if k < 2:
            raise ConfigError(f"need at least 2 knots, got {k}", field="smoothing.t_knots")
        if np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0.0):
            # let __post_init__ word the error
            return cls(t, values, np.zeros((k, _NVAR)), np.zeros((k, _NVAR)))
        vals = _as_knot_array("values", values, k)
        if method not in ("spline", "pchip", "zero"):
            raise ConfigError(f"unknown method '{method}', expected spline, pchip or zero",
                              field="smoothing.method")
        if (rates is not None and accels is not None) or method == "zero":
            # given derivatives need no fit (and a plain run no SciPy import, 0.7 s)
            auto_r, auto_a = np.zeros_like(vals), np.zeros_like(vals)
        elif method == "spline":
            from scipy.interpolate import CubicSpline

            cs = CubicSpline(t, vals, axis=0, bc_type="clamped")
            auto_r, auto_a = cs(t, 1), cs(t, 2)
            auto_r[[0, -1]] = 0.0  # clamped already; drop the round-off
            auto_a[[0, -1]] = 0.0
        else:
            from scipy.interpolate import PchipInterpolator

            pc = PchipInterpolator(t, vals, axis=0)
            auto_r = pc(t, 1)
            # PCHIP is only C1: its second derivative jumps at knots; take the mean of both
            # sides (evaluated just inside each adjacent segment).
            eps = 1e-9 * np.min(np.diff(t))
            left = pc(np.clip(t - eps, t[0], t[-1]), 2)
            right = pc(np.clip(t + eps, t[0], t[-1]), 2)
            auto_a = 0.5 * (left + right)
            auto_r[[0, -1]] = 0.0
            auto_a[[0, -1]] = 0.0
        r = auto_r if rates is None else rates
        a = auto_a if accels is None else accels
        return cls(t, vals, r, a)

    @classmethod
    def from_plan(cls, plan: Any, t_knots: Any) -> SmoothedPlan:
        """Quintic segments through another plan's values, rates and accelerations at knots.

        For the paper's :class:`planner.model.schedule.PhaseSchedule` with knots at the phase
        boundaries this reproduces the analytic quintic blend exactly.
        """
        t = np.asarray(t_knots, dtype=float).reshape(-1)
        s = plan.sample(t)
        return cls(t, s.values, s.rates, s.accels)

    # -- FormationPlan ------------------------------------------------------------------------
    @property
    def t0(self) -> float:
        """First knot time, s."""
        return float(self.t_knots[0])

    @property
    def tf(self) -> float:
        """Last knot time, s."""
        return float(self.t_knots[-1])

    def sample(self, t: Any) -> FormationSample:
        """Values, rates and accelerations at times ``t``.

        Parameters
        ----------
        t
            Times, s, shape ``(T,)`` (any order; a scalar is taken as ``(1,)``).

        Returns
        -------
        A :class:`planner.model.formation.FormationSample` with ``(T, 5)`` arrays; end values held
        (zero rate and acceleration) outside ``[t0, tf]``.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float)).reshape(-1)
        tk = self.t_knots
        seg = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.size - 2)
        h = (tk[seg + 1] - tk[seg])[:, None]
        s = np.clip((t - tk[seg]) / h[:, 0], 0.0, 1.0)[:, None]
        c = self._coeffs[seg]  # (T, 6, 5)
        val = c[:, 0] + s * (c[:, 1] + s * (c[:, 2] + s * (c[:, 3] + s * (c[:, 4]
                                                                         + s * c[:, 5]))))
        dval = c[:, 1] + s * (2.0 * c[:, 2] + s * (3.0 * c[:, 3] + s * (4.0 * c[:, 4]
                                                                         + s * 5.0 * c[:, 5])))
        ddval = 2.0 * c[:, 2] + s * (6.0 * c[:, 3] + s * (12.0 * c[:, 4] + s * 20.0 * c[:, 5]))
        rates, accs = dval / h, ddval / (h * h)
        outside = (t < tk[0]) | (t > tk[-1])
        if np.any(outside):
            before, after = t < tk[0], t > tk[-1]
            val[before], val[after] = self.values[0], self.values[-1]
            rates[outside] = 0.0
            accs[outside] = 0.0
        return FormationSample(t=t, values=val, rates=rates, accels=accs)


@dataclass(frozen=True, eq=False)
class DesiredTrajectory:
    """The densely sampled desired motion of the dog, the formation and every drone.

    Attributes
    ----------
    t
        Sample times, s, shape ``(T,)``, from 0, at most ``dt`` apart.
    dog
        The dog's planned state at ``t`` (:class:`environments.routes.DogState`, arrays of
        shape ``(T, 2)`` and ``(T,)``).
    formation
        Design variables, rates and accelerations at ``t``, shape ``(T, 5)`` each.
    motion
        Global desired position, velocity and acceleration of every drone, shape
        ``(T, N, 3)`` each, m, m/s, m/s^2, in G.
    plan
        The formation plan that was sampled (to resample it exactly at other times), or
        ``None``.
    route
        The dog's route that was sampled, or ``None``.
    """

    t: np.ndarray
    dog: Any
    formation: FormationSample
    motion: AgentMotion
    plan: Any = None
    route: Any = None

    @property
    def positions(self) -> np.ndarray:
        """Desired drone positions, shape ``(T, N, 3)``, m."""
        return self.motion.positions

    @property
    def n_agents(self) -> int:
        """Number of drones N."""
        return int(self.motion.positions.shape[1])

    @property
    def duration(self) -> float:
        """Last sample time, s."""
        return float(self.t[-1])

    def formation_at(self, t: Any) -> FormationSample:
        """Design variables at arbitrary times ``t`` (shape ``(T,)``, s).

        Exact from :attr:`plan` when known; otherwise the quintic Hermite interpolant through
        the stored samples (exact at the samples, C2 between).
        """
        if self.plan is not None:
            return self.plan.sample(t)
        f = self.formation
        return SmoothedPlan(f.t, f.values, f.rates, f.accels).sample(t)

    def dog_at(self, t: Any) -> Any:
        """The dog's planned state at arbitrary times ``t`` (shape ``(T,)``, s).

        Exact from :attr:`route` when known; otherwise interpolated from the samples (cubic
        Hermite in position and heading, linear in their derivatives).
        """
        if self.route is not None:
            return self.route.sample(np.atleast_1d(np.asarray(t, float)))
        return _interpolate_dog(self.dog, np.atleast_1d(np.asarray(t, float)))


def _hermite3(t: np.ndarray, tq: np.ndarray, y: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of samples ``y`` with derivatives ``dy`` (first axis time)."""
    k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    h = t[k + 1] - t[k]
    s = np.clip((tq - t[k]) / h, 0.0, 1.0)
    shape = (-1,) + (1,) * (y.ndim - 1)
    s, h = s.reshape(shape), h.reshape(shape)
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    return h00 * y[k] + h10 * h * dy[k] + h01 * y[k + 1] + h11 * h * dy[k + 1]


def _linear(t: np.ndarray, tq: np.ndarray, y: np.ndarray) -> np.ndarray:
    k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    s = np.clip((tq - t[k]) / (t[k + 1] - t[k]), 0.0, 1.0).reshape((-1,) + (1,) * (y.ndim - 1))
    return (1.0 - s) * y[k] + s * y[k + 1]


def _interpolate_dog(dog: Any, tq: np.ndarray) -> Any:
    from environments.routes import DogState

    t = np.asarray(dog.t, float)
    return DogState(t=tq,
                    position=_hermite3(t, tq, dog.position, dog.velocity),
                    velocity=_linear(t, tq, dog.velocity),
                    acceleration=_linear(t, tq, dog.acceleration),
                    heading=_hermite3(t, tq, dog.heading, dog.heading_rate),
                    heading_rate=_linear(t, tq, dog.heading_rate),
                    heading_accel=_linear(t, tq, dog.heading_accel))


def sample_times(t_end: float, dt: float) -> np.ndarray:
    """Evenly spaced times from 0 to ``t_end`` inclusive, at most ``dt`` apart, shape ``(T,)``."""
    n = max(1, int(math.ceil(t_end / dt - 1e-9)))
    return np.linspace(0.0, t_end, n + 1)


def desired_trajectory(team: Team, plan: Any, route: Any, dt: float = VERIFY_SAMPLE_SPACING_S,
                       t_end: float | None = None) -> DesiredTrajectory:
    """Sample a formation plan and the dog's route into every drone's desired motion.

    Parameters
    ----------
    team
        The team (geometry of agents 1..N).
    plan
        A :class:`planner.results.FormationPlan` (``PhaseSchedule``, :class:`SmoothedPlan`,
        ...).
    route
        The dog's route (:class:`environments.routes.DogTrajectory`).
    dt
        Largest spacing of the samples, s, > 0.
    t_end
        Last sample time, s; default ``max(route.duration, plan.tf)``.

    Returns
    -------
    DesiredTrajectory
        Samples evenly spaced from 0 to ``t_end`` at most ``dt`` apart.

    Raises
    ------
    ConfigError
        ``dt`` or ``t_end`` not a positive finite number.
    """
    dt = number("desired_trajectory.dt", dt, positive=True, unit="s")
    if t_end is None:
        t_end = max(float(route.duration), float(plan.tf))
    t_end = number("desired_trajectory.t_end", t_end, positive=True, unit="s")
    t = sample_times(t_end, dt)
    dog = route.sample(t)
    formation = plan.sample(t)
    motion = team_motion(team, formation, dog)
    return DesiredTrajectory(t=t, dog=dog, formation=formation, motion=motion, plan=plan,
                             route=route)
