"""Micro-benchmark: the full NLP plan of narrow-gap (40 s route) against the quintic baseline.

Run from the repository root::

    python -m benchmarks.bench_nlp --out bench-out [--repeats 5] [--width 1.6] [--quick]

For each solver variant (IPOPT with the exact Hessian, IPOPT with L-BFGS, SQP with CasADi's
qrqp), one planner is built and the same plan solved ``repeats`` times: the first call pays the
build of the NLP (cached on the planner by problem structure), later calls reuse it. Every call
is the whole :meth:`planner.optimise.nlp.NLPPlanner.solve`: the passage check, the sequential
re-linearisations of the obstacle model, the dense verification and any re-solve. In the same
run the paper's quintic schedule for the scene
(:func:`planner.optimise.baselines.paper_schedule_for`) is
built and verified the same way. Writes ``OUT/bench_nlp.json`` and ``OUT/bench_nlp.csv`` (one
row per call). Asserts nothing: timings depend on the machine; its core count and load are
recorded with the figures.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from typing import Any

import numpy as np

from benchmarks.records import machine, write_summary_and_rows
from environments.generators import narrow_gap
from planner.optimise.limits import narrowest_passable_width
from planner.optimise.nlp import NLPOptions, NLPPlanner
from planner.optimise.problem import PlanningProblem

VARIANTS: dict[str, NLPOptions] = {
    "ipopt-exact": NLPOptions(),
    "ipopt-lbfgs": NLPOptions(hessian="limited-memory"),
    "sqpmethod-qrqp": NLPOptions(solver="sqpmethod"),
}


def _machine() -> dict[str, Any]:
    return dict(machine(), platform=platform.platform())


def _baseline(scenario: Any) -> dict[str, Any]:
    from planner.model.smoothing import desired_trajectory
    from planner.optimise.baselines import paper_schedule_for
    from planner.verification.checks import verify_desired

    t0 = time.perf_counter()
    schedule = paper_schedule_for(scenario)
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    rep = verify_desired(scenario.team, scenario.scene,
                         desired_trajectory(scenario.team, schedule, scenario.route, dt=0.02))
    t_verify = time.perf_counter() - t0
    return {"plan_time_s": t_plan, "verify_time_s": t_verify, "total_time_s": t_plan + t_verify,
            "verified_ok": bool(rep.ok), "violations": len(rep.violations),
            "min_clearance_m": rep.min_clearance_m}


def run(width: float, repeats: int, variants: list[str]) -> tuple[dict[str, Any], list[dict]]:
    """Benchmark every variant on narrow-gap of ``width``; returns the summary and the rows."""
    scenario = narrow_gap(width=width)
    problem = PlanningProblem.from_scenario(scenario)
    rows: list[dict[str, Any]] = []
    summary: dict[str, Any] = {
        "scenario": scenario.name, "width_m": width, "route_s": scenario.route.duration,
        "limit_width_m": narrowest_passable_width(scenario.team).width_m,
        "n_knots": problem.n_knots, "n_points": int(problem.t_points.size),
        "machine": _machine(), "variants": {},
    }
    base_times = []
    for _ in range(repeats):
        b = _baseline(scenario)
        base_times.append(b["total_time_s"])
    summary["quintic_baseline"] = dict(b, median_total_time_s=float(np.median(base_times)))
    for name in variants:
        planner = NLPPlanner(VARIANTS[name])
        times, solver_times, statuses = [], [], []
        for k in range(repeats):
            t0 = time.perf_counter()
            res = planner.solve(problem)
            wall = time.perf_counter() - t0
            st = res.stats
            rows.append({"variant": name, "call": k, "wall_s": wall,
                         "solver_s": res.solve_time_s, "iterations": res.iterations,
                         "solves": len(st.get("attempts", [])),
                         "build_s": st.get("build_time_s", 0.0),
                         "verify_s": st.get("verify_time_s", 0.0), "status": res.status,
                         "success": res.success})
            statuses.append(res.status)
            print(f"{name} call {k}: {res.status} in {wall:.2f} s ({res.iterations} "
                  f"iterations)", file=sys.stderr, flush=True)
            if k > 0 or repeats == 1:
                times.append(wall)
                solver_times.append(res.solve_time_s)
        first = rows[-repeats]
        summary["variants"][name] = {
            "first_call_wall_s": first["wall_s"], "first_call_build_s": first["build_s"],
            "median_wall_s": float(np.median(times)), "median_solver_s":
                float(np.median(solver_times)), "statuses": statuses,
            "iterations_last": rows[-1]["iterations"], "solves_last": rows[-1]["solves"],
        }
    ok = {n: v for n, v in summary["variants"].items() if all(s == "ok" for s in v["statuses"])}
    summary["fastest_verified_variant"] = min(ok, key=lambda n: ok[n]["median_wall_s"]) \
        if ok else None
    return summary, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-out", help="output directory")
    ap.add_argument("--repeats", type=int, default=5, help="solves per variant (first builds)")
    ap.add_argument("--width", type=float, default=1.6, help="gap width, m")
    ap.add_argument("--quick", action="store_true", help="2 repeats, IPOPT exact only")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated variants")
    args = ap.parse_args(argv)
    repeats = 2 if args.quick else max(1, args.repeats)
    variants = ["ipopt-exact"] if args.quick else [v for v in args.variants.split(",") if v]
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"unknown variant '{v}'; known: {', '.join(VARIANTS)}")
    summary, rows = run(args.width, repeats, variants)
    write_summary_and_rows(args.out, "bench_nlp", summary, rows)
    print(json.dumps({k: summary[k] for k in ("width_m", "quintic_baseline", "variants",
                                              "fastest_verified_variant")}, indent=1,
                     default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
