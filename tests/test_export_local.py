"""Mixed virtual-hardware export (setpoints in the dog's frame, lab-volume check) and export_all."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from circle_route import make_desired
from scipy.optimize import brentq

from environments.routes import DogState
from planner.errors import ConfigError, InputError
from planner.io.export import FORMATS, export_all, parse_formats
from planner.io.export.frames import LocalOrigin
from planner.io.export.local import (
    CSV_COLUMNS,
    LabVolume,
    check_lab_volume,
    export_local,
    local_setpoints,
)
from planner.model.formation import Team, local_kinematics_elements
from planner.model.quintic import smoothstep


@pytest.fixture(scope="module")
def desired() -> SimpleNamespace:
    return make_desired(np.linspace(0.0, 35.0, 701))


def test_local_setpoints_are_the_formation_in_L(desired: SimpleNamespace) -> None:
    """Rebuilt from the global motion, they equal the model's own local kinematics."""
    team = Team()
    sp = local_setpoints(desired)
    f = desired.formation
    kin = local_kinematics_elements(team, [f.values[:, j] for j in range(4)],
                                    [f.rates[:, j] for j in range(4)],
                                    [f.accels[:, j] for j in range(4)])
    for i, (x, y, vx, vy, ax, ay) in enumerate(kin):
        np.testing.assert_allclose(sp.positions[:, i, :2], np.column_stack([x, y]), atol=1e-9)
        np.testing.assert_allclose(sp.velocities[:, i, :2], np.column_stack([vx, vy]),
                                   atol=1e-9)
        np.testing.assert_allclose(sp.accelerations[:, i, :2], np.column_stack([ax, ay]),
                                   atol=1e-9)
        np.testing.assert_allclose(sp.positions[:, i, 2], f.values[:, 4], atol=1e-12)
    # facing the dog's heading is facing the lab's x axis
    np.testing.assert_allclose(sp.yaw, 0.0, atol=1e-12)
    # the primary leader does not move in L at all
    np.testing.assert_allclose(sp.positions[:, 0], np.broadcast_to([1.25, 0.0, 1.5], (701, 3)),
                               atol=1e-9)


def test_lab_origin_moves_and_turns_the_team(desired: SimpleNamespace) -> None:
    base = local_setpoints(desired)
    o = LocalOrigin(position=(0.5, -1.0, 0.1), yaw=0.5 * math.pi)
    moved = local_setpoints(desired, lab_origin=o)
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(moved.positions, base.positions @ rot.T + [0.5, -1.0, 0.1],
                               atol=1e-12)
    np.testing.assert_allclose(moved.velocities, base.velocities @ rot.T, atol=1e-12)
    np.testing.assert_allclose(moved.yaw, 0.5 * math.pi, atol=1e-12)


def test_resampling(desired: SimpleNamespace) -> None:
    sp = local_setpoints(desired, rate_hz=8.0)
    assert sp.t.size == 281 and sp.t[-1] == pytest.approx(35.0)
    exact = local_setpoints(make_desired(sp.t))
    np.testing.assert_allclose(sp.positions, exact.positions, atol=1e-7)
    with pytest.raises(ConfigError, match=r"local.rate_hz: must be > 0 Hz, got -5.0"):
        local_setpoints(desired, rate_hz=-5.0)


def test_default_lab_holds_the_paper_mixed_run(desired: SimpleNamespace, tmp_path) -> None:
    res = export_local(desired, tmp_path)
    c = res.check
    assert c.inside and not c.violations and not c.intervals
    assert c.n_setpoints == 701 * 3
    # closest to a bound: 1.5 m altitude under a 2 m ceiling with a 0.25 m margin
    assert c.max_excess_m == pytest.approx(-0.25, abs=1e-9)
    assert c.dense_max_excess_m == pytest.approx(-0.25, abs=1e-6)
    doc = json.loads(res.check_json.read_text())
    assert doc["inside"] is True and doc["n_outside"] == 0 and doc["violations"] == []
    assert doc["volume"]["lower_m"] == [-2.5, -2.5, 0.0]
    assert doc["volume"]["upper_m"] == [2.5, 2.5, 2.0]
    assert res.to_dict()["inside"] is True


