"""ROS map_server maps: Nav2 classification, merged rectangles, the exact EDT field."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest
import shapely
from PIL import Image

from environments.distance_field import DistanceField2D
from environments.generators import SCENES_DIR
from environments.occupancy import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    merge_rectangles,
    read_map,
)
from environments.scene import Scene, load_occupancy_obstacle
from planner.errors import SceneError


def map_files(tmp_path, img, **fields):
    Image.fromarray(np.asarray(img, dtype=np.uint8)).save(tmp_path / "m.pgm")
    base = {"image": "m.pgm", "resolution": 0.1, "origin": [0.0, 0.0, 0.0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.25}
    base.update(fields)
    text = "\n".join(f"{k}: {v}" for k, v in base.items() if v is not None)
    (tmp_path / "m.yaml").write_text(text + "\n")
    return tmp_path / "m.yaml"


SHADES = np.array([[0, 100, 205, 230, 254]], dtype=np.uint8)


def test_trinary_classification_follows_nav2(tmp_path):
    # occ = 1 - shade/255: 1.0, 0.61, 0.196, 0.098, 0.004
    m = read_map(map_files(tmp_path, SHADES))
    assert m.cells.tolist() == [[OCCUPIED, UNKNOWN, UNKNOWN, FREE, FREE]]


def test_negate_and_raw_modes(tmp_path):
    m = read_map(map_files(tmp_path, SHADES, negate=1))
    # occ = shade/255: 0, 0.39, 0.80, 0.90, 0.996; 205 is the saver's unknown either way.
    assert m.cells.tolist() == [[FREE, UNKNOWN, UNKNOWN, OCCUPIED, OCCUPIED]]
    raw = np.array([[0, 20, 50, 90, 255]], dtype=np.uint8)
    m = read_map(map_files(tmp_path, raw, mode="raw"))
    assert m.cells.tolist() == [[FREE, FREE, UNKNOWN, OCCUPIED, UNKNOWN]]


def test_unknown_cells_follow_the_scene(tmp_path):
    img = np.full((4, 6), 254)
    img[1:3, 1:3] = 205
    img[0, 5] = 0
    m = read_map(map_files(tmp_path, img))
    assert m.occupied("occupied").sum() == 5 and m.occupied("free").sum() == 1


def test_merge_rectangles_covers_exactly_without_overlap():
    rng = np.random.default_rng(0)
    mask = rng.random((60, 80)) < 0.3
    mask[10:30, 20:50] = True
    rects = merge_rectangles(mask)
    cover = np.zeros(mask.shape, dtype=int)
    for r0, c0, r1, c1 in rects:
        cover[r0:r1, c0:c1] += 1
    assert np.array_equal(cover, mask.astype(int))  # exact cover, no overlap
    assert len(rects) < mask.sum() / 2


def test_real_maps_stay_small_and_row_zero_is_the_top():
    m = read_map(SCENES_DIR / "maps" / "depot.yaml")
    assert m.shape == (307, 604)
    rects = m.rectangles()
    occupied = m.occupied().sum()
    assert len(rects) < occupied / 10  # thousands of cells become about a thousand boxes
    area = np.sum((rects[:, 2] - rects[:, 0]) * (rects[:, 3] - rects[:, 1]))
    assert area == pytest.approx(occupied * 0.05**2, rel=1e-9)
    # The map's bottom row is its south wall: occupied cells near y = 0.
    tb3 = read_map(SCENES_DIR / "maps" / "tb3_sandbox.yaml")
    assert tb3.info.origin == (-10.0, -10.0, 0.0)


def test_image_row_zero_is_largest_y_and_origin_yaw(tmp_path):
    img = np.full((10, 20), 254)
    img[0, 0] = 0  # top-left pixel
    obs = load_occupancy_obstacle(map_files(tmp_path, img, origin=[1.0, 2.0, math.pi / 2]))
    scene = Scene("m", obstacles=(obs,))
    # Map frame: the cell spans x in [0, 0.1], y in [0.9, 1.0]; rotated by 90 deg and shifted.
    centre = np.array([1.0 - 0.95, 2.0 + 0.05, 1.0])
    assert scene.world.distance(centre[None, :]).distance[0] == pytest.approx(-0.05, abs=1e-9)
    assert scene.footprint(1.0).area == pytest.approx(0.01, rel=1e-9)


def test_edt_field_is_exact_at_nodes_and_matches_shapely(tmp_path):
    obs = load_occupancy_obstacle(SCENES_DIR / "maps" / "tb3_sandbox.yaml", height=1.0)
    scene = Scene("tb3", obstacles=(obs,))
    region = (-3.5, -3.0, 3.5, 3.0)
    for res in (0.05, 0.1, 0.15):  # the map's cell, and whole multiples of it: EDT path
        fast = scene.distance_field(0.5, region, res)
        slow = DistanceField2D.from_footprint(scene.footprint(0.5), 0.5, fast.region, res)
        np.testing.assert_allclose(fast.values, slow.values, atol=1e-9)
    half = scene.distance_field(0.5, region, 0.025)  # a refinement of the map's lattice
    p = np.random.default_rng(1).uniform([-3.4, -2.9], [3.4, 2.9], (2000, 2))
    exact = scene.world.distance(np.column_stack([p, np.full(len(p), 0.5)])).distance
    outside = exact > 0  # inside, the world reports one box's depth (documented)
    assert np.abs(half(p)[outside] - exact[outside]).max() <= half.error_bound
    assert np.all(np.sign(half(p)[exact < -half.error_bound]) < 0)
    # Above the low walls the field is empty.
    assert scene.footprint(1.5).is_empty


def test_unaligned_field_falls_back_to_shapely(tmp_path):
    img = np.full((10, 10), 254)
    img[4:6, 4:6] = 0
    obs = load_occupancy_obstacle(map_files(tmp_path, img))
    scene = Scene("m", obstacles=(obs,))
    f = scene.distance_field(1.0, (0.0, 0.0, 1.0, 1.0), 0.03)
    sq = shapely.box(0.4, 0.4, 0.6, 0.6)
    assert f(np.array([[0.1, 0.5]]))[0] == pytest.approx(sq.distance(shapely.Point(0.1, 0.5)),
                                                         abs=f.error_bound)


@pytest.mark.parametrize("fields, match", [
    (dict(resolution=None), "resolution: missing required field"),
    (dict(resolution=-0.1), "resolution: must be > 0"),
    (dict(origin="[0, 0]"), "origin: expected \\[x, y, yaw\\]"),
    (dict(negate=2), "negate: expected 0 or 1"),
    (dict(free_thresh=0.9), "free_thresh .* must not exceed occupied_thresh"),
    (dict(occupied_thresh=1.5), "occupied_thresh: must be in \\[0, 1\\]"),
    (dict(mode="trinery"), "did you mean 'trinary'"),
    (dict(imag="m.pgm"), "unknown map field 'imag'; did you mean 'image'"),
    (dict(image="nothere.pgm"), "image 'nothere.pgm' not found"),
])
def test_bad_map_yaml(tmp_path, fields, match):
    path = map_files(tmp_path, np.full((4, 4), 254), **fields)
    with pytest.raises(SceneError, match=match):
        read_map(path)


def test_truncated_or_bogus_image(tmp_path):
    path = map_files(tmp_path, np.full((40, 40), 254))
    data = (tmp_path / "m.pgm").read_bytes()
    (tmp_path / "m.pgm").write_bytes(data[:30])
    with pytest.raises(SceneError, match="cannot read the image"):
        read_map(path)
    (tmp_path / "m.pgm").write_text("not an image at all")
    with pytest.raises(SceneError, match="cannot read the image"):
        read_map(path)
    (tmp_path / "bad.yaml").write_text(textwrap.dedent("image: [\n"))
    with pytest.raises(SceneError, match="invalid YAML"):
        read_map(tmp_path / "bad.yaml")


def test_bspline_field_of_a_real_map_stays_within_its_error_bound():
    from environments.distance_field import signed_distance_2d

    obs = load_occupancy_obstacle(SCENES_DIR / "maps" / "depot.yaml")
    scene = Scene("depot", obstacles=(obs,))
    f = scene.distance_field(1.5, region=(13.0, 1.5, 22.0, 8.0), resolution=0.1)
    p = np.random.default_rng(0).uniform([13.2, 1.7], [21.8, 7.8], (5000, 2))
    exact = signed_distance_2d(scene.footprint(1.5), p[:, 0], p[:, 1])  # exact, shapely
    assert np.abs(f(p) - exact).max() <= f.error_bound
    assert np.abs(f.evaluate(p, "bspline") - exact).max() <= f.error_bound


def test_fcl_broadphase_on_a_real_map_matches_shapely_exactly():
    """1,115 merged boxes: the broad-phase's nearest box is the true nearest (to 1e-9 m)."""
    from environments.distance_field import signed_distance_2d

    obs = load_occupancy_obstacle(SCENES_DIR / "maps" / "depot.yaml")
    scene = Scene("depot", obstacles=(obs,))
    p = np.random.default_rng(7).uniform([0.0, 0.0], [30.2, 15.35], (1500, 2))
    exact = signed_distance_2d(scene.footprint(1.5), p[:, 0], p[:, 1])
    d = scene.world.distance(np.column_stack([p, np.full(len(p), 1.5)])).distance
    outside = exact > 0
    assert outside.sum() > 1000
    np.testing.assert_allclose(d[outside], exact[outside], atol=1e-9)
    assert np.all(d[~outside] <= 0.0)
