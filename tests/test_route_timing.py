"""The speed profile of waypoint routes: the team's limits at corners, consistent derivatives."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from environments.generators import SCENES_DIR
from environments.route_timing import SpeedLimits, attached_motion
from environments.routes import StraightRoute, WaypointRoute
from planner.errors import ConfigError
from planner.model.formation import FormationSample, Team, team_motion

# A right angle rounded at 0.2 m walked at 0.5 m/s: agent 1, 1.25 m ahead, is swung round.
_SHARP = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [1.0, 5.5]])


def _route(limits: SpeedLimits | None, **kw) -> WaypointRoute:
    args = dict(speed=0.5, corner_radius=0.2, corner_tolerance=np.inf)
    args.update(kw)
    return WaypointRoute(_SHARP, speed_limits=limits, **args)


def _reference_motion(team: Team, route: WaypointRoute, n: int = 12001):
    """Every agent's speed and acceleration in G with the reference shape held, via the
    formation model's own ``team_motion``, shape ``(N, T)``."""
    t = np.linspace(0.0, route.duration, n)
    design = np.tile(team.reference_design(), (n, 1))
    zero = np.zeros_like(design)
    motion = team_motion(team, FormationSample(t, design, zero, zero), route.sample(t))
    return (np.linalg.norm(motion.velocities[..., :2], axis=-1).T,
            np.linalg.norm(motion.accelerations[..., :2], axis=-1).T)


def test_sharp_corner_keeps_the_leader_within_limits_only_with_the_profile():
    team = Team()
    limits = SpeedLimits.for_team(team)
    v0, a0 = _reference_motion(team, _route(None))
    # without: agent 1 far beyond both limits at the corners
    assert v0[0].max() > 1.5 * team.v_max and a0[0].max() > 2.0 * team.a_max
    route = _route(limits)
    v, a = _reference_motion(team, route)
    assert v.max() <= limits.fraction * team.v_max + 1e-9
    assert a.max() <= limits.fraction * team.a_max + 1e-9
    # the two ways of computing the attached points' motion agree
    t = np.linspace(0.0, route.duration, 12001)
    va, aa = attached_motion(route.sample(t), np.asarray(team.reference_positions()))
    np.testing.assert_allclose(va, v, atol=1e-9)
    np.testing.assert_allclose(aa, a, atol=1e-9)
    # slowed only where needed: cruise speed reached on the legs, corners slower
    st = route.sample(t)
    speed = np.linalg.norm(st.velocity, axis=1)
    assert speed.max() == pytest.approx(0.5, abs=1e-9)
    assert speed[np.abs(st.heading_rate) > 0.0].min() < 0.2
    assert route.duration > _route(None).duration


def test_limits_come_from_the_team():
    """A team with a longer lead and tighter limits gets a slower corner."""
    base = _route(SpeedLimits.for_team(Team()))
    slow_team = Team(l1_0=1.6, v_max=0.8, a_max=1.5)
    limits = SpeedLimits.for_team(slow_team)
    assert limits.offsets[0] == (1.6, 0.0)
    slow = _route(limits)
    assert slow.duration > base.duration
    v, a = _reference_motion(slow_team, slow)
    assert v.max() <= limits.fraction * 0.8 + 1e-9 and a.max() <= limits.fraction * 1.5 + 1e-9


@pytest.mark.parametrize("ramp_s", [2.0, 0.0])
def test_profiled_derivatives_match_finite_differences(ramp_s):
    route = _route(SpeedLimits.for_team(Team()), ramp_s=ramp_s)
    h = 1e-4
    t = np.linspace(0.05, route.duration - 0.05, 3001)
    mid, lo, hi = route.sample(t), route.sample(t - h), route.sample(t + h)

    def fd(name):
        return (getattr(hi, name) - getattr(lo, name)) / (2.0 * h)

    np.testing.assert_allclose(fd("position"), mid.velocity, atol=1e-5)
    np.testing.assert_allclose(fd("velocity"), mid.acceleration, atol=2e-4)
    np.testing.assert_allclose(fd("heading"), mid.heading_rate, atol=1e-5)
    np.testing.assert_allclose(fd("heading_rate"), mid.heading_accel, atol=2e-4)
    # the heading rate is the speed times the curvature: w = |v| kappa
    speed = np.linalg.norm(mid.velocity, axis=1)
    lat = mid.acceleration[:, 1] * np.cos(mid.heading) - mid.acceleration[:, 0] * np.sin(
        mid.heading)
    np.testing.assert_allclose(lat, speed * mid.heading_rate, atol=1e-9)
    # the dog arrives at the last waypoint and stands there, at rest
    end = route.sample(np.array([route.duration, route.duration + 5.0]))
    np.testing.assert_allclose(end.position, np.tile(_SHARP[-1], (2, 1)), atol=1e-6)
    assert np.all(np.abs(end.velocity) < 1e-9)
    # it pickles (worker processes) and walks the same after
    again = pickle.loads(pickle.dumps(route)).sample(t)
    np.testing.assert_array_equal(again.acceleration, mid.acceleration)


