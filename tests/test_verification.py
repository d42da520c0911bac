"""Dense verification: what it catches, where it says it happened, and the report."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from environments.registry import make
from environments.routes import DogState, StraightRoute
from environments.scene import Bounds, Box, Scene
from planner.errors import ConfigError
from planner.model.formation import (
    AgentMotion,
    FormationSample,
    Team,
    affine_jacobian,
    enclosure_margin,
    jacobian_from_positions,
    pairwise_separations,
    strain_eigenvalues,
)
from planner.model.schedule import paper_hardware_schedule
from planner.model.smoothing import DesiredTrajectory, desired_trajectory
from planner.simulate.closed_loop import track
from planner.verification.checks import Report, Violation, verify, verify_desired


def _paper(team: Team | None = None):
    sc = make("paper-mixed-v0")
    team = team or sc.team
    return sc, team, desired_trajectory(team, sc.baseline, sc.route)


def _synthetic(t, positions, dog_xy=None, heading=None) -> DesiredTrajectory:
    """A desired trajectory made of given drone positions (velocities by differences)."""
    t = np.asarray(t, float)
    P = np.asarray(positions, float)
    T = t.size
    dog_xy = np.zeros((T, 2)) if dog_xy is None else np.asarray(dog_xy, float)
    heading = np.zeros(T) if heading is None else np.asarray(heading, float)
    V = np.gradient(P, t, axis=0) if T > 2 else np.zeros_like(P)
    z = np.zeros((T, 5))
    dog = DogState(t=t, position=dog_xy, velocity=np.zeros((T, 2)),
                   acceleration=np.zeros((T, 2)), heading=heading, heading_rate=np.zeros(T),
                   heading_accel=np.zeros(T))
    return DesiredTrajectory(t=t, dog=dog, formation=FormationSample(t, z, z, z),
                             motion=AgentMotion(t, P, V, np.zeros_like(P)))


def _rigid(team: Team, t, dog_x):
    """Rigid reference triangle around a dog at (dog_x(t), 0), heading 0; shape (T, 3, 3)."""
    s0 = team.reference_positions()
    P = np.zeros((len(t), 3, 3))
    P[..., 0] = dog_x[:, None] + s0[None, :, 0]
    P[..., 1] = s0[None, :, 1]
    P[..., 2] = team.z_d
    return P


# ----------------------------------------------------------------------------------------------
# a clean run
# ----------------------------------------------------------------------------------------------
def test_paper_run_is_ok_and_the_figures_are_the_minima_of_the_samples():
    sc, team, des = _paper()
    tr = track(des, team, "px4")
    rep = verify(team, sc.scene, des, tr)
    assert isinstance(rep, Report) and rep.ok and rep.violations == ()
    # recompute every figure from the positions alone (samples; swept minima are <= samples)
    lam = min(strain_eigenvalues(jacobian_from_positions(team, p, d, h))[1].min()
              for p, d, h in ((des.positions, des.dog.position, des.dog.heading),
                              (tr.positions, tr.dog_position, tr.dog_heading)))
    assert rep.min_lambda2 == pytest.approx(lam, abs=1e-12)
    enc = min(enclosure_margin(des.positions, des.dog.position).min(),
              enclosure_margin(tr.positions, tr.dog_position).min())
    assert rep.min_enclosure_margin_m == pytest.approx(enc, abs=1e-12)
    sep = min(pairwise_separations(des.positions)[0].min(),
              pairwise_separations(tr.positions)[0].min())
    assert sep - 1e-3 <= rep.min_separation_m <= sep + 1e-12
    err = np.linalg.norm(tr.positions - des.positions, axis=-1).max()
    assert rep.max_tracking_error_m == pytest.approx(err, abs=1e-12)
    if sc.scene is not None and not sc.scene.world.is_empty:
        at_samples = min(sc.scene.world.distance(p.reshape(-1, 3), team.r_drone).distance.min()
                         for p in (des.positions, tr.positions))
        # the report's distances and these are computed apart and round apart (4e-12 m seen)
        assert at_samples - 1e-3 <= rep.min_clearance_m <= at_samples + 1e-9
    assert verify(team, None, des, tr).min_clearance_m is None     # free space
    d = rep.to_dict()
    for key in ("min_clearance_m", "min_separation_m", "min_lambda2", "min_enclosure_margin_m",
                "max_tracking_error_m", "violations", "where"):
        assert key in d
    assert d["where"]["lambda2"]["trajectory"] in ("desired", "tracked")
    json.dumps(d, allow_nan=False)


def test_verify_desired_is_verify_without_tracked():
    sc, team, des = _paper()
    a, b = verify_desired(team, sc.scene, des), verify(team, sc.scene, des)
    assert a.to_dict() == b.to_dict()
    assert a.max_tracking_error_m is None and a.checked["trajectories"] == ["desired"]


# ----------------------------------------------------------------------------------------------
# what it catches
# ----------------------------------------------------------------------------------------------
def test_catches_a_drone_grazing_an_obstacle_between_two_samples():
    team = Team(v_max=6.0)
    dt, speed = 0.02, 5.0                      # 10 cm between samples
    t = np.arange(0.0, 1.0 + 1e-9, dt)
    P = _rigid(team, t, speed * t)
    k = 25
    x_mid = 0.5 * (P[k, 1, 0] + P[k + 1, 1, 0])  # q2 passes the plate's edge half-way
    edge_y = P[k, 1, 1] + 0.3495                 # 0.0995 m gap: 5 mm less than required
    plate = Box(center=(x_mid, edge_y + 1.0, 1.5), size=(0.002, 2.0, 3.0))
    scene = Scene(name="plate", obstacles=(plate,))
    des = _synthetic(t, P, dog_xy=np.column_stack([speed * t, np.zeros(t.size)]))
    # a check at the samples alone would pass: every sample keeps the clearance
    at_samples = scene.world.distance(P[:, 1], team.r_drone).distance
    assert at_samples.min() > team.clearance
    rep = verify(team, scene, des)
    assert not rep.ok
    assert {v.kind for v in rep.violations} == {"clearance"}
    (v,) = rep.violations
    assert v.agents == ("q2",) and v.trajectory == "desired"
    assert v.value == pytest.approx(0.3495 - team.r_drone, abs=1e-3)
    assert v.t_start <= t[k] and v.t_end >= t[k + 1]
    assert rep.min_clearance_m == pytest.approx(v.value)
    assert rep.where["clearance"].agents == ("q2",)
    assert rep.where["clearance"].obstacle == 0


def test_catches_two_drones_closer_than_d_sep():
    team = Team(d_sep=1.2)
    sc, _, des = _paper(team)
    rep = verify(team, sc.scene, des)
    assert {v.kind for v in rep.violations} == {"separation"}
    (v,) = rep.violations                       # consecutive samples merged into one interval
    assert v.agents == ("q2", "q3")
    # the hold shape (0.5, 0.7) at 120 and 240 degrees: analytic distance of agents 2 and 3
    a2, a3 = 2 * math.pi / 3, 4 * math.pi / 3
    gap = math.hypot(0.5 * math.cos(a2) - 0.7 * math.cos(a3),
                     0.5 * math.sin(a2) - 0.7 * math.sin(a3))
    assert rep.min_separation_m == pytest.approx(gap, abs=1e-9)
    assert v.t_start < 15.0 and v.t_end > 25.0 and 15.0 <= v.t <= 25.0
    assert "separation" in v.message and str(v) == v.message


def test_catches_drones_crossing_between_samples():
    team = Team()
    t = np.array([0.0, 0.02, 0.04])
    P = np.zeros((3, 3, 3))
    P[:, :, 2] = 1.5
    P[:, 0, :2] = [5.0, 0.0]
    P[:, 1, :2] = [[0.0, -0.7], [0.0, 0.7], [0.0, 2.1]]   # q2 moves up through the origin
    P[:, 2, :2] = [[-0.7, 0.0], [0.7, 0.0], [2.1, 0.0]]   # q3 moves right through it
    rep = verify(team, None, _synthetic(t, P))
    assert pairwise_separations(P)[0][:, 2].min() > 0.9   # never close at a sample
    sep = rep.violations_of("separation")
    assert sep and sep[0].agents == ("q2", "q3")
    assert rep.min_separation_m == pytest.approx(0.0, abs=1e-12)
    assert rep.where["separation"].t == pytest.approx(0.01)


def test_catches_the_dog_leaving_the_hull():
    team = Team()
    route = StraightRoute(speed=0.1, length=2.0)
    des = desired_trajectory(team, paper_hardware_schedule(team, t_end=20.0), route)
    shifted = des.dog.position.copy()
    window = (des.t >= 10.0) & (des.t <= 12.0)
    shifted[window, 0] -= 0.5                  # the dog steps back towards edge 2-3
    bad = replace(des, dog=replace(des.dog, position=shifted))
    rep = verify(team, None, bad)
    enc = rep.violations_of("enclosure")
    assert len(enc) == 1
    (v,) = enc
    # the inradius of the rigid triangle is l0 cos(60 deg) = 0.625; 0.5 closer: 0.125
    assert v.value == pytest.approx(0.625 - 0.5, abs=1e-9)
    assert v.t_start == pytest.approx(10.0) and v.t_end == pytest.approx(12.0)
    assert rep.min_enclosure_margin_m == pytest.approx(0.125, abs=1e-9)
    assert v.position[:2] == pytest.approx(tuple(shifted[window][0]), abs=0.3)


def test_catches_a_geofence_breach():
    sc, team, des = _paper()
    low_ceiling = Bounds(lower=(-5.0, -5.0, 0.0), upper=(50.0, 5.0, 1.4))
    rep = verify(team, sc.scene, des, bounds=low_ceiling)
    geo = rep.violations_of("geofence")
    # every drone flies 0.1 m above the ceiling for the whole mission: one interval each
    assert [v.agents for v in geo] == [("q1",), ("q2",), ("q3",)]
    assert all(v.t_start == 0.0 and v.t_end == pytest.approx(des.t[-1]) for v in geo)
    assert rep.min_geofence_margin_m == pytest.approx(-0.1, abs=1e-12)
    same = verify(team, sc.scene, des, bounds=((-5.0, -5.0, 0.0), (50.0, 5.0, 1.4)))
    assert same.to_dict() == rep.to_dict()


def test_catches_a_plan_faster_than_the_drones():
    team = Team(v_max=0.3)
    sc, _, des = _paper(team)
    rep = verify(team, sc.scene, des)
    speed = np.hypot(des.motion.velocities[..., 0], des.motion.velocities[..., 1])
    assert rep.max_speed_mps == pytest.approx(speed.max(), abs=1e-12)
    assert rep.violations_of("speed") and not rep.ok


def test_interior_agents_are_checked_with_the_affine_jacobian():
    team = Team(interior=((0.1, 0.0),), d_sep=0.5)
    sc, _, des = _paper(team)
    rep = verify(team, sc.scene, des)
    v = des.formation.values
    direct = strain_eigenvalues(affine_jacobian(team, v[:, 0], v[:, 1], v[:, 2], v[:, 3]))[1]
    assert rep.min_lambda2_affine == pytest.approx(direct.min(), abs=1e-9)
    assert rep.where["lambda2_affine"].agents == ("q1", "q2", "q3")


def test_tracking_tolerance_turns_error_into_violations():
    sc, team, des = _paper()
    tr = track(des, team, "px4")
    rep = verify(team, sc.scene, des, tr, tracking_tolerance_m=0.02)
    trk = rep.violations_of("tracking", trajectory="tracked")
    assert trk and all(v.value > 0.02 for v in trk)
    assert max(v.value for v in trk) == pytest.approx(rep.max_tracking_error_m)


def test_obstacles_far_away_give_the_clearance_without_violations():
    sc, team, des = _paper()
    wall = Box(center=(5.0, 4.0, 1.5), size=(20.0, 0.2, 3.0))   # 4 m to the left of the route
    rep = verify(team, Scene(name="wall", obstacles=(wall,)), des)
    assert rep.ok
    ymax = des.positions[..., 1].max()
    assert rep.min_clearance_m == pytest.approx(3.9 - ymax - team.r_drone, abs=1e-6)


# ----------------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------------
def test_coarse_samples_are_resampled_or_rejected():
    sc, team, des = _paper()
    coarse = desired_trajectory(team, sc.baseline, sc.route, dt=0.05)
    rep = verify(team, sc.scene, coarse)
    assert rep.checked["max_spacing_s"] <= 0.02 + 1e-12
    with pytest.raises(ConfigError, match=r"desired.t: samples are up to 0.050 s apart"):
        verify(team, sc.scene, replace(coarse, plan=None))
    tr = track(coarse, team, "px4")
    with pytest.raises(ConfigError, match="tracked.t: tracked samples must be at most 0.02"):
        verify(team, sc.scene, des, tr)


@pytest.mark.parametrize(("kw", "match"), [
    ({"bounds": "room"}, "verify.bounds: expected a Bounds"),
    ({"bounds": ((0, 0, 0), (1, 1))}, r"verify.bounds: need lower \(3,\) < upper \(3,\)"),
    ({"tolerance": -1.0}, "verify.tolerance: must be >= 0"),
])
def test_bad_arguments_are_rejected(kw, match):
    sc, team, des = _paper()
    with pytest.raises(ConfigError, match=match):
        verify(team, sc.scene, des, **kw)


def test_non_finite_positions_are_not_called_safe():
    sc, team, des = _paper()
    P = des.positions.copy()
    P[100, 1, 0] = np.nan
    bad = replace(des, motion=replace(des.motion, positions=P))
    with pytest.raises(ConfigError, match=r"desired.positions: non-finite positions at t = 2.00"):
        verify(team, sc.scene, bad)


def test_positions_must_match_the_team():
    sc, _, des = _paper()
    bigger = Team(interior=((0.1, 0.0),))
    with pytest.raises(ConfigError, match=r"desired.positions: expected positions of shape"):
        verify(bigger, sc.scene, des)


def test_violation_to_dict_is_json():
    v = Violation("clearance", "desired", 1.0, ("q1",), (0.0, 1.0, 1.5), -0.01, 0.1, "m",
                  0.5, 1.5)
    assert json.loads(json.dumps(v.to_dict()))["agents"] == ["q1"]


# ----------------------------------------------------------------------------------------------
# the report against the files a user gets
# ----------------------------------------------------------------------------------------------
def _read_tidy(path):
    """A tidy trajectory CSV -> times (T,), drone positions (T, N, 3), dog xy (T, 2), yaw (T,)."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    agents = sorted({r["agent"] for r in rows if r["agent"] != "dog"}, key=lambda a: int(a[1:]))
    by = {}
    for r in rows:
        by.setdefault(r["agent"], []).append([float(r[k]) for k in ("t", "x", "y", "z", "yaw")])
    dog = np.array(by["dog"])
    P = np.stack([np.array(by[a])[:, 1:4] for a in agents], 1)
    return dog[:, 0], P, dog[:, 1:3], dog[:, 4]


