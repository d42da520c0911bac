"""Micro-benchmark: the MPC in closed loop with a deviating dog on narrow-gap (40 s route).

Run from the repository root::

    python -m benchmarks.bench_mpc --out bench-out [--runs 100] [--width W] [--scheme rti|nlp]
        [--guide | --no-guide] [--quick]
    python -m benchmarks.bench_mpc --compare 2.3 2.0 --runs 20 --out bench-out
    python -m benchmarks.bench_mpc --held-out pillar-forest-v0 corridor-turn-v0 --runs 5 \
        --out bench-out
    python -m benchmarks.bench_mpc --campaign 20 --runs 2 --seed 3 --out bench-out


One controller is built (its horizon NLP and distance field; with ``--guide`` also the
mission's NLP plan that guides its warm steps, as the planner's default ``mpc.guide`` has it do;
``--no-guide`` leaves it out), its tracker tube rehearsed once on the nominal route as the
``mpc`` planner does (``mpc.tube_passes``; ``-O mpc.tube_passes=0`` leaves it out), then
``runs`` seeded closed loops
are flown (as :func:`planner.optimise.mpc.closed_loop_trials` does): the dog walks with a smooth
lateral
offset of up to 0.3 m and a speed off by up to 30 %, the MPC re-plans every control period, and
each run's formation is flown by the default tracker (the PX4-style cascade) around the actual
dog and verified densely, desired and tracked motion, as ``plan-from-map`` judges a flight: a
run *held* when both kept every constraint (``tracked_ok``; ``ok`` is the desired formation
alone, the figure these runs counted before 2026-12-24). The default width is the
team's narrowest passable width plus 0.3 m. Because a dog far off the centre line needs a wider gap
than the centred limit, each run's walked route is classed by the independent oracle
(:func:`benchmarks.oracle.check_route`, which shares no code with the planner): *feasible* (a
sequence of admissible shapes within the drones' speed limit keeps 2 cm to spare all along),
*infeasible* (no admissible shape at some instant) or *marginal* (neither shown); the MPC's
target counts the feasible runs. The planner's own long-gap model (the dog's largest offset
inside the wall against :func:`planner.optimise.limits.narrowest_passable_width` for that
offset, the class these figures used before) is kept as ``gap_model_passable``: it calls runs
impassable that the team passes by straddling a short wall. Writes ``OUT/bench_mpc.json`` (counts;
step times median / p99 / max over the warm-started steps, wall and processor time, the cold
first step of each run apart; fallbacks; the largest speed and acceleration margins a step
kept for the dog's prediction error, ``max_speed_margin_mps`` and ``max_accel_margin_mps2``)
and ``OUT/bench_mpc.csv`` (one row per run). Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from benchmarks.oracle import ShapeGrid, check_route
from benchmarks.records import machine, write_summary_and_rows
from environments.generators import narrow_gap
from planner.cli import parse_options
from planner.errors import ConfigError, InputError
from planner.optimise.limits import narrowest_passable_width
from planner.optimise.mpc import (
    DeviatedRoute,
    MPCController,
    MPCSettings,
    mission_guide,
    rehearse,
    simulate,
)
from planner.planners import builtin_registry


def _gap_offset(route: DeviatedRoute, meta: dict[str, Any]) -> float:
    """Largest |offset| of the dog from the gap's centre line while it is inside the wall, m."""
    t = np.linspace(0.0, route.duration, 4001)
    p = route.sample(t).position
    x0, x1 = meta["wall_x"]
    inside = (p[:, 0] >= x0) & (p[:, 0] <= x1)
    return float(np.max(np.abs(p[inside, 1] - meta["gap_centre_y"]))) if inside.any() else 0.0


def oracle_class(scenario: Any, route: Any, grid: ShapeGrid) -> dict[str, Any]:
    """The oracle's verdict on the dog walking ``route`` through ``scenario``'s scene:
    ``oracle_verdict`` (``feasible``, ``marginal`` or ``infeasible``) and its pointwise and
    linked spares, m (:class:`benchmarks.oracle.RouteVerdict`)."""
    walked = SimpleNamespace(scene=scenario.scene, route=route, team=scenario.team)
    v = check_route(walked, grid=grid)
    return {"oracle_verdict": v.verdict, "oracle_pointwise_spare_m": v.pointwise_spare_m,
            "oracle_linked_spare_m": v.linked_spare_m}


