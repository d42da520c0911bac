"""Routes of the dog: ``d(t)``, ``theta0(t)`` and their derivatives.

Every route implements :class:`DogTrajectory`: ``sample(t)`` returns a :class:`DogState` and
``duration`` is the time the dog needs for the whole route.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from environments.route_timing import ProfiledProgress, SpeedLimits, attached_motion, speed_cap
from planner.errors import ConfigError, SceneError
from planner.model.quintic import smoothstep_derivatives, smoothstep_integral
from planner.validation import number

__all__ = ["DogState", "DogTrajectory", "StraightRoute", "WaypointRoute", "CsvRoute",
           "PlannedRoute", "SpeedLimits", "plan_route", "team_min_width", "team_turn_radius",
           "DEFAULT_CORNER_RADIUS", "DEFAULT_RAMP_S", "DOG_HEIGHT"]

#: Default radius of the arcs that round a waypoint route's corners, m.
DEFAULT_CORNER_RADIUS = 0.5
#: Height of the dog's body above the ground, m: its footprint is the obstacles' cross-section
#: there.
DOG_HEIGHT = 0.3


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


#: Most a speed profile (:attr:`WaypointRoute.speed_limits`) may slow a route's walk, as a
#: factor on the drones' speed and acceleration limits or on the walk's duration: beyond it the
#: path has a turn no team can follow at a pace worth planning (a corner that doubles back on a
#: short leg, whose rounded arcs overlap), and the route is refused rather than timed over
#: years (campaign warehouse-003 at seed 37: a 1e9-fold slowdown and a 790 GiB sample array).
_MAX_PROFILE_SLOWDOWN = 50.0
#: Default time the dog takes to reach its walking speed from rest (and to stop), s. With the
#: quintic ramp the peak acceleration is ``1.875 speed / ramp_s`` (0.28 m/s^2 at 0.3 m/s), well
#: within a Go1's and the drones' limits, and no setpoint steps; ``ramp_s=0`` gives the paper's
#: idealised start at full speed (its registered scenarios keep it).
DEFAULT_RAMP_S = 2.0


def _walk_progress(t: np.ndarray, speed: float, length: float, t_start: float,
                   ramp_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance walked along a route and its first two time derivatives.

    The speed rises from rest to ``speed`` over ``ramp_s`` with the paper's quintic blend
    (``v beta(tau)``: speed, acceleration and jerk all continuous, peak acceleration
    ``1.875 speed / ramp_s``), holds, and falls back to rest over the last ``ramp_s``; a route
    too short for two full ramps gets shorter ones. A dog that starts at full speed would give
    the drones a velocity step their tracker cannot follow.

    Returns
    -------
    s, s', s''
        Shape ``(T,)``; m, m/s, m/s^2.
    """
    ramp = min(float(ramp_s), length / speed)
    tau_total = length / speed + ramp  # each ramp costs ramp / 2 of travel time
    u = t - t_start
    s = np.zeros_like(u)
    ds = np.zeros_like(u)
    dds = np.zeros_like(u)
    if ramp <= 0.0:
        s = np.clip(u * speed, 0.0, length)
        ds = np.where((u > 0.0) & (u < tau_total), speed, 0.0)
        return s, ds, dds
    x = np.clip(u / ramp, 0.0, 1.0)
    y = np.clip((tau_total - u) / ramp, 0.0, 1.0)
    half = speed * ramp * smoothstep_integral(x)
    half_end = speed * ramp * smoothstep_integral(y)
    beta_x, dbeta_x, _ = smoothstep_derivatives(x)
    beta_y, dbeta_y, _ = smoothstep_derivatives(y)
    start = u < ramp
    end = u > tau_total - ramp
    s = np.where(start, half, np.where(end, length - half_end, 0.5 * speed * ramp
                                       + speed * (u - ramp)))
    ds = np.where(start, speed * beta_x, np.where(end, speed * beta_y, speed))
    dds = np.where(start, speed * dbeta_x / ramp, np.where(end, -speed * dbeta_y / ramp, 0.0))
    s = np.clip(s, 0.0, length)
    return s, ds, dds


def _ramp_duration(speed: float, length: float, t_start: float, ramp_s: float) -> float:
    return t_start + length / speed + min(float(ramp_s), length / speed)


@dataclass(frozen=True)
class StraightRoute:
    """The dog walks a straight line at a constant speed between a smooth start and stop.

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
        The dog stands at ``start`` until this time, s.
    ramp_s
        Time to reach ``speed`` from rest and to stop again, s, >= 0 (quintic in speed; 0:
        the paper's idealised start at full speed).
    """

    start: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    speed: float = 0.3
    length: float = 10.5
    t_start: float = 0.0
    ramp_s: float = DEFAULT_RAMP_S

    def __post_init__(self) -> None:
        for name in ("heading", "t_start"):
            number(f"route.{name}", getattr(self, name))
        number("route.speed", self.speed, positive=True, unit="m/s")
        number("route.length", self.length, positive=True, unit="m")
        number("route.ramp_s", self.ramp_s, nonnegative=True, unit="s")
        object.__setattr__(self, "start", (float(self.start[0]), float(self.start[1])))

    @property
    def duration(self) -> float:
        return _ramp_duration(self.speed, self.length, self.t_start, self.ramp_s)

    def sample(self, t: np.ndarray) -> DogState:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        walked, ds, dds = _walk_progress(t, self.speed, self.length, self.t_start, self.ramp_s)
        u = np.array([math.cos(self.heading), math.sin(self.heading)])
        pos = np.asarray(self.start)[None, :] + walked[:, None] * u[None, :]
        vel = ds[:, None] * u[None, :]
        zeros = np.zeros(t.size)
        return DogState(t=t, position=pos, velocity=vel, acceleration=dds[:, None] * u[None, :],
                        heading=np.full(t.size, self.heading), heading_rate=zeros,
                        heading_accel=zeros.copy())


# ----------------------------------------------------------------------------------------------
# waypoints with rounded corners
# ----------------------------------------------------------------------------------------------
# Gauss-Legendre nodes and weights on [0, 1] (5 points: exact to degree 9) for the positions
# along smooth corners; read-only.
_GL_X, _GL_W = (lambda x, w: ((x + 1.0) / 2.0, w / 2.0))(*np.polynomial.legendre.leggauss(5))
_GL_X.setflags(write=False)
_GL_W.setflags(write=False)


