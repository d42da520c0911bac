"""Parametric scenes: passages the team must deform or rotate to get through.

Every generator returns a :class:`environments.registry.Scenario` (scene, dog route, team,
metadata with the parameters and the derived geometry). The flight volume (``bounds``) leaves
room so the team starts and ends in its reference shape (half-width about 1.08 m plus
``r_drone + clearance``) and agent 1, which leads the dog by ``l1_0``, stays inside.
"""

from __future__ import annotations

import math
from typing import Any

from environments.obstacles import Box
from environments.registry import Scenario
from environments.routes import StraightRoute
from environments.scene import Bounds, Scene
from planner.errors import ConfigError
from planner.formation import Team

__all__ = ["narrow_gap"]

#: Height of generated walls and of the flight volume, m.
CEILING = 3.0


def _positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(float(value)):
        raise ConfigError(f"expected a finite number, got {value!r}", field=name)
    value = float(value)
    if value < 0.0 or (value == 0.0 and not allow_zero):
        raise ConfigError(f"must be {'>=' if allow_zero else '>'} 0, got {value!r}", field=name)
    return value


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(float(value)):
        raise ConfigError(f"expected a finite number, got {value!r}", field=name)
    return float(value)


def _team(team: Team | dict | None) -> Team:
    if team is None:
        return Team()
    if isinstance(team, Team):
        return team
    return Team.from_mapping(team)


def narrow_gap(width: float = 1.6, offset: float = 0.0, gap_length: float = 1.0,
               route_length: float = 12.0, speed: float = 0.3, *, half_span: float = 4.0,
               team: Team | dict | None = None) -> Scenario:
    """A wall across the whole flight volume with one gap; the dog walks straight through.

    The dog walks along +x on ``y = 0`` from ``x = 0`` for ``route_length`` metres. Half-way,
    at ``gap_x = route_length / 2``, a wall of thickness ``gap_length`` (along x) spans the
    flight volume across y and z except for a gap of ``width`` centred at
    ``gap_centre_y = -offset`` (so the dog's line is ``offset`` metres off the gap's centre line,
    positive to the gap's left).

    Parameters
    ----------
    width
        Gap width along y, m, > 0.
    offset
        Dog's line minus the gap's centre line, m; ``|offset| < width / 2`` keeps the dog's line
        inside the gap.
    gap_length
        Wall thickness along x, m, > 0.
    route_length
        Distance the dog walks, m (> gap_length).
    speed
        Dog speed, m/s, > 0.
    half_span
        Half-width of the flight volume across y, m (> |gap_centre_y| + width / 2).
    team
        Team parameters (a :class:`Team` or a mapping of overrides).

    Returns
    -------
    Scenario
        ``metadata``: ``width``, ``offset``, ``gap_length``, ``gap_x``, ``gap_centre_y``,
        ``gap_y`` (the gap's two edges), ``route_length``, ``speed``, ``half_span``,
        ``wall_x`` (the wall's x extent).
    """
    width = _positive("narrow_gap.width", width)
    offset = _finite("narrow_gap.offset", offset)
    gap_length = _positive("narrow_gap.gap_length", gap_length)
    route_length = _positive("narrow_gap.route_length", route_length)
    speed = _positive("narrow_gap.speed", speed)
    half_span = _positive("narrow_gap.half_span", half_span)
    team = _team(team)
    if route_length <= gap_length:
        raise ConfigError(f"route_length ({route_length} m) must exceed gap_length "
                          f"({gap_length} m)", field="narrow_gap.route_length")
    if abs(offset) >= 0.5 * width:
        raise ConfigError(f"|offset| = {abs(offset)} m puts the dog's line outside the gap of "
                          f"width {width} m", field="narrow_gap.offset")
    gap_x = 0.5 * route_length
    cy = -offset
    lo_edge, hi_edge = cy - 0.5 * width, cy + 0.5 * width
    if hi_edge >= half_span or lo_edge <= -half_span:
        raise ConfigError(f"the gap [{lo_edge:.3f}, {hi_edge:.3f}] m does not fit in the "
                          f"flight volume |y| < {half_span} m", field="narrow_gap.half_span")
    # The walls reach 1 m past the flight volume so nothing can slip around their ends.
    outer = half_span + 1.0
    walls = (
        Box(center=(gap_x, 0.5 * (-outer + lo_edge), 0.5 * CEILING),
            size=(gap_length, lo_edge + outer, CEILING)),
        Box(center=(gap_x, 0.5 * (hi_edge + outer), 0.5 * CEILING),
            size=(gap_length, outer - hi_edge, CEILING)),
    )
    lead = team.l1_0 + team.min_obstacle_distance + 1.0
    bounds = Bounds(lower=(-lead, -half_span, 0.0), upper=(route_length + lead, half_span,
                                                           CEILING))
    name = "narrow-gap-v0"
    scene = Scene(name=name, source=name, obstacles=walls, bounds=bounds)
    route = StraightRoute(start=(0.0, 0.0), heading=0.0, speed=speed, length=route_length)
    meta = {"width": width, "offset": offset, "gap_length": gap_length, "gap_x": gap_x,
            "gap_centre_y": cy, "gap_y": (lo_edge, hi_edge), "route_length": route_length,
            "speed": speed, "half_span": half_span,
            "wall_x": (gap_x - 0.5 * gap_length, gap_x + 0.5 * gap_length)}
    return Scenario(name=name, scene=scene, route=route, team=team,
                    description=f"Wall with a {width:.2f} m gap at x = {gap_x:.1f} m; dog "
                                f"{offset:+.2f} m off its centre line",
                    metadata=meta)
