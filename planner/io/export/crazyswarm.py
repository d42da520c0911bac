"""Crazyswarm2 export: piecewise 7th-order polynomial trajectories per drone.

Crazyswarm2's ``Trajectory.loadcsv`` (``crazyflie_py.uav_trajectory``) reads a CSV with one header
line, ``Duration,x^0,...,x^7,y^0,...,y^7,z^0,...,z^7,yaw^0,...,yaw^7``, then one row per piece:
the piece's duration (s) and 8 ascending coefficients each of x, y, z (m) and yaw (rad) in the
piece's local time ``tau in [0, Duration]``. ``cf.uploadTrajectory(id, offset, traj)`` sends the
pieces to the Crazyflie, which stores them as float32 and holds at most 31 of them (its 4 KB
trajectory memory, 132 bytes a piece); ``startTrajectory(id)`` flies them. The positions are in
the mocap world frame (ENU, z up), so ``startTrajectory`` must be called with
``relative=False``: both of Crazyswarm2's ``startTrajectory`` methods (``Crazyflie`` and
``CrazyflieServer``) default to ``relative=True``, which shifts the whole path so that it starts
wherever the drone is; a formation flown that way loses its shape and its clearance. Every file
holds at least two pieces: Crazyswarm2's ``loadcsv`` reads it with ``np.loadtxt``, which returns
one row as a 1-D array and fails on it.

The fit. Each piece is the 7th-order Hermite polynomial that matches position, velocity,
acceleration and jerk of the plan at both ends, so the pieces join with continuous position,
velocity, acceleration and jerk. The plan carries no jerk; it is the finite difference of its
accelerations. Break points are placed adaptively among the plan's samples: each piece is made as
long as it can be while its float32 coefficients, evaluated in float32 as the firmware does,
stay within ``tolerance_m`` of every sample and of the quintic Hermite interpolant of the
samples at every mid-sample (and yaw within ``yaw_tolerance_rad``). When a drone needs more
than ``max_pieces`` pieces the mission is split into parts at common times for all drones
(``q1_part1.csv``, ``q1_part2.csv``, ...; part ``k+1`` starts exactly where part ``k`` ends, in
position and its first three derivatives), and the split is logged and listed in
``crazyswarm_export.json``.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import ConfigError, InputError
from planner.io.export._input import (
    ExportTrajectory,
    as_export_trajectory,
    hermite_matrix,
    hermite_resample,
    limit_summary,
    yaw_profile,
)
from planner.io.export.frames import LocalOrigin, world_to_origin
from planner.validation import number

__all__ = [
    "CSV_HEADER",
    "MAX_PIECES",
    "CrazyswarmTrajectory",
    "hermite7",
    "fit_crazyswarm",
    "write_crazyswarm_csv",
    "read_crazyswarm_csv",
    "export_crazyswarm",
]

_LOG = logging.getLogger(__name__)

#: Pieces one Crazyflie holds in its trajectory memory (uncompressed format).
MAX_PIECES = 31
#: The header line crazyswarm2's example trajectories use (``loadcsv`` skips it).
CSV_HEADER = "Duration," + ",".join(f"{axis}^{k}" for axis in ("x", "y", "z", "yaw")
                                    for k in range(8))
MANIFEST = "crazyswarm_export.json"
_ORDER = 8  # coefficients per axis: a 7th-order polynomial


def hermite7(h: float, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Coefficients of the 7th-order Hermite polynomial over a piece of duration ``h``.

    Parameters
    ----------
    h
        Piece duration, s, > 0.
    start, end
        Value and first three time derivatives at the piece's ends, shape ``(4, C)`` for ``C``
        channels (rows: value, d/dt, d2/dt2, d3/dt3).

    Returns
    -------
    Ascending coefficients in the piece's local time ``tau`` (s), shape ``(C, 8)``:
    ``p(tau) = sum_k c[:, k] tau^k``.
    """
    scale = h ** np.arange(4)[:, None]
    rhs = np.vstack([np.asarray(start) * scale, np.asarray(end) * scale])  # (8, C)
    c_unit = np.linalg.solve(hermite_matrix(4), rhs)  # coefficients in tau / h
    return (c_unit / h ** np.arange(_ORDER)[:, None]).T


def _polyval(coeffs: np.ndarray, tau: np.ndarray, nu: int = 0) -> np.ndarray:
    """Evaluate ascending coefficients ``(C, 8)`` at ``tau`` ``(M,)``, derivative ``nu``."""
    c = np.asarray(coeffs, float)
    for _ in range(nu):
        c = c[:, 1:] * np.arange(1, c.shape[1])
    out = np.zeros((tau.size, c.shape[0]))
    for k in range(c.shape[1] - 1, -1, -1):  # Horner, as the firmware does
        out = out * tau[:, None] + c[None, :, k]
    return out


