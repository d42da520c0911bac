"""The deformable-body model of the quadcopter team (DESIGN.md section 2, the paper's APPROACH).

The formulas here are written once and work on NumPy arrays (vectorised over time: inputs of
shape ``(T,)``) and on CasADi symbols (``SX``/``MX`` scalars), so the NLP and the verification
share one source. Element-level functions (``*_elements``) return tuples of scalar expressions
that are valid for both; the array wrappers stack them into the documented NumPy shapes.

Frames: G is the global ENU frame; L is fixed to the dog (origin at the dog, ``c1`` along its
heading ``theta0``). Agent numbering follows the paper: agent 1 is the primary leader at the fixed
local position ``(l1_0, 0)``; agents 2 and 3 are the other boundary agents; agents 4..N are
interior agents, placed by their barycentric weights in the boundary triangle.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from planner.errors import ConfigError
from planner.validation import number

__all__ = [
    "Team",
    "DESIGN_VARIABLES",
    "FormationSample",
    "PolarDecomposition",
    "AgentMotion",
    "matrix_H",
    "jacobian_J",
    "jacobian_elements",
    "jacobian",
    "affine_jacobian",
    "polar_decomposition",
    "strain_eigenvalues",
    "lambda_test_direct",
    "lambda_polynomials",
    "lambda_test_polynomial",
    "barycentric_weights",
    "local_kinematics_elements",
    "local_positions",
    "global_positions",
    "team_motion",
    "edge_margins",
    "enclosure_margin",
    "pairwise_separations",
    "jacobian_from_positions",
    "reference_shape_width",
]

#: Order of the design variables wherever they are stacked in arrays (columns).
DESIGN_VARIABLES: tuple[str, ...] = ("l2", "l3", "theta2", "theta3", "z_d")


# ----------------------------------------------------------------------------------------------
# backend adapter: the one place that knows NumPy from CasADi
# ----------------------------------------------------------------------------------------------
class _NumpyOps:
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    sqrt = staticmethod(np.sqrt)
    atan2 = staticmethod(np.arctan2)


class _CasadiOps:
    cos = staticmethod(ca.cos)
    sin = staticmethod(ca.sin)
    sqrt = staticmethod(ca.sqrt)
    atan2 = staticmethod(ca.atan2)


def _ops(*values: Any) -> type[_NumpyOps] | type[_CasadiOps]:
    for v in values:
        if isinstance(v, (ca.SX, ca.MX, ca.DM)):
            return _CasadiOps
    return _NumpyOps


def _is_symbolic(*values: Any) -> bool:
    return _ops(*values) is _CasadiOps


# ----------------------------------------------------------------------------------------------
# the team
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Team:
    """Geometry and limits of the quadcopter team (DESIGN.md section 2 defaults).

    All lengths in metres, angles in radians, in the dog's local frame L unless stated.
    """

    l0: float = 1.25
    """Reference distance of agents 2 and 3 from the dog, m."""
    l1_0: float = 1.25
    """Constant local position of the primary leader along the heading, m (``l1_0 >= l0``)."""
    theta2_0: float = 2.0 * math.pi / 3.0
    """Reference angle of agent 2 in L, rad, in (0, 2 pi)."""
    theta3_0: float = 4.0 * math.pi / 3.0
    """Reference angle of agent 3 in L, rad, in (theta2_0, 2 pi)."""
    z_d: float = 1.5
    """Flight altitude of the formation plane above the ground, m."""
    lambda_min: float = 0.35
    """Lower bound on both eigenvalues of the strain matrix U (dimensionless)."""
    l_min: float = 0.3
    """Lower bound on l2 and l3, m."""
    d_sep: float | None = None
    """Minimum distance between drone centres, m. ``None``: ``lambda_min * sqrt(3) * l0``."""
    r_drone: float = 0.25
    """Collision radius of one drone (F330 with 7-inch props), m."""
    clearance: float = 0.10
    """Required gap between a drone's sphere and any obstacle, m."""
    r_dog: float = 0.25
    """Enclosure radius of the dog: minimum distance from the dog to each hull edge, m."""
    v_max: float = 1.0
    """Horizontal speed limit of each drone in G (PX4 ``MPC_XY_VEL_MAX``), m/s."""
    a_max: float = 2.0
    """Horizontal acceleration limit of each drone in G (PX4 ``MPC_ACC_HOR``), m/s^2."""
    interior: tuple[tuple[float, float], ...] = ()
    """Reference local positions of interior agents 4..N, m, each strictly inside the
    reference triangle."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name in ("interior", "d_sep"):
                continue
            object.__setattr__(self, f.name, number(f"team.{f.name}", getattr(self, f.name)))
        if self.d_sep is None:
            object.__setattr__(self, "d_sep", self.lambda_min * math.sqrt(3.0) * self.l0)
        else:
            object.__setattr__(self, "d_sep", number("team.d_sep", self.d_sep))
        positive = ("l0", "l1_0", "z_d", "lambda_min", "l_min", "d_sep", "r_drone", "v_max",
                    "a_max")
        for name in positive:
            number(f"team.{name}", getattr(self, name), positive=True)
        for name in ("clearance", "r_dog"):
            number(f"team.{name}", getattr(self, name), nonnegative=True)
        if not 0.0 < self.theta2_0 < self.theta3_0 < 2.0 * math.pi:
            raise ConfigError(
                f"need 0 < theta2_0 < theta3_0 < 2 pi (paper, Assumption 1), got "
                f"theta2_0={self.theta2_0!r}, theta3_0={self.theta3_0!r}", field="team.theta3_0")
        if abs(math.sin(self.theta3_0 - self.theta2_0)) < 1e-6:
            raise ConfigError("agents 2 and 3 are collinear with the dog in the reference "
                              "(sin(theta3_0 - theta2_0) = 0)", field="team.theta3_0")
        if self.l1_0 < self.l0:
            raise ConfigError(f"need l1_0 >= l0 (paper, Assumption 2), got l1_0={self.l1_0!r} "
                              f"< l0={self.l0!r}", field="team.l1_0")
        if self.l_min >= self.l0:
            raise ConfigError(f"need l_min < l0, got l_min={self.l_min!r}", field="team.l_min")
        interior = []
        for k, p in enumerate(self.interior):
            fld = f"team.interior[{k}]"
            if not isinstance(p, Sequence) or isinstance(p, str) or len(p) != 2:
                raise ConfigError(f"expected [x, y], got {p!r}", field=fld)
            interior.append((number(fld, p[0]), number(fld, p[1])))
        object.__setattr__(self, "interior", tuple(interior))
        if interior:
            w = barycentric_weights(self, np.asarray(interior))
            bad = np.nonzero(np.any(w <= 1e-9, axis=1))[0]
            if bad.size:
                raise ConfigError(f"interior agent at {interior[bad[0]]} is not strictly inside "
                                  "the reference triangle", field=f"team.interior[{bad[0]}]")

    # -- derived geometry ----------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        """Number of drones N (3 boundary agents plus interior agents)."""
        return 3 + len(self.interior)

    @property
    def agent_names(self) -> tuple[str, ...]:
        """Names used in output files: ``q1``, ``q2``, ..."""
        return tuple(f"q{i + 1}" for i in range(self.n_agents))

    @property
    def min_obstacle_distance(self) -> float:
        """Smallest allowed distance from a drone centre to an obstacle, m."""
        return self.r_drone + self.clearance

    def reference_positions(self) -> np.ndarray:
        """Reference local positions ``s_i0`` of all agents, shape ``(N, 2)``, m."""
        s = [
            (self.l1_0, 0.0),
            (self.l0 * math.cos(self.theta2_0), self.l0 * math.sin(self.theta2_0)),
            (self.l0 * math.cos(self.theta3_0), self.l0 * math.sin(self.theta3_0)),
        ]
        return np.array(s + list(self.interior), dtype=float).reshape(-1, 2)

    def reference_design(self) -> np.ndarray:
        """The undeformed design variables ``(l2, l3, theta2, theta3, z_d)``, shape ``(5,)``."""
        return np.array([self.l0, self.l0, self.theta2_0, self.theta3_0, self.z_d])

    def to_dict(self) -> dict[str, Any]:
        """Parameters under DESIGN.md's names (as written to ``report.json``'s ``team``)."""
        d = dataclasses.asdict(self)
        d["interior"] = [list(p) for p in self.interior]
        return d

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None, *, file: str | None = None,
                     field: str = "team", base: Team | None = None) -> Team:
        """Build a team from a mapping of overrides (scene ``team:`` or a ``--team`` file).

        Unknown keys are rejected with a did-you-mean; values are validated.

        Raises
        ------
        ConfigError
            Naming ``file`` and the offending ``field``.
        """
        base = base or cls()
        if data is None:
            return base
        if not isinstance(data, Mapping):
            raise ConfigError(f"expected a mapping of team parameters, got {type(data).__name__}",
                              file=file, field=field)
        names = [f.name for f in dataclasses.fields(cls)]
        for key in data:
            if key not in names:
                close = difflib.get_close_matches(str(key), names, n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ConfigError(f"unknown team parameter '{key}'{hint}", file=file,
                                  field=f"{field}.{key}")
        values = {f.name: getattr(base, f.name) for f in dataclasses.fields(cls)}
        if "d_sep" not in data and base.d_sep == cls(l0=base.l0,
                                                     lambda_min=base.lambda_min).d_sep:
            values["d_sep"] = None  # keep it derived from lambda_min and l0
        values.update(dict(data))
        if "interior" in data:
            raw = data["interior"]
            if not isinstance(raw, Sequence) or isinstance(raw, str):
                raise ConfigError(f"expected a list of [x, y], got {raw!r}", file=file,
                                  field=f"{field}.interior")
            values["interior"] = tuple(tuple(p) if isinstance(p, Sequence) else p for p in raw)
        try:
            return cls(**values)
        except ConfigError as exc:
            fld = exc.field.replace("team", field, 1) if exc.field else field
            raise ConfigError(exc.problem, file=file, field=fld) from None


# ----------------------------------------------------------------------------------------------
# sampled design variables
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FormationSample:
    """Design variables sampled at times ``t``.

    Attributes
    ----------
    t
        Times, s, shape ``(T,)``.
    values
        ``(l2, l3, theta2, theta3, z_d)`` in columns (see :data:`DESIGN_VARIABLES`), shape
        ``(T, 5)``; metres and radians.
    rates
        First time derivatives, shape ``(T, 5)``; m/s and rad/s.
    accels
        Second time derivatives, shape ``(T, 5)``; m/s^2 and rad/s^2.
    """

    t: np.ndarray
    values: np.ndarray
    rates: np.ndarray
    accels: np.ndarray

    def column(self, name: str) -> np.ndarray:
        """One design variable's values, shape ``(T,)``."""
        return self.values[:, DESIGN_VARIABLES.index(name)]


