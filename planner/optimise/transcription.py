"""The transcription of one planning-problem structure into a CasADi NLP.

A :class:`Transcription` turns one problem *structure* (team, knot count, points per interval,
design count, the limits and weights the graph reads, solver and Hessian kind) into a CasADi
``nlpsol``, built once and reused for every scene and route of that structure; the planner
(:mod:`planner.optimise.nlp`) fills its parameters, solves and verifies. This module is all the
generated solver code depends on besides the formation model and the quintic segment: the
compiled-solver cache keys its libraries by these three files' sources
(:meth:`Transcription.cache_key`), so an edit of the planner's own logic (its stages, checks
and refinements in :mod:`planner.optimise.nlp`) reuses every compiled solver.

Decision variables are the design variables, their rates and accelerations at
``K`` knots. Between knots the formation follows the quintic Hermite segment fixed by those six
end conditions, which is exactly what :class:`planner.model.smoothing.SmoothedPlan` flies, so every
constraint imposed at a point inside a segment is imposed on the trajectory that is verified.
The points inside the intervals are lifted into variables tied to the knots by linear equalities
(this keeps the derivatives small; without it the Hessian of the graph had millions of
instructions). At every point (knots and ``subsamples - 1`` points inside each interval) the NLP
imposes the bounds on ``l_i`` (and ``z_d``), ``theta3 - theta2 >= theta_gap_min``, the
lambda_min polynomials and ``det Q > 0`` (and the same for ``Q_A`` with interior agents), the
enclosure of the dog with margin ``r_dog``, separation of the pairs that ``Q`` does not protect,
obstacle clearance of every drone, and every drone's horizontal speed and acceleration in G
(with the dog's own motion and turning); the flight volume at the knots. The cost integrates the
deformation, the rotation of agents 2 and 3 about the dog, the rates, the accelerations and
(exactly, by Gauss quadrature) the squared jerk of every segment. Points inside the intervals
bound how far a drone moves between checked points (at most ``v_max h / subsamples``), which
keeps knots from jumping through thin walls.

The graph maps small per-point SX functions over the points (an MX graph), so its
derivatives and generated C code hold each per-point function once: inlining every point as SX
took 2.5 s of ``nlpsol`` creation per process and 28 MB of C for the 40 s plan, the mapped
graph 0.6 s and 10 MB. Short horizons (the MPC's) stay inlined, where that is faster. With a C
compiler the solver's functions are compiled once per machine and structure and loaded from the
cache in milliseconds (:mod:`planner.optimise.solver_cache`). The knot count is part of that
structure, so compiled solvers come in knot-count buckets (:func:`knot_bucket`, 8 per doubling):
a plan of ``K`` knots is solved by its bucket's solver, padded with knots that rest in the last
shape, whose constraints are inactive and whose cost weights (parameters of the graph) are zero
(:class:`_KnotPadding`), so a new mission length reuses a compiled solver.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from planner.errors import ConfigError, SolverError
from planner.model import quintic
from planner.model.formation import (
    Team,
    affine_jacobian,
    edge_margins,
    jacobian_elements,
    lambda_polynomials,
    local_kinematics_elements,
)

__all__ = [
    "CONVERGED_STATUSES",
    "SolveResult",
    "Transcription",
    "dog_parameters",
    "hermite_basis",
    "hermite_jerk_basis",
    "knot_bucket",
]

#: Return statuses of the CasADi solvers that mean "converged": the one vocabulary of
#: :attr:`SolveResult.solved`, for the NLP and the MPC alike.
CONVERGED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "SOLVE_SUCCEEDED",
                      "success")
#: Dog data per constraint point: position (2), cos/sin heading (2), velocity and acceleration
#: in the dog's frame L (2 + 2), heading rate and its derivative (2).
_N_DOG = 10
#: Per-point tunables after the dog data: speed limit (m/s), acceleration limit (m/s^2), extra
#: enclosure/separation margin (m), extra lambda_min margin (1). Then three numbers per drone
#: for the obstacle model.
_N_TUNE = 4
#: Parameters before the per-point data: the reference design (5) and the flight volume (6).
_P_HEAD = 11
#: Penalty on the clearance slacks, 1/m (per metre of shortfall summed over points): far above
#: any deformation cost, so slack is only used where no feasible shape exists yet.
_SLACK_WEIGHT = 1.0e3

#: Up to this many constraint points the graph is inlined as SX, beyond it mapped as MX.
_INLINE_POINTS = 60

@dataclass(frozen=True)
class SolveResult:
    """One solve of the NLP (:meth:`Transcription.run`), or the last of a sequence of
    re-linearised solves (:meth:`NLPPlanner.scp`).

    Attributes
    ----------
    x
        Decision vector, shape ``(n_x,)``.
    lam_x, lam_g
        Multipliers of the variable bounds and constraints, shapes ``(n_x,)``, ``(n_g,)``.
    f
        Objective value.
    g
        Constraint values, shape ``(n_g,)``.
    status
        The solver's own return status (IPOPT's ``return_status``).
    solved
        The solver converged (:data:`CONVERGED_STATUSES` or CasADi's ``success``).
    iterations
        Solver iterations.
    time_s
        Wall time of the call, s.
    max_violation
        Largest constraint violation, in the constraints' scaled units.
    model_agrees
        For :meth:`NLPPlanner.scp`: whether the distance field agreed with the linear obstacle
        model at the solution (within ``scp_tol``); ``None`` for a single solve.
    """

    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    f: float
    g: np.ndarray
    status: str
    solved: bool
    iterations: int
    time_s: float
    max_violation: float
    model_agrees: bool | None = None

    @property
    def success(self) -> bool:
        """Solved, and (after re-linearisation) the model agrees with the field."""
        return bool(self.solved and self.model_agrees is not False)


# ----------------------------------------------------------------------------------------------
# the quintic Hermite segment
# ----------------------------------------------------------------------------------------------
def hermite_basis(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic Hermite basis on ``[0, 1]`` and its first two derivatives in ``tau``.

    A segment of length ``h`` with values ``p``, rates ``v`` and accelerations ``a`` at its two
    ends is ``x(tau) = B[:, 0] p0 + B[:, 1] h v0 + B[:, 2] h^2 a0 + B[:, 3] p1 + B[:, 4] h v1 +
    B[:, 5] h^2 a1``; its rate is ``dB/dtau / h`` applied the same way and its acceleration
    ``d2B/dtau2 / h^2``.

    Parameters
    ----------
    tau
        Shape ``(n,)``.

    Returns
    -------
    B, dB, ddB
        Each shape ``(n, 6)``.
    """
    return quintic.hermite_basis(tau, 0), quintic.hermite_basis(tau, 1), \
        quintic.hermite_basis(tau, 2)


def hermite_jerk_basis(tau: np.ndarray) -> np.ndarray:
    """Third derivative in ``tau`` of :func:`hermite_basis`, shape ``(n, 6)``.

    The jerk of a segment is this applied to ``(p0, h v0, h^2 a0, p1, h v1, h^2 a1)``,
    divided by ``h^3``.
    """
    return quintic.hermite_basis(tau, 3)


# ----------------------------------------------------------------------------------------------
# parameters from the route
# ----------------------------------------------------------------------------------------------
def dog_parameters(dog: Any) -> np.ndarray:
    """The dog's data as the NLP takes it at each point.

    Parameters
    ----------
    dog
        A :class:`environments.routes.DogState` at the constraint points (``T`` samples).

    Returns
    -------
    Shape ``(T, 10)``: ``x, y`` (m, G), ``cos theta0, sin theta0``, velocity in L (m/s),
    acceleration in L (m/s^2), ``theta0'`` (rad/s), ``theta0''`` (rad/s^2).
    """
    c, s = np.cos(dog.heading), np.sin(dog.heading)
    v, a = np.asarray(dog.velocity, float), np.asarray(dog.acceleration, float)
    vl = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], -1)
    al = np.stack([c * a[:, 0] + s * a[:, 1], -s * a[:, 0] + c * a[:, 1]], -1)
    return np.column_stack([dog.position, c, s, vl, al, dog.heading_rate, dog.heading_accel])



