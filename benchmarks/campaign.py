"""The seeded robustness campaign: random scenes, the planner as a user runs it, and an oracle.

::

    python -m benchmarks.campaign --out DIR [--cases N] [--seed S] [--families gap,maps]
                                  [--jobs 2] [--timeout 300] [--teams default|random]

Each case is written as a scene file (``DIR/scenes/<case>.yaml``, see
:mod:`benchmarks.campaign_scenes`) and run in its own process exactly as ``plan-from-map
DIR/scenes/<case>.yaml --no-plots`` does (:func:`planner.run`, default planner and PX4 tracker,
verified desired AND tracked), with a time limit; the independent oracle
(:mod:`benchmarks.oracle`) judges the same route. Results go to ``DIR/cases/<case>.json`` as they
finish (a rerun skips the cases already there: the campaign resumes), then to
``DIR/results.json``, ``DIR/results.csv``, ``DIR/summary.md`` and figures under ``DIR/``.

Per family the summary gives: cases the oracle calls feasible (linked spare >= 0.02 m), of those
how many the planner solved, the median wall time, every miss with its reason, and every case
the oracle calls infeasible that the planner passed (a contradiction: there must be none).
It asserts nothing.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
import zlib
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.campaign_scenes import (
    CAMPAIGN_FAMILIES,
    DEFAULT_COUNTS,
    DEFAULT_FAMILIES,
    TEAM_MODES,
    make_cases,
    write_case,
)
from planner.errors import ConfigError, InfeasibleError, InputError

__all__ = ["run_case", "run_campaign", "summarise", "family_counts", "main"]


def _oracle(scene_file: Path) -> dict[str, Any]:
    from benchmarks.oracle import check_route
    from planner.pipeline import load

    try:
        scenario = load(scene_file)
    except InfeasibleError as exc:
        return {"verdict": "no-route", "reason": exc.reason}
    return check_route(scenario).summary()


def run_case(scene_file: Path, out_dir: Path) -> dict[str, Any]:
    """Run one scene file through :func:`planner.run` and the oracle (in this process)."""
    import planner

    rec: dict[str, Any] = {}
    t0 = time.perf_counter()
    try:
        outcome = planner.run(scene_file, out_dir, plots=False)
        rep = outcome.report
        rec.update(status=outcome.status, exit_code=outcome.exit_code,
                   reason=rep.get("reason", ""), replans=len(rep.get("replans", []) or []),
                   violations=[v if isinstance(v, str) else v.get("kind", str(v))
                               for v in rep.get("violations", [])][:6],
                   plan_status=(rep.get("plan") or {}).get("status"))
    except InputError as exc:
        rec.update(status="bad-input", exit_code=2, reason=str(exc))
    except Exception as exc:  # a defect of the tool: exit 1, recorded, never hidden
        rec.update(status="error", exit_code=1, reason=f"{type(exc).__name__}: {exc}")
    rec["time_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    try:
        rec["oracle"] = _oracle(scene_file)
    except Exception as exc:
        rec["oracle"] = {"verdict": "error", "reason": f"{type(exc).__name__}: {exc}"}
    rec["oracle_time_s"] = time.perf_counter() - t1
    return rec


def _one(case: Any, out: Path, timeout: float) -> dict[str, Any]:
    """Run a case in a child process (so a hang is a timeout, not a stuck campaign)."""
    dest = out / "cases" / f"{case.case_id}.json"
    scene = out / "scenes" / f"{case.case_id}.yaml"
    cmd = [sys.executable, "-m", "benchmarks.campaign", "--run-one", str(scene),
           "--result", str(dest), "--out", str(out)]
    t0 = time.perf_counter()
    env = dict(os.environ, MPLBACKEND="Agg")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
        if dest.exists():
            rec = json.loads(dest.read_text(encoding="utf-8"))
        else:
            tail = (proc.stderr or "").strip().splitlines()[-1:] or ["no output"]
            rec = {"status": "error", "exit_code": 1, "reason": tail[0],
                   "time_s": time.perf_counter() - t0, "oracle": {"verdict": "unknown"}}
    except subprocess.TimeoutExpired:
        rec = {"status": "timeout", "exit_code": None, "reason": f"no answer within {timeout} s",
               "time_s": timeout, "oracle": {"verdict": "unknown"}}
    rec.update(family=case.family, case_id=case.case_id, width_m=case.width_m,
               params=case.params, scene_file=os.path.relpath(scene, out))
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(rec, indent=1), encoding="utf-8")
    return rec


def run_campaign(out: Path, counts: dict[str, int], seed: int, jobs: int = 2,
                 timeout: float = 300.0, say: Any = print,
                 only: Sequence[str] | None = None, teams: str = "default"
                 ) -> list[dict[str, Any]]:
    """Write every case, run the missing ones ``jobs`` at a time, return all records.

    ``only``: case ids (``gap-027``) to keep of the ``counts`` cases; an id not among them is
    a ``ConfigError``. ``teams``: :data:`benchmarks.campaign_scenes.TEAM_MODES` (``random``:
    each case its own drawn team).
    """
    cases = make_cases(counts, seed, teams=teams)
    if only:
        known = {c.case_id for c in cases}
        unknown = [c for c in only if c not in known]
        if unknown:
            raise ConfigError(f"no case {', '.join(unknown)} among the {len(cases)} cases of "
                              "--families/--cases", field="--cases-only")
        cases = [c for c in cases if c.case_id in set(only)]
    for c in cases:
        write_case(c, out / "scenes")
    todo = [c for c in cases if not (out / "cases" / f"{c.case_id}.json").exists()]
    say(f"{len(cases)} cases, {len(cases) - len(todo)} already done, {jobs} at a time")
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        for k, rec in enumerate(pool.map(lambda c: _one(c, out, timeout), todo)):
            say(f"[{k + 1}/{len(todo)} {time.perf_counter() - t0:6.0f} s] {rec['case_id']}: "
                f"{rec['status']} ({rec['time_s']:.1f} s), oracle "
                f"{rec['oracle'].get('verdict')}")
    recs = [json.loads((out / "cases" / f"{c.case_id}.json").read_text(encoding="utf-8"))
            for c in cases]
    return _judge_unjudged(out, recs)


def _judge_unjudged(out: Path, recs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Run the oracle here on the cases whose child process never got to it (timeouts)."""
    for rec in recs:
        if rec["oracle"].get("verdict") in ("unknown", None):
            try:
                rec["oracle"] = _oracle(out / rec["scene_file"])
            except Exception as exc:  # recorded, never hidden
                rec["oracle"] = {"verdict": "error", "reason": f"{type(exc).__name__}: {exc}"}
            (out / "cases" / f"{rec['case_id']}.json").write_text(json.dumps(rec, indent=1),
                                                                    encoding="utf-8")
    return recs


