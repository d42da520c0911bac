"""``python -m benchmarks [--quick] --out DIR [--dask tcp://...] [--workers N]``, or
``python -m benchmarks --resummarise DIR`` to recompute a finished run's tables.

Runs the suite (see :mod:`benchmarks.suite`), writes ``DIR/results.json``, one CSV per family
and PNG figures, and prints the summary table. It asserts nothing: a planner's failures are
results. Exit code 0 when the run completed, 2 for bad options.
"""

from __future__ import annotations

import argparse
import os
import sys

from planner.errors import InputError
from planner.optimise.solver_cache import ENV_BUILD

#: Defaults that differ between quick (CI-sized) and full runs.
QUICK_DEFAULTS = {"ompl_budget_s": 2.0, "job_timeout_s": 40.0, "repeats": 1,
                  "tuning_trials": 2}
FULL_DEFAULTS = {"ompl_budget_s": 5.0, "job_timeout_s": 300.0, "repeats": 3,
                 "tuning_trials": 3}


def _csv(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(s.strip() for s in text.split(",") if s.strip())


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks",
        description="Benchmark suite across passage widths: the paper's schedule, the best "
                    "fixed-theta schedule, the NLP, the MPC and an OMPL peer, each verified on "
                    "the tracked trajectory, against the physical limit.")
    ap.add_argument("--quick", action="store_true", help="CI-sized sweeps (a few minutes)")
    ap.add_argument("--out", help="output folder (created); required unless --resummarise")
    ap.add_argument("--resummarise", metavar="DIR", default=None,
                    help="only recompute the tables of a finished run in DIR from its "
                         "results.json (rewrites results.json and summary.md) and print them")
    ap.add_argument("--dask", metavar="ADDRESS", default=None,
                    help="run on an existing Dask scheduler, e.g. tcp://SCHEDULER-HOST:8786")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="local worker processes (default: min(2, CPUs))")
    ap.add_argument("--planners", default=None,
                    help="comma-separated planners: registry names (paper, fixed-theta, nlp, "
                         "mpc, ompl, those of installed packages; plan-from-map "
                         "--list-planners) or module:callable (default: the five built-in)")
    ap.add_argument("--families", default=None, help="comma-separated family names")
    ap.add_argument("--max-cases", type=int, default=None,
                    help="keep only the first N cases of each family")
    ap.add_argument("--thin", type=int, default=1,
                    help="keep every K-th case of each family (first and last always)")
    ap.add_argument("--repeats", type=int, default=None,
                    help="plans per job for the solve-time median (quick 1, full 3)")
    ap.add_argument("--ompl-budget", type=float, default=None,
                    help="seconds per OMPL query (quick 2, full 5)")
    ap.add_argument("--job-timeout", type=float, default=None,
                    help="seconds before a job is stopped (quick 40, full 300)")
    ap.add_argument("--tuning-trials", type=int, default=None,
                    help="margins the fixed-theta baseline may try (quick 2, full 3)")
    ap.add_argument("--tracker", default="px4", choices=("px4", "mpc"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--limits", default=None, choices=("route", "straight"),
                    help="each width family's physical limit: route (bisected along its own "
                    "route with the independent oracle, benchmarks/oracle.py; minutes per "
                    "family) or straight (the straight-gap bound) (quick straight, full route)")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    from benchmarks.suite import (
        DEFAULT_PLANNERS,
        SuiteConfig,
        resummarise,
        run_suite,
        summary_table,
    )

    if args.resummarise is not None:
        try:
            results = resummarise(args.resummarise)
        except InputError as exc:
            print(f"python -m benchmarks: {exc}", file=sys.stderr)
            return 2
        print(summary_table(results))
        return 0
    if args.out is None:
        ap.error("--out is required (or --resummarise DIR)")

    d = QUICK_DEFAULTS if args.quick else FULL_DEFAULTS
    try:
        config = SuiteConfig(
            quick=args.quick, out=args.out, workers=args.workers, dask=args.dask,
            planners=_csv(args.planners) or DEFAULT_PLANNERS, families=_csv(args.families),
            max_cases=args.max_cases, thin=args.thin,
            repeats=d["repeats"] if args.repeats is None else args.repeats,
            ompl_budget_s=d["ompl_budget_s"] if args.ompl_budget is None else args.ompl_budget,
            job_timeout_s=d["job_timeout_s"] if args.job_timeout is None else args.job_timeout,
            tuning_trials=(d["tuning_trials"] if args.tuning_trials is None
                           else args.tuning_trials),
            tracker=args.tracker, seed=args.seed,
            limits=("straight" if args.quick else "route") if args.limits is None
            else args.limits)
    except InputError as exc:
        print(f"python -m benchmarks: {exc}", file=sys.stderr)
        return 2
    # The suite times compiled solvers: a miss compiles before its case goes on (a first,
    # untimed run then fills the cache for the timed one) rather than in the background,
    # which compiles a few structures at a time and solves the rest in memory meanwhile.
    os.environ.setdefault(ENV_BUILD, "wait")
    results = run_suite(config, progress=lambda msg: print(msg, flush=True),
                        plots=not args.no_plots)
    print()
    print(summary_table(results))
    print(f"\nwrote {os.path.join(args.out, 'results.json')} (elapsed "
          f"{results['elapsed_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
