"""A short seeded slice of the fuzz campaign (``python -m benchmarks.fuzz`` runs the long one).

Every generated hostile input must keep the user contract; the judge itself is checked on
runs that break it, so the slice cannot pass by judging nothing.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks import fuzz
from environments.scene import scene_from_dict
from planner.errors import InfeasibleError, InputError

SEED = 2026


def test_a_seeded_slice_of_every_kind_keeps_the_contract(tmp_path):
    # Signals from 0.4 s on here: under the suite's own load (two cases at once beside pytest)
    # the interpreter can take longer than the campaign's 0.1 s floor to reach our first line,
    # and a Ctrl-C before that is Python's, not the tool's.
    cases = [dataclasses.replace(c, signal_plan=(c.signal_plan[0], max(c.signal_plan[1], 0.4)))
             if c.signal_plan else c for c in fuzz.generate(14, SEED)]
    assert {c.kind for c in cases} == set(fuzz.KINDS)
    assert sum(bool(c.signal_plan) and c.signal_plan[0] == "SIGINT" for c in cases) >= 2
    outcomes = fuzz.run_campaign(cases, tmp_path, jobs=2, timeout=90.0,
                                 memory_bytes=3 * 2**30)
    broken = [f"{o.kind} [{o.mutation[:60]}] exit {o.returncode}: {o.problems}"
              for o in outcomes if o.problems]
    assert broken == []
    # Bad input is the common outcome of hostile input, and it is refused quickly.
    assert sum(o.returncode == 2 for o in outcomes) >= 5


def _case(kind="scene", signal_plan=None):
    return fuzz.Case(kind, "test", {"scene.yaml": b"name: t\n"}, ["scene.yaml"],
                     signal_plan=signal_plan)


@pytest.mark.parametrize("code, stderr, after, tag", [
    (1, "Traceback (most recent call last):\n  File x\nKeyError: 'a'\n", None, "traceback"),
    (-11, "", None, "signal-death"),
    (2, "[ 0.1 s] planning\nplan-from-map: error: scene.yaml: x: bad\n", None, "exit-2-lines"),
    (2, "plan-from-map: error: something went wrong\n", None, "exit-2-unnamed"),
    (2, "plan-from-map: error: scene.yaml: name: bad\n", {"scene.yaml": "h", "out": "dir"},
     "exit-2-wrote"),
    (2, "plan-from-map: error: scene.yaml: name: bad\n", {}, "input-changed"),
    (130, "plan-from-map: interrupted; nothing written\n", None, "exit-130-unasked"),
])
def test_the_judge_catches_every_breach(tmp_path, code, stderr, after, tag):
    before = {"scene.yaml": "h"}
    problems = fuzz.judge(_case(), code, stderr, False, before,
                          before if after is None else after, tmp_path)
    assert problems and problems[0].startswith(tag), problems
    assert fuzz.judge(_case(), 2, "plan-from-map: error: scene.yaml: name: bad\n", False,
                      before, before, tmp_path) == []


def test_the_judge_calls_a_timeout_a_hang(tmp_path):
    assert fuzz.judge(_case(), -9, "", True, {}, {}, tmp_path) == [
        "hang: killed after the timeout"]


# In-process, with hypothesis: hostile values anywhere in a valid scene are bad input or a
# scene, never another exception (and never a crash in FCL, which would end this process).
_BASE = {"name": "t", "bounds": {"min": [-3, -4, 0], "max": [10, 4, 3]},
         "obstacles": [{"type": "box", "center": [6.0, -2.9, 1.5], "size": [1.0, 4.2, 3.0],
                        "yaw": 0.0},
                       {"type": "cylinder", "center": [3.0, 2.6, 1.5], "radius": 0.3,
                        "height": 3.0},
                       {"type": "prism", "polygon": [[4, 2], [6, 2], [6, 3.5]], "z": [0, 2]}],
         "quadruped": {"waypoints": [[0.0, 0.0], [4.0, 0.0]], "speed": 0.3}}

_LEAVES = [("name",), ("bounds", "min", 0), ("bounds", "max", 2),
           ("obstacles", 0, "center", 0), ("obstacles", 0, "size", 1), ("obstacles", 0, "yaw"),
           ("obstacles", 1, "radius"), ("obstacles", 1, "height"), ("obstacles", 1, "center", 2),
           ("obstacles", 2, "polygon", 1, 0), ("obstacles", 2, "z", 1),
           ("quadruped", "waypoints", 1, 0), ("quadruped", "speed"), ("obstacles", 0, "size"),
           ("quadruped", "waypoints")]

_HOSTILE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**500), max_value=10**500),
    st.text(max_size=30), st.none(), st.booleans(),
    st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=4),
    st.sampled_from([1e155, 1e300, -1e200, 1e-300, 5e-324, 1e6, 1e6 + 1]),
)


def _with(path, value):
    import copy

    data = copy.deepcopy(_BASE)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


@settings(max_examples=120, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(_LEAVES), value=_HOSTILE)
def test_hostile_values_anywhere_are_bad_input_or_a_scene(path, value):
    try:
        scenario = scene_from_dict(_with(path, value), source="s.yaml")
    except (InputError, InfeasibleError) as exc:
        assert "\n" not in str(exc) and str(exc).startswith("s.yaml")
        return
    # Accepted: the scene must be one FCL can measure (a crash here ends the test run).
    d = scenario.scene.clearance(np.array([[0.0, 0.0, 1.5], [6.0, 0.0, 1.5]]), 0.25)
    assert d.shape == (2,) and all(math.isfinite(x) for x in d)
