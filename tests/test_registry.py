"""The scenario registry, the generators and check_scene over every registered scenario."""

from __future__ import annotations

import numpy as np
import pytest

from environments.checker import check_scene
from environments.generators import (
    PAPER_MIXED_GAP,
    PAPER_MIXED_PASSAGE_X,
    SCENES_DIR,
    corridor_turn,
    doorway,
    doorway_mesh,
    narrow_gap,
    pillar_forest,
    pillar_forest_narrows,
    slalom,
)
from environments.registry import builtin_registry, make, names
from environments.routes import DEFAULT_RAMP_S, StraightRoute
from environments.scenario import Scenario
from planner.errors import ConfigError, InputError
from planner.model.formation import Team, team_motion

EXPECTED = {"narrow-gap-v0", "slalom-v0", "corridor-turn-v0", "pillar-forest-v0",
            "pillar-forest-v1", "doorway-v0", "depot-v0", "tb3-sandbox-v0", "paper-mixed-v0",
            "paper-hardware-v0"}


def test_every_scenario_is_registered_and_described():
    assert EXPECTED <= set(names())
    desc = builtin_registry().describe()
    assert all(desc[n] for n in EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_check_scene_passes_for_every_registered_scenario(name):
    sc = make(name)
    assert isinstance(sc, Scenario)
    assert check_scene(sc) == []


@pytest.mark.parametrize("file", ["narrow_gap.yaml", "warehouse.yaml"])
def test_check_scene_passes_for_the_bundled_scene_files(file):
    assert check_scene(SCENES_DIR / file) == []


def test_check_scene_reports_what_does_not_load(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("obstacles: [{type: sphere}]\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n")
    (problem,) = check_scene(bad)
    assert "does not load" in problem and "unknown obstacle type 'sphere'" in problem


def test_check_scene_reports_route_collisions_and_start_formation():
    sc = narrow_gap(width=1.6, offset=0.0)
    blocked = Scenario(name="blocked", scene=sc.scene,
                       route=StraightRoute(start=(0.0, 3.0), heading=0.0, length=12.0),
                       team=sc.team)
    problems = check_scene(blocked)
    assert any("the dog's route hits an obstacle near (5." in p for p in problems)
    # Start in the gap: agents 2 and 3 of the reference formation are inside the wall.
    close = Scenario(name="close", scene=sc.scene,
                     route=StraightRoute(start=(6.6, 0.0), heading=0.0, length=1.0),
                     team=sc.team)
    assert any("drone q2" in p and "from an obstacle" in p for p in check_scene(close))
    import dataclasses

    ack = dataclasses.replace(close, metadata={"start_in_collision": True})
    assert not any("reference formation" in p for p in check_scene(ack))


def test_narrow_gap_geometry_matches_its_metadata():
    sc = make("narrow-gap-v0", width=1.5, offset=0.2, gap_length=0.8)
    m = sc.metadata
    assert (m["width"], m["offset"], m["gap_x"], m["gap_length"]) == (1.5, 0.2, 6.0, 0.8)
    assert m["gap_centre_y"] == pytest.approx(-0.2)
    # 12 m at 0.3 m/s plus the default start and stop ramps (each costs half its time)
    assert sc.route.duration == pytest.approx(40.0 + DEFAULT_RAMP_S)
    w = sc.scene.world
    # At the gap's centre the nearest walls are half the width away on either side.
    d = w.distance(np.array([[6.0, -0.2, 1.5]])).distance[0]
    assert d == pytest.approx(0.75, abs=1e-9)
    # The wall spans the whole flight volume across y: no way round.
    lo, hi = sc.scene.bounds.lower, sc.scene.bounds.upper
    for y in (lo[1], hi[1]):
        assert w.distance(np.array([[6.0, y, 1.5]])).distance[0] < 0
    # Just in front of the wall its face is gap_length / 2 from the centre.
    assert w.distance(np.array([[5.0, 2.0, 1.5]])).distance[0] == pytest.approx(0.6, abs=1e-9)


def test_paper_mixed_passage_keeps_the_schedule_clear():
    sc = make("paper-mixed-v0")
    team = sc.team
    t = np.linspace(0.0, sc.duration, 3501)  # every 10 ms (3 mm of the dog's travel)
    motion = team_motion(team, sc.baseline.sample(t), sc.route.sample(t))
    world = sc.scene.world
    clear = min(world.path_clearance(motion.positions[:, i, :], team.r_drone).min()
                for i in range(team.n_agents))
    assert clear >= team.clearance  # >= r_drone + clearance between centres and walls
    # And the passage matters: the reference shape would not fit through it.
    from planner.model.formation import reference_shape_width

    assert reference_shape_width(team, team.reference_design()[:4]) > PAPER_MIXED_GAP
    assert reference_shape_width(team, np.array([0.5, 0.7, team.theta2_0, team.theta3_0])) \
        < PAPER_MIXED_GAP
    x0, x1 = PAPER_MIXED_PASSAGE_X
    dog = sc.route.sample(np.array([15.0, 25.0])).position[:, 0]
    assert dog[0] < x0 < x1 < dog[1]


def test_the_pinched_pillar_forest_meets_its_channel_at_each_narrows():
    """v1 sets a pillar pair tangent to both channel edges at each narrows (so the free width
    across the route there is the channel, to float precision), then draws v0's random
    pillars around them under v0's rules."""
    sc = pillar_forest_narrows(seed=2, channel=1.55, narrows=2, radius=0.2)
    meta, pillars = sc.metadata, sc.metadata["pillars"]
    assert meta["narrows_x"] == pytest.approx([3.0 + 10.0 / 3, 3.0 + 20.0 / 3], abs=1e-12)
    assert len(pillars) == 2 * 2 + 14 == len(sc.scene.obstacles)
    for k, x in enumerate(meta["narrows_x"]):
        (xa, ya), (xb, yb) = pillars[2 * k], pillars[2 * k + 1]
        assert xa == xb == x
        assert (ya - 0.2) - (yb + 0.2) == pytest.approx(1.55, abs=1e-12)
    assert min(abs(y) - 0.2 for _, y in pillars) == pytest.approx(1.55 / 2, abs=1e-12)
    for i, (xi, yi) in enumerate(pillars):
        for xj, yj in pillars[max(i + 1, 4):]:
            assert np.hypot(xi - xj, yi - yj) - 0.4 >= 1.0 - 1e-12
    assert sc.name == "pillar-forest-v1" and "met at x = 6.33, 9.67 m" in sc.description


def test_generators_take_keyword_parameters_and_validate():
    assert make("slalom-v0", n_baffles=2).metadata["n_baffles"] == 2
    assert make("corridor-turn-v0", width=1.8).metadata["width"] == 1.8
    a = pillar_forest(seed=3)
    b = pillar_forest(seed=3)
    c = pillar_forest(seed=4)
    assert a.metadata["pillars"] == b.metadata["pillars"] != c.metadata["pillars"]
    assert min(abs(y) for _, y in a.metadata["pillars"]) - 0.2 >= a.metadata["channel"] / 2
    assert make("depot-v0", team={"r_dog": 0.2}).team.r_dog == 0.2
    assert make("pillar-forest-v1", narrows=3).metadata["narrows"] == 3
    assert make("narrow-gap-v0", team=Team(l0=1.1)).team.l0 == 1.1
    with pytest.raises(TypeError):
        make("narrow-gap-v0", widht=1.5)
    with pytest.raises(InputError, match="no scenario named 'slalom'; did you mean"):
        make("slalom")


@pytest.mark.parametrize("factory, kwargs, match", [
    (narrow_gap, dict(width=0.0), r"narrow_gap\.width: must be > 0"),
    (narrow_gap, dict(width=float("nan")), "finite"),
    (narrow_gap, dict(offset=1.0, width=1.6), "outside the gap"),
    (narrow_gap, dict(gap_length=13.0), "must exceed gap_length"),
    (narrow_gap, dict(width=7.9, offset=0.5), "does not fit in the flight volume"),
    (narrow_gap, dict(speed=-0.3), r"narrow_gap\.speed"),
    (slalom, dict(n_baffles=0), "integer >= 1"),
    (slalom, dict(passage=6.0), "narrower than the corridor"),
    (corridor_turn, dict(leg=3.0), "must exceed entry"),
    (pillar_forest, dict(channel=7.0), "leaves no room"),
    (pillar_forest, dict(n_pillars=500), "could place only"),
    (pillar_forest, dict(seed=1.5), "integer seed"),
    (pillar_forest_narrows, dict(narrows=0), r"pillar_forest\.narrows: must be an integer >= 1"),
    (pillar_forest_narrows, dict(n_pillars=500), "could place only"),
    (doorway, dict(speed=0.0), r"doorway\.speed"),
    (doorway, dict(door_width=9.0), "smaller than the wall"),
    (doorway, dict(offset=1.2), "outside the door"),
])
def test_bad_generator_parameters(factory, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        factory(**kwargs)


def test_bundled_doorway_mesh_is_the_generated_one():
    import trimesh

    bundled = trimesh.load(SCENES_DIR / "doorway.stl", force="mesh")
    ref = doorway_mesh()
    assert bundled.is_watertight
    assert bundled.volume == pytest.approx(ref.volume, rel=1e-6)
    np.testing.assert_allclose(bundled.bounds, ref.bounds, atol=1e-6)
    sc = doorway()
    w = sc.scene.world
    # In the doorway's middle the jambs are 1.0 m away; the lintel 0.8 m above z = 1.5.
    assert w.distance(np.array([[6.0, 0.0, 1.5]])).distance[0] == pytest.approx(0.8, abs=1e-6)
    assert w.distance(np.array([[6.0, 0.0, 1.0]])).distance[0] == pytest.approx(1.0, abs=1e-6)
    assert w.distance(np.array([[6.0, 2.0, 1.5]])).distance[0] < 0  # inside the wall
    # Other door sizes are built in memory; same geometry rules.
    narrow = doorway(door_width=1.6)
    assert narrow.scene.world.distance(np.array([[6.0, 0.0, 1.0]])).distance[0] == \
        pytest.approx(0.8, abs=1e-6)
    assert check_scene(narrow) == []


def test_check_scene_reports_corners_too_tight_for_the_team():
    from environments.routes import WaypointRoute

    sc = narrow_gap()
    tight = Scenario(name="tight", scene=None, team=sc.team,
                     route=WaypointRoute(np.array([[0, 0], [5, 0], [5, 5]]), speed=0.3,
                                         corner_radius=0.2))
    (problem,) = check_scene(tight)
    # 0.3 m/s on a 0.2 m corner: 1.5 rad/s, and 0.3 + 1.5 * 1.25 > 1.0 m/s.
    assert "turns at up to 1.50 rad/s" in problem and "v_max = 1.0 m/s" in problem


def test_python_m_environments_checks_everything(capsys, tmp_path):
    from environments.__main__ import main

    assert main([]) == 0
    out = capsys.readouterr().out
    assert "FAIL" not in out and "environments/scenes/warehouse.yaml" in out
    bad = tmp_path / "bad.yaml"
    bad.write_text("obstacles: []\n")
    assert main(["narrow-gap-v0", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "ok   narrow-gap-v0" in out and "FAIL" in out and "missing the dog's route" in out
