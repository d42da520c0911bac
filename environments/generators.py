"""Parametric scenes: passages the team must deform or rotate to get through.

Every generator returns a :class:`environments.scenario.Scenario` (scene, dog route, team,
metadata with the parameters and the derived geometry). The flight volume (``bounds``) leaves
room so the team starts and ends in its reference shape (half-width about 1.08 m plus
``r_drone + clearance``) and agent 1, which leads the dog by ``l1_0``, stays inside.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from environments.collision import extrude_polygon
from environments.obstacles import Box, Cylinder, Prism
from environments.routes import SpeedLimits, StraightRoute, WaypointRoute
from environments.scenario import Scenario
from environments.scene import Bounds, Scene
from planner.errors import ConfigError
from planner.model.formation import Team
from planner.validation import number

__all__ = ["narrow_gap", "slalom", "corridor_turn", "pillar_forest", "pillar_forest_narrows",
           "doorway", "doorway_mesh",
           "SCENES_DIR", "CEILING"]

#: Folder of the bundled scene files, maps and meshes.
SCENES_DIR = Path(__file__).resolve().parent / "scenes"

#: Height of generated walls and of the flight volume, m.
CEILING = 3.0


def _positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    return number(name, value, positive=not allow_zero, nonnegative=allow_zero)


def _finite(name: str, value: Any) -> float:
    return number(name, value)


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


def _lead(team: Team) -> float:
    """Room ahead of / behind the dog for the team in its reference shape, m."""
    return team.l1_0 + team.min_obstacle_distance + 1.0


def slalom(n_baffles: int = 3, spacing: float = 4.0, corridor_width: float = 5.0,
           passage: float = 2.2, thickness: float = 0.3, speed: float = 0.3,
           corner_radius: float = 1.0, *, team: Team | dict | None = None) -> Scenario:
    """A corridor with baffles from alternate walls; the dog weaves through the openings.

    The corridor runs along +x between walls at ``y = +-corridor_width / 2``. Baffle ``k`` (at
    ``x = 4 + k spacing``, thickness ``thickness``) grows from the left wall for even ``k`` and
    from the right for odd ``k`` and leaves an opening of ``passage`` metres on the other side.
    The dog's waypoints are the openings' centres, rounded with ``corner_radius``.

    Returns
    -------
    Scenario
        ``metadata``: the parameters, ``baffle_x`` (centres), ``opening_centre_y``.
    """
    if isinstance(n_baffles, bool) or not isinstance(n_baffles, int) or n_baffles < 1:
        raise ConfigError(f"must be an integer >= 1, got {n_baffles!r}",
                          field="slalom.n_baffles")
    spacing = _positive("slalom.spacing", spacing)
    cw = _positive("slalom.corridor_width", corridor_width)
    passage = _positive("slalom.passage", passage)
    thickness = _positive("slalom.thickness", thickness)
    speed = _positive("slalom.speed", speed)
    corner_radius = _positive("slalom.corner_radius", corner_radius, allow_zero=True)
    team = _team(team)
    if passage >= cw:
        raise ConfigError(f"passage ({passage} m) must be narrower than the corridor "
                          f"({cw} m)", field="slalom.passage")
    if spacing <= thickness:
        raise ConfigError(f"spacing ({spacing} m) must exceed the baffle thickness",
                          field="slalom.spacing")
    xs = [4.0 + k * spacing for k in range(n_baffles)]
    x_end = xs[-1] + 4.0
    lead = _lead(team)
    x_lo, x_hi = -lead, x_end + lead
    obstacles: list[Any] = [
        Box(center=(0.5 * (x_lo + x_hi), 0.5 * cw + 0.15, 0.5 * CEILING),
            size=(x_hi - x_lo, 0.3, CEILING)),
        Box(center=(0.5 * (x_lo + x_hi), -0.5 * cw - 0.15, 0.5 * CEILING),
            size=(x_hi - x_lo, 0.3, CEILING)),
    ]
    centres = []
    waypoints = [(0.0, 0.0)]
    for k, x in enumerate(xs):
        side = 1.0 if k % 2 == 0 else -1.0
        length = cw - passage
        obstacles.append(Box(center=(x, side * (0.5 * cw - 0.5 * length), 0.5 * CEILING),
                             size=(thickness, length, CEILING)))
        cy = -side * (0.5 * cw - 0.5 * passage)
        centres.append(cy)
        waypoints.append((x, cy))
    waypoints.append((x_end, 0.0))
    bounds = Bounds(lower=(x_lo, -0.5 * cw, 0.0), upper=(x_hi, 0.5 * cw, CEILING))
    name = "slalom-v0"
    scene = Scene(name=name, source=name, obstacles=tuple(obstacles), bounds=bounds)
    route = WaypointRoute(np.asarray(waypoints), speed=speed, corner_radius=corner_radius,
                          speed_limits=SpeedLimits.for_team(team))
    meta = {"n_baffles": n_baffles, "spacing": spacing, "corridor_width": cw,
            "passage": passage, "thickness": thickness, "speed": speed,
            "corner_radius": corner_radius, "baffle_x": xs, "opening_centre_y": centres}
    return Scenario(name=name, scene=scene, route=route, team=team,
                    description=f"Corridor {cw:.1f} m wide with {n_baffles} baffles leaving "
                                f"{passage:.2f} m openings on alternate sides", metadata=meta)


def corridor_turn(width: float = 2.0, leg: float = 8.0, entry: float = 3.0,
                  wall: float = 0.3, speed: float = 0.3, *,
                  team: Team | dict | None = None) -> Scenario:
    """An L-shaped corridor: along +x, a left turn, then along +y.

    The dog walks from ``(0, 0)`` to the corner ``(leg, 0)`` and on to ``(leg, leg)`` on the
    corridor's centre line (corner rounded with radius ``width / 2``). The corridor (walls from
    ``x = entry`` and up to ``y = leg - entry``) is narrower than the reference formation, so the
    team must contract, and it must rotate with the dog through the bend. The inner corner is a
    box, the outer wall an L-shaped prism.

    Returns
    -------
    Scenario
        ``metadata``: the parameters and ``corner`` ``(leg, 0)``.
    """
    width = _positive("corridor_turn.width", width)
    leg = _positive("corridor_turn.leg", leg)
    entry = _positive("corridor_turn.entry", entry)
    wall = _positive("corridor_turn.wall", wall)
    speed = _positive("corridor_turn.speed", speed)
    team = _team(team)
    hw = 0.5 * width
    if leg - entry <= hw or entry >= leg - hw:
        raise ConfigError(f"leg ({leg} m) must exceed entry ({entry} m) plus half the width",
                          field="corridor_turn.leg")
    inner = Box(center=(0.5 * (entry + leg - hw), 0.5 * (hw + leg - entry), 0.5 * CEILING),
                size=(leg - hw - entry, leg - entry - hw, CEILING))
    outer = Prism(polygon=((entry, -hw - wall), (leg + hw + wall, -hw - wall),
                           (leg + hw + wall, leg - entry), (leg + hw, leg - entry),
                           (leg + hw, -hw), (entry, -hw)), z=(0.0, CEILING))
    lead = _lead(team)
    side = team.l0 + team.min_obstacle_distance + 1.0
    bounds = Bounds(lower=(-lead, -side, 0.0), upper=(leg + side, leg + lead, CEILING))
    name = "corridor-turn-v0"
    scene = Scene(name=name, source=name, obstacles=(inner, outer), bounds=bounds)
    route = WaypointRoute(np.array([[0.0, 0.0], [leg, 0.0], [leg, leg]]), speed=speed,
                          corner_radius=hw, speed_limits=SpeedLimits.for_team(team))
    meta = {"width": width, "leg": leg, "entry": entry, "wall": wall, "speed": speed,
            "corner": (leg, 0.0)}
    return Scenario(name=name, scene=scene, route=route, team=team,
                    description=f"L-shaped corridor {width:.2f} m wide with a 90-degree left "
                                "turn", metadata=meta)


def pillar_forest(seed: int = 0, n_pillars: int = 14, length: float = 10.0,
                  half_width: float = 3.5, radius: float = 0.2, channel: float = 1.7,
                  min_gap: float = 1.0, speed: float = 0.3, *,
                  team: Team | dict | None = None) -> Scenario:
    """Random vertical pillars around a straight walk, seeded and always passable.

    Pillars of ``radius`` are drawn uniformly in ``x in [3, 3 + length]``,
    ``|y| <= half_width``, rejecting any whose surface comes closer than ``channel / 2`` to the
    dog's line ``y = 0`` or closer than ``min_gap`` to another pillar; so a straight channel of
    width ``channel`` stays free (passable when it exceeds the team's narrowest width, 1.46 m
    under the defaults) while the pillars crowd the reference formation. ``channel`` is a
    lower bound of the width the route meets (2.0-3.2 m at a 1.6 m channel for seeds 0-2):
    :func:`pillar_forest_narrows` (``pillar-forest-v1``) pinches it to exactly ``channel``.

    Returns
    -------
    Scenario
        ``metadata``: the parameters and ``pillars`` (list of ``(x, y)``).
    """
    return _pillar_forest("pillar-forest-v0", seed, n_pillars, length, half_width, radius,
                          channel, min_gap, speed, 0, team)


def pillar_forest_narrows(seed: int = 0, n_pillars: int = 14, length: float = 10.0,
                          half_width: float = 3.5, radius: float = 0.2, channel: float = 1.7,
                          min_gap: float = 1.0, speed: float = 0.3, narrows: int = 2, *,
                          team: Team | dict | None = None) -> Scenario:
    """The pillar forest whose free channel the route really meets, at ``narrows`` places.

    As :func:`pillar_forest`, but first ``narrows`` pairs of pillars are set tangent to the
    channel's two edges, at ``x = 3 + length * k / (narrows + 1)`` for ``k = 1..narrows``
    (pillar centres at ``y = +-(channel / 2 + radius)``); the ``n_pillars`` random pillars are
    then drawn around them under the same rules. So the narrowest free width across the route
    is ``channel`` itself, and a sweep over ``channel`` is a sweep over the width the team
    meets.

    Returns
    -------
    Scenario
        ``metadata``: the parameters, ``pillars`` (list of ``(x, y)``, the narrows' pairs
        first) and ``narrows_x`` (list of x, m).
    """
    if isinstance(narrows, bool) or not isinstance(narrows, int) or narrows < 1:
        raise ConfigError(f"must be an integer >= 1, got {narrows!r}",
                          field="pillar_forest.narrows")
    return _pillar_forest("pillar-forest-v1", seed, n_pillars, length, half_width, radius,
                          channel, min_gap, speed, narrows, team)


def _pillar_forest(name: str, seed: Any, n_pillars: Any, length: Any, half_width: Any,
                   radius: Any, channel: Any, min_gap: Any, speed: Any, narrows: int,
                   team: Team | dict | None) -> Scenario:
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"expected an integer seed, got {seed!r}", field="pillar_forest.seed")
    if isinstance(n_pillars, bool) or not isinstance(n_pillars, int) or n_pillars < 0:
        raise ConfigError(f"must be an integer >= 0, got {n_pillars!r}",
                          field="pillar_forest.n_pillars")
    length = _positive("pillar_forest.length", length)
    half_width = _positive("pillar_forest.half_width", half_width)
    radius = _positive("pillar_forest.radius", radius)
    channel = _positive("pillar_forest.channel", channel)
    min_gap = _positive("pillar_forest.min_gap", min_gap, allow_zero=True)
    speed = _positive("pillar_forest.speed", speed)
    team = _team(team)
    if 0.5 * channel + radius >= half_width:
        raise ConfigError(f"channel {channel} m leaves no room for pillars within |y| <= "
                          f"{half_width} m", field="pillar_forest.channel")
    narrows_x = [3.0 + length * k / (narrows + 1) for k in range(1, narrows + 1)]
    edge = 0.5 * channel + radius
    pillars: list[tuple[float, float]] = [(x, sy * edge) for x in narrows_x for sy in (1.0, -1.0)]
    n_total = len(pillars) + n_pillars
    rng = np.random.default_rng(seed)
    for _ in range(200 * max(1, n_pillars)):
        if len(pillars) == n_total:
            break
        x = rng.uniform(3.0, 3.0 + length)
        y = rng.uniform(-half_width + radius, half_width - radius)
        if abs(y) - radius < 0.5 * channel:
            continue
        if any(math.hypot(x - px, y - py) - 2 * radius < min_gap for px, py in pillars):
            continue
        pillars.append((float(x), float(y)))
    if len(pillars) < n_total:
        raise ConfigError(f"could place only {len(pillars) - 2 * narrows} of {n_pillars} "
                          "pillars with these spacings", field="pillar_forest.n_pillars")
    x_end = 6.0 + length
    lead = _lead(team)
    obstacles = tuple(Cylinder(center=(x, y, 0.5 * CEILING), radius=radius, height=CEILING)
                      for x, y in pillars)
    bounds = Bounds(lower=(-lead, -half_width - 0.5, 0.0),
                    upper=(x_end + lead, half_width + 0.5, CEILING))
    scene = Scene(name=name, source=name, obstacles=obstacles, bounds=bounds)
    route = StraightRoute(start=(0.0, 0.0), heading=0.0, speed=speed, length=x_end)
    meta = {"seed": seed, "n_pillars": n_pillars, "length": length, "half_width": half_width,
            "radius": radius, "channel": channel, "min_gap": min_gap, "speed": speed,
            "pillars": pillars}
    where = ""
    if narrows:
        meta.update(narrows=narrows, narrows_x=narrows_x)
        where = " met at x = " + ", ".join(f"{x:.2f}" for x in narrows_x) + " m"
    return Scenario(name=name, scene=scene, route=route, team=team,
                    description=f"{n_pillars} seeded pillars (seed {seed}) around a straight "
                                f"walk; free channel {channel:.2f} m{where}", metadata=meta)


def doorway_mesh(span: float = 8.0, thickness: float = 0.2, height: float = CEILING,
                 door_width: float = 2.0, door_height: float = 2.3, x: float = 6.0) -> Any:
    """A closed wall mesh across y with a door at ``y = 0`` (trimesh), in G.

    The wall's face profile in the (y, z) plane is one simple polygon going round the door
    opening; it is triangulated (shapely) and extruded by ``thickness`` along x, centred at
    ``x``. The bundled ``environments/scenes/doorway.stl`` is this mesh with the defaults.
    """
    import shapely
    import trimesh

    h = 0.5 * span
    d = 0.5 * door_width
    profile = shapely.Polygon([(-h, 0.0), (-d, 0.0), (-d, door_height), (d, door_height),
                               (d, 0.0), (h, 0.0), (h, height), (-h, height)])
    mesh = extrude_polygon(profile, thickness)
    # (u, v, w) = (y, z, x): a cyclic permutation of the axes, so orientation is kept.
    v = np.asarray(mesh.vertices)
    placed = np.column_stack([v[:, 2] + x - 0.5 * thickness, v[:, 0], v[:, 1]])
    return trimesh.Trimesh(vertices=placed, faces=np.asarray(mesh.faces), process=True)


def doorway(route_length: float = 12.0, speed: float = 0.3, offset: float = 0.0,
            door_width: float = 2.0, door_height: float = 2.3, *,
            mesh_file: str | Path | None = None, team: Team | dict | None = None) -> Scenario:
    """A wall mesh with a door; the dog walks straight through it along +x.

    The wall (8 m across y, 0.2 m thick, 3 m high, half-way along the route) has a door of
    ``door_width`` x ``door_height`` centred on ``y = 0``. With the default door (2.0 m x 2.3 m)
    the wall is the bundled ``environments/scenes/doorway.stl``, read through the mesh loader
    like a user's file; other sizes are built in memory by :func:`doorway_mesh`. The lintel is
    above the team (``z_d + r_drone + clearance = 1.85 m`` under the defaults) but the reference
    formation (2.87 m wide) is not narrower than the door.

    Parameters
    ----------
    route_length
        m, the door is half-way.
    speed
        Dog speed, m/s.
    offset
        The dog's line ``y = offset`` relative to the door's centre, m.
    door_width, door_height
        m.
    mesh_file
        Another wall mesh to read instead (its own door; the door sizes are then not used).
    """
    from environments.obstacles import Mesh
    from environments.scene import load_mesh_file

    route_length = _positive("doorway.route_length", route_length)
    speed = _positive("doorway.speed", speed)
    offset = _finite("doorway.offset", offset)
    door_width = _positive("doorway.door_width", door_width)
    door_height = _positive("doorway.door_height", door_height)
    team = _team(team)
    if door_width >= 8.0 or door_height >= CEILING:
        raise ConfigError(f"the door ({door_width} x {door_height} m) must be smaller than the "
                          f"wall (8 x {CEILING} m)", field="doorway.door_width")
    if abs(offset) >= 0.5 * door_width:
        raise ConfigError(f"|offset| = {abs(offset)} m puts the dog's line outside the door",
                          field="doorway.offset")
    shift = (route_length / 2.0 - 6.0, 0.0, 0.0)
    bundled = mesh_file is None and door_width == 2.0 and door_height == 2.3
    if mesh_file is not None or bundled:
        path = Path(mesh_file) if mesh_file is not None else SCENES_DIR / "doorway.stl"
        mesh = load_mesh_file(path, translation=shift, file=str(path))
        source = path.name
    else:
        wall = doorway_mesh(door_width=door_width, door_height=door_height)
        wall.apply_translation(shift)
        mesh = Mesh(wall)
        source = "doorway_mesh()"
    lo, hi = mesh.mesh.bounds
    lead = _lead(team)
    bounds = Bounds(lower=(-lead, float(lo[1]), 0.0),
                    upper=(route_length + lead, float(hi[1]), CEILING))
    name = "doorway-v0"
    scene = Scene(name=name, source=source, obstacles=(mesh,), bounds=bounds)
    route = StraightRoute(start=(0.0, offset), heading=0.0, speed=speed, length=route_length)
    meta = {"route_length": route_length, "speed": speed, "offset": offset,
            "door_width": door_width, "door_height": door_height,
            "door_x": route_length / 2.0, "mesh": source}
    return Scenario(name=name, scene=scene, route=route, team=team,
                    description=f"Wall mesh with a {door_width:.2f} m door; the dog walks "
                                "through", metadata=meta)


def paper_hardware(team: Team | dict | None = None) -> Scenario:
    """Paper Table I: the rigid team follows the dog for 35 s in free space.

    Parameters
    ----------
    team
        A :class:`Team`, or a mapping of overrides on the DESIGN.md defaults.
    """
    from planner.model.schedule import paper_hardware_schedule

    team = _team(team)
    # Table I: rigid formation for 35 s; the dog walks the lab's 1 m box in the hardware run.
    # ramp_s=0: the paper's idealised start at full speed, as in its experiments.
    route = StraightRoute(start=(-0.5, 0.0), heading=0.0, speed=1.0 / 35.0, length=1.0,
                          ramp_s=0.0)
    # The one-line description is the registry's (environments/registry.py).
    return Scenario(name="paper-hardware-v0", scene=None, route=route, team=team,
                    baseline=paper_hardware_schedule(team), metadata={"paper": "Table I"})


#: The virtual narrow passage of paper-mixed-v0: walls across y outside ``|y| < GAP / 2``
#: over ``x in PASSAGE_X``, m. The dog (0.3 m/s from x = 0) holds the phase-2 shape (l2 = 0.5,
#: l3 = 0.7) for t in [15, 25] s, when agents 2 and 3 are between x = 4.15 and 7.25 m; the walls
#: start 0.55 m after the first and end 0.65 m before the last, so the schedule's desired motion
#: keeps more than r_drone + clearance from them (checked in tests/test_registry.py).
PAPER_MIXED_GAP = 2.2
PAPER_MIXED_PASSAGE_X = (4.8, 6.6)


def paper_mixed(team: Team | dict | None = None) -> Scenario:
    """Paper Table II: contract, hold through a virtual 2.2 m passage, expand.

    Parameters
    ----------
    team
        A :class:`Team`, or a mapping of overrides on the DESIGN.md defaults.
    """
    from planner.model.schedule import paper_mixed_schedule

    team = _team(team)
    # ramp_s=0: the paper's idealised start at full speed, so its 35 s schedule fits.
    route = StraightRoute(start=(0.0, 0.0), heading=0.0, speed=0.3, length=0.3 * 35.0,
                          ramp_s=0.0)
    x0, x1 = PAPER_MIXED_PASSAGE_X
    half, span, height = 0.5 * PAPER_MIXED_GAP, 4.0, 3.0
    # Walls reach 1 m past the flight volume so nothing slips round their ends.
    walls = tuple(Box(center=(0.5 * (x0 + x1), side * 0.5 * (half + span + 1.0), 0.5 * height),
                      size=(x1 - x0, span + 1.0 - half, height)) for side in (1.0, -1.0))
    lead = team.l1_0 + team.min_obstacle_distance + 1.0
    scene = Scene(name="paper-mixed-v0", source="paper-mixed-v0", obstacles=walls,
                  bounds=Bounds((-lead, -span, 0.0), (route.length + lead, span, height)))
    return Scenario(name="paper-mixed-v0", scene=scene, route=route, team=team,
                    baseline=paper_mixed_schedule(team),
                    metadata={"paper": "Table II", "gap_width": PAPER_MIXED_GAP,
                              "passage_x": PAPER_MIXED_PASSAGE_X, "gap_centre_y": 0.0})


def _bundled(file: str, name: str, team: Team | dict | None, start: Any, goal: Any,
             speed: float | None) -> Scenario:
    """A scenario stored as a bundled scene file (``environments/scenes``), loaded once.

    Its one-line description is the registry's (environments/registry.py).
    """
    import dataclasses

    from environments.scene import load

    # A mapping is merged onto the file's own team, as for any scene file.
    overrides = team.to_dict() if isinstance(team, Team) else team
    sc = load(SCENES_DIR / file, start=start, goal=goal, speed=speed, team=overrides)
    return dataclasses.replace(sc, name=name, description="",
                               metadata={**sc.metadata, "scene_file": file})


def depot(team: Team | dict | None = None, start: Any = None, goal: Any = None,
          speed: float | None = None) -> Scenario:
    """The Nav2 depot SLAM map (``environments/scenes/depot.yaml``), route between pillar rows.

    Parameters
    ----------
    team
        A :class:`Team`, or a mapping of overrides on the scene file's team.
    start, goal
        ``(x, y)``, m: replan the dog's route between them.
    speed
        Dog speed, m/s.
    """
    return _bundled("depot.yaml", "depot-v0", team, start, goal, speed)


def tb3_sandbox(team: Team | dict | None = None, start: Any = None, goal: Any = None,
                speed: float | None = None) -> Scenario:
    """The Nav2 TurtleBot3 sandbox map (``environments/scenes/tb3_sandbox.yaml``).

    Parameters are as for :func:`depot`.
    """
    return _bundled("tb3_sandbox.yaml", "tb3-sandbox-v0", team, start, goal, speed)
