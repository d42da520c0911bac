"""The planner registry: every planner is a name, an entry point and one call shape.

A planner is a callable ``plan(scenario, settings, *, progress) -> PlanResult``:

* ``scenario``: an :class:`environments.registry.Scenario` (route, scene, team, baseline);
* ``settings``: a :class:`PlannerSettings`, holding the overrides of the planning problem
  (``PlanningProblem`` fields such as ``knot_spacing``, ``limits``, ``weights``) and the
  planner's own settings dataclass (``NLPOptions``, ``MPCSettings``, ``OMPLSettings``,
  ``BaselineSettings``, or the one a user planner declares);
* ``progress``: called with one-line messages while it works;
* returns a :class:`planner.results.PlanResult` whose ``success`` is the dense verification
  of the desired motion (a plan the planner does not vouch for is not a success).

The registry holds a :class:`PlannerSpec` per name, with the callable and its settings class
as ``"module:attribute"`` strings resolved only when used (as Gymnasium's registry does), so
listing planners imports none of them. Nothing is kept at module level:
:func:`builtin_registry` builds a fresh registry of the built-in planners plus those that
installed packages declare in the entry-point group :data:`ENTRY_POINT_GROUP`::

    # a user package's pyproject.toml
    [project.entry-points."quadruped_formation_planner.planners"]
    straight = "my_package.planners:plan_straight"

(the value may name a :class:`PlannerSpec` instead of the callable, to declare the planner's
settings; it is read when the planner is first used), or at run time, on a registry the
caller then passes on::

    registry = builtin_registry()
    registry.register(PlannerSpec("straight", "my_package.planners:plan_straight"))
    pipeline.plan(scenario, "straight", registry=registry)

A ``"module:callable"`` given where a planner name is expected (``--planner
my_package.planners:plan_straight``) is resolved the same way, with no options.

Options. :meth:`PlannerRegistry.settings` turns ``{key: value}`` options into
:class:`PlannerSettings`, each key landing in the dataclass that owns it: ``problem.*``
(``PlanningProblem``: ``knot_spacing``, ``subsamples``, ``t0``, ``tf``, ``free_altitude``,
``initial``, ``field_resolution``), ``limits.*`` (``Limits``), ``weights.*`` (``CostWeights``)
for planners that build a planning problem, and ``<namespace>.*`` for the planner's own
settings (``nlp.*``, ``mpc.*``, ``ompl.*``, ``baseline.*``). A bare key is accepted where
exactly one of the planner's owners has it; an ambiguous, unknown, or unused key is a
:class:`planner.errors.ConfigError` naming it, raised before any work starts.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from planner.errors import ConfigError, PlannerError

__all__ = [
    "ENTRY_POINT_GROUP",
    "PROBLEM_GROUPS",
    "PlannerSpec",
    "PlannerSettings",
    "PlannerRegistry",
    "builtin_registry",
    "resolve",
]

#: The field named by an error in a planner option: ``-O KEY=VALUE`` on the command line,
#: keyword options of ``planner.plan`` in the library.
OPTIONS_FIELD = "-O (planner options)"

#: Entry-point group in which installed packages declare their planners (name = planner name,
#: value = ``"module:callable"``).
ENTRY_POINT_GROUP = "quadruped_formation_planner.planners"

#: Option namespaces of the planning problem, and the dataclass that owns each
#: (``problem`` is :class:`planner.optimise.problem.PlanningProblem` itself).
PROBLEM_GROUPS: Mapping[str, str] = MappingProxyType({
    "problem": "planner.optimise.problem:PlanningProblem",
    "limits": "planner.optimise.problem:Limits",
    "weights": "planner.optimise.problem:CostWeights",
})

#: Problem fields that come from the scenario, never from an option.
_FROM_SCENARIO = ("route", "scene", "team")
#: Problem fields that are option groups of their own.
_NESTED = ("limits", "weights")


def resolve(entry_point: str) -> Any:
    """Import ``"module:attribute"`` and return the attribute.

    Raises
    ------
    ConfigError
        A malformed string, a module that is not installed, or a missing attribute.
    """
    module, sep, attr = str(entry_point).partition(":")
    if not sep or not module or not attr:
        raise ConfigError(f"expected 'module:callable', got '{entry_point}'", field="--planner")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"cannot import '{module}' ({exc.name} is not installed)",
                          field="--planner") from None
    obj: Any = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"'{module}' has no attribute '{attr}'", field="--planner")
        obj = getattr(obj, part)
    return obj


def _module_missing(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is None
    except (ModuleNotFoundError, ValueError):
        return True


@dataclass(frozen=True)
class PlannerSpec:
    """One registered planner.

    Attributes
    ----------
    name
        The name users give (``--planner NAME``).
    entry_point
        ``"module:callable"`` of ``plan(scenario, settings, *, progress) -> PlanResult``.
        A package's entry point (:data:`ENTRY_POINT_GROUP`) may instead name a
        ``PlannerSpec`` (``"module:SPEC"``), to declare its settings and fields; it is read
        when the planner is first used, not when planners are listed.
    description
        One line for ``plan-from-map --list-planners``.
    settings
        ``"module:Class"`` of the planner's own frozen settings dataclass, or ``None``.
    namespace
        Option prefix of those settings (``nlp`` for ``nlp.max_iter``); default ``name``.
    uses_problem
        Whether the planner builds a ``PlanningProblem``, so takes ``problem.*``,
        ``limits.*`` and ``weights.*`` options.
    problem_defaults
        Defaults of problem options for this planner, as option keys
        (``{"limits.clearance_margin": 0.01}``); the user's options override them.
    replans
        Whether the re-plan loop (:func:`planner.pipeline.plan_and_fly`) may plan again with
        the problem's ``limits`` grown when the tracked flight falls short.
    requires
        Importable modules the planner needs; a missing one makes it unavailable.
    ignores
        Option keys of its groups the planner does not use (refused like unknown ones).
    """

    name: str
    entry_point: str
    description: str = ""
    settings: str | None = None
    namespace: str = ""
    uses_problem: bool = False
    problem_defaults: Mapping[str, Any] = field(default_factory=dict)
    replans: bool = False
    requires: tuple[str, ...] = ()
    ignores: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or ":" in self.name:
            raise ConfigError(f"expected a planner name without ':', got {self.name!r}",
                              field="planner.name")
        if not isinstance(self.entry_point, str) or ":" not in self.entry_point:
            raise ConfigError(f"expected 'module:callable', got {self.entry_point!r}",
                              field=f"planner {self.name}.entry_point")
        object.__setattr__(self, "namespace", self.namespace or self.name)
        # a plain dict (copied), so specs and registries pickle for worker processes
        object.__setattr__(self, "problem_defaults", dict(self.problem_defaults))
        object.__setattr__(self, "requires", tuple(self.requires))
        object.__setattr__(self, "ignores", tuple(self.ignores))
        if self.namespace in PROBLEM_GROUPS:
            raise ConfigError(f"'{self.namespace}' is a problem option group",
                              field=f"planner {self.name}.namespace")

    def groups(self) -> dict[str, str]:
        """Option namespace -> ``"module:Class"`` of the dataclass that owns it."""
        out = dict(PROBLEM_GROUPS) if self.uses_problem else {}
        if self.settings is not None:
            out[self.namespace] = self.settings
        return out


@dataclass(frozen=True)
class PlannerSettings:
    """What one planning call is given besides the scenario.

    Attributes
    ----------
    problem
        Overrides of :class:`planner.optimise.problem.PlanningProblem` fields (``knot_spacing``,
        ``limits``, ``weights``, ...), read-only; empty for planners without a problem.
    options
        The planner's own settings dataclass, or ``None``.
    dog
        The dog as it will actually walk (a route, e.g.
        :func:`planner.simulate.closed_loop.walk_dog`), for planners that fly their own
        closed loop and re-plan from the dog as measured (``mpc``); ``None``: as planned.
        Open-loop planners plan for the scenario's route and ignore it.
    """

    problem: Mapping[str, Any] = field(default_factory=dict)
    options: Any = None
    dog: Any = None

    def __post_init__(self) -> None:
        # copied, so the caller's mapping cannot change these settings afterwards
        object.__setattr__(self, "problem", dict(self.problem))

    def problem_for(self, scenario: Any) -> Any:
        """The scenario's :class:`planner.optimise.problem.PlanningProblem` with these
        overrides."""
        from planner.optimise.problem import PlanningProblem

        return PlanningProblem.from_scenario(scenario, **dict(self.problem))

    def with_problem(self, **changes: Any) -> PlannerSettings:
        """A copy with some problem fields replaced (``limits=...``)."""
        return dataclasses.replace(self, problem={**self.problem, **changes})


#: The built-in planners, in the order they are listed.
_BUILTIN: tuple[PlannerSpec, ...] = (
    PlannerSpec("quintic", "planner.optimise.baselines:plan_paper",
                "the paper's phase schedule (the scenario's own, or placed around its gaps), "
                "verified densely"),
    PlannerSpec("fixed-theta", "planner.optimise.baselines:plan_fixed_theta",
                "phase schedule of the narrowest shape with the paper's angles",
                settings="planner.optimise.baselines:BaselineSettings", namespace="baseline"),
    PlannerSpec("nlp", "planner.optimise.nlp:plan_scenario",
                "CasADi/IPOPT optimisation over the whole route",
                settings="planner.optimise.nlp:NLPOptions", uses_problem=True, replans=True,
                requires=("casadi",)),
    PlannerSpec("mpc", "planner.optimise.mpc:plan_scenario",
                "receding-horizon NLP run in closed loop along the route",
                settings="planner.optimise.mpc:MPCSettings", uses_problem=True, replans=True,
                problem_defaults={"problem.knot_spacing": 0.5, "problem.subsamples": 2,
                                  "limits.clearance_margin": 0.02},
                # the loop runs over the whole route; each horizon is [0, mpc.horizon_s]
                # and pins only its first knot, so it cannot honour a pinned end shape
                ignores=("problem.t0", "problem.tf", "problem.final"), requires=("casadi",)),
    PlannerSpec("ompl", "planner.optimise.sampling:plan_scenario",
                "sampling-based peer: OMPL over progress and the design variables",
                settings="planner.optimise.sampling:OMPLSettings", requires=("ompl",)),
)
#: Other names of built-in planners (the benchmark suite's historical key).
_ALIASES: Mapping[str, str] = MappingProxyType({"paper": "quintic"})


class PlannerRegistry:
    """Planner names -> :class:`PlannerSpec`; see the module docstring.

    Parameters
    ----------
    specs
        The planners to start with.
    """

    def __init__(self, specs: Iterable[PlannerSpec] = ()) -> None:
        self._specs: dict[str, PlannerSpec] = {}
        self._aliases: dict[str, str] = {}
        for spec in specs:
            self.register(spec)

    # -- contents ---------------------------------------------------------------------------
    def register(self, spec: PlannerSpec | str, entry_point: str | None = None,
                 **fields_: Any) -> PlannerSpec:
        """Add a planner: a :class:`PlannerSpec`, or its name, entry point and fields.

        Raises
        ------
        ConfigError
            The name is taken.
        """
        if not isinstance(spec, PlannerSpec):
            spec = PlannerSpec(spec, entry_point or "", **fields_)
        if spec.name in self._specs or spec.name in self._aliases:
            raise ConfigError(f"a planner named '{spec.name}' is already registered",
                              field="planner.name")
        self._specs[spec.name] = spec
        return spec

    def alias(self, name: str, target: str) -> None:
        """Let ``name`` stand for the registered planner ``target``."""
        self.spec(target)
        self._aliases[name] = target

    def names(self) -> list[str]:
        """Registered names, in registration order (aliases not included)."""
        return list(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._specs or name in self._aliases

    def spec(self, name: str) -> PlannerSpec:
        """The planner called ``name``; a ``"module:callable"`` is an option-less planner.

        Raises
        ------
        ConfigError
            An unknown name.
        """
        if not isinstance(name, str):
            raise ConfigError(f"expected a planner name, got {type(name).__name__}",
                              field="--planner")
        name = self._aliases.get(name, name)
        spec = self._specs.get(name)
        if spec is not None and spec.settings == _DECLARED_BY_ENTRY_POINT:
            spec = self._specs[name] = _entry_point_spec(spec)
        if spec is not None:
            return spec
        if ":" in name:
            return PlannerSpec(name.replace(":", "."), name, f"user planner {name}")
        raise ConfigError(f"unknown planner '{name}', expected one of "
                          f"{', '.join(self.names())} or module:callable", field="--planner")

    def availability(self, name: str) -> str | None:
        """``None`` when the planner can run here, else why not (one line)."""
        name = self._aliases.get(name, name)
        spec = self._specs.get(name)
        return self._missing(self.spec(name) if spec is None else spec)

    @staticmethod
    def _missing(spec: PlannerSpec) -> str | None:
        """Why ``spec`` cannot run (its modules are looked up, not imported), or ``None``."""
        needed = list(spec.requires) + [spec.entry_point.partition(":")[0]]
        missing = [m for m in needed if _module_missing(m)]
        if missing:
            return f"{', '.join(missing)} not installed"
        return None

    def describe(self) -> dict[str, str]:
        """Name -> one line (with why it is unavailable, if it is)."""
        out = {}
        for name, spec in self._specs.items():
            why = self._missing(spec)
            out[name] = spec.description + ("" if why is None else f" [unavailable: {why}]")
        return out

    # -- use --------------------------------------------------------------------------------
    def resolve(self, name: str) -> Callable[..., Any]:
        """The planner's callable (imported now).

        Raises
        ------
        PlannerError
            The planner is not available here.
        """
        spec = self.spec(name)
        # A registered planner missing a dependency is this build's limit; a module:callable
        # the user gave that cannot be imported is bad input (resolve says which).
        why = self.availability(name) if name in self else None
        if why is not None:
            raise PlannerError(f"the '{spec.name}' planner is not available: {why}")
        fn = resolve(spec.entry_point)
        if not callable(fn):
            raise ConfigError(f"'{spec.entry_point}' is not callable", field="--planner")
        return fn

    def settings(self, name: str, options: Mapping[str, Any] | None = None) -> PlannerSettings:
        """Options -> :class:`PlannerSettings` of planner ``name`` (see the module docstring).

        Raises
        ------
        ConfigError
            An unknown, ambiguous or unused key (naming it), or a bad value.
        """
        spec = self.spec(name)
        return _build_settings(spec, {**_namespaced(spec, spec.problem_defaults),
                                      **_namespaced(spec, options or {})})

    def plan(self, name: str, scenario: Any, settings: PlannerSettings | None = None, *,
             progress: Callable[[str], None] | None = None) -> Any:
        """Run planner ``name`` on ``scenario``; returns its ``PlanResult``."""
        fn = self.resolve(name)
        if settings is None:
            settings = self.settings(name)
        result = fn(scenario, settings, progress=progress or _quiet)
        from planner.results import PlanResult

        if not isinstance(result, PlanResult):
            raise PlannerError(f"the '{self.spec(name).name}' planner returned "
                               f"{type(result).__name__}, not a PlanResult")
        return result


def _quiet(_: str) -> None:
    """Progress sink that says nothing."""


def builtin_registry() -> PlannerRegistry:
    """A fresh registry of the built-in planners and the installed packages' planners."""
    from importlib import metadata

    reg = PlannerRegistry(_BUILTIN)
    for alias, target in _ALIASES.items():
        reg.alias(alias, target)
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in reg:
            dist = getattr(getattr(ep, "dist", None), "name", None)
            # Read on first use (see _entry_point_spec): listing imports nothing.
            reg.register(PlannerSpec(ep.name, ep.value, f"from the package {dist}"
                                     if dist else f"entry point {ep.value}",
                                     settings=_DECLARED_BY_ENTRY_POINT))
    return reg