def test_small_lab_lists_what_leaves_it(desired: SimpleNamespace, tmp_path) -> None:
    """A 2.5 m lab: the allowed box is |x|, |y| <= 1.0 m."""
    res = export_local(desired, tmp_path, lab_volume=LabVolume(size=(2.5, 2.5, 2.0)))
    c = res.check
    assert not c.inside
    # q1 sits at x = 1.25 m for the whole mission: 0.25 m past x_max at every setpoint
    q1 = [v for v in c.violations if v.agent == "q1"]
    assert len(q1) == 701
    assert all(v.walls == ("x_max",) and v.excess_m == pytest.approx(0.25, abs=1e-9) for v in q1)
    # q2 at y = l2 sin(120 deg) is outside until the contraction brings l2 below 1/sin(120 deg)
    q2 = [iv for iv in c.intervals if iv.agent == "q2"]
    assert len(q2) == 2 and all(iv.walls == ("y_max",) for iv in q2)
    l_edge = 1.0 / math.sin(2.0 * math.pi / 3.0)
    beta = (1.25 - l_edge) / (1.25 - 0.5)
    tau = brentq(lambda u: smoothstep(u) - beta, 0.0, 1.0)
    t_in, t_out = 5.0 + 10.0 * tau, 35.0 - 10.0 * tau  # contraction [5, 15], expansion [25, 35]
    assert q2[0].t_start == 0.0 and 0.0 <= t_in - q2[0].t_end <= 0.05 + 1e-9
    assert 0.0 <= q2[1].t_start - t_out <= 0.05 + 1e-9 and q2[1].t_end == 35.0
    assert q2[0].max_excess_m == pytest.approx(1.25 * math.sin(2.0 * math.pi / 3.0) - 1.0)
    q3 = [iv for iv in c.intervals if iv.agent == "q3"]
    assert all(iv.walls == ("y_min",) for iv in q3)
    assert c.max_excess_m == pytest.approx(0.25, abs=1e-9)
    doc = json.loads(res.check_json.read_text())
    assert doc["n_outside"] == len(c.violations)
    first = doc["violations"][0]
    assert set(first) == {"agent", "t_s", "position_m", "excess_m", "walls"}
    assert first["agent"] == "q1" and first["t_s"] == 0.0


def test_dense_check_catches_an_excursion_between_setpoints(tmp_path) -> None:
    """Setpoints 1 s apart all inside, but the drone swings 0.15 m past the wall between them."""
    t = np.arange(0.0, 6.01, 1.0)
    w = math.pi  # one swing per second: the peaks fall between the setpoints
    x = 1.9 + 0.5 * np.sin(w * t)  # 1.9 m at every setpoint, 2.4 m at the peaks
    zeros = np.zeros(t.size)
    p = np.stack([x, zeros, np.full(t.size, 1.0)], -1)[:, None, :]
    v = np.stack([0.5 * w * np.cos(w * t), zeros, zeros], -1)[:, None, :]
    a = np.stack([-0.5 * w * w * np.sin(w * t), zeros, zeros], -1)[:, None, :]
    dog = DogState(t=t, position=np.zeros((t.size, 2)), velocity=np.zeros((t.size, 2)),
                   acceleration=np.zeros((t.size, 2)), heading=zeros, heading_rate=zeros,
                   heading_accel=zeros)
    desired = SimpleNamespace(t=t, dog=dog,
                              motion=SimpleNamespace(positions=p, velocities=v, accelerations=a))
    c = check_lab_volume(local_setpoints(desired), LabVolume())
    assert c.violations == () and c.max_excess_m < 0.0
    assert not c.inside
    # x_max allowed 2.25 m; the interpolated peak is near the true 2.4 m
    assert c.dense_max_excess_m == pytest.approx(0.15, abs=0.02)


