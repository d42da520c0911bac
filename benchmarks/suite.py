"""The benchmark suite: every planner on every case, verified on the tracked trajectory.

One *job* is one planner on one case: build the scenario from the registry, plan (repeated
``repeats`` times for the solve time), sample the desired trajectory, fly it with the
simulated tracker, and verify desired and tracked motion densely (FCL clearance, separation,
lambda2, enclosure, geofence, limits). A job succeeds only when that verification passes:

* ``ok``: verified on the desired and the tracked trajectory;
* ``unsafe``: the planner reported success, the suite's verification found a violation;
* ``rejected``: a schedule baseline (``paper``/``quintic``, ``fixed-theta``) whose plan failed
  the dense verification (flown anyway, so its metrics say by how much);
* ``infeasible`` / ``failed``: the planner returned no plan, or said its plan failed;
* ``timeout``: the job ran out of its wall-time budget;
* ``error``: the job raised (a bug; the message is kept);
* ``unavailable``: the planner is not part of this build; neither a success nor a failure.

Every planner is reached through the planner registry (:mod:`planner.planners`), and planned
and flown through :func:`planner.pipeline.plan_and_fly`, the re-plan loop ``plan-from-map``
runs: the suite measures what users run. A user's planner (registered on a
:class:`planner.planners.PlannerRegistry` passed as ``SuiteConfig.registry``, declared by an
installed package, or given as ``module:callable``) runs like the built-in ones.

Jobs are independent, so they run in parallel: on local processes by default
(:class:`concurrent.futures.ProcessPoolExecutor`; each job in a child process that is killed at
its timeout), or on a Dask cluster given its scheduler address (jobs then run in the worker
processes without a hard timeout; the planners' own budgets apply).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import json
import math
import multiprocessing as mp
import os
import statistics
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.families import (
    FAMILY_NAMES,
    SCALING_FAMILIES,
    Family,
    LimitSpec,
    build_families,
)
from planner.errors import ConfigError, InputError, PlannerError

__all__ = [
    "DEFAULT_PLANNERS",
    "SuiteConfig",
    "planner_availability",
    "preload",
    "make_jobs",
    "job_order",
    "run_job",
    "run_job_guarded",
    "execute",
    "aggregate",
    "write_results",
    "summary_table",
    "markdown_table",
    "paired_solve_times",
    "resummarise",
    "run_suite",
]

#: Planners run by default, in report order: registry names (``paper`` is the registry's
#: alias of ``quintic``, kept as the results' historical key).
DEFAULT_PLANNERS: tuple[str, ...] = ("paper", "fixed-theta", "nlp", "mpc", "ompl")
#: The schedule baselines: their plans are flown even when they fail the dense check.
_SCHEDULES = ("paper", "quintic", "fixed-theta")

#: The fixed-theta baseline "tuned by hand": ``(wall_margin_m, shape_margin_m,
#: blend_safety)`` tried in order (tighter and faster first), the first whose flight verifies
#: is kept; the failed trials' time is ``tuning_time_s``.
FIXED_THETA_TUNING: tuple[tuple[float, float, float], ...] = (
    (0.01, 0.0, 1.25), (0.03, 0.02, 1.6), (0.06, 0.05, 2.5))

#: Per-run fields written to the CSV files, in column order.
RUN_FIELDS: tuple[str, ...] = (
    "family", "case_id", "planner", "scenario", "width_m", "offset_m", "x_value",
    "route_width_m", "status",
    "success", "planner_claimed_success", "verified_desired", "verified_tracked",
    "min_clearance_m", "min_separation_m", "min_lambda2", "min_enclosure_margin_m",
    "max_tracking_error_m", "deformation_effort", "solve_time_s", "track_time_s",
    "verify_time_s", "wall_time_s", "planner_reported_solve_s", "tuning_time_s", "replans",
    "n_violations", "reason",
)


@dataclass(frozen=True)
class SuiteConfig:
    """What to run and how.

    Attributes
    ----------
    quick
        CI-sized sweeps (see :mod:`benchmarks.families`).
    out
        Output folder (created), for ``results.json``, CSVs, PNGs and per-job logs.
    workers
        Local worker processes (>= 1); ignored with ``dask``.
    dask
        Address of an existing Dask scheduler (``tcp://host:port``), or ``None``.
    planners
        Planners to run: registry names (see ``plan-from-map --list-planners``) or
        ``module:callable``; reported in this order.
    families
        Family names to run (default all).
    max_cases
        Keep only the first ``max_cases`` cases of each family (``None``: all).
    thin
        Keep every ``thin``-th case of each family (always its first and last), to run a
        coarser sweep (>= 1).
    repeats
        Plans per job for the solve-time median (>= 1; the first plan is the one flown).
    ompl_budget_s
        Time budget of one OMPL query, s.
    job_timeout_s
        Wall time one job may take before it is killed and counted as ``timeout``, s
        (local processes only).
    tuning_trials
        How many of the :data:`FIXED_THETA_TUNING` margins the fixed-theta baseline may try
        (1 to 3).
    tracker
        ``px4`` or ``mpc`` (the simulated drones' controller).
    seed
        Seed of the tracker's disturbances and of OMPL.
    limits
        ``route``: each width family's physical limit along its own route, bisected with the
        independent oracle (:func:`route_limit`, a few minutes per family); ``straight``: the
        straight-gap bound at the family's offset for every family; ``None``: ``straight``
        in quick mode, else ``route``.
    registry
        The planner registry (default :func:`planner.planners.builtin_registry`); pass one to
        run planners registered at run time. Not written to ``results.json``.
    """

    quick: bool = False
    out: str = "bench-out"
    workers: int = 2
    dask: str | None = None
    planners: tuple[str, ...] = DEFAULT_PLANNERS
    families: tuple[str, ...] | None = None
    max_cases: int | None = None
    thin: int = 1
    repeats: int = 1
    ompl_budget_s: float = 5.0
    job_timeout_s: float = 300.0
    tuning_trials: int = 3
    tracker: str = "px4"
    seed: int = 0
    limits: str | None = None
    registry: Any = None

    def __post_init__(self) -> None:
        def integer(name: str, lo: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"expected an integer >= {lo}, got {v!r}", field=f"--{name}")

        integer("workers", 1)
        integer("repeats", 1)
        integer("seed", 0)
        integer("thin", 1)
        integer("tuning_trials", 1)
        if self.tuning_trials > len(FIXED_THETA_TUNING):
            raise ConfigError(f"at most {len(FIXED_THETA_TUNING)}, got {self.tuning_trials}",
                              field="--tuning-trials")
        if self.max_cases is not None:
            integer("max_cases", 1)
        for name in ("ompl_budget_s", "job_timeout_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0.0:
                raise ConfigError(f"expected a positive number of seconds, got {v!r}",
                                  field=f"--{name.replace('_', '-')}")
        object.__setattr__(self, "planners", tuple(dict.fromkeys(self.planners)))
        registry = _registry(self.registry)
        for p in self.planners:
            try:
                registry.spec(p)
            except ConfigError as exc:
                raise ConfigError(exc.problem, field="--planners") from None
        if not self.planners:
            raise ConfigError("no planner selected", field="--planners")
        if self.families is not None:
            object.__setattr__(self, "families", tuple(self.families))
            known = FAMILY_NAMES + SCALING_FAMILIES
            for f in self.families:
                if f not in known:
                    raise ConfigError(f"unknown family '{f}', expected some of "
                                      f"{', '.join(known)}", field="--families")
        if self.limits is None:
            object.__setattr__(self, "limits", "straight" if self.quick else "route")
        if self.limits not in ("route", "straight"):
            raise ConfigError(f"unknown limits '{self.limits}', expected route or straight",
                              field="--limits")
        if self.tracker not in ("px4", "mpc"):
            raise ConfigError(f"unknown tracker '{self.tracker}', expected px4 or mpc",
                              field="--tracker")
        if self.dask is not None and not isinstance(self.dask, str):
            raise ConfigError(f"expected a scheduler address, got {self.dask!r}",
                              field="--dask")


# ----------------------------------------------------------------------------------------------
# availability
# ----------------------------------------------------------------------------------------------
def _registry(registry: Any = None) -> Any:
    from planner.planners import builtin_registry

    return registry if registry is not None else builtin_registry()


def planner_availability(name: str, registry: Any = None) -> str | None:
    """``None`` when planner ``name`` can run in this build, else why not (one line)."""
    return _registry(registry).availability(name)


#: Modules the pipeline and the planners import on first use, besides each planner's own
#: module and its ``requires``. :func:`preload` imports them before any plan is timed: the
#: first plan in a process otherwise counts Python's imports as planning time (OMPL's path
#: imported SciPy's interpolate on its first smoothing, 0.4-0.8 s of its 0.7-1.1 s on the
#: 2.1 m gap, against 0.3 s for every later plan; on scenes of meshes, such as the corridor
#: turn, every job's plan imported trimesh, about 0.6 s). ``tests/test_benchmarks.py`` checks
#: that a preloaded process imports nothing more while it plans.
PRELOAD_MODULES = (
    "planner.pipeline", "scipy.interpolate", "shapely", "trimesh", "environments.distance_field",
    "planner.model.smoothing", "planner.verification.checks", "planner.simulate.closed_loop",
    "planner.simulate.tracking_error", "planner.optimise.ends",
    "planner.optimise.shape_search", "planner.optimise.tube",
)


def preload(planners: Sequence[str], registry: Any = None) -> None:
    """Import what the pipeline and each available planner of ``planners`` import on first
    use (:data:`PRELOAD_MODULES`, the planner's module and its ``requires``), so that a
    timed plan measures planning; a planner that cannot run is left to its job to report."""
    import importlib

    reg = _registry(registry)
    for name in PRELOAD_MODULES:
        importlib.import_module(name)
    for name in dict.fromkeys(planners):
        try:
            if reg.availability(name) is not None:
                continue
            reg.resolve(name)
            requires = reg.spec(name).requires
        except (ConfigError, PlannerError):
            continue  # its job records why it cannot run
        for module in requires:
            importlib.import_module(module)


# ----------------------------------------------------------------------------------------------
# one job
# ----------------------------------------------------------------------------------------------
def make_jobs(families: Sequence[Family], config: SuiteConfig) -> list[dict[str, Any]]:
    """One job dict per (case, planner); picklable, independent of each other."""
    jobs = []
    for fam in families:
        cases = fam.cases
        if config.thin > 1:
            keep = set(range(0, len(cases), config.thin)) | {len(cases) - 1}
            cases = tuple(c for k, c in enumerate(cases) if k in keep)
        if config.max_cases is not None:
            cases = cases[: config.max_cases]
        for case in cases:
            for planner in config.planners:
                jobs.append({
                    "id": f"{fam.name}/{case.case_id}/{planner}",
                    "family": fam.name, "case_id": case.case_id, "scenario": case.scenario,
                    "params": dict(case.params), "width_m": case.width_m,
                    "offset_m": case.offset_m, "x_value": case.x_value, "planner": planner,
                    "repeats": config.repeats, "ompl_budget_s": config.ompl_budget_s,
                    "tracker": config.tracker, "seed": config.seed,
                    "tuning_trials": config.tuning_trials, "registry": config.registry,
                })
    return jobs


def _finite_or_none(v: Any) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _measured_width(scenario: Any) -> float | None:
    """Narrowest free width across the route, m (``None`` in free space)."""
    from planner.optimise.limits import route_width_profile

    if scenario.scene is None:
        return None
    prof = route_width_profile(scenario.scene, scenario.route, scenario.team)
    return float(np.min(prof.width))


def _job_options(planner: str, job: dict[str, Any]) -> dict[str, Any]:
    """The suite's options for a planner (``-O`` keys): OMPL's budget and seed, and the
    fixed-theta baseline's hand-tuned margins."""
    if planner == "ompl":
        return {"ompl.time_budget_s": float(job["ompl_budget_s"]), "ompl.seed": int(job["seed"])}
    if planner == "fixed-theta":
        wall, shape, slow = job.get("tuning") or FIXED_THETA_TUNING[0]
        return {"baseline.wall_margin_m": wall, "baseline.shape_margin_m": shape,
                "baseline.blend_safety": slow}
    return {}


def _plan_once(planner: str, scenario: Any, job: dict[str, Any], settings: Any = None) -> Any:
    """One plan, exactly as ``plan-from-map --planner NAME`` makes it (the MPC in closed loop
    along the route)."""
    from planner import pipeline

    registry = _registry(job.get("registry"))
    if settings is None:
        settings = registry.settings(planner, _job_options(planner, job))
    return pipeline.plan(scenario, planner, registry=registry, settings=settings)


def _plan_and_fly(planner: str, scenario: Any, job: dict[str, Any], rec: dict[str, Any],
                  baseline: bool) -> tuple[Any, list[float]]:
    """Plan (``repeats`` times for the solve time) and fly, through the re-plan loop of
    :func:`planner.pipeline.plan_and_fly`; fills ``rec``. Returns the first plan's result
    and the wall times of every plan made (re-plans add theirs to each repeat's)."""
    from planner import pipeline

    registry = _registry(job.get("registry"))
    walls: list[float] = []
    first: list[Any] = []

    def attempt(settings: Any) -> Any:
        results, times = [], []
        for _ in range(int(job["repeats"]) if not walls else 1):
            # Solve time is the wall time of the whole planning call (problem construction,
            # solve, the planner's own checks): what a user waits for, the same for every
            # planner. The planner's own figure is kept beside it.
            t_plan = time.perf_counter()
            results.append(_plan_once(planner, scenario, job, settings))
            times.append(time.perf_counter() - t_plan)
        if walls:  # a re-plan: every repeat would have made it too
            walls[:] = [w + times[0] for w in walls]
        else:
            walls.extend(times)
            first.append(results[0])
            rec["planner_reported_solve_s"] = float(statistics.median(
                [float(r.solve_time_s) for r in results]))
        result = results[0]
        rec["solve_times_s"] = list(walls)
        rec["solve_time_s"] = float(statistics.median(walls))
        rec["planner_claimed_success"] = bool(result.success)
        rec["planner_stats"] = {k: v for k, v in (result.stats or {}).items()
                                if isinstance(v, (bool, int, float, str)) or v is None}
        if result.plan is None or (not baseline and not result.success):
            rec.update(status=result.status if result.status in ("infeasible", "failed")
                       else "failed", success=False,
                       reason=result.reason or f"the {planner} planner returned no verified plan")
            return pipeline.Flown(result)
        report = _fly(scenario, result, job, rec, baseline)
        return pipeline.Flown(result, None if rec["success"] else report, rec["reason"])

    settings = registry.settings(planner, _job_options(planner, job))
    _, replans = pipeline.plan_and_fly(planner, settings, attempt, registry=registry,
                                       room=lambda limits: pipeline.replan_room(scenario,
                                                                                limits))
    rec["replans"] = len(replans)
    return first[0], walls


def _effort(desired: Any) -> float:
    """Integral of the squared rates of ``(l2, l3, theta2, theta3)`` over the mission,
    (m^2 + rad^2) / s."""
    t = np.asarray(desired.t, float)
    r = np.asarray(desired.formation.rates, float)[:, :4]
    y = np.sum(r * r, axis=1)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _base_record(job: dict[str, Any]) -> dict[str, Any]:
    rec = {k: job.get(k) for k in ("family", "case_id", "planner", "scenario", "width_m",
                                   "offset_m", "x_value")}
    rec.update({"status": None, "success": False, "planner_claimed_success": None,
                "verified_desired": None, "verified_tracked": None, "reason": "",
                "solve_time_s": None, "solve_times_s": [], "planner_reported_solve_s": None,
                "tuning_time_s": None, "replans": 0, "track_time_s": None,
                "verify_time_s": None, "wall_time_s": None, "n_violations": None,
                "violations": []})
    for k in ("min_clearance_m", "min_separation_m", "min_lambda2", "min_enclosure_margin_m",
              "max_tracking_error_m", "deformation_effort"):
        rec[k] = None
    return rec


def _fly(scenario: Any, result: Any, job: dict[str, Any], rec: dict[str, Any],
         baseline: bool) -> Any:
    """Sample, track and verify one plan; fill the verdict and metrics into ``rec``.

    Returns the verification report (desired and tracked).
    """
    from planner import pipeline

    desired = pipeline.desired_trajectory(scenario, result)
    t0 = time.perf_counter()
    tracked = pipeline.track(desired, scenario.team, job["tracker"], seed=int(job["seed"]))
    t1 = time.perf_counter()
    report = pipeline.verify(scenario.team, scenario.scene, desired, tracked)
    t2 = time.perf_counter()
    viol = list(report.violations)
    rec.update(
        track_time_s=t1 - t0, verify_time_s=t2 - t1,
        verified_desired=not any(v.trajectory == "desired" for v in viol),
        verified_tracked=not any(v.trajectory == "tracked" for v in viol),
        min_clearance_m=_finite_or_none(report.min_clearance_m),
        min_separation_m=_finite_or_none(report.min_separation_m),
        min_lambda2=_finite_or_none(report.min_lambda2),
        min_enclosure_margin_m=_finite_or_none(report.min_enclosure_margin_m),
        max_tracking_error_m=_finite_or_none(report.max_tracking_error_m),
        deformation_effort=_effort(desired), n_violations=len(viol),
        violations=[v.message for v in viol[:5]],
    )
    ok = bool(report.ok) and not viol
    rec["success"] = ok
    if ok:
        rec["status"] = "ok"
        rec["reason"] = ""
    else:
        rec["status"] = "rejected" if baseline else "unsafe"
        rec["reason"] = "; ".join(v.message for v in viol[:2]) or "verification failed"
    return report


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """Run one planner on one case and verify the flown result; never raises.

    Returns
    -------
    A JSON-serialisable record with the fields of :data:`RUN_FIELDS` plus ``solve_times_s``
    and the first violations (``violations``).
    """
    wall0 = time.perf_counter()
    rec = _base_record(job)
    planner = job["planner"]
    why = planner_availability(planner, job.get("registry"))
    if why is not None:
        rec.update(status="unavailable", reason=why, wall_time_s=0.0)
        return rec
    try:
        from environments.registry import builtin_registry

        preload([planner], job.get("registry"))  # free where the suite's process did it
        scenario = builtin_registry().make(job["scenario"], **job["params"])
        # the narrowest free width the route meets, measured: a family's width parameter
        # can be a lower bound of it (the pillar forest's channel)
        rec["route_width_m"] = _measured_width(scenario)
        if rec["width_m"] is None:
            rec["width_m"] = rec["route_width_m"]
            if rec["x_value"] is None:
                rec["x_value"] = rec["width_m"]
        baseline = planner in _SCHEDULES
        rungs = (FIXED_THETA_TUNING[: int(job.get("tuning_trials", 3))]
                 if planner == "fixed-theta" else (None,))
        tuning_s = 0.0
        for k, rung in enumerate(rungs):
            t_job = time.perf_counter()
            _plan_and_fly(planner, scenario, dict(job, tuning=rung), rec, baseline)
            if rung is not None:
                rec["tuning"] = {"wall_margin_m": rung[0], "shape_margin_m": rung[1],
                                 "blend_safety": rung[2], "trials": k + 1}
            if rec["success"] or k == len(rungs) - 1 or rec["status"] not in ("rejected",):
                break
            # A failed trial is part of tuning the baseline by hand: it costs a flight.
            tuning_s += time.perf_counter() - t_job
        rec["tuning_time_s"] = tuning_s
    except Exception as exc:  # noqa: BLE001 - a job's crash is a result, recorded with its cause
        rec["status"] = "error"
        rec["success"] = False
        rec["reason"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
        rec["traceback"] = traceback.format_exc(limit=8)
    rec["wall_time_s"] = time.perf_counter() - wall0
    return rec


def _child(job: dict[str, Any], conn: Any, log_path: str | None) -> None:
    if log_path:
        # Solvers print to the C-level stdout/stderr; keep that in the job's log.
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
    rec = run_job(job)
    conn.send(rec)
    conn.close()
    sys.stdout.flush()
    # Skip interpreter teardown: some bindings report spurious leaks at exit.
    os._exit(0)


def run_job_guarded(job: dict[str, Any], timeout_s: float = 300.0,
                    log_dir: str | None = None) -> dict[str, Any]:
    """:func:`run_job` in a child process that is killed after ``timeout_s`` seconds."""
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    log_path = None
    if log_dir:
        log_path = os.path.join(log_dir, job["id"].replace("/", "__") + ".log")
    proc = ctx.Process(target=_child, args=(job, send, log_path))
    t0 = time.perf_counter()
    proc.start()
    send.close()
    rec = None
    if recv.poll(timeout_s):
        try:
            rec = recv.recv()
        except EOFError:
            rec = None
        proc.join(timeout=5.0)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if rec is None:
        rec = _base_record(job)
        elapsed = time.perf_counter() - t0
        if elapsed >= timeout_s:
            # The solve time of a stopped job is unknown; its budget is a lower bound.
            rec.update(status="timeout", reason=f"the job took more than {timeout_s:.0f} s "
                       "and was stopped", solve_time_s=float(timeout_s), wall_time_s=elapsed)
        else:
            rec.update(status="error", reason=f"the job's process died (exit code "
                       f"{proc.exitcode})", wall_time_s=elapsed)
    return rec


def _expected_cost(job: dict[str, Any]) -> float:
    return {"nlp": 4.0, "mpc": 3.0, "ompl": 2.0}.get(job["planner"], 1.0)


def job_order(jobs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The order the jobs run in: case by case (in the order given), and within a case the
    costly planners first.

    A case's planners run one after another, so the ratio of two planners' times on it
    compares runs seconds apart, not runs at the two ends of the suite on a machine whose
    speed moves while it runs (the pillar forest's NLP plans took 1.5-2.3 s in a headline run
    that ran every NLP job first, then every MPC job, then OMPL's, and 0.9-1.6 s in a run of
    their own minutes later). Within a case the costly planner first, so with several workers
    a case's short jobs fill the gaps.
    """
    cases: dict[tuple[str, str], int] = {}
    for job in jobs:
        cases.setdefault((job["family"], job["case_id"]), len(cases))
    return sorted(jobs, key=lambda j: (cases[(j["family"], j["case_id"])], -_expected_cost(j)))


def execute(jobs: Sequence[dict[str, Any]], config: SuiteConfig,
            progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Run the jobs in parallel (local processes or Dask) and return their records."""
    say = progress or (lambda _msg: None)
    ordered = job_order(jobs)
    out: list[dict[str, Any]] = []
    log_dir = os.path.join(config.out, "logs")
    os.makedirs(log_dir, exist_ok=True)
    if not config.dask:
        # once here, so that every forked job starts with the imports done
        preload([j["planner"] for j in jobs], config.registry)

    def done(rec: dict[str, Any]) -> None:
        out.append(rec)
        say(f"[{len(out)}/{len(jobs)}] {rec['family']} {rec['case_id']} {rec['planner']}: "
            f"{rec['status']}" + (f" ({rec['reason'][:90]})" if rec["status"] not in
                                   ("ok",) and rec["reason"] else ""))

    if config.dask:
        from distributed import Client, as_completed

        with Client(config.dask, timeout="30s") as client:
            futures = client.map(run_job, ordered, pure=False,
                                 key=[f"bench-{j['id']}-{k}" for k, j in enumerate(ordered)])
            for fut in as_completed(futures):
                done(fut.result())
    elif config.workers == 1:
        for job in ordered:
            done(run_job_guarded(job, config.job_timeout_s, log_dir))
    else:
        with cf.ProcessPoolExecutor(max_workers=config.workers,
                                    mp_context=mp.get_context("fork")) as pool:
            futs = [pool.submit(run_job_guarded, job, config.job_timeout_s, log_dir)
                    for job in ordered]
            for fut in cf.as_completed(futs):
                done(fut.result())
    return out


# ----------------------------------------------------------------------------------------------
# aggregation
# ----------------------------------------------------------------------------------------------
#: Width resolution of a family's route limit, m.
LIMIT_TOL_M = 0.005
#: Route sampling of the oracle when it bisects a family's limit, s (the tightest samples are
#: polished by SLSQP whatever the step).
LIMIT_ORACLE_DT_S = 0.4


def _oracle_at(spec: LimitSpec, variant: dict[str, Any], width: float, grid: Any,
               settings: Any) -> dict[str, Any] | None:
    """The oracle's summary of the route at ``width`` with ``pointwise`` (a shape clears the
    obstacles at every sample and agent 1 is within ``v_max``) and ``linked`` (and a sequence
    of them can be flown within ``v_max``: linked spare >= 0) added; ``None`` when the
    generator refuses the width."""
    from benchmarks.oracle import check_route
    from environments.registry import builtin_registry

    try:
        scenario = builtin_registry().make(spec.scenario, **variant,
                                           **{spec.width_param: width})
    except ConfigError:
        return None
    verdict = check_route(scenario, settings, grid)
    pointwise = verdict.pointwise_spare_m >= 0.0 and not verdict.lead_too_fast
    return {**verdict.summary(), "pointwise": pointwise,
            "linked": pointwise and verdict.linked_spare_m >= 0.0}


def _bisect(test: Callable[[float], bool], lo: float, hi: float, tol: float) -> float:
    """Smallest width in ``(lo, hi]`` passing ``test`` to ``tol`` (``test(hi)`` holds)."""
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if test(mid):
            hi = mid
        else:
            lo = mid
    return hi


def route_limit(spec: LimitSpec, lo_m: float, hi_m: float, *, tol_m: float = LIMIT_TOL_M,
                dt_s: float = LIMIT_ORACLE_DT_S, settings: Any = None) -> dict[str, Any]:
    """A family's physical limit along its own route, by bisection with the oracle.

    For each variant of ``spec``, the narrowest width in ``[lo_m, hi_m]`` at which the
    independent oracle (:func:`benchmarks.oracle.check_route`: exact distances, its own
    formation model, no planner code) finds a shape-by-shape feasible path: a sequence of
    admissible grid shapes, flyable within ``v_max``, that clears the obstacles at every sample
    of the route (linked spare >= 0). The oracle's grid makes that spare about 0.01 m
    pessimistic, so this limit is an upper bound of the true one by about 0.02 m of width;
    ``limit_pointwise_m`` is the narrowest width at which a shape (polished by SLSQP) exists at
    every sample, ignoring how shapes link in time: a lower bound. The family's limit is the
    largest over the variants. ``settings`` (an :class:`benchmarks.oracle.OracleSettings`)
    replaces the oracle's defaults with ``dt_s``.

    Returns
    -------
    dict
        ``limit_m`` (``None`` when even ``hi_m`` fails), ``limit_pointwise_m``,
        ``limit_method``, ``limit_at_lo`` (``lo_m`` already passes: the limit is at most
        ``lo_m``), ``limit_tightest_xy`` (where the binding variant is tightest at its limit).
    """
    from benchmarks.oracle import OracleSettings, ShapeGrid
    from planner.model.formation import Team

    settings = OracleSettings(dt_s=dt_s) if settings is None else settings
    grid = ShapeGrid.build(Team(), settings)
    out: dict[str, Any] = {"limit_m": None, "limit_pointwise_m": None,
                           "limit_method": "oracle bisection along the route (benchmarks/"
                           "oracle.py)", "limit_at_lo": False, "limit_tightest_xy": None}
    for variant in spec.variants:
        seen: dict[float, dict[str, Any] | None] = {}

        def at(w: float, variant: dict[str, Any] = variant,
               seen: dict[float, dict[str, Any] | None] = seen) -> dict[str, Any]:
            if w not in seen:
                seen[w] = _oracle_at(spec, variant, w, grid, settings)
            return seen[w] or {"pointwise": False, "linked": False}

        if not at(hi_m)["linked"]:
            return {**out, "limit_m": None, "limit_pointwise_m": None}
        at_lo = at(lo_m)["linked"]
        pw = lo_m if at(lo_m)["pointwise"] else _bisect(lambda w: at(w)["pointwise"], lo_m,
                                                         hi_m, tol_m)
        # a linked path implies a shape at every sample: start from the widths already seen
        top = min(w for w, r in seen.items() if r and r["linked"])
        bottom = max([pw - tol_m] + [w for w, r in seen.items() if not (r and r["linked"])
                                     and w < top])
        lk = lo_m if at_lo else _bisect(lambda w: at(w)["linked"], bottom, top, tol_m)
        if out["limit_m"] is None or lk > out["limit_m"]:
            out.update(limit_m=float(lk), limit_at_lo=bool(at_lo),
                       limit_tightest_xy=at(lk).get("tightest_xy"))
        out["limit_pointwise_m"] = max(float(pw), out["limit_pointwise_m"] or 0.0)
    return out


def family_limits(families: Sequence[Family], method: str = "route"
                  ) -> dict[str, dict[str, Any]]:
    """Physical limit and the two baseline shape widths of each family, m.

    ``method = "route"``: a family with a :class:`~benchmarks.families.LimitSpec` gets its own
    limit along its route (:func:`route_limit`); the others (real maps) and every family with
    ``method = "straight"`` get the straight-gap bound at their offset (``limit_method``
    says which). ``straight_limit_m`` is the straight-gap bound in both cases.
    """
    from planner.model.formation import Team
    from planner.optimise.baselines import PAPER_SHAPE
    from planner.optimise.limits import fixed_theta_width, narrowest_passable_width, shape_width

    team = Team()
    out: dict[str, dict[str, Any]] = {}
    for fam in families:
        off = fam.limit_offset_m
        if off is None:
            out[fam.name] = {"limit_m": None, "limit_method": None, "straight_limit_m": None,
                             "fixed_theta_m": None, "paper_shape_m": None}
            continue
        paper = [PAPER_SHAPE[0], PAPER_SHAPE[1], team.theta2_0, team.theta3_0]
        straight = narrowest_passable_width(team, off).width_m
        entry: dict[str, Any] = {"limit_m": straight, "limit_method": "straight-gap bound",
                                 "straight_limit_m": straight,
                                 "fixed_theta_m": fixed_theta_width(team, off).width_m,
                                 "paper_shape_m": shape_width(team, paper, off)}
        if method == "route" and fam.limit_spec is not None:
            # a route at least as wide as the widest case, down to well below the straight
            # bound (an off-centre dog can pass a little narrower than a centred one)
            widths = [c.width_m for c in fam.cases if c.width_m is not None]
            hi = max([3.0, *widths])
            entry.update(route_limit(fam.limit_spec, 0.9 * narrowest_passable_width(team).width_m,
                                     hi))
        out[fam.name] = entry
    return out


def _planner_summary(runs: list[dict[str, Any]], limit: float | None) -> dict[str, Any]:
    counted = [r for r in runs if r["status"] != "unavailable"]
    summary: dict[str, Any] = {"available": bool(counted) or not runs,
                               "n_runs": len(counted),
                               "n_success": sum(1 for r in counted if r["success"]),
                               "n_unsafe": sum(1 for r in counted if r["status"] == "unsafe"),
                               "n_timeout": sum(1 for r in counted if r["status"] == "timeout"),
                               "n_error": sum(1 for r in counted if r["status"] == "error")}
    if runs and not counted:
        summary["unavailable_reason"] = runs[0]["reason"]
    summary["success_rate"] = (summary["n_success"] / len(counted)) if counted else None
    widths = [r["width_m"] for r in counted if r["success"] and r["width_m"] is not None]
    summary["narrowest_passed_m"] = min(widths) if widths else None
    # The narrowest width above which every case was passed (no lucky isolated successes).
    contiguous = None
    for r in sorted((r for r in counted if r["width_m"] is not None),
                    key=lambda r: -r["width_m"]):
        if not r["success"]:
            break
        contiguous = r["width_m"]
    summary["narrowest_contiguous_m"] = contiguous
    np_ = summary["narrowest_passed_m"]
    summary["ratio_to_limit"] = (np_ / limit) if (np_ is not None and limit) else None
    times = [r["solve_time_s"] for r in counted if r["solve_time_s"] is not None]
    summary["median_solve_s"] = float(statistics.median(times)) if times else None
    ok_times = [r["solve_time_s"] for r in counted
                if r["success"] and r["solve_time_s"] is not None]
    summary["median_solve_s_success"] = float(statistics.median(ok_times)) if ok_times else None
    summary["runs"] = sorted(runs, key=lambda r: (-(r["x_value"] or 0.0), r["case_id"]))
    return summary


#: The (planner, peer) pairs whose solve times the tables compare.
_PAIRS = (("nlp", "paper"), ("nlp", "ompl"), ("mpc", "paper"), ("mpc", "ompl"))


def paired_solve_times(runs_a: Sequence[dict[str, Any]], runs_b: Sequence[dict[str, Any]]
                       ) -> dict[str, Any]:
    """Solve times of two planners over the cases both passed (``success``), s.

    A planner's median over all its cases counts a failure at whatever it cost: OMPL's
    failures run to its time budget and the NLP's refusals take milliseconds, so the ratio of
    those medians says little about either planner's speed where both work. This compares
    the two on the same cases: ``n`` cases, each planner's median over them and ``ratio``
    (first over second; ``None`` when no case was passed by both).
    """
    ok_b = {r["case_id"]: r["solve_time_s"] for r in runs_b
            if r["success"] and r["solve_time_s"] is not None}
    both = [(r["solve_time_s"], ok_b[r["case_id"]]) for r in runs_a
            if r["success"] and r["solve_time_s"] is not None and r["case_id"] in ok_b]
    if not both:
        return {"n": 0, "median_a_s": None, "median_b_s": None, "ratio": None}
    a = float(statistics.median(t for t, _ in both))
    b = float(statistics.median(t for _, t in both))
    return {"n": len(both), "median_a_s": a, "median_b_s": b,
            "ratio": (a / b) if b > 0 else None}


def paired_entries(family: dict[str, Any]) -> dict[str, Any]:
    """:func:`paired_solve_times` of every pair in :data:`_PAIRS` that ``family`` (a
    ``results.json`` family entry, with its planners' runs) has."""
    pl = family["planners"]
    return {f"{a}/{b}": paired_solve_times(pl[a]["runs"], pl[b]["runs"])
            for a, b in _PAIRS if a in pl and b in pl}


def write_summary(results: dict[str, Any], out: str | os.PathLike) -> Path:
    """``summary.md`` (the plain-text and Markdown tables) in ``out``; returns its path."""
    path = Path(out) / "summary.md"
    path.write_text(summary_table(results) + "\n\n" + markdown_table(results) + "\n",
                    encoding="utf-8")
    return path


def resummarise(folder: str | os.PathLike) -> dict[str, Any]:
    """Recompute the derived tables of a finished run from its ``results.json`` (the paired
    solve times of runs written before they existed) and rewrite it and ``summary.md``; the
    runs themselves are not touched."""
    path = Path(folder) / "results.json"
    try:
        results = json.loads(path.read_text(encoding="utf-8"))
        for fam in results["families"].values():
            fam["paired"] = paired_entries(fam)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"not a suite results file ({exc})", file=path) from exc
    write_results(results, folder)
    write_summary(results, folder)
    return results


def aggregate(families: Sequence[Family], runs: Sequence[dict[str, Any]],
              config: SuiteConfig, *, elapsed_s: float | None = None) -> dict[str, Any]:
    """The ``results.json`` document."""
    limits = family_limits(families, config.limits)
    out: dict[str, Any] = {"families": {}}
    for fam in families:
        entry: dict[str, Any] = {"description": fam.description, "x_label": fam.x_label,
                                 **limits[fam.name], "planners": {}}
        for p in config.planners:
            mine = [r for r in runs if r["family"] == fam.name and r["planner"] == p]
            entry["planners"][p] = _planner_summary(mine, limits[fam.name]["limit_m"])
        entry["paired"] = paired_entries(entry)
        out["families"][fam.name] = entry
    out["config"] = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
                     if f.name != "registry"}
    out["machine"] = {"cpu_count": os.cpu_count(), "python": sys.version.split()[0]}
    out["elapsed_s"] = elapsed_s
    return out


def write_results(results: dict[str, Any], out: str | os.PathLike) -> list[Path]:
    """``results.json`` and one CSV per family in ``out``; returns the paths written."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    path = folder / "results.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=1, default=_json_default), encoding="utf-8")
    tmp.replace(path)
    paths.append(path)
    for name, fam in results["families"].items():
        p = folder / f"{name}.csv"
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=list(RUN_FIELDS), extrasaction="ignore")
            w.writeheader()
            for planner in fam["planners"].values():
                for r in planner["runs"]:
                    w.writerow({k: r.get(k) for k in RUN_FIELDS})
        paths.append(p)
    return paths


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if dataclasses.is_dataclass(o):
        return {f.name: getattr(o, f.name) for f in dataclasses.fields(o)}
    return str(o)


def _cell(s: dict[str, Any]) -> str:
    if not s["available"]:
        return "n/a"
    if s["n_runs"] == 0:
        return "-"
    np_ = s["narrowest_passed_m"]
    rate = f"{100.0 * s['success_rate']:.0f}%"
    if np_ is None:
        return f"none {rate}"
    ratio = f" ({s['ratio_to_limit']:.2f})" if s["ratio_to_limit"] is not None else ""
    return f"{np_:.2f}{ratio} {rate}"


def _number(v: Any) -> str:
    return f"{v:.3f}" if v else "-"


def _limit_cell(f: dict[str, Any]) -> str:
    """The family's limit, starred when computed along its own route."""
    own = str(f.get("limit_method") or "").startswith("oracle")
    return _number(f.get("limit_m")) + ("*" if own and f.get("limit_m") else "")


def summary_table(results: dict[str, Any]) -> str:
    """Plain-text tables: narrowest passed (ratio to limit) and success rate; solve times."""
    fams = results["families"]
    planners = list(next(iter(fams.values()))["planners"]) if fams else []
    head = ["family", "limit m", "straight m"] + planners
    rows = []
    for name, f in fams.items():
        rows.append([name, _limit_cell(f), _number(f.get("straight_limit_m"))]
                    + [_cell(f["planners"][p]) for p in planners])
    trows = []
    for name, f in fams.items():
        cells = []
        for p in planners:
            s = f["planners"][p]
            m = s["median_solve_s"]
            cells.append("n/a" if not s["available"] else ("-" if m is None else f"{m:.2f}"))
        trows.append([name] + cells)
    unsafe = [(name, p, f["planners"][p]["n_unsafe"]) for name, f in fams.items()
              for p in planners if f["planners"][p]["n_unsafe"]]

    def fmt(header: list[str], body: list[list[str]]) -> str:
        w = [max(len(str(r[k])) for r in [header] + body) for k in range(len(header))]
        line = "  ".join(h.ljust(w[k]) for k, h in enumerate(header))
        sep = "  ".join("-" * w[k] for k in range(len(header)))
        return "\n".join([line, sep] + ["  ".join(str(c).ljust(w[k]) for k, c in enumerate(r))
                                        for r in body])

    text = ["Narrowest width passed, m (ratio to the family's physical limit), and success "
            "rate; success = verified on the tracked trajectory; limit: * = the family's own "
            "along its route (oracle bisection), else the straight-gap bound",
            fmt(head, rows), "", "Median solve time, s", fmt(["family"] + planners, trows)]
    keys = [k for k in (f"{a}/{b}" for a, b in _PAIRS)
            if any(k in f.get("paired", {}) for f in fams.values())]
    if keys:
        prows = [[name] + [_paired_cell(f, k) for k in keys] for name, f in fams.items()]
        text += ["", "Solve-time ratio over the cases both planners passed (number of cases)",
                 fmt(["family"] + keys, prows)]
    if unsafe:
        text += ["", "Plans the planner called safe that failed the suite's verification: "
                 + ", ".join(f"{p} on {n} x{k}" for n, p, k in unsafe)]
    return "\n".join(text)


def markdown_table(results: dict[str, Any]) -> str:
    """The headline tables in Markdown: narrowest width passed / limit and success rate per
    planner and family; median solve times and their ratios to the paper's schedule and OMPL.
    """
    fams = results["families"]
    planners = list(next(iter(fams.values()))["planners"]) if fams else []

    def cell(s: dict[str, Any]) -> str:
        if not s["available"]:
            return "n/a"
        if not s["n_runs"]:
            return "-"
        rate = f"{100.0 * s['success_rate']:.0f}%"
        np_ = s["narrowest_passed_m"]
        if np_ is None:
            return f"none, {rate}"
        ratio = f" ({s['ratio_to_limit']:.2f})" if s["ratio_to_limit"] is not None else ""
        return f"{np_:.2f}{ratio}, {rate}"

    lines = ["| family | limit (m) | straight gap (m) | " + " | ".join(planners) + " |",
             "|---|---|---|" + "---|" * len(planners)]
    for name, f in fams.items():
        lines.append(f"| {name} | {_limit_cell(f)} | {_number(f.get('straight_limit_m'))} | "
                     + " | ".join(cell(f["planners"][p]) for p in planners) + " |")
    pairs = [f"{a}/{b}" for a, b in _PAIRS if a in planners and b in planners]
    lines += ["", "Median solve time over all cases, s (a failure counts at what it cost), and "
              "the ratio of two planners' medians over the cases both passed (number of "
              "those cases in brackets)", "",
              "| family | " + " | ".join(f"{p} (s)" for p in planners) + " | "
              + " | ".join(f"{k}, both passed" for k in pairs) + " |",
              "|---|" + "---|" * (len(planners) + len(pairs))]
    for name, f in fams.items():
        med = {p: (f["planners"][p]["median_solve_s"] if f["planners"][p]["available"]
                   else None) for p in planners}
        cells = ["-" if med[p] is None else f"{med[p]:.2f}" for p in planners]
        lines.append(f"| {name} | " + " | ".join(cells + [_paired_cell(f, k) for k in pairs])
                     + " |")
    return "\n".join(lines)


def _paired_cell(family: dict[str, Any], key: str) -> str:
    """``ratio (n)`` of a family's paired solve times, ``-`` where no case was passed by
    both (or the results predate the pairing)."""
    pr = family.get("paired", {}).get(key)
    if not pr or pr["ratio"] is None:
        return "-"
    return f"{pr['ratio']:.2f} ({pr['n']})"


def run_suite(config: SuiteConfig, progress: Callable[[str], None] | None = None,
              *, plots: bool = True) -> dict[str, Any]:
    """Build the families, run every job, write ``results.json``, CSVs and plots."""
    from planner.model.formation import Team
    from planner.optimise.limits import narrowest_passable_width

    say = progress or (lambda _msg: None)
    t0 = time.perf_counter()
    team = Team()
    limits = {o: narrowest_passable_width(team, o).width_m for o in (0.0, 0.1, 0.2, 0.3)}
    families = build_families(config.quick, limits, config.families)
    jobs = make_jobs(families, config)
    for p in config.planners:
        why = planner_availability(p, config.registry)
        if why:
            say(f"planner '{p}' is unavailable ({why}); recorded as such")
    say(f"{len(jobs)} jobs over {len(families)} families"
        + (f" on Dask at {config.dask}" if config.dask else f" on {config.workers} processes"))
    runs = execute(jobs, config, say)
    results = aggregate(families, runs, config, elapsed_s=time.perf_counter() - t0)
    write_results(results, config.out)
    if plots:
        from benchmarks.plots import write_plots

        write_plots(results, config.out)
    results["elapsed_s"] = time.perf_counter() - t0
    write_results(results, config.out)
    write_summary(results, config.out)
    return results
