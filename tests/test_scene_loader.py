"""Scene files (DESIGN.md section 4): every obstacle kind, every input kind, every error path."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest
import trimesh
from PIL import Image

from environments.generators import SCENES_DIR, doorway_mesh
from environments.obstacles import Box, Cylinder, Mesh, OccupancyGrid, Prism
from environments.routes import DEFAULT_RAMP_S, CsvRoute, PlannedRoute, WaypointRoute
from environments.scene import load, scene_from_dict
from planner.errors import ConfigError, InfeasibleError, InputError, SceneError


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def small_map(tmp_path, name="map", *, negate=0, mode="trinary", free_thresh=0.25,
              origin=(0.0, 0.0, 0.0)):
    """A 40 x 20 map at 0.1 m: free inside, a wall of occupied cells at columns 18-21."""
    img = np.full((20, 40), 254, dtype=np.uint8)
    img[:, 18:22] = 0
    img[8:12, 18:22] = 254  # a 0.4 m door in the wall
    if negate:
        img = 255 - img
    Image.fromarray(img).save(tmp_path / f"{name}.pgm")
    write(tmp_path, f"{name}.yaml", f"""\
        image: {name}.pgm
        resolution: 0.1
        origin: [{origin[0]}, {origin[1]}, {origin[2]}]
        negate: {negate}
        occupied_thresh: 0.65
        free_thresh: {free_thresh}
        mode: {mode}
        """)
    return tmp_path / f"{name}.yaml"


def test_every_obstacle_kind_loads(tmp_path):
    doorway_mesh().export(tmp_path / "door.obj")
    small_map(tmp_path)
    p = write(tmp_path, "scene.yaml", """\
        name: all-kinds
        bounds: {min: [-3, -5, 0], max: [16, 5, 3]}
        obstacles:
          - {type: box, center: [3.0, 3.0, 1.0], size: [1.0, 0.5, 2.0], yaw: 0.3}
          - {type: cylinder, center: [3.0, -3.0, 1.5], radius: 0.3, height: 3.0}
          - {type: prism, polygon: [[9, 3], [11, 3], [11, 4], [9, 4]], z: [0, 2]}
          - {type: mesh, file: door.obj, scale: 1.0, translation: [1.0, 0.0, 0.0], yaw: 0.0}
          - {type: occupancy_grid, file: map.yaml, height: 2.5, unknown: free}
        quadruped:
          waypoints: [[0, 0], [6, 0], [12, -1]]
          speed: 0.4
        team: {clearance: 0.15}
        """)
    sc = load(p)
    kinds = [type(o) for o in sc.scene.obstacles]
    assert kinds == [Box, Cylinder, Prism, Mesh, OccupancyGrid]
    assert sc.team.clearance == 0.15
    assert isinstance(sc.route, WaypointRoute) and sc.route.speed == 0.4
    assert sc.scene.bounds.contains(np.array([[0, 0, 1.5], [20, 0, 1]])).tolist() == [True, False]
    # The mesh moved by 1 m: the door wall's face is at x = 7 - 0.1.
    d = sc.scene.world.distance(np.array([[6.5, 3.0, 1.5]])).distance[0]
    assert d == pytest.approx(0.4, abs=1e-9)
    # The box is rotated by its yaw: a point on its rotated long axis is inside.
    u = np.array([math.cos(0.3), math.sin(0.3)]) * 0.45
    assert sc.scene.world.distance(np.array([[3 + u[0], 3 + u[1], 1.0]])).distance[0] < 0


@pytest.mark.parametrize("suffix", ["stl", "obj", "ply", "glb"])
def test_bare_mesh_in_every_format(tmp_path, suffix):
    path = tmp_path / f"wall.{suffix}"
    doorway_mesh().export(path)
    sc = load(path, start=(0.0, 0.0), goal=(12.0, 0.0))
    assert isinstance(sc.scene.obstacles[0], Mesh)
    # STL and GLB store float32 vertices.
    np.testing.assert_allclose(sc.scene.obstacles[0].mesh.volume, doorway_mesh().volume,
                               rtol=1e-5)
    # The flight volume takes in the route with room for the team.
    assert sc.scene.bounds.lower[0] < -1.25 and sc.scene.bounds.upper[0] > 13.25
    assert isinstance(sc.route, PlannedRoute)


def test_bare_map_needs_a_route_and_reports_a_gap_too_narrow(tmp_path):
    path = small_map(tmp_path)
    with pytest.raises(SceneError, match="needs the dog's route"):
        load(path)
    # The only way through the wall is its 0.4 m door: the dog fits, the team does not.
    with pytest.raises(InfeasibleError, match=r"gap 0.40 m wide at \(1.8\d, 1.00\); "
                                              r"this team needs at least 1.46 m"):
        load(path, start=(0.5, 1.0), goal=(3.5, 1.0), team={"r_dog": 0.1})
    sc = load(path, waypoints=[(0.5, 1.0), (3.5, 1.0)], team={"r_dog": 0.1})
    assert isinstance(sc.scene.obstacles[0], OccupancyGrid)
    assert sc.team.r_dog == 0.1
    np.testing.assert_allclose(sc.scene.bounds.upper[:2], [4.0, 2.0])


def test_scene_load_does_not_resolve_registered_names():
    # Registered names are planner.pipeline.load's job (tests/test_pipeline.py).
    with pytest.raises(SceneError, match="narrow-gap-v0: no such file"):
        load("narrow-gap-v0")


def test_trajectory_and_start_goal_routes(tmp_path):
    (tmp_path / "dog.csv").write_text("t,x,y\n0,0,0\n10,3,0\n20,6,1\n")
    p = write(tmp_path, "s.yaml", """\
        obstacles: []
        quadruped: {trajectory: dog.csv}
        """)
    sc = load(p)
    assert isinstance(sc.route, CsvRoute) and sc.route.duration == 20.0
    assert sc.name == "s"
    sc2 = load(p, waypoints=[[0, 0], [5, 0]], speed=0.5)
    # 10 s of walking plus the default start and stop ramps (each costs half its time)
    assert isinstance(sc2.route, WaypointRoute) and sc2.route.duration == pytest.approx(
        10.0 + DEFAULT_RAMP_S)
    with pytest.raises(SceneError, match="speed does not apply to a trajectory"):
        load(p, speed=0.5)
    # A speed alone changes how the file's waypoints are walked.
    q = write(tmp_path, "w.yaml", """\
        quadruped: {waypoints: [[0, 0], [6, 0]], speed: 0.3}
        """)
    assert load(q).route.duration == pytest.approx(20.0 + DEFAULT_RAMP_S)
    assert load(q, speed=0.6).route.duration == pytest.approx(10.0 + DEFAULT_RAMP_S)


def test_bundled_scene_files_load():
    for f in ("narrow_gap.yaml", "warehouse.yaml"):
        sc = load(SCENES_DIR / f)
        assert sc.scene.obstacles


def test_scene_from_dict_for_factories(tmp_path):
    sc = scene_from_dict({"name": "x", "obstacles": [{"type": "box", "center": [0, 0, 1],
                                                     "size": [1, 1, 2]}],
                          "quadruped": {"waypoints": [[-3, 0], [-3, 5]]}},
                         source="factory", base_dir=tmp_path)
    assert sc.name == "x" and len(sc.scene.obstacles) == 1


BAD_OBSTACLES = [
    ("{type: box, center: [0, 0, 1], size: [1, -1, 2]}", r"obstacles\[0\]\.size: sizes must "
                                                         r"be > 0 m, got \[1.0, -1.0, 2.0\]"),
    ("{type: box, center: [0, 0], size: [1, 1, 2]}", r"obstacles\[0\]\.center: expected a list "
                                                     "of 3 numbers"),
    ("{type: box, center: [0, .nan, 1], size: [1, 1, 2]}", r"obstacles\[0\]\.center: expected "
                                                           "a finite number"),
    ("{type: box, center: [0, 0, 1], size: [1, .inf, 2]}", "finite"),
    ("{type: box, center: [0, 0, 1], size: [1, one, 2]}", r"size: expected a number, got 'one'"),
    ("{type: box, center: [0, 0, 1], sise: [1, 1, 2]}", "did you mean 'size'"),
    ("{type: boxx, center: [0, 0, 1], size: [1, 1, 2]}", "unknown obstacle type 'boxx'.*did you "
                                                         "mean 'box'"),
    ("{center: [0, 0, 1]}", r"obstacles\[0\]\.type: missing 'type'"),
    ("{type: box, center: [0, 0, 1]}", r"obstacles\[0\]\.size: missing required field"),
    ("{type: cylinder, center: [0, 0, 1], radius: -0.2, height: 1}", r"radius: must be > 0 m"),
    ("{type: prism, polygon: [[0, 0], [1, 0]], z: [0, 1]}", "at least 3"),
    ("{type: prism, polygon: [[0, 0], [1, 1], [1, 0], [0, 1]], z: [0, 1]}", "not a simple "
                                                                           "polygon"),
    ("{type: prism, polygon: [[0, 0], [1, 0], [0, 1]], z: [1, 0]}", "zmax > zmin"),
    ("{type: mesh, file: missing.stl}", r"obstacles\[0\]\.file: file 'missing.stl' not found"),
    ("{type: mesh, file: door.stl, scale: 0}", r"scale: must be > 0"),
    ("{type: occupancy_grid, file: map.yaml, unknown: maybe}", r"unknown: expected 'occupied' "
                                                               "or 'free'"),
    ("{type: occupancy_grid, file: map.yaml, height: -1}", r"height: must be > 0 m"),
    ("[1, 2, 3]", r"obstacles\[0\]: expected a mapping"),
]


@pytest.mark.parametrize("obstacle, match", BAD_OBSTACLES)
def test_bad_obstacles_name_file_field_and_value(tmp_path, obstacle, match):
    doorway_mesh().export(tmp_path / "door.stl")
    small_map(tmp_path)
    p = write(tmp_path, "bad.yaml", f"""\
        obstacles:
          - {obstacle}
        quadruped: {{waypoints: [[0, 0], [1, 0]]}}
        """)
    with pytest.raises(SceneError, match=match) as info:
        load(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)


BAD_FILES = [
    ("name: x\nobstacles: [\n", "invalid YAML at line"),
    ("", "the file is empty"),
    ("- 1\n- 2\n", "expected a mapping of scene fields"),
    ("obstacle: []\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n", "did you mean 'obstacles'"),
    ("obstacles: {a: 1}\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n", "expected a list of "
                                                                      "obstacles"),
    ("obstacles: []\n", "missing the dog's route"),
    ("quadruped: {waypoints: [[0, 0], [1, 0]], start: [0, 0], goal: [1, 1]}\n",
     "exactly one of.*got several"),
    ("quadruped: {waypoints: [[0, 0], [1, 0]], speed: 0}\n", r"quadruped\.speed: must be > 0"),
    ("quadruped: {waypoints: [[0, 0], [1, 0]], speed: -1}\n", "must be > 0 m/s"),
    ("quadruped: {waypoints: [[0, 0], [1, 0]], sped: 1}\n", "did you mean 'speed'"),
    ("quadruped: {waypoints: [[0, 0], [1, 0]], corner_shape: arcs}\n", "did you mean 'arc'"),
    ("quadruped: {waypoints: [[0, 0], [1, 0]], ramp: -1}\n", r"quadruped\.ramp: must be >= 0 s"),
    ("quadruped: {waypoints: [[0, 0], [1, 0]], ramp: .inf}\n", r"quadruped\.ramp: .*finite"),
    ("quadruped: {waypoints: [[0, 0]]}\n", "at least 2"),
    ("quadruped: {waypoints: [[0, 0], [1, .nan]]}\n", "finite"),
    ("quadruped: {start: [0, 0]}\n", r"quadruped\.goal: start and goal go together"),
    ("quadruped: {trajectory: none.csv}\n", "file 'none.csv' not found"),
    ("bounds: {min: [0, 0, 0], max: [1, -1, 1]}\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n",
     r"bounds\.max: need bounds\.min < bounds\.max"),
    ("bounds: {min: [0, 0], max: [1, 1, 1]}\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n",
     r"bounds\.min: expected a list of 3"),
    ("bounds: {lo: [0, 0, 0]}\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n", "unknown bounds "
                                                                           "field 'lo'"),
    ("team: {l00: 1}\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n", r"team\.l00.*did you mean "
                                                                  "'l0'"),
    ("team: {r_drone: -1}\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n", r"team\.r_drone: must "
                                                                       "be > 0"),
    ("name: [1]\nquadruped: {waypoints: [[0, 0], [1, 0]]}\n", "name: expected text"),
    ("quadruped: {waypoints: [[0, 0], [1, 0], [0, 0]]}\n",
     r"quadruped\.waypoints\[1\]: the route turns back on itself"),
]


@pytest.mark.parametrize("text, match", BAD_FILES)
def test_bad_scene_files(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        load(p)
    assert "\n" not in str(info.value)
    assert str(p) in str(info.value) or isinstance(info.value, ConfigError)


def test_missing_unreadable_and_wrong_kind_of_file(tmp_path):
    with pytest.raises(SceneError, match="nothing.yaml: no such file"):
        load(tmp_path / "nothing.yaml")
    with pytest.raises(SceneError, match="is a folder"):
        load(tmp_path)
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(SceneError, match="unsupported file type '.txt'"):
        load(tmp_path / "x.txt")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(SceneError, match="cannot read the file"):
        load(tmp_path / "bin.yaml")


def test_truncated_and_open_meshes(tmp_path):
    (tmp_path / "empty.stl").write_bytes(b"solid x\nendsolid x\n")
    with pytest.raises(SceneError, match="no triangles|cannot read mesh"):
        load(tmp_path / "empty.stl", start=(0, 0), goal=(1, 0))
    good = tmp_path / "good.stl"
    doorway_mesh().export(good)
    (tmp_path / "cut.stl").write_bytes(good.read_bytes()[:200])
    with pytest.raises(SceneError, match="no triangles|cannot read mesh|not watertight"):
        load(tmp_path / "cut.stl", start=(0, 0), goal=(1, 0))
    # A box with one triangle missing has a hole: refused, naming the problem.
    holed = trimesh.creation.box()
    holed.update_faces(np.arange(len(holed.faces)) != 0)
    holed.export(tmp_path / "open.ply")
    with pytest.raises(SceneError, match="not watertight"):
        load(tmp_path / "open.ply", start=(-3, 0), goal=(3, 0))


@pytest.mark.parametrize("text", [t for t, _ in BAD_FILES] + [
    f"obstacles:\n  - {o}\nquadruped: {{waypoints: [[0, 0], [1, 0]]}}\n"
    for o, _ in BAD_OBSTACLES])
def test_command_exits_2_with_one_line(tmp_path, capsys, text):
    """Every bad scene file above, through plan-from-map: exit 2, one line, nothing written."""
    from planner.cli import main

    doorway_mesh().export(tmp_path / "door.stl")
    small_map(tmp_path)
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    out = tmp_path / "out"
    code = main([str(p), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and str(p) in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("args", [
    ["nothing.yaml"], ["wall.stl"], ["map.yaml"], ["cut.stl", "--start", "0,0", "--goal", "1,0"],
    ["map.yaml", "--start", "0.5,1", "--goal", "50,1"],
    ["map.yaml", "--start", "1.9,1", "--goal", "3.5,1"]])
def test_command_exits_2_for_bad_maps_meshes_and_routes(tmp_path, capsys, monkeypatch, args):
    from planner.cli import main

    monkeypatch.chdir(tmp_path)
    small_map(tmp_path)
    doorway_mesh().export(tmp_path / "wall.stl")
    (tmp_path / "cut.stl").write_bytes((tmp_path / "wall.stl").read_bytes()[:200])
    code = main(args + ["--out", "out", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert args[0] in err
    assert not (tmp_path / "out").exists()


def test_quadruped_ramp_gives_a_smooth_start(tmp_path):
    p = tmp_path / "ramp.yaml"
    p.write_text("quadruped: {waypoints: [[0, 0], [6, 0]], speed: 0.3, ramp: 2.0}\n")
    route = load(p).route
    assert route.duration == pytest.approx(6.0 / 0.3 + 2.0, abs=1e-9)
    d = route.sample(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(d.velocity[:, 0], [0.0, 0.15, 0.3], atol=1e-12)


def test_bounds_margin_of_points_and_of_their_horizontal_positions():
    """Bounds.margin: the signed distance to the nearest face of 3-D points, and to the
    nearest side (x, y faces alone) of 2-D positions; negative outside."""
    from environments.scene import Bounds

    b = Bounds(np.array([0.0, -1.0, 0.0]), np.array([4.0, 1.0, 3.0]))
    np.testing.assert_allclose(b.margin(np.array([[1.0, 0.0, 0.2], [3.5, 0.5, 1.5]])),
                               [0.2, 0.5], atol=1e-12)  # the floor, then the ymax side
    np.testing.assert_allclose(b.margin(np.array([[1.0, 0.0], [3.5, 0.5], [4.3, 0.0]])),
                               [1.0, 0.5, -0.3], atol=1e-12)
