"""The narrowest passage a team can pass, and the passages along a dog's route.

The physical limit (DESIGN.md section 2): with the dog walking through a straight gap, the team
fits when every drone's lateral position plus ``r_drone + clearance`` stays inside the gap. Over
all shapes ``(l2, l3, theta2, theta3)`` that satisfy the model's constraints (bounds on ``l_i``,
``theta2 < theta3``, ``det Q > 0``, ``lambda2 >= lambda_min`` for ``Q`` and, with interior agents,
for the affine Jacobian ``Q_A``, enclosure of the dog with margin ``r_dog``, separation of every
pair of drones of at least ``d_sep``) we minimise the largest lateral extent. This is a small
non-convex problem: a vectorised grid over the shapes (built once per team) picks the best
starts in distinct basins, and CasADi's IPOPT polishes them with exact derivatives (SciPy's
SLSQP, the original method, on request as a cross-check); every candidate is re-checked with
the direct (eigenvalue, geometric) tests of :mod:`planner.model.formation` before it is
accepted. Results are memoised per team, offset (to the millimetre) or walls, and method.

The width is a necessary condition: a planner can still fail (time to deform, tracking, the
passage's length or bends), but no shape can get through a narrower straight gap.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from planner.errors import ConfigError, InfeasibleError
from planner.model.formation import (
    Team,
    affine_jacobian,
    edge_margins,
    jacobian,
    jacobian_elements,
    lambda_polynomials,
    lambda_test_direct,
    local_kinematics_elements,
    local_positions,
)
from planner.optimise.problem import FENCE_INSET_M
from planner.validation import number

__all__ = [
    "PassableWidth",
    "Passage",
    "shape_constraint_margins",
    "shape_is_admissible",
    "admissible_margin",
    "shape_width",
    "true_runs",
    "leader_reason",
    "narrowest_passable_width",
    "fixed_theta_width",
    "widest_fitting_design",
    "WidthProfile",
    "route_width_profile",
    "route_passages",
    "check_route_passable",
]

#: Round-off allowed when a solver's answer is re-checked with the direct tests (m, or the
#: dimensionless lambda).
_CHECK_TOL = 1e-6
#: Margin added to every constraint inside the solver so that its answers pass the re-check.
_SOLVER_MARGIN = 1e-7
#: A passage's cross section refuses a plan only where the faces its rays meet run within
#: this of the dog's heading (the sine of the angle; 10 degrees): a round pillar met near its
#: closest point, a wall beside the walk (:meth:`WidthProfile.section_is_the_teams`).
_SLANT_MAX = math.sin(math.radians(10.0))


@dataclass(frozen=True, eq=False)
class PassableWidth:
    """The narrowest straight gap a team can pass and the shape that does it.

    Attributes
    ----------
    width_m
        Narrowest gap width, m: ``2 (lateral_offset_m + r_drone + clearance)``.
    design
        ``(l2, l3, theta2, theta3)`` of the best shape, shape ``(4,)``; m, m, rad, rad
        (read-only).
    lateral_offset_m
        Largest distance of a drone centre from the gap's centre line for that shape, m.
    dog_offset_m
        The dog's distance from the gap's centre line (positive to the left of its heading), m.
    fixed_theta
        True when the thetas were held at their reference values.
    """

    width_m: float
    design: np.ndarray
    lateral_offset_m: float
    dog_offset_m: float = 0.0
    fixed_theta: bool = False


@dataclass(frozen=True)
class Passage:
    """A place on the route where the free width across the route has a local minimum.

    Attributes
    ----------
    t
        Time the dog is there, s.
    x, y
        The dog's position there in G, m.
    s_m
        Distance walked along the route to that place, m.
    width_m
        Free width across the route (perpendicular to the dog's heading), m: ``left_m +
        right_m``.
    left_m, right_m
        Free distance from the dog's line to the nearest obstacle on its left and right, m
        (capped at the search range).
    required_m
        The narrowest width this team passes with the dog ``(right_m - left_m) / 2`` off the
        passage's centre line, m.
    passable
        False only where no admissible shape fits between the two sides and the cross
        section is the team's there (:meth:`WidthProfile.section_is_the_teams`: walls on
        both sides whose faces run along the dog's heading). Elsewhere True, which is only a
        necessary condition.
    s_enter_m, s_exit_m
        Extent along the route of the stretch around this place where the reference shape does
        not fit, m.
    t_enter, t_exit
        Times the dog reaches ``s_enter_m`` and ``s_exit_m``, s.
    """

    t: float
    x: float
    y: float
    s_m: float
    width_m: float
    left_m: float
    right_m: float
    required_m: float
    passable: bool
    s_enter_m: float
    s_exit_m: float
    t_enter: float
    t_exit: float

    @property
    def reason(self) -> str:
        """One sentence naming the place and the shortfall."""
        return (f"the gap at x = {self.x:.2f} m, y = {self.y:.2f} m is {self.width_m:.2f} m wide; "
                f"this team needs at least {self.required_m:.2f} m")


# ----------------------------------------------------------------------------------------------
# constraints of one shape
# ----------------------------------------------------------------------------------------------
def _design4(design: Sequence[float] | np.ndarray) -> np.ndarray:
    d = np.asarray(design, dtype=float).reshape(-1)
    if d.shape[0] not in (4, 5) or not np.all(np.isfinite(d)):
        raise ConfigError(f"expected (l2, l3, theta2, theta3) as 4 finite numbers, got "
                          f"{design!r}", field="design")
    return d[:4]


def _offset(value: Any) -> float:
    return number("offset", value)


def shape_constraint_margins(team: Team, design: Sequence[float] | np.ndarray) -> dict[str, float]:
    """How far one shape is inside each admissibility constraint (negative: violated).

    Uses the direct tests (singular values, geometric distances), not the smooth polynomials.

    Parameters
    ----------
    design
        ``(l2, l3, theta2, theta3)``, shape ``(4,)``.

    Returns
    -------
    Keys ``l_lower`` and ``l_upper`` (m), ``theta_order`` (rad), ``lambda2`` (and
    ``lambda2_affine`` with interior agents; dimensionless, ``lambda2 - lambda_min``, negative
    when ``det Q <= 0``), ``enclosure`` (m, ``margin - r_dog``), ``separation`` (m,
    ``min distance - d_sep``).
    """
    l2, l3, th2, th3 = _design4(design)
    out = {
        "l_lower": min(l2, l3) - team.l_min,
        "l_upper": team.l0 - max(l2, l3),
        "theta_order": th3 - th2,
    }

    def lam_margin(Q: np.ndarray) -> float:
        sv = np.linalg.svd(Q, compute_uv=False)
        if np.linalg.det(Q) <= 0.0:
            return -float(sv[-1]) - team.lambda_min
        return float(sv[-1]) - team.lambda_min

    out["lambda2"] = lam_margin(np.asarray(jacobian(team, l2, l3, th2, th3)))
    if team.interior:
        out["lambda2_affine"] = lam_margin(np.asarray(affine_jacobian(team, l2, l3, th2, th3)))
    s = local_positions(team, np.array([[l2, l3, th2, th3]]))[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        em = float(min(edge_margins(s[0], s[1], s[2])))
    # Coinciding boundary agents leave an edge undefined: that is no enclosure at all.
    out["enclosure"] = (em if math.isfinite(em) else -1.0) - team.r_dog
    i, j = np.triu_indices(len(s), k=1)
    out["separation"] = float(np.min(np.linalg.norm(s[i] - s[j], axis=1))) - team.d_sep
    return out


def shape_is_admissible(team: Team, design: Sequence[float] | np.ndarray,
                        tol: float = _CHECK_TOL) -> bool:
    """True when ``design`` satisfies every constraint of DESIGN.md section 2 (within ``tol``)."""
    m = shape_constraint_margins(team, design)
    l2, l3, th2, th3 = _design4(design)
    ok = all(v >= -tol for v in m.values()) and m["theta_order"] > 0.0
    Q = np.asarray(jacobian(team, l2, l3, th2, th3))
    return bool(ok and lambda_test_direct(Q[None], team.lambda_min - tol)[0])


def _lateral_extent(team: Team, design: np.ndarray) -> tuple[float, float]:
    """Largest and smallest lateral coordinate ``y`` over all drones in L, m."""
    s = local_positions(team, design[None, :4])[0]
    return float(np.max(s[:, 1])), float(np.min(s[:, 1]))


def shape_width(team: Team, design: Sequence[float] | np.ndarray, offset: float = 0.0) -> float:
    """Width of straight gap one fixed shape needs, m.

    ``2 (max(y_max + offset, -(y_min + offset)) + r_drone + clearance)`` with ``y`` the drones'
    lateral local coordinates and ``offset`` the dog's distance from the gap's centre line
    (positive to the left of its heading), m. The shape's admissibility is not checked here
    (see :func:`shape_is_admissible`).
    """
    d = _design4(design)
    o = _offset(offset)
    y_max, y_min = _lateral_extent(team, d)
    return 2.0 * (max(y_max + o, -(y_min + o)) + team.min_obstacle_distance)


# ----------------------------------------------------------------------------------------------
# the global search
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _ShapeProgram:
    """CasADi functions of the shape search: decision ``z = (l2, l3, th2, th3, e)``, parameter
    ``p = (offset, left, right)``; constraints ``g(z, p) >= 0`` and the lateral positions."""

    g: ca.Function
    g_jac: ca.Function
    lateral: ca.Function


def _shape_program(team: Team) -> _ShapeProgram:
    z = ca.SX.sym("z", 5)
    p = ca.SX.sym("p", 3)
    l2, l3, th2, th3, e = (z[k] for k in range(5))
    off = p[0]
    eps = _SOLVER_MARGIN
    g = []
    kin = local_kinematics_elements(team, [l2, l3, th2, th3])
    pts = [(k[0], k[1]) for k in kin]
    ys = [k[1] for k in kin]
    # epigraph of the largest lateral offset from the gap's centre line
    for y in ys:
        g += [e - (y + off), e + (y + off)]
    g.append(th3 - th2 - 1e-3)
    lam = team.lambda_min + eps
    # Scaled so that all constraint values are of order one for SLSQP.
    for q in [jacobian_elements(team, l2, l3, th2, th3)] + (
            [tuple(ca.vertsplit(ca.vec(affine_jacobian(team, l2, l3, th2, th3).T)))]
            if team.interior else []):
        g1, g2, g3 = lambda_polynomials(q[0], q[1], q[2], q[3], lam)
        g += [g1 / lam**2, g2 / lam**4, g3 / lam**2 - 1e-6]
    for m in edge_margins(pts[0], pts[1], pts[2]):
        g.append(m - team.r_dog - eps)
    n = len(pts)
    for a in range(n):
        for b in range(a + 1, n):
            d2 = (pts[a][0] - pts[b][0]) ** 2 + (pts[a][1] - pts[b][1]) ** 2
            g.append(d2 / team.d_sep**2 - (1.0 + eps) ** 2)
    gv = ca.vertcat(*g)
    return _ShapeProgram(
        g=ca.Function("g", [z, p], [gv]),
        g_jac=ca.Function("g_jac", [z, p], [ca.jacobian(gv, z)]),
        lateral=ca.Function("lat", [z], [ca.vertcat(*ys)]),
    )


@functools.lru_cache(maxsize=64)
def _program(team: Team) -> _ShapeProgram:
    return _shape_program(team)


@functools.lru_cache(maxsize=64)
def _margin_constants(team: Team) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``J`` of Theorem 1, the inverse reference edge matrix of ``Q_A`` and the interior
    agents' barycentric weights (``None`` without interior agents)."""
    from planner.model.formation import barycentric_weights, jacobian_J

    if not team.interior:
        return jacobian_J(team), None, None
    s0 = team.reference_positions()
    E0inv = np.linalg.inv(np.column_stack([s0[1] - s0[0], s0[2] - s0[0]]))
    return jacobian_J(team), E0inv, barycentric_weights(team, np.asarray(team.interior))


def _min_singular(q11: np.ndarray, q12: np.ndarray, q21: np.ndarray,
                  q22: np.ndarray) -> np.ndarray:
    """Smallest singular value of 2x2 matrices, negated when ``det <= 0``."""
    tr = q11 * q11 + q12 * q12 + q21 * q21 + q22 * q22
    det = q11 * q22 - q12 * q21
    sv = np.sqrt(np.maximum(0.5 * (tr - np.sqrt(np.maximum(tr * tr - 4.0 * det * det, 0.0))),
                            0.0))
    return np.where(det > 0.0, sv, -sv)


def admissible_margin(team: Team, designs: np.ndarray) -> np.ndarray:
    """Smallest constraint margin of many shapes at once (negative: violated), shape ``(K,)``.

    The vectorised counterpart of :func:`shape_constraint_margins` (its smallest value, in
    mixed units: m for lengths, dimensionless for lambda2, rad for the theta order), for
    ``designs`` of shape ``(K, 4)`` or ``(K, 5)``. Written element by element in closed form
    because it runs inside sampling loops; the tests check it against
    :func:`shape_constraint_margins`.
    """
    d = np.atleast_2d(np.asarray(designs, dtype=float))
    l2, l3, th2, th3 = d[:, 0], d[:, 1], d[:, 2], d[:, 3]
    J, E0inv, w = _margin_constants(team)
    x2, y2 = l2 * np.cos(th2), l2 * np.sin(th2)
    x3, y3 = l3 * np.cos(th3), l3 * np.sin(th3)
    x1 = team.l1_0
    out = np.minimum(np.minimum(l2, l3) - team.l_min, team.l0 - np.maximum(l2, l3))
    out = np.minimum(out, th3 - th2)
    lam = _min_singular(J[0, 0] * x2 + J[0, 1] * x3, J[1, 0] * x2 + J[1, 1] * x3,
                        J[2, 2] * y2 + J[2, 3] * y3, J[3, 2] * y2 + J[3, 3] * y3)
    out = np.minimum(out, lam - team.lambda_min)
    # Edges 1-2, 2-3, 3-1 of the counter-clockwise triangle: signed distance of the dog (the
    # origin). Coinciding agents give 0/0 here; fmin skips that NaN because the separation
    # test below already fails such a shape (d_sep > 0).
    with np.errstate(invalid="ignore", divide="ignore"):
        for ax, ay, bx, by in ((x1, 0.0, x2, y2), (x2, y2, x3, y3), (x3, y3, x1, 0.0)):
            m = (ax * by - ay * bx) / np.hypot(bx - ax, by - ay)
            out = np.fmin(out, m - team.r_dog)
    xs, ys = [np.full_like(x2, x1), x2, x3], [np.zeros_like(y2), y2, y3]
    if w is not None:
        ex = (x2 - x1, x3 - x1)
        ey = (y2, y3)
        qa = [ex[0] * E0inv[0, c] + ex[1] * E0inv[1, c] for c in range(2)] + \
             [ey[0] * E0inv[0, c] + ey[1] * E0inv[1, c] for c in range(2)]
        out = np.minimum(out, _min_singular(qa[0], qa[1], qa[2], qa[3]) - team.lambda_min)
        for wk in w:
            xs.append(wk[0] * xs[0] + wk[1] * x2 + wk[2] * x3)
            ys.append(wk[0] * ys[0] + wk[1] * y2 + wk[2] * y3)
    n = len(xs)
    for a in range(n):
        for b in range(a + 1, n):
            out = np.minimum(out, np.hypot(xs[a] - xs[b], ys[a] - ys[b]) - team.d_sep)
    return out


@functools.lru_cache(maxsize=64)
def _shape_grid(team: Team, fixed_theta: bool) -> tuple[np.ndarray, ...]:
    """The coarse grid of shapes the global search scores, built once per team.

    Returns
    -------
    grid
        ``(l2, l3, theta2, theta3)`` with ``theta2 < theta3``, shape ``(K, 4)``.
    admissible
        Which grid shapes satisfy every constraint, shape ``(K,)``.
    lateral
        The drones' lateral local coordinates ``y``, m, shape ``(K, N)``.
    cell
        The grid's spacing in each coordinate, shape ``(4,)``.
    """
    ls = np.linspace(team.l_min, team.l0, 9)
    if fixed_theta:
        g2, g3 = np.array([team.theta2_0]), np.array([team.theta3_0])
    else:
        g2 = np.linspace(0.05, 2.0 * math.pi - 0.05, 24)
        g3 = g2
    grid = np.stack(np.meshgrid(ls, ls, g2, g3, indexing="ij"), -1).reshape(-1, 4)
    grid = grid[grid[:, 3] > grid[:, 2]]
    ok = admissible_margin(team, grid) >= 0.0
    y = local_positions(team, grid)[..., 1]
    cell = np.array([ls[1] - ls[0]] * 2 + ([g2[1] - g2[0]] * 2 if len(g2) > 1 else [1.0] * 2))
    for a in (grid, ok, y, cell):
        a.setflags(write=False)
    return grid, ok, y, cell


def _starts(team: Team, fixed_theta: bool, offset: float, left_right: tuple | None = None,
            n_best: int = 10, pad_only: bool = False) -> list[np.ndarray]:
    """Starting shapes for the local solver: the best admissible points of a coarse grid.

    With ``left_right = None`` "best" is the smallest lateral extent about the gap's centre
    line; otherwise the largest ``l2 + l3`` among shapes that fit between the walls. Starts
    are spread out (no two within one grid cell of each other) so the local solves explore
    different basins; a few fixed starts are added in case the grid finds nothing admissible
    (with ``pad_only``, only when it finds fewer than ``n_best``).
    """
    grid, ok, y, cell = _shape_grid(team, fixed_theta)
    ok = ok.copy()
    m = team.min_obstacle_distance
    if left_right is None:
        score = np.max(np.abs(y + offset), axis=1)
    else:
        left, right = left_right
        ok &= (np.max(y, 1) + m <= left) & (-np.min(y, 1) + m <= right)
        score = -(grid[:, 0] + grid[:, 1])
    cand = grid[ok][np.argsort(score[ok], kind="stable")]
    chosen: list[np.ndarray] = []
    for c in cand:
        if all(np.any(np.abs(c - o) > 1.01 * cell) for o in chosen):
            chosen.append(c)
        if len(chosen) >= n_best:
            break
    if pad_only and len(chosen) >= n_best:
        return chosen
    mid = 0.5 * (team.l_min + team.l0)
    chosen += [np.array([a, b, team.theta2_0, team.theta3_0])
               for a in (mid, team.l0) for b in (mid, team.l0)]
    return chosen


#: Local solvers that polish the grid's best shapes: CasADi's IPOPT (already loaded by the NLP,
#: so a plain run pays no import for it) or SciPy's SLSQP (the original method, kept as the
#: cross-check the tests compare against).
METHODS = ("ipopt", "slsqp")
#: Grid starts polished per search, by method. IPOPT follows the active constraints from fewer
#: starts to the same optimum (tests/test_limits.py checks the two methods agree).
_N_STARTS = {"ipopt": 3, "slsqp": 10}
#: With IPOPT the fixed fallback starts are used only when the grid has too few admissible
#: points; SLSQP keeps its original eight extra solves.
_PAD_ONLY = {"ipopt": True, "slsqp": False}
#: IPOPT reaches the grid's basins' optima in 10-50 iterations with these (an adaptive barrier;
#: a tighter ``tol`` only adds iterations: every answer is re-checked with the direct tests).
_IPOPT_OPTIONS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                  "ipopt.tol": 1e-8, "ipopt.constr_viol_tol": 1e-9,
                  "ipopt.mu_strategy": "adaptive", "ipopt.max_iter": 200}


