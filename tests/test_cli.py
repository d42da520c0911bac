"""End-to-end tests of ``plan-from-map``: files, exit codes, and report.json against the CSVs."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner import cli, pipeline
from planner.io.outputs import FORMATION_COLUMNS, MANIFEST, TRAJECTORY_COLUMNS

REPO = Path(__file__).resolve().parent.parent


def _read_tidy(path: Path) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Read a tidy CSV with the csv module only (independent of planner.io.outputs)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    agents = list(dict.fromkeys(r["agent"] for r in rows))
    t = np.array([float(r["t"]) for r in rows if r["agent"] == agents[0]])
    cols = ("x", "y", "z", "vx", "vy", "vz")
    values = np.array([[float(r[c]) for c in cols] for r in rows]).reshape(t.size, len(agents),
                                                                         len(cols))
    return t, agents, values


def _lambda2_from_positions(pos: np.ndarray, dog: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Smallest singular value of Q = [s2 s3][s20 s30]^-1, from positions (paper, Theorem 1)."""
    l0, th2, th3 = 1.25, 2 * math.pi / 3, 4 * math.pi / 3
    S0 = l0 * np.array([[math.cos(th2), math.cos(th3)], [math.sin(th2), math.sin(th3)]])
    out = []
    for k in range(pos.shape[0]):
        c, s = math.cos(heading[k]), math.sin(heading[k])
        R_T = np.array([[c, s], [-s, c]])
        S = R_T @ (pos[k, 1:3, :2] - dog[k]).T
        out.append(np.linalg.svd(S @ np.linalg.inv(S0), compute_uv=False)[-1])
    return np.array(out)


@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "mixed"
    code = cli.main(["paper-mixed-v0", "--planner", "quintic", "--out", str(out), "--quiet",
                     "--export", "px4,crazyswarm,local"])
    return code, out


