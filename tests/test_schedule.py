"""The paper's quintic planner and its two built-in experiments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from environments.registry import make, names
from planner.errors import ConfigError, InputError
from planner.model.formation import Team, jacobian, strain_eigenvalues, team_motion
from planner.model.quintic import smoothstep_derivatives
from planner.model.schedule import Phase, PhaseSchedule, paper_mixed_schedule


def test_beta_boundary_conditions():
    b, db, ddb = smoothstep_derivatives(np.array([0.0, 1.0]))
    np.testing.assert_allclose(b, [0.0, 1.0], atol=0)
    np.testing.assert_allclose(db, [0.0, 0.0], atol=0)
    np.testing.assert_allclose(ddb, [0.0, 0.0], atol=0)
    # Interior: strictly increasing, symmetric about 1/2.
    tau = np.linspace(0.001, 0.999, 999)
    b, db, _ = smoothstep_derivatives(tau)
    assert np.all(np.diff(b) > 0) and np.all(db > 0)
    np.testing.assert_allclose(b + b[::-1], 1.0, atol=1e-12)


def test_beta_derivatives_match_finite_differences():
    tau = np.linspace(0.01, 0.99, 99)
    h = 1e-6
    b_p, db_p, _ = smoothstep_derivatives(tau + h)
    b_m, db_m, _ = smoothstep_derivatives(tau - h)
    _, db, ddb = smoothstep_derivatives(tau)
    np.testing.assert_allclose((b_p - b_m) / (2 * h), db, atol=1e-6)
    np.testing.assert_allclose((db_p - db_m) / (2 * h), ddb, atol=1e-5)


def test_schedule_rates_and_accelerations_are_analytic():
    sched = paper_mixed_schedule(Team())
    t = np.linspace(0, 35, 3501)
    s = sched.sample(t)
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(s.values, dt, axis=0)[2:-2], s.rates[2:-2], atol=1e-4)
    np.testing.assert_allclose(np.gradient(s.rates, dt, axis=0)[2:-2], s.accels[2:-2], atol=1e-3)


def test_mixed_run_follows_table_two():
    team = Team()
    s = paper_mixed_schedule(team).sample(np.array([0.0, 5.0, 15.0, 20.0, 25.0, 35.0, 40.0]))
    np.testing.assert_allclose(s.column("l2"), [1.25, 1.25, 0.5, 0.5, 0.5, 1.25, 1.25])
    np.testing.assert_allclose(s.column("l3"), [1.25, 1.25, 0.7, 0.7, 0.7, 1.25, 1.25])
    np.testing.assert_allclose(s.column("theta2"), 2 * math.pi / 3)
    np.testing.assert_allclose(s.column("theta3"), 4 * math.pi / 3)


def test_mixed_scenario_keeps_lambda_and_returns_to_reference():
    sc = make("paper-mixed-v0")
    t = np.arange(0.0, 35.0 + 1e-9, 0.01)
    f = sc.baseline.sample(t)
    Q = jacobian(sc.team, *f.values[:, :4].T)
    lam1, lam2 = strain_eigenvalues(Q)
    assert lam2.min() >= sc.team.lambda_min
    assert lam2.min() == pytest.approx(0.390, abs=1e-3)  # the hold shape (0.5, 0.7)
    m = team_motion(sc.team, f, sc.route.sample(t))
    ref = sc.team.reference_positions()
    dog = sc.route.sample(t[-1:])
    np.testing.assert_allclose(m.positions[-1, 1:3, :2] - dog.position, ref[1:3], atol=1e-12)


def test_hardware_run_is_rigid():
    sc = make("paper-hardware-v0")
    f = sc.baseline.sample(np.linspace(0, 35, 351))
    np.testing.assert_allclose(f.values[:, :2], 1.25)
    np.testing.assert_allclose(f.rates, 0.0, atol=0)


def test_registry_has_both_paper_runs_and_rejects_unknown():
    assert {"paper-hardware-v0", "paper-mixed-v0"} <= set(names())
    with pytest.raises(InputError, match="did you mean 'paper-mixed-v0'"):
        make("paper-mixd-v0")


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Phase(5.0, 5.0, {}), r"phase\.tf: need tf > t0"),
        (lambda: Phase(0.0, 1.0, {"l4": 1.0}), r"unknown design variable 'l4'"),
        (lambda: PhaseSchedule(np.ones(5), (Phase(0, 5), Phase(4, 6)), 10.0),
         r"phases\[1\]\.t0: phase 1 starts at 4"),
        (lambda: PhaseSchedule(np.ones(3), (), 10.0), r"schedule\.initial"),
    ],
)
def test_schedule_validation(build, match):
    with pytest.raises(ConfigError, match=match):
        build()
