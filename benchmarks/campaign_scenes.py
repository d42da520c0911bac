"""Seeded random scenes of the campaign, each written as a scene file a user could run.

Every case becomes ``DIR/scenes/<case_id>.yaml`` (plus a ROS map for the occupancy-grid
families), so that ``plan-from-map DIR/scenes/<case_id>.yaml`` reproduces it exactly. A case is
a pure function of the campaign seed and its index within its family.

Families (:data:`CAMPAIGN_FAMILIES`, default counts in :data:`DEFAULT_COUNTS`):

- ``gap``: one straight gap 1.02-1.4 x the team's limit at the dog's offset, offsets up to
  0.3 m either side, wall 0.2-1.0 m thick;
- ``slalom``: two or three baffles, openings 1.6-2.6 m, random spacing and corner radius;
- ``l-corridor``, ``u-corridor``: corridors 1.8-3.0 m wide with one or two left turns, the
  route's corner radius drawn from 0.1 m (sharp) to 1.5 m;
- ``inside``: routes that start (and some that end) inside a straight or L corridor
  1.8-2.6 m wide;
- ``door-grid``: a wall with one door 1.5-2.8 m wide and random clutter, in a generated
  occupancy grid (a ROS map), start and goal planned by ``plan_route``;
- ``maps``: random start/goal pairs on the two bundled SLAM maps;
- ``warehouse``: rack rows with aisles 1.8-3.5 m wide, random start/goal pairs;
- ``forest``: round pillars (radius 0.15-0.3 m) around a walk that bends by up to 60 degrees,
  its free channel 1.02-1.5 x the team's limit wide and pinched to that width by a pillar pair
  on each leg;
- ``weave`` (run only when named, see :data:`DEFAULT_FAMILIES`): a centred gap 1.1-1.6 x the
  team's limit in a wall 0.2-1.0 m thick, which the dog crosses on a diagonal from 0.15-0.45 m
  on one side of the centre line to as far on the other, over 1.5-3 m: the team turns in the
  gap and sweeps round its corners.

Teams (``teams``): ``default`` flies the default team everywhere; ``random`` draws a team per
case (:func:`random_team`: drone radius, clearances, dog radius, reference shape, lambda_min,
altitude and limits over ranges a lab's teams span), writes it into the scene file's ``team:``
and sizes the case's passages for that team, so the planner meets teams it was not tuned on.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import ConfigError

__all__ = ["CampaignCase", "CAMPAIGN_FAMILIES", "DEFAULT_COUNTS", "DEFAULT_FAMILIES",
           "TEAM_MODES", "make_cases", "random_team", "write_case"]

#: Families in report order (a family's place is part of its cases' seeds).
CAMPAIGN_FAMILIES: tuple[str, ...] = ("gap", "slalom", "l-corridor", "u-corridor", "inside",
                                      "door-grid", "maps", "warehouse", "forest", "weave")
#: The families a campaign runs when none are named: those before ``weave``. A family added
#: later runs only when named (``--families``), so a seed's default campaign keeps drawing
#: the scenes it drew and its results stay comparable.
DEFAULT_FAMILIES: tuple[str, ...] = CAMPAIGN_FAMILIES[:CAMPAIGN_FAMILIES.index("weave")]
#: Cases per family of the default 220-case campaign (and of ``weave`` when named).
DEFAULT_COUNTS: dict[str, int] = {"gap": 50, "slalom": 20, "l-corridor": 25, "u-corridor": 20,
                                  "inside": 20, "door-grid": 25, "maps": 20, "warehouse": 20,
                                  "forest": 20, "weave": 20}
CEILING = 3.0
#: How the cases' teams are chosen (see the module docstring).
TEAM_MODES = ("default", "random")
#: Ranges :func:`random_team` draws from (uniformly), by team parameter; the reference angles
#: are offsets from 120 and 240 degrees, rad, and ``l1_0`` an offset from ``l0``, m.
TEAM_RANGES: dict[str, tuple[float, float]] = {
    "r_drone": (0.12, 0.30), "clearance": (0.05, 0.15), "r_dog": (0.20, 0.35),
    "l0": (1.0, 1.6), "l1_0": (0.0, 0.3), "theta2_0": (-0.25, 0.25),
    "theta3_0": (-0.25, 0.25), "lambda_min": (0.30, 0.45), "z_d": (1.3, 1.8),
    "v_max": (0.8, 1.5), "a_max": (1.5, 3.0)}


@dataclass(frozen=True)
class CampaignCase:
    """One random scene.

    Attributes
    ----------
    family, case_id
        Family key and unique id (``gap-007``).
    width_m
        The family's swept width (gap, opening, corridor or aisle), m; None on real maps.
    params
        Everything drawn for the case (JSON types).
    scene
        The scene file's content (a mapping as in DESIGN.md section 4).
    grid
        For occupancy-grid cases, the map cells ``(H, W)`` (True: occupied) and the cell size.
    copy_maps
        Bundled map files to copy beside the scene file.
    """

    family: str
    case_id: str
    width_m: float | None
    params: dict[str, Any]
    scene: dict[str, Any]
    grid: tuple[np.ndarray, float] | None = field(default=None, repr=False)
    copy_maps: tuple[str, ...] = ()


def _r(x: Any) -> Any:
    """Round floats (nested) for a readable scene file."""
    if isinstance(x, (list, tuple)):
        return [_r(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return round(float(x), 4)
    return x


def _box(cx: float, cy: float, sx: float, sy: float) -> dict[str, Any]:
    return {"type": "box", "center": _r([cx, cy, CEILING / 2]), "size": _r([sx, sy, CEILING])}


def _prisms(geom: Any) -> list[dict[str, Any]]:
    parts = getattr(geom, "geoms", [geom])
    out = []
    for p in parts:
        if p.is_empty or p.area < 1e-6:
            continue
        if len(p.interiors):
            raise ConfigError("a generated wall has a hole", field="campaign")
        out.append({"type": "prism", "polygon": _r([list(c) for c in p.exterior.coords[:-1]]),
                    "z": [0.0, CEILING]})
    return out


def _bounds(x0: float, y0: float, x1: float, y1: float) -> dict[str, Any]:
    return {"min": _r([x0, y0, 0.0]), "max": _r([x1, y1, CEILING])}


# -- families --------------------------------------------------------------------------------
def _gap(rng: np.random.Generator, team: Any) -> tuple[dict, dict, float]:
    from planner.optimise.limits import narrowest_passable_width

    off = round(float(rng.uniform(-0.3, 0.3)), 2)
    factor = float(rng.uniform(1.02, 1.4))
    limit = float(narrowest_passable_width(team, abs(off)).width_m)
    width = round(factor * limit, 4)
    thick = float(rng.uniform(0.2, 1.0))
    gx, cy, hs = 3.75, -off, 4.0
    lo, hi = cy - width / 2, cy + width / 2
    obstacles = [_box(gx, (-hs - 1 + lo) / 2, thick, lo + hs + 1),
                 _box(gx, (hi + hs + 1) / 2, thick, hs + 1 - hi)]
    scene = {"bounds": _bounds(-2.6, -hs, 10.1, hs), "obstacles": obstacles,
             "quadruped": {"waypoints": [[0.0, 0.0], [7.5, 0.0]], "speed": 0.3}}
    return scene, {"offset_m": off, "factor": factor, "limit_m": limit, "wall_m": thick}, width


def _weave(rng: np.random.Generator, team: Any) -> tuple[dict, dict, float]:
    from planner.optimise.limits import narrowest_passable_width

    factor = float(rng.uniform(1.1, 1.6))
    limit = float(narrowest_passable_width(team).width_m)
    width = round(factor * limit, 4)
    thick = float(rng.uniform(0.2, 1.0))
    side = round(float(rng.uniform(0.15, 0.45)), 3)
    run = round(float(rng.uniform(0.75, 1.5)), 3)
    gx, hs = 3.75, 4.0
    obstacles = [_box(gx, (-hs - 1 - width / 2) / 2, thick, hs + 1 - width / 2),
                 _box(gx, (width / 2 + hs + 1) / 2, thick, hs + 1 - width / 2)]
    wp = [[0.0, 0.0], [gx - run, -side], [gx + run, side], [7.5, side]]
    scene = {"bounds": _bounds(-2.6, -hs, 10.1, hs), "obstacles": obstacles,
             "quadruped": {"waypoints": _r(wp), "speed": 0.3}}
    return scene, {"factor": factor, "limit_m": limit, "wall_m": thick, "side_m": side,
                   "run_m": run}, width


def _slalom(rng: np.random.Generator, team: Any) -> tuple[dict, dict, float]:
    n = 2
    passage = round(float(rng.uniform(1.6, 2.6)), 3)
    spacing = float(rng.uniform(3.0, 4.0))
    cw, th = 5.0, 0.3
    radius = float(rng.uniform(0.5, 1.5))
    xs = [3.5 + k * spacing for k in range(n)]
    x_end = xs[-1] + 3.5
    x_lo, x_hi = -2.6, x_end + 2.6
    obstacles = [_box((x_lo + x_hi) / 2, cw / 2 + 0.15, x_hi - x_lo, 0.3),
                 _box((x_lo + x_hi) / 2, -cw / 2 - 0.15, x_hi - x_lo, 0.3)]
    wp = [[0.0, 0.0]]
    for k, x in enumerate(xs):
        side = 1.0 if k % 2 == 0 else -1.0
        length = cw - passage
        obstacles.append(_box(x, side * (cw / 2 - length / 2), th, length))
        wp.append([x, -side * (cw / 2 - passage / 2)])
    wp.append([x_end, 0.0])
    scene = {"bounds": _bounds(x_lo, -cw / 2, x_hi, cw / 2), "obstacles": obstacles,
             "quadruped": {"waypoints": _r(wp), "speed": 0.3, "corner_radius": _r(radius)}}
    return scene, {"n_baffles": n, "spacing_m": spacing, "corner_radius_m": radius}, passage


def _corridor(points: list, width: float, entry_cut: Any) -> list[dict[str, Any]]:
    """Walls of a corridor of ``width`` along ``points`` inside the box ``entry_cut``."""
    import shapely

    free = shapely.LineString(points).buffer(width / 2, cap_style="flat", join_style="mitre")
    return _prisms(shapely.box(*entry_cut).difference(free))


def _l_corridor(rng: np.random.Generator, team: Any) -> tuple[dict, dict, float]:
    w = round(float(rng.uniform(1.8, 3.0)), 3)
    radius = float(rng.choice([0.1, rng.uniform(0.1, 1.5)]))
    leg, entry, t = 6.5, 2.5, 0.3
    walls = _corridor([[0.0, 0.0], [leg, 0.0], [leg, leg + 3.0]], w,
                      (entry, -w / 2 - t, leg + w / 2 + t, leg - entry))
    side = team.l0 + team.r_drone + team.clearance + 1.0
    scene = {"bounds": _bounds(-2.6, -side, leg + side, leg + 2.6), "obstacles": walls,
             "quadruped": {"waypoints": [[0.0, 0.0], [leg, 0.0], [leg, leg]], "speed": 0.3,
                           "corner_radius": _r(radius)}}
    return scene, {"corner_radius_m": radius}, w


def _u_corridor(rng: np.random.Generator, team: Any) -> tuple[dict, dict, float]:
    w = round(float(rng.uniform(1.8, 3.0)), 3)
    radius = float(rng.choice([0.1, rng.uniform(0.1, 1.5)]))
    h = float(rng.uniform(max(3.0, w + 1.2), 5.0))
    leg, entry, t = 6.0, 2.5, 0.3
    walls = _corridor([[-1.0, 0.0], [leg, 0.0], [leg, h], [-1.0, h]], w,
                      (entry, -w / 2 - t, leg + w / 2 + t, h + w / 2 + t))
    scene = {"bounds": _bounds(-2.6, -w / 2 - 1.6, leg + w / 2 + t + 0.5, h + w / 2 + 1.6),
             "obstacles": walls,
             "quadruped": {"waypoints": _r([[0.0, 0.0], [leg, 0.0], [leg, h], [0.0, h]]),
                           "speed": 0.3, "corner_radius": _r(radius)}}
    return scene, {"corner_radius_m": radius, "leg_between_m": h}, w


def _inside(rng: np.random.Generator, team: Any) -> tuple[dict, dict, float]:
    w = round(float(rng.uniform(1.8, 2.6)), 3)
    t = 0.3
    if rng.uniform() < 0.5:
        walls = _corridor([[-4.0, 0.0], [11.0, 0.0]], w, (-3.0, -w / 2 - t, 8.0, w / 2 + t))
        ends = bool(rng.uniform() < 0.5)
        wp = [[0.0, 0.0], [6.0 if ends else 10.0, 0.0]]
        scene = {"bounds": _bounds(-3.0, -w / 2 - t - 0.5, 12.6, w / 2 + t + 0.5),
                 "obstacles": walls, "quadruped": {"waypoints": wp, "speed": 0.3}}
        return scene, {"kind": "straight", "ends_inside": ends}, w
    radius = float(rng.uniform(0.3, 1.5))
    leg = 6.0
    walls = _corridor([[0.0, 0.0], [leg, 0.0], [leg, leg + 3.0]], w,
                      (0.0, -w / 2 - t, leg + w / 2 + t, leg - 3.0))
    side = team.l0 + team.r_drone + team.clearance + 1.0
    scene = {"bounds": _bounds(-2.6, -side, leg + side, leg + 2.6), "obstacles": walls,
             "quadruped": {"waypoints": [[1.5, 0.0], [leg, 0.0], [leg, leg]], "speed": 0.3,
                           "corner_radius": _r(radius)}}
    return scene, {"kind": "l-corridor", "corner_radius_m": radius}, w


def _door_grid(rng: np.random.Generator, team: Any) -> tuple[dict, dict, Any, float]:
    res, W, H = 0.05, 14.0, 9.0
    nx, ny = int(W / res), int(H / res)
    occ = np.zeros((ny, nx), bool)  # row 0 at the top (largest y), as in a ROS image
    occ[:4, :] = occ[-4:, :] = True
    occ[:, :4] = occ[:, -4:] = True
    door = round(float(rng.uniform(1.5, 2.8)), 3)
    dy = float(rng.uniform(2.0 + door / 2, H - 2.0 - door / 2))
    wall_x = float(rng.uniform(6.0, 8.0))
    thick = float(rng.uniform(0.2, 0.4))

    def fill(x0: float, y0: float, x1: float, y1: float) -> None:
        c0, c1 = int(round(x0 / res)), int(round(x1 / res))
        r0, r1 = ny - int(round(y1 / res)), ny - int(round(y0 / res))
        occ[max(r0, 0):max(r1, 0), max(c0, 0):max(c1, 0)] = True

    fill(wall_x - thick / 2, 0.0, wall_x + thick / 2, dy - door / 2)
    fill(wall_x - thick / 2, dy + door / 2, wall_x + thick / 2, H)
    clutter = []
    for _ in range(int(rng.integers(4, 10))):
        sx, sy = rng.uniform(0.3, 1.2, size=2)
        x, y = rng.uniform(0.5, W - 0.5), rng.uniform(0.5, H - 0.5)
        if abs(x - wall_x) < 2.5 or x < 3.5 or x > W - 3.5:
            continue  # keep the door's approaches and the start and goal rooms open
        fill(x - sx / 2, y - sy / 2, x + sx / 2, y + sy / 2)
        clutter.append([float(x), float(y), float(sx), float(sy)])
    start = [1.8, float(rng.uniform(2.0, H - 2.0))]
    goal = [W - 1.8, float(rng.uniform(2.0, H - 2.0))]
    scene = {"bounds": _bounds(0.0, 0.0, W, H),
             "obstacles": [{"type": "occupancy_grid", "file": "CASE.map.yaml", "height": 2.5,
                            "unknown": "occupied"}],
             "quadruped": {"start": _r(start), "goal": _r(goal), "speed": 0.3}}
    params = {"door_y": dy, "wall_x": wall_x, "wall_m": thick, "clutter": clutter}
    return scene, params, (occ, res), door


def _free_point(dist: Any, dog: Any, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator,
                team_room: float, dog_room: float) -> list[float]:
    for _ in range(4000):
        p = rng.uniform(lo, hi)
        if dist(p[None, :])[0] >= team_room and dog(p[None, :])[0] >= dog_room:
            return [float(p[0]), float(p[1])]
    raise ConfigError("found no free start/goal point", field="campaign")


def _maps(rng: np.random.Generator, team: Any, index: int) -> tuple[dict, dict, tuple]:
    from benchmarks.oracle import ObstacleDistance
    from environments.generators import SCENES_DIR
    from environments.scene import load

    name = ("depot", "tb3_sandbox")[index % 2]
    base = load(SCENES_DIR / f"{name}.yaml")
    dist = ObstacleDistance(base.scene, team.z_d)
    dog = ObstacleDistance(base.scene, 0.3)
    lo = np.asarray(base.scene.bounds.lower[:2]) + 1.0
    hi = np.asarray(base.scene.bounds.upper[:2]) - 1.0
    # Room for the team at the ends: the reference shape's reach in the depot; over the low
    # walls of the sandbox the drones fly above everything.
    room, dog_room = (1.4, 0.8) if name == "depot" else (0.45, 0.45)
    for _ in range(200):
        a = _free_point(dist, dog, lo, hi, rng, room, dog_room)
        b = _free_point(dist, dog, lo, hi, rng, room, dog_room)
        if 4.0 <= math.dist(a, b) <= 9.0:
            break
    b_ = base.scene.bounds
    height = 2.5 if name == "depot" else 1.0
    scene = {"bounds": _bounds(*b_.lower[:2], *b_.upper[:2]),
             "obstacles": [{"type": "occupancy_grid", "file": f"maps/{name}.yaml",
                            "height": height, "unknown": "occupied"}],
             "quadruped": {"start": _r(a), "goal": _r(b), "speed": 0.3}}
    return scene, {"map": name}, (f"{name}.yaml", f"{name}.pgm")


def _warehouse(rng: np.random.Generator, team: Any) -> tuple[dict, dict, float]:
    aisle = round(float(rng.uniform(1.8, 3.5)), 3)
    rows, depth, length = int(rng.integers(2, 4)), 1.0, float(rng.uniform(4.0, 6.0))
    x0, end = 3.0, 3.0  # cross aisles of 3 m at both ends
    obstacles = []
    ys = [aisle + depth / 2 + k * (aisle + depth) for k in range(rows)]
    for y in ys:
        obstacles.append(_box(x0 + length / 2, y, length, depth))
    H = ys[-1] + depth / 2 + aisle
    W = x0 + length + end
    walls = [_box(W / 2, -0.15, W, 0.3), _box(W / 2, H + 0.15, W, 0.3),
             _box(-0.15, H / 2, 0.3, H), _box(W + 0.15, H / 2, 0.3, H)]
    aisles = [aisle / 2 + k * (aisle + depth) for k in range(rows + 1)]
    ka, kb = rng.choice(len(aisles), size=2, replace=True)
    start = [float(rng.uniform(1.2, x0 + length / 2)), float(aisles[ka])]
    goal = [float(rng.uniform(x0 + length / 2, W - 1.2)), float(aisles[kb])]
    scene = {"bounds": _bounds(0.0, 0.0, W, H), "obstacles": obstacles + walls,
             "quadruped": {"start": _r(start), "goal": _r(goal), "speed": 0.3}}
    return scene, {"rows": rows, "rack_length_m": length}, aisle


def _forest(rng: np.random.Generator, team: Any) -> tuple[dict, dict, float]:
    import shapely

    from environments.routes import WaypointRoute
    from planner.optimise.limits import narrowest_passable_width

    limit = float(narrowest_passable_width(team, 0.0).width_m)
    factor = float(rng.uniform(1.02, 1.5))
    width = round(factor * limit, 4)
    radius = float(rng.uniform(0.15, 0.3))
    leg1, leg2 = float(rng.uniform(6.0, 8.0)), float(rng.uniform(5.0, 7.0))
    bend = math.radians(float(rng.uniform(-60.0, 60.0)))
    corner = float(rng.uniform(0.5, 1.5))
    wp = np.array([[0.0, 0.0], [leg1, 0.0],
                   [leg1 + leg2 * math.cos(bend), leg2 * math.sin(bend)]])
    # the walk as the dog really takes it (the rounded corner cuts inside the waypoint)
    route = WaypointRoute(wp, speed=0.3, corner_radius=corner)
    walk = route.sample(np.linspace(0.0, route.duration, 600)).position[:, :2]
    path = shapely.LineString(walk)
    edge = width / 2 + radius
    pillars: list[tuple[float, float, float]] = []
    # one pinching pair on each leg, across the walk, away from the ends and the corner
    for (p0, p1), lo, hi in (((wp[0], wp[1]), 3.0, leg1 - 2.0), ((wp[1], wp[2]), 2.0,
                                                                 leg2 - 2.5)):
        u = (p1 - p0) / np.linalg.norm(p1 - p0)
        c = p0 + float(rng.uniform(lo, hi)) * u
        n = np.array([-u[1], u[0]])
        pillars += [(float(x), float(y), radius) for x, y in (c + edge * n, c - edge * n)]
    ends = [walk[0], walk[-1]]
    side = team.l0 + team.r_drone + team.clearance + 1.0
    lo_xy = np.minimum(walk.min(axis=0) - side, [-2.6, -side])
    hi_xy = walk.max(axis=0) + side
    heading = np.gradient(walk, axis=0)
    normal = np.stack([-heading[:, 1], heading[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    n_random = int(rng.integers(8, 17))
    for _ in range(200 * n_random):
        if len(pillars) == 2 + 2 + n_random:
            break
        # beside the walk, up to 2 m beyond the channel's edge, where the team flies
        r = float(rng.uniform(0.15, 0.3))
        k = int(rng.integers(0, len(walk)))
        x, y = walk[k] + (width / 2 + r + float(rng.uniform(0.0, 2.0))) * \
            float(rng.choice([-1.0, 1.0])) * normal[k]
        if not (lo_xy[0] + r <= x <= hi_xy[0] - r and lo_xy[1] + r <= y <= hi_xy[1] - r):
            continue
        if path.distance(shapely.Point(x, y)) - r < width / 2:
            continue
        # the team starts and ends in its reference shape: keep 3 m round both ends clear
        if min(math.hypot(x - e[0], y - e[1]) for e in ends) - r < 3.0:
            continue
        if any(math.hypot(x - px, y - py) - r - pr < 0.9 for px, py, pr in pillars):
            continue
        pillars.append((float(x), float(y), r))
    obstacles = [{"type": "cylinder", "center": _r([x, y, CEILING / 2]), "radius": _r(r),
                  "height": CEILING} for x, y, r in pillars]
    scene = {"bounds": _bounds(float(lo_xy[0]), float(lo_xy[1]), float(hi_xy[0]),
                               float(hi_xy[1])),
             "obstacles": obstacles,
             "quadruped": {"waypoints": _r(wp.tolist()), "speed": 0.3,
                           "corner_radius": _r(corner)}}
    params = {"factor": factor, "limit_m": limit, "bend_deg": math.degrees(bend),
              "corner_radius_m": corner, "pillars": len(pillars), "pinch_radius_m": radius}
    return scene, params, width


def random_team(rng: np.random.Generator) -> dict[str, float]:
    """A team no shape of which contradicts another (:func:`planner.optimise.limits.
    check_team_exists`), drawn from :data:`TEAM_RANGES`: the scene file's ``team:`` mapping
    (values rounded to the millimetre or milliradian)."""
    from planner.model.formation import Team
    from planner.optimise.limits import check_team_exists

    for _ in range(50):
        d = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in TEAM_RANGES.items()}
        d["l1_0"] += d["l0"]
        d["theta2_0"] += 2.0 * math.pi / 3.0
        d["theta3_0"] += 4.0 * math.pi / 3.0
        d = {k: round(v, 3) for k, v in d.items()}
        try:
            check_team_exists(Team.from_mapping(d))
        except ConfigError:
            continue
        return d
    raise ConfigError("no team among 50 draws exists", field="teams")


def _case(family: str, index: int, seed: int, team: Any, teams: str = "default"
          ) -> CampaignCase:
    # One generator per case: any case can be rebuilt alone from (seed, family, index).
    key = CAMPAIGN_FAMILIES.index(family)
    rng = np.random.default_rng([seed, key, index])
    cid = f"{family}-{index:03d}"
    drawn = None
    if teams == "random":
        from planner.model.formation import Team

        # its own stream: the default campaign's scenes stay what they were
        drawn = random_team(np.random.default_rng([seed, key, index, 1]))
        team = Team.from_mapping(drawn)
    grid, maps = None, ()
    if family == "door-grid":
        scene, params, grid, width = _door_grid(rng, team)
    elif family == "maps":
        scene, params, maps = _maps(rng, team, index)
        width = None
    else:
        make = {"gap": _gap, "slalom": _slalom, "l-corridor": _l_corridor,
                "u-corridor": _u_corridor, "inside": _inside, "warehouse": _warehouse,
                "forest": _forest, "weave": _weave}[family]
        scene, params, width = make(rng, team)
    scene = {"name": cid, **scene}
    if drawn is not None:
        scene["team"] = dict(drawn)
        params = {**params, "team": dict(drawn)}
    return CampaignCase(family, cid, width, params, scene, grid, maps)


def make_cases(counts: dict[str, int], seed: int, team: Any = None, teams: str = "default"
               ) -> list[CampaignCase]:
    """The campaign's cases, ``counts[family]`` of each family, in report order; ``teams``
    one of :data:`TEAM_MODES` (``random`` replaces ``team`` by a drawn one per case).

    Raises
    ------
    ConfigError
        For an unknown family, a negative count or an unknown team mode.
    """
    from planner.model.formation import Team

    if teams not in TEAM_MODES:
        raise ConfigError(f"expected one of {', '.join(TEAM_MODES)}, got {teams!r}",
                          field="--teams")
    team = team if team is not None else Team()
    for fam, n in counts.items():
        if fam not in CAMPAIGN_FAMILIES:
            raise ConfigError(f"unknown family '{fam}', expected some of "
                              f"{', '.join(CAMPAIGN_FAMILIES)}", field="--families")
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ConfigError(f"must be an integer >= 0, got {n!r}", field="--cases")
    return [_case(f, k, seed, team, teams) for f in CAMPAIGN_FAMILIES
            for k in range(counts.get(f, 0))]


def _write_pgm(path: Path, occ: np.ndarray) -> None:
    img = np.where(occ, 0, 254).astype(np.uint8)
    with open(path, "wb") as fh:
        fh.write(f"P5\n{img.shape[1]} {img.shape[0]}\n255\n".encode("ascii"))
        fh.write(img.tobytes())


def write_case(case: CampaignCase, folder: Path) -> Path:
    """Write the case's scene file (and map) under ``folder``; returns the scene file."""
    import yaml

    from environments.generators import SCENES_DIR

    folder.mkdir(parents=True, exist_ok=True)
    scene = dict(case.scene)
    if case.grid is not None:
        occ, res = case.grid
        _write_pgm(folder / f"{case.case_id}.pgm", occ)
        (folder / f"{case.case_id}.map.yaml").write_text(yaml.safe_dump({
            "image": f"{case.case_id}.pgm", "mode": "trinary", "resolution": res,
            "origin": [0.0, 0.0, 0.0], "negate": 0, "occupied_thresh": 0.65,
            "free_thresh": 0.25}), encoding="utf-8")
        scene["obstacles"] = [dict(o, file=f"{case.case_id}.map.yaml")
                              for o in scene["obstacles"]]
    for name in case.copy_maps:
        (folder / "maps").mkdir(exist_ok=True)
        if not (folder / "maps" / name).exists():
            shutil.copy(SCENES_DIR / "maps" / name, folder / "maps" / name)
    path = folder / f"{case.case_id}.yaml"
    path.write_text(yaml.safe_dump(scene, sort_keys=False), encoding="utf-8")
    return path
