"""The campaign's independent oracle against analytic answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.oracle import (
    ObstacleDistance,
    OracleSettings,
    ShapeGrid,
    best_shape_at,
    check_route,
    shape_margins,
)
from environments.generators import corridor_turn, narrow_gap
from environments.obstacles import Box, Cylinder, Prism
from environments.routes import StraightRoute
from environments.scenario import Scenario
from environments.scene import Bounds, Scene
from planner.errors import ConfigError
from planner.model.formation import Team
from planner.optimise.limits import narrowest_passable_width

COARSE = OracleSettings(n_length=15, angle_step_deg=6.0, dt_s=0.4, polish_points=2)


@pytest.fixture(scope="module")
def grid() -> ShapeGrid:
    return ShapeGrid.build(Team())


def test_distances_are_exact_for_each_solid() -> None:
    scene = Scene("s", obstacles=(
        Box(center=(0.0, 0.0, 1.5), size=(2.0, 1.0, 3.0), yaw=math.pi / 4),
        Cylinder(center=(10.0, 0.0, 0.5), radius=0.5, height=1.0),      # top at z = 1.0
        Prism(polygon=((20.0, 0.0), (21.0, 0.0), (21.0, 1.0)), z=(0.0, 3.0)),
    ))
    d = ObstacleDistance(scene, z=1.5)
    # Along the box's rotated long axis: half-length 1 from the centre.
    u = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    got = d(np.array([3.0 * u, [10.0, 2.0], [22.0, 0.5], [20.0, -0.5]]))
    # 2 m past the box's end; 1.5 m beside the low cylinder and 0.5 m above its top; 1 m from
    # the prism's vertical edge x = 21; 0.5 m below its corner (20, 0).
    np.testing.assert_allclose(got, [2.0, math.hypot(1.5, 0.5), 1.0, 0.5], atol=1e-9)
    assert d(np.array([[0.0, 0.0]]))[0] == 0.0  # inside the box


def test_reference_shape_margins_match_the_equilateral_triangle() -> None:
    team = Team()
    m = shape_margins(team, team.l0, team.l0, team.theta2_0, team.theta3_0)
    # Q = I: both singular values 1; the triangle is equilateral with inradius l0 / 2.
    assert float(m["lambda2"]) == pytest.approx(1.0 - team.lambda_min, abs=1e-12)
    assert float(m["det"]) == pytest.approx(1.0, abs=1e-12)
    assert float(m["enclosure"]) == pytest.approx(team.l0 / 2 - team.r_dog, abs=1e-12)
    assert float(m["separation"]) == pytest.approx(team.l0 * math.sqrt(3) - team.d_sep, abs=1e-12)
    # DESIGN.md section 2: at l2 = 0.5, l3 = 0.7 the singular values are 0.574 and 0.390.
    m = shape_margins(team, 0.5, 0.7, team.theta2_0, team.theta3_0)
    assert float(m["lambda2"]) + team.lambda_min == pytest.approx(0.390, abs=1e-3)


def test_centred_gap_spare_is_half_the_width_beyond_1458mm(grid: ShapeGrid) -> None:
    # A long gap (4 m of wall), the dog in its middle: the team cannot straddle the wall, so
    # the best spare is (W - 1.458) / 2 (DESIGN.md section 2: agents 2 and 3 side by side).
    for width in (1.50, 1.60):
        sc = narrow_gap(width=width, gap_length=4.0, route_length=12.0)
        dist = ObstacleDistance(sc.scene, sc.team.z_d)
        spare, design = best_shape_at(grid, dist, sc.scene.bounds, (6.0, 0.0), 0.0)
        assert spare == pytest.approx((width - 1.458) / 2.0, abs=2e-3)
        assert abs(design[0] - design[1]) < 0.02  # l2 = l3, symmetric


def test_leader_ahead_cannot_dodge_a_pillar(grid: ShapeGrid) -> None:
    # Agent 1 sits l1_0 ahead whatever the shape: a pillar of radius 0.3 centred 2.0 m ahead
    # leaves it 2.0 - 1.25 - 0.3 = 0.45 m, so 0.45 - 0.35 = 0.10 m to spare.
    scene = Scene("p", obstacles=(Cylinder(center=(2.0, 0.0, 1.5), radius=0.3, height=3.0),))
    spare, _ = best_shape_at(grid, ObstacleDistance(scene, 1.5), None, (0.0, 0.0), 0.0)
    assert spare == pytest.approx(0.10, abs=1e-6)


def test_l_corridor_leg_and_corner(grid: ShapeGrid) -> None:
    # In a leg the answer is the straight gap's.
    sc = corridor_turn(width=1.7)
    dist = ObstacleDistance(sc.scene, sc.team.z_d)
    leg, _ = best_shape_at(grid, dist, sc.scene.bounds, (5.5, 0.0), 0.0)
    assert leg == pytest.approx((1.7 - 1.458) / 2.0, abs=2e-3)
    # Heading along the diagonal at the corner square's centre the leader, at (8.88, 0.88),
    # is inside the outer wall (x >= 8.85): no shape exists there.
    inside, _ = best_shape_at(grid, dist, sc.scene.bounds, (8.0, 0.0), math.pi / 4)
    assert inside < 0.0
    # Walking into the corner of a 2.6 m L (outer wall at x = 8 + 1.3): the leader, l1_0
    # ahead whatever the shape, is 0.45 m from the wall when the dog is at x = 7.6, and the
    # others have room to spare beside the dog: 0.45 - 0.35 = 0.10 m.
    sc = corridor_turn(width=2.6)
    dist = ObstacleDistance(sc.scene, sc.team.z_d)
    corner, _ = best_shape_at(grid, dist, sc.scene.bounds, (7.6, 0.0), 0.0)
    assert corner == pytest.approx(0.10, abs=1e-6)


def _two_gaps(team: Team) -> Scenario:
    # Two gaps 1.82 m wide in walls 3 m thick (too thick to straddle), 2 m apart, the dog's
    # line 0.2 m left of the first gap's centre line and 0.2 m right of the second's: no
    # symmetric shape fits (it needs 1.458 + 2 x 0.2 m), so the team must skew one way, then
    # the other.
    walls = []
    for gx, cy in ((3.0, -0.2), (8.0, 0.2)):
        lo, hi = cy - 0.91, cy + 0.91
        walls += [Box(center=(gx, (lo - 4.0) / 2, 1.5), size=(3.0, lo + 4.0, 3.0)),
                  Box(center=(gx, (hi + 4.0) / 2, 1.5), size=(3.0, 4.0 - hi, 3.0))]
    scene = Scene("two-gaps", obstacles=tuple(walls),
                  bounds=Bounds(lower=(-2.6, -3.0, 0.0), upper=(14.6, 3.0, 3.0)))
    return Scenario("two-gaps", scene, StraightRoute(length=12.0), team)


def test_linking_respects_the_speed_limit() -> None:
    # A team no faster than the dog (v_max = its speed) cannot reshape at all, so it cannot
    # pass both gaps, though a shape fits at every point; the default team can.
    settings = OracleSettings(dt_s=0.4, polish_points=2)
    vf = check_route(_two_gaps(Team()), settings)
    vs = check_route(_two_gaps(Team(v_max=0.3)), settings)
    assert vf.pointwise_spare_m > 0.02 and vf.linked_spare_m > 0.0
    assert vs.pointwise_spare_m == pytest.approx(vf.pointwise_spare_m, abs=1e-9)
    assert vs.linked_spare_m < 0.0 and vs.verdict == "marginal"


def test_interior_agents_are_refused() -> None:
    with pytest.raises(ConfigError, match="three-drone"):
        ShapeGrid.build(Team(interior=((-0.2, 0.0),)))


def test_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match="oracle.n_length"):
        OracleSettings(n_length=2)
    with pytest.raises(ConfigError, match="oracle.dt_s"):
        OracleSettings(dt_s=0.0)


def test_geofence_counts_as_spare(grid: ShapeGrid) -> None:
    # No obstacles; the flight volume's side 3 m from the dog, the team heading along it.
    bounds = Bounds(lower=(-10.0, -3.0, -2.0), upper=(10.0, 10.0, 5.0))
    spare, _ = best_shape_at(grid, ObstacleDistance(None, 1.5), bounds, (0.0, 0.0), 0.0)
    # No drone reaches further than l0 to the side, and agent 3 must be at least r_dog below
    # the dog's line to enclose it.
    assert 3.0 - Team().l0 - 1e-6 <= spare <= 3.0 - Team().r_dog


def test_a_short_wall_is_straddled_where_the_long_gap_model_finds_none(grid: ShapeGrid) -> None:
    # The planner's long-gap model: with the dog 0.16 m off the centre line of a gap, the team
    # needs 1.654 m (narrowest_passable_width). In a 4 m wall the oracle agrees, its best spare
    # (1.60 - 1.654) / 2 < 0. In the 1 m wall of narrow-gap-v0 the dog 0.3 m into the gap is
    # enclosed by a shape whose drones are outside the gap (two behind the wall, the leader
    # beyond it): a flight there is not impossible, as bench_mpc once counted it.
    need = narrowest_passable_width(Team(), 0.16).width_m
    assert need == pytest.approx(1.654, abs=2e-3)
    long_wall = narrow_gap(width=1.6, gap_length=4.0)
    spare, _ = best_shape_at(grid, ObstacleDistance(long_wall.scene, long_wall.team.z_d),
                             long_wall.scene.bounds, (6.0, 0.16), 0.0)
    assert spare == pytest.approx((1.6 - need) / 2.0, abs=2e-3)
    short_wall = narrow_gap(width=1.6, gap_length=1.0)
    spare, design = best_shape_at(grid, ObstacleDistance(short_wall.scene, short_wall.team.z_d),
                                  short_wall.scene.bounds, (5.8, 0.16), 0.0)
    assert spare > 0.3
    team = Team()
    behind = [l * math.cos(th) for l, th in ((design[0], design[2]), (design[1], design[3]))]
    assert max(5.8 + b for b in behind) < 5.5 - team.min_obstacle_distance
    assert 5.8 + team.l1_0 > 6.5 + team.min_obstacle_distance