@dataclass(frozen=True)
class PolarDecomposition:
    """``Q = R(psi_r) U`` for a stack of Jacobians.

    Attributes
    ----------
    R, U
        Rotation and symmetric strain matrices, shape ``(T, 2, 2)``.
    psi_r
        Rotation angle, rad, shape ``(T,)``.
    lambda1, lambda2
        Eigenvalues of U, ``lambda1 >= lambda2``, shape ``(T,)``; ``lambda2 < 0`` when
        ``det Q < 0`` (a reflection).
    psi_d
        Shear angle (direction of the first principal axis), rad, shape ``(T,)``.
    """

    R: np.ndarray
    U: np.ndarray
    psi_r: np.ndarray
    lambda1: np.ndarray
    lambda2: np.ndarray
    psi_d: np.ndarray


@dataclass(frozen=True)
class AgentMotion:
    """Positions, velocities and accelerations of the drones in G.

    Attributes
    ----------
    t
        Times, s, shape ``(T,)``.
    positions, velocities, accelerations
        Shape ``(T, N, 3)``; m, m/s, m/s^2, agent order ``q1..qN``.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray


# ----------------------------------------------------------------------------------------------
# Theorem 1: J and Q
# ----------------------------------------------------------------------------------------------
def matrix_H(team: Team) -> np.ndarray:
    """The paper's ``H`` (proof of Theorem 1), shape ``(4, 4)``: ``[l cos; l sin] = H vec(Q)``."""
    c2, s2 = math.cos(team.theta2_0), math.sin(team.theta2_0)
    c3, s3 = math.cos(team.theta3_0), math.sin(team.theta3_0)
    return team.l0 * np.kron(np.eye(2), np.array([[c2, s2], [c3, s3]]))


