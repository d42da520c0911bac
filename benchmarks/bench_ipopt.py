"""IPOPT options of the NLP, side by side on suite cases: iterations, time, cost, verdict.

Run from the repository root::

    python -m benchmarks.bench_ipopt --out DIR [--variant NAME=YAML ...] [--quick]

Each variant is a set of extra IPOPT options (``nlp.ipopt``, the same as ``plan-from-map -O
'nlp.ipopt={...}'``), applied last to every solve of the plan, and of planner options by their
dotted names (``nlp.open_spacing``, ``problem.knot_spacing``: the same as ``-O KEY=VALUE``),
e.g. ``--variant 'sparse={nlp.open_spacing: 3.0, mu_oracle: probing}'``; ``default`` (none) is
always run. The cases are fifteen of the headline suite's (narrow gaps centred and at 0.2 m
offset, the pillar forest, the corridor turn; ``--quick``: four), each planned by the whole
call ``plan-from-map --planner nlp`` makes (:func:`planner.pipeline.plan`: the passage check,
every solve, the dense verification, the tracker tube's passes). One untimed plan of every case
first compiles the solvers; then, per round, every case is planned by every variant in turn, so
the variants share the machine's state. Writes ``DIR/bench_ipopt.json`` (per variant: cases
verified, IPOPT iterations in all and per stage, the median planning call, its median ratio to
the default's over the cases both verified, the costs' change against the default's; and one
KKT system of the 1.8 m gap's NLP factorised by MUMPS and by CasADi's sparse LDL^T,
:func:`kkt_factorisation`), ``DIR/bench_ipopt.csv`` (one row per plan) and
``DIR/bench_ipopt.png``. Asserts nothing.

Iterations and costs are the machine-independent figures; wall times are medians over rounds
on a shared machine, read as ratios within one run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from benchmarks.records import machine, write_summary_and_rows
from planner.errors import ConfigError

#: The cases: registered scenario, its keyword arguments (widths in m).
CASES: tuple[tuple[str, dict[str, float]], ...] = (
    *(("narrow-gap-v0", {"width": w}) for w in (2.4, 2.1, 1.8, 1.68, 1.58, 1.52)),
    *(("narrow-gap-v0", {"width": w, "offset": 0.2}) for w in (2.1, 1.9, 1.78)),
    *(("pillar-forest-v0", {"channel": c}) for c in (2.2, 1.9, 1.7, 1.6)),
    *(("corridor-turn-v0", {"width": w}) for w in (2.6, 1.9)),
)
QUICK_CASES = (CASES[2], CASES[4], CASES[7], CASES[11])

#: Variants measured besides the default (each replaces the planner's own options of the
#: same names in every solve; the loose first solve runs without IPOPT's scaling by default).
VARIANTS: dict[str, dict[str, Any]] = {
    "scaled-first-solve": {"nlp_scaling_method": "gradient-based"},
    "no-scaling": {"nlp_scaling_method": "none"},
    "probing-mu": {"mu_oracle": "probing"},
}


def _case_name(name: str, kw: dict[str, float]) -> str:
    return name + "".join(f" {k}={v:g}" for k, v in kw.items())


def _stage(attempt: str) -> str:
    """The stage of an attempt's name (``guess-fit-1`` -> ``guess``, ``tube-2-both-1`` ->
    ``tube``)."""
    return attempt.split("-", 1)[0]


def run(cases: tuple[tuple[str, dict[str, float]], ...], variants: dict[str, dict[str, Any]],
        rounds: int = 1, progress: Any = None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Plan every case with every variant ``rounds`` times; returns the summary and the rows."""
    from environments import registry
    from planner import pipeline
    from planner.planners import builtin_registry

    say = progress or (lambda _m: None)
    reg = builtin_registry()
    settings = {"default": reg.settings("nlp")}
    for name, extra in variants.items():
        settings[name] = reg.settings("nlp", variant_options(extra))
    scenarios = [(_case_name(n, kw), registry.make(n, **kw)) for n, kw in cases]
    # compiles the solvers each structure needs, untimed: planner options can change the
    # structure (knots, points), IPOPT's cannot
    structural = ["default"] + [n for n, extra in variants.items()
                                if any("." in k for k in extra)]
    for case, sc in scenarios:
        for name in structural:
            pipeline.plan(sc, "nlp", registry=reg, settings=settings[name])
        say(f"compiled for {case}")
    rows: list[dict[str, Any]] = []
    for k in range(rounds):
        for case, sc in scenarios:
            for name, st in settings.items():
                t0 = time.perf_counter()
                res = pipeline.plan(sc, "nlp", registry=reg, settings=st)
                wall = time.perf_counter() - t0
                stages: dict[str, int] = {}
                for a in res.stats.get("attempts", []):
                    stages[_stage(a["name"])] = stages.get(_stage(a["name"]), 0) \
                        + int(a["iterations"])
                tried = res.stats.get("first_try") or {}
                if tried.get("iterations"):  # a first try with fewer points, not kept
                    stages["first_try"] = int(tried["iterations"])
                rows.append({"round": k, "case": case, "variant": name,
                             "success": bool(res.success), "status": res.status,
                             "iterations": int(res.iterations),
                             "solves": len(res.stats.get("attempts", [])),
                             "stage_iterations": " ".join(f"{s}:{n}"
                                                          for s, n in stages.items()),
                             "solver_s": float(res.solve_time_s), "wall_s": wall,
                             "objective": res.stats.get("objective")})
                say(f"round {k + 1} {case} {name}: {res.status}, {res.iterations} "
                    f"iterations, {wall:.2f} s")
    return _summary(rows, list(settings), rounds), rows


