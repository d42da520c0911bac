"""The paper's second method (mixed virtual-hardware): setpoints in the dog's local frame L.

In the mixed virtual-hardware experiment the drones are localised relative to the dog, so in the
real flight space the team only deforms and rotates (``s_i(t)`` and the altitude) while the
dog's motion through the world, and the world's obstacles, are simulated. This module turns a
desired trajectory into those lab setpoints and checks them against the lab's flight volume.

Frames. ``s_i = R(theta0)^T (p_i - d)`` (horizontal), with derivatives seen in L (not rotated
world velocities)::

    s_i'  = R^T (v_i - d') - w S s_i
    s_i'' = R^T (a_i - d'') - 2 w S s_i' - w' S s_i + w^2 s_i       (w = theta0', S s = (-s_y, s_x))

and ``z`` is the flight altitude. The lab frame is ENU with L's origin placed at
``lab_origin.position`` and L's ``c1`` axis (the dog's heading) along ``lab_origin.yaw``.

Files written into ``out_dir``:

- ``q<i>.csv`` per drone and ``local_setpoints.csv`` (all drones and the dog, tidy): columns
  ``t,agent,x,y,z,yaw,vx,vy,vz,ax,ay,az`` in the lab frame, the columns of ``trajectory.csv``.
- ``dog_world.csv``: ``t,x,y,yaw,vx,vy,yaw_rate`` of the dog in G, for the simulator that moves
  the virtual world past the team.
- ``lab_check.json``: the lab volume, whether every setpoint (and the motion between them,
  sampled at ``check_rate_hz``) keeps ``margin`` from every wall, and every setpoint that does
  not (agent, t, position, by how much, which walls), with the intervals per drone.
"""

from __future__ import annotations

import inspect
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.io.export._input import (
    ExportTrajectory,
    as_export_trajectory,
    hermite_resample,
    yaw_profile,
)
from planner.io.export.crazyswarm import export_crazyswarm
from planner.io.export.frames import LocalOrigin, wrap_angle
from planner.io.export.px4 import export_px4
from planner.validation import number

__all__ = [
    "LabVolume",
    "LabViolation",
    "LabInterval",
    "LabCheck",
    "LocalSetpoints",
    "LocalExportResult",
    "local_setpoints",
    "check_lab_volume",
    "export_local",
]

CSV_COLUMNS = ("t", "agent", "x", "y", "z", "yaw", "vx", "vy", "vz", "ax", "ay", "az")
COMBINED = "local_setpoints.csv"
DOG_WORLD = "dog_world.csv"
CHECK = "lab_check.json"
_WALLS = ("x_min", "y_min", "z_min", "x_max", "y_max", "z_max")


def _number(value: Any, field: str) -> float:
    return number(field, value)


