"""Library entry points: load, plan, desired_trajectory, track, verify, run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner import pipeline
from planner.errors import ConfigError, InputError, PlannerError
from planner.model.formation import Team
from planner.results import PlanResult


@pytest.fixture(scope="module")
def mixed():
    return pipeline.load("paper-mixed-v0")


def test_load_defaults_to_the_paper_mixed_run():
    scenario = pipeline.load()
    assert scenario.name == pipeline.DEFAULT_SCENARIO == "paper-mixed-v0"
    assert scenario.team == Team()
    assert scenario.baseline is not None  # the paper's Table II schedule


def test_team_override_reaches_the_scenario_and_its_baseline():
    scenario = pipeline.load("paper-mixed-v0", team={"lambda_min": 0.4, "l0": 1.3, "l1_0": 1.3})
    assert scenario.team.lambda_min == 0.4
    # d_sep stays derived from the new lambda_min and l0 (DESIGN.md section 2).
    assert scenario.team.d_sep == pytest.approx(0.4 * math.sqrt(3.0) * 1.3)
    # The factory built the schedule from the overridden team: it starts at l0 = 1.3.
    np.testing.assert_allclose(scenario.baseline.initial[:2], [1.3, 1.3])


def test_team_file_errors_name_file_and_field(tmp_path):
    bad = tmp_path / "team.yaml"
    bad.write_text("team:\n  lamda_min: 0.4\n")
    with pytest.raises(ConfigError, match=r"team.yaml: team.lamda_min: unknown team parameter "
                                          r"'lamda_min'; did you mean 'lambda_min'\?"):
        pipeline.load("paper-mixed-v0", team=bad)
    negative = tmp_path / "neg.yaml"
    negative.write_text("r_drone: -0.1\n")
    with pytest.raises(ConfigError, match=r"neg.yaml: team.r_drone: must be > 0"):
        pipeline.resolve_team(negative)
    broken = tmp_path / "broken.yaml"
    broken.write_text("l0: [1.0\n")
    with pytest.raises(ConfigError, match=r"broken.yaml: --team: invalid YAML at line \d+"):
        pipeline.resolve_team(broken)
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"list.yaml: team: expected a mapping of team "
                                          r"parameters, got list"):
        pipeline.resolve_team(listed)
    with pytest.raises(ConfigError, match=r"missing.yaml: --team: no such file"):
        pipeline.resolve_team(tmp_path / "missing.yaml")


def test_team_file_applies_on_top_of_the_base_team(tmp_path):
    path = tmp_path / "team.yaml"
    path.write_text("clearance: 0.2\n")
    team = pipeline.resolve_team(path, base=Team(r_drone=0.2))
    assert (team.clearance, team.r_drone) == (0.2, 0.2)


def test_registered_scenarios_refuse_route_options():
    with pytest.raises(InputError, match=r"--start/--goal/--waypoints: 'paper-mixed-v0' is a "
                                         r"registered scenario with its own route"):
        pipeline.load("paper-mixed-v0", start=(0.0, 0.0), goal=(5.0, 0.0))
    with pytest.raises(InputError, match=r"--speed: 'paper-mixed-v0' is a registered"):
        pipeline.load("paper-mixed-v0", speed=0.5)


def test_quintic_plan_is_the_papers_schedule_and_is_verified(mixed):
    result = pipeline.plan(mixed, "quintic")
    assert isinstance(result, PlanResult)
    assert (result.success, result.status, result.planner) == (True, "ok", "quintic")
    np.testing.assert_allclose(result.t_knots, [0.0, 15.0, 25.0, 35.0])
    np.testing.assert_allclose(result.knots[:, :2], [[1.25, 1.25], [0.5, 0.7], [0.5, 0.7],
                                                     [1.25, 1.25]])
    assert result.stats["verified_samples"] == 1751  # 35 s every 0.02 s


def test_quintic_plan_that_breaks_lambda_min_is_infeasible():
    # The paper's phase-2 shape has lambda2 = 0.390 (DESIGN.md section 2): below 0.4.
    scenario = pipeline.load("paper-mixed-v0", team={"lambda_min": 0.4})
    result = pipeline.plan(scenario, "quintic")
    assert (result.success, result.status) == (False, "infeasible")
    assert "lambda2" in result.reason and "the quintic schedule is not safe" in result.reason


def test_plan_rejects_unknown_planners_and_options(mixed):
    with pytest.raises(ConfigError, match=r"--planner: unknown planner 'rrt', expected one of "
                                          r"quintic, fixed-theta, nlp, mpc, ompl or "
                                          r"module:callable"):
        pipeline.plan(mixed, "rrt")
    with pytest.raises(ConfigError, match="the quintic planner takes no options, got knots"):
        pipeline.plan(mixed, "quintic", knots=3)


def test_nlp_options_are_checked_before_solving(mixed):
    with pytest.raises(ConfigError, match=r"unknown planner option 'knot_spasing'; known: "):
        pipeline.plan(mixed, "nlp", knot_spasing=1.0)
    with pytest.raises(ConfigError, match="'route' comes from the scenario"):
        pipeline.plan(mixed, "nlp", route=None)


def test_desired_trajectory_checks_its_inputs(mixed):
    result = pipeline.plan(mixed, "quintic")
    with pytest.raises(ConfigError, match=r"dt: must be in \(0, 0.05\] s, got 0.1"):
        pipeline.desired_trajectory(mixed, result, dt=0.1)
    empty = PlanResult(success=False, status="failed", planner="nlp", plan=None,
                       reason="IPOPT diverged")
    with pytest.raises(PlannerError, match="the nlp planner produced no plan: IPOPT diverged"):
        pipeline.desired_trajectory(mixed, empty)


def test_desired_trajectory_follows_the_schedule(mixed):
    desired = pipeline.desired_trajectory(mixed, pipeline.plan(mixed, "quintic"))
    assert float(np.max(np.diff(desired.t))) <= 0.02 + 1e-12
    k = int(np.searchsorted(desired.t, 20.0))
    np.testing.assert_allclose(desired.formation.values[k, :2], [0.5, 0.7], atol=1e-12)
    # Agent 2 at s_2 = l2 (cos theta2, sin theta2) from the dog, which walks along x at 0.3 m/s.
    dog_x = 0.3 * desired.t[k]
    theta2 = Team().theta2_0
    np.testing.assert_allclose(desired.motion.positions[k, 1],
                               [dog_x + 0.5 * math.cos(theta2), 0.5 * math.sin(theta2), 1.5],
                               atol=1e-9)


def test_track_rejects_unknown_trackers(mixed):
    desired = pipeline.desired_trajectory(mixed, pipeline.plan(mixed, "quintic"))
    with pytest.raises(ConfigError, match=r"--tracker: unknown tracker 'pid', expected one of "
                                          r"px4, mpc"):
        pipeline.track(desired, mixed.team, "pid")


def test_exit_codes_follow_the_status():
    assert [pipeline.exit_code_for(s) for s in ("ok", "infeasible", "failed")] == [0, 3, 1]


def test_run_writes_an_unsafe_plan_only_as_unverified(tmp_path):
    out = tmp_path / "plan"
    outcome = pipeline.run("paper-mixed-v0", out, planner="quintic", plots=False,
                           team={"lambda_min": 0.4}, export="px4")
    assert (outcome.status, outcome.exit_code) == ("infeasible", 3)
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "infeasible" and "lambda2" in report["reason"]
    assert report["min_lambda2"] == pytest.approx(0.390, abs=1e-3)
    assert any(v["kind"] == "lambda2" for v in report["violations"])
    # No file at a contract path claims success; the unverified motion is kept aside.
    assert not (out / "trajectory.csv").exists() and not (out / "tracked.csv").exists()
    assert (out / "unverified" / "trajectory.csv").is_file()
    assert not (out / "export").exists()
    assert report["exports"] == {"skipped": "the plan is not verified"}


def test_run_rejects_bad_options_before_writing(tmp_path):
    out = tmp_path / "plan"
    with pytest.raises(InputError, match=r"--export: unknown export format 'px5'"):
        pipeline.run("paper-mixed-v0", out, export="px5")
    with pytest.raises(ConfigError, match=r"--tracker: unknown tracker"):
        pipeline.run("paper-mixed-v0", out, tracker="pid")
    for seed in (-1, 2**32, 1.5, True):
        with pytest.raises(ConfigError, match=r"--seed: must be an integer in \[0, 4294967295\]"):
            pipeline.run("paper-mixed-v0", out, planner="quintic", disturbances="lab", seed=seed)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_figure_that_cannot_be_drawn_keeps_the_verified_plan(tmp_path, monkeypatch):
    """matplotlib failing (as it does for a title too long for any image) costs the figures, not
    the plan: exit 0, the trajectories and report written, one PlannerWarning, no figure kept."""
    from planner.errors import PlannerWarning
    from planner.io import plots

    def broken(folder, *args, **kwargs):
        Path(folder).mkdir(parents=True, exist_ok=True)
        (Path(folder) / "half.png").write_bytes(b"\x89PNG")
        raise ValueError("Image size of 70000x400 pixels is too large")

    monkeypatch.setattr(plots, "write_figures", broken)
    out = tmp_path / "plan"
    with pytest.warns(PlannerWarning, match=r"figures could not be drawn \(ValueError: Image size"):
        outcome = pipeline.run("paper-mixed-v0", out, planner="quintic")
    assert (outcome.status, outcome.exit_code) == ("ok", 0)
    assert (out / "trajectory.csv").is_file() and (out / "tracked.csv").is_file()
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok" and report["figures"] == []
    assert report["figures_error"].startswith("ValueError: Image size")
    assert not (out / "plots").exists()


def test_ok_needs_the_tracked_flight_to_pass_too(tmp_path):
    """Drones limited to 0.05 m/s^2 cannot catch up with a dog that starts at 0.3 m/s.

    The desired motion stays within the limit (its largest acceleration is 0.043 m/s^2), so the
    plan itself verifies; the tracked flight lags by most of a metre and breaks the enclosure.
    """
    out = tmp_path / "plan"
    outcome = pipeline.run("paper-mixed-v0", out, planner="quintic", plots=False,
                           team={"a_max": 0.05})
    assert (outcome.status, outcome.exit_code) == ("infeasible", 3)
    report = outcome.report
    assert report["plan"]["status"] == "ok"
    assert report["violations"] and {v["trajectory"] for v in report["violations"]} == {
        "tracked"}
    assert report["max_tracking_error_m"] > 0.5
    assert report["reason"].startswith("the px4-tracked quintic plan is not safe: tracked ")
    assert (out / "unverified" / "tracked.csv").is_file() and not (out / "tracked.csv").exists()


def test_disturbances_by_name():
    assert pipeline.disturbances_for("none") is None
    lab = pipeline.disturbances_for("lab")
    assert lab.delay_steps == 2 and lab.position_noise_m > 0.0
    assert pipeline.disturbances_for(lab) is lab and lab.dog is None
    dog = pipeline.disturbances_for("dog")
    assert dog.dog is not None and dog.delay_steps == 0 and dog.position_noise_m == 0.0
    both = pipeline.disturbances_for("lab+dog")
    assert both.dog == dog.dog and both.delay_steps == 2
    with pytest.raises(ConfigError, match=r"--disturbances: unknown disturbances 'storm'"):
        pipeline.disturbances_for("storm")


def _fresh_python(code: str) -> list[str]:
    """The lines ``code`` prints in a fresh interpreter at the repository root (it must exit
    0): what it imports is then its own doing, not the test session's."""
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).resolve().parent.parent)
    assert run.returncode == 0, run.stderr
    return run.stdout.splitlines()