@pytest.mark.parametrize("tracker", ["px4", "mpc"])
def test_report_figures_match_those_from_the_csv_files(tmp_path, tracker):
    from planner import pipeline

    out = tmp_path / "run"
    pipeline.run("paper-mixed-v0", out, tracker=tracker, plots=False)
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok" and report["violations"] == []
    sc = make("paper-mixed-v0")
    team = sc.team
    t_d, P_d, dog_d, yaw_d = _read_tidy(out / "trajectory.csv")
    t_t, P_t, dog_t, yaw_t = _read_tidy(out / "tracked.csv")
    assert np.max(np.diff(t_t)) <= 0.02 + 1e-6
    lam = min(strain_eigenvalues(jacobian_from_positions(team, P, d, h))[1].min()
              for P, d, h in ((P_d, dog_d, yaw_d), (P_t, dog_t, yaw_t)))
    enc = min(enclosure_margin(P_d, dog_d).min(), enclosure_margin(P_t, dog_t).min())
    sep = min(pairwise_separations(P_d)[0].min(), pairwise_separations(P_t)[0].min())
    # the files carry 6 decimals; the report's separation is swept between samples (<= samples)
    assert report["min_lambda2"] == pytest.approx(lam, abs=1e-5)
    assert report["min_enclosure_margin_m"] == pytest.approx(enc, abs=1e-5)
    assert sep - 1e-3 <= report["min_separation_m"] <= sep + 1e-5
    np.testing.assert_allclose(t_d, t_t, atol=1e-6)
    err = np.linalg.norm(P_t - P_d, axis=-1).max()
    assert report["max_tracking_error_m"] == pytest.approx(err, abs=1e-5)
    if sc.scene is not None and not sc.scene.world.is_empty:
        at_samples = min(sc.scene.world.distance(P.reshape(-1, 3), team.r_drone).distance.min()
                         for P in (P_d, P_t))
        assert at_samples - 1e-3 <= report["min_clearance_m"] <= at_samples + 1e-5