def jacobian_J(team: Team) -> np.ndarray:
    """The constant matrix ``J`` of Theorem 1, shape ``(4, 4)``; ``J = H^{-1}``."""
    th2, th3 = team.theta2_0, team.theta3_0
    block = np.array([[math.sin(th3), -math.sin(th2)], [-math.cos(th3), math.cos(th2)]])
    return np.kron(np.eye(2), block) / (team.l0 * math.sin(th3 - th2))


def jacobian_elements(team: Team, l2: Any, l3: Any, theta2: Any, theta3: Any) -> tuple:
    """``(Q11, Q12, Q21, Q22)`` by Theorem 1; NumPy arrays of any shape or CasADi scalars."""
    op = _ops(l2, l3, theta2, theta3)
    J = jacobian_J(team)
    v = (l2 * op.cos(theta2), l3 * op.cos(theta3), l2 * op.sin(theta2), l3 * op.sin(theta3))
    # J is block diagonal: rows 0,1 use v0,v1 and rows 2,3 use v2,v3.
    q11 = J[0, 0] * v[0] + J[0, 1] * v[1]
    q12 = J[1, 0] * v[0] + J[1, 1] * v[1]
    q21 = J[2, 2] * v[2] + J[2, 3] * v[3]
    q22 = J[3, 2] * v[2] + J[3, 3] * v[3]
    return q11, q12, q21, q22


