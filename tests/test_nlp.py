"""The NLP planner: the Hermite transcription, validation, and plans through narrow gaps.

Solves are the slow part; one planner (and so one build per knot count) is shared by the module
and the narrow-gap route is shortened to 8 m (27 s) so each solve stays a few seconds.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from environments.generators import narrow_gap
from environments.routes import StraightRoute
from environments.scene import Bounds
from planner.errors import ConfigError
from planner.model.formation import (
    Team,
    enclosure_margin,
    jacobian,
    pairwise_separations,
    strain_eigenvalues,
    team_motion,
)
from planner.model.smoothing import SmoothedPlan
from planner.optimise.limits import fixed_theta_width, narrowest_passable_width
from planner.optimise.nlp import (
    ClearanceModel,
    NLPOptions,
    NLPPlanner,
    Transcription,
    fence_implied,
    hermite_basis,
    hermite_jerk_basis,
    initial_guess,
    knots_by_need,
    solve,
)
from planner.optimise.problem import CostWeights, Limits, PlanningProblem
from planner.results import PlanResult

ROUTE_M = 8.0


@pytest.fixture(scope="module")
def planner() -> NLPPlanner:
    return NLPPlanner(NLPOptions())


def gap_problem(width: float, offset: float = 0.0) -> tuple[PlanningProblem, dict]:
    sc = narrow_gap(width=width, offset=offset, route_length=ROUTE_M)
    return PlanningProblem.from_scenario(sc), sc.metadata


def box_distance(xy: np.ndarray, meta: dict) -> np.ndarray:
    """Exact distance, m, from points (..., 2) to the two walls of a narrow gap (walls span
    the whole height and reach past the flight volume), independent of FCL and the field."""
    x0, x1 = meta["wall_x"]
    lo, hi = meta["gap_y"]
    x, y = xy[..., 0], xy[..., 1]
    dx = np.maximum(np.maximum(x0 - x, x - x1), 0.0)
    d_lower = np.hypot(dx, np.maximum(y - lo, 0.0))  # wall below y = lo
    d_upper = np.hypot(dx, np.maximum(hi - y, 0.0))  # wall above y = hi
    return np.minimum(d_lower, d_upper)


# ----------------------------------------------------------------------------------------------
# the quintic Hermite segment
# ----------------------------------------------------------------------------------------------
def test_hermite_basis_end_conditions() -> None:
    B, dB, ddB = hermite_basis(np.array([0.0, 1.0]))
    np.testing.assert_allclose(B, [[1, 0, 0, 0, 0, 0], [0, 0, 0, 1, 0, 0]], atol=1e-14)
    np.testing.assert_allclose(dB, [[0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 1, 0]], atol=1e-14)
    np.testing.assert_allclose(ddB, [[0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 1]], atol=1e-14)


def test_hermite_basis_matches_smoothed_plan() -> None:
    rng = np.random.default_rng(3)
    t = np.array([0.0, 0.5, 1.0])
    v, r, a = rng.normal(size=(3, 5)), rng.normal(size=(3, 5)), rng.normal(size=(3, 5))
    plan = SmoothedPlan.from_knots(t, v, rates=r, accels=a)
    tau = np.linspace(0.0, 1.0, 7)
    B, dB, ddB = hermite_basis(tau)
    h = 0.5
    data = np.stack([v[1], h * r[1], h * h * a[1], v[2], h * r[2], h * h * a[2]])
    s = plan.sample(0.5 + h * tau)
    np.testing.assert_allclose(B @ data, s.values, atol=1e-12)
    np.testing.assert_allclose(dB @ data / h, s.rates, atol=1e-11)
    np.testing.assert_allclose(ddB @ data / h**2, s.accels, atol=1e-10)


def test_hermite_jerk_basis_is_derivative_of_acceleration_basis() -> None:
    tau = np.linspace(0.05, 0.95, 5)
    eps = 1e-6
    fd = (hermite_basis(tau + eps)[2] - hermite_basis(tau - eps)[2]) / (2 * eps)
    np.testing.assert_allclose(hermite_jerk_basis(tau), fd, atol=1e-6)


# ----------------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------------
ROUTE = StraightRoute(length=3.0, ramp_s=0.0)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"tf": 0.0}, "need tf > t0"),
    ({"knot_spacing": 0.0}, "problem.knot_spacing: must be > 0"),
    ({"knot_spacing": 6.0}, "must be <= 5 s"),
    ({"subsamples": 0}, "problem.subsamples: must be in"),
    ({"subsamples": 2.5}, "expected an integer"),
    ({"initial": [1.0, 1.0, 2.0]}, "expected 5 finite values"),
    ({"initial": [2.0, 1.0, 2.0, 4.0, 1.5]}, "l2 and l3 must be in"),
    ({"initial": [1.0, 1.0, 4.0, 2.0, 1.5]}, "need theta2 < theta3"),
    ({"field_resolution": 1.0}, "must be <= 0.5 m"),
    ({"team": "team"}, "expected a Team"),
    ({"limits": {}}, "expected Limits"),
    ({"weights": 1.0}, "expected CostWeights"),
    ({"free_altitude": True, "initial": [1.25, 1.25, 2.0, 4.0, 5.0]}, "outside \\[z_min"),
    ({"knot_times": [0.0]}, "problem.knot_times: expected at least two finite times"),
    ({"knot_times": [0.0, 5.0, 4.0, 10.0]}, "problem.knot_times: must be strictly increasing"),
    ({"knot_times": [0.5, 10.0]}, r"must run from t0 = 0 s to tf = 10 s, got 0.5 \.\. 10 s"),
    ({"knot_times": [0.0, 10.0]}, "knots more than 5 s apart"),
    ({"knot_times": "soon"}, "problem.knot_times: expected a sequence of times"),
])
def test_problem_rejects_bad_fields(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        PlanningProblem(route=ROUTE, **kwargs)


def test_problem_refuses_a_knot_grid_larger_than_the_machine(monkeypatch) -> None:
    """A fine knot spacing on a 10 s route is refused before anything is built, against the
    memory the machine has (here a 1 GiB budget: 488 s of route, 977 knots at 0.5 s)."""
    from environments import resources

    monkeypatch.setattr(resources, "machine_limits", lambda: resources.ResourceLimits(2**30))
    assert resources.ResourceLimits(2**30).max_knots == 977
    PlanningProblem(route=ROUTE, knot_spacing=0.0125)  # 801 knots over 10 s: within it
    with pytest.raises(ConfigError, match=r"problem.knot_spacing: 10001 knots over 10.0 s at "
                                          r"0.001 s spacing; this machine accepts at most 977"):
        PlanningProblem(route=ROUTE, knot_spacing=0.001)


def test_problem_rejects_non_route() -> None:
    with pytest.raises(ConfigError, match="problem.route: expected a dog route"):
        PlanningProblem(route=object())


@pytest.mark.parametrize(("cls", "kwargs", "match"), [
    (CostWeights, {"length": -1.0}, "weights.length: must be >= 0"),
    (CostWeights, {"rate": "x"}, "expected a number"),
    (Limits, {"speed_fraction": 1.5}, "limits.speed_fraction: must be in"),
    (Limits, {"theta_gap_min": 0.0}, "limits.theta_gap_min: must be > 0"),
    (Limits, {"z_min": 2.0, "z_max": 1.0}, "need z_max > z_min"),
    (Limits, {"margin": float("nan")}, "finite"),
    (NLPOptions, {"solver": "snopt"}, "unknown solver 'snopt'"),
    (NLPOptions, {"hessian": "bfgs"}, "unknown hessian"),
    (NLPOptions, {"max_iter": 0}, "nlp.max_iter: must be >= 1"),
    (NLPOptions, {"max_refinements": -1}, "non-negative integer"),
    (NLPOptions, {"verify_dt": 0.05}, "must be <= 0.02 s"),
    (NLPOptions, {"tol": 0.0}, "nlp.tol: must be a positive number"),
    (NLPOptions, {"start_tol": float("inf")}, "nlp.start_tol: must be a positive number"),
    (NLPOptions, {"open_spacing": 6.0}, "nlp.open_spacing: must be <= 5 s"),
    (NLPOptions, {"open_clearance": -0.1}, "nlp.open_clearance: must be >= 0"),
    (NLPOptions, {"first_subsamples": -1}, "nlp.first_subsamples: expected a non-negative"),
    (NLPOptions, {"first_subsamples": 1.5}, "nlp.first_subsamples: expected a non-negative"),
    (NLPOptions, {"dense_subsamples": -1}, "nlp.dense_subsamples: expected a non-negative"),
    (NLPOptions, {"first_try_width_ratio": 0.9}, "nlp.first_try_width_ratio: must be a finite"),
    (NLPOptions, {"first_try_width_ratio": "x"}, "nlp.first_try_width_ratio: must be a finite"),
    (NLPOptions, {"fence_rows": "never"},
     "nlp.fence_rows: unknown fence_rows 'never', expected needed or always"),
    (NLPOptions, {"ipopt": ["linear_solver"]}, "nlp.ipopt: expected a mapping"),
    (NLPOptions, {"ipopt": {"tol": 1e-6}}, "nlp.ipopt: 'tol' has its own option: nlp.tol"),
    (NLPOptions, {"ipopt": {"mu_init": True}}, "takes a string or a finite number"),
    (NLPOptions, {"ipopt": {"no_such_option": 1}},
     "nlp.ipopt: IPOPT refused .*No such IPOPT option: no_such_option"),
    (NLPOptions, {"ipopt": {"linear_solver": "nonsense"}}, "nlp.ipopt: IPOPT refused"),
    (NLPOptions, {"ipopt": {"mumps_pivot_order": 5}, "solver": "sqpmethod"},
     "IPOPT options need nlp.solver ipopt"),
])
def test_settings_reject_bad_values(cls: type, kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        cls(**kwargs)


def test_grid_and_guess_shapes() -> None:
    pb = PlanningProblem(route=ROUTE, knot_spacing=0.4, subsamples=3)
    assert pb.n_knots == 26  # 10 s / 0.4 s + 1
    assert pb.t_points.size == 25 * 3 + 1
    assert pb.t_knots[1] - pb.t_knots[0] == pytest.approx(0.4)
    v, r, a = initial_guess(pb)
    assert v.shape == r.shape == a.shape == (26, 5)
    np.testing.assert_allclose(v, np.tile(pb.team.reference_design(), (26, 1)))
    with pytest.raises(ConfigError, match="initial_guess.mode: unknown mode"):
        initial_guess(pb, mode="best")


def test_explicit_knot_times_set_the_grid_and_its_points() -> None:
    pb = PlanningProblem(route=ROUTE, knot_times=[0.0, 0.5, 1.0, 4.0, 7.0, 10.0], subsamples=3)
    assert pb.n_knots == 6
    np.testing.assert_allclose(pb.knot_intervals, [0.5, 0.5, 3.0, 3.0, 3.0])
    np.testing.assert_allclose(pb.t_points[:7], [0.0, 1 / 6, 1 / 3, 0.5, 2 / 3, 5 / 6, 1.0])
    np.testing.assert_allclose(pb.t_points[7:], [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0])


def test_lifted_points_reproduce_a_quintic_on_uneven_knots() -> None:
    """A quintic in t is its own quintic Hermite interpolant on any knots: the points packed
    between uneven knots, and the graph's lifting equalities with each interval's own h, are
    exact for it (analytic values, rates and accelerations at the knots)."""
    pb = PlanningProblem(route=ROUTE, knot_times=[0.0, 0.4, 1.9, 2.2, 6.0, 10.0])
    tr = Transcription(pb.team, pb.n_knots, pb.subsamples, 4, pb.limits, pb.weights,
                       NLPOptions(), cache=None)
    c = np.array([1.0, 0.3, -0.05, 0.004, -2e-4, 4e-6])
    poly = np.polynomial.Polynomial(c)

    def design(t: np.ndarray, der: int) -> np.ndarray:
        out = np.zeros((t.size, 5))
        out[:, :4] = poly.deriv(der)(t)[:, None] * np.array([1.0, 0.5, 0.2, 0.1])
        return out

    tk, tp = pb.t_knots, pb.t_points
    x = tr.pack(design(tk, 0), design(tk, 1), design(tk, 2), pb.knot_intervals)
    q, r, a = tr.point_values(x, pb.team.z_d)
    np.testing.assert_allclose(q[:, :4], design(tp, 0)[:, :4], atol=1e-12)
    np.testing.assert_allclose(r[:, :4], design(tp, 1)[:, :4], atol=1e-12)
    np.testing.assert_allclose(a[:, :4], design(tp, 2)[:, :4], atol=1e-12)
    P, N = tp.size, pb.team.n_agents
    p = tr.parameters(pb.knot_intervals, pb.team.reference_design(),
                      np.zeros((P, 10)) + [0, 0, 1, 0, 0, 0, 0, 0, 0, 0], np.ones(P),
                      np.ones(P), np.zeros(P), np.zeros(P), np.zeros((P, N, 3)),
                      np.r_[-1e3, -1e3, 0.0, 1e3, 1e3, 10.0])
    lifting = np.asarray(tr.constraint_function()(x, p)).ravel()[:tr.n_eq]
    assert np.max(np.abs(lifting)) < 1e-12
    # the uniform spacing is a wrong one here: the same points then miss the lifting
    p_uniform = p.copy()
    p_uniform[-(pb.n_knots - 1):] = 2.0
    assert np.max(np.abs(np.asarray(tr.constraint_function()(x, p_uniform)).ravel()
                         [:tr.n_eq])) > 1e-3
    # the cost with only the jerk weight: the integral of the squared jerk, exactly
    jerk_only = CostWeights(length=0.0, spread=0.0, rotation=0.0, rate=0.0, accel=0.0,
                            jerk=1.0)
    tj = Transcription(pb.team, pb.n_knots, pb.subsamples, 4, pb.limits, jerk_only,
                       NLPOptions(), cache=None)
    nlp = tj.graph()
    f = float(ca.Function("f", [nlp["x"], nlp["p"]], [nlp["f"]])(x, p))
    sq = poly.deriv(3) ** 2 * float(np.sum(np.array([1.0, 0.5, 0.2, 0.1]) ** 2))
    assert f == pytest.approx(sq.integ()(pb.tf) - sq.integ()(pb.t0), rel=1e-10)


def test_knots_by_need_are_dense_near_the_gap_and_sparse_in_the_open() -> None:
    sc = narrow_gap(width=1.6, route_length=30.0)
    pb = PlanningProblem.from_scenario(sc)
    model = ClearanceModel(NLPPlanner(NLPOptions()).distance_field(pb))
    tk = knots_by_need(pb, model, 1.5, 0.3)
    grid = pb.t_knots
    assert tk[0] == grid[0] and tk[-1] == grid[-1] and np.all(np.diff(tk) > 0)
    assert np.max(np.diff(tk)) <= 1.5 + 1e-9
    assert tk.size < 0.8 * grid.size
    # where the reference shape comes near the walls (the oracle here: the analytic box
    # distance, not the field), every knot of the uniform grid within the pad is kept
    ts = np.arange(pb.t0, pb.tf, 0.05)
    from planner.optimise.nlp import dog_parameters, drone_xy

    xy = drone_xy(pb.team, np.tile(pb.team.reference_design(), (ts.size, 1)),
                  dog_parameters(pb.route.sample(ts)))
    near = ts[np.min(box_distance(xy, sc.metadata), axis=1) < 0.5]
    assert near.size
    must = grid[(grid >= near.min() - 1.0) & (grid <= near.max() + 1.0)]
    assert np.all(np.min(np.abs(must[:, None] - tk[None, :]), axis=1) < 1e-9)
    # no sparse spacing asked for, or one no wider than the grid's: the uniform grid
    np.testing.assert_array_equal(knots_by_need(pb, model, 0.0, 0.3), grid)
    np.testing.assert_array_equal(knots_by_need(pb, model, pb.knot_spacing, 0.3), grid)


def test_knots_by_need_plan_matches_the_uniform_plan() -> None:
    """A gap at 1.1 x the limit on a 30 s route: the plan on knots by need passes the dense
    verification like the uniform one, with fewer knots and a cost within 3 %."""
    sc = narrow_gap(width=1.6, route_length=30.0)
    pb = PlanningProblem.from_scenario(sc)
    by_need = NLPPlanner(NLPOptions()).solve(pb)
    uniform = NLPPlanner(NLPOptions(open_spacing=0.0)).solve(pb)
    assert by_need.success and uniform.success
    assert by_need.stats["knots"] < uniform.stats["knots"] == pb.n_knots
    assert by_need.stats["uniform_knots"] == pb.n_knots and "uniform_knots" not in uniform.stats
    assert by_need.t_knots.size == by_need.stats["knots"]
    assert by_need.stats["objective"] == pytest.approx(uniform.stats["objective"], rel=0.03)
    ts = np.arange(pb.t0, pb.tf, 0.01)
    for res in (by_need, uniform):
        motion = team_motion(pb.team, res.plan.sample(ts), pb.route.sample(ts))
        d = box_distance(motion.positions[..., :2], sc.metadata)
        assert d.min() >= pb.team.min_obstacle_distance - 1e-3


def test_a_loose_first_solve_gives_the_plan_of_a_tight_one() -> None:
    """The first solve that the steady stage solves again from, at ``start_tol`` 1e-2 against
    the full tolerance: it stops earlier, still feasible to 1e-6, and the re-solve ends at
    the same plan (verdict, cost within 1 %, the walls' exact distance kept)."""
    pb, meta = gap_problem(1.6)
    loose = NLPPlanner(NLPOptions()).solve(pb)
    tight = NLPPlanner(NLPOptions(start_tol=NLPOptions().tol)).solve(pb)
    assert loose.success and tight.success
    first = [r.stats["attempts"][0] for r in (loose, tight)]
    assert [a["name"] for a in first] == ["guess-fit-1"] * 2
    assert first[0]["iterations"] < first[1]["iterations"]
    assert max(a["max_violation"] for a in first) <= 1e-6
    assert loose.stats["attempts"][1]["name"].startswith("steady")  # it was solved again
    assert loose.stats["objective"] == pytest.approx(tight.stats["objective"], rel=0.01)
    ts = np.arange(pb.t0, pb.tf, 0.01)
    motion = team_motion(pb.team, loose.plan.sample(ts), pb.route.sample(ts))
    d = box_distance(motion.positions[..., :2], meta)
    assert d.min() >= pb.team.min_obstacle_distance - 1e-3
    # the summary's smallest clearance is the exact one (the loop's one check of the plan)
    from planner.model.smoothing import desired_trajectory
    from planner.verification.checks import verify_desired

    exact = verify_desired(pb.team, pb.scene, desired_trajectory(pb.team, loose.plan, pb.route))
    assert loose.stats["verification"]["min_clearance_m"] == pytest.approx(
        exact.min_clearance_m, abs=1e-12)


def test_transcriptions_of_one_planner_share_their_point_functions() -> None:
    """Two knot counts of one planner share the per-point functions (built once); a
    transcription built on its own evaluates the same constraints at the same point."""
    pl = NLPPlanner(NLPOptions(), solver_cache=None, knot_buckets=0)
    a = pl.transcription(PlanningProblem(route=ROUTE, knot_spacing=0.5))
    b = pl.transcription(PlanningProblem(route=ROUTE, knot_spacing=0.4))
    assert a.n_knots != b.n_knots
    assert a._fn is b._fn and a.g_names == b.g_names
    alone = Transcription(a.team, a.n_knots, a.subsamples, a.n_design, a.limits, a.weights,
                          a.options, a.fence)
    assert alone._fn is not a._fn and alone.g_names == a.g_names
    rng = np.random.default_rng(3)
    args = [rng.normal(size=f.size1_in(i)) for f in (a._fn["point_g"],)
            for i in range(f.n_in())]
    np.testing.assert_array_equal(np.asarray(alone._fn["point_g"](*args)),
                                  np.asarray(a._fn["point_g"](*args)))


def _reach_margins(pb: PlanningProblem) -> np.ndarray:
    """Least distance, m, from the dog (route sampled every 0.01 s) to each of the flight
    volume's sides (xmin, ymin, xmax, ymax), less the team's reach and the rows' inset: what
    decides whether a wall can bind."""
    from planner.optimise.problem import FENCE_INSET_M

    pos = pb.route.sample(np.arange(0.0, pb.route.duration + 1e-9, 0.01)).position[:, :2]
    lo, hi = pb.scene.bounds.lower[:2], pb.scene.bounds.upper[:2]
    team = pb.team
    return np.min(np.c_[pos - lo, hi - pos], axis=0) - max(team.l1_0, team.l0) - FENCE_INSET_M


def _moved_fence(pb: PlanningProblem, ymax: float) -> PlanningProblem:
    b = pb.scene.bounds
    return replace(pb, scene=replace(pb.scene, bounds=Bounds(
        b.lower, np.r_[b.upper[0], ymax, b.upper[2]])))


def test_fence_rows_are_left_out_only_where_the_reach_keeps_inside_the_volume() -> None:
    """The volume's rows cannot bind where the team's reach around the route keeps inside
    it: the NLP then leaves them out; a side moved within that reach brings them back, and
    ``always`` keeps them."""
    pb, _ = gap_problem(2.4)
    margins = _reach_margins(pb)
    margin, m_ymax = float(margins.min()), float(margins[3])
    assert margin > 0.1  # the premise: the gap scene's volume is far from the route
    pl = NLPPlanner(NLPOptions(), solver_cache=None, knot_buckets=0)
    assert fence_implied(pb)
    assert not any(n.startswith("fence_") for n in pl.transcription(pb).g_names)
    ymax = pb.scene.bounds.upper[1]
    for shift, implied in ((m_ymax - 0.05, True), (m_ymax + 0.05, False)):
        moved = _moved_fence(pb, ymax - shift)
        assert fence_implied(moved) is implied
        names = pl.transcription(moved).g_names
        assert sum(n.startswith("fence_") for n in names) == (0 if implied else 4 * 3)
    always = NLPPlanner(NLPOptions(fence_rows="always"), solver_cache=None, knot_buckets=0)
    assert sum(n.startswith("fence_") for n in always.transcription(pb).g_names) == 12


def test_a_plan_without_the_fence_rows_is_the_plan_with_them(planner: NLPPlanner) -> None:
    """Leaving out rows that cannot bind changes the plan only by the solver's tolerance, and
    every drone keeps inside the volume (checked here from the drones' positions)."""
    pb, meta = gap_problem(2.4)
    without = planner.solve(pb)
    kept = NLPPlanner(NLPOptions(fence_rows="always")).solve(pb)
    assert without.success and kept.success, (without.reason, kept.reason)
    assert without.stats["fence_rows"] is False and kept.stats["fence_rows"] is True
    assert without.stats["n_constraints"] < kept.stats["n_constraints"]
    assert without.stats["objective"] == pytest.approx(kept.stats["objective"], rel=0.02)
    t = np.arange(0.0, pb.tf + 1e-9, 0.01)
    P = team_motion(pb.team, without.plan.sample(t), pb.route.sample(t)).positions[..., :2]
    lo, hi = pb.scene.bounds.lower[:2], pb.scene.bounds.upper[:2]
    assert float(np.min(np.minimum(P - lo, hi - P))) >= pb.team.r_drone
    margins = independent_check(pb, without.plan, meta)
    assert min(margins.values()) >= -1e-6, margins


def test_narrowest_guess_fits_the_offset_passage_not_its_mirror() -> None:
    # The dog walks 0.15 m off the gap's centre line: the "narrowest" guess must take the
    # shape for that side (offset = (right - left) / 2), which clears both walls, and not the
    # mirrored one, which pushes a drone ~0.3 m towards the nearer wall.
    from planner.optimise.limits import route_passages

    pb, meta = gap_problem(1.70, 0.15)
    field = pb.scene.distance_field(pb.team.z_d, region=(-1.0, -3.0, 9.0, 3.0), resolution=0.05)
    passages = route_passages(pb.scene, pb.route, pb.team, z=pb.team.z_d)
    v, _, _ = initial_guess(pb, passages, ClearanceModel(field), mode="narrowest")
    x0, x1 = meta["wall_x"]
    dog = pb.route.sample(pb.t_knots)
    inside = (dog.position[:, 0] > x0) & (dog.position[:, 0] < x1)
    assert inside.any()
    motion = team_motion(pb.team, SmoothedPlan.from_knots(pb.t_knots, v).sample(pb.t_knots),
                         dog)
    clearance = box_distance(motion.positions[inside][..., :2], meta)
    # the guess is the narrowest shape of the model (no margin): it clears the walls
    assert clearance.min() >= pb.team.min_obstacle_distance - 0.01, clearance.min()


def test_solve_rejects_planner_with_other_options(planner: NLPPlanner) -> None:
    with pytest.raises(ConfigError, match="nlp.options"):
        solve(PlanningProblem(route=ROUTE), NLPOptions(tol=1e-3), planner)


def test_clearance_model_is_tangent_to_the_field() -> None:
    pb, meta = gap_problem(1.6)
    field = pb.scene.distance_field(pb.team.z_d, region=(3.0, -3.0, 9.0, 3.0), resolution=0.05)
    model = ClearanceModel(field)
    xy = np.array([[[4.0, 0.0], [6.0, 1.2]]])
    lin = model.linearise(xy, np.zeros(1))
    d, _ = model.evaluate(xy)
    # the model equals the field at the linearisation point and the exact distance there
    np.testing.assert_allclose(lin[..., 0] + np.sum(lin[..., 1:] * xy, -1), d, atol=1e-9)
    np.testing.assert_allclose(d, box_distance(xy, meta), atol=0.01)


def test_clearance_model_is_scipys_bilinear_interpolation_with_extrapolation() -> None:
    """The model's array-indexed interpolation against SciPy's RegularGridInterpolator of the
    same node data (distance and its central-difference gradient): equal inside the grid, at
    its nodes and corners, and in the linear extrapolation beyond it."""
    from scipy.interpolate import RegularGridInterpolator

    pb, _ = gap_problem(1.6)
    field = pb.scene.distance_field(pb.team.z_d, region=(3.0, -3.0, 9.0, 3.0), resolution=0.05)
    xs, ys, v = np.asarray(field.xs), np.asarray(field.ys), np.asarray(field.values)
    gx, gy = np.gradient(v, xs, ys, edge_order=2)
    ref = RegularGridInterpolator((xs, ys), np.stack([v, gx, gy], axis=-1), method="linear",
                                  bounds_error=False, fill_value=None)
    rng = np.random.default_rng(4)
    xy = np.stack([rng.uniform(xs[0] - 1.0, xs[-1] + 1.0, (30, 3)),
                   rng.uniform(ys[0] - 1.0, ys[-1] + 1.0, (30, 3))], axis=-1)
    xy[0, :] = [[xs[0], ys[0]], [xs[-1], ys[-1]], [xs[7], ys[3]]]  # corners and a node
    d, g = ClearanceModel(field).evaluate(xy)
    want = ref(xy.reshape(-1, 2)).reshape(30, 3, 3)
    assert d.shape == (30, 3) and g.shape == (30, 3, 2)
    np.testing.assert_allclose(d, want[..., 0], atol=1e-9)
    np.testing.assert_allclose(g, want[..., 1:], atol=1e-9)
    outside = (xy[..., 0] < xs[0]) | (xy[..., 0] > xs[-1]) | (xy[..., 1] < ys[0]) \
        | (xy[..., 1] > ys[-1])
    assert outside.sum() >= 5 and (~outside).sum() >= 5  # both regimes are exercised
    assert np.ptp(d) > 0.5  # the points see walls and open space


# ----------------------------------------------------------------------------------------------
# plans
# ----------------------------------------------------------------------------------------------
def test_free_space_keeps_the_reference_shape(planner: NLPPlanner) -> None:
    pb = PlanningProblem(route=StraightRoute(length=3.0))
    res = planner.solve(pb)
    assert res.success and res.status == "ok" and res.planner == "nlp"
    ref = pb.team.reference_design()
    # The optimum sits on the bound l = l0 where the cost is flat, so the interior-point
    # method stops a few millimetres inside it (its barrier against a vanishing cost
    # gradient); the plan starts exactly at l0 and the jerk penalty spreads the step.
    dev = np.abs(res.knots - ref)
    assert dev.max() < 0.02
    assert np.median(dev[:, :2]) < 0.01
    assert dev[:, 2:4].max() < 1e-4  # no rotation beyond the solver tolerance
    # knots by need: the plan's own grid, from t0 to tf, no more knots than the uniform one
    K = res.t_knots.size
    assert res.knots.shape == (K, 5) and 2 <= K <= pb.n_knots
    assert res.t_knots[0] == pb.t0 and res.t_knots[-1] == pb.tf


def test_below_the_limit_is_refused_with_a_located_reason(planner: NLPPlanner) -> None:
    limit = narrowest_passable_width(Team()).width_m
    pb, _ = gap_problem(round(limit - 0.06, 2))
    res = planner.solve(pb)
    assert not res.success and res.status == "infeasible" and res.plan is None
    # the gap at x = 4 m, located on the route's samples (the dog ramps up its speed)
    assert re.search(r"x = (3\.9[5-9]|4\.0[0-5]) m", res.reason) and "1.40 m wide" in res.reason
    assert f"needs at least {limit:.2f} m" in res.reason
    assert res.iterations == 0  # refused before any solve


def test_a_start_that_clears_the_field_stops_at_its_first_solve(planner: NLPPlanner) -> None:
    """``until_feasible``: the first solve that clears the field is returned (one solve, the
    field met within scp_tol); without it the passes go on and can only lower the cost."""
    pb, _ = gap_problem(1.6)
    tr = planner.transcription(pb)
    model = ClearanceModel(planner.distance_field(pb))
    runs = {}
    for early in (True, False):
        wk = planner.work(pb, tr, model)
        wk.fix_knot(0, pb.initial, np.zeros(5), np.zeros(5))
        x0 = tr.pack(*initial_guess(pb, None, model, mode="fit"), wk.h)
        attempts: list = []
        r = planner.scp(wk, x0, attempts, "t", until_feasible=early)
        assert r.success and wk.clearance_shortfall(r.x) <= planner.scp_tol
        runs[early] = (len(attempts), r.f)
    assert runs[True][0] == 1 and runs[False][0] > 1
    assert runs[False][1] <= runs[True][1] + 1e-9


def test_ipopt_options_reach_every_solve(planner: NLPPlanner) -> None:
    """``nlp.ipopt`` is applied last to the loose first solve, the plain one and the
    warm-started one: a wall-time limit of a nanosecond stops each of them, where the default
    options solve the same start."""
    pb, _ = gap_problem(1.8)
    limited = NLPPlanner(NLPOptions(ipopt={"max_wall_time": 1e-9}))
    for pl, expect in ((planner, "Solve_Succeeded"), (limited, "Maximum_WallTime_Exceeded")):
        tr = pl.transcription(pb)
        model = ClearanceModel(pl.distance_field(pb))
        wk = pl.work(pb, tr, model)
        wk.fix_knot(0, pb.initial, np.zeros(5), np.zeros(5))
        x0 = tr.pack(*initial_guess(pb, None, model, mode="fit"), wk.h)
        p = wk.params(x0, 1.0)
        first = tr.run(x0, p, wk.lbx, wk.ubx, start=True)
        assert first.status == expect
        if pl is limited:
            assert tr.run(x0, p, wk.lbx, wk.ubx).status == expect
            warm = tr.run(x0, p, wk.lbx, wk.ubx, np.zeros(tr.n_x), np.zeros(tr.n_g))
            assert warm.status == expect and warm.iterations == 0
    assert limited.options.ipopt == (("max_wall_time", 1e-9),)


def test_ipopt_options_may_name_what_a_stage_sets() -> None:
    """The loose first solve sets ``nlp_scaling_method`` and the warm one ``mu_init``: the
    user's own values of them replace the stage's, not clash with it."""
    pb, _ = gap_problem(1.8)
    pl = NLPPlanner(NLPOptions(ipopt={"mu_init": 1e-3, "nlp_scaling_method": "gradient-based"}))
    tr = pl.transcription(pb)
    assert tr.start_solver() is not None and tr.warm_solver() is not None
    # the user's values are the ones the stages' solvers are built with
    start = tr._stage_options(nlp_scaling_method="none", mu_init=1e-4)["ipopt"]
    assert (start["nlp_scaling_method"], start["mu_init"]) == ("gradient-based", 1e-3)


def test_shape_search_runs_only_when_the_nlps_own_starts_fail(planner: NLPPlanner) -> None:
    # both ends fit and the first start solves: the search is never run
    ok = planner.solve(gap_problem(1.8)[0])
    assert ok.success and ok.stats["shape_searched"] is False
    # without the passage pre-check a gap 20 cm below the limit reaches the solver; once its
    # own starts fail, the deferred search runs and its refusal (a shortfall larger than its
    # grid can explain) is the located reason
    limit = narrowest_passable_width(Team()).width_m
    pb, _ = gap_problem(round(limit - 0.2, 2))
    res = NLPPlanner(NLPOptions(precheck=False)).solve(pb)
    assert not res.success and res.status == "infeasible" and res.plan is None
    assert res.stats["shape_searched"] is True and res.iterations > 0
    assert "no team shape clears the obstacles" in res.reason
    assert re.search(r"x = (3\.[5-9]\d*|4\.[0-4]\d*)", res.reason), res.reason
    assert "shortfall" in res.reason


def independent_check(pb: PlanningProblem, plan, meta: dict) -> dict[str, float]:
    """Every constraint recomputed from the plan with NumPy and exact wall geometry."""
    team = pb.team
    t = np.arange(0.0, pb.tf + 1e-9, 0.01)
    f = plan.sample(t)
    dog = pb.route.sample(t)
    motion = team_motion(team, f, dog)
    P = motion.positions
    Q = jacobian(team, *(f.values[:, j] for j in range(4)))
    lam1, lam2 = strain_eigenvalues(Q)
    speed = np.hypot(motion.velocities[..., 0], motion.velocities[..., 1])
    acc = np.hypot(motion.accelerations[..., 0], motion.accelerations[..., 1])
    sep, _ = pairwise_separations(P)
    return {
        "l_min": float(f.values[:, :2].min() - team.l_min),
        "l_max": float(team.l0 - f.values[:, :2].max()),
        "theta_order": float(np.min(f.values[:, 3] - f.values[:, 2])),
        "det": float(np.linalg.det(Q).min()),
        "lambda2": float(lam2.min() - team.lambda_min),
        "enclosure": float(enclosure_margin(P, dog.position).min() - team.r_dog),
        "separation": float(sep.min() - team.d_sep),
        "speed": float(team.v_max - speed.max()),
        "accel": float(team.a_max - acc.max()),
        "clearance": float(box_distance(P[..., :2], meta).min() - team.min_obstacle_distance),
    }


@pytest.mark.parametrize("width", [3.0, 1.8])
def test_centred_gaps_pass_verified(planner: NLPPlanner, width: float) -> None:
    pb, meta = gap_problem(width)
    res = planner.solve(pb)
    assert res.success and res.status == "ok", res.reason
    assert res.stats["verification"]["ok"]
    margins = independent_check(pb, res.plan, meta)
    assert min(margins.values()) >= -1e-6, margins


def test_gap_at_1_02_times_the_limit_passes_and_holds_every_constraint(
        planner: NLPPlanner) -> None:
    limit = narrowest_passable_width(Team()).width_m
    width = 1.02 * limit
    pb, meta = gap_problem(width)
    res = planner.solve(pb)
    assert res.success, res.reason
    margins = independent_check(pb, res.plan, meta)
    assert min(margins.values()) >= -1e-6, margins
    # the team really deforms: it is narrower than the reference shape needs
    assert res.knots[:, 0].min() < 0.8 * pb.team.l0
    assert margins["clearance"] < 0.03  # it uses the gap, it is not far from the walls


def test_off_centre_dog_passes_a_gap_fixed_thetas_cannot(planner: NLPPlanner) -> None:
    team = Team()
    offset = 0.15
    width = 1.70
    # the premise, from the global shape search: no fixed-theta shape fits, some shape does
    assert fixed_theta_width(team, offset).width_m > width + 0.05
    assert narrowest_passable_width(team, offset).width_m < width
    pb, meta = gap_problem(width, offset)
    res = planner.solve(pb)
    assert res.success, res.reason
    margins = independent_check(pb, res.plan, meta)
    assert min(margins.values()) >= -1e-6, margins
    th = res.knots[:, 2:4]
    ref = np.array([team.theta2_0, team.theta3_0])
    assert np.max(np.abs(th - ref)) > 0.1  # the thetas moved, which fixed shapes cannot


def test_a_verified_first_try_with_fewer_points_is_kept(planner: NLPPlanner) -> None:
    """The first try imposes the constraints at the knots only; its plan stands because the
    dense verification, which every plan passes, holds it (here against the independent
    box distance too)."""
    pb, meta = gap_problem(2.4)
    assert pb.subsamples == 2 and planner.options.first_subsamples == 1
    res = planner.solve(pb)
    assert res.success, res.reason
    assert res.stats["subsamples"] == 1 and "first_try" not in res.stats
    assert res.stats["verification"]["ok"]
    margins = independent_check(pb, res.plan, meta)
    assert min(margins.values()) >= -1e-6, margins
    # without the first try: the problem's own points, a plan of about the same cost
    own = NLPPlanner(NLPOptions(first_subsamples=0)).solve(pb)
    assert own.success and own.stats["subsamples"] == 2
    assert res.stats["objective"] <= 1.05 * own.stats["objective"]


@pytest.mark.parametrize("fails", ["verification", "tracked"])
def test_a_failed_first_try_is_solved_again_with_the_problems_points(
        planner: NLPPlanner, monkeypatch, fails: str) -> None:
    """Where the knots-only NLP finds no verified plan, or its PX4-tracked flight is
    predicted to fall short, the problem is solved with its own points, and the result
    carries both tries' time and iterations."""
    pb, _ = gap_problem(1.8)
    calls: list[int] = []
    real = NLPPlanner._solve

    def fail_first(self: NLPPlanner, problem: PlanningProblem,
                   passages: list | None = None) -> PlanResult:
        calls.append(problem.subsamples)
        res = real(self, problem, passages)
        if problem.subsamples == 1 and fails == "verification":
            return replace(res, success=False, status="infeasible", plan=None,
                           reason="no plan passed the dense verification: (stand-in)")
        if problem.subsamples == 1:
            tube = dict(res.stats.get("tracker_tube", {}), predicted_ok=False)
            return replace(res, reason="(stand-in)", stats=dict(res.stats, tracker_tube=tube))
        return res

    monkeypatch.setattr(NLPPlanner, "_solve", fail_first)
    first = real(planner, replace(pb, subsamples=1))
    res = planner.solve(pb)
    assert calls == [1, 2]
    assert res.success and res.stats["subsamples"] == 2
    tried = res.stats["first_try"]
    assert tried["subsamples"] == 1 and "(stand-in)" in tried["reason"]
    assert tried["status"] == ("infeasible" if fails == "verification" else "ok")
    assert res.iterations == tried["iterations"] + sum(
        a["iterations"] for a in res.stats["attempts"])
    assert tried["iterations"] == first.iterations > 0
    assert res.solve_time_s == pytest.approx(
        tried["solve_time_s"] + sum(a["time_s"] for a in res.stats["attempts"]))


def test_near_the_limit_the_first_try_is_skipped(planner: NLPPlanner, monkeypatch) -> None:
    """Within ``first_try_width_ratio`` of the team's narrowest passable width the problem is
    solved with its own points at once, and the result says why; a refusal (a passage the
    team cannot pass is always that near) is made once."""
    calls: list[int] = []
    real = NLPPlanner._solve
    monkeypatch.setattr(NLPPlanner, "_solve", lambda self, problem, passages=None: (
        calls.append(problem.subsamples), real(self, problem, passages))[1])
    limit = narrowest_passable_width(Team()).width_m
    assert planner.options.first_try_width_ratio == 1.15
    res = planner.solve(gap_problem(1.6)[0])  # 1.10 x the limit
    assert res.success and calls == [2] and res.stats["subsamples"] == 2
    skipped = res.stats["first_try"]
    assert skipped["status"] == "skipped"
    assert re.search(rf"x = (3\.9[5-9]|4\.0[0-5]) m, y = 0\.00 m is 1\.60 m wide, under "
                     rf"1\.15 x the {limit:.2f} m this team needs", skipped["reason"]), \
        skipped["reason"]
    calls.clear()
    res = planner.solve(gap_problem(round(limit - 0.06, 2))[0])
    assert not res.success and res.stats["refused"] and calls == [2]
    # a ratio of 1 tries the knots-only NLP first wherever the team can pass
    calls.clear()
    res = NLPPlanner(NLPOptions(first_try_width_ratio=1.0)).solve(gap_problem(1.6)[0])
    assert calls[0] == 1 and res.success


def test_unverified_result_is_never_success() -> None:
    pb = PlanningProblem(route=StraightRoute(length=2.0))
    res = NLPPlanner(NLPOptions(verify=False)).solve(pb)
    assert not res.success and res.status == "failed"
    assert "unverified" in res.reason
    assert res.plan is not None and math.isfinite(res.solve_time_s)


def test_a_route_that_brings_agent_1_within_a_radius_of_the_volume_plans() -> None:
    """The flight volume holds drone centres (as the verification and PX4's geofence have it):
    a route whose end carries agent 1 (placed by the route alone) 0.15 m from the volume's
    xmax wall, less than a drone's radius, plans and verifies, its centres inside; the rows
    demanded the radius once and refused it."""
    from planner.model.smoothing import desired_trajectory
    from planner.optimise.problem import FENCE_INSET_M
    from planner.verification.checks import verify_desired

    pb, _ = gap_problem(2.4)
    end_x = float(pb.route.sample(np.array([pb.route.duration])).position[0, 0])
    xmax = end_x + pb.team.l1_0 + 0.15
    assert FENCE_INSET_M < 0.15 < pb.team.r_drone
    moved = replace(pb, scene=replace(pb.scene, bounds=Bounds(
        pb.scene.bounds.lower, np.r_[xmax, pb.scene.bounds.upper[1:]])))
    assert fence_implied(moved)  # the rows cannot bind with the inset: left out
    pl = NLPPlanner(NLPOptions(fence_rows="always"), solver_cache=None)  # kept all the same
    res = pl.solve(moved)
    assert res.success, res.reason
    assert any(n.startswith("fence_xmax") for n in pl.transcription(moved).g_names)
    rep = verify_desired(moved.team, moved.scene,
                         desired_trajectory(moved.team, res.plan, moved.route))
    assert rep.ok and 0.0 < rep.min_geofence_margin_m <= 0.15 + 1e-6


def test_a_centre_outside_between_knots_moves_the_rows_further_in() -> None:
    """_tighten on a geofence violation: the knots' inset grows by the shortfall and 0.02 m
    (the clearances stay), and the box the rows are given shrinks by it on its four sides."""
    from types import SimpleNamespace

    from planner.optimise.nlp import _tighten
    from planner.optimise.problem import FENCE_INSET_M

    pb, _ = gap_problem(2.4)
    pb = _moved_fence(pb, 1.9)
    pl = NLPPlanner(NLPOptions(fence_rows="always"), solver_cache=None, knot_buckets=0)
    tr = pl.transcription(pb)
    assert tr.fence
    wk = pl.work(pb, tr, ClearanceModel(None))
    required = wk.required.copy()
    v = SimpleNamespace(kind="geofence", limit=0.0, value=-0.03, t_start=10.0, t_end=10.5)
    assert _tighten(pb, SimpleNamespace(violations=[v]), wk)
    assert wk.fence_inset == pytest.approx(FENCE_INSET_M + 0.05, abs=1e-12)
    np.testing.assert_array_equal(wk.required, required)
    np.testing.assert_allclose(wk.inset_geofence - wk.geofence,
                               [0.1, 0.1, 0.0, -0.1, -0.1, 0.0], atol=1e-12)  # floor, ceiling kept


_VOLUME_SIDE = """name: volume-side-corridor
bounds: {min: [-3.0, -0.65, 0.0], max: [11.0, 5.0, 3.0]}
obstacles:
  - {type: box, center: [4.0, 2.0, 1.5], size: [4.0, 2.5, 3.0]}
quadruped:
  waypoints: [[0.0, 0.0], [8.0, 0.0]]
  speed: 0.3
"""


_CORNER_WEAVE = """name: corner-weave
bounds: {min: [-2.6, -4.0, 0.0], max: [10.1, 4.0, 3.0]}
obstacles:
  - {type: box, center: [3.75, -2.45, 1.5], size: [0.6, 3.1, 3.0]}
  - {type: box, center: [3.75, 2.45, 1.5], size: [0.6, 3.1, 3.0]}
quadruped:
  waypoints: [[0.0, 0.0], [3.0, -0.3], [4.5, 0.3], [7.5, 0.3]]
  speed: 0.3
"""


def test_a_dip_between_the_points_is_planned_again_with_more_points(tmp_path) -> None:
    """The dog weaves through a 1.8 m gap in a 0.6 m wall (the oracle: feasible, linked
    spare 0.02 m). With two points per interval every solve converges, but between the
    points q2 sweeps round the wall's corner to 0.085 m of clearance (0.10 m needed), and
    raising the demand at the points asks for more room than the corner leaves: refused.
    The last try with ``dense_subsamples`` points sees the dip and passes the dense check;
    both tries' time and iterations count in the result."""
    from planner.model.smoothing import desired_trajectory
    from planner.pipeline import load
    from planner.verification.checks import verify_desired

    path = tmp_path / "corner-weave.yaml"
    path.write_text(_CORNER_WEAVE, encoding="utf-8")
    pb = PlanningProblem.from_scenario(load(path))
    assert pb.subsamples == 2
    refused = NLPPlanner(NLPOptions(dense_subsamples=0), solver_cache=None).solve(pb)
    assert not refused.success and refused.stats["dense_failed"]
    assert refused.reason.startswith("no plan passed the dense verification: desired "
                                     "clearance to obstacles"), refused.reason
    assert "dense_try" not in refused.stats
    res = NLPPlanner(NLPOptions(), solver_cache=None).solve(pb)
    assert res.success, res.reason
    tried = res.stats["dense_try"]
    assert tried["subsamples"] == 4 == res.stats["subsamples"] and tried["status"] == "ok"
    assert res.iterations == refused.iterations + tried["iterations"]
    rep = verify_desired(pb.team, pb.scene, desired_trajectory(pb.team, res.plan, pb.route))
    assert rep.ok and rep.min_clearance_m >= pb.team.clearance


_INSIDE_CORRIDOR = """name: inside-corridor
bounds: {min: [-3.0, -2.0595, 0.0], max: [12.6, 2.0595, 3.0]}
obstacles:
  - {type: box, center: [2.5, -1.4095, 1.5], size: [11.0, 0.3, 3.0]}
  - {type: box, center: [2.5, 1.4095, 1.5], size: [11.0, 0.3, 3.0]}
quadruped:
  waypoints: [[0.0, 0.0], [6.0, 0.0]]
  speed: 0.3
"""


def test_a_margin_the_start_cannot_give_grows_in_from_it(tmp_path, monkeypatch) -> None:
    """The route starts inside a 2.52 m corridor, where the reference shape does not fit: the
    team takes off in a chosen shape with no clearance to spare. A re-plan's grown margin
    (``--disturbances dog``, the campaign's inside-000 at seed 3: 0.285 m) cannot hold at
    the pinned start; it grows in from what the start gives over ``_MARGIN_RAMP_S`` and the
    plan verifies. Held at the start too, the NLP does not converge, its worst constraint a
    clearance at t = 0."""
    from planner.optimise import nlp as nlp_module
    from planner.pipeline import load

    path = tmp_path / "inside-corridor.yaml"
    path.write_text(_INSIDE_CORRIDOR, encoding="utf-8")
    pb = PlanningProblem.from_scenario(load(path))
    pb = replace(pb, limits=replace(pb.limits, clearance_margin=0.285))
    res = NLPPlanner(NLPOptions(), solver_cache=None).solve(pb)
    assert res.success, res.reason
    assert res.stats["start_shape"]["chosen"]
    monkeypatch.setattr(nlp_module, "_ease_the_start", lambda wk, start: None)
    held = NLPPlanner(NLPOptions(), solver_cache=None).solve(pb)
    assert not held.success
    assert re.search(r"worst constraint: clearance of q\d at t = 0\.0 s", held.reason), \
        held.reason


def test_a_corridor_between_an_obstacle_and_the_volume_side_plans(tmp_path) -> None:
    """A 1.40 m corridor between a box (its face 0.75 m left of the dog) and the flight
    volume's side (0.65 m right): the drones need their clearance from the box but only their
    centres inside the volume, so a team whose narrowest shape needs 1.458 m between two
    obstacles passes (the oracle: feasible, spare 0.07 m). The passage is measured with the
    volume's side as a wall ``min_obstacle_distance - FENCE_INSET_M`` beyond it (the pre-check
    refused it as 1.40 m before), the start shape fits the volume (the reference one did not:
    its q3 was outside), and the plan verifies with every centre inside."""
    from planner.model.smoothing import desired_trajectory
    from planner.optimise.limits import route_passages
    from planner.optimise.problem import FENCE_INSET_M
    from planner.pipeline import load
    from planner.verification.checks import verify_desired

    path = tmp_path / "volume-side.yaml"
    path.write_text(_VOLUME_SIDE, encoding="utf-8")
    sc = load(path)
    (p,) = route_passages(sc.scene, sc.route, sc.team)
    grow = sc.team.min_obstacle_distance - FENCE_INSET_M
    assert p.width_m == pytest.approx(1.40 + grow, abs=0.01) and p.passable
    pb = PlanningProblem.from_scenario(sc)
    res = NLPPlanner(NLPOptions(), solver_cache=None).solve(pb)
    assert res.success, res.reason
    assert res.stats["start_shape"]["chosen"]
    rep = verify_desired(pb.team, pb.scene, desired_trajectory(pb.team, res.plan, pb.route))
    assert rep.ok and rep.min_geofence_margin_m > 0.0


def test_a_pinned_start_shape_outside_the_volume_is_refused_naming_it(tmp_path) -> None:
    from planner.pipeline import load

    path = tmp_path / "volume-side.yaml"
    path.write_text(_VOLUME_SIDE, encoding="utf-8")
    pb = replace(PlanningProblem.from_scenario(load(path)), initial_pinned=True)
    res = NLPPlanner(NLPOptions(), solver_cache=None).solve(pb)
    assert not res.success
    assert re.search(r"the pinned start shape problem.initial = \(.*\) puts a drone at "
                     r"x = -0\.63, y = -1\.08 m, 0\.43 m outside the flight volume's side; "
                     r"it needs to be 0\.05 m inside", res.reason), res.reason
