"""Double-integrator drones, the PX4-style cascade, the OSQP MPC, disturbances, track()."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from environments.registry import make
from environments.routes import DogState
from planner.errors import ConfigError
from planner.model.formation import (
    Team,
    enclosure_margin,
    jacobian_from_positions,
    strain_eigenvalues,
)
from planner.model.schedule import paper_mixed_schedule
from planner.model.smoothing import desired_trajectory
from planner.simulate.closed_loop import track
from planner.simulate.disturbances import Disturbances as Dist
from planner.simulate.dog import DogDeviation, WaveDeviation
from planner.simulate.drones import (
    Controller,
    DoubleIntegrator,
    DroneModel,
    DroneState,
    ReferenceWindow,
)
from planner.simulate.osqp_tracker import OSQPTracker
from planner.simulate.px4 import PX4Cascade, PX4Gains


@dataclass(frozen=True)
class RampedRoute:
    """Straight along +x; the speed ramps up and down with the paper's quintic (C2 motion)."""

    speed: float = 0.3
    length: float = 4.5
    ramp: float = 3.0

    @property
    def duration(self) -> float:
        return self.length / self.speed + self.ramp

    def sample(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        T, r, v = self.duration, self.ramp, self.speed

        def integ_beta(x):  # integral of the quintic blend from 0 to x (x in [0, 1])
            return x**6 - 3 * x**5 + 2.5 * x**4

        def beta(x):
            return 6 * x**5 - 15 * x**4 + 10 * x**3

        def dbeta(x):
            return 30 * x**4 - 60 * x**3 + 30 * x**2

        x_up = np.clip(t / r, 0, 1)
        x_dn = np.clip((t - (T - r)) / r, 0, 1)
        s = v * r * integ_beta(x_up) + v * np.clip(t - r, 0, T - 2 * r) \
            + v * r * (x_dn - integ_beta(x_dn))
        sp = v * beta(x_up) * (1 - beta(x_dn))
        sa = np.where(t < r, v * dbeta(x_up) / r, 0.0) - np.where(t > T - r, v * dbeta(x_dn) / r,
                                                                   0.0)
        z = np.zeros(t.size)
        return DogState(t=t, position=np.column_stack([s, z]), velocity=np.column_stack([sp, z]),
                        acceleration=np.column_stack([sa, z]), heading=z.copy(),
                        heading_rate=z.copy(), heading_accel=z.copy())


def _feasible_desired(team: Team):
    route = RampedRoute()
    sched = paper_mixed_schedule(team, t_end=route.duration, start=2.0, duration=5.0, hold=2.0)
    return desired_trajectory(team, sched, route, dt=0.02)


def _single(p=(0.0, 0.0, 0.0)):
    z = np.zeros((1, 3))
    return DroneState(np.array([p], float), z.copy(), z.copy())


def _hold(target, t):
    target = np.asarray(target, float).reshape(1, 1, 3)
    return ReferenceWindow(np.array([t]), target, np.zeros((1, 1, 3)), np.zeros((1, 1, 3)))


# ----------------------------------------------------------------------------------------------
# the model
# ----------------------------------------------------------------------------------------------
def test_double_integrator_is_exact_for_a_held_command():
    m = DoubleIntegrator()
    m.reset(_single())
    u = np.array([[0.5, -0.2, 0.1]])
    for _ in range(100):
        s = m.step(u, 0.01)
    np.testing.assert_allclose(s.positions, 0.5 * u * 1.0**2, atol=1e-12)
    np.testing.assert_allclose(s.velocities, u * 1.0, atol=1e-12)


def test_first_order_lag_matches_the_analytic_response():
    tau, T = 0.15, 0.8
    m = DoubleIntegrator(lag_s=tau)
    m.reset(_single())
    u = np.array([[1.0, 0.0, 0.0]])
    for _ in range(80):
        s = m.step(u, 0.01)
    e = math.exp(-T / tau)
    assert s.accelerations[0, 0] == pytest.approx(1.0 - e, abs=1e-12)
    assert s.velocities[0, 0] == pytest.approx(T - tau * (1.0 - e), abs=1e-12)
    assert s.positions[0, 0] == pytest.approx(0.5 * T * T - tau * T + tau * tau * (1.0 - e),
                                              abs=1e-12)


def test_model_limits_saturate_command_and_velocity():
    m = DoubleIntegrator(v_max=1.0, a_max=2.0, v_max_z=0.5, a_max_z=1.0)
    m.reset(_single())
    s = m.step(np.array([[30.0, 40.0, 9.0]]), 0.01)
    assert np.hypot(*s.accelerations[0, :2]) == pytest.approx(2.0)
    assert s.accelerations[0, 2] == pytest.approx(1.0)
    for _ in range(300):
        s = m.step(np.array([[30.0, 40.0, 9.0]]), 0.01)
    assert np.hypot(*s.velocities[0, :2]) == pytest.approx(1.0)
    assert s.velocities[0, 2] == pytest.approx(0.5)
    assert isinstance(m, DroneModel)


@pytest.mark.parametrize(("kw", "match"), [({"v_max": -1.0}, "model.v_max: must be > 0"),
                                           ({"lag_s": -0.1}, "model.lag_s: must be >= 0"),
                                           ({"a_max": "fast"}, "model.a_max: expected a number")])
def test_model_rejects_bad_limits(kw, match):
    with pytest.raises(ConfigError, match=match):
        DoubleIntegrator(**kw)


def test_model_needs_a_reset():
    with pytest.raises(ConfigError, match="has not been reset"):
        DoubleIntegrator().step(np.zeros((1, 3)), 0.01)


# ----------------------------------------------------------------------------------------------
# PX4 cascade
# ----------------------------------------------------------------------------------------------
def test_px4_defaults_are_px4s():
    assert PX4Gains().to_params() == {
        "MPC_XY_P": 0.95, "MPC_Z_P": 1.0, "MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4,
        "MPC_XY_VEL_D_ACC": 0.2, "MPC_Z_VEL_P_ACC": 4.0, "MPC_Z_VEL_I_ACC": 2.0,
        "MPC_Z_VEL_D_ACC": 0.0}
    g = PX4Gains.from_params({"MPC_XY_P": 1.2, "mpc_z_p": 0.8})
    assert (g.mpc_xy_p, g.mpc_z_p, g.mpc_xy_vel_p_acc) == (1.2, 0.8, 1.8)
    c = PX4Cascade.from_params({"MPC_XY_P": 1.2, "MPC_XY_VEL_MAX": 1.5, "MPC_ACC_HOR": 3.0})
    assert (c.gains.mpc_xy_p, c.v_max, c.a_max) == (1.2, 1.5, 3.0)
    with pytest.raises(ConfigError, match="unknown PX4 gain 'MPC_TILTMAX_AIR'"):
        PX4Cascade.from_params({"MPC_TILTMAX_AIR": 45.0})


@pytest.mark.parametrize(("call", "match"), [
    (lambda: PX4Gains.from_params({"MPC_XY_PP": 1.0}), "unknown PX4 gain 'MPC_XY_PP'"),
    (lambda: PX4Gains(mpc_xy_p=0.0), r"px4.MPC_XY_P: must be > 0"),
    (lambda: PX4Gains(mpc_xy_vel_i_acc=-1.0), r"px4.MPC_XY_VEL_I_ACC: must be >= 0"),
    (lambda: PX4Cascade(v_max=0.0), r"px4.MPC_XY_VEL_MAX: must be > 0"),
])
def test_px4_rejects_bad_gains(call, match):
    with pytest.raises(ConfigError, match=match):
        call()


def _fly_step(ctrl, target, seconds=12.0, dt=0.01, model=None, wind=None):
    m = model or DoubleIntegrator()   # no model limits: the controller alone must keep them
    m.reset(_single())
    ctrl.reset()
    P, V, A = [], [], []
    for k in range(int(round(seconds / dt))):
        u = ctrl.command(k * dt, m.state, _hold(target, k * dt))
        s = m.step(u, dt, None if wind is None else np.asarray(wind, float)[None])
        P.append(s.positions[0].copy())
        V.append(s.velocities[0].copy())
        A.append(s.accelerations[0].copy())
    return np.array(P), np.array(V), np.array(A)


def test_px4_cascade_tracks_a_step_within_its_limits():
    target = np.array([3.0, 1.0, 0.5])
    P, V, A = _fly_step(PX4Cascade(v_max=1.0, a_max=2.0), target)
    assert np.max(np.hypot(V[:, 0], V[:, 1])) <= 1.0 + 1e-9
    assert np.max(np.hypot(A[:, 0], A[:, 1])) <= 2.0 + 1e-9
    assert np.max(np.abs(V[:, 2])) <= 1.0 + 1e-9
    # the speed limit is reached (the limit is what shapes the response) ...
    assert np.max(np.hypot(V[:, 0], V[:, 1])) > 0.99
    # ... and the step is reached: within 2 cm after 12 s, overshoot below 20 cm
    assert np.linalg.norm(P[-1] - target) < 0.02
    assert P[:, 0].max() - target[0] < 0.2


def test_px4_tight_acceleration_limit_is_respected():
    P, V, A = _fly_step(PX4Cascade(v_max=2.0, a_max=0.5), [4.0, 0.0, 0.0], seconds=4.0)
    assert np.max(np.hypot(A[:, 0], A[:, 1])) == pytest.approx(0.5, abs=1e-9)


def test_px4_integrator_removes_steady_wind_error():
    wind = [0.3, 0.0, 0.0]
    target = [0.0, 0.0, 0.0]
    P, _, _ = _fly_step(PX4Cascade(), target, seconds=40.0, wind=wind)
    assert abs(P[-1, 0]) < 0.01
    # without the integrator the steady error is w / (MPC_XY_P * MPC_XY_VEL_P_ACC)
    P0, _, _ = _fly_step(PX4Cascade(PX4Gains(mpc_xy_vel_i_acc=0.0)), target, seconds=40.0,
                         wind=wind)
    assert P0[-1, 0] == pytest.approx(0.3 / (0.95 * 1.8), rel=1e-3)


# ----------------------------------------------------------------------------------------------
# OSQP tracker and track()
# ----------------------------------------------------------------------------------------------
def test_mpc_follows_a_feasible_reference_within_2_cm():
    team = Team()
    des = _feasible_desired(team)
    tr = track(des, team, "mpc")
    err = np.linalg.norm(tr.positions - des.motion.positions, axis=-1)
    assert err.max() < 0.02
    assert tr.controller == "mpc"
    assert tr.stats["fallbacks"] == 0
    assert tr.step_times_s.size == pytest.approx(des.t[-1] / 0.02, abs=2)
    # the PX4 cascade on the same reference: the MPC's preview beats it fed the plan's own
    # accelerations (its D term lags them); fed the feed-forward that cancels the D term (the
    # default), the cascade follows this reference to under a millimetre
    plain = track(des, team, PX4Cascade.for_team(team, d_compensation=False))
    err_plain = np.linalg.norm(plain.positions - des.motion.positions, axis=-1)
    assert err.max() < err_plain.max()
    px4 = track(des, team, "px4")
    err_px4 = np.linalg.norm(px4.positions - des.motion.positions, axis=-1)
    assert err_px4.max() < 1e-3 and err_px4.max() < 0.5 * err_plain.max()


def test_mpc_keeps_velocity_and_acceleration_limits_on_an_infeasible_reference():
    # a reference that runs at 2 m/s: the MPC must cap the speed at v_max by itself
    n, dt = 1, 0.01
    t = np.arange(0, 3.0, dt)
    pos = np.zeros((t.size, n, 3))
    pos[:, 0, 0] = 2.0 * t
    vel = np.zeros_like(pos)
    vel[:, 0, 0] = 2.0
    ctrl = OSQPTracker(v_max=1.0, a_max=2.0, period_s=dt)
    m = DoubleIntegrator()
    m.reset(_single())
    H = int(ctrl.horizon_s / dt) + 1
    speeds, accs = [], []
    for k in range(t.size - H):
        w = ReferenceWindow(t[k:k + H], pos[k:k + H], vel[k:k + H], np.zeros_like(pos[k:k + H]))
        s = m.step(ctrl.command(t[k], m.state, w), dt)
        speeds.append(np.hypot(*s.velocities[0, :2]))
        accs.append(np.hypot(*s.accelerations[0, :2]))
    assert max(accs) <= 2.0 + 1e-6
    # the limits are octagons inscribed in the discs: along an axis the speed tops out at
    # v_max cos(pi / 8)
    assert max(speeds) <= 1.0 * math.cos(math.pi / 8.0) + 1e-3
    assert max(speeds) > 0.9


def test_paper_mixed_tracked_team_keeps_lambda2_and_encloses_the_dog():
    sc = make("paper-mixed-v0")
    team = sc.team
    des = desired_trajectory(team, sc.baseline, sc.route)
    # the paper's setting: indoor motion capture (noise, latency), no wind
    mocap = Dist(position_noise_m=0.0005, velocity_noise_mps=0.01, delay_steps=2, seed=0)
    for controller, dist in (("px4", None), ("px4", mocap), ("mpc", None)):
        tr = track(des, team, controller, dist)
        Q = jacobian_from_positions(team, tr.positions, tr.dog_position, tr.dog_heading)
        assert strain_eigenvalues(Q)[1].min() >= team.lambda_min
        assert enclosure_margin(tr.positions, tr.dog_position).min() >= team.r_dog
        np.testing.assert_array_equal(tr.t, des.t)


def test_disturbances_are_seeded():
    team = Team()
    des = _feasible_desired(team)
    d = Dist(gust_mps2=0.8, gust_rate_hz=0.5, turbulence_mps2=0.2, position_noise_m=0.002,
             velocity_noise_mps=0.02, delay_steps=2)
    a = track(des, team, "px4", d, seed=1)
    b = track(des, team, "px4", d, seed=1)
    c = track(des, team, "px4", d, seed=2)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert np.max(np.abs(a.positions - c.positions)) > 1e-3
    clean = track(des, team, "px4")
    err = lambda tr: np.linalg.norm(tr.positions - des.motion.positions, axis=-1).max()  # noqa: E731
    assert err(a) > err(clean)


def test_wind_model_shapes_and_statistics():
    d = Dist(wind_mps2=(0.1, 0.0, 0.0), gust_mps2=1.0, gust_rate_hz=0.2, gust_duration_s=2.0,
             turbulence_mps2=0.3)
    t = np.arange(0.0, 400.0, 0.01)
    w = d.wind(np.random.default_rng(0), t, 4)
    assert w.shape == (t.size, 4, 3)
    # gusts are shared by the team; turbulence is not
    assert np.std(w[:, 0, 2] - w[:, 1, 2]) == pytest.approx(0.3 * math.sqrt(2.0), rel=0.25)
    assert np.mean(w[:, :, 0]) == pytest.approx(0.1, abs=0.05)


@pytest.mark.parametrize("deviation", [
    DogDeviation(lateral_std_m=0.15, speed_std=0.05, seed=7),
    WaveDeviation(lateral_m=0.2, speed_factor=1.1, period_s=5.0, ramp_s=2.0)])
def test_dog_deviation_moves_the_reference_with_the_dog(deviation):
    team = Team()
    des = _feasible_desired(team)
    tr = track(des, team, "px4", Dist(dog=deviation))
    # the dog as flown is the planned route as walked with that deviation (seed 7: the
    # DogDeviation's own; the wave draws nothing)
    walked = deviation.walk(des.route, np.random.default_rng(7))
    np.testing.assert_allclose(tr.dog_position, walked.sample(des.t).position, atol=1e-12)
    shift = np.linalg.norm(tr.dog_position - des.dog.position, axis=-1)
    assert shift[0] == pytest.approx(0.0, abs=1e-12)     # starts where planned
    assert shift.max() > 0.05
    # the drones follow the dog as flown: the reference moved, the tracking error did not grow
    moved = np.linalg.norm(tr.reference_positions - des.motion.positions, axis=-1).max()
    assert moved > 0.05
    assert np.max(tr.tracking_error) < 0.05


class _UserPD:
    """A user's controller: feed-forward plus PD, no limits (the plug-in protocol)."""

    name = "user-pd"

    def reset(self):
        self.calls = 0

    def command(self, t, state, reference):
        self.calls += 1
        return (reference.accelerations[0] + 4.0 * (reference.positions[0] - state.positions)
                + 4.0 * (reference.velocities[0] - state.velocities))


def test_user_controller_and_model_plug_in():
    team = Team()
    des = _feasible_desired(team)
    ctrl = _UserPD()
    assert isinstance(ctrl, Controller)
    model = DoubleIntegrator(lag_s=0.05)
    tr = track(des, team, ctrl, model=model)
    assert tr.controller == "user-pd"
    assert ctrl.calls == tr.step_times_s.size == (des.t.size - 1) * 2
    assert np.max(tr.tracking_error) < 0.05


@pytest.mark.parametrize(("kw", "match"), [
    ({"controller": "lqr"}, "tracker: unknown controller 'lqr'"),
    ({"controller": object()}, "is not a Controller"),
    ({"dt": 0.0}, r"track.dt: must be > 0"),
    ({"disturbances": "windy"}, "track.disturbances: expected Disturbances"),
    ({"team": Team(interior=((0.1, 0.0),))}, "desired.motion: the desired trajectory has 3"),
])
def test_track_rejects_bad_arguments(kw, match):
    team = kw.pop("team", Team())
    des = _feasible_desired(Team())
    with pytest.raises(ConfigError, match=match):
        track(des, team, **kw)


@pytest.mark.parametrize(("kw", "match"), [
    ({"position_noise_m": -1.0}, "disturbances.position_noise_m: must be >= 0"),
    ({"delay_steps": 1.5}, "disturbances.delay_steps: must be an integer"),
    ({"wind_mps2": (1.0, 2.0)}, "disturbances.wind_mps2: expected 3 finite numbers"),
    ({"gust_duration_s": 0.0}, "disturbances.gust_duration_s: must be > 0"),
    ({"dog": 3}, "disturbances.dog: expected a DogDeviation"),
])
def test_disturbances_reject_bad_fields(kw, match):
    with pytest.raises(ConfigError, match=match):
        Dist(**kw)


@pytest.mark.parametrize(("kw", "match"), [
    ({"speed_bias": -1.0}, "dog_deviation.speed_bias: must be > -1"),
    ({"period_s": 0.0}, "dog_deviation.period_s: must be > 0"),
    ({"lateral_std_m": -0.1}, "dog_deviation.lateral_std_m: must be >= 0"),
])
def test_dog_deviation_rejects_bad_fields(kw, match):
    with pytest.raises(ConfigError, match=match):
        DogDeviation(**kw)


@pytest.mark.parametrize(("kw", "match"), [({"horizon_steps": 0}, "mpc.horizon_steps"),
                                           ({"step_s": -0.1}, "mpc.step_s: must be > 0"),
                                           ({"max_iter": 0}, "mpc.max_iter")])
def test_mpc_rejects_bad_settings(kw, match):
    with pytest.raises(ConfigError, match=match):
        OSQPTracker(**kw)


def test_mpc_with_the_plants_lag_in_its_model_tracks_better():
    team = Team()
    des = _feasible_desired(team)
    plant = dict(model=DoubleIntegrator.for_team(team, lag_s=0.1))
    err = {}
    for lag in (0.0, 0.1):
        tr = track(des, team, OSQPTracker.for_team(team, lag_s=lag), **plant)
        err[lag] = np.linalg.norm(tr.positions - des.motion.positions, axis=-1).max()
    assert err[0.1] < 0.02
    assert err[0.1] < err[0.0]


def test_track_accepts_a_desired_look_alike():
    team = Team()
    des = _feasible_desired(team)

    @dataclass(frozen=True)
    class Bare:   # what a user might rebuild from trajectory.csv: samples only
        t: np.ndarray
        dog: object
        formation: object
        motion: object

    bare = Bare(des.t, des.dog, des.formation, des.motion)
    a, b = track(bare, team, "px4"), track(des, team, "px4")
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-4)
    with pytest.raises(ConfigError, match="desired: not a desired trajectory"):
        track(type("X", (), {"t": des.t, "motion": des.motion})(), team, "px4")