def tracked_verdict(scenario: Any, result: Any) -> tuple[bool, str]:
    """Whether the loop's formation, flown by the default tracker (the PX4-style cascade,
    no other disturbance) around the dog as it walked, keeps every constraint in its desired
    and its tracked motion (:func:`planner.pipeline.verify`, as ``plan-from-map`` judges a
    flight); and the first violation (``""`` when it held)."""
    from planner import pipeline

    desired = pipeline.desired_trajectory(scenario, result)
    tracked = pipeline.track(desired, scenario.team)
    report = pipeline.verify(scenario.team, scenario.scene, desired, tracked)
    return bool(report.ok), "" if report.ok else report.violations[0].message


def oracle_tally(rows: list[dict[str, Any]], held: str) -> dict[str, int]:
    """How many runs of each oracle class there are and how many held (``row[held]``). A
    held run the oracle calls infeasible contradicts the oracle or the verification, and is
    printed."""
    out: dict[str, int] = {}
    for verdict in ("feasible", "marginal", "infeasible"):
        mine = [r for r in rows if r["oracle_verdict"] == verdict]
        out[f"runs_oracle_{verdict}"] = len(mine)
        out[f"oracle_{verdict}_runs_ok"] = int(sum(bool(r[held]) for r in mine))
    if out["oracle_infeasible_runs_ok"]:
        print(f"WARNING: {out['oracle_infeasible_runs_ok']} run(s) held that the oracle calls "
              "infeasible: the oracle or the verification is wrong", file=sys.stderr)
    return out


def held_by_class(rows: list[dict[str, Any]], held: str) -> dict[str, int]:
    """:func:`oracle_tally`, and the same for the long-gap model's class."""
    out = oracle_tally(rows, held)
    model = [r for r in rows if r["gap_model_passable"]]
    out["runs_gap_model_passable"] = len(model)
    out["gap_model_passable_runs_ok"] = int(sum(bool(r[held]) for r in model))
    return out


