"""The OMPL peer: validity of states and directed motions, and a search that must succeed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from environments.routes import StraightRoute
from environments.scenario import Scenario
from planner.errors import ConfigError
from planner.model.formation import Team, global_positions
from planner.optimise.limits import narrowest_passable_width
from planner.optimise.sampling import FormationValidity, OMPLSettings, plan

pytest.importorskip("ompl")

TH2, TH3 = 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0


def _gap_scenario(width: float) -> Scenario:
    from environments.generators import narrow_gap

    return narrow_gap(width=width)


def test_states_valid_agrees_with_direct_fcl_checks():
    sc = _gap_scenario(1.8)
    val = FormationValidity(sc, OMPLSettings(clearance_margin_m=0.0))
    rng = np.random.default_rng(3)
    team = sc.team
    X = np.column_stack([rng.uniform(0.0, val.u_end, 300),
                         rng.uniform(team.l_min, team.l0, (300, 2)),
                         rng.uniform(TH2 - 0.6, TH2 + 0.6, 300),
                         rng.uniform(TH3 - 0.6, TH3 + 0.6, 300)])
    got = val.states_valid(X)
    # independent: positions of every drone, FCL distance and the geofence per point
    from planner.optimise.limits import shape_is_admissible

    t = X[:, 0] / val.v_ref
    dog = sc.route.sample(t)
    P = global_positions(team, X[:, 1:], dog.position, dog.heading)
    for k in range(len(X)):
        ok = shape_is_admissible(team, X[k, 1:], tol=0.0)
        if ok:
            d = sc.scene.world.distance(P[k], team.r_drone).distance
            lo, hi = sc.scene.bounds.lower, sc.scene.bounds.upper
            side = np.minimum(P[k][:, :2] - lo[:2], hi[:2] - P[k][:, :2])
            vertical = np.minimum(P[k][:, 2] - lo[2], hi[2] - P[k][:, 2])
            ok = bool(np.all(d >= team.clearance) and np.all(side >= 0.05)
                      and np.all(vertical >= team.r_drone))
        assert got[k] == ok, k
    assert 0 < got.sum() < len(got)


@pytest.mark.parametrize("half_width, valid", [(1.2, True), (1.1, False)])
def test_volume_sides_hold_centres_as_the_nlp_does(half_width, valid):
    """The reference shape's drones 2 and 3 sit 1.25 sin(120 deg) = 1.083 m off the route: a
    side 1.2 m off leaves their centres 0.117 m inside (valid: the NLP's rows and the
    verification ask 0.05 m, not the 0.25 m radius), 1.1 m off only 0.017 m."""
    from environments.scene import Bounds, Scene

    bounds = Bounds(lower=np.array([-3.0, -half_width, 0.0]),
                    upper=np.array([9.0, half_width, 3.0]))
    sc = Scenario(name="walled", scene=Scene(name="walled", bounds=bounds),
                  route=StraightRoute(speed=0.3, length=6.0))
    val = FormationValidity(sc, OMPLSettings())
    team = sc.team
    X = np.array([[f * val.u_end, team.l0, team.l0, TH2, TH3] for f in (0.0, 0.5, 1.0)])
    assert val.states_valid(X).tolist() == [valid] * 3
    # the ceiling is physical: a sphere's radius below it, not the sides' inset
    low = Bounds(lower=np.array([-3.0, -3.0, 0.0]),
                 upper=np.array([9.0, 3.0, team.z_d + 0.2]))
    val_low = FormationValidity(Scenario(name="low", scene=Scene(name="low", bounds=low),
                                         route=StraightRoute(speed=0.3, length=6.0)),
                                OMPLSettings())
    assert not val_low.states_valid(X).any()


def test_motions_are_directed_and_rate_limited():
    sc = Scenario(name="free", scene=None, route=StraightRoute(speed=0.3, length=6.0))
    val = FormationValidity(sc, OMPLSettings(rate_safety=1.0))
    team = sc.team
    ref = np.array([team.l0, team.l0, TH2, TH3])
    a = np.r_[1.0, ref]
    assert val.motion_valid(a, np.r_[1.5, ref])
    assert not val.motion_valid(np.r_[1.5, ref], a)  # backwards in time
    assert not val.motion_valid(a, a)  # standing still in time
    # contracting agent 2 by 0.7 m needs 0.7 / (v_max - 0.3) = 1.0 s of route time
    small = np.r_[0.55, team.l0, TH2, TH3]
    du_needed = 0.7 / (team.v_max - 0.3) * val.v_ref
    assert not val.motion_valid(a, np.r_[1.0 + 0.9 * du_needed, small])
    assert val.motion_valid(a, np.r_[1.0 + 1.1 * du_needed, small])


def test_plan_in_free_space_keeps_the_reference_and_verifies():
    sc = Scenario(name="free", scene=None, route=StraightRoute(speed=0.3, length=3.0))
    res = plan(sc, OMPLSettings(time_budget_s=2.0, seed=1))
    assert res.success and res.status == "ok" and res.planner == "ompl"
    assert res.stats["verified"]
    # the start and goal are the reference shape; nothing forces a deformation
    assert res.knots[0, :4] == pytest.approx([1.25, 1.25, TH2, TH3])
    assert res.knots[-1, :4] == pytest.approx([1.25, 1.25, TH2, TH3])
    assert np.all(np.diff(res.t_knots) > 0.0)


def test_plan_through_a_gap_contracts_and_is_verified():
    sc = _gap_scenario(2.2)
    res = plan(sc, OMPLSettings(time_budget_s=10.0, seed=2))
    assert res.success, res.reason
    vals = res.plan.sample(np.array([20.0])).values[0]
    # with the dog in the gap the team is narrower than the gap allows
    from planner.optimise.limits import shape_width

    assert shape_width(sc.team, vals[:4]) <= 2.2 + 1e-9


def test_gap_narrower_than_the_limit_is_not_solved():
    limit = narrowest_passable_width(Team()).width_m
    sc = _gap_scenario(round(limit - 0.05, 3))
    res = plan(sc, OMPLSettings(time_budget_s=1.0, seed=0))
    assert not res.success
    assert res.status == "infeasible"
    assert "no valid path" in res.reason


@pytest.mark.parametrize("kwargs, match", [
    ({"time_budget_s": 0.0}, "ompl.time_budget_s"),
    ({"planner": "RRTstarX"}, "unknown OMPL planner"),
    ({"theta_span_rad": 4.0}, "ompl.theta_span_rad"),
    ({"rate_safety": 0.5}, "ompl.rate_safety"),
    ({"seed": -1}, "ompl.seed"),
    ({"clearance_margin_m": float("nan")}, "finite"),
])
def test_settings_are_validated(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        OMPLSettings(**kwargs)
