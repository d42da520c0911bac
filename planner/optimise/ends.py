"""Start and end shapes of a plan, and the shape search's path as a global start.

The drones take off and land in the team's shape at the ends of the route. Where the reference
shape does not clear the obstacles there (a route that starts or ends inside a passage), the
planner chooses the shape of the shape search's linked path
(:func:`planner.optimise.shape_search.search_shapes`), which is, among shape sequences that
clear the obstacles all along, the one nearest the reference shape. A shape the user pins
(``problem.initial``, ``problem.final``) is kept; if it collides, that is the reason the
planner refuses.

The clearance test is the NLP's: the distance field, less its error bound, must leave every
drone ``r_drone + clearance + clearance_margin`` from the obstacles, and its centre
:data:`planner.optimise.problem.FENCE_INSET_M` inside the flight volume's sides.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner.optimise.problem import FENCE_INSET_M

__all__ = ["EndShapes", "choose_ends", "search_guess"]


@dataclass(frozen=True)
class EndShapes:
    """The shapes a plan starts and ends in.

    Attributes
    ----------
    start
        Design variables ``(l2, l3, theta2, theta3, z_d)`` at ``t0``, m and rad, ``(5,)``.
    end
        Design variables at ``tf``, ``(5,)``, or ``None`` where the NLP chooses (free end).
    start_chosen, end_chosen
        Whether the planner chose that shape because the reference shape does not fit there.
    start_pinned
        Whether the user gave the start shape (``problem.initial``); the end is pinned when
        ``end`` is given.
    path
        The shape search's path at the knots (a
        :class:`planner.optimise.shape_search.ShapePath`), or ``None`` where not searched.
    reason
        Empty when a plan may be sought; else where and why none exists (exit 3).
    searched
        Whether the shape search ran (``False`` where both ends fit and it was left for
        when the NLP's own starts fail: ``path`` and ``reason`` are then not known yet).
    """

    start: np.ndarray
    end: np.ndarray | None
    start_chosen: bool
    end_chosen: bool
    start_pinned: bool = False
    path: Any = None
    reason: str = ""
    searched: bool = True

    def describe(self, end_values: np.ndarray | None = None) -> dict[str, Any]:
        """``report.json``'s ``plan.start_shape`` and ``plan.end_shape``.

        ``end_values`` is the plan's last knot (the shape it ends in) where the end is free.
        """
        end = self.end if self.end is not None else end_values

        def shape(v: np.ndarray | None, chosen: bool, pinned: bool) -> dict[str, Any]:
            names = ("l2", "l3", "theta2", "theta3", "z_d")
            return {"design": None if v is None else dict(zip(names, map(float, v),
                                                              strict=True)),
                    "chosen": bool(chosen), "pinned": bool(pinned)}

        return {"start_shape": shape(self.start, self.start_chosen, self.start_pinned),
                "end_shape": shape(end, self.end_chosen, self.end is not None)}


def _spare(problem: Any, field: Any, design: np.ndarray, t: float) -> tuple[float, np.ndarray]:
    """Least spare, m, over the drones of ``design`` with the dog at ``t`` (to the obstacles
    and the flight volume's sides), and the worst drone's ``(x, y)``."""
    from planner.model.formation import local_positions
    from planner.optimise.shape_search import volume_spare

    st = problem.route.sample(np.array([t]))
    c, s = float(np.cos(st.heading[0])), float(np.sin(st.heading[0]))
    loc = local_positions(problem.team, np.asarray(design, float)[None, :4])[0]
    xy = st.position[0][None, :] + np.column_stack([c * loc[:, 0] - s * loc[:, 1],
                                                    s * loc[:, 0] + c * loc[:, 1]])
    need = problem.team.min_obstacle_distance + field.error_bound \
        + problem.limits.clearance_margin
    spare = np.minimum(field(xy) - need,
                       volume_spare(getattr(problem.scene, "bounds", None), xy))
    k = int(np.argmin(spare))
    return float(spare[k]), xy[k]


def _obstacle_at(scene: Any, xy: np.ndarray, z: float) -> str:
    """The scene obstacle nearest ``(x, y)`` at height ``z``, as ``obstacles[k] (Kind)``."""
    res = scene.world.distance(np.array([[xy[0], xy[1], z]]))
    k = int(res.obstacle[0])
    if k < 0:
        return "no obstacle"
    return f"obstacles[{k}] ({type(scene.obstacles[k]).__name__.lower()})"


def _pinned_reason(problem: Any, field: Any, name: str, design: np.ndarray, t: float,
                   where: str) -> str:
    spare, xy = _spare(problem, field, design, t)
    if spare >= 0.0:
        return ""
    from planner.optimise.shape_search import volume_spare

    inside = float(volume_spare(getattr(problem.scene, "bounds", None), xy[None])[0])
    if inside <= spare:
        depth = inside + FENCE_INSET_M
        side = f"{depth:.2f} m inside" if depth >= 0.0 else f"{-depth:.2f} m outside"
        return (f"the pinned {where} shape {name} = ({', '.join(f'{v:.3g}' for v in design)}) "
                f"puts a drone at x = {xy[0]:.2f}, y = {xy[1]:.2f} m, {side} the flight "
                f"volume's side; it needs to be {FENCE_INSET_M:.2f} m inside")
    need = problem.team.clearance + problem.limits.clearance_margin
    return (f"the pinned {where} shape {name} = ({', '.join(f'{v:.3g}' for v in design)}) "
            f"collides at x = {xy[0]:.2f}, y = {xy[1]:.2f} m with "
            f"{_obstacle_at(problem.scene, xy, float(design[4]))}: clearance "
            f"{spare + need:.2f} m, needed {need:.2f} m")


def _grid_slack(team: Any, settings: Any) -> float:
    """How much better than the best grid shape any shape can do, m.

    Drone ``i`` (2 or 3) depends on ``(l_i, theta_i)`` only, and any shape is within half a
    grid step of a grid shape in both: its drone is within ``hypot(dl, l0 dtheta) / 2`` of
    that grid shape's, and the distance field changes by at most as much. A grid shortfall
    larger than this proves no shape clears there; a smaller one is left to the NLP.
    """
    dl = (team.l0 - team.l_min) / (settings.n_length - 1)
    return 0.5 * float(np.hypot(dl, team.l0 * np.radians(settings.angle_step_deg)))


def choose_ends(problem: Any, field: Any, *, search: bool = True) -> EndShapes:
    """The start and end shapes of ``problem`` in the distance field ``field`` (see module).

    Parameters
    ----------
    problem
        A :class:`planner.optimise.problem.PlanningProblem`.
    field
        The NLP's distance field (``None`` in free space).
    search
        ``False``: where the reference shape fits at both ends, do not run the shape search
        (``searched`` False); call again with ``True`` for its path or its refusal.
    """
    from planner.optimise.shape_search import ShapeSearchSettings, search_shapes

    team = problem.team
    start = np.array(problem.initial, float)
    final = None if problem.final is None else np.array(problem.final, float)
    pin = bool(problem.initial_pinned)
    trivial = EndShapes(start=start, end=final, start_chosen=False, end_chosen=False,
                        start_pinned=pin)
    if field is None or problem.scene is None:
        return trivial
    for pinned, name, design, t, where in (
            (problem.initial_pinned, "problem.initial", start, problem.t0, "start"),
            (final is not None, "problem.final", final, problem.tf, "end")):
        if pinned:
            reason = _pinned_reason(problem, field, name, design, t, where)
            if reason:
                return EndShapes(start, final, False, False, pin, reason=reason)
    fit_start = pin or _spare(problem, field, start, problem.t0)[0] >= 0
    ref_end = team.reference_design()
    ref_end[4] = start[4]
    fit_end = final is not None or _spare(problem, field, ref_end, problem.tf)[0] >= 0
    if team.interior:
        return trivial
    if not search and fit_start and fit_end:
        return replace(trivial, searched=False)
    settings = ShapeSearchSettings()
    path = search_shapes(problem.scene, problem.route, team, problem.t_knots, settings)
    if not path.success and float(np.min(path.best_spare_m)) < -_grid_slack(team, settings):
        k = int(np.argmin(path.best_spare_m))
        xy = np.array(path.location)
        near = _obstacle_at(problem.scene, xy, team.z_d)
        return EndShapes(start, final, False, False, pin, path=path,
                         reason=f"{path.reason} (near {near}, shortfall "
                                f"{-path.best_spare_m[k]:.2f} m)")
    if not fit_start and path.success:
        start = np.r_[path.designs[0], start[4]]
    return EndShapes(start=start, end=final, start_chosen=not fit_start and path.success,
                     end_chosen=not fit_end, start_pinned=pin,
                     path=path if path.success else None)


def search_guess(problem: Any, ends: EndShapes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shape search's linked path as the NLP's start: values, rates and accelerations at
    the knots, each ``(K, 5)``, beginning in ``ends.start`` (and ending in ``ends.end``)."""
    values = np.column_stack([ends.path.designs, np.full(len(ends.path.t), ends.start[4])])
    # the grid path moves in steps: a three-knot average makes it differentiable
    values[1:-1] = (values[:-2] + 2.0 * values[1:-1] + values[2:]) / 4.0
    values[0] = ends.start
    if ends.end is not None:
        values[-1] = ends.end
    rates = np.gradient(values, problem.t_knots, axis=0)
    accels = np.gradient(rates, problem.t_knots, axis=0)
    rates[[0, -1]] = 0.0
    accels[[0, -1]] = 0.0
    return values, rates, accels
