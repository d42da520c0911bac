"""Speed of the planners side by side in one session, as a user runs them, and how it scales.

Run from the repository root::

    python -m benchmarks.bench_speed --out bench-out [--repeats 3] [--quick]
        [--scenes paper-mixed-v0] [--pipelines quintic,nlp-warm] [--no-scaling] [--limits]

Part 1, pipelines: for each scene, one process per command as a user types it
(``plan-from-map SCENE --no-plots``), interleaved so load on the machine hits every pipeline
alike: ``--planner quintic``; the NLP with a cold solver cache (a fresh, empty cache folder: the
first run builds its solver in memory and compiles it in the background, as a user's first run
does), with the same cold cache waiting for the compile (``nlp-compile``,
``QFP_SOLVER_BUILD=wait``: what the compile itself costs) and with a warm one (a folder filled
before); the MPC (``--planner mpc``, warm); and the OMPL peer (``--planner ompl``). Each
process's wall time is measured from outside; the plan stage's own time and, for the MPC,
report.json's step statistics (``plan.stats``) are read back. A background compile a cold run
started is waited for (untimed) before the next command.

Part 2, scaling, in this process with solvers built in memory (a compile per size would
dominate): the NLP's build and solve time on the narrow gap against mission length (20-320 s)
and on a free walk against drone count (3-12, interior agents on a grid inside the triangle).

Part 3 (``--limits``), passage sizing: the work the NLP's passage pre-check asks of
:mod:`planner.optimise.limits` (two offsets and one fit between walls) in a fresh process per run,
with the IPOPT polish against the original SLSQP one, interleaved, at least five rounds.

Writes ``OUT/bench_speed.json`` and ``OUT/bench_speed.png``; asserts nothing. Medians of the
repeats; ratios are against the quintic command measured in the same session.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.records import machine

#: Scenes timed in part 1 (registered names).
SCENES = ("paper-mixed-v0", "narrow-gap-v0")
#: Mission lengths of part 2, s.
LENGTHS_S = (20.0, 40.0, 80.0, 160.0, 320.0)
#: Drone counts of part 2.
DRONES = (3, 6, 9, 12)
#: Pipelines of part 1, in the order they are run within a repeat.
PIPELINES = ("quintic", "nlp-cold", "nlp-compile", "nlp-warm", "mpc", "ompl")
#: Pipelines run once per scene on a fresh cache folder.
_COLD = ("nlp-cold", "nlp-compile")


def _command(pipeline: str, scene: str, out: Path) -> list[str]:
    planner = pipeline.split("-")[0]
    return [sys.executable, "-m", "planner", scene, "--no-plots", "-q", "--out", str(out),
            "--planner", planner]


def _time_process(pipeline: str, scene: str, work: Path, cache_dir: Path,
                  build: str = "background") -> dict[str, Any]:
    """Run one command in its own process; wall time and what its report says. A compile it
    left running in the background is then waited for, outside the timed call."""
    from planner.optimise.solver_cache import SolverCache

    out = work / f"out-{pipeline}"
    env = dict(os.environ, MPLBACKEND="Agg", QFP_CACHE_DIR=str(cache_dir),
               QFP_SOLVER_CACHE="on", QFP_SOLVER_BUILD=build)
    t0 = time.perf_counter()
    proc = subprocess.run(_command(pipeline, scene, out), env=env, capture_output=True,
                          text=True)
    wall = time.perf_counter() - t0
    SolverCache(root=cache_dir).wait_for_builds()
    row: dict[str, Any] = {"pipeline": pipeline, "scene": scene, "wall_s": wall,
                           "exit_code": proc.returncode}
    report = out / "report.json"
    if report.is_file():
        rep = json.loads(report.read_text())
        row["status"] = rep.get("status")
        row["solve_time_s"] = rep.get("solve_time_s")
        stats = (rep.get("plan") or {}).get("stats") or {}
        for k in ("build_time_s", "total_time_s", "median_step_s", "p99_step_s", "max_step_s",
                  "late_steps", "fallback_steps", "steps"):
            if k in stats:
                row[k] = stats[k]
    return row


def pipelines(scenes: tuple[str, ...], repeats: int, work: Path,
              names: tuple[str, ...] = PIPELINES) -> list[dict[str, Any]]:
    """Part 1: the pipelines ``names`` on every scene, ``repeats`` interleaved rounds."""
    rows = []
    for scene in scenes:
        warm_dir = work / f"cache-{scene}"
        for name in ("nlp-warm", "mpc"):
            if name in names:
                # warm means compiled before: one untimed run that waits for its compile
                _time_process(name, scene, work, warm_dir, build="wait")
        for rep in range(repeats):
            for name in names:
                if name in _COLD and rep > 0:
                    continue  # one compile per scene and structure is what a user pays
                cache_dir = Path(tempfile.mkdtemp(dir=work)) if name in _COLD else warm_dir
                row = _time_process(name, scene, work, cache_dir,
                                    build="wait" if name == "nlp-compile" else "background")
                row["repeat"] = rep
                rows.append(row)
                print(f"{scene} {name} #{rep}: {row['wall_s']:.2f} s "
                      f"({row.get('status', row.get('error', '?'))})", file=sys.stderr,
                      flush=True)
    return rows


def _team(n: int) -> Any:
    """The default team with ``n - 3`` interior agents on a barycentric grid inside its
    reference triangle (the triangle grown with the count so they keep ``d_sep`` apart)."""
    from planner.model.formation import Team

    if n == 3:
        return Team()
    k = n - 3
    rows = int(np.ceil((np.sqrt(8 * k + 1) - 1) / 2))  # least r with r (r + 1) / 2 >= k
    grown = Team(l0=Team().l0 * (1.0 + 0.5 * rows), l1_0=Team().l1_0 * (1.0 + 0.5 * rows))
    tri = grown.reference_positions()[:3]
    m = rows + 2
    pts = [tuple(np.array([i, j, m - i - j], float) / m @ tri)
           for i in range(1, m) for j in range(1, m - i)]
    return Team(l0=grown.l0, l1_0=grown.l1_0, d_sep=Team().d_sep, interior=tuple(pts[:k]))


def scaling(lengths: tuple[float, ...] = LENGTHS_S, drones: tuple[int, ...] = DRONES
            ) -> dict[str, list[dict[str, Any]]]:
    """Part 2: NLP build and solve time against mission length (s) and drone count."""
    from environments.generators import narrow_gap
    from environments.routes import StraightRoute
    from planner.optimise.nlp import NLPOptions, NLPPlanner
    from planner.optimise.problem import PlanningProblem

    out: dict[str, list[dict[str, Any]]] = {"length": [], "drones": []}
    for length in lengths:
        pb = PlanningProblem.from_scenario(narrow_gap(route_length=0.3 * length))
        out["length"].append(_solve_row(NLPPlanner(NLPOptions(), solver_cache=None), pb,
                                        mission_s=length))
    for n in drones:
        try:
            team = _team(n)
        except Exception as exc:  # noqa: BLE001 - a team that cannot be built is a row
            out["drones"].append({"drones": n, "error": str(exc)})
            continue
        pb = PlanningProblem(route=StraightRoute(length=12.0), team=team)
        out["drones"].append(_solve_row(NLPPlanner(NLPOptions(), solver_cache=None), pb,
                                        drones=n))
    return out


def _solve_row(planner: Any, pb: Any, **tag: Any) -> dict[str, Any]:
    t0 = time.perf_counter()
    res = planner.solve(pb)
    row = {**tag, "status": res.status, "wall_s": time.perf_counter() - t0,
           "build_s": float(res.stats.get("build_time_s", np.nan)),
           "solve_s": float(res.solve_time_s), "iterations": int(res.iterations),
           "knots": int(pb.n_knots), "points": int(pb.t_points.size),
           "variables": int(res.stats.get("n_variables", 0))}
    print(f"scaling {tag}: {row['wall_s']:.2f} s ({res.status})", file=sys.stderr, flush=True)
    return row


#: Part 3's work in a fresh process: what the passage pre-check of one plan asks for (two
#: offsets, one fit between walls), timed after the shared imports (CasADi, the model).
_LIMITS_SNIPPET = """
import json, sys, time
from planner.model.formation import Team
from planner.optimise.limits import narrowest_passable_width, widest_fitting_design
method = sys.argv[1]
team = Team()
t0 = time.perf_counter()
w = [narrowest_passable_width(team, o, method=method).width_m for o in (0.0, 0.2)]
t1 = time.perf_counter()
fit = widest_fitting_design(team, 0.8, 0.9, fixed_theta=False, method=method)
t2 = time.perf_counter()
print(json.dumps({"narrowest_s": t1 - t0, "fit_s": t2 - t1, "total_s": t2 - t0,
                  "widths_m": w, "fit": [float(v) for v in fit]}))
