"""The formation model against the paper's formulas and analytic answers."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner.errors import ConfigError
from planner.model.formation import (
    Team,
    affine_jacobian,
    barycentric_weights,
    edge_margins,
    enclosure_margin,
    jacobian,
    jacobian_elements,
    jacobian_from_positions,
    jacobian_J,
    lambda_polynomials,
    lambda_test_direct,
    lambda_test_polynomial,
    local_positions,
    matrix_H,
    pairwise_separations,
    polar_decomposition,
    reference_shape_width,
    strain_eigenvalues,
    team_motion,
)
from planner.model.schedule import paper_mixed_schedule

TH2, TH3 = 2 * math.pi / 3, 4 * math.pi / 3


def _design(l2, l3, th2=TH2, th3=TH3):
    return np.array([[l2, l3, th2, th3]], dtype=float)


# ---------------------------------------------------------------- Theorem 1
@settings(max_examples=60, deadline=None)
@given(
    l0=st.floats(0.3, 3.0),
    th2=st.floats(0.05, 2 * math.pi - 0.2),
    gap=st.floats(0.1, 3.0),
)
def test_J_is_inverse_of_H(l0, th2, gap):
    th3 = th2 + gap
    if th3 >= 2 * math.pi - 1e-3 or abs(math.sin(th3 - th2)) < 0.05:
        return
    team = Team(l0=l0, l1_0=max(l0, 1.25), theta2_0=th2, theta3_0=th3, l_min=0.1 * l0)
    np.testing.assert_allclose(jacobian_J(team) @ matrix_H(team), np.eye(4), atol=1e-9)


def test_Q_matches_paper_experimental_matrix():
    team = Team()
    paper = np.array([[0.5, 0.5], [-0.2887, 0.2887], [-0.8660, 0.8660], [0.5, 0.5]]) / 1.25
    rng = np.random.default_rng(0)
    for l2, l3 in rng.uniform(0.3, 1.25, size=(20, 2)):
        Q = jacobian(team, l2, l3, TH2, TH3)
        np.testing.assert_allclose(Q.reshape(4), paper @ [l2, l3], atol=1e-4)


def test_singular_values_of_phase_two_shape():
    Q = jacobian(Team(), 0.5, 0.7, TH2, TH3)
    sv = np.linalg.svd(Q, compute_uv=False)
    np.testing.assert_allclose(sv, [0.574, 0.390], atol=1e-3)


def test_Q_maps_reference_onto_desired_positions():
    team = Team()
    rng = np.random.default_rng(1)
    d = np.column_stack([rng.uniform(0.3, 1.25, (50, 2)), rng.uniform(1.0, 3.0, 50),
                         rng.uniform(3.3, 5.0, 50)])
    Q = jacobian(team, *d.T)
    s0 = team.reference_positions()
    s = local_positions(team, d)
    for k in (1, 2):
        np.testing.assert_allclose(np.einsum("tij,j->ti", Q, s0[k]), s[:, k], atol=1e-12)


def test_symbolic_and_numeric_Q_agree():
    team = Team()
    x = ca.SX.sym("x", 4)
    f = ca.Function("q", [x], [ca.vertcat(*jacobian_elements(team, x[0], x[1], x[2], x[3]))])
    v = np.array([0.6, 0.9, 2.0, 4.3])
    np.testing.assert_allclose(np.asarray(f(v)).ravel(), jacobian(team, *v).reshape(4), atol=1e-14)


# ---------------------------------------------------------------- polar decomposition
@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=4, max_size=4))
def test_polar_decomposition_rebuilds_Q(q):
    Q = np.array(q).reshape(1, 2, 2)
    if abs(np.linalg.det(Q[0])) < 1e-3:
        return
    pd = polar_decomposition(Q)
    np.testing.assert_allclose(pd.R @ pd.U, Q, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(pd.U, 1, 2), pd.U, atol=1e-12)
    np.testing.assert_allclose(pd.R[0] @ pd.R[0].T, np.eye(2), atol=1e-12)
    if np.linalg.det(Q[0]) > 0:
        sv = np.linalg.svd(Q[0], compute_uv=False)
        np.testing.assert_allclose([pd.lambda1[0], pd.lambda2[0]], sv, atol=1e-12)
    else:
        assert pd.lambda2[0] < 0  # a reflection can never pass the lambda_min test


def test_strain_matrix_has_paper_form():
    pd = polar_decomposition(jacobian(Team(), 0.5, 0.7, 2.0, 4.0))
    l1, l2, psi = pd.lambda1, pd.lambda2, pd.psi_d
    U_paper = np.array([[l1 * np.cos(psi) ** 2 + l2 * np.sin(psi) ** 2,
                         (l1 - l2) * np.cos(psi) * np.sin(psi)],
                        [(l1 - l2) * np.cos(psi) * np.sin(psi),
                         l1 * np.sin(psi) ** 2 + l2 * np.cos(psi) ** 2]])
    np.testing.assert_allclose(pd.U, U_paper, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.5, 1.5), min_size=4, max_size=4), st.floats(0.05, 1.0))
def test_lambda_tests_agree(q, lam):
    Q = np.array(q).reshape(1, 2, 2)
    sv = np.linalg.svd(Q[0], compute_uv=False)
    # Away from the boundary the two forms must give the same answer.
    if abs(sv[1] - lam) < 1e-6 or abs(np.linalg.det(Q[0])) < 1e-9:
        return
    assert lambda_test_direct(Q, lam)[0] == lambda_test_polynomial(Q, lam)[0]


def test_lambda_polynomials_are_symbolic():
    q = ca.SX.sym("q", 4)
    g = lambda_polynomials(q[0], q[1], q[2], q[3], 0.35)
    f = ca.Function("g", [q], [ca.vertcat(*g)])
    Q = jacobian(Team(), 0.5, 0.7, TH2, TH3)
    np.testing.assert_allclose(np.asarray(f(Q.reshape(4))).ravel(),
                               lambda_polynomials(*Q.reshape(4), 0.35), atol=1e-14)


# ---------------------------------------------------------------- interior agents
def test_centroid_stays_at_centroid():
    s0 = Team().reference_positions()[:3]
    team = Team(interior=(tuple(s0.mean(axis=0)),))
    rng = np.random.default_rng(2)
    d = np.column_stack([rng.uniform(0.3, 1.25, (30, 2)), rng.uniform(1.5, 2.6, 30),
                         rng.uniform(3.7, 4.8, 30)])
    s = local_positions(team, d)
    np.testing.assert_allclose(s[:, 3], s[:, :3].mean(axis=1), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(w=st.lists(st.floats(0.05, 1.0), min_size=3, max_size=3),
       l2=st.floats(0.3, 1.25), l3=st.floats(0.3, 1.25),
       th2=st.floats(0.8, 3.0), dth=st.floats(0.5, 3.0))
def test_interior_agents_stay_inside_hull(w, l2, l3, th2, dth):
    th3 = th2 + dth
    if th3 >= 2 * math.pi - 0.3:
        return
    w = np.array(w) / np.sum(w)
    s0 = Team().reference_positions()[:3]
    team = Team(interior=(tuple(w @ s0),))
    s = local_positions(team, _design(l2, l3, th2, th3))[0]
    # Admissible shapes enclose the dog (the origin of L); only those are counter-clockwise.
    assume(min(edge_margins(s[0], s[1], s[2])) > 0.0)
    # The interior agent keeps its barycentric weights in the deformed triangle.
    A = np.vstack([s[:3].T, np.ones(3)])
    np.testing.assert_allclose(np.linalg.solve(A, np.r_[s[3], 1.0]), w, atol=1e-9)
    np.testing.assert_allclose(barycentric_weights(team, w @ s0)[0], w, atol=1e-12)
    m = edge_margins(s[0], s[1], s[2], s[3])
    assert min(m) > 0.0


def test_affine_jacobian_maps_the_whole_triangle():
    team = Team()
    d = _design(0.6, 0.9, 2.2, 4.1)[0]
    QA = affine_jacobian(team, *d)
    s0 = team.reference_positions()
    s = local_positions(team, d[None])[0]
    for k in (1, 2):
        np.testing.assert_allclose(QA @ (s0[k] - s0[0]), s[k] - s[0], atol=1e-12)


# ---------------------------------------------------------------- enclosure and separation
def test_enclosure_margin_of_reference_shape_is_inradius_distance():
    team = Team()
    s = local_positions(team, _design(1.25, 1.25))[0]
    # Edge 2-3 is the vertical line x = l0 cos(2pi/3) = -0.625.
    m = edge_margins(s[0], s[1], s[2])
    assert m[1] == pytest.approx(0.625, abs=1e-12)
    # Edges 1-2 and 3-1 are symmetric.
    assert m[0] == pytest.approx(m[2], abs=1e-12)
    p = np.concatenate([s, np.zeros((3, 1))], axis=1)[None]
    assert enclosure_margin(p, np.zeros((1, 2)))[0] == pytest.approx(min(m), abs=1e-12)
    # The dog outside the hull gives a negative margin.
    assert enclosure_margin(p, np.array([[-1.0, 0.0]]))[0] == pytest.approx(-0.375, abs=1e-12)


def test_pairwise_separations():
    p = np.array([[[0, 0, 0], [3, 4, 0], [0, 0, 2]]], dtype=float)
    d, pairs = pairwise_separations(p)
    np.testing.assert_allclose(d[0], [5.0, 2.0, math.sqrt(29)])
    np.testing.assert_array_equal(pairs, [[0, 1], [0, 2], [1, 2]])


def test_jacobian_rebuilt_from_global_positions():
    team = Team()
    sched = paper_mixed_schedule(team)
    t = np.linspace(0, 35, 71)
    f = sched.sample(t)
    from environments.routes import StraightRoute

    dog = StraightRoute(heading=0.7, speed=0.3, length=10.5).sample(t)
    m = team_motion(team, f, dog)
    Q = jacobian_from_positions(team, m.positions, dog.position, dog.heading)
    np.testing.assert_allclose(Q, jacobian(team, *f.values[:, :4].T), atol=1e-12)


def test_team_motion_derivatives_match_finite_differences():
    """Velocities and accelerations in G, turning dog included, against finite differences."""
    from environments.routes import DogState
    from planner.model.schedule import Phase, PhaseSchedule

    team = Team(interior=((0.2, 0.1),))
    sched = PhaseSchedule(team.reference_design(),
                          (Phase(1.0, 6.0, {"l2": 0.6, "theta2": 1.8, "theta3": 4.5}),), 8.0)
    t = np.linspace(0.5, 7.5, 7001)
    dt = t[1] - t[0]
    speed = 0.3
    th = 0.3 * t + 0.05 * t**2  # theta0' = 0.3 + 0.1 t, theta0'' = 0.1
    vel = speed * np.column_stack([np.cos(th), np.sin(th)])
    acc = speed * (0.3 + 0.1 * t)[:, None] * np.column_stack([-np.sin(th), np.cos(th)])
    pos = np.zeros((t.size, 2))
    pos[1:] = np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt, axis=0)
    dog = DogState(t=t, position=pos, velocity=vel, acceleration=acc, heading=th,
                   heading_rate=0.3 + 0.1 * t, heading_accel=np.full_like(t, 0.1))
    m = team_motion(team, sched.sample(t), dog)
    v_fd = np.gradient(m.positions, dt, axis=0)
    a_fd = np.gradient(m.velocities, dt, axis=0)
    inner = slice(5, -5)
    np.testing.assert_allclose(v_fd[inner], m.velocities[inner], atol=2e-5)
    np.testing.assert_allclose(a_fd[inner], m.accelerations[inner], atol=2e-4)


def test_shape_widths_from_design_card():
    team = Team()
    assert reference_shape_width(team, [0.5, 0.7, TH2, TH3]) == pytest.approx(1.912, abs=1e-3)
    assert reference_shape_width(team, [0.5, 0.5, TH2, TH3]) == pytest.approx(1.566, abs=1e-3)


def test_strain_eigenvalues_of_rigid_team_are_one():
    l1, l2 = strain_eigenvalues(jacobian(Team(), 1.25, 1.25, TH2, TH3))
    assert l1 == pytest.approx(1.0, abs=1e-12) and l2 == pytest.approx(1.0, abs=1e-12)


# ---------------------------------------------------------------- team validation
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"l0": -1.0}, r"team\.l0: must be > 0"),
        ({"lambda_min": float("nan")}, r"team\.lambda_min: expected a finite number"),
        ({"theta2_0": 4.0, "theta3_0": 2.0}, r"theta2_0 < theta3_0"),
        ({"l1_0": 1.0}, r"l1_0 >= l0"),
        ({"l_min": 2.0}, r"l_min < l0"),
        ({"interior": ((5.0, 5.0),)}, r"team\.interior\[0\].*not strictly inside"),
        ({"v_max": "fast"}, r"team\.v_max: expected a number"),
    ],
)
def test_team_rejects_bad_values(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Team(**kwargs)


def test_team_from_mapping_rejects_unknown_key_with_hint():
    with pytest.raises(ConfigError,
                       match=r"team.yaml: team\.lamda_min: .*did you mean 'lambda_min'"):
        Team.from_mapping({"lamda_min": 0.3}, file="team.yaml")


def test_team_from_mapping_keeps_d_sep_derived():
    t = Team.from_mapping({"lambda_min": 0.4})
    assert t.d_sep == pytest.approx(0.4 * math.sqrt(3) * 1.25)
    t2 = Team.from_mapping({"d_sep": 0.9, "lambda_min": 0.4})
    assert t2.d_sep == 0.9
    assert Team().d_sep == pytest.approx(0.758, abs=1e-3)