# ----------------------------------------------------------------------------------------------
# summary
# ----------------------------------------------------------------------------------------------
def _family_summary(recs: list[dict[str, Any]]) -> dict[str, Any]:
    feas = [r for r in recs if r["oracle"].get("verdict") == "feasible"]
    solved = [r for r in feas if r["status"] == "ok"]
    contra = [r for r in recs if r["oracle"].get("verdict") == "infeasible" and r["status"] == "ok"]
    misses = [{"case": r["case_id"], "width_m": r.get("width_m"), "status": r["status"],
               "exit_code": r.get("exit_code"), "reason": r.get("reason", ""),
               "oracle_spare_m": r["oracle"].get("linked_spare_m")}
              for r in feas if r["status"] != "ok"]
    counts: dict[str, int] = {}
    for r in recs:
        counts[r["oracle"].get("verdict", "unknown")] = counts.get(
            r["oracle"].get("verdict", "unknown"), 0) + 1
    times = [r["time_s"] for r in recs if r.get("time_s") is not None]
    return {"cases": len(recs), "oracle": counts, "oracle_feasible": len(feas),
            "solved_of_feasible": len(solved),
            "solved_rate": (len(solved) / len(feas)) if feas else None,
            "solved_total": sum(r["status"] == "ok" for r in recs),
            "exit_1": sum(r.get("exit_code") == 1 for r in recs),
            "timeouts": sum(r["status"] == "timeout" for r in recs),
            "median_time_s": float(np.median(times)) if times else None,
            "median_time_solved_s": float(np.median([r["time_s"] for r in solved]))
            if solved else None,
            "misses": misses,
            "infeasible_but_ok": [r["case_id"] for r in contra],
            "marginal_ok": sum(r["oracle"].get("verdict") == "marginal" and r["status"] == "ok"
                               for r in recs)}