def test_the_ramps_are_kept_and_straight_routes_keep_their_timing():
    limits = SpeedLimits.for_team(Team())
    route = _route(limits)
    st = route.sample(np.array([0.0, 1e-3]))
    assert np.linalg.norm(st.velocity[0]) == 0.0 and np.linalg.norm(st.acceleration[0]) < 1e-6
    # no corner to slow for: exactly the plain law (that of the paper's straight route)
    plain = WaypointRoute(np.array([[0.0, 0.0], [10.5, 0.0]]), speed=0.3)
    profiled = WaypointRoute(np.array([[0.0, 0.0], [10.5, 0.0]]), speed=0.3,
                             speed_limits=limits)
    line = StraightRoute(length=10.5)
    assert profiled.duration == plain.duration == line.duration
    t = np.linspace(-1.0, plain.duration + 1.0, 501)
    for name in ("position", "velocity", "acceleration"):
        np.testing.assert_array_equal(getattr(profiled.sample(t), name),
                                      getattr(line.sample(t), name))


def test_bad_speed_limits_are_refused():
    with pytest.raises(ConfigError, match="fraction"):
        SpeedLimits(((1.25, 0.0),), 1.0, 2.0, fraction=1.5)
    with pytest.raises(ConfigError, match="speed_limits"):
        WaypointRoute(_SHARP, speed_limits={"v_max": 1.0})


def _map_scene(tmp_path, profile: bool) -> str:
    """Campaign case maps-001: a start/goal pair on the TurtleBot3 sandbox whose planned route
    turns tightly (before the profile the NLP refused it: q1 at 6.8 m/s^2)."""
    text = (f"name: sandbox-corner\n"
            f"bounds: {{min: [-4.0, -3.5, 0.0], max: [4.0, 3.5, 3.0]}}\n"
            f"obstacles:\n"
            f"  - {{type: occupancy_grid, file: {SCENES_DIR / 'maps' / 'tb3_sandbox.yaml'},"
            f" height: 1.0, unknown: occupied}}\n"
            f"quadruped:\n"
            f"  start: [-2.1366, 0.0941]\n"
            f"  goal: [0.7927, 1.7704]\n"
            f"  speed: 0.3\n"
            f"  speed_profile: {'true' if profile else 'false'}\n")
    path = tmp_path / f"scene-{profile}.yaml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def test_map_route_that_was_refused_now_plans_and_flies(tmp_path):
    import planner
    from planner.pipeline import load

    team = Team()
    off = load(_map_scene(tmp_path, False)).route
    _, a_off = _reference_motion(team, off.route)
    assert a_off[0].max() > 2.0 * team.a_max  # agent 1 swung round at the corner
    source = _map_scene(tmp_path, True)
    route = load(source).route
    v, a = _reference_motion(team, route.route)
    assert v.max() < team.v_max and a.max() < team.a_max
    out = tmp_path / "plan"
    planner.run(source, out, plots=False)
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["status"] == "ok" and report["tracker"] == "px4"
    assert report["verification"]["checked"]["trajectories"] == ["desired", "tracked"]
    assert report["verification"]["max_accel_mps2"] <= team.a_max


def test_a_turn_no_team_can_follow_is_refused_not_timed_over_years():
    """A corner that doubles back on short legs, rounded at a radius its arcs overlap at (a
    campaign route candidate, warehouse-003 at seed 37 with its drawn team), asked the
    profile for a 1e9-fold slowdown and a 790 GiB array of samples; it is now an
    InfeasibleError naming the place, before any sampling."""
    from planner.errors import InfeasibleError

    team = Team(r_drone=0.254, clearance=0.145, r_dog=0.313, l0=1.477, l1_0=1.678,
                theta2_0=2.176, theta3_0=4.401, lambda_min=0.375, z_d=1.702, v_max=1.074,
                a_max=1.785)
    wp = np.array([[4.962, 8.44], [2.818, 8.822], [4.6, 8.5], [7.5, 8.6], [7.662, 10.121],
                   [8.736, 12.016]])
    with pytest.raises(InfeasibleError, match=r"the route's turn at \(\d+\.\d\d, \d+\.\d\d\) "
                                              r"is too sharp for this team"):
        WaypointRoute(wp, speed=0.3, corner_radius=0.7804651162790697, corner_shape="smooth",
                      corner_tolerance=np.inf, speed_limits=SpeedLimits.for_team(team))
