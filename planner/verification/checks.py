"""Dense safety checks of desired and tracked motion: the verdict behind ``report.json``.

Every check runs on samples at most 0.02 s apart and, where a violation could hide between two
samples, on the motion between them (linear between samples):

- clearance of each drone's sphere (``r_drone``) to the obstacles ``>= team.clearance``: a
  capsule swept between consecutive samples, checked with FCL through the scene's
  ``CollisionWorld``. Only what can matter is computed exactly: point distances on a coarse
  pass bound the rest (a distance changes by at most the path travelled), and a segment is
  swept only when ``min(ends) - length / 2`` is below the limit or the smallest distance;
- pairwise separation of drone centres ``>= d_sep``: the exact closest approach of two
  linearly moving points between samples;
- ``lambda2`` of the Jacobian ``Q`` rebuilt from the positions of agents 2 and 3 relative to
  the dog (:func:`planner.model.formation.jacobian_from_positions`) ``>= lambda_min``, and of the
  affine Jacobian ``Q_A`` of the boundary triangle when there are interior agents;
- the dog's enclosure margin (:func:`planner.model.formation.enclosure_margin`) ``>= r_dog``;
- the flight volume (geofence) for every drone centre (the box is convex, so samples
  inside imply segments inside);
- on the desired motion, the horizontal speed and acceleration against ``v_max`` and
  ``a_max`` (a plan the drones cannot fly is not a plan);
- the tracking error of the tracked motion (reported; a violation only when a tolerance is
  given).

Consecutive samples of the same violation merge into one interval entry.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import (
    Team,
    enclosure_margin,
    jacobian_from_positions,
    strain_eigenvalues,
)
from planner.model.smoothing import VERIFY_SAMPLE_SPACING_S, desired_trajectory
from planner.validation import number as _number

__all__ = ["Violation", "Extremum", "Report", "verify", "verify_desired"]

#: Default slack on every limit, in the limit's units: absorbs round-off for shapes planned
#: exactly at a limit (a plan at ``lambda2 = 0.35`` passes ``lambda2 >= 0.35``).
DEFAULT_TOLERANCE = 1e-6


def _f(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class Violation:
    """One check failing over an interval of samples.

    Attributes
    ----------
    kind
        ``clearance`` | ``separation`` | ``lambda2`` | ``lambda2_affine`` | ``enclosure`` |
        ``geofence`` | ``speed`` | ``acceleration`` | ``tracking``.
    trajectory
        ``desired`` or ``tracked``.
    t
        Time of the worst value, s (for the swept clearance: the end of the segment nearer to
        the obstacle; for separation: the exact time of closest approach).
    agents
        Agents involved (``("q2",)``, ``("q1", "q3")``, ``("q2", "q3")`` for ``lambda2``...).
    position
        Where the worst value happened, ``(x, y, z)`` in G, m (a drone's centre; the mid-point
        of a pair; the dog on the ground for enclosure; the team's centroid for lambda2).
    value
        The worst value (m, dimensionless, m/s or m/s^2 as the kind).
    limit
        The limit it was checked against (same units).
    message
        One line for people.
    t_start, t_end
        The interval of consecutive failing samples (segments for swept checks), s.
    """

    kind: str
    trajectory: str
    t: float
    agents: tuple[str, ...]
    position: tuple[float, float, float]
    value: float
    limit: float
    message: str
    t_start: float
    t_end: float

    def __str__(self) -> str:
        return self.message

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {"kind": self.kind, "trajectory": self.trajectory, "t": self.t,
                "t_start": self.t_start, "t_end": self.t_end, "agents": list(self.agents),
                "position": list(self.position), "value": _f(self.value),
                "limit": _f(self.limit), "message": self.message}


@dataclass(frozen=True)
class Extremum:
    """Where and when a reported minimum (or maximum) happened.

    Attributes
    ----------
    value
        The extreme value.
    t
        Time, s.
    agents
        Agents involved.
    position
        ``(x, y, z)`` in G, m.
    trajectory
        ``desired`` or ``tracked``.
    obstacle
        Index of the nearest obstacle in the scene (clearance only), else ``None``.
    """

    value: float
    t: float
    agents: tuple[str, ...]
    position: tuple[float, float, float]
    trajectory: str
    obstacle: int | None = None

    def to_dict(self) -> dict[str, Any]:
        d = {"value": _f(self.value), "t": self.t, "agents": list(self.agents),
             "position": list(self.position), "trajectory": self.trajectory}
        if self.obstacle is not None:
            d["obstacle"] = self.obstacle
        return d


@dataclass(frozen=True)
class Report:
    """The verdict of :func:`verify`.

    Attributes
    ----------
    ok
        True when no check failed on any trajectory checked.
    min_clearance_m
        Smallest gap between a drone's sphere and an obstacle, m, swept between samples;
        ``None`` in free space.
    min_separation_m
        Smallest distance between two drone centres, m (closest approach between samples).
    min_lambda2
        Smallest ``lambda2`` of ``Q`` rebuilt from the positions.
    min_lambda2_affine
        Smallest ``lambda2`` of ``Q_A`` (only with interior agents), else ``None``.
    min_enclosure_margin_m
        Smallest distance of the dog to a hull edge (negative outside), m.
    min_geofence_margin_m
        Smallest distance of a drone centre inside the flight volume (negative outside), m;
        ``None`` without a volume.
    max_speed_mps, max_accel_mps2
        Largest horizontal speed and acceleration of the desired motion, m/s and m/s^2;
        ``None`` where the desired motion was not checked (``check_desired=False``).
    max_tracking_error_m
        Largest distance of a tracked drone from its reference, m; ``None`` without tracked.
    where
        For each figure above (``clearance``, ``separation``, ``lambda2``, ...), where and when
        it happened.
    violations
        Every failing check, consecutive samples merged into intervals.
    checked
        What was checked: trajectories, sample counts, largest spacing (s), limits used.
    warnings
        Findings that are not violations, e.g. a desired velocity that jumps between samples
        faster than ``a_max`` allows (a reference the drones cannot follow exactly, typically
        a route that starts or stops without a speed ramp).
    """

    ok: bool
    min_clearance_m: float | None
    min_separation_m: float
    min_lambda2: float
    min_enclosure_margin_m: float
    max_tracking_error_m: float | None
    min_lambda2_affine: float | None = None
    min_geofence_margin_m: float | None = None
    max_speed_mps: float | None = 0.0
    max_accel_mps2: float | None = 0.0
    where: dict[str, Extremum] = field(default_factory=dict)
    violations: tuple[Violation, ...] = ()
    checked: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    def violations_of(self, kind: str | Sequence[str] | None = None,
                      trajectory: str | None = None) -> list[Violation]:
        """The violations of some kinds and/or one trajectory."""
        kinds = (kind,) if isinstance(kind, str) else (tuple(kind) if kind else None)
        return [v for v in self.violations
                if (kinds is None or v.kind in kinds)
                and (trajectory is None or v.trajectory == trajectory)]

    def to_dict(self) -> dict[str, Any]:
        """The ``report.json`` fields that verification knows (DESIGN.md section 4)."""
        return {
            "ok": bool(self.ok),
            "min_clearance_m": _f(self.min_clearance_m),
            "min_separation_m": _f(self.min_separation_m),
            "min_lambda2": _f(self.min_lambda2),
            "min_enclosure_margin_m": _f(self.min_enclosure_margin_m),
            "max_tracking_error_m": _f(self.max_tracking_error_m),
            "min_lambda2_affine": _f(self.min_lambda2_affine),
            "min_geofence_margin_m": _f(self.min_geofence_margin_m),
            "max_speed_mps": _f(self.max_speed_mps),
            "max_accel_mps2": _f(self.max_accel_mps2),
            "violations": [v.to_dict() for v in self.violations],
            "where": {k: e.to_dict() for k, e in self.where.items()},
            "checked": self.checked,
            "warnings": list(self.warnings),
        }


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive ``(first, last)`` index pairs of the runs of True in a 1-D mask."""
    idx = np.nonzero(mask)[0]
    if idx.size == 0:
        return []
    breaks = np.nonzero(np.diff(idx) > 1)[0]
    starts = np.r_[idx[0], idx[breaks + 1]]
    ends = np.r_[idx[breaks], idx[-1]]
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _pos3(p: Any) -> tuple[float, float, float]:
    p = np.asarray(p, float).ravel()
    if p.size == 2:
        p = np.r_[p, 0.0]
    return (float(p[0]), float(p[1]), float(p[2]))


def _bounds_arrays(bounds: Any) -> tuple[np.ndarray, np.ndarray] | None:
    if bounds is None:
        return None
    wrong = ConfigError(f"expected a Bounds or (lower, upper), got {bounds!r}",
                        field="verify.bounds")
    if isinstance(bounds, (str, bytes)):
        raise wrong
    if hasattr(bounds, "lower") and hasattr(bounds, "upper"):
        lo, hi = bounds.lower, bounds.upper
    elif isinstance(bounds, Sequence) and len(bounds) == 2:
        lo, hi = bounds
    else:
        raise wrong
    try:
        lo = np.asarray(lo, float).ravel()
        hi = np.asarray(hi, float).ravel()
    except (TypeError, ValueError):
        raise wrong from None
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(np.r_[lo, hi])) \
            or np.any(hi <= lo):
        raise ConfigError(f"need lower (3,) < upper (3,), got {lo.tolist()} and {hi.tolist()}",
                          field="verify.bounds")
    return lo, hi


