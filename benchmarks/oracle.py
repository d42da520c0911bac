"""An independent, shape-by-shape feasibility oracle for a dog's route through a scene.

It answers, for each point of the route, whether some admissible team shape exists there and
with how much to spare, and whether a sequence of such shapes can be flown within the drones'
speed limit. It shares no code with the planner's obstacle model (no distance field, no FCL, no
footprints) nor with :mod:`planner.model.formation`: distances are exact, computed here from the
obstacles' own parameters (shapely for the horizontal distance to each solid, the vertical gap
to its extent added in quadrature, trimesh for meshes), and the formation is placed from
DESIGN.md section 2 afresh:

- ``s1 = (l1_0, 0)``, ``s_i = l_i (cos theta_i, sin theta_i)`` (i = 2, 3) in the dog's frame,
  ``p_i = d + R(theta0) s_i`` at altitude ``z_d``;
- ``Q = [s2 s3] [s2_0 s3_0]^-1`` (Theorem 1 solved for Q), ``lambda2`` its smaller singular
  value;
- admissible: ``l_min <= l_i <= l0``, ``theta2 < theta3``, ``det Q > 0``,
  ``lambda2 >= lambda_min``, the dog at least ``r_dog`` inside every edge of the triangle
  ``(1, 2, 3)``, every pair of drones at least ``d_sep`` apart;
- the spare of a shape at a point: the least over the drones of ``distance - r_drone -
  clearance`` and of the margin of its centre inside the flight volume, m.

Shapes are taken on a grid of ``(l2, theta2, l3, theta3)`` (a lower bound of the best spare);
the points where the grid's best is smallest are polished by SLSQP from the best grid shapes.
The linked answer is a bottleneck dynamic programme over the grid: between route samples a
drone may move (in the dog's frame) no further than ``v_max dt`` minus what the dog's own
motion takes (``|dd| + |dtheta0| max(l1_0, l0)``), one grid step at a time; its value is the
largest, over sequences of grid shapes, of the smallest spare along the route. Accelerations
are not modelled, and only three-drone teams are handled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import ConfigError

__all__ = ["OracleSettings", "ObstacleDistance", "ShapeGrid", "RouteVerdict", "shape_margins",
           "best_shape_at", "check_route"]


@dataclass(frozen=True)
class OracleSettings:
    """How finely the oracle looks."""

    n_length: int = 25
    """Grid values of ``l2`` and ``l3`` from ``l_min`` to ``l0`` (both included)."""
    angle_step_deg: float = 4.0
    """Grid step of ``theta2`` and ``theta3``, degrees."""
    dt_s: float = 0.2
    """Time between route samples, s."""
    polish_points: int = 6
    """How many of the tightest route samples are polished by SLSQP."""
    polish_below_m: float = 0.04
    """Also polish every sample whose grid spare is below this, m."""
    feasible_spare_m: float = 0.02
    """Spare a route needs to count as feasible, m."""

    def __post_init__(self) -> None:
        if isinstance(self.n_length, bool) or not isinstance(self.n_length, int) \
                or self.n_length < 3:
            raise ConfigError(f"must be an integer >= 3, got {self.n_length!r}",
                              field="oracle.n_length")
        for name in ("angle_step_deg", "dt_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ConfigError(f"must be a finite number > 0, got {v!r}",
                                  field=f"oracle.{name}")


# ----------------------------------------------------------------------------------------------
# exact distances
# ----------------------------------------------------------------------------------------------
def _rotated_rectangles(x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray,
                        yaw: float, ox: float, oy: float) -> np.ndarray:
    """Corners ``(R, 4, 2)`` of axis-aligned rectangles rotated by ``yaw`` then moved."""
    c, s = math.cos(yaw), math.sin(yaw)
    xs = np.stack([x0, x1, x1, x0], axis=1)
    ys = np.stack([y0, y0, y1, y1], axis=1)
    return np.stack([ox + c * xs - s * ys, oy + s * xs + c * ys], axis=2)


@dataclass
class _Solids:
    """Vertical solids: shapely geometries with their z extents."""

    geoms: list = field(default_factory=list)
    z: list = field(default_factory=list)


class ObstacleDistance:
    """Exact distance from points at one altitude to a scene's obstacles.

    Every obstacle but a mesh is a vertical solid (a polygon extruded over ``[z0, z1]``), whose
    distance from a point at altitude ``z`` is ``hypot(d_xy, max(0, z0 - z, z - z1))`` with
    ``d_xy`` the horizontal distance to the polygon (0 inside). Meshes use trimesh's exact
    closest point.

    Parameters
    ----------
    scene
        An :class:`environments.scene.Scene` (or ``None``: no obstacles).
    z
        Altitude of the points, m.
    """

    def __init__(self, scene: Any, z: float) -> None:
        import shapely

        self.z = float(z)
        self._solids = _Solids()
        self._grids: list[tuple[Any, float, float]] = []
        self._meshes: list[Any] = []
        self._circles: list[tuple[float, float, float, float, float]] = []
        for obs in () if scene is None else scene.obstacles:
            kind = getattr(obs, "kind", type(obs).__name__.lower())
            if kind == "box":
                (cx, cy, cz), (sx, sy, sz) = obs.center, obs.size
                corners = _rotated_rectangles(np.array([-sx / 2]), np.array([-sy / 2]),
                                              np.array([sx / 2]), np.array([sy / 2]),
                                              float(obs.yaw), cx, cy)[0]
                self._solids.geoms.append(shapely.Polygon(corners))
                self._solids.z.append((cz - sz / 2, cz + sz / 2))
            elif kind == "cylinder":
                cx, cy, cz = obs.center
                self._circles.append((cx, cy, float(obs.radius), cz - obs.height / 2,
                                      cz + obs.height / 2))
            elif kind == "prism":
                self._solids.geoms.append(shapely.Polygon(obs.polygon))
                self._solids.z.append(tuple(obs.z))
            elif kind == "occupancy_grid":
                self._grids.append((self._grid_tree(obs), 0.0, float(obs.height)))
            elif kind == "mesh":
                self._meshes.append(obs.mesh)
            else:
                raise ConfigError(f"the oracle knows no obstacle of type {kind!r}",
                                  field="obstacles")
        for g in self._solids.geoms:
            shapely.prepare(g)

    @staticmethod
    def _grid_tree(obs: Any) -> Any:
        """An STRtree of the occupied cells (from the classified grid when there is one)."""
        import shapely

        ox, oy, yaw = map(float, obs.origin)
        if obs.grid is not None:
            cells = np.asarray(obs.grid.cells)
            occ = cells == 1
            if obs.unknown == "occupied":
                occ |= cells == -1
            res = float(obs.grid.info.resolution)
            rows, cols = np.nonzero(occ)
            h = cells.shape[0]
            x0, y0 = cols * res, (h - rows - 1) * res
            x1, y1 = x0 + res, y0 + res
        else:
            r = np.asarray(obs.rectangles, float).reshape(-1, 4)
            x0, y0, x1, y1 = r.T
        corners = _rotated_rectangles(x0, y0, x1, y1, yaw, ox, oy)
        return shapely.STRtree(shapely.polygons(corners))

    def _dz(self, z0: float, z1: float) -> float:
        return max(0.0, z0 - self.z, self.z - z1)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """Distances ``(K,)``, m, from points ``xy`` ``(K, 2)`` (m) at altitude ``z``."""
        import shapely

        xy = np.asarray(xy, float).reshape(-1, 2)
        out = np.full(xy.shape[0], np.inf)
        pts = shapely.points(xy)
        for g, (z0, z1) in zip(self._solids.geoms, self._solids.z, strict=True):
            out = np.minimum(out, np.hypot(shapely.distance(g, pts), self._dz(z0, z1)))
        for cx, cy, r, z0, z1 in self._circles:
            dxy = np.maximum(0.0, np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) - r)
            out = np.minimum(out, np.hypot(dxy, self._dz(z0, z1)))
        for tree, z0, z1 in self._grids:
            if len(tree.geometries) == 0:
                continue
            idx, dist = tree.query_nearest(pts, return_distance=True, all_matches=False)
            d = np.full(xy.shape[0], np.inf)
            d[idx[0]] = dist
            out = np.minimum(out, np.hypot(d, self._dz(z0, z1)))
        for mesh in self._meshes:
            p3 = np.column_stack([xy, np.full(xy.shape[0], self.z)])
            _, dist, _ = mesh.nearest.on_surface(p3)
            inside = mesh.contains(p3)
            out = np.minimum(out, np.where(inside, 0.0, dist))
        return out


# ----------------------------------------------------------------------------------------------
# the formation, from DESIGN.md section 2
# ----------------------------------------------------------------------------------------------
def shape_margins(team: Any, l2: Any, l3: Any, theta2: Any, theta3: Any) -> dict[str, np.ndarray]:
    """Margins of the shape constraints (>= 0 where met), arrays broadcast from the inputs.

    Keys: ``length`` (m, inside ``[l_min, l0]``), ``order`` (``theta3 - theta2``, rad), ``det``
    (``det Q``), ``lambda2`` (``lambda2 - lambda_min``), ``enclosure`` (m, beyond ``r_dog``),
    ``separation`` (m, beyond ``d_sep``).
    """
    l2, l3, t2, t3 = np.broadcast_arrays(*(np.asarray(v, float) for v in (l2, l3, theta2,
                                                                          theta3)))
    a2, a3 = team.theta2_0, team.theta3_0
    # [s2_0 s3_0]^-1 for the reference columns l0 (cos, sin).
    det0 = team.l0 ** 2 * math.sin(a3 - a2)
    inv = np.array([[team.l0 * math.sin(a3), -team.l0 * math.cos(a3)],
                    [-team.l0 * math.sin(a2), team.l0 * math.cos(a2)]]) / det0
    x2, y2, x3, y3 = l2 * np.cos(t2), l2 * np.sin(t2), l3 * np.cos(t3), l3 * np.sin(t3)
    q11 = x2 * inv[0, 0] + x3 * inv[1, 0]
    q12 = x2 * inv[0, 1] + x3 * inv[1, 1]
    q21 = y2 * inv[0, 0] + y3 * inv[1, 0]
    q22 = y2 * inv[0, 1] + y3 * inv[1, 1]
    det = q11 * q22 - q12 * q21
    fro = q11 ** 2 + q12 ** 2 + q21 ** 2 + q22 ** 2
    sigma_min = np.sqrt(np.maximum(0.0, 0.5 * (fro - np.sqrt(np.maximum(0.0, fro ** 2
                                                                       - 4.0 * det ** 2)))))
    p = [(np.full_like(x2, team.l1_0), np.zeros_like(x2)), (x2, y2), (x3, y3)]
    edges = []
    for (ax, ay), (bx, by) in ((p[0], p[1]), (p[1], p[2]), (p[2], p[0])):
        # Distance of the dog (the origin) to the left of edge a -> b.
        edges.append(((bx - ax) * (-ay) - (by - ay) * (-ax)) / np.maximum(
            np.hypot(bx - ax, by - ay), 1e-12))
    seps = [np.hypot(bx - ax, by - ay) for (ax, ay), (bx, by) in
            ((p[0], p[1]), (p[1], p[2]), (p[2], p[0]))]
    return {"length": np.minimum.reduce([l2 - team.l_min, team.l0 - l2, l3 - team.l_min,
                                         team.l0 - l3]),
            "order": t3 - t2, "det": det, "lambda2": sigma_min - team.lambda_min,
            "enclosure": np.minimum.reduce(edges) - team.r_dog,
            "separation": np.minimum.reduce(seps) - team.d_sep}


def _admissible(m: dict[str, np.ndarray], tol: float = 0.0) -> np.ndarray:
    """All constraints met (``tol``: round-off allowed on the inequalities, m or
    dimensionless)."""
    return ((m["length"] >= -tol) & (m["order"] > 0.0) & (m["det"] > 0.0)
            & (m["lambda2"] >= -tol) & (m["enclosure"] >= -tol) & (m["separation"] >= -tol))


@dataclass(frozen=True, eq=False)
class ShapeGrid:
    """The admissible shapes of a team on a grid ``(l2, theta2, l3, theta3)``.

    Attributes
    ----------
    lengths
        Grid of ``l``, m, ``(NL,)``.
    theta2, theta3
        The angles at which some admissible shape exists, rad, ``(N2,)`` and ``(N3,)``.
    admissible
        Bool ``(NL, N2, NL, N3)``.
    """

    team: Any
    lengths: np.ndarray
    theta2: np.ndarray
    theta3: np.ndarray
    admissible: np.ndarray

    @classmethod
    def build(cls, team: Any, settings: OracleSettings = OracleSettings()) -> ShapeGrid:
        if getattr(team, "interior", ()):
            raise ConfigError("the oracle handles three-drone teams only", field="team.interior")
        lengths = np.linspace(team.l_min, team.l0, settings.n_length)
        step = math.radians(settings.angle_step_deg)
        th = np.arange(0.5 * step, 2.0 * math.pi, step)
        full = np.zeros((lengths.size, th.size, lengths.size, th.size), bool)
        for i, l2 in enumerate(lengths):
            m = shape_margins(team, l2, lengths[None, :, None], th[:, None, None],
                              th[None, None, :])
            full[i] = _admissible(m)  # axes (theta2, l3, theta3)
        k2 = np.nonzero(full.any(axis=(0, 2, 3)))[0]
        k3 = np.nonzero(full.any(axis=(0, 1, 2)))[0]
        if not k2.size:
            raise ConfigError("no shape of this team meets the constraints of DESIGN.md "
                              "section 2", field="team")
        adm = full[:, k2[0]:k2[-1] + 1][:, :, :, k3[0]:k3[-1] + 1]
        return cls(team, lengths, th[k2[0]:k2[-1] + 1], th[k3[0]:k3[-1] + 1], adm)

    @property
    def cell_move_m(self) -> float:
        """Largest displacement of a drone in the dog's frame for one grid step, m."""
        dl = float(self.lengths[1] - self.lengths[0])
        dth = float(self.theta2[1] - self.theta2[0]) if self.theta2.size > 1 else 0.0
        return math.hypot(dl, self.team.l0 * dth)


