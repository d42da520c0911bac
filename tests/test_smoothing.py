"""Quintic smoothing of knots and the desired trajectory of every drone."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from scipy.interpolate import BPoly, CubicSpline

from environments.routes import DogState, StraightRoute
from planner.errors import ConfigError
from planner.model.formation import Team, team_motion
from planner.model.quintic import quintic_hermite_coefficients
from planner.model.schedule import paper_mixed_schedule
from planner.model.smoothing import (
    DesiredTrajectory,
    SmoothedPlan,
    desired_trajectory,
)
from planner.results import FormationPlan


def _random_knots(seed: int = 0, k: int = 7):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.3, 2.0, k))
    return t, rng.normal(size=(k, 5)), rng.normal(size=(k, 5)), rng.normal(size=(k, 5))


@dataclass(frozen=True)
class CircleRoute:
    """The dog walks a circle at constant speed (turning at a constant rate)."""

    radius: float = 3.0
    speed: float = 0.3
    duration: float = 20.0

    def sample(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        w = self.speed / self.radius
        ang = w * t
        pos = self.radius * np.column_stack([np.sin(ang), 1.0 - np.cos(ang)])
        vel = self.speed * np.column_stack([np.cos(ang), np.sin(ang)])
        acc = self.speed * w * np.column_stack([-np.sin(ang), np.cos(ang)])
        return DogState(t=t, position=pos, velocity=vel, acceleration=acc, heading=ang,
                        heading_rate=np.full(t.size, w), heading_accel=np.zeros(t.size))


# ----------------------------------------------------------------------------------------------
# SmoothedPlan
# ----------------------------------------------------------------------------------------------
def test_exact_at_knots_and_a_formation_plan():
    t, v, r, a = _random_knots()
    plan = SmoothedPlan.from_knots(t, v, r, a)
    assert isinstance(plan, FormationPlan)
    s = plan.sample(t)
    np.testing.assert_allclose(s.values, v, atol=1e-12)
    np.testing.assert_allclose(s.rates, r, atol=1e-10)
    np.testing.assert_allclose(s.accels, a, atol=1e-8)
    assert plan.t0 == t[0] and plan.tf == t[-1]


def test_c2_across_every_interior_knot():
    t, v, r, a = _random_knots(1)
    plan = SmoothedPlan.from_knots(t, v, r, a)
    eps = 1e-7
    left, right = plan.sample(t[1:-1] - eps), plan.sample(t[1:-1] + eps)
    # one-sided limits agree to first order in eps (derivative bounded by the next one)
    np.testing.assert_allclose(left.values, right.values, atol=1e-5)
    np.testing.assert_allclose(left.rates, right.rates, atol=1e-4)
    np.testing.assert_allclose(left.accels, right.accels, atol=1e-3)


def test_matches_scipy_bernstein_hermite_interpolant():
    t, v, r, a = _random_knots(2)
    plan = SmoothedPlan.from_knots(t, v, r, a)
    tq = np.linspace(t[0], t[-1], 997)
    s = plan.sample(tq)
    for j in range(5):
        bp = BPoly.from_derivatives(t, [[v[i, j], r[i, j], a[i, j]] for i in range(t.size)])
        np.testing.assert_allclose(s.values[:, j], bp(tq), atol=1e-10)
        np.testing.assert_allclose(s.rates[:, j], bp(tq, 1), atol=1e-9)
        np.testing.assert_allclose(s.accels[:, j], bp(tq, 2), atol=1e-8)


def test_coefficients_of_the_paper_blend():
    # zero rates and accelerations: x(s) = 10 s^3 - 15 s^4 + 6 s^5 (the paper's beta)
    c = quintic_hermite_coefficients(np.array([2.0]), np.zeros((1, 1)), np.zeros((1, 1)),
                                     np.zeros((1, 1)), np.ones((1, 1)), np.zeros((1, 1)),
                                     np.zeros((1, 1)))
    np.testing.assert_allclose(c[0, :, 0], [0, 0, 0, 10, -15, 6], atol=1e-15)


def test_reproduces_the_paper_schedule_exactly():
    team = Team()
    sched = paper_mixed_schedule(team)
    knots = np.array([0.0, 5.0, 15.0, 25.0, 35.0])
    tq = np.linspace(-2.0, 40.0, 4201)
    ref = sched.sample(tq)
    for plan in (SmoothedPlan.from_plan(sched, knots),
                 SmoothedPlan.from_knots(knots, sched.sample(knots).values, method="zero")):
        s = plan.sample(tq)
        np.testing.assert_allclose(s.values, ref.values, atol=1e-12)
        np.testing.assert_allclose(s.rates, ref.rates, atol=1e-12)
        np.testing.assert_allclose(s.accels, ref.accels, atol=1e-12)


def test_holds_end_values_outside():
    t, v, r, a = _random_knots(3)
    plan = SmoothedPlan.from_knots(t, v)
    s = plan.sample(np.array([t[0] - 5.0, t[-1] + 5.0]))
    np.testing.assert_array_equal(s.values, np.vstack([v[0], v[-1]]))
    assert np.all(s.rates == 0.0) and np.all(s.accels == 0.0)


def test_default_rates_are_the_clamped_cubic_spline():
    t, v, _, _ = _random_knots(4, k=9)
    plan = SmoothedPlan.from_knots(t, v)
    cs = CubicSpline(t, v, axis=0, bc_type="clamped")
    np.testing.assert_allclose(plan.rates, cs(t, 1), atol=1e-12)
    np.testing.assert_allclose(plan.accels[1:-1], cs(t[1:-1], 2), atol=1e-12)
    assert np.all(plan.rates[[0, -1]] == 0.0) and np.all(plan.accels[[0, -1]] == 0.0)
    # interior segments are the spline itself (the quintic through a cubic's data is the cubic)
    tq = np.linspace(t[1], t[-2], 500)
    np.testing.assert_allclose(plan.sample(tq).values, cs(tq), atol=1e-10)
    # and the hold outside joins in C2: rate and acceleration vanish at the ends
    ends = plan.sample(np.array([t[0], t[-1]]))
    np.testing.assert_allclose(ends.rates, 0.0, atol=1e-12)
    np.testing.assert_allclose(ends.accels, 0.0, atol=1e-9)


def test_pchip_rates_keep_monotone_knots_monotone_at_knots():
    t = np.arange(6.0)
    v = np.tile(np.array([0.0, 0.0, 0.1, 0.9, 1.0, 1.0])[:, None], (1, 5))
    plan = SmoothedPlan.from_knots(t, v, method="pchip")
    # PCHIP gives zero slope at the flat knots and non-negative slopes elsewhere
    assert np.all(plan.rates >= 0.0)
    np.testing.assert_allclose(plan.rates[[0, 1, 4, 5]], 0.0, atol=1e-12)
    spline = SmoothedPlan.from_knots(t, v, method="spline")
    tq = np.linspace(0, 5, 2001)
    # the cubic spline overshoots this step-like data, PCHIP's rates much less
    over_spline = spline.sample(tq).values.max() - 1.0
    over_pchip = plan.sample(tq).values.max() - 1.0
    assert over_spline > 0.02
    assert over_pchip < over_spline


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t_knots": [0.0], "values": np.zeros((1, 5))}, "at least 2 knots"),
        ({"t_knots": [0.0, 1.0, 1.0], "values": np.zeros((3, 5))}, "increase strictly"),
        ({"t_knots": [0.0, np.nan], "values": np.zeros((2, 5))}, "non-finite time"),
        ({"t_knots": [0.0, 1.0], "values": np.zeros((2, 4))}, r"expected shape \(2, 5\)"),
        ({"t_knots": [0.0, 1.0], "values": np.full((2, 5), np.inf)}, "non-finite value"),
        ({"t_knots": [0.0, 1.0], "values": np.zeros((2, 5)), "rates": np.zeros((3, 5))},
         r"smoothing.rates: expected shape"),
        ({"t_knots": [0.0, 1.0], "values": np.zeros((2, 5)), "method": "akima"},
         "unknown method 'akima'"),
    ],
)
def test_bad_knots_are_rejected(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SmoothedPlan.from_knots(**kwargs)


# ----------------------------------------------------------------------------------------------
# desired_trajectory
# ----------------------------------------------------------------------------------------------
def test_desired_trajectory_samples_and_defaults():
    team = Team()
    sched = paper_mixed_schedule(team)
    route = StraightRoute(speed=0.3, length=12.0, ramp_s=0.0)  # 40 s, beyond the schedule
    des = desired_trajectory(team, sched, route, dt=0.02)
    assert isinstance(des, DesiredTrajectory)
    assert des.t[0] == 0.0 and des.t[-1] == pytest.approx(40.0)
    assert np.max(np.diff(des.t)) <= 0.02 + 1e-12
    assert des.positions.shape == (des.t.size, 3, 3)
    again = team_motion(team, sched.sample(des.t), route.sample(des.t))
    np.testing.assert_allclose(des.motion.positions, again.positions, atol=1e-12)
    short = desired_trajectory(team, sched, route, dt=0.03, t_end=10.0)
    assert short.t[-1] == pytest.approx(10.0) and np.max(np.diff(short.t)) <= 0.03 + 1e-12


def test_desired_velocity_and_acceleration_include_the_dogs_turning():
    team = Team(interior=((0.2, 0.1),))
    knots = np.array([0.0, 4.0, 9.0, 14.0, 20.0])
    vals = np.tile(team.reference_design(), (5, 1))
    vals[1:4, 0] = [0.8, 0.6, 0.9]
    vals[1:4, 3] = [4.0, 4.3, 4.1]
    plan = SmoothedPlan.from_knots(knots, vals)
    des = desired_trajectory(team, plan, CircleRoute(), dt=0.005)
    p, v, a = des.motion.positions, des.motion.velocities, des.motion.accelerations
    # cross-check the analytic derivatives against finite differences of the positions
    fd_v = np.gradient(p, des.t, axis=0, edge_order=2)
    fd_a = np.gradient(v, des.t, axis=0, edge_order=2)
    np.testing.assert_allclose(v[2:-2], fd_v[2:-2], atol=2e-5)
    np.testing.assert_allclose(a[2:-2], fd_a[2:-2], atol=2e-4)


def test_resampling_without_plan_is_exact_at_samples():
    team = Team()
    sched = paper_mixed_schedule(team)
    route = StraightRoute(speed=0.3, length=10.5)
    des = desired_trajectory(team, sched, route, dt=0.02)
    bare = replace(des, plan=None, route=None)
    tq = des.t[::7]
    f = bare.formation_at(tq)
    np.testing.assert_allclose(f.values, des.formation.values[::7], atol=1e-12)
    d = bare.dog_at(tq)
    np.testing.assert_allclose(d.position, des.dog.position[::7], atol=1e-12)
    # between samples the interpolant stays close to the exact plan (quintic Hermite)
    mid = des.t[100:110] + 0.01
    np.testing.assert_allclose(bare.formation_at(mid).values, sched.sample(mid).values,
                               atol=1e-8)


@pytest.mark.parametrize(("kw", "match"), [({"dt": 0.0}, "desired_trajectory.dt"),
                                            ({"dt": math.nan}, "desired_trajectory.dt"),
                                            ({"t_end": -1.0}, "desired_trajectory.t_end")])
def test_desired_trajectory_rejects_bad_times(kw, match):
    team = Team()
    with pytest.raises(ConfigError, match=match):
        desired_trajectory(team, paper_mixed_schedule(team), StraightRoute(), **kw)


def test_property_exact_at_knots_and_continuous_for_random_knots():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=40, deadline=None)
    @given(st.integers(2, 9), st.integers(0, 10_000),
           st.sampled_from(["spline", "pchip", "zero"]))
    def check(k, seed, method):
        rng = np.random.default_rng(seed)
        t = np.cumsum(rng.uniform(0.05, 3.0, k))
        v = rng.normal(size=(k, 5))
        plan = SmoothedPlan.from_knots(t, v, method=method)
        np.testing.assert_allclose(plan.sample(t).values, v, atol=1e-10)
        if k > 2:
            eps = 1e-8 * np.min(np.diff(t))
            left, right = plan.sample(t[1:-1] - eps), plan.sample(t[1:-1] + eps)
            scale = 1.0 + np.abs(plan.accels).max() + np.abs(plan.rates).max()
            np.testing.assert_allclose(left.rates, right.rates, atol=1e-4 * scale)

    check()