def test_files(desired: SimpleNamespace, tmp_path) -> None:
    res = export_local(desired, tmp_path, team=Team(r_drone=0.2))
    assert res.check.volume.margin == 0.2
    assert [p.name for p in res.paths] == ["q1.csv", "q2.csv", "q3.csv", "local_setpoints.csv",
                                           "dog_world.csv", "lab_check.json"]
    lines = res.combined.read_text().splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS)
    assert len(lines) == 1 + 4 * 701
    agents = [ln.split(",")[1] for ln in lines[1:]]
    assert agents[:701] == ["dog"] * 701 and agents[-1] == "q3"
    q2 = np.loadtxt(res.files[1], delimiter=",", skiprows=1,
                    usecols=[0, *range(2, len(CSV_COLUMNS))])
    np.testing.assert_allclose(q2[:, 1:4], res.setpoints.positions[:, 1], atol=1e-8)
    np.testing.assert_allclose(q2[:, 5:8], res.setpoints.velocities[:, 1], atol=1e-8)
    np.testing.assert_allclose(q2[:, 0], desired.t, atol=1e-6)
    dog = np.loadtxt(res.dog_world, delimiter=",", skiprows=1)
    np.testing.assert_allclose(dog[:, 1:3], desired.dog.position, atol=1e-8)
    np.testing.assert_allclose(dog[:, 3], desired.dog.heading, atol=1e-8)


