"""DistanceField2D: construction, NumPy/CasADi consistency, and its stated error bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from environments.distance_field import FAR, DistanceField2D, signed_distance_2d
from environments.registry import make
from planner.errors import SceneError


def analytic_field(nx=40, ny=30):
    xs = np.linspace(-2.0, 2.0, nx)
    ys = np.linspace(-1.5, 1.5, ny)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    return DistanceField2D(xs, ys, X + 2.0 * Y, z=1.5)  # a plane: every method is exact


def test_linear_numpy_and_casadi_agree_and_are_exact_on_planes():
    f = analytic_field()
    rng = np.random.default_rng(0)
    p = rng.uniform([-2, -1.5], [2, 1.5], (200, 2))
    exact = p[:, 0] + 2.0 * p[:, 1]
    np.testing.assert_allclose(f(p), exact, atol=1e-12)
    np.testing.assert_allclose(f.evaluate(p, "linear"), exact, atol=1e-12)
    np.testing.assert_allclose(f.evaluate(p, "bspline"), exact, atol=1e-9)


def test_casadi_function_is_named_sdf_and_cached():
    f = analytic_field()
    fn = f.casadi("linear")
    assert fn.name() == "sdf" and fn is f.casadi("linear")
    assert float(fn([0.5, 0.25])) == pytest.approx(1.0, abs=1e-12)


def test_outside_the_grid_is_conservative():
    f = analytic_field()
    # Beyond the grid: the edge value minus the distance to the edge (1-Lipschitz bound).
    assert f(np.array([[3.0, 0.0]]))[0] == pytest.approx(2.0 - 1.0, abs=1e-6)
    assert float(f.casadi("linear")([3.0, 0.0])) == pytest.approx(1.0, abs=1e-6)


def test_field_of_a_scene_within_error_bound_of_fcl():
    sc = make("narrow-gap-v0", width=1.5, offset=0.2)
    f = sc.scene.distance_field(1.5, region=(3.0, -3.0, 9.0, 3.0), resolution=0.05)
    assert f.resolution == pytest.approx(0.05)
    assert f.error_bound == pytest.approx(0.05 / math.sqrt(2.0))
    rng = np.random.default_rng(2)
    p = rng.uniform([3.0, -3.0], [9.0, 3.0], (3000, 2))
    exact = sc.scene.world.distance(np.column_stack([p, np.full(len(p), 1.5)])).distance
    assert np.any(exact < 0)
    err_lin = np.abs(f(p) - exact).max()
    err_bs = np.abs(f.evaluate(p, "bspline") - exact).max()
    assert err_lin <= f.error_bound
    assert err_bs <= f.error_bound


def test_cylinder_footprint_is_conservative():
    from environments.obstacles import Cylinder
    from environments.scene import Scene

    scene = Scene("c", obstacles=(Cylinder((0.0, 0.0, 1.0), 0.5, 2.0),))
    f = scene.distance_field(1.0, region=(-2, -2, 2, 2), resolution=0.1)
    p = np.random.default_rng(3).uniform(-2, 2, (2000, 2))
    exact = np.hypot(p[:, 0], p[:, 1]) - 0.5
    err = f(p) - exact
    assert np.abs(err).max() <= f.error_bound
    assert f.error_bound > 0.1 / math.sqrt(2.0)  # includes the polygon tolerance


def test_signed_distance_2d_exact_and_empty():
    sq = shapely.box(0, 0, 2, 2)
    d = signed_distance_2d(sq, np.array([1.0, 3.0, 0.5]), np.array([1.0, 1.0, 1.9]))
    np.testing.assert_allclose(d, [-1.0, 1.0, -0.1], atol=1e-12)
    assert np.all(signed_distance_2d(shapely.Polygon(), np.zeros(3), np.zeros(3)) == FAR)


@pytest.mark.parametrize("case", ["pillars", "rings", "scattered"])
def test_signed_distance_2d_matches_geos_brute_force(case):
    """The cell-pruned distance against GEOS's distance to the whole boundary (every segment
    measured), on the pillar forest's cross-section at flight height, random polygons with
    holes, and scattered points far outside, on edges and at vertices."""
    rng = np.random.default_rng(3)
    if case == "pillars":
        geom = make("pillar-forest-v0").scene.footprint(1.5)
        x, y = np.meshgrid(np.linspace(-2.0, 24.0, 160), np.linspace(-4.0, 4.0, 70))
    else:
        polys = []
        for _ in range(12):
            c = rng.uniform(-6.0, 6.0, 2)
            outer = shapely.Point(c).buffer(rng.uniform(0.3, 1.2),
                                            quad_segs=int(rng.integers(1, 9)))
            polys.append(outer.difference(shapely.Point(c).buffer(0.15)) if case == "rings"
                         else outer)
        geom = shapely.union_all(polys)
        if case == "rings":
            x, y = np.meshgrid(np.linspace(-8.0, 8.0, 90), np.linspace(-8.0, 8.0, 90))
        else:
            ring = shapely.get_coordinates(shapely.boundary(geom))
            far = rng.uniform(-60.0, 60.0, (200, 2))
            mid = 0.5 * (ring[:-1] + ring[1:])[:100]
            pts = np.vstack([far, ring[:100], mid, [[1e3, -1e3]]])
            x, y = pts[:, 0], pts[:, 1]
    got = signed_distance_2d(geom, x, y)
    pts = shapely.points(np.column_stack([np.ravel(x), np.ravel(y)]))
    ref = shapely.distance(shapely.boundary(geom), pts)
    ref = np.where(shapely.contains_xy(geom, np.ravel(x), np.ravel(y)), -ref, ref)
    assert got.shape == np.shape(x)
    np.testing.assert_allclose(got.ravel(), ref, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    (dict(xs=np.arange(3.0), ys=np.arange(5.0), values=np.zeros((3, 5))), "at least 4"),
    (dict(xs=np.array([0, 1, 3, 4.0]), ys=np.arange(5.0), values=np.zeros((4, 5))),
     "evenly spaced"),
    (dict(xs=np.arange(4.0)[::-1], ys=np.arange(5.0), values=np.zeros((4, 5))),
     "strictly increasing"),
    (dict(xs=np.arange(4.0), ys=np.arange(5.0), values=np.zeros((5, 4))), r"shape \(nx, ny\)"),
    (dict(xs=np.arange(4.0), ys=np.arange(5.0), values=np.full((4, 5), np.nan)), "finite"),
    (dict(xs=np.arange(4.0), ys=np.arange(5.0), values=np.zeros((4, 5)), error_bound=-1.0),
     "error_bound"),
])
def test_bad_fields_raise(kwargs, match):
    with pytest.raises(SceneError, match=match):
        DistanceField2D(**kwargs)


def test_bad_arguments_raise():
    f = analytic_field()
    with pytest.raises(SceneError, match="method must be"):
        f.casadi("cubic")
    with pytest.raises(SceneError, match=r"shape \(K, 2\)"):
        f(np.zeros((3, 3)))
    with pytest.raises(SceneError, match=r"distance_field\.resolution: must be > 0 m"):
        DistanceField2D.from_footprint(shapely.Polygon(), 1.5, (0, 0, 1, 1), 0.0)
    with pytest.raises(SceneError, match="region must be finite"):
        DistanceField2D.from_footprint(shapely.Polygon(), 1.5, (0, 0, -1, 1), 0.1)


def test_crop_keeps_values_and_covers_the_region():
    f = analytic_field()
    c = f.crop((-0.5, -0.5, 0.7, 0.3), margin=0.1)
    x0, y0, x1, y1 = c.region
    assert x0 <= -0.6 and y0 <= -0.6 and x1 >= 0.8 and y1 >= 0.4
    assert c.shape[0] < f.shape[0] and c.error_bound == f.error_bound
    p = np.array([[0.0, 0.0], [0.6, -0.4]])
    np.testing.assert_allclose(c(p), f(p), atol=1e-12)
    with pytest.raises(SceneError, match="region must be finite"):
        f.crop((1.0, 0.0, 0.0, 1.0))


def test_band_projects_a_slab_and_bounds_the_3d_distance():
    from environments.generators import doorway
    from environments.obstacles import Box
    from environments.scene import Scene

    # A crate whose top is 0.2 m below the flight altitude and a doorway lintel 0.8 m above.
    door = doorway().scene.obstacles[0]
    scene = Scene("s", obstacles=(Box((3.0, 0.0, 0.65), (1.0, 1.0, 1.3)), door))
    z, band = 1.5, 0.25
    plane = scene.distance_field(z, region=(0, -4, 9, 4), resolution=0.05)
    slab = scene.distance_field(z, region=(0, -4, 9, 4), resolution=0.05, band=band)
    assert plane(np.array([[3.0, 0.0]]))[0] > 1.0  # the plane misses the crate
    assert slab(np.array([[3.0, 0.0]]))[0] < 0.0   # the slab sees it
    rng = np.random.default_rng(4)
    p = rng.uniform([0.5, -3.5], [8.5, 3.5], (3000, 2))
    d3 = scene.world.distance(np.column_stack([p, np.full(len(p), z)])).distance
    # The centre's 3-D clearance is at least the slab field (less its error), up to the band.
    assert np.all(d3 >= np.minimum(slab(p) - slab.error_bound, band) - 1e-9)
    with pytest.raises(SceneError, match=r"band: must be >= 0 m, got -0.1"):
        scene.footprint(z, -0.1)
