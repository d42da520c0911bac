"""The MPC's tracker tube along the route (planner.optimise.tube.RouteTube): tightened by a
predicted shortfall as the NLP's workspace is, and read back by a horizon at its route times."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planner.optimise.tube import RouteTube, tighten_tube, tube_pass


def _workspace(n: int) -> SimpleNamespace:
    return SimpleNamespace(required=np.full(n, 0.12), shape_margin=np.full(n, 0.005),
                           lambda_margin=np.full(n, 0.002), accel=np.full(n, 1.94))


def _check(t_short: float, kind: str, value: float, limit: float, peak_accel: float
           ) -> SimpleNamespace:
    """A predicted tracked flight with one shortfall at ``t_short`` and the drones
    accelerating at ``peak_accel`` (m/s^2) everywhere."""
    t = np.arange(0.0, 30.0 + 1e-9, 0.02)
    acc = np.zeros((t.size, 3, 3))
    acc[..., 0] = peak_accel
    v = SimpleNamespace(trajectory="tracked", kind=kind, t_start=t_short, t_end=t_short,
                        value=value, limit=limit)
    return SimpleNamespace(desired=SimpleNamespace(t=t, motion=SimpleNamespace(
        accelerations=acc)), report=SimpleNamespace(violations=[v]))


def test_an_empty_tube_changes_nothing() -> None:
    tube = RouteTube(np.arange(0.0, 30.0 + 1e-9, 0.25))
    wk = _workspace(5)
    before = {k: getattr(wk, k).copy() for k in vars(wk)}
    assert not tube.active
    tube.apply(wk, np.array([0.0, 5.0, 20.0, 29.0, 40.0]))
    for k, a in before.items():
        np.testing.assert_array_equal(getattr(wk, k), a)


def test_a_shortfall_raises_the_demand_and_limits_acceleration_only_near_it() -> None:
    problem = SimpleNamespace(t_points=np.arange(0.0, 30.0 + 1e-9, 0.25))
    tube = RouteTube(problem.t_points)
    # separation 0.70 m flown against 0.75 m required at t = 20 s; the drones at 1.0 m/s^2
    assert tighten_tube(problem, tube, _check(20.0, "separation", 0.70, 0.75, 1.0), "both")
    assert tube.active
    raised = 0.05 + 0.003                                       # shortfall + the tube's slack
    near = np.abs(problem.t_points - 20.0) <= 0.25 + 1e-9
    np.testing.assert_allclose(tube.shape_margin[near], raised, atol=1e-12)
    np.testing.assert_array_equal(tube.shape_margin[~near], 0.0)
    np.testing.assert_array_equal(tube.required, 0.0)
    np.testing.assert_array_equal(tube.lambda_margin, 0.0)
    # the acceleration over the 3 s before and 0.5 s after, at 0.6 of its peak there
    window = (problem.t_points >= 17.0 - 1e-9) & (problem.t_points <= 20.5 + 1e-9)
    np.testing.assert_allclose(tube.accel[window], 0.6, atol=1e-12)
    assert np.all(np.isinf(tube.accel[~window]))

    # a horizon whose predicted dog reaches route times 10, 19.9, 20, 20.1 and 35 s (past the end)
    wk = _workspace(5)
    tube.apply(wk, np.array([10.0, 19.9, 20.0, 20.1, 35.0]))
    np.testing.assert_allclose(wk.shape_margin, [0.005, 0.005 + raised, 0.005 + raised,
                                                 0.005 + raised, 0.005], atol=1e-12)
    np.testing.assert_allclose(wk.accel, [1.94, 0.6, 0.6, 0.6, 1.94], atol=1e-12)
    np.testing.assert_allclose(wk.required, 0.12, atol=1e-12)

    # a second pass whose every solve fails (the rehearsal's loop) puts the first one back
    seen = []

    def failing(name: str) -> SimpleNamespace:
        seen.append((name, tube.lambda_margin.max()))
        return SimpleNamespace(success=False)

    assert tube_pass(problem, tube, _check(5.0, "lambda2", 0.33, 0.35, 1.0), failing,
                     "tube-2") is None
    assert [n for n, _ in seen] == ["tube-2-both", "tube-2-accel", "tube-2-margins"]
    assert dict(seen)["tube-2-margins"] == pytest.approx(0.02 + 0.003)
    np.testing.assert_array_equal(tube.lambda_margin, 0.0)
    np.testing.assert_allclose(tube.shape_margin[near], raised, atol=1e-12)
    np.testing.assert_allclose(tube.accel[window], 0.6, atol=1e-12)
    assert np.all(np.isinf(tube.accel[~window]))


def test_a_snapshot_puts_the_tube_back_as_it_was() -> None:
    problem = SimpleNamespace(t_points=np.arange(0.0, 30.0 + 1e-9, 0.25))
    tube = RouteTube(problem.t_points)
    empty = tube.snapshot()
    assert tighten_tube(problem, tube, _check(20.0, "lambda2", 0.32, 0.35, 1.0))
    raised = tube.snapshot()
    assert tube.active and np.isfinite(raised["accel"]).any()
    tube.restore(empty)
    assert not tube.active
    tube.restore(raised)
    for k, a in raised.items():
        np.testing.assert_array_equal(getattr(tube, k), a)
    raised["lambda_margin"][:] = 9.0  # a snapshot is a copy, not a view
    assert np.max(tube.lambda_margin) < 9.0


def test_a_predicted_flight_is_ranked_by_its_worst_relative_shortfall() -> None:
    from planner.optimise.mpc import _tracked_shortfall

    def check(*violations: tuple[str, str, float, float]) -> SimpleNamespace:
        return SimpleNamespace(report=SimpleNamespace(violations=[
            SimpleNamespace(trajectory=traj, kind=kind, value=value, limit=limit)
            for traj, kind, value, limit in violations]))

    assert _tracked_shortfall(check()) == 0.0
    # lambda2 0.315 against 0.35 (10 %) is worse than separation 0.72 against 0.75 m (4 %)
    assert _tracked_shortfall(check(("tracked", "lambda2", 0.315, 0.35),
                                    ("tracked", "separation", 0.72, 0.75))) == \
        pytest.approx(0.1)
    # the desired motion's own violations are not the tracker's
    assert _tracked_shortfall(check(("desired", "lambda2", 0.0, 0.35),
                                    ("tracked", "separation", 0.72, 0.75))) == \
        pytest.approx(0.04)