def variant_options(extra: dict[str, Any]) -> dict[str, Any]:
    """A variant's mapping as planner options: dotted names (``nlp.open_spacing``) as they
    are, the rest gathered as IPOPT's (``nlp.ipopt``)."""
    options = {k: v for k, v in extra.items() if "." in k}
    ipopt = {k: v for k, v in extra.items() if "." not in k}
    if ipopt:
        options["nlp.ipopt"] = ipopt
    return options


def kkt_factorisation(scenario: Any, repeats: int = 20) -> dict[str, Any]:
    """One KKT system of the plan's NLP factorised and solved by CasADi's linear solvers:
    MUMPS (the one IPOPT uses here) and CasADi's own sparse LDL^T, ms per call (medians).

    The matrix ``[[H + H^T + c I, J^T], [J, -c I]]`` has the sparsity of the NLP's Lagrangian
    Hessian ``H`` (upper triangle) and constraint Jacobian ``J`` as the solver sees them
    (padded to the compiled knot bucket where it is), with seeded values and a diagonal that
    makes it quasi-definite, so neither solver delays a pivot: the figures are the cost of
    the sparsity alone, not of IPOPT's inertia corrections.
    """
    import casadi as ca
    import numpy as np
    import scipy.sparse as sp

    from planner.optimise.nlp import NLPPlanner
    from planner.planners import builtin_registry

    problem = builtin_registry().settings("nlp").problem_for(scenario)
    planner = NLPPlanner()
    # the knots the plan places by need, as its solves have them
    knots = tuple(float(t) for t in planner.solve(problem).t_knots)
    solver = planner.transcription(replace(problem, knot_times=knots)).solver
    rng = np.random.default_rng(0)

    def matrix(sparsity: Any) -> Any:
        rows, cols = sparsity.get_triplet()
        return sp.csc_matrix((rng.uniform(-1.0, 1.0, len(rows)), (rows, cols)),
                             shape=(sparsity.size1(), sparsity.size2()))

    upper = matrix(solver.get_function("nlp_hess_l").sparsity_out(0))
    jac = matrix(solver.get_function("nlp_jac_g").sparsity_out(1))
    n, m = upper.shape[0], jac.shape[0]
    c = 10.0 * (1.0 + max(abs(upper).sum(axis=1).max(), abs(jac).sum(axis=1).max()))
    kkt = sp.bmat([[upper + upper.T + c * sp.eye(n), jac.T], [jac, -c * sp.eye(m)]]).tocsc()
    dense_rhs = ca.DM(rng.uniform(-1.0, 1.0, n + m))
    matrix_dm = ca.DM(kkt)
    out: dict[str, Any] = {"rows": int(n + m), "nonzeros": int(kkt.nnz), "variables": int(n),
                           "constraints": int(m)}
    for name in ("mumps", "ldl"):
        lin = ca.Linsol(f"kkt_{name}", name, matrix_dm.sparsity())
        lin.sfact(matrix_dm)
        fact, solve = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            lin.nfact(matrix_dm)
            t1 = time.perf_counter()
            x = lin.solve(matrix_dm, dense_rhs)
            solve.append(time.perf_counter() - t1)
            fact.append(t1 - t0)
        residual = float(np.max(np.abs(kkt @ np.asarray(x).ravel()
                                       - np.asarray(dense_rhs).ravel())))
        out[name] = {"factorise_ms": 1e3 * statistics.median(fact),
                     "solve_ms": 1e3 * statistics.median(solve), "residual": residual}
    return out


def _summary(rows: list[dict[str, Any]], names: list[str], rounds: int) -> dict[str, Any]:
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault((r["variant"], r["case"]), []).append(r)
    cases = sorted({r["case"] for r in rows}, key=[r["case"] for r in rows].index)

    def med(v: str, c: str, key: str) -> float:
        return float(statistics.median(r[key] for r in by[(v, c)]))

    out: dict[str, Any] = {}
    for v in names:
        ok = [c for c in cases if all(r["success"] for r in by[(v, c)])]
        both = [c for c in ok if all(r["success"] for r in by[("default", c)])]
        stages: dict[str, int] = {}
        for c in cases:
            for item in by[(v, c)][0]["stage_iterations"].split():
                s, n = item.split(":")
                stages[s] = stages.get(s, 0) + int(n)
        ratios = [med(v, c, "wall_s") / med("default", c, "wall_s") for c in both]
        costs = [by[(v, c)][0]["objective"] / by[("default", c)][0]["objective"] - 1.0
                 for c in both if by[("default", c)][0]["objective"]]
        out[v] = {
            "cases_verified": len(ok), "cases": len(cases),
            "iterations": sum(by[(v, c)][0]["iterations"] for c in cases),
            "stage_iterations": stages,
            "median_wall_s": float(statistics.median(med(v, c, "wall_s") for c in cases)),
            "median_wall_ratio_to_default": float(statistics.median(ratios)) if ratios
            else None,
            "cost_change_median": float(statistics.median(costs)) if costs else None,
            "cost_change_min": min(costs) if costs else None,
            "cost_change_max": max(costs) if costs else None,
        }
    return {"rounds": rounds, "cases": cases, "variants": out, "machine": machine()}


