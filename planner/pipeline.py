"""Library entry points: load a scenario, plan, track, verify, and write a plan folder.

This is what ``plan-from-map`` does, as functions another tool can call::

    from planner import pipeline
    scenario = pipeline.load("paper-mixed-v0")
    result = pipeline.plan(scenario, planner="quintic")
    desired = pipeline.desired_trajectory(scenario, result)
    tracked = pipeline.track(desired, scenario.team, controller="px4", seed=0)
    report = pipeline.verify(scenario.team, scenario.scene, desired, tracked)

or all of it, with the output files of DESIGN.md section 4::

    outcome = pipeline.run("paper-mixed-v0", "plan-out", planner="quintic")
    outcome.status, outcome.exit_code, outcome.report["min_lambda2"]

The stages come from their own modules (``environments.scene``, ``planner.optimise.nlp``,
``planner.model.smoothing``, ``planner.simulate.closed_loop``, ``planner.verification.checks``,
``planner.io.export``);
this module only wires them together, maps failures to a status, and writes the files.

Status and files. ``ok`` only when the verification of both the desired and the tracked
motion passes. When the status is ``infeasible`` or ``failed``, the folder holds
``report.json`` (with the ``reason``) and no file at a contract path claims success: the
trajectories that were produced but not verified, if any, go under ``DIR/unverified/`` so they
can be inspected, and no flight-stack export is written.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import numbers
import os
import shutil
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from planner.errors import (
    ConfigError,
    InfeasibleError,
    InputError,
    PlannerError,
    PlannerWarning,
    SceneError,
    SolverError,
)
from planner.io.export import FORMATS as EXPORTS  # the export names run() accepts
from planner.model.formation import (
    AgentMotion,
    Team,
)
from planner.planners import (
    DESIRED_DT_S,
    PlannerRegistry,
    PlannerSettings,
    builtin_registry,
    violations_reason,
)
from planner.results import PlanResult

__all__ = [
    "DEFAULT_SCENARIO",
    "DEFAULT_PLANNER",
    "DEFAULT_TRACKER",
    "plan_and_fly",
    "replan_room",
    "Flown",
    "TRACKERS",
    "EXPORTS",
    "DISTURBANCES",
    "DEFAULT_DISTURBANCES",
    "disturbances_for",
    "DESIRED_DT_S",
    "TRACK_DT_S",
    "RunOutcome",
    "resolve_team",
    "load",
    "plan",
    "desired_trajectory",
    "track",
    "verify",
    "run",
    "exit_code_for",
]

#: The scenario ``plan-from-map`` runs when given no SCENE.
DEFAULT_SCENARIO = "paper-mixed-v0"
#: The planner used when none is named: the CasADi NLP (``quintic`` is the paper's baseline).
DEFAULT_PLANNER = "nlp"
#: The tracker used when none is named.
DEFAULT_TRACKER = "px4"
#: Tracker names accepted by :func:`track`.
TRACKERS: tuple[str, ...] = ("px4", "mpc")
#: Named disturbance models for the simulated flight
#: (``planner.simulate.disturbances.Disturbances``).
DISTURBANCES: tuple[str, ...] = ("none", "lab", "dog", "lab+dog")
#: Disturbances used when none are named: the nominal flight, deterministic.
DEFAULT_DISTURBANCES = "none"
#: Control period of the simulated tracker, s.
TRACK_DT_S = 0.01

Progress = Callable[[str], None]


def _quiet(_: str) -> None:
    """The default progress sink: say nothing."""


def _optional(module: str) -> Any | None:
    """Import an optional planner (``nlp``, ``mpc``); ``None`` if it is not in this build.

    Only a missing module counts as absent: an error raised while importing a module that
    exists is a bug and propagates.
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and (module == exc.name or module.startswith(exc.name + ".")):
            return None
        raise


# ----------------------------------------------------------------------------------------------
# scenario and team
# ----------------------------------------------------------------------------------------------
def _read_team_file(path: Path) -> Mapping[str, Any]:
    from planner.io.yamlfile import read_yaml

    data = read_yaml(path, field="--team", error=ConfigError)
    if isinstance(data, Mapping) and set(data) == {"team"}:
        data = data["team"]
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"expected a mapping of team parameters, got {type(data).__name__}",
                          file=path, field="team")
    return data


def resolve_team(team: Team | Mapping[str, Any] | str | os.PathLike | None,
                 base: Team | None = None) -> Team | None:
    """Turn a team override into a :class:`Team`.

    Parameters
    ----------
    team
        A :class:`Team` (used as is), a mapping of overrides (DESIGN.md section 2 names), a path
        to a YAML file holding such a mapping (optionally under a top-level ``team:`` key), or
        ``None`` (no override).
    base
        The team the overrides apply to (a scene's own team); default the DESIGN.md defaults.

    Raises
    ------
    ConfigError
        Naming the file and the field.
    """
    if team is None or isinstance(team, Team):
        return team
    if isinstance(team, (str, os.PathLike)):
        path = Path(team)
        return Team.from_mapping(_read_team_file(path), file=os.fspath(team), field="team",
                                 base=base)
    if isinstance(team, Mapping):
        return Team.from_mapping(team, field="team", base=base)
    raise ConfigError(f"expected a Team, a mapping or a YAML path, got {type(team).__name__}",
                      field="team")


