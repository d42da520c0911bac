"""Bends: the leader's place at a sharp corner, the NLP there, and each family's own limit."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from benchmarks.families import LimitSpec, build_families
from benchmarks.oracle import ObstacleDistance, OracleSettings
from benchmarks.suite import route_limit
from environments.generators import corridor_turn
from planner.model.formation import Team
from planner.optimise.limits import leader_reason, narrowest_passable_width
from planner.optimise.nlp import Workspace


def _leader_clearance(scenario, t):
    """Agent 1's clearance along the route by the oracle's exact distances (no planner code)."""
    team = scenario.team
    st = scenario.route.sample(t)
    xy = st.position + team.l1_0 * np.column_stack([np.cos(st.heading), np.sin(st.heading)])
    return ObstacleDistance(scenario.scene, team.z_d)(xy) - team.r_drone


@pytest.mark.parametrize("width, refused", [(1.8, True), (1.9, False)])
@pytest.mark.parametrize("outlines", [True, False])
def test_leader_reason_agrees_with_the_oracles_distances(width, refused, outlines, monkeypatch):
    """With the planar outlines' bounds (FCL only near the walls) and without them (FCL at
    every sample), the same verdict and place."""
    sc = corridor_turn(width=width)
    if not outlines:
        monkeypatch.setattr(type(sc.scene.world), "planar_lower_bounds",
                            lambda self, *a, **k: None)
    t = np.arange(0.0, sc.route.duration, 0.05)
    exact = float(np.min(_leader_clearance(sc, t)))
    assert (exact < sc.team.clearance) == refused
    why = leader_reason(sc.scene, sc.route, sc.team, 0.0, sc.route.duration)
    assert bool(why) == refused
    if refused:
        assert "agent 1" in why and "x = 7.5" in why and "needs 0.10 m" in why
        # the clearance it names is the exact one, to a few mm (sampling)
        named = float(why.split(" passes ")[1].split(" m ")[0])
        assert named == pytest.approx(exact, abs=3e-3)


def test_leader_demand_is_what_the_route_gives_it():
    team = Team()
    floor = team.min_obstacle_distance
    wk = SimpleNamespace(required=np.full(3, floor + 0.04), problem=SimpleNamespace(team=team))
    d = np.array([[floor + 0.10, floor + 0.01, floor],      # leader roomy: full demand
                  [floor + 0.02, floor + 0.30, floor],      # leader short of the margin
                  [floor - 0.05, floor + 0.30, floor]])     # leader below the bare need
    req = Workspace.drone_required(wk, d)
    assert req[:, 1:] == pytest.approx(np.full((3, 2), floor + 0.04))
    assert req[:, 0] == pytest.approx([floor + 0.04, floor + 0.02, floor])
    # the homotopy's relaxation scales both the demand and the floor
    half = Workspace.drone_required(wk, d * 0.4, 0.5)
    assert half[:, 1] == pytest.approx(np.full(3, 0.5 * (floor + 0.04)))
    assert half[:, 0] == pytest.approx([0.4 * (floor + 0.10), 0.5 * floor, 0.5 * floor])


def test_straight_gap_route_limit_is_the_narrowest_passable_width():
    # a gap long enough to hold the whole team at once: the route limit must be the analytic
    # straight-gap bound (a short wall lets the team pass a little narrower, one drone at a time)
    spec = LimitSpec("narrow-gap-v0", "width",
                     ({"offset": 0.0, "gap_length": 3.0, "route_length": 7.0},))
    got = route_limit(spec, 1.44, 1.48, tol_m=0.004,
                      settings=OracleSettings(n_length=19, angle_step_deg=5.0, dt_s=0.8))
    want = narrowest_passable_width(Team()).width_m
    assert got["limit_pointwise_m"] == pytest.approx(want, abs=0.008)
    # linked through time on the oracle's grid: at most ~0.02 m pessimistic
    assert want - 0.004 <= got["limit_m"] <= want + 0.025
    assert not got["limit_at_lo"]


def test_corridor_turn_limit_is_set_by_the_leader():
    # the leader's exact clearance crosses the requirement between 1.80 and 1.90 m
    spec = LimitSpec("corridor-turn-v0", "width", ({"leg": 5.0, "entry": 2.0},))
    coarse = OracleSettings(n_length=13, angle_step_deg=8.0, dt_s=0.6)
    got = route_limit(spec, 1.78, 1.96, tol_m=0.01, settings=coarse)
    team = Team()

    def leader_short(w):
        sc = corridor_turn(width=w, leg=5.0, entry=2.0)
        t = np.arange(0.0, sc.route.duration, 0.05)
        return float(np.min(_leader_clearance(sc, t))) < team.clearance

    pw = got["limit_pointwise_m"]
    assert leader_short(pw - 0.015) and not leader_short(pw + 0.015)
    assert pw <= got["limit_m"] < 1.95


def test_every_width_family_has_a_route_limit_spec():
    lim = {o: narrowest_passable_width(Team(), o).width_m for o in (0.0, 0.1, 0.2, 0.3)}
    fams = {f.name: f for f in build_families(False, lim)}
    for name in ("narrow-gap-centred", "narrow-gap-offset-0.2", "corridor-turn", "slalom",
                 "pillar-forest"):
        assert fams[name].limit_spec is not None, name
    assert fams["pillar-forest"].limit_spec.variants == ({"seed": 0}, {"seed": 1}, {"seed": 2})
    assert fams["depot"].limit_spec is None


def test_nlp_plans_the_corridor_turn_where_fixed_theta_passes():
    """1.9 m: the fixed-theta schedule's narrowest pass in the suite; the NLP's plan, re-planned
    by the pipeline's loop when the tracked flight falls short (there it does: q3 by 0.024 m,
    and the grown margin used to be demanded of the leader too), is verified desired and
    tracked."""
    from planner import pipeline

    sc = corridor_turn(width=1.9)  # the suite's scene
    flights = {}
    for planner in ("nlp",):
        registry = pipeline.builtin_registry()

        def attempt(settings, planner=planner, registry=registry):
            res = pipeline.plan(sc, planner, registry=registry, settings=settings)
            if res.plan is None or not res.success:
                return pipeline.Flown((res, None))
            des = pipeline.desired_trajectory(sc, res)
            rep = pipeline.verify(sc.team, sc.scene, des,
                                  pipeline.track(des, sc.team, "px4", seed=0))
            return pipeline.Flown((res, rep), None if rep.ok else rep, "short")

        settings = registry.settings(planner, {})
        flights[planner], _ = pipeline.plan_and_fly(planner, settings, attempt,
                                                    registry=registry)
    res, rep = flights["nlp"]
    assert res.success, res.reason
    assert rep is not None and rep.ok and not rep.violations