class _SmoothTurn:
    """A turn by ``phi`` over length ``L`` with curvature ``kmax sin^2(pi s / L)``.

    The curvature rises from 0 and falls back to 0 smoothly, so the heading rate and its
    derivative are continuous (C2 heading) and meet the straight segments without a step;
    ``kmax = 2 |phi| / L`` makes the total turn ``phi``. Positions are the integral of the
    heading, evaluated from a table of nodes plus a 5-point Gauss-Legendre rule on the last
    piece (error far below a micrometre).
    """

    NODES = 64

    def __init__(self, start: np.ndarray, h0: float, phi: float, length: float) -> None:
        self.start = np.asarray(start, float)
        self.h0 = float(h0)
        self.sign = 1.0 if phi > 0 else -1.0
        self.L = float(length)
        self.kmax = 2.0 * abs(phi) / self.L
        self.s_nodes = np.linspace(0.0, self.L, self.NODES + 1)
        steps = self._integral(self.s_nodes[:-1], self.s_nodes[1:])
        self.xy_nodes = np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])

    @staticmethod
    def unit_tangent_length(phi: float) -> float:
        """Distance from the turn's ends to the corner for ``L = 1`` (it scales with L)."""
        turn = _SmoothTurn(np.zeros(2), 0.0, abs(phi), 1.0)
        x, y = turn.local(np.array([1.0]))[0]
        return float(x - y * math.cos(abs(phi)) / math.sin(abs(phi)))

    def heading(self, s: np.ndarray) -> np.ndarray:
        w = 2.0 * math.pi / self.L
        return self.h0 + self.sign * self.kmax * (0.5 * s - np.sin(w * s) / (2.0 * w))

    def curvature(self, s: np.ndarray) -> np.ndarray:
        return self.sign * self.kmax * np.sin(math.pi * s / self.L) ** 2

    def curvature_rate(self, s: np.ndarray) -> np.ndarray:
        return self.sign * self.kmax * (math.pi / self.L) * np.sin(2.0 * math.pi * s / self.L)

    def _integral(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``int_a^b (cos, sin)(heading - h0) ds`` in the turn's own frame, ``(K, 2)``."""
        u = a[:, None] + (b - a)[:, None] * _GL_X[None, :]
        th = self.heading(u) - self.h0
        w = (b - a)[:, None] * _GL_W[None, :]
        return np.column_stack([np.sum(w * np.cos(th), axis=1), np.sum(w * np.sin(th), axis=1)])

    def local(self, s: np.ndarray) -> np.ndarray:
        """Position relative to the start in the frame of the incoming heading, ``(K, 2)``."""
        s = np.asarray(s, float)
        k = np.clip(np.searchsorted(self.s_nodes, s, side="right") - 1, 0, self.NODES - 1)
        return self.xy_nodes[k] + self._integral(self.s_nodes[k], s)

    def position(self, s: np.ndarray) -> np.ndarray:
        loc = self.local(s)
        c, sn = math.cos(self.h0), math.sin(self.h0)
        return self.start[None, :] + np.column_stack([c * loc[:, 0] - sn * loc[:, 1],
                                                      sn * loc[:, 0] + c * loc[:, 1]])


@dataclass(frozen=True, eq=False)
class WaypointRoute:
    """Straight segments through waypoints with rounded corners, at a cruise speed.

    With ``speed_limits`` the dog slows where the corners would swing the points attached to
    it (the drones) past those limits (:mod:`environments.route_timing`); without, it walks
    the whole route at ``speed`` between the ramps.

    Corners (``corner_shape``):

    - ``"smooth"`` (default): the curvature rises and falls as ``sin^2`` over the turn, peaking
      at no more than ``1 / corner_radius``, with its rate along the path at most
      ``1 / corner_radius^2``; heading, heading rate and heading acceleration are all
      continuous (``|theta0'| <= speed / R``, ``|theta0''| <= (speed / R)^2``), so the drones'
      desired velocities and accelerations (which carry ``theta0' x s``) have no steps either.
      A right-angle turn is twice as long as the circular arc of the same radius.
    - ``"arc"``: the circular arc of radius ``corner_radius`` tangent to both segments; the
      heading is continuous but its rate steps from 0 to ``speed / radius`` at the arc's ends.

    Where the segments are too short for a corner of ``corner_radius``, the corner is
    tightened so that it uses at most half of each segment (all of the first and last).

    Parameters
    ----------
    waypoints
        Shape ``(K, 2)``, m, ``K >= 2``; repeated points are dropped.
    speed
        m/s, > 0.
    corner_radius
        Smallest radius of curvature, m, >= 0 (0: sharp corners, the heading then jumps).
    t_start
        The dog stands at the first waypoint until this time, s.
    corner_shape
        ``"smooth"`` or ``"arc"``.
    ramp_s
        Time to reach ``speed`` from rest and to stop at the last waypoint, s, >= 0.
    speed_limits
        Limits on the points rigidly attached to the dog
        (:meth:`environments.route_timing.SpeedLimits.for_team`); ``None``: constant speed
        (the paper's timing).
    corner_tolerance
        How far the rounded route may pass from an interior waypoint, m, > 0; ``None``: the
        larger of 0.5 m and ``0.6 corner_radius``, which every turn of up to 90 degrees keeps (a
        right angle cuts ``0.50 R`` smooth, ``0.41 R`` as an arc; at the default 0.5 m radius
        turns up to about 110 degrees). A sharper turn would cut the corner by more (a
        170-degree turn at 0.5 m misses its waypoint by metres): the route is refused, naming
        the waypoint, instead of silently walking somewhere else. ``math.inf``: no limit (the
        waypoints of a planned route, whose rounded path is what gets checked).

    Raises
    ------
    ConfigError
        Bad fields, a route that turns back on itself, or a corner that misses its waypoint by
        more than ``corner_tolerance``.
    """

    waypoints: np.ndarray
    speed: float = 0.3
    corner_radius: float = DEFAULT_CORNER_RADIUS
    t_start: float = 0.0
    corner_shape: str = "smooth"
    ramp_s: float = DEFAULT_RAMP_S
    corner_tolerance: float | None = None
    speed_limits: SpeedLimits | None = None
    _pieces: tuple = ()
    _progress: ProfiledProgress | None = None

    def __post_init__(self) -> None:
        wp = np.asarray(self.waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 2 or wp.shape[0] < 2:
            raise ConfigError(f"expected waypoints of shape (K, 2) with K >= 2, got {wp.shape}",
                              field="route.waypoints")
        if not np.all(np.isfinite(wp)):
            raise ConfigError("waypoints must be finite", field="route.waypoints")
        number("route.t_start", self.t_start)
        number("route.speed", self.speed, positive=True, unit="m/s")
        number("route.ramp_s", self.ramp_s, nonnegative=True, unit="s")
        number("route.corner_radius", self.corner_radius, nonnegative=True, unit="m")
        if self.corner_shape not in ("smooth", "arc"):
            raise ConfigError(f"expected 'smooth' or 'arc', got {self.corner_shape!r}",
                              field="route.corner_shape")
        seg = np.diff(wp, axis=0)
        length = np.hypot(seg[:, 0], seg[:, 1])
        keep = np.concatenate([[True], length > 1e-9])
        wp = wp[keep]  # repeated points carry no direction
        if wp.shape[0] < 2:
            raise ConfigError("waypoints are all the same point", field="route.waypoints")
        wp.setflags(write=False)
        object.__setattr__(self, "waypoints", wp)
        object.__setattr__(self, "_pieces", self._build(wp, float(self.corner_radius),
                                                        self.corner_shape))
        self._check_corners()
        object.__setattr__(self, "_progress", None)
        if self.speed_limits is not None:
            if not isinstance(self.speed_limits, SpeedLimits):
                raise ConfigError(f"expected SpeedLimits or None, got "
                                  f"{type(self.speed_limits).__name__}",
                                  field="route.speed_limits")
            self._profile()

    @staticmethod
    def _build(wp: np.ndarray, radius: float, shape: str) -> tuple:
        """Pieces ``(s0, length, kind, data)``: lines ``(p0, u, heading)``, arcs
        ``(c, R, heading0, sign)`` and smooth turns (a :class:`_SmoothTurn`)."""
        seg = np.diff(wp, axis=0)
        L = np.hypot(seg[:, 0], seg[:, 1])
        u = seg / L[:, None]
        n = len(wp)
        trim = np.zeros(n)  # tangent length taken off the segments at each waypoint
        turns = np.zeros(n)
        size = np.zeros(n)  # arc radius, or smooth turn length
        for k in range(1, n - 1):
            cross = u[k - 1, 0] * u[k, 1] - u[k - 1, 1] * u[k, 0]
            phi = math.atan2(cross, float(u[k - 1] @ u[k]))
            if abs(phi) > math.pi - 1e-6:
                raise ConfigError(f"the route turns back on itself at waypoint {k} "
                                  f"({wp[k].tolist()})", field=f"route.waypoints[{k}]")
            turns[k] = phi
            if abs(phi) < 1e-9 or radius == 0.0:
                continue
            # Corners may use at most half of each neighbouring segment (all of an end one).
            room = min(L[k - 1] * (1.0 if k == 1 else 0.5), L[k] * (1.0 if k == n - 2 else 0.5))
            if shape == "arc":
                t = math.tan(abs(phi) / 2.0)
                size[k] = min(radius, room / t)
                trim[k] = size[k] * t
            else:
                t = _SmoothTurn.unit_tangent_length(phi)
                # Length for peak curvature 1 / R (2 phi R) and for a peak curvature rate of
                # 1 / R^2 (R sqrt(2 pi phi)), which governs small turns: the heading's
                # acceleration then stays below (speed / R)^2 however small the turn.
                need = radius * max(2.0 * abs(phi), math.sqrt(2.0 * math.pi * abs(phi)))
                size[k] = min(need, room / t)
                trim[k] = size[k] * t
        pieces = []
        s = 0.0
        heading = math.atan2(u[0, 1], u[0, 0])
        for k in range(n - 1):
            a = wp[k] + u[k] * trim[k]
            b = wp[k + 1] - u[k] * trim[k + 1]
            ll = float(np.hypot(*(b - a)))
            pieces.append((s, ll, "line", (a, u[k].copy(), heading)))
            s += ll
            if k + 1 < n - 1:
                phi = turns[k + 1]
                if size[k + 1] > 0.0 and shape == "arc":
                    r = size[k + 1]
                    sign = 1.0 if phi > 0 else -1.0
                    c = b + r * sign * np.array([-u[k, 1], u[k, 0]])
                    pieces.append((s, r * abs(phi), "arc", (c, r, heading, sign)))
                    s += r * abs(phi)
                elif size[k + 1] > 0.0:
                    turn = _SmoothTurn(b, heading, phi, size[k + 1])
                    pieces.append((s, turn.L, "smooth", turn))
                    s += turn.L
                heading += phi
        return tuple(pieces)

    def corner_misses(self) -> np.ndarray:
        """How far the rounded route passes from each waypoint, m, shape ``(K,)`` (0 at the
        ends and where a corner is not rounded)."""
        miss = np.zeros(len(self.waypoints))
        corner = 0  # interior waypoint of the next turn piece: the one after the last line
        for _, length, kind, data in self._pieces:
            if kind == "line":
                corner += 1
                continue
            w = self.waypoints[corner]
            if kind == "arc":
                miss[corner] = abs(float(np.hypot(*(data[0] - w))) - data[1])
            else:
                p = data.position(np.linspace(0.0, length, 401))
                miss[corner] = float(np.min(np.hypot(p[:, 0] - w[0], p[:, 1] - w[1])))
        return miss

    def _check_corners(self) -> None:
        tol = self.corner_tolerance
        if tol is None:
            tol = max(0.5, 0.6 * float(self.corner_radius))
        if tol != math.inf:
            tol = number("route.corner_tolerance", tol, positive=True, unit="m")
        object.__setattr__(self, "corner_tolerance", float(tol))
        miss = self.corner_misses()
        k = int(np.argmax(miss))
        if miss[k] > tol:
            seg = np.diff(self.waypoints, axis=0)
            u0, u1 = seg[k - 1], seg[k]
            turn = math.degrees(abs(math.atan2(u0[0] * u1[1] - u0[1] * u1[0], float(u0 @ u1))))
            raise ConfigError(
                f"the rounded corner passes {miss[k]:.2f} m from waypoint {k} "
                f"({self.waypoints[k, 0]:g}, {self.waypoints[k, 1]:g}); at most "
                f"{tol:.2f} m allowed: a {turn:.0f}-degree turn is too sharp for corner radius "
                f"{float(self.corner_radius):.2f} m on legs of {np.hypot(*u0):.2f} and "
                f"{np.hypot(*u1):.2f} m (add waypoints round it or lower corner_radius)",
                field=f"route.waypoints[{k}]")

    @property
    def length(self) -> float:
        """Path length, m."""
        s0, ll, _, _ = self._pieces[-1]
        return s0 + ll

    @property
    def max_curvature(self) -> float:
        """Largest curvature of the rounded route, 1/m (``inf`` with sharp corners).

        Corners squeezed by short segments are tighter than ``corner_radius``; times the speed
        this is the largest heading rate.
        """
        out = 0.0
        for _, _, kind, data in self._pieces:
            if kind == "arc":
                out = max(out, 1.0 / data[1])
            elif kind == "smooth":
                out = max(out, data.kmax)
        sharp = self.corner_radius == 0.0 and len(self.waypoints) > 2
        return math.inf if sharp else out

    @property
    def duration(self) -> float:
        if self._progress is not None:
            return self._progress.duration
        return _ramp_duration(self.speed, self.length, self.t_start, self.ramp_s)

    def _walk(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``s, s', s''`` at ``t``: the plain ramp-cruise-ramp law, or its profile."""
        if self._progress is not None:
            return self._progress(t)
        return _walk_progress(t, self.speed, self.length, self.t_start, self.ramp_s)

    def _profile(self) -> None:
        """Cap the speed along the path for ``speed_limits`` (:mod:`environments.
        route_timing`), tightening the fraction until the points keep it when sampled."""
        from scipy.interpolate import PchipInterpolator

        lim = self.speed_limits
        length = self.length
        n = max(3, int(math.ceil(length / 0.01)) + 1)
        s = np.linspace(0.0, length, n)
        _, _, kappa, dkappa = self._geometry(s)
        ramp = min(float(self.ramp_s), length / self.speed)
        tau_end = length / self.speed + ramp
        offsets = np.asarray(lim.offsets, float)
        for _ in range(4):
            cap = speed_cap(s, kappa, dkappa, float(self.speed), lim)
            if np.all(cap >= self.speed):
                object.__setattr__(self, "_progress", None)
                return
            spline = PchipInterpolator(s, cap)  # C1 and never above the data it joins
            # (module-level callables only: the route pickles for worker processes)
            progress = ProfiledProgress(
                cap=spline, cap_rate=spline.derivative(),
                walk=functools.partial(_walk_progress, speed=float(self.speed), length=length,
                                       t_start=0.0, ramp_s=ramp),
                speed=float(self.speed), tau_end=tau_end, t_start=float(self.t_start))
            object.__setattr__(self, "_progress", progress)
            if not self.duration <= _MAX_PROFILE_SLOWDOWN * tau_end:
                where = self._geometry(s[int(np.argmin(cap))][None])[0][0]
                self._refuse_profile(where, f"a walk of {self.duration:.3g} s instead of "
                                     f"{tau_end:.3g} s")
            tt = np.linspace(0.0, self.duration, max(2, int(self.duration / 0.02)))
            v, a = attached_motion(self.sample(tt), offsets)
            worst = max(float(np.max(v)) / (lim.fraction * lim.v_max),
                        float(np.max(a)) / (lim.fraction * lim.a_max))
            if worst <= 1.0:
                return
            if not worst <= _MAX_PROFILE_SLOWDOWN:
                k = int(np.argmax(np.maximum(v / lim.v_max, a / lim.a_max)))
                self._refuse_profile(self.sample(tt[k:k + 1]).position[0],
                                     f"{worst:.3g} times the drones' limits")
            lim = lim.scaled(0.97 / worst)

    def _refuse_profile(self, where: np.ndarray, why: str) -> None:
        """Refuse a path the team cannot follow at a pace worth planning (see
        :data:`_MAX_PROFILE_SLOWDOWN`); ``where`` the place, ``why`` what it would take."""
        from planner.errors import InfeasibleError

        x, y = float(where[0]), float(where[1])
        raise InfeasibleError(f"the route's turn at ({x:.2f}, {y:.2f}) is too sharp for this "
                              f"team: following it would take {why}", location=(x, y))

    def _geometry(self, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """Position ``(K, 2)``, heading, curvature (1/m) and its rate along the path (1/m^2)
        at arc lengths ``s`` (m)."""
        starts = np.array([p[0] for p in self._pieces])
        idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(self._pieces) - 1)
        pos = np.zeros((s.size, 2))
        head = np.zeros(s.size)
        kappa = np.zeros(s.size)       # curvature, 1/m
        dkappa = np.zeros(s.size)      # its derivative along the path, 1/m^2
        for k, (s0, _, kind, data) in enumerate(self._pieces):
            m = idx == k
            if not m.any():
                continue
            ds = s[m] - s0
            if kind == "line":
                a, u, h = data
                pos[m] = a[None, :] + ds[:, None] * u[None, :]
                head[m] = h
            elif kind == "arc":
                c, r, h0, sign = data
                h = h0 + sign * ds / r
                # The centre sits on the left (sign > 0) or right of the direction of travel.
                pos[m] = c[None, :] + r * np.column_stack([sign * np.sin(h), -sign * np.cos(h)])
                head[m] = h
                kappa[m] = sign / r
            else:
                pos[m] = data.position(ds)
                head[m] = data.heading(ds)
                kappa[m] = data.curvature(ds)
                dkappa[m] = data.curvature_rate(ds)
        return pos, head, kappa, dkappa

    def sample(self, t: np.ndarray) -> DogState:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        s, v, dv = self._walk(t)
        pos, head, kappa, dkappa = self._geometry(s)
        # Along a path walked at the varying speed v = s': theta0' = v kappa,
        # theta0'' = v' kappa + v^2 kappa_s, d'' = v' t + v theta0' n.
        rate = v * kappa
        dirs = np.column_stack([np.cos(head), np.sin(head)])
        vel = v[:, None] * dirs
        left = np.column_stack([-dirs[:, 1], dirs[:, 0]])
        acc = dv[:, None] * dirs + (v * rate)[:, None] * left
        return DogState(t=t, position=pos, velocity=vel, acceleration=acc, heading=head,
                        heading_rate=rate, heading_accel=dv * kappa + v * v * dkappa)


# ----------------------------------------------------------------------------------------------
# recorded trajectories
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CsvRoute:
    """A recorded trajectory (``t, x, y[, yaw]``) interpolated by C2 cubic splines.

    Without a yaw column the heading is the direction of travel (held where the dog stands).

    Parameters
    ----------
    t
        Times, s, shape ``(T,)``, strictly increasing, ``T >= 2``.
    xy
        Positions, m, shape ``(T, 2)``.
    yaw
        Headings, rad, shape ``(T,)`` (unwrapped here), or None.
    """

    t: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray | None = None
    source: str | None = None
    _splines: tuple = ()

    def __post_init__(self) -> None:
        from scipy.interpolate import CubicSpline

        t = np.asarray(self.t, dtype=float).ravel()
        xy = np.asarray(self.xy, dtype=float)
        f = self.source
        if t.size < 2 or xy.shape != (t.size, 2):
            raise SceneError(f"need at least 2 rows of t, x, y; got {t.size}", file=f,
                             field="trajectory")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(xy))):
            bad = int(np.nonzero(~(np.isfinite(t) & np.all(np.isfinite(xy), axis=1)))[0][0])
            raise SceneError(f"data row {bad + 1} has a NaN or infinite value", file=f,
                             field="trajectory")
        if np.any(np.diff(t) <= 0.0):
            bad = int(np.nonzero(np.diff(t) <= 0.0)[0][0])
            raise SceneError(f"times must increase strictly; data row {bad + 2} has t = "
                             f"{t[bad + 1]} after {t[bad]}", file=f, field="trajectory.t")
        pos = CubicSpline(t, xy, axis=0, bc_type="natural" if t.size > 2 else "not-a-knot")
        if self.yaw is not None:
            yaw = np.unwrap(np.asarray(self.yaw, dtype=float).ravel())
            if yaw.shape != t.shape or not np.all(np.isfinite(yaw)):
                raise SceneError("yaw must be finite, one per row", file=f,
                                 field="trajectory.yaw")
        else:
            # Direction of travel on a fine grid, held over standstill, then splined.
            tt = np.linspace(t[0], t[-1], max(200, 20 * t.size))
            v = pos(tt, 1)
            speed = np.hypot(v[:, 0], v[:, 1])
            ang = np.arctan2(v[:, 1], v[:, 0])
            ok = speed > 1e-3
            if not ok.any():
                ang = np.zeros_like(tt)
            else:
                first = int(np.argmax(ok))
                ang[:first] = ang[first]
                for i in range(first + 1, ang.size):
                    if not ok[i]:
                        ang[i] = ang[i - 1]
            yaw = np.unwrap(ang)
            t_yaw = tt
            head = CubicSpline(t_yaw, yaw)
            object.__setattr__(self, "_splines", (pos, head))
            object.__setattr__(self, "t", t)
            object.__setattr__(self, "xy", xy)
            return
        head = CubicSpline(t, yaw)
        object.__setattr__(self, "_splines", (pos, head))
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "yaw", yaw)

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> CsvRoute:
        """Read ``t,x,y[,yaw]`` (header row required; comma separated; times start anywhere).

        Raises
        ------
        SceneError
            Naming the file, and the row or column, for every malformed input.
        """
        import csv

        file = os.fspath(path)
        try:
            with open(file, newline="") as fh:
                rows = list(csv.reader(fh))
        except FileNotFoundError:
            raise SceneError("trajectory file not found", file=file) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise SceneError(f"cannot read the file ({exc.__class__.__name__})",
                             file=file) from None
        rows = [r for r in rows if r and any(c.strip() for c in r)]
        if not rows:
            raise SceneError("the file is empty", file=file)
        header = [c.strip().lower() for c in rows[0]]
        allowed = ("t", "x", "y", "yaw")
        for c in header:
            if c not in allowed:
                import difflib

                close = difflib.get_close_matches(c, allowed, n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise SceneError(f"unknown column '{c}', expected t,x,y[,yaw]{hint}", file=file,
                                 field="header")
        for c in ("t", "x", "y"):
            if c not in header:
                raise SceneError(f"missing column '{c}' (expected t,x,y[,yaw])", file=file,
                                 field="header")
        data = []
        for k, r in enumerate(rows[1:], start=2):
            if len(r) != len(header):
                raise SceneError(f"row {k} has {len(r)} values, expected {len(header)}",
                                 file=file, field=f"row {k}")
            try:
                data.append([float(v) for v in r])
            except ValueError:
                raise SceneError(f"row {k} has a value that is not a number: {r}", file=file,
                                 field=f"row {k}") from None
        arr = np.asarray(data, dtype=float).reshape(-1, len(header))
        col = {c: arr[:, header.index(c)] for c in header}
        return cls(t=col["t"], xy=np.column_stack([col["x"], col["y"]]), yaw=col.get("yaw"),
                   source=file)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def sample(self, t: np.ndarray) -> DogState:
        pos, head = self._splines
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tc = np.clip(t, self.t[0], self.t[-1])
        inside = (t >= self.t[0]) & (t <= self.t[-1])
        m = inside[:, None]
        return DogState(t=t, position=pos(tc), velocity=np.where(m, pos(tc, 1), 0.0),
                        acceleration=np.where(m, pos(tc, 2), 0.0), heading=head(tc),
                        heading_rate=np.where(inside, head(tc, 1), 0.0),
                        heading_accel=np.where(inside, head(tc, 2), 0.0))


# ----------------------------------------------------------------------------------------------
# planned routes
# ----------------------------------------------------------------------------------------------
def team_turn_radius(team: Any, speed: float, margin: float = 1.2) -> float:
    """Smallest corner radius at which the team keeps to its speed limit, m.

    While the dog turns at ``w = speed / R`` a drone at distance ``reach`` from it moves at up to
    ``speed + w reach`` in G; keeping that below ``v_max`` needs
    ``R >= speed reach / (v_max - speed)`` (``reach = max(l1_0, l0)``), times ``margin``.
    At least :data:`DEFAULT_CORNER_RADIUS`; infinite when the dog alone is as fast as the
    drones may fly.
    """
    reach = max(float(team.l1_0), float(team.l0))
    spare = float(team.v_max) - float(speed)
    if spare <= 0.0:
        return math.inf
    return max(DEFAULT_CORNER_RADIUS, margin * float(speed) * reach / spare)


def team_min_width(team: Any) -> float:
    """A simple estimate of the narrowest gap the team can pass with the dog centred, m.

    Agents 2 and 3 side by side at ``d_sep`` with agent 1 ahead on the centre line:
    ``d_sep + 2 (r_drone + clearance)`` (1.458 m under the defaults, DESIGN.md section 2).
    :mod:`planner.optimise.limits` computes the exact figure by a global search.
    """
    return float(team.d_sep) + 2.0 * float(team.min_obstacle_distance)


@dataclass(frozen=True, eq=False)
class PlannedRoute:
    """A route planned on the map, with what the planner found on the way.

    Attributes
    ----------
    route
        The smoothed :class:`WaypointRoute` the dog walks.
    waypoints
        The shortened grid path, shape ``(K, 2)``, m.
    narrowest_width
        Smallest estimated passage width along the route at the team's altitude, m (twice the
        distance to the nearest obstacle; ``inf`` in open space).
    narrowest_location
        ``(x, y)`` where it occurs, m.
    min_width
        The width the team needs, m.
    dog_clearance
        Smallest distance from the dog's path to an obstacle at the dog's height, m.
    max_heading_rate
        Largest ``|theta0'|`` of the route, rad/s (corners tighter than
        :func:`team_turn_radius` push the drones past ``v_max``).
    """

    route: WaypointRoute
    waypoints: np.ndarray
    narrowest_width: float
    narrowest_location: tuple[float, float]
    min_width: float
    dog_clearance: float
    max_heading_rate: float = 0.0

    @property
    def passable(self) -> bool:
        """True when the team fits everywhere along the route (by the width estimate)."""
        return self.narrowest_width >= self.min_width

    @property
    def duration(self) -> float:
        return self.route.duration

    @property
    def length(self) -> float:
        return self.route.length

    def sample(self, t: np.ndarray) -> DogState:
        return self.route.sample(t)


@dataclass(frozen=True, eq=False)
class _RouteMap:
    """The grid ``plan_route`` searches: cells, what they cost, and the two distance fields."""

    xs: np.ndarray
    ys: np.ndarray
    res: float
    dog_field: Any
    team_field: Any
    free: np.ndarray
    cost: np.ndarray
    team: Any
    footprint: Any
    comfort: float = 0.0
    score: Any = None

    def cell(self, p: np.ndarray) -> tuple[int, int]:
        return (int(np.clip(round((p[0] - self.xs[0]) / self.res), 0, self.xs.size - 1)),
                int(np.clip(round((p[1] - self.ys[0]) / self.res), 0, self.ys.size - 1)))

    def dog_clear(self, p: np.ndarray) -> np.ndarray:
        # Conservative: the interpolated field minus its stated error.
        return self.dog_field(p) - self.dog_field.error_bound

    def team_clear(self, p: np.ndarray) -> np.ndarray:
        return self.team_field(p) - self.team_field.error_bound

    def samples(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        n = max(2, int(math.ceil(np.hypot(*(b - a)) / (0.5 * self.res))) + 1)
        return a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]

    def line_cost(self, pts: np.ndarray) -> float:
        i = np.clip(np.rint((pts[:, 0] - self.xs[0]) / self.res).astype(int), 0, self.xs.size - 1)
        j = np.clip(np.rint((pts[:, 1] - self.ys[0]) / self.res).astype(int), 0, self.ys.size - 1)
        c = self.cost[i, j]
        return float(np.sum(np.hypot(*np.diff(pts, axis=0).T) * 0.5 * (c[:-1] + c[1:])))

    def walkable(self, a: np.ndarray, b: np.ndarray) -> bool:
        return bool(np.all(self.dog_clear(self.samples(a, b)) >= self.team.r_dog))

    def width_at(self, p: np.ndarray, heading: float) -> float:
        """The passage's real width at ``p``, m (inf where it is open on a side).

        The shortest chord through ``p`` between obstacles of the team's footprint, over 36
        directions about the one across ``heading``, each side traced over the whole map (no
        capped rays).
        """
        import shapely

        reach = float(np.hypot(self.xs[-1] - self.xs[0], self.ys[-1] - self.ys[0]))
        best = math.inf
        for a in heading + math.pi / 2 + np.linspace(0.0, math.pi, 36, endpoint=False):
            n = np.array([math.cos(a), math.sin(a)])
            chord = 0.0
            for side in (1.0, -1.0):
                hit = shapely.LineString([p, p + side * reach * n]).intersection(self.footprint)
                if hit.is_empty:
                    chord = math.inf
                    break
                chord += float(shapely.Point(p).distance(hit))
            best = min(best, chord)
        return best


def _route_map(scene: Any, team: Any, region: tuple, res: float, need: float,
               narrow_penalty: float, width_preference: float) -> _RouteMap:
    """Fields and cell costs over ``region`` (see :func:`plan_route`, steps 1-2)."""
    from planner.model.formation import reference_shape_width

    # The dog's body spans the ground to twice DOG_HEIGHT; the team's spheres r_drone about z_d.
    dog_fp = scene.footprint(DOG_HEIGHT, DOG_HEIGHT)
    team_fp = scene.footprint(team.z_d, team.r_drone)
    dog_field = scene.distance_field(DOG_HEIGHT, region, res, band=DOG_HEIGHT)
    same = team_fp is dog_fp or team_fp.equals_exact(dog_fp, 0.0)
    team_field = dog_field if same else scene.distance_field(team.z_d, region, res,
                                                             band=team.r_drone)
    # The width at which the dog walks comfortably for the team: the reference shape's, or
    # agent 1's reach (l1_0 ahead, in any direction the dog turns) on both sides, if larger.
    comfort = max(reference_shape_width(team, team.reference_design()[:4]),
                  2.0 * (float(team.l1_0) + team.min_obstacle_distance))
    margin = team.r_dog + res  # one cell of slack for the grid's discretisation
    free = dog_field.values >= margin
    # Squared: the centre line of an aisle costs little more than its edge does, so the route
    # keeps to the middle of passages and gives the corners of racks and walls a wide berth
    # (walked close, a passage's offset needs a wider gap than the team's limit).
    cost = _cell_cost(team_field, comfort, need, narrow_penalty, width_preference)
    return _RouteMap(dog_field.xs, dog_field.ys, res, dog_field, team_field, free, cost, team,
                     team_fp, comfort, _team_score(scene, team))


#: Weights :func:`plan_route` tries, in order, when the team cannot follow its first route.
OTHER_WIDTH_PREFERENCES: tuple[float, ...] = (3.0, 30.0)
#: Team spare along a route (m, :func:`_team_score`) at which the search for a route stops.
_GOOD_TEAM_SPARE_M = 0.05
#: Candidate routes scored per weight at most (each score is a shape search, about a second).
_MAX_SCORED_ROUTES = 4


def _team_score(scene: Any, team: Any) -> Any:
    """``route -> spare``: the bottleneck spare, m, of the shapes linked along a route by
    :func:`planner.optimise.shape_search.search_shapes` (samples 0.5 s apart): negative where
    no sequence of team shapes within the speed limit clears the obstacles. None for teams with
    interior agents (the search handles three drones only)."""
    if team.interior:
        return None
    from planner.optimise.shape_search import search_shapes

    def score(route: WaypointRoute) -> float:
        t = np.linspace(0.0, route.duration, max(2, int(route.duration / 0.5) + 1))
        return float(search_shapes(scene, route, team, t).bottleneck_m)

    return score


def _cell_cost(team_field: Any, comfort: float, need: float, narrow_penalty: float,
               width_preference: float) -> np.ndarray:
    from environments.distance_field import FAR

    width = np.where(team_field.values >= FAR, np.inf, 2.0 * team_field.values)
    short = np.clip((comfort - width) / comfort, 0.0, 1.0)
    return 1.0 + width_preference * short ** 2 + narrow_penalty * (width < need)


def _reweighted(m: _RouteMap, need: float, narrow_penalty: float,
                width_preference: float) -> _RouteMap:
    return dataclasses.replace(m, cost=_cell_cost(m.team_field, m.comfort, need,
                                                  narrow_penalty, width_preference))


#: The 8 grid moves (di, dj) and their lengths in cells.
_MOVES = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _astar(m: _RouteMap, a: tuple[int, int], b: tuple[int, int]) -> list[tuple[int, int]] | None:
    """Cheapest 8-connected path of free cells (no corner cutting), A* with the straight-line
    lower bound; memory is two arrays the size of the grid, not a graph of its edges."""
    import heapq

    nx, ny = m.cost.shape
    g = np.full((nx, ny), np.inf)
    parent = np.full((nx, ny), -1, dtype=np.int64)
    g[a] = 0.0
    heap = [(0.0, a)]
    closed = np.zeros((nx, ny), bool)
    cost, free, res = m.cost, m.free, m.res
    while heap:
        _, (i, j) = heapq.heappop(heap)
        if closed[i, j]:
            continue
        if (i, j) == b:
            break
        closed[i, j] = True
        for di, dj in _MOVES:
            u, v = i + di, j + dj
            if not (0 <= u < nx and 0 <= v < ny) or closed[u, v] or not free[u, v]:
                continue
            if di and dj and not (free[u, j] and free[i, v]):
                continue
            step = res * (1.4142135623730951 if di and dj else 1.0)
            cand = g[i, j] + step * 0.5 * (cost[i, j] + cost[u, v])
            if cand < g[u, v]:
                g[u, v] = cand
                parent[u, v] = i * ny + j
                h = res * math.hypot(u - b[0], v - b[1])
                heapq.heappush(heap, (cand + h, (u, v)))
    if not np.isfinite(g[b]):
        return None
    path = [b]
    while path[-1] != a:
        k = int(parent[path[-1]])
        path.append((k // ny, k % ny))
    return path[::-1]


def _grid_path(m: _RouteMap, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The shortened grid path from ``start`` to ``goal``, waypoints ``(K, 2)``, m."""
    from planner.errors import InfeasibleError

    cs, cg = m.cell(start), m.cell(goal)
    free = m.free.copy()
    # The start and goal cells may sit in the inflation margin: let the dog leave them.
    free[cs] = free[cg] = True
    cells = _astar(dataclasses.replace(m, free=free), cs, cg)
    if cells is None:
        raise InfeasibleError(f"no route for the dog (footprint radius {m.team.r_dog:.2f} m) "
                              f"from {start.tolist()} to {goal.tolist()}",
                              location=(float(goal[0]), float(goal[1])))
    ij = np.array(cells)
    path = np.column_stack([m.xs[ij[:, 0]], m.ys[ij[:, 1]]])
    path[0], path[-1] = start, goal
    c = m.cost[ij[:, 0], ij[:, 1]]
    step_cost = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T)
                                                 * 0.5 * (c[:-1] + c[1:]))])
    # Shortcuts: from each kept point walk forward while the straight line stays clear for the
    # dog and costs no more than the grid path it replaces (plus a cell, for the sampling).
    keep, i = [0], 0
    while i < len(path) - 1:
        j = i + 1
        while j + 1 < len(path) and m.walkable(path[i], path[j + 1]) and m.line_cost(
                m.samples(path[i], path[j + 1])) <= 1.01 * (step_cost[j + 1] - step_cost[i]) \
                + m.res:
            j += 1
        keep.append(j)
        i = j
    wp = path[keep]
    # Grid snapping leaves short kinks (notably next to start and goal): drop a waypoint when
    # it is within a metre of a neighbour and the line past it is clear for the dog.
    k = 1
    while k < len(wp) - 1:
        near = min(np.hypot(*(wp[k] - wp[k - 1])), np.hypot(*(wp[k + 1] - wp[k])))
        if near < 1.0 and m.walkable(wp[k - 1], wp[k + 1]):
            wp = np.delete(wp, k, axis=0)
        else:
            k += 1
    return wp


def _lead_room(m: _RouteMap, points: np.ndarray, heading: float) -> float:
    """Least clearance beyond ``r_drone + clearance`` of agent 1 (``l1_0`` ahead of the dog,
    whatever the shape) with the dog at ``points`` ``(K, 2)`` facing ``heading``, m."""
    u = np.array([math.cos(heading), math.sin(heading)])
    lead = np.atleast_2d(points) + m.team.l1_0 * u[None, :]
    return float(np.min(m.team_clear(lead))) - m.team.min_obstacle_distance


def _reference_room(m: _RouteMap, p: np.ndarray, heading: float) -> float:
    """As :func:`_lead_room` for every drone of the reference shape at one pose, m."""
    c, s = math.cos(heading), math.sin(heading)
    local = m.team.reference_positions()
    xy = p[None, :] + np.column_stack([c * local[:, 0] - s * local[:, 1],
                                       s * local[:, 0] + c * local[:, 1]])
    return float(np.min(m.team_clear(xy))) - m.team.min_obstacle_distance


def _end_poses(m: _RouteMap, end: np.ndarray, toward: np.ndarray, yaw: float | None,
               at_start: bool, n: int = 4) -> list[np.ndarray | None]:
    """Points one approach length from ``end`` so that the route leaves (or reaches) ``end``
    along a heading where the team fits, best first; ``[None]`` when the natural heading is
    fine.

    With ``yaw`` given (the goal's heading) that heading is used. Otherwise the heading along
    the route is kept if the reference shape clears the obstacles there, and tried first if
    agent 1 clears its approach (the others may take off or land in another shape); else, among 72
    headings whose approach the dog can walk, the ``n`` best: agent 1 (which no shape moves)
    clear along the approach first, then most room for the reference shape, then closest to
    the natural heading.
    """
    sign = 1.0 if at_start else -1.0
    natural = math.atan2(*(sign * (toward - end))[::-1])
    if yaw is None and _reference_room(m, end, natural) >= 0.0:
        return [None]
    if yaw is None and _lead_room(m, m.samples(end, toward), natural) >= 0.0:
        # Agent 1 clears the natural approach; the other drones are free to take off (land)
        # in another shape (planner.optimise.ends), so the route keeps its own heading first.
        return [None] + _turned_poses(m, end, natural, sign, n)
    if yaw is not None:
        reach = max(m.team.l1_0, m.team.l0) + 0.5
        return [end + sign * reach * np.array([math.cos(yaw), math.sin(yaw)])]
    return _turned_poses(m, end, natural, sign, n)


def _turned_poses(m: _RouteMap, end: np.ndarray, natural: float, sign: float,
                  n: int) -> list[np.ndarray | None]:
    """The ``n`` best approach points of :func:`_end_poses` other than the natural one."""
    reach = max(m.team.l1_0, m.team.l0) + 0.5
    scored = []
    for h in natural + np.linspace(0, 2 * math.pi, 72, endpoint=False):
        u = np.array([math.cos(h), math.sin(h)])
        # A longer straight approach keeps the turn onto it (where agent 1 sweeps round the
        # dog) further from what is in the way at the end.
        for k, length in enumerate((2.0 * reach, reach)):
            q = end + sign * length * u
            if not m.walkable(end, q):
                continue
            scored.append(((min(_lead_room(m, m.samples(end, q), h), 0.0),
                            min(_reference_room(m, end, h), 0.0), -k,
                            -abs(math.remainder(h - natural, 2 * math.pi))), q, h))
    scored.sort(key=lambda item: item[0], reverse=True)
    # Headings at least 10 degrees apart: near-copies of one approach would all fail the same
    # way, and the candidates are there to be told apart by the team's spare along them.
    picked: list[tuple[np.ndarray, float]] = []
    for _, q, h in scored:
        if len(picked) < n and all(abs(math.remainder(h - g, 2 * math.pi)) >= math.radians(10)
                                   for _, g in picked):
            picked.append((q, h))
    return [q for q, _ in picked] or [None]


def _leader_check(m: _RouteMap, route: WaypointRoute, tt: np.ndarray) -> None:
    """Exit 3 where agent 1 (fixed ``l1_0`` ahead of the dog) cannot clear the obstacles."""
    from planner.errors import InfeasibleError

    st = route.sample(tt)
    team = m.team
    lead = st.position + team.l1_0 * np.column_stack([np.cos(st.heading), np.sin(st.heading)])
    room = m.team_clear(lead) - team.min_obstacle_distance  # as _lead_room, per sample
    k = int(np.argmin(room))
    if room[k] < 0.0:
        x, y = st.position[k]
        d = float(room[k]) + team.min_obstacle_distance
        where = f"{d:.2f} m from" if d > 0.0 else f"{-d:.2f} m inside"
        raise InfeasibleError(
            f"at x = {x:.2f}, y = {y:.2f} m (t = {tt[k]:.1f} s) the leading drone, "
            f"{team.l1_0:.2f} m ahead of the dog, is {where} an obstacle; it needs "
            f"{team.min_obstacle_distance:.2f} m: no team shape can pass there on this route",
            location=(float(x), float(y)))


def plan_route(scene: Any, start: Any, goal: Any, team: Any = None, *, speed: float = 0.3,
               corner_radius: float | None = None, min_width: float | None = None,
               resolution: float | None = None,
               region: tuple[float, float, float, float] | None = None,
               narrow_penalty: float = 50.0, width_preference: float = 10.0,
               require_passable: bool = True, corner_shape: str = "smooth",
               ramp_s: float = DEFAULT_RAMP_S, speed_profile: bool = True,
               other_width_preferences: tuple[float, ...] = OTHER_WIDTH_PREFERENCES
               ) -> PlannedRoute:
    """Plan the dog's route from ``start`` to ``goal`` on the scene's map, for the team.

    1. A grid over ``region`` (default: the scene's flight volume) at ``resolution``; a cell is
       free for the dog when everything below ``2 DOG_HEIGHT`` (projected) is at least
       ``r_dog`` plus one cell away (the free space inflated by the dog's footprint).
    2. A* on the 8-connected free cells (memory: a few arrays the size of the grid). A cell
       costs ``1`` plus ``width_preference`` times the square of the fraction by which the
       local passage at the team's altitude (twice the distance to the nearest obstacle within
       ``r_drone`` of ``z_d``) falls short of the width the team walks comfortably (the
       reference shape's, or agent 1's reach on both sides), plus ``narrow_penalty`` where it is
       narrower than ``min_width``: wide corridors are preferred and gaps the team cannot pass
       are used only when there is no other way.
    3. The ends are planned for the team: where the reference shape would not clear the
       obstacles at the start or the goal along the route's own heading (agent 1 leads the dog
       by ``l1_0``), the route leaves or reaches them along the heading with the most room (or
       the goal's ``yaw`` when given).
    4. The path is shortened (a shortcut is taken when it stays free for the dog and costs no
       more), then its corners are rounded (:class:`WaypointRoute`); the corner radius is
       halved until the rounded route keeps the dog's clearance.
    5. Agent 1, whose place no shape changes, must clear the obstacles all along.

    Parameters
    ----------
    scene
        A :class:`environments.scene.Scene`.
    start, goal
        ``(x, y)``, m; the goal may be ``(x, y, yaw)`` (rad: the dog's final heading, else free).
    team, speed
        :class:`planner.model.formation.Team` (default team if None); dog speed, m/s.
    corner_radius, min_width
        Largest corner radius, m; None: :func:`team_turn_radius` (corners the team can fly
        round within ``v_max``). Passage width the team needs, m; :func:`team_min_width`.
    resolution, region
        Grid cell, m; None: the cell of the scene's occupancy grid (its fields are then exact
        and fast, see :mod:`environments.distance_field`), else 0.1. ``(xmin, ymin, xmax,
        ymax)``, m.
    narrow_penalty, width_preference
        Cost weights (per metre of path), see above; ``corner_shape``: ``"smooth"`` or
        ``"arc"`` corners (see :class:`WaypointRoute`).
    other_width_preferences
        Weights tried while agent 1 cannot follow the route or the team's spare along it is
        short (:func:`_weighted_routes`); ``()``: the given weight only.
    ramp_s, speed_profile
        Seconds to reach ``speed`` and to stop; slow at corners (:mod:`.route_timing`) or not.
    require_passable
        Raise :class:`planner.errors.InfeasibleError` when the best route passes a gap narrower
        than ``min_width``; otherwise return it with ``passable == False``.

    Raises
    ------
    SceneError
        ``start`` or ``goal`` outside the region or too close to an obstacle for the dog.
    InfeasibleError
        No route exists for the dog, agent 1 cannot clear the obstacles along it, or
        (``require_passable``) it passes gaps too narrow for the team; the reason names the
        place and, for a gap, its real width and the width needed.
    """
    from planner.errors import InfeasibleError
    from planner.model.formation import Team

    team = team if team is not None else Team()
    need = team_min_width(team) if min_width is None else float(min_width)
    start, goal, yaw = _ends(start, goal)
    region = _region(scene, start, goal, region)
    cells = [o.grid.info.resolution for o in scene.obstacles
             if getattr(o, "grid", None) is not None]
    resolution = resolution if resolution is not None else min(cells) if cells else 0.1
    m = _route_map(scene, team, region, float(resolution), need, narrow_penalty,
                   width_preference)
    _check_ends(m, start, goal)
    wp, route, tt, clear = _weighted_routes(m, start, goal, yaw, (
        speed, corner_radius, corner_shape, ramp_s, speed_profile),
        (need, narrow_penalty, width_preference),
        tuple(other_width_preferences))
    st = route.sample(tt)
    along = m.team_field(st.position)
    k = int(np.argmin(along))
    narrow = m.width_at(st.position[k], float(st.heading[k]))
    planned = PlannedRoute(route=route, waypoints=wp, narrowest_width=narrow,
                           narrowest_location=(float(st.position[k, 0]),
                                               float(st.position[k, 1])),
                           min_width=need, dog_clearance=float(np.min(clear)),
                           max_heading_rate=float(np.max(np.abs(st.heading_rate))))
    if require_passable and not planned.passable:
        x, y = planned.narrowest_location
        raise InfeasibleError(f"every route from {start.tolist()} to {goal.tolist()} passes a "
                              f"gap {narrow:.2f} m wide at ({x:.2f}, {y:.2f}); this team "
                              f"needs at least {need:.2f} m", location=(x, y))
    if require_passable:
        _leader_check(m, route, tt)
    return planned


def _weighted_routes(m: _RouteMap, start: np.ndarray, goal: np.ndarray, yaw: float | None,
                     walk: tuple, costs: tuple, others: tuple[float, ...]) -> tuple:
    """:func:`_team_route` with the map's weights, then, while agent 1 cannot follow it or
    the team's spare along it is short of :data:`_GOOD_TEAM_SPARE_M`, with
    ``others`` (a turn begun too early or too late at the end of a rack
    may be one the team can follow on a route that keeps more, or less, to the middle); the
    route with the most spare wins."""
    need, narrow_penalty, width_preference = costs
    best = _team_route(m, start, goal, yaw, walk)
    for weight in others:
        if best[4] and best[5] >= _GOOD_TEAM_SPARE_M:
            break
        if weight != width_preference:
            other = _team_route(_reweighted(m, need, narrow_penalty, weight), start, goal, yaw,
                                walk)
            if other[4] and (not best[4] or other[5] > best[5]):
                best = other
    return best[:4]


def _team_route(m: _RouteMap, start: np.ndarray, goal: np.ndarray, yaw: float | None,
                walk: tuple) -> tuple[np.ndarray, WaypointRoute, np.ndarray, np.ndarray, bool]:
    """The grid route, with its ends turned where the team needs it (see :func:`plan_route`,
    step 3): of the candidate departures and arrivals along which agent 1 clears the
    obstacles (flag True), the first whose team spare (``m.score``) reaches
    :data:`_GOOD_TEAM_SPARE_M`, else the one with the most spare among the first
    :data:`_MAX_SCORED_ROUTES`; when agent 1 clears none, the best-ranked one (False: the leader
    check then refuses it). Returns ``(waypoints, route, t, dog clearance, flag, spare)``."""
    from planner.errors import InfeasibleError

    wp = _grid_path(m, start, goal)
    departs = _end_poses(m, start, wp[1], None, at_start=True, n=2)
    arrives = _end_poses(m, goal, wp[-2], yaw, at_start=False)
    pairs = [(d, a) for d in departs for a in arrives]
    if yaw is None and not any(d is None and a is None for d, a in pairs):
        pairs.append((None, None))  # the plain route, refused below if agent 1 cannot pass
    first, best, scored = None, None, 0
    for depart, arrive in pairs:
        if scored >= _MAX_SCORED_ROUTES:
            break
        try:
            if depart is None and arrive is None:
                path = wp
            else:
                inner = _grid_path(m, start if depart is None else depart,
                                   goal if arrive is None else arrive)
                path = np.vstack([[start]] * (depart is not None) + [inner]
                                 + [[goal]] * (arrive is not None))
            route, tt, clear = _rounded(m, path, *walk)
        except (ConfigError, InfeasibleError):
            continue  # e.g. an approach that doubles back on the path to it
        first = first or (path, route, tt, clear, False, -math.inf)
        try:
            _leader_check(m, route, tt)
        except InfeasibleError:
            continue
        spare = math.inf if m.score is None else m.score(route)
        scored += 1
        if best is None or spare > best[5]:
            best = (path, route, tt, clear, True, spare)
        if spare >= _GOOD_TEAM_SPARE_M:
            break
    if best is not None:
        return best
    if first is None:
        raise InfeasibleError(f"no route for the dog from {start.tolist()} to "
                              f"{goal.tolist()} reaches the goal along a heading it can walk",
                              location=(float(goal[0]), float(goal[1])))
    return first


def _check_ends(m: _RouteMap, start: np.ndarray, goal: np.ndarray) -> None:
    for name, p in (("start", start), ("goal", goal)):
        d = float(m.dog_clear(p[None, :])[0])
        if d < m.team.r_dog:
            raise SceneError(f"{p.tolist()} is {d:.2f} m from an obstacle; the dog needs "
                             f"{m.team.r_dog:.2f} m", field=name)


def _ends(start: Any, goal: Any) -> tuple[np.ndarray, np.ndarray, float | None]:
    start = np.asarray(start, dtype=float).ravel()
    goal = np.asarray(goal, dtype=float).ravel()
    if start.shape != (2,) or not np.all(np.isfinite(start)):
        raise SceneError(f"expected finite [x, y], got {start.tolist()}", field="start")
    if goal.shape not in ((2,), (3,)) or not np.all(np.isfinite(goal)):
        raise SceneError(f"expected finite [x, y] or [x, y, yaw], got {goal.tolist()}",
                         field="goal")
    yaw = float(goal[2]) if goal.size == 3 else None
    return start, goal[:2].copy(), yaw


def _region(scene: Any, start: np.ndarray, goal: np.ndarray, region: Any) -> tuple:
    if region is None:
        region = scene.default_region(margin=1.0)
        if scene.bounds is None:
            # Unbounded scenes: take in start and goal with room to walk round them.
            pts = np.vstack([start, goal])
            region = (min(region[0], pts[:, 0].min() - 2.0), min(region[1], pts[:, 1].min() - 2.0),
                      max(region[2], pts[:, 0].max() + 2.0), max(region[3], pts[:, 1].max() + 2.0))
    x0, y0, x1, y1 = map(float, region)
    for name, p in (("start", start), ("goal", goal)):
        if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
            raise SceneError(f"{p.tolist()} is outside the map [{x0:.2f}, {x1:.2f}] x "
                             f"[{y0:.2f}, {y1:.2f}] m", field=name)
    return (x0, y0, x1, y1)


def _rounded(m: _RouteMap, wp: np.ndarray, speed: float, corner_radius: float | None,
             corner_shape: str, ramp_s: float, speed_profile: bool = False
             ) -> tuple[WaypointRoute, np.ndarray, np.ndarray]:
    """The route with rounded corners, halving the radius until the dog keeps its clearance;
    with its sample times and the dog's clearance at them."""
    team = m.team
    limits = SpeedLimits.for_team(team) if speed_profile else None
    radius = team_turn_radius(team, speed) if corner_radius is None else float(corner_radius)
    radius = min(radius, 1e3)
    for _ in range(6):
        # No corner tolerance: these waypoints are the planner's own, and the rounded path
        # itself is what the clearance and leader checks judge.
        route = WaypointRoute(wp, speed=speed, corner_radius=radius, corner_shape=corner_shape,
                              ramp_s=ramp_s, corner_tolerance=math.inf, speed_limits=limits)
        tt = np.linspace(0.0, route.duration, max(2, int(route.length / (0.25 * m.res)) + 1))
        clear = m.dog_clear(route.sample(tt).position)
        if np.all(clear >= team.r_dog) or radius < 1e-3:
            break
        radius *= 0.5
    return route, tt, clear
