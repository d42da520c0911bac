"""PX4 offboard export: ENU->NED frames, TrajectorySetpoint CSVs and the ROS 2 bag read back."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from circle_route import OMEGA, make_desired
from rosbags.rosbag2 import Reader

from planner.errors import ConfigError, InputError
from planner.io.export.frames import (
    LocalOrigin,
    enu_to_ned_position,
    enu_to_ned_vector,
    enu_to_ned_yaw,
    enu_to_ned_yawspeed,
    ned_to_enu_vector,
    wrap_angle,
)
from planner.io.export.px4 import (
    BAG_DIR,
    CSV_COLUMNS,
    OFFBOARD_CONTROL_MODE_TYPE,
    TRAJECTORY_SETPOINT_TYPE,
    export_px4,
    px4_setpoints,
    px4_typestore,
    read_px4_csv,
    topic_names,
    trajectory_setpoint_msg,
    write_px4_bag,
)
from planner.model.formation import Team


@pytest.fixture(scope="module")
def desired() -> SimpleNamespace:
    return make_desired(np.linspace(0.0, 35.0, 701))  # 0.05 s apart, as trajectory.csv


# ----------------------------------------------------------------------------------------------
# frames
# ----------------------------------------------------------------------------------------------
def test_enu_to_ned_known_point_and_velocity() -> None:
    # 1 m east, 2 m north, 3 m up is 2 m north, 1 m east, 3 m below zero in NED
    np.testing.assert_array_equal(enu_to_ned_position(np.array([1.0, 2.0, 3.0])),
                                  [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(enu_to_ned_vector(np.array([0.5, -1.0, 0.2])),
                                  [-1.0, 0.5, -0.2])
    v = np.random.default_rng(0).normal(size=(7, 3))
    np.testing.assert_array_equal(ned_to_enu_vector(enu_to_ned_vector(v)), v)


def test_enu_to_ned_yaw_known_angles() -> None:
    enu = np.array([0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi, 0.25 * math.pi])
    # east -> +pi/2, north -> 0, west -> -pi/2, south -> +-pi (wrapped to -pi), north-east -> pi/4
    np.testing.assert_allclose(enu_to_ned_yaw(enu),
                               [0.5 * math.pi, 0.0, -0.5 * math.pi, -math.pi, 0.25 * math.pi],
                               atol=1e-12)
    np.testing.assert_allclose(enu_to_ned_yawspeed(np.array([0.3, -0.1])), [-0.3, 0.1])
    assert np.isnan(enu_to_ned_yaw(np.nan))
    w = wrap_angle(np.linspace(-20.0, 20.0, 101))
    assert np.all((w >= -math.pi) & (w < math.pi))


def test_origin_offset_and_rotation() -> None:
    o = LocalOrigin(position=(10.0, 20.0, 1.0))
    np.testing.assert_allclose(enu_to_ned_position(np.array([11.0, 22.0, 4.0]), o),
                               [2.0, 1.0, -3.0])
    # a mocap frame whose x axis points north in G: G's north is its x, i.e. NED's east
    o = LocalOrigin(position=(0.0, 0.0, 0.0), yaw=0.5 * math.pi)
    np.testing.assert_allclose(enu_to_ned_position(np.array([0.0, 1.0, 0.0]), o),
                               [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(enu_to_ned_yaw(0.5 * math.pi, o), 0.5 * math.pi)


def test_origin_validation() -> None:
    with pytest.raises(ConfigError, match=r"origin.position: expected 3 finite numbers"):
        LocalOrigin(position=(1.0, 2.0))
    with pytest.raises(ConfigError, match=r"origin.yaw: expected a finite number, got nan"):
        LocalOrigin(yaw=float("nan"))
    with pytest.raises(ConfigError, match=r"px4.origin: expected a LocalOrigin or \[x, y, z\]"):
        LocalOrigin.coerce("here", "px4.origin")
    with pytest.raises(ConfigError, match=r"vector: expected vectors of shape"):
        enu_to_ned_vector(np.zeros((4, 2)))


# ----------------------------------------------------------------------------------------------
# setpoints
# ----------------------------------------------------------------------------------------------
def test_setpoints_at_plan_samples_are_the_plan_in_ned(desired: SimpleNamespace) -> None:
    sps = px4_setpoints(desired, rate_hz=20.0)  # the plan's own grid
    assert [sp.agent for sp in sps] == ["q1", "q2", "q3"]
    for i, sp in enumerate(sps):
        np.testing.assert_allclose(sp.t, desired.t, atol=1e-12)
        p = desired.motion.positions[:, i]
        np.testing.assert_allclose(sp.position, np.column_stack([p[:, 1], p[:, 0], -p[:, 2]]),
                                   atol=1e-9)
        v = desired.motion.velocities[:, i]
        np.testing.assert_allclose(sp.velocity, np.column_stack([v[:, 1], v[:, 0], -v[:, 2]]),
                                   atol=1e-9)
        # the feed-forward that cancels PX4's D term: (1 + MPC_XY_VEL_D_ACC) horizontally,
        # (1 + MPC_Z_VEL_D_ACC) = 1 vertically with PX4's default gains
        a = desired.motion.accelerations[:, i]
        np.testing.assert_allclose(sp.acceleration,
                                   np.column_stack([1.2 * a[:, 1], 1.2 * a[:, 0], -a[:, 2]]),
                                   atol=1e-9)
        np.testing.assert_array_equal(sp.timestamp, np.rint(desired.t * 1e6).astype(np.int64))
        assert np.all(np.isnan(sp.jerk))
        # every drone faces the dog's heading: yaw_ned = pi/2 - theta0, yawspeed = -theta0'
        np.testing.assert_allclose(np.cos(sp.yaw - (0.5 * math.pi - desired.dog.heading)), 1.0,
                                   atol=1e-12)
        np.testing.assert_allclose(sp.yawspeed, -OMEGA, atol=1e-12)
        assert np.all((sp.yaw >= -math.pi) & (sp.yaw < math.pi))


def test_resampled_setpoints_match_the_exact_motion(desired: SimpleNamespace) -> None:
    sps = px4_setpoints(desired, rate_hz=50.0, include_jerk=True)
    t = sps[0].t
    assert t.size == 1751 and t[-1] == pytest.approx(35.0)
    np.testing.assert_allclose(np.diff(t), 0.02, atol=1e-9)
    exact = make_desired(t)
    # jerk of the exact motion by differentiating its accelerations on a very fine grid
    fine = make_desired(np.linspace(0.0, 35.0, 70001))
    jerk_fine = np.gradient(fine.motion.accelerations, fine.t, axis=0)
    for i, sp in enumerate(sps):
        p_ned = enu_to_ned_vector(exact.motion.positions[:, i])
        v_ned = enu_to_ned_vector(exact.motion.velocities[:, i])
        a_ned = enu_to_ned_vector(exact.motion.accelerations[:, i]) * [1.2, 1.2, 1.0]
        assert np.max(np.abs(sp.position - p_ned)) < 1e-6
        assert np.max(np.abs(sp.velocity - v_ned)) < 1e-5
        assert np.max(np.abs(sp.acceleration - a_ned)) < 1e-3
        j_ref = enu_to_ned_vector(np.stack([np.interp(t, fine.t, jerk_fine[:, i, k])
                                            for k in range(3)], -1))
        # the quintic phases start and end with a step in jerk (beta''' = 60 at tau = 0), which
        # finite differences smear over one sample either side: compare away from the steps
        steps = np.array([5.0, 15.0, 25.0, 35.0])
        smooth = np.min(np.abs(t[:, None] - steps), axis=1) > 0.06
        assert np.max(np.abs(sp.jerk - j_ref)[smooth]) < 1e-4


def test_yaw_modes(desired: SimpleNamespace) -> None:
    zero = px4_setpoints(desired, yaw="zero", rate_hz=20.0)[0]
    np.testing.assert_allclose(zero.yaw, 0.5 * math.pi)  # facing east
    none = px4_setpoints(desired, yaw="none", rate_hz=20.0)[0]
    assert np.all(np.isnan(none.yaw)) and np.all(np.isnan(none.yawspeed))
    per_drone = np.tile(np.array([0.0, 0.5 * math.pi, math.pi]), (desired.t.size, 1))
    sps = px4_setpoints(desired, yaw=per_drone, rate_hz=20.0)
    np.testing.assert_allclose([sp.yaw[0] for sp in sps], [0.5 * math.pi, 0.0, -0.5 * math.pi],
                               atol=1e-9)
    with pytest.raises(ConfigError, match=r"px4.yaw: unknown yaw mode 'north'"):
        px4_setpoints(desired, yaw="north")
    with pytest.raises(ConfigError, match=r"px4.yaw: expected yaws of shape \(701,\)"):
        px4_setpoints(desired, yaw=np.zeros(5))


def test_per_drone_origins(desired: SimpleNamespace) -> None:
    origins = [(1.0, 0.0, 0.0), (0.0, 2.0, 0.0), LocalOrigin(position=(0.0, 0.0, 0.5))]
    sps = px4_setpoints(desired, rate_hz=20.0, origin=origins)
    base = px4_setpoints(desired, rate_hz=20.0)
    shifts = ([0.0, -1.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, 0.5])  # NED
    for sp, b, shift in zip(sps, base, shifts, strict=True):
        np.testing.assert_allclose(sp.position - b.position,
                                   np.broadcast_to(shift, b.position.shape), atol=1e-9)
    with pytest.raises(ConfigError, match=r"px4.origin: expected one origin for all drones or 3"):
        px4_setpoints(desired, origin=[(0.0, 0.0, 0.0)] * 2)


def test_topic_names() -> None:
    assert topic_names(3) == ["/px4_1/fmu/in/trajectory_setpoint",
                              "/px4_2/fmu/in/trajectory_setpoint",
                              "/px4_3/fmu/in/trajectory_setpoint"]
    assert topic_names(1) == ["/fmu/in/trajectory_setpoint"]
    assert topic_names(2, ["", "/uav2/"]) == ["/fmu/in/trajectory_setpoint",
                                             "/uav2/fmu/in/trajectory_setpoint"]
    with pytest.raises(ConfigError, match=r"px4.namespaces: expected 3 namespaces"):
        topic_names(3, ["a", "b"])
    with pytest.raises(ConfigError, match=r"px4.namespaces: namespaces must differ"):
        topic_names(2, ["a", "/a"])
    with pytest.raises(ConfigError, match=r"px4.namespaces\[1\]: expected a namespace without"):
        topic_names(2, ["a", "b c"])


# ----------------------------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def exported(desired: SimpleNamespace, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("px4")
    paths = export_px4(desired, out, rate_hz=50.0, start_time_ns=1_000_000_000,
                       team=Team())
    return out, paths, px4_setpoints(desired, rate_hz=50.0)


def test_csv_has_the_message_fields_and_the_values(exported) -> None:
    out, paths, sps = exported
    assert [p.name for p in paths] == ["q1_trajectory_setpoint.csv",
                                       "q2_trajectory_setpoint.csv",
                                       "q3_trajectory_setpoint.csv", BAG_DIR, "px4_export.json"]
    header = (out / "q1_trajectory_setpoint.csv").read_text().splitlines()[0]
    assert header == ("timestamp,position[0],position[1],position[2],velocity[0],velocity[1],"
                      "velocity[2],acceleration[0],acceleration[1],acceleration[2],jerk[0],"
                      "jerk[1],jerk[2],yaw,yawspeed")
    assert tuple(header.split(",")) == CSV_COLUMNS
    for sp, path in zip(sps, paths[:3], strict=True):
        data = read_px4_csv(path)
        np.testing.assert_array_equal(data["timestamp"], sp.timestamp)
        # the CSV holds the float32 values the message carries
        for name in ("position", "velocity", "acceleration"):
            np.testing.assert_array_equal(data[name].astype(np.float32),
                                          getattr(sp, name).astype(np.float32))
            np.testing.assert_allclose(data[name], getattr(sp, name), rtol=1e-6, atol=1e-6)
        assert np.all(np.isnan(data["jerk"]))
        np.testing.assert_array_equal(data["yaw"].astype(np.float32), sp.yaw.astype(np.float32))


def test_bag_reads_back_with_rosbags(exported) -> None:
    out, _, sps = exported
    store = px4_typestore()
    with Reader(out / BAG_DIR) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert set(topics) == {f"/px4_{i}/fmu/in/{name}" for i in (1, 2, 3)
                               for name in ("trajectory_setpoint", "offboard_control_mode")}
        for sp in sps:
            conn = topics[sp.topic]
            assert conn.msgtype == TRAJECTORY_SETPOINT_TYPE
            assert conn.msgcount == sp.t.size
            stamps, rows = [], []
            for _, log_ns, raw in reader.messages(connections=[conn]):
                msg = store.deserialize_cdr(raw, TRAJECTORY_SETPOINT_TYPE)
                stamps.append((log_ns, msg.timestamp))
                rows.append(np.concatenate([msg.position, msg.velocity, msg.acceleration,
                                            [msg.yaw, msg.yawspeed]]))
            stamps, rows = np.array(stamps), np.array(rows)
            np.testing.assert_array_equal(stamps[:, 1], sp.timestamp)
            np.testing.assert_array_equal(stamps[:, 0], 1_000_000_000 + sp.timestamp * 1000)
            ref = np.column_stack([sp.position, sp.velocity, sp.acceleration, sp.yaw,
                                   sp.yawspeed]).astype(np.float32)
            np.testing.assert_array_equal(rows.astype(np.float32), ref)
            mode_conn = topics[sp.topic.replace("trajectory_setpoint", "offboard_control_mode")]
            assert mode_conn.msgtype == OFFBOARD_CONTROL_MODE_TYPE
            assert mode_conn.msgcount == sp.t.size
            _, _, raw = next(reader.messages(connections=[mode_conn]))
            mode = store.deserialize_cdr(raw, OFFBOARD_CONTROL_MODE_TYPE)
            assert (mode.position, mode.velocity, mode.acceleration, mode.attitude,
                    mode.body_rate) == (True, True, True, False, False)


def test_manifest(exported) -> None:
    out, _, sps = exported
    doc = json.loads((out / "px4_export.json").read_text())
    assert doc["rate_hz"] == 50.0 and doc["n_setpoints"] == sps[0].t.size
    assert [d["topic"] for d in doc["drones"]] == [sp.topic for sp in sps]
    assert "MESSAGE_VERSION = 0" in doc["message_definitions"][TRAJECTORY_SETPOINT_TYPE]
    # the circling dog needs about 0.2 m/s plus the deformation: well inside v_max = 1 m/s
    assert doc["limits"]["within_limits"] is True
    assert 0.2 < doc["limits"]["max_horizontal_speed_mps"] < 1.0
    assert max(doc["kinematic_residual_m"]) < 1e-6


def test_mcap_bag_and_older_release(desired: SimpleNamespace, tmp_path) -> None:
    sps = px4_setpoints(desired, rate_hz=5.0)
    path = write_px4_bag(sps, tmp_path / "bag", storage="mcap", offboard_mode=False,
                         px4_release="1.15")
    store = px4_typestore("1.15")
    with Reader(path) as reader:
        assert [c.topic for c in reader.connections] == [sp.topic for sp in sps]
        first = list(reader.messages())[:3]
        # receive-time order with the drones interleaved, as a live recording
        assert [c.topic for c, _, _ in first] == [sp.topic for sp in sps]
        assert {ts for _, ts, _ in first} == {0}
        _, _, raw = first[0]
        msg = store.deserialize_cdr(raw, TRAJECTORY_SETPOINT_TYPE)
        np.testing.assert_array_equal(msg.position, sps[0].position[0].astype(np.float32))
    assert "MESSAGE_VERSION" not in trajectory_setpoint_msg("1.15")
    # same bytes on the wire whichever release's definition is registered
    new = px4_typestore("1.16")
    assert new.serialize_cdr(new.deserialize_cdr(raw, TRAJECTORY_SETPOINT_TYPE),
                             TRAJECTORY_SETPOINT_TYPE) == bytes(raw)
    # writing again replaces the earlier bag
    write_px4_bag(sps[:1], path)
    with Reader(path) as reader:
        assert len(reader.connections) == 2


# ----------------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------------
def test_bad_options(desired: SimpleNamespace, tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"px4.rate_hz: must be > 0, got 0.0"):
        px4_setpoints(desired, rate_hz=0.0)
    with pytest.raises(ConfigError, match=r"px4.timestamp_offset_us: expected an integer >= 0"):
        px4_setpoints(desired, timestamp_offset_us=-1)
    with pytest.raises(ConfigError, match=r"px4.include_jerk: expected true or false"):
        px4_setpoints(desired, include_jerk="yes")
    with pytest.raises(ConfigError, match=r"px4.storage: unknown bag storage 'zip'"):
        export_px4(desired, tmp_path, storage="zip")
    with pytest.raises(ConfigError, match=r"px4.px4_release: unknown PX4 release '1.9'"):
        export_px4(desired, tmp_path, px4_release="1.9")
    with pytest.raises(ConfigError, match=r"px4.bag: expected true or false"):
        export_px4(desired, tmp_path, bag="no")
    with pytest.raises(ConfigError, match=r"team: expected a Team"):
        export_px4(desired, tmp_path, team="default")
    (tmp_path / "notabag").mkdir()
    with pytest.raises(InputError, match=r"notabag: exists and is not a rosbag2 directory"):
        write_px4_bag(px4_setpoints(desired, rate_hz=1.0), tmp_path / "notabag")
    (tmp_path / "bad.csv").write_text("t,x\n0,1\n")
    with pytest.raises(InputError, match=r"bad.csv: header: not a TrajectorySetpoint CSV"):
        read_px4_csv(tmp_path / "bad.csv")


def test_bad_trajectory(desired: SimpleNamespace) -> None:
    with pytest.raises(InputError, match=r"desired: .*SimpleNamespace has no 'motion'"):
        px4_setpoints(SimpleNamespace(t=desired.t, dog=desired.dog))
    t = desired.t.copy()
    t[5] = t[4]
    bad = SimpleNamespace(t=t, dog=desired.dog, motion=desired.motion)
    with pytest.raises(InputError, match=r"desired.t: times must be strictly increasing; t\[5\]"):
        px4_setpoints(bad)
    p = desired.motion.positions.copy()
    p[7, 1, 2] = np.nan
    motion = SimpleNamespace(positions=p, velocities=desired.motion.velocities,
                             accelerations=desired.motion.accelerations)
    with pytest.raises(InputError, match=r"desired.motion.positions: contains a non-finite "
                                         r"value at sample 7"):
        px4_setpoints(SimpleNamespace(t=desired.t, dog=desired.dog, motion=motion))
    motion = SimpleNamespace(positions=desired.motion.positions,
                             velocities=desired.motion.velocities[:, :2],
                             accelerations=desired.motion.accelerations)
    with pytest.raises(InputError, match=r"desired.motion.velocities: expected shape "
                                         r"\(701, 3, 3\), got \(701, 2, 3\)"):
        px4_setpoints(SimpleNamespace(t=desired.t, dog=desired.dog, motion=motion))
    with pytest.raises(InputError, match=r"desired.t: need at least 2 samples, got 1"):
        px4_setpoints(SimpleNamespace(t=desired.t[:1], dog=desired.dog, motion=desired.motion))


def test_hermite_resample_matches_scipy_bpoly() -> None:
    from scipy.interpolate import BPoly

    from planner.io.export._input import hermite_resample

    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.02, 0.2, 40))
    x, dx, ddx = rng.normal(size=(3, 40, 2, 3))
    t_new = np.concatenate([[t[0]], np.sort(rng.uniform(t[0], t[-1], 300)), t, [t[-1]]])
    got = hermite_resample(t, t_new, x, dx, ddx)
    ref = BPoly.from_derivatives(t, np.stack([a.reshape(40, -1) for a in (x, dx, ddx)], 1))
    for nu, tol in enumerate((1e-12, 1e-9, 1e-7)):
        np.testing.assert_allclose(got[nu].reshape(t_new.size, -1), ref(t_new, nu), atol=tol)
    # at the samples it is the samples
    at = hermite_resample(t, t, x, dx, ddx)
    for a, b in zip(at, (x, dx, ddx), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_lead_in_and_hold(desired: SimpleNamespace, tmp_path) -> None:
    base = px4_setpoints(desired, rate_hz=20.0)[1]
    sp = px4_setpoints(desired, rate_hz=20.0, lead_in_s=2.0, hold_after_s=1.0,
                       include_jerk=True)[1]
    assert sp.t.size == base.t.size + 40 + 20
    np.testing.assert_allclose(sp.t[:41], np.linspace(-2.0, 0.0, 41), atol=1e-9)
    np.testing.assert_allclose(sp.t[-21:], np.linspace(35.0, 36.0, 21), atol=1e-9)
    np.testing.assert_array_equal(sp.timestamp, np.rint((sp.t + 2.0) * 1e6).astype(np.int64))
    # holding: the first and last positions and yaws, nothing moving
    np.testing.assert_array_equal(sp.position[:40], np.repeat(base.position[:1], 40, 0))
    np.testing.assert_array_equal(sp.position[-20:], np.repeat(base.position[-1:], 20, 0))
    for name in ("velocity", "acceleration", "jerk"):
        assert np.all(getattr(sp, name)[:40] == 0.0) and np.all(getattr(sp, name)[-20:] == 0.0)
    assert np.all(sp.yaw[:40] == base.yaw[0]) and np.all(sp.yawspeed[:40] == 0.0)
    np.testing.assert_array_equal(sp.position[40:-20], base.position)
    paths = export_px4(desired, tmp_path, rate_hz=20.0, lead_in_s=2.0, bag=False)
    doc = json.loads(paths[-1].read_text())
    assert doc["plan_start_timestamp_us"] == 2_000_000 and doc["lead_in_s"] == 2.0
    with pytest.raises(ConfigError, match=r"px4.lead_in_s: must be >= 0 s, got -1.0"):
        px4_setpoints(desired, lead_in_s=-1.0)


# ----------------------------------------------------------------------------------------------
# bags both ROS 2 releases play; an even stream to the end; limits of what is written
# ----------------------------------------------------------------------------------------------
def test_bags_for_humble_and_jazzy(desired: SimpleNamespace, tmp_path) -> None:
    import yaml
    from mcap.reader import make_reader

    sps = px4_setpoints(desired, rate_hz=5.0)
    store = px4_typestore()
    for distro, version, suffix in (("humble", 8, ".db3"), ("jazzy", 9, ".mcap")):
        path = write_px4_bag(sps, tmp_path / distro, ros_distro=distro)
        meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["version"] == version
        (rel,) = meta["relative_file_paths"]
        assert rel.endswith(suffix)
        qos = [t["topic_metadata"]["offered_qos_profiles"]
               for t in meta["topics_with_message_count"]]
        # Humble's reader converts this field to a std::string: a list makes it fail
        assert all(isinstance(q, str) for q in qos) == (distro == "humble")
        with Reader(path) as reader:
            conn = next(c for c in reader.connections if c.topic == sps[1].topic)
            rows = [store.deserialize_cdr(raw, TRAJECTORY_SETPOINT_TYPE).position
                    for _, _, raw in reader.messages(connections=[conn])]
        np.testing.assert_array_equal(np.array(rows), sps[1].position.astype(np.float32))
    # Jazzy's MCAP storage is plain MCAP: the mcap package reads it too
    with open(tmp_path / "jazzy" / "jazzy.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = {summary.channels[k].topic: n
              for k, n in summary.statistics.channel_message_counts.items()}
    assert counts[sps[0].topic] == sps[0].t.size
    with pytest.raises(ConfigError, match=r"px4.ros_distro: unknown ROS 2 release 'iron'"):
        write_px4_bag(sps, tmp_path / "iron", ros_distro="iron")


def test_the_last_setpoint_comes_one_period_after_the_one_before(tmp_path) -> None:
    # 35.013 s is off the 50 Hz grid: the stream still ends on it, holding the plan's end
    desired = make_desired(np.linspace(0.0, 35.013, 701))
    (sp, *_) = px4_setpoints(desired, rate_hz=50.0)
    np.testing.assert_allclose(np.diff(sp.t), 0.02, atol=1e-9)
    np.testing.assert_array_equal(np.diff(sp.timestamp), 20_000)
    assert sp.t[-1] == pytest.approx(35.02) and sp.t[-2] < 35.013
    np.testing.assert_allclose(sp.position[-1],
                               enu_to_ned_position(desired.motion.positions[-1, 0]), atol=1e-12)


def test_limits_are_those_of_the_setpoints_as_written(tmp_path) -> None:
    """A full-speed start and stop: the setpoints' accelerations, not the plan's samples."""
    from environments.routes import StraightRoute
    from planner.model.formation import team_motion
    from planner.model.schedule import paper_mixed_schedule

    team = Team()
    route = StraightRoute(speed=team.v_max, length=8.0, ramp_s=0.0)  # full-speed start, stop
    t = np.linspace(0.0, route.duration, 161)
    dog = route.sample(t)
    desired = SimpleNamespace(t=t, dog=dog, motion=team_motion(
        team, paper_mixed_schedule(team).sample(t), dog))
    export_px4(desired, tmp_path, team=team, bag=False)
    limits = json.loads((tmp_path / "px4_export.json").read_text())["limits"]
    written = [read_px4_csv(tmp_path / f"q{i}_trajectory_setpoint.csv") for i in (1, 2, 3)]
    # the written feed-forward is 1.2 x the motion's acceleration (PX4's D term cancelled);
    # the limits are the motion's
    manifest = json.loads((tmp_path / "px4_export.json").read_text())
    assert manifest["acceleration_feedforward"]["scale_horizontal"] == pytest.approx(1.2)
    accel = max(float(np.max(np.linalg.norm(w["acceleration"][:, :2], axis=1)))
                for w in written) / 1.2
    speed = max(float(np.max(np.linalg.norm(w["velocity"][:, :2], axis=1))) for w in written)
    assert limits["max_horizontal_accel_mps2"] == pytest.approx(accel, rel=1e-6)
    assert limits["max_horizontal_speed_mps"] == pytest.approx(speed, rel=1e-6)
    assert accel > team.a_max and limits["within_limits"] is False


def test_the_feed_forward_follows_the_vehicles_gains_or_is_left_plain(
        desired: SimpleNamespace, tmp_path) -> None:
    """``acceleration`` carries (1 + kd) times the plan's acceleration for the gains given,
    and the plan's own without the compensation; the manifest says which was written."""
    from planner.simulate.px4 import PX4Gains

    gains = PX4Gains(mpc_xy_vel_d_acc=0.5, mpc_z_vel_d_acc=0.25)
    tuned = px4_setpoints(desired, rate_hz=20.0, gains=gains)
    plain = px4_setpoints(desired, rate_hz=20.0, d_compensation=False)
    for i, (sp_t, sp_p) in enumerate(zip(tuned, plain, strict=True)):
        a_ned = enu_to_ned_vector(desired.motion.accelerations[:, i])
        np.testing.assert_allclose(sp_p.acceleration, a_ned, atol=1e-9)
        np.testing.assert_allclose(sp_t.acceleration, a_ned * [1.5, 1.5, 1.25], atol=1e-9)
        np.testing.assert_array_equal(sp_t.position, sp_p.position)
    export_px4(desired, tmp_path, bag=False, d_compensation=False)
    ff = json.loads((tmp_path / "px4_export.json").read_text())["acceleration_feedforward"]
    assert ff["d_compensation"] is False and ff["scale_horizontal"] == 1.0
    with pytest.raises(ConfigError, match=r"px4.d_compensation: expected true or false"):
        px4_setpoints(desired, d_compensation="yes")