class _Collector:
    """Accumulates violations and extremes of one verification run."""

    def __init__(self, team: Team) -> None:
        self.names = team.agent_names
        self.violations: list[Violation] = []
        self.where: dict[str, Extremum] = {}
        self.best: dict[str, float] = {}

    def extreme(self, key: str, value: float, t: float, agents: tuple[str, ...], pos: Any,
                traj: str, *, largest: bool = False, obstacle: int | None = None) -> None:
        cur = self.best.get(key)
        better = cur is None or (value > cur if largest else value < cur)
        if better:
            self.best[key] = float(value)
            self.where[key] = Extremum(float(value), float(t), agents, _pos3(pos), traj,
                                       obstacle)

    def add_runs(self, kind: str, traj: str, t0: np.ndarray, t1: np.ndarray,
                 values: np.ndarray, bad: np.ndarray, limit: float, agents: tuple[str, ...],
                 where_t: np.ndarray, where_pos: np.ndarray, describe: str, unit: str,
                 *, largest: bool = False) -> None:
        """One violation per run of ``bad`` (1-D over samples or segments)."""
        for a, b in _runs(bad):
            seg = values[a:b + 1]
            k = a + int(np.argmax(seg) if largest else np.argmin(seg))
            cmp = ">" if largest else "<"
            msg = (f"{traj} {describe} {values[k]:.3f}{unit} {cmp} {limit:.3f}{unit}"
                   f" for {', '.join(agents)} at t = {where_t[k]:.2f} s"
                   f" (from {t0[a]:.2f} to {t1[b]:.2f} s)")
            self.violations.append(Violation(kind, traj, float(where_t[k]), agents,
                                             _pos3(where_pos[k]), float(values[k]),
                                             float(limit), msg, float(t0[a]), float(t1[b])))