def test_warns_about_desired_velocity_steps_but_does_not_fail():
    # the dog walks off at full speed at t = 1 s: the desired velocity jumps there
    team = Team()
    t = np.arange(0.0, 3.0 + 1e-9, 0.02)
    x = 0.3 * np.maximum(t - 1.0, 0.0)
    step = _synthetic(t, _rigid(team, t, x), dog_xy=np.column_stack([x, np.zeros(t.size)]))
    rep = verify(team, None, step)
    assert rep.ok and len(rep.warnings) == 1
    assert "jumps at t = 0.98 s" in rep.warnings[0] and "7.50 m/s^2" in rep.warnings[0]
    assert rep.to_dict()["warnings"] == list(rep.warnings)
    smooth = _synthetic(t, _rigid(team, t, 0.1 * t**2), dog_xy=np.column_stack(
        [0.1 * t**2, np.zeros(t.size)]))
    assert verify(team, None, smooth).warnings == ()


def test_fast_clearance_profile_agrees_with_sweeping_every_segment():
    from environments.generators import narrow_gap
    from planner.model.schedule import paper_mixed_schedule
    from planner.verification.checks import _clearance_profile

    sc = narrow_gap(width=1.8)
    team = sc.team
    des = desired_trajectory(team, paper_mixed_schedule(team, t_end=sc.route.duration),
                             sc.route)
    window = (des.t >= 14.0) & (des.t <= 24.0)          # through the gap
    P = des.positions[window]
    world = sc.scene.world
    limit = team.clearance
    fast, _, _ = _clearance_profile(world, P, team.r_drone, limit, 0.02)
    brute = np.stack([world.path_clearance(P[:, i], team.r_drone) for i in range(3)], -1)
    assert brute.min() < limit                           # the window holds violations
    assert fast.min() == pytest.approx(brute.min(), abs=1e-12)
    np.testing.assert_array_equal(fast < limit, brute < limit)
    relevant = brute <= max(limit, brute.min())
    np.testing.assert_allclose(fast[relevant], brute[relevant], atol=1e-12)
    assert np.all(fast <= brute + 1e-12)                 # elsewhere a lower bound


