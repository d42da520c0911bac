"""Micro-benchmark: time to track and verify a 40 s mission, 3 and 10 drones, both trackers.

Run from the repository root::

    python -m benchmarks.bench_tracking --out bench-out [--repeats 3] [--quick]

Writes ``OUT/bench_tracking.json``: per team size and controller the wall time of
:func:`planner.simulate.closed_loop.track`, of :func:`planner.verification.checks.verify`
(desired and tracked, with the narrow-gap scene's obstacles) and of ``verify_desired`` (what
the optimiser's verify-and-tighten loop pays), the per-call controller times (median, p99;
for the OSQP tracker these are whole MPC steps, and OSQP's own solve times are in
``controller_stats``), the tracking error and the verdict. Asserts nothing: timings depend on
the machine (report its core count and load with the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from environments.generators import narrow_gap
from planner.model.formation import Team
from planner.model.schedule import paper_mixed_schedule
from planner.model.smoothing import desired_trajectory
from planner.simulate.closed_loop import track
from planner.verification.checks import verify, verify_desired

#: Barycentric weights (agents 1, 2, 3) of the seven interior agents of the 10-drone team.
_INTERIOR_WEIGHTS = ((0.6, 0.2, 0.2), (0.2, 0.6, 0.2), (0.2, 0.2, 0.6), (1 / 3, 1 / 3, 1 / 3),
                     (0.45, 0.45, 0.1), (0.1, 0.45, 0.45), (0.45, 0.1, 0.45))


def team_of(n: int) -> Team:
    """The default team (3 drones) or 10 drones with 7 interior agents (``d_sep = 0.2 m``)."""
    if n == 3:
        return Team()
    if n != 10:
        raise ValueError(f"benchmarked team sizes are 3 and 10, got {n}")
    s0 = Team().reference_positions()[:3]
    interior = tuple(tuple(float(c) for c in np.asarray(w) @ s0) for w in _INTERIOR_WEIGHTS)
    # interior agents sit closer than the default d_sep of the 3-drone team
    return Team(interior=interior, d_sep=0.2)


def _schedule_around_gap(team: Team, sc: Any) -> Any:
    """The paper's contract-hold-expand, holding while any drone is inside the wall."""
    speed = float(sc.metadata["speed"])
    x0, x1 = sc.metadata["wall_x"]
    reach = max(team.l0, team.l1_0) + team.min_obstacle_distance   # drones ahead of/behind
    t_in = max((x0 - reach) / speed, 0.5)
    t_out = (x1 + reach) / speed
    contract = min(5.0, t_in)
    return paper_mixed_schedule(team, t_end=sc.route.duration, start=t_in - contract,
                                duration=contract, hold=t_out - t_in)


def _stats(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, float)
    return {"median_ms": float(np.median(x) * 1e3), "p99_ms": float(np.percentile(x, 99) * 1e3),
            "max_ms": float(np.max(x) * 1e3), "count": int(x.size)}


def run(repeats: int = 1, quick: bool = False) -> dict[str, Any]:
    """Measure every case; returns the JSON-ready result."""
    route_length = 6.0 if quick else 12.0          # 0.3 m/s: 20 s or 40 s
    cases = []
    for n in (3, 10):
        team = team_of(n)
        sc = narrow_gap(width=2.0, route_length=route_length, team=team)
        sched = _schedule_around_gap(team, sc)
        des = desired_trajectory(team, sched, sc.route, dt=0.02)
        t_vd = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            verify_desired(team, sc.scene, des)
            t_vd.append(time.perf_counter() - t0)
        for controller in ("px4", "mpc"):
            t_track, t_verify = [], []
            tr = rep = None
            for _ in range(repeats):
                t0 = time.perf_counter()
                tr = track(des, team, controller, dt=0.01)
                t1 = time.perf_counter()
                rep = verify(team, sc.scene, des, tr)
                t2 = time.perf_counter()
                t_track.append(t1 - t0)
                t_verify.append(t2 - t1)
            cases.append({
                "drones": n, "controller": controller, "mission_s": float(des.t[-1]),
                "sim_steps": int(round(des.t[-1] / tr.dt)), "dt_s": tr.dt,
                "track_s": float(min(t_track)), "verify_s": float(min(t_verify)),
                "verify_desired_s": float(min(t_vd)),
                "track_s_all": t_track, "verify_s_all": t_verify,
                "controller_step": _stats(tr.step_times_s),
                "max_tracking_error_m": rep.max_tracking_error_m, "verified_ok": rep.ok,
                "violations": len(rep.violations), "min_clearance_m": rep.min_clearance_m,
                "controller_stats": {k: v for k, v in tr.stats.items() if k != "statuses"},
            })
    return {"benchmark": "bench_tracking", "scene": "narrow_gap(width=2.0) + paper schedule",
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                        "load_avg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg")
                        else None},
            "repeats": repeats, "cases": cases}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench-out"), help="output folder")
    ap.add_argument("--repeats", type=int, default=1, help="runs per case (best is reported)")
    ap.add_argument("--quick", action="store_true", help="a 20 s mission instead of 40 s")
    args = ap.parse_args(argv)
    result = run(repeats=max(1, args.repeats), quick=args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "bench_tracking.json"
    path.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
    for c in result["cases"]:
        print(f"{c['drones']:2d} drones {c['controller']:4s}: track {c['track_s']:.2f} s, "
              f"verify {c['verify_s']:.2f} s, step median {c['controller_step']['median_ms']:.3f}"
              f" ms p99 {c['controller_step']['p99_ms']:.3f} ms, "
              f"error {c['max_tracking_error_m']:.3f} m, ok={c['verified_ok']}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
