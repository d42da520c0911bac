"""A solver that does not converge is a located "no plan found": the worst constraint of the
best iterate, mapped back to its family, drone, time and place by the transcription's index,
cross-checked against the dense verification; exit 3 through the command."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from environments.generators import narrow_gap
from planner import cli
from planner.model.formation import Team
from planner.model.smoothing import SmoothedPlan
from planner.optimise.constraint_index import ConstraintIndex, worst_constraint
from planner.optimise.limits import narrowest_passable_width
from planner.optimise.nlp import ClearanceModel, NLPOptions, NLPPlanner
from planner.optimise.problem import PlanningProblem
from planner.verification.checks import verify_desired

#: "<family> of q<i> at t = <t> s (dog at x = <x>, y = <y> m): <value> <unit>, needs|at most"
REASON = re.compile(r"the NLP did not converge \(\w+ after \d+ solves\); worst constraint: "
                    r"[\w ]+( of q\d( and q\d)?)? at t = [\d.]+ s \(dog at x = -?[\d.]+, "
                    r"y = -?[\d.]+ m\): -?[\d.e+-]+ \S+, (needs|at most) -?[\d.e+-]+ \S+$")


@pytest.fixture(scope="module")
def planner() -> NLPPlanner:
    return NLPPlanner(NLPOptions(precheck=False, max_iter=1))


def _reference_everywhere(pb: PlanningProblem, planner: NLPPlanner):
    """Workspace and decision vector of the reference shape held at every knot, at rest."""
    tr = planner.transcription(pb)
    wk = planner.work(pb, tr, ClearanceModel(planner.distance_field(pb)))
    values = np.tile(pb.team.reference_design(), (pb.n_knots, 1))
    zero = np.zeros_like(values)
    return tr, wk, values, tr.pack(values, zero, zero, wk.h)


def test_index_names_every_row_as_the_transcription_does(planner: NLPPlanner) -> None:
    pb = PlanningProblem.from_scenario(narrow_gap(width=1.3, route_length=8.0))
    tr = planner.transcription(pb)
    idx = ConstraintIndex.from_transcription(tr)
    assert idx.g_name.shape == (tr.n_g,) and idx.x_name.shape == (tr.n_x,)
    assert all(str(n).startswith("continuity_") for n in idx.g_name[:tr.n_eq])
    # the point-wise rows, point by point, in the transcription's own split of g
    fake = np.arange(tr.n_g, dtype=float)
    for i, row in enumerate(tr.point_constraints(fake)):
        for name, value in row.items():
            assert idx.g_name[int(value)] == name and idx.g_point[int(value)] == i
    # every clearance row's slack is that drone's at that point
    rows = np.flatnonzero(idx.slack_of >= 0)
    assert rows.size == tr.n_points * pb.team.n_agents
    for r in rows[:: max(1, rows.size // 25)]:
        assert idx.x_name[idx.slack_of[r]] == "slack_" + str(idx.g_name[r]).split("_")[1]
        assert idx.x_point[idx.slack_of[r]] == idx.g_point[r]


def test_worst_clearance_matches_the_dense_verification(planner: NLPPlanner) -> None:
    """The reference shape through a 1.30 m gap: both the index and the FCL check find the
    drone inside the wall and agree on who, when and by how much (flat walls: the field is
    exact there up to its resolution)."""
    pb = PlanningProblem.from_scenario(narrow_gap(width=1.3, route_length=8.0))
    tr, wk, values, x = _reference_everywhere(pb, planner)
    worst = worst_constraint(tr, wk, x)
    zero = np.zeros_like(values)
    plan = SmoothedPlan.from_knots(pb.t_knots, values, rates=zero, accels=zero)
    from planner.model.smoothing import desired_trajectory

    report = verify_desired(pb.team, pb.scene, desired_trajectory(pb.team, plan, pb.route,
                                                                  dt=0.02))
    clear = [v for v in report.violations if v.kind == "clearance"]
    deepest = min(v.value for v in clear)
    assert worst.family == "clearance" and worst.name == f"clearance_{worst.agents[0]}"
    assert worst.agents[0] in {v.agents[0] for v in clear if v.value <= deepest + 1e-3}
    assert worst.value == pytest.approx(deepest, abs=pb.field_resolution)
    assert worst.limit == pytest.approx(pb.team.clearance + pb.limits.clearance_margin,
                                        abs=1e-9)
    hit = [v for v in clear if v.agents == worst.agents]
    assert any(v.t_start - pb.knot_spacing <= worst.t <= v.t_end + pb.knot_spacing
               for v in hit)
    # the dog's place is the route's at that time
    dog = pb.route.sample(np.array([worst.t])).position[0]
    assert (worst.x, worst.y) == pytest.approx((dog[0], dog[1]), abs=1e-9)


def test_bound_violation_is_named_by_variable_and_point(planner: NLPPlanner) -> None:
    """The reference shape sits ``length_margin`` above the upper bound of l2 and l3; with
    l3 raised 1 cm more at knot 7, that bound there is the worst, by exactly 1.1 cm."""
    pb = PlanningProblem.from_scenario(narrow_gap(width=3.0, route_length=8.0))
    tr, wk, values, _ = _reference_everywhere(pb, planner)
    l0, e = pb.team.l0, pb.limits.length_margin
    values[7, 1] = l0 + 0.01
    zero = np.zeros_like(values)
    idx = ConstraintIndex.from_transcription(tr)
    worst = worst_constraint(tr, wk, tr.pack(values, zero, zero, wk.h), idx)
    assert worst.name == "bound_value_l3" and worst.family == "bound on l3"
    assert worst.upper and worst.unit == "m"
    assert worst.value == pytest.approx(l0 + 0.01) and worst.limit == pytest.approx(l0 - e)
    assert worst.violation == pytest.approx(0.01 + e)
    assert worst.t == pytest.approx(pb.t_knots[7])
    j = int(np.flatnonzero((idx.x_name == "value_l3")
                           & (idx.x_point == 7 * pb.subsamples))[0])
    assert j == 7 * 3 * tr.n_design + 1  # knot 7's numbers, l3 the second design variable


def test_unconverged_nlp_is_infeasible_with_the_worst_constraint(planner: NLPPlanner) -> None:
    limit = narrowest_passable_width(Team()).width_m
    pb = PlanningProblem.from_scenario(narrow_gap(width=round(limit - 0.06, 2),
                                                  route_length=8.0))
    res = planner.solve(pb)
    assert not res.success and res.status == "infeasible" and res.plan is None
    assert REASON.match(res.reason), res.reason
    w = res.worst_constraint
    assert w is not None and w["violation"] > 1e-6
    assert set(w) >= {"name", "agents", "t", "x", "y", "value", "limit"}
    assert pb.t0 <= w["t"] <= pb.tf
    assert f"t = {w['t']:.1f} s" in res.reason and f"{w['limit']:.3g}" in res.reason


def test_unconverged_nlp_exits_3_through_the_command(tmp_path) -> None:
    out = tmp_path / "plan"
    code = cli.main(["narrow-gap-v0", "--planner", "nlp", "-O", "nlp.max_iter=1",
                     "--out", str(out), "--no-plots", "--quiet"])
    assert code == 3
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "infeasible"
    assert REASON.match(report["reason"]), report["reason"]
    w = report["worst_constraint"]
    assert w["name"] in report["reason"].replace(" ", "_") or w["family"] in report["reason"]
    assert f"x = {w['x']:.2f}, y = {w['y']:.2f} m" in report["reason"]
