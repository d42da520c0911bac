"""Sanity checks of a scenario, run over every registered one (like Gymnasium's env checker).

:func:`check_scene` returns the problems it finds as one-line strings (empty when the scenario
is sound). It checks that the dog's route is continuous and turns gently enough for the team
to follow within ``v_max``, that it is collision-free for the dog (a sphere of ``r_dog``
at :data:`environments.routes.DOG_HEIGHT`, swept between samples at most
:data:`ROUTE_STEP` metres apart, with FCL), that the route stays in the flight volume, and that
the team's reference formation at the start and at the end of the route is clear of
obstacles (by ``r_drone + clearance``) and inside the flight volume, unless the scenario's
metadata says it starts (``start_in_collision: True``) or ends (``end_in_collision: True``)
in collision.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from environments.routes import DOG_HEIGHT
from planner.model.formation import FormationSample, team_motion

__all__ = ["check_scene", "ROUTE_STEP"]

#: Largest spacing of the dog's route samples, m.
ROUTE_STEP = 0.05


def _reference_motion(scenario: Any, t: np.ndarray) -> Any:
    team = scenario.team
    design = np.tile(team.reference_design(), (t.size, 1))
    zeros = np.zeros_like(design)
    formation = FormationSample(t=t, values=design, rates=zeros, accels=zeros.copy())
    return team_motion(team, formation, scenario.route.sample(t))


def check_scene(scenario: Any) -> list[str]:
    """Problems of a scenario, as one-line strings (empty list: all checks pass).

    Parameters
    ----------
    scenario
        An :class:`environments.scenario.Scenario`, or what :func:`planner.pipeline.load`
        takes (a registered name or a file); a load failure is then reported as a problem.
    """
    if isinstance(scenario, (str, os.PathLike)):
        from planner.errors import InputError, PlannerError
        from planner.pipeline import load

        try:
            scenario = load(scenario)
        except (InputError, PlannerError) as exc:
            return [f"{os.fspath(scenario)}: does not load: {exc}"]
    problems: list[str] = []
    name = getattr(scenario, "name", "?")
    route = getattr(scenario, "route", None)
    team = getattr(scenario, "team", None)
    if route is None or team is None:
        return [f"{name}: the scenario has no route or no team"]
    try:
        duration = float(route.duration)
    except Exception as exc:  # a broken route object is exactly what this reports
        return [f"{name}: the route has no duration ({exc.__class__.__name__}: {exc})"]
    if not math.isfinite(duration) or duration <= 0.0:
        return [f"{name}: the route's duration is {duration!r} s"]
    # Samples dense enough in space: the route's speed bounds the spacing.
    probe = route.sample(np.linspace(0.0, duration, 201))
    vmax = float(np.max(np.linalg.norm(probe.velocity, axis=1))) if probe.t.size else 0.0
    n = max(2, int(math.ceil(duration * max(vmax, 1e-3) / ROUTE_STEP)) + 1)
    t = np.linspace(0.0, duration, n)
    dog = route.sample(t)
    for label, arr in (("position", dog.position), ("heading", dog.heading)):
        if not np.all(np.isfinite(arr)):
            problems.append(f"{name}: the dog's {label} is not finite along the route")
    if problems:
        return problems
    problems += _motion_problems(name, route, team, t, dog)
    scene = getattr(scenario, "scene", None)
    if scene is None:
        return problems
    return (problems + _route_in_scene_problems(name, scene, team, t, dog)
            + _formation_problems(name, scenario, scene, duration))


def _motion_problems(name: str, route: Any, team: Any, t: np.ndarray, dog: Any) -> list[str]:
    """Jumps of the dog's heading or position, and turns too fast for the team to follow."""
    problems = []
    jump = np.abs(np.diff(dog.heading))
    step = np.linalg.norm(np.diff(dog.position, axis=0), axis=1)
    if np.any(jump > 0.5):
        k = int(np.argmax(jump))
        problems.append(f"{name}: the dog's heading jumps by {jump[k]:.2f} rad at t = "
                        f"{t[k]:.2f} s")
    # A drone at distance reach from the dog moves at up to |d'| + |theta0'| reach in G.
    reach = max(float(team.l1_0), float(team.l0))
    rate = np.abs(dog.heading_rate)
    inner = getattr(route, "route", route)  # a PlannedRoute wraps its WaypointRoute
    if hasattr(inner, "max_curvature") and hasattr(inner, "speed"):
        rate_max = float(inner.speed) * float(inner.max_curvature)
    else:
        rate_max = float(rate.max())
    speed = np.linalg.norm(dog.velocity, axis=1)
    if float(speed.max()) + rate_max * reach > team.v_max:
        k = int(np.argmax(rate))
        problems.append(f"{name}: the dog turns at up to {rate_max:.2f} rad/s (near "
                        f"({dog.position[k, 0]:.2f}, {dog.position[k, 1]:.2f})): a drone "
                        f"{reach:.2f} m away would need more than v_max = {team.v_max} m/s")
    if np.any(step > 2.0 * ROUTE_STEP):
        problems.append(f"{name}: the dog's position jumps by {step.max():.2f} m between "
                        "samples")
    return problems