# ----------------------------------------------------------------------------------------------
# one point of the route
# ----------------------------------------------------------------------------------------------
def _geofence(bounds: Any, xy: np.ndarray, z: float) -> np.ndarray:
    if bounds is None:
        return np.full(xy.shape[0], np.inf)
    lo, hi = np.asarray(bounds.lower, float), np.asarray(bounds.upper, float)
    m = np.minimum(xy - lo[:2], hi[:2] - xy).min(axis=1)
    return np.minimum(m, min(z - lo[2], hi[2] - z))


class _Point:
    """The spares of every grid shape at one dog pose."""

    def __init__(self, grid: ShapeGrid, dist: ObstacleDistance, bounds: Any,
                 position: np.ndarray, heading: float) -> None:
        team = grid.team
        self.dist, self.bounds, self.team = dist, bounds, team
        self.position, self.heading = np.asarray(position, float), float(heading)
        need = team.r_drone + team.clearance
        self.spare1 = float(self._spare(np.array([[team.l1_0, 0.0]]), need)[0])
        L = grid.lengths[:, None]
        self.spare2 = self._spare(np.stack([L * np.cos(grid.theta2), L * np.sin(grid.theta2)],
                                           -1).reshape(-1, 2), need).reshape(L.size, -1)
        self.spare3 = self._spare(np.stack([L * np.cos(grid.theta3), L * np.sin(grid.theta3)],
                                           -1).reshape(-1, 2), need).reshape(L.size, -1)
        s = np.minimum(self.spare2[:, :, None, None], self.spare3[None, None, :, :])
        self.spare = np.where(grid.admissible, np.minimum(s, self.spare1), -np.inf)

    def to_global(self, local: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.heading), math.sin(self.heading)
        return self.position[None, :] + np.column_stack([c * local[:, 0] - s * local[:, 1],
                                                         s * local[:, 0] + c * local[:, 1]])

    def _spare(self, local: np.ndarray, need: float) -> np.ndarray:
        g = self.to_global(local)
        return np.minimum(self.dist(g) - need, _geofence(self.bounds, g, self.dist.z))

    def shape_spare(self, design: np.ndarray) -> float:
        """Spare of one shape ``(l2, l3, theta2, theta3)`` (clearance and geofence only), m."""
        l2, l3, t2, t3 = map(float, design)
        local = np.array([[self.team.l1_0, 0.0], [l2 * math.cos(t2), l2 * math.sin(t2)],
                          [l3 * math.cos(t3), l3 * math.sin(t3)]])
        return float(np.min(self._spare(local, self.team.r_drone + self.team.clearance)))


