"""CollisionWorld against analytic distances (boxes, cylinders) and trimesh (meshes)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from environments.collision import (
    BoxSolid,
    CollisionWorld,
    CylinderSolid,
    MeshSolid,
    PrismSolid,
    _rotation_z_to,
)
from planner.errors import SceneError


def box_sdf(p, center, size, yaw=0.0):
    c, s = math.cos(yaw), math.sin(yaw)
    d = p - np.asarray(center)
    q = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]])
    q = np.abs(q) - 0.5 * np.asarray(size)
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def cyl_sdf(p, center, radius, height):
    d = p - np.asarray(center)
    q = np.column_stack([np.hypot(d[:, 0], d[:, 1]) - radius, np.abs(d[:, 2]) - 0.5 * height])
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


@pytest.fixture(scope="module")
def world():
    return CollisionWorld([BoxSolid((1.0, 0.0, 1.5), (2.0, 1.0, 3.0), 0.3),
                           CylinderSolid((5.0, 0.5, 1.0), 0.5, 2.0)])


def test_box_and_cylinder_match_analytic_distance(world):
    rng = np.random.default_rng(0)
    p = rng.uniform([-1.5, -2.0, -1.0], [7.0, 2.5, 4.0], (400, 3))
    r = 0.25
    exact = np.minimum(box_sdf(p, (1.0, 0.0, 1.5), (2.0, 1.0, 3.0), 0.3),
                       cyl_sdf(p, (5.0, 0.5, 1.0), 0.5, 2.0)) - r
    res = world.distance(p, r)
    assert np.any(exact < 0) and np.any(exact > 0)
    np.testing.assert_allclose(res.distance, exact, atol=1e-6)
    # The witness lies on the nearest obstacle's surface at the reported distance.
    dist_to_witness = np.linalg.norm(res.witness - p, axis=1)
    np.testing.assert_allclose(dist_to_witness, np.abs(exact + r), atol=1e-5)
    nearest = np.where(box_sdf(p, (1.0, 0.0, 1.5), (2.0, 1.0, 3.0), 0.3)
                       < cyl_sdf(p, (5.0, 0.5, 1.0), 0.5, 2.0), 0, 1)
    assert np.array_equal(res.obstacle, nearest)


def test_owner_indices_map_solids_to_obstacles():
    w = CollisionWorld([BoxSolid((0, 0, 0), (1, 1, 1)), BoxSolid((5, 0, 0), (1, 1, 1))],
                       owners=[7, 7])
    assert w.distance(np.array([[5.0, 2.0, 0.0]])).obstacle.tolist() == [7]
    with pytest.raises(SceneError, match="one owner per solid"):
        CollisionWorld([BoxSolid((0, 0, 0), (1, 1, 1))], owners=[0, 1])


def test_mesh_matches_trimesh_proximity_signed():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    mesh.apply_translation([0.0, 0.0, 1.5])
    w = CollisionWorld([MeshSolid(mesh)])
    rng = np.random.default_rng(1)
    p = rng.uniform([-2, -2, -0.5], [2, 2, 3.5], (300, 3))
    # trimesh's signed_distance is positive inside: flip it to our convention.
    exact = -trimesh.proximity.signed_distance(mesh, p)
    assert np.any(exact < 0)
    res = w.distance(p)
    np.testing.assert_allclose(res.distance, exact, atol=1e-4)
    near, _, _ = trimesh.proximity.closest_point(mesh, p)
    np.testing.assert_allclose(res.witness, near, atol=1e-4)


def test_prism_is_solid_with_exact_depth():
    poly = shapely.Polygon([(0, 0), (4, 0), (4, 1), (1, 1), (1, 3), (0, 3)])  # an L
    w = CollisionWorld([PrismSolid(poly, 0.0, 2.0)])
    p = np.array([[0.5, 2.0, 1.0], [0.5, 0.5, 1.9], [2.0, 2.0, 1.0], [2.0, 0.5, 3.0]])
    d = w.distance(p).distance
    np.testing.assert_allclose(d, [-0.5, -0.1, 1.0, 1.0], atol=1e-9)


def test_swept_distance_catches_thin_wall_between_samples():
    wall = CollisionWorld([BoxSolid((0.0, 0.0, 1.5), (0.02, 10.0, 3.0))])
    p0 = np.array([[-0.5, 0.0, 1.5]])
    p1 = np.array([[0.5, 0.0, 1.5]])
    r = 0.25
    # Both samples are clear of the wall ...
    assert np.all(wall.distance(np.vstack([p0, p1]), r).distance > 0.2)
    # ... but the sphere passes straight through it.
    swept = wall.swept_distance(p0, p1, r)
    assert swept[0] == pytest.approx(-(0.01 + r), abs=SWEEP_TOL)
    clear = wall.swept_distance(p0, np.array([[-0.3, 2.0, 1.5]]), r)
    assert clear[0] == pytest.approx(0.3 - 0.01 - r, abs=1e-4)


SWEEP_TOL = 0.005  # samples every 5 mm when the capsule touches


def test_path_clearance_is_minimum_over_segments():
    w = CollisionWorld([BoxSolid((2.0, 1.0, 1.0), (1.0, 1.0, 2.0))])
    path = np.column_stack([np.linspace(0, 4, 5), np.zeros(5), np.ones(5)])
    pc = w.path_clearance(path, 0.1)
    assert pc.shape == (4,)
    # Segment 1.0 -> 2.0 and 2.0 -> 3.0 pass at y = 0, 0.5 below the box face.
    np.testing.assert_allclose(pc[1:3], 0.4, atol=1e-4)
    assert pc[0] == pytest.approx(math.hypot(0.5, 0.5) - 0.1, abs=1e-4)


def test_empty_world_is_infinitely_far():
    w = CollisionWorld([])
    assert w.is_empty
    res = w.distance(np.zeros((2, 3)), 0.25)
    assert np.all(np.isinf(res.distance)) and np.all(res.obstacle == -1)
    assert np.all(np.isinf(w.swept_distance(np.zeros((1, 3)), np.ones((1, 3)))))


@pytest.mark.parametrize("bad, match", [
    (np.zeros((3, 2)), "shape"),
    (np.array([[np.nan, 0.0, 0.0]]), "NaN"),
])
def test_bad_query_points_raise(world, bad, match):
    with pytest.raises(SceneError, match=match):
        world.distance(bad)


def test_bad_radius_and_paths_raise(world):
    with pytest.raises(SceneError, match=r"radius: must be >= 0 m"):
        world.distance(np.zeros((1, 3)), -1.0)
    with pytest.raises(SceneError, match="same shape"):
        world.swept_distance(np.zeros((2, 3)), np.zeros((1, 3)))
    with pytest.raises(SceneError, match="at least 2 samples"):
        world.path_clearance(np.zeros((1, 3)))


def test_bad_solids_raise():
    with pytest.raises(SceneError, match="box sizes must be > 0"):
        BoxSolid((0, 0, 0), (1, -1, 1))
    with pytest.raises(SceneError, match="radius and height must be > 0"):
        CylinderSolid((0, 0, 0), 0.0, 1.0)
    with pytest.raises(SceneError, match="not watertight"):
        MeshSolid(trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], faces=[[0, 1, 2]]))
    with pytest.raises(SceneError, match="zmin < zmax"):
        PrismSolid(shapely.box(0, 0, 1, 1), 1.0, 0.5)


def test_swept_distance_matches_dense_point_samples():
    """Cross-check of the capsule test against exact distances sampled every 0.2 mm."""
    world = CollisionWorld([BoxSolid((1.0, 0.0, 1.5), (2.0, 1.0, 3.0), 0.3),
                            CylinderSolid((5.0, 0.5, 1.0), 0.5, 2.0)])
    rng = np.random.default_rng(5)
    p0 = rng.uniform([-1.0, -2.0, 0.0], [7.0, 2.5, 3.0], (60, 3))
    p1 = p0 + rng.normal(size=(60, 3)) * 0.6
    r = 0.2
    swept = world.swept_distance(p0, p1, r)
    for k in range(60):
        s = np.linspace(0.0, 1.0, int(np.linalg.norm(p1[k] - p0[k]) / 2e-4) + 2)[:, None]
        pts = p0[k] + s * (p1[k] - p0[k])
        dense = np.min(np.minimum(box_sdf(pts, (1.0, 0.0, 1.5), (2.0, 1.0, 3.0), 0.3),
                                  cyl_sdf(pts, (5.0, 0.5, 1.0), 0.5, 2.0))) - r
        if dense > 0:
            # GJK on the capsule: measured error below 2e-5 m; sampling adds at most 1e-4 m.
            assert swept[k] == pytest.approx(dense, abs=1e-4)
        else:
            assert swept[k] <= 0.0 and swept[k] == pytest.approx(min(dense, 0.0), abs=5e-3)


@settings(max_examples=40, deadline=None)
@given(cx=st.floats(-3, 3), cy=st.floats(-3, 3), yaw=st.floats(-math.pi, math.pi),
       sx=st.floats(0.05, 3), sy=st.floats(0.05, 3), sz=st.floats(0.05, 3),
       px=st.floats(-5, 5), py=st.floats(-5, 5), pz=st.floats(-3, 5), r=st.floats(0, 0.5))
def test_yawed_boxes_match_analytic_distance(cx, cy, yaw, sx, sy, sz, px, py, pz, r):
    w = CollisionWorld([BoxSolid((cx, cy, 1.0), (sx, sy, sz), yaw)])
    p = np.array([[px, py, pz]])
    exact = box_sdf(p, (cx, cy, 1.0), (sx, sy, sz), yaw) - r
    assert w.distance(p, r).distance[0] == pytest.approx(exact[0], abs=1e-6)


def test_capsule_rotation_is_proper_and_sends_z_to_its_axis():
    """The swept check's capsule pose: a rotation (orthonormal, det +1) taking the capsule's
    z axis onto the segment's direction, for random directions and those at or near +-z."""
    rng = np.random.default_rng(7)
    u = rng.normal(size=(300, 3))
    u = np.vstack([u, [[0, 0, 1], [0, 0, -1], [1e-13, 0, 1], [0, 1e-7, -1], [1, 0, 0]]])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for d in u:
        R = _rotation_z_to(d)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], d, atol=1e-12)


