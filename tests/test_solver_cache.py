"""The cache of compiled solvers: hit, miss, corruption, no compiler, concurrent builders, a
miss compiled in the background, and a compiled formation NLP that solves exactly as the one
built in memory.

The cache's own behaviour is tested on a two-variable NLP (compiles in a fraction of a second);
one test compiles a short formation plan (the slow one, about 15 s at -O0).
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from environments.routes import StraightRoute
from planner.errors import ConfigError, SolverError
from planner.optimise.nlp import NLPOptions, NLPPlanner
from planner.optimise.problem import PlanningProblem
from planner.optimise.solver_cache import (
    ENV_BUILD,
    ENV_DIR,
    ENV_SWITCH,
    SolverCache,
    SolverCacheWarning,
    cache_folder,
    default_cache_dir,
)

_OPTS = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}}


class Toy:
    """min |x - p|^2 s.t. x0 + x1 <= 1: the solution for p = (1, 1) is (0.5, 0.5)."""

    def __init__(self) -> None:
        self.calls = 0

    def nlp(self) -> dict:
        x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 2)
        return {"x": x, "p": p, "f": ca.sumsqr(x - p), "g": x[0] + x[1]}

    def generate(self, directory: Path, name: str) -> Path:
        self.calls += 1
        solver = ca.nlpsol("toy", "ipopt", self.nlp(), _OPTS)
        cg = ca.CodeGenerator(name)
        cg.add(solver.oracle())
        for f in solver.get_function():
            cg.add(solver.get_function(f))
        cg.generate(str(directory) + "/")
        return directory / f"{name}.c"


def solve_toy(lib: Path) -> np.ndarray:
    s = ca.nlpsol("toy", "ipopt", str(lib), _OPTS)
    return np.asarray(s(x0=[0, 0], p=[1, 1], lbg=-np.inf, ubg=1.0)["x"]).ravel()


def cache(tmp_path: Path, **kw) -> SolverCache:
    """A cache that compiles a miss before returning (the background mode has its tests)."""
    return SolverCache(root=tmp_path / "cache", flags=("-O0",), **{"build": "wait", **kw})


def slow_compiler(tmp_path: Path, seconds: float = 2.0, fail: bool = False) -> str:
    """A compiler that takes ``seconds`` before compiling (or failing), so a test can act
    while a build is under way."""
    script = tmp_path / ("failing-cc" if fail else "slow-cc")
    script.write_text(f"#!/bin/sh\nsleep {seconds}\n" + ("exit 1\n" if fail else
                                                         'exec cc "$@"\n'))
    script.chmod(0o755)
    return str(script)


KEY = {"kind": "toy", "n": 2}


def test_miss_builds_then_hit_loads_without_building(tmp_path: Path) -> None:
    c, toy = cache(tmp_path), Toy()
    lib = c.library(KEY, toy.generate)
    assert lib is not None and lib.is_file() and toy.calls == 1
    np.testing.assert_allclose(solve_toy(lib), [0.5, 0.5], atol=1e-6)
    again = cache(tmp_path).library(KEY, toy.generate)
    assert again == lib and toy.calls == 1
    other = c.library({**KEY, "n": 3}, toy.generate)  # another structure: a miss
    assert other is not None and other != lib and toy.calls == 2
    info = c.info()
    assert len(info["entries"]) == 2 and all(e["intact"] for e in info["entries"])


def test_a_miss_compiles_in_the_background_and_a_later_call_loads_it(tmp_path: Path) -> None:
    """The default: a miss writes the code, returns None at once (the caller builds in memory)
    with one warning, and a detached process installs the library the next call loads."""
    c, toy = cache(tmp_path, build="background", compiler=slow_compiler(tmp_path, 1.0)), Toy()
    with pytest.warns(SolverCacheWarning, match="in the background"):
        assert c.library(KEY, toy.generate) is None
    assert toy.calls == 1 and c.builds_in_progress() == 1
    assert "1 compiling now" in c.describe()
    c.wait_for_builds()
    assert c.builds_in_progress() == 0
    lib = c.library(KEY, toy.generate)
    assert lib is not None and toy.calls == 1  # loaded, not generated again
    np.testing.assert_allclose(solve_toy(lib), [0.5, 0.5], atol=1e-6)
    (entry,) = c.info()["entries"]
    assert entry["intact"] and entry["compile_s"] >= 1.0
    leftovers = [p.name for p in (tmp_path / "cache" / "nlp").iterdir()
                 if p.suffix not in (".so", ".json", ".lock")]
    assert leftovers == []  # the builder removed its folder


def test_during_a_background_build_others_build_in_memory_or_wait(tmp_path: Path) -> None:
    """A second background caller of the same key does not start a second compile (it builds
    in memory, warning why); a ``wait`` caller blocks until the build is installed."""
    cc = slow_compiler(tmp_path, 2.0)
    first, toy = cache(tmp_path, build="background", compiler=cc), Toy()
    with pytest.warns(SolverCacheWarning, match="in the background"):
        assert first.library(KEY, toy.generate) is None
    with pytest.warns(SolverCacheWarning, match="another process is compiling"):
        assert cache(tmp_path, build="background", compiler=cc).library(KEY, toy.generate) \
            is None
    lib = cache(tmp_path, compiler=cc).library(KEY, toy.generate)  # waits on the lock
    assert lib is not None and toy.calls == 1
    np.testing.assert_allclose(solve_toy(lib), [0.5, 0.5], atol=1e-6)
    first.wait_for_builds()


def test_background_compiles_beyond_the_limit_are_left_to_a_later_run(tmp_path: Path) -> None:
    cc = slow_compiler(tmp_path, 2.0)
    c, toy = cache(tmp_path, build="background", compiler=cc, background_builds=1), Toy()
    with pytest.warns(SolverCacheWarning, match="in the background"):
        assert c.library(KEY, toy.generate) is None
    with pytest.warns(SolverCacheWarning, match="1 solver compile is already under way"):
        assert c.library({**KEY, "n": 3}, toy.generate) is None
    assert toy.calls == 1  # no code written for the second structure
    c.wait_for_builds()
    assert len(c.info()["entries"]) == 1
    with pytest.raises(ConfigError, match="background_builds"):
        SolverCache(root=tmp_path, background_builds=0)


def test_a_background_compile_that_fails_leaves_no_entry(tmp_path: Path) -> None:
    c, toy = cache(tmp_path, build="background",
                   compiler=slow_compiler(tmp_path, 0.0, fail=True)), Toy()
    with pytest.warns(SolverCacheWarning, match="in the background"):
        assert c.library(KEY, toy.generate) is None
    c.wait_for_builds()
    assert c.info()["entries"] == []
    assert [p.name for p in (tmp_path / "cache" / "nlp").iterdir()] != [] and all(
        p.suffix == ".lock" for p in (tmp_path / "cache" / "nlp").iterdir())
    with pytest.warns(SolverCacheWarning, match="in the background"):  # tried again
        assert c.library(KEY, toy.generate) is None
    assert toy.calls == 2
    c.wait_for_builds()


def test_a_killed_builders_folder_is_swept_and_a_fresh_one_kept(tmp_path: Path) -> None:
    import os
    import time

    from planner.optimise import solver_cache

    folder = tmp_path / "cache" / "nlp"
    dead, fresh = folder / ".build-dead", folder / ".build-fresh"
    for d in (dead, fresh):
        d.mkdir(parents=True)
        (d / "job.json").write_text("{}")
    old = time.time() - 3.0 * solver_cache._COMPILE_TIMEOUT_S
    os.utime(dead, (old, old))
    assert cache(tmp_path).library(KEY, Toy().generate) is not None
    assert not dead.exists() and fresh.exists()


def test_build_mode_from_environment_and_validated(tmp_path: Path) -> None:
    assert SolverCache.from_environment({}).build == "background"
    assert SolverCache.from_environment({ENV_BUILD: "wait"}).build == "wait"
    with pytest.raises(ConfigError, match="QFP_SOLVER_BUILD.*expected one of background, wait"):
        SolverCache.from_environment({ENV_BUILD: "later"})
    with pytest.raises(ConfigError, match="solver_cache.build"):
        SolverCache(root=tmp_path, build="soon")


def test_key_covers_casadi_version_compiler_and_flags(tmp_path: Path) -> None:
    c = cache(tmp_path)
    cmd = c.compiler_command()
    assert cmd is not None
    digest, full = c.key_digest(KEY, cmd)
    assert full["casadi"] == ca.__version__ and full["flags"] == ["-O0"]
    assert full["key"] == KEY
    assert SolverCache(root=tmp_path, flags=("-O1",)).key_digest(KEY, cmd)[0] != digest


@pytest.mark.parametrize("damage", ["truncate", "flip", "manifest", "foreign-key"])
def test_corrupt_or_stale_entry_is_rebuilt(tmp_path: Path, damage: str) -> None:
    c, toy = cache(tmp_path), Toy()
    lib = c.library(KEY, toy.generate)
    manifest = next((tmp_path / "cache" / "nlp").glob("*.json"))
    if damage == "truncate":
        lib.write_bytes(lib.read_bytes()[:1000])
    elif damage == "flip":
        data = bytearray(lib.read_bytes())
        data[len(data) // 2] ^= 0xFF
        lib.write_bytes(bytes(data))
    elif damage == "manifest":
        manifest.write_text("{not json")
    else:  # an entry whose recorded key is not this key (stale or colliding)
        entry = json.loads(manifest.read_text())
        entry["key"]["key"]["n"] = 99
        manifest.write_text(json.dumps(entry))
    assert c.info()["entries"][0]["intact"] is (damage == "foreign-key")
    rebuilt = c.library(KEY, toy.generate)
    assert toy.calls == 2
    np.testing.assert_allclose(solve_toy(rebuilt), [0.5, 0.5], atol=1e-6)
    assert c.library(KEY, toy.generate) == rebuilt and toy.calls == 2


def test_concurrent_builders_build_once_and_agree(tmp_path: Path) -> None:
    toy = Toy()
    with ThreadPoolExecutor(4) as pool:
        libs = list(pool.map(lambda _: cache(tmp_path).library(KEY, toy.generate), range(4)))
    assert toy.calls == 1 and len(set(libs)) == 1
    leftovers = [p.name for p in (tmp_path / "cache" / "nlp").iterdir()
                 if p.suffix not in (".so", ".json", ".lock")]
    assert leftovers == []  # no temporary build folders left behind
    np.testing.assert_allclose(solve_toy(libs[0]), [0.5, 0.5], atol=1e-6)


def test_missing_compiler_falls_back_with_a_warning(tmp_path: Path) -> None:
    c = cache(tmp_path, compiler=str(tmp_path / "no-such-cc"))
    assert c.compiler_command() is None
    with pytest.warns(SolverCacheWarning, match="no C compiler"):
        assert c.library({"kind": "toy", "fallback": str(tmp_path)}, Toy().generate) is None
    assert not (tmp_path / "cache").exists()


def test_each_fallback_warns_and_the_module_keeps_no_registry(tmp_path: Path) -> None:
    """Every fallback is a plain warnings.warn (the CLI dedupes the lines it prints): two
    calls warn twice under "always", and solver_cache holds no __warningregistry__ of its own."""
    import warnings

    from planner.optimise import solver_cache

    c = cache(tmp_path, compiler=str(tmp_path / "no-such-cc"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(2):
            assert c.library({"kind": "toy", "twice": str(tmp_path)}, Toy().generate) is None
    assert [w.category for w in caught] == [SolverCacheWarning, SolverCacheWarning]
    assert all("no C compiler" in str(w.message) for w in caught)
    assert "__warningregistry__" not in vars(solver_cache)


def test_switched_off_and_folder_from_environment(tmp_path: Path) -> None:
    env = {ENV_SWITCH: "off", "XDG_CACHE_HOME": str(tmp_path)}
    c = SolverCache.from_environment(env)
    assert not c.enabled and c.library(KEY, Toy().generate) is None
    assert c.root == tmp_path / "quadruped-formation-planner"
    assert default_cache_dir({ENV_DIR: str(tmp_path / "x")}) == tmp_path / "x"
    assert SolverCache.from_environment({}).root.name == "quadruped-formation-planner"


def test_clear_removes_every_entry(tmp_path: Path) -> None:
    c = cache(tmp_path)
    c.library(KEY, Toy().generate)
    assert c.clear() >= 3  # manifest, library, lock
    assert c.info()["entries"] == [] and c.clear() == 0


def test_stored_value_miss_hit_damage_and_switch(tmp_path: Path) -> None:
    c = cache(tmp_path)
    calls: list[int] = []

    def compute() -> dict:
        calls.append(1)
        return {"x": 1.5}

    def get(cc: SolverCache = c, key: dict = KEY) -> dict:
        return cc.value(key, compute, encode=dict, decode=lambda d: {"x": float(d["x"])})

    assert get() == {"x": 1.5} and len(calls) == 1  # miss: computed and stored
    assert get() == {"x": 1.5} and len(calls) == 1  # hit: read back
    assert get(key={**KEY, "n": 3}) == {"x": 1.5} and len(calls) == 2  # another key
    (stored,) = [f for f in (tmp_path / "cache" / "values").glob("*.json")
                 if json.loads(f.read_text())["key"]["key"] == KEY]
    for damage in ("{not json", json.dumps({"key": {"other": 1}, "value": {"x": 9.0}}),
                   json.dumps({"key": json.loads(stored.read_text())["key"], "value": {}})):
        stored.write_text(damage)  # unreadable, foreign key, undecodable value
        n = len(calls)
        assert get() == {"x": 1.5} and len(calls) == n + 1
        assert json.loads(stored.read_text())["value"] == {"x": 1.5}  # replaced
    off = SolverCache(root=tmp_path / "cache", enabled=False)
    n = len(calls)
    assert get(off) == {"x": 1.5} and len(calls) == n + 1  # switched off: always computed
    assert c.info()["values"] == 2 and "2 stored values" in c.describe()
    assert c.clear() >= 2 and c.info()["values"] == 0


def test_narrowest_width_is_kept_on_disk_and_read_back_equal(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from planner.model.formation import Team
    from planner.optimise import limits

    monkeypatch.setenv(ENV_SWITCH, "on")
    monkeypatch.setenv(ENV_DIR, str(tmp_path / "c"))
    team = Team(d_sep=0.75)  # not a team another test has cached in this process
    limits._cached.cache_clear()
    first = limits.narrowest_passable_width(team, 0.1)
    assert len(list((tmp_path / "c" / "values").glob("*.json"))) == 1
    limits._cached.cache_clear()
    monkeypatch.setattr(limits, "_solve", lambda *a: pytest.fail("solved again"))
    again = limits.narrowest_passable_width(team, 0.1)
    limits._cached.cache_clear()
    assert again.width_m == first.width_m and again.dog_offset_m == first.dog_offset_m
    np.testing.assert_array_equal(again.design, first.design)
    assert not again.design.flags.writeable


def test_cli_cache_info_and_clear(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENV_SWITCH, "on")
    cmd = [sys.executable, "-m", "planner", "--cache-dir", str(tmp_path / "c")]
    monkeypatch.setenv(ENV_BUILD, "wait")
    with cache_folder(tmp_path / "c") as c:
        c.library(KEY, Toy().generate)
    info = subprocess.run([*cmd, "--cache", "info"], capture_output=True, text=True)
    assert info.returncode == 0 and "1 entry" in info.stdout and " ok" in info.stdout
    cleared = subprocess.run([*cmd, "--cache", "clear"], capture_output=True, text=True)
    assert cleared.returncode == 0 and "removed" in cleared.stdout
    assert not list((tmp_path / "c" / "nlp").iterdir())


def test_cli_rejects_an_unknown_build_mode_in_one_line(tmp_path: Path) -> None:
    import os

    env = dict(os.environ, QFP_SOLVER_BUILD="later", QFP_CACHE_DIR=str(tmp_path / "c"))
    for args in (["--cache", "info"], ["paper-hardware-v0", "--out", str(tmp_path / "out")]):
        proc = subprocess.run([sys.executable, "-m", "planner", *args], env=env,
                              capture_output=True, text=True)
        assert proc.returncode == 2 and proc.stdout == ""
        assert proc.stderr.splitlines() == [
            "plan-from-map: error: QFP_SOLVER_BUILD: expected one of background, wait, "
            "got 'later'"]
    assert not (tmp_path / "out").exists()


def test_compiled_formation_nlp_solves_as_the_one_in_memory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Cross-check: the compiled library and the in-memory graph give one solution. The first
    planner misses: it solves with the solver it generated the code from while the library
    compiles in the background; the second loads the library (no build) and a missing
    compiler builds in memory."""
    pb = PlanningProblem(route=StraightRoute(length=1.5), knot_spacing=1.0)
    opts = NLPOptions(first_subsamples=0)  # one structure: the problem's own points
    memory = NLPPlanner(opts, solver_cache=None).solve(pb)
    first = NLPPlanner(opts, solver_cache=cache(tmp_path, build="background"))
    made: list[str] = []
    nlpsol = ca.nlpsol

    def counted(name: str, *args):
        made.append(name)
        return nlpsol(name, *args)

    monkeypatch.setattr(ca, "nlpsol", counted)
    with pytest.warns(SolverCacheWarning, match="in the background"):
        missed = first.solve(pb)
    monkeypatch.undo()
    assert made.count("formation_nlp") == 1  # the solver the code was generated from
    assert not first.transcription(pb).compiled
    cache(tmp_path).wait_for_builds()
    loaded = NLPPlanner(opts, solver_cache=cache(tmp_path))
    res = loaded.solve(pb)
    tr = loaded.transcription(pb)
    assert tr.compiled and memory.success and missed.success and res.success
    np.testing.assert_allclose(missed.knots, memory.knots, atol=1e-7)
    np.testing.assert_allclose(res.knots, memory.knots, atol=1e-7)
    assert len(cache(tmp_path).info()["entries"]) == 1
    # loaded, the solver needs no per-point functions: its rows' names come from the
    # cache's values, and the functions are built only for the graph, their names checked
    assert tr._fn is None
    in_memory = NLPPlanner(opts, solver_cache=None).transcription(pb)
    assert (tr.g_names, tr.g_names_inner) == (in_memory.g_names, in_memory.g_names_inner)
    tr.constraint_function()
    assert tr._fn is not None
    (rows,) = [f for f in (tmp_path / "cache" / "values").glob("*.json")
               if '"formation_nlp_rows"' in f.read_text()]
    kept = rows.read_text()
    entry = json.loads(kept)
    entry["value"][0] = entry["value"][0][1:]
    rows.write_text(json.dumps(entry))
    damaged = NLPPlanner(opts, solver_cache=cache(tmp_path)).transcription(pb)
    with pytest.raises(SolverError, match="cached names of the NLP's rows differ"):
        damaged.constraint_function()
    rows.write_text(kept)
    no_cc = cache(tmp_path, compiler=str(tmp_path / "no-such-cc"))
    with pytest.warns(SolverCacheWarning):
        fallback = NLPPlanner(opts, solver_cache=no_cc)
        assert not fallback.transcription(pb).compiled
    np.testing.assert_allclose(fallback.solve(pb).knots, memory.knots, atol=1e-7)