def _polish(point: _Point, grid: ShapeGrid, n_starts: int = 3) -> tuple[float, np.ndarray]:
    """Best spare at one point by SLSQP from the best grid shapes: ``(spare_m, design)``."""
    from scipy.optimize import minimize

    team = grid.team
    flat = np.argsort(point.spare, axis=None)[::-1][:n_starts]
    best_val, best_x = -np.inf, None
    for f in flat:
        i2, j2, i3, j3 = np.unravel_index(f, point.spare.shape)
        x0 = np.array([grid.lengths[i2], grid.lengths[i3], grid.theta2[j2], grid.theta3[j3]])
        if not np.isfinite(point.spare[i2, j2, i3, j3]):
            continue
        start = float(point.spare[i2, j2, i3, j3])

        def cons(x: np.ndarray) -> np.ndarray:
            m = shape_margins(team, x[0], x[1], x[2], x[3])
            return np.array([float(m["order"]) - 1e-4, float(m["det"]) - 1e-6,
                             float(m["lambda2"]), float(m["enclosure"]),
                             float(m["separation"]), point.shape_spare(x[:4]) - x[4]])

        res = minimize(lambda x: -x[4], np.append(x0, start), method="SLSQP",
                       bounds=[(team.l_min, team.l0)] * 2 + [(None, None)] * 3,
                       constraints=[{"type": "ineq", "fun": cons}],
                       options={"maxiter": 60, "ftol": 1e-7})
        x = res.x[:4]
        m = shape_margins(team, *x)
        if bool(_admissible({k: np.asarray(v) for k, v in m.items()}, tol=1e-7)):
            val = point.shape_spare(x)
            if val > best_val:
                best_val, best_x = val, x
        if start > best_val:
            best_val, best_x = start, x0
    return best_val, best_x


