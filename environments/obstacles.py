"""Typed obstacles of a scene (DESIGN.md section 4) and their collision solids.

Each obstacle knows two things: the solids it is made of (for the FCL world,
:mod:`environments.collision`) and its cross-section at an altitude (a shapely geometry, for the
distance field and the plots). Coordinates are in G, metres; yaw in radians about z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from environments.collision import BoxSolid, CylinderSolid, MeshSolid, PrismSolid, Solid
from environments.resources import MAX_COORDINATE_M, MIN_SIZE_M
from planner.errors import SceneError
from planner.validation import number, short_repr

__all__ = ["Box", "Cylinder", "Prism", "Mesh", "OccupancyGrid", "Obstacle", "CIRCLE_SEGMENTS"]

#: Segments per quarter circle of a cylinder's cross-section polygon.
CIRCLE_SEGMENTS = 32


def _vec(name: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"expected {n} finite numbers, got {short_repr(value)}",
                         field=name) from None
    if len(v) != n:
        raise SceneError(f"expected {n} numbers, got {len(v)}: {short_repr(list(v))}",
                         field=name)
    # Bounded: FCL crashes the process on huge sizes and centres (environments.resources).
    return tuple(number(name, x, unit="m", error=SceneError, bound=MAX_COORDINATE_M)
                 for x in v)


@dataclass(frozen=True)
class Box:
    """A box standing on its own axes, rotated by ``yaw`` about z (scene type ``box``)."""

    center: tuple[float, float, float]
    """Centre ``(x, y, z)`` in G, m."""
    size: tuple[float, float, float]
    """Edge lengths ``(sx, sy, sz)`` along the box's own axes, m, each > 0."""
    yaw: float = 0.0
    """Rotation about the vertical axis through the centre, rad."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec("center", self.center, 3))
        object.__setattr__(self, "size", _vec("size", self.size, 3))
        if min(self.size) < MIN_SIZE_M:
            raise SceneError(f"sizes must be >= {MIN_SIZE_M:g} m, got {list(self.size)}",
                             field="size")
        object.__setattr__(self, "yaw", number("yaw", self.yaw, error=SceneError))

    kind = "box"
    footprint_tolerance = 0.0

    def solids(self) -> list[Solid]:
        return [BoxSolid(self.center, self.size, self.yaw)]

    def section(self, z: float, band: float = 0.0) -> Any:
        import shapely
        from shapely import affinity

        if abs(z - self.center[2]) > 0.5 * self.size[2] + band:
            return shapely.Polygon()
        hx, hy = 0.5 * self.size[0], 0.5 * self.size[1]
        poly = shapely.box(-hx, -hy, hx, hy)
        poly = affinity.rotate(poly, self.yaw, origin=(0.0, 0.0), use_radians=True)
        return affinity.translate(poly, self.center[0], self.center[1])


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder (scene type ``cylinder``)."""

    center: tuple[float, float, float]
    """Centre ``(x, y, z)`` half-way up, in G, m."""
    radius: float
    """Radius, m, > 0."""
    height: float
    """Height, m, > 0."""

    kind = "cylinder"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec("center", self.center, 3))
        for name in ("radius", "height"):
            v = number(name, getattr(self, name), positive=True, unit="m", error=SceneError,
                       bound=MAX_COORDINATE_M)
            if v < MIN_SIZE_M:
                raise SceneError(f"must be >= {MIN_SIZE_M:g} m, got {v!r}", field=name)
            object.__setattr__(self, name, v)

    @property
    def footprint_tolerance(self) -> float:
        """How far the circumscribed polygon reaches beyond the circle, m."""
        return self.radius * (1.0 / math.cos(math.pi / (4 * CIRCLE_SEGMENTS)) - 1.0)

    def solids(self) -> list[Solid]:
        return [CylinderSolid(self.center, self.radius, self.height)]

    def section(self, z: float, band: float = 0.0) -> Any:
        import shapely

        if abs(z - self.center[2]) > 0.5 * self.height + band:
            return shapely.Polygon()
        # Circumscribed polygon: the cross-section never comes out smaller than the circle.
        r = self.radius / math.cos(math.pi / (4 * CIRCLE_SEGMENTS))
        a = (np.arange(4 * CIRCLE_SEGMENTS) + 0.5) * (2 * math.pi / (4 * CIRCLE_SEGMENTS))
        return shapely.Polygon(np.column_stack([self.center[0] + r * np.cos(a),
                                                self.center[1] + r * np.sin(a)]))