@pytest.mark.parametrize("width", [1.8, 3.0])
def test_clearance_profile_without_the_exact_minimum_keeps_every_violation_exact(width):
    """``exact_minimum=False`` against sweeping every segment: exact wherever a segment is
    below the limit (the same violations), a lower bound at or above the limit elsewhere,
    and fewer FCL queries than the exact minimum needs where the team keeps clear."""
    from environments.generators import narrow_gap
    from planner.model.schedule import paper_mixed_schedule
    from planner.verification.checks import _clearance_profile

    sc = narrow_gap(width=width)
    team = sc.team
    des = desired_trajectory(team, paper_mixed_schedule(team, t_end=sc.route.duration),
                             sc.route)
    P = des.positions[(des.t >= 14.0) & (des.t <= 24.0)]          # through the gap
    world, limit = sc.scene.world, team.clearance
    brute = np.stack([world.path_clearance(P[:, i], team.r_drone) for i in range(3)], -1)

    class Counting:
        def __init__(self) -> None:
            self.points = 0

        def distance(self, pts, radius):
            self.points += len(pts)
            return world.distance(pts, radius)

        def swept_distance(self, a, b, radius):
            self.points += len(a)
            return world.swept_distance(a, b, radius)

    exact_w, loose_w = Counting(), Counting()
    exact, _, _ = _clearance_profile(exact_w, P, team.r_drone, limit, 0.02)
    loose, _, _ = _clearance_profile(loose_w, P, team.r_drone, limit, 0.02,
                                     exact_minimum=False)
    np.testing.assert_array_equal(loose < limit, brute < limit)
    below = brute < limit
    np.testing.assert_allclose(loose[below], brute[below], atol=1e-12)
    assert np.all(loose <= brute + 1e-12)                        # a lower bound everywhere
    assert np.all(loose[~below] >= limit - 1e-12)                # and at or above the limit
    if width == 1.8:
        assert below.any()                                       # violations to find
    else:
        assert not below.any() and brute.min() > limit + 0.1     # keeps clear
        assert loose_w.points < 0.5 * exact_w.points
        assert exact.min() == pytest.approx(brute.min(), abs=1e-12)