# ----------------------------------------------------------------------------------------------
# the route
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RouteVerdict:
    """What the oracle says about one route.

    Attributes
    ----------
    t
        Route sample times, s, ``(K,)``.
    position
        Dog positions, m, ``(K, 2)``.
    best_spare_m
        Best spare over admissible shapes at each sample (grid, raised by polishing where
        polished), m, ``(K,)``.
    pointwise_spare_m
        ``min(best_spare_m)``: the route's spare shape by shape, ignoring how shapes link, m.
    linked_spare_m
        Bottleneck spare of the best grid sequence within the speed limit, m (a lower bound).
    lead_speed_mps
        Largest speed of agent 1 (whose place no shape changes), m/s.
    tightest
        Index of the sample with the smallest ``best_spare_m``.
    best_design
        A best shape ``(l2, l3, theta2, theta3)`` at the tightest sample.
    """

    t: np.ndarray
    position: np.ndarray
    best_spare_m: np.ndarray
    pointwise_spare_m: float
    linked_spare_m: float
    lead_speed_mps: float
    tightest: int
    best_design: np.ndarray
    v_max: float = 1.0
    feasible_spare_m: float = 0.02

    @property
    def lead_too_fast(self) -> bool:
        return self.lead_speed_mps > self.v_max + 1e-9

    @property
    def verdict(self) -> str:
        """``feasible`` (linked spare >= the required spare), ``infeasible`` (no shape at
        some sample, or agent 1 faster than ``v_max``), else ``marginal``."""
        if self.pointwise_spare_m < 0.0 or self.lead_too_fast:
            return "infeasible"
        if self.linked_spare_m >= self.feasible_spare_m:
            return "feasible"
        return "marginal"

    def summary(self) -> dict[str, Any]:
        x, y = self.position[self.tightest]
        return {"verdict": self.verdict, "pointwise_spare_m": float(self.pointwise_spare_m),
                "linked_spare_m": float(self.linked_spare_m),
                "lead_speed_mps": float(self.lead_speed_mps),
                "tightest_xy": [float(x), float(y)], "tightest_t": float(self.t[self.tightest]),
                "best_design": [float(v) for v in self.best_design]}