@dataclass(frozen=True)
class Prism:
    """A polygon extruded vertically (scene type ``prism``)."""

    polygon: tuple[tuple[float, float], ...]
    """Vertices ``((x, y), ...)`` in G, m: at least 3, a simple polygon, either orientation."""
    z: tuple[float, float]
    """``(zmin, zmax)``, m, ``zmax > zmin``."""

    kind = "prism"
    footprint_tolerance = 0.0

    def __post_init__(self) -> None:
        import shapely

        try:
            pts = [tuple(p) for p in self.polygon]
        except TypeError:
            raise SceneError(f"expected a list of [x, y], got {self.polygon!r}",
                             field="polygon") from None
        pts = [_vec(f"polygon[{k}]", p, 2) for k, p in enumerate(pts)]
        if len(pts) < 3:
            raise SceneError(f"a polygon needs at least 3 vertices, got {len(pts)}",
                             field="polygon")
        z = _vec("z", self.z, 2)
        if z[1] - z[0] < MIN_SIZE_M:
            raise SceneError(f"need z = [zmin, zmax] with zmax > zmin (by >= {MIN_SIZE_M:g} m), "
                             f"got {list(z)}", field="z")
        poly = shapely.Polygon(pts)
        if not poly.is_valid or poly.area < MIN_SIZE_M**2:
            reason = shapely.is_valid_reason(poly)
            raise SceneError(f"polygon is not a simple polygon ({reason})", field="polygon")
        object.__setattr__(self, "polygon", tuple(pts))
        object.__setattr__(self, "z", z)

    def shape(self) -> Any:
        """The polygon as a shapely ``Polygon``."""
        import shapely

        return shapely.Polygon(self.polygon)

    def solids(self) -> list[Solid]:
        return [PrismSolid(self.shape(), self.z[0], self.z[1])]

    def section(self, z: float, band: float = 0.0) -> Any:
        import shapely

        if not self.z[0] - band <= z <= self.z[1] + band:
            return shapely.Polygon()
        return self.shape()