def test_verify_without_the_exact_minimum_gives_the_same_verdict_and_violations():
    from environments.generators import narrow_gap
    from planner.model.schedule import paper_mixed_schedule

    for width in (1.8, 3.0):
        sc = narrow_gap(width=width)
        des = desired_trajectory(sc.team, paper_mixed_schedule(sc.team, t_end=sc.route.duration),
                                 sc.route)
        tr = track(des, sc.team, "px4")
        a = verify(sc.team, sc.scene, des, tr)
        b = verify(sc.team, sc.scene, des, tr, exact_minimum=False)
        assert a.ok == b.ok and a.ok == (width == 3.0)
        assert [v.message for v in a.violations] == [v.message for v in b.violations]
        assert b.min_clearance_m <= a.min_clearance_m + 1e-12
        if a.min_clearance_m < sc.team.clearance:
            assert b.min_clearance_m == pytest.approx(a.min_clearance_m, abs=1e-12)
        assert a.checked["exact_min_clearance"] and not b.checked["exact_min_clearance"]
        assert (a.min_separation_m, a.min_lambda2) == (b.min_separation_m, b.min_lambda2)


def test_verify_with_the_desired_motion_left_out_checks_the_tracked_flight_alone():
    """check_desired=False (the tracker tube's check): the tracked flight's violations and
    figures exactly, none of the desired motion's."""
    from environments.generators import narrow_gap
    from planner.model.schedule import paper_mixed_schedule

    sc = narrow_gap(width=1.8)
    des = desired_trajectory(sc.team, paper_mixed_schedule(sc.team, t_end=sc.route.duration),
                             sc.route)
    tr = track(des, sc.team, "px4")
    both = verify(sc.team, sc.scene, des, tr)
    alone = verify(sc.team, sc.scene, des, tr, check_desired=False)
    tracked = [v.message for v in both.violations if v.trajectory == "tracked"]
    assert tracked and len(tracked) < len(both.violations)       # both fail at this width
    assert [v.message for v in alone.violations] == tracked
    assert not alone.ok and alone.checked["trajectories"] == ["tracked"]
    assert alone.max_speed_mps is None and alone.max_accel_mps2 is None
    assert alone.max_tracking_error_m == pytest.approx(both.max_tracking_error_m, abs=1e-12)
    sep = pairwise_separations(tr.positions)[0].min()
    assert sep - 1e-3 <= alone.min_separation_m <= sep + 1e-12
    lam = strain_eigenvalues(jacobian_from_positions(sc.team, tr.positions, tr.dog_position,
                                                     tr.dog_heading))[1].min()
    assert alone.min_lambda2 == pytest.approx(lam, abs=1e-12)
    json.dumps(alone.to_dict(), allow_nan=False)
    with pytest.raises(ConfigError, match=r"verify.check_desired.*no tracked"):
        verify(sc.team, sc.scene, des, check_desired=False)


