"""Gazebo SDF worlds in: each element against the same scene written as YAML, or against the
analytic distance where YAML has no such obstacle (spheres, tilted cylinders, planes).

The worlds are written here, one per group of elements; each YAML twin lists the obstacles a
reader of the SDF must find, and both must load to the same obstacles, the same flight volume,
the same dog route and the same plan.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import trimesh

from environments.obstacles import Box, Cylinder, Mesh
from environments.scene import load_mesh_file
from environments.sdf import (
    FUEL_CACHE_VAR,
    RESOURCE_PATH_VAR,
    circumscribed_sphere,
    read_sdf_world,
)
from planner import pipeline
from planner.errors import SceneError

START, GOAL = (0.0, 0.0), (12.0, 0.0)
# The flight volume of a bare world (environments/scene.py): the obstacles and the route with
# l1_0 + r_drone + clearance + 1 m = 2.6 m around it, up to z_d + 0.35 m + 0.5 m = 2.35 m.
BOUNDS = "bounds: {min: [-2.6, -2.6, 0.0], max: [14.6, 2.6, 2.35]}"


def _sdf(body: str) -> str:
    return f'<?xml version="1.0"?>\n<sdf version="1.9">\n{textwrap.dedent(body)}\n</sdf>\n'


def _static_model(name: str, pose: str, geometry: str) -> str:
    """A static model of one link with one collision of ``geometry`` (SDF text)."""
    return (f'<model name="{name}"><static>true</static><pose>{pose}</pose><link name="l">'
            f'<collision name="c"><geometry>{geometry}</geometry></collision></link></model>')


def _world(name: str, models: list[str]) -> str:
    return f'<world name="{name}">' + "".join(models) + "</world>"


def _write(path, text: str):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def _cube_stl(path, edge: float = 0.5):
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(edge, edge, edge)).export(path)
    return path


PRIMITIVES = _sdf("""
<world name="primitives">
  <model name="ground_plane"><static>true</static>
    <link name="link"><collision name="collision"><geometry>
      <plane><normal>0 0 1</normal><size>100 100</size></plane>
    </geometry></collision></link>
  </model>
  <!-- a box yawed 0.3 rad, placed by the model's, the link's and the collision's poses -->
  <model name="crate"><static>true</static><pose>4 1.8 0 0 0 0.2</pose>
    <link name="base"><pose>0 0 0.5 0 0 0.1</pose>
      <collision name="c"><pose>0 0.2 0.5 0 0 0</pose>
        <geometry><box><size>1 0.6 2</size></box></geometry></collision>
      <visual name="v"><geometry><box><size>9 9 9</size></box></geometry></visual>
    </link>
  </model>
  <model name="pillar"><static>true</static><pose>6 -2 1 0 0 0</pose>
    <link name="l"><collision name="c"><geometry>
      <cylinder><radius>0.3</radius><length>2</length></cylinder>
    </geometry></collision></link>
  </model>
  <!-- a nested model inside a model turned a quarter turn, in degrees -->
  <model name="shelf"><static>true</static><pose degrees="true">9 -3.2 0 0 0 90</pose>
    <model name="board"><pose>1 0 0.5 0 0 0</pose>
      <link name="l"><collision name="c"><geometry>
        <box><size>0.4 0.6 1</size></box></geometry></collision></link>
    </model>
  </model>
  <!-- rolled a quarter turn: its local y axis stands vertical -->
  <model name="beam"><static>true</static><pose>2 -2 1 1.5707963267948966 0 0</pose>
    <link name="l"><collision name="c"><geometry>
      <box><size>1 2 1</size></box></geometry></collision></link>
  </model>
  <model name="rock"><static>true</static><pose>10.5 1.9 0.5 0 0 0.25</pose>
    <link name="l"><collision name="c"><geometry>
      <mesh><uri>meshes/rock.stl</uri><scale>2 2 2</scale></mesh>
    </geometry></collision></link>
  </model>
  <model name="robot"><pose>1 1 0 0 0 0</pose>
    <link name="body"><collision name="c"><geometry><box><size>5 5 5</size></box></geometry>
    </collision></link>
  </model>