def test_import_planner_is_light():
    """The public names resolve lazily: importing the package loads no heavy library."""
    lines = _fresh_python(
        "import sys, planner; heavy = [m for m in ('casadi', 'matplotlib', 'fcl', "
        "'trimesh', 'osqp') if m in sys.modules]; print(heavy); "
        "print(planner.run.__module__, planner.export_px4.__module__)")
    assert lines[0] == "[]"
    assert lines[1] == "planner.pipeline planner.io.export.px4"
    with pytest.raises(AttributeError, match="module 'planner' has no attribute 'nope'"):
        import planner

        planner.nope  # noqa: B018


def test_the_pipeline_imports_no_exporter_until_one_is_asked_for():
    """A run that exports nothing does not import rosbags, the MCAP writer or the exporters
    (about 0.2 s of every plan-from-map); asking for one imports it."""
    assert _fresh_python(
        "import sys, planner.pipeline; loaded = lambda: sorted(m for m in sys.modules "
        "if m.startswith(('rosbags', 'mcap', 'planner.io.export.'))); print(loaded()); "
        "from planner.io.export import export_px4; print(export_px4.__module__ in loaded())"
    ) == ["[]", "True"]


def test_a_diverged_simulation_is_reported_as_failed(tmp_path, monkeypatch):
    import planner.simulate.closed_loop
    from planner.errors import SolverError

    def diverge(*args, **kwargs):
        raise SolverError("non-finite state at t = 3.20 s")

    monkeypatch.setattr(planner.simulate.closed_loop, "track", diverge)
    out = tmp_path / "plan"
    outcome = pipeline.run("paper-mixed-v0", out, planner="quintic", plots=False)
    assert (outcome.status, outcome.exit_code) == ("failed", 1)
    report = json.loads((out / "report.json").read_text())
    assert report["reason"] == "the px4 tracker diverged: non-finite state at t = 3.20 s"
    assert report["max_tracking_error_m"] is None and report["tracker"] is None
    assert report["tracker_feedforward"] is None
    assert (out / "unverified" / "trajectory.csv").is_file()
    assert not (out / "trajectory.csv").exists()


