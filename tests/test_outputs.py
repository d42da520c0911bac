"""Output files: tidy CSV layout, formation table, report.json, atomic output folders."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from planner.errors import InputError
from planner.io.outputs import (
    FORMATION_COLUMNS,
    REPORT_FIELDS,
    TRAJECTORY_COLUMNS,
    StagedOutput,
    check_output_dir,
    formation_table,
    json_safe,
    read_tidy_csv,
    trajectory_rows,
    write_formation_csv,
    write_report_json,
    write_trajectory_csv,
)
from planner.model.formation import AgentMotion, FormationSample, Team, team_motion


def _line_motion(T: int = 11, dt: float = 0.02, N: int = 3):
    """Drones and dog moving in straight lines at known constant velocities."""
    t = np.arange(T) * dt
    v_dog = np.array([0.3, -0.1])
    dog = np.array([1.0, 2.0]) + t[:, None] * v_dog
    offsets = np.array([[1.0, 0.0, 1.5], [-0.5, 0.8, 1.5], [-0.5, -0.8, 1.5]])[:N]
    vel = np.array([0.3, -0.1, 0.0])
    pos = offsets[None] + np.concatenate([dog, np.zeros((T, 1))], 1)[:, None, :]
    vels = np.broadcast_to(vel, pos.shape).copy()
    motion = AgentMotion(t=t, positions=pos, velocities=vels, accelerations=np.zeros_like(pos))
    heading = np.full(T, 0.25)
    return t, dog, heading, motion, v_dog


def test_trajectory_rows_are_time_major_with_dog_first():
    t, dog, heading, motion, _ = _line_motion()
    agents, values = trajectory_rows(t, dog, heading, motion)
    assert agents[:4] == ["dog", "q1", "q2", "q3"]
    assert len(agents) == values.shape[0] == t.size * 4
    assert values.shape[1] == len(TRAJECTORY_COLUMNS) - 1
    # Row 4 * k + 2 is q2 at t[k].
    k = 7
    np.testing.assert_allclose(values[4 * k + 2, 0], t[k])
    np.testing.assert_allclose(values[4 * k + 2, 1:4], motion.positions[k, 1])
    # The dog sits on the ground with its heading as yaw.
    np.testing.assert_allclose(values[4 * k, 1:5], [dog[k, 0], dog[k, 1], 0.0, 0.25])


def test_dog_velocity_from_positions_is_exact_for_a_straight_walk():
    t, dog, heading, motion, v_dog = _line_motion()
    _, values = trajectory_rows(t, dog, heading, motion)
    dog_rows = values[0::4]
    np.testing.assert_allclose(dog_rows[:, 5:7], np.broadcast_to(v_dog, (t.size, 2)),
                               atol=1e-12)
    np.testing.assert_allclose(dog_rows[:, 8:10], 0.0, atol=1e-9)


@pytest.mark.parametrize("bad_t, match", [
    (np.arange(5) * 0.06, "0.060 s apart; the file format allows at most 0.05 s"),
    (np.array([0.0, 0.02, 0.02, 0.04, 0.06]), "times must increase strictly"),
])
def test_trajectory_rows_refuse_bad_time_grids(bad_t, match):
    _, dog, heading, motion, _ = _line_motion(T=5)
    with pytest.raises(ValueError, match=match):
        trajectory_rows(bad_t, dog, heading, motion)


def test_trajectory_rows_refuse_mismatched_lengths():
    t, dog, heading, motion, _ = _line_motion(T=5)
    with pytest.raises(ValueError, match="5 times but motion has 4 samples"):
        trajectory_rows(t, dog[:4], heading[:4],
                        AgentMotion(t[:4], motion.positions[:4], motion.velocities[:4],
                                    motion.accelerations[:4]))


def test_csv_round_trip(tmp_path):
    t, dog, heading, motion, v_dog = _line_motion()
    path = write_trajectory_csv(tmp_path / "trajectory.csv", t, dog, heading, motion,
                                dog_velocity=np.broadcast_to(v_dog, dog.shape))
    header = path.read_text().splitlines()[0]
    assert header == ",".join(TRAJECTORY_COLUMNS)
    t2, agents, values = read_tidy_csv(path)
    assert agents == ["dog", "q1", "q2", "q3"]
    np.testing.assert_allclose(t2, t, atol=1e-6)
    np.testing.assert_allclose(values[:, 1:, 0:3], motion.positions, atol=1e-6)
    np.testing.assert_allclose(values[:, 1:, 4:7], motion.velocities, atol=1e-6)
    np.testing.assert_allclose(values[:, 0, 0:2], dog, atol=1e-6)


def test_read_tidy_csv_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,1,2\n")
    with pytest.raises(InputError, match=r"bad.csv: header: expected header t,agent,x"):
        read_tidy_csv(bad)
    shuffled = tmp_path / "shuffled.csv"
    rows = [",".join(TRAJECTORY_COLUMNS),
            "0.0,dog" + ",0" * 10, "0.0,q1" + ",0" * 10,
            "0.02,q1" + ",0" * 10, "0.02,dog" + ",0" * 10]
    shuffled.write_text("\n".join(rows) + "\n")
    with pytest.raises(InputError, match="shuffled.csv: agent: agents are not listed in the "
                                         "same order"):
        read_tidy_csv(shuffled)


def test_formation_table_matches_the_paper_at_the_contracted_shape():
    team = Team()
    T = 3
    values = np.tile([0.5, 0.7, team.theta2_0, team.theta3_0, team.z_d], (T, 1))
    fs = FormationSample(t=np.arange(T) * 0.02, values=values, rates=np.zeros_like(values),
                         accels=np.zeros_like(values))

    class Dog:  # the dog standing still at the origin, heading along x
        position = np.zeros((T, 2))
        velocity = np.zeros((T, 2))
        acceleration = np.zeros((T, 2))
        heading = np.zeros(T)
        heading_rate = np.zeros(T)
        heading_accel = np.zeros(T)

    motion = team_motion(team, fs, Dog())
    table = formation_table(team, fs, motion.positions, Dog.position)
    assert table.shape == (T, len(FORMATION_COLUMNS))
    col = {name: table[:, k] for k, name in enumerate(FORMATION_COLUMNS)}
    # DESIGN.md section 2: Q11 = Q22 = 0.4 (l2 + l3), Q12 = 0.8 * 0.2887 (l3 - l2),
    # Q21 = 0.8 * 0.8660 (l3 - l2); singular values 0.574 and 0.390.
    np.testing.assert_allclose(col["Q11"], 0.4 * 1.2, atol=1e-4)
    np.testing.assert_allclose(col["Q22"], 0.4 * 1.2, atol=1e-4)
    np.testing.assert_allclose(col["Q12"], 0.8 * 0.2887 * 0.2, atol=1e-4)
    np.testing.assert_allclose(col["Q21"], 0.8 * 0.8660 * 0.2, atol=1e-4)
    np.testing.assert_allclose(col["lambda1"], 0.574, atol=1e-3)
    np.testing.assert_allclose(col["lambda2"], 0.390, atol=1e-3)
    # Enclosure margin against an independent computation: the distance from the origin to
    # the edge q2-q3 (the vertical line x = l cos(theta)), the nearest edge for this shape.
    q1, q2, q3 = (motion.positions[0, i, :2] for i in range(3))
    expected = min(_edge_distance(q1, q2), _edge_distance(q2, q3), _edge_distance(q3, q1))
    assert col["enclosure_margin"][0] == pytest.approx(expected, abs=1e-9)


def _edge_distance(a, b):
    """Distance from the origin to the line through a and b."""
    d = b - a
    return abs(d[0] * a[1] - d[1] * a[0]) / np.linalg.norm(d)


def test_formation_csv_header_and_spacing(tmp_path):
    team = Team()
    t = np.array([0.0, 0.1])
    values = np.tile(team.reference_design(), (2, 1))
    fs = FormationSample(t=t, values=values, rates=0 * values, accels=0 * values)
    positions = np.tile(np.column_stack([team.reference_positions(), np.full(3, 1.5)]),
                        (2, 1, 1))
    with pytest.raises(ValueError, match="formation: samples are 0.100 s apart"):
        write_formation_csv(tmp_path / "f.csv", team, fs, positions, np.zeros((2, 2)))
    fs_ok = FormationSample(t=t / 5, values=values, rates=0 * values, accels=0 * values)
    path = write_formation_csv(tmp_path / "f.csv", team, fs_ok, positions, np.zeros((2, 2)))
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(FORMATION_COLUMNS) and len(lines) == 3


def test_json_safe_turns_non_finite_into_null():
    data = {"a": math.inf, "b": np.float64(1.5), "c": np.arange(3), "d": (np.int64(2), None),
            "e": np.bool_(True), "f": -math.nan}
    out = json_safe(data)
    assert out == {"a": None, "b": 1.5, "c": [0, 1, 2], "d": [2, None], "e": True, "f": None}
    json.dumps(out, allow_nan=False)


def _report(**over):
    r = {k: None for k in REPORT_FIELDS}
    r.update(status="ok", planner="quintic", team=Team().to_dict(), violations=[], reason="")
    r.update(over)
    return r


def test_report_json_orders_the_contract_fields_first(tmp_path):
    path = write_report_json(tmp_path / "report.json", _report(extra=1, min_clearance_m=math.inf))
    data = json.loads(path.read_text())
    assert list(data)[: len(REPORT_FIELDS)] == list(REPORT_FIELDS)
    assert data["extra"] == 1 and data["min_clearance_m"] is None


def test_report_json_refuses_incomplete_or_bad_status(tmp_path):
    r = _report()
    del r["violations"]
    with pytest.raises(ValueError, match="report is missing violations"):
        write_report_json(tmp_path / "r.json", r)
    with pytest.raises(ValueError, match="status must be ok|infeasible|failed, got 'fine'"):
        write_report_json(tmp_path / "r.json", _report(status="fine"))


# ----------------------------------------------------------------------------------------------
# atomic output folders
# ----------------------------------------------------------------------------------------------
def _siblings(path):
    return sorted(p.name for p in path.parent.iterdir() if p.name != path.name)


def test_staged_output_appears_only_when_complete(tmp_path):
    out = tmp_path / "plan"
    with StagedOutput(out) as tmp:
        (tmp / "report.json").write_text("{}")
        assert not out.exists()  # nothing visible while it is being written
        assert tmp.parent == out.parent and tmp.name.startswith(".plan.partial-")
    assert (out / "report.json").read_text() == "{}"
    assert _siblings(out) == []


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_staged_output_leaves_nothing_after_a_failure(tmp_path, exc):
    out = tmp_path / "plan"
    with pytest.raises(type(exc)):
        with StagedOutput(out) as tmp:
            (tmp / "trajectory.csv").write_text("t\n")
            raise exc
    assert not out.exists()
    assert _siblings(out) == []


def test_staged_output_keeps_the_previous_run_after_a_failure(tmp_path):
    out = tmp_path / "plan"
    out.mkdir()
    (out / "report.json").write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with StagedOutput(out) as tmp:
            (tmp / "report.json").write_text("new")
            raise RuntimeError("boom")
    assert (out / "report.json").read_text() == "old"
    with StagedOutput(out) as tmp:
        (tmp / "report.json").write_text("new")
    assert (out / "report.json").read_text() == "new"
    assert _siblings(out) == []


def test_output_dir_refuses_foreign_folders_and_files(tmp_path):
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter1.tex").write_text("...")
    with pytest.raises(InputError, match=r"thesis: --out: folder is not empty and holds no "
                                         r"previous plan-from-map output"):
        check_output_dir(foreign)
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    with pytest.raises(InputError, match=r"file.txt: --out: exists and is not a folder"):
        StagedOutput(a_file)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert check_output_dir(empty) == empty


def test_staged_output_respects_the_umask(tmp_path):
    out = tmp_path / "plan"
    with StagedOutput(out) as tmp:
        (tmp / "report.json").write_text("{}")
    mask = os.umask(0)
    os.umask(mask)
    assert (out.stat().st_mode & 0o777) == (0o777 & ~mask)


def test_staged_output_into_a_relative_dot_path(tmp_path, monkeypatch):
    target = tmp_path / "run"
    target.mkdir()
    monkeypatch.chdir(target)
    with StagedOutput("sub/..") as tmp:  # names the folder "run" only once resolved
        assert tmp.parent == tmp_path and tmp.name.startswith(".run.partial-")
        (tmp / "report.json").write_text("{}")
    assert (tmp_path / "run" / "report.json").is_file()