def run(width: float, runs: int, seed: int, settings: MPCSettings) -> tuple[dict, list[dict]]:
    scenario = narrow_gap(width=width)
    # the mission as the mpc planner builds it (its problem defaults)
    problem = builtin_registry().settings("mpc").problem_for(scenario)
    team = scenario.team
    # with mpc.guide the mission's NLP plan guides the warm steps, as in the mpc planner
    guide, guide_s = mission_guide(scenario) if settings.guide else (None, 0.0)
    t0 = time.perf_counter()
    controller = MPCController(problem, settings, guide=guide)
    build = time.perf_counter() - t0
    # the tracker tube, as the mpc planner grows it: rehearsed once on the nominal route,
    # kept by every loop after it
    t0 = time.perf_counter()
    tube = rehearse(problem, controller).stats.get("tracker_tube") \
        if settings.tube_passes > 0 else None
    rehearsal_s = time.perf_counter() - t0
    grid = ShapeGrid.build(team)
    rows, all_steps, all_cpu, cold = [], [], [], []
    for s in range(seed, seed + runs):
        route = DeviatedRoute.random(problem.route, s)
        off = _gap_offset(route, scenario.metadata)
        need = narrowest_passable_width(team, round(off, 3)).width_m
        t0 = time.perf_counter()
        res = simulate(problem, route, controller=controller)
        wall = time.perf_counter() - t0
        tracked_ok, tracked_why = tracked_verdict(scenario, res) if res.plan is not None \
            else (False, res.reason)
        loop = res.closed_loop
        st = loop.solve_times_s
        # the first step of a run is the cold start (several linearisations from a guess)
        all_steps.append(st[1:])
        all_cpu.append(np.array([step.cpu_time_s for step in controller.steps[1:]]))
        cold.append(float(st[0]))
        why: dict[str, int] = {}
        for step in controller.steps:
            if not step.accepted:
                why[step.rejected_because] = why.get(step.rejected_because, 0) + 1
        rows.append({"seed": s, "lateral_m": route.deviation.lateral_m,
                     "speed_factor": route.deviation.speed_factor, "gap_offset_m": off,
                     "width_needed_m": need, "gap_model_passable": need <= width,
                     **oracle_class(scenario, route, grid), "ok": res.success,
                     "tracked_ok": tracked_ok, "first_tracked_violation": tracked_why,
                     "steps": int(st.size), "fallbacks": loop.fallbacks,
                     "rescued_steps": res.stats.get("rescued_steps"),
                     "max_speed_margin_mps": res.stats.get("max_speed_margin_mps"),
                     "max_accel_margin_mps2": res.stats.get("max_accel_margin_mps2"),
                     "rejected": json.dumps(why), "step_median_s": float(np.median(st)),
                     "step_max_s": float(np.max(st)), "wall_s": wall,
                     "first_violation": "" if res.success else loop.report.violations[0].message})
        held = "held" if tracked_ok else "tracked FAILED" if res.success else "FAILED"
        print(f"seed {s}: {held} (oracle: "
              f"{rows[-1]['oracle_verdict']}; gap offset {off:.3f} m, long-gap model needs "
              f"{need:.3f} m; {loop.fallbacks} fallbacks; {wall:.1f} s)", file=sys.stderr,
              flush=True)
    steps = np.concatenate(all_steps)
    cpu = np.concatenate(all_cpu)
    summary = {
        "scenario": scenario.name, "width_m": width,
        "limit_width_m": narrowest_passable_width(team).width_m, "runs": runs,
        # held: the tracked flight (and the desired formation) kept every constraint
        "runs_held": int(sum(r["tracked_ok"] for r in rows)),
        **held_by_class(rows, "tracked_ok"),
        # the desired formation alone (what these figures counted before the tracked flight)
        "runs_ok": int(sum(r["ok"] for r in rows)),
        "desired": {k: v for k, v in held_by_class(rows, "ok").items()
                    if k.endswith("_runs_ok")},
        "step_median_s": float(np.median(steps)), "step_p99_s": float(np.percentile(steps, 99)),
        "step_max_s": float(np.max(steps)), "steps": int(steps.size),
        # processor time of the same steps: what the step costs whatever else the machine runs
        "step_cpu_median_s": float(np.median(cpu)),
        "step_cpu_p99_s": float(np.percentile(cpu, 99)), "step_cpu_max_s": float(np.max(cpu)),
        "late_steps": int(np.sum(steps > settings.max_solve_s)),
        "cold_start_median_s": float(np.median(cold)), "cold_start_max_s": float(np.max(cold)),
        "fallback_steps": int(sum(r["fallbacks"] for r in rows)),
        # failed steps IPOPT solved again and flown (MPCSettings.rescue)
        "rescued_steps": int(sum(r["rescued_steps"] or 0 for r in rows)),
        **_largest_margins(rows),
        "build_time_s": build, "guided": guide is not None, "guide_time_s": guide_s,
        "tracker_tube": tube, "rehearsal_s": rehearsal_s,
        "settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__},
        "machine": machine(),
    }
    return summary, rows


def _largest_margins(rows: list[dict[str, Any]]) -> dict[str, float]:
    """The largest ``max_speed_margin_mps`` (m/s) and ``max_accel_margin_mps2`` (m/s^2)
    the MPC's steps kept for the dog's prediction error in any of ``rows`` (each key left
    out where no row has it)."""
    out: dict[str, float] = {}
    for key in ("max_speed_margin_mps", "max_accel_margin_mps2"):
        vals = [r[key] for r in rows if r.get(key) is not None]
        if vals:
            out[key] = float(max(vals))
    return out


def _walked_dog(width: float, seed: int) -> tuple[Any, Any]:
    """The centred gap of ``width`` and the dog as ``--disturbances dog --seed seed`` walks
    it there."""
    from planner.pipeline import disturbances_for
    from planner.simulate.closed_loop import walk_dog

    scenario = narrow_gap(width=width)
    return scenario, walk_dog(scenario.route, disturbances_for("dog"), seed)


def compare_one(width: float, seed: int, planner: str, options: dict[str, Any]) -> dict:
    """One ``plan-from-map`` run (:func:`pipeline_row`) of ``planner`` on the centred gap of
    ``width`` with ``--disturbances dog --seed seed``."""
    return {"width_m": width, **pipeline_row(narrow_gap(width=width), seed, planner, options)}