def load(source: Any = None, *, start: Sequence[float] | None = None,
         goal: Sequence[float] | None = None,
         waypoints: Sequence[Sequence[float]] | None = None, speed: float | None = None,
         team: Team | Mapping[str, Any] | str | os.PathLike | None = None) -> Any:
    """Build the planning task from a registered name, a scene YAML, a ROS map or a mesh.

    This is the one place that tells a registered name from a file. The team rule is the same
    for both: a :class:`Team` replaces the scenario's team; a mapping (or a ``--team`` YAML
    file) overrides fields of the scenario's *own* team (the scene file's ``team:``, or the
    defaults for a generated scenario). A registered scenario is built once, with the override
    handed to its factory, because factories derive their baseline schedule from the team.

    Parameters
    ----------
    source
        A registered scenario name (``paper-mixed-v0``), a path to a scene YAML, a bare ROS
        ``map_server`` YAML or a bare mesh file, or an
        :class:`environments.scenario.Scenario` (returned with the team override applied).
        ``None``: :data:`DEFAULT_SCENARIO`.
    start, goal
        ``(x, y)`` in m for a bare map or mesh; the dog's route is planned between them.
    waypoints
        ``[(x, y), ...]`` in m, instead of ``start``/``goal``.
    speed
        The dog's walking speed, m/s.
    team
        Team overrides (see :func:`resolve_team`); applied on top of the scenario's team.

    Returns
    -------
    An :class:`environments.scenario.Scenario`.

    Raises
    ------
    SceneError, ConfigError
        One line naming the file, the field and the problem.
    """
    import difflib

    from environments.registry import builtin_registry
    from environments.scenario import Scenario
    from planner.optimise.limits import check_team_exists

    if source is None:
        source = DEFAULT_SCENARIO
    if isinstance(source, Scenario):
        override = resolve_team(team, base=source.team)
        return source if override is None else dataclasses.replace(source, team=override)
    name = os.fspath(source) if isinstance(source, os.PathLike) else source
    if not isinstance(name, str):
        raise SceneError(f"expected a scenario name or a file path, got {type(source).__name__}",
                         field="scene")
    override: Any = team
    if isinstance(team, (str, os.PathLike)):
        # Check the file against the defaults here, so its errors name it; then hand over the
        # mapping, which the scenario merges onto its own team.
        override = _read_team_file(Path(team))
        check_team_exists(Team.from_mapping(override, file=os.fspath(team), field="team"),
                          file=os.fspath(team))
    registry = builtin_registry()
    if name in registry:
        _refuse_route_options(name, start, goal, waypoints, speed)
        if override is None:
            return registry.make(name)
        scenario = registry.make(name, team=override)
        check_team_exists(scenario.team, file=os.fspath(team) if isinstance(
            team, (str, os.PathLike)) else None)
        return scenario
    scene_mod = _optional("environments.scene")
    if not Path(name).exists():
        close = difflib.get_close_matches(name, registry.names(), n=1)
        named = "/" not in name and "." not in name
        hint = f"; did you mean '{close[0]}'?" if close and named else ""
        raise SceneError(f"no such file or registered scenario{hint}", file=name)
    if scene_mod is None:
        raise SceneError(f"no registered scenario named '{name}' (registered: "
                         f"{', '.join(registry.names())}); loading scene files needs "
                         "environments.scene, which this build does not have", file=name)
    return scene_mod.load(name, start=start, goal=goal, waypoints=waypoints, speed=speed,
                          team=override)


def _refuse_route_options(name: str, start: Any, goal: Any, waypoints: Any, speed: Any) -> None:
    """A registered scenario has its own route: route options are an input error."""
    if start is not None or goal is not None or waypoints is not None:
        raise InputError(f"'{name}' is a registered scenario with its own route; "
                         "--start/--goal/--waypoints apply to bare maps and meshes",
                         field="--start/--goal/--waypoints")
    if speed is not None:
        raise InputError(f"'{name}' is a registered scenario with its own route; --speed "
                         "applies to scene files and bare maps", field="--speed")


# ----------------------------------------------------------------------------------------------
# plan
# ----------------------------------------------------------------------------------------------
def plan(scenario: Any, planner: str = DEFAULT_PLANNER, *, progress: Progress | None = None,
         registry: PlannerRegistry | None = None, settings: PlannerSettings | None = None,
         **options: Any) -> PlanResult:
    """Plan the team's deformation along the scenario's route.

    Parameters
    ----------
    scenario
        An :class:`environments.registry.Scenario` (see :func:`load`).
    planner
        A name in the planner registry (:mod:`planner.planners`; ``plan-from-map
        --list-planners``): ``nlp`` (CasADi/IPOPT over the whole route), ``mpc`` (the
        receding-horizon form run in closed loop along the route), ``quintic`` (the paper's
        phase schedule: the scenario's own, or placed around its gaps), ``fixed-theta``,
        ``ompl``, a planner registered by an installed package, or ``"module:callable"``.
    progress
        Called with one-line messages while it works.
    registry
        The planner registry (default :func:`planner.planners.builtin_registry`).
    settings
        The planner's :class:`planner.planners.PlannerSettings`, instead of ``options``.
    **options
        Options as ``plan-from-map -O`` takes them, each landing in the dataclass that owns
        it: ``problem.*`` (``knot_spacing``, ...), ``limits.*``, ``weights.*`` (or
        ``limits=Limits(...)``), and the planner's own (``nlp.*``, ``mpc.*``, ``ompl.*``,
        ``baseline.*``); a bare key where only one owner has it. The quintic planner takes
        none.

    Returns
    -------
    A :class:`planner.results.PlanResult`. Not finding a plan is a result
    (``success=False``, ``status``/``reason``), not an exception; ``success`` means the plan
    was verified on the densely sampled desired trajectory.

    Raises
    ------
    ConfigError
        An unknown planner, or an unknown, ambiguous or unused option (before any work).
    PlannerError
        The planner is not available here (says why).
    """
    reg = registry or builtin_registry()
    if settings is None:
        settings = reg.settings(planner, options)
    elif options:
        raise ConfigError("give settings or options, not both", field="planner options")
    return reg.plan(planner, scenario, settings, progress=progress or _quiet)


