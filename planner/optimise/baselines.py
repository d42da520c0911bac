"""The paper's quintic schedule placed on a scenario, and the same method tuned at its best.

Both baselines return a :class:`planner.model.schedule.PhaseSchedule`: contract, hold and expand
around every passage on the dog's route. Nothing here decides success: a schedule is only a
proposal until :mod:`planner.verification.checks` has checked the flown trajectory.

* :func:`paper_schedule_for`: the paper's Table II exactly, shape ``(l2, l3) = (0.5, 0.7)`` with
  the thetas at their reference values, a 10 s contraction, hold, 10 s expansion, with the hold
  placed so that it covers every moment any drone is inside a passage.
* :func:`best_fixed_theta_schedule`: the paper's method tuned by hand at its best: thetas fixed
  at their reference values, the largest ``l2, l3`` that fit between the walls (given the dog's
  offset from the passage's centre line), and blends as short as the drones' speed and
  acceleration limits allow.

Passages come from :func:`planner.optimise.limits.route_width_profile` (the free distance on each
side
of the dog's line): a passage is a stretch of the route where the reference shape does not fit.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import ConfigError, InfeasibleError
from planner.model.formation import (
    DESIGN_VARIABLES,
    Team,
    local_kinematics_elements,
    local_positions,
)
from planner.model.schedule import Phase, PhaseSchedule
from planner.optimise.limits import (
    WidthProfile,
    fixed_theta_width,
    route_width_profile,
    true_runs,
    widest_fitting_design,
)

__all__ = [
    "PAPER_SHAPE",
    "PAPER_BLEND_S",
    "BaselineSettings",
    "HoldWindow",
    "passage_stretches",
    "hold_windows",
    "paper_schedule_for",
    "best_fixed_theta_schedule",
    "minimum_blend_duration",
]

#: Table II's phase-2 shape ``(l2, l3)``, m.
PAPER_SHAPE: tuple[float, float] = (0.5, 0.7)
#: Table II's contraction and expansion durations, s.
PAPER_BLEND_S: float = 10.0


@dataclass(frozen=True)
class BaselineSettings:
    """How the baselines read the route.

    Attributes
    ----------
    spacing_m
        Distance walked between samples of the free-width profile, m.
    along_margin_m
        Extra distance along the route added to each end of a hold, m (covers the difference
        between distance walked and a drone's position on a bending route).
    wall_margin_m
        Kept free between a drone's clearance sphere and the walls when the fixed-theta shape is
        sized, m (room for tracking error; the paper's method tuned by a careful user).
    shape_margin_m
        Kept inside the shape constraints when the fixed-theta shape is chosen, m (>= 0):
        ``r_dog`` and ``d_sep`` grow by it and ``lambda_min`` by ``shape_margin_m / l0``, so
        tracking error does not push the flown shape over a bound.
    blend_safety
        Factor on the shortest blend the drones' limits allow (>= 1).
    """

    spacing_m: float = 0.05
    along_margin_m: float = 0.2
    wall_margin_m: float = 0.03
    shape_margin_m: float = 0.02
    blend_safety: float = 1.25

    def __post_init__(self) -> None:
        for name in ("spacing_m", "along_margin_m", "wall_margin_m", "shape_margin_m",
                     "blend_safety"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"expected a finite number, got {v!r}",
                                  field=f"baseline.{name}")
        if self.spacing_m <= 0.0:
            raise ConfigError(f"must be > 0 m, got {self.spacing_m!r}",
                              field="baseline.spacing_m")
        for name in ("along_margin_m", "wall_margin_m", "shape_margin_m"):
            if getattr(self, name) < 0.0:
                raise ConfigError(f"must be >= 0 m, got {getattr(self, name)!r}",
                                  field=f"baseline.{name}")
        if self.blend_safety < 1.0:
            raise ConfigError(f"must be >= 1, got {self.blend_safety!r}",
                              field="baseline.blend_safety")


@dataclass(frozen=True)
class HoldWindow:
    """One hold of a contracted shape around one or more passages.

    Attributes
    ----------
    t_start, t_end
        The hold, s: from the moment the first drone reaches the passage to the moment the
        last one has left it.
    design
        Held shape ``(l2, l3, theta2, theta3)``, shape ``(4,)``.
    left_m, right_m
        Smallest free distance on each side of the dog's line during the hold, m.
    """

    t_start: float
    t_end: float
    design: np.ndarray
    left_m: float
    right_m: float


def passage_stretches(profile: WidthProfile, team: Team) -> list[tuple[float, float]]:
    """Stretches ``(s_start, s_end)`` of the route (distance walked, m) where the reference
    shape does not fit between the walls."""
    ref = np.array([[team.l0, team.l0, team.theta2_0, team.theta3_0]])
    y = local_positions(team, ref)[0, :, 1]
    m = team.min_obstacle_distance
    blocked = (np.max(y) + m > profile.left) | (-np.min(y) + m > profile.right)
    # the stretch may begin and end up to one sample spacing outside the blocked samples
    step = float(profile.s[1] - profile.s[0]) if len(profile.s) > 1 else 0.0
    return [(float(profile.s[k]) - step, float(profile.s[j]) + step)
            for k, j in true_runs(blocked)]


def _hold_interval(stretch: tuple[float, float], team: Team, design: np.ndarray,
                   margin: float) -> tuple[float, float]:
    """Distance walked by the dog while any drone of ``design`` is inside ``stretch``, m."""
    x = local_positions(team, np.asarray(design, float)[None, :4])[0, :, 0]
    m = team.min_obstacle_distance + margin
    return stretch[0] - m - float(np.max(x)), stretch[1] + m - float(np.min(x))


def _side_minima(profile: WidthProfile, s0: float, s1: float) -> tuple[float, float]:
    sel = (profile.s >= s0) & (profile.s <= s1)
    if not np.any(sel):
        sel = np.argmin(np.abs(profile.s - 0.5 * (s0 + s1)))
        return float(profile.left[sel]), float(profile.right[sel])
    return float(np.min(profile.left[sel])), float(np.min(profile.right[sel]))


def hold_windows(scenario: Any, shape_for: Any, settings: BaselineSettings | None = None,
                 profile: WidthProfile | None = None) -> list[HoldWindow]:
    """Holds around every passage of a scenario's route, merged where they overlap.

    Parameters
    ----------
    scenario
        An :class:`environments.registry.Scenario` (``scene``, ``route``, ``team``).
    shape_for
        ``shape_for(left_m, right_m) -> (l2, l3, theta2, theta3)``: the shape to hold given the
        smallest free distances on each side during the hold.
    profile
        A precomputed free-width profile of the route (else computed here).

    Returns
    -------
    Windows in time order; the caller adds blends before and after each.
    """
    settings = settings or BaselineSettings()
    team = scenario.team
    if profile is None:
        profile = route_width_profile(scenario.scene, scenario.route, team,
                                      spacing=settings.spacing_m)
    stretches = passage_stretches(profile, team)
    if not stretches:
        return []
    # Start with one group per stretch; merge groups whose holds overlap, then resize.
    groups = [[st] for st in stretches]
    for _ in range(len(stretches) + 1):
        windows = []
        for g in groups:
            s0, s1 = g[0][0], g[-1][1]
            # The shape is sized on the sides seen while any drone is inside the passage; that
            # interval depends on the shape's own length, so size once on the reference.
            ref = np.array([team.l0, team.l0, team.theta2_0, team.theta3_0])
            h0, h1 = _hold_interval((s0, s1), team, ref, settings.along_margin_m)
            left, right = _side_minima(profile, h0, h1)
            design = np.asarray(shape_for(left, right), dtype=float)[:4]
            h0, h1 = _hold_interval((s0, s1), team, design, settings.along_margin_m)
            windows.append((g, h0, h1, design, left, right))
        merged = [windows[0]]
        changed = False
        for w in windows[1:]:
            if w[1] <= merged[-1][2]:
                merged[-1] = (merged[-1][0] + w[0],) + merged[-1][1:]
                changed = True
            else:
                merged.append(w)
        groups = [w[0] for w in merged]
        if not changed:
            break
    return [HoldWindow(t_start=float(profile.time_at(h0)), t_end=float(profile.time_at(h1)),
                       design=d, left_m=lft, right_m=rgt)
            for _, h0, h1, d, lft, rgt in windows]


def _route_speed(route: Any) -> float:
    t = np.linspace(0.0, float(route.duration), 400)
    return float(np.max(np.linalg.norm(route.sample(t).velocity, axis=1)))


def minimum_blend_duration(team: Team, start: np.ndarray, end: np.ndarray,
                           dog_speed: float = 0.0, safety: float = 1.0) -> float:
    """Shortest quintic blend between two shapes that keeps every drone within its limits.

    A blend of duration ``T`` scales the local speed by ``1/T`` and the local acceleration by
    ``1/T^2``; the dog's own speed adds to the drones' speed in G, so the local speed may use
    only ``v_max - dog_speed``.

    Parameters
    ----------
    start, end
        ``(l2, l3, theta2, theta3[, z_d])``.
    dog_speed
        The dog's largest speed, m/s.
    safety
        Factor >= 1 on the result (room for the tracker's lag).

    Returns
    -------
    Duration, s (0 when the shapes are equal).

    Raises
    ------
    InfeasibleError
        When the dog is at least as fast as the drones may fly.
    """
    a = np.asarray(start, float)[:4]
    b = np.asarray(end, float)[:4]
    if np.allclose(a, b):
        return 0.0
    room = team.v_max - dog_speed
    if room <= 0.0:
        raise InfeasibleError(f"the dog walks at {dog_speed:.2f} m/s, not slower than the "
                              f"drones' limit v_max = {team.v_max:.2f} m/s")
    unit = PhaseSchedule(initial=np.r_[a, team.z_d],
                         phases=(Phase(0.0, 1.0, dict(zip(DESIGN_VARIABLES[:4], b, strict=True))),),
                         t_end=1.0)
    fs = unit.sample(np.linspace(0.0, 1.0, 201))
    kin = local_kinematics_elements(team, [fs.values[:, j] for j in range(4)],
                                    [fs.rates[:, j] for j in range(4)],
                                    [fs.accels[:, j] for j in range(4)])
    v1 = max(float(np.max(np.hypot(k[2], k[3]))) for k in kin)
    a1 = max(float(np.max(np.hypot(k[4], k[5]))) for k in kin)
    return safety * max(v1 / room, math.sqrt(a1 / team.a_max))


def _schedule(team: Team, windows: list[HoldWindow], blend: Any, t_end: float) -> PhaseSchedule:
    """Contract before each hold, expand after it; a blend that would start before the
    previous phase ends is moved later (the schedule stays a sequence of phases)."""
    ref = team.reference_design()
    phases: list[Phase] = []
    t_free = 0.0
    for k, w in enumerate(windows):
        target = dict(zip(DESIGN_VARIABLES[:4], w.design, strict=True))
        d_in = blend(ref, w.design)
        c0 = max(t_free, w.t_start - d_in)
        c1 = c0 + d_in
        phases.append(Phase(c0, c1, target, f"contract-{k}"))
        if w.t_end > c1:
            phases.append(Phase(c1, w.t_end, {}, f"hold-{k}"))
        e0 = max(c1, w.t_end)
        d_out = blend(w.design, ref)
        phases.append(Phase(e0, e0 + d_out, dict(zip(DESIGN_VARIABLES[:4], ref[:4],
                                                     strict=True)), f"expand-{k}"))
        t_free = e0 + d_out
    return PhaseSchedule(initial=ref, phases=tuple(phases), t_end=max(t_end, t_free))


def _mission_end(scenario: Any) -> float:
    return float(scenario.route.duration)


def paper_schedule_for(scenario: Any, settings: BaselineSettings | None = None,
                       profile: WidthProfile | None = None) -> PhaseSchedule:
    """The paper's Table II schedule, its windows placed around the scenario's passages.

    Shape ``(l2, l3) = (0.5, 0.7)``, thetas at reference, contraction and expansion of 10 s
    each; the hold covers every moment any drone of the contracted team is inside a passage
    (holds that would overlap are merged). A scenario without passages gets the rigid
    reference formation throughout.

    Parameters
    ----------
    scenario
        An :class:`environments.registry.Scenario`.
    settings
        How the route is read (spacing, margins).
    profile
        A precomputed :func:`planner.optimise.limits.route_width_profile` of the scenario's route.
    """
    team = scenario.team
    shape = np.array([PAPER_SHAPE[0], PAPER_SHAPE[1], team.theta2_0, team.theta3_0])
    windows = hold_windows(scenario, lambda left, right: shape, settings, profile)
    return _schedule(team, windows, lambda a, b: PAPER_BLEND_S, _mission_end(scenario))


def best_fixed_theta_schedule(scenario: Any, settings: BaselineSettings | None = None,
                              profile: WidthProfile | None = None) -> PhaseSchedule:
    """The paper's method at its best: thetas fixed, the largest fitting ``l2, l3``, short blends.

    For each passage the held shape is the admissible one (with ``shape_margin_m`` inside
    every shape constraint) with the thetas at their reference values and the largest
    ``l2 + l3`` whose drones stay ``r_drone + clearance + wall_margin_m`` from the walls on
    each side of the dog's line (so an off-centre dog gets an asymmetric shape). When no
    such shape exists the narrowest fixed-theta shape is held (it will not pass
    verification; the schedule is still returned). Blends last as long as
    :func:`minimum_blend_duration` requires with ``blend_safety``.
    """
    settings = settings or BaselineSettings()
    team = scenario.team
    wm = settings.wall_margin_m
    sm = settings.shape_margin_m
    tight = dataclasses.replace(team, r_dog=team.r_dog + sm, d_sep=team.d_sep + sm,
                                lambda_min=team.lambda_min + sm / team.l0) if sm else team

    def shape_for(left: float, right: float) -> np.ndarray:
        d = widest_fitting_design(tight, left - wm, right - wm, fixed_theta=True)
        if d is None:
            # nothing fits: the fixed-theta shape that needs the least width at this offset
            d = fixed_theta_width(tight, offset=0.5 * (right - left)).design
        return d

    windows = hold_windows(scenario, shape_for, settings, profile)
    speed = _route_speed(scenario.route)

    def blend(a: np.ndarray, b: np.ndarray) -> float:
        return minimum_blend_duration(team, a, b, speed, settings.blend_safety)

    return _schedule(team, windows, blend, _mission_end(scenario))


# ----------------------------------------------------------------------------------------------
# as planners of the registry (planner.planners)
# ----------------------------------------------------------------------------------------------
def _schedule_knots(schedule: Any) -> tuple[np.ndarray, np.ndarray]:
    """Phase boundaries, s, shape ``(K,)``, and the design values there, shape ``(K, 5)``."""
    phases = getattr(schedule, "phases", None)
    if phases is None or not hasattr(schedule, "knot_values"):
        return np.zeros(0), np.zeros((0, 5))
    t = [schedule.t0] + [float(ph.tf) for ph in phases]
    return np.asarray(t, float), np.asarray(schedule.knot_values(), float)


def _verified_schedule(scenario: Any, schedule: PhaseSchedule, planner: str, t_start: float,
                       progress: Any) -> Any:
    from planner.planners import verified_result

    t_knots, knots = _schedule_knots(schedule)
    progress(f"{planner} schedule with {max(len(t_knots) - 1, 0)} phases over "
             f"[{schedule.t0:.1f}, {schedule.tf:.1f}] s; verifying it densely")
    return verified_result(scenario, schedule, planner=planner, t_start=t_start,
                           t_knots=t_knots, knots=knots, what=f"the {planner} schedule")


def plan_paper(scenario: Any, settings: Any, *, progress: Any) -> Any:
    """The ``quintic`` planner: the scenario's own phase schedule, else
    :func:`paper_schedule_for`, verified densely (``success`` is that verdict)."""
    import time

    t_start = time.perf_counter()
    schedule = scenario.baseline if scenario.baseline is not None else \
        paper_schedule_for(scenario)
    return _verified_schedule(scenario, schedule, "quintic", t_start, progress)


def plan_fixed_theta(scenario: Any, settings: Any, *, progress: Any) -> Any:
    """The ``fixed-theta`` planner: :func:`best_fixed_theta_schedule` with
    ``settings.options`` (:class:`BaselineSettings`), verified densely."""
    import time

    t_start = time.perf_counter()
    schedule = best_fixed_theta_schedule(scenario, settings.options)
    return _verified_schedule(scenario, schedule, "fixed-theta", t_start, progress)