def _mixed_world():
    """A yawed box, a cylinder, an L-shaped prism, a concave mesh (an extruded U) and a low
    box the drones fly over."""
    from environments.collision import extrude_polygon

    u = extrude_polygon(shapely.Polygon([(0, 0), (3, 0), (3, 2), (2, 2), (2, 1), (1, 1),
                                         (1, 2), (0, 2)]), 2.5)
    u.apply_translation([8.0, -3.0, 0.0])
    return CollisionWorld([
        BoxSolid((1.0, 0.0, 1.5), (2.0, 1.0, 3.0), 0.3),
        CylinderSolid((5.0, 0.5, 1.0), 0.5, 2.0),
        PrismSolid(shapely.Polygon([(0, 3), (4, 3), (4, 4), (1, 4), (1, 6), (0, 6)]), 0.0,
                   2.2),
        MeshSolid(u),
        BoxSolid((5.0, -3.0, 0.2), (1.5, 1.5, 0.4)),
    ])


@pytest.mark.parametrize("altitudes", [(0.8, 1.4), (1.0, 1.0), (2.7, 3.4)])
def test_planar_lower_bounds_never_exceed_the_fcl_distances(altitudes):
    """Outlines in the plane bound FCL's point and swept distances from below, for every
    solid type, at altitudes inside the solids and above some of them; inside an outline the
    bound is -inf. Beside vertical walls at their altitude the bound is the distance."""
    w = _mixed_world()
    rng = np.random.default_rng(7)
    T, N, r = 120, 4, 0.1
    xy = np.cumsum(rng.normal(0.0, 0.15, (T, N, 2)), axis=0) + rng.uniform(
        [-1.0, -4.0], [11.0, 7.0], (1, N, 2))
    z = rng.uniform(*altitudes, (T, N, 1))
    P = np.concatenate([xy, z], axis=-1)
    pts = w.planar_lower_bounds(P.reshape(-1, 3), None, r).reshape(T, N)
    segs = w.planar_lower_bounds(P[:-1].reshape(-1, 3), P[1:].reshape(-1, 3), r).reshape(T - 1, N)
    exact = w.distance(P.reshape(-1, 3), r).distance.reshape(T, N)
    swept = np.stack([w.path_clearance(P[:, i], r) for i in range(N)], -1)
    assert np.all(pts <= exact + 1e-9)
    assert np.all(segs <= swept + 2e-5)          # FCL's capsule distance is GJK's (2e-5 m)
    assert np.all(np.isneginf(pts[exact < -r]))  # inside a solid: no bound
    assert np.isfinite(pts).sum() > T * N // 2 and np.all(segs <= np.minimum(pts[:-1], pts[1:]))
    # beside the walls of a box-only world, inside its height: the bound is the distance
    boxes = CollisionWorld([BoxSolid((1.0, 0.0, 1.5), (2.0, 1.0, 3.0), 0.3),
                            BoxSolid((4.0, 2.0, 1.5), (1.0, 3.0, 3.0))])
    P2 = P.copy()
    P2[..., 2] = 1.2
    tight = boxes.planar_lower_bounds(P2.reshape(-1, 3), None, r).reshape(T, N)
    dist = boxes.distance(P2.reshape(-1, 3), r).distance.reshape(T, N)
    clear = np.isfinite(tight)
    assert clear.sum() > T * N // 2
    np.testing.assert_allclose(tight[clear], dist[clear], atol=1e-9)
    # searched only up to 0.3 m: exact below it, 0.3 m (a bound) beyond
    near = boxes.planar_lower_bounds(P2.reshape(-1, 3), None, r, within=0.3).reshape(T, N)
    below = clear & (dist < 0.3)
    assert below.any() and (clear & ~below).any()
    np.testing.assert_allclose(near[below], dist[below], atol=1e-9)
    np.testing.assert_allclose(near[clear & ~below], 0.3, atol=1e-9)