def test_every_public_name_resolves():
    import planner

    for name in planner.__all__:
        assert getattr(planner, name) is not None, name
    assert planner.run is pipeline.run and planner.DEFAULT_PLANNER == pipeline.DEFAULT_PLANNER


def test_dotted_planner_options_build_the_nested_settings(mixed):
    from planner.optimise.nlp import NLPOptions
    from planner.optimise.problem import CostWeights, Limits
    from planner.planners import builtin_registry

    folded = builtin_registry().settings("nlp", {"limits.margin": 0.03, "knot_spacing": 1.0,
                                                 "nlp.max_iter": 7})
    assert folded.problem == {"knot_spacing": 1.0, "limits": Limits(margin=0.03),
                              "weights": CostWeights()}
    assert folded.options == NLPOptions(max_iter=7)
    with pytest.raises(ConfigError, match=r"unknown planner option 'limits.marjin'; known: "
                                          r"limits.clearance_margin"):
        pipeline.plan(mixed, "nlp", **{"limits.marjin": 1.0})
    with pytest.raises(ConfigError, match=r"unknown planner option group 'limit'"):
        pipeline.plan(mixed, "nlp", **{"limit.margin": 1.0})
    with pytest.raises(ConfigError, match=r"give 'limits' or 'limits.\*' options, not both"):
        pipeline.plan(mixed, "nlp", limits=Limits(), **{"limits.margin": 1.0})


