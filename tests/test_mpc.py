"""The receding-horizon controller: settings, the deviated dog, prediction and closed loops.

Closed loops use a 6 m route (20 s, 100 control steps) through a gap at x = 3 m to stay fast.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Iterator
from types import SimpleNamespace

import numpy as np
import pytest

import planner.optimise.mpc as mpc_module
from environments.generators import narrow_gap
from environments.routes import StraightRoute
from planner.errors import ConfigError
from planner.model.formation import FormationSample, Team, enclosure_margin, team_motion
from planner.optimise.constraint_index import ConstraintIndex
from planner.optimise.limits import narrowest_passable_width, widest_fitting_design
from planner.optimise.mpc import (
    DeviatedRoute,
    ExecutedPlan,
    MPCController,
    MPCSettings,
    MPCStep,
    _Evaluator,
    _PredictedRoute,
    _RealTimeIteration,
    _Segment,
    closed_loop_trials,
    simulate,
)
from planner.optimise.nlp import drone_xy
from planner.optimise.problem import PlanningProblem
from planner.planners import builtin_registry
from planner.simulate.dog import WaveDeviation

ROUTE_M = 6.0


def gap_problem(width: float, **options) -> PlanningProblem:
    """The mission as the ``mpc`` planner builds it (its problem defaults, then ``options``);
    the dog starts at full speed (``ramp_s=0``), so positions along the route are analytic."""
    settings = builtin_registry().settings("mpc", options)
    sc = narrow_gap(width=width, route_length=ROUTE_M)
    return settings.problem_for(dataclasses.replace(
        sc, route=dataclasses.replace(sc.route, ramp_s=0.0)))


@pytest.fixture(scope="module")
def wide_gap() -> tuple[PlanningProblem, MPCController]:
    # at least 0.3 m wider than the team's limit, and wide enough for the dog 0.3 m off centre
    width = 2.0
    assert width >= narrowest_passable_width(Team()).width_m + 0.3
    assert width >= narrowest_passable_width(Team(), 0.3).width_m
    pb = gap_problem(width)
    # no deadline: what the tests check must not depend on how loaded the machine is
    return pb, MPCController(pb, MPCSettings(max_solve_s=math.inf))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"horizon_s": 0.5}, "mpc.horizon_s: must be in \\[1, 20\\] s"),
    ({"horizon_s": -1.0}, "mpc.horizon_s: must be a positive number"),
    ({"period_s": 4.0}, "at most half the horizon"),
    ({"max_iter": 1.5}, "mpc.max_iter: expected a positive integer"),
    ({"accept_tol": 0.0}, "mpc.accept_tol: must be a positive number"),
    ({"scheme": "fast"}, "mpc.scheme: unknown scheme 'fast', expected rti or nlp"),
    ({"rti_violation_tol": -1e-3}, "mpc.rti_violation_tol: must be a positive number"),
    ({"rti_iterations": 0}, "mpc.rti_iterations: expected a positive integer"),
    ({"tube_passes": -1}, "mpc.tube_passes: expected an integer >= 0"),
    ({"guide": "yes"}, "mpc.guide: expected true or false, got 'yes'"),
    ({"rescue": 1}, "mpc.rescue: expected true or false, got 1"),
    ({"guide_blend_m": 0.0}, "mpc.guide_blend_m: must be a positive number"),
    ({"lateral_model": "spline"},
     "mpc.lateral_model: unknown model 'spline', expected linear or harmonic"),
    ({"lateral_period_s": 0.0}, "mpc.lateral_period_s: must be a positive number"),
    ({"speed_margin_window_s": -1.0},
     "mpc.speed_margin_window_s: expected a finite number >= 0, got -1.0"),
    ({"speed_margin_window_s": math.inf}, "mpc.speed_margin_window_s: expected a finite"),
    ({"speed_margin_window_s": True}, "mpc.speed_margin_window_s: expected a finite"),
    ({"stray_margin_m": -0.01}, "mpc.stray_margin_m: expected a finite number >= 0"),
    ({"stray_lambda_margin": math.nan}, "mpc.stray_lambda_margin: expected a finite number"),
])
def test_settings_reject_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        MPCSettings(**kwargs)


def test_controller_rejects_a_horizon_of_fewer_than_two_knot_intervals() -> None:
    with pytest.raises(ConfigError, match=r"problem.knot_spacing: need at least 2 intervals in "
                                          r"the MPC's horizon, got knot_spacing 3.0 s"):
        MPCController(gap_problem(2.0, knot_spacing=3.0), MPCSettings(horizon_s=5.0))


def test_controller_rejects_a_pinned_end_shape() -> None:
    """Each horizon pins only its first knot: a mission's pinned end shape would be ignored."""
    problem = dataclasses.replace(gap_problem(2.0), final=np.array([1.2, 1.2, 2.0, 4.3, 1.0]))
    with pytest.raises(ConfigError, match=r"problem.final: the MPC does not pin the end shape"):
        MPCController(problem, MPCSettings())


def test_the_horizon_nlp_is_built_from_the_problem_it_is_given() -> None:
    """No setting overrides the mission: its knot spacing, subsamples and clearance margin
    are the horizon NLP's (the mpc planner's defaults 0.5 s, 2, 0.02 m when none are given)."""
    default = MPCController(gap_problem(2.0), MPCSettings())
    assert default.horizon.knot_spacing == 0.5 and default.horizon.subsamples == 2
    assert default.horizon.limits.clearance_margin == 0.02
    assert default.tr.n_knots == 11  # 5 s / 0.5 s + 1
    mine = MPCController(gap_problem(2.0, **{"problem.knot_spacing": 1.0, "subsamples": 3,
                                            "limits.clearance_margin": 0.03}), MPCSettings())
    assert mine.tr.n_knots == 6 and mine.tr.subsamples == 3
    assert mine.tr.n_points == 16  # (6 - 1) * 3 + 1
    team = mine.mission.team
    wk = mine._work(0.0, mine.predict(0.0, mine.mission.route.sample(np.array([0.0]))))
    np.testing.assert_allclose(wk.required, team.min_obstacle_distance + 0.03)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"lateral_m": 1.5}, "deviation.lateral_m: must be at most 1 m"),
    ({"speed_factor": 2.0}, "deviation.speed_factor: must be in \\[0.5, 1.5\\]"),
    ({"period_s": 0.0}, "deviation.period_s: must be > 0"),
])
def test_deviation_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        WaveDeviation(**kwargs)


def test_trials_reject_bad_run_count(wide_gap) -> None:
    pb, _ = wide_gap
    with pytest.raises(ConfigError, match="trials.n_runs: expected a positive integer"):
        closed_loop_trials(pb, 0)


def test_deviated_route_is_the_nominal_shifted_sideways_and_rescaled_in_time() -> None:
    nominal = StraightRoute(start=(1.0, 2.0), heading=math.pi / 2, speed=0.3, length=6.0,
                            ramp_s=0.0)
    dev = WaveDeviation(lateral_m=0.2, speed_factor=1.2, period_s=10.0, phase=0.3,
                        ramp_s=1.0).walk(nominal)
    assert dev.duration == pytest.approx(20.0 / 1.2)
    t = np.array([2.0, 5.0, 9.0])
    s = dev.sample(t)
    sigma = 1.2 * t
    e = 0.2 * np.sin(2 * np.pi * sigma / 10.0 + 0.3)
    # heading +y: the left normal is -x
    np.testing.assert_allclose(s.position[:, 0], 1.0 - e, atol=1e-12)
    np.testing.assert_allclose(s.position[:, 1], 2.0 + 0.3 * sigma, atol=1e-12)
    de = 0.2 * np.cos(2 * np.pi * sigma / 10.0 + 0.3) * 2 * np.pi / 10.0 * 1.2
    np.testing.assert_allclose(s.velocity[:, 0], -de, atol=1e-12)
    np.testing.assert_allclose(s.velocity[:, 1], 0.36, atol=1e-9)
    dde = -0.2 * np.sin(2 * np.pi * sigma / 10.0 + 0.3) * (2 * np.pi / 10.0 * 1.2) ** 2
    np.testing.assert_allclose(s.acceleration[:, 0], -dde, atol=1e-12)
    # no deviation: the nominal route exactly, including its start without a speed ramp
    same = WaveDeviation().walk(nominal).sample(np.array([0.0, 3.0]))
    ref = nominal.sample(np.array([0.0, 3.0]))
    np.testing.assert_allclose(same.position, ref.position, atol=1e-12)
    np.testing.assert_allclose(same.velocity, ref.velocity, atol=1e-12)
    np.testing.assert_allclose(same.acceleration, 0.0, atol=1e-12)


