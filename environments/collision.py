"""The collision world: obstacles as python-fcl objects and batched distance queries.

Every obstacle of a scene becomes one or more *solids* (:class:`BoxSolid`, :class:`CylinderSolid`,
:class:`PrismSolid`, :class:`MeshSolid`). Each solid is registered in one FCL broad-phase manager.
Queries work on drone spheres (centre and radius) and return *signed* distances (metres, negative
when the sphere penetrates), measured from the sphere's surface to the nearest obstacle surface.

How the numbers are made, and why (DESIGN.md section 6):

- Outside every solid, the distance is FCL's *unsigned* distance from the sphere's centre (a
  zero-radius FCL sphere) to the nearest solid, minus the radius. For primitives FCL uses exact
  closed forms there (agreement with the analytic distance ~1e-15 m); for meshes it is the exact
  point-triangle distance of the BVH. FCL's signed mode (GJK/EPA) was measured to be off by up to
  2e-4 m, so it is not used.
- Inside a solid, FCL cannot be trusted (a ``BVHModel`` is a hollow surface; penetration depth of
  primitives comes from EPA), so inside-ness and depth are computed here in closed form (boxes,
  cylinders), with shapely (prisms) or with trimesh (``contains`` and ``closest_point``, meshes).
  Inside several overlapping solids the *deepest* piece counts: the reported depth is that of a
  single piece, which is never deeper than the true depth in the union (the sign is always right).
- The swept check puts an FCL capsule between two poses of a sphere. Outside every solid FCL's
  capsule distance (GJK, measured error below 2e-5 m) is the minimum distance over the segment. When
  the capsule touches an obstacle the value is the minimum of exact point distances sampled every
  :data:`SWEEP_STEP` metres along the segment, and at most 0 (touching counts as contact), so a thin
  wall passed between two samples is always caught.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import fcl
import numpy as np

from planner.errors import SceneError
from planner.validation import number

__all__ = [
    "Solid",
    "BoxSolid",
    "CylinderSolid",
    "PrismSolid",
    "extrude_polygon",
    "MeshSolid",
    "DistanceResult",
    "CollisionWorld",
    "SWEEP_STEP",
]

#: Spacing, m, of the exact point samples along a segment whose capsule touches an obstacle.
SWEEP_STEP = 0.005
#: Most point-cylinder pairs evaluated at once by the planar bound (memory, not accuracy).
_PLANAR_BLOCK = 1 << 20


def _as_points(points: Any, name: str = "centers") -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.shape[0] == 3:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise SceneError(f"expected an array of shape (K, 3), got shape {p.shape}", field=name)
    if not np.all(np.isfinite(p)):
        raise SceneError("contains NaN or infinite coordinates", field=name)
    return p


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_z_to(u: np.ndarray) -> np.ndarray:
    """Rotation matrix sending the z axis onto the unit vector ``u``.

    Rodrigues' formula about ``v = z x u = (-u_y, u_x, 0)``, ``I + [v]x + [v]x^2 (1 - c) / s^2``
    with ``c = u_z`` and ``s = |v|``, written out in scalars: it runs once per swept segment of
    every check, where NumPy's small-array calls cost more than the arithmetic. (``(1 - c) /
    s^2`` and not the equal ``1 / (1 + c)``, which loses its digits as ``u`` nears ``-z``.)
    """
    ux, uy, uz = float(u[0]), float(u[1]), float(u[2])
    s2 = ux * ux + uy * uy
    if s2 < 1e-24:
        return np.eye(3) if uz > 0.0 else np.diag([1.0, -1.0, -1.0])
    k = (1.0 - uz) / s2
    return np.array([[1.0 - k * ux * ux, -k * ux * uy, ux],
                     [-k * ux * uy, 1.0 - k * uy * uy, uy],
                     [-ux, -uy, uz]])


# ----------------------------------------------------------------------------------------------
# solids
# ----------------------------------------------------------------------------------------------
@runtime_checkable
class Solid(Protocol):
    """A closed solid the world can query."""

    def fcl_geometry(self) -> tuple[Any, fcl.Transform]:
        """A fresh FCL geometry of this solid and its pose in G."""

    def interior(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inside-ness of points.

        Parameters
        ----------
        points
            Shape ``(K, 3)``, m, in G.

        Returns
        -------
        inside
            Bool, shape ``(K,)``; points on the surface count as inside.
        depth
            Distance from each inside point to the solid's surface, m, shape ``(K,)`` (0 for
            points outside).
        witness
            Nearest surface point of each inside point, shape ``(K, 3)`` (NaN outside).
        """

    @property
    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lower (3,), upper (3,))``, m."""


@dataclass(frozen=True)
class BoxSolid:
    """A box rotated by ``yaw`` about the vertical axis through its centre.

    Attributes
    ----------
    center
        ``(x, y, z)`` of the centre, m, shape ``(3,)``.
    size
        Edge lengths ``(sx, sy, sz)`` along the box's own axes, m, each > 0.
    yaw
        Rotation about z, rad.
    """

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in self.center)
        s = tuple(float(v) for v in self.size)
        if len(c) != 3 or len(s) != 3 or not all(map(math.isfinite, c + s + (self.yaw,))):
            raise SceneError(f"box needs finite center (3,) and size (3,), got {c}, {s}",
                             field="size")
        if min(s) <= 0.0:
            raise SceneError(f"box sizes must be > 0 m, got {list(s)}", field="size")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "size", s)
        object.__setattr__(self, "yaw", float(self.yaw))

    def fcl_geometry(self) -> tuple[Any, fcl.Transform]:
        return fcl.Box(*self.size), fcl.Transform(_rot_z(self.yaw), np.asarray(self.center))

    def _local(self, points: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = points - np.asarray(self.center)
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]])

    def interior(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        half = 0.5 * np.asarray(self.size)
        q = self._local(points)
        gap = half[None, :] - np.abs(q)  # distance to the two faces of each axis pair
        inside = np.all(gap >= 0.0, axis=1)
        axis = np.argmin(gap, axis=1)
        depth = np.where(inside, gap[np.arange(len(q)), axis], 0.0)
        wl = q.copy()
        rows = np.arange(len(q))
        wl[rows, axis] = np.where(q[rows, axis] >= 0.0, half[axis], -half[axis])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        w = np.column_stack([c * wl[:, 0] - s * wl[:, 1], s * wl[:, 0] + c * wl[:, 1],
                             wl[:, 2]]) + np.asarray(self.center)
        w[~inside] = np.nan
        return inside, depth, w

    def outline(self) -> Any:
        """The box's footprint in the xy plane: a shapely ``Polygon``, m."""
        import shapely

        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = 0.5 * self.size[0], 0.5 * self.size[1]
        q = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return shapely.Polygon(np.column_stack([c * q[:, 0] - s * q[:, 1],
                                                s * q[:, 0] + c * q[:, 1]])
                               + np.asarray(self.center[:2]))

    @property
    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        c, s = abs(math.cos(self.yaw)), abs(math.sin(self.yaw))
        hx, hy, hz = 0.5 * np.asarray(self.size)
        ext = np.array([c * hx + s * hy, s * hx + c * hy, hz])
        return np.asarray(self.center) - ext, np.asarray(self.center) + ext


