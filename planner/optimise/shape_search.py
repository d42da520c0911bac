"""Global start for the NLP: admissible team shapes along the route, linked through time.

For each sample of the dog's route, every shape of a grid over ``(l2, theta2, l3, theta3)``
that meets the model's constraints (:func:`planner.optimise.limits.admissible_margin`) is
checked against the scene's distance field (the field the NLP uses, less its error bound): its
spare is the least, over the drones, of ``distance - r_drone - clearance``. Shapes are then
linked through time by dynamic programming, under the drones' speed limit: between two samples
a drone may move, in the dog's frame, no further than ``v_max dt`` less what the dog's own motion
takes (``|dd| + |dtheta0| max(l1_0, l0)``), one grid step at a time.

Two passes: the first finds the largest bottleneck spare ``B`` any linked sequence reaches; the
second, among sequences that keep ``min(B, target_margin_m)`` everywhere, the one closest to the
reference shape (sum of squared deviations). That path is shape by shape feasible and is meant
as the NLP's initial guess. When ``B < 0`` no shape sequence clears the obstacles: the result
names the sample where the best grid shape falls shortest, and by how much.

How it is computed: a shape's spare is the least of its drones', and drone ``i`` depends on
``(l_i, theta_i)`` only, so the field is read once for drones 2 and 3 on their 2-D grids at all
samples, and the 4-D spares are formed from them one sample at a time. The linking step (a
drone moves at most ``r`` grid steps in each coordinate) is a max (min) filter over a box,
run axis by axis in NumPy. The grid of admissible shapes depends on the team only and is
built once per team (:func:`shape_bottleneck` and :func:`search_shapes` on many routes share
it). ``tests/test_shape_search_reference.py`` checks all this against the search as first
written.

Only three-drone teams (the shapes of interior agents are not separable on the grid).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.optimise.problem import FENCE_INSET_M
from planner.validation import number

__all__ = ["ShapeSearchSettings", "ShapePath", "search_shapes", "shape_bottleneck"]


@dataclass(frozen=True)
class ShapeSearchSettings:
    """Grid and margins of the shape search."""

    n_length: int = 12
    """Grid values of ``l2`` and ``l3`` from ``l_min`` to ``l0``."""
    angle_step_deg: float = 7.5
    """Grid step of ``theta2`` and ``theta3``, degrees."""
    target_margin_m: float = 0.05
    """Spare the second pass keeps where the route allows it, m."""
    field_resolution_m: float = 0.05
    """Cell of the distance field, m."""

    def __post_init__(self) -> None:
        if isinstance(self.n_length, bool) or not isinstance(self.n_length, int) \
                or self.n_length < 3:
            raise ConfigError(f"must be an integer >= 3, got {self.n_length!r}",
                              field="shape_search.n_length")
        for name in ("angle_step_deg", "field_resolution_m"):
            number(f"shape_search.{name}", getattr(self, name), positive=True)
        number("shape_search.target_margin_m", self.target_margin_m, nonnegative=True)


@dataclass(frozen=True)
class ShapePath:
    """A linked sequence of grid shapes along the route.

    Attributes
    ----------
    success
        Whether every sample has a shape that clears the obstacles (``bottleneck_m >= 0``).
    t
        Sample times, s, ``(K,)``.
    designs
        ``(l2, l3, theta2, theta3)`` at each sample, m and rad, ``(K, 4)``.
    spare_m
        Spare of the chosen shape at each sample, m, ``(K,)``.
    best_spare_m
        Best spare of any grid shape at each sample (unlinked), m, ``(K,)``.
    bottleneck_m
        The largest, over linked sequences, of the smallest spare along the route, m.
    location
        ``(x, y)`` of the dog where the best grid shape falls shortest, m.
    reason
        Empty on success; else where and by how much no team shape clears the obstacles.
    """

    success: bool
    t: np.ndarray
    designs: np.ndarray
    spare_m: np.ndarray
    best_spare_m: np.ndarray
    bottleneck_m: float
    location: tuple[float, float]
    reason: str = ""


@dataclass(frozen=True)
class _Grid:
    """The admissible shapes of a team on the search grid (read-only arrays).

    Attributes
    ----------
    lengths
        Grid values of ``l2`` and ``l3``, m, ``(nL,)``.
    th2, th3
        Grid values of ``theta2`` and ``theta3``, rad, ``(n2,)`` and ``(n3,)``, trimmed to
        the span where some shape is admissible.
    ok
        Which shapes meet the model's constraints, ``(nL, n2, nL, n3)`` over
        ``(l2, theta2, l3, theta3)``.
    blocked
        ``+inf`` where ``ok``, ``-inf`` elsewhere: a spare ``min``-ed with it is masked.
    dev
        Squared deviation from the reference shape where ``ok``, ``+inf`` elsewhere.
    """

    lengths: np.ndarray
    th2: np.ndarray
    th3: np.ndarray
    ok: np.ndarray
    blocked: np.ndarray
    dev: np.ndarray


@functools.lru_cache(maxsize=16)
def _grid(team: Any, settings: ShapeSearchSettings) -> _Grid:
    """The grid of ``team`` (built once per team and settings: it does not depend on the
    scene, and route scoring searches many routes with the same team)."""
    from planner.optimise.limits import admissible_margin

    lengths = np.linspace(team.l_min, team.l0, settings.n_length)
    step = math.radians(settings.angle_step_deg)
    th = np.arange(0.5 * step, 2.0 * math.pi, step)
    # The dog lies inside the team's triangle, r_dog >= 0 from the edges 1-2 and 3-1 with
    # drone 1 at (l1_0 > 0, 0): drone 2 is on its left (y2 >= 0) and drone 3 on its right
    # (y3 <= 0). Only those angles are scored (a quarter of the grid); the rest are not
    # admissible and stay False.
    c2 = np.nonzero(np.sin(th) >= 0.0)[0]
    c3 = np.nonzero(np.sin(th) <= 0.0)[0]
    L2, T2, L3, T3 = np.meshgrid(lengths, th[c2], lengths, th[c3], indexing="ij")
    sub = (admissible_margin(team, np.column_stack([L2.ravel(), L3.ravel(), T2.ravel(),
                                                    T3.ravel()])) >= 0.0).reshape(L2.shape)
    ok = np.zeros((lengths.size, th.size, lengths.size, th.size), bool)
    ok[np.ix_(np.arange(lengths.size), c2, np.arange(lengths.size), c3)] = sub
    k2 = np.nonzero(ok.any(axis=(0, 2, 3)))[0]
    k3 = np.nonzero(ok.any(axis=(0, 1, 2)))[0]
    if not k2.size:
        raise ConfigError("no shape of this team meets the model's constraints", field="team")
    ok = np.ascontiguousarray(ok[:, k2[0]:k2[-1] + 1][:, :, :, k3[0]:k3[-1] + 1])
    th2, th3 = th[k2[0]:k2[-1] + 1], th[k3[0]:k3[-1] + 1]
    dev = ((lengths[:, None, None, None] - team.l0) ** 2 + (lengths[None, None, :, None]
                                                             - team.l0) ** 2
           + (th2[None, :, None, None] - team.theta2_0) ** 2
           + (th3[None, None, None, :] - team.theta3_0) ** 2)
    grid = _Grid(lengths, th2, th3, ok, np.where(ok, np.inf, -np.inf), np.where(ok, dev, np.inf))
    for a in (grid.lengths, grid.th2, grid.th3, grid.ok, grid.blocked, grid.dev):
        a.flags.writeable = False
    return grid


def volume_spare(bounds: Any, xy: np.ndarray) -> np.ndarray:
    """How far each point ``(..., 2)`` is inside the flight volume's sides (``bounds``, an
    :class:`environments.scene.Bounds`) beyond :data:`planner.optimise.problem.FENCE_INSET_M`,
    m (``inf`` without a volume)."""
    xy = np.asarray(xy, float)
    if bounds is None:
        return np.full(xy.shape[:-1], np.inf)
    return bounds.margin(xy.reshape(-1, 2)).reshape(xy.shape[:-1]) - FENCE_INSET_M


def _drone_spares(team: Any, field: Any, grid: _Grid, state: Any,
                  bounds: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Spare of drones 2 and 3 at every sample and grid value, m, drone 1's folded into
    drone 2's: ``(T, nL, n2)`` and ``(T, nL, n3)``; the flight volume's sides (``bounds``)
    count as :func:`volume_spare` says.

    A shape's spare is the least of its drones' (drone ``i`` depends on ``(l_i, theta_i)``
    only), so the 4-D spares are ``min(a2[:, :, None, None], a3[None, None])`` masked by
    ``ok``; the field is read once for all samples.
    """
    need = team.r_drone + team.clearance
    L = grid.lengths[:, None]
    local = [np.array([[team.l1_0, 0.0]]),
             np.stack([L * np.cos(grid.th2), L * np.sin(grid.th2)], -1).reshape(-1, 2),
             np.stack([L * np.cos(grid.th3), L * np.sin(grid.th3)], -1).reshape(-1, 2)]
    loc = np.concatenate(local)
    c = np.array([math.cos(h) for h in state.heading.tolist()])[:, None]
    s = np.array([math.sin(h) for h in state.heading.tolist()])[:, None]
    p = state.position
    xy = np.stack([p[:, 0:1] + (c * loc[:, 0] - s * loc[:, 1]),
                   p[:, 1:2] + (s * loc[:, 0] + c * loc[:, 1])], -1)
    spare = (field(xy.reshape(-1, 2)) - field.error_bound - need).reshape(xy.shape[:2])
    spare = np.minimum(spare, volume_spare(bounds, xy))
    n2 = local[1].shape[0]
    a2 = np.minimum(spare[:, 1:1 + n2], spare[:, :1]).reshape(-1, *L.shape[:1], grid.th2.size)
    a3 = spare[:, 1 + n2:].reshape(-1, L.shape[0], grid.th3.size)
    return a2, a3


