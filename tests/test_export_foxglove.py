"""Foxglove export: ``plan.mcap`` read back with the ``mcap`` reader and its protobuf decoder.

The recording comes from a real ``plan-from-map``-style run (the paper's schedule on
``paper-mixed-v0``, ``--export foxglove``) and is checked against the run's own
``trajectory.csv``, ``formation.csv``, ``tracked.csv`` and ``report.json``.
"""

from __future__ import annotations

import csv
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from environments.scene import Box, Cylinder, Scene
from planner import pipeline
from planner.io.export import FORMATS, export_all
from planner.io.export.foxglove import FORMATION_TOPIC, MCAP_FILE, TOPICS
from planner.io.outputs import read_tidy_csv
from planner.model.formation import Team


class JsonDecoder(McapDecoderFactory):
    """The ``json`` message encoding, as Foxglove reads it (the mcap package has no decoder)."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def _reader(fh):
    return make_reader(fh, decoder_factories=[DecoderFactory(), JsonDecoder()])


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> SimpleNamespace:
    out = tmp_path_factory.mktemp("fox") / "plan"
    outcome = pipeline.run("paper-mixed-v0", out, planner="quintic", plots=False,
                           export="foxglove")
    assert outcome.status == "ok", outcome.report["reason"]
    folder = out / "export" / "foxglove"
    with open(folder / MCAP_FILE, "rb") as fh:
        reader = _reader(fh)
        summary = reader.get_summary()
        messages: dict[str, list[tuple[int, object]]] = {}
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
    t, agents, values = read_tidy_csv(out / "trajectory.csv")
    with open(out / "formation.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    formation = {name: np.array([float(r[k]) for r in rows[1:]])
                 for k, name in enumerate(rows[0])}
    return SimpleNamespace(out=out, folder=folder, summary=summary, messages=messages, t=t,
                           agents=agents, values=values, formation=formation,
                           report=json.loads((out / "report.json").read_text()),
                           scenario=pipeline.load("paper-mixed-v0"))


def test_foxglove_is_one_of_the_export_formats():
    assert "foxglove" in FORMATS and pipeline.EXPORTS is FORMATS


def test_channels_schemas_and_message_counts(run):
    s = run.summary
    found = {c.topic: (s.schemas[c.schema_id].name, s.schemas[c.schema_id].encoding,
                       c.message_encoding) for c in s.channels.values()}
    assert found == {"/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
                     "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
                     "/team": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
                     FORMATION_TOPIC: (TOPICS[FORMATION_TOPIC], "jsonschema", "json")}
    counts = {s.channels[k].topic: n for k, n in s.statistics.channel_message_counts.items()}
    T = run.t.size  # one message per sample of trajectory.csv
    assert counts == {"/scene": 1, "/tf": T, "/team": T, FORMATION_TOPIC: T}
    # log times are the plan's sample times
    log_t = np.array([lt for lt, _ in run.messages["/tf"]]) * 1e-9
    np.testing.assert_allclose(log_t, run.t, atol=1e-6)


def test_frames_match_trajectory_csv(run):
    names = run.agents  # dog, q1, q2, q3
    for k in (0, run.t.size // 3, run.t.size - 1):
        msg = run.messages["/tf"][k][1]
        by_child = {tf.child_frame_id: tf for tf in msg.transforms}
        assert set(by_child) == set(names)
        for a, name in enumerate(names):
            tf = by_child[name]
            assert tf.parent_frame_id == "world"
            got = [tf.translation.x, tf.translation.y, tf.translation.z]
            np.testing.assert_allclose(got, run.values[k, a, :3], atol=2e-6)
            yaw = 2.0 * math.atan2(tf.rotation.z, tf.rotation.w)  # a rotation about z
            assert math.remainder(yaw - run.values[k, 0, 3], 2 * math.pi) == pytest.approx(
                0.0, abs=2e-6)


def test_team_spheres_and_triangle_follow_the_plan(run):
    team = run.scenario.team
    k = run.t.size // 2
    entities = {e.id: e for e in run.messages["/team"][k][1].entities}
    assert set(entities) == {"team/desired", "team/triangle", "team/tracked"}
    spheres = entities["team/desired"].spheres
    assert len(spheres) == 4  # three drones and the dog
    for a in range(3):
        p = spheres[a].pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], run.values[k, a + 1, :3], atol=2e-6)
        assert spheres[a].size.x == pytest.approx(2 * team.r_drone)
    assert spheres[3].size.x == pytest.approx(2 * team.r_dog)
    tri = entities["team/triangle"].lines[0].points
    assert len(tri) == 4 and (tri[0].x, tri[0].y) == (tri[3].x, tri[3].y)  # closed
    # the tracked drones: within the report's largest tracking error of the plan
    tracked = entities["team/tracked"].spheres
    err = max(np.linalg.norm(np.array([s.pose.position.x, s.pose.position.y, s.pose.position.z])
                             - run.values[k, a + 1, :3]) for a, s in enumerate(tracked))
    assert err <= run.report["max_tracking_error_m"] + 1e-3


def test_scene_holds_every_obstacle_the_volume_and_the_paths(run):
    (_, update), = run.messages["/scene"]
    entities = {e.id: e for e in update.entities}
    obstacles = run.scenario.scene.obstacles
    assert set(entities) == ({f"obstacle/{k}" for k in range(len(obstacles))}
                             | {"flight_volume", "paths/desired", "paths/tracked"})
    for k, obs in enumerate(obstacles):
        assert isinstance(obs, Box)  # the paper-mixed walls
        cube, = entities[f"obstacle/{k}"].cubes
        p = cube.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], obs.center, atol=1e-12)
        np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], obs.size)
    edges = entities["flight_volume"].lines[0].points
    assert len(edges) == 24  # 12 edges of the geofence
    lo, hi = run.scenario.scene.bounds.lower, run.scenario.scene.bounds.upper
    xyz = np.array([[q.x, q.y, q.z] for q in edges])
    np.testing.assert_allclose(xyz.min(axis=0), lo)
    np.testing.assert_allclose(xyz.max(axis=0), hi)
    q2 = entities["paths/desired"].lines[1].points
    assert len(q2) == run.t.size
    np.testing.assert_allclose([q2[-1].x, q2[-1].y], run.values[-1, 2, :2], atol=2e-6)


def test_formation_series_match_formation_csv_and_the_report(run):
    rows = [m for _, m in run.messages[FORMATION_TOPIC]]
    for key in ("lambda1", "lambda2", "l2", "l3", "theta2", "theta3", "z_d"):
        np.testing.assert_allclose([r[key] for r in rows], run.formation[key], atol=2e-6)
    np.testing.assert_allclose([r["enclosure_margin_m"] for r in rows],
                               run.formation["enclosure_margin"], atol=2e-6)
    team, report = run.scenario.team, run.report
    # DESIGN.md section 2: the paper's phase-2 shape (0.5, 0.7) has lambda2 = 0.390
    assert min(r["lambda2"] for r in rows) == pytest.approx(0.390, abs=1e-3)
    # the report's minima also cover the tracked flight and the sweep between samples
    assert min(r["lambda2"] for r in rows) >= report["min_lambda2"] - 1e-9
    assert min(r["clearance_m"] for r in rows) >= report["min_clearance_m"] - 1e-9
    assert min(r["separation_m"] for r in rows) >= report["min_separation_m"] - 1e-9
    assert min(r["clearance_m"] for r in rows) >= team.clearance
    assert {r["lambda_min"] for r in rows} == {team.lambda_min}


def test_layout_plots_fields_that_the_recording_has(run):
    layout = json.loads((run.folder / "layout.json").read_text())
    text = json.dumps(layout)
    schema = json.loads(next(s.data for s in run.summary.schemas.values()
                             if s.name == TOPICS[FORMATION_TOPIC]))
    paths = [p["value"] for p in _walk(layout, "paths")]
    assert paths and all(p.split(".", 1)[1] in schema["properties"] for p in paths)
    assert all(p.startswith(FORMATION_TOPIC + ".") for p in paths)
    assert '"panelType": "ThreeDee"' in text and '"followTf": "world"' in text


def _walk(node, key):
    if isinstance(node, dict):
        for k, v in node.items():
            if k == key and isinstance(v, list):
                yield from v
            else:
                yield from _walk(v, key)
    elif isinstance(node, list):
        for v in node:
            yield from _walk(v, key)


def test_cylinders_meshes_and_a_scene_without_obstacles(tmp_path):
    from circle_route import make_desired

    desired = make_desired(np.linspace(0.0, 4.0, 81))
    scene = Scene(name="two", obstacles=(Cylinder((9.0, 0.0, 1.0), 0.4, 2.0),))
    written = export_all(desired, tmp_path, "foxglove", team=Team(), scene=scene)
    with open(written["foxglove"][0], "rb") as fh:
        reader = _reader(fh)
        (_, _, _, update), = list(reader.iter_decoded_messages(topics=["/scene"]))
    cyl, = next(e for e in update.entities if e.id == "obstacle/0").cylinders
    assert (cyl.size.x, cyl.size.z, cyl.bottom_scale, cyl.top_scale) == (0.8, 2.0, 1.0, 1.0)
    written = export_all(desired, tmp_path / "free", "foxglove")
    with open(written["foxglove"][0], "rb") as fh:
        reader = _reader(fh)
        rows = [m for _, _, _, m in reader.iter_decoded_messages(topics=[FORMATION_TOPIC])]
    assert len(rows) == 81 and "clearance_m" not in rows[0] and "lambda2" in rows[0]


def test_an_occupancy_map_is_a_grid_and_its_boxes(tmp_path):
    from circle_route import make_desired

    scenario = pipeline.load("environments/scenes/maps/depot.yaml", start=(2.0, 7.5),
                             goal=(12.0, 8.0))
    (grid,) = scenario.scene.obstacles
    desired = make_desired(np.linspace(0.0, 2.0, 41))
    written = export_all(desired, tmp_path, "foxglove", team=Team(), scene=scenario.scene)
    with open(written["foxglove"][0], "rb") as fh:
        found = {ch.topic: m for _, ch, _, m in _reader(fh).iter_decoded_messages(
            topics=["/map", "/scene"])}
    cells = np.asarray(grid.grid.cells)
    msg = found["/map"]
    assert (msg.column_count, len(msg.data)) == (cells.shape[1], cells.size)
    assert msg.cell_size.x == pytest.approx(grid.grid.info.resolution)
    # Grid rows run up in y from the origin; the image's row 0 is the top
    data = np.frombuffer(msg.data, np.uint8).reshape(cells.shape)
    np.testing.assert_array_equal(data == 100, (cells == 1)[::-1])
    np.testing.assert_array_equal(data == 50, (cells == -1)[::-1])
    boxes = next(e for e in found["/scene"].entities if e.id == "obstacle/0").cubes
    assert len(boxes) == len(grid.rectangles)
    area = sum(b.size.x * b.size.y for b in boxes)
    res = grid.grid.info.resolution
    assert area == pytest.approx(grid.grid.occupied(grid.unknown).sum() * res * res, rel=1e-9)
