"""A 2-D signed distance field at the flight altitude, for the optimiser's obstacle constraint.

The field holds, on a regular grid over a region of the plane ``z = const``, the exact signed
distance (m, negative inside) from each node to the obstacles' cross-section at that altitude
(:meth:`environments.scene.Scene.footprint`). Between nodes it is interpolated, bilinearly in
NumPy (:meth:`DistanceField2D.__call__`) and bilinearly or with a cubic B-spline in CasADi
(:meth:`DistanceField2D.casadi`).

Error. The signed distance is 1-Lipschitz, so bilinear interpolation of exact node values is off
by at most ``resolution / sqrt(2)`` (the distance from a cell's centre to its corners). The cubic
B-spline has no such proof; the tests measure it against exact shapely distances and it stays
below the same figure. ``error_bound`` states ``resolution / sqrt(2)`` plus the tolerance of the
cross-section (circles are approximated by circumscribed polygons, which only ever makes the
field smaller, i.e. conservative). A planner that wants a guarantee adds ``error_bound`` to its
required clearance; the final word is always the dense FCL check.

Outside its grid the field is continued conservatively: the value at the nearest grid point
minus the distance to it (again by the Lipschitz bound).

The field sees only what crosses the plane ``z``: an obstacle whose top is just below the
flight altitude is not in it. That is what the 3-D FCL verification is for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import SceneError
from planner.validation import number

__all__ = ["DistanceField2D", "signed_distance_2d", "boundary_segments", "FAR"]

#: Value of the field where there is no obstacle in the plane at all, m.
FAR = 1.0e3

# Smoothing length, m, of the distance to the grid outside it (keeps the CasADi gradient
# defined on the grid's border).
_EPS = 1.0e-6


#: Side of the cells that share one candidate list of boundary segments, m.
_CELL_M = 0.6


def signed_distance_2d(geometry: Any, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Exact signed distance from points to a planar shapely geometry (negative inside).

    Parameters
    ----------
    geometry
        Polygonal shapely geometry (``Polygon``/``MultiPolygon``/collection), m.
    x, y
        Coordinates, any equal shapes, m.

    Returns
    -------
    Array of the shape of ``x``, m; ``FAR`` everywhere when the geometry is empty.
    """
    import shapely

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if geometry is None or geometry.is_empty:
        return np.full(x.shape, FAR)
    # The distance to the boundary is the unsigned distance both inside and outside.
    dist = _boundary_distance(boundary_segments(geometry), x.ravel(), y.ravel())
    shapely.prepare(geometry)
    inside = shapely.contains_xy(geometry, x.ravel(), y.ravel())
    return np.where(inside, -dist, dist).reshape(x.shape)


def boundary_segments(geometry: Any) -> np.ndarray:
    """The straight segments of a non-empty polygonal shapely geometry's boundary (every ring
    of every part), m, shape ``(m, 2, 2)``: the two ends, then x and y."""
    import shapely

    parts = [shapely.get_coordinates(line)
             for ring in shapely.get_parts(shapely.boundary(shapely.get_parts(geometry)))
             for line in shapely.get_parts(ring)]
    return np.concatenate([np.stack([c[:-1], c[1:]], axis=1) for c in parts if len(c) >= 2])