def _spread(a: np.ndarray, r: int, op: Any, work: tuple[np.ndarray, ...],
            out: np.ndarray) -> np.ndarray:
    """``op`` (np.maximum/np.minimum) over the ``(2r + 1)^4`` box around every cell, clipped
    at the grid's edges, into ``out``: ``r`` passes of a size-3 max/min filter with
    ``mode="nearest"``.

    A box is a product of intervals, so the filter runs axis by axis: along the first axis,
    the windows ``[i, i + r]`` are grown by doubling and ``[i - r, i + r]`` is the union of
    two of them (``[0, i + r]`` near the start); then the axes are rotated (the next one
    first) so that every shift moves whole contiguous blocks. ``work`` holds three flat
    buffers of ``a.size`` (reused: fresh arrays of this size cost more than the arithmetic).
    """
    buf_x, buf_f, buf_g = work
    cur = a
    rotate = (*range(1, a.ndim), 0)
    for ax in range(a.ndim):
        shape = cur.shape
        n = shape[0]
        rr = min(r, n - 1)
        f, g = buf_f.reshape(shape), buf_g.reshape(shape)
        if rr > 0:
            op(cur[:n - 1], cur[1:], out=f[:n - 1])
            f[n - 1] = cur[n - 1]
            w = 2
            while w < rr + 1:
                d = min(w, rr + 1 - w)
                op(f[:n - d], f[d:], out=f[:n - d])
                w += d
            op(f[rr:], f[:n - rr], out=g[rr:])
            op(f[:rr], f[:1], out=g[:rr])
        else:
            np.copyto(g, cur)
        rotated = shape[1:] + shape[:1]
        cur = (out if ax == a.ndim - 1 else buf_x).reshape(rotated)
        np.copyto(cur, g.transpose(rotate))
    return out