class _WithoutOutlines:
    """A collision world seen without its planar bounds (the coarse pass's path)."""

    def __init__(self, world):
        self._world = world

    def distance(self, *a):
        return self._world.distance(*a)

    def swept_distance(self, *a):
        return self._world.swept_distance(*a)


@pytest.mark.parametrize(("scenario", "kw"), [("narrow-gap-v0", {"width": 1.8}),
                                              ("narrow-gap-v0", {"width": 3.0}),
                                              ("corridor-turn-v0", {"width": 1.9}),
                                              ("pillar-forest-v0", {"channel": 1.6}),
                                              ("depot-v0", {})])
def test_clearance_profile_from_the_outlines_agrees_with_the_coarse_pass(scenario, kw):
    """The outlines' bounds and the coarse pass's bounds prune differently; both give the
    same violations and (exact mode) the same smallest clearance, on the paper schedule's
    flight through a gap (violations; and wide, its smallest clearance far past the limit,
    where the outlines are searched again), a corridor's bend, a pillar forest and a map's
    occupancy-grid boxes."""
    from planner.model.schedule import paper_mixed_schedule
    from planner.verification.checks import _clearance_profile

    sc = make(scenario, **kw)
    team = sc.team
    des = desired_trajectory(team, paper_mixed_schedule(team, t_end=sc.route.duration),
                             sc.route)
    P, world, limit = des.positions, sc.scene.world, team.clearance
    for exact_minimum in (True, False):
        a, _, _ = _clearance_profile(world, P, team.r_drone, limit, 0.02, exact_minimum)
        b, _, _ = _clearance_profile(_WithoutOutlines(world), P, team.r_drone, limit, 0.02,
                                     exact_minimum)
        np.testing.assert_array_equal(a < limit, b < limit)
        low = (a < limit) | (b < limit)
        np.testing.assert_allclose(a[low], b[low], atol=1e-12)
        if exact_minimum:
            assert a.min() == pytest.approx(b.min(), abs=1e-12)
            if kw.get("width") == 3.0:
                assert a.min() > limit + 0.1               # the search past the first one
        else:
            assert min(a.min(), b.min()) >= limit or a.min() == pytest.approx(b.min(),
                                                                             abs=1e-12)