def _polyval_float32(coeffs: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Horner's rule in float32 arithmetic, shape ``(M, C)``: the firmware's evaluation."""
    c = np.asarray(coeffs, np.float32)
    x = np.asarray(tau, np.float32)[:, None]
    out = np.zeros((x.size, c.shape[0]), np.float32)
    for k in range(c.shape[1] - 1, -1, -1):
        out = out * x + c[None, :, k]
    return out.astype(float)


@dataclass(frozen=True)
class CrazyswarmTrajectory:
    """One drone's part of the mission as Crazyswarm pieces.

    Attributes
    ----------
    agent
        ``q1``, ``q2``, ...
    part, n_parts
        This part's number (1-based) and how many parts the mission was split into.
    t_start
        Plan time at which this part starts, s.
    durations
        Piece durations, s, shape ``(P,)``.
    coefficients
        Ascending coefficients, float32 values, shape ``(P, 4, 8)``: axes x, y, z (m, in the
        export origin's ENU frame) and yaw (rad).
    max_error_m
        Largest distance between the polynomials and the plan over the checked instants, m.
    max_yaw_error_rad
        Largest yaw difference, rad.
    """

    agent: str
    part: int
    n_parts: int
    t_start: float
    durations: np.ndarray
    coefficients: np.ndarray
    max_error_m: float
    max_yaw_error_rad: float

    @property
    def n_pieces(self) -> int:
        """Number of pieces P."""
        return int(self.durations.size)

    @property
    def duration(self) -> float:
        """Sum of the piece durations, s."""
        return float(self.durations.sum())

    @property
    def breaks(self) -> np.ndarray:
        """Plan times of the piece boundaries, s, shape ``(P + 1,)``."""
        return self.t_start + np.concatenate([[0.0], np.cumsum(self.durations)])

    def evaluate(self, t: np.ndarray, nu: int = 0) -> np.ndarray:
        """The ``nu``-th derivative of ``(x, y, z, yaw)`` at plan times ``t``, shape ``(M, 4)``.

        Times outside the part are clamped to it, as the firmware holds the end.
        """
        t = np.atleast_1d(np.asarray(t, float))
        b = self.breaks
        t = np.clip(t, b[0], b[-1])
        idx = np.clip(np.searchsorted(b, t, side="right") - 1, 0, self.n_pieces - 1)
        out = np.empty((t.size, 4))
        for k in np.unique(idx):
            sel = idx == k
            out[sel] = _polyval(self.coefficients[k], t[sel] - b[k], nu)
        return out


def halve_piece(coeffs: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One piece of duration ``h`` (s) as two of ``h / 2``: the same polynomial, re-expanded.

    Parameters
    ----------
    coeffs
        Ascending coefficients in the piece's own time, shape ``(C, 8)``.

    Returns
    -------
    The two halves' coefficients, each ``(C, 8)``, float32 values (the first is ``coeffs``).
    """
    c = np.asarray(coeffs, float)
    n = c.shape[1]
    shift = 0.5 * h
    # p(tau + s) = sum_k tau^k sum_{j >= k} c_j binom(j, k) s^(j - k)
    second = np.zeros_like(c)
    for k in range(n):
        for j in range(k, n):
            second[:, k] += c[:, j] * math.comb(j, k) * shift ** (j - k)
    return c.copy(), second.astype(np.float32).astype(float)


def _positive(value: Any, field: str) -> float:
    return number(field, value, positive=True)


class _DroneData:
    """One drone's channels (x, y, z, yaw) with three derivatives at the samples."""

    def __init__(self, traj: ExportTrajectory, i: int, origin: LocalOrigin,
                 yaw: tuple[np.ndarray, np.ndarray, np.ndarray], jerks: np.ndarray) -> None:
        self.t = traj.t
        pos = world_to_origin(traj.positions[:, i], origin, is_position=True)
        vel = world_to_origin(traj.velocities[:, i], origin, is_position=False)
        acc = world_to_origin(traj.accelerations[:, i], origin, is_position=False)
        jerk = world_to_origin(jerks[:, i], origin, is_position=False)
        y, yr, ya = (c[:, i] for c in yaw)
        yj = np.gradient(ya, traj.t, edge_order=2)
        # (T, 4 derivatives, 4 channels)
        self.d = np.stack([np.column_stack([pos, y - origin.yaw]), np.column_stack([vel, yr]),
                           np.column_stack([acc, ya]), np.column_stack([jerk, yj])], axis=1)
        mid_t = 0.5 * (traj.t[1:] + traj.t[:-1])
        mid, _, _ = hermite_resample(traj.t, mid_t, self.d[:, 0], self.d[:, 1], self.d[:, 2])
        self.mid_t, self.mid = mid_t, mid

    def fit(self, a: int, b: int) -> np.ndarray:
        """float32-rounded coefficients ``(4, 8)`` of one piece from sample a to sample b."""
        h = self.t[b] - self.t[a]
        return hermite7(h, self.d[a], self.d[b]).astype(np.float32).astype(float)

    def errors(self, a: int, b: int, coeffs: np.ndarray) -> tuple[float, float]:
        """Largest position (m) and yaw (rad) error of a piece at samples and mid-samples.

        The polynomial is evaluated in float32, as the Crazyflie evaluates it.
        """
        tau = np.concatenate([self.t[a:b + 1], self.mid_t[a:b]]) - self.t[a]
        ref = np.concatenate([self.d[a:b + 1, 0], self.mid[a:b]])
        diff = _polyval_float32(coeffs, tau) - ref
        return float(np.max(np.linalg.norm(diff[:, :3], axis=1))), float(np.max(
            np.abs(diff[:, 3])))


def _greedy(drone: _DroneData, start: int, stop: int, tol: float, yaw_tol: float,
            limit: int | None) -> list[int]:
    """Break indices from ``start`` towards ``stop``: each piece as long as the tolerance allows.

    Stops early after ``limit`` pieces. Returns the break indices including ``start``.
    """

    def ok(a: int, b: int) -> bool:
        e, ey = drone.errors(a, b, drone.fit(a, b))
        return e <= tol and ey <= yaw_tol

    breaks = [start]
    a = start
    while a < stop and (limit is None or len(breaks) - 1 < limit):
        good, step = a + 1, 1
        # gallop to bracket the longest admissible piece, then bisect
        while good + step <= stop and ok(a, good + step):
            good += step
            step *= 2
        bad = min(good + step, stop + 1)
        while bad - good > 1:
            mid = (good + bad) // 2
            if ok(a, mid):
                good = mid
            else:
                bad = mid
        breaks.append(good)
        a = good
    return breaks


def _float32_durations(breaks: np.ndarray) -> np.ndarray:
    """float32 piece durations whose running sum tracks the float64 break times.

    Rounding each duration on its own lets the rounding errors add up along the mission;
    rounding each against the time already covered keeps every break within one float32 step.
    """
    out = np.empty(breaks.size - 1)
    covered = 0.0
    for k in range(out.size):
        out[k] = float(np.float32(breaks[k + 1] - breaks[0] - covered))
        covered += out[k]
    return out


def fit_crazyswarm(desired: Any, *, max_pieces: int = MAX_PIECES, tolerance_m: float = 1e-3,
                   yaw: str | Sequence[float] | np.ndarray = "heading",
                   yaw_tolerance_rad: float = 1e-3,
                   origin: LocalOrigin | Sequence[float] | None = None,
                   ) -> list[list[CrazyswarmTrajectory]]:
    """Fit every drone's trajectory with Crazyswarm pieces, without writing files.

    Parameters
    ----------
    desired
        The desired trajectory: ``t`` (T,), ``dog`` (DogState), ``motion`` (AgentMotion in G).
    max_pieces
        Pieces one upload may hold (a Crazyflie: 31). More are split into parts.
    tolerance_m
        Largest allowed distance between the polynomials and the plan, m.
    yaw
        ``"heading"`` (face the dog's heading), ``"zero"`` or ENU yaws, rad, shape ``(T,)`` or
        ``(T, N)``.
    yaw_tolerance_rad
        Largest allowed yaw difference, rad.
    origin
        The mocap world frame's origin (and yaw) in G; default G itself.

    Returns
    -------
    ``parts[k][i]``: part ``k`` of drone ``i``; every drone's part ``k`` covers the same time
    window.

    Notes
    -----
    When the samples themselves are not one smooth motion (see
    :meth:`ExportTrajectory.kinematic_residual`), a piece between two neighbouring samples may
    miss the tolerance; it is kept, and ``max_error_m`` says by how much.
    """
    traj = as_export_trajectory(desired)
    if isinstance(max_pieces, bool) or not isinstance(max_pieces, (int, np.integer)) \
            or max_pieces < 2:
        raise ConfigError(f"expected an integer >= 2 (Crazyswarm2's loader needs at least two "
                          f"pieces a file), got {max_pieces!r}", field="crazyswarm.max_pieces")
    tol = _positive(tolerance_m, "crazyswarm.tolerance_m")
    yaw_tol = _positive(yaw_tolerance_rad, "crazyswarm.yaw_tolerance_rad")
    o = LocalOrigin.coerce(origin, "crazyswarm.origin")
    yaws = yaw_profile(traj, yaw, field="crazyswarm.yaw")
    jerks = traj.jerks()
    drones = [_DroneData(traj, i, o, yaws, jerks) for i in range(traj.n_agents)]
    last = traj.t.size - 1

    # Part windows common to all drones: each part ends where the drone that needs the most
    # pieces runs out of them.
    windows: list[tuple[int, int]] = []
    start = 0
    while start < last:
        reach = min(_greedy(d, start, last, tol, yaw_tol, max_pieces)[-1] for d in drones)
        windows.append((start, reach))
        start = reach
    parts: list[list[CrazyswarmTrajectory]] = []
    for k, (a, b) in enumerate(windows):
        row = []
        for name, d in zip(traj.agent_names, drones, strict=True):
            brk = _greedy(d, a, b, tol, yaw_tol, None)
            if len(brk) == 2 and b - a >= 2:
                # Crazyswarm2's loader cannot read a file of one piece (np.loadtxt returns
                # a 1-D row): break at the middle sample instead.
                brk = [a, (a + b) // 2, b]
            coeffs, err, yerr = [], 0.0, 0.0
            for p, q in zip(brk[:-1], brk[1:], strict=True):
                c = d.fit(p, q)
                e, ey = d.errors(p, q, c)
                coeffs.append(c)
                err, yerr = max(err, e), max(yerr, ey)
            times = traj.t[brk]
            if len(coeffs) == 1:
                # one sample step: the same polynomial as two halves
                coeffs = list(halve_piece(coeffs[0], float(times[1] - times[0])))
                times = np.array([times[0], 0.5 * (times[0] + times[1]), times[1]])
            row.append(CrazyswarmTrajectory(
                agent=name, part=k + 1, n_parts=len(windows), t_start=float(traj.t[a]),
                durations=_float32_durations(times),
                coefficients=np.array(coeffs), max_error_m=err, max_yaw_error_rad=yerr))
        parts.append(row)
    # A drone's greedy fit of a shorter window can need more pieces than its greedy reach
    # suggested only if feasibility were not monotone in the piece length; say so if it happens.
    for row in parts:
        for tr in row:
            if tr.n_pieces > max_pieces:
                raise InputError(f"{tr.agent} part {tr.part} needs {tr.n_pieces} pieces, more "
                                 f"than max_pieces = {max_pieces}; loosen tolerance_m",
                                 field="crazyswarm.max_pieces")
    return parts


def written_limits(parts: Sequence[Sequence[CrazyswarmTrajectory]], team: Any | None,
                   per_piece: int = 32) -> dict[str, Any]:
    """:func:`limit_summary` of the polynomials themselves, ``per_piece`` instants a piece.

    What the Crazyflie flies is the polynomials, whose velocity and acceleration between the
    plan's samples can exceed the plan's (a velocity step in the plan becomes a steep piece).
    """
    vel, acc = [], []
    for row in parts:
        for tr in row:
            b = tr.breaks
            t = (b[:-1, None] + np.diff(b)[:, None] * np.linspace(0.0, 1.0, per_piece + 1)
                 ).ravel()
            vel.append(tr.evaluate(t, 1)[:, :3])
            acc.append(tr.evaluate(t, 2)[:, :3])
    return limit_summary(np.concatenate(vel), np.concatenate(acc), team)


def write_crazyswarm_csv(trajectory: CrazyswarmTrajectory, path: str | Path) -> Path:
    """Write one part in crazyswarm2's CSV format (float32 values, exact round trip)."""
    path = Path(path)
    rows = np.hstack([trajectory.durations[:, None],
                      trajectory.coefficients.reshape(trajectory.n_pieces, 4 * _ORDER)])
    # + 0.0 turns -0.0 into 0.0, which reads better and is the same float for the firmware
    np.savetxt(path, rows + 0.0, fmt="%.9g", delimiter=",", header=CSV_HEADER, comments="")
    return path


def read_crazyswarm_csv(path: str | Path, *, agent: str = "", t_start: float = 0.0
                        ) -> CrazyswarmTrajectory:
    """Read a crazyswarm2 trajectory CSV (as ``Trajectory.loadcsv`` does: skip one line, 33
    columns).

    Raises
    ------
    InputError
        If a row does not have 33 numbers or a duration is not positive.
    """
    path = Path(path)
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise InputError(f"not a numeric trajectory table ({exc})", file=path) from None
    if data.shape[1] != 1 + 4 * _ORDER:
        raise InputError(f"expected {1 + 4 * _ORDER} columns (Duration and 8 coefficients of "
                         f"x, y, z, yaw), got {data.shape[1]}", file=path, field="columns")
    if np.any(data[:, 0] <= 0.0):
        k = int(np.argmax(data[:, 0] <= 0.0))
        raise InputError(f"piece {k} has duration {data[k, 0]} s; need > 0", file=path,
                         field=f"row {k + 2}.Duration")
    return CrazyswarmTrajectory(agent=agent, part=1, n_parts=1, t_start=float(t_start),
                                durations=data[:, 0].copy(),
                                coefficients=data[:, 1:].reshape(-1, 4, _ORDER),
                                max_error_m=float("nan"), max_yaw_error_rad=float("nan"))


def export_crazyswarm(desired: Any, out_dir: str | Path, *, max_pieces: int = MAX_PIECES,
                      tolerance_m: float = 1e-3,
                      yaw: str | Sequence[float] | np.ndarray = "heading",
                      yaw_tolerance_rad: float = 1e-3,
                      origin: LocalOrigin | Sequence[float] | None = None,
                      team: Any | None = None) -> list[Path]:
    """Write every drone's Crazyswarm2 trajectory CSV(s) and ``crazyswarm_export.json``.

    Parameters are those of :func:`fit_crazyswarm`; with a ``team`` the manifest compares the
    largest horizontal speed and acceleration with its ``v_max`` and ``a_max``. One file per
    drone, ``q<i>.csv``, when
    every drone fits in ``max_pieces`` pieces; otherwise ``q<i>_part<k>.csv`` for every drone
    and part, split at the same times for all drones (logged as a warning and listed in the
    manifest with each part's start time and duration).

    Returns
    -------
    The CSV paths (part-major, then agent order), then the manifest.
    """
    parts = fit_crazyswarm(desired, max_pieces=max_pieces, tolerance_m=tolerance_m, yaw=yaw,
                           yaw_tolerance_rad=yaw_tolerance_rad, origin=origin)
    traj = as_export_trajectory(desired)
    limits = written_limits(parts, team)
    o = LocalOrigin.coerce(origin, "crazyswarm.origin")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    split = len(parts) > 1
    if split:
        _LOG.warning("Crazyswarm export: a drone needs more than %d pieces; the mission is "
                     "split into %d parts at t = %s s (files q<i>_part<k>.csv)", max_pieces,
                     len(parts), ", ".join(f"{row[0].t_start:.2f}" for row in parts))
    paths, listing = [], []
    for row in parts:
        for tr in row:
            name = f"{tr.agent}_part{tr.part}.csv" if split else f"{tr.agent}.csv"
            paths.append(write_crazyswarm_csv(tr, out_dir / name))
            listing.append({"agent": tr.agent, "file": name, "part": tr.part,
                            "t_start_s": tr.t_start, "duration_s": tr.duration,
                            "n_pieces": tr.n_pieces, "max_error_m": tr.max_error_m,
                            "max_yaw_error_rad": tr.max_yaw_error_rad})
    worst = max(e["max_error_m"] for e in listing)
    if worst > tolerance_m:
        _LOG.warning("Crazyswarm export: the fit misses the %.3g m tolerance by up to %.3g m "
                     "(the plan's samples are not kinematically consistent)", tolerance_m,
                     worst - tolerance_m)
    manifest = {
        "format": "crazyswarm2 uav_trajectory CSV (Trajectory.loadcsv / uploadTrajectory)",
        "frame": "mocap world frame, ENU (z up), relative to origin; startTrajectory with "
                 "relative=False",
        "origin_enu_m": list(o.position), "origin_yaw_rad": o.yaw,
        "max_pieces": int(max_pieces), "tolerance_m": float(tolerance_m),
        "yaw_tolerance_rad": float(yaw_tolerance_rad),
        "yaw": yaw if isinstance(yaw, str) else "array",
        "split": split, "n_parts": len(parts),
        "part_start_times_s": [row[0].t_start for row in parts],
        "max_error_m": worst,
        "within_tolerance": bool(worst <= tolerance_m),
        "kinematic_residual_m": [float(r) for r in traj.kinematic_residual()],
        "limits": limits,
        "files": listing,
    }
    manifest_path = out_dir / MANIFEST
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    paths.append(manifest_path)
    return paths