def test_inlined_and_mapped_graphs_give_one_solution(monkeypatch: pytest.MonkeyPatch) -> None:
    """Cross-check of the two forms of the graph (SX inlined for short horizons, MX mapped
    beyond): the same problem solved both ways."""
    from planner.optimise import transcription

    pb = PlanningProblem(route=StraightRoute(length=3.0), knot_spacing=1.0)
    assert pb.t_points.size <= transcription._INLINE_POINTS
    inlined = NLPPlanner(NLPOptions(), solver_cache=None).solve(pb)
    monkeypatch.setattr(transcription, "_INLINE_POINTS", 0)
    mapped = NLPPlanner(NLPOptions(), solver_cache=None).solve(pb)
    assert inlined.success and mapped.success
    np.testing.assert_allclose(mapped.knots, inlined.knots, atol=1e-7)
    assert mapped.stats["objective"] == pytest.approx(inlined.stats["objective"], rel=1e-9)


def test_command_without_compiler_plans_with_one_warning_line(tmp_path: Path) -> None:
    """CC naming a missing program: the plan is made in memory and stderr has exactly one line,
    the warning; nothing is written to the cache folder."""
    import os

    env = dict(os.environ, CC=str(tmp_path / "no-such-cc"), QFP_SOLVER_CACHE="on",
               QFP_CACHE_DIR=str(tmp_path / "cache"), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "planner", "paper-hardware-v0", "--no-plots",
                           "-q", "-O", "tf=4", "--out", str(tmp_path / "out")], env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "no C compiler" in lines[0] and "no-such-cc" in lines[0]
    assert not (tmp_path / "cache").exists()
    assert json.loads((tmp_path / "out" / "report.json").read_text())["status"] == "ok"


