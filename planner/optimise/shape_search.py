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

Only three-drone teams (the shapes of interior agents are not separable on the grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.validation import number

__all__ = ["ShapeSearchSettings", "ShapePath", "search_shapes"]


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


def _grid(team: Any, settings: ShapeSearchSettings) -> tuple[np.ndarray, ...]:
    from planner.optimise.limits import admissible_margin

    lengths = np.linspace(team.l_min, team.l0, settings.n_length)
    step = math.radians(settings.angle_step_deg)
    th = np.arange(0.5 * step, 2.0 * math.pi, step)
    L2, T2, L3, T3 = np.meshgrid(lengths, th, lengths, th, indexing="ij")
    ok = (admissible_margin(team, np.column_stack([L2.ravel(), L3.ravel(), T2.ravel(),
                                                   T3.ravel()])) >= 0.0).reshape(L2.shape)
    k2 = np.nonzero(ok.any(axis=(0, 2, 3)))[0]
    k3 = np.nonzero(ok.any(axis=(0, 1, 2)))[0]
    if not k2.size:
        raise ConfigError("no shape of this team meets the model's constraints", field="team")
    ok = ok[:, k2[0]:k2[-1] + 1][:, :, :, k3[0]:k3[-1] + 1]
    return lengths, th[k2[0]:k2[-1] + 1], th[k3[0]:k3[-1] + 1], ok


def _spares(team: Any, field: Any, grid: tuple, p: np.ndarray, heading: float) -> np.ndarray:
    """Spare of every grid shape with the dog at ``p`` facing ``heading``, m, 4-D."""
    lengths, th2, th3, ok = grid
    c, s = math.cos(heading), math.sin(heading)
    need = team.r_drone + team.clearance

    def spare(local: np.ndarray) -> np.ndarray:
        xy = p[None, :] + np.column_stack([c * local[:, 0] - s * local[:, 1],
                                           s * local[:, 0] + c * local[:, 1]])
        return field(xy) - field.error_bound - need

    L = lengths[:, None]
    a1 = float(spare(np.array([[team.l1_0, 0.0]]))[0])
    a2 = spare(np.stack([L * np.cos(th2), L * np.sin(th2)], -1).reshape(-1, 2)).reshape(
        L.size, -1)
    a3 = spare(np.stack([L * np.cos(th3), L * np.sin(th3)], -1).reshape(-1, 2)).reshape(
        L.size, -1)
    out = np.minimum(np.minimum(a2[:, :, None, None], a3[None, None, :, :]), a1)
    return np.where(ok, out, -np.inf)


def _moves(team: Any, grid: tuple, state: Any, dt: float) -> np.ndarray:
    """Grid steps a drone may take between consecutive samples within ``v_max``."""
    lengths, th2 = grid[0], grid[1]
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


def search_shapes(scene: Any, route: Any, team: Any, t: np.ndarray,
                  settings: ShapeSearchSettings = ShapeSearchSettings()) -> ShapePath:
    """Admissible shapes along ``route`` at times ``t`` (s, ``(K,)``), linked (see module).

    Raises
    ------
    ConfigError
        For a team with interior agents or with no admissible shape at all.
    """
    from scipy.ndimage import maximum_filter, minimum_filter

    if team.interior:
        raise ConfigError("the shape search handles three-drone teams only",
                          field="team.interior")
    t = np.asarray(t, float)
    grid = _grid(team, settings)
    field = scene.distance_field(team.z_d, None, settings.field_resolution_m, band=team.r_drone)
    state = route.sample(t)
    moves = _moves(team, grid, state, float(np.mean(np.diff(t))) if t.size > 1 else 1.0)
    spares = [_spares(team, field, grid, state.position[k], float(state.heading[k]))
              for k in range(t.size)]
    best = np.array([float(np.max(s)) for s in spares])
    value = spares[0]
    for k in range(1, t.size):
        for _ in range(min(int(moves[k - 1]), 3)):
            value = maximum_filter(value, size=3, mode="nearest")
        value = np.minimum(value, spares[k])
    bottleneck = float(np.max(value))
    worst = int(np.argmin(best))
    loc = (float(state.position[worst, 0]), float(state.position[worst, 1]))
    keep = min(bottleneck, settings.target_margin_m)
    lengths, th2, th3, _ = grid
    dev = ((lengths[:, None, None, None] - team.l0) ** 2 + (lengths[None, None, :, None]
                                                             - team.l0) ** 2
           + (th2[None, :, None, None] - team.theta2_0) ** 2
           + (th3[None, None, None, :] - team.theta3_0) ** 2)
    costs = [np.where(s >= keep, dev, np.inf) for s in spares]
    acc = [costs[0]]
    for k in range(1, t.size):
        prev = acc[-1]
        for _ in range(min(int(moves[k - 1]), 3)):
            prev = minimum_filter(prev, size=3, mode="nearest")
        acc.append(costs[k] + prev)
    idx = np.unravel_index(int(np.argmin(acc[-1])), acc[-1].shape)
    path = [idx]
    for k in range(t.size - 1, 0, -1):
        if moves[k - 1] > 0:
            idx = _neighbourhood(acc[k - 1], idx, np.argmin, min(int(moves[k - 1]), 3))
        path.append(idx)
    path = path[::-1]
    designs = np.array([[lengths[i], lengths[j], th2[a], th3[b]] for i, a, j, b in path])
    spare = np.array([spares[k][path[k]] for k in range(t.size)])
    ok = bottleneck >= 0.0 and bool(np.all(np.isfinite(spare)))
    reason = "" if ok else (
        f"at x = {loc[0]:.2f}, y = {loc[1]:.2f} m (t = {t[worst]:.1f} s) no team shape "
        f"clears the obstacles: best clearance {best[worst] + team.clearance:.2f} m, needed "
        f"{team.clearance:.2f} m")
    return ShapePath(success=ok, t=t, designs=designs, spare_m=spare, best_spare_m=best,
                     bottleneck_m=bottleneck, location=loc, reason=reason)