def test_a_reused_mpc_gives_the_same_flight():
    team = Team()
    des = _feasible_desired(team)
    ctrl = OSQPTracker.for_team(team)
    a, b = track(des, team, ctrl), track(des, team, ctrl)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.stats["solves"] == b.stats["solves"] == a.step_times_s.size


class _NoWindModel:
    """A user's model whose step takes no disturbance: an ideal point mass."""

    def reset(self, state):
        self._s = DroneState(np.array(state.positions, float), np.array(state.velocities, float),
                             np.array(state.accelerations, float))

    @property
    def state(self):
        return self._s

    def step(self, command, dt):
        s = self._s
        self._s = DroneState(s.positions + s.velocities * dt + 0.5 * command * dt * dt,
                             s.velocities + command * dt, np.array(command, float))
        return self._s


def test_check_plugins_accepts_good_ones():
    from planner.simulate.closed_loop import check_plugins

    check_plugins(model=DoubleIntegrator(lag_s=0.05), controller="px4")
    check_plugins(model=_NoWindModel(), controller=OSQPTracker(), n_agents=4)
    check_plugins(controller=_UserPD())


class _Bad:
    def __init__(self, out):
        self.out = out

    def reset(self):
        pass

    def command(self, t, state, reference):
        return self.out


@pytest.mark.parametrize(("kw", "match"), [
    ({"model": object()}, "model: object has no reset()"),
    ({"controller": _Bad(np.zeros((2, 3)))}, r"tracker: _Bad.command\(\) has shape \(2, 3\)"),
    ({"controller": _Bad(np.full((3, 3), np.nan))}, r"_Bad.command\(\) is not finite"),
    ({"controller": _Bad(np.zeros((3, 3)))}, "does not accelerate towards"),
])
def test_check_plugins_names_what_is_wrong(kw, match):
    from planner.simulate.closed_loop import check_plugins

    with pytest.raises(ConfigError, match=match):
        check_plugins(**kw)