# ----------------------------------------------------------------------------------------------
# the checks of one trajectory
# ----------------------------------------------------------------------------------------------
#: Spacing of the first, coarse pass of point distances in the clearance check, s.
COARSE_PASS_S = 0.2
#: How far past the limit the outlines' bounds are searched without the exact minimum, m.
_PLANAR_SPARE_M = 0.05


def _clearance_profile(world: Any, P: np.ndarray, radius: float, limit: float,
                       dt: float, exact_minimum: bool = True
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Swept clearance of every segment, exact wherever it can matter.

    Every sample and segment gets a lower bound: from the obstacles' outlines in the plane
    where the world has them (:meth:`environments.collision.CollisionWorld.
    planar_lower_bounds`: the distance itself beside vertical walls, so a plan that keeps
    clear needs almost no FCL query), else from exact point distances at every
    ``COARSE_PASS_S`` (a distance changes by at most the path length travelled). Samples, and
    then segments, are evaluated exactly (FCL point distances, swept capsules) only where
    their lower bound is below ``reach = max(limit, smallest exact distance)``. Everything
    else provably stays above both the limit and the minimum, so the minimum and every
    violation are exact.
    Without ``exact_minimum``, ``reach = limit``: every violation is still exact, and the
    minimum is exact where it is below the limit, else a lower bound at or above it (a
    trajectory that keeps well clear, as along a corridor's walls, then needs few queries).

    Returns
    -------
    swept
        ``(T-1, N)``: swept clearance where it can matter, a lower bound above ``reach``
        elsewhere, m.
    ends
        ``(T-1, N)``: index ``0``/``1`` of the segment end nearer to an obstacle.
    obstacle
        ``(T, N)``: nearest obstacle at exactly evaluated samples, -1 elsewhere.
    """
    T, N, _ = P.shape
    d = np.full((T, N), np.inf)
    obst = np.full((T, N), -1, dtype=int)
    exact = np.zeros((T, N), bool)

    def evaluate(mask: np.ndarray) -> None:
        kk, ii = np.nonzero(mask & ~exact)
        if kk.size:
            res = world.distance(P[kk, ii], radius)
            d[kk, ii] = res.distance
            obst[kk, ii] = res.obstacle
            exact[kk, ii] = True

    def reach() -> float:
        if exact_minimum and exact.any():
            return max(limit, float(np.min(d[exact])))
        return limit

    step = np.linalg.norm(np.diff(P, axis=0), axis=-1)                   # (T-1, N)
    planar = getattr(world, "planar_lower_bounds", None)
    if planar is not None:
        found = _outline_bounds(planar, P, radius, limit, exact_minimum, evaluate, exact,
                                reach)
        if found is not None:
            lower, segments = found
            lower = np.where(exact, d, lower)
            return _swept_profile(world, P, radius, step, lower, reach(), evaluate, exact, d,
                                  obst, segments)
    arc = np.vstack([np.zeros((1, N)), np.cumsum(step, axis=0)])          # (T, N)
    stride = max(1, int(round(COARSE_PASS_S / max(dt, 1e-9))))
    coarse = np.zeros(T, bool)
    coarse[::stride] = True
    coarse[-1] = True
    evaluate(np.broadcast_to(coarse[:, None], (T, N)))
    ci = np.nonzero(coarse)[0]
    k = np.arange(T)
    left = ci[np.searchsorted(ci, k, side="right") - 1]
    right = ci[np.minimum(np.searchsorted(ci, k, side="left"), ci.size - 1)]
    # 1-Lipschitz bound of the distance along the path, less a millimetre of slack against
    # FCL's own tolerance (more exact queries near the threshold, never a missed one)
    lower = np.maximum(d[left] - (arc - arc[left]), d[right] - (arc[right] - arc)) - 1e-3
    lower = np.where(exact, d, lower)
    evaluate(lower < reach())
    lower = np.where(exact, d, lower)
    return _swept_profile(world, P, radius, step, lower, reach(), evaluate, exact, d, obst)


def _outline_bounds(planar: Any, P: np.ndarray, radius: float, limit: float,
                    exact_minimum: bool, evaluate: Any, exact: np.ndarray, reach: Any
                    ) -> tuple[np.ndarray, Any] | None:
    """:func:`_clearance_profile`'s samples bounded by the world's planar outlines
    (``planar``, :meth:`environments.collision.CollisionWorld.planar_lower_bounds`) and
    evaluated exactly where they can be below ``reach()``; returns the samples' bounds
    ``(T, N)`` and the segments' bound function for :func:`_swept_profile`, or ``None`` when
    the world has no outlines."""
    T, N, _ = P.shape
    # the bounds are searched only a little past the limit (among many obstacles the
    # searches stop there); an exact minimum above that searches again up to it
    within = limit + _PLANAR_SPARE_M

    def outlines(within: float) -> np.ndarray | None:
        # less a millimetre of slack against FCL's own tolerance (more exact queries near
        # the threshold, never a missed one)
        b = planar(P.reshape(-1, 3), None, radius, within)
        return None if b is None else b.reshape(T, N) - 1e-3

    def segments(kk: np.ndarray, ii: np.ndarray, reach: float) -> np.ndarray:
        return planar(P[kk, ii], P[kk + 1, ii], radius, reach + _PLANAR_SPARE_M) - 1e-3

    lower = outlines(within)
    if lower is None:
        return None
    evaluate(lower < limit)
    if exact_minimum:
        # from the sample that can be nearest, every sample that can be below the smallest
        # exact distance so far, until none is left
        if not exact.any():
            if float(np.min(lower)) >= within - 1e-3 - 1e-9:
                # every sample is past the search: the nearest one is found with the bounds
                # searched without end
                within = math.inf
                lower = outlines(within)
            k, i = np.unravel_index(int(np.argmin(lower)), lower.shape)
            one = np.zeros((T, N), bool)
            one[k, i] = True
            evaluate(one)
        if reach() + 1e-3 >= within:
            within = reach() + _PLANAR_SPARE_M
            lower = outlines(within)
        while np.any((lower < reach()) & ~exact):
            evaluate(lower < reach())
    return lower, segments


def _swept_profile(world: Any, P: np.ndarray, radius: float, step: np.ndarray,
                   lower: np.ndarray, reach: float, evaluate: Any, exact: np.ndarray,
                   d: np.ndarray, obst: np.ndarray, segments: Any = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The segments' part of :func:`_clearance_profile`: a segment's bound is its ends'
    ``lower`` (``(T, N)``, m) less half its length, raised where that is at most ``reach`` by
    ``segments(kk, ii, reach)`` (the outlines' bounds of those segments) when given; swept
    exactly (FCL capsules) wherever it stays at most ``reach``."""
    T, N = lower.shape
    seg_lower = np.minimum(lower[:-1], lower[1:]) - 0.5 * step
    if segments is not None:
        kk, ii = np.nonzero(seg_lower <= reach)
        if kk.size:
            seg_lower[kk, ii] = np.maximum(seg_lower[kk, ii], segments(kk, ii, reach))
    cand = seg_lower <= reach
    both = np.zeros((T, N), bool)
    both[:-1] |= cand
    both[1:] |= cand
    evaluate(both)
    lower = np.where(exact, d, lower)
    swept = np.maximum(seg_lower, np.minimum(lower[:-1], lower[1:]) - 0.5 * step)
    if np.any(cand):
        kk, ii = np.nonzero(cand)
        swept[kk, ii] = world.swept_distance(P[kk, ii], P[kk + 1, ii], radius)
    ends = np.where(lower[:-1] <= lower[1:], 0, 1)
    return swept, ends, obst


def _check_clearance(col: _Collector, team: Team, world: Any, traj: str, t: np.ndarray,
                     P: np.ndarray, tol: float, exact_minimum: bool = True) -> None:
    T, N, _ = P.shape
    limit = team.clearance
    dt = float(np.median(np.diff(t))) if T > 1 else VERIFY_SAMPLE_SPACING_S
    swept, near_end, obstacle = _clearance_profile(world, P, team.r_drone, limit - tol, dt,
                                                   exact_minimum)
    for i in range(N):
        k_end = np.arange(T - 1) + near_end[:, i]
        where_t = t[k_end]
        where_p = P[k_end, i]
        j = int(np.argmin(swept[:, i]))
        col.extreme("clearance", float(swept[j, i]), float(where_t[j]), (col.names[i],),
                    where_p[j], traj, obstacle=int(obstacle[k_end[j], i]))
        bad = swept[:, i] < limit - tol
        col.add_runs("clearance", traj, t[:-1], t[1:], swept[:, i], bad, limit,
                     (col.names[i],), where_t, where_p, "clearance to obstacles", " m")


def _check_separation(col: _Collector, team: Team, traj: str, t: np.ndarray, P: np.ndarray,
                      tol: float) -> None:
    N = P.shape[1]
    ii, jj = np.triu_indices(N, k=1)
    r = P[:, ii, :] - P[:, jj, :]                                        # (T, P, 3)
    r0, r1 = r[:-1], r[1:]
    dr = r1 - r0
    den = np.sum(dr * dr, axis=-1)
    s = np.clip(-np.sum(r0 * dr, axis=-1) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)
    s = np.where(den > 0.0, s, 0.0)
    closest = np.linalg.norm(r0 + s[..., None] * dr, axis=-1)           # (T-1, P)
    tc = t[:-1, None] + s * np.diff(t)[:, None]
    mid = 0.5 * (P[:, ii, :] + P[:, jj, :])
    midc = mid[:-1] + s[..., None] * (mid[1:] - mid[:-1])
    limit = team.d_sep
    for p in range(ii.size):
        agents = (col.names[ii[p]], col.names[jj[p]])
        k = int(np.argmin(closest[:, p]))
        col.extreme("separation", float(closest[k, p]), float(tc[k, p]), agents, midc[k, p],
                    traj)
        bad = closest[:, p] < limit - tol
        col.add_runs("separation", traj, t[:-1], t[1:], closest[:, p], bad, limit, agents,
                     tc[:, p], midc[:, p], "separation", " m")


def _affine_jacobian_from_positions(team: Team, P: np.ndarray, dog: np.ndarray,
                                    heading: np.ndarray) -> np.ndarray:
    """``Q_A = [s2 - s1, s3 - s1] [s20 - s10, s30 - s10]^-1`` in L, shape ``(T, 2, 2)``."""
    c, s = np.cos(heading), np.sin(heading)
    rel = P[:, :3, :2] - dog[:, None, :]
    lx = c[:, None] * rel[..., 0] + s[:, None] * rel[..., 1]
    ly = -s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]
    E = np.stack([np.stack([lx[:, 1] - lx[:, 0], lx[:, 2] - lx[:, 0]], -1),
                  np.stack([ly[:, 1] - ly[:, 0], ly[:, 2] - ly[:, 0]], -1)], -2)
    s0 = team.reference_positions()
    E0 = np.column_stack([s0[1] - s0[0], s0[2] - s0[0]])
    return E @ np.linalg.inv(E0)


def _check_shape(col: _Collector, team: Team, traj: str, t: np.ndarray, P: np.ndarray,
                 dog: np.ndarray, heading: np.ndarray, tol: float) -> None:
    centroid = P.mean(axis=1)
    lam2 = strain_eigenvalues(jacobian_from_positions(team, P, dog, heading))[1]
    k = int(np.argmin(lam2))
    col.extreme("lambda2", float(lam2[k]), float(t[k]), ("q2", "q3"), centroid[k], traj)
    col.add_runs("lambda2", traj, t, t, lam2, lam2 < team.lambda_min - tol, team.lambda_min,
                 ("q2", "q3"), t, centroid, "lambda2 of Q", "")
    if team.interior:
        lam2a = strain_eigenvalues(_affine_jacobian_from_positions(team, P, dog, heading))[1]
        k = int(np.argmin(lam2a))
        col.extreme("lambda2_affine", float(lam2a[k]), float(t[k]), ("q1", "q2", "q3"),
                    centroid[k], traj)
        col.add_runs("lambda2_affine", traj, t, t, lam2a, lam2a < team.lambda_min - tol,
                     team.lambda_min, ("q1", "q2", "q3"), t, centroid, "lambda2 of Q_A", "")
    margin = enclosure_margin(P, dog)
    dog3 = np.column_stack([dog, np.zeros(len(dog))])
    k = int(np.argmin(margin))
    col.extreme("enclosure", float(margin[k]), float(t[k]), ("q1", "q2", "q3"), dog3[k], traj)
    col.add_runs("enclosure", traj, t, t, margin, margin < team.r_dog - tol, team.r_dog,
                 ("q1", "q2", "q3"), t, dog3, "enclosure margin of the dog", " m")


def _check_geofence(col: _Collector, traj: str, t: np.ndarray, P: np.ndarray,
                    box: tuple[np.ndarray, np.ndarray], tol: float) -> None:
    lo, hi = box
    margin = np.min(np.minimum(P - lo, hi - P), axis=-1)                # (T, N)
    for i in range(P.shape[1]):
        k = int(np.argmin(margin[:, i]))
        col.extreme("geofence", float(margin[k, i]), float(t[k]), (col.names[i],), P[k, i],
                    traj)
        col.add_runs("geofence", traj, t, t, margin[:, i], margin[:, i] < -tol, 0.0,
                     (col.names[i],), t, P[:, i], "margin inside the flight volume", " m")


def _check_limits(col: _Collector, team: Team, traj: str, t: np.ndarray, P: np.ndarray,
                  V: np.ndarray, A: np.ndarray, tol: float) -> None:
    speed = np.hypot(V[..., 0], V[..., 1])
    acc = np.hypot(A[..., 0], A[..., 1])
    for key, series, limit, what, unit in (("speed", speed, team.v_max, "horizontal speed",
                                            " m/s"),
                                           ("acceleration", acc, team.a_max,
                                            "horizontal acceleration", " m/s^2")):
        for i in range(P.shape[1]):
            k = int(np.argmax(series[:, i]))
            col.extreme(key, float(series[k, i]), float(t[k]), (col.names[i],), P[k, i], traj,
                        largest=True)
            col.add_runs(key, traj, t, t, series[:, i], series[:, i] > limit + tol, limit,
                         (col.names[i],), t, P[:, i], what, unit, largest=True)


# ----------------------------------------------------------------------------------------------
# entry points
# ----------------------------------------------------------------------------------------------
def _dense_desired(team: Team, desired: Any) -> Any:
    t = np.asarray(desired.t, float)
    if t.size >= 2 and float(np.max(np.diff(t))) <= VERIFY_SAMPLE_SPACING_S + 1e-9:
        return desired
    plan, route = getattr(desired, "plan", None), getattr(desired, "route", None)
    if plan is None or route is None:
        raise ConfigError(f"samples are up to {float(np.max(np.diff(t))):.3f} s apart; "
                          f"verification needs at most {VERIFY_SAMPLE_SPACING_S} s (or a desired "
                          "trajectory that knows its plan and route to resample)",
                          field="desired.t")
    return desired_trajectory(team, plan, route, dt=VERIFY_SAMPLE_SPACING_S, t_end=float(t[-1]))


def _world(scene: Any) -> Any:
    if scene is None:
        return None
    world = getattr(scene, "world", None)
    if world is None or getattr(world, "is_empty", False):
        return None
    return world


def verify(team: Team, scene: Any, desired: Any, tracked: Any = None, *, bounds: Any = None,
           tolerance: float = DEFAULT_TOLERANCE,
           tracking_tolerance_m: float | None = None, exact_minimum: bool = True,
           check_desired: bool = True) -> Report:
    """Check the desired (and tracked) motion densely and say whether it is safe.

    Parameters
    ----------
    team
        Limits: ``r_drone``, ``clearance``, ``d_sep``, ``lambda_min``, ``r_dog``, ``v_max``,
        ``a_max``.
    scene
        An :class:`environments.scene.Scene` (``world``, ``bounds``) or ``None`` (free space).
    desired
        A :class:`planner.model.smoothing.DesiredTrajectory`. Samples more than 0.02 s apart are
        resampled from its plan and route.
    tracked
        A :class:`planner.simulate.closed_loop.TrackedTrajectory` or ``None``. Its samples must be
        at most 0.02 s apart. Tracking error is measured against its ``reference_positions`` (the
        plan around the dog as flown) when present, else against the desired positions.
    bounds
        The flight volume: a ``Bounds`` (``lower``, ``upper``) or ``(lower (3,), upper (3,))``;
        default ``scene.bounds``.
    tolerance
        Slack on every limit (round-off of plans made exactly at a limit), limit's units.
    tracking_tolerance_m
        If given, a tracking error above it is a violation, m.
    exact_minimum
        Compute the smallest obstacle clearance exactly (default). ``False`` is for a
        caller that needs only the verdict and the violations (an optimiser's loop): both
        stay exact, and ``min_clearance_m`` is exact where it is below the limit, else a
        lower bound at or above it, for far fewer FCL queries along clear stretches.
    check_desired
        Check the desired motion too (default). ``False`` checks the tracked motion and the
        tracking error only, for a caller that has just verified the same desired motion
        (the tracker tube): the report's extremes are then the tracked flight's, and its
        speed and acceleration ``None``. Needs ``tracked``.

    Returns
    -------
    Report

    Raises
    ------
    ConfigError
        Samples too far apart, bad bounds, mismatched shapes.
    """
    tol = _number("verify.tolerance", tolerance, nonnegative=True)
    if not check_desired and tracked is None:
        raise ConfigError("nothing to check: the desired motion left out and no tracked one "
                          "given", field="verify.check_desired")
    desired = _dense_desired(team, desired)
    world = _world(scene)
    box = _bounds_arrays(bounds if bounds is not None else getattr(scene, "bounds", None))
    col = _Collector(team)
    trajs = _trajectories(team, desired, tracked)
    samples = {}
    for label, t, P, dog, heading in trajs:
        if label == "desired" and not check_desired:
            continue
        if world is not None:
            _check_clearance(col, team, world, label, t, P, tol, exact_minimum)
        _check_separation(col, team, label, t, P, tol)
        _check_shape(col, team, label, t, P, dog, heading, tol)
        if box is not None:
            _check_geofence(col, label, t, P, box, tol)
        samples[label] = int(t.size)
    warnings: list[str] = []
    if check_desired:
        _check_limits(col, team, "desired", trajs[0][1], trajs[0][2],
                      np.asarray(desired.motion.velocities),
                      np.asarray(desired.motion.accelerations), tol)
        warnings = _velocity_steps(team, col.names, trajs[0][1],
                                   np.asarray(desired.motion.velocities))
    max_err = None
    if tracked is not None:
        max_err = _check_tracking(col, desired, tracked, trajs[1][1], trajs[1][2], tol,
                                  tracking_tolerance_m)

    b = col.best
    violations = sorted(col.violations, key=lambda v: (v.t_start, v.kind, v.agents))
    checked = {"trajectories": list(samples), "samples": samples,
               "max_spacing_s": float(max(np.max(np.diff(t)) for label, t, *_ in trajs
                                        if label in samples)),
               "obstacles": world is not None, "geofence": box is not None,
               "exact_min_clearance": bool(exact_minimum),
               "limits": {"clearance_m": team.clearance, "r_drone_m": team.r_drone,
                          "d_sep_m": team.d_sep, "lambda_min": team.lambda_min,
                          "r_dog_m": team.r_dog, "v_max_mps": team.v_max,
                          "a_max_mps2": team.a_max, "tolerance": tol,
                          "tracking_tolerance_m": tracking_tolerance_m}}
    return Report(ok=not violations, min_clearance_m=b.get("clearance"),
                  min_separation_m=b["separation"], min_lambda2=b["lambda2"],
                  min_enclosure_margin_m=b["enclosure"], max_tracking_error_m=max_err,
                  min_lambda2_affine=b.get("lambda2_affine"),
                  min_geofence_margin_m=b.get("geofence"), max_speed_mps=b.get("speed"),
                  max_accel_mps2=b.get("acceleration"), where=dict(col.where),
                  violations=tuple(violations), checked=checked, warnings=tuple(warnings))


def _trajectories(team: Team, desired: Any, tracked: Any) -> list[tuple[Any, ...]]:
    """``(label, t (T,), positions (T, N, 3), dog (T, 2), heading (T,))`` of each motion.

    Raises
    ------
    ConfigError
        Tracked samples too far apart, a wrong shape, or a non-finite value (NaN compares
        false with every limit: it would pass every check silently).
    """
    n = team.n_agents
    trajs = [("desired", np.asarray(desired.t, float), np.asarray(desired.motion.positions),
              np.asarray(desired.dog.position), np.asarray(desired.dog.heading))]
    if tracked is not None:
        tt = np.asarray(tracked.t, float)
        if tt.size < 2 or float(np.max(np.diff(tt))) > VERIFY_SAMPLE_SPACING_S + 1e-9:
            raise ConfigError(f"tracked samples must be at most {VERIFY_SAMPLE_SPACING_S} s apart",
                              field="tracked.t")
        trajs.append(("tracked", tt, np.asarray(tracked.positions),
                      np.asarray(tracked.dog_position), np.asarray(tracked.dog_heading)))
    for label, t, P, dog, heading in trajs:
        if P.ndim != 3 or P.shape[1:] != (n, 3) or P.shape[0] != t.size:
            raise ConfigError(f"expected positions of shape ({t.size}, {n}, 3), got {P.shape}",
                              field=f"{label}.positions")
        for what, arr in (("positions", P), ("dog position", dog), ("dog heading", heading)):
            if not np.all(np.isfinite(arr)):
                rows = ~np.isfinite(np.asarray(arr).reshape(t.size, -1))
                k = int(np.nonzero(rows.any(axis=1))[0][0])
                raise ConfigError(f"non-finite {what} at t = {t[k]:.2f} s: nothing to verify",
                                  field=f"{label}.{what.replace(' ', '_')}")
    return trajs


def _check_tracking(col: _Collector, desired: Any, tracked: Any, tt: np.ndarray, P: np.ndarray,
                    tol: float, tracking_tolerance_m: float | None) -> float:
    """Record the tracking error (and its violations); the largest error, m.

    The error is measured against the tracked run's ``reference_positions`` (the plan around
    the dog as flown) when present, else against the desired positions.
    """
    ref = getattr(tracked, "reference_positions", None)
    if ref is None:
        dp = np.asarray(desired.motion.positions)
        flat = dp.reshape(dp.shape[0], -1)
        ref = np.stack([np.interp(tt, desired.t, c) for c in flat.T], -1).reshape(P.shape)
    err = np.linalg.norm(P - np.asarray(ref), axis=-1)             # (T, N)
    k, i = np.unravel_index(int(np.argmax(err)), err.shape)
    max_err = float(err[k, i])
    col.extreme("tracking", max_err, float(tt[k]), (col.names[i],), P[k, i], "tracked",
                largest=True)
    if tracking_tolerance_m is not None:
        lim = float(tracking_tolerance_m)
        for j in range(P.shape[1]):
            col.add_runs("tracking", "tracked", tt, tt, err[:, j], err[:, j] > lim + tol,
                         lim, (col.names[j],), tt, P[:, j], "tracking error", " m",
                         largest=True)
    return max_err


def _velocity_steps(team: Team, names: tuple[str, ...], t: np.ndarray,
                    V: np.ndarray) -> list[str]:
    """Where the desired horizontal velocity changes faster between samples than ``a_max``.

    The analytic accelerations can miss such steps (a route that starts walking at full speed
    has zero acceleration everywhere and a velocity jump at its start).
    """
    dv = np.linalg.norm(np.diff(V[..., :2], axis=0), axis=-1) / np.diff(t)[:, None]  # (T-1, N)
    bad = dv > team.a_max * (1.0 + 1e-6)
    out = []
    for a, b in _runs(bad.any(axis=1)):
        k, i = np.unravel_index(int(np.argmax(dv[a:b + 1])), dv[a:b + 1].shape)
        out.append(f"desired velocity of {names[i]} jumps at t = {t[a + k]:.2f} s "
                   f"({dv[a + k, i]:.2f} m/s^2 between samples > a_max {team.a_max:.2f}): "
                   "not exactly trackable")
    return out


def verify_desired(team: Team, scene: Any, desired: Any, *, bounds: Any = None,
                   tolerance: float = DEFAULT_TOLERANCE, exact_minimum: bool = True) -> Report:
    """The checks of :func:`verify` on the desired motion only (the optimiser's loop).

    Each violation carries its interval (``t_start``, ``t_end``), the agents and the place, so
    a caller can tighten its problem there; :meth:`Report.violations_of` filters by kind.
    """
    return verify(team, scene, desired, None, bounds=bounds, tolerance=tolerance,
                  exact_minimum=exact_minimum)