# ----------------------------------------------------------------------------------------------
# the transcription of one structure
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Structure:
    """Everything the CasADi graph depends on; two problems with equal structure share it."""

    team: Team
    n_knots: int
    subsamples: int
    n_design: int
    limits: Any
    weights: Any
    options: Any  # planner.optimise.nlp.NLPOptions
    fence: bool


class Transcription:
    """The NLP of one problem structure, built once and solved many times.

    Decision vector ``x``: first, for each of the ``K`` knots, ``n_d`` design variables, their
    ``n_d`` rates and ``n_d`` accelerations (``n_d`` is 4, or 5 with a free altitude); then the
    same ``3 n_d`` numbers at every point inside an interval, tied to the knots by the quintic
    Hermite segment through linear equality constraints (lifting them keeps every nonlinear
    constraint a function of one point's numbers, so derivatives stay small and cheap).

    Parameters ``p``: the reference design (5), the flight volume (6), then per constraint
    point the dog's data (:func:`dog_parameters`), three tunables (speed
    limit, m/s; acceleration limit, m/s^2; extra enclosure and separation margin, m) and, per
    drone, the local model of its obstacle clearance ``c0 + cx x + cy y >= 0`` (m, 1, 1):
    the signed distance field linearised at the previous iterate, less the required distance;
    then each point's quadrature weight of the cost (s), each interval's jerk weight and each
    interval's length ``h`` (s), so one build serves any knot times.
    The model is refreshed between solves (sequential convex programming): a distance to a
    convex obstacle lies above its tangent plane, so the model is conservative where one
    obstacle is near, and the plan is verified densely against the real geometry anyway.

    Nothing scene-specific is in the graph, so one build serves every scene and route with the
    same knot count.

    Parameters
    ----------
    team, n_knots, subsamples, n_design, limits, weights
        The structure (see :class:`planner.optimise.problem.PlanningProblem`).
    options
        Solver options, a :class:`planner.optimise.nlp.NLPOptions` (the fields this module
        reads: ``solver``, ``hessian``, ``tol``, ``start_tol``, ``max_iter``,
        ``print_level``, ``ipopt``).
    fence
        Whether the graph has the flight volume's walls in x and y (a scene without bounds
        needs none, and they would only cost time).
    cache
        The :class:`planner.optimise.solver_cache.SolverCache` to load the compiled solver
        from (and store it in), or ``None`` to build it in memory.
    padded
        A transcription of the same structure with more knots that solves this one's NLP
        (see :class:`_KnotPadding`).
    pieces
        A dict in which transcriptions share their per-point functions (keyed by what they
        depend on: team, limits, weights, design count, fence), or ``None``.
    """

    def __init__(self, team: Team, n_knots: int, subsamples: int, n_design: int, limits: Any,
                 weights: Any, options: Any, fence: bool = True,
                 cache: Any | None = None, padded: Transcription | None = None,
                 pieces: dict[Any, Any] | None = None) -> None:
        t_build = time.perf_counter()
        self.team = team
        self.fence = bool(fence)
        self.n_knots = K = int(n_knots)
        self.subsamples = ns = int(subsamples)
        self.n_design = nd = int(n_design)
        self.n_points = P = (K - 1) * ns + 1
        self.options = options
        self.limits = limits
        self.weights = weights
        N = team.n_agents
        self.n_point_par = _N_DOG + _N_TUNE + 3 * N
        S = P - K
        # which point is which: knot k or sub-point s inside an interval
        self.point_knot = np.full(P, -1)
        self.point_sub = np.full(P, -1)
        self.point_knot[::ns] = np.arange(K)
        self.point_sub[self.point_knot < 0] = np.arange(S)
        # the per-point functions do not depend on the knot count: a plan padded to a larger
        # bucket, and every later plan of the process, share them (0.03-0.05 s each to
        # build); a solver loaded from the cache needs only their rows' names, kept beside it
        self._pieces, self._pieces_key = pieces, (team, limits, weights, nd, self.fence)
        shared = None if pieces is None else pieces.get(self._pieces_key)
        if shared is None:
            shared = self._row_names(cache)
            if pieces is not None:
                pieces[self._pieces_key] = shared
        self._fn, self.g_names, self.g_names_inner = shared
        # Slack of each drone's clearance at each point (elastic constraint, L1 penalty): a
        # start inside an obstacle or a stale obstacle model never makes the NLP infeasible,
        # and a plan only counts once every slack is zero (see NLPPlanner.scp).
        self.n_slack = P * N
        self.n_eq = 3 * nd * S
        self.n_g = self.n_eq + K * len(self.g_names) + S * len(self.g_names_inner)
        self.n_x = 3 * nd * P + self.n_slack
        # then the cost's quadrature weight of every point (s) and the jerk weight of every
        # segment (0 for the knots that pad a plan to a larger compiled knot count, see
        # _KnotPadding), then every segment's length
        self.n_p = _P_HEAD + P * self.n_point_par + P + 2 * (K - 1)
        self.lbg = np.zeros(self.n_g)
        self.ubg = np.r_[np.zeros(self.n_eq), np.full(self.n_g - self.n_eq, np.inf)]
        self._opts = _solver_options(options)
        self._cache = cache
        self._nlp: dict[str, Any] | None = None
        self._library: Any = None
        self._generated: Any = None
        self._warm_solver: Any = None
        self._start_solver: Any = None
        self._g_fn: Any = None
        self._padding = None if padded is None else _KnotPadding(self, padded)
        # padded: solved by the larger transcription (built and compiled once per bucket)
        self.solver = padded.solver if padded is not None else \
            self._nlpsol("formation_nlp", self._opts)
        self.lbx, self.ubx = self._variable_bounds()
        self.build_time_s = time.perf_counter() - t_build

    # -- building the solver -------------------------------------------------------------------
    def _row_names(self, cache: Any) -> tuple[dict[str, ca.Function] | None, list[str],
                                               list[str]]:
        """The per-point functions (``None`` when not built) and the names of their rows at
        the knots and inside the intervals.

        The names fix the constraint vector's layout, and depend on the structure and on
        this module's code only: a cache (``cache``, a
        :class:`planner.optimise.solver_cache.SolverCache`) keeps them among its small values,
        so a process that loads a compiled solver builds the functions only if it needs the
        graph (:meth:`_functions`). On the 2.1 m gap building them was 0.026 s of a 0.35 s
        planning call."""
        built: dict[str, Any] = {}

        def compute() -> list[list[str]]:
            built["fn"] = self._point_functions()
            return [list(self.g_names), list(self.g_names_inner)]

        if cache is None or not cache.enabled or cache.compiler_command() is None:
            names = compute()  # built in memory: the graph needs the functions anyway
        else:
            from planner.model import formation
            from planner.optimise.solver_cache import source_digests

            key = {"kind": "formation_nlp_rows", "team": repr(self.team),
                   "limits": [self.limits.theta_gap_min, self.limits.det_min,
                              self.limits.vz_max],
                   "n_design": self.n_design, "fence": self.fence,
                   "sources": source_digests(__file__, formation.__file__, quintic.__file__)}
            names = cache.value(key, compute, encode=lambda v: v,
                                decode=lambda v: [[str(n) for n in v[0]], [str(n) for n in v[1]]])
        return built.get("fn"), names[0], names[1]

    def _functions(self) -> dict[str, ca.Function]:
        """The per-point functions, built on first use (and shared, see ``pieces``)."""
        if self._fn is None:
            knot_names, inner_names = self.g_names, self.g_names_inner
            self._fn = self._point_functions()
            if (self.g_names, self.g_names_inner) != (knot_names, inner_names):
                raise SolverError("the cached names of the NLP's rows differ from its graph's; "
                                  "clear the cache (plan-from-map --cache clear)")
            if self._pieces is not None:
                self._pieces[self._pieces_key] = (self._fn, self.g_names, self.g_names_inner)
        return self._fn

    def _point_functions(self) -> dict[str, ca.Function]:
        """The per-point pieces as small SX functions (the NLP maps them over the points)."""
        nd, N, m = self.n_design, self.team.n_agents, 3 * self.n_design
        q_s, r_s, a_s = ca.SX.sym("q", nd), ca.SX.sym("r", nd), ca.SX.sym("a", nd)
        pp_s, geo_s, ref_s = ca.SX.sym("pp", self.n_point_par), ca.SX.sym("geo", 6), \
            ca.SX.sym("ref", 5)
        sl_s = ca.SX.sym("slack", N)
        args = [q_s, r_s, a_s, pp_s, geo_s, sl_s]
        g_expr, self.g_names = self._point_constraints(*args)
        # The flight volume's walls are imposed at the knots only (on the box the workspace
        # passes, inset by its margin; the dense check covers the rest): they cost a third of
        # all constraints.
        fence_on = self.fence
        self.fence = False
        g_inner, self.g_names_inner = self._point_constraints(*args)
        self.fence = fence_on
        # a point inside an interval from the two knots' (value, h rate, h^2 accel) and the
        # Hermite basis there (B, dB, ddB rows: 18 numbers)
        c0, c1, bas, h = ca.SX.sym("c0", m), ca.SX.sym("c1", m), ca.SX.sym("b", 18), \
            ca.SX.sym("h")
        q0, r0, a0 = c0[:nd], c0[nd:2 * nd], c0[2 * nd:]
        q1, r1, a1 = c1[:nd], c1[nd:2 * nd], c1[2 * nd:]
        B, dB, ddB = bas[:6], bas[6:12], bas[12:]
        qv = (B[0] * q0 + B[1] * h * r0 + B[2] * h * h * a0
              + B[3] * q1 + B[4] * h * r1 + B[5] * h * h * a1)
        rv = (dB[0] * q0 / h + dB[1] * r0 + dB[2] * h * a0
              + dB[3] * q1 / h + dB[4] * r1 + dB[5] * h * a1)
        av = (ddB[0] * q0 / (h * h) + ddB[1] * r0 / h + ddB[2] * a0
              + ddB[3] * q1 / (h * h) + ddB[4] * r1 / h + ddB[5] * a1)
        return {"point_g": ca.Function("point_g", args, [g_expr]),
                "inner_g": ca.Function("inner_g", args, [g_inner]),
                "stage": ca.Function("stage", [q_s, r_s, a_s, ref_s],
                                     [self._stage_cost(q_s, r_s, a_s, ref_s)]),
                "lift": ca.Function("lift", [c0, c1, bas, h], [ca.vertcat(qv, rv, av)])}

    def _graph(self) -> dict[str, Any]:
        """The NLP as an MX graph that maps the per-point functions over the points.

        Each per-point function appears once in the graph (and in generated code) however many
        points there are; inlining them point by point as SX gave 28 MB of C for the 40 s plan,
        which gcc could not compile at -O1 in six minutes.
        """
        if self._nlp is not None:
            return self._nlp
        K, P, ns, nd = self.n_knots, self.n_points, self.subsamples, self.n_design
        S, N, m = P - K, self.team.n_agents, 3 * nd
        fn = self._functions()
        # A short horizon (the MPC's) is inlined as SX: its code stays small and runs faster
        # than the mapped form, whose per-call overhead dominates there.
        sym = ca.SX.sym if inlined(P) else ca.MX.sym
        x = sym("x", self.n_x)
        p = sym("p", self.n_p)
        ref, geo = p[0:5], p[5:_P_HEAD]
        n_pp = _P_HEAD + P * self.n_point_par
        pts = ca.reshape(p[_P_HEAD:n_pp], self.n_point_par, P)
        w_pts, w_seg = p[n_pp:n_pp + P], p[n_pp + P:n_pp + P + K - 1]
        h = p[n_pp + P + K - 1:]
        slack = ca.reshape(x[m * (K + S):], N, P)
        knots = ca.reshape(x[:m * K], m, K)
        kn_pts = [int(i) for i in np.flatnonzero(self.point_knot >= 0)]
        in_pts = [int(i) for i in np.flatnonzero(self.point_sub >= 0)]
        g_k = fn["point_g"].map(K)(knots[:nd, :], knots[nd:2 * nd, :], knots[2 * nd:, :],
                                  pts[:, kn_pts], geo, slack[:, kn_pts])
        parts = [ca.vec(g_k)]
        cols = knots
        eqs: list[Any] = []
        if S:
            subs = ca.reshape(x[m * K:m * (K + S)], m, S)
            inner = np.asarray(in_pts)
            seg = [int(k) for k in inner // ns]
            B, dB, ddB = hermite_basis((inner % ns) / ns)
            lifted = fn["lift"].map(S)(knots[:, seg], knots[:, [k + 1 for k in seg]],
                                       ca.DM(np.hstack([B, dB, ddB]).T), h[seg].T)
            eqs = [ca.vec(subs - lifted)]
            g_i = fn["inner_g"].map(S)(subs[:nd, :], subs[nd:2 * nd, :], subs[2 * nd:, :],
                                      pts[:, in_pts], geo, slack[:, in_pts])
            parts.append(ca.vec(g_i))
            cols = ca.horzcat(knots, subs)
        # constraints and columns in point order (knot or sub-point, as point_knot says)
        n_k, n_i = len(self.g_names), len(self.g_names_inner)
        order, rows = [], []
        for i in range(P):
            k, s = int(self.point_knot[i]), int(self.point_sub[i])
            order.append(k if k >= 0 else K + s)
            rows.extend(range(k * n_k, (k + 1) * n_k) if k >= 0 else
                        range(K * n_k + s * n_i, K * n_k + (s + 1) * n_i))
        g_pts = ca.vertcat(*parts)[rows]
        allp = cols[:, order]
        J = ca.mtimes(fn["stage"].map(P)(allp[:nd, :], allp[nd:2 * nd, :], allp[2 * nd:, :],
                                         ref), w_pts)
        J = J + self._jerk_cost(knots, h, w_seg)
        J = J + _SLACK_WEIGHT * ca.sum1(ca.vec(slack))
        self._nlp = {"x": x, "p": p, "f": J, "g": ca.vertcat(*eqs, g_pts)}
        return self._nlp

    def graph(self) -> dict[str, Any]:
        """The NLP ``{"x", "p", "f", "g"}`` as CasADi expressions, built on first use: SX for
        a short horizon (the MPC's, which linearises it itself), else the mapped MX graph."""
        return self._graph()

    def cache_key(self) -> dict[str, Any]:
        """Everything the generated solver code depends on (see
        :mod:`planner.optimise.solver_cache`): the structure, the solver and Hessian kind
        (tolerances and iteration limits are run-time options of the loaded library) and the
        source of the modules that write the graph (this one, the formation model and the
        quintic segment), so any edit of them compiles anew, and an edit of the planner's
        own logic (:mod:`planner.optimise.nlp`) none."""
        from planner.model import formation
        from planner.optimise.solver_cache import source_digests

        return {"kind": "formation_nlp", "team": repr(self.team), "n_knots": self.n_knots,
                "subsamples": self.subsamples, "n_design": self.n_design,
                # the only limits the graph reads: the margins are parameters and the bounds
                # run-time arrays, so re-plans with grown margins reuse the library
                "limits": [self.limits.theta_gap_min, self.limits.det_min,
                           self.limits.vz_max],
                "weights": repr(self.weights),
                "fence": self.fence, "solver": self.options.solver,
                "hessian": self.options.hessian,
                "sources": source_digests(__file__, formation.__file__, quintic.__file__)}

    def _generate(self, directory: Path, name: str) -> Path:
        """Write the C code of the solver's functions to ``directory/name.c``."""
        solver = ca.nlpsol("formation_nlp", self.options.solver, self._graph(), self._opts)
        # compiled in the background, this process solves with the one just made in memory
        self._generated = solver
        cg = ca.CodeGenerator(name)
        cg.add(solver.oracle())
        for f in solver.get_function():
            cg.add(solver.get_function(f))
        cg.generate(str(directory) + "/")
        return directory / f"{name}.c"

    @property
    def compiled(self) -> bool:
        """Whether the solver runs compiled code from the cache (else the in-memory graph)."""
        if self._padding is not None:
            return self._padding.inner.compiled
        return bool(self._library)

    @property
    def solved_knots(self) -> int:
        """Knot count of the solver that runs (larger than :attr:`n_knots` when the plan is
        padded to a compiled knot-count bucket, see :func:`knot_bucket`)."""
        return self.n_knots if self._padding is None else self._padding.inner.n_knots

    def _nlpsol(self, name: str, opts: dict[str, Any]) -> Any:
        """The solver: loaded from the compiled cache where it can be, else built in memory."""
        if self._library is None and self._cache is not None:
            self._library = self._cache.library(self.cache_key(), self._generate) or False
        made, self._generated = self._generated, None
        if self._library:
            return ca.nlpsol(name, self.options.solver, str(self._library), opts)
        if made is not None and name == "formation_nlp" and opts is self._opts:
            return made
        return ca.nlpsol(name, self.options.solver, self._graph(), opts)

    # -- graph pieces --------------------------------------------------------------------------
    def _jerk_cost(self, knots: ca.SX, h: ca.SX, w_seg: ca.SX) -> ca.SX:
        """``weights.jerk`` times the integral of the squared jerk over every segment (the
        jerk of a quintic is a quadratic in tau, so 3-point Gauss quadrature is exact), each
        segment of length ``h`` weighted by ``w_seg`` (both shape ``(K - 1,)``): no wiggles
        between points."""
        nd = self.n_design
        h_row = h.T
        h = ca.repmat(h_row, nd, 1)
        gauss = 0.5 + 0.5 * np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
        gw = np.array([5.0, 8.0, 5.0]) / 18.0
        d3 = hermite_jerk_basis(gauss)
        q0, r0, a0 = knots[:nd, :-1], knots[nd:2 * nd, :-1], knots[2 * nd:, :-1]
        q1, r1, a1 = knots[:nd, 1:], knots[nd:2 * nd, 1:], knots[2 * nd:, 1:]
        J = 0.0
        for j in range(3):
            jerk = (d3[j, 0] * q0 / h**3 + d3[j, 1] * r0 / h**2 + d3[j, 2] * a0 / h
                    + d3[j, 3] * q1 / h**3 + d3[j, 4] * r1 / h**2 + d3[j, 5] * a1 / h)
            J = J + self.weights.jerk * gw[j] * ca.mtimes(ca.sum1(jerk * jerk) * h_row, w_seg)
        return J

    def _point_constraints(self, q: ca.SX, r: ca.SX, a: ca.SX, dog: ca.SX, geo: ca.SX,
                           slack: ca.SX) -> tuple[ca.SX, list[str]]:
        """Every constraint at one point in the form ``g >= 0``, scaled to order one."""
        team, lim = self.team, self.limits
        nd = self.n_design
        l2, l3, th2, th3 = q[0], q[1], q[2], q[3]
        dx, dy, c, s = dog[0], dog[1], dog[2], dog[3]
        vdx, vdy, adx, ady, om, dom = dog[4], dog[5], dog[6], dog[7], dog[8], dog[9]
        vmax, amax, mshape, mlam = dog[10], dog[11], dog[12], dog[13]
        z = q[4] if nd == 5 else team.z_d
        g: list[Any] = []
        names: list[str] = []

        def add(expr: Any, name: str) -> None:
            g.append(expr)
            names.append(name)

        # bounds on l2, l3 (and z_d) are variable bounds at every point, not constraints
        add(th3 - th2 - lim.theta_gap_min, "theta_order")
        lam = team.lambda_min + mlam
        jacs = [jacobian_elements(team, l2, l3, th2, th3)]
        if team.interior:
            QA = affine_jacobian(team, l2, l3, th2, th3)
            jacs.append((QA[0, 0], QA[0, 1], QA[1, 0], QA[1, 1]))
        for k, qq in enumerate(jacs):
            g1, g2, g3 = lambda_polynomials(qq[0], qq[1], qq[2], qq[3], lam)
            tag = "" if k == 0 else "_affine"
            add(g1 / lam**2, "lambda_trace" + tag)
            add(g2 / lam**4, "lambda_det" + tag)
            add(g3 - lim.det_min, "det_q" + tag)
        kin = local_kinematics_elements(team, [l2, l3, th2, th3], [r[0], r[1], r[2], r[3]],
                                        [a[0], a[1], a[2], a[3]])
        p_loc = [(k[0], k[1]) for k in kin]
        for e, m in enumerate(edge_margins(p_loc[0], p_loc[1], p_loc[2])):
            add(m - team.r_dog - mshape, f"enclosure_{e}")
        n = len(kin)
        for i in range(n):
            for j in range(i + 1, n):
                if (i, j) == (1, 2):
                    continue  # Q maps agents 2 and 3: lambda_min keeps them d_sep apart
                d2 = (p_loc[i][0] - p_loc[j][0]) ** 2 + (p_loc[i][1] - p_loc[j][1]) ** 2
                add(d2 / team.d_sep**2 - ((team.d_sep + mshape) / team.d_sep) ** 2,
                    f"separation_{i + 1}{j + 1}")
        for i, (x, y, vx, vy, ax, ay) in enumerate(kin):
            gx = dx + c * x - s * y
            gy = dy + s * x + c * y
            c0, cx, cy = dog[_N_DOG + _N_TUNE + 3 * i:_N_DOG + _N_TUNE + 3 * i + 3].nz
            add(c0 + cx * gx + cy * gy + slack[i], f"clearance_q{i + 1}")
            # velocity and acceleration in L of the drone's motion in G (norms are invariant)
            vlx = vdx + vx - om * y
            vly = vdy + vy + om * x
            alx = adx + ax - 2.0 * om * vy - dom * y - om * om * x
            aly = ady + ay + 2.0 * om * vx + dom * x - om * om * y
            # 1 - |v|^2 / vmax^2 where the point's limit is the usual one, but never divided
            # by less than half the team's limit: the steady stage lowers a point's limit to
            # a tenth, and the constraint's curvature (with the Hessian its multiplier adds)
            # would grow a hundredfold; a warm-started re-solve then wandered for 80 IPOPT
            # iterations. The scale is a parameter, so the constraint stays smooth.
            v_scale = ca.fmax(vmax, 0.5 * team.v_max)
            a_scale = ca.fmax(amax, 0.5 * team.a_max)
            add((vmax * vmax - vlx * vlx - vly * vly) / (v_scale * v_scale), f"speed_q{i + 1}")
            add((amax * amax - alx * alx - aly * aly) / (a_scale * a_scale), f"accel_q{i + 1}")
            if self.fence:
                add(gx - geo[0], f"fence_xmin_q{i + 1}")
                add(geo[3] - gx, f"fence_xmax_q{i + 1}")
                add(gy - geo[1], f"fence_ymin_q{i + 1}")
                add(geo[4] - gy, f"fence_ymax_q{i + 1}")
        if nd == 5:
            # With a fixed altitude the planner checks it against the volume before solving.
            # The floor (the ground) and the ceiling are physical: a drone's radius from them.
            add(z - geo[2] - team.r_drone, "fence_zmin")
            add(geo[5] - team.r_drone - z, "fence_zmax")
            add(1.0 - (r[4] / lim.vz_max) ** 2, "speed_z")
            add(1.0 - (a[4] / team.a_max) ** 2, "accel_z")
        return ca.vertcat(*g), names

    def _stage_cost(self, q: ca.SX, r: ca.SX, a: ca.SX, ref: ca.SX) -> ca.SX:
        """Integrand of the cost (per second): deformation, rotation, rates, accelerations."""
        wt = self.weights
        dl = (q[0] - ref[0]) ** 2 + (q[1] - ref[1]) ** 2
        spread = ((q[3] - q[2]) - (ref[3] - ref[2])) ** 2
        rot = (0.5 * (q[2] + q[3]) - 0.5 * (ref[2] + ref[3])) ** 2
        J = wt.length * dl + wt.spread * spread + wt.rotation * rot
        if self.n_design == 5:
            J = J + wt.altitude * (q[4] - ref[4]) ** 2
        return J + wt.rate * ca.sumsqr(r) + wt.accel * ca.sumsqr(a)

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        team, nd = self.team, self.n_design
        # the quintic between points can overshoot a bound it touches at a point by a few
        # micrometres: keep the points a little inside
        e = self.limits.length_margin
        lo_q = [team.l_min + e, team.l_min + e, 0.0, 0.0]
        hi_q = [team.l0 - e, team.l0 - e, 2.0 * math.pi, 2.0 * math.pi]
        if nd == 5:
            lo_q.append(self.limits.z_min)
            hi_q.append(self.limits.z_max)
        # Rates and accelerations are bounded only to keep the solver away from absurd steps;
        # the physical limits are the drones' speed and acceleration constraints.
        lo = np.r_[lo_q, np.full(nd, -5.0), np.full(nd, -20.0)]
        hi = np.r_[hi_q, np.full(nd, 5.0), np.full(nd, 20.0)]
        n_pts = self.n_points
        n_sl = self.n_slack
        return (np.r_[np.tile(lo, n_pts), np.zeros(n_sl)],
                np.r_[np.tile(hi, n_pts), np.full(n_sl, np.inf)])

    # -- packing -------------------------------------------------------------------------------
    def parameters(self, h: Any, reference: np.ndarray, dog: np.ndarray, speed: np.ndarray,
                   accel: np.ndarray, shape_margin: np.ndarray, lambda_margin: np.ndarray,
                   clearance_model: np.ndarray, geofence: np.ndarray) -> np.ndarray:
        """The parameter vector, shape ``(n_p,)``.

        Parameters
        ----------
        h
            Knot interval lengths, s, shape ``(K - 1,)``, or one spacing for all.
        reference
            Reference design, shape ``(5,)``.
        dog
            :func:`dog_parameters` at the points, shape ``(P, 10)``.
        speed, accel, shape_margin, lambda_margin
            Per point, shape ``(P,)``: speed limit (m/s), acceleration limit (m/s^2), extra
            enclosure and separation margin (m), extra margin on lambda_min (1).
        clearance_model
            Per point and drone ``(c0, cx, cy)`` of ``c0 + cx x + cy y >= 0``, shape
            ``(P, N, 3)`` (m, 1, 1).
        geofence
            ``(xmin, ymin, zmin, xmax, ymax, zmax)``, m.
        """
        P = self.n_points
        cm = np.asarray(clearance_model, float).reshape(P, -1)
        per_point = np.column_stack([dog, speed, accel, shape_margin, lambda_margin, cm])
        if per_point.shape != (P, self.n_point_par):
            raise ConfigError(f"expected per-point data of shape ({P}, {self.n_point_par}), "
                              f"got {per_point.shape}", field="nlp.parameters")
        hs = self._intervals(h)
        # the trapezoidal rule over the points
        dt = np.repeat(hs / self.subsamples, self.subsamples)
        w_pts = 0.5 * (np.r_[0.0, dt] + np.r_[dt, 0.0])
        return np.r_[np.asarray(reference, float).reshape(5), np.asarray(geofence, float),
                     per_point.ravel(), w_pts, np.ones(self.n_knots - 1), hs]

    def _intervals(self, h: Any) -> np.ndarray:
        """``h`` as the ``K - 1`` interval lengths, s (one number: the same for all)."""
        hs = np.broadcast_to(np.asarray(h, float), (self.n_knots - 1,)).astype(float)
        if not np.all(np.isfinite(hs)) or np.any(hs <= 0.0):
            raise ConfigError(f"knot intervals must be positive, got {h!r}", field="nlp.h")
        return hs

    def pack(self, values: np.ndarray, rates: np.ndarray, accels: np.ndarray,
             h: Any) -> np.ndarray:
        """Decision vector from knot arrays of shape ``(K, 5)`` each (points inside the
        intervals filled in from the Hermite segments of lengths ``h``, s, shape ``(K - 1,)``
        or one number)."""
        nd = self.n_design
        kn = np.hstack([values[:, :nd], rates[:, :nd], accels[:, :nd]])
        q, r, a = _hermite_points(values[:, :nd], rates[:, :nd], accels[:, :nd],
                                  self._intervals(h), self.subsamples)
        inner = self.point_sub >= 0
        sub = np.hstack([q[inner], r[inner], a[inner]])
        return np.r_[kn.ravel(), sub.ravel(), np.zeros(self.n_slack)]

    def unpack(self, x: np.ndarray, z_d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Knot values, rates and accelerations, each shape ``(K, 5)``; ``z_d`` fills column 4
        when the altitude is fixed."""
        nd, K = self.n_design, self.n_knots
        X = np.asarray(x, float)[:3 * nd * K].reshape(K, 3 * nd)
        out = []
        for part in range(3):
            arr = np.zeros((K, 5))
            arr[:, :nd] = X[:, part * nd:(part + 1) * nd]
            if nd == 4 and part == 0:
                arr[:, 4] = z_d
            out.append(arr)
        return out[0], out[1], out[2]

    def point_values(self, x: np.ndarray, z_d: float) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
        """Design variables, rates and accelerations at every constraint point, each shape
        ``(P, 5)``."""
        nd, K, P = self.n_design, self.n_knots, self.n_points
        x = np.asarray(x, float)
        kn = x[:3 * nd * K].reshape(K, 3 * nd)
        sub = x[3 * nd * K:3 * nd * P].reshape(P - K, 3 * nd)
        allp = np.zeros((P, 3 * nd))
        allp[self.point_knot >= 0] = kn[self.point_knot[self.point_knot >= 0]]
        allp[self.point_sub >= 0] = sub[self.point_sub[self.point_sub >= 0]]
        out = []
        for part in range(3):
            arr = np.zeros((P, 5))
            arr[:, :nd] = allp[:, part * nd:(part + 1) * nd]
            if nd == 4 and part == 0:
                arr[:, 4] = z_d
            out.append(arr)
        return out[0], out[1], out[2]

    def slacks(self, x: np.ndarray) -> np.ndarray:
        """Clearance slacks, m, shape ``(P, N)`` (zero in a plan that meets the model)."""
        return np.asarray(x, float)[3 * self.n_design * self.n_points:].reshape(
            self.n_points, self.team.n_agents)

    def constraint_function(self) -> ca.Function:
        """``g(x, p)``, the NLP's constraint vector as a CasADi function (built on first
        use from the graph the solver was built from)."""
        if self._g_fn is None:
            nlp = self._graph()
            self._g_fn = ca.Function("formation_g", [nlp["x"], nlp["p"]], [nlp["g"]])
        return self._g_fn

    def point_constraints(self, g: np.ndarray) -> list[dict[str, float]]:
        """The point-wise part of a constraint vector, one ``{name: value}`` per point (``>=
        0`` holds; knots also carry the flight volume's walls)."""
        g = np.asarray(g, float)[self.n_eq:]
        out, k = [], 0
        for i in range(self.n_points):
            names = self.g_names if self.point_knot[i] >= 0 else self.g_names_inner
            out.append(dict(zip(names, g[k:k + len(names)], strict=True)))
            k += len(names)
        return out

    def warm_solver(self) -> Any:
        """The same NLP with IPOPT set to start from given multipliers (built on first use;
        the SQP method always uses what it is given)."""
        if self._padding is not None:
            return self._padding.inner.warm_solver()
        if self.options.solver != "ipopt":
            return self.solver
        if self._warm_solver is None:
            # A re-solve changes the demands (raised margins, held accelerations, a new
            # obstacle model), so the old solution sits on bounds that now bind elsewhere:
            # pushed 1e-4 into the interior rather than 1e-6 it needed a third fewer
            # iterations over 39 suite cases (3,762 -> 2,530, most in the tracker tube's
            # passes near the limit, 859 -> 377 at 1.56 m and 0.1 m offset); the same 30
            # cases verified, objectives within 0.07 (median 0.2 %).
            opts = self._stage_options(warm_start_init_point="yes",
                                       warm_start_bound_push=1e-4,
                                       warm_start_mult_bound_push=1e-6,
                                       warm_start_slack_bound_push=1e-4, mu_init=1e-4)
            self._warm_solver = self._nlpsol("formation_nlp_warm", opts)
        return self._warm_solver

    def start_solver(self) -> Any:
        """The same NLP with IPOPT's optimality tolerances at ``options.start_tol``, for a
        first solve that a later stage solves again from (built on first use; the SQP
        method is not changed)."""
        if self._padding is not None:
            return self._padding.inner.start_solver()
        if self.options.solver != "ipopt":
            return self.solver
        if self._start_solver is None:
            tol = float(self.options.start_tol)
            # Without IPOPT's gradient-based scaling (computed at the guess): the rows are
            # unit-free by construction. Over 15 suite cases the first solves took 246
            # iterations against 319, every plan was faster and still verified, the final
            # objectives within -1.2 to +2.7 % (median +0.4 %). The warm re-solves keep the
            # scaling: without it too they took 12 % more iterations.
            opts = self._stage_options(tol=tol, acceptable_tol=10.0 * tol, compl_inf_tol=tol,
                                       dual_inf_tol=1.0e3 * tol, nlp_scaling_method="none")
            self._start_solver = self._nlpsol("formation_nlp_start", opts)
        return self._start_solver

    def _stage_options(self, **stage: Any) -> dict[str, Any]:
        """The solver's options with IPOPT's changed by ``stage``, then by ``nlp.ipopt`` (the
        user's options come last in every solve)."""
        ipopt = dict(self._opts["ipopt"], **stage)
        ipopt.update(self.options.ipopt)
        return dict(self._opts, ipopt=ipopt)

    def run(self, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
            lam_x0: np.ndarray | None = None, lam_g0: np.ndarray | None = None, *,
            lbg: np.ndarray | None = None, ubg: np.ndarray | None = None,
            start: bool = False) -> SolveResult:
        """One call of the solver; returns the solution, multipliers and statistics.

        With multipliers given, the warm-started variant (:meth:`warm_solver`) is used;
        without them and with ``start``, the one of looser optimality (:meth:`start_solver`).
        A padded transcription solves through its larger one and returns this one's vectors.
        ``lbg``/``ubg`` replace the constraint bounds (the padding's inactive rows).
        """
        if self._padding is not None:
            return self._padding.run(x0, p, lbx, ubx, lam_x0, lam_g0, start=start)
        lbg = self.lbg if lbg is None else lbg
        ubg = self.ubg if ubg is None else ubg
        args: dict[str, Any] = {"x0": x0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": lbg,
                                "ubg": ubg}
        solver = self.start_solver() if start else self.solver
        if lam_x0 is not None and lam_g0 is not None:
            args["lam_x0"] = lam_x0
            args["lam_g0"] = lam_g0
            solver = self.warm_solver()
        t = time.perf_counter()
        sol = solver(**args)
        wall = time.perf_counter() - t
        st = solver.stats()
        status = str(st.get("return_status", ""))
        g = np.asarray(sol["g"]).ravel()
        viol = _violation(g, lbg, ubg)
        return SolveResult(x=np.asarray(sol["x"]).ravel(),
                           lam_x=np.asarray(sol["lam_x"]).ravel(),
                           lam_g=np.asarray(sol["lam_g"]).ravel(), f=float(sol["f"]), g=g,
                           status=status,
                           solved=bool(st.get("success", False)) or status in CONVERGED_STATUSES,
                           iterations=int(st.get("iter_count", 0)), time_s=wall,
                           max_violation=viol)


def inlined(n_points: int) -> bool:
    """Whether a graph of ``n_points`` constraint points is inlined as SX (short horizons,
    the MPC's) rather than mapped as MX."""
    return int(n_points) <= _INLINE_POINTS


def _violation(g: np.ndarray, lbg: np.ndarray, ubg: np.ndarray) -> float:
    """Largest violation of ``lbg <= g <= ubg`` (0 when met; rows with infinite bounds on
    both sides are never violated)."""
    if not g.size:
        return 0.0
    with np.errstate(invalid="ignore"):
        return float(max(0.0, np.nanmax(lbg - g), np.nanmax(g - ubg)))


def knot_bucket(n_knots: int, per_doubling: int) -> int:
    """The knot count a plan of ``n_knots`` knots is solved with: the least count of the form
    ``2^e + j 2^e / per_doubling`` (``j`` = 0 .. per_doubling - 1) that is ``>= n_knots``.

    So mission lengths reuse one compiled solver per bucket (``per_doubling`` buckets between
    each power of two and the next), at most ``1 / per_doubling`` more knots than needed.
    Counts up to ``per_doubling``, and ``per_doubling <= 0``, are their own bucket.
    """
    n, per = int(n_knots), int(per_doubling)
    if per <= 0 or n <= per:
        return n
    base = 1 << (n.bit_length() - 1)  # 2^e <= n < 2^(e+1)
    step = max(1, base // per)
    return base + -(-(n - base) // step) * step


class _KnotPadding:
    """Solves a transcription of ``K`` knots with a compiled one of ``Kb > K`` knots.

    The first ``K`` knots, the points inside their intervals and their slacks are the plan's
    own; the extra knots hold the plan's last design values at rest (fixed by their bounds),
    the points inside the extra intervals are free (only the lifting equalities tie them),
    their slacks are fixed at zero, their constraints have infinite bounds on both sides, and
    their cost weights are zero. So the larger NLP is the plan's NLP plus variables that do
    not touch it: the same optimum (tests/test_knot_buckets.py compares them).
    """

    def __init__(self, outer: Transcription, inner: Transcription) -> None:
        if (inner.subsamples, inner.n_design, inner.team.n_agents) != \
                (outer.subsamples, outer.n_design, outer.team.n_agents) \
                or inner.n_knots < outer.n_knots:
            raise ConfigError("a padded transcription needs the same structure and at least "
                              "as many knots", field="nlp.padded")
        self.outer, self.inner = outer, inner
        m, N = 3 * outer.n_design, outer.team.n_agents
        K, S, P = outer.n_knots, outer.n_points - outer.n_knots, outer.n_points
        Kb, Sb = inner.n_knots, inner.n_points - inner.n_knots
        #: where the outer decision vector sits in the inner one
        self.x_idx = np.r_[np.arange(m * K), m * Kb + np.arange(m * S),
                           m * (Kb + Sb) + np.arange(N * P)]
        self.knots = np.arange(m * K, m * Kb)            # extra knots (fixed)
        self.subs = m * Kb + np.arange(m * S, m * Sb)    # extra inner points (free)
        self.slacks = np.arange(m * (Kb + Sb) + N * P, inner.n_x)  # extra slacks (zero)
        n_pts = outer.n_g - outer.n_eq
        self.g_idx = np.r_[np.arange(outer.n_eq), inner.n_eq + np.arange(n_pts)]
        self.lbg, self.ubg = inner.lbg.copy(), inner.ubg.copy()
        extra_rows = np.arange(inner.n_eq + n_pts, inner.n_g)
        self.lbg[extra_rows], self.ubg[extra_rows] = -np.inf, np.inf
        self.lbg[self.g_idx], self.ubg[self.g_idx] = outer.lbg, outer.ubg

    def params(self, p: np.ndarray) -> np.ndarray:
        """Inner parameters: the outer's, the last point's data repeated at the extra points
        (never active), zero cost weights there."""
        o, i = self.outer, self.inner
        n_pp = _P_HEAD + o.n_points * o.n_point_par
        per = np.asarray(p[_P_HEAD:n_pp], float).reshape(o.n_points, o.n_point_par)
        per = np.vstack([per, np.tile(per[-1], (i.n_points - o.n_points, 1))])
        w_pts = np.r_[p[n_pp:n_pp + o.n_points], np.zeros(i.n_points - o.n_points)]
        n_seg = n_pp + o.n_points + o.n_knots - 1
        w_seg = np.r_[p[n_pp + o.n_points:n_seg], np.zeros(i.n_knots - o.n_knots)]
        hs = np.asarray(p[n_seg:], float)
        hs = np.r_[hs, np.full(i.n_knots - o.n_knots, hs[-1])]
        return np.r_[p[:_P_HEAD], per.ravel(), w_pts, w_seg, hs]

    def run(self, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
            lam_x0: np.ndarray | None, lam_g0: np.ndarray | None, *,
            start: bool = False) -> SolveResult:
        o, i, m = self.outer, self.inner, 3 * self.outer.n_design
        last = np.asarray(x0, float)[m * (o.n_knots - 1):m * o.n_knots].copy()
        last[m // 3:] = 0.0  # the extra knots rest in the plan's last shape
        fill = np.tile(last, i.n_knots - o.n_knots)
        xi = np.zeros(i.n_x)
        lo, hi = np.zeros(i.n_x), np.zeros(i.n_x)
        xi[self.x_idx], lo[self.x_idx], hi[self.x_idx] = x0, lbx, ubx
        xi[self.knots] = lo[self.knots] = hi[self.knots] = fill
        xi[self.subs] = np.tile(last, self.subs.size // m)
        lo[self.subs], hi[self.subs] = -np.inf, np.inf
        lam = (None, None)
        if lam_x0 is not None and lam_g0 is not None:
            lam = (np.zeros(i.n_x), np.zeros(i.n_g))
            lam[0][self.x_idx], lam[1][self.g_idx] = lam_x0, lam_g0
        r = i.run(xi, self.params(p), lo, hi, *lam, lbg=self.lbg, ubg=self.ubg, start=start)
        g = r.g[self.g_idx]
        return replace(r, x=r.x[self.x_idx], lam_x=r.lam_x[self.x_idx],
                       lam_g=r.lam_g[self.g_idx], g=g, max_violation=_violation(g, o.lbg, o.ubg))


def _solver_options(options: Any) -> dict[str, Any]:
    """CasADi ``nlpsol`` options for ``options``, an NLPOptions (IPOPT with MUMPS, or SQP
    with qrqp)."""
    opts: dict[str, Any] = {"print_time": False}
    if options.solver == "ipopt":
        ip = {"print_level": int(options.print_level), "sb": "yes", "tol": options.tol,
              "acceptable_tol": 10.0 * options.tol, "constr_viol_tol": 1e-6,
              "max_iter": int(options.max_iter), "linear_solver": "mumps",
              "mu_strategy": "adaptive",
              # no iterative refinement unless a solve's residual asks for it: a MUMPS
              # back-solve costs about what its factorisation does here; over 15 suite cases
              # the same iterations (653 against 658) and costs, each planning call a median
              # 0.93 x as long (benchmarks/results/ipopt/5f3d29b/README.md)
              "min_refinement_steps": 0,
              # a cold start's constraint multipliers at zero, not IPOPT's least-squares
              # estimate: the Lagrangian's Hessian then starts as the cost's (convex), and the
              # first iterations need no large regularisation with their tiny steps. Over 15
              # suite cases 534 iterations against 612, the first solve 14-18 instead of 19-26
              # on eleven of them, each planning call a median 0.89 x as long
              # (benchmarks/results/ipopt/dd1e0dd-mult0/README.md); warm starts bring their own
              "constr_mult_init_max": 0.0}
        if options.hessian == "limited-memory":
            ip["hessian_approximation"] = "limited-memory"
        opts["ipopt"] = dict(ip, **dict(options.ipopt))
    else:
        # qrqp (CasADi's own active-set QP solver): osqp's in-place matrix update failed
        # on this problem's changing Hessian sparsity (osqp_update_P_A)
        opts.update({"qpsol": "qrqp", "max_iter": int(options.max_iter),
                     "print_header": False, "print_iteration": False,
                     "print_status": False, "error_on_fail": False,
                     "qpsol_options": {"error_on_fail": False, "print_iter": False,
                                       "print_header": False, "print_info": False}})
        if options.hessian == "limited-memory":
            opts["hessian_approximation"] = "limited-memory"
    return opts


def _hermite_points(values: np.ndarray, rates: np.ndarray, accels: np.ndarray, h: np.ndarray,
                    ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values, rates and accelerations at all ``(K - 1) ns + 1`` points of quintic Hermite
    segments of lengths ``h`` (s, shape ``(K - 1,)``) through knot data of shape ``(K, n)``;
    each output ``(P, n)``."""
    K = values.shape[0]
    P = (K - 1) * ns + 1
    seg = np.minimum(np.arange(P) // ns, K - 2)
    tau = np.arange(P) / ns - seg
    h = np.asarray(h, float)[seg][:, None]
    B, dB, ddB = hermite_basis(tau)
    data = [values[seg], h * rates[seg], h * h * accels[seg], values[seg + 1],
            h * rates[seg + 1], h * h * accels[seg + 1]]
    q = sum(B[:, c, None] * data[c] for c in range(6))
    r = sum(dB[:, c, None] * data[c] for c in range(6)) / h
    a = sum(ddB[:, c, None] * data[c] for c in range(6)) / (h * h)
    return q, r, a