def _violation(kind, value, limit, trajectory="tracked"):
    from planner.verification.checks import Violation

    return Violation(kind=kind, trajectory=trajectory, t=1.0, agents=("q1",),
                     position=(0.0, 0.0, 1.5), value=value, limit=limit, message=kind,
                     t_start=1.0, t_end=1.0)


def test_margins_grow_by_the_tracked_shortfall():
    from types import SimpleNamespace

    from planner.optimise.problem import Limits

    base = Limits()
    report = SimpleNamespace(violations=(_violation("enclosure", 0.246, 0.25),
                                         _violation("separation", 0.750, 0.758),
                                         _violation("clearance", 0.084, 0.10)))
    limits, grown = pipeline.widened_limits(base, report)
    # margin: the larger of the enclosure (4 mm) and separation (8 mm) shortfalls + 1 cm.
    assert grown["margin"] == pytest.approx(base.margin + 0.008 + 0.01)
    assert grown["clearance_margin"] == pytest.approx(base.clearance_margin + 0.016 + 0.01)
    assert limits.lambda_margin == base.lambda_margin and limits.margin == grown["margin"]
    # A failing desired motion, or a kind margins do not cover, is not re-planned.
    assert pipeline.widened_limits(base, SimpleNamespace(violations=(
        _violation("clearance", 0.05, 0.1, trajectory="desired"),))) is None
    assert pipeline.widened_limits(base, SimpleNamespace(violations=(
        _violation("geofence", -0.01, 0.0),))) is None