def pipeline_row(scenario: Any, seed: int, planner: str, options: dict[str, Any]) -> dict:
    """One ``plan-from-map`` run (:func:`planner.pipeline.run`, no figures) of ``planner`` on
    ``scenario`` with ``--disturbances dog --seed seed``: whether the tracked flight held
    every constraint, and the MPC's step figures from ``report.json``."""
    import tempfile

    from planner.pipeline import run as run_pipeline

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = run_pipeline(scenario, Path(tmp) / "plan", planner=planner,
                           disturbances="dog", seed=seed, plots=False,
                           planner_options=options or None)
    report = out.report
    stats = (report.get("plan") or {}).get("stats") or {}
    row = {"seed": seed, "planner": planner, "status": out.status,
           "held": out.status == "ok", "reason": report.get("reason", ""),
           "replans": len(report.get("replans") or ()), "wall_s": time.perf_counter() - t0,
           "min_clearance_m": report.get("min_clearance_m")}
    for key in ("median_step_s", "p99_step_s", "max_step_s", "median_step_cpu_s",
                "p99_step_cpu_s", "max_step_cpu_s", "late_steps", "fallback_steps",
                "rescued_steps",
                "steps", "stray_steps", "max_speed_margin_mps", "max_accel_margin_mps2"):
        if key in stats:
            row[key] = stats[key]
    return row


def label(name: str) -> str:
    """A scene's name in the held-out rows: the registry name, or a scene file's stem."""
    p = Path(name)
    return p.stem if p.suffix.lower() in (".yaml", ".yml") else name


def load_scene(name: str) -> Any:
    """The scenario of a registered scene (``pillar-forest-v0``) or of a scene file, as
    ``plan-from-map NAME`` loads it (:func:`planner.pipeline.load`); None when the file's map
    goal has no route for its team (:class:`planner.errors.InfeasibleError`)."""
    from planner.errors import InfeasibleError
    from planner.pipeline import load

    try:
        return load(name)
    except InfeasibleError:
        return None


def campaign_scenes(folder: Path, cases: int, seed: int, families: str | None = None,
                    teams: str = "default") -> list[str]:
    """Write ``cases`` scenes drawn as ``python -m benchmarks.campaign --cases N --seed S``
    draws them (``families`` and ``teams`` as its ``--families`` and ``--teams``) under
    ``folder``; returns their scene files, in the campaign's order."""
    from benchmarks.campaign import family_counts
    from benchmarks.campaign_scenes import make_cases, write_case

    return [str(write_case(case, folder))
            for case in make_cases(family_counts(cases, families), seed, teams=teams)]


def held_out(scenes: list[str], seeds: list[int], planners: list[str],
             options: dict[str, dict[str, Any]], save: Any = None) -> dict[str, Any]:
    """The planners on registered scenes or scene files (none of them the gap the MPC's
    margins were sized on) with the dog straying as ``--disturbances dog`` makes it: per scene
    and planner, the runs whose tracked flight held every constraint, among all seeds and per
    class of the oracle on the walked dog (a scene file whose map goal has no route is
    skipped). ``save(result)`` is called after every run."""
    from planner.pipeline import disturbances_for
    from planner.simulate.closed_loop import walk_dog

    rows: list[dict[str, Any]] = []
    for name in scenes:
        scenario = load_scene(name)
        if scenario is None:
            print(f"{label(name)}: no route for the team (the planner's route search refuses it); "
                  "skipped", file=sys.stderr, flush=True)
            continue
        grid = ShapeGrid.build(scenario.team)
        for seed in seeds:
            walked = walk_dog(scenario.route, disturbances_for("dog"), seed)
            judged = oracle_class(scenario, walked, grid)
            for planner in planners:
                row = {"scene": label(name), **pipeline_row(scenario, seed, planner,
                                                     options.get(planner, {})), **judged}
                rows.append(row)
                print(f"{label(name)} seed {seed} {planner}: {row['status']} (oracle: "
                      f"{row['oracle_verdict']}; {row['wall_s']:.0f} s) {row['reason'][:120]}",
                      file=sys.stderr, flush=True)
                if save is not None:
                    save(_held_out_summary(rows, scenes, planners))
    return _held_out_summary(rows, scenes, planners)