def summarise(out: Path, recs: list[dict[str, Any]], meta: dict[str, Any]) -> dict[str, Any]:
    """Write ``results.json``, ``results.csv`` and ``summary.md``; return the summary."""
    fams = {f: _family_summary([r for r in recs if r["family"] == f])
            for f in CAMPAIGN_FAMILIES if any(r["family"] == f for r in recs)}
    total = _family_summary(recs)
    summary = {"meta": meta, "families": fams, "total": total}
    (out / "results.json").write_text(json.dumps({"summary": summary, "cases": recs}, indent=1),
                                      encoding="utf-8")
    cols = ["family", "case_id", "width_m", "status", "exit_code", "time_s", "replans",
            "verdict", "pointwise_spare_m", "linked_spare_m", "reason"]
    with open(out / "results.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in recs:
            o = r["oracle"]
            w.writerow([r["family"], r["case_id"], r.get("width_m"), r["status"],
                        r.get("exit_code"), round(r.get("time_s") or 0.0, 2), r.get("replans"),
                        o.get("verdict"), o.get("pointwise_spare_m"), o.get("linked_spare_m"),
                        (r.get("reason") or "")[:300]])
    (out / "summary.md").write_text(_markdown(summary), encoding="utf-8")
    return summary


def _pct(a: int, b: int) -> str:
    return f"{a}/{b} ({100.0 * a / b:.0f} %)" if b else "-"


def _markdown(summary: dict[str, Any]) -> str:
    lines = ["# Campaign", "", f"`{summary['meta'].get('command', '')}`", "",
             "| family | cases | oracle feasible / marginal / infeasible / no route | solved of "
             "feasible | solved (all) | oracle-infeasible but ok | exit 1 | timeouts | median "
             "time (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for name, f in list(summary["families"].items()) + [("total", summary["total"])]:
        o = f["oracle"]
        lines.append(f"| {name} | {f['cases']} | {o.get('feasible', 0)} / {o.get('marginal', 0)}"
                     f" / {o.get('infeasible', 0)} / {o.get('no-route', 0)} | "
                     f"{_pct(f['solved_of_feasible'], f['oracle_feasible'])} | "
                     f"{f['solved_total']} | {len(f['infeasible_but_ok'])} | {f['exit_1']} | "
                     f"{f['timeouts']} | {f['median_time_s'] or 0:.1f} |")
    lines += ["", "## Misses (oracle feasible, planner did not deliver a verified plan)", ""]
    for f in summary["families"].values():
        for m in f["misses"]:
            w = "" if m["width_m"] is None else f", width {m['width_m']:.3f} m"
            lines.append(f"- `{m['case']}`{w}, oracle spare {m['oracle_spare_m']:.3f} m: "
                         f"{m['status']} (exit {m['exit_code']}): {m['reason'][:240]}")
    bad = [c for f in summary["families"].values() for c in f["infeasible_but_ok"]]
    lines += ["", f"Oracle-infeasible cases the planner called ok: {len(bad)} "
              + (", ".join(bad) if bad else ""), ""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------------------------
def plot_success(out: Path, recs: list[dict[str, Any]]) -> Path:
    """Solved or not against the swept width, per family, marked by the oracle's verdict (PNG)."""
    import matplotlib.pyplot as plt

    fams = [f for f in CAMPAIGN_FAMILIES if any(r["family"] == f for r in recs)]
    ncol = max(1, min(4, len(fams)))
    nrow = max(1, math.ceil(len(fams) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.2 * nrow), squeeze=False)
    style = {"feasible": ("o", "tab:blue"), "marginal": ("s", "tab:orange"),
             "infeasible": ("x", "tab:red"), "no-route": ("^", "tab:gray")}
    for ax, fam in zip(axes.ravel(), fams, strict=False):
        rs = [r for r in recs if r["family"] == fam]
        for r in rs:
            x = r.get("width_m")
            if x is None:
                x = r["oracle"].get("linked_spare_m")
            if x is None:
                continue
            m, c = style.get(r["oracle"].get("verdict"), ("d", "k"))
            y = 1.0 if r["status"] == "ok" else 0.0
            # jitter seeded by the case id (crc32: the same in every process)
            ax.scatter([x], [y + np.random.default_rng(zlib.crc32(r["case_id"].encode()))
                             .uniform(-0.08, 0.08)], marker=m, color=c, s=22)
        ax.set_title(fam)
        ax.set_yticks([0, 1], ["not solved", "solved"])  # a miss only where feasible
        ax.set_xlabel("width (m)" if fam != "maps" else "oracle linked spare (m)")
        ax.set_ylim(-0.4, 1.4)
    for ax in axes.ravel()[len(fams):]:
        ax.axis("off")
    handles = [plt.Line2D([], [], marker=m, color=c, ls="", label=f"oracle {k}")
               for k, (m, c) in style.items()]
    fig.legend(handles=handles, loc="lower center", ncol=min(4, 2 * ncol))
    fig.tight_layout(rect=(0, {1: 0.22, 2: 0.12}.get(ncol, 0.1) / nrow, 1, 1))
    path = out / "success_vs_width.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_misses(out: Path, recs: list[dict[str, Any]], limit: int = 24) -> Path | None:
    """Top views of the missed oracle-feasible cases, the tightest point marked (PNG)."""
    import matplotlib.pyplot as plt
    import shapely

    from planner.pipeline import load

    miss = [r for r in recs if r["oracle"].get("verdict") == "feasible" and r["status"] != "ok"]
    miss += [r for r in recs if r["oracle"].get("verdict") == "infeasible" and r["status"] == "ok"]
    miss = miss[:limit]
    if not miss:
        return None
    ncol = 4
    nrow = math.ceil(len(miss) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.4 * nrow), squeeze=False)
    for ax, r in zip(axes.ravel(), miss, strict=False):
        try:
            sc = load(out / r["scene_file"])
        except (InputError, InfeasibleError):
            ax.set_title(f"{r['case_id']} (no route)", fontsize=8)
            continue
        geom = sc.scene.footprint(sc.team.z_d, sc.team.r_drone)
        for poly in getattr(geom, "geoms", [geom]):
            if isinstance(poly, shapely.Polygon) and not poly.is_empty:
                ax.fill(*poly.exterior.xy, color="0.6", lw=0)
        p = sc.route.sample(np.linspace(0.0, sc.route.duration, 300)).position
        ax.plot(p[:, 0], p[:, 1], "b-", lw=1)
        xy = r["oracle"].get("tightest_xy")
        if xy:
            ax.plot(*xy, "r*", ms=10)
        ax.set_aspect("equal")
        ax.set_title(f"{r['case_id']}: {r['status']}\n{(r.get('reason') or '')[:60]}",
                     fontsize=7)
    for ax in axes.ravel()[len(miss):]:
        ax.axis("off")
    fig.tight_layout()
    path = out / "misses_top_view.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------
def family_counts(cases: int | None, families: str | None) -> dict[str, int]:
    """Cases per family: the default mix of ``families`` (comma-separated; when None, the
    :data:`benchmarks.campaign_scenes.DEFAULT_FAMILIES`),
    scaled to ``cases`` in total with at least one a family (the mix itself when None)."""
    names = DEFAULT_FAMILIES if not families else tuple(f.strip() for f in families.split(","))
    for n in names:
        if n not in CAMPAIGN_FAMILIES:
            raise ConfigError(f"unknown family '{n}', expected some of "
                              f"{', '.join(CAMPAIGN_FAMILIES)}", field="--families")
    base = {n: DEFAULT_COUNTS[n] for n in names}
    if cases is None:
        return base
    if cases < 1:
        raise ConfigError(f"must be >= 1, got {cases}", field="--cases")
    total = sum(base.values())
    # Scale the default mix to the requested total, at least one case per family.
    return {n: max(1, round(cases * c / total)) for n, c in base.items()}


def _commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.campaign", description=__doc__
                                .splitlines()[0])
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--cases", type=int, default=None, help="total cases (default 220)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--families", default=None, metavar="LIST",
                   help=f"comma-separated subset of {', '.join(CAMPAIGN_FAMILIES)} "
                        f"(default: {', '.join(DEFAULT_FAMILIES)})")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--timeout", type=float, default=300.0, metavar="S")
    p.add_argument("--teams", choices=TEAM_MODES, default="default",
                   help="the default team in every case, or a team drawn per case")
    p.add_argument("--cases-only", default=None, metavar="IDS",
                   help="comma-separated case ids (e.g. gap-027,slalom-000) to run of the "
                        "--families/--cases selection")
    p.add_argument("--summarise-only", action="store_true",
                   help="summarise the cases already finished under DIR, run nothing")
    p.add_argument("--run-one", default=None, help=argparse.SUPPRESS)
    p.add_argument("--result", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    out = Path(args.out)
    if args.run_one:
        scene = Path(args.run_one)
        rec = run_case(scene, out / "runs" / scene.stem)
        Path(args.result).parent.mkdir(parents=True, exist_ok=True)
        Path(args.result).write_text(json.dumps(rec, indent=1, default=str), encoding="utf-8")
        return 0
    only = [c.strip() for c in args.cases_only.split(",") if c.strip()] if args.cases_only else None
    try:
        counts = family_counts(args.cases, args.families)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.summarise_only:
        recs = [json.loads(p.read_text(encoding="utf-8"))
                for p in sorted((out / "cases").glob("*.json"))]
        order = {c: k for k, c in enumerate(CAMPAIGN_FAMILIES)}
        recs.sort(key=lambda r: (order.get(r["family"], 99), r["case_id"]))
        recs = _judge_unjudged(out, recs)
    else:
        try:
            recs = run_campaign(out, counts, args.seed, args.jobs, args.timeout, only=only,
                                teams=args.teams)
        except InputError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    meta = {"command": "python -m benchmarks.campaign " + " ".join(
        a for a in (argv if argv is not None else sys.argv[1:])),
        "seed": args.seed, "counts": counts, "teams": args.teams, "commit": _commit(),
        "jobs": args.jobs,
        "timeout_s": args.timeout,
        "wall_s_this_session": time.perf_counter() - t0}
    summary = summarise(out, recs, meta)
    plot_success(out, recs)
    plot_misses(out, recs)
    print((out / "summary.md").read_text(encoding="utf-8"))
    return 0 if summary else 1


if __name__ == "__main__":
    sys.exit(main())
