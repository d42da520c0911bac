"""The narrowest passable width against independent checks, and passages along a route."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box
from shapely.ops import unary_union

from environments.routes import StraightRoute
from planner.errors import ConfigError, InfeasibleError
from planner.model.formation import (
    Team,
    edge_margins,
    jacobian,
    local_positions,
    pairwise_separations,
    strain_eigenvalues,
)
from planner.optimise.limits import (
    check_route_passable,
    fixed_theta_width,
    narrowest_passable_width,
    route_passages,
    route_width_profile,
    shape_constraint_margins,
    shape_is_admissible,
    shape_width,
    widest_fitting_design,
)

TH2, TH3 = 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0


def _brute_force_widths(team: Team, designs: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """Width each shape needs, ``inf`` where it breaks a constraint; written from DESIGN.md
    with the vectorised model functions only (no solver)."""
    l2, l3, th2, th3 = designs.T
    lam2 = strain_eigenvalues(jacobian(team, l2, l3, th2, th3))[1]
    s = local_positions(team, designs)
    enc = np.min(np.stack(edge_margins(*(s[:, k].T for k in range(3))), -1), -1)
    sep = np.min(pairwise_separations(s)[0], -1)
    ok = ((l2 >= team.l_min) & (l3 >= team.l_min) & (l2 <= team.l0) & (l3 <= team.l0)
          & (th2 < th3) & (lam2 >= team.lambda_min) & (enc >= team.r_dog) & (sep >= team.d_sep))
    y = s[..., 1] + offset
    need = 2.0 * (np.max(np.abs(y), -1) + team.min_obstacle_distance)
    return np.where(ok, need, np.inf)


def _refined_brute_force(team: Team, offset: float = 0.0, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    lo = np.array([team.l_min, team.l_min, 0.0, 0.0])
    hi = np.array([team.l0, team.l0, 2 * math.pi, 2 * math.pi])
    d = lo + (hi - lo) * rng.random((200_000, 4))
    w = _brute_force_widths(team, d, offset)
    best = d[np.argsort(w)[:20]]
    for scale in (0.05, 0.01, 0.002):
        cloud = np.repeat(best, 2000, axis=0) + scale * (hi - lo) * rng.standard_normal(
            (len(best) * 2000, 4))
        cloud = np.clip(cloud, lo, hi)
        cloud = np.vstack([best, cloud])
        wc = _brute_force_widths(team, cloud, offset)
        best = cloud[np.argsort(wc)[:20]]
    return float(np.min(_brute_force_widths(team, best, offset)))


def test_limit_matches_side_by_side_configuration():
    team = Team()
    res = narrowest_passable_width(team)
    analytic = 2.0 * (team.d_sep / 2.0 + team.r_drone + team.clearance)
    assert res.width_m == pytest.approx(analytic, abs=1e-5)
    assert res.width_m == pytest.approx(1.458, abs=1e-3)
    s = local_positions(team, res.design[None])[0]
    # agents 2 and 3 side by side: same x, lateral +-d_sep/2, and lambda2 at its bound
    assert s[1, 0] == pytest.approx(s[2, 0], abs=1e-4)
    assert s[1, 1] == pytest.approx(team.d_sep / 2.0, abs=1e-5)
    assert s[2, 1] == pytest.approx(-team.d_sep / 2.0, abs=1e-5)
    lam2 = strain_eigenvalues(jacobian(team, *res.design))[1]
    assert float(lam2) >= team.lambda_min - 1e-6
    assert shape_is_admissible(team, res.design)


def test_limit_is_not_beaten_by_brute_force_and_is_close_to_it():
    team = Team()
    res = narrowest_passable_width(team)
    brute = _refined_brute_force(team)
    assert brute >= res.width_m - 1e-6
    assert brute == pytest.approx(res.width_m, abs=5e-3)


@pytest.mark.parametrize("offset", [0.1, -0.25])
def test_offset_limit_agrees_with_brute_force(offset):
    team = Team()
    res = narrowest_passable_width(team, offset=offset)
    brute = _refined_brute_force(team, offset=offset, seed=1)
    assert brute >= res.width_m - 1e-6
    assert brute == pytest.approx(res.width_m, abs=5e-3)
    # off the centre line the team cannot do better than centred
    assert res.width_m > narrowest_passable_width(team).width_m


def test_offset_is_symmetric_for_a_symmetric_team():
    team = Team()
    a = narrowest_passable_width(team, offset=0.2).width_m
    b = narrowest_passable_width(team, offset=-0.2).width_m
    assert a == pytest.approx(b, abs=1e-6)


def test_paper_shape_and_fixed_theta_widths():
    team = Team()
    assert shape_width(team, [0.5, 0.7, TH2, TH3]) == pytest.approx(1.912, abs=1e-3)
    ft = fixed_theta_width(team)
    assert ft.width_m == pytest.approx(1.566, abs=1e-3)
    # bound by the enclosure: edge 2-3 at x = -l/2 must be r_dog from the dog, so l = 2 r_dog
    assert ft.design[:2] == pytest.approx([2 * team.r_dog, 2 * team.r_dog], abs=1e-5)
    assert ft.design[2:] == pytest.approx([TH2, TH3], abs=1e-12)
    grid = np.linspace(team.l_min, team.l0, 301)
    l2, l3 = np.meshgrid(grid, grid)
    d = np.column_stack([l2.ravel(), l3.ravel(), np.full(l2.size, TH2), np.full(l2.size, TH3)])
    assert float(np.min(_brute_force_widths(team, d))) >= ft.width_m - 1e-6


def test_shape_width_with_offset_takes_the_worse_side():
    team = Team()
    d = [0.5, 0.7, TH2, TH3]
    y2, y3 = 0.5 * math.sin(TH2), 0.7 * math.sin(TH3)
    expected = 2.0 * (max(y2 + 0.3, -(y3 + 0.3)) + 0.35)
    assert shape_width(team, d, offset=0.3) == pytest.approx(expected, abs=1e-12)


def test_interior_agents_make_the_limit_no_smaller():
    team = Team(interior=((0.0, 0.0),))
    base = narrowest_passable_width(Team()).width_m
    res = narrowest_passable_width(team)
    assert res.width_m >= base - 1e-6
    assert shape_is_admissible(team, res.design)
    assert "lambda2_affine" in shape_constraint_margins(team, res.design)


def test_impossible_team_is_infeasible():
    # two interior agents closer than d_sep even in the reference shape
    team = Team(interior=((0.2, 0.0), (-0.2, 0.1)))
    with pytest.raises(InfeasibleError, match="no shape satisfies"):
        narrowest_passable_width(team)


@pytest.mark.parametrize("offset, match", [("a", "expected a number"),
                                           (float("nan"), "finite")])
def test_bad_offset(offset, match):
    with pytest.raises(ConfigError, match=match):
        narrowest_passable_width(Team(), offset=offset)


def test_bad_team_and_design():
    with pytest.raises(ConfigError, match="expected a planner.model.formation.Team"):
        narrowest_passable_width({"l0": 1.0})
    with pytest.raises(ConfigError, match="4 finite numbers"):
        shape_width(Team(), [0.5, 0.7])


def test_widest_fitting_design_fixed_theta():
    team = Team()
    d = widest_fitting_design(team, 0.8, 0.8)
    # l sin(theta) + 0.35 = 0.8 on both sides
    assert d[:2] == pytest.approx([0.45 / math.sin(TH2)] * 2, abs=1e-5)
    assert widest_fitting_design(team, 0.6, 0.8) is None
    free = widest_fitting_design(team, 0.8, 0.8, fixed_theta=False)
    assert shape_is_admissible(team, free)
    assert shape_width(team, free) <= 1.6 + 1e-5
    with pytest.raises(ConfigError, match="left_m"):
        widest_fitting_design(team, float("inf"), 0.8)


#: Teams of the cross-check between the two local solvers: the defaults, a wider separation,
#: an interior agent and a larger drone with a longer shortest arm.
_CROSS_TEAMS = [Team(), Team(d_sep=0.7), Team(interior=((0.3, 0.2),)),
                Team(r_drone=0.2, clearance=0.15, l_min=0.4)]


@pytest.mark.parametrize("team", _CROSS_TEAMS, ids=["default", "d_sep", "interior", "drone"])
def test_ipopt_search_matches_the_slsqp_search(team):
    """The IPOPT polish (the default) against the original SLSQP one on seeded offsets."""
    offsets = np.r_[0.0, np.random.default_rng(12).uniform(-0.35, 0.35, 3)]
    for offset in offsets:
        for fixed in (False, True):
            fn = fixed_theta_width if fixed else narrowest_passable_width
            new, old = fn(team, offset), fn(team, offset, method="slsqp")
            assert new.width_m == pytest.approx(old.width_m, abs=1e-6)
            assert shape_is_admissible(team, new.design)
            # the width is for the offset rounded to the millimetre
            assert new.dog_offset_m == pytest.approx(offset, abs=5e-4)
            assert shape_width(team, new.design, new.dog_offset_m) == pytest.approx(
                new.width_m, abs=1e-12)


@pytest.mark.parametrize("team", _CROSS_TEAMS[:2], ids=["default", "d_sep"])
def test_ipopt_fit_matches_the_slsqp_fit(team):
    walls = np.random.default_rng(7).uniform(0.6, 1.2, (3, 2))
    m = team.min_obstacle_distance
    for left, right in walls:
        for fixed in (False, True):
            new = widest_fitting_design(team, left, right, fixed_theta=fixed)
            old = widest_fitting_design(team, left, right, fixed_theta=fixed, method="slsqp")
            assert (new is None) == (old is None)
            if new is None:
                continue
            assert new[0] + new[1] == pytest.approx(old[0] + old[1], abs=1e-5)
            assert new[2:] == pytest.approx(old[2:], abs=1e-3)
            assert shape_is_admissible(team, new)
            y = local_positions(team, new[None])[0][:, 1]
            assert np.max(y) + m <= left + 1e-6 and -np.min(y) + m <= right + 1e-6


@pytest.mark.parametrize("method", ["ipopt", "slsqp"])
def test_design_figures_with_either_solver(method):
    """DESIGN.md's figures: 1.458 m centred, 1.734 m at 0.2 m offset, 1.566 m fixed thetas."""
    team = Team()
    assert narrowest_passable_width(team, method=method).width_m == pytest.approx(1.458,
                                                                                  abs=1e-3)
    assert narrowest_passable_width(team, 0.2, method=method).width_m == pytest.approx(
        1.734, abs=1e-3)
    assert fixed_theta_width(team, method=method).width_m == pytest.approx(1.566, abs=1e-3)