def best_shape_at(grid: ShapeGrid, dist: ObstacleDistance, bounds: Any, position: Any,
                  heading: float) -> tuple[float, np.ndarray]:
    """Best spare (m) and shape ``(l2, l3, theta2, theta3)`` at one dog pose, polished."""
    return _polish(_Point(grid, dist, bounds, np.asarray(position, float), heading), grid)


def _dilation_steps(grid: ShapeGrid, state: Any, dt: float) -> np.ndarray:
    """Per route step, how many grid steps a drone may move within the speed budget."""
    team = grid.team
    reach = max(team.l1_0, team.l0)
    dd = np.hypot(*np.diff(state.position, axis=0).T)
    dh = np.abs(np.diff(state.heading))
    budget = np.maximum(0.0, team.v_max * dt - dd - dh * reach)
    acc = np.cumsum(budget) / grid.cell_move_m
    return np.diff(np.concatenate([[0.0], np.floor(acc)])).astype(int)


def check_route(scenario: Any, settings: OracleSettings = OracleSettings(),
                grid: ShapeGrid | None = None) -> RouteVerdict:
    """Shape-by-shape feasibility of a scenario's route (see the module docstring).

    Parameters
    ----------
    scenario
        Anything with ``scene`` (or None), ``route`` (``duration``, ``sample``) and ``team``.
    settings
        Grid and sampling.
    grid
        A prebuilt :class:`ShapeGrid` of the same team (built if None).
    """
    from scipy.ndimage import maximum_filter

    team = scenario.team
    grid = grid if grid is not None else ShapeGrid.build(team, settings)
    bounds = None if scenario.scene is None else scenario.scene.bounds
    dist = ObstacleDistance(scenario.scene, team.z_d)
    n = max(2, int(math.ceil(float(scenario.route.duration) / settings.dt_s)) + 1)
    t = np.linspace(0.0, float(scenario.route.duration), n)
    state = scenario.route.sample(t)
    dt = float(t[1] - t[0])
    moves = _dilation_steps(grid, state, dt)
    best = np.empty(n)
    value = None
    for k in range(n):
        pt = _Point(grid, dist, bounds, state.position[k], state.heading[k])
        best[k] = float(np.max(pt.spare))
        if value is None:
            value = pt.spare
        else:
            for _ in range(min(int(moves[k - 1]), 4)):
                value = maximum_filter(value, size=3, mode="nearest")
            value = np.minimum(value, pt.spare)
    linked = float(np.max(value))
    order = np.argsort(best)
    polish = set(order[:settings.polish_points].tolist()) | set(
        np.nonzero(best < settings.polish_below_m)[0].tolist())
    designs: dict[int, np.ndarray] = {}
    for k in sorted(polish):
        pt = _Point(grid, dist, bounds, state.position[k], state.heading[k])
        val, x = _polish(pt, grid)
        best[k] = max(best[k], val)
        designs[k] = x
    tight = int(np.argmin(best))
    if tight not in designs:
        pt = _Point(grid, dist, bounds, state.position[tight], state.heading[tight])
        designs[tight] = _polish(pt, grid)[1]
    w = state.heading_rate
    lead = state.velocity + w[:, None] * team.l1_0 * np.column_stack(
        [-np.sin(state.heading), np.cos(state.heading)])
    design = designs[tight] if designs[tight] is not None else np.full(4, np.nan)
    return RouteVerdict(t=t, position=state.position, best_spare_m=best,
                        pointwise_spare_m=float(best[tight]), linked_spare_m=linked,
                        lead_speed_mps=float(np.max(np.hypot(lead[:, 0], lead[:, 1]))),
                        tightest=tight, best_design=design, v_max=float(team.v_max),
                        feasible_spare_m=settings.feasible_spare_m)