def plot(summary: dict[str, Any], rows: list[dict[str, Any]], path: Path) -> Path:
    """Iterations per variant (stacked by stage) and each case's planning call against the
    default's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summary["variants"])
    stages = sorted({s for v in summary["variants"].values() for s in v["stage_iterations"]})
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    bottom = [0] * len(names)
    for s in stages:
        h = [summary["variants"][n]["stage_iterations"].get(s, 0) for n in names]
        ax1.bar(names, h, bottom=bottom, label=s)
        bottom = [b + x for b, x in zip(bottom, h, strict=True)]
    ax1.set_ylabel(f"IPOPT iterations, {len(summary['cases'])} cases")
    ax1.legend(title="stage", fontsize=8)
    ax1.tick_params(axis="x", rotation=20)
    wall = {(r["variant"], r["case"]): [] for r in rows}
    for r in rows:
        wall[(r["variant"], r["case"])].append(r["wall_s"])
    for i, n in enumerate(names[1:], start=1):
        ratio = [statistics.median(wall[(n, c)]) / statistics.median(wall[("default", c)])
                 for c in summary["cases"]]
        ax2.scatter([i] * len(ratio), ratio, alpha=0.7)
    ax2.axhline(1.0, color="k", lw=0.8)
    ax2.set_xticks(range(1, len(names)), names[1:], rotation=20)
    ax2.set_ylabel("planning call / default's (per case)")
    fig.suptitle("NLP variants (extra IPOPT options, nlp.ipopt, or planner options) on suite "
                 "cases")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _variant(text: str) -> tuple[str, dict[str, Any]]:
    from planner.io.yamlfile import parse_yaml

    name, eq, value = text.partition("=")
    if not eq or not name:
        raise ConfigError(f"expected NAME=YAML, got {text!r}", field="--variant")
    options = parse_yaml(value, field="--variant")
    if not isinstance(options, dict):
        raise ConfigError(f"expected a mapping of IPOPT or planner options, got {value!r}",
                          field="--variant")
    return name, options


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=YAML",
                    help="a variant's extra IPOPT options and planner options (dotted), "
                         "e.g. 'ma27={linear_solver: ma27, hsllib: libhsl.so}', "
                         "'sparse={nlp.open_spacing: 3.0}' (repeatable; "
                         "default: " + ", ".join(VARIANTS) + ")")
    ap.add_argument("--rounds", type=int, default=1, help="timed plans per case and variant")
    ap.add_argument("--quick", action="store_true", help="four cases, the variants given")
    args = ap.parse_args(argv)
    try:
        variants = dict(_variant(v) for v in args.variant) if args.variant else dict(VARIANTS)
        if "default" in variants:
            raise ConfigError("'default' is always run; name the variant otherwise",
                              field="--variant")
        from planner.planners import builtin_registry

        for extra in variants.values():
            builtin_registry().settings("nlp", variant_options(extra))
    except ConfigError as exc:
        ap.error(str(exc))
    if args.rounds < 1:
        ap.error("--rounds: must be >= 1")
    summary, rows = run(QUICK_CASES if args.quick else CASES, variants, args.rounds,
                        progress=lambda m: print(m, file=sys.stderr, flush=True))
    from environments import registry

    name, kw = CASES[2]
    summary["kkt"] = dict(kkt_factorisation(registry.make(name, **kw)),
                          case=_case_name(name, kw))
    out = write_summary_and_rows(args.out, "bench_ipopt", summary, rows)
    plot(summary, rows, out / "bench_ipopt.png")
    for name, v in summary["variants"].items():
        print(f"{name}: {v['cases_verified']}/{v['cases']} verified, {v['iterations']} "
              f"iterations, median call {v['median_wall_s']:.2f} s, ratio "
              f"{v['median_wall_ratio_to_default']}, cost change median "
              f"{v['cost_change_median']}")
    k = summary["kkt"]
    print(f"KKT of {k['case']} ({k['rows']} rows, {k['nonzeros']} nonzeros): MUMPS "
          f"{k['mumps']['factorise_ms']:.2f} + {k['mumps']['solve_ms']:.2f} ms, LDL^T "
          f"{k['ldl']['factorise_ms']:.2f} + {k['ldl']['solve_ms']:.2f} ms (factorise + solve)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
