"""Hostile and careless inputs (issue 14): each is bad input with one line, or no plan, never a
crash, a runaway, or a lost file."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from environments import resources, scene
from environments.obstacles import Box, Cylinder
from planner import cli, pipeline
from planner.errors import ConfigError, InputError, SceneError
from planner.io import outputs
from planner.io.yamlfile import parse_yaml
from planner.model.formation import Team
from planner.optimise.limits import check_team_exists

BASE = """\
name: t
bounds: {min: [-3, -4, 0], max: [10, 4, 3]}
obstacles:
  - {type: box, center: [6.0, -2.9, 1.5], size: [1.0, 4.2, 3.0]}
quadruped:
  waypoints: [[0.0, 0.0], [4.0, 0.0]]
  speed: 0.3
"""


def _scene_file(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _free_map(tmp_path: Path, width: int, height: int, extra: str = "") -> Path:
    from PIL import Image

    Image.new("L", (width, height), 254).save(tmp_path / "m.png")
    return _scene_file(tmp_path, f"image: m.png\nresolution: 0.05\norigin: [0, 0, 0]\n{extra}",
                       "m.yaml")


# ----------------------------------------------------------------------------------------------
# YAML: duplicate keys, YAML 1.2 numbers, nesting
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, key, lines", [
    ("name: t\nobstacles: []\nobstacles: []\n", "obstacles", (2, 3)),
    ("obstacles:\n  - type: box\n    size: [1, 1, 1]\n    center: [0, 0, 0]\n"
     "    size: [2, 2, 2]\n", "size", (3, 5)),
    ("quadruped: {waypoints: [[0, 0], [1, 0]], speed: 0.3, speed: 0.1}\n", "speed", (1, 1)),
])
def test_a_duplicate_key_names_the_key_and_both_lines(tmp_path, text, key, lines):
    path = _scene_file(tmp_path, text)
    with pytest.raises(SceneError, match=rf"s.yaml: {key}: duplicate key '{key}' at lines "
                                         rf"{lines[0]} and {lines[1]}$"):
        scene.load(path)


def test_duplicate_keys_in_map_and_team_files_are_bad_input(tmp_path):
    m = _free_map(tmp_path, 20, 20, "resolution: 0.1\n")
    with pytest.raises(SceneError, match=r"m.yaml: resolution: duplicate key 'resolution' at "
                                         r"lines 2 and 4"):
        scene.load(m, waypoints=[(0.2, 0.2), (0.8, 0.2)])
    team = _scene_file(tmp_path, "lambda_min: 0.3\nr_dog: 0.2\nlambda_min: 0.4\n", "team.yaml")
    with pytest.raises(ConfigError, match=r"team.yaml: --team: duplicate key 'lambda_min' at "
                                          r"lines 1 and 3"):
        pipeline.resolve_team(team)


def test_yaml_12_numbers_are_numbers_and_everything_else_is_unchanged():
    data = parse_yaml("a: [1e-5, 3E+2, -2.5e-1, .5, 1.5e3, 7, -3, 1_000, 0x10, 1e5x, 2001-12-14, "
                      "yes, .inf]")
    a = data["a"]
    assert a[:5] == [1e-5, 300.0, -0.25, 0.5, 1500.0]
    assert all(isinstance(v, float) for v in a[:5])
    assert a[5:8] == [7, -3, 1000] and all(isinstance(v, int) for v in a[5:8])
    assert a[8] == 16 and a[9] == "1e5x" and str(a[10]) == "2001-12-14" and a[11] is True
    assert a[12] == float("inf")


def test_option_values_follow_the_same_yaml_rules():
    assert cli.parse_options(["tol=1e-6", "n=3", "name=ipopt"]) == {"tol": 1e-6, "n": 3,
                                                                    "name": "ipopt"}
    with pytest.raises(InputError, match=r"--planner-option: cannot read the value of 'a'"):
        cli.parse_options(["a={b: 1, b: 2}"])


def test_a_scene_speed_written_1e_minus_1_is_read_as_a_number(tmp_path):
    path = _scene_file(tmp_path, BASE.replace("speed: 0.3", "speed: 3e-1"))
    assert scene.load(path).route.speed == pytest.approx(0.3, abs=1e-15)


@pytest.mark.parametrize("text, match", [
    ("name: " + "[" * 5000, r"invalid YAML.*(nested too deeply to read|maximum nesting depth)"),
    ("name: t\nbounds: " + "1" * 5000 + "\n", r"invalid YAML: Exceeds the limit"),
])
def test_deep_nesting_and_endless_digits_are_bad_input(tmp_path, text, match):
    with pytest.raises(SceneError, match=match):
        scene.load(_scene_file(tmp_path, text))


# ----------------------------------------------------------------------------------------------
# magnitudes (FCL segfaults on them), overflow, long names
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("old, new, field", [
    ("size: [1.0, 4.2, 3.0]", "size: [1.0e+300, 1, 1]", r"obstacles\[0\]\.size: must be within"),
    ("size: [1.0, 4.2, 3.0]", "size: [1.0e+155, 1, 1]", r"obstacles\[0\]\.size: must be within"),
    ("center: [6.0, -2.9, 1.5]", "center: [1.0e+200, 1e6, 1]",
     r"obstacles\[0\]\.center: must be within"),
    ("size: [1.0, 4.2, 3.0]", "size: [1" + "0" * 400 + ", 1, 1]",
     r"obstacles\[0\]\.size: number too large for a float, got 1000.*\(401 characters\)"),
    ("yaw", "yaw", None),
    ("- {type: box, center: [6.0, -2.9, 1.5], size: [1.0, 4.2, 3.0]}",
     "- {type: cylinder, center: [6, 2, 1], radius: 1.0e+200, height: 2}",
     r"obstacles\[0\]\.radius: must be within"),
    ("[4.0, 0.0]]", "[1.0e+15, 0.0]]", r"quadruped\.waypoints\[1\]: must be within"),
    ("bounds: {min: [-3, -4, 0], max: [10, 4, 3]}", "bounds: {min: [-3, -4, 0], max: [10, 4, 1e9]}",
     r"bounds\.max: must be within"),
])
def test_huge_magnitudes_are_refused_before_fcl_sees_them(tmp_path, old, new, field):
    if field is None:  # a yaw of 10**400 overflows a float
        text = BASE.replace("size: [1.0, 4.2, 3.0]}", "size: [1.0, 4.2, 3.0], yaw: 1"
                            + "0" * 400 + "}")
        field = r"obstacles\[0\]\.yaw: number too large"
    else:
        text = BASE.replace(old, new)
    with pytest.raises(SceneError, match=rf"^.*s.yaml: {field}"):
        scene.load(_scene_file(tmp_path, text))


def test_obstacles_built_in_code_are_bounded_too():
    with pytest.raises(SceneError, match=r"size: must be within \+-1e\+06 m, got 1e\+300"):
        Box(center=(0, 0, 0), size=(1e300, 1, 1))
    with pytest.raises(SceneError, match=r"radius: must be within"):
        Cylinder(center=(0, 0, 0), radius=1e200, height=1.0)


def test_overflowing_team_and_map_numbers_name_their_field(tmp_path):
    with pytest.raises(ConfigError, match=r"team.l0: number too large for a float"):
        Team.from_mapping({"l0": 10**400}, field="team")
    m = _free_map(tmp_path, 20, 20)
    m.write_text(m.read_text().replace("origin: [0, 0, 0]", "origin: [0, 1" + "0" * 400 + ", 0]"))
    with pytest.raises(SceneError, match=r"m.yaml: origin: number too large"):
        scene.load(m, waypoints=[(0.2, 0.2), (0.8, 0.2)])
    m.write_text("image: m.png\nresolution: 1" + "0" * 400 + "\n")
    with pytest.raises(SceneError, match=r"m.yaml: resolution: number too large"):
        scene.load(m, waypoints=[(0.2, 0.2), (0.8, 0.2)])


def test_a_scene_of_too_many_obstacles_is_refused_before_loading_them(tmp_path, monkeypatch):
    box = "  - {type: box, center: [0, 3, 1], size: [0.1, 0.1, 0.1]}\n"
    text = BASE.replace("obstacles:\n", "obstacles:\n" + box * resources.MAX_OBSTACLES)
    monkeypatch.setattr(scene, "_obstacle", lambda *a, **k: pytest.fail("loaded"))
    with pytest.raises(SceneError, match=r"s.yaml: obstacles: 5001 obstacles; a scene lists at "
                                         r"most 5000"):
        scene.load(_scene_file(tmp_path, text))


def test_a_megabyte_scene_name_is_refused(tmp_path):
    path = _scene_file(tmp_path, BASE.replace("name: t", "name: " + "x" * 1_000_000))
    with pytest.raises(SceneError, match=r"s.yaml: name: expected one line of at most 200 "
                                         r"characters, got 1000000"):
        scene.load(path)


# ----------------------------------------------------------------------------------------------
# impossible teams and routes
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("team, match", [
    ({"lambda_min": 1.5}, r"team.lambda_min: must be <= 1"),
    ({"d_sep": 3.0}, r"team.d_sep: this team cannot exist.*misses separation by 0.835"),
    ({"interior": [[0.1, 0.0], [0.2, 0.0]]}, r"team.d_sep: this team cannot exist"),
])
def test_a_team_no_shape_can_fly_is_bad_input(tmp_path, team, match):
    text = BASE + "team: " + json.dumps(team) + "\n"
    with pytest.raises(SceneError, match=match):
        scene.load(_scene_file(tmp_path, text))
    check_team_exists(Team())  # the defaults exist (the narrowest gap search finds 1.458 m)


def test_an_impossible_team_file_is_named_for_a_registered_scenario(tmp_path):
    team = _scene_file(tmp_path, "d_sep: 3.0\n", "team.yaml")
    with pytest.raises(ConfigError, match=r"team.yaml: team.d_sep: this team cannot exist"):
        pipeline.load("narrow-gap-v0", team=team)


def test_a_dog_trajectory_that_jumps_is_refused(tmp_path):
    t = np.arange(0.0, 10.0, 0.01)
    x = 0.2 * t
    x[500:] += 4.7  # 4.7 m in 0.01 s
    rows = "\n".join(f"{a:.2f},{b:.4f},0.0" for a, b in zip(t, x, strict=True))
    (tmp_path / "dog.csv").write_text("t,x,y\n" + rows + "\n")
    text = "name: t\nquadruped:\n  trajectory: dog.csv\n"
    with pytest.raises(SceneError, match=r"s.yaml: quadruped: the dog moves at [0-9]{3} m/s "
                                         r"at t = 5.00 s .*v_max = 1 m/s and cannot follow it"):
        scene.load(_scene_file(tmp_path, text))


# ----------------------------------------------------------------------------------------------
# resource limits, checked before the work
# ----------------------------------------------------------------------------------------------
@pytest.fixture
def small_machine(monkeypatch):
    """A 64 MB budget: 1.4 M map cells, 0.17 M route-grid cells, 30.5 s walks."""
    limits = resources.ResourceLimits(64 * 2**20)
    monkeypatch.setattr(resources, "machine_limits", lambda: limits)
    return limits


def test_limits_follow_the_budget(small_machine):
    assert small_machine.max_map_cells == int(64 * 2**20 // resources.BYTES_PER_MAP_CELL)
    assert small_machine.max_route_duration_s == pytest.approx(
        64 * 2**20 / resources.BYTES_PER_ROUTE_SECOND, rel=1e-12)
    assert small_machine.max_knots == int(small_machine.max_route_duration_s / 0.5) + 1
    doubled = resources.ResourceLimits(128 * 2**20)
    assert doubled.max_map_cells == pytest.approx(2 * small_machine.max_map_cells, abs=1)
    with pytest.raises(ConfigError, match="limits.memory_bytes: must be > 0"):
        resources.ResourceLimits(0.0)


def test_a_long_walk_is_refused_before_the_route_is_built(tmp_path, small_machine, monkeypatch):
    from environments import routes

    def never(*a, **k):
        raise AssertionError("the route was built before the limit was checked")

    monkeypatch.setattr(routes, "WaypointRoute", never)
    path = _scene_file(tmp_path, BASE.replace("[4.0, 0.0]]", "[10.0, 0.0]]"))
    with pytest.raises(SceneError, match=r"s.yaml: quadruped.waypoints: the dog's route is 10 m "
                                         r"at 0.3 m/s, 33.3\d* s; this machine plans walks of at "
                                         r"most 31 s \(62 knots"):
        scene.load(path)
    with pytest.raises(SceneError, match=r"s.yaml: --speed: the dog's route is 4 m at 1e-05"):
        scene.load(_scene_file(tmp_path, BASE), speed=1e-5)


def test_a_large_map_is_refused_before_its_image_is_decoded(tmp_path, small_machine,
                                                             monkeypatch):
    from PIL import Image

    m = _free_map(tmp_path, 1300, 1200)  # 1.56 M cells > 1.40 M
    monkeypatch.setattr(Image.Image, "load", lambda self: pytest.fail("decoded"))
    with pytest.raises(SceneError, match=r"m.png: image: the map is 1300 x 1200 = 1.56e\+06 "
                                         r"cells; this machine reads maps of at most 1.4e\+06"):
        scene.load(m, waypoints=[(1.0, 1.0), (2.0, 1.0)])


def test_a_start_goal_grid_too_large_is_refused_naming_the_option(tmp_path, small_machine,
                                                                   monkeypatch):
    from environments import routes

    monkeypatch.setattr(routes, "plan_route", lambda *a, **k: pytest.fail("planned"))
    m = _free_map(tmp_path, 700, 700)  # 0.49 M cells > 0.17 M
    with pytest.raises(SceneError, match=r"m.yaml: --start: planning the route from start to "
                                         r"goal needs a grid of 4.9e\+05 cells"):
        scene.load(m, start=(1.0, 1.0), goal=(2.0, 1.0))


def test_route_errors_of_command_line_points_name_the_option(tmp_path):
    m = _free_map(tmp_path, 100, 100)
    with pytest.raises(SceneError, match=r"m.yaml: --goal: \[90.0, 0.0\] is outside the map"):
        scene.load(m, start=(0.5, 0.5), goal=(90.0, 0.0))
    with pytest.raises(SceneError, match=r"m.yaml: --waypoints\[1\]: must be within"):
        scene.load(m, waypoints=[(0.5, 0.5), (1e15, 0.0)])


# ----------------------------------------------------------------------------------------------
# output folders
# ----------------------------------------------------------------------------------------------
def _previous_run(out: Path) -> None:
    with outputs.StagedOutput(out) as tmp:
        (tmp / "report.json").write_text("{}")
        (tmp / "plots").mkdir()
        (tmp / "plots" / "top.png").write_bytes(b"png")


def test_a_folder_holding_a_users_file_is_never_replaced(tmp_path):
    out = tmp_path / "run"
    _previous_run(out)
    (out / "s.yaml").write_text(BASE)
    (out / "plots" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"run: --out: holds files plan-from-map did not write "
                                         r"\(plots/notes.txt, s.yaml\)"):
        outputs.StagedOutput(out)
    assert (out / "s.yaml").read_text() == BASE and (out / "plots" / "notes.txt").is_file()


def test_an_input_inside_the_output_folder_is_refused(tmp_path):
    out = tmp_path / "run"
    _previous_run(out)
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(InputError, match=r"--out: holds the input '.*s.yaml'"):
        outputs.check_output_dir(out, [out / "s.yaml"])
    assert sorted(p.name for p in out.iterdir()) == before


def test_a_previous_run_is_replaced_whole(tmp_path):
    out = tmp_path / "run"
    _previous_run(out)
    with outputs.StagedOutput(out) as tmp:
        (tmp / "report.json").write_text('{"new": 1}')
    assert sorted(p.name for p in out.iterdir()) == [outputs.MANIFEST, "report.json"]
    manifest = json.loads((out / outputs.MANIFEST).read_text())
    assert manifest == {"files": ["report.json"], "pid": os.getpid()}
    assert outputs.written_by_this_process(out)


def test_a_legacy_run_without_manifest_is_judged_by_its_names(tmp_path):
    out = tmp_path / "run"
    (out / "plots").mkdir(parents=True)
    (out / "report.json").write_text("{}")
    (out / "plots" / "x.png").write_bytes(b"")
    outputs.check_output_dir(out)
    (out / "thesis.tex").write_text("")
    with pytest.raises(InputError, match=r"did not write \(thesis.tex\)"):
        outputs.check_output_dir(out)


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_staging_folders_of_killed_runs_are_cleaned(tmp_path):
    out = tmp_path / "run"
    dead, alive = _dead_pid(), os.getpid()
    stale = tmp_path / f".run.partial-{dead}-0123456789ab"
    live = tmp_path / f".run.partial-{alive}-0123456789ab"
    other = tmp_path / f".other.partial-{dead}-0123456789ab"
    for p in (stale, live, other):
        (p / "plots").mkdir(parents=True)
    with outputs.StagedOutput(out) as tmp:
        (tmp / "report.json").write_text("{}")
    assert not stale.exists() and live.exists() and other.exists()
    # A run killed between its two renames left the previous run aside: it is put back.
    shutil.rmtree(out)
    old = tmp_path / f".run.old-{dead}-0123456789ab"
    old.mkdir()
    (old / "report.json").write_text("previous")
    assert outputs.remove_stale_staging(out.resolve()) == []
    assert (out / "report.json").read_text() == "previous"


def test_signals_during_the_rename_are_held_and_dropped(tmp_path):
    with outputs._SignalsHeld() as held:
        os.kill(os.getpid(), signal.SIGINT)  # would raise KeyboardInterrupt if delivered
    assert held.arrived == [int(signal.SIGINT)]


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("chattr") is None,
                    reason="needs root and chattr to make a folder immutable")
def test_an_immutable_output_folder_is_refused_before_the_work(tmp_path):
    out = tmp_path / "frozen"
    out.mkdir()
    subprocess.run(["chattr", "+i", str(out)], check=True)
    try:
        with pytest.raises(InputError, match=r"frozen: --out: the folder cannot be replaced"):
            outputs.check_output_dir(out)
    finally:
        subprocess.run(["chattr", "-i", str(out)], check=True)


# ----------------------------------------------------------------------------------------------
# the command: one line for exit 2, Ctrl-C
# ----------------------------------------------------------------------------------------------
def _cli(args, tmp_path, capsys):
    code = cli.main([*args, "--planner", "quintic", "--no-plots", "-q"])
    captured = capsys.readouterr()
    return code, captured.err.splitlines()


@pytest.mark.parametrize("extra, match", [
    (["--seed", "-1", "--disturbances", "lab"], r"--seed: must be an integer in \[0, 4294967295\]"),
    (["--speed", "1e-300"], r"s.yaml: --speed: the dog's route is 4 m at 1e-300 m/s"),
])
def test_bad_options_exit_2_with_one_line(tmp_path, capsys, extra, match):
    path = _scene_file(tmp_path, BASE)
    out = tmp_path / "out"
    code, lines = _cli([str(path), "--out", str(out), *extra], tmp_path, capsys)
    assert code == 2 and len(lines) == 1
    assert lines[0].startswith("plan-from-map: error: ")
    assert re.search(match, lines[0])
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]


def test_ctrl_c_before_the_plan_is_in_place_exits_130(tmp_path, capsys, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "run", interrupted)
    out = tmp_path / "out"
    code, lines = _cli([str(_scene_file(tmp_path, BASE)), "--out", str(out)], tmp_path, capsys)
    assert code == 130 and lines == [f"plan-from-map: interrupted; nothing written to {out}"]


def test_ctrl_c_after_the_plan_is_in_place_exits_with_its_code(tmp_path, capsys, monkeypatch):
    real = pipeline.run

    def then_interrupted(*a, **k):
        real(*a, **k)
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "run", then_interrupted)
    out = tmp_path / "out"
    code, lines = _cli([str(_scene_file(tmp_path, BASE)), "--out", str(out)], tmp_path, capsys)
    assert code == 0 and lines == [f"plan-from-map: interrupted after the plan was written to "
                                   f"{out} (status ok); it is complete"]
    assert json.loads((out / "report.json").read_text())["status"] == "ok"


def _interrupted_while_importing(tmp_path, setup: str, trigger: str) -> None:
    """A child runs the command and does ``trigger`` (after ``setup``) when planner.pipeline
    is imported; it must exit 130 with the one line and write nothing."""
    code = textwrap.dedent("""
        import os, signal, sys, builtins
        {setup}
        real = builtins.__import__
        def slow(name, *a, **k):
            if name == "planner" and a and a[2] and "pipeline" in a[2]:
                {trigger}
            return real(name, *a, **k)
        builtins.__import__ = slow
        from planner import cli
        sys.exit(cli.main(sys.argv[1:]))
    """).format(setup=setup.replace("\n", "\n        "), trigger=trigger)
    proc = subprocess.run([sys.executable, "-c", code, str(_scene_file(tmp_path, BASE)),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.splitlines() == ["plan-from-map: interrupted; nothing written"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]


def test_ctrl_c_inside_a_finalizer_still_stops_the_run(tmp_path):
    """SIGINT handled while a ``__del__`` runs raises there, where Python prints it as an
    ignored exception and goes on: the run must stop all the same, with the one line."""
    _interrupted_while_importing(tmp_path, textwrap.dedent("""\
        class Finalized:
            def __del__(self):
                os.kill(os.getpid(), signal.SIGINT)
                for _ in range(1000):  # the handler runs, and raises, inside __del__
                    pass"""), "Finalized()  # collected at once")


def test_ctrl_c_during_the_imports_gives_no_traceback(tmp_path):
    """SIGINT while planner.pipeline and its libraries import (a child that waits for it)."""
    _interrupted_while_importing(tmp_path, "", "os.kill(os.getpid(), signal.SIGINT)")


def test_the_command_never_deletes_its_scene_inside_the_output_folder(tmp_path, capsys):
    """Issue 14, item 3: a previous run's folder that also holds the scene file itself."""
    out = tmp_path / "run"
    code, _ = _cli([str(_scene_file(tmp_path, BASE)), "--out", str(out)], tmp_path, capsys)
    assert code == 0 and (out / "report.json").is_file()
    inside = _scene_file(out, BASE)
    code, lines = _cli([str(inside), "--out", str(out)], tmp_path, capsys)
    assert code == 2 and len(lines) == 1
    assert re.search(r"run: --out: holds the input '.*run/s.yaml'", lines[0])
    assert inside.read_text() == BASE
