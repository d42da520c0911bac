"""The PX4 cascade's tracking error predicted by its linear error dynamics, cross-checked
against the simulated cascade; and the tracker tube of the NLP on a near-limit gap."""

from __future__ import annotations

import numpy as np
import pytest

from environments.generators import narrow_gap
from environments.registry import make
from planner import pipeline
from planner.model.formation import Team
from planner.model.smoothing import desired_trajectory
from planner.optimise.limits import narrowest_passable_width
from planner.simulate.closed_loop import track
from planner.simulate.px4 import PX4Cascade, PX4Gains
from planner.simulate.tracking_error import (
    error_bound,
    error_system,
    predict_tracking,
    predicted_tracked,
)
from planner.verification.checks import verify

#: The prediction is the cascade's own arithmetic rearranged: below the limits it matches the
#: simulated flight to round-off (measured: 1e-10 m); this tolerance leaves room for nothing
#: else.
TOL_M = 1e-7


def _paper(team: Team | None = None):
    sc = make("paper-mixed-v0")
    team = team or sc.team
    desired = desired_trajectory(team, sc.baseline, sc.route, dt=0.02)
    return sc, team, desired


@pytest.mark.parametrize("gains", [PX4Gains(), PX4Gains(mpc_xy_p=1.4, mpc_xy_vel_d_acc=0.4,
                                                        mpc_z_vel_d_acc=0.1)])
@pytest.mark.parametrize("compensated", [False, True])
def test_predicted_error_is_the_simulated_cascades(gains, compensated):
    sc, team, desired = _paper()
    flown = track(desired, team, PX4Cascade.for_team(team, gains, d_compensation=compensated))
    pred = predict_tracking(team, sc.baseline, sc.route, float(desired.t[-1]), gains=gains,
                            d_compensation=compensated)
    assert pred.linear
    simulated = flown.positions - flown.reference_positions
    if not compensated:
        assert np.max(np.abs(simulated)) > 0.005  # there is an error to predict
    np.testing.assert_allclose(pred.at(desired.t), simulated, atol=TOL_M, rtol=0.0)


@pytest.mark.parametrize("gains", [PX4Gains(), PX4Gains(mpc_xy_p=1.4, mpc_xy_vel_d_acc=0.4,
                                                        mpc_z_vel_d_acc=0.1)])
def test_the_compensated_feed_forward_removes_the_d_terms_lag(gains):
    """A smooth mission (the route ramps up from rest) flown by the cascade: fed the planned
    accelerations, the drones fall a centimetre behind (PX4's D term subtracts kd times the
    measured acceleration); fed (1 + kd) times them, the D term cancels on the plan and what
    is left is the reference's sample-and-hold, well under a millimetre."""
    from planner.simulate.px4 import acceleration_setpoint

    sc = narrow_gap(width=2.2, offset=0.0, gap_length=0.5, route_length=7.5)
    team = sc.team
    desired = desired_trajectory(team, pipeline.plan(sc, "quintic").plan, sc.route, dt=0.02)
    lag = {}
    for compensated in (False, True):
        flown = track(desired, team, PX4Cascade.for_team(team, gains,
                                                         d_compensation=compensated))
        lag[compensated] = float(np.max(flown.tracking_error))
    assert lag[False] > 0.01
    assert lag[True] < 1e-3 and lag[True] < 0.05 * lag[False]
    a = np.array([[0.4, -0.3, 0.2]])
    kd_xy, kd_z = gains.mpc_xy_vel_d_acc, gains.mpc_z_vel_d_acc
    np.testing.assert_allclose(acceleration_setpoint(a, gains),
                               [[0.4 * (1 + kd_xy), -0.3 * (1 + kd_xy), 0.2 * (1 + kd_z)]],
                               rtol=1e-12)
    np.testing.assert_array_equal(acceleration_setpoint(a, gains, d_compensation=False), a)


def test_the_predicted_flight_verifies_like_the_simulated_one():
    sc, team, desired = _paper()
    flown = track(desired, team, "px4")
    pred = predict_tracking(team, sc.baseline, sc.route, float(desired.t[-1]))
    a = verify(team, sc.scene, desired, flown)
    b = verify(team, sc.scene, desired, predicted_tracked(desired, pred))
    for name in ("min_separation_m", "min_lambda2", "min_enclosure_margin_m",
                 "max_tracking_error_m"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), abs=TOL_M)


def test_a_saturating_flight_is_flagged_not_predicted():
    # the paper's contraction asks 0.2 m/s^2 of drones allowed only 0.05: the cascade saturates
    team = Team(a_max=0.05)
    sc, team, desired = _paper(team)
    pred = predict_tracking(team, sc.baseline, sc.route, float(desired.t[-1]))
    assert not pred.linear and pred.command > team.a_max


