"""The planner registry: listing, availability, options reaching their owner, user planners.

``plan_rigid`` below is a user's planner as a package would ship it: it holds the team's
reference shape along the whole route (a rigid formation), verified densely. Through the
registry it runs like the built-in planners, in the library, the command and the suite.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from importlib import metadata

import numpy as np
import pytest

from planner import cli, pipeline
from planner.errors import ConfigError, PlannerError
from planner.planners import (
    ENTRY_POINT_GROUP,
    PlannerRegistry,
    PlannerSettings,
    PlannerSpec,
    builtin_registry,
    verified_result,
)
from planner.results import PlanResult


@dataclasses.dataclass(frozen=True)
class RigidSettings:
    """The user planner's own settings."""

    l2: float = 1.0
    """Held l2, m (the reference shape's by default)."""


class _Hold:
    """A constant formation (a :class:`planner.results.FormationPlan`)."""

    def __init__(self, design: np.ndarray, tf: float) -> None:
        self.design, self.t0, self.tf = design, 0.0, tf

    def sample(self, t):
        from planner.model.formation import FormationSample

        t = np.atleast_1d(np.asarray(t, float))
        return FormationSample(t=t, values=np.tile(self.design, (t.size, 1)),
                               rates=np.zeros((t.size, 5)), accels=np.zeros((t.size, 5)))


def plan_rigid(scenario, settings, *, progress):
    """A user planner: the reference shape throughout (``l2`` from its settings)."""
    import time

    progress("holding the reference shape")
    design = scenario.team.reference_design()
    if settings.options is not None:
        design[0] = settings.options.l2
    return verified_result(scenario, _Hold(design, float(scenario.route.duration)),
                           planner="rigid", t_start=time.perf_counter(), what="the rigid team")


def _user_registry() -> PlannerRegistry:
    reg = builtin_registry()
    reg.register(PlannerSpec("rigid", f"{__name__}:plan_rigid", "the team held rigid",
                             settings=f"{__name__}:RigidSettings"))
    return reg


