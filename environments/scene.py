"""Scenes: obstacles, the flight volume, and loading them from every kind of input.

A :class:`Scene` is immutable. Its collision world (:attr:`Scene.world`) and distance fields
(:meth:`Scene.distance_field`) are built on first use and cached on the instance.

:func:`load` is the one entry point for users and the command line; every problem with the input
raises :class:`planner.errors.SceneError` naming the file, the field and what was expected.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from environments import resources
from environments.collision import CollisionWorld
from environments.obstacles import Box, Cylinder, Mesh, Obstacle, OccupancyGrid, Prism
from environments.resources import MAX_COORDINATE_M, MAX_NAME_CHARS, MAX_OBSTACLES
from planner.errors import SceneError
from planner.validation import number, short_repr

__all__ = ["Bounds", "Scene", "Box", "Cylinder", "Prism", "Mesh", "OccupancyGrid"]


@dataclass(frozen=True)
class Bounds:
    """An axis-aligned flight volume (geofence), the scene file's ``bounds``."""

    lower: np.ndarray
    """Lower corner ``(x, y, z)`` in G, m, shape ``(3,)``."""
    upper: np.ndarray
    """Upper corner ``(x, y, z)`` in G, m, shape ``(3,)``; ``upper > lower`` in every axis."""

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=float).ravel()
        hi = np.asarray(self.upper, dtype=float).ravel()
        if lo.shape != (3,) or hi.shape != (3,):
            raise SceneError(f"bounds need min and max of 3 numbers, got {lo.tolist()} and "
                             f"{hi.tolist()}", field="bounds")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise SceneError("bounds must be finite", field="bounds")
        if np.any(hi <= lo):
            raise SceneError(f"need bounds.min < bounds.max in every axis, got min "
                             f"{lo.tolist()}, max {hi.tolist()}", field="bounds.max")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """True for points inside or on the volume, bool ``(K,)``; ``points (K, 3)``, m."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all((p >= self.lower) & (p <= self.upper), axis=1)

    def margin(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the volume's nearest face, m, ``(K,)`` (positive inside), of
        points ``(K, 3)``; of points ``(K, 2)``, to its nearest side (x, y faces alone)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        n = p.shape[1]
        return np.min(np.minimum(p - self.lower[:n], self.upper[:n] - p), axis=1)


@dataclass(frozen=True, eq=False)
class Scene:
    """Obstacles and flight volume of one planning task.

    Attributes
    ----------
    name
        Free text.
    source
        Where it was loaded from (a file name or registry name), or None.
    obstacles
        The obstacles (:class:`Box`, :class:`Cylinder`, :class:`Prism`, :class:`Mesh`,
        :class:`OccupancyGrid`), in G.
    bounds
        Flight volume, or None when unbounded.
    """

    name: str
    source: str | None = None
    obstacles: tuple[Obstacle, ...] = ()
    bounds: Bounds | None = None
    _fields: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", tuple(self.obstacles))

    @functools.cached_property
    def world(self) -> CollisionWorld:
        """The FCL collision world of all obstacles (built once)."""
        solids, owners = [], []
        for k, obs in enumerate(self.obstacles):
            parts = obs.solids()
            solids.extend(parts)
            owners.extend([k] * len(parts))
        return CollisionWorld(solids, owners)

    @property
    def footprint_tolerance(self) -> float:
        """How far :meth:`footprint` may reach beyond the true cross-sections, m."""
        return max((float(o.footprint_tolerance) for o in self.obstacles), default=0.0)

    def footprint(self, z: float, band: float = 0.0) -> Any:
        """Obstacles' cross-section at altitude ``z`` (a shapely geometry, m), cached.

        With ``band > 0`` (m), the projection onto the plane of everything between
        ``z - band`` and ``z + band``: a sphere of radius ``band`` at altitude ``z`` is then
        at least as far from the obstacles as its centre is from this footprint.
        """
        import shapely

        band = number("band", band, nonnegative=True, unit="m", error=SceneError)
        key = ("footprint", float(z), band)
        if key not in self._fields:
            parts = [o.section(float(z), band) for o in self.obstacles]
            parts = [p for p in parts if not p.is_empty]
            self._fields[key] = shapely.union_all(parts) if parts else shapely.Polygon()
        return self._fields[key]

    def default_region(self, margin: float = 2.0) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` for fields: the bounds, else obstacles plus ``margin``."""
        if self.bounds is not None:
            lo, hi = self.bounds.lower, self.bounds.upper
            return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        b = self.world.bounds()
        if b is None:
            return (-margin, -margin, margin, margin)
        lo, hi = b
        return (float(lo[0]) - margin, float(lo[1]) - margin, float(hi[0]) + margin,
                float(hi[1]) + margin)

    def distance_field(self, z: float, region: tuple[float, float, float, float] | None = None,
                       resolution: float = 0.05, band: float = 0.0) -> Any:
        """The :class:`environments.distance_field.DistanceField2D` at altitude ``z`` (cached).

        Parameters
        ----------
        z
            Altitude, m.
        region
            ``(xmin, ymin, xmax, ymax)``, m; None: :meth:`default_region`.
        resolution
            Grid spacing, m.
        band
            Half-height of the slab projected into the field, m (see :meth:`footprint`);
            ``band = r_drone`` makes the field a lower bound of the 3-D clearance of drone
            spheres at altitude ``z``.
        """
        from environments.distance_field import DistanceField2D

        key = ("field", float(z), None if region is None else tuple(map(float, region)),
               float(resolution), float(band))
        if key not in self._fields:
            self._fields[key] = DistanceField2D.from_scene(self, z, region, resolution,
                                                           band=band)
        return self._fields[key]

    def clearance(self, points: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """Signed distance of spheres to obstacles, m, ``(K,)`` (``world.distance``)."""
        return self.world.distance(points, radius).distance


def _finite_number(value: Any, *, file: str | None, field: str) -> float:
    # Bounded: FCL crashes the process on huge sizes and centres (environments.resources).
    return number(field, value, file=file, error=SceneError, bound=MAX_COORDINATE_M)


# ----------------------------------------------------------------------------------------------
# loading
# ----------------------------------------------------------------------------------------------
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".glb", ".gltf", ".off")
_TOP_KEYS = ("name", "bounds", "obstacles", "quadruped", "team")
# Read-only tables: no module-level mutable state.
_OBSTACLE_KEYS = MappingProxyType({
    "box": ("type", "center", "size", "yaw"),
    "cylinder": ("type", "center", "radius", "height"),
    "prism": ("type", "polygon", "z"),
    "mesh": ("type", "file", "scale", "translation", "yaw"),
    "occupancy_grid": ("type", "file", "height", "unknown"),
})
_REQUIRED = MappingProxyType({
    "box": ("center", "size"),
    "cylinder": ("center", "radius", "height"),
    "prism": ("polygon", "z"),
    "mesh": ("file",),
    "occupancy_grid": ("file",),
})
_QUADRUPED_KEYS = ("waypoints", "trajectory", "start", "goal", "speed", "corner_radius",
                   "corner_shape", "corner_tolerance", "ramp", "speed_profile")