def test_fit_is_memoised_but_returned_as_a_copy():
    team = Team()
    d = widest_fitting_design(team, 0.8, 0.8)
    expected = d.copy()
    d[:] = 0.0
    assert widest_fitting_design(team, 0.8, 0.8) == pytest.approx(expected, abs=0.0)


def test_unknown_method():
    with pytest.raises(ConfigError, match="unknown method 'bfgs'"):
        narrowest_passable_width(Team(), method="bfgs")
    with pytest.raises(ConfigError, match="unknown method 'bfgs'"):
        widest_fitting_design(Team(), 0.8, 0.8, method="bfgs")


class _Footprint:
    """A scene of one fixed footprint."""

    def __init__(self, fp) -> None:
        self.fp = fp

    def footprint(self, z: float):
        return self.fp


class _Gap:
    """A scene with one straight gap of ``width`` across x in [5.8, 6.2], centre at ``-off``."""

    def __init__(self, width: float, off: float = 0.0) -> None:
        self.fp = unary_union([box(5.8, width / 2 - off, 6.2, 3.0),
                               box(5.8, -3.0, 6.2, -width / 2 - off)])

    def footprint(self, z: float):
        return self.fp


def test_route_passages_finds_the_gap_and_refuses_too_narrow():
    team = Team()
    route = StraightRoute(start=(0.0, 0.0), speed=0.3, length=12.0, ramp_s=0.0)
    (p,) = route_passages(_Gap(1.35), route, team)
    assert (p.x, p.y, p.t) == pytest.approx((6.0, 0.0, 20.0), abs=1e-9)
    assert p.width_m == pytest.approx(1.35, abs=1e-9)
    assert p.left_m == pytest.approx(0.675, abs=1e-9)
    assert p.required_m == pytest.approx(1.458, abs=1e-3)
    assert not p.passable
    assert (p.s_enter_m, p.s_exit_m) == pytest.approx((5.8, 6.2), abs=1e-9)
    assert p.reason.startswith("the gap at x = 6.00 m")
    assert "1.35 m wide; this team needs at least 1.46 m" in p.reason
    with pytest.raises(InfeasibleError, match="1.35 m wide"):
        check_route_passable(_Gap(1.35), route, team)
    (q,) = check_route_passable(_Gap(1.6), route, team)
    assert q.passable