def test_listing_planners_imports_none_of_them():
    code = ("import sys; from planner.planners import builtin_registry; "
            "builtin_registry().describe(); "
            "print(sorted(m for m in sys.modules if m.startswith('planner.optimise') "
            "or m in ('casadi', 'ompl')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "['planner.optimise']"


def test_list_planners_prints_each_with_its_availability(capsys, monkeypatch):
    monkeypatch.setattr("planner.planners._module_missing", lambda name: name == "ompl")
    assert cli.main(["--list-planners"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [line.split()[0] for line in lines]
    assert names == ["quintic", "fixed-theta", "nlp", "mpc", "ompl"]
    assert "(default)" in lines[2]
    assert lines[4].endswith("[unavailable: ompl not installed]")
    with pytest.raises(PlannerError, match="the 'ompl' planner is not available: ompl not "
                                           "installed"):
        builtin_registry().resolve("ompl")


@pytest.mark.parametrize(("options", "match"), [
    ({"mpc.horizon_s": 4.0}, r"the nlp planner does not use 'mpc.horizon_s'"),
    ({"horizon_s": 4.0}, r"unknown planner option 'horizon_s'; known: limits\."),
    ({"nlp.max_itr": 4},
     r"unknown planner option 'nlp.max_itr'; known: nlp.dense_subsamples, nlp.fence_rows, "
     r"nlp.first_subsamples, nlp.first_try_width_ratio, nlp.hessian"),
    ({"limit.margin": 0.1}, r"unknown planner option group 'limit'"),
    ({"team": 1}, r"'team' comes from the scenario"),
])
def test_options_the_nlp_does_not_own_are_refused(options, match):
    with pytest.raises(ConfigError, match=match):
        builtin_registry().settings("nlp", options)


@pytest.mark.parametrize("key", ["problem.tf", "tf", "t0", "nlp.max_iter", "ompl.seed",
                                 "problem.final", "final"])
def test_options_the_mpc_would_ignore_are_refused(key):
    with pytest.raises(ConfigError, match=f"the mpc planner does not use '{key}'"):
        builtin_registry().settings("mpc", {key: 1})


def test_ambiguous_bare_keys_name_the_namespaced_ones():
    reg = PlannerRegistry([PlannerSpec("two", "x:y", uses_problem=True,
                                       settings=f"{__name__}:ClashSettings")])
    with pytest.raises(ConfigError, match=r"ambiguous planner option 'knot_spacing': give one "
                                          r"of problem.knot_spacing, two.knot_spacing"):
        reg.settings("two", {"knot_spacing": 1.0})
    assert reg.settings("two", {"two.knot_spacing": 1.0}).options.knot_spacing == 1.0


@dataclasses.dataclass(frozen=True)
class ClashSettings:
    knot_spacing: float = 0.1


def _changed(value):
    """A valid value different from a field's default."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return 0.01 if value == 0.0 else round(0.9 * value, 6)
    if value == ():  # nlp.ipopt: IPOPT's own options, kept as sorted (name, value) pairs
        return {"mu_oracle": "probing"}
    return {"ipopt": "sqpmethod", "exact": "limited-memory", "RRTConnect": "RRT",
            "nlp": "rti", "rti": "nlp", "needed": "always", "linear": "harmonic"}[value]


def _documented_options():
    reg = builtin_registry()
    out = []
    for name in reg.names():
        spec = reg.spec(name)
        from planner.planners import _group_fields, resolve

        for group, fields_ in _group_fields(spec).items():
            cls = resolve(spec.groups()[group])
            defaults = {f.name: f.default for f in dataclasses.fields(cls)}
            for field_ in sorted(fields_):
                if defaults.get(field_) in (None, dataclasses.MISSING):
                    continue  # t0/tf/initial: no scalar default to change
                out.append((name, group, field_, defaults[field_]))
    return out


@pytest.mark.parametrize(("planner", "group", "field_", "default"), _documented_options())
def test_every_option_lands_in_the_dataclass_that_owns_it(planner, group, field_, default,
                                                          mixed):
    value = _changed(default)
    settings = builtin_registry().settings(planner, {f"{group}.{field_}": value})
    if group == "problem":
        built = settings.problem_for(mixed)
        assert getattr(built, field_) == value
    elif group in ("limits", "weights"):
        assert getattr(settings.problem_for(mixed), group) == dataclasses.replace(
            getattr(builtin_registry().settings(planner).problem_for(mixed), group),
            **{field_: value})
    else:
        got = getattr(settings.options, field_)
        assert (dict(got) if isinstance(value, dict) else got) == value
        assert settings.options != builtin_registry().settings(planner).options


@pytest.fixture(scope="module")
def mixed():
    return pipeline.load("paper-mixed-v0")


def test_mpc_defaults_are_its_problem_defaults_and_options_override_them(mixed):
    default = builtin_registry().settings("mpc").problem_for(mixed)
    assert (default.knot_spacing, default.subsamples, default.limits.clearance_margin) == \
        (0.5, 2, 0.02)
    given = builtin_registry().settings("mpc", {"limits.margin": 0.02}).problem_for(mixed)
    assert given.limits.margin == 0.02 and given.limits.clearance_margin == 0.02
    nlp = builtin_registry().settings("nlp").problem_for(mixed)
    assert nlp.limits.clearance_margin == 0.005


def test_mpc_command_builds_the_horizon_it_is_given(tmp_path, monkeypatch):
    """``-O problem.knot_spacing=1.0`` reaches the MPC: its horizon NLP has 6 knots, not 11."""
    from planner.optimise import mpc

    built = []

    def build_only(problem, settings=None, **_):
        ctl = mpc.MPCController(problem, settings)
        built.append((ctl.tr.n_knots, ctl.horizon.limits.clearance_margin))
        return PlanResult(success=False, status="infeasible", planner="mpc", plan=None,
                          reason="built only")

    monkeypatch.setattr(mpc, "simulate", build_only)
    base = ["paper-mixed-v0", "--planner", "mpc", "--no-plots", "--quiet"]
    assert cli.main(base + ["--out", str(tmp_path / "a")]) == 3
    assert cli.main(base + ["-O", "problem.knot_spacing=1.0", "-O",
                            "limits.clearance_margin=0.03", "--out", str(tmp_path / "b")]) == 3
    assert built == [(11, 0.02), (6, 0.03)]


def test_an_unknown_option_is_one_line_exit_2_before_any_work(tmp_path, capsys):
    out = tmp_path / "plan"
    assert cli.main(["--planner", "mpc", "-O", "mpc.horizon=4", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("plan-from-map: error: -O (planner options): unknown planner option "
                          "'mpc.horizon'; known: mpc.accept_tol")
    assert len(err.splitlines()) == 1 and not out.exists()  # no progress line, nothing written


def test_a_registered_user_planner_runs_through_the_library(mixed):
    reg = _user_registry()
    assert "rigid" in reg.names() and reg.availability("rigid") is None
    result = pipeline.plan(mixed, "rigid", registry=reg)
    # the rigid team does not fit the mixed scenario's 2.2 m passage: verified, not safe
    assert (result.success, result.status, result.planner) == (False, "infeasible", "rigid")
    assert "the rigid team is not safe" in result.reason
    with pytest.raises(ConfigError, match=r"unknown planner option 'l3'; known: rigid.l2"):
        pipeline.plan(mixed, "rigid", registry=reg, l3=0.9)
    with pytest.raises(ConfigError, match="a planner named 'rigid' is already registered"):
        reg.register("rigid", f"{__name__}:plan_rigid")


def test_a_user_planner_runs_through_the_command(tmp_path, capsys):
    out = tmp_path / "plan"
    code = cli.main(["narrow-gap-v0", "--planner", f"{__name__}:plan_rigid", "--out", str(out),
                     "--no-plots", "--quiet"])
    report = json.loads((out / "report.json").read_text())
    # narrow-gap-v0's gap is too narrow for the rigid team: exit 3 with the reason
    assert code == 3 and report["status"] == "infeasible"
    assert report["planner"] == f"{__name__}:plan_rigid"
    assert "the rigid team is not safe" in report["reason"]
    assert cli.main(["--planner", "no_such_module:plan", "--out", str(tmp_path / "x")]) == 2
    assert "cannot import 'no_such_module'" in capsys.readouterr().err


RIGID = PlannerSpec("ignored", f"{__name__}:plan_rigid", "the team held rigid",
                    settings=f"{__name__}:RigidSettings", namespace="rigid")


def test_a_planner_declared_by_an_installed_package_is_registered(monkeypatch, mixed):
    eps = [metadata.EntryPoint(name="rigid", value=f"{__name__}:RIGID", group=ENTRY_POINT_GROUP),
           metadata.EntryPoint(name="bare", value=f"{__name__}:plan_rigid",
                               group=ENTRY_POINT_GROUP)]
    real = metadata.entry_points
    monkeypatch.setattr(metadata, "entry_points", lambda **kw: (
        eps if kw.get("group") == ENTRY_POINT_GROUP else real(**kw)))
    reg = builtin_registry()
    assert reg.names()[-2:] == ["rigid", "bare"]
    assert reg.describe()["bare"] == "entry point test_planners:plan_rigid"
    # the spec the entry point names, read on first use: its settings are the planner's options
    assert reg.spec("rigid").settings == f"{__name__}:RigidSettings"
    assert reg.settings("rigid", {"l2": 0.9}).options == RigidSettings(l2=0.9)
    assert reg.resolve("rigid") is plan_rigid and reg.resolve("bare") is plan_rigid
    # a bare callable takes no options
    with pytest.raises(ConfigError, match="the bare planner takes no options, got l2"):
        reg.settings("bare", {"l2": 0.9})
    assert pipeline.plan(mixed, "bare", registry=reg).planner == "rigid"


def test_a_user_planner_runs_through_the_suite():
    from benchmarks import suite

    reg = _user_registry()
    job = {"id": "t/w=3.0/rigid", "family": "narrow-gap-centred", "case_id": "w=3.0",
           "scenario": "narrow-gap-v0", "params": {"width": 3.0, "route_length": 12.0},
           "width_m": 3.0, "offset_m": 0.0, "x_value": 3.0, "planner": "rigid", "repeats": 1,
           "ompl_budget_s": 1.0, "tracker": "px4", "seed": 0, "registry": reg}
    rec = suite.run_job(job)
    # a 3 m gap lets the rigid team through: verified on the desired and the tracked motion
    assert rec["status"] == "ok" and rec["success"] and rec["planner_claimed_success"]
    assert rec["verified_tracked"] and rec["replans"] == 0
    config = suite.SuiteConfig(planners=("rigid", "paper"), registry=reg)
    assert config.planners == ("rigid", "paper")
    with pytest.raises(ConfigError, match="--planners: unknown planner 'rigid'"):
        suite.SuiteConfig(planners=("rigid",))


def test_settings_cannot_be_changed_through_the_mapping_given():
    given = {"knot_spacing": 1.0}
    s = PlannerSettings(problem=given)
    given["knot_spacing"] = 2.0
    assert s.problem["knot_spacing"] == 1.0
    assert s.with_problem(limits=None).problem == {"knot_spacing": 1.0, "limits": None}