def _stack22(q11: Any, q12: Any, q21: Any, q22: Any) -> Any:
    if _is_symbolic(q11, q12, q21, q22):
        return ca.vertcat(ca.horzcat(q11, q12), ca.horzcat(q21, q22))
    q11, q12, q21, q22 = np.broadcast_arrays(*(np.asarray(q, float) for q in (q11, q12, q21, q22)))
    return np.stack([np.stack([q11, q12], -1), np.stack([q21, q22], -1)], -2)


def jacobian(team: Team, l2: Any, l3: Any, theta2: Any, theta3: Any) -> Any:
    """The Jacobian ``Q`` mapping ``s_i0`` to ``s_i`` for agents 2 and 3.

    Returns shape ``(T, 2, 2)`` for inputs of shape ``(T,)`` (``(2, 2)`` for scalars), or a
    2x2 CasADi matrix for symbolic inputs.
    """
    return _stack22(*jacobian_elements(team, l2, l3, theta2, theta3))


def affine_jacobian(team: Team, l2: Any, l3: Any, theta2: Any, theta3: Any) -> Any:
    """Jacobian ``Q_A`` of the affine map sending the reference triangle onto the current one.

    This is the map that places interior agents (it moves agent 1 correctly, unlike ``Q``).
    Shapes as :func:`jacobian`.
    """
    s0 = team.reference_positions()
    E0 = np.column_stack([s0[1] - s0[0], s0[2] - s0[0]])
    E0inv = np.linalg.inv(E0)
    op = _ops(l2, l3, theta2, theta3)
    x1, y1 = team.l1_0, 0.0
    e = ((l2 * op.cos(theta2) - x1, l3 * op.cos(theta3) - x1),
         (l2 * op.sin(theta2) - y1, l3 * op.sin(theta3) - y1))
    q = [[e[r][0] * E0inv[0, c] + e[r][1] * E0inv[1, c] for c in range(2)] for r in range(2)]
    return _stack22(q[0][0], q[0][1], q[1][0], q[1][1])


# ----------------------------------------------------------------------------------------------
# polar decomposition and the lambda_min test
# ----------------------------------------------------------------------------------------------
def polar_decomposition(Q: np.ndarray) -> PolarDecomposition:
    """Polar decomposition ``Q = R(psi_r) U`` of a stack of 2x2 matrices.

    Parameters
    ----------
    Q
        Shape ``(T, 2, 2)`` or ``(2, 2)``.
    """
    Q = np.asarray(Q, dtype=float)
    a, b, c, d = Q[..., 0, 0], Q[..., 0, 1], Q[..., 1, 0], Q[..., 1, 1]
    # The rotation that makes R^T Q symmetric with positive trace.
    psi_r = np.arctan2(c - b, a + d)
    cr, sr = np.cos(psi_r), np.sin(psi_r)
    R = _stack22(cr, -sr, sr, cr)
    u11 = cr * a + sr * c
    u12 = cr * b + sr * d
    u22 = -sr * b + cr * d
    U = _stack22(u11, u12, u12, u22)
    mean = 0.5 * (u11 + u22)
    rad = np.hypot(0.5 * (u11 - u22), u12)
    psi_d = 0.5 * np.arctan2(2.0 * u12, u11 - u22)
    return PolarDecomposition(R=R, U=U, psi_r=psi_r, lambda1=mean + rad, lambda2=mean - rad,
                              psi_d=psi_d)