def _boundary_distance(seg: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Exact distance from points ``(px, py)`` (shape ``(n,)``, m) to the nearest of the
    segments ``seg`` (shape ``(m, 2, 2)``: ends, xy).

    The points are binned into cells of side ``_CELL_M``; a cell's centre ``c`` gets its exact
    distance ``d_c`` from an STRtree of the segments, and since the distance is 1-Lipschitz
    the nearest segment of any point ``p`` of the cell (``|p - c| <= r``, the half-diagonal)
    lies within ``d_c + 2 r`` of ``c``. Only those candidates are measured, in NumPy. (An
    STRtree nearest query per point, the first way this was written, spent most of its time on
    points far from every segment: 0.45 s for the 44,625 nodes of pillar-forest-v0.)
    """
    import shapely

    tree = shapely.STRtree(shapely.linestrings(seg))
    x0, y0 = float(px.min()), float(py.min())
    ix = np.floor((px - x0) / _CELL_M).astype(np.int64)
    iy = np.floor((py - y0) / _CELL_M).astype(np.int64)
    ny = int(iy.max()) + 1
    key = ix * ny + iy
    order = np.argsort(key, kind="stable")
    cells, first = np.unique(key[order], return_index=True)
    bounds = np.r_[first, order.size]
    cx = x0 + (cells // ny + 0.5) * _CELL_M
    cy = y0 + (cells % ny + 0.5) * _CELL_M
    centres = shapely.points(np.column_stack([cx, cy]))
    which, d_c = tree.query_nearest(centres, return_distance=True, all_matches=False)
    reach = np.empty(cells.size)
    reach[which[0]] = d_c
    reach += math.sqrt(2.0) * _CELL_M + 1e-9  # 2 r, and round-off
    pairs = tree.query(centres, predicate="dwithin", distance=reach)
    pairs = pairs[:, np.argsort(pairs[0], kind="stable")]
    split = np.searchsorted(pairs[0], np.arange(cells.size + 1))
    ax, ay = seg[:, 0, 0], seg[:, 0, 1]
    dx, dy = seg[:, 1, 0] - ax, seg[:, 1, 1] - ay
    len2 = dx * dx + dy * dy
    inv = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0.0)
    out = np.empty(px.size)
    for j in range(cells.size):
        pts = order[bounds[j]:bounds[j + 1]]
        cand = pairs[1, split[j]:split[j + 1]]
        qx, qy = px[pts, None] - ax[cand], py[pts, None] - ay[cand]
        t = np.clip((qx * dx[cand] + qy * dy[cand]) * inv[cand], 0.0, 1.0)
        ex, ey = qx - t * dx[cand], qy - t * dy[cand]
        out[pts] = np.sqrt(np.min(ex * ex + ey * ey, axis=1))
    return out


@dataclass(frozen=True, eq=False)
class DistanceField2D:
    """Signed distance (m, negative inside obstacles) on a regular grid in the plane ``z``.

    Parameters
    ----------
    xs
        Grid coordinates along x, strictly increasing and evenly spaced, shape ``(nx,)``, m,
        ``nx >= 4``.
    ys
        Grid coordinates along y, likewise, shape ``(ny,)``, m.
    values
        Signed distance at the nodes, shape ``(nx, ny)`` (``values[i, j]`` at
        ``(xs[i], ys[j])``), m, finite.
    z
        Altitude of the plane, m.
    error_bound
        Stated worst-case error of the interpolated field against the exact geometry, m.
        ``None``: ``resolution / sqrt(2)`` (the bilinear bound for exact node values).
    """

    xs: np.ndarray
    ys: np.ndarray
    values: np.ndarray
    z: float = 1.5
    error_bound: float | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        xs = np.asarray(self.xs, dtype=float).ravel()
        ys = np.asarray(self.ys, dtype=float).ravel()
        v = np.asarray(self.values, dtype=float)
        for name, a in (("xs", xs), ("ys", ys)):
            if a.size < 4:
                raise SceneError(f"need at least 4 grid coordinates, got {a.size}",
                                 field=f"distance_field.{name}")
            if not np.all(np.isfinite(a)):
                raise SceneError("grid coordinates must be finite", field=f"distance_field.{name}")
            step = np.diff(a)
            if np.any(step <= 0.0):
                raise SceneError("grid coordinates must be strictly increasing",
                                 field=f"distance_field.{name}")
            if np.ptp(step) > 1e-6 * max(abs(step[0]), 1e-12) + 1e-9:
                raise SceneError("grid coordinates must be evenly spaced",
                                 field=f"distance_field.{name}")
        if v.shape != (xs.size, ys.size):
            raise SceneError(f"values must have shape (nx, ny) = ({xs.size}, {ys.size}), got "
                             f"{v.shape}", field="distance_field.values")
        if not np.all(np.isfinite(v)):
            raise SceneError("values must be finite", field="distance_field.values")
        number("distance_field.z", self.z, error=SceneError)
        h = max(float(xs[1] - xs[0]), float(ys[1] - ys[0]))
        bound = h / math.sqrt(2.0) if self.error_bound is None else \
            number("distance_field.error_bound", self.error_bound, nonnegative=True, unit="m",
                   error=SceneError)
        xs.setflags(write=False)
        ys.setflags(write=False)
        v = v.copy()
        v.setflags(write=False)
        object.__setattr__(self, "xs", xs)
        object.__setattr__(self, "ys", ys)
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "z", float(self.z))
        object.__setattr__(self, "error_bound", bound)

    # -- construction from geometry ------------------------------------------------------------
    @classmethod
    def from_footprint(cls, footprint: Any, z: float, region: tuple[float, float, float, float],
                       resolution: float = 0.05, footprint_tolerance: float = 0.0
                       ) -> DistanceField2D:
        """Field of a planar shapely geometry (the obstacles' cross-section at altitude ``z``).

        Parameters
        ----------
        footprint
            Shapely geometry, m (may be empty).
        z
            Altitude it belongs to, m.
        region
            ``(xmin, ymin, xmax, ymax)``, m; the grid covers it (rounded outwards to whole
            cells).
        resolution
            Grid spacing, m, > 0.
        footprint_tolerance
            How far the footprint may lie outside the true cross-section, m (added to the
            error bound).
        """
        res = number("distance_field.resolution", resolution, positive=True, unit="m",
                     error=SceneError)
        try:
            x0, y0, x1, y1 = (float(v) for v in region)
        except (TypeError, ValueError):
            raise SceneError(f"region must be (xmin, ymin, xmax, ymax), got {region!r}",
                             field="distance_field.region") from None
        if not all(map(math.isfinite, (x0, y0, x1, y1))) or x1 <= x0 or y1 <= y0:
            raise SceneError(f"region must be finite with xmin < xmax and ymin < ymax, got "
                             f"{region!r}", field="distance_field.region")
        nx = max(4, int(math.ceil((x1 - x0) / res - 1e-9)) + 1)
        ny = max(4, int(math.ceil((y1 - y0) / res - 1e-9)) + 1)
        if nx * ny > 25_000_000:
            raise SceneError(f"a grid of {nx} x {ny} nodes is too large; use a coarser "
                             "resolution or a smaller region", field="distance_field.resolution")
        xs = x0 + res * np.arange(nx)
        ys = y0 + res * np.arange(ny)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        values = signed_distance_2d(footprint, X, Y)
        return cls(xs, ys, values, z=z,
                   error_bound=res / math.sqrt(2.0) + float(footprint_tolerance))

    @classmethod
    def from_scene(cls, scene: Any, z: float,
                   region: tuple[float, float, float, float] | None = None,
                   resolution: float = 0.05, band: float = 0.0) -> DistanceField2D:
        """Field of a scene's obstacles at altitude ``z``.

        Parameters
        ----------
        scene
            An :class:`environments.scene.Scene`.
        z
            Altitude, m.
        region
            ``(xmin, ymin, xmax, ymax)``, m; ``None``: the scene's bounds, or the obstacles'
            extent plus 2 m when it has none.
        resolution
            Grid spacing, m.
        band
            Project everything within ``band`` metres above or below ``z`` (see
            :meth:`environments.scene.Scene.footprint`).
        """
        import shapely

        if region is None:
            region = scene.default_region()
        res = float(resolution)
        band = float(band)
        grids = [o for o in scene.obstacles if getattr(o, "grid", None) is not None
                 and -band <= float(z) <= o.height + band]
        lattice = _lattice(grids, res)
        if lattice is None:
            return cls.from_footprint(scene.footprint(z, band), z, region, resolution,
                                      footprint_tolerance=scene.footprint_tolerance)
        # Occupancy grids on one lattice: exact distances by an EDT of cell corners (see
        # _occupancy_sdf); the other obstacles by shapely; the union by the minimum.
        ox, oy, step = lattice
        m = int(round(res / step))  # field nodes are every m-th node of the fine lattice
        x0, y0, x1, y1 = (float(v) for v in region)
        if not all(map(math.isfinite, (x0, y0, x1, y1))) or x1 <= x0 or y1 <= y0:
            raise SceneError(f"region must be finite with xmin < xmax and ymin < ymax, got "
                             f"{region!r}", field="distance_field.region")
        ax0 = math.floor((x0 - ox) / res + 1e-9)
        ay0 = math.floor((y0 - oy) / res + 1e-9)
        ax1 = max(ax0 + 3, math.ceil((x1 - ox) / res - 1e-9))
        ay1 = max(ay0 + 3, math.ceil((y1 - oy) / res - 1e-9))
        xs = ox + res * np.arange(ax0, ax1 + 1)
        ys = oy + res * np.arange(ay0, ay1 + 1)
        values = np.minimum.reduce([
            _occupancy_sdf(g, (ox, oy), m * ax0, m * ay0, m * ax1, m * ay1, step)[::m, ::m]
            for g in grids])
        others = [o.section(float(z), band) for o in scene.obstacles
                  if not any(o is g for g in grids)]
        others = [g for g in others if not g.is_empty]
        if others:
            X, Y = np.meshgrid(xs, ys, indexing="ij")
            values = np.minimum(values, signed_distance_2d(shapely.union_all(others), X, Y))
        return cls(xs, ys, values, z=z,
                   error_bound=res / math.sqrt(2.0) + scene.footprint_tolerance)

    # -- properties ----------------------------------------------------------------------------
    @property
    def resolution(self) -> float:
        """Grid spacing, m (the larger of the two axes)."""
        return max(float(self.xs[1] - self.xs[0]), float(self.ys[1] - self.ys[0]))

    @property
    def region(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` covered by the grid, m."""
        return (float(self.xs[0]), float(self.ys[0]), float(self.xs[-1]), float(self.ys[-1]))

    @property
    def shape(self) -> tuple[int, int]:
        """``(nx, ny)``."""
        return self.values.shape

    def crop(self, region: tuple[float, float, float, float], margin: float = 0.0
             ) -> DistanceField2D:
        """The sub-field covering ``region`` grown by ``margin`` (m), on the same nodes.

        A smaller grid makes the CasADi B-spline much cheaper to build (its build time grows
        with the node count: about 1.6 s for 200 x 200 here); the values and error bound are
        unchanged, and outside the crop the conservative continuation applies.
        """
        try:
            x0, y0, x1, y1 = (float(v) for v in region)
        except (TypeError, ValueError):
            raise SceneError(f"region must be (xmin, ymin, xmax, ymax), got {region!r}",
                             field="distance_field.region") from None
        m = float(margin)
        if not all(map(math.isfinite, (x0, y0, x1, y1, m))) or x1 <= x0 or y1 <= y0 or m < 0:
            raise SceneError(f"region must be finite with xmin < xmax and ymin < ymax, and "
                             f"margin >= 0, got {region!r}, {margin!r}",
                             field="distance_field.region")
        i0 = int(np.clip(np.searchsorted(self.xs, x0 - m, side="right") - 1, 0, self.xs.size - 4))
        j0 = int(np.clip(np.searchsorted(self.ys, y0 - m, side="right") - 1, 0, self.ys.size - 4))
        i1 = int(np.clip(np.searchsorted(self.xs, x1 + m, side="left"), i0 + 3, self.xs.size - 1))
        j1 = int(np.clip(np.searchsorted(self.ys, y1 + m, side="left"), j0 + 3, self.ys.size - 1))
        return DistanceField2D(self.xs[i0:i1 + 1], self.ys[j0:j1 + 1],
                               self.values[i0:i1 + 1, j0:j1 + 1], z=self.z,
                               error_bound=self.error_bound)

    # -- evaluation ----------------------------------------------------------------------------
    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """Bilinear interpolation (the same numbers as ``casadi("linear")``).

        Parameters
        ----------
        xy
            Points, shape ``(K, 2)`` (or ``(2,)``), m.

        Returns
        -------
        Shape ``(K,)``, m.
        """
        p = np.asarray(xy, dtype=float)
        if p.ndim == 1:
            p = p[None, :]
        if p.ndim != 2 or p.shape[1] != 2:
            raise SceneError(f"expected points of shape (K, 2), got {p.shape}", field="xy")
        xs, ys, v = self.xs, self.ys, self.values
        cx = np.clip(p[:, 0], xs[0], xs[-1])
        cy = np.clip(p[:, 1], ys[0], ys[-1])
        hx, hy = xs[1] - xs[0], ys[1] - ys[0]
        i = np.clip(np.floor((cx - xs[0]) / hx).astype(int), 0, xs.size - 2)
        j = np.clip(np.floor((cy - ys[0]) / hy).astype(int), 0, ys.size - 2)
        tx = (cx - xs[i]) / hx
        ty = (cy - ys[j]) / hy
        val = ((1 - tx) * (1 - ty) * v[i, j] + tx * (1 - ty) * v[i + 1, j]
               + (1 - tx) * ty * v[i, j + 1] + tx * ty * v[i + 1, j + 1])
        out = np.hypot(p[:, 0] - cx, p[:, 1] - cy)
        return val - np.sqrt(out * out + _EPS * _EPS) + _EPS

    def gradient(self, xy: np.ndarray) -> np.ndarray:
        """Central-difference gradient of :meth:`__call__`, shape ``(K, 2)``, 1/1."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        h = 1e-6
        ex = np.array([h, 0.0])
        ey = np.array([0.0, h])
        return np.column_stack([(self(p + ex) - self(p - ex)) / (2 * h),
                                (self(p + ey) - self(p - ey)) / (2 * h)])

    def casadi(self, method: str = "bspline") -> Any:
        """A CasADi Function ``sdf`` mapping ``(x, y)`` (a 2-vector, m) to the distance, m.

        Parameters
        ----------
        method
            ``"bspline"`` (cubic, C2; about 0.5 s to build for 200 x 200) or ``"linear"``.

        Notes
        -----
        The Function is built once per method and cached on the instance.
        """
        import casadi as ca

        if method not in ("bspline", "linear"):
            raise SceneError(f"method must be 'bspline' or 'linear', got {method!r}",
                             field="distance_field.method")
        if method in self._cache:
            return self._cache[method]
        grid = ca.interpolant(f"sdf_{method}_grid", method, [self.xs, self.ys],
                              self.values.ravel(order="F"))
        p = ca.MX.sym("xy", 2)
        xc = ca.fmin(ca.fmax(p[0], self.xs[0]), self.xs[-1])
        yc = ca.fmin(ca.fmax(p[1], self.ys[0]), self.ys[-1])
        outside = ca.sqrt((p[0] - xc) ** 2 + (p[1] - yc) ** 2 + _EPS * _EPS) - _EPS
        fn = ca.Function("sdf", [p], [grid(ca.vertcat(xc, yc)) - outside], ["xy"], ["distance"])
        self._cache[method] = fn
        return fn

    def evaluate(self, xy: np.ndarray, method: str = "linear") -> np.ndarray:
        """Evaluate through the CasADi Function ``method`` (vectorised), shape ``(K,)``, m."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        fn = self.casadi(method)
        return np.asarray(fn.map(p.shape[0])(p.T)).ravel()


def _lattice(grids: list, res: float) -> tuple[float, float, float] | None:
    """``(x, y, step)`` of a lattice holding every grid's cell corners and the field's nodes.

    The grids must share one cell size ``h`` and one lattice (yaw 0, origins a whole number of
    steps apart), and ``res`` must divide ``h`` or be a whole multiple of it; ``step`` is then
    the smaller of the two. Otherwise None (the shapely path is used).
    """
    if not grids:
        return None
    first = grids[0].grid.info
    h = first.resolution
    ox, oy, _ = first.origin
    ratio = h / res if h >= res else res / h
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        return None
    step = min(h, res)
    for g in grids:
        info = g.grid.info
        if abs(info.origin[2]) > 1e-12 or abs(info.resolution - h) > 1e-12:
            return None
        for a, b in ((info.origin[0], ox), (info.origin[1], oy)):
            off = (a - b) / h
            if abs(off - round(off)) > 1e-9:
                return None
    return ox, oy, step


def _occupancy_sdf(obstacle: Any, lattice_origin: tuple[float, float], ax0: int, ay0: int,
                   ax1: int, ay1: int, res: float) -> np.ndarray:
    """Exact signed distance to a grid's occupied cells at nodes ``[ax0..ax1] x [ay0..ay1]``.

    Node ``(a, b)`` sits at ``lattice_origin + res (a, b)``. Every occupied cell is a square whose
    corners are lattice nodes, and the point of such a square nearest to a node is a node too
    (clamping keeps lattice coordinates), so the distance from a node to the occupied space is
    the distance to the nearest node that is a corner of an occupied cell: an exact Euclidean
    distance transform of the corner mask (scipy). Inside, the same with free cells. Outside
    the map counts as free.
    """
    from scipy.ndimage import distance_transform_edt

    grid = obstacle.grid
    k = int(round(grid.info.resolution / res))
    ox, oy = obstacle.origin[0], obstacle.origin[1]
    occ = grid.occupied(obstacle.unknown)[::-1, :].T  # (W, H): x index first, y up
    if k > 1:
        occ = np.repeat(np.repeat(occ, k, axis=0), k, axis=1)
    W, H = occ.shape
    # This grid's own lattice offset relative to the field's.
    gx = int(round((ox - lattice_origin[0]) / res))
    gy = int(round((oy - lattice_origin[1]) / res))
    # Work on the nodes of the union of the field's range and the map's, plus one ring.
    bx0, by0 = min(ax0, gx) - 1, min(ay0, gy) - 1
    bx1, by1 = max(ax1, gx + W) + 1, max(ay1, gy + H) + 1
    cells = np.zeros((bx1 - bx0, by1 - by0), dtype=bool)  # cell (p, q) spans nodes p..p+1
    cells[gx - bx0:gx - bx0 + W, gy - by0:gy - by0 + H] = occ
    pad = np.pad(cells, 1, constant_values=False)
    # Node (a, b) touches cells (a-1..a, b-1..b); in pad those are [a..a+1, b..b+1].
    occ_corner = pad[:-1, :-1] | pad[1:, :-1] | pad[:-1, 1:] | pad[1:, 1:]
    free_pad = np.pad(~cells, 1, constant_values=True)
    free_corner = (free_pad[:-1, :-1] | free_pad[1:, :-1] | free_pad[:-1, 1:]
                   | free_pad[1:, 1:])
    sl = (slice(ax0 - bx0, ax1 - bx0 + 1), slice(ay0 - by0, ay1 - by0 + 1))
    if not occ_corner.any():
        return np.full((ax1 - ax0 + 1, ay1 - ay0 + 1), FAR)
    d_out = distance_transform_edt(~occ_corner) * res
    d_in = distance_transform_edt(~free_corner) * res
    return (d_out - d_in)[sl]
