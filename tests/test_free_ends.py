"""Free start and end shapes: routes that start (or end) inside a passage the reference
triangle does not fit, planned and verified (desired and tracked, default tracker)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import planner
from benchmarks.campaign_scenes import _bounds, _corridor
from planner.model.formation import Team


def _scene(tmp_path: Path, points: list, route: list, width: float, cut: tuple,
           bounds: tuple, **quadruped) -> Path:
    scene = {"name": "inside", "bounds": _bounds(*bounds),
             "obstacles": _corridor(points, width, cut),
             "quadruped": {"waypoints": route, "speed": 0.3, **quadruped}}
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(scene), encoding="utf-8")
    return path


def _straight(tmp_path: Path) -> Path:
    # 2.0 m wide: the reference triangle (1.25 m legs at +-120 deg, 2.17 m across plus the
    # drones' reach) does not fit, and the route starts and ends between the walls
    return _scene(tmp_path, [[-4.0, 0.0], [9.0, 0.0]], [[0.0, 0.0], [3.0, 0.0]], 2.0,
                  (-3.0, -1.3, 7.0, 1.3), (-3.0, -1.8, 7.0, 1.8))


def _l_corridor(tmp_path: Path) -> Path:
    # a 2.0 m L corridor entered from inside, left into the open past its mouth
    leg = 4.0
    return _scene(tmp_path, [[0.0, 0.0], [leg, 0.0], [leg, leg + 3.0]],
                  [[1.0, 0.0], [leg, 0.0], [leg, 3.5]], 2.0,
                  (0.0, -1.3, leg + 1.3, leg - 2.0), (-2.6, -3.8, leg + 3.8, leg + 2.6),
                  corner_radius=1.0)


def _reference_misses_the_walls_by(width: float) -> float:
    """How far the reference shape's widest drones reach beyond a corridor of ``width``, m."""
    team = Team()
    reach = np.max(np.abs(team.reference_positions()[:, 1])) + team.r_drone + team.clearance
    return reach - width / 2


def _ok_with_chosen_start(out: Path, outcome) -> dict:
    assert outcome.exit_code == 0, outcome.report.get("reason")
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["status"] == "ok" and report["tracker"] is not None
    start = report["plan"]["start_shape"]
    assert start["chosen"] and not start["pinned"]
    # the chosen shape is narrower than the reference across the corridor
    assert start["design"]["l2"] <= Team().l0 + 1e-9
    return report


def test_route_starting_inside_a_2m_corridor_is_planned_with_a_chosen_start(tmp_path):
    assert _reference_misses_the_walls_by(2.0) > 0.05
    out = tmp_path / "out"
    outcome = planner.run(_straight(tmp_path), out, plots=False)
    report = _ok_with_chosen_start(out, outcome)
    # it also ends inside: the end shape is chosen too
    assert report["plan"]["end_shape"]["chosen"]


def test_l_corridor_entered_from_inside_is_planned(tmp_path):
    scene = _l_corridor(tmp_path)
    out = tmp_path / "out"
    report = _ok_with_chosen_start(out, planner.run(scene, out, plots=False))
    # it ends in the open, past the corridor's mouth: the reference shape fits there
    assert not report["plan"]["end_shape"]["chosen"]


def test_the_mpc_takes_off_in_the_shape_the_nlp_chooses_inside_a_corridor(tmp_path):
    """The MPC's first knot is the flown state: held at the reference shape, which collides
    inside the corridor, no step could pass its check (every one fell back and the flight
    collided from t = 0). It takes off in the shape the NLP chooses there."""
    import csv

    from planner.optimise.ends import choose_ends
    from planner.optimise.mpc import MPCController
    from planner.pipeline import load
    from planner.planners import builtin_registry

    scene = _straight(tmp_path)
    out = tmp_path / "out"
    outcome = planner.run(scene, out, planner="mpc", plots=False)
    assert outcome.exit_code == 0, outcome.report.get("reason")
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["plan"]["stats"]["fallback_steps"] <= 2
    with open(out / "formation.csv", encoding="utf-8") as fh:
        first = next(csv.DictReader(fh))
    problem = builtin_registry().settings("mpc").problem_for(load(scene))
    controller = MPCController(problem)
    chosen = choose_ends(problem, controller._planner.distance_field(problem)).start
    assert not np.allclose(chosen, Team().reference_design())
    np.testing.assert_allclose(controller.start_design, chosen, atol=1e-12)
    np.testing.assert_allclose([float(first[k]) for k in ("l2", "l3", "theta2", "theta3")],
                               chosen[:4], atol=1e-5)


def test_a_pinned_start_that_collides_is_exit_3_naming_it(tmp_path):
    ref = Team().reference_design()
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "planner", str(_straight(tmp_path)), "--out", str(out),
         "-O", f"problem.initial=[{', '.join(str(float(v)) for v in ref)}]"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    reason = json.loads((out / "report.json").read_text(encoding="utf-8"))["reason"]
    assert reason in proc.stdout
    assert reason.startswith("the pinned start shape problem.initial = (1.25, 1.25, 2.09")
    assert "collides at x = " in reason and "with obstacles[" in reason and "needed" in reason


def test_a_pinned_final_shape_is_validated():
    from environments.routes import StraightRoute
    from planner.errors import ConfigError
    from planner.optimise.problem import PlanningProblem

    route = StraightRoute(start=(0.0, 0.0), heading=0.0, speed=0.3, length=3.0)
    with pytest.raises(ConfigError, match=r"problem\.final.*theta2 < theta3"):
        PlanningProblem(route=route, final=[1.0, 1.0, 4.0, 2.0, 1.5])
    pb = PlanningProblem(route=route, final=[1.0, 1.0, 2.0, 4.0, 1.5])
    assert not pb.initial_pinned and pb.final[2] == 2.0


def test_a_pinned_final_shape_that_collides_is_exit_3_naming_it(tmp_path):
    # the straight corridor's route ends between the walls, where the reference does not fit
    ref = Team().reference_design()
    out = tmp_path / "out"
    outcome = planner.run(_straight(tmp_path), out, plots=False,
                          planner_options={"problem.final": [float(v) for v in ref]})
    assert outcome.exit_code == 3
    reason = json.loads((out / "report.json").read_text(encoding="utf-8"))["reason"]
    assert reason.startswith("the pinned end shape problem.final = (1.25, 1.25, 2.09"), reason
    assert "collides at x = " in reason and "with obstacles[" in reason and "needed" in reason


def test_a_pinned_final_shape_that_fits_is_where_the_flight_ends(tmp_path):
    # the L corridor ends in the open: a contracted, turned end shape the user pins is kept
    scene = _l_corridor(tmp_path)
    final = [1.0, 1.1, 2.2, 4.0, Team().z_d]
    out = tmp_path / "out"
    outcome = planner.run(scene, out, plots=False, planner_options={"problem.final": final})
    assert outcome.exit_code == 0, outcome.report.get("reason")
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    end = report["plan"]["end_shape"]
    assert end["pinned"] and not end["chosen"]
    got = [end["design"][k] for k in ("l2", "l3", "theta2", "theta3")]
    np.testing.assert_allclose(got, final[:4], atol=1e-6)
    # and the flown plan really ends in it: the last row of formation.csv
    rows = np.genfromtxt(out / "formation.csv", delimiter=",", names=True)
    last = [float(rows[k][-1]) for k in ("l2", "l3", "theta2", "theta3")]
    np.testing.assert_allclose(last, final[:4], atol=1e-6)