"""


def limits_speed(repeats: int) -> dict[str, Any]:
    """Part 3: passage sizing with each local solver, one fresh process per run, interleaved
    (so the SLSQP runs pay SciPy's import, as the pre-check did before IPOPT)."""
    rows = []
    env = dict(os.environ, MPLBACKEND="Agg")
    for rep in range(max(5, repeats)):
        for method in ("ipopt", "slsqp"):
            proc = subprocess.run([sys.executable, "-c", _LIMITS_SNIPPET, method], env=env,
                                  capture_output=True, text=True, check=True)
            row = json.loads(proc.stdout.strip().splitlines()[-1])
            rows.append({"method": method, "repeat": rep, **row})
            print(f"limits {method} #{rep}: {row['total_s']:.3f} s", file=sys.stderr,
                  flush=True)
    summary: dict[str, Any] = {}
    for method in ("ipopt", "slsqp"):
        sel = [r for r in rows if r["method"] == method]
        summary[method] = {k: float(np.median([r[k] for r in sel]))
                           for k in ("narrowest_s", "fit_s", "total_s")}
    summary["ratio_ipopt_to_slsqp"] = summary["ipopt"]["total_s"] / summary["slsqp"]["total_s"]
    return {"summary": summary, "runs": rows}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians per scene and pipeline, and ratios against the quintic command."""
    out: dict[str, Any] = {}
    for scene in sorted({r["scene"] for r in rows}):
        per: dict[str, Any] = {}
        for name in PIPELINES:
            sel = [r for r in rows if r["scene"] == scene and r["pipeline"] == name]
            if not sel:
                continue
            wall = float(np.median([r["wall_s"] for r in sel]))
            per[name] = {"wall_median_s": wall, "runs": len(sel),
                         "statuses": sorted({str(r.get("status")) for r in sel})}
            for k in ("solve_time_s", "median_step_s", "p99_step_s", "max_step_s",
                      "late_steps", "fallback_steps"):
                vals = [r[k] for r in sel if r.get(k) is not None]
                if vals:
                    per[name][k] = float(np.median(vals))
        q = per.get("quintic", {}).get("wall_median_s")
        quintic = {r["repeat"]: r["wall_s"] for r in rows
                   if r["scene"] == scene and r["pipeline"] == "quintic"}
        for name, v in per.items():
            v["ratio_to_quintic"] = v["wall_median_s"] / q if q else None
            # the same ratio round by round: load that drifts during a session moves both
            # commands of a round alike, so the median of these is the steadier figure
            paired = [r["wall_s"] / quintic[r["repeat"]] for r in rows
                      if r["scene"] == scene and r["pipeline"] == name
                      and r["repeat"] in quintic]
            v["paired_ratio_median"] = float(np.median(paired)) if paired else None
        out[scene] = per
    return out


def figure(summary: dict[str, Any], scale: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    scenes = list(summary)
    names = [n for n in PIPELINES if any(n in summary[s] for s in scenes)]
    width = 0.8 / max(1, len(names))
    for k, name in enumerate(names):
        vals = [summary[s].get(name, {}).get("wall_median_s", np.nan) for s in scenes]
        pos = np.arange(len(scenes)) + (k - len(names) / 2 + 0.5) * width
        bars = ax.bar(pos, vals, width, label=name)
        for bar, s in zip(bars, scenes, strict=True):
            if "ok" not in summary[s].get(name, {}).get("statuses", ["ok"]):
                bar.set_hatch("//")  # no verified plan (exit 3): timed all the same
    ax.set_xticks(np.arange(len(scenes)), scenes)
    ax.set_yscale("log")
    ax.set_ylim(bottom=0.1)  # bars from one floor for every run, or short ones look tiny
    ax.set_ylabel("wall time per command, s (median)")
    ax.set_title("one process per command (hatched: no verified plan)")
    ax.legend(fontsize=8)
    for ax, key, xlabel in ((axes[1], "length", "mission length, s"),
                            (axes[2], "drones", "drones")):
        sel = [r for r in scale.get(key, []) if "wall_s" in r]
        if not sel:
            ax.text(0.5, 0.5, "not measured in this run (--no-scaling)", ha="center",
                    va="center", transform=ax.transAxes)
            ax.set_axis_off()
            continue
        xs = [r["mission_s" if key == "length" else "drones"] for r in sel]
        for field_, label in (("build_s", "build (in memory)"), ("solve_s", "solve"),
                              ("wall_s", "whole plan")):
            ax.plot(xs, [r[field_] for r in sel], "o-", label=label)
        if len(xs) >= 2:
            # the linear trend through the first point, for comparison
            ref = sel[0]["wall_s"] / xs[0]
            ax.plot(xs, [ref * x for x in xs], "k:", label="linear from the first")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("s")
        ax.set_title(f"NLP cost vs {xlabel}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-out", help="output directory")
    ap.add_argument("--repeats", type=int, default=3, help="rounds of part 1")
    ap.add_argument("--quick", action="store_true",
                    help="one round, paper-mixed only, three lengths and two team sizes")
    ap.add_argument("--no-scaling", action="store_true", help="skip part 2")
    ap.add_argument("--scenes", default=None,
                    help=f"comma-separated registered scenes (default {','.join(SCENES)})")
    ap.add_argument("--pipelines", default=None,
                    help=f"comma-separated subset of {','.join(PIPELINES)} (default all)")
    ap.add_argument("--limits", action="store_true",
                    help="part 3: passage sizing with IPOPT against SLSQP, fresh processes")
    args = ap.parse_args(argv)
    names = PIPELINES if args.pipelines is None else tuple(args.pipelines.split(","))
    unknown = sorted(set(names) - set(PIPELINES))
    if unknown:
        ap.error(f"--pipelines: unknown {', '.join(unknown)}; expected some of "
                 f"{', '.join(PIPELINES)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenes = SCENES[:1] if args.quick else SCENES
    if args.scenes is not None:
        scenes = tuple(args.scenes.split(","))
    repeats = 1 if args.quick else max(1, args.repeats)
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    with tempfile.TemporaryDirectory(prefix="bench-speed-") as tmp:
        rows = pipelines(scenes, repeats, Path(tmp), names)
    scale = {} if args.no_scaling else \
        scaling(LENGTHS_S[:3], DRONES[:2]) if args.quick else scaling()
    summary = summarise(rows)
    limits = limits_speed(repeats) if args.limits else {}
    result = {"started": started, "summary": summary, "runs": rows, "scaling": scale,
              "limits": limits, "machine": machine()}
    (out / "bench_speed.json").write_text(json.dumps(result, indent=1, default=float))
    figure(summary, scale, out / "bench_speed.png")
    print(json.dumps({"summary": summary, "limits": limits.get("summary", {})}, indent=1,
                     default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