</world>""")

PRIMITIVES_YAML = f"""
name: primitives
{BOUNDS}
obstacles:
  - {{type: box, center: [{4 - 0.2 * math.sin(0.3)}, {1.8 + 0.2 * math.cos(0.3)}, 1.0],
      size: [1, 0.6, 2], yaw: 0.3}}
  - {{type: cylinder, center: [6, -2, 1], radius: 0.3, height: 2}}
  - {{type: box, center: [9, -2.2, 0.5], size: [0.4, 0.6, 1], yaw: {math.pi / 2}}}
  - {{type: box, center: [2, -2, 1], size: [1, 1, 2], yaw: 0.0}}
  - {{type: mesh, file: meshes/rock.stl, scale: 2.0, translation: [10.5, 1.9, 0.5], yaw: 0.25}}
"""


def _same_obstacle(a, b) -> None:
    assert type(a) is type(b)
    if isinstance(a, Box):
        np.testing.assert_allclose(a.center, b.center, atol=1e-9)
        np.testing.assert_allclose(a.size, b.size, atol=1e-9)
        assert math.remainder(a.yaw - b.yaw, math.pi) == pytest.approx(0.0, abs=1e-9)
    elif isinstance(a, Cylinder):
        np.testing.assert_allclose(a.center, b.center, atol=1e-9)
        assert (a.radius, a.height) == pytest.approx((b.radius, b.height), abs=1e-12)
    else:
        assert isinstance(a, Mesh)
        np.testing.assert_allclose(np.sort(a.mesh.vertices, axis=0),
                                   np.sort(b.mesh.vertices, axis=0), atol=1e-9)


def _twins(sdf_path, yaml_path):
    """Both files loaded with the same route; checked equal up to the plan."""
    a = pipeline.load(sdf_path, start=START, goal=GOAL)
    b = pipeline.load(yaml_path, start=START, goal=GOAL)
    assert len(a.scene.obstacles) == len(b.scene.obstacles)
    for x, y in zip(a.scene.obstacles, b.scene.obstacles, strict=True):
        _same_obstacle(x, y)
    np.testing.assert_allclose(a.scene.bounds.lower, b.scene.bounds.lower, atol=1e-9)
    np.testing.assert_allclose(a.scene.bounds.upper, b.scene.bounds.upper, atol=1e-9)
    t = np.linspace(0.0, min(a.duration, b.duration), 200)
    assert a.duration == pytest.approx(b.duration, abs=1e-9)
    np.testing.assert_allclose(a.route.sample(t).position, b.route.sample(t).position, atol=1e-9)
    pa, pb = pipeline.plan(a, "quintic"), pipeline.plan(b, "quintic")
    assert (pa.status, pa.reason) == (pb.status, pb.reason)
    np.testing.assert_allclose(pa.t_knots, pb.t_knots, atol=1e-9)
    np.testing.assert_allclose(pa.knots, pb.knots, atol=1e-9)
    da, db = pipeline.desired_trajectory(a, pa), pipeline.desired_trajectory(b, pb)
    ra, rb = pipeline.verify(a.team, a.scene, da), pipeline.verify(b.team, b.scene, db)
    assert ra.ok == rb.ok
    assert ra.min_clearance_m == pytest.approx(rb.min_clearance_m, abs=1e-9)
    return a, pa, ra


def test_primitives_nested_poses_and_meshes_match_their_yaml_twin(tmp_path):
    _cube_stl(tmp_path / "meshes" / "rock.stl")
    world = _write(tmp_path / "primitives.sdf", PRIMITIVES)
    twin = _write(tmp_path / "primitives.yaml", PRIMITIVES_YAML)
    scenario, plan, report = _twins(world, twin)
    # not static: not an obstacle
    assert read_sdf_world(world, load_mesh=load_mesh_file).skipped == ("robot",)
    assert scenario.description == f"bare SDF world {world}"
    assert plan.status == "ok" and report.ok  # the team gets through


POST_MODEL = _sdf("""
<model name="post">
  <static>false</static>
  <link name="l">
    <collision name="shaft"><pose>0 0 1 0 0 0</pose><geometry>
      <cylinder><radius>0.25</radius><length>2</length></cylinder></geometry></collision>
    <collision name="cap"><pose>0 0 2.25 0 0 0</pose><geometry>
      <mesh><uri>model://post/meshes/cap.stl</uri></mesh></geometry></collision>
  </link>
</model>""")

INCLUDES = _sdf("""
<world name="includes">
  <include><uri>model://post</uri><name>post_a</name><pose>4 2 0 0 0 0</pose>
    <static>true</static></include>
  <include><uri>models/post</uri><name>post_b</name><pose>8 -2 0 0 0 0.5</pose>
    <static>true</static></include>
  <model name="yard"><static>true</static><pose>0 0 0 0 0 0.0</pose>
    <include><uri>model://post</uri><name>post_c</name><pose>11 2.1 0 0 0 0</pose></include>
  </model>
  <include><uri>model://post</uri><name>moving_post</name><pose>6 0 0 0 0 0</pose></include>