#: Placeholder ``settings`` of a package's planner whose spec is not read yet.
_DECLARED_BY_ENTRY_POINT = "<declared by the entry point>"


def _entry_point_spec(placeholder: PlannerSpec) -> PlannerSpec:
    """The spec of a package's planner: the ``PlannerSpec`` its entry point names (under the
    entry point's name), or an option-less planner when it names the callable itself."""
    target = resolve(placeholder.entry_point)
    if isinstance(target, PlannerSpec):
        return dataclasses.replace(target, name=placeholder.name,
                                   description=target.description or placeholder.description)
    return dataclasses.replace(placeholder, settings=None)


# ----------------------------------------------------------------------------------------------
# options
# ----------------------------------------------------------------------------------------------
def _init_fields(cls: type) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")}


def _group_fields(spec: PlannerSpec) -> dict[str, set[str]]:
    """Namespace -> option names it owns (the problem's nested groups are their own)."""
    out: dict[str, set[str]] = {}
    for group, target in spec.groups().items():
        names = set(_init_fields(resolve(target)))
        if group == "problem":
            names -= set(_FROM_SCENARIO) | set(_NESTED)
        out[group] = names - {k.partition(".")[2] for k in spec.ignores
                              if k.partition(".")[0] == group}
    return out


def _other_namespaces(spec: PlannerSpec) -> set[str]:
    own = set(spec.groups())
    others = {s.namespace for s in _BUILTIN} | set(PROBLEM_GROUPS)
    return others - own