def test_a_model_without_disturbance_input_flies_calm_air_only():
    team = Team()
    des = _feasible_desired(team)
    calm = track(des, team, "px4", model=_NoWindModel())
    ref = track(des, team, "px4", model=DoubleIntegrator())
    np.testing.assert_allclose(calm.positions, ref.positions, atol=1e-9)
    with pytest.raises(ConfigError, match="track.model: _NoWindModel.step"):
        track(des, team, "px4", Dist(wind_mps2=(0.1, 0.0, 0.0)), model=_NoWindModel())


def test_px4_small_step_matches_the_linear_closed_loop():
    # Below the limits the cascade is linear: with e = Kp (r - p) - v the acceleration solves
    # a = Kv e + I - Kd a, and I' = Ki e. Compare with the exact solution of that system.
    import scipy.linalg

    g = PX4Gains()
    kp, kv, ki, kd = g.mpc_xy_p, g.mpc_xy_vel_p_acc, g.mpc_xy_vel_i_acc, g.mpc_xy_vel_d_acc
    A = np.array([[0.0, 1.0, 0.0],
                  [-kv * kp / (1 + kd), -kv / (1 + kd), 1.0 / (1 + kd)],
                  [-ki * kp, -ki, 0.0]])
    r, dt, steps = 0.1, 0.01, 1000
    b = np.array([0.0, kv * kp / (1 + kd), ki * kp]) * r
    E = scipy.linalg.expm(np.block([[A, b[:, None]], [np.zeros((1, 4))]]) * dt)
    x, linear = np.zeros(3), []
    for _ in range(steps):
        x = E[:3, :3] @ x + E[:3, 3]
        linear.append(x[0])
    P, V, _ = _fly_step(PX4Cascade(), [r, 0.0, 0.0], seconds=steps * dt)
    assert np.max(np.abs(V[:, 0])) < 0.5                 # never near a limit
    np.testing.assert_allclose(P[:, 0], linear, atol=0.01 * r)   # 1 % of the step
    # PX4's default gains overshoot a small step by about 11 %
    assert P[:, 0].max() / r - 1.0 == pytest.approx(max(linear) / r - 1.0, abs=0.01)


def test_mpc_without_active_limits_is_the_finite_horizon_lqr():
    # Cross-check the QP against the backward Riccati recursion of the same cost
    ctrl = OSQPTracker(eps=1e-8, max_iter=20000)
    h, H = ctrl.step_s, ctrl.horizon_steps
    A = np.array([[1.0, h], [0.0, 1.0]])
    B = np.array([[0.5 * h * h], [h]])
    Q = np.diag([ctrl.weight_position, ctrl.weight_velocity])
    R = np.array([[ctrl.weight_accel]])
    P = ctrl.terminal_weight * Q
    for _ in range(H - 1):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
    K0 = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    x0 = np.array([[0.05, -0.03, 0.02], [0.02, 0.01, -0.01]])       # (p, v) per axis
    state = DroneState(x0[0][None], x0[1][None], np.zeros((1, 3)))
    zeros = np.zeros((1, 1, 3))
    u = ctrl.command(0.0, state, ReferenceWindow(np.array([0.0]), zeros, zeros, zeros))
    expected = -(K0 @ x0).ravel()
    np.testing.assert_allclose(u[0], expected, atol=1e-5)
    assert np.all(np.abs(u) < 0.5 * ctrl.a_max)                       # limits inactive