def test_route_passages_off_centre():
    team = Team()
    route = StraightRoute(start=(0.0, 0.0), speed=0.3, length=12.0)
    (p,) = route_passages(_Gap(1.6, off=0.2), route, team)
    assert (p.left_m, p.right_m) == pytest.approx((0.6, 1.0), abs=1e-9)
    assert p.required_m == pytest.approx(narrowest_passable_width(team, 0.2).width_m, abs=1e-9)
    assert not p.passable
    assert route_passages(_Gap(3.0), route, team) == []
    assert route_passages(None, route, team) == []
    with pytest.raises(ConfigError, match="spacing"):
        route_passages(_Gap(1.6), route, team, spacing=0.0)


def test_a_diagonal_crossing_is_not_refused_by_its_cross_section():
    """The campaign's weave-011: a 1.86 m gap in a 0.82 m wall, crossed on a diagonal from
    0.4 m right of the centre line to 0.4 m left. Just past the wall the dog's cross section
    meets the gap's upper face obliquely (28 degrees) and nothing on its other side: a "gap
    3.09 m wide" that needed 3.11 m was refused there, where the oracle fits a shape with
    0.08 m to spare. Such a place is reported, but not as a refusal; the straight 1.35 m gap
    and the pillar forest's pinches (round pillars met at their nearest points) still are."""
    from environments.routes import WaypointRoute

    team = Team()
    half = 1.858 / 2
    scene = _Footprint(unary_union([box(3.339, half, 4.161, 5.0),
                                    box(3.339, -5.0, 4.161, -half)]))
    route = WaypointRoute([[0.0, 0.0], [2.999, -0.405], [4.501, 0.405], [7.5, 0.405]],
                          speed=0.3)
    prof = route_width_profile(scene, route, team)
    k = int(np.argmin(np.abs(prof.position[:, 0] - 4.37)))
    assert prof.left[k] < 1.0 and prof.right[k] == pytest.approx(prof.reach_m)
    assert not prof.section_is_the_teams(k)
    passages = route_passages(scene, route, team)
    assert passages and all(p.passable for p in passages)
    # a wall beside the walk: its faces run along the heading, slant 0
    straight = StraightRoute(start=(0.0, 0.0), speed=0.3, length=12.0, ramp_s=0.0)
    prof = route_width_profile(_Gap(1.35), straight, team)
    k = int(np.argmin(np.abs(prof.position[:, 0] - 6.0)))
    assert prof.left_slant[k] == pytest.approx(0.0, abs=1e-12) == prof.right_slant[k]
    assert prof.section_is_the_teams(k)
    (p,) = route_passages(_Gap(1.35), straight, team)
    assert not p.passable
    from environments.registry import builtin_registry

    forest = builtin_registry().make("pillar-forest-v1", seed=0, channel=1.3)
    assert [p.passable for p in route_passages(forest.scene, forest.route, forest.team)
            ].count(False) == 2