def test_random_deviation_is_seeded_and_bounded() -> None:
    a = DeviatedRoute.random(StraightRoute(), 7)
    b = DeviatedRoute.random(StraightRoute(), 7)
    assert a.deviation == b.deviation == WaveDeviation.random(7)
    t = np.linspace(0.0, a.duration, 101)
    np.testing.assert_array_equal(a.sample(t).position, b.sample(t).position)
    devs = [WaveDeviation.random(s) for s in range(50)]
    assert max(abs(d.lateral_m) for d in devs) <= 0.3
    assert all(0.7 <= d.speed_factor <= 1.3 for d in devs)
    assert len({d.lateral_m for d in devs}) == 50


def test_prediction_follows_the_route_with_the_measured_offset_and_speed(wide_gap) -> None:
    pb, ctl = wide_gap
    ctl.reset()
    tau = ctl.horizon.t_points
    # on the route at t = 4 s: the prediction is the route itself
    meas = pb.route.sample(np.array([4.0]))
    p = ctl.predict(4.0, meas)
    ref = pb.route.sample(4.0 + tau)
    np.testing.assert_allclose(p.position, ref.position, atol=0.03)  # projection grid 5 cm
    np.testing.assert_allclose(p.velocity, ref.velocity, atol=1e-9)
    # 0.2 m to the left, walking 20 % fast, not drifting: shifted and stretched
    dev = WaveDeviation(lateral_m=0.2, speed_factor=1.2, phase=math.pi / 2, period_s=1e6,
                        ramp_s=1e-3).walk(pb.route)
    meas = dev.sample(np.array([5.0]))
    p = ctl.predict(5.0, meas)
    np.testing.assert_allclose(p.position[:, 1], 0.2, atol=1e-3)
    np.testing.assert_allclose(p.position[:, 0], np.minimum(0.36 * (5.0 + tau), ROUTE_M),
                               atol=0.03)
    np.testing.assert_allclose(p.velocity[0], [0.36, 0.0], atol=1e-3)


def test_the_harmonic_prediction_follows_a_dog_weaving_at_its_period(wide_gap, monkeypatch
                                                                     ) -> None:
    """A dog weaving as one sinusoid of 6 s, 0.25 m either side of a straight route: the
    harmonic model of that period predicts its offset over the whole 5 s horizon from the
    offset and rate measured now (to the wave's own ramp-in, long past), the linear one
    overshoots the swing by more than 0.1 m."""
    pb, ctl = wide_gap
    dev = WaveDeviation(lateral_m=0.25, speed_factor=1.0, phase=0.3, period_s=6.0,
                        ramp_s=1e-3).walk(pb.route)
    tau = ctl._tau_points
    errors = {}
    for model in ("harmonic", "linear"):
        monkeypatch.setattr(ctl, "settings", dataclasses.replace(
            ctl.settings, lateral_model=model, lateral_period_s=6.0))
        ctl.reset()
        for t in (3.0, 4.0, 5.0):  # the projection settles near the route as in a loop
            p = ctl.predict(t, dev.sample(np.array([t])))
        truth = dev.sample(5.0 + tau)
        errors[model] = float(np.max(np.abs(p.position[:, 1] - truth.position[:, 1])))
        if model == "harmonic":
            np.testing.assert_allclose(p.velocity[:, 1], truth.velocity[:, 1], atol=2e-3)
    assert errors["harmonic"] < 2e-3 and errors["linear"] > 0.1, errors


def test_one_prediction_serves_the_points_and_the_passage_guess(wide_gap) -> None:
    """A step predicts the dog once (on the passage guess's grid) and reads the horizon's
    constraint points off it: every sample equals a fresh prediction at the same times, on
    the grid and off it."""
    pb, ctl = wide_gap
    ctl.reset()
    dev = WaveDeviation(lateral_m=0.2, speed_factor=1.2, period_s=8.0).walk(pb.route)
    meas = dev.sample(np.array([5.0]))
    # the projection on the route searches near the previous one (the loop's last step): a
    # first prediction settles it, as the steps before t = 5 s would have
    ctl.predict(5.0, meas)
    pred = _PredictedRoute(ctl, 5.0, meas, ctl.settings.horizon_s)
    grid = np.arange(0.0, ctl.settings.horizon_s + 1e-9, 0.05)
    for tau in (ctl._tau_points, grid, np.array([0.013, 1.37, 4.99])):
        got, fresh = pred.sample(tau), ctl.predict(5.0, meas, tau)
        for name in ("t", "position", "velocity", "acceleration", "heading", "heading_rate",
                     "heading_accel"):
            np.testing.assert_allclose(getattr(got, name), getattr(fresh, name), atol=1e-9,
                                       err_msg=name)
    # the dog strays: the prediction is not the nominal route, so the rows really were read
    assert np.max(np.abs(pred.sample(ctl._tau_points).position[:, 1])) > 0.05


def test_the_passage_guess_takes_the_shape_of_the_passage_the_prediction_comes_near() -> None:
    """The sides of the mission passage the predicted route comes near (timed where the
    prediction passes it) choose the horizon's guess, as in the NLP's first guess: in a gap
    0.2 m off the dog's line, where the shape that fits between the sides does not clear the
    wall's faces, the narrowest shape for that offset, not the centred one. A passage beyond
    the horizon is not near."""
    settings = builtin_registry().settings("mpc", {})
    sc = narrow_gap(width=1.9, offset=0.2, route_length=ROUTE_M)
    pb = settings.problem_for(dataclasses.replace(
        sc, route=dataclasses.replace(sc.route, ramp_s=0.0)))
    ctl = MPCController(pb, MPCSettings(max_solve_s=math.inf))
    (gap,) = [p for p in ctl._passages if abs(p.x - 0.5 * ROUTE_M) < 0.3]
    far = pb.route.sample(np.array([0.0]))
    ctl.predict(0.0, far)
    assert _PredictedRoute(ctl, 0.0, far, ctl.settings.horizon_s).passages_near([gap]) == []
    t = gap.t - 2.0
    meas = pb.route.sample(np.array([t]))
    ctl.predict(t, meas)
    pred = _PredictedRoute(ctl, t, meas, ctl.settings.horizon_s)
    (near,) = pred.passages_near(ctl._passages)
    assert near.t == pytest.approx(2.0, abs=0.05)
    assert (near.left_m, near.right_m) == (gap.left_m, gap.right_m)
    values = ctl._passage_guess(pred, pb.team.reference_design())[0]
    k = int(np.argmin(np.abs(ctl._tau_knots - near.t)))
    offset = 0.5 * (gap.right_m - gap.left_m)
    assert offset == pytest.approx(0.2, abs=0.01)
    fit = widest_fitting_design(pb.team, gap.left_m, gap.right_m, fixed_theta=False)
    assert np.max(np.abs(values[k, :4] - fit)) > 0.1
    shape = np.asarray(narrowest_passable_width(pb.team, offset).design)[:4]
    np.testing.assert_allclose(values[k, :4], shape, atol=1e-9)
    centred = np.asarray(narrowest_passable_width(pb.team, 0.0).design)[:4]
    assert abs(shape[1] - shape[0]) > 0.2 and np.max(np.abs(shape - centred)) > 0.2


def test_buffered_casadi_calls_equal_plain_calls() -> None:
    """:class:`_Evaluator` returns what the plain CasADi function does, every output dense
    (a structural zero included) and a fresh array that a later call does not overwrite."""
    import casadi as ca

    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    g = ca.vertcat(x[0] * p[0], ca.SX(1, 1), ca.sin(x[1]) + p[1] * x[2] ** 2)
    jac = ca.jacobian(g, x)
    outs = [g, ca.vertcat(*jac.nonzeros()), ca.sumsqr(x) * p[1]]
    ev = _Evaluator("t", [x, p], outs)
    plain = ca.Function("plain", [x, p], [ca.densify(o) for o in outs])
    rng = np.random.default_rng(0)
    first = None
    for _ in range(3):
        xv, pv = rng.normal(size=3), rng.normal(size=2)
        got = ev(xv, pv)
        want = [np.asarray(v).ravel() for v in plain(xv, pv)]
        assert [a.shape for a in got] == [(3,), (jac.nnz(),), (1,)]
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-14)
        if first is None:
            first, kept = got, [a.copy() for a in got]
    for a, b in zip(first, kept, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_segment_is_the_quintic_through_its_knot_data() -> None:
    """A flown segment is the C2 quintic through the knots' values, rates and
    accelerations, as :meth:`SmoothedPlan.from_knots` builds it from the same data."""
    from planner.model.smoothing import SmoothedPlan

    rng = np.random.default_rng(1)
    tk = np.array([2.0, 2.5, 3.0, 3.5])
    v, r, a = (rng.normal(size=(4, 5)) for _ in range(3))
    seg = _Segment(tk, v, r, a)
    ref = SmoothedPlan.from_knots(tk, v, rates=r, accels=a)
    t = np.linspace(1.5, 4.0, 57)
    got, want = seg.sample(t), ref.sample(t)
    for name in ("values", "rates", "accels"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), atol=1e-12)
    np.testing.assert_allclose(seg.sample(tk).rates, r, atol=1e-12)
    assert (seg.t0, seg.tf) == (2.0, 3.5)