def test_failed_compile_or_unwritable_folder_falls_back(tmp_path: Path) -> None:
    def broken(directory: Path, name: str) -> Path:
        (directory / f"{name}.c").write_text("this is not C\n")
        return directory / f"{name}.c"

    c = cache(tmp_path)
    with pytest.warns(SolverCacheWarning, match="compiling the solver failed"):
        assert c.library({"kind": "broken"}, broken) is None
    assert list((tmp_path / "cache" / "nlp").glob("*.json")) == []
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.warns(SolverCacheWarning, match="compiling the solver failed"):
        assert SolverCache(root=blocker / "sub").library(KEY, Toy().generate) is None


def test_key_ignores_margins_but_not_the_graph() -> None:
    """Re-plans grow margins, which are parameters: they reuse the library; a limit the
    graph reads, a knot count or the team compile anew."""
    from dataclasses import replace

    from planner.optimise.nlp import Transcription
    from planner.optimise.problem import Limits

    pb = PlanningProblem(route=StraightRoute(length=1.5), knot_spacing=1.0)

    def key(limits: Limits, knots: int = pb.n_knots, team=pb.team) -> dict:
        return Transcription(team, knots, pb.subsamples, pb.n_design, limits, pb.weights,
                             NLPOptions()).cache_key()

    base = key(pb.limits)
    assert key(replace(pb.limits, clearance_margin=0.05, margin=0.03)) == base
    assert key(replace(pb.limits, theta_gap_min=0.4)) != base
    assert key(pb.limits, knots=pb.n_knots + 1) != base
    assert key(pb.limits, team=replace(pb.team, r_dog=0.3)) != base
