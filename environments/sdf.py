"""Gazebo SDF worlds as scenes: the collision geometry of a world's static models.

``plan-from-map world.sdf --start X,Y --goal X,Y`` reads a world with this module (the paper's
team flew in Gazebo). What it reads:

- every ``<model>`` under ``<world>`` whose ``<static>`` is true (nested models inherit it),
  its ``<link>`` elements and their ``<collision>`` geometry (``<visual>`` is ignored: planning
  is against what collides); models that are not static (robots, movable objects) are left out;
- geometry ``<box>``, ``<cylinder>``, ``<sphere>``, ``<plane>``, ``<mesh>`` (any format
  trimesh reads, with ``<scale>``), ``<capsule>``, ``<ellipsoid>`` and ``<polyline>``, under
  ``<pose>`` elements composed from the world down (model, nested models, link, collision;
  ``x y z roll pitch yaw`` with SDF's fixed-axis roll-pitch-yaw, ``degrees="true"`` and
  ``rotation_format="quat_xyzw"`` understood);
- ``<include>`` of a model by ``<uri>`` (``model://NAME``, a folder with ``model.config`` /
  ``model.sdf``, or a path relative to the including file), with its ``<name>``, ``<pose>`` and
  ``<static>`` overrides. ``model://`` and mesh URIs are searched in the including file's folder,
  then in every folder of ``GZ_SIM_RESOURCE_PATH`` (``:``-separated), as Gazebo does;
  ``https://fuel.gazebosim.org/1.0/OWNER/models/NAME`` URIs (and files inside such models) are
  read from the local Fuel cache where Gazebo keeps what it downloaded (``~/.gz/fuel`` or
  ``GZ_FUEL_CACHE_PATH``), never fetched.

How geometry becomes obstacles (:mod:`environments.obstacles`): a box or cylinder that stands
upright (any yaw) stays a ``Box`` or ``Cylinder``, an upright polyline a ``Prism``; tilted ones,
spheres, capsules, ellipsoids and meshes become a ``Mesh`` (the round shapes as polyhedra that
contain the true surface, so the obstacle is never smaller than the solid). A plane facing up
at or below ``z = 0`` is the ground, which the flight volume already starts on; any other plane
is a 5 cm slab behind its face.

Anything it cannot read is bad input (``SceneError``, exit 2) naming the file and the element's
path, e.g. ``world/model[terrain]/link[l]/collision[c]/geometry/heightmap``: heightmaps and other
geometry kinds, URIs it cannot resolve (a Fuel model that is not in the cache), poses
relative to other frames, malformed numbers.
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import numpy as np

from planner.errors import SceneError

__all__ = ["FUEL_CACHE_VAR", "RESOURCE_PATH_VAR", "SDF_SUFFIXES", "SPHERE_SUBDIVISIONS", "SdfWorld",
           "circumscribed_cylinder", "circumscribed_sphere", "read_sdf_world"]

#: File suffixes read as SDF worlds.
SDF_SUFFIXES = (".sdf", ".world")
#: The environment variable Gazebo (gz-sim) searches for ``model://`` URIs and meshes.
RESOURCE_PATH_VAR = "GZ_SIM_RESOURCE_PATH"
#: Where Gazebo's Fuel client keeps downloaded models (default ``~/.gz/fuel``).
FUEL_CACHE_VAR = "GZ_FUEL_CACHE_PATH"
#: Subdivisions of the icosphere that draws a sphere (3: 1,280 triangles).
SPHERE_SUBDIVISIONS = 3
#: Sides of the prism that draws a tilted cylinder.
CYLINDER_SECTIONS = 64
#: Thickness of the slab that stands for a plane that is not the ground, m.
PLANE_THICKNESS = 0.05
#: Deepest chain of includes followed (a model that includes itself stops here).
MAX_INCLUDE_DEPTH = 16
_TOL = 1e-9


@dataclass(frozen=True)
class SdfWorld:
    """What :func:`read_sdf_world` found.

    Attributes
    ----------
    name
        The world's ``name`` attribute (or the file's stem).
    obstacles
        The static collision geometry as obstacles in G (m).
    skipped
        Names of the models left out because they are not static.
    """

    name: str
    obstacles: tuple[Any, ...]
    skipped: tuple[str, ...] = ()


@dataclass(frozen=True)
class _Where:
    """The file being read and the element path inside it, for messages and relative URIs."""

    file: Path
    path: str
    depth: int
    load_mesh: Callable[..., Any]
    """The mesh reader (:func:`read_sdf_world`'s ``load_mesh``)."""

    def child(self, element: ET.Element) -> _Where:
        name = element.get("name")
        return self.at(self.file, f"{self.path}/{element.tag}" + (f"[{name}]" if name else ""))

    def at(self, file: Path, path: str, deeper: bool = False) -> _Where:
        """The same reading context in another file or element (an include one level down)."""
        return _Where(file, path, self.depth + int(deeper), self.load_mesh)

    def error(self, problem: str, element: ET.Element | None = None) -> SceneError:
        field = self.child(element).path if element is not None else self.path
        return SceneError(problem, file=str(self.file), field=field)


# ----------------------------------------------------------------------------------------------
# numbers and poses
# ----------------------------------------------------------------------------------------------
def _numbers(element: ET.Element, n: int, where: _Where) -> np.ndarray:
    text = (element.text or "").split()
    try:
        values = np.array([float(v) for v in text], dtype=float)
    except ValueError:
        raise where.error(f"expected {n} numbers, got {' '.join(text)!r}", element) from None
    if values.size != n or not np.all(np.isfinite(values)):
        raise where.error(f"expected {n} finite numbers, got {' '.join(text)!r}", element)
    return values


def _child_numbers(element: ET.Element, tag: str, n: int, where: _Where,
                   default: Any = None) -> np.ndarray:
    sub = element.find(tag)
    if sub is None:
        if default is None:
            raise where.error(f"missing <{tag}>", element)
        return np.asarray(default, float)
    return _numbers(sub, n, where.child(element))


def _pose(element: ET.Element, where: _Where) -> np.ndarray:
    """The 4x4 transform of an element's ``<pose>`` (identity without one)."""
    from scipy.spatial.transform import Rotation

    pose = element.find("pose")
    T = np.eye(4)
    if pose is None:
        return T
    here = where.child(element)
    relative = (pose.get("relative_to") or "").strip()
    if relative:
        raise here.error(f"pose relative_to='{relative}' is not supported; only poses "
                         "relative to the parent element are read", pose)
    form = (pose.get("rotation_format") or "euler_rpy").strip()
    if form == "quat_xyzw":
        v = _numbers(pose, 7, here)
        if np.linalg.norm(v[3:]) < _TOL:
            raise here.error("the quaternion is zero", pose)
        R = Rotation.from_quat(v[3:] / np.linalg.norm(v[3:])).as_matrix()
    elif form == "euler_rpy":
        v = _numbers(pose, 6, here)
        angles = np.radians(v[3:]) if pose.get("degrees", "").strip() == "true" else v[3:]
        # SDF's roll-pitch-yaw turns about the fixed x, y, z axes in that order.
        R = Rotation.from_euler("xyz", angles).as_matrix()
    else:
        raise here.error(f"unknown rotation_format '{form}' (euler_rpy or quat_xyzw)", pose)
    T[:3, :3], T[:3, 3] = R, v[:3]
    return T


def _flag(element: ET.Element, tag: str, where: _Where) -> bool | None:
    sub = element.find(tag)
    if sub is None:
        return None
    text = (sub.text or "").strip().lower()
    if text in ("true", "1"):
        return True
    if text in ("false", "0"):
        return False
    raise where.child(element).error(f"expected true or false, got {text!r}", sub)


# ----------------------------------------------------------------------------------------------
# geometry
# ----------------------------------------------------------------------------------------------
def circumscribed_sphere(radius: float, center: Any = (0.0, 0.0, 0.0)) -> Any:
    """An icosphere whose faces all lie at or outside a sphere of ``radius`` (m)."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=SPHERE_SUBDIVISIONS, radius=1.0)
    inner = float(np.min(np.abs(np.einsum("ij,ij->i", mesh.face_normals,
                                          mesh.triangles[:, 0]))))
    mesh.apply_scale(radius / inner)
    mesh.apply_translation(np.asarray(center, float))
    return mesh


def circumscribed_cylinder(radius: float, length: float) -> Any:
    """A prism along z around the origin whose sides lie at or outside the cylinder (m)."""
    import trimesh

    r = radius / math.cos(math.pi / CYLINDER_SECTIONS)
    return trimesh.creation.cylinder(radius=r, height=length, sections=CYLINDER_SECTIONS)


def _upright_yaw(R: np.ndarray) -> tuple[float, tuple[int, int, int]] | None:
    """For a rotation that keeps one local axis vertical: the yaw and the axes' order.

    Returns ``(yaw, (a, b, c))``: local axis ``c`` is vertical and local axis ``a`` points along
    ``yaw`` in the horizontal plane; None when no local axis is vertical.
    """
    for c in range(3):
        if abs(abs(R[2, c]) - 1.0) < 1e-9:
            a, b = [k for k in range(3) if k != c]
            return math.atan2(R[1, a], R[0, a]), (a, b, c)
    return None


def _mesh_obstacle(mesh: Any, T: np.ndarray, where: _Where, element: ET.Element) -> Any:
    from environments.obstacles import Mesh

    mesh = mesh.copy()
    mesh.apply_transform(T)
    try:
        return Mesh(mesh, file=str(where.file))
    except SceneError as exc:
        raise where.error(exc.problem, element) from None


def _box(size: np.ndarray, T: np.ndarray, where: _Where, element: ET.Element) -> Any:
    import trimesh

    from environments.obstacles import Box

    if np.any(size <= 0.0):
        raise where.error(f"box sizes must be > 0 m, got {size.tolist()}", element)
    upright = _upright_yaw(T[:3, :3])
    if upright is not None:
        yaw, (a, b, c) = upright
        return Box(center=tuple(T[:3, 3]), size=(size[a], size[b], size[c]), yaw=yaw)
    return _mesh_obstacle(trimesh.creation.box(extents=size), T, where, element)


def _geometry(geometry: ET.Element, T: np.ndarray, where: _Where) -> Any | None:
    """One ``<geometry>`` under the transform ``T`` as an obstacle (None for the ground)."""
    from environments.obstacles import Cylinder

    kinds = [g for g in geometry if g.tag != "empty"]
    if not kinds:
        return None
    if len(kinds) > 1:
        raise where.error(f"expected one shape, got {', '.join(g.tag for g in kinds)}",
                          geometry)
    shape = kinds[0]
    here = where.child(geometry)
    if shape.tag == "box":
        return _box(_child_numbers(shape, "size", 3, here), T, here, shape)
    if shape.tag in ("cylinder", "sphere"):
        r = float(_child_numbers(shape, "radius", 1, here)[0])
        length = float(_child_numbers(shape, "length", 1, here)[0]) \
            if shape.tag == "cylinder" else 1.0
        if r <= 0.0 or length <= 0.0:
            raise here.error(f"radius and length must be > 0 m, got {r} and {length}", shape)
        if shape.tag == "sphere":
            return _mesh_obstacle(circumscribed_sphere(r), T, here, shape)
        if abs(abs(T[2, 2]) - 1.0) < 1e-9:
            return Cylinder(center=tuple(T[:3, 3]), radius=r, height=length)
        return _mesh_obstacle(circumscribed_cylinder(r, length), T, here, shape)
    if shape.tag == "plane":
        return _plane(shape, T, here)
    if shape.tag == "mesh":
        return _mesh(shape, T, here)
    if shape.tag in ("capsule", "ellipsoid"):
        return _mesh_obstacle(_round_shape(shape, here), T, here, shape)
    if shape.tag == "polyline":
        return _polyline(geometry, T, where)
    raise here.error(f"<{shape.tag}> geometry is not supported (box, cylinder, sphere, plane, "
                     "mesh, capsule, ellipsoid and polyline are)", shape)


def _round_shape(shape: ET.Element, where: _Where) -> Any:
    """A capsule or an ellipsoid as a polyhedron that contains it (in its own frame)."""
    import trimesh

    ball = circumscribed_sphere(1.0)
    if shape.tag == "ellipsoid":
        radii = _child_numbers(shape, "radii", 3, where)
        if np.any(radii <= 0.0):
            raise where.error(f"radii must be > 0 m, got {radii.tolist()}", shape)
        # an affine map keeps the unit ball inside the polyhedron that contains it
        ball.apply_scale(radii)
        return ball
    r = float(_child_numbers(shape, "radius", 1, where)[0])
    length = float(_child_numbers(shape, "length", 1, where)[0])
    if r <= 0.0 or length <= 0.0:
        raise where.error(f"radius and length must be > 0 m, got {r} and {length}", shape)
    # the capsule is the hull of two balls; the hull of two polyhedra around them holds it
    pts = np.asarray(ball.vertices) * r
    ends = np.vstack([pts + (0.0, 0.0, 0.5 * length), pts - (0.0, 0.0, 0.5 * length)])
    return trimesh.convex.convex_hull(ends)


def _polyline(geometry: ET.Element, T: np.ndarray, where: _Where) -> Any:
    """A ``<polyline>``: its points extruded ``height`` up its frame's z axis."""
    import shapely

    from environments.collision import extrude_polygon
    from environments.obstacles import Prism

    here = where.child(geometry)
    shape = geometry.find("polyline")
    points = [_numbers(p, 2, here.child(shape)) for p in shape.findall("point")]
    height = float(_child_numbers(shape, "height", 1, here, default=(1.0,))[0])
    polygon = shapely.Polygon(points) if len(points) >= 3 else shapely.Polygon()
    if not polygon.is_valid or polygon.area <= 0.0 or height <= 0.0:
        raise here.error(f"a polyline needs at least 3 points making a simple polygon and a "
                         f"height > 0 m, got {len(points)} points and height {height}", shape)
    if abs(T[2, 2] - 1.0) < 1e-9:
        xy = np.column_stack([np.asarray(points), np.zeros(len(points)), np.ones(len(points))])
        world = (T @ xy.T).T
        return Prism(polygon=tuple(map(tuple, world[:, :2])), z=(T[2, 3], T[2, 3] + height))
    return _mesh_obstacle(extrude_polygon(polygon, height), T, here, shape)


def _plane(shape: ET.Element, T: np.ndarray, where: _Where) -> Any | None:
    normal = _child_numbers(shape, "normal", 3, where, default=(0.0, 0.0, 1.0))
    size = _child_numbers(shape, "size", 2, where, default=(1.0, 1.0))
    if np.linalg.norm(normal) < _TOL or np.any(size <= 0.0):
        raise where.error(f"a plane needs a non-zero normal and sizes > 0 m, got normal "
                          f"{normal.tolist()}, size {size.tolist()}", shape)
    n = T[:3, :3] @ (normal / np.linalg.norm(normal))
    if n[2] > 1.0 - 1e-9 and T[2, 3] <= _TOL:
        return None  # the ground: the flight volume starts on it
    from scipy.spatial.transform import Rotation

    # The plane's own frame: z along its normal; the slab lies behind the face.
    align, _ = Rotation.align_vectors([normal / np.linalg.norm(normal)], [[0.0, 0.0, 1.0]])
    local = np.eye(4)
    local[:3, :3] = align.as_matrix()
    local[:3, 3] = -0.5 * PLANE_THICKNESS * normal / np.linalg.norm(normal)
    return _box(np.array([size[0], size[1], PLANE_THICKNESS]), T @ local, where, shape)


def _fuel_root() -> Path:
    return Path(os.environ.get(FUEL_CACHE_VAR) or Path.home() / ".gz" / "fuel")


def _fuel_cache(url: str) -> list[Path] | None:
    """Where Gazebo's Fuel client caches a model URL (or a file in it), or None if not one.

    ``https://HOST/1.0/OWNER/models/NAME[/VERSION|tip][/files][/PATH]`` is cached under
    ``<cache>/HOST/<owner>/models/<name>/<version>/PATH`` (owner and name in lower case);
    without a version the newest cached one. Returns the candidate paths ([] when the model is
    not cached).
    """
    found = re.match(r"https?://([^/]+)/1\.0/([^/]+)/models/([^/]+)(?:/(\d+|tip))?"
                     r"(?:/files)?(?:/(.*))?$", url.strip().rstrip("/"))
    if not found:
        return None
    host, owner, name, version, rest = found.groups()
    base = _fuel_root() / host / unquote(owner).lower() / "models" / unquote(name).lower()
    if version and version != "tip":
        versions = [base / version]
    else:
        cached = [p for p in base.glob("*") if p.is_dir() and p.name.isdigit()]
        versions = sorted(cached, key=lambda p: int(p.name), reverse=True)[:1]
    return [v / unquote(rest) if rest else v for v in versions]


def _resolve(uri: str, where: _Where, element: ET.Element) -> Path:
    """A URI of a mesh or an included model as a local path (searched as Gazebo does)."""
    text = uri.strip()
    if text.startswith("file://"):
        candidates = [Path(text[len("file://"):])]
    elif text.startswith("model://"):
        rest = text[len("model://"):]
        roots = [where.file.parent] + [Path(p) for p in
                                       os.environ.get(RESOURCE_PATH_VAR, "").split(os.pathsep)
                                       if p]
        candidates = [root / rest for root in roots]
    elif text.startswith(("https://", "http://")):
        candidates = _fuel_cache(text)
        if candidates is None:
            raise where.error(f"cannot resolve URI '{text}': only model://, file://, paths and "
                              "Gazebo Fuel models already in the local Fuel cache are read "
                              "(nothing is downloaded)", element)
        if not candidates:
            raise where.error(f"cannot resolve URI '{text}': the model is not in the Fuel cache "
                              f"{_fuel_root()} (nothing is downloaded; fetch it once with Gazebo, "
                              f"or set {FUEL_CACHE_VAR})", element)
    elif "://" in text:
        raise where.error(f"cannot resolve URI '{text}': only model://, file://, paths and "
                          "cached Fuel models are read (nothing is downloaded)", element)
    else:
        p = Path(text)
        candidates = [p] if p.is_absolute() else [where.file.parent / p]
    for c in candidates:
        if c.exists():
            return c
    searched = ", ".join(str(c.parent) for c in candidates) or "nowhere"
    hint = f" (set {RESOURCE_PATH_VAR})" if text.startswith("model://") else ""
    raise where.error(f"cannot resolve URI '{text}': not found in {searched}{hint}", element)


def _mesh(shape: ET.Element, T: np.ndarray, where: _Where) -> Any:
    uri = shape.find("uri")
    if uri is None or not (uri.text or "").strip():
        raise where.error("a mesh needs a <uri>", shape)
    if shape.find("submesh") is not None:
        raise where.error("<submesh> is not supported; export the part as its own mesh",
                          shape)
    path = _resolve(uri.text or "", where.child(shape), uri)
    scale = _child_numbers(shape, "scale", 3, where.child(shape), default=(1.0, 1.0, 1.0))
    mesh = where.load_mesh(path, scale=scale, file=str(where.file),
                          field=where.child(shape).child(uri).path)
    return _mesh_obstacle(mesh.mesh, T, where, shape)


# ----------------------------------------------------------------------------------------------
# models, includes, the world
# ----------------------------------------------------------------------------------------------
def _model_file(folder: Path, where: _Where, element: ET.Element) -> Path:
    """The SDF file of a model folder: the one ``model.config`` names, else ``model.sdf``."""
    config = folder / "model.config"
    if config.is_file():
        try:
            root = ET.parse(config).getroot()
        except ET.ParseError as exc:
            raise SceneError(f"invalid XML ({exc})", file=str(config)) from None
        names = [(e.text or "").strip() for e in root.iter("sdf") if (e.text or "").strip()]
        if names:
            return folder / names[-1]
    if (folder / "model.sdf").is_file():
        return folder / "model.sdf"
    raise where.error(f"model folder '{folder}' has neither model.config nor model.sdf",
                      element)


def _include(inc: ET.Element, parent_T: np.ndarray, parent_static: bool, where: _Where,
             out: list[Any], skipped: list[str]) -> None:
    here = where.child(inc)
    if where.depth >= MAX_INCLUDE_DEPTH:
        raise here.error(f"includes nest deeper than {MAX_INCLUDE_DEPTH} (a model that "
                         "includes itself?)")
    uri = inc.find("uri")
    if uri is None or not (uri.text or "").strip():
        raise here.error("an <include> needs a <uri>")
    target = _resolve(uri.text or "", here, uri)
    file = _model_file(target, here, uri) if target.is_dir() else target
    model = _parse(file).find("model")
    if model is None:
        raise SceneError("expected an <sdf> with a <model>", file=str(file), field="sdf")
    name = (inc.findtext("name") or "").strip() or model.get("name") or file.stem
    inner = where.at(file, f"sdf/model[{name}]", deeper=True)
    # The include's own pose and static flag stand in for the model's.
    pose = _pose(inc, where) if inc.find("pose") is not None else _pose(model,
                                                                        where.at(file, "sdf"))
    static = _flag(inc, "static", where)
    if static is None:
        static = parent_static or bool(_flag(model, "static", where.at(file, "sdf")))
    _model(model, parent_T @ pose, static, inner, out, skipped, name)


def _model(model: ET.Element, T: np.ndarray, static: bool, here: _Where, out: list[Any],
           skipped: list[str], name: str) -> None:
    """Collect the static collision geometry of a model placed at ``T`` (its frame in G)."""
    for child in model:
        if child.tag == "model":
            flag = _flag(child, "static", here)
            _model(child, T @ _pose(child, here), static or bool(flag), here.child(child), out,
                   skipped, f"{name}::{child.get('name') or ''}")
        elif child.tag == "include":
            _include(child, T, static, here, out, skipped)
    if not static:
        if model.find("link") is not None:
            skipped.append(name)
        return
    for link in model.findall("link"):
        link_where = here.child(link)
        TL = T @ _pose(link, here)
        for col in link.findall("collision"):
            col_where = link_where.child(col)
            geometry = col.find("geometry")
            if geometry is None:
                raise col_where.error("a <collision> needs a <geometry>")
            obs = _geometry(geometry, TL @ _pose(col, link_where), col_where)
            if obs is not None:
                out.append(obs)


def _parse(file: Path) -> ET.Element:
    try:
        root = ET.parse(file).getroot()
    except ET.ParseError as exc:
        raise SceneError(f"invalid XML ({exc})", file=str(file)) from None
    except OSError as exc:
        raise SceneError(f"cannot read the file ({exc.strerror})", file=str(file)) from None
    if root.tag != "sdf":
        raise SceneError(f"expected an <sdf> root element, got <{root.tag}>", file=str(file))
    return root


def read_sdf_world(path: str | os.PathLike, *, load_mesh: Callable[..., Any]) -> SdfWorld:
    """Read the static collision geometry of an SDF world (see the module docstring).

    Parameters
    ----------
    path
        The ``.sdf`` / ``.world`` file; relative URIs are taken from its folder.
    load_mesh
        Reads a mesh file into an :class:`environments.obstacles.Mesh`, called as
        ``load_mesh(path, scale=(sx, sy, sz), file=..., field=...)``:
        :func:`environments.scene.load_mesh_file`, which :func:`environments.scene.load` passes
        (given, not imported, so that this module and the scene loader do not import each
        other).

    Returns
    -------
    SdfWorld

    Raises
    ------
    SceneError
        Naming the file and the element path, for anything it cannot read.
    """
    file = Path(path)
    root = _parse(file)
    world = root.find("world")
    if world is None:
        raise SceneError("expected a <world> in the <sdf>", file=str(file), field="sdf")
    where = _Where(file, f"world[{world.get('name')}]" if world.get("name") else "world", 0,
                   load_mesh)
    out: list[Any] = []
    skipped: list[str] = []
    for child in world:
        if child.tag == "model":
            _model(child, _pose(child, where), bool(_flag(child, "static", where)),
                   where.child(child), out, skipped, child.get("name") or "")
        elif child.tag == "include":
            _include(child, np.eye(4), False, where, out, skipped)
    return SdfWorld(name=world.get("name") or file.stem, obstacles=tuple(out),
                    skipped=tuple(skipped))