def _held_out_summary(rows: list[dict[str, Any]], scenes: list[str], planners: list[str]
                      ) -> dict[str, Any]:
    """Per scene and planner (and, over several scenes, ``all PLANNER`` over every one of
    them): runs, held, runs and held per oracle class, and for the MPC the median of the
    runs' median steps, the worst run's p99 step (wall and processor time) and the late
    steps."""

    def entry(mine: list[dict[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {"runs": len(mine), "held": sum(r["held"] for r in mine),
                               **oracle_tally(mine, "held")}
        p99 = [r["p99_step_s"] for r in mine if r.get("p99_step_s") is not None]
        if p99:
            out["median_step_s"] = float(np.median([r["median_step_s"] for r in mine
                                                    if r.get("median_step_s") is not None]))
            out["p99_step_s"] = float(np.max(p99))
            cpu = [r["p99_step_cpu_s"] for r in mine if r.get("p99_step_cpu_s") is not None]
            if cpu:
                out["p99_step_cpu_s"] = float(np.max(cpu))
            out["late_steps"] = int(sum(r.get("late_steps") or 0 for r in mine))
            out.update(_largest_margins(mine))
        return out

    summary: dict[str, Any] = {}
    for name in scenes:
        for planner in planners:
            summary[f"{label(name)} {planner}"] = entry(
                [r for r in rows if r["scene"] == label(name) and r["planner"] == planner])
    if len(scenes) > 1:
        for planner in planners:
            summary[f"all {planner}"] = entry([r for r in rows if r["planner"] == planner])
    return {"summary": summary, "rows": rows}


def compare(widths: list[float], seeds: list[int], planners: list[str],
            options: dict[str, dict[str, Any]], save: Any = None) -> dict[str, Any]:
    """MPC against the open-loop NLP on centred gaps with the dog straying as
    ``--disturbances dog`` makes it: per width and planner, the runs whose tracked flight
    held every constraint, among all seeds and per class of the oracle on the walked dog
    (:func:`oracle_class`). ``save(result)`` is called after every run (a long campaign keeps
    what it measured)."""
    rows: list[dict[str, Any]] = []
    grid = ShapeGrid.build(narrow_gap().team)
    for width in widths:
        for seed in seeds:
            scenario, walked = _walked_dog(width, seed)
            off = _gap_offset(walked, scenario.metadata)
            need = narrowest_passable_width(scenario.team, round(off, 3)).width_m
            judged = {"gap_offset_m": off, "width_needed_m": need,
                      "gap_model_passable": need <= width,
                      **oracle_class(scenario, walked, grid)}
            for planner in planners:
                row = compare_one(width, seed, planner, options.get(planner, {}))
                row.update(judged)
                rows.append(row)
                print(f"{width:.2f} m seed {seed} {planner}: {row['status']} (oracle: "
                      f"{row['oracle_verdict']}; dog off the centre line by {off:.3f} m, "
                      f"long-gap model needs {need:.3f} m; {row['wall_s']:.0f} s)"
                      f" {row['reason'][:120]}", file=sys.stderr, flush=True)
                if save is not None:
                    save(_compare_summary(rows, widths, planners))
    return _compare_summary(rows, widths, planners)


def _compare_summary(rows: list[dict[str, Any]], widths: list[float], planners: list[str]
                     ) -> dict[str, Any]:
    """Per width and planner: runs, held, runs and held per oracle class (:func:`held_by_class`),
    and the MPC's step figures (median of the runs' medians; largest p99 and max; summed late
    and fallback steps)."""
    summary: dict[str, Any] = {}
    for width in widths:
        for planner in planners:
            mine = [r for r in rows if r["width_m"] == width and r["planner"] == planner]
            entry = {"runs": len(mine), "held": sum(r["held"] for r in mine),
                     **held_by_class(mine, "held")}
            if planner == "mpc":
                for key, agg in (("median_step_s", np.median), ("p99_step_s", np.max),
                                 ("max_step_s", np.max), ("p99_step_cpu_s", np.max),
                                 ("late_steps", np.sum), ("fallback_steps", np.sum)):
                    vals = [r[key] for r in mine if r.get(key) is not None]
                    entry[key] = float(agg(vals)) if vals else None
            summary[f"{width:g} m {planner}"] = entry
    return {"summary": summary, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-out", help="output directory")
    ap.add_argument("--runs", type=int, default=100, help="seeded closed-loop runs")
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--width", type=float, default=None,
                    help="gap width, m (default: the team's limit + 0.3 m)")
    ap.add_argument("--period", type=float, default=0.2, help="control period, s")
    ap.add_argument("--scheme", default="rti", choices=["nlp", "rti"],
                    help="the warm step: one QP (rti, the default) or IPOPT to convergence "
                         "(nlp)")
    ap.add_argument("--guide", action=argparse.BooleanOptionalAction,
                    default=MPCSettings().guide,
                    help="the mission's NLP plan guides the warm steps (mpc.guide, the "
                         "planner's default); --no-guide: the loop alone")
    ap.add_argument("--quick", action="store_true", help="5 runs")
    ap.add_argument("--compare", type=float, nargs="+", metavar="WIDTH", default=None,
                    help="instead: plan-from-map's pipeline with --disturbances dog on centred "
                         "gaps of these widths, --planner mpc against --planner nlp, seeds "
                         "--seed .. --seed + --runs - 1; writes OUT/bench_mpc_compare.json")
    ap.add_argument("--held-out", nargs="+", metavar="SCENE", default=None,
                    help="instead: the same on these registered scenes (e.g. pillar-forest-v0 "
                         "corridor-turn-v0 paper-mixed-v0) or scene files; writes "
                         "OUT/bench_mpc_held_out.json")
    ap.add_argument("--campaign", type=int, default=None, metavar="N",
                    help="instead: the same on N scenes drawn as python -m benchmarks.campaign "
                         "--cases N --seed SEED draws them (written to OUT/scenes/), each "
                         "walked at --runs seeds from --seed; writes OUT/bench_mpc_held_out.json")
    ap.add_argument("--families", default=None, metavar="LIST",
                    help="with --campaign: the campaign's families (comma-separated)")
    ap.add_argument("--teams", default="default", metavar="MODE",
                    help="with --campaign: the default team in every scene, or a team drawn "
                         "per scene (default, random; as the campaign's --teams)")
    ap.add_argument("--planners", nargs="+", default=["mpc", "nlp"],
                    help="with --compare or --held-out: the planners (default mpc nlp)")
    ap.add_argument("--option", "-O", action="append", default=[], metavar="KEY=VALUE",
                    help="an MPC setting (mpc.*, repeatable), e.g. "
                         "-O mpc.speed_margin_window_s=0")
    args = ap.parse_args(argv)
    try:
        extra = parse_options(args.option, option="--option")
        for key in extra:
            if not key.startswith("mpc."):
                raise InputError(f"expected an mpc.* key, got {key!r}", field="--option")
        settings = replace(MPCSettings(period_s=args.period, scheme=args.scheme,
                                       guide=args.guide),
                           **{k[len("mpc."):]: v for k, v in extra.items()})
    except (InputError, ConfigError, TypeError) as e:
        print(f"bench_mpc: {e}", file=sys.stderr)
        return 2

    if sum(x is not None for x in (args.compare, args.held_out, args.campaign)) > 1:
        print("bench_mpc: give one of --compare, --held-out and --campaign", file=sys.stderr)
        return 2
    if args.campaign is not None:
        try:
            if args.campaign < 1:
                raise ConfigError(f"must be >= 1, got {args.campaign}", field="--campaign")
            args.held_out = campaign_scenes(Path(args.out) / "scenes", args.campaign,
                                            args.seed, args.families, args.teams)
        except ConfigError as e:
            print(f"bench_mpc: {e}", file=sys.stderr)
            return 2
    if args.compare or args.held_out:
        seeds = list(range(args.seed, args.seed + (5 if args.quick else max(1, args.runs))))
        mpc_opts = {"mpc.scheme": args.scheme, "mpc.period_s": args.period,
                    "mpc.guide": args.guide, **extra}
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        name = "bench_mpc_compare.json" if args.compare else "bench_mpc_held_out.json"

        def save(result: dict[str, Any]) -> None:
            where = {"widths_m": args.compare} if args.compare else \
                {"scenes": [label(name) for name in args.held_out]}
            if args.campaign is not None:
                where["campaign"] = {"cases": args.campaign, "seed": args.seed,
                                     "families": args.families, "teams": args.teams,
                                     "scene_files": "scenes/"}
            result.update(**where, seeds=seeds, mpc_options=mpc_opts, machine=machine())
            (out / name).write_text(json.dumps(result, indent=2, default=float))

        if args.compare:
            result = compare(args.compare, seeds, args.planners, {"mpc": mpc_opts}, save)
        else:
            result = held_out(args.held_out, seeds, args.planners, {"mpc": mpc_opts}, save)
        save(result)
        print(json.dumps(result["summary"], indent=1, default=float))
        return 0

    width = args.width if args.width is not None else \
        round(narrowest_passable_width(narrow_gap().team).width_m + 0.3, 3)
    runs = 5 if args.quick else max(1, args.runs)
    summary, rows = run(width, runs, args.seed, settings)
    write_summary_and_rows(args.out, "bench_mpc", summary, rows)
    print(json.dumps({k: v for k, v in summary.items() if k not in ("settings", "machine")},
                     indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