def _moves(team: Any, grid: _Grid, state: Any, dt: float) -> np.ndarray:
    """Grid steps a drone may take between consecutive samples within ``v_max``."""
    lengths, th2 = grid.lengths, grid.th2
    cell = math.hypot(lengths[1] - lengths[0], team.l0 * (th2[1] - th2[0]))
    dd = np.hypot(*np.diff(state.position, axis=0).T)
    dh = np.abs(np.diff(state.heading))
    budget = np.maximum(0.0, team.v_max * dt - dd - dh * max(team.l1_0, team.l0))
    return np.diff(np.concatenate([[0.0], np.floor(np.cumsum(budget) / cell)])).astype(int)


def _neighbourhood(a: np.ndarray, idx: tuple[int, ...], reduce: Any,
                   r: int) -> tuple[int, ...]:
    """The index within ``r`` grid steps of ``idx`` where ``reduce`` (argmax/argmin) points."""
    sl = tuple(slice(max(0, i - r), i + r + 1) for i in idx)
    sub = a[sl]
    k = np.unravel_index(reduce(sub), sub.shape)
    return tuple(int(s.start + j) for s, j in zip(sl, k, strict=True))


def _bottleneck(grid: _Grid, a2: np.ndarray, a3: np.ndarray,
                steps: np.ndarray) -> tuple[float, np.ndarray]:
    """First pass: the largest bottleneck spare of a linked sequence, m, and each sample's
    best spare, m, ``(T,)``."""
    best = np.empty(a2.shape[0])
    work = tuple(np.empty(grid.ok.size) for _ in range(3))
    value, s, spread = (np.empty(grid.ok.shape) for _ in range(3))
    for k in range(a2.shape[0]):
        np.minimum(a2[k][:, :, None, None], a3[k][None, None], out=s)
        np.minimum(s, grid.blocked, out=s)
        best[k] = s.max()
        if k == 0:
            value[...] = s
            continue
        if steps[k - 1] > 0:
            value, spread = _spread(value, int(steps[k - 1]), np.maximum, work, spread), value
        np.minimum(value, s, out=value)
    return float(np.max(value)), best