def test_lab_volume_validation(desired: SimpleNamespace, tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"lab.size\[2\]: must be > 0 m"):
        LabVolume(size=(5.0, 5.0, 0.0))
    with pytest.raises(ConfigError, match=r"lab.size: expected \[sx, sy, sz\]"):
        LabVolume(size=(5.0, 5.0))
    with pytest.raises(ConfigError, match=r"lab.size\[0\]: expected a finite number"):
        LabVolume(size=(float("nan"), 5.0, 2.0))
    with pytest.raises(ConfigError, match=r"lab.center: expected \[x, y\]"):
        LabVolume(center=(0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match=r"lab.margin: must be >= 0 m"):
        LabVolume(margin=-0.1)
    with pytest.raises(ConfigError, match=r"lab.margin: a margin of 1.0 m leaves no room"):
        LabVolume(margin=1.0)
    with pytest.raises(ConfigError, match=r"lab.floor: expected a number, got 'ground'"):
        LabVolume(floor="ground")
    with pytest.raises(ConfigError, match=r"local.lab_volume: expected a LabVolume"):
        export_local(desired, tmp_path, lab_volume=(5, 5, 2))
    with pytest.raises(ConfigError, match=r"local.check_rate_hz: must be > 0 Hz, got 0"):
        check_lab_volume(local_setpoints(desired), check_rate_hz=0)
    with pytest.raises(ConfigError, match=r"local.yaw: unknown yaw mode 'up'"):
        local_setpoints(desired, yaw="up")
    with pytest.raises(ConfigError, match=r"team: expected a Team"):
        export_local(desired, tmp_path, team=object())


# ----------------------------------------------------------------------------------------------
# export_all
# ----------------------------------------------------------------------------------------------
def test_export_all_writes_each_format_in_its_folder(tmp_path) -> None:
    desired = make_desired(np.linspace(0.0, 35.0, 351))
    written = export_all(desired, tmp_path, team=Team(),
                         options={"px4": {"rate_hz": 10.0, "bag": False}})
    assert list(written) == list(FORMATS)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(FORMATS)
    for fmt, paths in written.items():
        assert paths and all(p.exists() and p.parent == tmp_path / fmt for p in paths)
    assert (tmp_path / "px4" / "px4_export.json").exists()
    assert not (tmp_path / "px4" / "rosbag2_trajectory_setpoint").exists()
    # a second, partial run replaces only what it writes
    again = export_all(desired, tmp_path, "local", options={"local": {"rate_hz": 2.0}})
    assert list(again) == ["local"]
    assert (tmp_path / "crazyswarm" / "q1.csv").exists()
    assert len((tmp_path / "local" / "q1.csv").read_text().splitlines()) == 1 + 71
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(FORMATS)


def test_export_all_leaves_nothing_behind_on_failure(tmp_path) -> None:
    desired = make_desired(np.linspace(0.0, 10.0, 201))
    with pytest.raises(ConfigError, match=r"crazyswarm.tolerance_m"):
        export_all(desired, tmp_path, "px4,crazyswarm",
                   options={"px4": {"bag": False}, "crazyswarm": {"tolerance_m": 0.0}})
    assert list(tmp_path.iterdir()) == []


def test_format_names() -> None:
    assert parse_formats("px4, local,px4") == ("px4", "local")
    assert parse_formats(["Crazyswarm"]) == ("crazyswarm",)
    with pytest.raises(InputError, match=r"--export: unknown export format 'px5'; did you mean "
                                         r"'px4'\?"):
        parse_formats("px5,local")
    with pytest.raises(InputError, match=r"--export: unknown export format 'crazyflie'; did you "
                                         r"mean 'crazyswarm'\?"):
        parse_formats("crazyflie")
    with pytest.raises(InputError, match=r"--export: empty or non-text format name"):
        parse_formats("px4,,local")
    with pytest.raises(InputError, match=r"--export: no export format given"):
        parse_formats([])
    with pytest.raises(InputError, match=r"--formats: unknown export format 'gazebo' \(choose"):
        parse_formats("gazebo", option="--formats")


def test_export_all_bad_options(desired: SimpleNamespace, tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"export.options.px4.rate: unknown option 'rate' for "
                                          r"the px4 export; did you mean 'rate_hz'\?"):
        export_all(desired, tmp_path, "px4", options={"px4": {"rate": 10}})
    with pytest.raises(ConfigError, match=r"export.options: options for unknown format 'px'"):
        export_all(desired, tmp_path, "px4", options={"px": {}})
    with pytest.raises(ConfigError, match=r"export.options.local: expected a mapping"):
        export_all(desired, tmp_path, "local", options={"local": 3})
    with pytest.raises(InputError, match=r"desired: a desired trajectory needs"):
        export_all(SimpleNamespace(t=desired.t), tmp_path, "local")
    assert list(tmp_path.iterdir()) == []


def test_lab_frame_flight_stacks(desired: SimpleNamespace, tmp_path) -> None:
    """The deformation flown in the lab by Crazyswarm and PX4: their files are the lab CSVs."""
    from planner.io.export.crazyswarm import read_crazyswarm_csv
    from planner.io.export.px4 import read_px4_csv

    o = LocalOrigin(position=(0.5, 0.0, 0.0), yaw=0.5 * math.pi)
    res = export_local(desired, tmp_path, lab_origin=o,
                       flight_stacks={"crazyswarm": {}, "px4": {"rate_hz": 20.0, "bag": False}})
    assert set(res.flight_stacks) == {"px4", "crazyswarm"}
    assert all(p in res.paths for files in res.flight_stacks.values() for p in files)
    sp = res.setpoints
    for i in range(3):
        cs = read_crazyswarm_csv(tmp_path / "crazyswarm" / f"q{i + 1}.csv")
        got = cs.evaluate(sp.t)
        assert np.max(np.linalg.norm(got[:, :3] - sp.positions[:, i], axis=1)) <= 1e-3
        np.testing.assert_allclose(got[:, 3], 0.5 * math.pi, atol=1e-3)
        px4 = read_px4_csv(tmp_path / "px4" / f"q{i + 1}_trajectory_setpoint.csv")
        p = sp.positions[:, i]
        np.testing.assert_allclose(px4["position"], np.column_stack([p[:, 1], p[:, 0], -p[:, 2]]),
                                   atol=1e-5)
        np.testing.assert_allclose(px4["yaw"], 0.0, atol=1e-6)  # lab north in NED
    with pytest.raises(ConfigError, match=r"local.flight_stacks: unknown flight stack 'ardupilot'"):
        export_local(desired, tmp_path, flight_stacks=["ardupilot"])
    with pytest.raises(ConfigError, match=r"local.flight_stacks.px4.rate: unknown option 'rate'"):
        export_local(desired, tmp_path, flight_stacks={"px4": {"rate": 3}})


def test_interior_agent_in_L() -> None:
    team = Team(interior=((0.3, 0.2),))
    t = np.linspace(0.0, 35.0, 141)
    desired = make_desired(t, team)
    sp = local_setpoints(desired)
    assert sp.agents == ("q1", "q2", "q3", "q4")
    f = desired.formation
    x, y, vx, vy, ax, ay = local_kinematics_elements(
        team, [f.values[:, j] for j in range(4)], [f.rates[:, j] for j in range(4)],
        [f.accels[:, j] for j in range(4)])[3]
    np.testing.assert_allclose(sp.positions[:, 3, :2], np.column_stack([x, y]), atol=1e-9)
    np.testing.assert_allclose(sp.velocities[:, 3, :2], np.column_stack([vx, vy]), atol=1e-9)
    np.testing.assert_allclose(sp.accelerations[:, 3, :2], np.column_stack([ax, ay]), atol=1e-9)
    np.testing.assert_allclose(sp.positions[0, 3, :2], [0.3, 0.2], atol=1e-12)
