"""benchmarks/bench_ipopt.py: its summary of synthetic plans, and its refusals of bad variants."""

from __future__ import annotations

import pytest

from benchmarks.bench_ipopt import _stage, _summary, main, variant_options


def _row(variant: str, case: str, ok: bool, iters: int, stages: str, wall: float,
         cost: float) -> dict:
    return {"round": 0, "case": case, "variant": variant, "success": ok, "status": "ok",
            "iterations": iters, "solves": 2, "stage_iterations": stages, "solver_s": wall / 2,
            "wall_s": wall, "objective": cost}


def test_stages_are_named_by_the_attempts_first_word() -> None:
    assert [_stage(a) for a in ("guess-fit-1", "steady-2", "tube-2-both-1", "polish-1")] == \
        ["guess", "steady", "tube", "polish"]


def test_summary_counts_iterations_and_pairs_times_and_costs_with_the_default() -> None:
    rows = [_row("default", "a", True, 30, "guess:20 steady:10", 1.0, 2.0),
            _row("default", "b", True, 50, "guess:30 tube:20", 2.0, 4.0),
            _row("fast", "a", True, 20, "guess:12 steady:8", 0.5, 2.2),
            _row("fast", "b", False, 40, "guess:40", 4.0, 1.0)]
    s = _summary(rows, ["default", "fast"], rounds=1)
    assert s["cases"] == ["a", "b"]
    d, f = s["variants"]["default"], s["variants"]["fast"]
    assert (d["cases_verified"], d["iterations"]) == (2, 80)
    assert d["stage_iterations"] == {"guess": 50, "steady": 10, "tube": 20}
    assert (f["cases_verified"], f["iterations"]) == (1, 60)
    assert f["stage_iterations"] == {"guess": 52, "steady": 8}
    # only case a was verified by both: its call took half the default's, its cost 10 % more
    assert f["median_wall_ratio_to_default"] == pytest.approx(0.5)
    assert f["cost_change_median"] == pytest.approx(0.1)
    assert d["median_wall_ratio_to_default"] == pytest.approx(1.0)
    assert f["median_wall_s"] == pytest.approx(2.25)


@pytest.mark.parametrize(("variant", "match"), [
    ("nameless", "expected NAME=YAML"),
    ("x=[1, 2]", "expected a mapping of IPOPT or planner options"),
    ("default={mu_oracle: probing}", "'default' is always run"),
    ("x={no_such_option: 1}", "No such IPOPT option: no_such_option"),
    ("x={tol: 1e-6}", "has its own option: nlp.tol"),
    ("x={nlp.open_spacing: 9.0}", "nlp.open_spacing: must be <= 5 s"),
    ("x={nlp.no_such_field: 1}", "nlp.no_such_field"),
])
def test_bad_variants_are_refused_before_any_plan(variant: str, match: str, tmp_path,
                                                  capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path / "out"), "--variant", variant])
    assert exc.value.code == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_dotted_names_are_planner_options_and_the_rest_ipopts() -> None:
    assert variant_options({"nlp.open_spacing": 3.0, "mu_oracle": "probing"}) == \
        {"nlp.open_spacing": 3.0, "nlp.ipopt": {"mu_oracle": "probing"}}
    assert variant_options({"problem.knot_spacing": 0.7}) == {"problem.knot_spacing": 0.7}
    assert variant_options({"max_soc": 0}) == {"nlp.ipopt": {"max_soc": 0}}