#: The dog's walking speed when the scene gives none, m/s (DESIGN.md section 2).
DEFAULT_DOG_SPEED = 0.3
#: Wall height of a bare ROS map, m.
DEFAULT_WALL_HEIGHT = 2.5


def _did_you_mean(word: str, options: Any) -> str:
    import difflib

    close = difflib.get_close_matches(str(word), list(options), n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


def _check_keys(data: dict, allowed: Any, *, file: str | None, prefix: str, what: str) -> None:
    for key in data:
        if key not in allowed:
            raise SceneError(f"unknown {what} '{key}'{_did_you_mean(key, allowed)}", file=file,
                             field=f"{prefix}{key}")


def _vector(value: Any, n: int, *, file: str | None, field: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise SceneError(f"expected a list of {n} numbers, got {short_repr(value)}", file=file,
                         field=field)
    return tuple(_finite_number(v, file=file, field=field) for v in value)


def _points2(value: Any, *, file: str | None, field: str, at_least: int) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) < at_least:
        raise SceneError(f"expected a list of at least {at_least} [x, y] points, got "
                         f"{short_repr(value)}", file=file, field=field)
    return np.array([_vector(p, 2, file=file, field=f"{field}[{k}]")
                     for k, p in enumerate(value)])


def _resolve(base_dir: Any, name: Any, *, file: str | None, field: str) -> Any:
    from pathlib import Path

    if not isinstance(name, str) or not name.strip():
        raise SceneError(f"expected a file name, got {name!r}", file=file, field=field)
    p = Path(name)
    if not p.is_absolute():
        p = Path(base_dir) / p
    if not p.is_file():
        raise SceneError(f"file '{name}' not found", file=file, field=field)
    return p


def load_mesh_file(path: Any, *, scale: Any = 1.0, translation: Any = (0.0, 0.0, 0.0),
                   yaw: float = 0.0, file: str | None = None, field: str = "file") -> Mesh:
    """Load a mesh with trimesh (STL, OBJ, PLY, GLB, ...) and place it in G.

    ``scale`` (a number or 3 numbers) is applied first, then ``yaw`` about z, then
    ``translation`` (m).
    """
    import trimesh

    name = str(path)
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many types for bad files
        raise SceneError(f"cannot read mesh '{name}' ({exc.__class__.__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else 'bad file'})",
                         file=file, field=field) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SceneError(f"mesh '{name}' has no triangles (empty or truncated file)",
                         file=file, field=field)
    s = np.asarray(scale, dtype=float) * np.ones(3)
    T = np.eye(4)
    c, sn = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag(s)
    T[:3, 3] = np.asarray(translation, dtype=float)
    mesh = mesh.copy()
    mesh.apply_transform(T)
    if not mesh.is_watertight:
        # Exported meshes often repeat vertices along seams; merged, the surface may close.
        mesh.merge_vertices()
    try:
        return Mesh(mesh, file=name)
    except SceneError as exc:
        raise SceneError(f"mesh '{name}': {exc.problem}", file=file, field=field) from None


def load_occupancy_obstacle(path: Any, *, height: float = DEFAULT_WALL_HEIGHT,
                            unknown: str = "occupied", data: dict | None = None
                            ) -> OccupancyGrid:
    """Read a ROS map (``data``: its YAML already parsed) and extrude it to ``height`` (m).

    Unknown cells count as ``unknown`` says (``occupied`` or ``free``). Errors name the map
    file and its field.
    """
    from environments.occupancy import read_map

    grid = read_map(path, data)  # its errors name the map file itself
    return OccupancyGrid(rectangles=grid.rectangles(unknown), origin=grid.info.origin,
                         height=float(height), file=str(path), unknown=unknown, grid=grid)


def _obstacle(item: Any, k: int, *, file: str | None, base_dir: Any) -> Obstacle:
    where = f"obstacles[{k}]"
    if not isinstance(item, dict):
        raise SceneError(f"expected a mapping with a 'type', got {item!r}", file=file,
                         field=where)
    if "type" not in item:
        raise SceneError(f"missing 'type' (one of {', '.join(_OBSTACLE_KEYS)})", file=file,
                         field=f"{where}.type")
    kind = item["type"]
    if kind not in _OBSTACLE_KEYS:
        raise SceneError(f"unknown obstacle type {kind!r}, expected one of "
                         f"{', '.join(_OBSTACLE_KEYS)}{_did_you_mean(kind, _OBSTACLE_KEYS)}",
                         file=file, field=f"{where}.type")
    _check_keys(item, _OBSTACLE_KEYS[kind], file=file, prefix=f"{where}.",
                what=f"{kind} field")
    for req in _REQUIRED[kind]:
        if req not in item:
            raise SceneError(f"missing required field of a {kind}", file=file,
                             field=f"{where}.{req}")
    f = f"{where}."
    try:
        if kind == "box":
            size = _vector(item["size"], 3, file=file, field=f + "size")
            if min(size) <= 0.0:
                raise SceneError(f"sizes must be > 0 m, got {list(size)}", file=file,
                                 field=f + "size")
            return Box(center=_vector(item["center"], 3, file=file, field=f + "center"),
                       size=size, yaw=_finite_number(item.get("yaw", 0.0), file=file,
                                                     field=f + "yaw"))
        if kind == "cylinder":
            for key in ("radius", "height"):
                v = _finite_number(item[key], file=file, field=f + key)
                if v <= 0.0:
                    raise SceneError(f"must be > 0 m, got {v!r}", file=file, field=f + key)
            return Cylinder(center=_vector(item["center"], 3, file=file, field=f + "center"),
                            radius=float(item["radius"]), height=float(item["height"]))
        if kind == "prism":
            poly = _points2(item["polygon"], file=file, field=f + "polygon", at_least=3)
            z = _vector(item["z"], 2, file=file, field=f + "z")
            return Prism(polygon=tuple(map(tuple, poly)), z=z)
        if kind == "mesh":
            path = _resolve(base_dir, item["file"], file=file, field=f + "file")
            scale = item.get("scale", 1.0)
            if isinstance(scale, (list, tuple)):
                scale = _vector(scale, 3, file=file, field=f + "scale")
            else:
                scale = _finite_number(scale, file=file, field=f + "scale")
            if np.any(np.asarray(scale) <= 0.0):
                raise SceneError(f"must be > 0, got {scale!r}", file=file, field=f + "scale")
            tr = _vector(item.get("translation", [0.0, 0.0, 0.0]), 3, file=file,
                         field=f + "translation")
            yaw = _finite_number(item.get("yaw", 0.0), file=file, field=f + "yaw")
            return load_mesh_file(path, scale=scale, translation=tr, yaw=yaw, file=file,
                                  field=f + "file")
        path = _resolve(base_dir, item["file"], file=file, field=f + "file")
        height = number(f + "height", item.get("height", DEFAULT_WALL_HEIGHT), positive=True,
                        unit="m", file=file, error=SceneError)
        unknown = item.get("unknown", "occupied")
        if unknown not in ("occupied", "free"):
            raise SceneError(f"expected 'occupied' or 'free', got {unknown!r}"
                             f"{_did_you_mean(unknown, ('occupied', 'free'))}", file=file,
                             field=f + "unknown")
        return load_occupancy_obstacle(path, height=height, unknown=unknown)
    except SceneError as exc:
        if exc.file is not None and exc.file != file:
            raise  # a problem inside a referenced file names that file
        fld = exc.field if exc.field and exc.field.startswith(where) else \
            f"{where}.{exc.field}" if exc.field else where
        raise SceneError(exc.problem, file=file, field=fld) from None


def _bounds(data: Any, *, file: str | None) -> Bounds:
    if not isinstance(data, dict):
        raise SceneError(f"expected {{min: [x, y, z], max: [x, y, z]}}, got {data!r}",
                         file=file, field="bounds")
    _check_keys(data, ("min", "max"), file=file, prefix="bounds.", what="bounds field")
    for key in ("min", "max"):
        if key not in data:
            raise SceneError("missing required field", file=file, field=f"bounds.{key}")
    lo = _vector(data["min"], 3, file=file, field="bounds.min")
    hi = _vector(data["max"], 3, file=file, field="bounds.max")
    try:
        return Bounds(np.array(lo), np.array(hi))
    except SceneError as exc:
        raise SceneError(exc.problem, file=file, field=exc.field) from None


def _route_from_spec(spec: dict, scene: Scene, team: Any, *, file: str | None, base_dir: Any,
                     field: str = "quadruped") -> Any:
    from environments import routes
    from planner.errors import ConfigError

    _check_keys(spec, _QUADRUPED_KEYS, file=file, prefix=f"{field}.", what="quadruped field")
    has_wp = spec.get("waypoints") is not None
    has_traj = spec.get("trajectory") is not None
    has_sg = spec.get("start") is not None or spec.get("goal") is not None
    if has_wp + has_traj + has_sg != 1:
        raise SceneError("give exactly one of: waypoints, trajectory, or start and goal"
                         + (" (got several)" if has_wp + has_traj + has_sg > 1 else ""),
                         file=file, field=field)
    speed = spec.get("speed", DEFAULT_DOG_SPEED)
    speed = number(f"{field}.speed", speed, positive=True, unit="m/s", file=file,
                   error=SceneError, bound=MAX_COORDINATE_M)
    corner = spec.get("corner_radius")
    if corner is None:
        # Corners the team can fly round within its speed limit.
        corner = routes.team_turn_radius(team, speed)
        if not math.isfinite(corner):
            raise SceneError(f"the dog's speed {speed} m/s leaves the drones (v_max "
                             f"{team.v_max} m/s) no margin to follow it", file=file,
                             field=f"{field}.speed")
    corner = number(f"{field}.corner_radius", corner, nonnegative=True, unit="m", file=file,
                    error=SceneError)
    shape = spec.get("corner_shape", "smooth")
    if shape not in ("smooth", "arc"):
        raise SceneError(f"expected 'smooth' or 'arc', got {shape!r}"
                         f"{_did_you_mean(shape, ('smooth', 'arc'))}", file=file,
                         field=f"{field}.corner_shape")
    # Seconds the dog takes to reach its speed from rest and to stop (0: starts at full speed).
    ramp = number(f"{field}.ramp", spec.get("ramp", routes.DEFAULT_RAMP_S), nonnegative=True,
                  unit="s", file=file, error=SceneError)
    # Slow for corners that would swing the drones past their limits (false: constant speed).
    profile = spec.get("speed_profile", True)
    if not isinstance(profile, bool):
        raise SceneError(f"expected true or false, got {profile!r}", file=file,
                         field=f"{field}.speed_profile")
    if "corner_tolerance" in spec and not has_wp:
        raise SceneError("corner_tolerance applies to waypoints only (a planned route's corners "
                         "are checked on the rounded path itself)", file=file,
                         field=f"{field}.corner_tolerance")
    try:
        if has_wp:
            wp = _points2(spec["waypoints"], file=file, field=f"{field}.waypoints", at_least=2)
            _check_walk(float(np.sum(np.linalg.norm(np.diff(wp, axis=0), axis=1))), speed,
                        file=file, field=f"{field}.waypoints", speed_field=f"{field}.speed")
            tolerance = spec.get("corner_tolerance")
            if tolerance is not None:
                tolerance = number(f"{field}.corner_tolerance", tolerance, positive=True,
                                   unit="m", file=file, error=SceneError)
            return routes.WaypointRoute(wp, speed=speed, corner_radius=corner,
                                        corner_shape=shape, ramp_s=ramp,
                                        corner_tolerance=tolerance,
                                        speed_limits=routes.SpeedLimits.for_team(team)
                                        if profile else None)
        if has_traj:
            if "ramp" in spec:
                raise SceneError("ramp does not apply to a trajectory file (its times do)",
                                 file=file, field=f"{field}.ramp")
            if "speed" in spec:
                raise SceneError("speed does not apply to a trajectory file (its times do)",
                                 file=file, field=f"{field}.speed")
            if "speed_profile" in spec:
                raise SceneError("speed_profile does not apply to a trajectory file (its times "
                                 "do)", file=file, field=f"{field}.speed_profile")
            path = _resolve(base_dir, spec["trajectory"], file=file,
                            field=f"{field}.trajectory")
            return routes.CsvRoute.from_file(path)
        for key in ("start", "goal"):
            if spec.get(key) is None:
                raise SceneError(f"start and goal go together; {key} is missing", file=file,
                                 field=f"{field}.{key}")
        start = _vector(spec["start"], 2, file=file, field=f"{field}.start")
        # The goal may carry the dog's final heading: [x, y, yaw] (DESIGN.md 4, additions).
        n_goal = 3 if isinstance(spec["goal"], (list, tuple)) and len(spec["goal"]) == 3 else 2
        goal = _vector(spec["goal"], n_goal, file=file, field=f"{field}.goal")
        _check_walk(math.dist(start, goal[:2]), speed, file=file, field=f"{field}.goal",
                    speed_field=f"{field}.speed")
        _check_route_grid(scene, start, goal[:2], file=file, field=f"{field}.start")
        return routes.plan_route(scene, start, goal, team, speed=speed, corner_radius=corner,
                                 corner_shape=shape, ramp_s=ramp, speed_profile=profile)
    except SceneError as exc:
        if exc.file is None:
            fld = exc.field if exc.field and exc.field.startswith(field) else \
                f"{field}.{exc.field}" if exc.field else field
            raise SceneError(exc.problem, file=file, field=fld) from None
        raise
    except ConfigError as exc:  # raised by the route classes, which know no file
        fld = exc.field.replace("route.", f"{field}.", 1) if exc.field else field
        raise SceneError(exc.problem, file=file, field=fld) from None


#: The command-line option of each route field that can be given there.
_ROUTE_OPTIONS = MappingProxyType({"waypoints": "--waypoints", "start": "--start",
                                   "goal": "--goal", "speed": "--speed"})


def _route_from(spec: dict, scene: Scene, team: Any, *, file: str | None, base_dir: Any,
                field: str = "quadruped", options: Any = ()) -> Any:
    """The dog's route of ``spec``, checked against this machine's limits before it is built.

    ``options``: keys of ``spec`` given on the command line; an error about one names the
    option (``--start``), not the scene field the user never wrote.
    """
    try:
        route = _route_from_spec(spec, scene, team, file=file, base_dir=base_dir, field=field)
        _check_walk(float(route.duration), 1.0, file=file, field=field, what="lasts")
        _check_dog_speed(route, team, file=file, field=field)
    except SceneError as exc:
        for key in options:
            prefix = f"{field}.{key}"
            if key in _ROUTE_OPTIONS and exc.field and (
                    exc.field == prefix or exc.field.startswith((prefix + ".", prefix + "["))):
                raise SceneError(exc.problem, file=exc.file,
                                 field=_ROUTE_OPTIONS[key] + exc.field[len(prefix):]) from None
        raise
    return route


def _check_walk(length: float, speed: float, *, file: str | None, field: str,
                what: str = "is", speed_field: str | None = None) -> None:
    """Refuse a route whose walk lasts longer than this machine can plan (before building it).

    ``length`` in m and ``speed`` in m/s (or a duration in s and 1.0). The error names
    ``speed_field`` when the route would fit at the default walking speed (the speed is then
    what is wrong), else ``field``.
    """
    limits = resources.machine_limits()
    duration = length / speed
    if duration > limits.max_route_duration_s:
        if speed_field and length / DEFAULT_DOG_SPEED <= limits.max_route_duration_s:
            field = speed_field
        size = (f"{length:.4g} m at {speed:g} m/s, {duration:.4g} s" if what == "is"
                else f"{duration:.4g} s")
        raise SceneError(f"the dog's route {what} {size}; this machine plans walks of at most "
                         f"{limits.max_route_duration_s:.0f} s ({limits.max_knots} knots; "
                         f"README, resource limits)", file=file, field=field)


def _check_route_grid(scene: Scene, start: Any, goal: Any, *, file: str | None,
                      field: str) -> None:
    """Refuse a start/goal route whose planning grid would not fit in memory.

    The grid of :func:`environments.routes.plan_route`: the flight volume (or the obstacles'
    extent with room around start and goal) at the finest map resolution, else 0.1 m.
    """
    x0, y0, x1, y1 = scene.default_region()
    x0, x1 = min(x0, start[0], goal[0]), max(x1, start[0], goal[0])
    y0, y1 = min(y0, start[1], goal[1]), max(y1, start[1], goal[1])
    res = min((o.grid.info.resolution for o in scene.obstacles
               if getattr(o, "grid", None) is not None), default=0.1)
    cells = (x1 - x0) / res * ((y1 - y0) / res)
    limit = resources.machine_limits().max_route_grid_cells
    if cells > limit:
        raise SceneError(f"planning the route from start to goal needs a grid of {cells:.3g} "
                         f"cells ({x1 - x0:.4g} x {y1 - y0:.4g} m at {res:g} m); this machine "
                         f"plans on at most {limit:.3g} (README, resource limits; give "
                         "waypoints instead)", file=file, field=field)


def _check_dog_speed(route: Any, team: Any, *, file: str | None, field: str) -> None:
    """Refuse a route the drones cannot follow: the dog faster than ``v_max`` anywhere."""
    n = int(min(max(route.duration / 0.01, 2), 2_000_000))
    t = np.linspace(0.0, route.duration, n)
    state = route.sample(t)
    speed = np.linalg.norm(state.velocity, axis=1)
    k = int(np.argmax(speed))
    if speed[k] > team.v_max + 1e-9:
        x, y = state.position[k]
        raise SceneError(f"the dog moves at {speed[k]:.3g} m/s at t = {t[k]:.2f} s (x = "
                         f"{x:.2f}, y = {y:.2f} m); the drones fly at most v_max = "
                         f"{team.v_max:g} m/s and cannot follow it", file=file, field=field)


def scene_from_dict(data: Any, *, source: str = "<scene>", base_dir: Any = ".",
                    route_overrides: dict | None = None, team: dict | None = None) -> Any:
    """Build a Scenario from the contents of a scene file (DESIGN.md section 4).

    Parameters
    ----------
    data
        The parsed YAML mapping.
    source
        Name used in messages (the file name).
    base_dir
        Folder that relative file names are resolved against.
    route_overrides
        ``quadruped`` fields that replace the file's route (from the command line).
    team
        Team overrides applied on top of the file's ``team``.

    Raises
    ------
    SceneError
        For every malformed input, naming ``source`` and the field.
    """
    from environments.scenario import Scenario
    from planner.errors import ConfigError
    from planner.model.formation import Team

    file = source
    if not isinstance(data, dict):
        raise SceneError(f"expected a mapping of scene fields, got {type(data).__name__}",
                         file=file)
    _check_keys(data, _TOP_KEYS, file=file, prefix="", what="scene field")
    name = data.get("name", None)
    if name is None:
        from pathlib import Path

        name = Path(str(source)).stem
    if not isinstance(name, str):
        raise SceneError(f"expected text, got {short_repr(name)}", file=file, field="name")
    if len(name) > MAX_NAME_CHARS or "\n" in name:
        raise SceneError(f"expected one line of at most {MAX_NAME_CHARS} characters, got "
                         f"{len(name)}", file=file, field="name")
    bounds = _bounds(data["bounds"], file=file) if data.get("bounds") is not None else None
    items = data.get("obstacles", []) or []
    if not isinstance(items, list):
        raise SceneError(f"expected a list of obstacles, got {type(items).__name__}",
                         file=file, field="obstacles")
    if len(items) > MAX_OBSTACLES:
        raise SceneError(f"{len(items)} obstacles; a scene lists at most {MAX_OBSTACLES} "
                         "(merge them into meshes or an occupancy grid)", file=file,
                         field="obstacles")
    obstacles = tuple(_obstacle(it, k, file=file, base_dir=base_dir)
                      for k, it in enumerate(items))
    try:
        team_obj = Team.from_mapping(data.get("team"), file=file)
    except ConfigError as exc:
        raise SceneError(exc.problem, file=exc.file or file, field=exc.field) from None
    team_obj = _team_override(team, team_obj)
    _check_team(team_obj, file=file)
    scene = Scene(name=name, source=str(source), obstacles=obstacles, bounds=bounds)
    spec = data.get("quadruped")
    if route_overrides:
        # A route given on the command line replaces the file's route; a speed alone (or a
        # corner radius) only changes how the file's route is walked.
        base = dict(spec) if isinstance(spec, dict) else {}
        if any(k in route_overrides for k in ("waypoints", "trajectory", "start", "goal")):
            for k in ("waypoints", "trajectory", "start", "goal"):
                base.pop(k, None)
        base.update(route_overrides)
        spec = base
    if spec is None:
        raise SceneError("missing the dog's route: give quadruped.waypoints, "
                         "quadruped.trajectory or quadruped.start and quadruped.goal",
                         file=file, field="quadruped")
    if not isinstance(spec, dict):
        raise SceneError(f"expected a mapping, got {spec!r}", file=file, field="quadruped")
    route = _route_from(spec, scene, team_obj, file=file, base_dir=base_dir,
                        options=tuple(route_overrides or ()))
    return Scenario(name=name, scene=scene, route=route, team=team_obj,
                    description=f"scene file {source}", metadata={"source": str(source)})


def _read_yaml(path: Any) -> Any:
    from planner.io.yamlfile import read_yaml

    data = read_yaml(path, error=SceneError)
    if data is None:
        raise SceneError("the file is empty", file=str(path))
    return data


def load(source: Any, *, start: Any = None, goal: Any = None, waypoints: Any = None,
         speed: float | None = None, team: dict | None = None) -> Any:
    """Load a planning task from any input kind.

    Parameters
    ----------
    source
        A scene YAML, a bare ROS map YAML, a Gazebo SDF world (``.sdf``, ``.world``;
        :mod:`environments.sdf`) or a bare mesh file (STL, OBJ, PLY, GLB, ...). A registered
        scenario name is resolved by :func:`planner.pipeline.load`, not here.
    start, goal
        ``(x, y)``, m: plan the dog's route between them (required with a bare map or mesh,
        unless ``waypoints`` are given; override the scene file's route).
    waypoints
        ``(K, 2)``, m: the dog's route (overrides the scene file's route).
    speed
        Dog speed, m/s.
    team
        A :class:`planner.model.formation.Team`, or a mapping of overrides (names as in DESIGN.md
        section 2) applied on top of the scene's team.

    Returns
    -------
    Scenario

    Raises
    ------
    SceneError
        One line naming the file, the field and the problem.
    """
    from pathlib import Path

    overrides: dict[str, Any] = {}
    if waypoints is not None:
        overrides["waypoints"] = [list(map(float, p)) for p in np.asarray(waypoints, float)]
    if start is not None or goal is not None:
        overrides["start"] = None if start is None else [float(v) for v in start]
        overrides["goal"] = None if goal is None else [float(v) for v in goal]
    if speed is not None:
        overrides["speed"] = speed
    text = str(source)
    path = Path(text)
    if not path.exists():
        raise SceneError("no such file", file=text)
    if path.is_dir():
        raise SceneError("is a folder, expected a scene file, map YAML or mesh", file=text)
    suffix = path.suffix.lower()
    if suffix in MESH_SUFFIXES:
        mesh = load_mesh_file(path, file=text)
        data = {"name": path.stem, "obstacles": []}
        return _bare(data, [mesh], text, path, overrides, team)
    if suffix in (".sdf", ".world"):
        from environments.sdf import read_sdf_world  # Gazebo worlds: environments/sdf.py

        world = read_sdf_world(path, load_mesh=load_mesh_file)
        return _bare({"name": world.name}, list(world.obstacles), text, path, overrides, team)
    if suffix not in (".yaml", ".yml"):
        raise SceneError(f"unsupported file type '{suffix}', expected a scene or map YAML "
                         f"(.yaml), a Gazebo world (.sdf, .world) or a mesh "
                         f"({', '.join(MESH_SUFFIXES)})", file=text)
    data = _read_yaml(path)
    if isinstance(data, dict) and "image" in data and "obstacles" not in data:
        obs = load_occupancy_obstacle(path, data=data)
        return _bare({"name": path.stem}, [obs], text, path, overrides, team)
    return scene_from_dict(data, source=text, base_dir=path.parent,
                           route_overrides=overrides or None, team=team)


def _team_override(team: Any, base: Any) -> Any:
    """``base`` with the overrides ``team`` (a Team replaces it, a mapping is merged)."""
    from planner.model.formation import Team

    if team is None:
        return base
    if isinstance(team, Team):
        return team
    # ConfigError (an InputError) names the team field; let it through unchanged.
    return Team.from_mapping(team, field="team", base=base)


#: What a bare input is called in a scenario's description, by file suffix.
_BARE_KIND = MappingProxyType({".yaml": "map", ".yml": "map", ".sdf": "SDF world",
                               ".world": "SDF world"})


def _check_team(team: Any, *, file: str) -> None:
    """A team no formation shape can fly is bad input (exit 2), found before any planning."""
    from planner.errors import ConfigError
    from planner.optimise.limits import check_team_exists

    try:
        check_team_exists(team, file=file)
    except ConfigError as exc:
        raise SceneError(exc.problem, file=exc.file, field=exc.field) from None


def _bare(data: dict, obstacles: list, text: str, path: Any, overrides: dict,
          team: dict | None) -> Any:
    """A scenario from a bare map or mesh: bounds from its extent, route from the overrides."""
    from environments.scenario import Scenario
    from planner.model.formation import Team

    if not overrides or ("waypoints" not in overrides and "start" not in overrides):
        raise SceneError("a bare map or mesh needs the dog's route: give start and goal "
                         "(--start X,Y --goal X,Y) or waypoints", file=text, field="quadruped")
    team_obj = _team_override(team, Team())
    _check_team(team_obj, file=text)
    scene = Scene(name=data["name"], source=text, obstacles=tuple(obstacles))
    lo, hi = scene.world.bounds() if not scene.world.is_empty else (np.zeros(3), np.ones(3))
    lo, hi = lo[:2].copy(), hi[:2].copy()
    grid = getattr(obstacles[0], "grid", None) if obstacles else None
    if grid is not None:
        # A map is the whole world: its extent is the flight volume.
        corners = grid.to_global(np.array([[0, 0], [1, 0], [0, 1], [1, 1]])
                                 * np.array(grid.extent()[2:]))
        lo, hi = corners.min(axis=0), corners.max(axis=0)
    else:
        # A mesh says nothing about the free space around it: take in the route's points and
        # room for the team around them.
        pts = [np.asarray(overrides[k], float).reshape(-1, 2)
               for k in ("waypoints", "start", "goal") if overrides.get(k) is not None]
        if pts:
            reach = team_obj.l1_0 + team_obj.min_obstacle_distance + 1.0
            allp = np.vstack(pts)
            lo = np.minimum(lo, allp.min(axis=0) - reach)
            hi = np.maximum(hi, allp.max(axis=0) + reach)
    top = max(float(scene.world.bounds()[1][2]) if not scene.world.is_empty else 0.0,
              team_obj.z_d + team_obj.min_obstacle_distance + 0.5)
    bounds = Bounds(np.array([lo[0], lo[1], 0.0]), np.array([hi[0], hi[1], top]))
    scene = Scene(name=data["name"], source=text, obstacles=tuple(obstacles), bounds=bounds)
    route = _route_from(overrides, scene, team_obj, file=text, base_dir=path.parent,
                        field="quadruped", options=tuple(overrides))
    return Scenario(name=data["name"], scene=scene, route=route, team=team_obj,
                    description=f"bare {_BARE_KIND.get(path.suffix.lower(), 'mesh')} {text}",
                    metadata={"source": text})
