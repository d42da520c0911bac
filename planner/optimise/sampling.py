"""A sampling-based peer: OMPL over the route's progress and the four design variables.

This is what a user might pick instead of the NLP: a geometric planner from OMPL (the ``ompl``
package) in a 5-D state space ``(u, l2, l3, theta2, theta3)``, where ``u`` is the dog's
progress along its route (``u = v_ref t``: metres of nominal walking times
``OMPLSettings.time_weight``) and the other four are the design variables.

* A state is valid when its shape is admissible (bounds, ``theta2 < theta3``, ``lambda2 >=
  lambda_min``, ``det Q > 0``, enclosure, separation:
  :func:`planner.optimise.limits.admissible_margin`)
  and every drone, placed with that shape around the dog at time ``u / v_ref``, keeps
  ``r_drone + clearance + clearance_margin_m`` from the obstacles (FCL, through the scene's
  :class:`environments.collision.CollisionWorld`) and stays inside the flight volume as the
  NLP keeps it: its centre :data:`planner.optimise.problem.FENCE_INSET_M` inside the sides,
  its sphere above the floor and below the ceiling.
* A motion is valid only forward in time (``u`` strictly increasing: the dog does not wait for
  the team), when no drone's local displacement asks for more than the speed the drones have
  left after following the dog, and when the states interpolated along it are valid. This is a
  directed motion validator, so bidirectional planners (RRT-Connect) connect trees correctly.

The solution path is shortcut by OMPL's simplifier, turned into knots, joined by quintic
segments (:class:`planner.model.smoothing.SmoothedPlan`, PCHIP rates: no overshoot between knots)
and
verified densely; ``success`` is that verdict, nothing less.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import Team, global_positions, local_positions
from planner.optimise.limits import admissible_margin
from planner.optimise.shape_search import volume_spare
from planner.results import PlanResult

__all__ = ["OMPLSettings", "FormationValidity", "plan", "plan_scenario", "OMPL_ALGORITHMS"]

#: OMPL geometric planners this module can use, by the name accepted in :class:`OMPLSettings`.
OMPL_ALGORITHMS: tuple[str, ...] = ("RRTConnect", "RRT", "KPIECE1", "BKPIECE1", "LBKPIECE1",
                                    "PRM")


@dataclass(frozen=True)
class OMPLSettings:
    """Settings of the OMPL peer.

    Attributes
    ----------
    time_budget_s
        Wall time OMPL may spend searching for one query, s (> 0).
    planner
        One of :data:`OMPL_ALGORITHMS` (OMPL's geometric planners; this project's planners
        are in :mod:`planner.planners`).
    range_m
        Longest motion the tree adds at once, in state units (m, rad), > 0.
    resolution_m
        Largest displacement of any drone (in G, including the dog's walking) between two
        states checked along a motion, m, > 0.
    time_weight
        Metres of state-space distance per metre the dog walks nominally (> 0): below 1 a
        motion of ``range_m`` covers more of the route, so fewer tree nodes are needed to
        cross a passage while the shape-space metric is unchanged.
    clearance_margin_m
        Extra distance kept from obstacles during the search, m (>= 0): room for the smoothing
        between knots and for tracking error.
    theta_span_rad
        Half-width of the sampled range of ``theta2`` and ``theta3`` around their reference
        values, rad, in (0, pi].
    rate_safety
        A motion may ask for at most ``1 / rate_safety`` of the local speed the drones have
        left after following the dog (>= 1).
    simplify_s
        Time for OMPL's path simplifier, s (>= 0; 0 skips it).
    knot_spacing_s
        Longest time between two knots after the path is subdivided, s (> 0).
    seed
        Seed of OMPL's random number generator (integer >= 0).
    """

    time_budget_s: float = 5.0
    planner: str = "RRTConnect"
    range_m: float = 0.5
    resolution_m: float = 0.05
    time_weight: float = 0.25
    clearance_margin_m: float = 0.03
    theta_span_rad: float = 0.8
    rate_safety: float = 1.5
    simplify_s: float = 0.5
    knot_spacing_s: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("time_budget_s", "range_m", "resolution_m", "time_weight",
                     "clearance_margin_m", "theta_span_rad", "rate_safety", "simplify_s",
                     "knot_spacing_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"expected a finite number, got {v!r}", field=f"ompl.{name}")
        for name in ("time_budget_s", "range_m", "resolution_m", "time_weight",
                     "knot_spacing_s"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"must be > 0, got {getattr(self, name)!r}",
                                  field=f"ompl.{name}")
        for name in ("clearance_margin_m", "simplify_s"):
            if getattr(self, name) < 0.0:
                raise ConfigError(f"must be >= 0, got {getattr(self, name)!r}",
                                  field=f"ompl.{name}")
        if not 0.0 < self.theta_span_rad <= math.pi:
            raise ConfigError(f"must be in (0, pi], got {self.theta_span_rad!r}",
                              field="ompl.theta_span_rad")
        if self.rate_safety < 1.0:
            raise ConfigError(f"must be >= 1, got {self.rate_safety!r}", field="ompl.rate_safety")
        if self.planner not in OMPL_ALGORITHMS:
            raise ConfigError(f"unknown OMPL planner '{self.planner}', expected one of "
                              f"{', '.join(OMPL_ALGORITHMS)}", field="ompl.planner")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"expected an integer >= 0, got {self.seed!r}", field="ompl.seed")


class FormationValidity:
    """Validity of states and directed motions in ``(u, l2, l3, theta2, theta3)``.

    Pure NumPy and FCL; OMPL calls it through thin adapters, and the tests call it directly.

    Parameters
    ----------
    scenario
        ``scene`` (or ``None``), ``route``, ``team``.
    settings
        The peer's settings.
    """

    def __init__(self, scenario: Any, settings: OMPLSettings) -> None:
        self.team: Team = scenario.team
        self.scene = scenario.scene
        self.route = scenario.route
        self.settings = settings
        self.duration = float(self.route.duration)
        t = np.linspace(0.0, self.duration, 400)
        st = self.route.sample(t)
        walked = float(np.sum(np.linalg.norm(np.diff(st.position, axis=0), axis=1)))
        #: Progress-coordinate units per second: ``u = v_ref t``.
        self.v_ref = settings.time_weight * (max(walked / self.duration, 0.05)
                                             if self.duration > 0 else 1.0)
        dog_speed = float(np.max(np.linalg.norm(st.velocity, axis=1)))
        self.dog_speed = dog_speed
        turn = float(np.max(np.abs(st.heading_rate)))
        # What the drones have left for deforming after following the dog (and its turning,
        # which moves a drone at reach l1_0 by turn * l1_0).
        reach = max(self.team.l1_0, self.team.l0)
        self._turn_reach = turn * reach
        self.v_local = (self.team.v_max - dog_speed - turn * reach) / settings.rate_safety
        self.min_distance = self.team.min_obstacle_distance + settings.clearance_margin_m
        self.n_states = 0
        self.n_motions = 0
        self._aabb_lo = self._aabb_hi = None
        if self.scene is not None and not self.scene.world.is_empty:
            boxes = [s.aabb for s in self.scene.world.solids]
            self._aabb_lo = np.array([b[0] for b in boxes], dtype=float)
            self._aabb_hi = np.array([b[1] for b in boxes], dtype=float)

    @property
    def u_end(self) -> float:
        """Progress coordinate at the end of the route."""
        return self.duration * self.v_ref

    def states_valid(self, X: np.ndarray) -> np.ndarray:
        """Validity of states, shape ``(K, 5)`` -> bool ``(K,)``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        self.n_states += len(X)
        ok = (X[:, 0] >= -1e-9) & (X[:, 0] <= self.u_end + 1e-9)
        ok &= admissible_margin(self.team, X[:, 1:5]) >= 0.0
        if not np.any(ok) or self.scene is None:
            return ok
        idx = np.nonzero(ok)[0]
        t = np.clip(X[idx, 0] / self.v_ref, 0.0, self.duration)
        dog = self.route.sample(t)
        P = global_positions(self.team, X[idx, 1:5], dog.position, dog.heading)
        flat = P.reshape(-1, 3)
        bounds = getattr(self.scene, "bounds", None)
        good = np.ones(len(flat), dtype=bool)
        if bounds is not None:
            # As the NLP's rows and the verification: the sides hold drone centres
            # FENCE_INSET_M inside; the floor and the ceiling are physical, a radius away.
            good &= volume_spare(bounds, flat[:, :2]) >= 0.0
            z = flat[:, 2]
            good &= np.minimum(z - bounds.lower[2], bounds.upper[2] - z) >= self.team.r_drone
        world = self.scene.world
        if not world.is_empty:
            rows = np.nonzero(good)[0]
            if rows.size and self._aabb_lo is not None:
                # A solid lies inside its bounding box, so a point far enough from every box is
                # far enough from every solid; only the others need an FCL query.
                gap = np.maximum(np.maximum(self._aabb_lo[None] - flat[rows, None],
                                            flat[rows, None] - self._aabb_hi[None]), 0.0)
                far = np.min(np.linalg.norm(gap, axis=-1), axis=1) >= self.min_distance
                rows = rows[~far]
            if rows.size:
                d = world.distance(flat[rows], self.team.r_drone).distance
                good[rows] = d >= self.settings.clearance_margin_m + self.team.clearance
        ok[idx] = good.reshape(len(idx), -1).all(axis=1)
        return ok

    def motion_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Validity of the straight motion from state ``a`` to state ``b`` (each ``(5,)``)."""
        self.n_motions += 1
        du = float(b[0] - a[0])
        if du <= 0.0:
            return False
        dt = du / self.v_ref
        la = local_positions(self.team, np.asarray(a[1:5], float)[None])[0]
        lb = local_positions(self.team, np.asarray(b[1:5], float)[None])[0]
        local = float(np.max(np.linalg.norm(lb - la, axis=1)))
        if local > self.v_local * dt:
            return False
        # The angular design variables move a drone by at most l0 per radian.
        ang = self.team.l0 * float(np.max(np.abs(b[3:5] - a[3:5])))
        travel = self.dog_speed * dt + max(local, ang) + self._turn_reach * dt
        # The end state first: most rejected motions end in an invalid state.
        if not self.states_valid(np.asarray(b, float)[None])[0]:
            return False
        n = max(1, int(math.ceil(travel / self.settings.resolution_m)))
        if n == 1:
            return True
        f = np.linspace(0.0, 1.0, n + 1)[1:-1, None]
        return bool(np.all(self.states_valid(a[None] + f * (b - a)[None])))


def _ompl_modules() -> tuple[Any, Any, Any]:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    return ob, og, ou


def _failed(status: str, reason: str, t0: float, stats: dict[str, Any]) -> PlanResult:
    return PlanResult(success=False, status=status, planner="ompl", plan=None,
                      solve_time_s=time.perf_counter() - t0, reason=reason, stats=stats)


def _knots_from_path(states: np.ndarray, validity: FormationValidity,
                     spacing_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Knot times and ``(K, 5)`` design values along a piecewise-linear path in state space."""
    t = states[:, 0] / validity.v_ref
    t[0], t[-1] = 0.0, validity.duration
    out_t, out_x = [t[0]], [states[0, 1:5]]
    for k in range(1, len(states)):
        n = max(1, int(math.ceil((t[k] - t[k - 1]) / spacing_s)))
        for j in range(1, n + 1):
            f = j / n
            out_t.append(t[k - 1] + f * (t[k] - t[k - 1]))
            out_x.append(states[k - 1, 1:5] + f * (states[k, 1:5] - states[k - 1, 1:5]))
    X = np.array(out_x)
    z = np.full((len(X), 1), validity.team.z_d)
    return np.array(out_t), np.hstack([X, z])


def _setup(scenario: Any, settings: OMPLSettings, val: FormationValidity
           ) -> tuple[Any, Any, Any]:
    """OMPL's ``SimpleSetup`` over ``(u, l2, l3, theta2, theta3)`` with this module's directed
    motion validator and state checker; returns it, the space and the validator (which the
    caller keeps alive: OMPL holds only a raw pointer to it)."""
    ob, og, _ = _ompl_modules()
    team = scenario.team
    space = ob.RealVectorStateSpace(5)
    bounds = ob.RealVectorBounds(5)
    span = settings.theta_span_rad
    lows = [0.0, team.l_min, team.l_min, team.theta2_0 - span, team.theta3_0 - span]
    highs = [val.u_end, team.l0, team.l0, team.theta2_0 + span, team.theta3_0 + span]
    for k, (lo, hi) in enumerate(zip(lows, highs, strict=True)):
        bounds.setLow(k, lo)
        bounds.setHigh(k, hi)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()

    class _Motion(ob.MotionValidator):
        def checkMotion(self, s1: Any, s2: Any, *rest: Any) -> bool:  # noqa: N802 (OMPL API)
            return val.motion_valid(_as_array(s1), _as_array(s2))

    motion = _Motion(si)
    si.setMotionValidator(motion)
    ss.setStateValidityChecker(lambda s: bool(val.states_valid(_as_array(s)[None])[0]))
    return ss, space, motion


def _as_array(state: Any) -> np.ndarray:
    return np.array([state[i] for i in range(5)])


def _path_states(ss: Any) -> np.ndarray:
    path = ss.getSolutionPath()
    return np.array([_as_array(path.getState(i)) for i in range(path.getStateCount())])


def _simplified_states(ss: Any, settings: OMPLSettings, stats: dict[str, Any]) -> np.ndarray:
    """The solution path, shortcut by OMPL's simplifier when that keeps it moving forward."""
    states = _path_states(ss)
    if settings.simplify_s > 0.0:
        ss.simplifySolution(settings.simplify_s)
        simplified = _path_states(ss)
        # The simplifier's smoothing steps are not bound to the direction of time; keep its
        # path only when it still moves forward along the route.
        if len(simplified) >= 2 and np.all(np.diff(simplified[:, 0]) > 0.0):
            states = simplified
        else:
            stats["simplified_path_rejected"] = True
    stats["path_states"] = int(len(states))
    return states


def plan(scenario: Any, settings: OMPLSettings | None = None, *, verify: bool = True) -> PlanResult:
    """Plan the team's deformation along a scenario's route with OMPL.

    Parameters
    ----------
    scenario
        An :class:`environments.registry.Scenario`.
    settings
        The peer's settings (time budget, planner, margins, seed).
    verify
        Check the smoothed plan densely (:func:`planner.planners.verified_result` on the
        desired trajectory); ``success`` is that verdict. With ``False`` (for tests of the
        search alone) ``success`` only says a path was found, and ``stats['verified']`` is
        False.

    Returns
    -------
    PlanResult
        ``planner = "ompl"``; ``status`` ``ok``, ``infeasible`` (no path within the time
        budget, or the smoothed path failed verification; ``reason`` says which) or ``failed``.
    """
    settings = settings or OMPLSettings()
    t_start = time.perf_counter()
    _, og, ou = _ompl_modules()
    ou.setLogLevel(ou.LogLevel.LOG_ERROR)
    ou.RNG.setSeed(int(settings.seed) + 1)  # OMPL treats seed 0 as "unset"
    team = scenario.team
    val = FormationValidity(scenario, settings)
    if val.v_local <= 0.0:
        return _failed("infeasible", "the dog is too fast for the drones to deform while "
                       f"following it (v_max = {team.v_max:.2f} m/s)", t_start, {})
    ss, space, _motion = _setup(scenario, settings, val)
    ref = np.array([team.l0, team.l0, team.theta2_0, team.theta3_0])
    start_x = np.r_[0.0, ref]
    goal_x = np.r_[val.u_end, ref]
    stats: dict[str, Any] = {"time_budget_s": settings.time_budget_s,
                             "ompl_planner": settings.planner, "v_ref": val.v_ref}
    for label, x in (("start", start_x), ("end", goal_x)):
        if not val.states_valid(x[None])[0]:
            return _failed("infeasible", f"the reference formation is not valid at the route's "
                           f"{label} (t = {x[0] / val.v_ref:.2f} s)", t_start, stats)
    start, goal = space.allocState(), space.allocState()
    for i in range(5):
        start[i] = float(start_x[i])
        goal[i] = float(goal_x[i])
    ss.setStartAndGoalStates(start, goal, 1e-6)
    planner = getattr(og, settings.planner)(ss.getSpaceInformation())
    if hasattr(planner, "setRange"):
        planner.setRange(settings.range_m)
    ss.setPlanner(planner)
    solved = ss.solve(settings.time_budget_s)
    stats.update({"states_checked": val.n_states, "motions_checked": val.n_motions,
                  "search_s": time.perf_counter() - t_start})
    if not (solved and ss.haveExactSolutionPath()):
        return _failed("infeasible", f"OMPL {settings.planner} found no valid path along the "
                       f"route within {settings.time_budget_s:.1f} s "
                       f"({val.n_motions} motions checked)", t_start, stats)
    states = _simplified_states(ss, settings, stats)

    from planner.model.smoothing import SmoothedPlan

    t_knots, knots = _knots_from_path(states, val, settings.knot_spacing_s)
    smoothed = SmoothedPlan.from_knots(t_knots, knots, method="pchip")
    stats["verified"] = False
    if not verify:
        return PlanResult(success=True, status="ok", planner="ompl", plan=smoothed,
                          t_knots=t_knots, knots=knots,
                          solve_time_s=time.perf_counter() - t_start, stats=stats)
    from planner.planners import verified_result

    result = verified_result(scenario, smoothed, planner="ompl", t_start=t_start,
                             t_knots=t_knots, knots=knots, what="the smoothed OMPL path",
                             stats=stats)
    result.stats["verified"] = bool(result.success)
    return result


def plan_scenario(scenario: Any, settings: Any, *, progress: Any) -> PlanResult:
    """The ``ompl`` planner of the registry (:mod:`planner.planners`): :func:`plan` with
    ``settings.options`` (:class:`OMPLSettings`)."""
    opts = settings.options or OMPLSettings()
    progress(f"OMPL {opts.planner} over the route's progress and the design variables, "
             f"{opts.time_budget_s:g} s budget; verifying the smoothed path densely")
    return plan(scenario, opts)