def strain_eigenvalues(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lambda1, lambda2)`` of the strain matrix U of ``Q``, each shape ``(T,)``."""
    pd = polar_decomposition(Q)
    return pd.lambda1, pd.lambda2


def lambda_test_direct(Q: np.ndarray, lambda_min: float) -> np.ndarray:
    """``lambda2(U) >= lambda_min`` and ``det Q > 0``, by the eigenvalues; bool ``(T,)``."""
    Q = np.asarray(Q, dtype=float)
    return (strain_eigenvalues(Q)[1] >= lambda_min) & (np.linalg.det(Q) > 0.0)


def lambda_polynomials(Q11: Any, Q12: Any, Q21: Any, Q22: Any, lambda_min: float) -> tuple:
    """The smooth form of the lambda_min test: every returned value must be ``>= 0``.

    With ``M = Q^T Q``: ``g1 = trace(M) - 2 lam^2``, ``g2 = det(Q)^2 - lam^2 trace(M) + lam^4``
    and ``g3 = det(Q)`` (strictly positive: no reflection). ``g1, g2 >= 0`` is equivalent to
    both singular values of Q being at least ``lam``; no square root, no eigen-solver.
    Works elementwise on NumPy arrays and on CasADi scalars.
    """
    lam2 = lambda_min * lambda_min
    tr = Q11 * Q11 + Q12 * Q12 + Q21 * Q21 + Q22 * Q22
    det = Q11 * Q22 - Q12 * Q21
    return tr - 2.0 * lam2, det * det - lam2 * tr + lam2 * lam2, det


def lambda_test_polynomial(Q: np.ndarray, lambda_min: float, tol: float = 0.0) -> np.ndarray:
    """The polynomial form of :func:`lambda_test_direct`; bool ``(T,)``.

    ``tol`` (in the units of the polynomials) absorbs round-off at the boundary.
    """
    Q = np.asarray(Q, dtype=float)
    g1, g2, g3 = lambda_polynomials(Q[..., 0, 0], Q[..., 0, 1], Q[..., 1, 0], Q[..., 1, 1],
                                    lambda_min)
    return (g1 >= -tol) & (g2 >= -tol) & (g3 > 0.0)


# ----------------------------------------------------------------------------------------------
# positions of the agents
# ----------------------------------------------------------------------------------------------
def barycentric_weights(team: Team, points: np.ndarray) -> np.ndarray:
    """Barycentric weights of local reference points in the reference triangle (agents 1, 2, 3).

    Parameters
    ----------
    points
        Shape ``(K, 2)``, m, in L.

    Returns
    -------
    Shape ``(K, 3)``; rows sum to 1, all positive strictly inside.
    """
    s0 = team.reference_positions()[:3]
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    A = np.vstack([s0.T, np.ones(3)])
    rhs = np.vstack([pts.T, np.ones(len(pts))])
    return np.linalg.solve(A, rhs).T


def local_kinematics_elements(team: Team, design: Sequence[Any], rates: Sequence[Any] | None = None,
                              accels: Sequence[Any] | None = None) -> list[tuple]:
    """Local position, velocity and acceleration of each agent in L, element by element.

    Parameters
    ----------
    design
        ``(l2, l3, theta2, theta3)``: NumPy arrays of equal shape or CasADi scalars.
    rates, accels
        Their first and second time derivatives (same kinds), or ``None`` for zero.

    Returns
    -------
    One tuple ``(x, y, vx, vy, ax, ay)`` per agent ``q1..qN`` in L (relative to the dog, not
    including the dog's own motion or turning).
    """
    l2, l3, th2, th3 = design[:4]
    op = _ops(l2, l3, th2, th3)
    zero = 0.0 * l2
    r = rates[:4] if rates is not None else (zero, zero, zero, zero)
    a = accels[:4] if accels is not None else (zero, zero, zero, zero)

    def polar(length, ang, dl, dang, ddl, ddang):
        c, s = op.cos(ang), op.sin(ang)
        x, y = length * c, length * s
        vx = dl * c - length * dang * s
        vy = dl * s + length * dang * c
        ax = ddl * c - 2.0 * dl * dang * s - length * ddang * s - length * dang * dang * c
        ay = ddl * s + 2.0 * dl * dang * c + length * ddang * c - length * dang * dang * s
        return x, y, vx, vy, ax, ay

    k1 = (zero + team.l1_0, zero, zero, zero, zero, zero)
    k2 = polar(l2, th2, r[0], r[2], a[0], a[2])
    k3 = polar(l3, th3, r[1], r[3], a[1], a[3])
    out = [k1, k2, k3]
    if team.interior:
        w = barycentric_weights(team, np.asarray(team.interior))
        for wk in w:
            out.append(tuple(wk[0] * k1[j] + wk[1] * k2[j] + wk[2] * k3[j] for j in range(6)))
    return out


def _as_columns(design: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    arr = np.asarray(design, dtype=float)
    if arr.ndim == 1 and arr.shape[0] in (4, 5):
        arr = arr[None, :]
    return [arr[:, j] for j in range(arr.shape[1])]


def local_positions(team: Team, design: np.ndarray) -> np.ndarray:
    """Local desired positions ``s_i`` of all agents.

    Parameters
    ----------
    design
        Shape ``(T, 4)`` or ``(T, 5)``: ``(l2, l3, theta2, theta3[, z_d])``.

    Returns
    -------
    Shape ``(T, N, 2)``, m, in L.
    """
    cols = _as_columns(design)
    kin = local_kinematics_elements(team, cols[:4])
    return np.stack([np.stack([k[0], k[1]], -1) for k in kin], 1)


def _rotate(c: Any, s: Any, x: Any, y: Any) -> tuple:
    return c * x - s * y, s * x + c * y


def global_positions(team: Team, design: np.ndarray, dog_position: np.ndarray,
                     heading: np.ndarray) -> np.ndarray:
    """Global desired positions ``p_i = d + R(theta0) s_i + z_d e3``.

    Parameters
    ----------
    design
        Shape ``(T, 5)`` (or ``(T, 4)``, then ``z_d`` is ``team.z_d``).
    dog_position
        Shape ``(T, 2)``, m, in G.
    heading
        ``theta0``, shape ``(T,)``, rad.

    Returns
    -------
    Shape ``(T, N, 3)``, m, in G.
    """
    cols = _as_columns(design)
    z = cols[4] if len(cols) > 4 else np.full_like(cols[0], team.z_d)
    s = local_positions(team, design)
    c, sn = np.cos(heading)[:, None], np.sin(heading)[:, None]
    gx, gy = _rotate(c, sn, s[..., 0], s[..., 1])
    d = np.asarray(dog_position, dtype=float)
    return np.stack([d[:, None, 0] + gx, d[:, None, 1] + gy,
                     np.broadcast_to(z[:, None], gx.shape)], -1)


def team_motion(team: Team, formation: FormationSample, dog: Any) -> AgentMotion:
    """Global desired position, velocity and acceleration of every drone.

    Includes the dog's own motion and turning: with ``S`` the 90-degree rotation,
    ``v = d' + R (s' + w S s)`` and ``a = d'' + R (s'' + 2 w S s' + w' S s - w^2 s)``,
    ``w = theta0'``.

    Parameters
    ----------
    formation
        Design variables, rates and accelerations at times ``t`` (shape ``(T, 5)`` each).
    dog
        A :class:`environments.routes.DogState` at the same times (``position``, ``velocity``,
        ``acceleration`` of shape ``(T, 2)``; ``heading``, ``heading_rate``, ``heading_accel``
        of shape ``(T,)``).
    """
    v, r, a = formation.values, formation.rates, formation.accels
    kin = local_kinematics_elements(team, [v[:, j] for j in range(4)],
                                    [r[:, j] for j in range(4)], [a[:, j] for j in range(4)])
    th, w, dw = dog.heading, dog.heading_rate, dog.heading_accel
    c, s = np.cos(th), np.sin(th)
    P, V, A = [], [], []
    for x, y, vx, vy, ax, ay in kin:
        px, py = _rotate(c, s, x, y)
        # local velocity seen in G: s' + w S s  (S s = (-y, x))
        lvx, lvy = vx - w * y, vy + w * x
        gvx, gvy = _rotate(c, s, lvx, lvy)
        lax = ax - 2.0 * w * vy - dw * y - w * w * x
        lay = ay + 2.0 * w * vx + dw * x - w * w * y
        gax, gay = _rotate(c, s, lax, lay)
        P.append(np.stack([dog.position[:, 0] + px, dog.position[:, 1] + py, v[:, 4]], -1))
        V.append(np.stack([dog.velocity[:, 0] + gvx, dog.velocity[:, 1] + gvy, r[:, 4]], -1))
        A.append(np.stack([dog.acceleration[:, 0] + gax, dog.acceleration[:, 1] + gay, a[:, 4]],
                          -1))
    return AgentMotion(t=np.asarray(formation.t, float), positions=np.stack(P, 1),
                       velocities=np.stack(V, 1), accelerations=np.stack(A, 1))


# ----------------------------------------------------------------------------------------------
# enclosure, separation, and Q rebuilt from positions
# ----------------------------------------------------------------------------------------------
def edge_margins(p1: Sequence[Any], p2: Sequence[Any], p3: Sequence[Any],
                 point: Sequence[Any] = (0.0, 0.0)) -> tuple:
    """Signed distances from ``point`` to the edge lines 1-2, 2-3, 3-1 (positive inside).

    The triangle 1-2-3 is counter-clockwise for every admissible shape (``theta2 < theta3`` and
    the dog inside), so a point inside has three positive margins; a clockwise triangle gives
    negative margins everywhere, which the enclosure test then rejects. Each argument is an
    ``(x, y)`` pair of NumPy arrays or CasADi scalars.
    """
    op = _ops(*p1, *p2, *p3, *point)
    out = []
    for a, b in ((p1, p2), (p2, p3), (p3, p1)):
        ax, ay = a[0] - point[0], a[1] - point[1]
        bx, by = b[0] - point[0], b[1] - point[1]
        length = op.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
        out.append((ax * by - ay * bx) / length)
    return tuple(out)


def enclosure_margin(positions: np.ndarray, dog_position: np.ndarray) -> np.ndarray:
    """Smallest signed distance of the dog to the boundary triangle's edges, m, shape ``(T,)``.

    Parameters
    ----------
    positions
        Drone positions, shape ``(T, N, 2|3)``; agents 0, 1, 2 are the boundary agents.
    dog_position
        Shape ``(T, 2)``.
    """
    p = np.asarray(positions, dtype=float)
    d = np.asarray(dog_position, dtype=float)
    m = edge_margins((p[:, 0, 0], p[:, 0, 1]), (p[:, 1, 0], p[:, 1, 1]),
                     (p[:, 2, 0], p[:, 2, 1]), (d[:, 0], d[:, 1]))
    return np.min(np.stack(m, -1), axis=-1)


def pairwise_separations(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances between every pair of drone centres.

    Parameters
    ----------
    positions
        Shape ``(T, N, k)``.

    Returns
    -------
    distances
        Shape ``(T, P)`` with ``P = N (N - 1) / 2``, m.
    pairs
        Shape ``(P, 2)``, zero-based agent indices of each column.
    """
    p = np.asarray(positions, dtype=float)
    i, j = np.triu_indices(p.shape[1], k=1)
    return np.linalg.norm(p[:, i, :] - p[:, j, :], axis=-1), np.column_stack([i, j])