def test_run_replans_until_the_tracked_flight_passes(tmp_path, monkeypatch):
    """The loop of run(): a tracked shortfall, one re-plan with the grown limits, then ok."""
    from types import SimpleNamespace

    from planner.optimise.problem import Limits

    seen = []
    real = pipeline._plan_fly_verify

    def fake(scenario, planner, settings, registry, *rest, **kwargs):
        seen.append(settings.problem.get("limits"))
        flight = real(scenario, "quintic", registry.settings("quintic"), registry, *rest)
        if len(seen) == 1:  # the first flight "falls short" by 5 mm on the enclosure
            flight.status, flight.reason = "infeasible", "tracked enclosure short"
            flight.report = SimpleNamespace(violations=(_violation("enclosure", 0.245, 0.25),))
        return flight

    monkeypatch.setattr(pipeline, "_plan_fly_verify", fake)
    outcome = pipeline.run("paper-mixed-v0", tmp_path / "plan", planner="nlp", plots=False)
    assert outcome.status == "ok" and len(seen) == 2
    assert seen[0] == Limits() and seen[1].margin == pytest.approx(Limits().margin + 0.015)
    assert outcome.report["replans"] == [{"reason": "tracked enclosure short",
                                          "limits": {"margin": pytest.approx(0.02)}}]
    # a planner that cannot re-plan (the quintic schedule) is flown once
    seen.clear()
    outcome = pipeline.run("paper-mixed-v0", tmp_path / "once", planner="quintic", plots=False)
    assert len(seen) == 1 and outcome.status == "infeasible" and "replans" not in outcome.report
    with pytest.raises(ConfigError, match=r"--replans: must be an integer >= 0, got -1"):
        pipeline.run("paper-mixed-v0", tmp_path / "other", max_replans=-1)


def test_replan_room_names_the_passage_a_clearance_margin_closes():
    """The corridor turn is 2.00 m wide where the long-gap model needs 1.458 m of this team
    (its stretch far longer than the team): a margin of 0.271 m per side is all it leaves.
    The 1 m wall of narrow-gap-v0 is shorter than the team's 1.875 m reference shape, which
    may straddle it, so no margin is ruled out there; nor in free space."""
    from types import SimpleNamespace

    from planner.optimise.problem import Limits

    corridor = pipeline.load("corridor-turn-v0")
    assert pipeline.replan_room(corridor, Limits(clearance_margin=0.26)) is None
    assert pipeline.replan_room(corridor, Limits(clearance_margin=0.30)) == (
        "the gap at x = 4.60 m, y = 0.00 m is 2.00 m wide; this team needs at least 2.06 m "
        "with a clearance margin of 0.300 m")
    assert pipeline.replan_room(pipeline.load("narrow-gap-v0"),
                                Limits(clearance_margin=0.6)) is None
    assert pipeline.replan_room(SimpleNamespace(scene=None), Limits(clearance_margin=5.0)) \
        is None


def test_run_does_not_replan_a_margin_no_plan_can_keep(tmp_path, monkeypatch):
    """A tracked flight 0.3 m short of clearance in the corridor turn (the dog strayed past
    what an open-loop plan absorbs): the re-plan would demand 0.31 m more clearance
    everywhere, which the corridor cannot give, so the loop stops after the first flight and
    its reason says why, instead of solving for tens of seconds."""
    from types import SimpleNamespace

    seen = []
    real = pipeline._plan_fly_verify

    def fake(scenario, planner, settings, registry, *rest, **kwargs):
        seen.append(settings.problem.get("limits"))
        flight = real(scenario, "quintic", registry.settings("quintic"), registry, *rest)
        flight.status, flight.reason = "infeasible", "tracked clearance short"
        flight.report = SimpleNamespace(violations=(_violation("clearance", -0.2, 0.1),))
        return flight

    monkeypatch.setattr(pipeline, "_plan_fly_verify", fake)
    outcome = pipeline.run("corridor-turn-v0", tmp_path / "plan", planner="nlp", plots=False)
    assert len(seen) == 1 and outcome.status == "infeasible"
    assert "replans" not in outcome.report
    assert outcome.report["reason"] == (
        "tracked clearance short; not re-planned: the gap at x = 4.60 m, y = 0.00 m is 2.00 m "
        "wide; this team needs at least 2.09 m with a clearance margin of 0.315 m")


def test_the_vehicles_px4_gains_are_read_as_px4_parameters():
    from planner.errors import ConfigError
    from planner.simulate.px4 import PX4Gains

    assert pipeline.resolve_px4_gains(None) == PX4Gains()
    g = pipeline.resolve_px4_gains({"MPC_XY_VEL_D_ACC": 0.3, "mpc_xy_p": 1.2})
    assert g.mpc_xy_vel_d_acc == 0.3 and g.mpc_xy_p == 1.2 and g.mpc_z_p == PX4Gains().mpc_z_p
    assert pipeline.resolve_px4_gains(g) is g
    with pytest.raises(ConfigError, match=r"--px4-param: MPC_XY_VEL_MAX is the team's v_max"):
        pipeline.resolve_px4_gains({"MPC_XY_VEL_MAX": 2.0})
    with pytest.raises(ConfigError, match=r"--px4-param: expected PX4 parameters NAME=VALUE"):
        pipeline.resolve_px4_gains([0.3])
