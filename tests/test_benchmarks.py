"""The benchmark suite: families, verdicts, aggregation, outputs, and the Dask path."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from benchmarks import suite
from benchmarks.__main__ import main as bench_main
from benchmarks.families import build_families, centred_widths, scaling_team
from planner.errors import ConfigError
from planner.model.formation import Team
from planner.model.schedule import paper_hardware_schedule
from planner.optimise.limits import narrowest_passable_width, shape_is_admissible
from planner.results import PlanResult

LIMIT = narrowest_passable_width(Team()).width_m
LIMITS = {o: narrowest_passable_width(Team(), o).width_m for o in (0.0, 0.1, 0.2, 0.3)}


def test_centred_widths_reach_below_the_limit_in_fine_steps():
    w = np.array(centred_widths(LIMIT, quick=False))
    assert w[0] == pytest.approx(3.0)
    assert w.min() < LIMIT
    assert np.all(np.diff(w) < 0)
    near = w[np.abs(w - LIMIT) <= 0.15]
    assert near.size >= 8
    assert np.max(-np.diff(near)) <= 0.02 + 1e-9
    quick = centred_widths(LIMIT, quick=True)
    assert len(quick) <= 6 and min(quick) < LIMIT < max(quick)


def test_families_cover_the_issue_and_offsets_keep_the_dog_in_the_gap():
    fams = {f.name: f for f in build_families(False, LIMITS)}
    for name in ("narrow-gap-centred", "narrow-gap-offset-0.1", "narrow-gap-offset-0.2",
                 "narrow-gap-offset-0.3", "corridor-turn", "slalom", "pillar-forest", "depot",
                 "tb3-sandbox", "scaling-drones", "scaling-route"):
        assert name in fams and fams[name].cases
    off = fams["narrow-gap-offset-0.3"]
    assert all(c.params["offset"] == 0.3 and c.width_m > 0.6 for c in off.cases)
    assert min(c.width_m for c in off.cases) < LIMITS[0.3]
    seeds = {c.params["seed"] for c in fams["pillar-forest"].cases}
    assert len(seeds) > 1
    with pytest.raises(ConfigError, match="unknown family 'nope'"):
        build_families(True, LIMITS, only=["nope"])


@pytest.mark.parametrize("n", [3, 7, 12])
def test_scaling_team_is_admissible(n):
    team = scaling_team(n)
    assert team.n_agents == n
    assert shape_is_admissible(team, [team.l0, team.l0, team.theta2_0, team.theta3_0])
    with pytest.raises(ConfigError, match="3 to 12"):
        scaling_team(13)


def _run(planner, width, success, status=None, solve=1.0):
    return {"family": "f", "case_id": f"w={width}", "planner": planner, "width_m": width,
            "x_value": width, "success": success, "status": status or
            ("ok" if success else "rejected"), "solve_time_s": solve, "reason": ""}


def test_planner_summary_counts_only_verified_successes():
    runs = [_run("p", 2.0, True, solve=1.0), _run("p", 1.8, True, solve=3.0),
            _run("p", 1.6, False, "unsafe", solve=2.0), _run("p", 1.5, True, solve=5.0)]
    s = suite._planner_summary(runs, limit=1.25)
    assert s["success_rate"] == pytest.approx(0.75)
    assert s["narrowest_passed_m"] == 1.5
    assert s["narrowest_contiguous_m"] == 1.8  # the 1.6 failure breaks the run
    assert s["ratio_to_limit"] == pytest.approx(1.2)
    assert s["median_solve_s"] == pytest.approx(2.5)
    assert s["n_unsafe"] == 1
    unavailable = [_run("q", 2.0, False, "unavailable")]
    u = suite._planner_summary(unavailable, limit=1.25)
    assert u["available"] is False and u["success_rate"] is None and u["n_runs"] == 0


def test_paired_solve_times_compare_only_cases_both_passed():
    # OMPL's failures run to its budget and the NLP's refusals are instant: the all-case
    # medians would say the NLP is faster (1.0 vs 5.0 s), the shared successes say 2x slower
    nlp = [_run("nlp", 2.0, True, solve=2.0), _run("nlp", 1.8, True, solve=4.0),
           _run("nlp", 1.6, True, solve=3.0), _run("nlp", 1.4, False, solve=0.01),
           _run("nlp", 1.3, False, solve=0.01)]
    ompl = [_run("ompl", 2.0, True, solve=1.0), _run("ompl", 1.8, True, solve=2.0),
            _run("ompl", 1.6, False, solve=5.0), _run("ompl", 1.4, False, solve=5.0),
            _run("ompl", 1.3, False, solve=5.0)]
    pr = suite.paired_solve_times(nlp, ompl)
    assert pr["n"] == 2
    assert pr["median_a_s"] == pytest.approx(3.0) and pr["median_b_s"] == pytest.approx(1.5)
    assert pr["ratio"] == pytest.approx(2.0)
    assert suite._planner_summary(nlp, 1.25)["median_solve_s"] \
        < suite._planner_summary(ompl, 1.25)["median_solve_s"]
    assert suite.paired_solve_times(nlp[3:], ompl)["ratio"] is None


def test_resummarise_adds_the_pairs_to_a_finished_run(tmp_path, capsys):
    runs = [_run("nlp", 2.0, True, solve=2.0), _run("ompl", 2.0, True, solve=4.0)]
    fam = {"planners": {p: dict(suite._planner_summary([r for r in runs if r["planner"] == p],
                                                      1.25), runs=[r for r in runs
                                                                   if r["planner"] == p])
                        for p in ("nlp", "ompl")}, "limit_m": 1.25}
    (tmp_path / "results.json").write_text(json.dumps({"families": {"f": fam}}))
    assert bench_main(["--resummarise", str(tmp_path)]) == 0
    done = json.loads((tmp_path / "results.json").read_text())
    assert done["families"]["f"]["paired"]["nlp/ompl"]["ratio"] == pytest.approx(0.5)
    assert "0.50 (1)" in (tmp_path / "summary.md").read_text()
    assert "0.50 (1)" in capsys.readouterr().out
    (tmp_path / "results.json").write_text("{}")
    assert bench_main(["--resummarise", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "results.json" in err and "not a suite results file" in err


def test_cli_needs_an_output_folder(capsys):
    with pytest.raises(SystemExit) as exc:
        bench_main([])
    assert exc.value.code == 2
    assert "--out is required" in capsys.readouterr().err


def _job(planner="paper", width=3.0, **extra):
    return {"id": f"t/w={width}/{planner}", "family": "narrow-gap-centred",
            "case_id": f"w={width}", "scenario": "narrow-gap-v0",
            "params": {"width": width, "route_length": 12.0}, "width_m": width,
            "offset_m": 0.0, "x_value": width, "planner": planner, "repeats": 1,
            "ompl_budget_s": 1.0, "tracker": "px4", "seed": 0, **extra}


_PLANS_AFTER_PRELOAD = """
import json, sys
from benchmarks import suite
from environments.registry import make
suite.preload(["nlp", "ompl"])
imported = {}
# a box scene and one of meshes (the corridor's walls: trimesh), each planner first on one
for name, kw, planners in (("narrow-gap-v0", {"width": 2.4, "route_length": 12.0},
                            ("nlp", "ompl")),
                           ("corridor-turn-v0", {"width": 2.6}, ("ompl", "nlp"))):
    scenario = make(name, **kw)
    for planner in planners:
        before = set(sys.modules)
        result = suite._plan_once(planner, scenario, {"planner": planner, "seed": 0,
                                                      "ompl_budget_s": 5.0})
        imported[f"{name} {planner}"] = [result.success, sorted(set(sys.modules) - before)]
