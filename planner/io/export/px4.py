"""PX4 offboard export: ``px4_msgs/msg/TrajectorySetpoint`` setpoints per drone, CSV and ROS 2 bag.

Every drone gets the fields of PX4's ``TrajectorySetpoint`` message in PX4's local NED frame
(see :mod:`planner.io.export.frames` for the conversion from the planner's ENU world frame):
``timestamp`` (microseconds), ``position[3]`` (m), ``velocity[3]`` (m/s), ``acceleration[3]``
(m/s^2), ``jerk[3]`` (m/s^3, NaN unless asked for: PX4 logs it only, and NaN means "not set"),
``yaw`` (rad, in ``[-pi, pi)``) and ``yawspeed`` (rad/s). Setpoints are resampled from the plan at
``rate_hz`` by quintic Hermite interpolation (position, velocity, acceleration), so they agree
with the plan exactly at its own samples and are C2 in between.

Acceleration feed-forward. ``acceleration`` is the plan's acceleration times ``1 +
MPC_XY_VEL_D_ACC`` horizontally and ``1 + MPC_Z_VEL_D_ACC`` vertically
(:func:`planner.simulate.px4.acceleration_setpoint`, PX4's default gains unless ``gains`` are
given): PX4's velocity loop subtracts ``MPC_*_VEL_D_ACC`` times the measured acceleration, and
this feed-forward cancels that on the plan, so the drones fly the plan instead of lagging it by
about 0.117 s^2 times its acceleration. It is the feed-forward the planner's simulated tracker
sends, so the tracked flight the planner verified is the one these setpoints ask for.
``d_compensation=False`` writes the plan's accelerations as they are; use the same gains as
the vehicles' parameters. The manifest's ``limits`` are those of the motion asked for (the
setpoints' velocities and their accelerations without the scale), which PX4's output follows.

Files written into ``out_dir``:

- ``q<i>_trajectory_setpoint.csv``: one row per setpoint, columns in the message's field order
  and named as PX4's ``ulog2csv`` names them (``timestamp, position[0], ..., yawspeed``);
  values are the float32 values the message carries.
- ``rosbag2_trajectory_setpoint/`` (with ``bag=True``): a rosbag2 written by the ``rosbags``
  package, no ROS install needed, for the ROS 2 release ``ros_distro`` names (below). Per drone,
  topic ``/px4_<i>/fmu/in/trajectory_setpoint`` and, with ``offboard_mode=True``,
  ``/px4_<i>/fmu/in/offboard_control_mode`` (position, velocity and acceleration control) at the
  same instants, because PX4 leaves offboard mode when that heartbeat stops.
  Bag receive times are ``start_time_ns`` plus the plan time.
- ``px4_export.json``: what was written: frame, origin(s), rate, topics, message definitions.

Namespaces. Drone ``q<i>`` is PX4 instance ``i`` with ROS 2 namespace ``px4_<i>``: PX4's
multi-vehicle simulation gives instance ``k > 0`` the namespace ``px4_k`` (start instances from
1, as ``sitl_multiple_run.sh`` does) and on real vehicles ``PX4_UXRCE_DDS_NS`` (or the
``uxrce_dds_client -n`` option) sets it. A one-drone trajectory uses the un-namespaced
``/fmu/in/trajectory_setpoint`` of a single vehicle. Pass ``namespaces`` to choose others.

Message definitions follow PX4 1.16 and later (``TrajectorySetpoint`` is versioned,
``MESSAGE_VERSION = 0``); ``px4_release="1.15"`` or ``"1.14"`` registers the earlier text without
the constant. The serialised bytes are identical; only the recorded definition and type hash
differ.

ROS 2 releases. ``ros_distro="humble"`` (the default) writes metadata version 8, whose
``offered_qos_profiles`` is a YAML string as Humble's rosbag2 reads it (Humble fails with "bad
conversion" on version 9's list) and which Jazzy reads as well, with sqlite3 storage;
``ros_distro="jazzy"`` writes version 9 with MCAP storage, Jazzy's default. ``storage`` overrides
the storage either way (Humble reads MCAP with its ``rosbag2_storage_mcap`` plugin).

Replay. The bag replays with ``ros2 bag play`` once the vehicles are armed, airborne at the
first setpoint and switched to offboard. The message
``timestamp`` fields hold plan time plus ``timestamp_offset_us``; a replay node that republishes
the CSV rows should stamp them with its own clock, as PX4's offboard examples do.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from planner.errors import ConfigError, InputError
from planner.io.export._input import (
    as_export_trajectory,
    hermite_resample,
    limit_summary,
    yaw_profile,
)
from planner.io.export.frames import (
    LocalOrigin,
    enu_to_ned_position,
    enu_to_ned_vector,
    enu_to_ned_yaw,
    enu_to_ned_yawspeed,
    world_to_origin,
)
from planner.simulate.px4 import PX4Gains, acceleration_scale, feedforward_record
from planner.validation import number

__all__ = [
    "TRAJECTORY_SETPOINT_TYPE",
    "OFFBOARD_CONTROL_MODE_TYPE",
    "CSV_COLUMNS",
    "Px4Setpoints",
    "trajectory_setpoint_msg",
    "offboard_control_mode_msg",
    "px4_typestore",
    "topic_names",
    "px4_setpoints",
    "write_px4_csv",
    "read_px4_csv",
    "write_px4_bag",
    "export_px4",
]

_LOG = logging.getLogger(__name__)
#: Above this kinematic residual (m) the samples hold a step the setpoints will pass on to PX4.
RESIDUAL_WARNING_M = 1e-3

TRAJECTORY_SETPOINT_TYPE = "px4_msgs/msg/TrajectorySetpoint"
OFFBOARD_CONTROL_MODE_TYPE = "px4_msgs/msg/OffboardControlMode"

#: CSV header: the message's fields in order, arrays flattened as PX4's ulog2csv names them.
CSV_COLUMNS: tuple[str, ...] = (
    ("timestamp",)
    + tuple(f"{name}[{k}]" for name in ("position", "velocity", "acceleration", "jerk")
            for k in range(3))
    + ("yaw", "yawspeed")
)

_RELEASES = ("1.14", "1.15", "1.16")
_STORAGES = ("sqlite3", "mcap")
#: rosbag2 metadata version and default storage per ROS 2 release (see the module docstring).
ROS_DISTROS = MappingProxyType({"humble": (8, "sqlite3"), "jazzy": (9, "mcap")})
#: The release whose bags both releases play.
DEFAULT_ROS_DISTRO = "humble"
BAG_DIR = "rosbag2_trajectory_setpoint"
MANIFEST = "px4_export.json"


def trajectory_setpoint_msg(px4_release: str = "1.16") -> str:
    """The ``.msg`` text of ``px4_msgs/msg/TrajectorySetpoint`` for a PX4 release.

    From 1.16 the message is versioned (``uint32 MESSAGE_VERSION = 0``); the fields are the
    same in 1.14, 1.15 and 1.16.
    """
    _check_release(px4_release)
    version = "uint32 MESSAGE_VERSION = 0\n\n" if px4_release == "1.16" else ""
    return (
        "# Trajectory setpoint in NED frame\n"
        "# Input to PID position controller.\n"
        "# Needs to be kinematically consistent and feasible for smooth flight.\n"
        "# setting a value to NaN means the state should not be controlled\n\n"
        f"{version}"
        "uint64 timestamp # time since system start (microseconds)\n\n"
        "# NED local world frame\n"
        "float32[3] position # in meters\n"
        "float32[3] velocity # in meters/second\n"
        "float32[3] acceleration # in meters/second^2\n"
        "float32[3] jerk # in meters/second^3 (for logging only)\n\n"
        "float32 yaw # euler angle of desired attitude in radians -PI..+PI\n"
        "float32 yawspeed # angular velocity around NED frame z-axis in radians/second\n"
    )


def offboard_control_mode_msg() -> str:
    """The ``.msg`` text of ``px4_msgs/msg/OffboardControlMode`` (PX4 1.14 to 1.16)."""
    return (
        "# Off-board control mode\n\n"
        "uint64 timestamp # time since system start (microseconds)\n\n"
        "bool position\nbool velocity\nbool acceleration\nbool attitude\nbool body_rate\n"
        "bool thrust_and_torque\nbool direct_actuator\n"
    )


def _bag_format(ros_distro: Any, storage: Any) -> tuple[int, str]:
    """The rosbag2 metadata version and storage for a ROS 2 release (storage None: its own)."""
    if ros_distro not in ROS_DISTROS:
        raise ConfigError(f"unknown ROS 2 release {ros_distro!r}; expected one of "
                          f"{', '.join(ROS_DISTROS)}", field="px4.ros_distro")
    version, default = ROS_DISTROS[ros_distro]
    storage = default if storage is None else storage
    if storage not in _STORAGES:
        raise ConfigError(f"unknown bag storage {storage!r}; expected one of "
                          f"{', '.join(_STORAGES)}", field="px4.storage")
    return version, storage


def _check_release(px4_release: str) -> None:
    if px4_release not in _RELEASES:
        raise ConfigError(f"unknown PX4 release {px4_release!r}; expected one of "
                          f"{', '.join(_RELEASES)}", field="px4.px4_release")


def px4_typestore(px4_release: str = "1.16") -> Any:
    """A fresh ``rosbags`` typestore with the two px4_msgs types registered.

    Returns
    -------
    rosbags.typesys.store.Typestore
        ``types[TRAJECTORY_SETPOINT_TYPE]`` and ``types[OFFBOARD_CONTROL_MODE_TYPE]`` are the
        message classes; ``serialize_cdr`` / ``deserialize_cdr`` convert them.
    """
    store = get_typestore(Stores.EMPTY)
    types = {}
    types.update(get_types_from_msg(trajectory_setpoint_msg(px4_release),
                                    TRAJECTORY_SETPOINT_TYPE))
    types.update(get_types_from_msg(offboard_control_mode_msg(), OFFBOARD_CONTROL_MODE_TYPE))
    store.register(types)
    return store


def topic_names(n_agents: int, namespaces: Sequence[str] | None = None,
                suffix: str = "fmu/in/trajectory_setpoint") -> list[str]:
    """Topic of each drone: ``/px4_<i>/<suffix>``, or ``/<suffix>`` for a single drone.

    Parameters
    ----------
    namespaces
        One ROS 2 namespace per drone (``""`` for none) instead of the default.
    """
    if namespaces is None:
        if n_agents == 1:
            return [f"/{suffix}"]
        namespaces = [f"px4_{i + 1}" for i in range(n_agents)]
    if isinstance(namespaces, str) or len(namespaces) != n_agents:
        raise ConfigError(f"expected {n_agents} namespaces (one per drone), got "
                          f"{namespaces!r}", field="px4.namespaces")
    out = []
    for k, ns in enumerate(namespaces):
        if not isinstance(ns, str) or any(c.isspace() for c in ns):
            raise ConfigError(f"expected a namespace without spaces, got {ns!r}",
                              field=f"px4.namespaces[{k}]")
        ns = ns.strip("/")
        out.append(f"/{ns}/{suffix}" if ns else f"/{suffix}")
    if len(set(out)) != len(out):
        raise ConfigError(f"namespaces must differ between drones, got {list(namespaces)!r}",
                          field="px4.namespaces")
    return out


@dataclass(frozen=True)
class Px4Setpoints:
    """One drone's setpoints, exactly what goes into its CSV and its bag topic.

    Attributes
    ----------
    agent
        ``q1``, ``q2``, ...
    topic
        ROS 2 topic of its ``TrajectorySetpoint`` messages.
    t
        Plan time of each setpoint, s, shape ``(M,)``.
    timestamp
        Message ``timestamp``, microseconds (plan time plus the offset), int64, shape ``(M,)``.
    position, velocity, acceleration, jerk
        In PX4's local NED frame, shape ``(M, 3)``; m, m/s, m/s^2, m/s^3 (jerk NaN when not
        exported).
    yaw, yawspeed
        NED yaw in ``[-pi, pi)``, rad, and its rate, rad/s, shape ``(M,)``; NaN when yaw is not
        controlled.
    origin
        The local frame these values are expressed in.
    """

    agent: str
    topic: str
    t: np.ndarray
    timestamp: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    yaw: np.ndarray
    yawspeed: np.ndarray
    origin: LocalOrigin

    def table(self) -> np.ndarray:
        """The CSV rows, shape ``(M, 18)`` in :data:`CSV_COLUMNS` order, float32-rounded."""
        cols = [self.position, self.velocity, self.acceleration, self.jerk,
                self.yaw[:, None], self.yawspeed[:, None]]
        values = np.hstack(cols).astype(np.float32).astype(float)
        return np.hstack([self.timestamp[:, None].astype(float), values])


def _origins(origin: Any, n: int) -> list[LocalOrigin]:
    """One origin for all drones, or one per drone."""
    if origin is None or isinstance(origin, LocalOrigin):
        return [LocalOrigin.coerce(origin, "px4.origin")] * n
    if isinstance(origin, np.ndarray):
        origin = origin.tolist() if origin.ndim == 2 else tuple(origin.tolist())
    if isinstance(origin, Sequence) and not isinstance(origin, str) and len(origin) > 0 \
            and all(isinstance(o, (LocalOrigin, Sequence)) and not isinstance(o, str)
                    for o in origin):
        if len(origin) != n:
            raise ConfigError(f"expected one origin for all drones or {n} origins, got "
                              f"{len(origin)}", field="px4.origin")
        return [LocalOrigin.coerce(o, f"px4.origin[{k}]") for k, o in enumerate(origin)]
    return [LocalOrigin.coerce(origin, "px4.origin")] * n


def _positive(value: Any, field: str) -> float:
    return number(field, value, positive=True)


def _nonneg(value: Any, field: str) -> float:
    return number(field, value, nonnegative=True, unit="s")


def _integer(value: Any, field: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ConfigError(f"expected an integer >= 0, got {value!r}", field=field)
    return int(value)


def px4_setpoints(desired: Any, *, yaw: str | Sequence[float] | np.ndarray = "heading",
                  rate_hz: float = 50.0,
                  origin: LocalOrigin | Sequence[float] | Sequence[Any] | None = None,
                  include_jerk: bool = False, namespaces: Sequence[str] | None = None,
                  timestamp_offset_us: int = 0, lead_in_s: float = 0.0,
                  hold_after_s: float = 0.0, gains: PX4Gains | None = None,
                  d_compensation: bool = True) -> list[Px4Setpoints]:
    """Compute every drone's ``TrajectorySetpoint`` values without writing anything.

    Parameters
    ----------
    desired
        The desired trajectory: ``t`` (T,), ``dog`` (DogState), ``motion`` (AgentMotion in G).
    yaw
        ``"heading"`` (face the dog's heading), ``"zero"`` (face G's +x axis, east),
        ``"none"`` (NaN: PX4 does not control yaw) or ENU yaws, rad, shape ``(T,)`` or
        ``(T, N)`` at the plan's samples.
    rate_hz
        Setpoint rate, Hz (PX4 needs more than 2 Hz in offboard; 50 Hz is typical).
    origin
        PX4's local origin in G: one :class:`~planner.io.export.frames.LocalOrigin` or
        ``(x, y, z)`` for every drone, or a sequence of N of them (each simulated vehicle's
        spawn point). Default: G's origin.
    include_jerk
        Fill ``jerk`` (finite differences of the plan's accelerations) instead of NaN.
    namespaces
        ROS 2 namespaces, one per drone; default ``px4_<i>`` (see the module docstring).
    timestamp_offset_us
        Added to the time since the first setpoint in the ``timestamp`` field, microseconds.
    lead_in_s, hold_after_s
        Seconds of setpoints holding the first (last) position with zero velocity,
        acceleration and yaw rate before (after) the plan, at ``rate_hz``. PX4 only enters
        offboard mode once setpoints have been streaming for a while, and leaves it (failsafe)
        when they stop; holds give a replay that margin. Their plan times ``t`` run before 0
        and after the end. If the plan starts or ends moving, the hold meets it with a step.
    gains, d_compensation
        The vehicles' PX4 gains (:class:`planner.simulate.px4.PX4Gains`, PX4's defaults when
        omitted) and whether ``acceleration`` carries the feed-forward that cancels their D
        term (the module docstring).

    Returns
    -------
    One :class:`Px4Setpoints` per drone, in agent order.
    """
    traj = as_export_trajectory(desired)
    scale = acceleration_scale(gains, d_compensation)
    rate_hz = _positive(rate_hz, "px4.rate_hz")
    offset = _integer(timestamp_offset_us, "px4.timestamp_offset_us")
    if not isinstance(include_jerk, bool):
        raise ConfigError(f"expected true or false, got {include_jerk!r}",
                          field="px4.include_jerk")
    n = traj.n_agents
    origins = _origins(origin, n)
    topics = topic_names(n, namespaces)
    yaw_g, yaw_rate_g, yaw_acc_g = yaw_profile(traj, yaw, field="px4.yaw", allow_none=True)
    jerk_g = traj.jerks() if include_jerk else None

    res = traj.uniform(rate_hz)
    t = res.t
    yaw_r, yaw_rate_r, _ = hermite_resample(traj.t, t, yaw_g, yaw_rate_g, yaw_acc_g)
    if jerk_g is not None:
        # Jerk is not part of the C2 interpolant: interpolate it linearly between samples.
        jerk_r = np.stack([np.stack([np.interp(t, traj.t, jerk_g[:, i, k]) for k in range(3)],
                                    -1) for i in range(n)], 1)
    else:
        jerk_r = np.full(res.positions.shape, np.nan)
    # ENU and NED share the horizontal plane, so the per-axis scale commutes with the frames
    arrays = [res.positions, res.velocities, res.accelerations * scale, jerk_r, yaw_r,
              yaw_rate_r]
    n_lead = int(math.ceil(_nonneg(lead_in_s, "px4.lead_in_s") * rate_hz - 1e-9))
    n_hold = int(math.ceil(_nonneg(hold_after_s, "px4.hold_after_s") * rate_hz - 1e-9))
    step = 1.0 / rate_hz
    if n_lead or n_hold:
        lead_t = t[0] - step * np.arange(n_lead, 0, -1)
        hold_t = t[-1] + step * np.arange(1, n_hold + 1)
        still = [False, True, True, jerk_g is not None, False, True]  # zeroed while holding
        held = []
        for arr, zero in zip(arrays, still, strict=True):
            first = np.zeros_like(arr[0]) if zero else arr[0]
            last = np.zeros_like(arr[-1]) if zero else arr[-1]
            held.append(np.concatenate([np.repeat(first[None], n_lead, 0), arr,
                                        np.repeat(last[None], n_hold, 0)]))
        arrays = held
        t = np.concatenate([lead_t, t, hold_t])
    pos, vel, acc, jerk_all, yaw_all, yaw_rate_all = arrays
    stamps = offset + np.rint((t - t[0]) * 1e6).astype(np.int64)
    out = []
    for i, name in enumerate(traj.agent_names):
        o = origins[i]
        out.append(Px4Setpoints(
            agent=name, topic=topics[i], t=t.copy(), timestamp=stamps.copy(),
            position=enu_to_ned_position(pos[:, i], o),
            velocity=enu_to_ned_vector(world_to_origin(vel[:, i], o, is_position=False)),
            acceleration=enu_to_ned_vector(world_to_origin(acc[:, i], o, is_position=False)),
            jerk=enu_to_ned_vector(world_to_origin(jerk_all[:, i], o, is_position=False)),
            yaw=enu_to_ned_yaw(yaw_all[:, i], o),
            yawspeed=enu_to_ned_yawspeed(yaw_rate_all[:, i]),
            origin=o,
        ))
    return out


def write_px4_csv(setpoints: Px4Setpoints, path: str | Path) -> Path:
    """Write one drone's setpoints as CSV (header :data:`CSV_COLUMNS`); returns the path."""
    path = Path(path)
    fmt = ["%d"] + ["%.9g"] * (len(CSV_COLUMNS) - 1)
    np.savetxt(path, setpoints.table() + 0.0, fmt=fmt, delimiter=",", header=",".join(CSV_COLUMNS),
               comments="")
    return path