class _SetpointReplay:
    """A PX4 cascade that adds no feed-forward of its own, fed the exported setpoints (ENU)
    instead of the reference: what a vehicle receives from the bag. Steps at the setpoints'
    own times (the simulation step equals their period)."""

    name, horizon_s = "replay", 0.0

    def __init__(self, team: Team, t: np.ndarray, p: np.ndarray, v: np.ndarray,
                 a: np.ndarray) -> None:
        from planner.simulate.px4 import PX4Cascade

        self.cascade = PX4Cascade.for_team(team, d_compensation=False)
        self.t, self.p, self.v, self.a = t, p, v, a

    def reset(self) -> None:
        self.cascade.reset()

    def command(self, t: float, state, reference):
        from planner.simulate.drones import ReferenceWindow

        k = int(np.argmin(np.abs(self.t - t)))
        assert abs(self.t[k] - t) < 1e-9  # a setpoint at every step
        sent = ReferenceWindow(np.array([t]), self.p[k][None], self.v[k][None], self.a[k][None])
        return self.cascade.command(t, state, sent)


@pytest.mark.parametrize("planner", ["quintic", "nlp"])
def test_the_exported_setpoints_fly_as_the_verified_flight(planner: str) -> None:
    """What is verified is what is exported: a plan's PX4 setpoints, read back into ENU and
    given as they are to a cascade that adds no feed-forward of its own, fly the tracked flight
    the pipeline verifies (the cascade fed ``acceleration_setpoint`` of the plan) to round-off.
    Given the plan's plain accelerations instead, the flight lags it by millimetres."""
    from environments.generators import narrow_gap
    from planner import pipeline
    from planner.io.export.frames import ned_to_enu_vector
    from planner.simulate.closed_loop import track
    from planner.simulate.px4 import PX4Cascade

    sc = narrow_gap(width=1.8, offset=0.0, gap_length=0.5, route_length=7.5)
    team = sc.team
    desired = pipeline.desired_trajectory(sc, pipeline.plan(sc, planner))
    h = float(desired.t[1] - desired.t[0])
    # the verified flight, simulated at the setpoints' period
    verified = track(desired, team, "px4", dt=h).positions
    sps = px4_setpoints(desired, rate_hz=1.0 / h)
    assert sps[0].t.size == desired.t.size
    p, v, a = (np.stack([ned_to_enu_vector(getattr(sp, f)) for sp in sps], 1)
               for f in ("position", "velocity", "acceleration"))
    replayed = track(desired, team, _SetpointReplay(team, sps[0].t, p, v, a),
                     dt=h).positions
    np.testing.assert_allclose(replayed, verified, atol=1e-9, rtol=0.0)
    plain = track(desired, team, PX4Cascade.for_team(team, d_compensation=False),
                  dt=h).positions
    assert np.max(np.abs(plain - verified)) > 1e-3