print(json.dumps(imported))
"""


def test_a_preloaded_process_imports_nothing_while_it_plans(tmp_path):
    # the suite times each job's first plan in a fresh process: an import on first use
    # (SciPy's interpolate on OMPL's path was one) would count as planning time
    pytest.importorskip("ompl")
    import os
    import subprocess
    import sys

    env = dict(os.environ, QFP_SOLVER_CACHE="off")  # the in-memory build: no compile here
    proc = subprocess.run([sys.executable, "-c", _PLANS_AFTER_PRELOAD], capture_output=True,
                          text=True, env=env, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    imported = json.loads(proc.stdout.strip().splitlines()[-1])
    assert imported == {f"{name} {planner}": [True, []] for name in ("narrow-gap-v0",
                        "corridor-turn-v0") for planner in ("nlp", "ompl")}


def test_paper_schedule_in_a_wide_gap_is_a_verified_success():
    rec = suite.run_job(_job("paper", 3.0))
    assert rec["status"] == "ok" and rec["success"]
    assert rec["verified_desired"] and rec["verified_tracked"]
    assert rec["min_clearance_m"] >= Team().clearance
    assert rec["max_tracking_error_m"] is not None and rec["deformation_effort"] == 0.0
    # the gap's walls are the route's narrowest free width
    assert rec["route_width_m"] == pytest.approx(3.0, abs=0.01)
    json.dumps(rec)


def test_the_pillar_forests_v0_channel_is_a_lower_bound_v1_pinches_it_to_the_width_met():
    """v0's width parameter is the generator's free channel: pillars are rejected inside it,
    not placed at its edge, so the measured width the route meets, which the records carry
    beside it, can be much larger. The suite's family is v1, whose pillar pairs pinch the
    channel: the route meets its width."""
    for scenario, measured in (("pillar-forest-v0", None), ("pillar-forest-v1", 1.6)):
        rec = suite.run_job(dict(_job("paper", 1.6), family="pillar-forest",
                                 case_id="w=1.600,seed=0", scenario=scenario,
                                 params={"channel": 1.6, "seed": 0}))
        assert rec["width_m"] == 1.6
        if measured is None:
            assert rec["route_width_m"] > 1.6 + 0.5
        else:
            assert rec["route_width_m"] == pytest.approx(measured, abs=0.01)
    fam = build_families(False, LIMITS, only=["pillar-forest"])[0]
    assert {c.scenario for c in fam.cases} == {"pillar-forest-v1"}


def test_a_claimed_success_that_fails_verification_is_unsafe(monkeypatch):
    # a "planner" that claims its rigid formation is safe through a 1.6 m gap
    def liar(planner, scenario, job, settings=None):
        return PlanResult(success=True, status="ok", planner=planner,
                          plan=paper_hardware_schedule(scenario.team, t_end=40.0))

    monkeypatch.setattr(suite, "_plan_once", liar)
    monkeypatch.setattr(suite, "planner_availability", lambda name, registry=None: None)
    rec = suite.run_job(_job("nlp", 1.6))
    assert rec["planner_claimed_success"] is True
    assert rec["status"] == "unsafe" and not rec["success"]
    assert "clearance" in rec["reason"]


def test_unavailable_planner_is_neither_success_nor_failure(monkeypatch):
    monkeypatch.setattr("planner.planners._module_missing",
                        lambda name: name == "planner.optimise.mpc")
    assert "planner.optimise.mpc" in suite.planner_availability("mpc")
    rec = suite.run_job(_job("mpc", 3.0))
    assert rec["status"] == "unavailable" and rec["success"] is False


def test_a_crash_is_recorded_as_error():
    rec = suite.run_job(_job("paper", 3.0, params={"width": -1.0}))
    assert rec["status"] == "error"
    assert "narrow_gap.width" in rec["reason"]


def test_guarded_job_is_stopped_at_its_timeout(monkeypatch, tmp_path):
    import time

    def slow(job):
        time.sleep(30.0)
        return {}

    monkeypatch.setattr(suite, "run_job", slow)
    t0 = time.perf_counter()
    rec = suite.run_job_guarded(_job("paper", 3.0), timeout_s=1.0, log_dir=str(tmp_path))
    assert time.perf_counter() - t0 < 10.0
    assert rec["status"] == "timeout" and not rec["success"]
    assert rec["solve_time_s"] == pytest.approx(1.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"planners": ("paper", "rrt")}, "unknown planner 'rrt'"),
    ({"workers": 0}, "--workers"),
    ({"families": ("narrow-gap-sideways",)}, "unknown family"),
    ({"job_timeout_s": -1.0}, "--job-timeout-s"),
    ({"tracker": "pid"}, "unknown tracker"),
])
def test_config_is_validated(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        suite.SuiteConfig(**kwargs)


def test_jobs_run_case_by_case_with_the_costly_planner_first():
    """A case's planners run back to back (their ratio then compares neighbours in time),
    cases in the order the families give them, within a case NLP, MPC, OMPL, the schedules."""
    families = build_families(True, LIMITS, only=["narrow-gap-centred", "pillar-forest"])
    config = suite.SuiteConfig(planners=("paper", "ompl", "nlp", "fixed-theta", "mpc"))
    jobs = suite.make_jobs(families, config)
    ordered = suite.job_order(jobs)
    assert sorted(j["id"] for j in ordered) == sorted(j["id"] for j in jobs)
    cases = [(j["family"], j["case_id"]) for j in jobs[::5]]
    assert [(j["family"], j["case_id"]) for j in ordered] == [c for c in cases for _ in range(5)]
    assert len(cases) >= 2
    for k in range(len(cases)):
        assert [j["planner"] for j in ordered[5 * k:5 * k + 3]] == ["nlp", "mpc", "ompl"]


def test_cli_rejects_bad_options_with_exit_code_2(tmp_path, capsys):
    assert bench_main(["--out", str(tmp_path), "--planners", "paper,bogus"]) == 2
    err = capsys.readouterr().err
    assert "unknown planner 'bogus'" in err and "\n" not in err.strip()


def test_quick_subset_through_a_local_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    # a real TCP scheduler on the loopback interface, one in-process worker
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        config = suite.SuiteConfig(quick=True, out=str(tmp_path), dask=cluster.scheduler_address,
                                   planners=("paper",), families=("narrow-gap-centred",),
                                   max_cases=2)
        results = suite.run_suite(config)
    fam = results["families"]["narrow-gap-centred"]
    assert fam["limit_m"] == pytest.approx(LIMIT)
    assert fam["paper_shape_m"] == pytest.approx(1.912, abs=1e-3)
    s = fam["planners"]["paper"]
    assert set(s) >= {"narrowest_passed_m", "ratio_to_limit", "success_rate", "median_solve_s",
                      "runs"}
    # quick widths 2.0 and 1.6 m: the paper's shape needs 1.91 m, so it passes only the first
    assert [r["width_m"] for r in s["runs"]] == [2.0, 1.6]
    assert [r["status"] for r in s["runs"]] == ["ok", "rejected"]
    assert s["success_rate"] == 0.5
    assert s["narrowest_passed_m"] == pytest.approx(2.0)
    assert s["ratio_to_limit"] == pytest.approx(2.0 / LIMIT)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["families"]["narrow-gap-centred"]["planners"]["paper"]["success_rate"] == 0.5
    assert (tmp_path / "narrow-gap-centred.csv").read_text().count("\n") == 3
    for png in ("success_vs_width_narrow-gap-centred.png", "narrowest_passed.png"):
        assert (tmp_path / png).stat().st_size > 1000
    table = suite.summary_table(results)
    assert "2.00 (1.37) 50%" in table
    assert math.isfinite(results["elapsed_s"])


def test_a_micro_benchmark_writes_its_summary_and_one_csv_row_per_call(tmp_path):
    """benchmarks.records: the JSON reads back as the summary (NumPy numbers as floats), the
    CSV has the first row's columns and every row, and the folder is created."""
    import csv

    from benchmarks.records import write_summary_and_rows

    summary = {"solvers": {"a": {"time_s": np.float64(1.5), "iterations": 3}}}
    rows = [{"call": 0, "time_s": 0.25, "status": "ok"},
            {"call": 1, "time_s": 0.5, "status": "failed"}]
    out = write_summary_and_rows(tmp_path / "new" / "dir", "bench_x", summary, rows)
    assert out == tmp_path / "new" / "dir"
    assert json.loads((out / "bench_x.json").read_text()) == \
        {"solvers": {"a": {"time_s": 1.5, "iterations": 3}}}
    with open(out / "bench_x.csv", newline="") as fh:
        back = list(csv.DictReader(fh))
    assert [list(r) for r in back] == [["call", "time_s", "status"]] * 2
    assert [(r["call"], r["time_s"], r["status"]) for r in back] == \
        [("0", "0.25", "ok"), ("1", "0.5", "failed")]
