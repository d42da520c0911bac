"""Smooth starts and stops by default: what reaches PX4 stays within v_max and a_max."""

from __future__ import annotations

import numpy as np

import planner
from environments.generators import narrow_gap
from environments.routes import DEFAULT_RAMP_S, StraightRoute, WaypointRoute
from planner.io.export.px4 import read_px4_csv


def test_routes_ramp_by_default() -> None:
    assert DEFAULT_RAMP_S > 0.0
    for route in (StraightRoute(), WaypointRoute(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]]))):
        s = route.sample(np.array([0.0, route.duration]))
        np.testing.assert_allclose(s.velocity, 0.0, atol=1e-12)  # at rest at both ends
        # the quintic ramp's peak acceleration, 1.875 v / ramp_s
        tt = np.linspace(0.0, route.duration, 4001)
        acc = np.hypot(*route.sample(tt).acceleration.T)
        assert acc.max() <= 1.875 * 0.3 / DEFAULT_RAMP_S + 1e-9


def test_exported_setpoints_stay_within_the_drone_limits(tmp_path) -> None:
    # A gap the paper's schedule passes (it contracts the team around it), default route.
    sc = narrow_gap(width=2.2, route_length=6.0)
    out = planner.run(sc, tmp_path / "plan", planner="quintic", plots=False, export="px4")
    assert out.status == "ok", out.report["reason"]
    team = sc.team
    files = sorted((tmp_path / "plan" / "export" / "px4").glob("q*_trajectory_setpoint.csv"))
    assert len(files) == team.n_agents
    for f in files:
        sp = read_px4_csv(f)
        t = sp["timestamp"] * 1e-6
        v = np.hypot(sp["velocity"][:, 0], sp["velocity"][:, 1])
        a = np.hypot(sp["acceleration"][:, 0], sp["acceleration"][:, 1])
        # float32 in the message: allow its rounding
        assert v.max() <= team.v_max * (1 + 1e-6) and a.max() <= team.a_max * (1 + 1e-6)
        np.testing.assert_allclose(v[[0, -1]], 0.0, atol=1e-4)  # take off and land at rest
        # and no velocity step hides between setpoints: finite differences agree
        dv = np.hypot(*np.diff(sp["velocity"][:, :2], axis=0).T) / np.diff(t)
        assert dv.max() <= team.a_max
