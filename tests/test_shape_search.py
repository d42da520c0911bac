"""The shape search's linked path against the independent oracle's exact distances."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.oracle import ObstacleDistance, shape_margins
from environments.generators import narrow_gap
from planner.errors import ConfigError
from planner.model.formation import Team
from planner.optimise.shape_search import ShapeSearchSettings, search_shapes


def _exact_spare(sc, t, designs) -> np.ndarray:
    """Spare of each sample's shape from exact distances (benchmarks.oracle), m."""
    team = sc.team
    st = sc.route.sample(t)
    dist = ObstacleDistance(sc.scene, team.z_d)
    l2, l3, t2, t3 = designs.T
    local = np.stack([np.column_stack([np.full_like(l2, team.l1_0), np.zeros_like(l2)]),
                      np.column_stack([l2 * np.cos(t2), l2 * np.sin(t2)]),
                      np.column_stack([l3 * np.cos(t3), l3 * np.sin(t3)])], 1)
    c, s = np.cos(st.heading)[:, None], np.sin(st.heading)[:, None]
    gx = st.position[:, None, 0] + c * local[..., 0] - s * local[..., 1]
    gy = st.position[:, None, 1] + s * local[..., 0] + c * local[..., 1]
    d = dist(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    return d.min(axis=1) - team.r_drone - team.clearance


def test_linked_path_clears_the_gap_and_rests_at_the_reference_in_the_open() -> None:
    sc = narrow_gap(width=1.7, route_length=8.0)
    t = np.linspace(0.0, sc.route.duration, 60)
    path = search_shapes(sc.scene, sc.route, sc.team, t)
    assert path.success and path.bottleneck_m > 0.0
    # Every shape admissible (checked with the oracle's own model) and clear of the walls by
    # exact distances, within the field's stated error.
    m = shape_margins(sc.team, *path.designs.T)
    assert min(float(np.min(v)) for k, v in m.items() if k != "order") >= -1e-9
    assert _exact_spare(sc, t, path.designs).min() >= -1e-6
    # Far from the wall (the first and last samples) the team keeps its reference shape.
    ref = sc.team.reference_design()[:4]
    np.testing.assert_allclose(path.designs[[0, -1]], [ref, ref], atol=0.2)


def test_no_shape_names_the_place_and_the_shortfall() -> None:
    # 1.40 m < 1.458 m: at best (1.458 - 1.40) / 2 = 0.029 m short; the grid can only do worse.
    sc = narrow_gap(width=1.40, route_length=8.0)
    t = np.linspace(0.0, sc.route.duration, 40)
    path = search_shapes(sc.scene, sc.route, sc.team, t)
    assert not path.success
    assert path.location[0] == pytest.approx(4.0, abs=0.7)
    short = -float(path.best_spare_m.min())
    assert 0.029 - 1e-3 <= short <= 0.1
    assert "no team shape clears the obstacles" in path.reason and "x = " in path.reason


def test_settings_and_team_are_checked() -> None:
    with pytest.raises(ConfigError, match="shape_search.n_length"):
        ShapeSearchSettings(n_length=1)
    sc = narrow_gap(width=2.0)
    with pytest.raises(ConfigError, match="three-drone"):
        search_shapes(sc.scene, sc.route, Team(interior=((-0.2, 0.0),)), np.array([0.0, 1.0]))