@dataclass(frozen=True)
class LabVolume:
    """The box the drones may fly in, in the lab frame (ENU, z up).

    The default is the paper's SMART Lab: 5 m x 5 m x 2 m, centred on the lab origin, floor at
    z = 0.
    """

    size: tuple[float, float, float] = (5.0, 5.0, 2.0)
    """Extent along x, y and z, m, each > 0."""
    center: tuple[float, float] = (0.0, 0.0)
    """Horizontal centre of the box in the lab frame, m."""
    floor: float = 0.0
    """Height of the box's floor, m."""
    margin: float = 0.25
    """Distance a drone's centre must keep from every wall, the floor and the ceiling, m, >= 0
    (default: the default team's ``r_drone``)."""

    def __post_init__(self) -> None:
        size = self.size
        if isinstance(size, str) or not isinstance(size, Sequence) or len(size) != 3:
            raise ConfigError(f"expected [sx, sy, sz] in m, got {size!r}", field="lab.size")
        size = tuple(number(f"lab.size[{k}]", v, positive=True, unit="m")
                     for k, v in enumerate(size))
        center = self.center
        if isinstance(center, str) or not isinstance(center, Sequence) or len(center) != 2:
            raise ConfigError(f"expected [x, y] in m, got {center!r}", field="lab.center")
        center = tuple(_number(v, f"lab.center[{k}]") for k, v in enumerate(center))
        floor = _number(self.floor, "lab.floor")
        margin = number("lab.margin", self.margin, nonnegative=True, unit="m")
        if 2.0 * margin >= min(size):
            raise ConfigError(f"a margin of {margin} m leaves no room in a box of {size} m",
                              field="lab.margin")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "floor", floor)
        object.__setattr__(self, "margin", margin)

    @property
    def lower(self) -> np.ndarray:
        """Lowest corner ``(x, y, z)``, m, shape ``(3,)``."""
        return np.array([self.center[0] - 0.5 * self.size[0], self.center[1] - 0.5 * self.size[1],
                         self.floor])

    @property
    def upper(self) -> np.ndarray:
        """Highest corner ``(x, y, z)``, m, shape ``(3,)``."""
        return self.lower + np.asarray(self.size)

    def excess(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How far points are beyond the allowed box (the volume shrunk by ``margin``).

        Parameters
        ----------
        positions
            Shape ``(..., 3)``, m.

        Returns
        -------
        excess
            Largest amount by which a point crosses any allowed bound, m, shape ``(...)``;
            ``<= 0`` inside (then minus the distance to the nearest allowed bound).
        per_wall
            The signed amount per bound in the order ``x_min, y_min, z_min, x_max, y_max,
            z_max``, shape ``(..., 6)``.
        """
        p = np.asarray(positions, float)
        lo, hi = self.lower + self.margin, self.upper - self.margin
        per_wall = np.concatenate([lo - p, p - hi], axis=-1)
        return per_wall.max(axis=-1), per_wall

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"size_m": list(self.size), "center_m": list(self.center), "floor_m": self.floor,
                "margin_m": self.margin, "lower_m": self.lower.tolist(),
                "upper_m": self.upper.tolist()}


@dataclass(frozen=True)
class LabViolation:
    """One setpoint that leaves the allowed lab volume.

    Attributes
    ----------
    agent
        ``q1``, ``q2``, ...
    t
        Plan time, s.
    position
        Lab position ``(x, y, z)``, m.
    excess_m
        By how much it crosses the allowed volume (walls moved in by ``margin``), m, > 0.
    walls
        Which bounds it crosses (``x_min``, ..., ``z_max``).
    """

    agent: str
    t: float
    position: tuple[float, float, float]
    excess_m: float
    walls: tuple[str, ...]


@dataclass(frozen=True)
class LabInterval:
    """A stretch of time during which one drone's setpoints stay outside.

    Attributes
    ----------
    agent
        ``q1``, ...
    t_start, t_end
        First and last setpoint outside, s.
    max_excess_m
        Largest excess in the stretch, m.
    walls
        Bounds crossed during the stretch.
    """

    agent: str
    t_start: float
    t_end: float
    max_excess_m: float
    walls: tuple[str, ...]


@dataclass(frozen=True)
class LabCheck:
    """The lab-volume check of a set of local setpoints.

    Attributes
    ----------
    volume
        The lab volume checked against.
    inside
        True only when every setpoint and the interpolated motion between them, sampled at
        ``check_rate_hz``, keep ``margin`` from every bound.
    n_setpoints
        Setpoints checked (drones times instants).
    violations
        Every setpoint outside, in time order per drone.
    intervals
        The violations grouped into stretches per drone.
    max_excess_m
        Largest excess over the setpoints, m (``<= 0`` when all are inside: minus the smallest
        distance to an allowed bound).
    dense_max_excess_m
        The same over the dense resampling, m.
    check_rate_hz
        Rate of the dense resampling, Hz.
    """

    volume: LabVolume
    inside: bool
    n_setpoints: int
    violations: tuple[LabViolation, ...]
    intervals: tuple[LabInterval, ...]
    max_excess_m: float
    dense_max_excess_m: float
    check_rate_hz: float

    def to_dict(self) -> dict[str, Any]:
        """JSON form (``lab_check.json``)."""
        return {
            "volume": self.volume.to_dict(),
            "inside": self.inside,
            "n_setpoints": self.n_setpoints,
            "n_outside": len(self.violations),
            "max_excess_m": self.max_excess_m,
            "dense_max_excess_m": self.dense_max_excess_m,
            "check_rate_hz": self.check_rate_hz,
            "intervals": [{"agent": iv.agent, "t_start_s": iv.t_start, "t_end_s": iv.t_end,
                           "max_excess_m": iv.max_excess_m, "walls": list(iv.walls)}
                          for iv in self.intervals],
            "violations": [{"agent": v.agent, "t_s": v.t, "position_m": list(v.position),
                            "excess_m": v.excess_m, "walls": list(v.walls)}
                           for v in self.violations],
        }


@dataclass(frozen=True)
class LocalSetpoints:
    """Setpoints of every drone in the lab frame.

    Attributes
    ----------
    t
        Plan times, s, shape ``(T,)``.
    positions, velocities, accelerations
        Lab frame, shape ``(T, N, 3)``; m, m/s, m/s^2 (the motion of ``s_i`` seen in L, rotated
        by ``lab_origin.yaw``).
    yaw
        Lab yaw of each drone, rad, in ``[-pi, pi)``, shape ``(T, N)``.
    agents
        ``q1..qN``.
    lab_origin
        Where L's origin and heading sit in the lab.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    yaw: np.ndarray
    agents: tuple[str, ...]
    lab_origin: LocalOrigin

    def as_trajectory(self) -> ExportTrajectory:
        """These setpoints as a trajectory for the PX4 and Crazyswarm exporters.

        The lab is the world frame and the dog stands still at ``lab_origin`` facing
        ``lab_origin.yaw``, so exporting the result flies the deformation in the lab.
        """
        T = self.t.size
        still = np.zeros((T, 2))
        return ExportTrajectory(
            t=self.t, positions=self.positions, velocities=self.velocities,
            accelerations=self.accelerations,
            dog_position=np.tile(np.asarray(self.lab_origin.position[:2]), (T, 1)),
            dog_velocity=still, dog_acceleration=still.copy(),
            heading=np.full(T, self.lab_origin.yaw), heading_rate=np.zeros(T),
            heading_accel=np.zeros(T))


@dataclass(frozen=True)
class LocalExportResult:
    """What :func:`export_local` wrote and found.

    Attributes
    ----------
    setpoints
        The lab setpoints.
    check
        The lab-volume check.
    files
        Per-drone CSVs in agent order.
    combined
        ``local_setpoints.csv``.
    dog_world
        ``dog_world.csv``.
    check_json
        ``lab_check.json``.
    flight_stacks
        Files of the lab-frame flight-stack exports by name (``px4``, ``crazyswarm``), each
        under ``out_dir/<name>/``; empty unless asked for.
    paths
        Everything written, in the order above.
    """

    setpoints: LocalSetpoints
    check: LabCheck
    files: tuple[Path, ...]
    combined: Path
    dog_world: Path
    check_json: Path
    flight_stacks: dict[str, tuple[Path, ...]] = field(default_factory=dict)
    paths: tuple[Path, ...] = field(init=False)

    def __post_init__(self) -> None:
        stacks = tuple(p for files in self.flight_stacks.values() for p in files)
        object.__setattr__(self, "paths", (*self.files, self.combined, self.dog_world,
                                           self.check_json, *stacks))

    def to_dict(self) -> dict[str, Any]:
        """A short JSON summary (for ``report.json``): the check's verdict and the files."""
        c = self.check
        return {"inside": c.inside, "n_setpoints": c.n_setpoints,
                "n_outside": len(c.violations), "max_excess_m": c.max_excess_m,
                "dense_max_excess_m": c.dense_max_excess_m,
                "volume": c.volume.to_dict(), "files": [str(p) for p in self.paths]}


def _local_frame(traj: ExportTrajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``s_i, s_i', s_i''`` (horizontal, in L) and z, each shape ``(T, N, 3)``."""
    th, w, dw = traj.heading, traj.heading_rate, traj.heading_accel
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]

    def to_l(vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]

    sx, sy = to_l(traj.positions[..., :2] - traj.dog_position[:, None, :])
    rvx, rvy = to_l(traj.velocities[..., :2] - traj.dog_velocity[:, None, :])
    rax, ray = to_l(traj.accelerations[..., :2] - traj.dog_acceleration[:, None, :])
    w, dw = w[:, None], dw[:, None]
    vx, vy = rvx + w * sy, rvy - w * sx
    ax = rax + 2.0 * w * vy + dw * sy + w * w * sx
    ay = ray - 2.0 * w * vx - dw * sx + w * w * sy
    z = traj.positions[..., 2], traj.velocities[..., 2], traj.accelerations[..., 2]
    return (np.stack([sx, sy, z[0]], -1), np.stack([vx, vy, z[1]], -1),
            np.stack([ax, ay, z[2]], -1))


def _to_lab(v: np.ndarray, origin: LocalOrigin, *, is_position: bool) -> np.ndarray:
    c, s = math.cos(origin.yaw), math.sin(origin.yaw)
    out = np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)
    return out + np.asarray(origin.position) if is_position else out