@dataclass(frozen=True, eq=False)
class Mesh:
    """A closed triangle mesh in G (already scaled, rotated and translated).

    Attributes
    ----------
    mesh
        A watertight ``trimesh.Trimesh``.
    file
        Where it came from (for messages), or None.
    """

    mesh: Any
    file: str | None = None

    kind = "mesh"
    footprint_tolerance = 0.0

    def __post_init__(self) -> None:
        if len(self.mesh.faces) == 0:
            raise SceneError("mesh has no triangles", file=self.file, field="file")
        extent = float(np.max(np.abs(self.mesh.bounds)))
        if not math.isfinite(extent) or extent > MAX_COORDINATE_M:
            raise SceneError(f"vertices reach {extent:g} m from the origin; at most "
                             f"{MAX_COORDINATE_M:g} m", file=self.file, field="file")
        if not self.mesh.is_watertight:
            raise SceneError("mesh is not watertight (closed), so its inside is undefined; "
                             "close its holes", file=self.file, field="file")

    def solids(self) -> list[Solid]:
        return [MeshSolid(self.mesh)]

    def section(self, z: float, band: float = 0.0) -> Any:
        import shapely

        lo, hi = self.mesh.bounds
        if not lo[2] - band <= z <= hi[2] + band:
            return shapely.Polygon()
        if band > 0.0:
            return self._slab(z, band)
        return self._plane(z)

    def _slab(self, z: float, band: float) -> Any:
        """Projection of the solid's part in ``[z - band, z + band]`` onto the xy plane.

        That projection is the projection of the part's boundary: the surface clipped to the
        slab plus the two cross-sections at its ends.
        """
        import shapely
        from trimesh.intersections import slice_mesh_plane

        sub = slice_mesh_plane(self.mesh, [0.0, 0.0, 1.0], [0.0, 0.0, z - band], cap=False)
        if len(sub.faces):
            sub = slice_mesh_plane(sub, [0.0, 0.0, -1.0], [0.0, 0.0, z + band], cap=False)
        parts = [self._plane(z - band), self._plane(z + band)]
        if len(sub.faces):
            tri = np.asarray(sub.vertices)[np.asarray(sub.faces)][:, :, :2]
            area = 0.5 * np.abs((tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
                                - (tri[:, 1, 1] - tri[:, 0, 1]) * (tri[:, 2, 0] - tri[:, 0, 0]))
            parts.extend(shapely.polygons(tri[area > 1e-12]))
        parts = [p for p in parts if not p.is_empty]
        return shapely.union_all(parts) if parts else shapely.Polygon()

    def _plane(self, z: float) -> Any:
        import shapely
        from trimesh.intersections import mesh_plane

        lo, hi = self.mesh.bounds
        if not lo[2] <= z <= hi[2]:
            return shapely.Polygon()

        # The plane cuts the closed surface in closed loops of segments; shapely's build_area
        # turns the linework into polygons (holes by even-odd nesting).
        segments = mesh_plane(self.mesh, plane_normal=[0.0, 0.0, 1.0],
                              plane_origin=[0.0, 0.0, z])
        if len(segments) == 0:
            return shapely.Polygon()
        # Endpoints computed from neighbouring faces differ by round-off: snap them to 1 nm.
        xy = np.round(np.asarray(segments)[:, :, :2] * 1e9) / 1e9
        lines = shapely.line_merge(shapely.union_all(shapely.linestrings(xy)))
        area = shapely.build_area(lines)
        return area if area.area > 0.0 else shapely.Polygon()


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """An occupancy grid map extruded to a wall height (see :mod:`environments.occupancy`).

    Attributes
    ----------
    rectangles
        Occupied space as axis-aligned rectangles in the map frame ``(x0, y0, x1, y1)``, m,
        shape ``(R, 4)``.
    origin
        The map's origin ``(x, y, yaw)`` in G (m, m, rad): the map frame is rotated by yaw.
    height
        Wall height, m: the solids span ``z in [0, height]``.
    file
        The map YAML, for messages.
    """

    rectangles: np.ndarray = field(repr=False)
    origin: tuple[float, float, float]
    height: float
    file: str | None = None
    unknown: str = "occupied"
    """How unknown cells of ``grid`` were counted: ``occupied`` or ``free``."""
    grid: Any = field(default=None, repr=False, compare=False)
    """The classified :class:`environments.occupancy.OccupancyMap`, when loaded from a file."""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    kind = "occupancy_grid"
    footprint_tolerance = 0.0

    def solids(self) -> list[Solid]:
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        out: list[Solid] = []
        for x0, y0, x1, y1 in np.asarray(self.rectangles, float):
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            out.append(BoxSolid((ox + c * cx - s * cy, oy + s * cx + c * cy, 0.5 * self.height),
                                (x1 - x0, y1 - y0, self.height), yaw))
        return out

    def section(self, z: float, band: float = 0.0) -> Any:
        import shapely
        from shapely import affinity

        if not -band <= z <= self.height + band:
            return shapely.Polygon()
        if "union" not in self._cache:
            r = np.asarray(self.rectangles, float)
            boxes = shapely.box(r[:, 0], r[:, 1], r[:, 2], r[:, 3]) if len(r) else []
            u = shapely.union_all(boxes) if len(r) else shapely.Polygon()
            ox, oy, yaw = self.origin
            u = affinity.rotate(u, yaw, origin=(0.0, 0.0), use_radians=True)
            self._cache["union"] = affinity.translate(u, ox, oy)
        return self._cache["union"]


Obstacle = Box | Cylinder | Prism | Mesh | OccupancyGrid