def _method(method: str) -> str:
    if method not in METHODS:
        raise ConfigError(f"unknown method '{method}', expected one of {', '.join(METHODS)}",
                          field="method")
    return method


def _shape_bounds(team: Team, fixed_theta: bool, e_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on ``z = (l2, l3, th2, th3, e)``: lower and upper, each shape ``(5,)``."""
    if fixed_theta:
        th_lo = th_hi = np.array([team.theta2_0, team.theta3_0])
    else:
        th_lo, th_hi = np.zeros(2), np.full(2, 2.0 * math.pi)
    lo = np.r_[team.l_min, team.l_min, th_lo, 0.0]
    hi = np.r_[team.l0, team.l0, th_hi, e_max]
    return lo, hi


@functools.lru_cache(maxsize=64)
def _ipopt_solver(team: Team, search: str) -> ca.Function:
    """IPOPT solver of one search, built once per team (and only when first asked for).

    ``"narrowest"``: minimise ``e`` subject to ``g(z, offset) >= 0``, parameter ``offset``.
    ``"fit"``: minimise ``-(l2 + l3) + w_th |theta - theta_ref|^2`` subject to the shape rows
    of ``g`` and the drones' lateral positions inside the walls, parameter ``(left - m,
    right - m, w_th)`` with ``m = r_drone + clearance``.
    """
    prog = _program(team)
    z = ca.SX.sym("z", 5)
    if search == "narrowest":
        off = ca.SX.sym("off")
        g = prog.g(z, ca.vertcat(off, 0.0, 0.0))
        return ca.nlpsol("narrowest", "ipopt", {"x": z, "p": off, "f": z[4], "g": g},
                         _IPOPT_OPTIONS)
    walls = ca.SX.sym("walls", 3)
    y = prog.lateral(z)
    th_ref = ca.DM([team.theta2_0, team.theta3_0])
    cost = -(z[0] + z[1]) + walls[2] * ca.sumsqr(z[2:4] - th_ref)
    g_fit = ca.vertcat(prog.g(z, ca.DM.zeros(3))[2 * team.n_agents:], walls[0] - y,
                       y + walls[1])
    return ca.nlpsol("fit", "ipopt", {"x": z, "p": walls, "f": cost, "g": g_fit},
                     _IPOPT_OPTIONS)


def _polish_ipopt(solver: ca.Function, z0: np.ndarray, p: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray) -> np.ndarray:
    """One IPOPT solve from ``z0``; the answer clipped to the bounds (IPOPT relaxes them by
    1e-8), shape ``(5,)``."""
    res = solver(x0=np.clip(z0, lo, hi), p=p, lbx=lo, ubx=hi, lbg=0.0, ubg=np.inf)
    return np.clip(np.asarray(res["x"], dtype=float).ravel(), lo, hi)


def _polish_slsqp(cost: Any, cost_jac: Any, cons: list, z0: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray) -> np.ndarray:
    """One SLSQP solve from ``z0``, shape ``(5,)``."""
    from scipy.optimize import minimize  # 0.5 s to import: only when asked for by name

    bounds = [(a, None if math.isinf(b) else b) for a, b in zip(lo, hi, strict=True)]
    res = minimize(cost, z0, jac=cost_jac, method="SLSQP", bounds=bounds, constraints=cons,
                   options={"maxiter": 200, "ftol": 1e-10})
    return np.asarray(res.x, dtype=float)


def _solve(team: Team, offset: float, fixed_theta: bool,
           method: str = "ipopt") -> PassableWidth | None:
    """Grid search for the narrowest shape, then a local polish of the best grid points."""
    prog = _program(team)
    p = np.array([offset, 0.0, 0.0])
    lo, hi = _shape_bounds(team, fixed_theta, math.inf)
    if method == "ipopt":
        solver = _ipopt_solver(team, "narrowest")

        def polish(z0: np.ndarray) -> np.ndarray:
            return _polish_ipopt(solver, z0, np.array([offset]), lo, hi)
    else:
        cons = [{"type": "ineq",
                 "fun": lambda z: np.asarray(prog.g(z, p)).ravel(),
                 "jac": lambda z: np.asarray(prog.g_jac(z, p))}]

        def polish(z0: np.ndarray) -> np.ndarray:
            return _polish_slsqp(lambda z: z[4], lambda z: np.array([0, 0, 0, 0, 1.0]), cons,
                                 z0, lo, hi)
    best: PassableWidth | None = None
    for d0 in _starts(team, fixed_theta, offset, n_best=_N_STARTS[method],
                      pad_only=_PAD_ONLY[method]):
        y = np.asarray(prog.lateral(np.r_[d0, 0.0])).ravel()
        design = polish(np.r_[d0, float(np.max(np.abs(y + offset)))])[:4]
        if fixed_theta:
            design[2:] = (team.theta2_0, team.theta3_0)
        if not shape_is_admissible(team, design):
            continue
        w = shape_width(team, design, offset)
        if best is None or w < best.width_m - 1e-12:
            design.setflags(write=False)
            best = PassableWidth(width_m=w, design=design,
                                 lateral_offset_m=0.5 * w - team.min_obstacle_distance,
                                 dog_offset_m=offset, fixed_theta=fixed_theta)
    return best


@functools.lru_cache(maxsize=1024)
def _cached(team: Team, offset_mm: int, fixed_theta: bool, method: str) -> PassableWidth | None:
    # kept on disk too: every run with a passage needs it, and it depends only on the team
    # and this code (planner.optimise.solver_cache, "values")
    from planner.model import formation
    from planner.optimise.solver_cache import SolverCache, source_digests

    key = {"kind": "narrowest_passable_width", "team": repr(team), "offset_mm": offset_mm,
           "fixed_theta": fixed_theta, "method": method,
           "sources": source_digests(__file__, formation.__file__)}
    return SolverCache.from_environment().value(
        key, lambda: _solve(team, offset_mm * 1e-3, fixed_theta, method),
        encode=_width_to_json, decode=_width_from_json)


def _width_to_json(w: PassableWidth | None) -> Any:
    if w is None:
        return None
    return {"width_m": w.width_m, "design": [float(v) for v in w.design],
            "lateral_offset_m": w.lateral_offset_m, "dog_offset_m": w.dog_offset_m,
            "fixed_theta": w.fixed_theta}


def _width_from_json(data: Any) -> PassableWidth | None:
    if data is None:
        return None
    design = np.asarray(data["design"], float)
    if design.shape != (4,) or not np.all(np.isfinite(design)):
        raise ValueError("a stored width needs four finite design values")
    design.setflags(write=False)
    return PassableWidth(width_m=float(data["width_m"]), design=design,
                         lateral_offset_m=float(data["lateral_offset_m"]),
                         dog_offset_m=float(data["dog_offset_m"]),
                         fixed_theta=bool(data["fixed_theta"]))


def _narrowest(team: Team, offset: float, fixed_theta: bool, method: str) -> PassableWidth:
    if not isinstance(team, Team):
        raise ConfigError(f"expected a planner.model.formation.Team, got {type(team).__name__}",
                          field="team")
    o = _offset(offset)
    # Offsets are cached to the millimetre: the width moves by at most 2 mm per mm of offset.
    res = _cached(team, int(round(o * 1000.0)), fixed_theta, _method(method))
    if res is None:
        raise InfeasibleError(
            "no shape satisfies the team's constraints (l_min, lambda_min, r_dog, d_sep)"
            + (" with the thetas at their reference values" if fixed_theta else ""))
    return res


#: The team field each shape constraint of :func:`shape_constraint_margins` is set by.
_CONSTRAINT_FIELD = {"lambda2": "lambda_min", "lambda2_affine": "interior",
                     "enclosure": "r_dog", "separation": "d_sep", "l_lower": "l_min",
                     "l_upper": "l0", "theta_order": "theta3_0"}


def check_team_exists(team: Team, *, file: str | None = None, field: str = "team") -> None:
    """Refuse a team that no shape can fly: its parameters contradict each other.

    A team exists when some shape satisfies every constraint of DESIGN.md section 2 (the search
    of :func:`narrowest_passable_width`). ``lambda_min`` above 1, ``d_sep`` beyond the widest
    shape, or interior agents closer than ``d_sep`` at every shape make it impossible; that is
    bad input (exit 2), not a plan that failed.

    Raises
    ------
    ConfigError
        Naming ``file`` and the team field of the constraint the reference shape misses most.
    """
    if team.lambda_min > 1.0:
        # lambda2 <= |Q s_20| / |s_20| = l2 / l0 <= 1 for every shape with l2 <= l0.
        raise ConfigError(f"must be <= 1 (lambda2 never exceeds l2 / l0 <= 1), got "
                          f"{team.lambda_min:g}", file=file, field=f"{field}.lambda_min")
    try:
        narrowest_passable_width(team)
    except InfeasibleError:
        margins = shape_constraint_margins(team, team.reference_design()[:4])
        worst = min(margins, key=margins.get)
        name = _CONSTRAINT_FIELD[worst]
        raise ConfigError(f"this team cannot exist: no formation shape satisfies l_min, "
                          f"lambda_min, r_dog and d_sep together (even the reference shape "
                          f"misses {worst} by {-margins[worst]:.3g}; {name} = "
                          f"{_team_value(team, name)})", file=file,
                          field=f"{field}.{name}") from None


def _team_value(team: Team, name: str) -> str:
    value = getattr(team, name)
    return f"{value:g}" if isinstance(value, float) else str(list(map(list, value)))


def narrowest_passable_width(team: Team, offset: float = 0.0, *,
                             method: str = "ipopt") -> PassableWidth:
    """The narrowest straight gap the team can pass, over all admissible shapes.

    Parameters
    ----------
    team
        Team parameters (the result is cached per team, offset and method).
    offset
        The dog's distance from the gap's centre line, m, positive to the left of its heading;
        rounded to the millimetre.
    method
        Local solver that polishes the grid's best shapes: ``"ipopt"`` (CasADi) or
        ``"slsqp"`` (SciPy; the original method, kept as a cross-check).

    Returns
    -------
    PassableWidth
        Under the defaults and ``offset = 0``: about 1.458 m, agents 2 and 3 side by side at
        ``d_sep``.

    Raises
    ------
    InfeasibleError
        When no shape satisfies the constraints at all.
    ConfigError
        For a non-numeric offset, an unknown method or a team that is not a :class:`Team`.
    """
    return _narrowest(team, offset, False, method)


def fixed_theta_width(team: Team, offset: float = 0.0, *,
                      method: str = "ipopt") -> PassableWidth:
    """As :func:`narrowest_passable_width` with ``theta2, theta3`` held at their reference.

    Only ``l2, l3`` vary (the paper's schedule family); about 1.566 m under the defaults
    (``l2 = l3 = 0.5``, bound by the enclosure of the dog).
    """
    return _narrowest(team, offset, True, method)


def _fits(team: Team, design: np.ndarray, left_m: float, right_m: float) -> bool:
    """True when ``design`` is admissible and every drone clears both walls."""
    if not shape_is_admissible(team, design):
        return False
    m = team.min_obstacle_distance
    y_max, y_min = _lateral_extent(team, design)
    return y_max + m <= left_m + _CHECK_TOL and -y_min + m <= right_m + _CHECK_TOL


def _slsqp_fit_problem(team: Team, left_m: float, right_m: float, w_th: float) -> tuple:
    """Cost, its gradient and the constraints of the fitting search in SciPy's form."""
    m = team.min_obstacle_distance
    prog = _program(team)
    p = np.zeros(3)
    n_lat = team.n_agents
    ref = np.array([team.theta2_0, team.theta3_0])

    def fit(z: np.ndarray) -> np.ndarray:
        y = np.asarray(prog.lateral(z)).ravel()
        return np.r_[(left_m - m) - y, y + (right_m - m)]

    def fit_jac(z: np.ndarray) -> np.ndarray:
        # rows 0, 2, 4, ... of g are e - y_i: their z-gradient is (-dy_i/dz, 1)
        dy = -np.asarray(prog.g_jac(z, p))[: 2 * n_lat : 2]
        dy[:, 4] = 0.0
        return np.vstack([-dy, dy])

    # The shape-only constraints are g without the epigraph rows (e is unused here).
    cons = [{"type": "ineq", "fun": lambda z: np.asarray(prog.g(z, p)).ravel()[2 * n_lat:],
             "jac": lambda z: np.asarray(prog.g_jac(z, p))[2 * n_lat:]},
            {"type": "ineq", "fun": fit, "jac": fit_jac}]

    def cost(z: np.ndarray) -> float:
        return -(z[0] + z[1]) + w_th * float(np.sum((z[2:4] - ref) ** 2))

    def cost_jac(z: np.ndarray) -> np.ndarray:
        return np.r_[-1.0, -1.0, 2.0 * w_th * (z[2:4] - ref), 0.0]

    return cost, cost_jac, cons


@functools.lru_cache(maxsize=1024)
def _fit_cached(team: Team, left_m: float, right_m: float, fixed_theta: bool,
                method: str) -> np.ndarray | None:
    w_th = 0.0 if fixed_theta else 0.05
    lo, hi = _shape_bounds(team, fixed_theta, 0.0)
    cost, cost_jac, cons = _slsqp_fit_problem(team, left_m, right_m, w_th)
    if method == "ipopt":
        solver = _ipopt_solver(team, "fit")
        m = team.min_obstacle_distance
        walls = np.array([left_m - m, right_m - m, w_th])

        def polish(z0: np.ndarray) -> np.ndarray:
            return _polish_ipopt(solver, z0, walls, lo, hi)
    else:
        def polish(z0: np.ndarray) -> np.ndarray:
            return _polish_slsqp(cost, cost_jac, cons, z0, lo, hi)
    best, best_cost = None, math.inf
    for d0 in _starts(team, fixed_theta, 0.0, (left_m, right_m), n_best=_N_STARTS[method],
                      pad_only=_PAD_ONLY[method]):
        design = polish(np.r_[d0, 0.0])[:4]
        if fixed_theta:
            design[2:] = (team.theta2_0, team.theta3_0)
        if not _fits(team, design, left_m, right_m):
            continue
        c = cost(np.r_[design, 0.0])
        if c < best_cost - 1e-12:
            best, best_cost = design, c
    if best is not None:
        best.setflags(write=False)
    return best


def widest_fitting_design(team: Team, left_m: float, right_m: float, *,
                          fixed_theta: bool = True, method: str = "ipopt") -> np.ndarray | None:
    """The admissible shape closest to the reference that fits between two walls.

    The walls are ``left_m`` and ``right_m`` from the dog's line (each drone's centre must stay
    ``r_drone + clearance`` inside). "Closest" maximises ``l2 + l3`` (and, with free thetas,
    penalises their departure from the reference), which is the paper's method tuned at its
    best: deform no more than the gap needs. Cached per team, walls and method; ``method`` as
    in :func:`narrowest_passable_width`.

    Returns
    -------
    ``(l2, l3, theta2, theta3)``, shape ``(4,)``, or ``None`` when no admissible shape fits.
    """
    left = number("left_m", left_m)
    right = number("right_m", right_m)
    best = _fit_cached(team, left, right, bool(fixed_theta), _method(method))
    return None if best is None else best.copy()


# ----------------------------------------------------------------------------------------------
# passages along a route
# ----------------------------------------------------------------------------------------------
def _route_samples(route: Any, spacing: float) -> tuple[np.ndarray, Any, np.ndarray]:
    """Times, states and arc lengths of the route resampled every ``spacing`` metres walked."""
    duration = float(route.duration)
    n = max(400, int(math.ceil(duration / 0.01)) + 1)
    t = np.linspace(0.0, duration, n)
    st = route.sample(t)
    step = np.linalg.norm(np.diff(st.position, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(step)]
    if s[-1] <= 0.0:
        return t[:1], route.sample(t[:1]), s[:1]
    marks = np.arange(0.0, s[-1] + 1e-9, spacing)
    # Invert s(t) where the dog moves (s is flat while it stands) to sample at exact marks.
    moving = np.r_[True, np.diff(s) > 0.0]
    ts = np.interp(marks, s[moving], t[moving])
    return ts, route.sample(ts), marks


def _side_distances(footprint: Any, points: np.ndarray, normals: np.ndarray,
                    reach: float, *, slants: bool = False) -> Any:
    """Distance along each ray ``point + r normal`` (``0 <= r <= reach``) to the footprint.

    Exact: 0 where the point is in (or on) the footprint, else the nearest crossing of the
    ray with a segment of the footprint's boundary, found among the segments an STRtree
    gives for the ray and solved in NumPy; ``reach`` where the ray meets none. (GEOS's
    intersection of each ray with the whole footprint, the first way this was written, took
    80 ms for the 800 rays of one side of the depot's route.)

    With ``slants``, also the sine of the angle between the heading (normal to the ray) and
    the boundary segment each ray meets first, ``|cos|`` of the segment against the ray: 0
    for a face that runs along the heading, 1 for one across it; NaN where the ray meets
    none, 0 where the point is inside. Returns ``(distances, slants)`` then.
    """
    import shapely

    from environments.distance_field import boundary_segments

    if footprint is None or footprint.is_empty:
        far = np.full(len(points), reach)
        return (far, np.full(len(points), np.nan)) if slants else far
    points = np.asarray(points, float)
    normals = np.asarray(normals, float)
    seg = boundary_segments(footprint)
    rays = shapely.linestrings(np.stack([points, points + reach * normals], axis=1))
    ray, k = shapely.STRtree(shapely.linestrings(seg)).query(rays, predicate="intersects")
    p, n = points[ray], normals[ray]
    a, d = seg[k, 0], seg[k, 1] - seg[k, 0]
    ap = a - p
    denom = n[:, 0] * d[:, 1] - n[:, 1] * d[:, 0]
    crossing = np.abs(denom) > 1e-12 * np.hypot(d[:, 0], d[:, 1])
    safe = np.where(crossing, denom, 1.0)
    r = (ap[:, 0] * d[:, 1] - ap[:, 1] * d[:, 0]) / safe
    # a segment along the ray (GEOS says they meet): its nearer end, or the point itself
    along = np.minimum(np.einsum("ij,ij->i", ap, n), np.einsum("ij,ij->i", ap + d, n))
    r = np.clip(np.where(crossing, r, np.maximum(along, 0.0)), 0.0, reach)
    dist = np.full(len(points), float(reach))
    np.minimum.at(dist, ray, r)
    shapely.prepare(footprint)
    inside = shapely.intersects_xy(footprint, points[:, 0], points[:, 1])
    dist = np.where(inside, 0.0, dist)
    if not slants:
        return dist
    slant = np.full(len(points), np.nan)
    # each ray's nearest crossing: pairs sorted by ray, then distance, the first of each ray
    order = np.lexsort((r, ray))
    first = order[np.r_[True, np.diff(ray[order]) != 0]] if order.size else order
    d_len = np.maximum(np.hypot(d[first, 0], d[first, 1]), 1e-300)
    slant[ray[first]] = np.abs(np.einsum("ij,ij->i", d[first], n[first])) / d_len
    return dist, np.where(inside, 0.0, slant)


def _bounds_polygon(scene: Any) -> Any:
    """The flight volume's outline as a shapely polygon, or ``None`` when the scene has none."""
    from shapely.geometry import box

    b = getattr(scene, "bounds", None)
    if b is None:
        return None
    lo = getattr(b, "lower", None)
    hi = getattr(b, "upper", None)
    if lo is None or hi is None:
        return None
    return box(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


@dataclass(frozen=True)
class WidthProfile:
    """Free distances across a route, sampled every ``spacing`` metres walked.

    Attributes
    ----------
    t
        Times the dog is at each sample, s, shape ``(K,)``.
    s
        Distance walked, m, shape ``(K,)``.
    position
        The dog's position in G, m, shape ``(K, 2)``.
    heading
        The dog's heading, rad, shape ``(K,)``.
    left, right
        Free distance from the dog's position to the nearest obstacle (or the flight volume's
        outline) perpendicular to its heading on the left and right, m, shape ``(K,)``; capped
        at ``reach_m``.
    reach_m
        How far the rays looked, m.
    left_slant, right_slant
        Sine of the angle between the dog's heading and the face each side's ray meets, shape
        ``(K,)``: 0 for a wall along the heading; NaN where the ray meets nothing.
    """

    t: np.ndarray
    s: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    left: np.ndarray
    right: np.ndarray
    reach_m: float
    left_slant: np.ndarray
    right_slant: np.ndarray

    def section_is_the_teams(self, k: int) -> bool:
        """Whether sample ``k``'s cross section is the team's: walls on both sides within
        ``reach_m`` whose faces there run within :data:`_SLANT_MAX` of the dog's heading.
        Only there is the free width across the route the room the drones have beside the
        dog; a dog crossing a gap on a diagonal meets a face of it obliquely near the wall's
        end, with open space on the other side (the campaign's weave-011: a "gap 3.09 m
        wide" just past a 1.86 m gap, where the oracle fits a shape with 0.08 m to spare)."""
        sides = np.array([self.left[k], self.right[k]])
        slant = np.array([self.left_slant[k], self.right_slant[k]])
        return bool(np.all(sides < self.reach_m - 1e-9) and np.all(slant <= _SLANT_MAX))

    @property
    def width(self) -> np.ndarray:
        """``left + right``, m, shape ``(K,)``."""
        return self.left + self.right

    def time_at(self, s: np.ndarray | float) -> np.ndarray:
        """Time the dog has walked ``s`` metres (clipped to the route), s."""
        return np.interp(s, self.s, self.t)


def route_width_profile(scene: Any, route: Any, team: Team, *, z: float | None = None,
                        spacing: float = 0.05, reach_m: float | None = None) -> WidthProfile:
    """Free distances on both sides of the dog's line along a route.

    Parameters
    ----------
    scene
        Anything with ``footprint(z)`` returning a shapely geometry of the obstacles' cross
        section at altitude ``z`` (an :class:`environments.scene.Scene`); its ``bounds`` (flight
        volume), when present, count as walls ``team.min_obstacle_distance - FENCE_INSET_M``
        beyond its sides (where a drone's centre may come as near them as it may come to an
        obstacle's surface less the obstacle's requirement). ``None``: free space.
    route
        A :class:`environments.routes.DogTrajectory`.
    team
        Team parameters.
    z
        Altitude of the cross section, m; default ``team.z_d``.
    spacing
        Distance walked between samples, m, > 0.
    reach_m
        How far the rays look, m; default the reference shape's half width plus one metre.
    """
    number("spacing", spacing, positive=True, unit="m")
    ref = np.array([team.l0, team.l0, team.theta2_0, team.theta3_0])
    y_max_ref, y_min_ref = _lateral_extent(team, ref)
    m = team.min_obstacle_distance
    reach = (max(y_max_ref, -y_min_ref) + m + 1.0) if reach_m is None else float(reach_m)
    ts, st, s = _route_samples(route, spacing)
    if scene is None:
        full = np.full(len(ts), reach)
        none = np.full(len(ts), np.nan)
        return WidthProfile(t=ts, s=s, position=st.position, heading=st.heading, left=full,
                            right=full.copy(), reach_m=reach, left_slant=none,
                            right_slant=none.copy())
    zz = team.z_d if z is None else float(z)
    footprint = scene.footprint(zz)
    outline = _bounds_polygon(scene)
    if outline is not None:
        # The volume's sides hold drone centres (FENCE_INSET_M inside), not their spheres: as
        # a wall it stands as far beyond them as an obstacle's requirement exceeds that, so
        # one required width serves passages between obstacles and the volume alike.
        grow = max(0.0, m - FENCE_INSET_M)
        walls = outline.buffer(grow, join_style="mitre").exterior.buffer(1e-6)
        footprint = walls if footprint is None or footprint.is_empty else footprint.union(walls)
    th = st.heading
    left_n = np.stack([-np.sin(th), np.cos(th)], axis=1)
    # both sides' rays in one call: one segment tree and one inside test serve them
    dist, slant = _side_distances(footprint, np.vstack([st.position, st.position]),
                                  np.vstack([left_n, -left_n]), reach, slants=True)
    left, right = np.split(dist, 2)
    left_slant, right_slant = np.split(slant, 2)
    return WidthProfile(t=ts, s=s, position=st.position, heading=th, left=left, right=right,
                        reach_m=reach, left_slant=left_slant, right_slant=right_slant)


def route_passages(scene: Any, route: Any, team: Team, *, z: float | None = None,
                   spacing: float = 0.05, window_m: float = 0.5,
                   reach_m: float | None = None) -> list[Passage]:
    """The narrow places along a route and what this team needs there.

    At every ``spacing`` metres the dog walks, rays perpendicular to its heading measure the
    free distance to the scene's footprint at altitude ``z`` on each side (and to the flight
    volume's outline when the scene has one). A place is reported when its free width is the
    smallest within ``window_m`` along the route and the reference shape does not fit there.

    Parameters
    ----------
    scene
        Anything with ``footprint(z)`` returning a shapely geometry of the obstacles' cross
        section at altitude ``z`` (an :class:`environments.scene.Scene`), or ``None`` (free
        space: no passages).
    route
        A :class:`environments.routes.DogTrajectory`.
    team
        Team parameters.
    z
        Altitude of the cross section, m; default ``team.z_d``.
    spacing
        Distance walked between samples, m.
    window_m
        Two minima closer than this along the route are one passage, m.
    reach_m
        How far the rays look, m; default the reference shape's half width plus one metre.

    Returns
    -------
    list of Passage
        In route order. A passage with ``passable = False`` means no admissible shape fits
        (the planner can refuse with :attr:`Passage.reason`); ``passable = True`` is only a
        necessary condition, and so is every place whose cross section is not the team's
        (see :attr:`Passage.passable`).
    """
    number("window_m", window_m, positive=True, unit="m")
    prof = route_width_profile(scene, route, team, z=z, spacing=spacing, reach_m=reach_m)
    if scene is None:
        return []
    ref = np.array([team.l0, team.l0, team.theta2_0, team.theta3_0])
    y_max_ref, y_min_ref = _lateral_extent(team, ref)
    m = team.min_obstacle_distance
    ts, s, pos = prof.t, prof.s, prof.position
    left, right = prof.left, prof.right
    width = prof.width
    blocked = (y_max_ref + m > left + 1e-9) | (-y_min_ref + m > right + 1e-9)
    if not np.any(blocked):
        return []
    size = max(3, int(round(window_m / spacing)) | 1)
    # running minimum over a centred window, edges repeated (SciPy's minimum_filter1d with
    # mode "nearest"; NumPy's windows spare a plain run the 0.5 s import of scipy.ndimage)
    padded = np.pad(width, size // 2, mode="edge")
    local_min = width <= np.lib.stride_tricks.sliding_window_view(padded, size).min(axis=1) \
        + 1e-9
    cand = local_min & blocked

    out: list[Passage] = []
    n = len(width)
    for k, j in true_runs(cand):
        c = (k + j) // 2  # middle of a plateau of equal minima
        a, b = c, c
        while a > 0 and blocked[a - 1]:
            a -= 1
        while b + 1 < n and blocked[b + 1]:
            b += 1
        if out and out[-1].s_enter_m == float(s[a]):
            # one blocked stretch is one passage: keep its narrowest place
            if out[-1].width_m <= width[c] + 1e-9:
                continue
            out.pop()
        offset = 0.5 * (right[c] - left[c])
        try:
            need = narrowest_passable_width(team, offset)
            required = need.width_m
            y_max, y_min = _lateral_extent(team, need.design)
            passable = bool(y_max + m <= left[c] + _CHECK_TOL
                            and -y_min + m <= right[c] + _CHECK_TOL)
        except InfeasibleError:
            required, passable = math.inf, False
        # a refusal only where the cross section is the team's (walls along the heading)
        passable = passable or not prof.section_is_the_teams(c)
        out.append(Passage(t=float(ts[c]), x=float(pos[c, 0]),
                           y=float(pos[c, 1]), s_m=float(s[c]), width_m=float(width[c]),
                           left_m=float(left[c]), right_m=float(right[c]),
                           required_m=float(required), passable=passable,
                           s_enter_m=float(s[a]), s_exit_m=float(s[b]),
                           t_enter=float(ts[a]), t_exit=float(ts[b])))
    return out


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of ``True`` in a 1-D boolean array, as inclusive index pairs ``(first,
    last)`` in order (the blocked stretches of a route's samples)."""
    m = np.asarray(mask, dtype=bool).ravel()
    edges = np.diff(np.concatenate([[False], m, [False]]).astype(np.int8))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


def check_route_passable(scene: Any, route: Any, team: Team, **kwargs: Any) -> list[Passage]:
    """:func:`route_passages`, raising at the first place no admissible shape fits.

    Raises
    ------
    InfeasibleError
        With :attr:`Passage.reason` and the place as ``location``.
    """
    passages = route_passages(scene, route, team, **kwargs)
    for p in passages:
        if not p.passable:
            raise InfeasibleError(p.reason, location=(p.x, p.y))
    return passages


def leader_reason(scene: Any, route: Any, team: Team, t0: float, tf: float,
                  spacing: float = 0.05) -> str:
    """Why agent 1 alone makes the route impassable, or ``""``.

    Agent 1 sits at ``(l1_0, 0)`` in the dog's frame at the team's altitude, so the route alone
    places it: where its sphere comes closer to an obstacle than ``team.clearance`` (exact
    FCL distances, sampled every ``spacing`` s over ``[t0, tf]``, queried only where the
    obstacles' planar outlines bound the distance below ``team.clearance``), no team shape
    passes, and the dense verification would refuse every plan. The reason names the place,
    the obstacle clearance it gets and the one it needs.
    """
    if scene is None or scene.world.is_empty:
        return ""
    t = np.linspace(t0, tf, max(2, int(math.ceil((tf - t0) / spacing)) + 1))
    st = route.sample(t)
    c, s = np.cos(st.heading), np.sin(st.heading)
    xyz = np.column_stack([st.position[:, 0] + team.l1_0 * c,
                           st.position[:, 1] + team.l1_0 * s, np.full(t.size, team.z_d)])
    # FCL only where the obstacles' planar outlines do not already keep the leader clear:
    # along a map's route almost nowhere (0.15 s of FCL queries on the depot's). As in the
    # verification's own use of them (planner.verification.checks._outline_bounds), the
    # bounds lose a millimetre against FCL's tolerance, so a leader at the limit is always
    # measured by FCL, and are searched a little past the limit (beyond ``within`` a bound is
    # ``within`` to round-off).
    planar = getattr(scene.world, "planar_lower_bounds", None)
    lower = None if planar is None else planar(xyz, radius=team.r_drone,
                                               within=team.clearance + 0.05)
    near = np.ones(t.size, bool) if lower is None else lower - 1e-3 < team.clearance
    if not near.any():
        return ""
    clear = np.full(t.size, np.inf)
    clear[near] = scene.clearance(xyz[near], team.r_drone)
    k = int(np.argmin(clear))
    if clear[k] >= team.clearance:
        return ""
    x, y = st.position[k]
    return (f"at x = {x:.2f}, y = {y:.2f} m (t = {t[k]:.1f} s) agent 1 (the leader, "
            f"{team.l1_0:.2f} m ahead of the dog along its heading, where no team shape moves it) "
            f"passes {clear[k]:.3f} m from the obstacles at ({xyz[k, 0]:.2f}, {xyz[k, 1]:.2f}); "
            f"needs {team.clearance:.2f} m: the route turns too tightly here for the leader")


def mission_passages(problem: Any, passages: list[Passage] | None = None) -> list[Passage]:
    """The passages of ``problem``'s route (:func:`route_passages`, or ``passages`` when already
    found for it) within 5 s of its planned interval; none in free space."""
    if problem.scene is None:
        return []
    if passages is None:
        passages = route_passages(problem.scene, problem.route, problem.team)
    return [p for p in passages if problem.t0 - 5.0 <= p.t <= problem.tf + 5.0]


def mission_refusal(problem: Any, passages: list[Passage] | None = None) -> str:
    """Why no plan of ``problem`` (a :class:`planner.optimise.problem.PlanningProblem`) can
    exist, or ``""``: its narrowest impassable passage (:func:`mission_passages` of
    ``passages``), else the leader's route (:func:`leader_reason`, where the altitude is not
    free). The NLP and the MPC refuse with it before any solve, so both name the same place
    and cause."""
    if problem.scene is None:
        return ""
    blocked = [p for p in mission_passages(problem, passages) if not p.passable]
    if blocked:
        return min(blocked, key=lambda p: p.width_m - p.required_m).reason
    if problem.free_altitude:
        return ""
    return leader_reason(problem.scene, problem.route, problem.team, problem.t0, problem.tf)
