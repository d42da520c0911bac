"""The campaign's seeded scene families: pure functions of (seed, family, index), files a
user can run, and the geometry each family promises."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from benchmarks.campaign_scenes import make_cases, write_case
from environments.checker import check_scene
from environments.routes import WaypointRoute
from planner.model.formation import Team
from planner.optimise.limits import narrowest_passable_width


def test_a_forest_case_is_a_pure_function_of_seed_and_index():
    a = make_cases({"forest": 3}, seed=4)
    b = make_cases({"forest": 3}, seed=4)
    c = make_cases({"forest": 3}, seed=5)
    assert [x.scene for x in a] == [x.scene for x in b]
    assert a[0].scene["obstacles"] != c[0].scene["obstacles"]
    # adding a family leaves every other family's cases as they were
    gaps = make_cases({"gap": 2}, seed=4)
    assert [x.scene for x in make_cases({"gap": 2, "forest": 1}, seed=4)[:2]] == \
        [x.scene for x in gaps]


@pytest.mark.parametrize("seed", [0, 7])
def test_forest_pillars_pinch_the_channel_to_its_width_on_each_leg(seed, tmp_path):
    """The first two pairs of pillars sit across the walk, their surfaces exactly the case's
    width apart, centred on a leg; every pillar's surface keeps half that width from the walk
    the dog really takes; the width is 1.02-1.5 x the team's limit."""
    limit = narrowest_passable_width(Team(), 0.0).width_m
    for case in make_cases({"forest": 4}, seed=seed):
        path = write_case(case, tmp_path)
        assert check_scene(path) == []
        scene = yaml.safe_load(path.read_text(encoding="utf-8"))
        width = case.width_m
        assert 1.02 * limit - 1e-3 <= width <= 1.5 * limit + 1e-3
        pillars = [(o["center"][0], o["center"][1], o["radius"]) for o in scene["obstacles"]]
        assert all(o["type"] == "cylinder" for o in scene["obstacles"]) and len(pillars) >= 12
        wp = np.array(scene["quadruped"]["waypoints"])
        for k in range(2):
            (xa, ya, ra), (xb, yb, rb) = pillars[2 * k], pillars[2 * k + 1]
            assert math.hypot(xa - xb, ya - yb) - ra - rb == pytest.approx(width, abs=2e-4)
            # the pair's midpoint on leg k, the pair across it
            mid, u = np.array([xa + xb, ya + yb]) / 2, wp[k + 1] - wp[k]
            rel = mid - wp[k]
            assert abs(u[0] * rel[1] - u[1] * rel[0]) / np.linalg.norm(u) < 2e-4
            assert abs(u[0] * (xa - xb) + u[1] * (ya - yb)) < 1e-3
        route = WaypointRoute(wp, speed=0.3,
                              corner_radius=scene["quadruped"]["corner_radius"])
        walk = route.sample(np.linspace(0.0, route.duration, 4000)).position[:, :2]
        for x, y, r in pillars:
            gap = np.min(np.hypot(walk[:, 0] - x, walk[:, 1] - y)) - r
            assert gap >= width / 2 - 5e-3


def test_random_teams_are_written_into_the_scene_and_size_its_passages(tmp_path):
    """``teams="random"``: each case flies its own team (written as the scene's ``team:``,
    read back equal by the loader, one no shape of which contradicts another), drawn within
    the stated ranges, the gaps sized 1.02-1.4 x that team's own limit; the default mode
    writes no team and draws the same scenes as before."""
    from benchmarks.campaign_scenes import TEAM_RANGES
    from planner.errors import ConfigError
    from planner.pipeline import load

    cases = make_cases({"gap": 4, "forest": 1}, seed=3, teams="random")
    assert [c.scene for c in cases] == [c.scene for c in make_cases(
        {"gap": 4, "forest": 1}, seed=3, teams="random")]
    teams = [c.scene["team"] for c in cases]
    assert len({tuple(sorted(t.items())) for t in teams}) == len(cases)
    for case, drawn in zip(cases, teams, strict=True):
        lo, hi = TEAM_RANGES["r_drone"]
        assert lo <= drawn["r_drone"] <= hi and drawn["l1_0"] >= drawn["l0"]
        assert case.params["team"] == drawn
        sc = load(write_case(case, tmp_path))
        assert sc.team == Team.from_mapping(drawn)
        if case.family == "gap":
            off = abs(case.params["offset_m"])
            limit = narrowest_passable_width(sc.team, off).width_m
            assert 1.02 * limit - 1e-3 <= case.width_m <= 1.4 * limit + 1e-3
    assert all("team" not in c.scene for c in make_cases({"gap": 2}, seed=3))
    with pytest.raises(ConfigError, match="expected one of default, random"):
        make_cases({"gap": 1}, seed=3, teams="mixed")


def test_weave_cases_cross_a_centred_gap_on_a_diagonal(tmp_path):
    """A weave case is a valid scene: a centred gap 1.1-1.6 x the team's limit in one wall,
    which the dog crosses on a straight diagonal from one side of the centre line to the
    other, the wall's thickness inside the diagonal's run; the default campaign leaves the
    family out, so a seed's default campaign draws what it drew before the family."""
    from benchmarks.campaign import family_counts
    from benchmarks.campaign_scenes import DEFAULT_FAMILIES

    limit = narrowest_passable_width(Team(), 0.0).width_m
    for case in make_cases({"weave": 4}, seed=3):
        path = write_case(case, tmp_path)
        assert check_scene(path) == []
        scene = yaml.safe_load(path.read_text(encoding="utf-8"))
        low, high = scene["obstacles"]
        gap = (high["center"][1] - high["size"][1] / 2) - (low["center"][1] + low["size"][1] / 2)
        assert gap == pytest.approx(case.width_m, abs=2e-4)
        assert 1.1 * limit - 1e-3 <= case.width_m <= 1.6 * limit + 1e-3
        assert low["center"][1] + low["size"][1] / 2 == pytest.approx(-case.width_m / 2,
                                                                      abs=2e-4)
        (x0, y0), (xa, ya), (xb, yb), (x1, y1) = scene["quadruped"]["waypoints"]
        side, run = case.params["side_m"], case.params["run_m"]
        assert (ya, yb, y1) == (-side, side, side) and 0.15 <= side <= 0.45
        assert xa < low["center"][0] - low["size"][0] / 2
        assert xb > low["center"][0] + low["size"][0] / 2
        assert xb - xa == pytest.approx(2.0 * run, abs=2e-3)
    assert "weave" not in DEFAULT_FAMILIES and "weave" not in family_counts(30, None)
    assert family_counts(4, "weave") == {"weave": 4}