@dataclass(frozen=True)
class CylinderSolid:
    """A vertical cylinder.

    Attributes
    ----------
    center
        Centre ``(x, y, z)`` (half-way up), m.
    radius
        m, > 0.
    height
        m, > 0.
    """

    center: tuple[float, float, float]
    radius: float
    height: float

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in self.center)
        if len(c) != 3 or not all(map(math.isfinite, c + (self.radius, self.height))):
            raise SceneError("cylinder needs finite center (3,), radius and height",
                             field="radius")
        if self.radius <= 0.0 or self.height <= 0.0:
            raise SceneError(f"cylinder radius and height must be > 0 m, got "
                             f"{self.radius!r}, {self.height!r}", field="radius")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "height", float(self.height))

    def fcl_geometry(self) -> tuple[Any, fcl.Transform]:
        return fcl.Cylinder(self.radius, self.height), fcl.Transform(np.asarray(self.center))

    def interior(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = points - np.asarray(self.center)
        rho = np.hypot(d[:, 0], d[:, 1])
        side = self.radius - rho
        cap = 0.5 * self.height - np.abs(d[:, 2])
        inside = (side >= 0.0) & (cap >= 0.0)
        depth = np.where(inside, np.minimum(side, cap), 0.0)
        w = points.copy()
        to_side = side <= cap
        # Radial projection; on the axis any direction is nearest, take +x.
        safe = np.where(rho > 1e-15, rho, 1.0)
        ux = np.where(rho > 1e-15, d[:, 0] / safe, 1.0)
        uy = np.where(rho > 1e-15, d[:, 1] / safe, 0.0)
        w[:, 0] = np.where(to_side, self.center[0] + self.radius * ux, w[:, 0])
        w[:, 1] = np.where(to_side, self.center[1] + self.radius * uy, w[:, 1])
        top = self.center[2] + np.where(d[:, 2] >= 0.0, 0.5, -0.5) * self.height
        w[:, 2] = np.where(to_side, w[:, 2], top)
        w[~inside] = np.nan
        return inside, depth, w

    @property
    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        ext = np.array([self.radius, self.radius, 0.5 * self.height])
        return np.asarray(self.center) - ext, np.asarray(self.center) + ext


def extrude_polygon(polygon: Any, height: float) -> Any:
    """A closed mesh of a simple shapely polygon extruded from ``z = 0`` to ``height``.

    Triangulated with shapely's constrained Delaunay triangulation (no trimesh triangulation
    engine needed), triangles turned counter-clockwise as ``extrude_triangulation`` wants.

    Returns
    -------
    trimesh.Trimesh
    """
    import shapely
    import trimesh

    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(polygon))
    corners = np.concatenate([shapely.get_coordinates(t)[:3] for t in tris])
    verts, inverse = np.unique(corners, axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3)
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    cw = ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
          - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) < 0.0
    faces[cw] = faces[cw][:, ::-1]
    return trimesh.creation.extrude_triangulation(verts, faces, height)


