"""Team-aware routes (issue 11, item 4): routes planned on warehouse maps keep to the middle of
the aisles and away from the ends of the racks, and a goal close to a wall is approached along a
heading the team can fly; each case is planned and verified end to end (desired and tracked,
default tracker) or judged by the independent oracle."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import shapely
import yaml

import planner
from benchmarks.campaign_scenes import make_cases, write_case
from planner.pipeline import load


def _warehouse(tmp_path: Path, index: int) -> Path:
    # The campaign's own seeded warehouses (racks 1 m deep, cross aisles 3 m wide at both ends).
    case = make_cases({"warehouse": index + 1}, seed=0)[index]
    return write_case(case, tmp_path / "scenes")


def _ok(out: Path, outcome) -> dict:
    assert outcome.exit_code == 0, outcome.report.get("reason")
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["status"] == "ok" and report["tracker"] is not None
    return report


def test_warehouse_route_keeps_off_the_rack_ends_and_the_oracle_calls_it_feasible(tmp_path):
    from benchmarks.oracle import check_route

    # Aisles 2.08 m wide, 3 m cross aisle: the route used to run up the cross aisle 0.62 m
    # from the rack ends, where the team needs a 3.08 m gap at that offset, and was refused.
    scene_file = _warehouse(tmp_path, 1)
    scenario = load(scene_file)
    data = yaml.safe_load(scene_file.read_text(encoding="utf-8"))
    racks = [o for o in data["obstacles"] if o["size"][1] == 1.0 and o["size"][0] < 10.0]
    assert len(racks) == 3
    x_end = min(o["center"][0] - o["size"][0] / 2 for o in racks)
    boxes = shapely.union_all([shapely.box(o["center"][0] - o["size"][0] / 2,
                                           o["center"][1] - o["size"][1] / 2,
                                           o["center"][0] + o["size"][0] / 2,
                                           o["center"][1] + o["size"][1] / 2) for o in racks])
    t = np.linspace(0.0, scenario.route.duration, 2000)
    p = scenario.route.sample(t).position
    # In the cross aisle (in front of the rack ends) the dog keeps about half an aisle from the
    # racks: 1.04 m at the middle of the goal's aisle, where it turns in; it used to pass 0.62 m.
    before = p[:, 0] < x_end
    assert before.any()
    d = shapely.distance(shapely.points(p[before]), boxes)
    assert np.min(d) >= 0.95
    # cross-check with the oracle (exact distances, no shared obstacle model)
    verdict = check_route(scenario).summary()
    assert verdict["verdict"] == "feasible", verdict


def test_warehouse_start_goal_pair_that_used_to_fail_is_planned_and_verified(tmp_path):
    # A 1.87 m aisle left into the far cross aisle: the route used to turn before the rack end,
    # and the NLP reported Infeasible_Problem_Detected after 4 solves.
    out = tmp_path / "out"
    report = _ok(out, planner.run(_warehouse(tmp_path, 0), out, plots=False))
    assert report["min_clearance_m"] >= report["team"]["clearance"] - 1e-9


def test_goal_0_8_m_before_a_wall_is_approached_and_flown(tmp_path):
    # An open room with a 6 m wall whose face is 0.8 m past the goal: straight on, agent 1
    # (1.25 m ahead of the dog) would be 0.45 m inside it; the route arrives along the wall.
    face, gap = 8.6, 0.8
    scene = {"name": "wall-ahead", "bounds": {"min": [-3.0, -5.0, 0.0], "max": [11.0, 5.0, 3.0]},
             "obstacles": [{"type": "box", "center": [face + 0.2, 0.0, 1.5],
                            "size": [0.4, 6.0, 3.0]}],
             "quadruped": {"start": [0.0, 0.0], "goal": [face - gap, 0.0], "speed": 0.3}}
    path = tmp_path / "wall.yaml"
    path.write_text(yaml.safe_dump(scene), encoding="utf-8")
    scenario = load(path)
    end = scenario.route.sample(np.array([scenario.route.duration]))
    np.testing.assert_allclose(end.position[0], [face - gap, 0.0], atol=1e-9)
    # agent 1 ends at least clearance + r_drone from the wall's face
    lead_x = end.position[0, 0] + 1.25 * math.cos(float(end.heading[0]))
    assert face - lead_x >= 0.35
    out = tmp_path / "out"
    _ok(out, planner.run(path, out, plots=False))