def _closest(grid: _Grid, a2: np.ndarray, a3: np.ndarray, steps: np.ndarray,
             keep: float) -> list[tuple[int, ...]]:
    """Second pass: among linked sequences that keep ``keep`` m of spare at every sample, the
    grid indices of the one closest to the reference shape."""
    acc: list[np.ndarray] = []
    work = tuple(np.empty(grid.ok.size) for _ in range(3))
    for k in range(a2.shape[0]):
        pen2 = np.where(a2[k] >= keep, 0.0, np.inf)[:, :, None, None]
        pen3 = np.where(a3[k] >= keep, 0.0, np.inf)[None, None]
        cost = np.empty(grid.ok.shape)
        if acc and steps[k - 1] > 0:
            np.add(_spread(acc[-1], int(steps[k - 1]), np.minimum, work, cost), grid.dev,
                   out=cost)
        elif acc:
            np.add(acc[-1], grid.dev, out=cost)
        else:
            cost[...] = grid.dev
        cost += pen2
        cost += pen3
        acc.append(cost)
    idx = np.unravel_index(int(np.argmin(acc[-1])), acc[-1].shape)
    path = [idx]
    for k in range(len(acc) - 1, 0, -1):
        if steps[k - 1] > 0:
            idx = _neighbourhood(acc[k - 1], idx, np.argmin, int(steps[k - 1]))
        path.append(idx)
    return path[::-1]


def _samples(scene: Any, route: Any, team: Any, t: np.ndarray,
             settings: ShapeSearchSettings) -> tuple[_Grid, Any, np.ndarray, np.ndarray,
                                                      np.ndarray]:
    """The grid, the dog's states at ``t``, the grid steps allowed between samples and the
    drones' spares (:func:`_drone_spares`)."""
    if team.interior:
        raise ConfigError("the shape search handles three-drone teams only",
                          field="team.interior")
    grid = _grid(team, settings)
    field = scene.distance_field(team.z_d, None, settings.field_resolution_m, band=team.r_drone)
    state = route.sample(t)
    steps = np.minimum(_moves(team, grid, state, float(np.mean(np.diff(t)))
                              if t.size > 1 else 1.0), 3)
    a2, a3 = _drone_spares(team, field, grid, state, getattr(scene, "bounds", None))
    return grid, state, steps, a2, a3


def shape_bottleneck(scene: Any, route: Any, team: Any, t: np.ndarray,
                     settings: ShapeSearchSettings = ShapeSearchSettings()) -> float:
    """:func:`search_shapes`'s ``bottleneck_m`` alone (its first pass), m: for scoring
    routes, which need no path.

    Raises
    ------
    ConfigError
        As :func:`search_shapes`.
    """
    grid, _, steps, a2, a3 = _samples(scene, route, team, np.asarray(t, float), settings)
    return _bottleneck(grid, a2, a3, steps)[0]


def search_shapes(scene: Any, route: Any, team: Any, t: np.ndarray,
                  settings: ShapeSearchSettings = ShapeSearchSettings()) -> ShapePath:
    """Admissible shapes along ``route`` at times ``t`` (s, ``(K,)``), linked (see module).

    Raises
    ------
    ConfigError
        For a team with interior agents or with no admissible shape at all.
    """
    t = np.asarray(t, float)
    grid, state, steps, a2, a3 = _samples(scene, route, team, t, settings)
    bottleneck, best = _bottleneck(grid, a2, a3, steps)
    worst = int(np.argmin(best))
    loc = (float(state.position[worst, 0]), float(state.position[worst, 1]))
    path = _closest(grid, a2, a3, steps, min(bottleneck, settings.target_margin_m))
    lengths, th2, th3 = grid.lengths, grid.th2, grid.th3
    designs = np.array([[lengths[i], lengths[j], th2[a], th3[b]] for i, a, j, b in path])
    spare = np.array([min(a2[k, i, a], a3[k, j, b]) if grid.ok[i, a, j, b] else -np.inf
                      for k, (i, a, j, b) in enumerate(path)])
    ok = bottleneck >= 0.0 and bool(np.all(np.isfinite(spare)))
    reason = "" if ok else (
        f"at x = {loc[0]:.2f}, y = {loc[1]:.2f} m (t = {t[worst]:.1f} s) no team shape "
        f"clears the obstacles: best clearance {best[worst] + team.clearance:.2f} m, needed "
        f"{team.clearance:.2f} m")
    return ShapePath(success=ok, t=t, designs=designs, spare_m=spare, best_spare_m=best,
                     bottleneck_m=bottleneck, location=loc, reason=reason)
