"""The shape search's fast path against straightforward reference computations.

The reference is the search as first written: the admissibility of every shape of the full
``(l2, theta2, l3, theta3)`` grid, the 4-D spares built sample by sample with one distance
field call per drone, and the linking by repeated size-3 ``scipy.ndimage`` max/min filters.
The fast path must give the same shapes and the same spares (max/min are exact; the sums of
the second pass are formed in the same order, so the tolerance is zero there too).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from environments.generators import corridor_turn, narrow_gap, paper_mixed, slalom
from planner.model.formation import Team
from planner.optimise.limits import admissible_margin
from planner.optimise.problem import FENCE_INSET_M
from planner.optimise.shape_search import (
    ShapeSearchSettings,
    _grid,
    _moves,
    _spread,
    search_shapes,
    shape_bottleneck,
)


def _reference_grid(team, settings):
    lengths = np.linspace(team.l_min, team.l0, settings.n_length)
    step = math.radians(settings.angle_step_deg)
    th = np.arange(0.5 * step, 2.0 * math.pi, step)
    L2, T2, L3, T3 = np.meshgrid(lengths, th, lengths, th, indexing="ij")
    ok = (admissible_margin(team, np.column_stack([L2.ravel(), L3.ravel(), T2.ravel(),
                                                   T3.ravel()])) >= 0.0).reshape(L2.shape)
    k2 = np.nonzero(ok.any(axis=(0, 2, 3)))[0]
    k3 = np.nonzero(ok.any(axis=(0, 1, 2)))[0]
    ok = ok[:, k2[0]:k2[-1] + 1][:, :, :, k3[0]:k3[-1] + 1]
    return lengths, th[k2[0]:k2[-1] + 1], th[k3[0]:k3[-1] + 1], ok


def _reference_spares(team, field, grid, p, heading, bounds=None):
    lengths, th2, th3, ok = grid
    c, s = math.cos(heading), math.sin(heading)
    need = team.r_drone + team.clearance

    def spare(local):
        xy = p[None, :] + np.column_stack([c * local[:, 0] - s * local[:, 1],
                                           s * local[:, 0] + c * local[:, 1]])
        out = field(xy) - field.error_bound - need
        if bounds is not None:
            # each drone centre FENCE_INSET_M inside the volume's four sides
            for axis in (0, 1):
                out = np.minimum(out, xy[:, axis] - bounds.lower[axis] - FENCE_INSET_M)
                out = np.minimum(out, bounds.upper[axis] - xy[:, axis] - FENCE_INSET_M)
        return out

    L = lengths[:, None]
    a1 = float(spare(np.array([[team.l1_0, 0.0]]))[0])
    a2 = spare(np.stack([L * np.cos(th2), L * np.sin(th2)], -1).reshape(-1, 2)).reshape(
        L.size, -1)
    a3 = spare(np.stack([L * np.cos(th3), L * np.sin(th3)], -1).reshape(-1, 2)).reshape(
        L.size, -1)
    out = np.minimum(np.minimum(a2[:, :, None, None], a3[None, None, :, :]), a1)
    return np.where(ok, out, -np.inf)


def _reference_search(scene, route, team, t, settings):
    """Returns ``(designs, spare, best, bottleneck)`` of the search as first written."""
    from scipy.ndimage import maximum_filter, minimum_filter

    grid = _reference_grid(team, settings)
    lengths, th2, th3, _ = grid
    field = scene.distance_field(team.z_d, None, settings.field_resolution_m, band=team.r_drone)
    state = route.sample(t)
    fast = _grid(team, settings)
    moves = _moves(team, fast, state, float(np.mean(np.diff(t))))
    spares = [_reference_spares(team, field, grid, state.position[k], float(state.heading[k]),
                                scene.bounds)
              for k in range(t.size)]
    best = np.array([float(np.max(s)) for s in spares])
    value = spares[0]
    for k in range(1, t.size):
        for _ in range(min(int(moves[k - 1]), 3)):
            value = maximum_filter(value, size=3, mode="nearest")
        value = np.minimum(value, spares[k])
    bottleneck = float(np.max(value))
    keep = min(bottleneck, settings.target_margin_m)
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
        r = min(int(moves[k - 1]), 3)
        if r > 0:
            sl = tuple(slice(max(0, i - r), i + r + 1) for i in idx)
            sub = acc[k - 1][sl]
            j = np.unravel_index(np.argmin(sub), sub.shape)
            idx = tuple(int(s.start + v) for s, v in zip(sl, j, strict=True))
        path.append(idx)
    path = path[::-1]
    designs = np.array([[lengths[i], lengths[j], th2[a], th3[b]] for i, a, j, b in path])
    spare = np.array([spares[k][path[k]] for k in range(t.size)])
    return designs, spare, best, bottleneck


def _brute_box(a: np.ndarray, r: int, reduce) -> np.ndarray:
    """``reduce`` over the clipped ``(2r + 1)^d`` box of every cell, cell by cell."""
    out = np.empty_like(a)
    for idx in itertools.product(*map(range, a.shape)):
        out[idx] = reduce(a[tuple(slice(max(0, i - r), i + r + 1) for i in idx)])
    return out


@pytest.mark.parametrize("shape", [(4, 5, 3, 6), (1, 3, 2, 7), (3, 1, 1, 2)])
@pytest.mark.parametrize("r", [0, 1, 2, 3, 5])
def test_spread_is_the_clipped_box_max_and_min(shape, r) -> None:
    rng = np.random.default_rng(sum(shape) + r)
    a = rng.normal(size=shape)
    a[rng.random(shape) < 0.3] = -np.inf
    a[rng.random(shape) < 0.1] = np.inf
    work = tuple(np.empty(a.size) for _ in range(3))
    for op, reduce in ((np.maximum, np.max), (np.minimum, np.min)):
        before = a.copy()
        got = _spread(a, r, op, work, np.empty_like(a))
        np.testing.assert_array_equal(got, _brute_box(a, r, reduce))
        np.testing.assert_array_equal(a, before)  # the input is left alone


@pytest.mark.parametrize("team, settings", [
    (Team(), ShapeSearchSettings()),
    (Team(), ShapeSearchSettings(n_length=5, angle_step_deg=20.0)),
    (Team(r_dog=0.0, d_sep=0.3), ShapeSearchSettings(angle_step_deg=10.0)),
    (Team(l0=1.6, l1_0=1.8, theta2_0=1.9, theta3_0=4.1), ShapeSearchSettings(n_length=7)),
])
def test_grid_scores_every_admissible_shape(team, settings) -> None:
    # Only angles with drone 2 on the dog's left and drone 3 on its right are scored; the
    # full grid must have no admissible shape elsewhere.
    lengths, th2, th3, ok = _reference_grid(team, settings)
    g = _grid(team, settings)
    np.testing.assert_array_equal(g.lengths, lengths)
    np.testing.assert_array_equal(g.th2, th2)
    np.testing.assert_array_equal(g.th3, th3)
    np.testing.assert_array_equal(g.ok, ok)
    assert ok.any() and not ok.all()
    assert np.all(np.isinf(g.dev[~ok])) and np.all(np.isfinite(g.dev[ok]))


def _scenes():
    return {
        "gap-1.7": narrow_gap(width=1.7, route_length=8.0),
        "gap-1.4-impassable": narrow_gap(width=1.40, route_length=8.0),
        "gap-offset": narrow_gap(width=1.8, offset=0.3, route_length=8.0),
        "corridor-turn": corridor_turn(),
        "slalom": slalom(),
        "paper-mixed": paper_mixed(),
    }


@pytest.mark.parametrize("name", list(_scenes()))
def test_fast_search_matches_the_reference(name) -> None:
    sc = _scenes()[name]
    t = np.linspace(0.0, sc.route.duration, max(2, int(sc.route.duration / 0.5) + 1))
    for settings in (ShapeSearchSettings(), ShapeSearchSettings(n_length=5, angle_step_deg=15.0,
                                                                target_margin_m=0.2)):
        designs, spare, best, bottleneck = _reference_search(sc.scene, sc.route, sc.team, t,
                                                             settings)
        path = search_shapes(sc.scene, sc.route, sc.team, t, settings)
        np.testing.assert_array_equal(path.designs, designs)
        np.testing.assert_allclose(path.spare_m, spare, rtol=0.0, atol=0.0)
        np.testing.assert_allclose(path.best_spare_m, best, rtol=0.0, atol=0.0)
        assert path.bottleneck_m == bottleneck
        assert path.success == (bottleneck >= 0.0 and bool(np.all(np.isfinite(spare))))


def test_bottleneck_alone_is_the_search_s() -> None:
    sc = corridor_turn()
    t = np.linspace(0.0, sc.route.duration, 40)
    for settings in (ShapeSearchSettings(), ShapeSearchSettings(n_length=4,
                                                                angle_step_deg=30.0)):
        full = search_shapes(sc.scene, sc.route, sc.team, t, settings)
        assert shape_bottleneck(sc.scene, sc.route, sc.team, t, settings) == full.bottleneck_m