def read_px4_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_px4_csv`.

    Returns
    -------
    ``timestamp`` (M,) int64 microseconds; ``position``, ``velocity``, ``acceleration``,
    ``jerk`` (M, 3); ``yaw``, ``yawspeed`` (M,).

    Raises
    ------
    InputError
        If the header is not :data:`CSV_COLUMNS`.
    """
    path = Path(path)
    with path.open() as fh:
        header = fh.readline().strip()
    if tuple(header.split(",")) != CSV_COLUMNS:
        raise InputError(f"not a TrajectorySetpoint CSV: header {header[:60]!r}", file=path,
                         field="header")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    out: dict[str, np.ndarray] = {"timestamp": data[:, 0].astype(np.int64)}
    for k, name in enumerate(("position", "velocity", "acceleration", "jerk")):
        out[name] = data[:, 1 + 3 * k:4 + 3 * k]
    out["yaw"], out["yawspeed"] = data[:, 13], data[:, 14]
    return out


def write_px4_bag(setpoints: Sequence[Px4Setpoints], path: str | Path, *,
                  storage: str | None = None, offboard_mode: bool = True,
                  start_time_ns: int = 0, px4_release: str = "1.16",
                  ros_distro: str = DEFAULT_ROS_DISTRO) -> Path:
    """Write all drones' setpoints into one rosbag2 directory at ``path``.

    An existing rosbag2 directory at ``path`` (one holding ``metadata.yaml``) is replaced;
    any other existing file or folder there is an error.

    Parameters
    ----------
    storage
        ``sqlite3`` (``.db3``, rosbag2's default before Iron) or ``mcap``; None: the release's
        default.
    ros_distro
        ``humble`` (metadata version 8, both releases play it) or ``jazzy`` (version 9).
    offboard_mode
        Also write ``OffboardControlMode`` (position, velocity, acceleration) beside every
        setpoint, on ``<namespace>/fmu/in/offboard_control_mode``.
    start_time_ns
        Bag receive time of plan time 0 (of the first setpoint), ns.
    """
    version, storage = _bag_format(ros_distro, storage)
    start = _integer(start_time_ns, "px4.start_time_ns")
    path = Path(path)
    if path.exists():
        if path.is_dir() and (path / "metadata.yaml").exists():
            shutil.rmtree(path)
        else:
            raise InputError("exists and is not a rosbag2 directory; refusing to overwrite it",
                             file=path)
    store = px4_typestore(px4_release)
    sp_cls = store.types[TRAJECTORY_SETPOINT_TYPE]
    mode_cls = store.types[OFFBOARD_CONTROL_MODE_TYPE]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    records: list[tuple[int, int, Any, bytes]] = []  # (receive time, order, connection, data)
    with Writer(path, version=version, storage_plugin=plugin) as writer:
        for sp in setpoints:
            conn = writer.add_connection(sp.topic, TRAJECTORY_SETPOINT_TYPE, typestore=store)
            mode_conn = None
            if offboard_mode:
                mode_topic = sp.topic.rsplit("/", 1)[0] + "/offboard_control_mode"
                mode_conn = writer.add_connection(mode_topic, OFFBOARD_CONTROL_MODE_TYPE,
                                                  typestore=store)
            t0 = sp.t[0]
            table = sp.table()[:, 1:].astype(np.float32)
            for k in range(sp.t.size):
                row = table[k]
                log_ns = start + int(round((sp.t[k] - t0) * 1e9))
                stamp = int(sp.timestamp[k])
                msg = sp_cls(timestamp=stamp, position=row[0:3].copy(),
                             velocity=row[3:6].copy(), acceleration=row[6:9].copy(),
                             jerk=row[9:12].copy(), yaw=float(row[12]),
                             yawspeed=float(row[13]))
                if mode_conn is not None:
                    # the mode heartbeat goes first, as an offboard node publishes it
                    mode = mode_cls(timestamp=stamp, position=True, velocity=True,
                                    acceleration=True, attitude=False, body_rate=False,
                                    thrust_and_torque=False, direct_actuator=False)
                    records.append((log_ns, len(records), mode_conn,
                                    store.serialize_cdr(mode, OFFBOARD_CONTROL_MODE_TYPE)))
                records.append((log_ns, len(records), conn,
                                store.serialize_cdr(msg, TRAJECTORY_SETPOINT_TYPE)))
        # written in receive-time order, all drones interleaved, as a recording would be
        records.sort(key=lambda r: (r[0], r[1]))
        for log_ns, _, conn, data in records:
            writer.write(conn, log_ns, data)
    return path


def export_px4(desired: Any, out_dir: str | Path, *,
               yaw: str | Sequence[float] | np.ndarray = "heading", rate_hz: float = 50.0,
               bag: bool = True,
               origin: LocalOrigin | Sequence[float] | Sequence[Any] | None = None,
               include_jerk: bool = False, namespaces: Sequence[str] | None = None,
               storage: str | None = None, ros_distro: str = DEFAULT_ROS_DISTRO,
               offboard_mode: bool = True,
               timestamp_offset_us: int = 0, start_time_ns: int = 0,
               px4_release: str = "1.16", lead_in_s: float = 0.0, hold_after_s: float = 0.0,
               team: Any | None = None, gains: PX4Gains | None = None,
               d_compensation: bool = True) -> list[Path]:
    """Write PX4 offboard setpoints for every drone: CSVs, a ROS 2 bag and a manifest.

    See the module docstring for the files, the frame and the topic names, and
    :func:`px4_setpoints` and :func:`write_px4_bag` for the parameters. With a ``team``
    (:class:`planner.model.formation.Team`) the manifest compares the setpoints' largest horizontal
    speed and acceleration with its ``v_max`` and ``a_max`` (PX4's ``MPC_XY_VEL_MAX`` and
    ``MPC_ACC_HOR``, beyond which PX4 clips them).

    Returns
    -------
    Paths written: the CSVs in agent order, then the bag directory (if ``bag``), then
    ``px4_export.json``.

    Raises
    ------
    InputError, ConfigError
        Bad trajectory arrays or options, naming the field.
    """
    if not isinstance(bag, bool):
        raise ConfigError(f"expected true or false, got {bag!r}", field="px4.bag")
    _check_release(px4_release)
    version, storage = _bag_format(ros_distro, storage)
    setpoints = px4_setpoints(desired, yaw=yaw, rate_hz=rate_hz, origin=origin,
                              include_jerk=include_jerk, namespaces=namespaces,
                              timestamp_offset_us=timestamp_offset_us, lead_in_s=lead_in_s,
                              hold_after_s=hold_after_s, gains=gains,
                              d_compensation=d_compensation)
    traj = as_export_trajectory(desired)
    feedforward = feedforward_record(gains, d_compensation)
    # from the setpoints as written (holds and the even last step included), their
    # accelerations without the feed-forward's scale: the motion PX4's output follows
    limits = limit_summary(np.stack([sp.velocity for sp in setpoints]),
                           np.stack([sp.acceleration for sp in setpoints])
                           / np.asarray(feedforward["acceleration_scale"]), team)
    residual = traj.kinematic_residual()
    if residual.max() > RESIDUAL_WARNING_M:
        _LOG.warning("PX4 export: the plan's samples are not one smooth motion (position and "
                     "velocity disagree by up to %.3g m over a sample step, e.g. a velocity "
                     "step); PX4 receives that step as it is", residual.max())
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [write_px4_csv(sp, out_dir / f"{sp.agent}_trajectory_setpoint.csv")
             for sp in setpoints]
    if bag:
        paths.append(write_px4_bag(setpoints, out_dir / BAG_DIR, storage=storage,
                                   ros_distro=ros_distro,
                                   offboard_mode=offboard_mode, start_time_ns=start_time_ns,
                                   px4_release=px4_release))
    manifest = {
        "format": "px4_msgs/msg/TrajectorySetpoint",
        "frame": "PX4 local NED: x_ned = y_enu, y_ned = x_enu, z_ned = -z_enu, "
                 "yaw_ned = wrap(pi/2 - yaw_enu)",
        "px4_release": px4_release,
        "rate_hz": float(rate_hz),
        "n_setpoints": int(setpoints[0].t.size),
        "duration_s": float(setpoints[0].t[-1] - setpoints[0].t[0]),
        "plan_start_timestamp_us": int(setpoints[0].timestamp[np.argmin(np.abs(
            setpoints[0].t - traj.t[0]))]),
        "lead_in_s": float(lead_in_s), "hold_after_s": float(hold_after_s),
        "yaw": yaw if isinstance(yaw, str) else "array",
        "jerk": "finite differences" if include_jerk else "NaN (not set)",
        "timestamp_offset_us": int(timestamp_offset_us),
        "limits": limits,
        "acceleration_feedforward": feedforward,
        "kinematic_residual_m": [float(r) for r in residual],
        "drones": [
            {"agent": sp.agent, "csv": f"{sp.agent}_trajectory_setpoint.csv",
             "topic": sp.topic,
             "offboard_control_mode_topic": (sp.topic.rsplit("/", 1)[0]
                                             + "/offboard_control_mode") if bag and
             offboard_mode else None,
             "origin_enu_m": list(sp.origin.position), "origin_yaw_rad": sp.origin.yaw,
             "first_position_ned_m": [float(v) for v in sp.position[0]]}
            for sp in setpoints
        ],
        "bag": ({"path": BAG_DIR, "storage": storage, "rosbag2_version": version,
                 "ros_distro": ros_distro,
                 "start_time_ns": int(start_time_ns)} if bag else None),
        "message_definitions": {
            TRAJECTORY_SETPOINT_TYPE: trajectory_setpoint_msg(px4_release),
            OFFBOARD_CONTROL_MODE_TYPE: offboard_control_mode_msg(),
        },
    }
    manifest_path = out_dir / MANIFEST
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    paths.append(manifest_path)
    return paths