def test_planar_lower_bounds_of_solids_apart_in_altitude_is_the_gap():
    w = CollisionWorld([BoxSolid((0.0, 0.0, 0.2), (1.0, 1.0, 0.4))])     # top at 0.4 m
    P = np.array([[0.0, 0.0, 1.4], [3.0, 0.0, 1.5]])
    pts = w.planar_lower_bounds(P, None, 0.1)
    np.testing.assert_allclose(pts, [0.9, 0.9], atol=1e-12)            # 1.4 - 0.4 - 0.1
    np.testing.assert_allclose(w.planar_lower_bounds(P[:1], P[1:], 0.1), [0.9], atol=1e-12)
    assert np.all(pts <= w.distance(P, 0.1).distance + 1e-12)
    empty = CollisionWorld([]).planar_lower_bounds(P, None, 0.1)
    assert empty.shape == (2,) and np.all(np.isinf(empty))


def test_planar_lower_bounds_are_none_for_a_solid_without_an_outline():
    """A solid type of a user's (no ``outline``): no planar bound, so the clearance check
    falls back to its coarse FCL pass and gives the same profile."""
    from planner.verification.checks import _clearance_profile

    class Plain:
        def __init__(self, box):
            self._box = box

        def fcl_geometry(self):
            return self._box.fcl_geometry()

        def interior(self, points):
            return self._box.interior(points)

        @property
        def aabb(self):
            return self._box.aabb

    box = BoxSolid((1.0, 0.0, 1.5), (2.0, 1.0, 3.0), 0.3)
    plain = CollisionWorld([Plain(box)])
    assert plain.planar_lower_bounds(np.zeros((3, 3)), None, 0.1) is None
    t = np.linspace(0.0, 4.0, 201)
    P = np.stack([np.column_stack([t - 1.0, np.full_like(t, y), np.full_like(t, 1.0)])
                  for y in (-0.9, 0.8)], axis=1)                           # (201, 2, 3)
    a, _, _ = _clearance_profile(plain, P, 0.1, 0.1, 0.02)
    b, _, _ = _clearance_profile(CollisionWorld([box]), P, 0.1, 0.1, 0.02)
    assert a.min() < 0.1
    np.testing.assert_array_equal(a < 0.1, b < 0.1)
    assert a.min() == pytest.approx(b.min(), abs=1e-12)
