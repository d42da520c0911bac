"""The output files of ``plan-from-map`` (DESIGN.md section 4), written atomically.

Files, all in the global frame G (ENU, metres, seconds, radians):

``trajectory.csv``
    The desired motion, tidy: one row per agent per sample, columns :data:`TRAJECTORY_COLUMNS`,
    agents ``dog``, ``q1``, ``q2``, ... in that order within each sample, samples in ascending
    time. The dog's ``z`` is 0 (the ground). A drone's ``yaw`` is the dog's heading
    ``theta0``: the formation frame L turns with the dog and the drones face along ``c1``.
``tracked.csv``
    The same columns for the simulated drones and the dog as flown. The tracker reports only
    the dog's position and heading, so the dog's velocity and acceleration there are central
    differences of its position (:func:`numpy.gradient`).
``formation.csv``
    The design variables and the quantities derived from them, columns
    :data:`FORMATION_COLUMNS` (``enclosure_margin`` in m, signed, positive inside).
``report.json``
    The verification report, fields :data:`REPORT_FIELDS` first, then any extras.

Atomic writing: :class:`StagedOutput` builds everything in a hidden sibling folder of the
target and renames it into place only when every file is complete, so an interrupted run
(Ctrl-C, crash, full disk) leaves either the previous folder or nothing, never a half-written
plan that looks complete.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import InputError
from planner.model.formation import (
    AgentMotion,
    Team,
    enclosure_margin,
    jacobian,
    polar_decomposition,
)
from planner.model.smoothing import MAX_SAMPLE_SPACING_S

__all__ = [
    "TRAJECTORY_COLUMNS",
    "FORMATION_COLUMNS",
    "REPORT_FIELDS",
    "MAX_SAMPLE_SPACING_S",
    "trajectory_rows",
    "write_trajectory_csv",
    "formation_table",
    "write_formation_csv",
    "json_safe",
    "write_report_json",
    "read_tidy_csv",
    "check_output_dir",
    "remove_stale_staging",
    "input_files",
    "written_by_this_process",
    "MANIFEST",
    "StagedOutput",
]

#: Columns of ``trajectory.csv`` and ``tracked.csv``.
TRAJECTORY_COLUMNS: tuple[str, ...] = ("t", "agent", "x", "y", "z", "yaw", "vx", "vy", "vz",
                                       "ax", "ay", "az")
#: Columns of ``formation.csv``.
FORMATION_COLUMNS: tuple[str, ...] = ("t", "l2", "l3", "theta2", "theta3", "z_d", "Q11", "Q12",
                                      "Q21", "Q22", "lambda1", "lambda2", "psi_r", "psi_d",
                                      "enclosure_margin")
#: The fields every ``report.json`` has (DESIGN.md section 4), in this order.
REPORT_FIELDS: tuple[str, ...] = ("status", "planner", "team", "min_clearance_m",
                                  "min_separation_m", "min_lambda2", "min_enclosure_margin_m",
                                  "max_tracking_error_m", "solve_time_s", "violations", "reason")

# Marker left in every output folder; a folder holding it may be replaced by a new run.
_MARKER = "report.json"


# ----------------------------------------------------------------------------------------------
# trajectories
# ----------------------------------------------------------------------------------------------
def _check_spacing(t: np.ndarray, what: str) -> None:
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"{what}: expected a non-empty time vector of shape (T,)")
    if t.size > 1:
        dt = np.diff(t)
        if np.any(dt <= 0.0):
            raise ValueError(f"{what}: times must increase strictly")
        if float(dt.max()) > MAX_SAMPLE_SPACING_S + 1e-9:
            raise ValueError(f"{what}: samples are {dt.max():.3f} s apart; the file format "
                             f"allows at most {MAX_SAMPLE_SPACING_S} s")


def trajectory_rows(t: np.ndarray, dog_position: np.ndarray, dog_heading: np.ndarray,
                    motion: AgentMotion, *, dog_velocity: np.ndarray | None = None,
                    dog_acceleration: np.ndarray | None = None,
                    agent_names: Sequence[str] | None = None) -> tuple[list[str], np.ndarray]:
    """The tidy table of one motion: agent labels and numeric columns.

    Parameters
    ----------
    t
        Sample times, s, shape ``(T,)``; strictly increasing, at most
        :data:`MAX_SAMPLE_SPACING_S` apart.
    dog_position
        Shape ``(T, 2)``, m.
    dog_heading
        ``theta0``, shape ``(T,)``, rad.
    motion
        Drone motion at the same times, arrays of shape ``(T, N, 3)``.
    dog_velocity, dog_acceleration
        Shape ``(T, 2)``; ``None``: central differences of ``dog_position``.
    agent_names
        ``N`` drone labels; default ``q1..qN``.

    Returns
    -------
    agents
        Labels, length ``T * (N + 1)``: ``dog, q1, ..., qN`` for each sample.
    values
        Shape ``(T * (N + 1), 11)``: the numeric columns of :data:`TRAJECTORY_COLUMNS`
        (everything but ``agent``) in order.
    """
    t = np.asarray(t, dtype=float)
    _check_spacing(t, "trajectory")
    pos = np.asarray(motion.positions, dtype=float)
    T, N, _ = pos.shape
    if T != t.size:
        raise ValueError(f"trajectory: {t.size} times but motion has {T} samples")
    dpos = np.asarray(dog_position, dtype=float)
    heading = np.asarray(dog_heading, dtype=float)
    if dog_velocity is None:
        dog_velocity = np.gradient(dpos, t, axis=0) if T > 1 else np.zeros_like(dpos)
    if dog_acceleration is None:
        dog_acceleration = (np.gradient(dog_velocity, t, axis=0) if T > 1
                            else np.zeros_like(dpos))
    names = list(agent_names) if agent_names is not None else [f"q{i + 1}" for i in range(N)]
    zeros = np.zeros(T)
    dog = np.column_stack([t, dpos[:, 0], dpos[:, 1], zeros, heading,
                           dog_velocity[:, 0], dog_velocity[:, 1], zeros,
                           dog_acceleration[:, 0], dog_acceleration[:, 1], zeros])
    blocks = [dog]
    for i in range(N):
        blocks.append(np.column_stack([t, pos[:, i, :], heading, motion.velocities[:, i, :],
                                       motion.accelerations[:, i, :]]))
    # (N+1, T, 11) -> time-major rows so each sample's agents are adjacent.
    values = np.stack(blocks, 0).transpose(1, 0, 2).reshape(T * (N + 1), 11)
    agents = (["dog"] + names) * T
    return agents, values


def _write_table(path: Path, header: Sequence[str], rows: Any) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def _fmt(x: float) -> str:
    # Micrometre / microradian resolution is far below anything a flight stack resolves.
    return f"{x:.6f}"


def write_trajectory_csv(path: str | os.PathLike, t: np.ndarray, dog_position: np.ndarray,
                         dog_heading: np.ndarray, motion: AgentMotion, **kwargs: Any) -> Path:
    """Write ``trajectory.csv`` / ``tracked.csv`` (see :func:`trajectory_rows` for arguments).

    Returns
    -------
    The path written.
    """
    agents, values = trajectory_rows(t, dog_position, dog_heading, motion, **kwargs)
    path = Path(path)
    rows = ([_fmt(v[0]), a, *map(_fmt, v[1:])] for a, v in zip(agents, values, strict=True))
    _write_table(path, TRAJECTORY_COLUMNS, rows)
    return path


def formation_table(team: Team, formation: Any, positions: np.ndarray,
                    dog_position: np.ndarray) -> np.ndarray:
    """The columns of ``formation.csv``.

    Parameters
    ----------
    formation
        A :class:`planner.model.formation.FormationSample`: ``t`` shape ``(T,)``, ``values`` shape
        ``(T, 5)``.
    positions
        Drone positions at the same times, shape ``(T, N, 3)``, m (for the enclosure margin).
    dog_position
        Shape ``(T, 2)``, m.

    Returns
    -------
    Shape ``(T, 15)`` in the order of :data:`FORMATION_COLUMNS`.
    """
    v = np.asarray(formation.values, dtype=float)
    Q = jacobian(team, v[:, 0], v[:, 1], v[:, 2], v[:, 3]).reshape(-1, 2, 2)
    pd = polar_decomposition(Q)
    margin = enclosure_margin(positions, dog_position)
    return np.column_stack([formation.t, v, Q[:, 0, 0], Q[:, 0, 1], Q[:, 1, 0], Q[:, 1, 1],
                            pd.lambda1, pd.lambda2, pd.psi_r, pd.psi_d, margin])


def write_formation_csv(path: str | os.PathLike, team: Team, formation: Any,
                        positions: np.ndarray, dog_position: np.ndarray) -> Path:
    """Write ``formation.csv`` (arguments as :func:`formation_table`)."""
    table = formation_table(team, formation, positions, dog_position)
    _check_spacing(table[:, 0], "formation")
    path = Path(path)
    _write_table(path, FORMATION_COLUMNS, ([_fmt(x) for x in row] for row in table))
    return path


def read_tidy_csv(path: str | os.PathLike) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Read a ``trajectory.csv``/``tracked.csv`` back into arrays.

    Returns
    -------
    t
        Sample times, s, shape ``(T,)``.
    agents
        Agent labels in file order within a sample, length ``A`` (``dog`` first).
    values
        Shape ``(T, A, 10)``: ``x, y, z, yaw, vx, vy, vz, ax, ay, az``.

    Raises
    ------
    InputError
        If the header or the row layout is not the tidy format (names the file).
    """
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(header) != TRAJECTORY_COLUMNS:
            raise InputError(f"expected header {','.join(TRAJECTORY_COLUMNS)}, got {header}",
                             file=path, field="header")
        rows = list(reader)
    if not rows:
        raise InputError("no rows", file=path)
    labels = [r[1] for r in rows]
    first_t = rows[0][0]
    A = next((k for k, r in enumerate(rows) if r[0] != first_t), len(rows))
    if len(rows) % A:
        raise InputError(f"{len(rows)} rows are not a whole number of samples of {A} agents",
                         file=path)
    agents = labels[:A]
    if labels != agents * (len(rows) // A):
        raise InputError("agents are not listed in the same order in every sample", file=path,
                         field="agent")
    numbers = np.array([[float(x) for i, x in enumerate(r) if i != 1] for r in rows])
    T = len(rows) // A
    numbers = numbers.reshape(T, A, 11)
    return numbers[:, 0, 0], agents, numbers[:, :, 1:]


# ----------------------------------------------------------------------------------------------
# report.json
# ----------------------------------------------------------------------------------------------
def json_safe(value: Any) -> Any:
    """Convert NumPy scalars/arrays, tuples and non-finite floats for strict JSON.

    Non-finite numbers become ``None`` (JSON ``null``): e.g. ``min_clearance_m`` in free space,
    where no obstacle exists to measure against.
    """
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return str(value)


def write_report_json(path: str | os.PathLike, report: Mapping[str, Any]) -> Path:
    """Write ``report.json`` with the :data:`REPORT_FIELDS` first.

    Raises
    ------
    ValueError
        If a required field is missing or ``status`` is not ``ok|infeasible|failed``.
    """
    missing = [k for k in REPORT_FIELDS if k not in report]
    if missing:
        raise ValueError(f"report is missing {', '.join(missing)}")
    if report["status"] not in ("ok", "infeasible", "failed"):
        raise ValueError(f"report status must be ok|infeasible|failed, got {report['status']!r}")
    ordered = {k: report[k] for k in REPORT_FIELDS}
    ordered.update({k: v for k, v in report.items() if k not in ordered})
    path = Path(path)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(json_safe(ordered), fh, indent=2, allow_nan=False)
        fh.write("\n")
    return path


# ----------------------------------------------------------------------------------------------
# atomic output folder
# ----------------------------------------------------------------------------------------------
#: The list of what a run wrote, left in its folder: a later run replaces only folders whose
#: every file is listed there (``files``), and ``pid`` tells the command whether the folder in
#: place is its own (a Ctrl-C after the rename).
MANIFEST = ".plan-from-map.json"
#: Top-level names a run writes; a folder from before the manifest existed may hold only these.
_OUTPUT_NAMES = frozenset({"trajectory.csv", "tracked.csv", "formation.csv", "report.json",
                           "report.html", "plots", "export", "unverified", MANIFEST})
# Hidden siblings: ".<name>.partial-<pid>-<hex>" (being written) and ".<name>.old-<pid>-<hex>"
# (the previous run, moved aside for the rename).
_STAGING = re.compile(r"^\.(?P<name>.+)\.(?P<kind>partial|old)-(?P<pid>[0-9]+)-[0-9a-f]{12}$")
# FS_IOC_GETFLAGS and the immutable / append-only flags of chattr(1) (linux/fs.h).
_FS_IOC_GETFLAGS, _FS_FLAGS_FROZEN = 0x80086601, 0x00000010 | 0x00000020


def _frozen(path: Path) -> bool:
    """True when ``path`` carries chattr's immutable or append-only flag (even root cannot
    rename or empty it then); False where the flags cannot be read."""
    try:
        import array
        import fcntl

        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except (ImportError, OSError):
        return False
    try:
        buf = array.array("l", [0])
        fcntl.ioctl(fd, _FS_IOC_GETFLAGS, buf, True)
        return bool(buf[0] & _FS_FLAGS_FROZEN)
    except OSError:
        return False
    finally:
        os.close(fd)


def _foreign_files(out: Path) -> list[str]:
    """Files in ``out`` that no run of this tool wrote, relative paths (empty: all its own)."""
    try:
        listed = set(json.loads((out / MANIFEST).read_text(encoding="utf-8"))["files"])
    except (OSError, ValueError, KeyError, TypeError):
        listed = None
    foreign = []
    for root, dirs, files in os.walk(out):
        rel_root = os.path.relpath(root, out)
        for name in files + [d for d in dirs if os.path.islink(os.path.join(root, d))]:
            rel = os.path.normpath(os.path.join(rel_root, name))
            if listed is None:
                if rel.split(os.sep)[0] not in _OUTPUT_NAMES:
                    foreign.append(rel)
            elif rel not in listed and rel != MANIFEST:
                foreign.append(rel)
    return sorted(foreign)


def check_output_dir(out_dir: str | os.PathLike,
                     inputs: Sequence[str | os.PathLike] = ()) -> Path:
    """Check that ``out_dir`` may be written (before any work is done).

    A folder may be (re)placed when it does not exist, is empty, or holds a previous run's
    output and nothing else: every file listed in the run's :data:`MANIFEST` (or, for a folder
    from before the manifest, only the names a run writes). A user's file in there, an input
    of this run in there, a folder that cannot be renamed or a parent that cannot be written
    is refused, so replacing the folder never deletes anything the run did not write.

    Parameters
    ----------
    inputs
        Files this run reads (scene, team file); none may be inside ``out_dir``.

    Raises
    ------
    InputError
        Naming the folder and the problem (the CLI exits 2, nothing written).
    """
    out = Path(out_dir)
    try:
        return _check_output_dir(out, inputs)
    except OSError as exc:  # a name too long, a loop of links, a folder we may not list
        raise InputError(f"cannot use this folder ({exc.strerror or exc.__class__.__name__})",
                         file=_short_name(out), field="--out") from None


def _short_name(path: Path) -> str:
    text = os.fspath(path)
    return text if len(text) <= 80 else f"{text[:60]}...({len(text)} characters)"


def _check_output_dir(out: Path, inputs: Sequence[str | os.PathLike]) -> Path:
    final = out.resolve()
    for item in inputs:
        p = Path(item).resolve()
        if p == final or final in p.parents:
            raise InputError(f"holds the input '{item}', which replacing the folder would "
                             "delete; choose another --out", file=out, field="--out")
    if out.exists() or out.is_symlink():
        if not out.is_dir() or out.is_symlink():
            raise InputError("exists and is not a folder", file=out, field="--out")
        if any(out.iterdir()):
            if not ((out / _MARKER).is_file() or (out / MANIFEST).is_file()):
                raise InputError("folder is not empty and holds no previous plan-from-map "
                                 "output (report.json); choose another --out", file=out,
                                 field="--out")
            foreign = _foreign_files(out)
            if foreign:
                more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
                names = ", ".join(foreign[:3])
                raise InputError(f"holds files plan-from-map did not write ({names}{more}); "
                                 "replacing the folder would delete them: move them "
                                 "or choose another --out", file=out, field="--out")
        if _frozen(out) or not os.access(out, os.W_OK | os.X_OK):
            raise InputError("the folder cannot be replaced (read-only or immutable)", file=out,
                             field="--out")
    parent = final.parent
    if parent.exists() and not parent.is_dir():
        raise InputError("parent is not a folder", file=out, field="--out")
    if parent.exists() and (not os.access(parent, os.W_OK) or _frozen(parent)):
        raise InputError(f"cannot write into {parent.name or parent}", file=out, field="--out")
    return out


def input_files(*sources: Any) -> list[str]:
    """The existing files among ``sources`` (paths, names, None), for :func:`check_output_dir`."""
    out = []
    for x in sources:
        if isinstance(x, (str, os.PathLike)):
            try:
                if Path(x).exists():
                    out.append(os.fspath(x))
            except OSError:  # a name the file system refuses is no file of ours
                continue
    return out


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # someone else's process, or not a pid at all: leave it alone
    return True


def remove_stale_staging(final: Path) -> list[Path]:
    """Remove what killed runs into ``final`` left beside it; returns what was removed.

    A run killed by SIGKILL leaves its hidden ``.<name>.partial-<pid>-*`` folder (and, when
    killed during the rename, the previous run as ``.<name>.old-<pid>-*``). Only folders of
    this user whose process no longer exists are touched; a previous run whose replacement
    never arrived is moved back into place rather than deleted.
    """
    removed: list[Path] = []
    try:
        siblings = list(final.parent.iterdir())
    except OSError:
        return removed
    for p in sorted(siblings):
        m = _STAGING.match(p.name)
        if (m is None or m["name"] != final.name or not p.is_dir() or p.is_symlink()
                or _process_alive(int(m["pid"]))):
            continue
        try:
            if p.stat().st_uid != os.getuid():
                continue
            if m["kind"] == "old" and not final.exists():
                os.replace(p, final)
                continue
        except OSError:
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def _staging_name(final: Path, kind: str) -> Path:
    return final.parent / f".{final.name}.{kind}-{os.getpid()}-{uuid.uuid4().hex[:12]}"


def _write_manifest(tmp: Path) -> None:
    files = sorted(os.path.relpath(os.path.join(r, f), tmp)
                   for r, _, fs in os.walk(tmp) for f in fs)
    (tmp / MANIFEST).write_text(json.dumps({"files": files, "pid": os.getpid()}) + "\n",
                                encoding="utf-8")


def written_by_this_process(out_dir: str | os.PathLike) -> bool:
    """True when the folder in place is this process's output (its manifest names our pid)."""
    try:
        data = json.loads((Path(out_dir) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("pid") == os.getpid()


class _SignalsHeld:
    """Hold SIGINT and SIGTERM while the folders are renamed, so an interrupt cannot land
    between the two renames; one that arrives meanwhile is noted in :attr:`arrived` and
    dropped (the new plan is then in place).

    Python runs its signal handlers in the main thread whichever thread the signal reached,
    so swapping the handlers holds them for the whole process (a signal mask would hold them
    only for the calling thread). A no-op off the main thread.
    """

    _SIGNALS = ("SIGINT", "SIGTERM")

    def __enter__(self) -> _SignalsHeld:
        import signal
        import threading

        self.arrived: list[int] = []
        self._old: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for name in self._SIGNALS:
                sig = getattr(signal, name, None)
                if sig is not None:
                    self._old[sig] = signal.signal(sig, self._note)
        return self

    def _note(self, signum: int, frame: Any) -> None:
        self.arrived.append(int(signum))

    def __exit__(self, *exc: Any) -> None:
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)


@dataclass
class StagedOutput:
    """A context manager that builds an output folder in a staging place, then renames it.

    Use::

        with StagedOutput(out_dir) as tmp:
            write files under tmp
        # now out_dir holds them all, or (after an exception) is as it was

    The staging folder is a hidden sibling ``.<name>.partial-<pid>-XXXX`` on the same file
    system, so the final step is a rename; stale ones of killed runs are removed first
    (:func:`remove_stale_staging`). An existing ``out_dir`` (see :func:`check_output_dir`) is
    moved aside and deleted after the new folder is in place; SIGINT and SIGTERM are held
    while that happens, so an interrupt leaves the old folder or the new one, never neither.

    Attributes
    ----------
    out_dir
        The final folder.
    inputs
        Files the run read (see :func:`check_output_dir`).
    interrupted
        True when SIGINT or SIGTERM arrived during the rename (and was dropped: the new
        folder is complete and in place).
    """

    out_dir: Path
    inputs: Sequence[str | os.PathLike] = ()

    def __post_init__(self) -> None:
        self.out_dir = check_output_dir(self.out_dir, self.inputs)
        self._tmp: Path | None = None
        self.interrupted = False

    def __enter__(self) -> Path:
        final = self.out_dir.resolve()  # "." and "run/.." have no usable name of their own
        final.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(final)
        # mkdir (not mkdtemp) so the folder gets the user's umask, not mode 0700.
        self._tmp = _staging_name(final, "partial")
        self._tmp.mkdir()
        return self._tmp

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> bool:
        tmp, self._tmp = self._tmp, None
        if tmp is None:
            return False
        if exc_type is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            return False
        try:
            self._commit(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return False

    def _commit(self, tmp: Path) -> None:
        final = self.out_dir.resolve()
        check_output_dir(final, self.inputs)  # the folder may have changed while we worked
        _write_manifest(tmp)
        old: Path | None = None
        with _SignalsHeld() as held:
            try:
                if final.exists():
                    old = _staging_name(final, "old")
                    os.replace(final, old)
                try:
                    os.replace(tmp, final)
                except BaseException:
                    if old is not None:
                        os.replace(old, final)
                    raise
            except OSError as exc:
                raise InputError(f"cannot move the new plan into place ({exc.strerror or exc})",
                                 file=self.out_dir, field="--out") from None
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        self.interrupted = bool(held.arrived)