def _namespaced(spec: PlannerSpec, options: Mapping[str, Any]) -> dict[str, Any]:
    """Every key as ``group.field`` (or ``problem.limits`` for a whole ``Limits``)."""
    fields_ = _group_fields(spec)
    if options and not fields_:
        raise ConfigError(f"the {spec.name} planner takes no options, got "
                          f"{', '.join(sorted(map(str, options)))}", field=OPTIONS_FIELD)
    out: dict[str, Any] = {}
    for key, value in options.items():
        if not isinstance(key, str) or not key:
            raise ConfigError(f"expected an option name, got {key!r}", field=OPTIONS_FIELD)
        head, dot, tail = key.partition(".")
        if key in spec.ignores or f"problem.{key}" in spec.ignores:
            raise ConfigError(f"the {spec.name} planner does not use '{key}'",
                              field=OPTIONS_FIELD)
        if dot:
            if head in fields_:
                if tail not in fields_[head] and not (head == "problem" and tail in _NESTED):
                    known = ", ".join(f"{head}.{n}" for n in sorted(fields_[head]))
                    raise ConfigError(f"unknown planner option '{key}'; known: {known}",
                                      field=OPTIONS_FIELD)
                out[key] = value
                continue
            if head in _other_namespaces(spec):
                raise ConfigError(f"the {spec.name} planner does not use '{key}'",
                                  field=OPTIONS_FIELD)
            raise ConfigError(f"unknown planner option group '{head}' (in '{key}')",
                              field=OPTIONS_FIELD)
        if key in _NESTED and "problem" in fields_:
            out[f"problem.{key}"] = value
            continue
        owners = [g for g, names in fields_.items() if key in names]
        if len(owners) > 1:
            raise ConfigError(f"ambiguous planner option '{key}': give one of "
                              f"{', '.join(f'{g}.{key}' for g in owners)}",
                              field=OPTIONS_FIELD)
        if not owners:
            if key in _FROM_SCENARIO:
                raise ConfigError(f"'{key}' comes from the scenario, not from an option",
                                  field=OPTIONS_FIELD)
            known = sorted(f"{g}.{n}" for g, names in fields_.items() for n in names)
            raise ConfigError(f"unknown planner option '{key}'; known: " + ", ".join(known),
                              field=OPTIONS_FIELD)
        out[f"{owners[0]}.{key}"] = value
    return out


