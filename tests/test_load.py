"""``planner.pipeline.load``: the one resolver of "registered name or file", and the registry."""

from __future__ import annotations

import subprocess
import sys

import pytest

import environments.routes
import environments.scene
from environments.registry import Registry, builtin_registry
from environments.scenario import Scenario
from planner import pipeline
from planner.errors import ConfigError, InputError, SceneError
from planner.model.formation import Team


def _free_scenario(team: Team | dict | None = None, length: float = 2.0) -> Scenario:
    from environments.routes import StraightRoute

    team = team if isinstance(team, Team) else Team.from_mapping(team)
    return Scenario(name="free-v0", scene=None, route=StraightRoute(length=length), team=team)


def test_registered_name_and_team_override():
    sc = pipeline.load("narrow-gap-v0", team={"l0": 1.2})
    assert sc.name == "narrow-gap-v0" and sc.team.l0 == 1.2
    assert pipeline.load("narrow-gap-v0", team=Team(r_drone=0.2)).team.r_drone == 0.2
    with pytest.raises(SceneError, match="narow-gap-v0: no such file or registered scenario; "
                                         "did you mean 'narrow-gap-v0'"):
        pipeline.load("narow-gap-v0")


def test_registered_scenario_is_built_once_per_call(monkeypatch):
    loads, routes = [], []
    real_load, real_plan = environments.scene.load, environments.routes.plan_route
    monkeypatch.setattr(environments.scene, "load",
                        lambda *a, **k: loads.append(a) or real_load(*a, **k))
    monkeypatch.setattr(environments.routes, "plan_route",
                        lambda *a, **k: routes.append(a) or real_plan(*a, **k))
    sc = pipeline.load("depot-v0", team={"clearance": 0.12})
    assert sc.team.clearance == 0.12 and sc.name == "depot-v0"
    assert sc.description == builtin_registry().describe()["depot-v0"]
    assert (len(loads), len(routes)) == (1, 1)  # the depot map read and its route planned once


def test_one_team_rule_for_files_and_registered_names(tmp_path):
    # A mapping overrides fields of the scenario's own team, whichever way it was named.
    path = tmp_path / "s.yaml"
    path.write_text("team: {clearance: 0.2}\nquadruped: {waypoints: [[0, 0], [3, 0]]}\n")
    sc = pipeline.load(path, team={"r_drone": 0.2})
    assert (sc.team.clearance, sc.team.r_drone) == (0.2, 0.2)
    team_file = tmp_path / "team.yaml"
    team_file.write_text("team: {r_drone: 0.2}\n")
    assert pipeline.load(path, team=team_file).team.clearance == 0.2
    mixed = pipeline.load("paper-mixed-v0", team=team_file)
    assert (mixed.team.r_drone, mixed.team.clearance) == (0.2, Team().clearance)
    # A Team replaces the scenario's team.
    assert pipeline.load(path, team=Team()).team.clearance == Team().clearance
    team_file.write_text("team: {r_dron: 0.2}\n")
    with pytest.raises(ConfigError, match=r"team.yaml: team.r_dron: unknown team parameter"):
        pipeline.load("paper-mixed-v0", team=team_file)


def test_entry_points_are_resolved_only_when_built():
    reg = Registry()
    reg.register("missing-v0", "no_such_package.module:factory", "never built")
    assert reg.describe() == {"missing-v0": "never built"}
    with pytest.raises(InputError, match="missing-v0': cannot resolve entry point "
                                         "'no_such_package.module:factory'"):
        reg.make("missing-v0")
    reg.register("free-v0", f"{__name__}:_free_scenario")
    assert reg.make("free-v0", length=3.0).route.length == 3.0
    reg.register("callable-v0", _free_scenario, "free space")
    built = reg.make("callable-v0", team={"l0": 1.1})
    assert (built.team.l0, built.description) == (1.1, "free space")  # filled from the entry
    with pytest.raises(InputError, match="entry point must be 'module:callable'"):
        reg.register("bad-v0", "environments.generators.narrow_gap")


def test_listing_scenarios_imports_none_of_them():
    code = ("import sys; from environments.registry import builtin_registry; "
            "r = builtin_registry(); r.describe(); 'depot-v0' in r; "
            "print(sorted(m for m in sys.modules if m.startswith('environments')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert "environments.generators" not in out and "environments.scene" not in out
    assert "environments.registry" in out  # the probe itself ran
    assert set(builtin_registry().names()) >= {"depot-v0", "paper-mixed-v0"}


def test_check_scene_resolves_names_through_pipeline_load():
    from environments.checker import check_scene

    assert check_scene("paper-mixed-v0") == []
    (problem,) = check_scene("paper-mixd-v0")
    assert "does not load" in problem and "did you mean 'paper-mixed-v0'" in problem
