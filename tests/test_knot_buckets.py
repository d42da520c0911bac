"""Knot-count buckets: a plan solved by a larger transcription padded with knots that do not
touch it gives the plan of its own transcription (planner.optimise.transcription.knot_bucket,
_KnotPadding); mission lengths in one bucket share one solver."""

from __future__ import annotations

import numpy as np
import pytest

from environments.generators import narrow_gap
from environments.routes import StraightRoute
from planner.optimise.nlp import (
    ClearanceModel,
    NLPOptions,
    NLPPlanner,
    Transcription,
    knot_bucket,
)
from planner.optimise.problem import PlanningProblem


@pytest.mark.parametrize("per", [2, 4, 8, 16])
def test_bucket_ladder(per: int) -> None:
    """Every bucket is >= the count, at most 1/per larger (beyond per), of the form
    2^e + j 2^e / per, idempotent and monotone."""
    prev = 0
    for n in range(2, 1500):
        b = knot_bucket(n, per)
        assert b >= n and b >= prev
        assert knot_bucket(b, per) == b
        if n > per:
            base = 1 << (b.bit_length() - 1)
            assert (b - base) % max(1, base // per) == 0 or b == 2 * base
            assert b <= n * (1.0 + 1.0 / per) + 1e-9
        prev = b
    assert knot_bucket(71, 8) == 72 and knot_bucket(81, 8) == 88 and knot_bucket(641, 8) == 704
    assert knot_bucket(81, 0) == 81 and knot_bucket(5, 8) == 5


def test_lengths_20_to_320_s_need_few_solvers() -> None:
    """Every whole-second mission from 20 to 320 s (0.5 s knots): 301 knot counts, 33
    buckets (8 per doubling from 41 to 641 knots)."""
    counts = {int(np.ceil(s / 0.5)) + 1 for s in range(20, 321)}
    buckets = {knot_bucket(n, 8) for n in counts}
    assert len(counts) == 301 and len(buckets) == 33


def _pair(pb: PlanningProblem, per: int) -> tuple:
    # solved tightly: the free end shape sits on its l <= l0 bound, which an interior point
    # method reaches only as its tolerance shrinks (the two differ by 1e-5 in l at tol 1e-9,
    # 2e-7 at 1e-11; at the default 1e-4 by what that tolerance allows)
    # (the first solve too: a loose start lets the two stop at different points)
    opts = NLPOptions(tol=1e-11, start_tol=1e-11, open_spacing=0.0)  # pb's own knots
    exact = NLPPlanner(opts, solver_cache=None, knot_buckets=0)
    padded = NLPPlanner(opts, solver_cache=None, knot_buckets=per)
    tr = padded.transcription(pb)
    assert tr.n_knots == pb.n_knots < tr.solved_knots == knot_bucket(pb.n_knots, per)
    assert exact.transcription(pb).solved_knots == pb.n_knots
    return exact.solve(pb), padded.solve(pb)


@pytest.mark.parametrize("case", ["free", "gap"])
def test_padded_plan_equals_exact_plan(case: str) -> None:
    """Free space (one solve) and a 1.6 m gap (re-linearised solves, a deformation): the same
    verdict, knots within 2e-6 and cost within 1e-7 (relative) of the unpadded NLP."""
    if case == "free":
        pb = PlanningProblem(route=StraightRoute(length=3.0), knot_spacing=0.5)  # 25 knots
        per = 4  # -> 28
    else:
        sc = narrow_gap(route_length=4.2)
        pb = PlanningProblem.from_scenario(sc, knot_spacing=0.5)  # 33 knots
        per = 4  # -> 40
    a, b = _pair(pb, per)
    assert a.status == b.status == "ok"
    assert b.knots.shape == a.knots.shape == (pb.n_knots, 5)
    np.testing.assert_allclose(b.knots, a.knots, atol=2e-6)
    assert abs(b.stats["objective"] - a.stats["objective"]) <= 1e-7 * abs(a.stats["objective"])
    assert [x["name"] for x in b.stats["attempts"]] == [x["name"] for x in a.stats["attempts"]]
    assert b.stats["verification"] == pytest.approx(a.stats["verification"], abs=1e-5)
    if case == "gap":
        assert np.ptp(a.knots[:, 0]) > 0.1  # the gap deforms the team: not a trivial case


def test_padded_run_returns_the_plans_own_vectors() -> None:
    """One solve through the padding: x, g and multipliers have the plan's sizes and g is the
    plan's own constraint function at x."""
    pb = PlanningProblem(route=StraightRoute(length=1.5), knot_spacing=0.5)  # 15 knots (ramps)
    pl = NLPPlanner(NLPOptions(), solver_cache=None, knot_buckets=4)  # -> 16
    tr = pl.transcription(pb)
    wk = pl.work(pb, tr, ClearanceModel(None))
    x0 = tr.pack(*(np.tile(pb.team.reference_design(), (pb.n_knots, 1)),
                   np.zeros((pb.n_knots, 5)), np.zeros((pb.n_knots, 5))), wk.h)
    p = wk.params(x0)
    r = tr.run(x0, p, wk.lbx, wk.ubx)
    assert r.solved and r.x.shape == (tr.n_x,) and r.g.shape == r.lam_g.shape == (tr.n_g,)
    g = np.asarray(tr.constraint_function()(r.x, p)).ravel()
    np.testing.assert_allclose(r.g, g, atol=1e-9)
    assert r.max_violation <= 1e-6
    assert isinstance(tr._padding.inner, Transcription) and tr._padding.inner.n_knots == 16


def test_lengths_in_one_bucket_share_one_solver() -> None:
    """Two mission lengths in one bucket are solved by one transcription (one compiled
    library: the same cache key); a length in another bucket is not."""
    pl = NLPPlanner(NLPOptions(), solver_cache=None, knot_buckets=8)
    a = pl.transcription(PlanningProblem(route=StraightRoute(length=10.5)))
    b = pl.transcription(PlanningProblem(route=StraightRoute(length=10.8)))
    c = pl.transcription(PlanningProblem(route=StraightRoute(length=12.0)))
    assert (a.n_knots, b.n_knots, c.n_knots) == (75, 77, 85)  # buckets 80, 80, 88
    assert (a.solved_knots, b.solved_knots, c.solved_knots) == (80, 80, 88)
    assert a._padding.inner is b._padding.inner
    assert a._padding.inner.cache_key() == b._padding.inner.cache_key()
    assert c._padding.inner is not a._padding.inner
    assert a._padding.inner.cache_key() != c._padding.inner.cache_key()