@pytest.mark.parametrize(("verdicts", "settings", "cost", "calls", "why"), [
    (["", "constraints"], {}, 1e-3, 1, ""),                     # passes at once: flown
    (["constraints", "model", ""], {}, 1e-3, 3, ""),            # iterated until one passes
    (["constraints"] * 9, {}, 1e-3, 4, "constraints"),          # rti_iterations = 4 default
    (["constraints"] * 9, {"rti_iterations": 1}, 1e-3, 1, "constraints"),
    (["constraints", "solver", ""], {}, 1e-3, 2, "solver"),     # a failed QP ends the step
    # the clock decides nothing: another iteration though the budget is spent already
    (["model", ""], {"max_solve_s": 1e-9}, 0.5, 2, ""),
    (["model", "model", ""], {"max_solve_s": 0.2}, 0.1, 3, ""),
])
def test_real_time_iterations_repeat_while_the_step_fails_its_check(
        wide_gap, verdicts, settings, cost, calls, why) -> None:
    _, ctl = wide_gap
    seen = []

    class Scripted:
        def step(self, wk, x, warm, st):
            seen.append(x)
            return SimpleNamespace(x=np.full(3, float(len(seen))), time_s=cost), \
                verdicts[len(seen) - 1]

    saved = ctl._rti_solver, ctl.settings
    ctl._rti_solver = Scripted()
    ctl.settings = dataclasses.replace(ctl.settings, **settings)
    try:
        attempts: list = []
        res, got = ctl._rti(None, np.zeros(3), None, attempts)
    finally:
        ctl._rti_solver, ctl.settings = saved
    assert (len(seen), got, len(attempts)) == (calls, why, calls)
    # each iteration starts from the previous one's result
    assert [float(x[0]) for x in seen[1:]] == list(range(1, calls))
    assert float(res.x[0]) == calls


