"""Dog routes: rounded waypoints, CSV trajectories and routes planned on maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from environments.generators import SCENES_DIR, narrow_gap
from environments.obstacles import Box
from environments.routes import (
    DOG_HEIGHT,
    CsvRoute,
    DogTrajectory,
    StraightRoute,
    WaypointRoute,
    plan_route,
    team_min_width,
    team_turn_radius,
)
from environments.scene import Bounds, Scene, load
from planner.errors import ConfigError, InfeasibleError, SceneError
from planner.model.formation import Team


def test_rounded_corner_has_the_analytic_length_and_constant_speed():
    R = 0.5
    # ramp_s=0: the path's geometry at constant speed (the ramp is tested on its own below).
    r = WaypointRoute(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]]), speed=0.5,
                      corner_radius=R, corner_shape="arc", ramp_s=0.0)
    assert r.length == pytest.approx(4.0 + 3.0 - 2 * R + R * math.pi / 2, abs=1e-12)
    assert isinstance(r, DogTrajectory)
    t = np.linspace(0.01, r.duration - 0.01, 4001)
    s = r.sample(t)
    np.testing.assert_allclose(np.linalg.norm(s.velocity, axis=1), 0.5, atol=1e-12)
    assert s.heading[-1] == pytest.approx(math.pi / 2, abs=1e-12)
    # Continuous heading: no step larger than the turn rate allows between samples.
    dt = t[1] - t[0]
    assert np.abs(np.diff(s.heading)).max() <= 0.5 / R * dt * (1 + 1e-9)
    # On the arc: rate = v / R and the acceleration is centripetal, v^2 / R.
    on_arc = np.abs(s.heading_rate) > 0
    np.testing.assert_allclose(s.heading_rate[on_arc], 0.5 / R, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(s.acceleration[on_arc], axis=1), 0.25 / R,
                               atol=1e-12)
    # The arc's midpoint lies on the circle of radius R about (4 - R, R), R (sqrt 2 - 1) from
    # the corner.
    mid = r.sample(np.array([(4.0 - R + R * math.pi / 4) / 0.5])).position[0]
    assert np.hypot(*(mid - [4.0 - R, R])) == pytest.approx(R, abs=1e-12)
    assert np.hypot(*(mid - [4.0, 0.0])) == pytest.approx(R * (math.sqrt(2) - 1), abs=1e-12)


def test_smooth_corners_have_continuous_heading_rate_and_consistent_derivatives():
    R, v = 0.5, 0.5
    r = WaypointRoute(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [7.0, 5.0]]), speed=v,
                      corner_radius=R, ramp_s=0.0)
    t = np.linspace(1e-3, r.duration - 1e-3, 200_001)
    dt = t[1] - t[0]
    s = r.sample(t)
    # Peak curvature 1 / R (at the right angle), total turn exact, ends on the last waypoint.
    assert np.abs(s.heading_rate).max() == pytest.approx(v / R, rel=1e-6)
    assert np.abs(s.heading_accel).max() <= (v / R) ** 2 * (1 + 1e-9)
    assert s.heading[-1] == pytest.approx(math.atan2(2.0, 3.0), abs=1e-12)
    np.testing.assert_allclose(r.sample(np.array([r.duration])).position[0], [7.0, 5.0],
                               atol=1e-9)
    # No steps: the heading rate changes by at most its bounded derivative times dt.
    assert np.abs(np.diff(s.heading_rate)).max() <= np.abs(s.heading_accel).max() * dt * 1.01
    assert np.abs(s.heading_rate[0]) < 1e-12 and np.abs(s.heading_rate[-1]) < 1e-12
    # Integrated positions, analytic velocity, rate and acceleration agree (trapezoid rule).
    mid = lambda a: 0.5 * (a[1:] + a[:-1])  # noqa: E731
    np.testing.assert_allclose(np.diff(s.position, axis=0) / dt, mid(s.velocity), atol=1e-7)
    np.testing.assert_allclose(np.diff(s.heading) / dt, mid(s.heading_rate), atol=1e-7)
    # (the heading's third derivative steps at the turns' ends: O(dt) there, 7e-5 rad/s^2)
    np.testing.assert_allclose(np.diff(s.heading_rate) / dt, mid(s.heading_accel), atol=1e-4)
    np.testing.assert_allclose(np.diff(s.velocity, axis=0) / dt, mid(s.acceleration),
                               atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(s.velocity, axis=1), v, atol=1e-12)


def test_small_smooth_turns_keep_the_heading_acceleration_bounded():
    v, R = 0.3, 0.64
    for phi in (0.01, 0.1, 0.5, 1.0):
        wp = np.array([[0.0, 0.0], [5.0, 0.0], [5.0 + 5.0 * math.cos(phi), 5.0 * math.sin(phi)]])
        s = WaypointRoute(wp, speed=v, corner_radius=R).sample(np.linspace(0, 33, 20001))
        assert np.abs(s.heading_accel).max() <= (v / R) ** 2 * (1 + 1e-9)
        assert np.abs(s.heading_rate).max() <= v / R * (1 + 1e-9)
        assert s.heading[-1] == pytest.approx(phi, abs=1e-12)


def test_waypoint_derivatives_match_finite_differences():
    r = WaypointRoute(np.array([[0, 0], [3, 1], [5, -1], [8, 0.0]]), speed=0.4,
                      corner_radius=0.8, t_start=1.0, corner_shape="arc")
    t = np.linspace(1.5, r.duration - 0.5, 3000)
    h = 1e-5
    s, sp, sm = r.sample(t), r.sample(t + h), r.sample(t - h)
    np.testing.assert_allclose((sp.position - sm.position) / (2 * h), s.velocity, atol=1e-6)
    smooth = np.abs(sp.heading_rate - sm.heading_rate) < 1e-9  # away from arc ends
    np.testing.assert_allclose(((sp.velocity - sm.velocity) / (2 * h))[smooth],
                               s.acceleration[smooth], atol=1e-5)
    np.testing.assert_allclose(((sp.heading - sm.heading) / (2 * h))[smooth],
                               s.heading_rate[smooth], atol=1e-6)
    st = r.sample(np.array([0.0, 0.5, r.duration + 3.0]))
    np.testing.assert_allclose(st.position[0], [0, 0])
    np.testing.assert_allclose(st.velocity[:2], 0.0)
    np.testing.assert_allclose(st.position[2], [8, 0], atol=1e-12)


def test_short_segments_shrink_the_corner_radius():
    r = WaypointRoute(np.array([[0, 0], [1, 0], [1, 0.4], [2, 0.4]]), corner_radius=2.0)
    s = r.sample(np.linspace(0, r.duration, 2000))
    assert np.abs(np.diff(s.heading)).max() < 0.05
    assert r.length < 1 + 0.4 + 1


@pytest.mark.parametrize("kwargs, match", [
    (dict(waypoints=np.zeros((1, 2))), "K >= 2"),
    (dict(waypoints=np.zeros((3, 2))), "all the same point"),
    (dict(waypoints=np.array([[0, 0], [1, np.nan]])), "finite"),
    (dict(waypoints=np.array([[0, 0], [1, 0]]), speed=0.0), "must be > 0 m/s"),
    (dict(waypoints=np.array([[0, 0], [1, 0]]), corner_radius=-1.0), "must be >= 0"),
    (dict(waypoints=np.array([[0, 0], [1, 0], [0, 0]])), "turns back on itself"),
    (dict(waypoints=np.array([[0, 0], [1, 0]]), corner_shape="round"), "'smooth' or 'arc'"),
    (dict(waypoints=np.array([[0, 0], [1, 0]]), speed=float("inf")), "finite"),
])
def test_bad_waypoint_routes(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        WaypointRoute(**kwargs)


def test_csv_route_with_and_without_yaw(tmp_path):
    p = tmp_path / "dog.csv"
    p.write_text("t,x,y\n" + "\n".join(f"{t},{0.3 * t},1.0" for t in range(0, 11)) + "\n")
    r = CsvRoute.from_file(p)
    s = r.sample(np.linspace(0, 10, 101))
    np.testing.assert_allclose(s.position[:, 0], 0.3 * s.t, atol=1e-12)
    np.testing.assert_allclose(s.velocity[:, 0], 0.3, atol=1e-12)
    np.testing.assert_allclose(s.heading, 0.0, atol=1e-9)
    q = tmp_path / "yaw.csv"
    q.write_text("t,x,y,yaw\n0,0,0,3.0\n1,0,0,-3.0\n2,0,0,-2.9\n")
    s = CsvRoute.from_file(q).sample(np.array([0.0, 1.0, 2.0]))
    # The yaw column is unwrapped: -3.0 follows 3.0 as 2 pi - 3.0.
    np.testing.assert_allclose(s.heading, [3.0, 2 * math.pi - 3.0, 2 * math.pi - 2.9],
                               atol=1e-12)


@pytest.mark.parametrize("text, match", [
    ("", "the file is empty"),
    ("t,x,z\n0,0,0\n", "unknown column 'z'"),
    ("t,x\n0,0\n", "missing column 'y'"),
    ("t,x,y\n0,0,0\n1,0\n", "row 3 has 2 values"),
    ("t,x,y\n0,0,0\n1,a,0\n", "row 3 has a value that is not a number"),
    ("t,x,y\n0,0,0\n0,1,0\n", "times must increase strictly; data row 2"),
    ("t,x,y\n0,0,0\n1,nan,0\n", "data row 2 has a NaN"),
    ("t,x,y\n0,0,0\n", "at least 2 rows"),
])
def test_bad_csv(tmp_path, text, match):
    p = tmp_path / "dog.csv"
    p.write_text(text)
    with pytest.raises(SceneError, match=match):
        CsvRoute.from_file(p)
    with pytest.raises(SceneError, match="not found"):
        CsvRoute.from_file(tmp_path / "none.csv")


def test_planned_route_through_depot_is_clear_for_the_dog_and_smooth():
    sc = load(SCENES_DIR / "depot.yaml")
    route = sc.route
    assert route.passable and route.narrowest_width >= team_min_width(sc.team)
    t = np.linspace(0.0, route.duration, int(route.length / 0.02))
    s = route.sample(t)
    pts = np.column_stack([s.position, np.full(t.size, DOG_HEIGHT)])
    clear = sc.scene.world.path_clearance(pts, sc.team.r_dog)
    assert clear.min() >= 0.0
    dt = t[1] - t[0]
    # mean value theorem, with 1 % for the largest rate falling between samples
    assert np.abs(np.diff(s.heading)).max() <= 1.01 * np.abs(s.heading_rate).max() * dt
    assert np.abs(s.heading_rate).max() <= 0.3 / 0.2  # no corner tighter than 0.2 m
    np.testing.assert_allclose(s.position[0], [2.0, 7.5])
    np.testing.assert_allclose(s.position[-1], [27.5, 9.0], atol=1e-9)


def test_planner_prefers_the_wide_corridor():
    # Two ways through a wall: a 1.2 m slot on the straight line (too narrow for the team)
    # or a 3 m corridor at y in [3.6, 6.6] (a detour).
    obstacles = (Box((5.0, 2.1, 1.5), (2.0, 3.0, 3.0)),     # y in [0.6, 3.6]
                 Box((5.0, -2.7, 1.5), (2.0, 4.2, 3.0)),    # y in [-4.8, -0.6]
                 Box((5.0, 7.3, 1.5), (2.0, 1.4, 3.0)))     # y in [6.6, 8.0]
    from environments.scene import Bounds

    scene = Scene("two-ways", obstacles=obstacles,
                  bounds=Bounds((-1.0, -5.0, 0.0), (11.0, 8.0, 3.0)))
    pr = plan_route(scene, (0.0, 0.0), (10.0, 0.0), Team(), resolution=0.1)
    assert pr.passable and pr.narrowest_width > 2.0
    y = pr.sample(np.linspace(0, pr.duration, 500)).position[:, 1]
    assert y.max() > 3.6  # went through the wide corridor
    # Without the preference the straight slot is shorter and is taken (and reported).
    direct = plan_route(scene, (0.0, 0.0), (10.0, 0.0), Team(), resolution=0.1,
                        narrow_penalty=0.0, width_preference=0.0, require_passable=False,
                        other_width_preferences=())
    assert not direct.passable and direct.length < pr.length


def test_planner_reports_gaps_too_narrow_and_blocked_routes():
    sc = narrow_gap(width=1.2)
    with pytest.raises(InfeasibleError, match=r"gap 1.20 m wide at \([56].\d\d, "
                                              r"-?0.\d\d\); this team needs at least 1.46 m"):
        plan_route(sc.scene, (0.0, 0.0), (12.0, 0.0), sc.team)
    pr = plan_route(sc.scene, (0.0, 0.0), (12.0, 0.0), sc.team, require_passable=False)
    assert not pr.passable and pr.narrowest_location[0] == pytest.approx(6.0, abs=0.6)
    closed = Scene("closed", obstacles=(Box((5.0, 0.0, 1.5), (0.4, 20.0, 3.0)),),
                   bounds=narrow_gap().scene.bounds)
    with pytest.raises(InfeasibleError, match="no route for the dog"):
        plan_route(closed, (0.0, 0.0), (10.0, 0.0))
    with pytest.raises(SceneError, match="start: .* from an obstacle; the dog needs"):
        plan_route(closed, (5.0, 0.0), (10.0, 0.0))
    with pytest.raises(SceneError, match="goal: .* is outside the map"):
        plan_route(closed, (0.0, 0.0), (100.0, 0.0))


def test_unbounded_scene_plans_round_an_obstacle():
    scene = Scene("open", obstacles=(Box((3.0, 0.0, 1.0), (1.0, 1.0, 2.0)),))
    pr = plan_route(scene, (0.0, 0.0), (8.0, 0.0))
    s = pr.sample(np.linspace(0.0, pr.duration, 2000))
    pts = np.column_stack([s.position, np.full(len(s.t), DOG_HEIGHT)])
    assert scene.world.path_clearance(pts, 0.25).min() >= 0.0
    # The team's reference shape (2.87 m wide) fits beside the box on the chosen side.
    assert pr.passable and pr.narrowest_width >= 2.0


def test_turn_radius_keeps_the_team_within_its_speed_limit():
    team = Team()
    R = team_turn_radius(team, 0.3)
    assert R == pytest.approx(1.2 * 0.3 * 1.25 / 0.7)
    assert team_turn_radius(team, 1.0) == math.inf
    sc = load(SCENES_DIR / "tb3_sandbox.yaml")
    # The planned corners are about that wide (the first is tightened a little to fit its
    # short segment), and the drones' speed stays below v_max on them.
    assert sc.route.max_heading_rate <= 1.1 * 0.3 / R
    assert 0.3 + sc.route.max_heading_rate * 1.25 < team.v_max


@settings(max_examples=25, deadline=None)
@given(pts=st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=2, max_size=6),
       radius=st.floats(0.05, 2.0), shape=st.sampled_from(["smooth", "arc"]))
def test_random_waypoint_routes_are_continuous_at_constant_speed(pts, radius, shape):
    wp = np.asarray(pts, float)
    # Segments of at least 0.2 m and turns of at most 150 degrees (sharper corners are
    # squeezed into millimetres: see max_curvature).
    seg = np.diff(wp, axis=0)
    assume(np.all(np.linalg.norm(seg, axis=1) >= 0.2))
    cosang = np.sum(seg[1:] * seg[:-1], axis=1) / np.prod(
        [np.linalg.norm(seg[1:], axis=1), np.linalg.norm(seg[:-1], axis=1)], axis=0)
    assume(np.all(cosang >= math.cos(math.radians(150.0))))
    try:
        r = WaypointRoute(wp, speed=0.5, corner_radius=radius, corner_shape=shape, ramp_s=0.0)
    except ConfigError:
        return  # repeated points only, or a reversal: refused by design (tested above)
    t = np.linspace(0.0, r.duration, 4001)
    s = r.sample(t)
    dt = t[1] - t[0]
    step = np.linalg.norm(np.diff(s.position, axis=0), axis=1)
    assert step.max() <= 0.5 * dt * (1 + 1e-6) + 1e-9      # no jumps in position
    jump = np.abs(np.diff(s.heading))
    assert jump.max() <= 0.5 * r.max_curvature * dt * (1 + 1e-9) + 1e-12
    np.testing.assert_allclose(s.position[-1], r.waypoints[-1], atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(s.velocity[1:-1], axis=1), 0.5, atol=1e-12)
    assert np.abs(s.heading_rate).max() <= 0.5 * r.max_curvature * (1 + 1e-9)


# ---------------------------------------------------------------- smooth start and stop
@pytest.mark.parametrize(
    "route",
    [
        StraightRoute(ramp_s=1.0),
        StraightRoute(length=0.2, ramp_s=2.0),  # too short for two full ramps
        WaypointRoute(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]]), corner_radius=1.0,
                      ramp_s=1.0),
    ],
)
def test_routes_start_and_stop_at_rest_with_consistent_derivatives(route):
    t = np.linspace(-0.5, route.duration + 0.5, 100001)
    d = route.sample(t)
    dt = t[1] - t[0]
    inner = slice(2, -2)
    np.testing.assert_allclose(np.gradient(d.position, dt, axis=0)[inner], d.velocity[inner],
                               atol=1e-6)
    np.testing.assert_allclose(np.gradient(d.velocity, dt, axis=0)[inner],
                               d.acceleration[inner], atol=1e-5)
    np.testing.assert_allclose(np.gradient(d.heading_rate, dt)[inner], d.heading_accel[inner],
                               atol=1e-5)
    np.testing.assert_allclose(d.velocity[[0, -1]], 0.0, atol=0)
    # No velocity step anywhere: consecutive samples differ by O(dt).
    assert np.abs(np.diff(d.velocity, axis=0)).max() < 50 * dt
    assert np.hypot(*d.velocity.T).max() <= route.speed + 1e-12


def test_straight_route_ramp_timing_is_analytic():
    r = StraightRoute(speed=0.3, length=10.5, ramp_s=1.0)
    assert r.duration == pytest.approx(10.5 / 0.3 + 1.0)
    d = r.sample(np.array([0.5, 1.0, 2.0]))
    # Half-way through the ramp the speed is v beta(1/2) = v / 2; after it the dog has walked
    # v ramp / 2 and cruises.
    np.testing.assert_allclose(d.velocity[:, 0], [0.15, 0.3, 0.3], atol=1e-12)
    np.testing.assert_allclose(d.position[1:, 0], [0.15, 0.45], atol=1e-12)
    assert r.sample(np.array([0.5])).acceleration[0, 0] == pytest.approx(0.3 * 1.875, abs=1e-12)


def test_ramp_must_not_be_negative():
    with pytest.raises(ConfigError, match=r"route\.ramp_s: must be >= 0 s"):
        StraightRoute(ramp_s=-1.0)
    with pytest.raises(ConfigError, match=r"route\.ramp_s: must be >= 0 s"):
        WaypointRoute(np.array([[0.0, 0.0], [1.0, 0.0]]), ramp_s=-0.1)


def _dead_end_scene(wall: float = 2.0) -> Scene:
    # An open room; a wall 0.8 m past the goal, square across the natural approach.
    return Scene("wall-ahead", obstacles=(Box((8.8, 0.0, 1.5), (0.4, wall, 3.0)),),
                 bounds=Bounds((-3.0, -5.0, 0.0), (11.0, 5.0, 3.0)))


def test_planned_route_reaches_the_goal_where_the_leader_fits():
    # Walking straight at the wall would put agent 1 (1.25 m ahead) into it; the route comes
    # in along a heading where agent 1 clears the wall instead.
    scene, team = _dead_end_scene(), Team()
    # The goal is 1.2 m before the wall's face: straight on, agent 1 would be 0.25 m inside.
    pr = plan_route(scene, (0.0, 0.0), (7.6, 0.0), team, resolution=0.1)
    end = pr.sample(np.array([pr.duration]))
    np.testing.assert_allclose(end.position[0], [7.6, 0.0], atol=1e-9)
    assert math.cos(float(end.heading[0])) < 0.9  # not straight at the wall
    # agent 1 clears the wall all along (FCL, exact geometry)
    s = pr.sample(np.linspace(0.0, pr.duration, 1500))
    lead = np.column_stack([s.position + team.l1_0 * np.column_stack([np.cos(s.heading),
                                                                      np.sin(s.heading)]),
                            np.full(len(s.t), team.z_d)])
    assert scene.world.distance(lead, team.r_drone).distance.min() >= team.clearance - 0.01


def test_goal_heading_is_kept_when_given():
    scene = _dead_end_scene()
    pr = plan_route(scene, (0.0, 0.0), (6.0, 0.0, math.pi / 2), Team(), resolution=0.1)
    end = pr.sample(np.array([pr.duration]))
    np.testing.assert_allclose(end.position[0], [6.0, 0.0], atol=1e-9)
    assert math.remainder(float(end.heading[0]) - math.pi / 2, 2 * math.pi) == pytest.approx(
        0.0, abs=1e-6)
    with pytest.raises(SceneError, match=r"goal: expected finite \[x, y\] or \[x, y, yaw\]"):
        plan_route(scene, (0.0, 0.0), (6.0, 0.0, 1.0, 2.0))


def test_a_goal_the_leader_cannot_reach_is_refused_with_the_place():
    # Before a 6 m wall every way in found swings agent 1 into it: exit 3 says where.
    with pytest.raises(InfeasibleError, match=r"at x = \d+\.\d\d, y = -?\d+\.\d\d m .* the "
                                              r"leading drone, 1.25 m ahead of the dog, is"):
        plan_route(_dead_end_scene(6.0), (0.0, 0.0), (8.0, 0.0), Team(), resolution=0.1)


# ----------------------------------------------------------------------------------------------
# corner rounding stays near every waypoint
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("radius", [0.5, 1.0, 2.5])
def test_corner_miss_of_an_arc_is_the_analytic_one(radius):
    """A right-angle arc of radius R passes R (sqrt 2 - 1) from its waypoint."""
    route = WaypointRoute(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]),
                          corner_radius=radius, corner_shape="arc")
    np.testing.assert_allclose(route.corner_misses(), [0.0, radius * (math.sqrt(2) - 1), 0.0],
                               rtol=0, atol=1e-9)


def test_corner_miss_of_a_smooth_turn_matches_the_sampled_route():
    wp = np.array([[0.0, 0.0], [4.0, 0.0], [5.0, 3.0], [9.0, 3.5]])
    route = WaypointRoute(wp, corner_radius=0.8)
    p = route.sample(np.linspace(0.0, route.duration, 40001)).position
    sampled = [float(np.min(np.hypot(*(p - w).T))) for w in wp]
    np.testing.assert_allclose(route.corner_misses(), sampled, rtol=0, atol=2e-3)
    assert route.corner_misses()[1] > 0.05  # a real cut, not a trivial zero


def test_a_sharp_turn_that_would_miss_its_waypoint_is_refused():
    """Issue 14 item 6: the dog used never to get past x = 0.64 m on this route."""
    with pytest.raises(ConfigError, match=r"route.waypoints\[1\]: the rounded corner passes "
                                          r"3.37 m from waypoint 1 \(4, 0\); at most 0.50 m "
                                          r"allowed: a 170-degree turn is too sharp"):
        WaypointRoute(np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 0.7]]))
    # The tolerance is stated and can be given; a right angle keeps the default at any radius.
    with pytest.raises(ConfigError, match=r"at most 0.20 m allowed: a 90-degree turn"):
        WaypointRoute(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]]), corner_tolerance=0.2)
    for radius in (0.5, 1.5, 3.0):
        WaypointRoute(np.array([[0.0, 0.0], [9.0, 0.0], [9.0, 9.0]]), corner_radius=radius)
    with pytest.raises(ConfigError, match=r"route.corner_tolerance: must be > 0"):
        WaypointRoute(np.array([[0.0, 0.0], [4.0, 0.0]]), corner_tolerance=0.0)


def test_a_scene_whose_corner_misses_its_waypoint_is_exit_2(tmp_path, capsys):
    from planner import cli

    scene = tmp_path / "sharp.yaml"
    scene.write_text("name: sharp\nquadruped:\n  waypoints: [[0, 0], [4, 0], [0, 0.7]]\n")
    out = tmp_path / "out"
    assert cli.main([str(scene), "--out", str(out), "--no-plots"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sharp.yaml: quadruped.waypoints[1]: the rounded corner passes" \
        in err[0]
    assert not out.exists()


def test_scene_corner_tolerance_reaches_the_route_and_applies_to_waypoints_only(tmp_path):
    scene = tmp_path / "s.yaml"
    scene.write_text("name: s\nquadruped:\n  waypoints: [[0, 0], [4, 0], [4, 4]]\n"
                     "  corner_radius: 0.5\n  corner_tolerance: 0.2\n")
    with pytest.raises(SceneError, match=r"s.yaml: quadruped.waypoints\[1\]: the rounded "
                                         r"corner passes 0.25 m .* at most 0.20 m"):
        load(scene)
    scene.write_text("name: s\nquadruped:\n  start: [0, 0]\n  goal: [4, 0]\n"
                     "  corner_tolerance: 0.2\n")
    with pytest.raises(SceneError, match=r"quadruped.corner_tolerance: corner_tolerance applies "
                                         r"to waypoints only"):
        load(scene)
