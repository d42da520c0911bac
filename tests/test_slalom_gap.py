"""Scenes the campaign missed (issue 11): a gap 1.05 x the team's limit with the dog off the
centre line, and a slalom through two baffles. Each must plan, fly with the default PX4
tracker and pass the dense verification of the desired AND the tracked motion."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

import planner
from benchmarks.campaign_scenes import _bounds, _box
from planner.model.formation import Team
from planner.optimise.limits import narrowest_passable_width


def _write(tmp_path: Path, scene: dict) -> Path:
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(scene), encoding="utf-8")
    return path


def _verified(out: Path, outcome) -> dict:
    assert outcome.exit_code == 0, outcome.report.get("reason")
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["status"] == "ok" and report["tracker"] == "px4"
    assert report["violations"] == []
    team = Team()
    # the figures are the tracked flight's as well as the desired one's
    assert report["min_clearance_m"] >= team.clearance - 1e-9
    assert report["min_lambda2"] >= team.lambda_min - 1e-9
    assert report["min_enclosure_margin_m"] >= team.r_dog - 1e-9
    assert report["max_tracking_error_m"] > 0.0
    return report


def test_gap_1_05_times_its_limit_off_centre_plans_and_flies(tmp_path):
    # the campaign's gap-027: 1.53 m for a limit of 1.456 m at 0.06 m off centre, a 0.41 m
    # thick wall; the first plan was flown 1 cm outside the enclosure margin by the PX4
    # cascade, and the re-plan with the margins it then needed found no plan
    team = Team()
    off = 0.06
    limit = narrowest_passable_width(team, off).width_m
    width = 1.0526 * limit
    assert width - limit < 0.08  # near the limit: 0.038 m to spare on either side
    gx, cy, hs, thick = 3.75, off, 3.0, 0.41
    lo, hi = cy - width / 2, cy + width / 2
    scene = {"name": "near-limit-gap", "bounds": _bounds(-2.0, -hs, 9.0, hs),
             "obstacles": [_box(gx, (-hs - 1 + lo) / 2, thick, lo + hs + 1),
                           _box(gx, (hi + hs + 1) / 2, thick, hs + 1 - hi)],
             "quadruped": {"waypoints": [[0.5, 0.0], [7.0, 0.0]], "speed": 0.3}}
    out = tmp_path / "out"
    report = _verified(out, planner.run(_write(tmp_path, scene), out, plots=False))
    # the drones passed between the walls: the team was narrowed to fit
    assert report["min_clearance_m"] < 0.2


def test_slalom_through_two_baffles_plans_and_flies(tmp_path):
    # the campaign's slalom family: 5 m between the side walls, two baffles from alternating
    # sides leaving 2.3 m openings, the dog weaving through them on rounded corners
    cw, th, passage, xs = 5.0, 0.3, 2.3, (3.0, 6.2)
    x_lo, x_hi = -2.0, xs[-1] + 4.5
    obstacles = [_box((x_lo + x_hi) / 2, cw / 2 + 0.15, x_hi - x_lo, 0.3),
                 _box((x_lo + x_hi) / 2, -cw / 2 - 0.15, x_hi - x_lo, 0.3)]
    waypoints = [[0.0, 0.0]]
    for k, x in enumerate(xs):
        side = 1.0 if k % 2 == 0 else -1.0
        obstacles.append(_box(x, side * (cw / 2 - (cw - passage) / 2), th, cw - passage))
        waypoints.append([x, -side * (cw / 2 - passage / 2)])
    waypoints.append([xs[-1] + 3.0, 0.0])
    scene = {"name": "slalom", "bounds": _bounds(x_lo, -cw / 2, x_hi, cw / 2),
             "obstacles": obstacles,
             "quadruped": {"waypoints": waypoints, "speed": 0.4, "corner_radius": 1.0}}
    out = tmp_path / "out"
    report = _verified(out, planner.run(_write(tmp_path, scene), out, plots=False))
    # the team wove through both openings (each narrower than the reference triangle's reach)
    reach = max(abs(p[1]) for p in Team().reference_positions()) + Team().r_drone
    assert 2 * reach + 2 * Team().clearance > passage
    assert report["min_clearance_m"] < 0.5


def test_campaign_cases_only_refuses_an_id_outside_the_selection(tmp_path, capsys):
    from benchmarks.campaign import main

    assert main(["--out", str(tmp_path), "--families", "slalom", "--cases", "2",
                 "--cases-only", "slalom-001,slalom-005"]) == 2
    err = capsys.readouterr().err
    assert "--cases-only" in err and "slalom-005" in err and "slalom-001" not in err
    assert not (tmp_path / "cases").exists()