def _build_settings(spec: PlannerSpec, options: Mapping[str, Any]) -> PlannerSettings:
    groups: dict[str, dict[str, Any]] = {}
    for key, value in options.items():
        head, _, tail = key.partition(".")
        groups.setdefault(head, {})[tail] = value
    problem = dict(groups.pop("problem", {}))
    for nested in _NESTED:
        values = groups.pop(nested, None)
        if values is None and not spec.uses_problem:
            continue
        given = problem.get(nested)
        if values and given is not None:
            raise ConfigError(f"give '{nested}' or '{nested}.*' options, not both",
                              field=OPTIONS_FIELD)
        if given is None:
            problem[nested] = resolve(PROBLEM_GROUPS[nested])(**(values or {}))
    options_obj = None
    if spec.settings is not None:
        options_obj = resolve(spec.settings)(**groups.pop(spec.namespace, {}))
    if groups:  # cannot happen after _namespaced; kept so a new group cannot slip through
        raise ConfigError(f"unused planner options {sorted(groups)}", field=OPTIONS_FIELD)
    return PlannerSettings(problem=problem, options=options_obj)


# ----------------------------------------------------------------------------------------------
# helpers for planners
# ----------------------------------------------------------------------------------------------
#: Sample spacing of the desired trajectory that planners verify and the pipeline writes, s
#: (the contract allows at most 0.05 s).
DESIRED_DT_S = 0.02