def test_true_runs_are_the_maximal_runs_of_true():
    from planner.optimise.limits import true_runs

    assert true_runs(np.array([], bool)) == []
    assert true_runs(np.array([False, False])) == []
    assert true_runs(np.array([True])) == [(0, 0)]
    assert true_runs(np.array([1, 1, 0, 1, 0, 0, 1, 1, 1], bool)) == [(0, 1), (3, 3), (6, 8)]


def _ray_distances_by_geos(footprint, points, normals, reach):
    """Distance along each ray to the footprint by GEOS's own intersection of the ray with
    the whole footprint (no index, no NumPy geometry): the reference."""
    import shapely

    rays = shapely.linestrings(np.stack([points, points + reach * normals], axis=1))
    hits = shapely.intersection(rays, footprint)
    dist = shapely.distance(shapely.points(points), hits)
    return np.minimum(np.where(shapely.is_empty(hits), reach, dist), reach)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_side_distances_agree_with_geos_intersections(seed):
    """Random boxes, rotated polygons and a holed room; rays from random points (some inside
    an obstacle, some on an edge) in random and axis-aligned directions, so rays run along
    edges too."""
    from shapely import affinity
    from shapely.geometry import Polygon

    from planner.optimise.limits import _side_distances

    rng = np.random.default_rng(seed)
    parts = [affinity.rotate(box(*c, *(c + rng.uniform(0.2, 1.5, 2))), rng.uniform(0, 90))
             for c in rng.uniform(-4.0, 4.0, (12, 2))]
    room = Polygon([(-6, -6), (6, -6), (6, 6), (-6, 6)],
                   holes=[[(-5.5, -5.5), (5.5, -5.5), (5.5, 5.5), (-5.5, 5.5)]])
    footprint = unary_union([*parts, room, box(-1.0, 1.0, 0.0, 2.0)])
    n = 400
    points = rng.uniform(-5.8, 5.8, (n, 2))
    points[:20] = np.column_stack([rng.uniform(-1.0, 0.0, 20), np.full(20, 1.0)])  # on an edge
    heading = rng.uniform(0.0, 2.0 * math.pi, n)
    heading[::4] = rng.integers(0, 4, heading[::4].size) * 0.5 * math.pi
    normals = np.column_stack([np.cos(heading), np.sin(heading)])
    points[20:40] = np.column_stack([rng.uniform(-3.0, 3.0, 20), np.full(20, 1.0)])
    normals[20:40] = [1.0, 0.0]  # along the box's bottom edge, from either side of it
    for reach in (0.5, 3.0):
        got = _side_distances(footprint, points, normals, reach)
        want = _ray_distances_by_geos(footprint, points, normals, reach)
        np.testing.assert_allclose(got, want, atol=1e-9)
        assert np.all(got[:20] == 0.0) and np.any((got > 0.0) & (got < reach))