</world>""")

INCLUDES_YAML = f"""
name: includes
{BOUNDS.replace("2.35", "2.5")}  # the caps reach 2.5 m
obstacles:
  - {{type: cylinder, center: [4, 2, 1], radius: 0.25, height: 2}}
  - {{type: mesh, file: models/post/meshes/cap.stl, translation: [4, 2, 2.25]}}
  - {{type: cylinder, center: [8, -2, 1], radius: 0.25, height: 2}}
  - {{type: mesh, file: models/post/meshes/cap.stl, translation: [8, -2, 2.25], yaw: 0.5}}
  - {{type: cylinder, center: [11, 2.1, 1], radius: 0.25, height: 2}}
  - {{type: mesh, file: models/post/meshes/cap.stl, translation: [11, 2.1, 2.25]}}
"""


def _post_model(root):
    folder = root / "models" / "post"
    _write(folder / "model.config", '<?xml version="1.0"?>\n<model><name>post</name>'
                                    '<sdf version="1.9">post.sdf</sdf></model>\n')
    _write(folder / "post.sdf", POST_MODEL)
    _cube_stl(folder / "meshes" / "cap.stl")
    return folder


def test_includes_resolve_through_the_resource_path_and_match_their_twin(tmp_path,
                                                                         monkeypatch):
    _post_model(tmp_path)
    world = _write(tmp_path / "worlds" / "includes.sdf", INCLUDES)
    twin = _write(tmp_path / "includes.yaml", INCLUDES_YAML)
    # model:// from GZ_SIM_RESOURCE_PATH (the first folder does not hold it); the second
    # include names the folder relative to the world: worlds/models/post
    _post_model(tmp_path / "worlds")
    monkeypatch.setenv(RESOURCE_PATH_VAR, f"{tmp_path / 'nothing'}:{tmp_path / 'models'}")
    _twins(world, twin)
    # a model that is not static, included without an override, is not an obstacle
    assert read_sdf_world(world, load_mesh=load_mesh_file).skipped == ("moving_post",)


def test_spheres_tilted_cylinders_and_walls_against_the_analytic_distance(tmp_path):
    world = _write(tmp_path / "shapes.sdf", _sdf(_world("shapes", [
        _static_model("ball", "2 0 1.5 0 0 0", "<sphere><radius>0.5</radius></sphere>"),
        _static_model("log", "6 0 0.4 0 1.5707963267948966 0",
                      "<cylinder><radius>0.4</radius><length>3</length></cylinder>"),
        _static_model("wall", "0 3 1 0 0 0",
                      "<plane><normal>0 -1 0</normal><size>20 2</size></plane>")])))
    ball, log, wall = read_sdf_world(world, load_mesh=load_mesh_file).obstacles
    assert isinstance(ball, Mesh) and isinstance(log, Mesh) and isinstance(wall, Box)
    from environments.scene import Scene

    rng = np.random.default_rng(4)
    # sphere: |p - c| - r; the polyhedron circumscribes it by at most 0.7 % of r
    p = np.array([2.0, 0.0, 1.5]) + rng.normal(size=(40, 3)) * 1.5
    p = p[np.linalg.norm(p - [2.0, 0.0, 1.5], axis=1) > 0.6]
    got = Scene("b", obstacles=(ball,)).clearance(p)
    exact = np.linalg.norm(p - [2.0, 0.0, 1.5], axis=1) - 0.5
    assert np.all(got <= exact + 1e-9) and np.all(got >= exact - 0.0035)
    # cylinder lying along x (pitched a quarter turn): distance to its side, away from the ends
    q = np.column_stack([rng.uniform(5.0, 7.0, 40), rng.uniform(-2, 2, 40),
                         rng.uniform(1.0, 2.5, 40)])
    got = Scene("l", obstacles=(log,)).clearance(q)
    exact = np.hypot(q[:, 1], q[:, 2] - 0.4) - 0.4
    assert np.all(got <= exact + 1e-9) and np.all(got >= exact - 0.4 * 0.0013)
    # the wall faces -y at y = 3: a 5 cm slab behind it, 20 m long and 2 m high around z = 1
    np.testing.assert_allclose(wall.center, [0.0, 3.025, 1.0], atol=1e-12)
    np.testing.assert_allclose(sorted(wall.size), [0.05, 2.0, 20.0], atol=1e-12)
    assert Scene("w", obstacles=(wall,)).clearance(np.array([[1.0, 1.0, 1.0]]))[0] == \
        pytest.approx(2.0, abs=1e-9)


@pytest.mark.parametrize(("body", "message"), [
    ("""<model name="hill"><static>true</static><link name="l"><collision name="c"><geometry>
        <heightmap><uri>hill.png</uri></heightmap></geometry></collision></link></model>""",
     r"world\[w\]/model\[hill\]/link\[l\]/collision\[c\]/geometry/heightmap: <heightmap> "
     r"geometry is not supported"),
    ("""<include><uri>https://fuel.gazebosim.org/1.0/OpenRobotics/models/Table</uri>
        </include>""",
     r"world\[w\]/include/uri: cannot resolve URI 'https://fuel.gazebosim.org/.*': the model "
     r"is not in the Fuel cache .*empty-fuel-cache \(nothing is downloaded"),
    ("<include><uri>ftp://example.org/m</uri></include>",
     r"world\[w\]/include/uri: cannot resolve URI 'ftp://example.org/m': only model://"),
    ("<include><uri>model://no_such_model</uri></include>",
     r"world\[w\]/include/uri: cannot resolve URI 'model://no_such_model': not found in .*"
     r"\(set GZ_SIM_RESOURCE_PATH\)"),
    ("""<model name="m"><static>true</static><link name="l"><collision name="c"><geometry>
        <mesh><uri>meshes/missing.stl</uri></mesh></geometry></collision></link></model>""",
     r"world\[w\]/model\[m\]/link\[l\]/collision\[c\]/geometry/mesh/uri: cannot resolve "
     r"URI 'meshes/missing.stl'"),
    ("""<model name="m"><static>true</static><pose>1 2 three 0 0 0</pose></model>""",
     r"world\[w\]/model\[m\]/pose: expected 6 numbers, got '1 2 three 0 0 0'"),
    ("""<model name="m"><static>true</static><link name="l"><pose relative_to="other">
        0 0 0 0 0 0</pose></link></model>""",
     r"world\[w\]/model\[m\]/link\[l\]/pose: pose relative_to='other' is not supported"),
    ("""<model name="m"><static>true</static><link name="l"><collision name="c"><geometry>
        <box><size>1 0 1</size></box></geometry></collision></link></model>""",
     r"world\[w\]/model\[m\]/link\[l\]/collision\[c\]/geometry/box: box sizes must be "
     r"> 0 m"),
    ("""<model name="m"><static>maybe</static></model>""",
     r"world\[w\]/model\[m\]/static: expected true or false, got 'maybe'"),
])
def test_what_it_cannot_read_names_the_element(tmp_path, monkeypatch, body, message):
    monkeypatch.delenv(RESOURCE_PATH_VAR, raising=False)
    monkeypatch.setenv(FUEL_CACHE_VAR, str(tmp_path / "empty-fuel-cache"))
    world = _write(tmp_path / "w.sdf", _sdf(f'<world name="w">{body}</world>'))
    with pytest.raises(SceneError, match=r"w\.sdf: " + message):
        pipeline.load(world, start=START, goal=GOAL)


def test_unreadable_files_are_bad_input(tmp_path):
    broken = _write(tmp_path / "broken.sdf", "<sdf><world name='w'><model></sdf>")
    with pytest.raises(SceneError, match=r"broken\.sdf: invalid XML \(mismatched tag"):
        read_sdf_world(broken, load_mesh=load_mesh_file)
    not_sdf = _write(tmp_path / "a.world", "<world/>")
    with pytest.raises(SceneError, match=r"a\.world: expected an <sdf> root element, got "
                                         r"<world>"):
        read_sdf_world(not_sdf, load_mesh=load_mesh_file)
    model_only = _write(tmp_path / "m.sdf", _sdf('<model name="m"/>'))
    with pytest.raises(SceneError, match=r"m\.sdf: sdf: expected a <world> in the <sdf>"):
        read_sdf_world(model_only, load_mesh=load_mesh_file)


def test_the_command_exits_2_naming_the_element(tmp_path):
    world = _write(tmp_path / "w.sdf", _sdf("""<world name="w"><model name="hill">
        <static>true</static><link name="l"><collision name="c"><geometry><heightmap>
        <uri>h.png</uri></heightmap></geometry></collision></link></model></world>"""))
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "planner", str(world), "--start", "0,0",
                          "--goal", "5,0", "--out", str(out)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in run.stderr
    assert "w.sdf: world[w]/model[hill]/link[l]/collision[c]/geometry/heightmap" in lines[0]
    assert not out.exists()


def test_a_sphere_polyhedron_contains_the_sphere():
    mesh = circumscribed_sphere(0.5, (1.0, 2.0, 3.0))
    d = np.abs(np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles[:, 0] - [1.0, 2.0, 3.0]))
    assert d.min() == pytest.approx(0.5, abs=1e-12)
    assert np.linalg.norm(mesh.vertices - [1.0, 2.0, 3.0], axis=1).max() < 0.5 * 1.01


def test_fuel_models_come_from_the_local_fuel_cache(tmp_path, monkeypatch):
    # where Gazebo's Fuel client keeps a downloaded model: <cache>/<host>/<owner>/models/<name>/<v>
    cache = tmp_path / "fuel"
    for version in ("1", "3"):
        model = cache / "fuel.gazebosim.org" / "openrobotics" / "models" / "post" / version
        _write(model / "model.config", '<?xml version="1.0"?>\n<model><name>post</name>'
                                       '<sdf version="1.9">model.sdf</sdf></model>\n')
        # a file inside the model, by its own Fuel URL
        _write(model / "model.sdf", POST_MODEL.replace(
            "model://post/meshes/cap.stl",
            "https://fuel.gazebosim.org/1.0/OpenRobotics/models/Post/files/meshes/cap.stl"))
        _cube_stl(model / "meshes" / "cap.stl", edge=0.5 if version == "3" else 2.0)
    monkeypatch.setenv(FUEL_CACHE_VAR, str(cache))
    world = _write(tmp_path / "fuel.sdf", _sdf("""
    <world name="fuel">
      <include><uri>https://fuel.gazebosim.org/1.0/OpenRobotics/models/Post</uri>
        <pose>4 2 0 0 0 0</pose><static>true</static></include>
    </world>"""))
    shaft, cap = read_sdf_world(world, load_mesh=load_mesh_file).obstacles
    assert isinstance(shaft, Cylinder) and shaft.center == (4.0, 2.0, 1.0)
    # the newest cached version (3), whose cap is the 0.5 m cube
    np.testing.assert_allclose(cap.mesh.bounds, [[3.75, 1.75, 2.0], [4.25, 2.25, 2.5]])


def test_capsules_ellipsoids_and_polylines(tmp_path):
    from environments.obstacles import Prism
    from environments.scene import Scene

    world = _write(tmp_path / "more.sdf", _sdf(_world("more", [
        _static_model("pill", "0 0 1 0 0 0",
                      "<capsule><radius>0.3</radius><length>1.0</length></capsule>"),
        _static_model("egg", "5 0 1 0 0 0.4", "<ellipsoid><radii>0.6 0.3 0.2</radii></ellipsoid>"),
        _static_model("kerb", "10 0 0.1 0 0 1.5707963267948966",
                      "<polyline><point>0 0</point><point>2 0</point><point>2 1</point>"
                      "<height>0.5</height></polyline>")])))
    pill, egg, kerb = read_sdf_world(world, load_mesh=load_mesh_file).obstacles
    rng = np.random.default_rng(2)
    # capsule: distance to its core segment minus the radius (contained, within 0.7 % of r,
    # the sphere polyhedron's bound)
    p = rng.uniform(-1.5, 1.5, size=(60, 3)) + [0.0, 0.0, 1.0]
    z = np.clip(p[:, 2], 0.5, 1.5)
    exact = np.linalg.norm(p - np.column_stack([np.zeros(60), np.zeros(60), z]), axis=1) - 0.3
    keep = exact > 0.05
    got = Scene("p", obstacles=(pill,)).clearance(p[keep])
    assert np.all(got <= exact[keep] + 1e-9) and np.all(got >= exact[keep] - 0.3 * 0.007)
    # ellipsoid: every point of its surface is inside or on the polyhedron
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    c, s = np.cos(0.4), np.sin(0.4)
    surface = (u * [0.6, 0.3, 0.2]) @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    surface += [5.0, 0.0, 1.0]
    assert np.all(Scene("e", obstacles=(egg,)).clearance(surface) <= 1e-9)
    # an upright polyline is a prism: the points turned a quarter turn and moved, z from 0.1
    assert isinstance(kerb, Prism)
    np.testing.assert_allclose(kerb.polygon, [(10, 0), (10, 2), (9, 2)], atol=1e-12)
    assert kerb.z == pytest.approx((0.1, 0.6))
