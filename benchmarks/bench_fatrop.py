"""Solver comparison: FATROP on a stage-wise layout of the NLP against IPOPT, on the same solves.

Run from the repository root::

    python -m benchmarks.bench_fatrop --out bench-out [--widths 2.4,1.68] [--offset 0.0]

FATROP (shipped with CasADi) exploits an optimal-control structure: a stage's variables may only
couple to the next stage's through gap-closing equalities. The NLP of
:class:`planner.optimise.transcription.Transcription` lifts the points inside each interval
into variables tied to both of its knots, which is not that structure, so this benchmark
writes the same NLP stage-wise: knot ``k``'s design values, rates, accelerations and clearance
slacks are stage
``k``'s state, the next knot's copy and the slacks of the points inside the interval its
controls, the inner points eliminated (each one the interval's Hermite interpolation, its
bounds general constraints). The per-point constraint and cost functions are the
transcription's own.

Each NLP plan of ``narrow-gap-v0`` at the given widths is made twice by the planner (the first
builds its solver); every call of its solver in the second is recorded (start, parameters,
bounds) and solved again three ways: by the planner's own solver (IPOPT, compiled where a C
compiler is present), and on the stage-wise layout by FATROP and by IPOPT, both with the
layout's functions in memory so that the two differ only in the method and its linear algebra.
All three start cold from the recorded start (no multipliers) at the planner's optimality
tolerance. Writes ``OUT/bench_fatrop.json`` and ``OUT/bench_fatrop.csv`` (one row per solve and
solver: iterations, wall time, the time inside the solver, i.e. less CasADi's function
evaluations, and FATROP's own linear-algebra time); asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import casadi as ca
import numpy as np

from benchmarks.records import write_summary_and_rows
from environments.registry import make
from planner.optimise.nlp import NLPPlanner
from planner.optimise.problem import PlanningProblem
from planner.optimise.transcription import (
    _P_HEAD,
    _SLACK_WEIGHT,
    Transcription,
    _solver_options,
    hermite_basis,
)


def stagewise_nlp(tr: Transcription) -> tuple[dict[str, Any], list[bool], np.ndarray,
                                               np.ndarray]:
    """The NLP of ``tr`` in stage-wise form.

    Returns
    -------
    nlp
        ``{"x", "p", "f", "g"}`` as SX; ``p`` is ``tr``'s parameter vector unchanged.
    equality
        Per row of ``g``: whether it is an equality (FATROP's ``equality`` option).
    lbg, ubg
        Bounds of ``g``, shape ``(n_g,)`` each.
    """
    K, P, ns, nd = tr.n_knots, tr.n_points, tr.subsamples, tr.n_design
    N, m, npp, fn = tr.team.n_agents, 3 * nd, tr.n_point_par, tr._fn
    p = ca.SX.sym("p", tr.n_p)
    ref, geo = p[0:5], p[5:_P_HEAD]
    n_pp = _P_HEAD + P * npp
    pts = [p[_P_HEAD + i * npp:_P_HEAD + (i + 1) * npp] for i in range(P)]
    w_pts, w_seg, h = p[n_pp:n_pp + P], p[n_pp + P:n_pp + P + K - 1], p[n_pp + P + K - 1:]
    B, dB, ddB = hermite_basis(np.arange(1, ns) / ns)
    basis = np.hstack([B, dB, ddB])
    lo_point, hi_point = tr.lbx[:m], tr.ubx[:m]
    X = [ca.SX.sym(f"X{k}", m + N) for k in range(K)]
    U = [ca.SX.sym(f"U{k}", m + N + (ns - 1) * N) for k in range(K - 1)]
    w: list[Any] = []
    g: list[Any] = []
    eq: list[bool] = []
    lo: list[float] = []
    hi: list[float] = []
    f: Any = 0.0

    def rows(expr: Any, is_eq: bool, lower: Any, upper: Any) -> None:
        n = expr.shape[0]
        g.append(expr)
        eq.extend([is_eq] * n)
        lo.extend(np.broadcast_to(lower, (n,)).tolist())
        hi.extend(np.broadcast_to(upper, (n,)).tolist())

    for k in range(K):
        knot, slack = X[k][:m], X[k][m:]
        w.append(X[k])
        if k < K - 1:
            w.append(U[k])
            # FATROP wants each stage's rows to start with its gap-closing equalities
            rows(X[k + 1] - U[k][:m + N], True, 0.0, 0.0)
        rows(fn["point_g"](knot[:nd], knot[nd:2 * nd], knot[2 * nd:], pts[k * ns], geo, slack),
             False, 0.0, np.inf)
        f += w_pts[k * ns] * fn["stage"](knot[:nd], knot[nd:2 * nd], knot[2 * nd:], ref) \
            + _SLACK_WEIGHT * ca.sum1(slack)
        if k == K - 1:
            continue
        nxt = U[k][:m]
        for j in range(1, ns):
            v = fn["lift"](knot, nxt, ca.DM(basis[j - 1]), h[k])
            sl = U[k][m + N + (j - 1) * N:m + N + j * N]
            rows(fn["inner_g"](v[:nd], v[nd:2 * nd], v[2 * nd:], pts[k * ns + j], geo, sl),
                 False, 0.0, np.inf)
            rows(v, False, lo_point, hi_point)
            f += w_pts[k * ns + j] * fn["stage"](v[:nd], v[nd:2 * nd], v[2 * nd:], ref) \
                + _SLACK_WEIGHT * ca.sum1(sl)
        f += tr._jerk_cost(ca.horzcat(knot, nxt), h[k], w_seg[k])
    nlp = {"x": ca.vertcat(*w), "p": p, "f": f, "g": ca.vertcat(*g)}
    return nlp, eq, np.asarray(lo, float), np.asarray(hi, float)


def stagewise_index(tr: Transcription) -> np.ndarray:
    """For each stage-wise variable, its index in ``tr``'s decision vector."""
    K, P, ns, nd = tr.n_knots, tr.n_points, tr.subsamples, tr.n_design
    N, m = tr.team.n_agents, 3 * nd
    first_slack = m * P

    def knot(k: int) -> list[int]:
        return list(range(k * m, (k + 1) * m))

    def slack(i: int) -> list[int]:
        return list(range(first_slack + i * N, first_slack + (i + 1) * N))

    idx: list[int] = []
    for k in range(K):
        idx += knot(k) + slack(k * ns)
        if k < K - 1:
            idx += knot(k + 1) + slack((k + 1) * ns)
            for j in range(1, ns):
                idx += slack(k * ns + j)
    return np.asarray(idx)


def _internal_s(stats: dict[str, Any], wall: float) -> float:
    """Time of a solve spent inside the solver (its linear algebra and steps), s: the wall time
    less CasADi's function evaluations."""
    evals = sum(float(stats.get(f"t_wall_nlp_{k}", 0.0))
                for k in ("f", "g", "grad_f", "jac_g", "hess_l"))
    return wall - evals


def _record(planner: NLPPlanner, problem: PlanningProblem) -> list[tuple[Transcription, dict]]:
    """Plan ``problem`` twice (the first call builds); return every solver call of the
    second, as ``(transcription, {"x0", "p", "lbx", "ubx"})``."""
    planner.solve(problem)
    calls: list[tuple[Transcription, dict]] = []
    for tr in list(planner._cache.values()):
        def recorder(x0: Any, p: Any, lbx: Any, ubx: Any, *a: Any, _run: Any = tr.run,
                     _tr: Transcription = tr, **kw: Any) -> Any:
            if kw.get("lbg") is None:  # the plan's own call, not a padding's inner one
                calls.append((_tr, {"x0": np.array(x0), "p": np.array(p),
                                    "lbx": np.array(lbx), "ubx": np.array(ubx)}))
            return _run(x0, p, lbx, ubx, *a, **kw)
        tr.run = recorder  # type: ignore[method-assign]
    planner.solve(problem)
    for tr in planner._cache.values():
        tr.__dict__.pop("run", None)
    return calls


def run(widths: list[float], offset: float) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Record and re-solve every solve of the plans; returns the summary and the rows."""
    rows: list[dict[str, Any]] = []
    # keyed by the transcription itself, which keeps it alive: an id() of one freed with its
    # width's planner could name the next width's transcription of another structure
    built: dict[Transcription, tuple[Any, Any, np.ndarray, np.ndarray, np.ndarray]] = {}
    for width in widths:
        scenario = make("narrow-gap-v0", width=width, offset=offset, gap_length=1.0)
        problem = PlanningProblem.from_scenario(scenario)
        planner = NLPPlanner()
        for call, (tr, a) in enumerate(_record(planner, problem)):
            if tr not in built:
                nlp, eq, lbg, ubg = stagewise_nlp(tr)
                ip = dict(_solver_options(tr.options)["ipopt"], print_level=0)
                fatrop = ca.nlpsol("stagewise_fatrop", "fatrop", nlp, {
                    "structure_detection": "auto", "equality": eq, "print_time": False,
                    "fatrop": {"tol": ip["tol"], "max_iter": ip["max_iter"], "print_level": 0}})
                ipopt = ca.nlpsol("stagewise_ipopt", "ipopt", nlp,
                                  {"print_time": False, "ipopt": ip})
                built[tr] = (fatrop, ipopt, lbg, ubg, stagewise_index(tr))
            fatrop, ipopt, lbg, ubg, idx = built[tr]
            own = tr.run(a["x0"], a["p"], a["lbx"], a["ubx"])
            base = {"width_m": width, "offset_m": offset, "call": call, "knots": tr.n_knots,
                    "points": tr.n_points}
            rows.append(dict(base, solver="planner-ipopt", status=own.status,
                             iterations=own.iterations, time_s=own.time_s, objective=own.f,
                             internal_s=_internal_s(tr.solver.stats(), own.time_s),
                             linear_algebra_s=float("nan")))
            args = {"x0": a["x0"][idx], "p": a["p"], "lbx": a["lbx"][idx],
                    "ubx": a["ubx"][idx], "lbg": lbg, "ubg": ubg}
            for name, solver in (("stagewise-fatrop", fatrop), ("stagewise-ipopt", ipopt)):
                t0 = time.perf_counter()
                sol = solver(**args)
                wall = time.perf_counter() - t0
                st = solver.stats()
                lin = st.get("fatrop", {}).get("compute_sd_time", float("nan"))
                rows.append(dict(base, solver=name, status=str(st.get("return_status")),
                                 iterations=int(st["iter_count"]), time_s=wall,
                                 objective=float(sol["f"]),
                                 internal_s=_internal_s(st, wall), linear_algebra_s=float(lin)))
            print(" | ".join(f"{r['solver']} {r['iterations']} its {r['time_s']:.3f} s"
                             for r in rows[-3:]), file=sys.stderr, flush=True)
    summary: dict[str, Any] = {"widths_m": widths, "offset_m": offset, "solvers": {}}
    for name in ("planner-ipopt", "stagewise-fatrop", "stagewise-ipopt"):
        mine = [r for r in rows if r["solver"] == name]
        its = sum(r["iterations"] for r in mine)
        t = sum(r["time_s"] for r in mine)
        summary["solvers"][name] = {
            "solves": len(mine), "iterations": its, "time_s": t,
            "ms_per_iteration": 1e3 * t / max(its, 1),
            "internal_ms_per_iteration":
                1e3 * sum(r["internal_s"] for r in mine) / max(its, 1),
            "linear_algebra_ms_per_iteration":
                1e3 * sum(r["linear_algebra_s"] for r in mine) / max(its, 1),
        }
    return summary, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-out", help="output directory")
    ap.add_argument("--widths", default="2.4,1.68", help="comma-separated gap widths, m")
    ap.add_argument("--offset", type=float, default=0.0, help="the dog's offset, m")
    args = ap.parse_args(argv)
    widths = [float(w) for w in args.widths.split(",") if w]
    summary, rows = run(widths, args.offset)
    write_summary_and_rows(args.out, "bench_fatrop", summary, rows)
    print(json.dumps(summary, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