# ----------------------------------------------------------------------------------------------
# desired trajectory
# ----------------------------------------------------------------------------------------------
def desired_trajectory(scenario: Any, result: PlanResult, dt: float = DESIRED_DT_S) -> Any:
    """The desired motion of the dog and every drone, densely sampled.

    Parameters
    ----------
    scenario
        The scenario that was planned.
    result
        A :class:`PlanResult` with a ``plan``.
    dt
        Sample spacing, s (at most 0.05 for the output files).

    Returns
    -------
    A ``planner.model.smoothing.DesiredTrajectory``: ``t`` shape ``(T,)``, ``dog`` (DogState),
    ``formation`` (FormationSample, ``(T, 5)``), ``motion`` (AgentMotion, ``(T, N, 3)``).

    Raises
    ------
    PlannerError
        If the result holds no plan.
    """
    if result.plan is None:
        raise PlannerError(f"the {result.planner} planner produced no plan: "
                           f"{result.reason or result.status}")
    if not 0.0 < dt <= 0.05:
        raise ConfigError(f"must be in (0, 0.05] s, got {dt!r}", field="dt")
    from planner.model.smoothing import desired_trajectory as _desired

    # a closed-loop plan (mpc) was made around the dog as it walked in its loop
    loop = result.closed_loop
    route = loop.route if loop is not None and loop.route is not None else scenario.route
    return _desired(scenario.team, result.plan, route, dt=dt)


# ----------------------------------------------------------------------------------------------
# track and verify
# ----------------------------------------------------------------------------------------------
def disturbances_for(name: Any) -> Any:
    """A disturbance model by name.

    ``none`` -> ``None`` (nominal flight); ``lab`` -> ``Disturbances.lab()`` (motion-capture
    noise, 20 ms latency, light gusts); ``dog`` -> the dog deviates from its route
    (``DogDeviation()``: 0.10 m sideways, 5 % speed, both seeded) and the drones follow it as
    measured; ``lab+dog`` -> both. A ``planner.simulate.disturbances.Disturbances`` instance (or
    ``None``)
    is returned as it is.

    Raises
    ------
    ConfigError
        An unknown name.
    """
    if name is None or not isinstance(name, str):
        return name
    if name not in DISTURBANCES:
        raise ConfigError(f"unknown disturbances '{name}', expected one of "
                          f"{', '.join(DISTURBANCES)}", field="--disturbances")
    if name == "none":
        return None
    from planner.simulate.disturbances import Disturbances
    from planner.simulate.dog import DogDeviation

    base = Disturbances.lab() if name.startswith("lab") else Disturbances()
    return dataclasses.replace(base, dog=DogDeviation()) if name.endswith("dog") else base


def track(desired: Any, team: Team, controller: str = DEFAULT_TRACKER, *,
          disturbances: Any = None, dt: float = TRACK_DT_S, seed: int = 0,
          px4_gains: Any = None) -> Any:
    """Fly the desired motion with simulated double-integrator drones.

    Parameters
    ----------
    desired
        From :func:`desired_trajectory`.
    team
        The team (limits ``v_max``, ``a_max``).
    controller
        ``px4`` (PX4-style position/velocity cascade) or ``mpc`` (OSQP tracking MPC).
    disturbances
        ``None``, a name of :data:`DISTURBANCES` or a ``planner.simulate.disturbances.Disturbances``
        (wind, gusts, measurement noise, latency, the dog's deviation).
    dt
        Control period, s.
    seed
        Seed of the random disturbances.
    px4_gains
        The vehicles' PX4 gains for ``px4`` (a ``planner.simulate.px4.PX4Gains`` or PX4
        parameters, as :func:`resolve_px4_gains` takes them); PX4's defaults when ``None``.

    Returns
    -------
    A ``planner.simulate.closed_loop.TrackedTrajectory``: ``t`` (T,), ``positions``/``velocities``/
    ``accelerations`` (T, N, 3), ``dog_position`` (T, 2), ``dog_heading`` (T,).

    Raises
    ------
    ConfigError
        An unknown controller.
    SolverError
        The simulation diverged.
    """
    if controller not in TRACKERS:
        raise ConfigError(f"unknown tracker '{controller}', expected one of "
                          f"{', '.join(TRACKERS)}", field="--tracker")
    from planner.simulate.closed_loop import track as _track

    ctrl: Any = controller
    if controller == "px4" and px4_gains is not None:
        from planner.simulate.px4 import PX4Cascade

        ctrl = PX4Cascade.for_team(team, resolve_px4_gains(px4_gains))
    return _track(desired, team, controller=ctrl,
                  disturbances=disturbances_for(disturbances), dt=dt, seed=seed)


def resolve_px4_gains(params: Any = None) -> Any:
    """The vehicles' PX4 gains: a ``planner.simulate.px4.PX4Gains`` from PX4 parameters
    (``{"MPC_XY_VEL_D_ACC": 0.3, ...}``, the others PX4's defaults), one given as it is, or
    PX4's defaults for ``None``.

    Raises
    ------
    ConfigError
        An unknown parameter or a bad value, naming it; ``MPC_XY_VEL_MAX`` and
        ``MPC_ACC_HOR``, which are the team's ``v_max`` and ``a_max``.
    """
    from planner.simulate.px4 import PX4Gains

    if params is None:
        return PX4Gains()
    if isinstance(params, PX4Gains):
        return params
    if not isinstance(params, Mapping):
        raise ConfigError(f"expected PX4 parameters NAME=VALUE, got {params!r}",
                          field="--px4-param")
    for key in params:
        limit = {"MPC_XY_VEL_MAX": "v_max", "MPC_ACC_HOR": "a_max"}.get(str(key).upper())
        if limit is not None:
            raise ConfigError(f"{str(key).upper()} is the team's {limit}: set it in the team "
                              "file (--team)", field="--px4-param")
    return PX4Gains.from_params(params)


