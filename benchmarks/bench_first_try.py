"""Near-limit gaps: does the NLP's first plan pass the PX4-tracked check, with and without
the tracker tube?

::

    python -m benchmarks.bench_first_try --out DIR [--cases 20] [--seed 0] [--jobs 1]

Seeded straight gaps 1.02-1.1 x the team's limit at the dog's offset (offsets 0-0.3 m either
side, walls 0.2-1.0 m thick; :func:`environments.generators.narrow_gap`), each run as
``plan-from-map`` runs it (:func:`planner.run`: the default NLP, the default PX4 tracker,
desired AND tracked verified, up to two re-plans) twice: with the tracker tube off
(``-O nlp.tube_passes=0``, the behaviour before it) and on (the default). Per case and
variant: the status, the re-plans report.json counts, and the time. Writes
``DIR/first_try.json`` as cases finish (a rerun into the same folder resumes); asserts
nothing.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["make_gaps", "run_gap", "main"]

VARIANTS = {"before": {"nlp.tube_passes": 0}, "after": {}}


def make_gaps(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` seeded near-limit gaps: ``{"factor", "offset_m", "wall_m", "width_m", "limit_m"}``."""
    from planner.model.formation import Team
    from planner.optimise.limits import narrowest_passable_width

    team = Team()
    out = []
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        factor = float(rng.uniform(1.02, 1.1))
        off = round(float(rng.uniform(-0.3, 0.3)), 2)
        limit = float(narrowest_passable_width(team, abs(off)).width_m)
        out.append({"case": k, "factor": round(factor, 4), "offset_m": off,
                    "wall_m": round(float(rng.uniform(0.2, 1.0)), 3),
                    "limit_m": limit, "width_m": round(factor * limit, 4)})
    return out


def run_gap(case: dict[str, Any], variant: str) -> dict[str, Any]:
    """Run one gap through :func:`planner.run` with one variant's options."""
    import planner
    from environments.generators import narrow_gap

    sc = narrow_gap(width=case["width_m"], offset=case["offset_m"], gap_length=case["wall_m"],
                    route_length=7.5)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        outcome = planner.run(sc, Path(tmp) / "out", plots=False,
                              planner_options=VARIANTS[variant])
    rep = outcome.report
    tube = ((rep.get("plan") or {}).get("stats") or {}).get("tracker_tube") or {}
    return {**case, "variant": variant, "status": outcome.status,
            "replans": int(rep.get("replan_count", len(rep.get("replans") or []))),
            "first_try": outcome.status == "ok" and not rep.get("replans"),
            "reason": rep.get("reason", ""), "time_s": time.perf_counter() - t0,
            "tube_passes": tube.get("passes"), "tube_predicted_ok": tube.get("predicted_ok"),
            "min_separation_m": rep.get("min_separation_m"),
            "min_lambda2": rep.get("min_lambda2"), "min_clearance_m": rep.get("min_clearance_m")}


def _summary(recs: list[dict[str, Any]]) -> dict[str, Any]:
    out = {}
    for v in VARIANTS:
        rs = [r for r in recs if r["variant"] == v]
        out[v] = {"cases": len(rs), "first_try_ok": sum(r["first_try"] for r in rs),
                  "ok_in_the_end": sum(r["status"] == "ok" for r in rs),
                  "replans": sum(r["replans"] for r in rs),
                  "median_time_s": float(np.median([r["time_s"] for r in rs])) if rs else None}
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_first_try",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args(argv)
    cases = make_gaps(args.cases, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    # a rerun into the same folder keeps the records already there (the run resumes)
    done = args.out / "first_try.json"
    recs: list[dict[str, Any]] = (json.loads(done.read_text(encoding="utf-8"))["cases"]
                                  if done.exists() else [])
    have = {(r["case"], r["variant"]) for r in recs}
    todo = [(c, v) for c in cases for v in VARIANTS if (c["case"], v) not in have]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for rec in pool.map(run_gap, [c for c, _ in todo], [v for _, v in todo]):
            recs.append(rec)
            print(f"gap {rec['case']:2d} x{rec['factor']:.3f} off {rec['offset_m']:+.2f} "
                  f"{rec['variant']:6s}: {rec['status']} replans {rec['replans']} "
                  f"({rec['time_s']:.0f} s)", flush=True)
            (args.out / "first_try.json").write_text(json.dumps(
                {"seed": args.seed, "summary": _summary(recs), "cases": recs}, indent=1),
                encoding="utf-8")
    print(json.dumps(_summary(recs), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
