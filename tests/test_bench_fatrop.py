"""The stage-wise layout that benchmarks/bench_fatrop.py gives FATROP is the planner's NLP: at the
same point its cost and every point constraint equal the transcription's own, its extra rows
(the gap-closing equalities, the inner points' values and bounds) are the original's lifting,
and FATROP and IPOPT reach the planner's optimum on it."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from benchmarks.bench_fatrop import stagewise_index, stagewise_nlp
from environments.generators import narrow_gap
from planner.optimise.nlp import ClearanceModel, NLPOptions, NLPPlanner, initial_guess
from planner.optimise.problem import PlanningProblem


@pytest.fixture(scope="module")
def gap_solve() -> tuple:
    """A 1.6 m gap on a short route (23 knots, one solve of the first linearisation)."""
    sc = narrow_gap(width=1.6, route_length=3.2)
    pb = PlanningProblem.from_scenario(sc, knot_spacing=0.5)
    planner = NLPPlanner(NLPOptions(open_spacing=0.0), solver_cache=None, knot_buckets=0)
    tr = planner.transcription(pb)
    model = ClearanceModel(planner.distance_field(pb))
    wk = planner.work(pb, tr, model)
    x0 = tr.pack(*initial_guess(pb, None, model, mode="narrowest"), wk.h)
    return tr, wk, x0, wk.params(x0)


def test_the_stagewise_nlp_is_the_transcriptions_nlp(gap_solve: tuple) -> None:
    tr, wk, x0, p = gap_solve
    nlp, eq, lbg, ubg = stagewise_nlp(tr)
    idx = stagewise_index(tr)
    # every knot and slack of the original (each later knot and its slacks twice: a state
    # and the previous stage's control), none of the inner points (eliminated)
    m, K, P = 3 * tr.n_design, tr.n_knots, tr.n_points
    kept = np.r_[np.arange(m * K), np.arange(m * P, tr.n_x)]
    assert np.array_equal(np.unique(idx), kept)
    assert idx.size == kept.size + (m + tr.team.n_agents) * (K - 1)
    ref = tr.graph()
    f_ref, g_ref = ca.Function("ref", [ref["x"], ref["p"]], [ref["f"], ref["g"]])(x0, p)
    f_sw, g_sw = ca.Function("sw", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])(x0[idx], p)
    g_sw, g_ref = np.asarray(g_sw).ravel(), np.asarray(g_ref).ravel()
    assert float(f_sw) == pytest.approx(float(f_ref), rel=1e-10)
    assert len(eq) == g_sw.size == lbg.size == ubg.size
    # rows of the original: the point constraints; the rest: gap-closing rows (equalities)
    # and each inner point's bounds (the lifted variables' bounds of the original)
    ns = tr.subsamples
    n_i = len(tr.g_names_inner)
    point_rows = np.ones(g_sw.size, bool)
    point_rows[np.asarray(eq)] = False
    r = 0
    for k in range(tr.n_knots):
        r += (m + tr.team.n_agents) if k < tr.n_knots - 1 else 0
        r += len(tr.g_names)
        if k < tr.n_knots - 1:
            for _ in range(1, ns):
                r += n_i
                point_rows[r:r + m] = False
                r += m
    assert r == g_sw.size
    np.testing.assert_allclose(g_sw[point_rows], g_ref[tr.n_eq:], atol=1e-12)
    np.testing.assert_allclose(g_sw[np.asarray(eq)], 0.0, atol=1e-12)  # x0 is consistent
    # the inner points' rows are the original's lifted variables, with their bounds
    bounds = ~point_rows & ~np.asarray(eq)
    subs = slice(m * K, m * P)
    np.testing.assert_allclose(g_sw[bounds], x0[subs], atol=1e-12)
    np.testing.assert_array_equal(lbg[bounds], tr.lbx[subs])
    np.testing.assert_array_equal(ubg[bounds], tr.ubx[subs])


def test_fatrop_and_ipopt_reach_the_planners_optimum_on_it(gap_solve: tuple) -> None:
    tr, wk, x0, p = gap_solve
    own = tr.run(x0, p, wk.lbx, wk.ubx)
    assert own.solved
    nlp, eq, lbg, ubg = stagewise_nlp(tr)
    idx = stagewise_index(tr)
    args = {"x0": x0[idx], "p": p, "lbx": wk.lbx[idx], "ubx": wk.ubx[idx], "lbg": lbg,
            "ubg": ubg}
    fatrop = ca.nlpsol("f", "fatrop", nlp, {"structure_detection": "auto", "equality": eq,
                                            "print_time": False,
                                            "fatrop": {"tol": 1e-4, "print_level": 0}})
    ipopt = ca.nlpsol("i", "ipopt", nlp, {"print_time": False,
                                          "ipopt": {"tol": 1e-4, "print_level": 0,
                                                    "sb": "yes"}})
    for solver in (fatrop, ipopt):
        sol = solver(**args)
        assert solver.stats()["success"]
        # the same problem from the same start: the same local optimum, to the tolerance
        assert float(sol["f"]) == pytest.approx(own.f, rel=2e-2)
        np.testing.assert_allclose(np.asarray(sol["x"]).ravel()[:3 * tr.n_design],
                                   own.x[:3 * tr.n_design], atol=0.05)