def verify(team: Team, scene: Any, desired: Any, tracked: Any = None) -> Any:
    """Check the desired (and tracked) motion densely: the safety verdict.

    Parameters
    ----------
    team
        Limits: ``d_sep``, ``lambda_min``, ``r_dog``, ``r_drone + clearance``.
    scene
        An :class:`environments.scene.Scene` or ``None`` (free space).
    desired
        From :func:`desired_trajectory`.
    tracked
        From :func:`track`, or ``None`` to check the desired motion only.

    Returns
    -------
    A ``planner.verification.checks.Report`` (``ok``, ``min_clearance_m``, ``min_separation_m``,
    ``min_lambda2``, ``min_enclosure_margin_m``, ``max_tracking_error_m``, ``violations``,
    ``to_dict()``).
    """
    from planner.verification.checks import verify as _verify

    return _verify(team, scene, desired, tracked)


# ----------------------------------------------------------------------------------------------
# run: the whole job and the files
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunOutcome:
    """What :func:`run` did.

    Attributes
    ----------
    status
        ``ok`` | ``infeasible`` | ``failed``, as in ``report.json``.
    exit_code
        The command's exit code for this status: 0, 3 or 1 (see :func:`exit_code_for`).
    out_dir
        The folder written.
    report
        The content of ``report.json`` (JSON types).
    files
        Paths written, relative to ``out_dir``, sorted.
    plan_result
        The planner's :class:`PlanResult` (``None`` if planning raised).
    desired, tracked
        The desired and tracked motion, when they were produced.
    """

    status: str
    exit_code: int
    out_dir: Path
    report: dict[str, Any]
    files: tuple[str, ...] = ()
    plan_result: PlanResult | None = None
    desired: Any = None
    tracked: Any = None
    timings_s: dict[str, float] = field(default_factory=dict)


def exit_code_for(status: str) -> int:
    """``ok`` -> 0, ``infeasible`` -> 3 (no safe plan), ``failed`` -> 1."""
    return {"ok": 0, "infeasible": 3}.get(status, 1)


def _parse_exports(export: str | Sequence[str] | None) -> tuple[str, ...]:
    if export is None:
        return ()
    from planner.io.export import parse_formats

    return parse_formats(export, option="--export")


def _metrics(report: Any) -> dict[str, Any]:
    keys = ("min_clearance_m", "min_separation_m", "min_lambda2", "min_enclosure_margin_m",
            "max_tracking_error_m")
    d = report.to_dict() if hasattr(report, "to_dict") else {}
    out = {k: d.get(k, getattr(report, k, None)) for k in keys}
    out["violations"] = list(d.get("violations", getattr(report, "violations", ())) or ())
    extra = {k: v for k, v in d.items() if k not in out and k != "ok"}
    if extra:
        out["verification"] = extra
    return out


def _empty_metrics() -> dict[str, Any]:
    return {"min_clearance_m": None, "min_separation_m": None, "min_lambda2": None,
            "min_enclosure_margin_m": None, "max_tracking_error_m": None, "violations": []}


def _write_motion_files(folder: Path, team: Team, desired: Any, tracked: Any) -> list[Path]:
    from planner.io import outputs

    folder.mkdir(parents=True, exist_ok=True)
    written = [
        outputs.write_trajectory_csv(folder / "trajectory.csv", desired.t, desired.dog.position,
                                     desired.dog.heading, desired.motion,
                                     dog_velocity=desired.dog.velocity,
                                     dog_acceleration=desired.dog.acceleration,
                                     agent_names=team.agent_names),
        outputs.write_formation_csv(folder / "formation.csv", team, desired.formation,
                                    desired.motion.positions, desired.dog.position),
    ]
    if tracked is not None:
        motion = AgentMotion(t=tracked.t, positions=tracked.positions,
                             velocities=tracked.velocities, accelerations=tracked.accelerations)
        written.append(outputs.write_trajectory_csv(
            folder / "tracked.csv", tracked.t, tracked.dog_position, tracked.dog_heading, motion,
            agent_names=team.agent_names))
    return written