def test_a_step_flown_though_it_breaks_a_constraint_must_keep_the_limits_densely(
        wide_gap) -> None:
    """An RTI step that breaks a constraint at the horizon's points is flown only if it keeps
    the drones' speed and acceleration within the team's limits between them too: at the
    1.78 m gap 0.2 m off centre such steps flew 2.8-3.0 m/s^2 against 2.0."""
    pb, ctl = wide_gap
    ctl.reset()
    team, tr = pb.team, ctl.tr
    meas = pb.route.sample(np.array([2.0]))
    pred = _PredictedRoute(ctl, 2.0, meas, ctl.settings.horizon_s)
    K = tr.n_knots
    rest = np.tile(team.reference_design(), (K, 1))
    held = tr.pack(rest, np.zeros((K, 5)), np.zeros((K, 5)), ctl.h)
    assert ctl._within_limits(held, 2.0, pred)
    # the same shape, its arms accelerating at 5 m/s^2 at one knot in the middle
    accels = np.zeros((K, 5))
    accels[K // 2, 0] = 5.0
    jolt = tr.pack(rest, np.zeros((K, 5)), accels, ctl.h)
    tau = np.arange(0.0, ctl.settings.horizon_s + 1e-9, 0.02)
    values, rates, acc = tr.unpack(jolt, team.z_d)
    a = team_motion(team, _Segment(2.0 + ctl._tau_knots, values, rates, acc).sample(2.0 + tau),
                    pred.sample(tau)).accelerations
    assert np.max(np.hypot(a[..., 0], a[..., 1])) > team.a_max
    assert not ctl._within_limits(jolt, 2.0, pred)


def test_a_failed_step_is_solved_again_only_where_flying_on_nears_an_obstacle(wide_gap
                                                                             ) -> None:
    """The rescue (``mpc.rescue``) is tried only where the plan a failed step would fly on
    misses the field's clearance requirement under the new prediction. The reference shape
    held through the 2.0 m gap misses it by more than 0.2 m (with its clearance it needs
    about 2.6 m); the team's narrowest shape held there clears it."""
    pb, ctl = wide_gap
    ctl.reset()
    team, K, t = pb.team, ctl.tr.n_knots, 8.0     # the dog reaches the wall 2 s later
    pred = _PredictedRoute(ctl, t, pb.route.sample(np.array([t])), ctl.settings.horizon_s)
    wk = ctl._work(t, pred.sample(ctl._tau_points))

    def held(design: np.ndarray) -> _Segment:
        return _Segment(t + ctl._tau_knots, np.tile(design, (K, 1)), np.zeros((K, 5)),
                        np.zeros((K, 5)))

    narrowest = np.r_[narrowest_passable_width(team).design, team.z_d]
    saved = ctl.settings
    try:
        ctl._current = held(narrowest)
        assert wk.shortfall_of(ctl._current.sample(t + ctl._tau_points).values) == 0.0
        assert not ctl._needs_rescue(wk, t)
        ctl._current = held(team.reference_design())
        assert wk.shortfall_of(ctl._current.sample(t + ctl._tau_points).values) > 0.2
        assert ctl._needs_rescue(wk, t)
        # once per run of failed steps: not again after a failed try, until a step is flown
        failed = MPCStep(t=t - 0.4, solve_time_s=0.05, iterations=20, status="",
                         accepted=False, rejected_because="constraints", rescue="failed")
        later = dataclasses.replace(failed, t=t - 0.2, rescue="")
        ctl.steps = [failed, later]
        assert not ctl._needs_rescue(wk, t)
        ctl.steps = [failed, dataclasses.replace(later, accepted=True, rejected_because="")]
        assert ctl._needs_rescue(wk, t)
        ctl.steps = []
        for off in ({"rescue": False}, {"scheme": "nlp"}):
            ctl.settings = dataclasses.replace(saved, **off)
            assert not ctl._needs_rescue(wk, t)
    finally:
        ctl.settings = saved
        ctl.reset()


def test_the_horizons_first_point_asks_only_what_the_present_gives(wide_gap) -> None:
    """The first point is the flown present (its knot pinned): its demand is the clearance
    the present has, capped at the requirement, so a formation already short there leaves
    the field check, IPOPT's rows and "fly the one that misses less" to the points a plan
    can change. The planner's own workspace for the same horizon still demands it there."""
    pb, ctl = wide_gap
    ctl.reset()
    team, P = pb.team, ctl.tr.n_points
    t = 11.0                                      # the team in the gap
    for s in np.arange(0.0, t + 1e-9, 1.0):       # the dog's progress, found step by step
        pred = _PredictedRoute(ctl, s, pb.route.sample(np.array([s])), ctl.settings.horizon_s)
    dog = pred.sample(ctl._tau_points)
    assert dog.position[0, 0] == pytest.approx(0.3 * t)
    wk = ctl._work(t, dog)
    plain = ctl._planner.work(ctl.horizon, ctl.tr, ctl.model, dog=dog)
    # the reference shape at the present (too wide for the gap), the narrowest one after it
    values = np.tile(np.r_[narrowest_passable_width(team).design, team.z_d], (P, 1))
    values[0] = team.reference_design()
    short = plain.shortfall_of(values)
    assert short > 0.1
    assert wk.shortfall_of(values) == 0.0
    d, _ = wk.model.evaluate(drone_xy(team, values, wk.dog))
    req, full = wk.drone_required(d), plain.drone_required(d)
    np.testing.assert_array_equal(req[0], np.minimum(full[0], d[0]))
    np.testing.assert_array_equal(req[1:], full[1:])
    # every point but the first still asks the full requirement: the wide shape held on
    values[:] = team.reference_design()
    assert wk.shortfall_of(values) > 0.1


@pytest.mark.parametrize(("solved", "within", "want"), [
    ("", True, "flown"), ("model", True, "failed"), ("", False, "failed")])
def test_a_rescue_is_flown_only_if_it_passes_its_check_and_the_limits(
        wide_gap, monkeypatch, solved, within, want) -> None:
    """IPOPT's solve replaces the failed real-time step only if it passes the field's check
    and keeps the team's limits densely; else the step goes on as it was."""
    _, ctl = wide_gap
    rti = SimpleNamespace(x=np.zeros(3))
    ipopt = SimpleNamespace(x=np.ones(3))
    ipopt.success = solved == ""
    starts = []

    def scripted(wk, x0, attempts, name, iterations, until_feasible):
        starts.append((x0, iterations, until_feasible))
        return ipopt

    monkeypatch.setattr(ctl._planner, "scp", scripted)
    monkeypatch.setattr(ctl, "_within_limits", lambda x, t, predicted: within)
    x0 = np.full(3, 0.5)
    res, why, rescue = ctl._rescue(None, x0, rti, "constraints", [], 8.0, None)
    # one linearisation, from the shifted previous solution, to a first feasible solution
    assert rescue == want and starts[0][0] is x0 and starts[0][1:] == (1, True)
    assert (res, why) == ((ipopt, "") if want == "flown" else (rti, "constraints"))


def test_a_step_defers_garbage_collection_and_restores_the_callers_setting(wide_gap) -> None:
    """The step runs with the collector off (a full collection would make it late) and
    leaves it as the caller had it; the real-time iteration and the rescue's IPOPT are built
    with the controller, not in the first warm step or the first rescue."""
    import gc

    pb, ctl = wide_gap
    assert isinstance(ctl._rti_solver, _RealTimeIteration)
    assert ctl.tr._start_solver is not None
    ctl.reset()
    seen, after = [], []
    inner = ctl._step

    def spy(*args):
        seen.append(gc.isenabled())
        return inner(*args)

    ctl._step = spy
    try:
        for k, enabled in enumerate((True, False, True)):
            (gc.enable if enabled else gc.disable)()
            ctl.step(0.2 * k, pb.route.sample(np.array([0.2 * k])))
            after.append(gc.isenabled())
    finally:
        gc.enable()
        del ctl._step
    assert seen == [False, False, False]
    assert after == [True, False, True]
    assert len(ctl.steps) == 3


def test_executed_plan_flies_each_segment_from_its_start() -> None:
    tk = np.array([0.0, 1.0, 2.0])
    a = _Segment(tk, np.tile([1.0, 1.0, 2.0, 4.0, 1.5], (3, 1)), np.zeros((3, 5)),
                 np.zeros((3, 5)))
    b = _Segment(tk + 0.5, np.tile([0.8, 0.9, 2.0, 4.0, 1.5], (3, 1)), np.zeros((3, 5)),
                 np.zeros((3, 5)))
    ex = ExecutedPlan()
    ex.append(0.0, a)
    ex.append(0.5, b)
    s = ex.sample(np.array([0.2, 0.5, 1.7]))
    np.testing.assert_allclose(s.values[:, 0], [1.0, 0.8, 0.8])
    assert ex.t0 == 0.0 and ex.tf == 2.5


def test_closed_loop_on_the_planned_route_holds_every_constraint(wide_gap) -> None:
    pb, ctl = wide_gap
    res = simulate(pb, controller=ctl)
    loop = res.closed_loop
    assert res.success and res.status == "ok", loop.report.violations[:1]
    assert loop.solve_times_s.size == int(round(pb.route.duration / ctl.settings.period_s)) + 1
    assert loop.fallbacks <= loop.solve_times_s.size // 10
    assert res.stats["steps"] == loop.solve_times_s.size and res.planner == "mpc"
    # the formation really was re-planned around the gap: it narrowed there
    t = np.arange(0.0, pb.route.duration, 0.02)
    f = res.plan.sample(t)
    assert f.values[:, 0].min() < 1.1
    dog = pb.route.sample(t)
    P = team_motion(pb.team, f, dog).positions
    assert enclosure_margin(P, dog.position).min() >= pb.team.r_dog - 1e-6


def test_seeded_deviating_dog_runs_hold_every_constraint(wide_gap) -> None:
    pb, _ = wide_gap
    summary = closed_loop_trials(pb, 2, seed=11, settings=MPCSettings(max_solve_s=math.inf))
    assert summary.n_runs == 2 and summary.seeds.tolist() == [11, 12]
    assert summary.n_ok == 2, summary.first_violation
    assert np.all(np.abs(summary.deviations[:, 0]) <= 0.3)
    assert summary.solve_times_s.size > 100


def test_real_time_iterations_descend_towards_the_nlp_solution(wide_gap) -> None:
    """Cross-check with IPOPT on one horizon problem (free space, so the obstacle model does
    not move): each real-time iteration stays feasible and lowers the cost, never below
    IPOPT's optimum of the same NLP. (They do not reach it in a dozen steps: the Hessian is
    regularised to be convex, which shortens the steps; see benchmarks/README.md.)"""
    from planner.optimise.nlp import ClearanceModel, initial_guess

    pb, ctl = wide_gap
    ctl.reset()
    dog = ctl.predict(2.0, pb.route.sample(np.array([2.0])))
    wk = ctl._planner.work(ctl.horizon, ctl.tr, ClearanceModel(None), dog=dog)
    v0 = np.asarray(pb.initial, float)
    wk.fix_knot(0, v0, np.r_[0.05, -0.05, 0.0, 0.0, 0.0], np.zeros(5))
    x0 = ctl.tr.pack(*initial_guess(ctl.horizon, None, None), ctl.h)
    x0[:wk.knot_bounds(0).size] = wk.knot_bounds(0)
    ref = ctl.tr.run(x0, wk.params(x0), wk.lbx, wk.ubx)
    assert ref.solved, ref.status
    # an accurate QP for the cross-check; the loop's own (1e-3) is held to rti_violation_tol
    fast, _ = _RealTimeIteration(ctl.tr).step(wk, x0, None, ctl.settings)
    assert fast.max_violation <= ctl.settings.rti_violation_tol
    rti = _RealTimeIteration(ctl.tr, eps=1e-7, max_iter=20000)
    x, warm, costs = x0, None, []
    for _ in range(6):
        res, why = rti.step(wk, x, warm, ctl.settings)
        assert why == "" and res.max_violation <= 1e-6, (why, res.max_violation)
        # the pinned first knot is exactly the state the step starts from
        np.testing.assert_array_equal(res.x[:wk.knot_bounds(0).size], wk.knot_bounds(0))
        costs.append(res.f)
        x, warm = res.x, res
    assert np.all(np.diff(costs) < 0.0), costs
    assert min(costs) >= ref.f - 1e-6


def test_reference_is_continuous_across_every_replan_and_fallback(wide_gap) -> None:
    """Each step starts its plan from the flown plan's value, rate and acceleration at that
    instant, and a fallback keeps flying the same plan: at every switch the design variables
    and the drones' positions, velocities and accelerations agree on both sides."""
    pb, _ = wide_gap
    route = WaveDeviation(lateral_m=0.25, speed_factor=1.2, period_s=8.0).walk(pb.route)
    for scheme in ("nlp", "rti"):
        ctl = MPCController(pb, MPCSettings(max_solve_s=math.inf, scheme=scheme))
        _check_continuity(pb, route, simulate(pb, route, controller=ctl))


def _check_continuity(pb: PlanningProblem, route, res) -> None:
    ex = res.plan
    starts = ex._starts
    assert len(starts) == res.stats["steps"] > 50
    # real switches: the plan changed at most steps (a fallback appends the same plan)
    assert sum(a is not b for a, b in zip(ex._segments[:-1], ex._segments[1:],
                                                   strict=True)) > 10
    dog = route.sample(np.asarray(starts[1:]))
    before = [ex._segments[k - 1].sample(np.array([starts[k]])) for k in range(1, len(starts))]
    after = [ex._segments[k].sample(np.array([starts[k]])) for k in range(1, len(starts))]
    for part in ("values", "rates", "accels"):
        a = np.concatenate([getattr(s, part) for s in before])
        b = np.concatenate([getattr(s, part) for s in after])
        np.testing.assert_allclose(b, a, atol=1e-9, err_msg=part)
    from planner.model.formation import FormationSample

    def motion(samples):
        f = FormationSample(t=np.asarray(starts[1:]),
                            values=np.concatenate([s.values for s in samples]),
                            rates=np.concatenate([s.rates for s in samples]),
                            accels=np.concatenate([s.accels for s in samples]))
        return team_motion(pb.team, f, dog)

    m0, m1 = motion(before), motion(after)
    for part in ("positions", "velocities", "accelerations"):
        np.testing.assert_allclose(getattr(m1, part), getattr(m0, part), atol=1e-8,
                                   err_msg=part)


def test_the_loop_closes_on_the_dog_the_tracker_walks() -> None:
    """``walk_dog`` is the walk ``track`` flies the drones around (same seeded numbers), and a
    plan made around that walk (the MPC's) is not deviated a second time by the tracker."""
    from planner.model.schedule import paper_hardware_schedule
    from planner.model.smoothing import desired_trajectory
    from planner.pipeline import disturbances_for
    from planner.simulate.closed_loop import track, walk_dog

    sc = narrow_gap(width=2.3, route_length=ROUTE_M)
    dist = disturbances_for("dog")
    plan = paper_hardware_schedule(sc.team, t_end=ROUTE_M / 0.3)
    walked = walk_dog(sc.route, dist, seed=3)
    assert walk_dog(sc.route, disturbances_for("none"), seed=3) is None
    nominal = desired_trajectory(sc.team, plan, sc.route, t_end=ROUTE_M / 0.3)
    flown = track(nominal, sc.team, "px4", dist, seed=3)
    t = flown.t
    np.testing.assert_allclose(flown.dog_position, walked.sample(t).position, atol=1e-12)
    assert np.max(np.abs(flown.dog_position[:, 1])) > 0.02      # it did stray
    around = desired_trajectory(sc.team, plan, walked, t_end=ROUTE_M / 0.3)
    again = track(around, sc.team, "px4", dist, seed=3)
    np.testing.assert_allclose(again.dog_position, flown.dog_position, atol=1e-12)
    np.testing.assert_allclose(again.reference_positions, flown.reference_positions,
                               atol=1e-9)
    np.testing.assert_allclose(again.reference_positions, around.motion.positions, atol=1e-9)


def test_worst_violation_is_the_one_missing_its_limit_by_most() -> None:
    from planner.optimise.mpc import worst_violation
    from planner.verification.checks import Violation

    route = StraightRoute(length=6.0)
    small = Violation("clearance", "desired", 4.0, ("q2",), (1.2, 0.5, 1.5), 0.09, 0.10, "",
                      3.9, 4.1)
    big = Violation("speed", "desired", 10.0, ("q1",), (3.0, 0.0, 1.5), 1.3, 1.0, "", 9.0,
                    11.0)
    report = dataclasses.make_dataclass("R", ["violations"])((small, big))
    w = worst_violation(report, route)
    assert w["name"] == "speed_q1" and w["upper"] and w["unit"] == "m/s"
    assert w["violation"] == pytest.approx(0.3) and w["t"] == 10.0
    dog = route.sample(np.array([10.0])).position[0]
    assert (w["x"], w["y"]) == (pytest.approx(dog[0]), pytest.approx(dog[1]))
    assert worst_violation(report.__class__(()), route) is None


def test_the_mpc_planner_flies_against_the_dog_it_is_given() -> None:
    """``PlannerSettings.dog`` is the dog the loop measures: the result's loop and the
    pipeline's desired trajectory are around it, and the flown formation is verified there."""
    from planner import pipeline
    from planner.optimise.mpc import plan_scenario

    sc = narrow_gap(width=2.3, route_length=ROUTE_M)
    walked = WaveDeviation(lateral_m=0.2, speed_factor=1.1, period_s=8.0).walk(sc.route)
    settings = dataclasses.replace(builtin_registry().settings("mpc"), dog=walked)
    res = plan_scenario(sc, settings, progress=lambda _: None)
    assert res.closed_loop.route is walked
    assert res.success == res.closed_loop.report.ok and res.stats["scheme"] == "rti"
    assert (res.worst_constraint is None) == res.success
    desired = pipeline.desired_trajectory(sc, res)
    t = desired.t[desired.t <= walked.duration]
    np.testing.assert_allclose(desired.dog.position[:t.size], walked.sample(t).position)


def test_the_mpc_planner_refuses_a_gap_below_the_limit_as_the_nlp_does() -> None:
    """Below the team's narrowest passable width no loop runs: the MPC refuses with the NLP's
    located reason (the gap's place and width, the team's need), not with the first constraint
    a loop would break there."""
    from planner.optimise.mpc import plan_scenario

    limit = narrowest_passable_width(Team()).width_m
    sc = narrow_gap(width=round(limit - 0.06, 2), route_length=ROUTE_M)
    registry = builtin_registry()
    res = plan_scenario(sc, registry.settings("mpc"), progress=lambda _: None)
    assert not res.success and res.status == "infeasible" and res.plan is None
    assert res.closed_loop is None and res.iterations == 0 and res.stats["refused"]
    assert "1.40 m wide" in res.reason and f"needs at least {limit:.2f} m" in res.reason
    nlp = registry.plan("nlp", sc)
    assert nlp.status == "infeasible" and nlp.reason == res.reason


def test_the_rehearsal_keeps_the_loop_whose_tracked_flight_falls_short_least() -> None:
    """Near the limit (1.52 m against 1.458 m) the loop compresses late and PX4 flies it
    centimetres behind; the rehearsal tightens its tube where the predicted tracked flight
    fell short and keeps, of the loops whose desired formation verified, the one whose
    predicted flight misses its limits by least, with the tube it was flown with. Here the
    first pass's loop flies 32 fallback steps against 2 and predicts lambda2 0.27 against 0.34
    (the tube's hard demands leave the real-time QP no solution near the gap): the first loop
    is kept and the tube is put back empty."""
    from planner.optimise import tube
    from planner.optimise.mpc import _tracked_shortfall, rehearse

    pb = gap_problem(1.52)
    # no deadline, so the real-time iterations per step do not depend on the machine's load
    bare = MPCController(pb, MPCSettings(max_solve_s=math.inf, tube_passes=0))
    first = rehearse(pb, bare)
    assert first.success and "tracker_tube" not in first.stats and not bare.tube.active
    before = tube.check_tracked(pb, first.plan)
    assert not before.ok                                  # the tracked flight falls short

    ctl = MPCController(pb, MPCSettings(max_solve_s=math.inf, tube_passes=3))
    res = rehearse(pb, ctl)
    stats = res.stats["tracker_tube"]
    assert res.success and stats["passes"] >= 1 and stats["loops"] >= stats["passes"] + 1
    after = tube.check_tracked(pb, res.plan)
    assert stats["predicted_min_lambda2"] == pytest.approx(after.report.min_lambda2, abs=1e-9)
    assert _tracked_shortfall(after) <= _tracked_shortfall(before) + 1e-12
    # the tube is the kept loop's: empty when the first loop is kept
    assert ctl.tube.active == (stats["kept_pass"] > 0)
    if ctl.tube.active:  # the tube acts around the gap only
        early = ctl.tube.t <= 2.0
        assert not np.any(ctl.tube.shape_margin[early]) and np.all(np.isinf(ctl.tube.accel[early]))
    # the result's solve time counts every loop the rehearsal ran
    assert res.solve_time_s > first.solve_time_s


def test_the_guide_starts_a_warm_step_where_the_dog_keeps_to_its_route() -> None:
    """The guide, sampled at the route times the predicted dog reaches (its rates scaled by the
    dog's pace), is the warm start with weight 1 on the route, falls linearly with the
    predicted dog's distance from it and is left out beyond ``guide_blend_m``."""
    from planner.model.schedule import paper_hardware_schedule

    pb = gap_problem(2.0)
    guide = paper_hardware_schedule(pb.team, t_end=ROUTE_M / 0.3)
    ctl = MPCController(pb, MPCSettings(max_solve_s=math.inf, guide_blend_m=0.1), guide=guide)
    t = 8.0
    on = pb.route.sample(np.array([t]))
    weight, (values, rates, accels) = ctl._guide_start(_PredictedRoute(ctl, t, on, 5.0))
    assert weight == pytest.approx(1.0, abs=1e-9)
    s = guide.sample(t + ctl._tau_knots)
    np.testing.assert_allclose(values, s.values, atol=1e-9)
    np.testing.assert_allclose(rates, s.rates, atol=1e-9)
    # 4 cm beside the route (the dog walking straight on: no sideways rate), 1.2x its pace
    beside = dataclasses.replace(on, position=on.position + np.array([[0.0, 0.04]]),
                                 velocity=1.2 * on.velocity)
    pred = _PredictedRoute(ctl, t, beside, 5.0)
    weight, (values, rates, accels) = ctl._guide_start(pred)
    assert weight == pytest.approx(0.6, abs=1e-6)
    s = guide.sample(pred.route_time(ctl._tau_knots))
    np.testing.assert_allclose(pred.route_time(ctl._tau_knots), t + 1.2 * ctl._tau_knots,
                               atol=0.05)
    np.testing.assert_allclose(values, s.values, atol=1e-9)
    np.testing.assert_allclose(rates, 1.2 * s.rates, atol=1e-9)
    np.testing.assert_allclose(accels, 1.44 * s.accels, atol=1e-9)
    far = dataclasses.replace(on, position=on.position + np.array([[0.0, 0.15]]))
    assert ctl._guide_start(_PredictedRoute(ctl, t, far, 5.0)) == (0.0, None)
    assert MPCController(pb, MPCSettings())._guide_start(
        _PredictedRoute(ctl, t, on, 5.0)) == (0.0, None)


def test_a_step_past_the_limits_between_its_points_is_not_flown(wide_gap) -> None:
    """A warm step whose horizon leaves the team's speed or acceleration limits between the
    constraint points (the dense check, here made to fail) is a fallback (``limits``): the
    previous plan flies on, and the stats count it as unsafe."""
    pb, ctl = wide_gap
    ctl.reset()
    ctl.step(0.0, pb.route.sample(np.array([0.0])))
    before = ctl.current
    ctl._within_limits = lambda *args, **kwargs: False
    try:
        rec = ctl.step(0.2, pb.route.sample(np.array([0.2])))
    finally:
        del ctl._within_limits
    assert not rec.accepted and rec.rejected_because == "limits"
    assert ctl.current is before
    rec = ctl.step(0.4, pb.route.sample(np.array([0.4])))
    assert rec.accepted and ctl.current is not before


def test_hermite_sampling_matrices_sample_the_smoothed_plan() -> None:
    """The matrices of the dense check give the values, rates and accelerations that
    :class:`SmoothedPlan` gives for the same knots (uneven knots, random data) to 1e-10."""
    from planner.model.smoothing import SmoothedPlan
    from planner.optimise.mpc import hermite_sampling_matrices

    rng = np.random.default_rng(3)
    t_knots = np.cumsum(np.r_[0.0, rng.uniform(0.2, 0.8, 9)])
    values, rates, accels = (rng.normal(size=(10, 5)) for _ in range(3))
    t = np.linspace(t_knots[0], t_knots[-1], 173)
    want = SmoothedPlan(t_knots, values, rates, accels).sample(t)
    got = [m @ np.vstack([values, rates, accels]) for m in hermite_sampling_matrices(t_knots, t)]
    for g, w in zip(got, (want.values, want.rates, want.accels), strict=True):
        np.testing.assert_allclose(g, w, rtol=0.0, atol=1e-10 * max(1.0, np.abs(w).max()))


class _SwingingGuide:
    """A guide whose theta2 swings by 0.3 rad at 4 rad/s (angular accelerations of 4.8 rad/s^2,
    drone accelerations of about 6 m/s^2 at the team's reach): a start the team cannot fly."""

    def __init__(self, team: Team) -> None:
        self.ref = np.asarray(team.reference_design(), float)

    def sample(self, t: np.ndarray) -> FormationSample:
        t = np.atleast_1d(np.asarray(t, float))
        values = np.tile(self.ref, (t.size, 1))
        rates, accels = np.zeros_like(values), np.zeros_like(values)
        values[:, 2] += 0.3 * np.sin(4.0 * t)
        rates[:, 2] = 1.2 * np.cos(4.0 * t)
        accels[:, 2] = -4.8 * np.sin(4.0 * t)
        return FormationSample(t=t, values=values, rates=rates, accels=accels)


def test_a_guided_step_past_the_teams_limits_is_solved_again_without_the_guide() -> None:
    """A warm step solved from a guide's start that leaves the team's speed and acceleration
    limits (densely, with 10 % to spare) is solved again from the shifted previous solution
    (``MPCStep.guide == "refused"``), so the loop's flown formation keeps them; the steps
    from the guide are counted in the stats."""
    pb = gap_problem(2.0)
    ctl = MPCController(pb, MPCSettings(max_solve_s=math.inf), guide=_SwingingGuide(pb.team))
    t = 8.0
    on = pb.route.sample(np.array([t]))
    pred = _PredictedRoute(ctl, t, on, 5.0)
    weight, guided = ctl._guide_start(pred)
    assert weight == pytest.approx(1.0, abs=1e-9)
    # the guide's own start breaks the team's limits: the test's premise
    assert not ctl._within_limits(ctl.tr.pack(*guided, ctl.h), t, pred)
    res = simulate(pb, controller=ctl)
    kinds = {s.guide for s in ctl.steps[1:]}
    assert "refused" in kinds, kinds
    assert res.success, res.reason
    motion = res.closed_loop.report
    assert motion.max_accel_mps2 <= pb.team.a_max
    assert res.stats["guide_refused_steps"] == sum(s.guide == "refused" for s in ctl.steps)
    assert res.stats["guide_refused_steps"] + res.stats["guided_steps"] == \
        sum(bool(s.guide) for s in ctl.steps)


def test_the_horizons_keep_the_rows_and_the_start_the_nlp_planner_drops(wide_gap) -> None:
    """The NLP planner leaves out the flight volume's rows where they cannot bind and starts
    IPOPT from zero multipliers; the MPC's horizons keep both as they were measured."""
    from planner.optimise.nlp import NLPPlanner, fence_implied

    pb, ctl = wide_gap
    assert fence_implied(pb)
    assert sum(n.startswith("fence_") for n in ctl.tr.g_names) == 4 * pb.team.n_agents
    nlp_tr = NLPPlanner(solver_cache=None, knot_buckets=0).transcription(pb)
    assert not any(n.startswith("fence_") for n in nlp_tr.g_names)
    assert dict(ctl._planner.options.ipopt)["constr_mult_init_max"] == 1000.0


def test_the_guided_mpc_passes_the_offset_gap_the_nlp_passes() -> None:
    """1.78 m with the dog 0.2 m off the gap's centre line (1.03 x the limit): the NLP's plan
    flies; the MPC guided by it (``mpc.guide``) flies too (PX4-tracked flight verified) and
    deforms when the NLP's plan does, where the loop alone compresses in its last two seconds.
    (Fed the plain accelerations, PX4's flight of that late squeeze fell short; with the
    feed-forward that cancels the D term it passes as well.)"""
    from planner import pipeline
    from planner.optimise.mpc import mission_guide, plan_scenario

    sc = narrow_gap(width=1.78, offset=0.2)
    base = builtin_registry().settings("mpc")

    def fly(**options: object) -> tuple[object, object]:
        # no deadline: the real-time iterations per step do not depend on the machine's load
        settings = dataclasses.replace(base, options=MPCSettings(max_solve_s=math.inf,
                                                                 **options))
        res = plan_scenario(sc, settings, progress=lambda _: None)
        assert res.success                                   # the desired formation verified
        desired = pipeline.desired_trajectory(sc, res)
        tracked = pipeline.track(desired, sc.team, "px4", seed=0)
        return res, pipeline.verify(sc.team, sc.scene, desired, tracked)

    t = np.array([17.0, 18.0, 19.0])
    # the guide: the NLP's plan with the horizons' points and rows
    guide, _ = mission_guide(sc)
    assert guide is not None
    res, report = fly(guide=True)
    assert res.stats["guided"] and report.ok, report.violations[:3]
    # compressing before the gap (x = 6 m, reached at about 20 s) as the NLP's plan does
    np.testing.assert_allclose(res.plan.sample(t).values[:, 0], guide.sample(t).values[:, 0],
                               atol=0.03)
    alone, report = fly(guide=False, tube_passes=0)
    assert not alone.stats["guided"] and report.ok, report.violations[:3]
    assert alone.plan.sample(np.array([18.0])).values[0, 0] > \
        res.plan.sample(np.array([18.0])).values[0, 0] + 0.2


def test_a_start_past_a_bound_at_the_pinned_point_leaves_the_qp_solvable(wide_gap) -> None:
    """The horizon's first point is pinned to the flown state and the measured dog: its rows
    of g are what they are. A start past one of their bounds (here drone 2's speed, 0.985 m/s
    against the horizon's 0.97 v_max) used to make the QP primal infeasible, a ``solver``
    fallback, however the rest of the horizon could recover. The QP now keeps those rows
    where they are: the step solves, keeps the pinned knot, and every other point holds."""
    from planner.optimise.constraint_index import ConstraintIndex
    from planner.optimise.nlp import ClearanceModel, initial_guess

    pb, ctl = wide_gap
    ctl.reset()
    dog = ctl.predict(2.0, pb.route.sample(np.array([2.0])))
    wk = ctl._planner.work(ctl.horizon, ctl.tr, ClearanceModel(None), dog=dog)
    v0 = np.asarray(pb.initial, float)
    # l2 shrinking at 0.8 m/s with theta2 = 120 deg and the dog at 0.3 m/s along x: drone 2
    # moves at |(0.3 + 0.5 * 0.8, -0.866 * 0.8)| = 0.985 m/s
    wk.fix_knot(0, v0, np.r_[-0.8, 0.0, 0.0, 0.0, 0.0], np.zeros(5))
    x0 = ctl.tr.pack(*initial_guess(ctl.horizon, None, None), ctl.h)
    x0[:wk.knot_bounds(0).size] = wk.knot_bounds(0)
    index = ConstraintIndex.from_transcription(ctl.tr)
    row = int(np.flatnonzero((index.g_point == 0) & (index.g_name == "speed_q2"))[0])
    rti = _RealTimeIteration(ctl.tr, eps=1e-6, max_iter=20000)
    _, g0 = rti.constraints(x0, wk.params(x0))
    assert g0[row] < ctl.tr.lbg[row] - 1e-2  # the premise: the start is past the bound
    res, why = rti.step(wk, x0, None, ctl.settings)
    assert why == "" and res.status in ("solved", "solved inaccurate"), (why, res.status)
    np.testing.assert_array_equal(res.x[:wk.knot_bounds(0).size], wk.knot_bounds(0))
    free = index.g_point > 0
    assert np.all(res.g[free] <= ctl.tr.ubg[free] + ctl.settings.rti_violation_tol)
    assert np.all(res.g[free] >= ctl.tr.lbg[free] - ctl.settings.rti_violation_tol)
    assert res.g[row] == pytest.approx(g0[row], abs=1e-9)  # the pinned row cannot move
    # without keeping the pinned rows the same QP has no solution
    plain = _RealTimeIteration(ctl.tr, eps=1e-6, max_iter=20000)
    plain._pinned_rows = np.zeros_like(plain._pinned_rows)
    _, why_plain = plain.step(wk, x0, None, ctl.settings)
    assert why_plain == "solver"


@contextlib.contextmanager
def _workspaces(ctl: MPCController) -> Iterator[list]:
    """The workspaces ``ctl``'s steps solve, in order, as they leave each step's set-up
    (the demands they hold are the ones the step solved with)."""
    seen: list = []
    build = ctl._work
    ctl._work = lambda t, dog: seen.append(build(t, dog)) or seen[-1]
    try:
        yield seen
    finally:
        del ctl._work


def _margins_back_on_route(ctl: MPCController, route: object, name: str) -> dict[float, float]:
    """Steps every 0.2 s from 0.6 to 2.8 s with the dog measured on its route: each step's
    margin ``name`` (``speed_margin`` or ``accel_margin``) by its time, rounded to 0.1 s."""
    margins = {}
    for t in np.arange(0.6, 3.0 - 1e-9, 0.2):
        margins[round(float(t), 1)] = getattr(ctl.step(float(t), route.sample(np.array([t]))),
                                              name)
    return margins


def test_the_horizon_keeps_a_speed_margin_for_the_dogs_prediction_error(wide_gap) -> None:
    """A dog measured walking faster than the previous step predicted: the next steps keep
    the horizon's speed bound lower by the error that made in a drone's speed (the flown
    formation's drone velocities are the planned ones shifted by the dog's velocity error,
    so at most that error), until the window of exact predictions has passed; with no window
    there is no margin."""
    pb, ctl = wide_gap
    ctl.reset()
    route = pb.route
    with _workspaces(ctl) as seen:
        ctl.step(0.0, route.sample(np.array([0.0])))
        rec = ctl.step(0.2, route.sample(np.array([0.2])))
        bound = pb.team.v_max * pb.limits.speed_fraction
        assert rec.speed_margin == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(seen[-1].speed, bound, rtol=1e-12)
        meas = route.sample(np.array([0.4]))
        fast = dataclasses.replace(meas, velocity=1.2 * meas.velocity)
        rec = ctl.step(0.4, fast)
        dv = 0.2 * float(np.linalg.norm(meas.velocity[0]))
        assert 0.8 * dv <= rec.speed_margin <= dv + 1e-9
        np.testing.assert_allclose(seen[-1].speed, bound - rec.speed_margin, rtol=1e-12)
        # back on the route: the prediction made from the fast dog errs once more, then the
        # predictions are exact and the margin lapses when its window has passed them
        margins = _margins_back_on_route(ctl, route, "speed_margin")
        window = ctl.settings.speed_margin_window_s
        assert all(m > 0.5 * dv for k, m in margins.items() if k <= 0.6 + window - 0.1)
        assert margins[2.8] == pytest.approx(0.0, abs=1e-9)
        ctl.settings = dataclasses.replace(ctl.settings, speed_margin_window_s=0.0)
        try:
            assert ctl.step(3.0, fast).speed_margin == 0.0
        finally:
            ctl.settings = dataclasses.replace(ctl.settings, speed_margin_window_s=window)


def test_the_horizon_keeps_an_acceleration_margin_for_the_dogs_prediction_error(wide_gap
                                                                             ) -> None:
    """A dog measured accelerating where the previous step predicted it walking steadily:
    the next steps keep the horizon's acceleration bound lower by the error that made in a
    drone's acceleration (the flown formation's drone accelerations are the planned ones
    shifted by the dog's acceleration error, so at most that error) until the window has
    passed it, while the speed margin stays zero; with no window there is no margin."""
    pb, ctl = wide_gap
    ctl.reset()
    assert not ctl.tube.active  # the premise: nothing else lowers the horizon's bound
    route = pb.route
    with _workspaces(ctl) as seen:
        ctl.step(0.0, route.sample(np.array([0.0])))
        rec = ctl.step(0.2, route.sample(np.array([0.2])))
        bound = pb.team.a_max * pb.limits.speed_fraction
        assert rec.accel_margin == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(seen[-1].accel, bound, rtol=1e-12)
        da = 0.3  # m/s^2 along the route, which the prediction does not extrapolate
        meas = route.sample(np.array([0.4]))
        pushed = dataclasses.replace(meas, acceleration=meas.acceleration + [[da, 0.0]])
        rec = ctl.step(0.4, pushed)
        assert 0.8 * da <= rec.accel_margin <= da + 1e-9
        assert rec.speed_margin == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(seen[-1].accel, bound - rec.accel_margin, rtol=1e-12)
        np.testing.assert_allclose(seen[-1].speed, pb.team.v_max * pb.limits.speed_fraction,
                                   rtol=1e-12)
        # back on the route the predictions are exact again: the margin lasts its window
        margins = _margins_back_on_route(ctl, route, "accel_margin")
        window = ctl.settings.speed_margin_window_s
        assert all(m == pytest.approx(rec.accel_margin, abs=1e-9)
                   for k, m in margins.items() if k <= 0.4 + window - 0.1)
        assert margins[2.6] == pytest.approx(0.0, abs=1e-9)
        ctl.settings = dataclasses.replace(ctl.settings, speed_margin_window_s=0.0)
        try:
            rec = ctl.step(3.0, pushed)
            assert rec.accel_margin == 0.0 and rec.speed_margin == 0.0
        finally:
            ctl.settings = dataclasses.replace(ctl.settings, speed_margin_window_s=window)


def test_the_dense_check_lowers_the_acceleration_limit_by_the_margin(wide_gap) -> None:
    """A horizon whose drone 2 swings to about 1.62 m/s^2 (l2 a sine, 0.18 m at 3 rad/s,
    from rest in acceleration, the dog walking straight on) passes the dense check against
    the team's 2 m/s^2 less a margin of 0.2, fails it with a margin of 0.5, and with any
    larger margin too: the limit never falls below half the team's (1 m/s^2)."""
    pb, ctl = wide_gap
    ctl.reset()
    t = 1.0
    pred = _PredictedRoute(ctl, t, pb.route.sample(np.array([t])), ctl.settings.horizon_s)
    tau = ctl._tau_knots
    values = np.tile(np.asarray(pb.initial, float), (tau.size, 1))
    rates, accels = np.zeros_like(values), np.zeros_like(values)
    c, w = 0.18, 3.0
    values[:, 0] -= c * np.sin(w * tau)
    rates[:, 0] = -c * w * np.cos(w * tau)
    accels[:, 0] = c * w * w * np.sin(w * tau)
    x = ctl.tr.pack(values, rates, accels, ctl.h)
    peak = c * w * w
    assert 1.5 < peak < pb.team.a_max - 0.3  # the premise, with room for the dense samples
    try:
        for margin, ok in ((0.0, True), (0.2, True), (0.5, False), (1.5, False)):
            ctl._accel_margin = margin
            assert ctl._within_limits(x, t, pred) == ok, margin
    finally:
        ctl._accel_margin = 0.0


def test_the_loops_stats_record_the_largest_margins_its_steps_kept(wide_gap) -> None:
    """``plan.stats``' ``max_speed_margin_mps`` and ``max_accel_margin_mps2``: the largest
    margins the loop's steps kept for the dog's prediction error; none with the dog on its
    planned route (until its last step, where this route's dog stops dead at 0.3 m/s and
    the prediction runs on), some with the dog straying and running fast."""
    pb, ctl = wide_gap
    strayed = WaveDeviation(lateral_m=0.25, speed_factor=1.2, period_s=8.0).walk(pb.route)
    for route, strays in ((None, False), (strayed, True)):
        res = simulate(pb, route, controller=ctl)
        for key, name in (("max_speed_margin_mps", "speed_margin"),
                          ("max_accel_margin_mps2", "accel_margin")):
            assert res.stats[key] == max(getattr(step, name) for step in ctl.steps), key
            before_end = [getattr(step, name) for step in ctl.steps
                          if step.t < pb.route.duration - 0.5 * ctl.settings.period_s]
            if strays:
                assert max(before_end) > 1e-3, key
            else:
                assert max(before_end) == pytest.approx(0.0, abs=1e-9), key


@pytest.mark.parametrize("offset_m", [0.0, 0.04, 0.25])
def test_a_horizon_demands_the_stray_margins_as_far_as_the_dog_strays(wide_gap, offset_m
                                                                      ) -> None:
    """A dog measured beside its route (and predicted to stay there): the horizon's
    separation, enclosure and lambda2 margins grow by the stray margins in proportion to
    its distance from the route, in full from ``guide_blend_m`` on; none on the route. (Off
    by default since the PX4 cascade's feed-forward cancels its lag: set here.)"""
    pb, ctl = wide_gap
    assert ctl.settings.stray_margin_m == 0.0 and ctl.settings.stray_lambda_margin == 0.0
    ctl.reset()
    saved = ctl.settings
    st = ctl.settings = dataclasses.replace(saved, stray_margin_m=0.025,
                                            stray_lambda_margin=0.028)
    try:
        with _workspaces(ctl) as seen:
            meas = pb.route.sample(np.array([2.0]))
            beside = dataclasses.replace(meas, position=meas.position + [0.0, offset_m])
            rec = ctl.step(2.0, beside)
    finally:
        ctl.settings = saved
    share = min(1.0, offset_m / st.guide_blend_m)
    assert rec.stray_share == pytest.approx(share, abs=1e-6)
    np.testing.assert_allclose(seen[-1].shape_margin,
                               pb.limits.margin + share * st.stray_margin_m, atol=1e-7)
    np.testing.assert_allclose(seen[-1].lambda_margin,
                               pb.limits.lambda_margin + share * st.stray_lambda_margin,
                               atol=1e-7)


def test_a_reset_controller_flies_a_walk_as_it_did_before_another(wide_gap) -> None:
    """One controller flies walk A, then walk B, then A again: the second loop of A is the
    first one step for step (no wall-clock budget, so the loop is deterministic), because
    ``reset`` also forgets the real-time QP's solver state (OSQP's duals and step size), not
    only the plans. Benchmarks fly a hundred seeded walks with one controller: each walk's
    result is then its own, not its predecessors'."""
    pb, ctl = wide_gap
    walk_a = WaveDeviation(lateral_m=0.2, speed_factor=1.1, period_s=15.0).walk(pb.route)
    walk_b = WaveDeviation(lateral_m=-0.25, speed_factor=0.9, period_s=20.0,
                           phase=1.0).walk(pb.route)
    first = simulate(pb, walk_a, controller=ctl)
    simulate(pb, walk_b, controller=ctl)
    again = simulate(pb, walk_a, controller=ctl)
    np.testing.assert_array_equal(first.closed_loop.iterations, again.closed_loop.iterations)
    assert first.closed_loop.fallbacks == again.closed_loop.fallbacks
    t = np.linspace(0.0, float(walk_a.duration), 400)
    np.testing.assert_allclose(first.plan.sample(t).values, again.plan.sample(t).values,
                               rtol=0.0, atol=1e-12)


def test_a_seeded_loop_flies_the_same_formation_on_a_slower_machine(wide_gap,
                                                                    monkeypatch) -> None:
    """The real-time budget (``max_solve_s = 0.2``, the default) decides only whether a step
    is late: how many real-time iterations a step makes is the count's alone. So a machine on
    which every step takes three times as long (the controller's clock runs three times as
    fast), but none is late, flies the same formation, step for step."""
    pb, _ = wide_gap
    ctl = MPCController(pb, MPCSettings())
    walk = WaveDeviation(lateral_m=0.25, speed_factor=1.1, period_s=12.0).walk(pb.route)
    here = simulate(pb, walk, controller=ctl)
    # the walk makes steps iterate again (else the budget would have had nothing to decide)
    assert int(np.max(here.closed_loop.iterations)) >= 2
    real = time.perf_counter
    start = real()
    monkeypatch.setattr(mpc_module, "time", SimpleNamespace(
        perf_counter=lambda: start + 3.0 * (real() - start), process_time=time.process_time))
    slow = simulate(pb, walk, controller=ctl)
    monkeypatch.undo()
    assert slow.stats["late_steps"] == 0
    # the steps looked three times as long as they took (processor time is the real clock's)
    assert slow.stats["median_step_s"] > 2.0 * slow.stats["median_step_cpu_s"]
    np.testing.assert_array_equal(here.closed_loop.iterations, slow.closed_loop.iterations)
    t = np.linspace(0.0, float(walk.duration), 400)
    np.testing.assert_allclose(here.plan.sample(t).values, slow.plan.sample(t).values,
                               rtol=0.0, atol=1e-12)


def test_the_shape_rows_judge_the_shape_alone(wide_gap) -> None:
    """The rows a step flown past its check must still keep (``shape_violation``) are the
    shape's own: the reference shape keeps them, one squeezed to 0.3 m arms breaks the
    separations (0.758 m needed) by more than 0.3, and the dog's position plays no part."""
    pb, ctl = wide_gap
    simulate(pb, controller=ctl)  # leaves the last step's linearisation
    rti, tr = ctl._rti_solver, ctl.tr
    K = tr.n_knots
    ref = pb.team.reference_design()
    zeros = np.zeros((K, ref.size))
    names = [str(n) for n in ConstraintIndex.from_transcription(tr).g_name[rti._shape_rows]]
    assert {n.split("_")[0] for n in names} == {"theta", "lambda", "det", "enclosure",
                                                "separation"}
    assert rti.shape_violation(tr.pack(np.tile(ref, (K, 1)), zeros, zeros, ctl.h)) == 0.0
    squeezed = ref.copy()
    squeezed[:2] = 0.3
    assert rti.shape_violation(tr.pack(np.tile(squeezed, (K, 1)), zeros, zeros, ctl.h)) > 0.3


#: A U-shaped corridor, as ``python -m benchmarks.campaign --cases 20 --seed 21`` draws it
#: (``u-corridor-001``): 2.14 m wide along its first leg.
U_CORRIDOR = """\
name: u-corridor
bounds: {min: [-2.6, -2.6685, 0.0], max: [7.8685, 7.4315, 3.0]}
obstacles:
- type: prism
  polygon: [[2.5, 6.1315], [7.3685, 6.1315], [7.3685, -1.3685], [2.5, -1.3685],
            [2.5, -1.0685], [7.0685, -1.0685], [7.0685, 5.8315], [2.5, 5.8315]]
  z: [0.0, 3.0]
- type: prism
  polygon: [[2.5, 3.6945], [4.9315, 3.6945], [4.9315, 1.0685], [2.5, 1.0685]]
  z: [0.0, 3.0]
quadruped:
  waypoints: [[0.0, 0.0], [6.0, 0.0], [6.0, 4.763], [0.0, 4.763]]
  speed: 0.3
  corner_radius: 0.9856
"""


def test_the_rescue_holds_a_walk_whose_real_time_steps_fail_beside_a_wall(tmp_path) -> None:
    """``--disturbances dog --seed 22`` walks the dog 0.15 m towards the corridor's outer
    wall at 15-17 s. There four real-time iterations a step failed their check, and the loop
    flew on a plan made for where the dog was: q3 came 0.018 m from the wall (0.10 m needed;
    the oracle calls the walk feasible, and the open-loop NLP holds it). IPOPT's solve of the
    first such step (``mpc.rescue``) passes its check, and the walk holds, PX4-tracked."""
    from planner.pipeline import load, run

    scene = tmp_path / "u-corridor.yaml"
    scene.write_text(U_CORRIDOR)

    def fly(**options: object) -> object:
        # no deadline: a rescue late on a slow machine would be dropped
        return run(load(str(scene)), tmp_path / f"out-{len(options)}", planner="mpc",
                   disturbances="dog", seed=22, plots=False,
                   planner_options={"mpc.max_solve_s": math.inf, **options})

    rescued = fly()
    assert rescued.status == "ok", rescued.report.get("reason")
    assert rescued.report["plan"]["stats"]["rescued_steps"] >= 1
    assert rescued.report["min_clearance_m"] >= 0.1
    alone = fly(**{"mpc.rescue": False})
    assert alone.status == "infeasible"
    assert "desired clearance to obstacles" in alone.report["reason"]