def _bvh_geometry(vertices: np.ndarray, faces: np.ndarray) -> tuple[Any, fcl.Transform]:
    bvh = fcl.BVHModel()
    bvh.beginModel(len(vertices), len(faces))
    bvh.addSubModel(np.asarray(vertices, float), np.asarray(faces, np.int32))
    bvh.endModel()
    return bvh, fcl.Transform()


@dataclass(frozen=True)
class PrismSolid:
    """A polygon (any simple polygon, holes allowed) extruded vertically.

    Attributes
    ----------
    polygon
        A ``shapely`` ``Polygon`` in the xy plane, m.
    zmin, zmax
        Bottom and top, m, ``zmax > zmin``.
    """

    polygon: Any
    zmin: float
    zmax: float
    _mesh: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        import shapely

        if not (math.isfinite(self.zmin) and math.isfinite(self.zmax)) or self.zmax <= self.zmin:
            raise SceneError(f"need finite zmin < zmax, got [{self.zmin!r}, {self.zmax!r}]",
                             field="z")
        if self.polygon.geom_type != "Polygon" or not self.polygon.is_valid \
                or self.polygon.area <= 0.0:
            raise SceneError("polygon must be a valid, non-degenerate simple polygon",
                             field="polygon")
        shapely.prepare(self.polygon)
        # The FCL side is the closed triangulated surface (exact point distances outside).
        mesh = extrude_polygon(self.polygon, self.zmax - self.zmin)
        mesh.apply_translation([0.0, 0.0, self.zmin])
        object.__setattr__(self, "_mesh", mesh)

    def fcl_geometry(self) -> tuple[Any, fcl.Transform]:
        return _bvh_geometry(self._mesh.vertices, self._mesh.faces)

    def interior(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import shapely

        z = points[:, 2]
        inz = (z >= self.zmin) & (z <= self.zmax)
        inside = inz & shapely.intersects_xy(self.polygon, points[:, 0], points[:, 1])
        depth = np.zeros(len(points))
        w = np.full_like(points, np.nan)
        idx = np.nonzero(inside)[0]
        if idx.size:
            pts = shapely.points(points[idx, :2])
            ring = self.polygon.boundary
            side = shapely.distance(ring, pts)
            down, up = z[idx] - self.zmin, self.zmax - z[idx]
            depth[idx] = np.minimum(side, np.minimum(down, up))
            near = shapely.get_coordinates(shapely.shortest_line(ring, pts)).reshape(-1, 2, 2)
            wi = points[idx].copy()
            lateral = side <= np.minimum(down, up)
            wi[lateral, :2] = near[lateral, 0, :]
            wi[~lateral, 2] = np.where(down[~lateral] <= up[~lateral], self.zmin, self.zmax)
            w[idx] = wi
        return inside, depth, w

    def outline(self) -> Any:
        """The prism's footprint in the xy plane: its polygon, m."""
        return self.polygon

    @property
    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        x0, y0, x1, y1 = self.polygon.bounds
        return np.array([x0, y0, self.zmin]), np.array([x1, y1, self.zmax])


@dataclass(frozen=True)
class MeshSolid:
    """A closed (watertight) triangle mesh, in G.

    Attributes
    ----------
    mesh
        A ``trimesh.Trimesh``; must be watertight so that inside-ness is defined.
    """

    mesh: Any

    def __post_init__(self) -> None:
        if len(self.mesh.faces) == 0:
            raise SceneError("mesh has no faces", field="file")
        if not self.mesh.is_watertight:
            raise SceneError("mesh is not watertight (closed), so its inside is undefined; "
                             "close the holes in the mesh", field="file")

    def fcl_geometry(self) -> tuple[Any, fcl.Transform]:
        return _bvh_geometry(self.mesh.vertices, self.mesh.faces)

    def interior(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import trimesh

        lo, hi = self.aabb
        inside = np.zeros(len(points), dtype=bool)
        depth = np.zeros(len(points))
        w = np.full_like(points, np.nan)
        cand = np.nonzero(np.all((points >= lo) & (points <= hi), axis=1))[0]
        if cand.size:
            inside[cand] = self.mesh.contains(points[cand])
            idx = cand[inside[cand]]
            if idx.size:
                near, dist, _ = trimesh.proximity.closest_point(self.mesh, points[idx])
                depth[idx] = dist
                w[idx] = near
        return inside, depth, w

    def outline(self) -> Any:
        """The mesh's footprint in the xy plane: the union of its faces projected (a closed
        surface's faces cover what it encloses), else their convex hull (a superset), m."""
        import shapely

        tri = np.asarray(self.mesh.vertices, float)[np.asarray(self.mesh.faces)][:, :, :2]
        area = 0.5 * np.abs((tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
                            - (tri[:, 1, 1] - tri[:, 0, 1]) * (tri[:, 2, 0] - tri[:, 0, 0]))
        polys = shapely.polygons(tri[area > 1e-12])
        try:
            out = shapely.union_all(polys)
        except shapely.errors.GEOSException:
            out = None
        if out is None or out.is_empty or not out.is_valid:
            out = shapely.MultiPoint(tri.reshape(-1, 2)).convex_hull
        return out

    @property
    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        b = self.mesh.bounds
        return np.asarray(b[0], float), np.asarray(b[1], float)


def _circle_distance(a: np.ndarray, b: np.ndarray, centers: np.ndarray,
                     radii: np.ndarray) -> np.ndarray:
    """Planar distance from segments ``a``-``b`` (each ``(K, 2)``, m; points where they are
    equal) to the nearest of the discs ``centers`` (``(M, 2)``), ``radii`` (``(M,)``), m,
    0 where a segment meets one; shape ``(K,)``."""
    out = np.full(a.shape[0], np.inf)
    u = b - a
    uu = np.einsum("ij,ij->i", u, u)
    inv = np.divide(1.0, uu, out=np.zeros_like(uu), where=uu > 0.0)
    block = max(1, _PLANAR_BLOCK // max(1, centers.shape[0]))
    for k in range(0, a.shape[0], block):
        s = slice(k, k + block)
        w = centers[None, :, :] - a[s, None, :]                              # (k, M, 2)
        t = np.clip(np.einsum("kmj,kj->km", w, u[s]) * inv[s, None], 0.0, 1.0)
        e = w - t[..., None] * u[s, None, :]
        d = np.sqrt(np.einsum("kmj,kmj->km", e, e)) - radii[None, :]
        out[s] = np.maximum(np.min(d, axis=1), 0.0)
    return out


# ----------------------------------------------------------------------------------------------
# the world
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DistanceResult:
    """Signed distances of spheres to the nearest obstacle.

    Attributes
    ----------
    distance
        Shape ``(K,)``, m; sphere surface to obstacle surface, negative when penetrating,
        ``+inf`` in an empty world.
    witness
        Nearest obstacle surface point of each sphere centre, shape ``(K, 3)``, m (NaN in an
        empty world).
    obstacle
        Index of the nearest obstacle in the scene's ``obstacles`` (the owner of the nearest
        solid), shape ``(K,)``, int; -1 in an empty world.
    """

    distance: np.ndarray
    witness: np.ndarray
    obstacle: np.ndarray


class _Nearest:
    """Per-query state of the broad-phase callback (kept off the world so queries are pure)."""

    __slots__ = ("best", "point", "geom")

    def __init__(self) -> None:
        self.best = math.inf
        self.point: np.ndarray | None = None
        self.geom: Any = None


class CollisionWorld:
    """Obstacles on python-fcl with batched, signed distance queries.

    Parameters
    ----------
    solids
        The solids, in G.
    owners
        For each solid, the index of the scene obstacle it belongs to (an occupancy grid is one
        obstacle made of many boxes). Default: ``0..len(solids)-1``.

    Notes
    -----
    The world is immutable after construction. Queries are not thread-safe (the FCL manager is
    shared); build one world per thread.
    """

    def __init__(self, solids: Sequence[Solid], owners: Sequence[int] | None = None) -> None:
        self.solids: tuple[Solid, ...] = tuple(solids)
        if owners is None:
            owners = range(len(self.solids))
        self.owners = np.asarray(list(owners), dtype=int)
        if self.owners.shape != (len(self.solids),):
            raise SceneError(f"need one owner per solid, got {self.owners.shape[0]} for "
                             f"{len(self.solids)} solids", field="owners")
        # python-fcl returns the Python geometry a result came from (result.o1 / o2), so the
        # geometries are kept alive here and mapped back to their solid by identity.
        pairs = [s.fcl_geometry() for s in self.solids]
        self._geometries = [g for g, _ in pairs]
        self._objects = [fcl.CollisionObject(g, tf) for g, tf in pairs]
        self._geoms = {id(g): k for k, g in enumerate(self._geometries)}
        self._manager = fcl.DynamicAABBTreeCollisionManager()
        if self._objects:
            self._manager.registerObjects(self._objects)
            self._manager.setup()
        self._request = fcl.DistanceRequest(enable_nearest_points=True,
                                            enable_signed_distance=False)
        self._hollow = any(isinstance(sol, (MeshSolid, PrismSolid)) for sol in self.solids)
        self._point_geom = fcl.Sphere(0.0)
        self._point = fcl.CollisionObject(self._point_geom, fcl.Transform())
        if self.solids:
            lows, highs = zip(*(s.aabb for s in self.solids), strict=True)
            self._lo = np.vstack(lows)
            self._hi = np.vstack(highs)
        else:
            self._lo = np.zeros((0, 3))
            self._hi = np.zeros((0, 3))
        # the planar bound: cylinders in closed form (their circles here), every other
        # solid's outline built on first use (None where a solid has none), and the outlines'
        # trees, one per set of solids at the queried altitudes
        self._circle = np.array([isinstance(s, CylinderSolid) for s in self.solids], bool)
        self._circle_xy = np.array([s.center[:2] if c else (0.0, 0.0) for s, c in
                                    zip(self.solids, self._circle, strict=True)]).reshape(-1, 2)
        self._circle_r = np.array([s.radius if c else 0.0 for s, c in
                                   zip(self.solids, self._circle, strict=True)])
        self._outlines: list[Any] | None = None
        self._outlined = False
        self._trees: dict[bytes, Any] = {}

    # -- basic properties ----------------------------------------------------------------------
    @property
    def is_empty(self) -> bool:
        """True when there are no obstacles (every distance is ``+inf``)."""
        return not self.solids

    @property
    def n_solids(self) -> int:
        """Number of FCL solids registered."""
        return len(self.solids)

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Axis-aligned bounds of all obstacles ``(lower (3,), upper (3,))``, or None if empty."""
        if self.is_empty:
            return None
        return self._lo.min(axis=0), self._hi.max(axis=0)

    # -- queries -------------------------------------------------------------------------------
    def _interior(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Deepest containing solid per point: (depth (K,) or -1 outside, witness, solid)."""
        K = len(points)
        depth = np.full(K, -1.0)
        wit = np.full((K, 3), np.nan)
        solid = np.full(K, -1, dtype=int)
        if self.is_empty:
            return depth, wit, solid
        near = np.all((points[:, None, :] >= self._lo[None] - 1e-12)
                      & (points[:, None, :] <= self._hi[None] + 1e-12), axis=2)
        for j in np.nonzero(near.any(axis=0))[0]:
            rows = np.nonzero(near[:, j])[0]
            inside, dep, w = self.solids[j].interior(points[rows])
            better = inside & (dep > depth[rows])
            r = rows[better]
            depth[r] = dep[better]
            wit[r] = w[better]
            solid[r] = j
        return depth, wit, solid

    def _nearest_outside(self, p: np.ndarray) -> tuple[float, np.ndarray, int]:
        """Unsigned distance from a point to the nearest solid, its witness, the solid index."""
        self._point.setTranslation(p)
        state = _Nearest()
        request = self._request
        geoms = self._geoms
        point_geom = self._point_geom

        def callback(o1: Any, o2: Any, data: _Nearest) -> tuple[bool, float]:
            res = fcl.DistanceResult()
            d = fcl.distance(o1, o2, request, res)
            if d < data.best:
                data.best = d
                other = 1 if res.o1 is point_geom else 0
                data.point = np.asarray(res.nearest_points[other], float)
                data.geom = res.o2 if other == 1 else res.o1
            return False, data.best

        self._manager.distance(self._point, state, callback)
        return max(state.best, 0.0), state.point, geoms.get(id(state.geom), -1)

    def distance(self, centers: np.ndarray, radius: float = 0.0) -> DistanceResult:
        """Signed distance of spheres to the nearest obstacle.

        Parameters
        ----------
        centers
            Sphere centres, shape ``(K, 3)``, m, in G.
        radius
            Sphere radius, m, >= 0.

        Returns
        -------
        DistanceResult
            ``distance (K,)`` (sphere surface to obstacle surface, m, negative when
            penetrating), ``witness (K, 3)``, ``obstacle (K,)``.
        """
        P = _as_points(centers)
        radius = number("radius", radius, nonnegative=True, unit="m", error=SceneError)
        K = len(P)
        if self.is_empty:
            return DistanceResult(np.full(K, np.inf), np.full((K, 3), np.nan),
                                  np.full(K, -1, dtype=int))
        depth, wit, solid = self._interior(P)
        dist = -depth
        for k in np.nonzero(depth < 0.0)[0]:
            d, w, j = self._nearest_outside(P[k])
            dist[k] = d
            wit[k] = w
            solid[k] = j
            if d == 0.0 and j >= 0:
                # On a surface within FCL's precision: the point is the witness.
                wit[k] = P[k]
        return DistanceResult(distance=dist - radius, witness=wit,
                              obstacle=np.where(solid >= 0, self.owners[np.maximum(solid, 0)], -1))

    def planar_lower_bounds(self, p0: np.ndarray, p1: np.ndarray | None = None,
                            radius: float = 0.0, within: float = math.inf) -> np.ndarray | None:
        """Lower bounds of :meth:`distance` at points ``p0`` or, with ``p1``, of
        :meth:`swept_distance` along the segments ``p0[k]``-``p1[k]``, from the solids'
        outlines in the plane.

        Projecting onto the plane shortens no distance, so the planar distance from a point
        (a segment) to the outlines of the solids that share its altitudes, and the vertical
        gap to every other solid, bound its distance in space from below. For the boxes,
        cylinders and prisms scenes are made of, at an altitude inside them the bound is the
        distance itself (cylinders' circles in closed form, every other outline with GEOS).
        Where a point or a segment is over an outline the bound is ``-inf`` (none).

        Parameters
        ----------
        p0, p1
            Sphere centres, shape ``(K, 3)``, m; ``p1`` the segments' other ends.
        radius
            Sphere radius, m, >= 0.
        within
            The bounds are exact up to this (m, from the sphere's surface); beyond it they are
            ``within`` or more (GEOS then stops searching there: far cheaper among many
            obstacles, as an occupancy grid's boxes).

        Returns
        -------
        Shape ``(K,)``, m; ``+inf`` in an empty world; ``None`` when a solid has no planar
        outline (a solid type other than this module's).
        """
        import shapely

        A = np.asarray(p0, float).reshape(-1, 3)
        B = A if p1 is None else np.asarray(p1, float).reshape(-1, 3)
        K = A.shape[0]
        if self.is_empty:
            return np.full(K, np.inf)
        circle = self._circle
        if self._outlines is None:
            self._outlines = [None if c else getattr(s, "outline", lambda: None)()
                              for s, c in zip(self.solids, circle, strict=True)]
            self._outlined = not any(o is None and not c for o, c in
                                     zip(self._outlines, circle, strict=True))
        if not self._outlined:
            return None
        if K == 0:
            return np.zeros(0)
        z = np.r_[A[:, 2], B[:, 2]]
        gap = np.maximum(self._lo[:, 2] - z.max(), z.min() - self._hi[:, 2])  # > 0: apart
        level = gap <= 0.0
        # every point is at least the nearest vertical gap from the solids apart from them
        floor = float(np.min(gap[~level])) if (~level).any() else np.inf
        r = float(radius)
        cap = min(floor, float(within) + r)  # nothing nearer than this is known: a bound
        out = np.full(K, cap)
        a, b = A[:, :2], B[:, :2]
        polygons = level & ~circle
        if polygons.any():
            key = np.packbits(polygons).tobytes()
            tree = self._trees.get(key)
            if tree is None:
                tree = self._trees[key] = shapely.STRtree(
                    [o for o, keep in zip(self._outlines, polygons, strict=True) if keep])
            moving = np.any(a != b, axis=1)
            geoms = np.empty(K, dtype=object)
            geoms[~moving] = shapely.points(a[~moving])
            if moving.any():
                geoms[moving] = shapely.linestrings(np.stack([a[moving], b[moving]], axis=1))
            search = {} if math.isinf(cap) else {"max_distance": cap}
            idx, dist = tree.query_nearest(geoms, return_distance=True, all_matches=False,
                                           **search)
            out[idx[0]] = np.minimum(out[idx[0]], dist)
        discs = level & circle
        if discs.any():
            out = np.minimum(out, _circle_distance(a, b, self._circle_xy[discs],
                                                   self._circle_r[discs]))
        return np.where(out > 0.0, out - r, -np.inf)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points (radius 0) to the nearest obstacle, m, shape ``(K,)``."""
        return self.distance(points, 0.0).distance

    def swept_distance(self, p0: np.ndarray, p1: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """Minimum signed distance of a sphere swept along segments.

        A capsule of the sphere's radius between ``p0[k]`` and ``p1[k]`` is checked with FCL, so
        an obstacle between the two poses (a thin wall) cannot be missed.

        Parameters
        ----------
        p0, p1
            Start and end centres, shape ``(K, 3)``, m.
        radius
            Sphere radius, m, >= 0.

        Returns
        -------
        Shape ``(K,)``, m: the smallest sphere-surface-to-obstacle distance along each segment;
        negative or 0 when the swept sphere touches an obstacle; ``+inf`` in an empty world.
        """
        A = _as_points(p0, "p0")
        B = _as_points(p1, "p1")
        if A.shape != B.shape:
            raise SceneError(f"p0 and p1 must have the same shape, got {A.shape} and {B.shape}",
                             field="p1")
        radius = number("radius", radius, nonnegative=True, unit="m", error=SceneError)
        K = len(A)
        if self.is_empty:
            return np.full(K, np.inf)
        out = np.empty(K)
        seg = B - A
        length = np.linalg.norm(seg, axis=1)
        still = length < 1e-9
        if still.any():
            out[still] = self.distance(A[still], radius).distance
        # Capsules against hollow (BVH) solids miss a segment wholly inside them: check the
        # ends' inside-ness first. Primitives are solid in FCL, so they need no such check.
        inside = np.zeros(K, dtype=bool)
        if self._hollow:
            depth, _, _ = self._interior(np.vstack([A, B]))
            inside = (depth[:K] >= 0.0) | (depth[K:] >= 0.0)
        for k in np.nonzero(~still)[0]:
            d = 0.0 if inside[k] else self._capsule_distance(A[k], B[k], seg[k] / length[k],
                                                             float(length[k]), radius)
            out[k] = d if d > 0.0 else min(0.0, self._sampled(A[k], B[k], float(length[k]),
                                                               radius))
        return out

    def _capsule_distance(self, a: np.ndarray, b: np.ndarray, u: np.ndarray, length: float,
                          radius: float) -> float:
        capsule = fcl.CollisionObject(fcl.Capsule(radius, length),
                                      fcl.Transform(_rotation_z_to(u), 0.5 * (a + b)))
        state = _Nearest()
        request = fcl.DistanceRequest(enable_nearest_points=False, enable_signed_distance=False)

        def callback(o1: Any, o2: Any, data: _Nearest) -> tuple[bool, float]:
            d = fcl.distance(o1, o2, request, fcl.DistanceResult())
            data.best = min(data.best, d)
            return data.best <= 0.0, data.best

        self._manager.distance(capsule, state, callback)
        return max(state.best, 0.0) if state.best > 0.0 else 0.0

    def _sampled(self, a: np.ndarray, b: np.ndarray, length: float, radius: float) -> float:
        n = max(2, int(math.ceil(length / SWEEP_STEP)) + 1)
        s = np.linspace(0.0, 1.0, n)[:, None]
        return float(np.min(self.distance(a[None, :] + s * (b - a)[None, :], radius).distance))

    def path_clearance(self, path: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """Swept distance of consecutive samples of a path.

        Parameters
        ----------
        path
            Shape ``(T, 3)``, m.
        radius
            Sphere radius, m.

        Returns
        -------
        Shape ``(T - 1,)``, m: ``swept_distance(path[:-1], path[1:], radius)``.
        """
        P = _as_points(path, "path")
        if len(P) < 2:
            raise SceneError(f"a path needs at least 2 samples, got {len(P)}", field="path")
        return self.swept_distance(P[:-1], P[1:], radius)

    def collides(self, centers: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """True where a sphere touches or penetrates an obstacle, bool ``(K,)``."""
        return self.distance(centers, radius).distance <= 0.0