def _route_in_scene_problems(name: str, scene: Any, team: Any, t: np.ndarray,
                             dog: Any) -> list[str]:
    """The dog's route hitting an obstacle (swept with FCL) or leaving the flight volume."""
    problems = []
    pos3 = np.column_stack([dog.position, np.full(t.size, DOG_HEIGHT)])
    world = scene.world
    if not world.is_empty:
        clear = world.path_clearance(pos3, team.r_dog)
        if np.any(clear < 0.0):
            k = int(np.argmin(clear))
            problems.append(f"{name}: the dog's route hits an obstacle near "
                            f"({dog.position[k, 0]:.2f}, {dog.position[k, 1]:.2f}) at t = "
                            f"{t[k]:.1f} s ({clear[k]:.3f} m with r_dog = {team.r_dog} m)")
    if scene.bounds is not None:
        lo, hi = scene.bounds.lower, scene.bounds.upper
        out = ~np.all((dog.position >= lo[:2]) & (dog.position <= hi[:2]), axis=1)
        if np.any(out):
            k = int(np.argmax(out))
            problems.append(f"{name}: the dog's route leaves the flight volume at "
                            f"({dog.position[k, 0]:.2f}, {dog.position[k, 1]:.2f})")
    return problems


def _formation_problems(name: str, scenario: Any, scene: Any, duration: float) -> list[str]:
    """The reference formation at the start and the end too close to an obstacle or outside
    the flight volume, unless the scenario's metadata acknowledges it."""
    problems = []
    team, world = scenario.team, scene.world
    acknowledged = {"start": bool(scenario.metadata.get("start_in_collision", False)),
                    "end": bool(scenario.metadata.get("end_in_collision", False))}
    motion = _reference_motion(scenario, np.array([0.0, duration]))
    for k, (when, t_at) in enumerate((("start", 0.0), ("end", duration))):
        if acknowledged[when]:
            continue
        p0 = motion.positions[k]  # (N, 3)
        if not world.is_empty:
            d = world.distance(p0, team.r_drone).distance
            for i in np.nonzero(d < team.clearance)[0]:
                problems.append(f"{name}: in the reference formation at the {when} "
                                f"(t = {t_at:.1f} s), drone q{i + 1} at ({p0[i, 0]:.2f}, "
                                f"{p0[i, 1]:.2f}, {p0[i, 2]:.2f}) is {d[i]:.3f} m from an "
                                f"obstacle (needs clearance {team.clearance} m)")
        if scene.bounds is not None:
            inside = scene.bounds.margin(p0) >= team.r_drone
            for i in np.nonzero(~inside)[0]:
                problems.append(f"{name}: in the reference formation at the {when} "
                                f"(t = {t_at:.1f} s), drone q{i + 1} is outside the flight "
                                "volume (or within r_drone of its boundary)")
    return problems