def local_setpoints(desired: Any, *, lab_origin: LocalOrigin | Sequence[float] | None = None,
                    yaw: str | Sequence[float] | np.ndarray = "heading",
                    rate_hz: float | None = None) -> LocalSetpoints:
    """The drones' setpoints in the lab frame (``s_i(t)`` and altitude), no files written.

    Parameters
    ----------
    desired
        The desired trajectory: ``t`` (T,), ``dog`` (DogState), ``motion`` (AgentMotion in G).
    lab_origin
        Where the dog's frame L sits in the lab: ``position`` (x, y, z offset added to the
        altitude), m, and ``yaw`` of L's heading axis in the lab, rad. Default: the lab origin,
        heading along the lab's x axis.
    yaw
        Drone yaw in G (``"heading"``, ``"zero"`` or an array, as for the PX4 export),
        expressed relative to the dog's heading in the lab; ``"heading"`` gives a constant
        ``lab_origin.yaw``.
    rate_hz
        Resample at this rate, Hz; default the plan's own samples.
    """
    traj = as_export_trajectory(desired)
    origin = LocalOrigin.coerce(lab_origin, "local.lab_origin")
    yaw_g, yaw_rate, yaw_acc = yaw_profile(traj, yaw, field="local.yaw")
    if rate_hz is not None:
        res = traj.uniform(number("local.rate_hz", rate_hz, positive=True, unit="Hz"))
        yaw_g, _, _ = hermite_resample(traj.t, res.t, yaw_g, yaw_rate, yaw_acc)
        traj = res
    s, ds, dds = _local_frame(traj)
    yaw_lab = wrap_angle(yaw_g - traj.heading[:, None] + origin.yaw)
    return LocalSetpoints(t=traj.t.copy(), positions=_to_lab(s, origin, is_position=True),
                          velocities=_to_lab(ds, origin, is_position=False),
                          accelerations=_to_lab(dds, origin, is_position=False), yaw=yaw_lab,
                          agents=traj.agent_names, lab_origin=origin)