def test_mixed_run_exits_0_and_writes_every_file(mixed_run):
    code, out = mixed_run
    assert code == 0
    for name in ("trajectory.csv", "tracked.csv", "formation.csv", "report.json"):
        assert (out / name).is_file(), name
    for name in ("positions.png", "local_positions.png", "design.png", "jacobian.png",
                 "eigenvalues.png", "top_view.png", "safety.png"):
        assert (out / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert [p.name for p in out.parent.iterdir()] == ["mixed"]  # no staging folder left


def test_mixed_run_exports_for_the_flight_stacks(mixed_run):
    _, out = mixed_run
    exports = json.loads((out / "report.json").read_text())["exports"]
    assert sorted(exports) == ["crazyswarm", "local", "px4"]
    for entry in exports.values():
        assert entry["files"] and all((out / f).exists() for f in entry["files"])
        assert all(f.startswith("export/") for f in entry["files"])
    # The paper's lab is 5 m x 5 m x 2 m; the mixed run's local setpoints fit in it.
    assert exports["local"]["lab_check"]["inside"] is True
    assert exports["local"]["lab_check"]["n_outside"] == 0


def test_mixed_run_csv_layout(mixed_run):
    _, out = mixed_run
    for name in ("trajectory.csv", "tracked.csv"):
        header = (out / name).read_text().splitlines()[0].split(",")
        assert tuple(header) == TRAJECTORY_COLUMNS
        t, agents, values = _read_tidy(out / name)
        assert agents == ["dog", "q1", "q2", "q3"]
        assert t[0] == 0.0 and t[-1] == pytest.approx(35.0)
        assert float(np.max(np.diff(t))) <= 0.05
        assert np.all(values[:, 0, 2] == 0.0)  # the dog walks on the ground
    header = (out / "formation.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == FORMATION_COLUMNS


def test_report_agrees_with_the_csvs(mixed_run):
    _, out = mixed_run
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok" and report["planner"] == "quintic"
    assert report["violations"] == []
    assert report["team"]["lambda_min"] == 0.35 and report["team"]["d_sep"] == pytest.approx(
        0.758, abs=1e-3)

    sep, lam2, clearance, error = [], [], [], None
    scenario = pipeline.load("paper-mixed-v0")
    half_gap = 0.5 * scenario.metadata["gap_width"]
    x0, x1 = scenario.metadata["passage_x"]
    desired_pos = None
    for name in ("trajectory.csv", "tracked.csv"):
        t, _, v = _read_tidy(out / name)
        pos, dog = v[:, 1:, :3], v[:, 0, :2]
        with open(out / name, newline="") as fh:
            heading = np.array([float(r["yaw"]) for r in csv.DictReader(fh)
                                if r["agent"] == "dog"])
        d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
        d[:, np.arange(3), np.arange(3)] = np.inf
        sep.append(d.min())
        lam2.append(_lambda2_from_positions(pos, dog, heading).min())
        # The virtual passage: two tall walls over x in [x0, x1] outside |y| < half_gap; at the
        # flight altitude a drone's distance to them is a 2-D point-to-rectangle distance.
        dx = np.maximum.reduce([x0 - pos[..., 0], pos[..., 0] - x1, np.zeros(pos.shape[:2])])
        dy = np.maximum(half_gap - np.abs(pos[..., 1]), 0.0)
        clearance.append((np.hypot(dx, dy) - scenario.team.r_drone).min())
        if desired_pos is None:
            desired_pos = pos
        else:
            error = float(np.max(np.linalg.norm(pos - desired_pos, axis=-1)))
    # The verifier also takes the closest approach between samples, so it may be a little
    # smaller than the smallest sampled distance; the CSVs round to 1e-6 m.
    assert report["min_separation_m"] == pytest.approx(min(sep), abs=2e-3)
    assert report["min_separation_m"] <= min(sep) + 1e-5
    assert report["min_lambda2"] == pytest.approx(min(lam2), abs=1e-4)
    # The verifier sweeps capsules between samples (FCL): at most the sampled minimum.
    assert report["min_clearance_m"] == pytest.approx(min(clearance), abs=2e-3)
    assert report["min_clearance_m"] <= min(clearance) + 1e-5
    assert report["min_clearance_m"] >= report["team"]["clearance"]
    assert report["max_tracking_error_m"] == pytest.approx(error, abs=1e-4)
    # formation.csv's lambda2 is the planned one: the paper's 0.390 at (l2, l3) = (0.5, 0.7).
    with open(out / "formation.csv", newline="") as fh:
        planned = np.array([float(r["lambda2"]) for r in csv.DictReader(fh)])
    assert planned.min() == pytest.approx(0.390, abs=1e-3)


def test_infeasible_team_exits_3_with_the_reason(tmp_path, capsys):
    team = tmp_path / "team.yaml"
    team.write_text("lambda_min: 0.4\n")
    out = tmp_path / "plan"
    code = cli.main(["paper-mixed-v0", "--planner", "quintic", "--team", str(team),
                     "--out", str(out), "--no-plots"])
    assert code == 3
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "infeasible" and "lambda2" in report["reason"]
    assert not (out / "trajectory.csv").exists()
    assert "status: infeasible" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["no-such-scene.yaml"], "no-such-scene.yaml"),
    (["--planner", "rrt"], "--planner: unknown planner 'rrt', expected one of quintic"),
    (["--bogus"], "unrecognized arguments: --bogus"),
    (["--seed", "x"], "argument --seed: invalid int value: 'x'"),
    (["paper-mixed-v0", "--export", "px5"], "--export: unknown export format 'px5'"),
    (["map.yaml", "--start", "1,2"], "--goal: --start and --goal go together"),
    (["map.yaml", "--start", "1;2", "--goal", "3,4"], "--start: expected X,Y in metres"),
    (["map.yaml", "--waypoints", "1,2"], "--waypoints: expected at least two points"),
    (["map.yaml", "--waypoints", "1,2;3,4", "--start", "0,0", "--goal", "1,1"],
     "give either --waypoints or --start/--goal"),
    (["--speed", "-1"], "--speed: must be a positive speed"),
    (["--px4-param", "MPC_FOO=1"], "px4.MPC_FOO: unknown PX4 gain 'MPC_FOO'"),
    (["--px4-param", "MPC_XY_P=abc"], "px4.MPC_XY_P: expected a number, got 'abc'"),
    (["--px4-param", "MPC_XY_VEL_D_ACC=-0.1"], "px4.MPC_XY_VEL_D_ACC: must be >= 0, got -0.1"),
    (["--px4-param", "MPC_ACC_HOR=3"], "--px4-param: MPC_ACC_HOR is the team's a_max"),
    (["--px4-param", "MPC_XY_P"], "--px4-param: expected KEY=VALUE"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "plan"
    code = cli.main([*argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_bad_team_field_exits_2_naming_file_and_field(tmp_path, capsys):
    team = tmp_path / "team.yaml"
    team.write_text("d_sep: -1\n")
    out = tmp_path / "plan"
    assert cli.main(["--team", str(team), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("team.yaml: team.d_sep: must be > 0, got -1.0")
    assert not out.exists()


def test_foreign_output_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert cli.main(["--out", str(out), "--no-plots"]) == 2
    assert "--out: folder is not empty" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "keep me"


@pytest.mark.parametrize("exc, code", [(RuntimeError("disk on fire"), 1),
                                       (KeyboardInterrupt(), 130)])
def test_a_failure_mid_way_leaves_no_output_folder(tmp_path, capsys, monkeypatch, exc, code):
    import planner.io.outputs

    def broken(path, *args, **kwargs):
        Path(path).write_text('{"status": "o')  # half-written
        raise exc

    monkeypatch.setattr(planner.io.outputs, "write_report_json", broken)
    out = tmp_path / "plan"
    assert cli.main(["--planner", "quintic", "--out", str(out), "--quiet"]) == code
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "disk on fire" in err if code == 1 else "interrupted" in err
    assert list(tmp_path.iterdir()) == []


def test_list_and_help(capsys):
    assert cli.main(["--list"]) == 0
    listing = capsys.readouterr().out
    assert "paper-mixed-v0" in listing and "(default)" in listing
    assert "paper-hardware-v0" in listing
    assert cli.main(["--help"]) == 0
    text = capsys.readouterr().out
    for option in ("--planner", "--tracker", "--start", "--team", "--animate", "--export",
                   "--seed", "--quiet", "--list", "examples:", "exit codes:"):
        assert option in text


def test_python_dash_m_runs_the_command():
    """The console script's module form, in a fresh interpreter: version, then a bad file."""
    run = subprocess.run([sys.executable, "-m", "planner", "--version"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.startswith("plan-from-map ")
    run = subprocess.run([sys.executable, "-m", "planner", "missing.yaml", "--out", "unused"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "missing.yaml" in run.stderr
    assert not (REPO / "unused").exists()


MAPS = REPO / "environments" / "scenes" / "maps"


def test_bare_ros_map_with_start_and_goal(tmp_path):
    """The depot SLAM map, extruded; the report's FCL clearance against shapely on the CSV."""
    import shapely

    out = tmp_path / "depot"
    code = cli.main([str(MAPS / "depot.yaml"), "--start", "2,7.5", "--goal", "12,8",
                     "--planner", "quintic", "--out", str(out), "--no-plots", "--quiet"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok" and report["scenario"] == "depot"
    scenario = pipeline.load(MAPS / "depot.yaml", start=(2, 7.5), goal=(12, 8))
    footprint = scenario.scene.footprint(1.5)
    t, agents, v = _read_tidy(out / "tracked.csv")
    pos = v[:, 1:, :2].reshape(-1, 2)
    sampled = float(shapely.distance(footprint, shapely.points(pos)).min()) - 0.25
    # Swept between samples by the verifier: never above the sampled value, and the drones
    # move under 0.02 m between samples.
    assert report["min_clearance_m"] <= sampled + 1e-6
    assert sampled - report["min_clearance_m"] < 0.02
    assert report["min_clearance_m"] >= 0.1


def test_blocked_route_on_a_bare_map_exits_3(tmp_path, capsys):
    """Negative coordinates parse without '='; a route through a 0.6 m gap is refused."""
    out = tmp_path / "sandbox"
    code = cli.main([str(MAPS / "tb3_sandbox.yaml"), "--start", "-2.2,0.0", "--goal",
                     "2.0,-0.55", "--planner", "quintic", "--out", str(out), "--no-plots"])
    assert code == 3
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "infeasible"
    assert "gap" in report["reason"] and "1.46 m" in report["reason"]
    assert sorted(p.name for p in out.iterdir() if p.name != MANIFEST) == ["report.html",
                                                                          "report.json"]
    assert "status: infeasible" in capsys.readouterr().out


def test_negative_coordinates_are_values_not_options():
    assert cli._attach_negative_values(["--start", "-1,2", "--goal", "-.5,-3", "--seed", "1"]) \
        == ["--start=-1,2", "--goal=-.5,-3", "--seed", "1"]
    assert cli._attach_negative_values(["--waypoints", "-1,0;2,0", "--quiet"]) == [
        "--waypoints=-1,0;2,0", "--quiet"]
    assert cli.parse_points("-1,0; 2,-0.5") == [(-1.0, 0.0), (2.0, -0.5)]


_GAP_SCENE = """\
name: too-narrow
bounds: {{min: [-2.6, -4.0, 0.0], max: [14.6, 4.0, 3.0]}}
obstacles:
  - {{type: box, center: [6.0, {lo}, 1.5], size: [1.0, {size}, 3.0]}}
  - {{type: box, center: [6.0, {hi}, 1.5], size: [1.0, 4.2, 3.0]}}
quadruped:
  waypoints: [[0.0, 0.0], [12.0, 0.0]]
  speed: 0.3
"""


def test_gap_below_the_team_limit_exits_3_naming_the_gap(tmp_path):
    """A 1.30 m gap (walls 4.2 m long centred 2.75 m off the line) against the 1.46 m bound."""
    scene = tmp_path / "gap.yaml"
    scene.write_text(_GAP_SCENE.format(lo=-2.75, hi=2.75, size=4.2))
    out = tmp_path / "plan"
    assert cli.main([str(scene), "--planner", "nlp", "--out", str(out), "--quiet"]) == 3
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "infeasible" and report["planner"] == "nlp"
    assert "x = 6.00 m" in report["reason"] and "1.30 m wide" in report["reason"]
    assert "1.46 m" in report["reason"]
    # No trajectory at all: the report, and a top view of the scene with the blocking gap.
    assert sorted(p.name for p in out.iterdir() if p.name != MANIFEST) == [
        "plots", "report.html", "report.json"]
    assert report["figures"] == ["top_view.png"]
    assert (out / "plots" / "top_view.png").read_bytes()[:4] == b"\x89PNG"


def test_bad_scene_field_exits_2_naming_file_and_field(tmp_path, capsys):
    scene = tmp_path / "gap.yaml"
    scene.write_text(_GAP_SCENE.format(lo=-2.75, hi=2.75, size="-4.2"))
    out = tmp_path / "plan"
    assert cli.main([str(scene), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "gap.yaml: obstacles[0].size" in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_nlp_planner_end_to_end(tmp_path):
    """The optimiser through the command, with coarse knots (-O) to keep the test short."""
    out = tmp_path / "nlp"
    code = cli.main(["paper-mixed-v0", "--planner", "nlp", "-O", "knot_spacing=2.5",
                     "--out", str(out), "--no-plots", "--quiet"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok" and report["planner"] == "nlp"
    assert report["plan"]["knots"] == 15  # 35 s / 2.5 s + 1
    assert report["min_lambda2"] >= report["team"]["lambda_min"]
    assert report["min_clearance_m"] >= report["team"]["clearance"]
    t, _, _ = _read_tidy(out / "trajectory.csv")
    assert float(np.max(np.diff(t))) <= 0.05


def test_planner_options_are_checked(tmp_path, capsys):
    out = tmp_path / "plan"
    assert cli.main(["-O", "knot_spacing", "--out", str(out)]) == 2
    assert "--planner-option: expected KEY=VALUE, got 'knot_spacing'" in capsys.readouterr().err
    assert cli.main(["--planner", "quintic", "-O", "knot_spacing=1", "--out", str(out),
                     "--quiet"]) == 2
    assert "the quintic planner takes no options" in capsys.readouterr().err
    assert cli.parse_options(["knot_spacing=1.5", "solver=ipopt", "verify=false"]) == {
        "knot_spacing": 1.5, "solver": "ipopt", "verify": False}
    assert not out.exists()


def test_mpc_planner_end_to_end(tmp_path):
    """The receding-horizon planner in closed loop, re-solved every 1 s to keep it short.

    ``max_solve_s`` is raised so that a loaded test machine cannot turn late solves into
    fallbacks (the result would depend on the machine); the clearance margin (which the MPC's
    horizon NLP now uses: it no longer replaces it by a setting of its own) absorbs the
    tracker's few millimetres of lag. At a 1 s period the IPOPT step (``scheme=nlp``) is the
    one that fits: a real-time iteration is one QP per period, made for the 0.2 s loop
    (tests/test_mpc.py flies it).
    """
    out = tmp_path / "mpc"
    code = cli.main(["paper-mixed-v0", "--planner", "mpc", "-O", "period_s=1.0",
                     "-O", "mpc.scheme=nlp",
                     "-O", "max_solve_s=60", "-O", "limits.clearance_margin=0.03",
                     "--out", str(out), "--no-plots", "--quiet"])
    report = json.loads((out / "report.json").read_text())
    assert code == 0, report["reason"]
    assert report["status"] == "ok" and report["planner"] == "mpc"
    stats = report["plan"]["stats"]
    assert stats["steps"] == 36 and stats["fallbacks"] == 0  # t = 0, 1, ..., 35 s
    assert stats["knots"] == 11  # the 5 s horizon at the mpc planner's 0.5 s knot spacing
    assert report["min_clearance_m"] >= report["team"]["clearance"]


def test_animate_adds_the_movie_to_the_plots(tmp_path, monkeypatch):
    """The --animate wiring (rendering itself is tested in test_plots.py)."""
    import planner.io.animation
    import planner.io.plots

    calls = []

    def fake_movie(folder, scenario, desired, tracked=None, **kwargs):
        calls.append((scenario.name, tracked is not None))
        Path(folder).mkdir(parents=True, exist_ok=True)
        path = Path(folder) / "top_view.gif"
        path.write_bytes(b"GIF89a")
        return [path]

    monkeypatch.setattr(planner.io.animation, "write_animation", fake_movie)
    monkeypatch.setattr(planner.io.plots, "write_figures", lambda folder, *a, **k: [])
    out = tmp_path / "plan"
    assert cli.main(["--planner", "quintic", "--animate", "--out", str(out), "--quiet"]) == 0
    assert calls == [("paper-mixed-v0", True)]
    assert json.loads((out / "report.json").read_text())["figures"] == ["top_view.gif"]
    assert (out / "plots" / "top_view.gif").is_file()


def test_the_vehicles_px4_gains_set_the_feed_forward_flown_and_exported(tmp_path, capsys):
    """``--px4-param MPC_XY_VEL_D_ACC=0.4``: the simulated cascade and the PX4 export both
    scale the acceleration feed-forward by 1.4, the report says so, and the tracked flight
    still follows the plan to under a millimetre (the D term cancelled for that gain)."""
    out = tmp_path / "gains"
    code = cli.main(["narrow-gap-v0", "--out", str(out), "--no-plots", "--quiet",
                     "--export", "px4", "--px4-param", "MPC_XY_VEL_D_ACC=0.4"])
    assert code == 0, capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
    assert report["tracker_feedforward"]["acceleration_scale"] == pytest.approx([1.4, 1.4, 1.0])
    assert report["tracker_feedforward"]["MPC_XY_VEL_D_ACC"] == pytest.approx(0.4)
    assert report["max_tracking_error_m"] < 1e-3
    ff = json.loads((out / "export" / "px4" / "px4_export.json").read_text())[
        "acceleration_feedforward"]
    assert ff["scale_horizontal"] == pytest.approx(1.4) and ff["MPC_XY_VEL_D_ACC"] == 0.4