def test_the_error_is_bounded_by_the_l1_norm_of_its_impulse_response():
    # a smooth mission (the route ramps up from rest): the paper's full-speed start is a
    # velocity step, for which the bound is valid but vacuous
    sc = narrow_gap(width=2.2, offset=0.0, gap_length=0.5, route_length=7.5)
    team, plan = sc.team, pipeline.plan(sc, "quintic").plan
    pred = predict_tracking(team, plan, sc.route, float(sc.route.duration),
                            d_compensation=False)
    h = 0.01
    m = desired_trajectory(team, plan, sc.route, dt=h).motion
    P, V, A = (x[:, :, :2] for x in (m.positions, m.velocities, m.accelerations))
    gains = error_bound(dt=h, horizon_s=120.0, d_compensation=False)
    # largest magnitude of each input of the error dynamics along this trajectory
    w = [np.max(np.abs(P[1:] - P[:-1] - h * V[:-1] - 0.5 * h * h * A[:-1])),
         np.max(np.abs(V[1:] - V[:-1] - h * A[:-1])), np.max(np.abs(A[1:] - A[:-1])),
         np.max(np.abs(A))]
    bound = float(np.dot(gains, w))
    assert np.max(np.abs(pred.error[..., :2])) <= bound
    assert np.max(np.abs(pred.error[..., :2])) >= 0.2 * bound  # and not vacuous
    # with the compensated feed-forward the acceleration drives nothing
    comp = error_bound(dt=h, horizon_s=120.0)
    assert comp[3] == 0.0 and np.allclose(comp[:3], gains[:3], rtol=1e-12)
    pred = predict_tracking(team, plan, sc.route, float(sc.route.duration))
    assert np.max(np.abs(pred.error[..., :2])) <= float(np.dot(comp, w))


@pytest.mark.parametrize("compensated", [False, True])
def test_error_system_steps_like_the_cascade(compensated):
    """One step of the error dynamics against one call of PX4Cascade on a double integrator,
    from an arbitrary error state (the analytic step of the module docstring)."""
    g, h = PX4Gains(), 0.01
    F, G = error_system(g, h, d_compensation=compensated)
    rng = np.random.default_rng(3)
    x = rng.normal(size=4) * np.array([0.05, 0.05, 0.1, 0.02])
    # reference: constant jerk, so the increments w are exact
    p_r, v_r, a_r, j = 0.3, 0.2, 0.1, 0.05
    p, v, a = p_r - x[0], v_r - x[1], a_r - x[2]
    kp, kv, kd = g.mpc_xy_p, g.mpc_xy_vel_p_acc, g.mpc_xy_vel_d_acc
    a_ff = (1.0 + kd) * a_r if compensated else a_r
    u = a_ff + kv * (v_r + kp * (p_r - p) - v) + x[3] - kd * a
    p1, v1 = p + v * h + 0.5 * u * h * h, v + u * h
    i1 = x[3] + g.mpc_xy_vel_i_acc * h * (v_r + kp * (p_r - p) - v)
    pr1 = p_r + v_r * h + 0.5 * a_r * h * h + j * h**3 / 6
    vr1, ar1 = v_r + a_r * h + 0.5 * j * h * h, a_r + j * h
    w = np.array([j * h**3 / 6, 0.5 * j * h * h, j * h, a_r])
    np.testing.assert_allclose(F @ x + G @ w, [pr1 - p1, vr1 - v1, ar1 - u, i1], atol=1e-12)


def test_a_near_limit_gap_passes_the_tracked_check_with_no_replan(tmp_path):
    """A centred gap 1.05 x the team's limit: the NLP's plan met every limit and its PX4-tracked
    flight fell short (separation, lambda2, enclosure) until the tracker tube, fed the plain
    accelerations; with the feed-forward that cancels PX4's D term the first plan's predicted
    flight passes and the tube has nothing to do."""
    team = Team()
    width = 1.05 * narrowest_passable_width(team, 0.0).width_m
    sc = narrow_gap(width=width, offset=0.0, gap_length=0.5, route_length=7.5)
    out = pipeline.run(sc, tmp_path / "out", plots=False)
    rep = out.report
    assert out.status == "ok" and rep["replan_count"] == 0 and "replans" not in rep
    tube = rep["plan"]["stats"]["tracker_tube"]
    assert tube["predicted_ok"] and tube["linear_model"] and tube["passes"] == 0
    # the report says which feed-forward the flight it verified was given
    assert rep["tracker"] == "px4"
    assert rep["tracker_feedforward"]["acceleration_scale"] == pytest.approx([1.2, 1.2, 1.0])
    assert tube["predicted_max_error_m"] < 1e-3
    # the prediction the NLP accepted is the flight the pipeline verified; the smallest
    # separation is now the desired motion's, the tracked flight no closer
    assert tube["predicted_max_error_m"] == pytest.approx(rep["max_tracking_error_m"], abs=1e-6)
    assert rep["verification"]["where"]["separation"]["trajectory"] == "desired"
    assert tube["predicted_min_separation_m"] >= rep["min_separation_m"] - 1e-6


def test_tube_passes_is_checked():
    from planner.errors import ConfigError
    from planner.optimise.nlp import NLPOptions

    with pytest.raises(ConfigError, match=r"nlp.tube_passes.*non-negative integer"):
        NLPOptions(tube_passes=-1)
    assert NLPOptions(tube_passes=0).tube_passes == 0
