"""Formation planning for a quadcopter team that encloses and follows a quadruped.

The public API, imported lazily so that ``import planner`` stays fast (CasADi, FCL and
matplotlib load only when a function that needs them is first used)::

    import planner
    scenario = planner.load("paper-mixed-v0")
    result = planner.plan(scenario, planner="quintic")
    desired = planner.desired_trajectory(scenario, result)
    tracked = planner.track(desired, scenario.team, controller="px4")
    report = planner.verify(scenario.team, scenario.scene, desired, tracked)
    planner.export_px4(desired, "flight/px4")

    outcome = planner.run("paper-mixed-v0", "plan-out")   # everything plan-from-map does

See :mod:`planner.pipeline` for the entry points and :mod:`planner.cli` for the command.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

# Public name -> module that defines it. Resolved on first attribute access (PEP 562).
_EXPORTS: Mapping[str, str] = MappingProxyType({
    "load": "planner.pipeline",
    "plan": "planner.pipeline",
    "desired_trajectory": "planner.pipeline",
    "track": "planner.pipeline",
    "verify": "planner.pipeline",
    "run": "planner.pipeline",
    "RunOutcome": "planner.pipeline",
    "DEFAULT_SCENARIO": "planner.pipeline",
    "DEFAULT_PLANNER": "planner.pipeline",
    "export_px4": "planner.io.export",
    "export_crazyswarm": "planner.io.export",
    "export_local": "planner.io.export",
    "Team": "planner.model.formation",
    "FormationSample": "planner.model.formation",
    "AgentMotion": "planner.model.formation",
    "disturbances_for": "planner.pipeline",
    "PlanResult": "planner.results",
    "ClosedLoop": "planner.results",
    "PlannerRegistry": "planner.planners",
    "PlannerSpec": "planner.planners",
    "PlannerSettings": "planner.planners",
    "plan_and_fly": "planner.pipeline",
    "DesiredTrajectory": "planner.model.smoothing",
    "TrackedTrajectory": "planner.simulate.closed_loop",
    "Disturbances": "planner.simulate.disturbances",
    "Report": "planner.verification.checks",
    "export_all": "planner.io.export",
    "PhaseSchedule": "planner.model.schedule",
    "Phase": "planner.model.schedule",
    "PlannerError": "planner.errors",
    "InputError": "planner.errors",
    "SceneError": "planner.errors",
    "ConfigError": "planner.errors",
    "InfeasibleError": "planner.errors",
    "SolverError": "planner.errors",
})

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'planner' has no attribute '{name}'")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