def _run_exports(names: Sequence[str], desired: Any, out: Path, team: Team,
                 say: Progress, scene: Any = None, tracked: Any = None,
                 options: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    from planner.io.export import export_all

    say(f"exporting {', '.join(names)} under export/")
    written = export_all(desired, out / "export", names, team=team, scene=scene,
                         tracked=tracked, options=options, option_name="--export")
    summary: dict[str, Any] = {}
    for fmt, paths in written.items():
        entry: dict[str, Any] = {"files": sorted(os.path.relpath(p, out) for p in paths)}
        check = next((Path(p) for p in paths if Path(p).name == "lab_check.json"), None)
        if check is not None:
            # Which lab setpoints leave the volume is the point of the mixed-reality export:
            # carry the verdict into report.json and the summary.
            data = json.loads(check.read_text(encoding="utf-8"))
            entry["lab_check"] = {k: data.get(k) for k in ("inside", "n_setpoints",
                                                           "n_outside", "max_excess_m")}
            if not data.get("inside", True):
                say(f"warning: {data.get('n_outside')} lab setpoints leave the lab volume "
                    "(see export/local/lab_check.json)")
        summary[fmt] = entry
    return summary


@dataclass
class _Flight:
    """What planning, flying and checking produced (a working record of :func:`run`)."""

    status: str
    reason: str = ""
    result: PlanResult | None = None
    desired: Any = None
    tracked: Any = None
    report: Any = None


def _plan_fly_verify(scenario: Any, planner: str, settings: PlannerSettings, registry:
                     PlannerRegistry, tracker: str, disturbances: Any, seed: int, say: Progress,
                     timed: Callable[[str, Callable[[], Any]], Any], *,
                     px4_gains: Any = None) -> _Flight:
    """Plan; sample the plan; fly it; verify desired and tracked. Each failure is a status."""
    team = scenario.team
    say(f"planning with {planner}")
    from planner.simulate.closed_loop import walk_dog

    # a planner that closes its loop (mpc) re-plans from the dog as the tracker will walk it
    settings = dataclasses.replace(settings, dog=walk_dog(scenario.route, disturbances, seed))
    try:
        result = timed("plan", lambda: plan(scenario, planner, progress=say, registry=registry,
                                            settings=settings))
    except InfeasibleError as exc:
        return _Flight("infeasible", exc.reason)
    flight = _Flight(result.status, result.reason, result)
    if result.plan is None:
        return flight
    flight.desired = desired = timed("desired", lambda: desired_trajectory(scenario, result))
    if result.status != "ok":
        # Checked anyway, so the report says how far from safe the rejected plan is.
        flight.report = timed("verify", lambda: verify(team, scenario.scene, desired))
        return flight
    say(f"plan found in {result.solve_time_s:.2f} s; tracking with the {tracker} controller")
    try:
        flight.tracked = tracked = timed("track", lambda: track(
            desired, team, tracker, disturbances=disturbances, seed=seed, px4_gains=px4_gains))
    except SolverError as exc:
        # The simulation diverged: a finding about this plan and tracker, reported like a
        # solver breakdown rather than lost in a traceback.
        flight.status, flight.reason = "failed", f"the {tracker} tracker diverged: {exc}"
        say(flight.reason)
        flight.report = timed("verify", lambda: verify(team, scenario.scene, desired))
        return flight
    say("verifying desired and tracked motion")
    flight.report = timed("verify", lambda: verify(team, scenario.scene, desired, tracked))
    if flight.report.ok:
        flight.status, flight.reason = "ok", ""
    else:
        flight.status = "infeasible"
        flight.reason = violations_reason(flight.report, f"the {tracker}-tracked {planner} plan")
    return flight


# ----------------------------------------------------------------------------------------------
# the re-plan loop
# ----------------------------------------------------------------------------------------------
#: How much a re-plan adds beyond the tracked flight's shortfall, per Limits field
#: (m for the distances, dimensionless for lambda).
_REPLAN_SLACK = MappingProxyType({"clearance_margin": 0.01, "margin": 0.01,
                                  "lambda_margin": 0.005})
#: Which Limits field absorbs a tracked shortfall of each kind.
_REPLAN_FIELD = MappingProxyType({"clearance": "clearance_margin", "separation": "margin",
                                  "enclosure": "margin", "lambda2": "lambda_margin",
                                  "lambda2_affine": "lambda_margin"})


#: How often ``run`` (and the benchmark suite) re-plans a plan whose tracked flight fell short
#: of a limit the plan met, for planners that can re-plan (``PlannerSpec.replans``).
DEFAULT_REPLANS = 2


def default_limits() -> Any:
    from planner.optimise.problem import Limits

    return Limits()


def widened_limits(limits: Any, report: Any) -> tuple[Any, dict[str, float]] | None:
    """Limits with margins grown by the tracked flight's shortfalls, or None if not fixable.

    Only a plan whose desired motion passed and whose tracked flight fell short on kinds the
    optimiser's margins cover (clearance, separation, enclosure, lambda2) is re-planned: the
    tracker's deviation is then absorbed by demanding that much more of the plan.
    """
    violations = list(getattr(report, "violations", ()) or ())
    if not violations or any(v.trajectory != "tracked" or v.kind not in _REPLAN_FIELD
                             for v in violations):
        return None
    shortfall: dict[str, float] = {}
    for v in violations:
        name = _REPLAN_FIELD[v.kind]
        shortfall[name] = max(shortfall.get(name, 0.0), float(v.limit) - float(v.value))
    grown = {name: float(getattr(limits, name)) + deficit + _REPLAN_SLACK[name]
             for name, deficit in shortfall.items()}
    return dataclasses.replace(limits, **grown), grown


@dataclass(frozen=True)
class Flown:
    """What one plan-and-fly attempt of :func:`plan_and_fly` gives back.

    Attributes
    ----------
    outcome
        The caller's own record of the attempt (returned as it is).
    report
        The verification report when the attempt fell short (``None`` when it passed or
        cannot be re-planned); :func:`widened_limits` decides whether margins can absorb it.
    reason
        Why it fell short (for ``report.json``'s ``replans``).
    """

    outcome: Any
    report: Any = None
    reason: str = ""


def replan_room(scenario: Any, limits: Any) -> str | None:
    """Why no plan can keep ``limits.clearance_margin`` along the scenario's route, or None.

    The long-gap model: at a passage of :func:`planner.optimise.limits.route_passages`, a plan
    that keeps the margin needs the narrowest width the team passes with the dog there
    (``required_m``) plus the margin on each side. Only passages at least as long as the
    team's reference shape are judged, since the whole team is inside those at once; the team
    may straddle a shorter one.

    Returns
    -------
    str or None
        The narrowest such passage's :attr:`planner.optimise.limits.Passage.reason` with the
        margin, e.g. ``"the gap at x = 4.60 m, y = 0.00 m is 2.00 m wide; this team needs at
        least 2.05 m with a clearance margin of 0.298 m"``.
    """
    if scenario.scene is None:
        return None
    from planner.optimise.limits import route_passages

    team = scenario.team
    margin = float(limits.clearance_margin)
    along = [float(x) for x, _ in team.reference_positions()]
    length = max(along) - min(along)
    short = [q for q in (dataclasses.replace(p, required_m=p.required_m + 2.0 * margin)
                         for p in route_passages(scenario.scene, scenario.route, team)
                         if p.passable and p.s_exit_m - p.s_enter_m >= length)
             if q.required_m > q.width_m]
    if not short:
        return None
    # the narrowest, as planner.optimise.limits.mission_refusal names a blocked passage
    worst = min(short, key=lambda p: p.width_m - p.required_m)
    return f"{worst.reason} with a clearance margin of {margin:.3f} m"


def plan_and_fly(planner: str, settings: PlannerSettings, attempt: Callable[[PlannerSettings],
                 Flown], *, registry: PlannerRegistry | None = None,
                 max_replans: int = DEFAULT_REPLANS, progress: Progress | None = None,
                 room: Callable[[Any], str | None] | None = None
                 ) -> tuple[Any, list[dict[str, Any]]]:
    """The one re-plan loop: plan and fly, and while the tracked flight falls short, plan again
    with the optimiser's margins grown by the shortfall.

    ``plan-from-map`` (:func:`run`) and the benchmark suite both run their planners through
    it, so the suite measures what users run.

    Parameters
    ----------
    planner
        The planner's registry name; only planners with ``PlannerSpec.replans`` re-plan.
    settings
        Its settings; a re-plan replaces ``settings.problem["limits"]`` (a
        ``planner.optimise.problem.Limits``) by :func:`widened_limits`.
    attempt
        Plans with the settings given, flies and verifies; returns a :class:`Flown`.
    max_replans
        At most this many re-plans.
    room
        Given a re-plan's ``Limits``, why no plan can meet them, or None (e.g.
        :func:`replan_room` of the scenario). A re-plan it rules out is not made: the loop
        stops with the last attempt and says why. With ``--disturbances dog`` the open-loop
        NLP's tracked flight around the walked dog can fall short of clearance by the dog's
        stray (corridor-turn-v0, seed 2: 0.29 m); its re-plan demanded that much more
        clearance all along the route and failed after 30 solves, 42 s.

    Returns
    -------
    outcome, replans
        The last attempt's ``outcome``, and one ``{"reason", "limits"}`` per re-plan (the grown
        ``Limits`` fields).
    """
    say = progress or _quiet
    spec = (registry or builtin_registry()).spec(planner)
    flown = attempt(settings)
    replans: list[dict[str, Any]] = []
    while spec.replans and flown.report is not None and len(replans) < max_replans:
        widened = widened_limits(settings.problem.get("limits") or default_limits(),
                                 flown.report)
        if widened is None:
            break
        limits, grown = widened
        why = room(limits) if room is not None else None
        if why:
            say(f"not re-planned: {why}")
            break
        settings = settings.with_problem(limits=limits)
        replans.append({"reason": flown.reason, "limits": grown})
        say("the tracked flight fell short; re-planning with larger margins ("
            + ", ".join(f"{k} {v:.3f}" for k, v in grown.items()) + ")")
        flown = attempt(settings)
    return flown.outcome, replans


# ----------------------------------------------------------------------------------------------
# run
# ----------------------------------------------------------------------------------------------
#: Largest seed of the simulated disturbances: NumPy's legacy seeding, which they use, takes
#: 32-bit seeds.
MAX_SEED = 2**32 - 1


def check_seed(seed: Any, field: str = "--seed") -> int:
    """``seed`` as an ``int`` in ``[0, MAX_SEED]``, else a :class:`ConfigError` naming ``field``."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) \
            or not 0 <= int(seed) <= MAX_SEED:
        raise ConfigError(f"must be an integer in [0, {MAX_SEED}], got {seed!r}", field=field)
    return int(seed)


def _check_run_arguments(planner: str, tracker: str, registry: PlannerRegistry,
                         planner_options: Mapping[str, Any] | None, export: Any,
                         disturbances: Any, max_replans: Any, seed: Any
                         ) -> tuple[PlannerSettings, Any, Any]:
    """Every argument :func:`run` can check before it starts: settings, exports, disturbances,
    re-plans and the seed."""
    check_seed(seed)
    settings = registry.settings(planner, planner_options or {})
    registry.resolve(planner)  # available (imported), before any work starts
    if tracker not in TRACKERS:
        raise ConfigError(f"unknown tracker '{tracker}', expected one of "
                          f"{', '.join(TRACKERS)}", field="--tracker")
    exports = _parse_exports(export)
    disturb = disturbances_for(disturbances)
    if isinstance(max_replans, bool) or not isinstance(max_replans, int) or max_replans < 0:
        raise ConfigError(f"must be an integer >= 0, got {max_replans!r}", field="--replans")
    return settings, exports, disturb


def _report(flight: _Flight, planner: str, tracker: str, team: Team, name: str,
            disturbances: Any, seed: int, replans: list[dict[str, Any]],
            solve_time: float | None, px4_gains: Any) -> dict[str, Any]:
    """The content of ``report.json`` before figures, exports and timings."""
    from planner.simulate.px4 import feedforward_record

    result, desired = flight.result, flight.desired
    report: dict[str, Any] = {
        "status": flight.status,
        "planner": planner,
        "team": team.to_dict(),
        **(_metrics(flight.report) if flight.report is not None else _empty_metrics()),
        "solve_time_s": solve_time,
        "reason": flight.reason,
        "worst_constraint": result.worst_constraint if result is not None else None,
        "scenario": name,
        "tracker": tracker if flight.tracked is not None else None,
        "tracker_feedforward": (feedforward_record(px4_gains)
                                if flight.tracked is not None and tracker == "px4" else None),
        "disturbances": (disturbances if isinstance(disturbances, str) or disturbances is None
                         else dataclasses.asdict(disturbances)),
        "seed": seed,
        "duration_s": float(desired.t[-1] - desired.t[0]) if desired is not None else None,
    }
    if result is not None:
        report["plan"] = {"status": result.status, "iterations": int(result.iterations),
                          "knots": int(len(result.t_knots)), "stats": result.stats}
        # the shapes the drones take off and land in, and whether the planner chose them
        report["plan"].update({k: result.stats[k] for k in ("start_shape", "end_shape")
                               if k in result.stats})
    # counted always, so a first-try pass (0) is told from a pass after re-plans
    report["replan_count"] = len(replans)
    if replans:
        report["replans"] = replans
    return report


def _draw_figures(folder: Path, flight: _Flight, scenario: Any, report: dict[str, Any],
                  animate: bool, say: Progress,
                  timed: Callable[[str, Callable[[], Any]], Any]) -> list[str]:
    """The figures of one run, by name; a figure that cannot be drawn never costs the plan.

    A failure of matplotlib (e.g. an image too large for a very long title) is one
    :class:`planner.errors.PlannerWarning` and ``report["figures_error"]``; the verified plan
    and its files stay; no figure of that run is kept.
    """
    desired, tracked = flight.desired, flight.tracked
    try:
        plots_mod = importlib.import_module("planner.io.plots")
        if desired is None:
            if scenario is None:
                return []
            say("drawing the scene")
            figs = timed("plots", lambda: plots_mod.write_scene_figure(folder, scenario, report))
            return [p.name for p in figs]
        say("drawing figures")
        figs = timed("plots", lambda: plots_mod.write_figures(folder, scenario, desired,
                                                              tracked, report))
        names = [p.name for p in figs]
        if animate:
            say("rendering the animation")
            anim = importlib.import_module("planner.io.animation")
            movies = timed("animate", lambda: anim.write_animation(folder, scenario, desired,
                                                                   tracked))
            names += [p.name for p in movies]
        return names
    except Exception as exc:  # noqa: BLE001 - figures are a view of the plan, not the plan
        problem = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        report["figures_error"] = problem
        warnings.warn(f"the figures could not be drawn ({problem}); the plan is kept",
                      PlannerWarning, stacklevel=2)
        # What was drawn before the failure may be half-written: none of it is kept.
        shutil.rmtree(folder, ignore_errors=True)
        return []


def _write_folder(tmp: Path, flight: _Flight, scenario: Any, team: Team, report: dict[str, Any],
                  exports: Sequence[str], plots: bool, animate: bool, say: Progress,
                  timed: Callable[[str, Callable[[], Any]], Any],
                  export_options: Mapping[str, Mapping[str, Any]] | None = None) -> None:
    """Trajectories, figures and exports of one run into the staging folder ``tmp``."""
    status, desired, tracked = flight.status, flight.desired, flight.tracked
    if desired is not None:
        say("writing trajectories" if status == "ok" else
            "writing the unverified trajectories under unverified/")
        folder = tmp if status == "ok" else tmp / "unverified"
        timed("write", lambda: _write_motion_files(folder, team, desired, tracked))
    if plots:
        report["figures"] = _draw_figures(tmp / "plots", flight, scenario, report, animate, say,
                                          timed)
    if exports:
        if status == "ok":
            report["exports"] = timed("export", lambda: _run_exports(
                exports, desired, tmp, team, say, scenario.scene, tracked, export_options))
        else:
            report["exports"] = {"skipped": "the plan is not verified"}


def _load_and_fly(source: Any, load_kw: dict[str, Any], planner: str, settings: PlannerSettings,
                  reg: PlannerRegistry, tracker: str, disturb: Any, seed: int,
                  max_replans: int, say: Progress, timed: Callable[[str, Callable[[], Any]], Any],
                  *, px4_gains: Any = None
                  ) -> tuple[Any, _Flight, list[dict[str, Any]], Team, str, float | None]:
    """Load the scenario, then plan and fly it through :func:`plan_and_fly`.

    Returns the scenario (``None`` when its route is blocked), the last flight, the re-plans,
    the team, the scenario's name and the summed solve time (``None`` if nothing was planned).
    """
    try:
        scenario = timed("load", lambda: load(source, **load_kw))
    except InfeasibleError as exc:
        # The dog's route itself is blocked (a planned start->goal route through gaps the team
        # cannot pass): no safe plan exists, and report.json says where.
        say(f"no safe route: {exc.reason}")
        name = os.fspath(source) if source is not None else DEFAULT_SCENARIO
        return (None, _Flight("infeasible", exc.reason), [],
                resolve_team(load_kw.get("team")) or Team(), name, None)
    say(f"scenario {scenario.name}: {scenario.team.n_agents} drones, "
        f"{scenario.duration:.1f} s, "
        f"{'free space' if scenario.scene is None else 'with obstacles'}")
    solve_times: list[float] = []

    def attempt(settings_: PlannerSettings) -> Flown:
        f = _plan_fly_verify(scenario, planner, settings_, reg, tracker, disturb, seed, say,
                             timed, px4_gains=px4_gains)
        solve_times.append(0.0 if f.result is None else float(f.result.solve_time_s))
        return Flown(f, f.report if f.status == "infeasible" else None, f.reason)

    ruled_out: list[str] = []

    def room(limits: Any) -> str | None:
        why = replan_room(scenario, limits)
        if why:
            ruled_out.append(why)
        return why

    flight, replans = plan_and_fly(planner, settings, attempt, registry=reg,
                                   max_replans=max_replans, progress=say, room=room)
    if ruled_out:
        flight.reason = f"{flight.reason}; not re-planned: {ruled_out[-1]}"
    return scenario, flight, replans, scenario.team, scenario.name, sum(solve_times)


def _px4_options(px4_params: Any, export_options: Mapping[str, Mapping[str, Any]] | None
                 ) -> tuple[Any, Mapping[str, Mapping[str, Any]] | None]:
    """The vehicles' PX4 gains, and the export options with them given to the PX4 export."""
    gains = resolve_px4_gains(px4_params)
    if px4_params is None:
        return gains, export_options
    given = dict(export_options or {})
    return gains, {**given, "px4": {**given.get("px4", {}), "gains": gains}}


def _timer(timings: dict[str, float]) -> Callable[[str, Callable[[], Any]], Any]:
    """``timed(stage, fn)``: ``fn()``, its wall time added to ``timings[stage]``."""

    def timed(stage: str, fn: Callable[[], Any]) -> Any:
        t = time.perf_counter()
        try:
            return fn()
        finally:
            # Summed: a re-plan runs the stages again.
            timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t

    return timed


def run(source: Any = None, out_dir: str | os.PathLike = "plan-out", *,
        planner: str = DEFAULT_PLANNER, tracker: str = DEFAULT_TRACKER,
        start: Sequence[float] | None = None, goal: Sequence[float] | None = None,
        waypoints: Sequence[Sequence[float]] | None = None, speed: float | None = None,
        team: Team | Mapping[str, Any] | str | os.PathLike | None = None, plots: bool = True,
        animate: bool = False, export: str | Sequence[str] | None = None,
        disturbances: Any = DEFAULT_DISTURBANCES, seed: int = 0,
        progress: Progress | None = None, planner_options: Mapping[str, Any] | None = None,
        max_replans: int = DEFAULT_REPLANS, registry: PlannerRegistry | None = None,
        export_options: Mapping[str, Mapping[str, Any]] | None = None,
        px4_params: Any = None) -> RunOutcome:
    """Load, plan, track, verify, and write the plan folder of DESIGN.md section 4.

    Parameters
    ----------
    source, start, goal, waypoints, speed, team
        As :func:`load`.
    out_dir
        The folder to write. It must not exist, be empty, or hold a previous run (it is then
        replaced). Written atomically: built in a hidden sibling folder and renamed into place.
    planner, tracker
        As :func:`plan` and :func:`track`.
    plots, animate
        Write ``plots/*.png``; also ``plots/top_view.gif`` (and ``.mp4`` when ffmpeg exists).
    export
        Any of :data:`EXPORTS` (a list or a comma-separated string), written under
        ``out_dir/export/<name>/`` for a verified plan only.
    export_options
        Keyword options per export format, as ``planner.io.export.export_all`` takes them
        (e.g. ``{"px4": {"ros_distro": "jazzy"}}``).
    disturbances
        What the simulated flight meets: ``none`` (nominal), ``lab`` (noise, latency, gusts)
        or a ``planner.simulate.disturbances.Disturbances``.
    seed
        Seed of the random disturbances.
    progress
        Called with one-line messages as the stages run.
    planner_options
        The planner's options (see :func:`plan`); checked before anything else runs.
    max_replans
        For planners that can re-plan (``nlp``, ``mpc``): when the plan verifies but the
        tracked flight falls short on clearance, separation, enclosure or lambda2, plan again
        with the optimiser's margins (``planner.optimise.problem.Limits``) grown by the
        shortfall plus a little, at most this many times (:func:`plan_and_fly`). Each
        attempt is listed in ``report.json``'s ``replans``; ``solve_time_s`` sums them.
    registry
        The planner registry (default :func:`planner.planners.builtin_registry`).
    px4_params
        The vehicles' PX4 gains (:func:`resolve_px4_gains`) for the simulated ``px4`` tracker
        and the PX4 export (``report.json``'s ``tracker_feedforward``); the planners' own
        predictions of the tracked flight use PX4's defaults.

    Returns
    -------
    A :class:`RunOutcome`; planning or verification failing is an outcome (``status``
    ``infeasible`` or ``failed``, written to ``report.json``), not an exception.

    Raises
    ------
    InputError
        Bad input (scene, team, options, output folder): nothing is written.
    PlannerError
        A stage is missing or broke: nothing is written.
    """
    from planner.io import outputs

    say = progress or _quiet
    reg = registry or builtin_registry()
    settings, exports, disturb = _check_run_arguments(planner, tracker, reg, planner_options,
                                                      export, disturbances, max_replans, seed)
    gains, export_options = _px4_options(px4_params, export_options)
    inputs = outputs.input_files(source, team)  # they must survive replacing the folder
    out = outputs.check_output_dir(out_dir, inputs)
    timings: dict[str, float] = {}
    timed = _timer(timings)
    scenario, flight, replans, team_, name, solve_time = _load_and_fly(
        source, dict(start=start, goal=goal, waypoints=waypoints, speed=speed, team=team),
        planner, settings, reg, tracker, disturb, seed, max_replans, say, timed, px4_gains=gains)
    report = _report(flight, planner, tracker, team_, name, disturbances, seed, replans,
                     solve_time, gains)

    with outputs.StagedOutput(out, inputs) as tmp:
        _write_folder(tmp, flight, scenario, team_, report, exports, plots, animate, say, timed,
                      export_options)
        report["timings_s"] = dict(timings)
        outputs.write_report_json(tmp / "report.json", report)
        html_mod = importlib.import_module("planner.io.report_html")
        timed("report_html", lambda: html_mod.write_report_html(
            tmp / "report.html", scenario, flight.desired, flight.tracked, report,
            [tmp / "plots" / f for f in report.get("figures", ())]))
        files = tuple(sorted(os.path.relpath(os.path.join(r, f), tmp)
                             for r, _, fs in os.walk(tmp) for f in fs))

    return RunOutcome(status=flight.status, exit_code=exit_code_for(flight.status), out_dir=out,
                      report=outputs.json_safe(report), files=files, plan_result=flight.result,
                      desired=flight.desired, tracked=flight.tracked, timings_s=dict(timings))
