"""Micro-benchmark of the scene layer: loading a real map, the collision world, the field.

Run from the repository root::

    python -m benchmarks.bench_scene --out bench-out [--repeats 5] [--queries 2000]

Writes ``OUT/bench_scene.json`` with, for the real Nav2 depot map
(``environments/scenes/maps/depot.yaml``, 604 x 307 cells):

- ``depot_load_world_field_s``: read the map + merge cells into boxes, build the FCL world, build
  the 0.05 m distance field at ``z = 1.5`` over the whole map (warm imports; median of
  ``--repeats`` fresh builds, each stage timed too), and the cold figure of the first build in
  this process (imports of scipy.ndimage and friends included);
- ``distance_query_3_spheres_ms``: one batched :meth:`CollisionWorld.distance` query for 3 drone
  spheres (r = 0.25 m) at random free places of the map (median, p99 over ``--queries``);
- ``swept_query_3_segments_ms``: one :meth:`CollisionWorld.swept_distance` call for 3 segments
  of 5 cm (one 0.05 s tracking step at 1 m/s);
- ``field_eval_ms``: the field's NumPy evaluation of 1,000 points, and the CasADi B-spline
  build time of a 200 x 200 window;
- ``depot_route_s``: planning the dog's route of ``depot-v0`` on the loaded scene.

Asserts nothing: the figures depend on the machine (its core count is recorded).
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

from environments.generators import SCENES_DIR


def _stats(x: list[float], scale: float = 1.0) -> dict[str, float]:
    a = np.asarray(x, float) * scale
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "min": float(np.min(a)), "max": float(np.max(a)), "count": int(a.size)}


def _build_depot() -> tuple[Any, dict[str, float]]:
    from environments.scene import Scene, load_occupancy_obstacle

    times = {}
    t0 = time.perf_counter()
    obs = load_occupancy_obstacle(SCENES_DIR / "maps" / "depot.yaml", height=2.5)
    times["load_s"] = time.perf_counter() - t0
    scene = Scene("depot", obstacles=(obs,))
    t1 = time.perf_counter()
    world = scene.world
    times["world_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    field = scene.distance_field(1.5, region=(0.0, 0.0, 30.2, 15.35), resolution=0.05)
    times["field_s"] = time.perf_counter() - t2
    times["total_s"] = time.perf_counter() - t0
    times["boxes"] = world.n_solids
    times["field_nodes"] = int(field.values.size)
    return scene, times


def run(repeats: int = 5, queries: int = 2000) -> dict[str, Any]:
    """Measure everything; returns the JSON-ready result."""
    t0 = time.perf_counter()
    _, cold = _build_depot()
    cold_total = time.perf_counter() - t0
    builds = [_build_depot() for _ in range(repeats)]
    scene = builds[-1][0]
    stages = {k: _stats([b[1][k] for b in builds]) for k in ("load_s", "world_s", "field_s",
                                                             "total_s")}
    world = scene.world
    field = scene.distance_field(1.5, region=(0.0, 0.0, 30.2, 15.35), resolution=0.05)
    rng = np.random.default_rng(0)
    # Free places where a drone fits, so the query is the ordinary (outside) case.
    cand = rng.uniform([0.5, 0.5], [29.7, 14.85], (20 * queries, 2))
    cand = cand[field(cand) > 0.3][: 3 * queries]
    centres = np.column_stack([cand, np.full(len(cand), 1.5)]).reshape(-1, 3, 3)
    q_times = []
    for c in centres:
        t = time.perf_counter()
        world.distance(c, 0.25)
        q_times.append(time.perf_counter() - t)
    step = rng.normal(size=centres.shape)
    step[..., 2] = 0.0
    step *= 0.05 / np.linalg.norm(step, axis=-1, keepdims=True)
    s_times = []
    for c, d in zip(centres, step, strict=True):
        t = time.perf_counter()
        world.swept_distance(c, c + d, 0.25)
        s_times.append(time.perf_counter() - t)
    pts = rng.uniform([0.0, 0.0], [30.2, 15.35], (1000, 2))
    e_times = []
    for _ in range(50):
        t = time.perf_counter()
        field(pts)
        e_times.append(time.perf_counter() - t)
    from environments.distance_field import DistanceField2D

    window = DistanceField2D(field.xs[:200], field.ys[:200], field.values[:200, :200], z=1.5)
    t = time.perf_counter()
    window.casadi("bspline")
    bspline_s = time.perf_counter() - t
    from environments.routes import plan_route
    from planner.model.formation import Team

    t = time.perf_counter()
    route = plan_route(scene, (2.0, 7.5), (27.5, 9.0), Team())
    route_s = time.perf_counter() - t
    return {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version()},
        "depot_load_world_field_s": {"warm": stages["total_s"], "cold_first_build": cold_total,
                                     "stages": stages, "boxes": cold["boxes"],
                                     "field_nodes": cold["field_nodes"], "goal_s": 2.0},
        "distance_query_3_spheres_ms": {**_stats(q_times, 1e3), "goal_ms": 1.0},
        "swept_query_3_segments_ms": _stats(s_times, 1e3),
        "field_eval_ms": {"numpy_1000_points": _stats(e_times, 1e3),
                          "casadi_bspline_build_200x200_s": bspline_s},
        "depot_route_s": route_s, "depot_route_length_m": route.length,
        "depot_route_narrowest_width_m": route.narrowest_width,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_scene",
                                description=__doc__.splitlines()[0])
    p.add_argument("--out", default="bench-out", help="output folder (default bench-out)")
    p.add_argument("--repeats", type=int, default=5, help="fresh depot builds to time")
    p.add_argument("--queries", type=int, default=2000, help="distance queries to time")
    args = p.parse_args(argv)
    result = run(repeats=max(1, args.repeats), queries=max(10, args.queries))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_scene.json").write_text(json.dumps(result, indent=2) + "\n")
    d = result["depot_load_world_field_s"]
    q = result["distance_query_3_spheres_ms"]
    print(f"depot load + world + field: {d['warm']['median']:.3f} s warm (median), "
          f"{d['cold_first_build']:.3f} s cold; {d['boxes']} boxes, {d['field_nodes']} nodes")
    print(f"distance query, 3 spheres: {q['median']:.3f} ms median, {q['p99']:.3f} ms p99")
    print(f"wrote {out / 'bench_scene.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