def check_lab_volume(setpoints: LocalSetpoints, volume: LabVolume | None = None, *,
                     check_rate_hz: float = 200.0) -> LabCheck:
    """List the setpoints that leave ``volume`` and check the motion between them densely.

    Parameters
    ----------
    check_rate_hz
        Rate, Hz, at which the motion between setpoints (quintic Hermite of position,
        velocity, acceleration) is also checked; the setpoints themselves are always checked.
    """
    volume = volume or LabVolume()
    number("local.check_rate_hz", check_rate_hz, positive=True, unit="Hz")
    excess, per_wall = volume.excess(setpoints.positions)  # (T, N), (T, N, 6)
    violations, intervals = [], []
    for i, name in enumerate(setpoints.agents):
        out = np.nonzero(excess[:, i] > 0.0)[0]
        for k in out:
            walls = tuple(w for w, e in zip(_WALLS, per_wall[k, i], strict=True) if e > 0.0)
            violations.append(LabViolation(agent=name, t=float(setpoints.t[k]),
                                           position=tuple(float(v) for v in
                                                          setpoints.positions[k, i]),
                                           excess_m=float(excess[k, i]), walls=walls))
        if out.size:
            runs = np.split(out, np.nonzero(np.diff(out) > 1)[0] + 1)
            for run in runs:
                walls = tuple(w for j, w in enumerate(_WALLS)
                              if np.any(per_wall[run, i, j] > 0.0))
                intervals.append(LabInterval(agent=name, t_start=float(setpoints.t[run[0]]),
                                             t_end=float(setpoints.t[run[-1]]),
                                             max_excess_m=float(excess[run, i].max()),
                                             walls=walls))
    # the motion between setpoints, at check_rate_hz
    t = setpoints.t
    if t.size >= 2:
        n = max(int(math.ceil((t[-1] - t[0]) * check_rate_hz)), 1)
        dense_t = np.union1d(np.linspace(t[0], t[-1], n + 1), t)
        dense, _, _ = hermite_resample(t, dense_t, setpoints.positions, setpoints.velocities,
                                       setpoints.accelerations)
        dense_excess = float(volume.excess(dense)[0].max())
    else:
        dense_excess = float(excess.max())
    max_excess = float(excess.max())
    return LabCheck(volume=volume, inside=bool(max_excess <= 0.0 and dense_excess <= 0.0),
                    n_setpoints=int(excess.size), violations=tuple(violations),
                    intervals=tuple(intervals), max_excess_m=max_excess,
                    dense_max_excess_m=dense_excess, check_rate_hz=float(check_rate_hz))