def jacobian_from_positions(team: Team, positions: np.ndarray, dog_position: np.ndarray,
                            heading: np.ndarray) -> np.ndarray:
    """Rebuild ``Q`` from (tracked) global positions of agents 2 and 3.

    ``s_i = R(theta0)^T (p_i - d)`` and ``Q = [s2 s3] [s20 s30]^{-1}``.

    Returns
    -------
    Shape ``(T, 2, 2)``.
    """
    p = np.asarray(positions, dtype=float)[..., :2]
    d = np.asarray(dog_position, dtype=float)
    c, s = np.cos(heading), np.sin(heading)
    rel = p[:, 1:3, :] - d[:, None, :]
    lx = c[:, None] * rel[..., 0] + s[:, None] * rel[..., 1]
    ly = -s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]
    S = np.stack([np.stack([lx[:, 0], lx[:, 1]], -1), np.stack([ly[:, 0], ly[:, 1]], -1)], -2)
    s0 = team.reference_positions()[1:3]
    return S @ np.linalg.inv(s0.T)


def reference_shape_width(team: Team, design: np.ndarray) -> float:
    """Width of passage a fixed shape needs with the dog on the centre line, m.

    ``2 * (max lateral offset + r_drone + clearance)``, for ``design = (l2, l3, theta2,
    theta3)``.
    """
    s = local_positions(team, np.asarray(design, float)[None, :4])[0]
    return 2.0 * (float(np.max(np.abs(s[:, 1]))) + team.min_obstacle_distance)
