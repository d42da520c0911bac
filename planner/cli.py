"""``plan-from-map``: plan, fly and verify a formation around the dog, and write the plan folder.

A thin layer over :func:`planner.pipeline.run`; see ``plan-from-map --help``.

Exit codes (DESIGN.md section 4): 0 a verified plan was written; 2 bad input (unreadable or
invalid file, bad option), one line naming file, field and problem, nothing written; 3 no safe
plan exists or was found (``report.json`` says why); 1 anything else (one line; the traceback
only with ``--verbose``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback
import warnings
from collections.abc import Sequence
from typing import IO, Any, NoReturn

from planner.errors import InputError, PlannerError, PlannerWarning

__all__ = ["main", "build_parser", "parse_point", "parse_points", "parse_options", "version"]

EXIT_OK, EXIT_ERROR, EXIT_INPUT, EXIT_INFEASIBLE = 0, 1, 2, 3
_PROG = "plan-from-map"

_EPILOG = """\
examples:
  plan-from-map --out plan-out
      plan the built-in default scenario (the paper's mixed virtual-hardware run)
  plan-from-map paper-mixed-v0 --planner quintic --out mixed --animate
  plan-from-map scene.yaml --tracker mpc --disturbances lab --seed 3 --export px4,local
  plan-from-map environments/scenes/maps/depot.yaml --start 2,7.5 --goal 12,8 --out depot
      a bare ROS map_server map: the dog's route is planned from start to goal (metres)
  plan-from-map world.sdf --start 0,0 --goal 12,0 --export foxglove --out w
      a Gazebo SDF world in, a Foxglove recording out (export/foxglove/plan.mcap)
  plan-from-map scene.yaml --waypoints "-2,0;3,0.5;8,0" --team team.yaml --out run1
  plan-from-map --list
  plan-from-map --list-planners
  plan-from-map --planner mpc -O problem.knot_spacing=1.0 -O mpc.horizon_s=4

outputs (in --out DIR): trajectory.csv (desired), tracked.csv (simulated), formation.csv,
report.json, report.html (open it in a browser, offline), plots/*.png, export/<stack>/ with
--export. A plan that is not verified safe writes report.json and report.html with the reason
and puts its trajectories under DIR/unverified/.

exit codes: 0 verified plan written; 2 bad input (nothing written); 3 no safe plan
(report.json says why); 1 anything else.
"""


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors in one line and exits 2, as every other bad input does."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message.splitlines()[0]}\n")


def version() -> str:
    """The installed package's version, or the source tree's when not installed."""
    from importlib import metadata

    try:
        return metadata.version("quadruped-formation-planner")
    except metadata.PackageNotFoundError:
        import tomllib
        from pathlib import Path

        pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
        try:
            return tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]["version"]
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return "unknown"


def parse_point(text: str, option: str = "--start") -> tuple[float, float]:
    """``"X,Y"`` in metres -> ``(x, y)``.

    Raises
    ------
    InputError
        Naming the option and the text.
    """
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise InputError(f"expected X,Y in metres, got '{text}'", field=option)
    try:
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"expected X,Y in metres, got '{text}'", field=option) from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError(f"expected finite X,Y, got '{text}'", field=option)
    return x, y


def parse_goal(text: str, option: str = "--goal") -> tuple[float, ...]:
    """``"X,Y"`` or ``"X,Y,YAW"`` (m, m, rad: the dog's final heading) -> a tuple."""
    parts = str(text).split(",")
    if len(parts) == 3:
        x, y = parse_point(",".join(parts[:2]), option)
        try:
            yaw = float(parts[2])
        except ValueError:
            raise InputError(f"expected X,Y[,YAW] (m, m, rad), got '{text}'",
                             field=option) from None
        if not math.isfinite(yaw):
            raise InputError(f"expected a finite YAW, got '{text}'", field=option)
        return x, y, yaw
    return parse_point(text, option)


def parse_points(text: str, option: str = "--waypoints") -> list[tuple[float, float]]:
    """``"X,Y;X,Y;..."`` -> ``[(x, y), ...]`` (at least two points)."""
    items = [s for s in str(text).split(";") if s.strip()]
    points = []
    for k, item in enumerate(items):
        try:
            points.append(parse_point(item, option))
        except InputError as exc:
            raise InputError(f"point {k + 1}: {exc.problem}", field=option) from None
    if len(points) < 2:
        raise InputError(f"expected at least two points X,Y;X,Y, got '{text}'", field=option)
    return points


#: Options whose values are coordinates and may start with a minus sign.
_COORDINATE_OPTIONS = ("--start", "--goal", "--waypoints")


def _attach_negative_values(argv: Sequence[str]) -> list[str]:
    """``--start -2.2,0.0`` -> ``--start=-2.2,0.0``.

    argparse reads a value that starts with ``-`` (and is not a plain number) as an option, so
    coordinates west or south of the origin would otherwise need the ``=`` form.
    """
    out: list[str] = []
    args = list(argv)
    k = 0
    while k < len(args):
        arg = args[k]
        if (arg in _COORDINATE_OPTIONS and k + 1 < len(args)
                and len(args[k + 1]) > 1 and args[k + 1][0] == "-"
                and (args[k + 1][1].isdigit() or args[k + 1][1] == ".")):
            out.append(f"{arg}={args[k + 1]}")
            k += 2
            continue
        out.append(arg)
        k += 1
    return out


def parse_options(items: Sequence[str], option: str = "--planner-option") -> dict[str, Any]:
    """``["knot_spacing=1.0", "solver=ipopt"]`` -> ``{"knot_spacing": 1.0, "solver": "ipopt"}``.

    Values are read as YAML scalars (numbers, booleans, text).

    Raises
    ------
    InputError
        Naming the option, for an item without ``=`` or with an empty key.
    """
    from planner.io.yamlfile import parse_yaml

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"expected KEY=VALUE, got '{item}'", field=option)
        try:
            # The scene files' YAML rules: 1e-5 is a number here too.
            out[key] = parse_yaml(value, field=option, error=InputError) if value.strip() \
                else None
        except InputError:
            raise InputError(f"cannot read the value of '{key}': '{value}'",
                             field=option) from None
    return out


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``plan-from-map`` (defaults from :mod:`planner.pipeline`)."""
    from planner import pipeline

    p = _Parser(
        prog=_PROG,
        description="Plan how a quadcopter team deforms around a walking quadruped through a "
                    "map, fly it in simulation, verify it densely, and write trajectories, "
                    "a report and figures.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scene", nargs="?", default=None, metavar="SCENE",
                   help=f"a registered scenario name (see --list), a scene YAML, a bare ROS map "
                        f"YAML or a mesh file (default: {pipeline.DEFAULT_SCENARIO})")
    p.add_argument("--out", "-o", default="plan-out", metavar="DIR",
                   help="output folder; replaced if it holds a previous run (default: plan-out)")
    p.add_argument("--planner", default=pipeline.DEFAULT_PLANNER, metavar="NAME",
                   help="a registered planner (see --list-planners: nlp, mpc, quintic, "
                        "fixed-theta, ompl, and those of installed packages) or "
                        "module:callable (default: %(default)s)")
    p.add_argument("--planner-option", "-O", action="append", default=[], metavar="KEY=VALUE",
                   dest="planner_options",
                   help="an option of the planner, repeatable, landing in the dataclass that "
                        "owns it: problem.* (PlanningProblem: knot_spacing, subsamples, ...), "
                        "limits.*, weights.*, and the planner's own (nlp.*, mpc.*, ompl.*, "
                        "baseline.*); a bare key where only one owner has it, e.g. "
                        "-O problem.knot_spacing=1.0 -O mpc.horizon_s=4 "
                        "-O limits.clearance_margin=0.03. Unknown or unused keys are errors")
    p.add_argument("--replans", type=int, default=pipeline.DEFAULT_REPLANS, metavar="N",
                   help="planners that re-plan (nlp, mpc): when the tracked flight falls short "
                        "of a limit the plan met, plan again with margins grown by the "
                        "shortfall, at most N times (default: %(default)s)")
    p.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE",
                   dest="px4_params",
                   help="a PX4 gain of your vehicles (MPC_XY_P, MPC_XY_VEL_P_ACC, "
                        "MPC_XY_VEL_I_ACC, MPC_XY_VEL_D_ACC, MPC_Z_...; repeatable; default "
                        "PX4's): the simulated px4 tracker and --export px4 use it, so the "
                        "acceleration feed-forward cancels your MPC_*_VEL_D_ACC")
    p.add_argument("--tracker", choices=pipeline.TRACKERS, default=pipeline.DEFAULT_TRACKER,
                   help="simulated flight controller: px4 cascade or OSQP mpc "
                        "(default: %(default)s)")
    route = p.add_argument_group("route of the dog (bare maps and meshes)")
    route.add_argument("--start", metavar="X,Y", help="start of the dog, m")
    route.add_argument("--goal", metavar="X,Y[,YAW]",
                       help="goal of the dog, m (and its final heading, rad; free if not given)")
    route.add_argument("--waypoints", metavar="'X,Y;X,Y;...'",
                       help="the dog's waypoints, m, instead of --start/--goal")
    route.add_argument("--speed", type=float, metavar="M_S",
                       help="the dog's walking speed, m/s (default: the scene's, else 0.3)")
    p.add_argument("--team", metavar="FILE",
                   help="YAML file of team overrides (names as in report.json's team, e.g. "
                        "lambda_min: 0.4)")
    p.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True,
                   help="write the PNG figures to DIR/plots/ (default: on)")
    p.add_argument("--animate", action="store_true",
                   help="also write an animation of the top view (GIF; MP4 too if ffmpeg exists)")
    p.add_argument("--export", metavar="LIST", default=None,
                   help=f"flight-stack files for a verified plan, any of "
                        f"{','.join(pipeline.EXPORTS)} (written under DIR/export/<name>/)")
    p.add_argument("--ros-distro", choices=("humble", "jazzy"), default=None,
                   help="ROS 2 release the PX4 bag is for (with --export px4): humble writes "
                        "rosbag2 metadata version 8 on sqlite3, which Humble and Jazzy both "
                        "play; jazzy writes version 9 on MCAP (default: humble)")
    p.add_argument("--disturbances", choices=pipeline.DISTURBANCES,
                   default=pipeline.DEFAULT_DISTURBANCES,
                   help="what the simulated flight meets: none (nominal), lab (motion-capture "
                        "noise, 20 ms latency, light gusts), dog (the dog strays from its route "
                        "by about 0.1 m and 5 %% in speed; the drones follow it) or lab+dog "
                        "(default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the random disturbances (default: 0)")
    talk = p.add_mutually_exclusive_group()
    talk.add_argument("--quiet", "-q", action="store_true",
                      help="print nothing but errors")
    talk.add_argument("--verbose", "-v", action="store_true",
                      help="show tracebacks of unexpected errors")
    p.add_argument("--list", action="store_true",
                   help="list the registered scenarios and exit")
    p.add_argument("--list-planners", action="store_true",
                   help="list the registered planners, with why any is unavailable, and exit")
    p.add_argument("--cache", choices=("info", "clear"), default=None,
                   help="show or empty the folder of compiled solvers and exit")
    p.add_argument("--cache-dir", metavar="DIR", default=None,
                   help="folder of compiled solvers (default: $QFP_CACHE_DIR, else "
                        "$XDG_CACHE_HOME/quadruped-formation-planner)")
    p.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    return p


def _listing(out: IO[str], described: dict[str, str], default: str) -> None:
    """One line per name: the name, its description, and whether it is the default."""
    width = max((len(n) for n in described), default=0)
    for name, text in described.items():
        mark = "  (default)" if name == default else ""
        out.write(f"{name:<{width}}  {text}{mark}\n")


def _list_scenarios(out: IO[str]) -> None:
    from environments.registry import builtin_registry
    from planner import pipeline

    _listing(out, builtin_registry().describe(), pipeline.DEFAULT_SCENARIO)


def _list_planners(out: IO[str]) -> None:
    from planner import pipeline
    from planner.planners import builtin_registry

    _listing(out, builtin_registry().describe(), pipeline.DEFAULT_PLANNER)


def _fmt(value: Any, unit: str = "", digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float) and not math.isfinite(value):
        return "inf"
    return f"{value:.{digits}f}{unit}"


def _where(report: dict[str, Any], key: str) -> str:
    where = (report.get("verification") or {}).get("where", {}).get(key)
    if not where:
        return ""
    agents = ", ".join(where.get("agents", []))
    pos = where.get("position") or [math.nan, math.nan]
    return (f" at t = {where['t']:.2f} s ({where.get('trajectory', '')} {agents}, "
            f"x = {pos[0]:.2f}, y = {pos[1]:.2f} m)")


def _export_options(export: str | None, ros_distro: str | None) -> dict[str, Any] | None:
    """Per-format options from the export flags (``--ros-distro`` belongs to ``px4``)."""
    if ros_distro is None:
        return None
    from planner.io.export import parse_formats

    if export is None or "px4" not in parse_formats(export):
        raise InputError("applies to the PX4 bag: add --export px4", field="--ros-distro")
    return {"px4": {"ros_distro": ros_distro}}


def _export_lines(report: dict[str, Any]) -> list[str]:
    exports = report.get("exports")
    if not exports:
        return []
    if "skipped" in exports:
        return [f"  exports:             skipped ({exports['skipped']})"]
    lines = [f"  exports:             {', '.join(exports)} under export/"]
    lab = (exports.get("local") or {}).get("lab_check")
    if lab:
        verdict = ("every setpoint inside the lab volume" if lab.get("inside") else
                   f"{lab.get('n_outside')} of {lab.get('n_setpoints')} setpoints leave the "
                   f"lab volume (by up to {lab.get('max_excess_m', 0.0):.2f} m)")
        lines.append(f"  lab check:           {verdict}")
    return lines


def _summary(outcome: Any) -> str:
    r = outcome.report
    team = r["team"]
    clearance = r.get("min_clearance_m")
    no_obstacles = clearance is None and r.get("min_separation_m") is not None
    lines = [
        f"status: {outcome.status}" + (f" -- {r['reason']}" if r.get("reason") else "")
        + (f" (after {len(r['replans'])} re-plan(s) with larger margins)"
           if r.get("replans") else ""),
        "  narrowest clearance: " + ("no obstacles" if no_obstacles else
                                     _fmt(clearance, " m") + f" (needs {team['clearance']:g} m)"
                                     + _where(r, "clearance")),
        f"  smallest separation: {_fmt(r.get('min_separation_m'), ' m')}"
        f" (needs {_fmt(team.get('d_sep'), ' m')})",
        f"  smallest lambda2:    {_fmt(r.get('min_lambda2'))}"
        f" (needs {_fmt(team.get('lambda_min'))})" + _where(r, "lambda2"),
        f"  enclosure margin:    {_fmt(r.get('min_enclosure_margin_m'), ' m')}"
        f" (needs {_fmt(team.get('r_dog'), ' m')})",
        "  tracking error:      " + (f"{_fmt(r['max_tracking_error_m'], ' m')} largest, "
                                     f"{r.get('tracker')} tracker"
                                     if r.get("max_tracking_error_m") is not None
                                     else "not flown"),
        f"  solve time:          {_fmt(r.get('solve_time_s'), ' s', 2)} ({r.get('planner')})",
        *_export_lines(r),
        f"  files:               {outcome.out_dir}{os.sep}"
        + ("" if outcome.status == "ok" else
           " (report.json; unverified motion in unverified/)"
           if any(f.startswith("unverified") for f in outcome.files) else " (report.json)"),
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``plan-from-map`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code.

    Ctrl-C at any point (the heavy imports included) either leaves everything as it was and
    returns 130, or, once the new plan folder is in place, returns that plan's exit code.
    """
    out_dir: str | None = None
    watch = _InterruptWatch()
    try:
        with watch:
            parser = build_parser()
            try:
                args = parser.parse_args(_attach_negative_values(sys.argv[1:] if argv is None
                                                                  else argv))
            except SystemExit as exc:  # --help, --version and argparse errors
                return int(exc.code) if isinstance(exc.code, int) else EXIT_INPUT
            out_dir = args.out
            code = _dispatch(args, watch)
    except BaseException as exc:
        if not (isinstance(exc, KeyboardInterrupt) or watch.seen):
            raise
        # Some libraries turn a KeyboardInterrupt during their import into an ImportError;
        # the watch knows it was Ctrl-C all the same.
        code = _interrupted(out_dir)
        if argv is None:
            # The command itself: an interrupt inside code run by PyRun_* (some extension
            # modules import that way) marks it unhandled, and the interpreter would kill
            # itself with SIGINT at exit even though it was handled here.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    if argv is None:
        # The plan folder is in place (or nothing was written): a Ctrl-C during the
        # interpreter's shutdown must not turn that into a death by SIGINT.
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return code


class _InterruptWatch:
    """SIGINT raises KeyboardInterrupt as usual and is remembered in :attr:`seen`; the previous
    handler is restored on exit (``main`` may be called from a program of its own).

    A Ctrl-C that lands while Python runs a finalizer (``__del__``, a weakref callback) raises
    there, where Python prints it as an ignored exception and goes on: the watch's
    ``sys.unraisablehook`` keeps that traceback off the terminal and delivers the interrupt
    again to the main thread, so the run stops as for any other Ctrl-C."""

    def __init__(self) -> None:
        self.seen = False
        self._old: Any = None
        self._old_hook: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        self.seen = True
        if _inside(frame, _InterruptWatch._unraisable.__code__):
            _redeliver()  # still inside the hook: raising here would be swallowed again
            return
        raise KeyboardInterrupt

    def _unraisable(self, unraisable: Any) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and self._old is not None:
            _redeliver()
            return
        self._old_hook(unraisable)

    def __enter__(self) -> _InterruptWatch:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
            self._old_hook = sys.unraisablehook
            sys.unraisablehook = self._unraisable
        return self

    def __exit__(self, *exc: Any) -> None:
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            sys.unraisablehook = self._old_hook
            self._old = None


def _inside(frame: Any, code: Any) -> bool:
    """Whether ``frame`` or a frame that called it runs ``code``."""
    while frame is not None:
        if frame.f_code is code:
            return True
        frame = frame.f_back
    return False


def _redeliver() -> None:
    """SIGINT to the main thread again, 10 ms from now and from another thread, so that it
    arrives once the current finalizer or hook has returned (from the main thread itself it
    would arrive at once, inside them)."""
    import _thread

    def later() -> None:
        time.sleep(0.01)
        _thread.interrupt_main()

    _thread.start_new_thread(later, ())


def _interrupted(out_dir: str | None) -> int:
    """The exit code and message of a Ctrl-C: 130 if nothing changed, else the plan's code."""
    err = sys.stderr
    # Not imported yet: then nothing can have been written (and importing it now, half way
    # through an interrupted import of NumPy, would fail).
    outputs = sys.modules.get("planner.io.outputs")
    if out_dir is not None and outputs is not None and outputs.written_by_this_process(out_dir):
        import json
        from pathlib import Path

        try:
            status = json.loads((Path(out_dir) / "report.json").read_text())["status"]
        except (OSError, ValueError, KeyError, TypeError):
            status = "failed"
        err.write(f"{_PROG}: interrupted after the plan was written to {out_dir} "
                  f"(status {status}); it is complete\n")
        return {"ok": EXIT_OK, "infeasible": EXIT_INFEASIBLE}.get(status, EXIT_ERROR)
    where = f" to {out_dir}" if out_dir is not None else ""
    err.write(f"{_PROG}: interrupted; nothing written{where}\n")
    return 130




def _route_options(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """``--start``, ``--goal`` and ``--waypoints`` parsed, and ``--speed``/``--seed`` checked."""
    start = parse_point(args.start, "--start") if args.start else None
    goal = parse_goal(args.goal, "--goal") if args.goal else None
    waypoints = parse_points(args.waypoints) if args.waypoints else None
    if waypoints is not None and (start is not None or goal is not None):
        raise InputError("give either --waypoints or --start/--goal, not both",
                         field="--waypoints")
    if (start is None) != (goal is None):
        raise InputError("--start and --goal go together", field="--goal"
                         if goal is None else "--start")
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise InputError(f"must be a positive speed in m/s, got {args.speed}",
                         field="--speed")
    from planner.pipeline import check_seed

    check_seed(args.seed)
    return start, goal, waypoints


def _dispatch(args: argparse.Namespace, watch: _InterruptWatch) -> int:
    """Listings and the solver cache's subcommands, else the plan; the exit code."""
    out, err = sys.stdout, sys.stderr
    if args.list:
        _list_scenarios(out)
        return EXIT_OK
    if args.list_planners:
        _list_planners(out)
        return EXIT_OK
    from planner.optimise.solver_cache import SolverCache, cache_folder

    try:
        SolverCache.from_environment()  # its environment variables, before anything runs
    except InputError as exc:
        err.write(f"{_PROG}: error: {exc}\n")
        return EXIT_INPUT
    with cache_folder(args.cache_dir) as cache:
        if args.cache:
            out.write(cache.describe() if args.cache == "info" else
                      f"removed {cache.clear()} file(s) from {cache.root}\n")
            return EXIT_OK
        return _run(args, watch, out, err)


def _run(args: argparse.Namespace, watch: _InterruptWatch, out: IO[str], err: IO[str]) -> int:
    """Plan, fly, verify and write as ``args`` say; the exit code."""
    started = time.perf_counter()

    def progress(message: str) -> None:
        if not args.quiet:
            err.write(f"[{time.perf_counter() - started:6.1f} s] {message}\n")
            err.flush()

    try:
        from planner import pipeline

        start, goal, waypoints = _route_options(args)
        options = parse_options(args.planner_options)
        export_options = _export_options(args.export, args.ros_distro)
        with warnings.catch_warnings(record=True) as caught:
            # Library warnings would break the one-line contract of exit 2; shown with -v.
            warnings.simplefilter("default")
            outcome = pipeline.run(
                args.scene, args.out, planner=args.planner, tracker=args.tracker, start=start,
                goal=goal, waypoints=waypoints, speed=args.speed, team=args.team,
                plots=args.plots, animate=args.animate, export=args.export,
                disturbances=args.disturbances, seed=args.seed, planner_options=options,
                max_replans=args.replans, export_options=export_options,
                px4_params=(parse_options(args.px4_params, "--px4-param")
                            if args.px4_params else None),
                progress=progress)
    except InputError as exc:
        err.write(f"{_PROG}: error: {exc}\n")
        return EXIT_INPUT
    except Exception as exc:  # noqa: BLE001 - the last line of defence: one line, exit 1
        if watch.seen:
            raise  # a Ctrl-C that a library turned into another error
        if args.verbose:
            traceback.print_exc(file=err)
        err.write(f"{_PROG}: {_describe_failure(exc, args.verbose)}\n")
        return EXIT_ERROR
    shown: set[str] = set()
    for w in caught:
        # The tool's own warnings always (one line each); the libraries' only with -v.
        line = f"{_PROG}: warning: {_one_line(w.message)}"
        if not issubclass(w.category, PlannerWarning):
            if not args.verbose:
                continue
            line = f"{_PROG}: warning: {w.category.__name__}: {_one_line(w.message)}"
        if line not in shown:
            shown.add(line)
            err.write(line + "\n")
    if not args.quiet:
        out.write(_summary(outcome) + "\n")
        if args.verbose:
            stages = ", ".join(f"{k} {v:.2f} s" for k, v in outcome.timings_s.items())
            out.write(f"  stage times:         {stages}\n")
    return outcome.exit_code


def _describe_failure(exc: BaseException, verbose: bool) -> str:
    """One line for an exit 1: a deliberate error, memory running out, or a defect."""
    if isinstance(exc, PlannerError):
        return f"error: {_one_line(exc)}"
    if isinstance(exc, MemoryError):
        return ("error: out of memory; the inputs are within this machine's limits but the run "
                "needed more (README, resource limits)")
    hint = "" if verbose else " (run with --verbose for the traceback)"
    return f"unexpected error: {exc.__class__.__name__}: {_one_line(exc)}{hint}"


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or exc.__class__.__name__


def _entry() -> NoReturn:
    sys.exit(main())


if __name__ == "__main__":
    _entry()