def _write_table(path: Path, t: np.ndarray, agent: str, p: np.ndarray, yaw: np.ndarray,
                 v: np.ndarray, a: np.ndarray, header: bool, mode: str = "w") -> None:
    with path.open(mode) as fh:
        if header:
            fh.write(",".join(CSV_COLUMNS) + "\n")
        data = np.column_stack([p, yaw, v, a]) + 0.0
        for k in range(t.size):
            fh.write(f"{t[k]:.6f},{agent}," + ",".join(f"{x:.9g}" for x in data[k]) + "\n")


def export_local(desired: Any, out_dir: str | Path, *, lab_volume: LabVolume | None = None,
                 lab_origin: LocalOrigin | Sequence[float] | None = None,
                 yaw: str | Sequence[float] | np.ndarray = "heading",
                 rate_hz: float | None = None, check_rate_hz: float = 200.0,
                 flight_stacks: Sequence[str] | Mapping[str, Mapping[str, Any]] = (),
                 team: Any | None = None) -> LocalExportResult:
    """Write the mixed virtual-hardware setpoints and their lab-volume check.

    See the module docstring for the files and :func:`local_setpoints` and
    :func:`check_lab_volume` for the parameters. ``lab_volume`` defaults to
    :class:`LabVolume` ``()`` (5 m x 5 m x 2 m, centred, 0.25 m margin), with the margin set
    to ``team.r_drone`` when a ``team`` (:class:`planner.model.formation.Team`) is given.

    ``flight_stacks`` (``"px4"``, ``"crazyswarm"``, or a mapping of those names to their
    exporters' keyword options) also writes the lab setpoints for that flight stack, in the
    lab frame (:meth:`LocalSetpoints.as_trajectory`, drone yaws as in the lab CSVs), under
    ``out_dir/px4/`` and ``out_dir/crazyswarm/``.

    Returns
    -------
    LocalExportResult
        Setpoints, the check (``check.inside``, ``check.violations``) and the paths written.
        Setpoints outside the volume are written all the same: the check says which they are.
    """
    if lab_volume is not None and not isinstance(lab_volume, LabVolume):
        raise ConfigError(f"expected a LabVolume, got {type(lab_volume).__name__}",
                          field="local.lab_volume")
    if lab_volume is not None:
        volume = lab_volume
    elif team is not None:
        if not hasattr(team, "r_drone"):
            raise ConfigError(f"expected a Team, got {type(team).__name__}", field="team")
        volume = LabVolume(margin=float(team.r_drone))
    else:
        volume = LabVolume()
    stacks = _flight_stacks(flight_stacks)
    sp = local_setpoints(desired, lab_origin=lab_origin, yaw=yaw, rate_hz=rate_hz)
    check = check_lab_volume(sp, volume, check_rate_hz=check_rate_hz)
    traj = as_export_trajectory(desired)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    combined = out_dir / COMBINED
    o = sp.lab_origin
    dog_pos = np.tile(np.asarray(o.position), (sp.t.size, 1))
    zeros = np.zeros((sp.t.size, 3))
    _write_table(combined, sp.t, "dog", dog_pos, np.full(sp.t.size, wrap_angle(o.yaw)), zeros,
                 zeros, header=True)
    for i, name in enumerate(sp.agents):
        args = (sp.t, name, sp.positions[:, i], sp.yaw[:, i], sp.velocities[:, i],
                sp.accelerations[:, i])
        path = out_dir / f"{name}.csv"
        _write_table(path, *args, header=True)
        _write_table(combined, *args, header=False, mode="a")
        files.append(path)
    dog_world = out_dir / DOG_WORLD
    table = np.column_stack([traj.t, traj.dog_position, traj.heading, traj.dog_velocity,
                             traj.heading_rate]) + 0.0
    np.savetxt(dog_world, table, fmt="%.9g", delimiter=",", header="t,x,y,yaw,vx,vy,yaw_rate",
               comments="")
    check_json = out_dir / CHECK
    doc = {"frame": "lab ENU; drones at lab_origin + R(lab_origin.yaw) s_i(t), z = altitude "
                    "+ lab_origin z",
           "lab_origin_m": list(o.position), "lab_origin_yaw_rad": o.yaw, **check.to_dict()}
    check_json.write_text(json.dumps(doc, indent=2) + "\n")
    lab = sp.as_trajectory()
    written: dict[str, tuple[Path, ...]] = {}
    for name, kwargs in stacks.items():
        options = {"yaw": sp.yaw, "team": team, **kwargs}
        fn = export_px4 if name == "px4" else export_crazyswarm
        written[name] = tuple(fn(lab, out_dir / name, **options))
    return LocalExportResult(setpoints=sp, check=check, files=tuple(files), combined=combined,
                             dog_world=dog_world, check_json=check_json,
                             flight_stacks=written)


def _flight_stacks(value: Any) -> dict[str, dict[str, Any]]:
    """Check ``flight_stacks``: names or a mapping of names to keyword options."""
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if isinstance(value, Mapping):
        items = list(value.items())
    elif isinstance(value, Sequence):
        items = [(v, {}) for v in value]
    else:
        raise ConfigError(f"expected flight-stack names (px4, crazyswarm), got {value!r}",
                          field="local.flight_stacks")
    out: dict[str, dict[str, Any]] = {}
    for name, kwargs in items:
        if name not in ("px4", "crazyswarm"):
            raise ConfigError(f"unknown flight stack {name!r}; expected px4 or crazyswarm",
                              field="local.flight_stacks")
        if not isinstance(kwargs, Mapping):
            raise ConfigError(f"expected a mapping of keyword options, got {kwargs!r}",
                              field=f"local.flight_stacks.{name}")
        fn = export_px4 if name == "px4" else export_crazyswarm
        allowed = set(inspect.signature(fn).parameters) - {"desired", "out_dir", "team"}
        for key in kwargs:
            if key not in allowed:
                raise ConfigError(f"unknown option '{key}' for the {name} export",
                                  field=f"local.flight_stacks.{name}.{key}")
        out[name] = dict(kwargs)
    return out