def violations_reason(report: Any, what: str) -> str:
    """One sentence: ``what`` is not safe, and the first violation of ``report``."""
    v = list(getattr(report, "violations", ()) or ())
    if not v:
        return f"{what} did not pass verification"
    first = v[0]
    if isinstance(first, Mapping):
        first = "; ".join(f"{k}={first[k]}" for k in first)
    more = f" (and {len(v) - 1} more)" if len(v) > 1 else ""
    return f"{what} is not safe: {first}{more}"


def verified_result(scenario: Any, plan: Any, *, planner: str, t_start: float,
                    t_knots: Any = None, knots: Any = None, what: str = "the plan",
                    stats: Mapping[str, Any] | None = None) -> Any:
    """``plan`` checked densely on the desired motion, as a ``PlanResult``.

    ``success`` (and ``status`` ``ok``, else ``infeasible`` with the first violation as the
    reason) is the verdict of :func:`planner.verification.checks.verify_desired` on the plan
    sampled every :data:`DESIRED_DT_S`; ``solve_time_s`` counts from ``t_start``
    (``time.perf_counter()``).
    """
    import time

    import numpy as np

    from planner.model.smoothing import desired_trajectory
    from planner.results import PlanResult
    from planner.verification.checks import verify_desired

    desired = desired_trajectory(scenario.team, plan, scenario.route, dt=DESIRED_DT_S)
    report = verify_desired(scenario.team, scenario.scene, desired)
    ok = bool(report.ok)
    return PlanResult(success=ok, status="ok" if ok else "infeasible", planner=planner,
                      plan=plan, t_knots=np.zeros(0) if t_knots is None else t_knots,
                      knots=np.zeros((0, 5)) if knots is None else knots,
                      solve_time_s=time.perf_counter() - t_start,
                      reason="" if ok else violations_reason(report, what),
                      stats={**(stats or {}), "verified_samples": int(desired.t.size)})
