"""bench_mpc's tallies: runs held per oracle class, per scene and planner."""

from __future__ import annotations

import re

import pytest

from benchmarks.bench_mpc import _held_out_summary, held_by_class, main


def _row(scene: str, planner: str, held: bool, verdict: str, p99: float | None = None) -> dict:
    # an MPC row's median step a third of its p99, its processor time's p99 a half
    steps = {} if p99 is None else {"median_step_s": p99 / 3.0, "p99_step_cpu_s": p99 / 2.0}
    return {"scene": scene, "planner": planner, "held": held, "oracle_verdict": verdict,
            "p99_step_s": p99, "late_steps": 0, "gap_model_passable": verdict != "infeasible",
            **steps}


def test_held_out_runs_are_tallied_per_scene_planner_and_oracle_class() -> None:
    rows = [_row("a", "mpc", True, "feasible", 0.010), _row("a", "mpc", False, "feasible", 0.030),
            _row("a", "mpc", True, "marginal", 0.020), _row("a", "nlp", False, "feasible"),
            _row("b", "mpc", True, "feasible", 0.005)]
    s = _held_out_summary(rows, ["a", "b"], ["mpc", "nlp"])["summary"]
    assert s["a mpc"] == {"runs": 3, "held": 2, "runs_oracle_feasible": 2,
                          "oracle_feasible_runs_ok": 1, "runs_oracle_marginal": 1,
                          "oracle_marginal_runs_ok": 1, "runs_oracle_infeasible": 0,
                          "oracle_infeasible_runs_ok": 0,
                          # the median of the runs' medians, the worst run's p99s
                          "median_step_s": pytest.approx(0.020 / 3.0),
                          "p99_step_s": pytest.approx(0.030),
                          "p99_step_cpu_s": pytest.approx(0.015), "late_steps": 0}
    assert s["a nlp"]["held"] == 0 and "p99_step_s" not in s["a nlp"]
    assert s["b mpc"]["runs"] == 1 and s["b nlp"]["runs"] == 0
    # over both scenes
    assert s["all mpc"]["runs"] == 4 and s["all mpc"]["held"] == 3
    assert s["all mpc"]["runs_oracle_feasible"] == 3
    assert s["all mpc"]["oracle_feasible_runs_ok"] == 2
    assert s["all mpc"]["p99_step_s"] == pytest.approx(0.030)
    assert s["all nlp"]["runs"] == 1 and s["all nlp"]["held"] == 0


def test_held_out_runs_keep_the_largest_margins_the_mpc_kept() -> None:
    """The MPC's largest speed and acceleration margins for the dog's prediction error, over
    a scene's runs (``plan.stats``' ``max_speed_margin_mps``, ``max_accel_margin_mps2``)."""
    rows = [{**_row("a", "mpc", True, "feasible", 0.010), "max_speed_margin_mps": 0.02,
             "max_accel_margin_mps2": 0.31},
            {**_row("a", "mpc", False, "feasible", 0.020), "max_speed_margin_mps": 0.05,
             "max_accel_margin_mps2": 0.12}, _row("a", "nlp", True, "feasible")]
    s = _held_out_summary(rows, ["a"], ["mpc", "nlp"])["summary"]
    assert s["a mpc"]["max_speed_margin_mps"] == pytest.approx(0.05, abs=1e-12)
    assert s["a mpc"]["max_accel_margin_mps2"] == pytest.approx(0.31, abs=1e-12)
    assert "max_accel_margin_mps2" not in s["a nlp"]


def test_a_held_run_the_oracle_calls_infeasible_is_reported(capsys) -> None:
    rows = [_row("a", "mpc", True, "infeasible"), _row("a", "mpc", True, "feasible")]
    out = held_by_class(rows, "held")
    assert out["oracle_infeasible_runs_ok"] == 1 and out["oracle_feasible_runs_ok"] == 1
    assert "held that the oracle calls infeasible" in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "match"), [
    (["-O", "nlp.tol=1e-3"], "bench_mpc: --option: expected an mpc.* key, got 'nlp.tol'"),
    (["-O", "mpc.speed_margin_window_s=-1"],
     "bench_mpc: mpc.speed_margin_window_s: expected a finite number >= 0, got -1"),
    (["-O", "mpc.no_such_setting=1"], "bench_mpc: .*no_such_setting"),
    (["-O", "mpc.guide"], "bench_mpc: --option: expected KEY=VALUE, got 'mpc.guide'"),
    (["--compare", "2.0", "--held-out", "paper-mixed-v0"],
     "bench_mpc: give one of --compare, --held-out and --campaign"),
    (["--campaign", "3", "--held-out", "paper-mixed-v0"],
     "bench_mpc: give one of --compare, --held-out and --campaign"),
    (["--campaign", "0"], "bench_mpc: --campaign: must be >= 1, got 0"),
    (["--campaign", "2", "--families", "gap,moat"], "bench_mpc: --families: unknown family 'moat'"),
    (["--campaign", "2", "--teams", "tall"],
     "bench_mpc: --teams: expected one of default, random, got 'tall'"),
])
def test_bad_arguments_exit_2_naming_them_before_anything_runs(argv, match, tmp_path,
                                                               capsys) -> None:
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and re.match(match, err), err
    assert not (tmp_path / "out").exists()


def test_campaign_scenes_are_the_campaigns_and_load_by_file(tmp_path) -> None:
    """``--campaign N`` flies the scenes ``benchmarks.campaign --cases N`` draws: the same
    files, loaded as plan-from-map loads them, named by their case ids."""
    from benchmarks.bench_mpc import campaign_scenes, label, load_scene
    from benchmarks.campaign import family_counts
    from benchmarks.campaign_scenes import make_cases

    files = campaign_scenes(tmp_path / "scenes", 2, 5, "gap,forest")
    cases = make_cases(family_counts(2, "gap,forest"), 5)
    assert [label(f) for f in files] == [c.case_id for c in cases] == ["gap-000", "forest-000"]
    for f, case in zip(files, cases, strict=True):
        scenario = load_scene(f)
        assert scenario.scene.name == case.case_id
        assert scenario.route.duration > 0.0
    assert label("pillar-forest-v0") == "pillar-forest-v0"
    # a drawn team is the scene file's
    drawn = campaign_scenes(tmp_path / "random", 1, 5, "gap", "random")
    case = make_cases(family_counts(1, "gap"), 5, teams="random")[0]
    assert load_scene(drawn[0]).team.r_drone == pytest.approx(case.params["team"]["r_drone"])
