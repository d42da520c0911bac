"""Transcription of a :class:`planner.optimise.problem.PlanningProblem` into a CasADi NLP, and its
solve.

Three objects, as in rockit: the *problem* (:mod:`planner.optimise.problem`) says what is wanted; a
:class:`Transcription` turns one problem *structure* (team, knot count, points per interval,
design count, limits, weights, solver options) into a CasADi ``nlpsol`` built once and reused
for every scene and route of that structure; the :class:`NLPPlanner` fills the parameters of a
concrete problem (the dog's route sampled at the constraint points, the reference shape, the
obstacle model, the flight volume), solves, verifies the smoothed plan densely and returns a
:class:`planner.results.PlanResult`. The transcription lives in its own module,
:mod:`planner.optimise.transcription` (re-exported here): it is all the compiled solvers
depend on besides the formation model and the quintic segment, so the compiled-solver cache
is keyed by its source, and an edit of this module's stages, checks and refinements reuses
every compiled solver.

The transcription (decision variables, the constraints at every point, the cost) is
:mod:`planner.optimise.transcription`'s. A first try imposes them at the knots only
(:attr:`NLPOptions.first_subsamples`): a KKT system about half the size, kept wherever the dense
verification passes its plan, the problem's own points solved only where it does not.

Obstacles. The clearance of each drone at each point is a linear model ``d(x0) + grad d(x0) .
(x - x0) >= required`` of the scene's distance field (:class:`ClearanceModel`), re-linearised
at the new solution and solved again, warm-started with its multipliers, until the field itself
agrees (sequential convex programming, :meth:`NLPPlanner.scp`); an L1-penalised slack keeps
each solve feasible while a start is still inside an obstacle. The distance field's CasADi
B-spline interpolant was tried first and was far slower (its second derivatives dominate each
IPOPT iteration); the linear model is exact along flat walls and conservative near convex
obstacles (a distance to a convex set lies above its tangent planes).

Solver: IPOPT with MUMPS and the exact Hessian is the default; L-BFGS needs far more
iterations, and the SQP method is not competitive here (with osqp the QP update failed,
``osqp_update_P_A``). ``fatrop``, on the same NLP written stage-wise (the inner points
eliminated, ``benchmarks/bench_fatrop.py``), spends less time in its linear algebra per
iteration than IPOPT with MUMPS but needs more iterations, and is slower overall. The measured
figures are in ``benchmarks/README.md`` ("Solver variants of the NLP"), from
``benchmarks/bench_nlp.py`` and ``benchmarks/bench_fatrop.py``.

The loop. A plan is a success only when :func:`planner.verification.checks.verify_desired` passes
on the
plan sampled every ``verify_dt`` (swept FCL clearance, separation, lambda2, enclosure, limits).
Where it fails, the clearance, speed, acceleration, shape or lambda margin demanded near the
failure is raised and the NLP is solved again from the previous solution, without rebuilding it.
Before that check, where the first solution is tight (a drone within a few centimetres of its
required clearance), the drones' accelerations there are held down to what a rigid team needs
and the NLP solved again (:attr:`NLPOptions.steady_accel`): a tracker flies a shape that is
steady in the passage much closer to plan than one that still changes there. Because that stage
re-linearises anyway, the first solution stops at its first solve that clears the field (where
nothing is tight, the steady stage finishes its passes instead); this saved a third of the
IPOPT iterations on narrow-gap-v0 (82 -> 53) for a 3 % higher cost. The shape search
(:mod:`planner.optimise.ends`) runs first only where the reference shape does not fit at an end;
elsewhere only once the NLP's own starts have failed, for its path as a further start or its
located refusal.
Before any solve, the narrow places on the route are compared with the team's narrowest passable
width (:mod:`planner.optimise.limits`), so a passage the team cannot pass is refused at once, with
its
place and width.

Free altitude. With ``free_altitude`` the NLP chooses ``z_d`` within bounds and limits its
vertical speed and acceleration, but the obstacle model is the field at the team's nominal
altitude, so it cannot yet plan over a low obstacle (the 3-D FCL verification still decides).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from planner.errors import ConfigError
from planner.model import quintic
from planner.model.formation import Team
from planner.optimise.problem import FENCE_INSET_M, PlanningProblem
from planner.optimise.solver_cache import SolverCache
from planner.optimise.transcription import (
    CONVERGED_STATUSES,
    SolveResult,
    Transcription,
    _Structure,
    dog_parameters,
    hermite_basis,
    hermite_jerk_basis,
    inlined,
    knot_bucket,
)
from planner.results import PlanResult
from planner.validation import number

__all__ = [
    "NLPOptions",
    "SolveResult",
    "CONVERGED_STATUSES",
    "Workspace",
    "Transcription",
    "NLPPlanner",
    "solve",
    "hermite_basis",
    "hermite_jerk_basis",
    "knot_bucket",
    "initial_guess",
    "dog_parameters",
    "plan_scenario",
]

#: Stand-in for "no flight volume": far beyond any indoor scene, m.
_FAR = 1.0e4
#: A point is tight (:attr:`NLPOptions.steady_accel`) where a drone of the first solution is
#: within this of its required clearance, m; the shape is held steady this long either side, s.
_STEADY_SPARE_M = 0.03
_STEADY_WINDOW_S = 1.0
#: The route is "busy" (dense knots) where the dog turns faster than this, rad/s, or its
#: heading rate or speed changes faster than this, rad/s^2 or m/s^2; knots stay dense this long
#: either side of every busy or near-obstacle time, s (room for the shape to change).
_BUSY_RATE = 0.02
_DENSE_PAD_S = 2.0
#: Over this long from the start, s, a clearance margin the pinned start shape does not give
#: grows in from what it gives (:func:`_ease_the_start`).
_MARGIN_RAMP_S = 2.0


@dataclass(frozen=True)
class NLPOptions:
    """How the NLP is solved and checked.

    Attributes
    ----------
    solver
        ``ipopt`` (interior point, MUMPS) or ``sqpmethod`` (SQP with CasADi's ``qrqp``).
    hessian
        ``exact`` or ``limited-memory`` (L-BFGS; IPOPT only).
    max_iter
        Iteration limit per solve.
    tol
        Optimality tolerance (IPOPT ``tol``; ``acceptable_tol`` is ten times it). Constraint
        violation is always held to 1e-6 (``constr_viol_tol``).
    start_tol
        Optimality tolerance of a first solve that a later stage solves again from (the
        start of the steady stage, see ``steady_accel``): IPOPT's ``tol`` and
        ``compl_inf_tol``, ``acceptable_tol`` ten times and ``dual_inf_tol`` a thousand
        times it. Its constraints are held to 1e-6 as every solve's; only its optimality is
        left to the re-solve, which starts from its multipliers (benchmarks/README.md gives
        the iterations it saves and how little the plans' costs move).
    max_refinements
        How many times the NLP is tightened and re-solved where the dense check fails.
    verify_dt
        Sampling step of the dense verification, s, in (0, 0.02].
    verify
        Check the plan densely before calling it a success. Switching this off is for
        benchmarks of the bare solve only: an unverified result is never ``success``.
    precheck
        Compare the route's passages with the team's narrowest passable width before solving.
    print_level
        IPOPT's print level (0 silent).
    tube_passes
        How many times a plan whose desired motion passed, but whose PX4-tracked flight is
        predicted to fall short, is solved again with the demands raised by what the tracker
        loses (:mod:`planner.optimise.tube`); 0 switches the tracker tube off. Only the
        NLP's parameters change, not its structure.
    steady_accel
        Where the first solution leaves a drone within ``_STEADY_SPARE_M`` of its required
        clearance (and ``_STEADY_WINDOW_S`` either side), the drones' horizontal acceleration
        is then bounded by what the dog's own motion needs of a rigid team plus this, m/s^2,
        and the NLP solved again (kept only if it solves). A tracker lags a shape that still
        changes in a tight passage (PX4's cascade fed the plain accelerations by about 0.1
        s^2 times the acceleration; the default feed-forward cancels most of that, see
        :func:`planner.simulate.px4.acceleration_setpoint`); a shape held steady there is
        flown as planned. 0 switches it off.
    open_spacing
        Knot spacing, s, where the route is open (see :func:`knots_by_need`): far from every
        obstacle the team keeps its shape and the dog neither turns nor speeds up, so knots
        there only cost solver time. 0 (or anything not above ``problem.knot_spacing``)
        keeps the uniform grid. At most 5 s.
    open_clearance
        How much more than its required clearance every drone of the team in its reference
        shape must keep from the obstacles for the route to count as open there, m.
    first_subsamples
        Points per knot interval of a first, smaller NLP solved before the problem's own
        (``problem.subsamples``); 1 imposes the constraints at the knots only. Its plan is
        kept when its desired motion passes the dense verification, as every plan must (the
        dense check, not the points, decides what is safe), and its predicted PX4-tracked
        flight passes too (the tracker tube, where it runs). Otherwise (it does not
        converge, or between its points the plan breaks a constraint that its refinements
        and tube passes cannot repair) the problem is solved again with its own points, and
        the first try's time and iterations count in the result's. 0, or not below
        ``problem.subsamples``: no first try. Fewer points make a smaller KKT system per
        IPOPT iteration and leave the formation freer between knots.
    first_try_width_ratio
        The first try is made only where every passage of the route is at least this many
        times as wide as the team's narrowest passable width there (``stats["passages"]``'
        ``width_m`` and ``required_m``), >= 1. Nearer the limit the plan needs its
        constraints between the knots: the centred gaps of 1.58 and 1.60 m (1.08 and 1.10
        times the limit) failed their first tries, which doubled their planning calls
        (0.62 -> 1.11 s, 0.54 -> 1.0 s), and what a first try that passes saves there is
        small. A skipped first try is named in ``stats["first_try"]``.
    dense_subsamples
        Points per knot interval of a last try, made only where every solve converged and
        the dense verification alone stopped the plan: between the constraint points the
        plan breaks a constraint (a drone sweeping round a wall's corner: the clearance's
        dip is sharper than the points see) that the refinements cannot repair, since
        raising the demand at the points asks for more room than the passage has there.
        More points see the dip. A weave through a 1.8 m gap in a 0.6 m wall (oracle spare
        0.02 m) was refused with 0.085 m of clearance at the corner against 0.10 m; four
        points per interval pass it. 0, or not above the points that failed: no last try.
        The try is a structure of its own (compiled and cached as every one; the first time
        on a machine built in memory, a few seconds).
    fence_rows
        ``needed``: the flight volume's rows (four per drone at every knot) are left out of
        the NLP where the team's reach around the route keeps inside the volume
        (:func:`fence_implied`), as it does in most scenes: the variable bounds then imply
        them, and they were 12 of the 30 rows per knot of a knots-only NLP. ``always``: kept
        wherever the scene has a volume. The dense verification checks the volume either
        way.
    ipopt
        More IPOPT options by IPOPT's own names, applied last to every solve (they replace the
        planner's own of the same name), e.g. ``{"linear_solver": "ma27", "hsllib":
        "libhsl.so"}`` where HSL is installed (MUMPS is the only linear solver CasADi's wheel
        brings; ``python -m benchmarks.bench_ipopt`` measures a set of options on suite
        cases). Given as a mapping, kept as sorted ``(name, value)`` pairs. Checked on
        construction with a one-variable problem: an unknown name, a bad value or a linear
        solver whose library does not load is a :class:`ConfigError`. The tolerances, the
        iteration limit, the print level and the Hessian have their own fields.
    """

    solver: str = "ipopt"
    hessian: str = "exact"
    max_iter: int = 500
    tol: float = 1e-4
    start_tol: float = 1e-2
    max_refinements: int = 4
    verify_dt: float = 0.02
    verify: bool = True
    precheck: bool = True
    print_level: int = 0
    tube_passes: int = 6
    steady_accel: float = 0.08
    open_spacing: float = 1.5
    open_clearance: float = 0.3
    first_subsamples: int = 1
    first_try_width_ratio: float = 1.15
    dense_subsamples: int = 4
    fence_rows: str = "needed"
    ipopt: Any = ()

    def __post_init__(self) -> None:
        if self.solver not in ("ipopt", "sqpmethod"):
            raise ConfigError(f"unknown solver '{self.solver}', expected ipopt or sqpmethod",
                              field="nlp.solver")
        if self.hessian not in ("exact", "limited-memory"):
            raise ConfigError(f"unknown hessian '{self.hessian}', expected exact or "
                              "limited-memory", field="nlp.hessian")
        for name in ("max_iter", "max_refinements", "print_level", "tube_passes",
                     "first_subsamples", "dense_subsamples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ConfigError(f"expected a non-negative integer, got {v!r}",
                                  field=f"nlp.{name}")
        if self.max_iter < 1:
            raise ConfigError(f"must be >= 1, got {self.max_iter!r}", field="nlp.max_iter")
        for name in ("tol", "start_tol", "verify_dt"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0.0:
                raise ConfigError(f"must be a positive number, got {v!r}", field=f"nlp.{name}")
        number("nlp.steady_accel", self.steady_accel, nonnegative=True, unit="m/s^2")
        number("nlp.open_spacing", self.open_spacing, nonnegative=True, unit="s")
        number("nlp.open_clearance", self.open_clearance, nonnegative=True, unit="m")
        v = self.first_try_width_ratio
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v < 1.0:
            raise ConfigError(f"must be a finite number >= 1, got {v!r}",
                              field="nlp.first_try_width_ratio")
        if self.fence_rows not in ("needed", "always"):
            raise ConfigError(f"unknown fence_rows '{self.fence_rows}', expected needed or "
                              "always", field="nlp.fence_rows")
        if self.open_spacing > 5.0:
            raise ConfigError(f"must be <= 5 s, got {self.open_spacing!r}",
                              field="nlp.open_spacing")
        if self.verify_dt > 0.02:
            raise ConfigError(f"must be <= 0.02 s (dense verification), got {self.verify_dt!r}",
                              field="nlp.verify_dt")
        object.__setattr__(self, "ipopt", _ipopt_extra(self.ipopt, self.solver))


#: IPOPT options that have their own :class:`NLPOptions` field.
_IPOPT_OWN = {"tol": "tol", "acceptable_tol": "tol", "max_iter": "max_iter",
              "print_level": "print_level", "hessian_approximation": "hessian"}


def _ipopt_extra(given: Any, solver: str) -> tuple[tuple[str, Any], ...]:
    """:attr:`NLPOptions.ipopt` as sorted ``(name, value)`` pairs, checked by IPOPT itself
    on a one-variable problem; a :class:`ConfigError` naming ``nlp.ipopt`` otherwise."""
    if given is None:
        return ()
    try:
        pairs = sorted(dict(given).items())
    except (TypeError, ValueError):
        raise ConfigError(f"expected a mapping of IPOPT option names to values, got {given!r}",
                          field="nlp.ipopt") from None
    if pairs and solver != "ipopt":
        raise ConfigError(f"IPOPT options need nlp.solver ipopt, not {solver}",
                          field="nlp.ipopt")
    for name, value in pairs:
        if not isinstance(name, str) or not name:
            raise ConfigError(f"expected an IPOPT option name, got {name!r}", field="nlp.ipopt")
        if name in _IPOPT_OWN:
            raise ConfigError(f"'{name}' has its own option: nlp.{_IPOPT_OWN[name]}",
                              field="nlp.ipopt")
        if isinstance(value, bool) or not isinstance(value, (str, int, float)) \
                or (isinstance(value, float) and not math.isfinite(value)):
            raise ConfigError(f"IPOPT option '{name}' takes a string or a finite number, got "
                              f"{value!r}", field="nlp.ipopt")
    if pairs:
        _check_ipopt(dict(pairs))
    return tuple(pairs)


def _check_ipopt(extra: dict[str, Any]) -> None:
    """Solve ``min x^2`` with IPOPT and ``extra``: a :class:`ConfigError` when IPOPT refuses
    a name or a value, or cannot load what they ask for (a linear solver's library). IPOPT's
    own listing of an option's valid values, printed to the C-level stdout, is kept out of the
    user's terminal."""
    x = ca.SX.sym("x")
    opts = {"print_time": False, "ipopt": dict(extra, print_level=0, sb="yes")}
    try:
        with _c_stdout_silenced():
            solver = ca.nlpsol("ipopt_check", "ipopt", {"x": x, "f": x * x}, opts)
            solver(x0=1.0)
    except RuntimeError as exc:
        why = str(exc).strip().splitlines()[-1].split(": ", 1)[-1]
        raise ConfigError(f"IPOPT refused {extra}: {why}", field="nlp.ipopt") from None
    status = str(solver.stats().get("return_status", ""))
    if status == "Invalid_Option":
        raise ConfigError(f"IPOPT could not use {extra}: most often a linear solver whose "
                          "library did not load (ma27 needs HSL's libhsl; see hsllib)",
                          field="nlp.ipopt")


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """File descriptor 1 sent to the null device for the block (C libraries print there)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                yield
            finally:
                os.dup2(saved, 1)
    finally:
        os.close(saved)


def _geofence(scene: Any) -> np.ndarray:
    """``(xmin, ymin, zmin, xmax, ymax, zmax)`` of the flight volume, m (far away if none)."""
    b = getattr(scene, "bounds", None) if scene is not None else None
    if b is None:
        return np.array([-_FAR, -_FAR, -_FAR, _FAR, _FAR, _FAR])
    lo, hi = b.lower, b.upper
    return np.r_[np.asarray(lo, float).reshape(3), np.asarray(hi, float).reshape(3)]


def fence_implied(problem: PlanningProblem) -> bool:
    """Whether the flight volume's walls can never bind anywhere along ``problem``'s route.

    A drone centre is never farther from the dog than the team's reach, ``max(l1_0, l0)``:
    agent 1 sits at ``l1_0`` in the dog's frame, agents 2 and 3 at ``l2, l3 <= l0`` (variable
    bounds at every point) and interior agents inside their triangle. Where that reach plus
    the rows' inset (:data:`planner.optimise.problem.FENCE_INSET_M`) keeps inside the volume's
    horizontal box at every time of the route (sampled every 0.02 s, each sample's margin less
    the largest step between samples), the variable bounds imply the walls' rows at every
    point, and the NLP leaves them out. ``False`` without a flight volume. The dense
    verification checks the volume either way.
    """
    geo = _geofence(problem.scene)
    if geo[0] <= -_FAR:
        return False
    team = problem.team
    route = problem.route
    t = np.arange(0.0, float(route.duration) + 0.02, 0.02)
    pos = np.asarray(route.sample(t).position, float)[:, :2]
    step = float(np.max(np.linalg.norm(np.diff(pos, axis=0), axis=1))) if t.size > 1 else 0.0
    need = max(team.l1_0, team.l0) + FENCE_INSET_M + step
    margin = np.min(np.c_[pos[:, 0] - geo[0], geo[3] - pos[:, 0], pos[:, 1] - geo[1],
                          geo[4] - pos[:, 1]])
    return bool(margin >= need)


# ----------------------------------------------------------------------------------------------
# the initial guess
# ----------------------------------------------------------------------------------------------
def _blend_window(t: np.ndarray, t_a: float, t_b: float, ramp: float) -> np.ndarray:
    """0 outside ``[t_a - ramp, t_b + ramp]``, 1 on ``[t_a, t_b]``, quintic ramps between."""
    up = np.clip((t - (t_a - ramp)) / ramp, 0.0, 1.0)
    down = np.clip(((t_b + ramp) - t) / ramp, 0.0, 1.0)
    return quintic.smoothstep(np.minimum(up, down))


def initial_guess(problem: PlanningProblem, passages: list[Any] | None = None,
                  model: ClearanceModel | None = None, *,
                  mode: str = "fit") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A route-following start for the NLP: the reference shape, deformed where it collides.

    The reference shape is tried at densely sampled times along the route against the
    distance field; every stretch where it does not clear is a *blocked* stretch. Over each
    one the team takes, with ``mode = "fit"``, the admissible shape closest to the reference
    that fits between the sides of the narrowest passage in the stretch
    (:func:`planner.optimise.limits.widest_fitting_design`), or, with ``mode = "narrowest"`` (or
    when
    no such shape clears the field), the narrowest shape for the dog's offset there
    (:func:`planner.optimise.limits.narrowest_passable_width`). The shape is held over the stretch
    widened by half a second and blended in and out over two seconds. The design variables
    live in the dog's frame, so the guess follows the route by construction.

    Parameters
    ----------
    passages
        :func:`planner.optimise.limits.route_passages` of the route (their sides choose the shape).
    model
        The clearance model of the scene's distance field; ``None`` in free space.

    Returns
    -------
    values, rates, accels
        At the knots, each shape ``(K, 5)``.
    """
    from planner.optimise.limits import narrowest_passable_width, widest_fitting_design

    if mode not in ("fit", "narrowest"):
        raise ConfigError(f"unknown mode '{mode}', expected fit or narrowest",
                          field="initial_guess.mode")
    team = problem.team
    t = problem.t_knots
    init = np.array(problem.initial, dtype=float)
    base = team.reference_design()
    base[4] = init[4]
    values = np.tile(base, (t.size, 1))
    if model is not None and model.field is not None:
        ts = np.arange(problem.t0, problem.tf + 1e-9, 0.05)
        dog = dog_parameters(problem.route.sample(ts))
        need = team.min_obstacle_distance + model.error_bound + problem.limits.clearance_margin

        def clears(design: np.ndarray, mask: np.ndarray) -> np.ndarray:
            d, _ = model.evaluate(drone_xy(team, np.tile(design, (int(mask.sum()), 1)),
                                           dog[mask]))
            return np.min(d, axis=1) >= need

        blocked = ~clears(base, np.ones(ts.size, bool))
        idx = np.flatnonzero(blocked)
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if idx.size else []
        for run in runs:
            t_a, t_b = float(ts[run[0]]) - 0.5, float(ts[run[-1]]) + 0.5
            inside = [p for p in passages or [] if t_a - 1.0 <= p.t <= t_b + 1.0]
            design = None
            hold = (ts >= t_a) & (ts <= t_b)
            if mode == "fit" and inside:
                p = min(inside, key=lambda q: q.width_m)
                fit = widest_fitting_design(team, p.left_m, p.right_m, fixed_theta=False)
                if fit is not None:
                    cand = np.r_[fit[:4], base[4]]
                    if np.all(clears(cand, hold)):
                        design = cand
            if design is None:
                p = min(inside, key=lambda q: q.width_m) if inside else None
                offset = 0.0 if p is None else 0.5 * (p.right_m - p.left_m)
                design = np.r_[np.asarray(narrowest_passable_width(team, offset).design,
                                          float)[:4], base[4]]
            wgt = _blend_window(t, t_a, t_b, 2.0)
            cand = (1.0 - wgt[:, None]) * base + wgt[:, None] * design
            # overlapping stretches: keep the more deformed shape
            more = np.sum(np.abs(cand[:, :4] - base[:4]), axis=1) > \
                np.sum(np.abs(values[:, :4] - base[:4]), axis=1)
            values[more] = cand[more]
    # start at the problem's initial shape, blending into the guess over the first seconds
    w0 = quintic.smoothstep(1.0 - (t - t[0]) / 2.0)
    values = w0[:, None] * init[None, :] + (1.0 - w0[:, None]) * values
    rates = np.gradient(values, t, axis=0)
    accels = np.gradient(rates, t, axis=0)
    rates[[0, -1]] = 0.0
    accels[[0, -1]] = 0.0
    return values, rates, accels


def knots_by_need(problem: PlanningProblem, model: ClearanceModel | None,
                  open_spacing: float, open_clearance: float) -> np.ndarray:
    """Knot times dense where the route needs them and sparse where it is open, s.

    The route is *open* at a time when every drone of the team in its reference shape (the
    shape a plan keeps wherever it fits: its cost pulls it there) is farther from every
    obstacle than its required clearance, the field's error bound and ``open_clearance``
    together, and the dog neither turns nor changes speed (:data:`_BUSY_RATE`). Within
    :data:`_DENSE_PAD_S` of a time that is not open the uniform grid at
    ``problem.knot_spacing`` is kept; each stretch of the grid between two kept knots is
    spanned instead by the fewest equal intervals no longer than ``open_spacing``.

    Parameters
    ----------
    problem
        The problem (its uniform grid, route, team and limits).
    model
        The clearance model of the scene's distance field; ``None`` in free space.
    open_spacing
        Largest knot interval in open stretches, s; not above ``problem.knot_spacing``: the
        uniform grid is returned.
    open_clearance
        Extra distance to every obstacle the reference shape's drones need for open, m.

    Returns
    -------
    Shape ``(K',)``, from ``t0`` to ``tf``; a subset of the uniform grid plus the open
    stretches' knots.
    """
    grid = problem.t_knots
    if open_spacing <= problem.knot_spacing or grid.size < 3:
        return grid
    team, lim = problem.team, problem.limits
    ts = np.arange(problem.t0, problem.tf + 1e-9, 0.05)
    dog = dog_parameters(problem.route.sample(ts))
    busy = (np.abs(dog[:, 8]) > _BUSY_RATE) | (np.abs(dog[:, 9]) > _BUSY_RATE) \
        | (np.hypot(dog[:, 6], dog[:, 7]) > _BUSY_RATE)
    if model is not None and model.field is not None:
        need = team.min_obstacle_distance + lim.clearance_margin + model.error_bound \
            + open_clearance
        shape = np.tile(team.reference_design(), (ts.size, 1))
        d, _ = model.evaluate(drone_xy(team, shape, dog))
        busy |= np.min(d, axis=1) < need
    dense = _distance_to(grid, ts[busy]) <= _DENSE_PAD_S
    dense[[0, -1]] = True
    kept = np.flatnonzero(dense)
    out = [grid[kept[0]]]
    for a, b in zip(kept[:-1], kept[1:], strict=True):
        if b - a > 1:  # an open stretch between two kept knots
            n = int(math.ceil((grid[b] - grid[a]) / open_spacing - 1e-9))
            out.extend(np.linspace(grid[a], grid[b], n + 1)[1:-1])
        out.append(grid[b])
    return np.asarray(out)


def _distance_to(times: np.ndarray, marks: np.ndarray) -> np.ndarray:
    """Distance from each of ``times`` to the nearest of the increasing ``marks``, s
    (infinite where there are none), shape of ``times``."""
    if not marks.size:
        return np.full(times.shape, np.inf)
    j = np.searchsorted(marks, times)
    before = marks[np.maximum(j - 1, 0)]
    after = marks[np.minimum(j, marks.size - 1)]
    return np.minimum(np.abs(times - before), np.abs(times - after))


# ----------------------------------------------------------------------------------------------
# the obstacle model
# ----------------------------------------------------------------------------------------------
class ClearanceModel:
    """Values and gradients of a distance field, for the NLP's local obstacle model.

    Holds the field's node values and their central-difference gradients; evaluates all three
    bilinearly, so the model's gradient varies smoothly where the field bends.

    Parameters
    ----------
    field_
        A :class:`environments.distance_field.DistanceField2D` (``xs``, ``ys``, ``values``,
        ``error_bound``), or ``None`` for free space.
    """

    def __init__(self, field_: Any) -> None:
        self.field = field_
        if field_ is None:
            return
        xs, ys, v = np.asarray(field_.xs), np.asarray(field_.ys), np.asarray(field_.values)
        gx, gy = np.gradient(v, xs, ys, edge_order=2)
        n = np.stack([v, gx, gy], axis=-1)  # (nx, ny, 3) node data
        n00, n10, n01, n11 = n[:-1, :-1], n[1:, :-1], n[:-1, 1:], n[1:, 1:]
        # per cell, the bilinear form a + b tx + c ty + d tx ty of each of the three
        self._cells = np.stack([n00, n10 - n00, n01 - n00, n11 - n10 - n01 + n00],
                               axis=2).reshape(-1, 4, 3)
        self._xs, self._ys = xs, ys
        self.error_bound = float(getattr(field_, "error_bound", 0.0))

    def evaluate(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (m) and gradient at points ``xy`` of shape ``(..., 2)``.

        Returns shapes ``(...)`` and ``(..., 2)``; in free space a large distance and a zero
        gradient.
        """
        xy = np.asarray(xy, float)
        if self.field is None:
            return np.full(xy.shape[:-1], 1.0e3), np.zeros(xy.shape)
        # Plain array indexing rather than SciPy's RegularGridInterpolator (the same
        # numbers): its import is 0.7 s of a plain run and its set-up per call costs more
        # than the arithmetic on the few hundred points the SCP and the MPC evaluate.
        pts = xy.reshape(-1, 2)
        xs, ys = self._xs, self._ys
        i = np.clip(np.searchsorted(xs, pts[:, 0]) - 1, 0, xs.size - 2)
        j = np.clip(np.searchsorted(ys, pts[:, 1]) - 1, 0, ys.size - 2)
        # beyond the grid tx, ty leave [0, 1]: the edge cell's form is extended linearly
        tx = ((pts[:, 0] - xs[i]) / (xs[i + 1] - xs[i]))[:, None]
        ty = ((pts[:, 1] - ys[j]) / (ys[j + 1] - ys[j]))[:, None]
        c = self._cells[i * (ys.size - 1) + j]
        out = (c[:, 0] + tx * (c[:, 1] + ty * c[:, 3]) + ty * c[:, 2]).reshape(
            *xy.shape[:-1], 3)
        return out[..., 0], out[..., 1:]

    def linearise(self, xy: np.ndarray, required: np.ndarray,
                  at: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """``(c0, cx, cy)`` of ``d(x0) + grad . (x - x0) - required >= 0`` at each point.

        Parameters
        ----------
        xy
            Drone positions, shape ``(P, N, 2)``, m.
        required
            Least distance of a drone centre from an obstacle as the field measures it, per
            point, shape ``(P,)``, or per point and drone, ``(P, N)``, m.
        at
            :meth:`evaluate` of ``xy`` when the caller has it already (the demand may depend
            on it), so the field is not interpolated twice.

        Returns
        -------
        Shape ``(P, N, 3)``.
        """
        d, g = self.evaluate(xy) if at is None else at
        norm = np.linalg.norm(g, axis=-1, keepdims=True)
        # The true field is 1-Lipschitz; interpolated gradients inside cells can be shorter
        # than 1 near ridges. Keep the direction, cap the length at 1.
        g = np.where(norm > 1.0, g / np.maximum(norm, 1e-12), g)
        req = np.asarray(required, float)
        c0 = d - np.sum(g * xy, axis=-1) - (req[:, None] if req.ndim == 1 else req)
        return np.concatenate([c0[..., None], g], axis=-1)


def drone_xy(team: Team, values: np.ndarray, dog: np.ndarray) -> np.ndarray:
    """Global ``(x, y)`` of every drone at the points, shape ``(P, N, 2)``.

    Parameters
    ----------
    values
        Design variables at the points, shape ``(P, 5)``.
    dog
        :func:`dog_parameters` at the same points, shape ``(P, 10)``.
    """
    from planner.model.formation import local_positions

    s = local_positions(team, values[:, :4])
    c, sn = dog[:, 2:3], dog[:, 3:4]
    gx = dog[:, 0:1] + c * s[..., 0] - sn * s[..., 1]
    gy = dog[:, 1:2] + sn * s[..., 0] + c * s[..., 1]
    return np.stack([gx, gy], axis=-1)


# ----------------------------------------------------------------------------------------------
# the planner
# ----------------------------------------------------------------------------------------------
@dataclass
class _Attempt:
    name: str
    status: str
    iterations: int
    time_s: float
    objective: float
    max_violation: float
    model_error_m: float = 0.0
    verified: bool | None = None
    violations: int | None = None


@dataclass
class Workspace:
    """Everything one solve of one problem needs besides the decision vector.

    Built by :meth:`NLPPlanner.work`; the per-point demands (``required``, ``speed``,
    ``accel``, ``shape_margin``, ``lambda_margin``, shape ``(P,)``) may be raised in place
    between solves, and the variable bounds are changed through :meth:`fix_knot`.
    """

    problem: PlanningProblem
    tr: Transcription
    model: ClearanceModel
    #: Knot interval lengths, s, shape ``(K - 1,)``.
    h: np.ndarray
    dog: np.ndarray
    geofence: np.ndarray
    required: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    shape_margin: np.ndarray
    lambda_margin: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    #: How far inside the flight volume's sides (x, y) the knots keep every drone's centre, m.
    fence_inset: float = FENCE_INSET_M
    #: Decision vectors of every solve so far, for the worst constraint of a failure.
    iterates: list[np.ndarray] = field(default_factory=list)

    def params(self, x: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """Parameters with the obstacle model linearised at the drones' positions under ``x``.

        ``scale`` multiplies the required clearance (the homotopy's relaxation).
        """
        values = self.tr.point_values(x, self.problem.team.z_d)[0]
        xy = drone_xy(self.problem.team, values, self.dog)
        d, g = self.model.evaluate(xy)
        cm = self.model.linearise(xy, self.drone_required(d, scale), at=(d, g))
        return self.tr.parameters(self.h, self.problem.team.reference_design(), self.dog,
                                  self.speed, self.accel, self.shape_margin, self.lambda_margin,
                                  cm, self.inset_geofence)

    @property
    def inset_geofence(self) -> np.ndarray:
        """The flight volume the fence rows hold the knots' centres in: ``geofence``
        ``(xmin, ymin, zmin, xmax, ymax, zmax)`` with its sides inset by :attr:`fence_inset`,
        m (its floor and ceiling as they are: their rows keep a drone's radius)."""
        m = float(self.fence_inset)
        return np.asarray(self.geofence, float) + np.array([m, m, 0.0, -m, -m, 0.0])

    def clearance_shortfall(self, x: np.ndarray) -> float:
        """Largest amount, m, by which the field (not the model) misses the requirement."""
        return self.shortfall_of(self.tr.point_values(x, self.problem.team.z_d)[0])

    def shortfall_of(self, values: np.ndarray) -> float:
        """:meth:`clearance_shortfall` of design values at the points, shape ``(P, 5)``, m."""
        if self.model.field is None:
            return 0.0
        d, _ = self.model.evaluate(drone_xy(self.problem.team, values, self.dog))
        return float(max(0.0, np.max(self.drone_required(d) - d)))

    def drone_required(self, d: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """Least field distance demanded of each drone's centre, m, shape ``(P, N)``.

        ``d`` is the field's distance of each drone at the points, ``(P, N)``, m; ``scale``
        the homotopy's relaxation. Agent 1 sits at ``(l1_0, 0)`` in the dog's frame, so no
        design moves it across the plane: the route alone places it. Demanding of it a margin
        the route does not give (a re-plan's grown ``clearance_margin`` at a sharp corner) only
        keeps its slack above zero, and the obstacle model never settles. Its demand is
        therefore what the route gives it, between the bare requirement
        (``min_obstacle_distance``, below which no plan exists) and everyone's; the dense
        verification still checks it like every drone.
        """
        req = np.repeat((self.required * scale)[:, None], d.shape[1], axis=1)
        floor = self.problem.team.min_obstacle_distance * scale
        req[:, 0] = np.minimum(req[:, 0], np.maximum(d[:, 0], floor))
        return req

    def fix_knot(self, k: int, values: np.ndarray | None = None,
                 rates: np.ndarray | None = None, accels: np.ndarray | None = None) -> None:
        """Pin knot ``k``'s design values, rates and/or accelerations (shape ``(5,)`` or
        ``(n_design,)`` each; ``None`` leaves that part free) for the next solves."""
        nd = self.tr.n_design
        base = 3 * nd * (int(k) % self.tr.n_knots)
        for part, arr in enumerate((values, rates, accels)):
            if arr is not None:
                sl = slice(base + part * nd, base + (part + 1) * nd)
                self.lbx[sl] = self.ubx[sl] = np.asarray(arr, float).reshape(-1)[:nd]

    def knot_bounds(self, k: int) -> np.ndarray:
        """Lower bounds of knot ``k``'s ``3 n_design`` numbers (the pinned state, where
        pinned), a copy."""
        nd = self.tr.n_design
        base = 3 * nd * (int(k) % self.tr.n_knots)
        return self.lbx[base:base + 3 * nd].copy()


@dataclass
class NLPPlanner:
    """Plans the formation by solving the transcribed NLP and verifying the result.

    Transcriptions are cached on the instance per problem structure (team, knot count, points
    per interval, design count, limits, weights, options); nothing scene-specific is in them,
    so every scene and route with the same knot count reuses one build.

    Attributes
    ----------
    options
        How to solve and check.
    max_cached
        Transcriptions kept (the oldest dropped first).
    scp_iterations
        Most re-linearisations of the obstacle model per solve.
    scp_tol
        Converged when the field misses the requirement by at most this and the drones moved
        less than ten times this since the last linearisation, m.
    scp_gain
        Also converged when the field meets the requirement and the last re-linearisation
        lowered the cost by less than this fraction (on the paper's mixed mission the fourth
        pass of four changed the cost by -0.6 % for 8 % of the planning time).
    solver_cache
        Where compiled solvers are kept (:mod:`planner.optimise.solver_cache`); ``None``
        builds every solver in memory.
    knot_buckets
        Knot-count buckets per doubling (:func:`knot_bucket`): a plan is solved by the
        solver of its bucket, padded with knots that do not touch it, so a new mission length
        reuses a compiled solver instead of compiling its own. ``None`` (default): 8 per
        doubling where solvers are compiled (at most 12.5 % more knots), exact knot counts
        where they are built in memory (nothing to reuse there) or inlined; ``0``: never;
        a positive number: always, with that many.
    """

    options: NLPOptions = field(default_factory=NLPOptions)
    max_cached: int = 8
    scp_iterations: int = 8
    scp_tol: float = 0.002
    scp_gain: float = 0.02
    solver_cache: SolverCache | None = field(default_factory=SolverCache.from_environment)
    knot_buckets: int | None = None
    _cache: dict[_Structure, Transcription] = field(default_factory=dict, repr=False)
    _pieces: dict[Any, Any] = field(default_factory=dict, repr=False)

    # -- pieces that MPC reuses ------------------------------------------------------------------
    def distance_field(self, problem: PlanningProblem, region: tuple[float, ...] | None = None
                       ) -> Any:
        """The scene's distance field at the team's altitude over the route's reach, or None."""
        if problem.scene is None:
            return None
        if region is None:
            region = route_region(problem)
        return problem.scene.distance_field(problem.team.z_d, region=region,
                                            resolution=problem.field_resolution)

    def transcription(self, problem: PlanningProblem) -> Transcription:
        """The (cached) transcription of ``problem``'s structure; with
        :attr:`NLPOptions.fence_rows` ``needed``, without the flight volume's rows where
        :func:`fence_implied` says they cannot bind."""
        fence = bool(_geofence(problem.scene)[0] > -_FAR)
        if fence and self.options.fence_rows == "needed":
            fence = not fence_implied(problem)
        key = _Structure(team=problem.team, n_knots=problem.n_knots,
                         subsamples=problem.subsamples, n_design=problem.n_design,
                         limits=problem.limits, weights=problem.weights, options=self.options,
                         fence=fence)
        bucket = knot_bucket(problem.n_knots, self._buckets_per_doubling(problem))
        inner = None
        if bucket != problem.n_knots:
            inner = self._cached(replace(key, n_knots=bucket), None)
        return self._cached(key, inner)

    def _cached(self, key: _Structure, padded: Transcription | None) -> Transcription:
        """The transcription of ``key`` from the instance's cache, built on a miss (solved
        through ``padded`` when given, which then holds the compiled solver)."""
        hit = self._cache.pop(key, None)
        if hit is None or (padded is not None and (hit._padding is None
                                                   or hit._padding.inner is not padded)):
            hit = Transcription(key.team, key.n_knots, key.subsamples, key.n_design,
                                key.limits, key.weights, self.options, key.fence,
                                cache=self.solver_cache if padded is None else None,
                                padded=padded, pieces=self._pieces)
        self._cache[key] = hit
        while len(self._cache) > self.max_cached:
            self._cache.pop(next(iter(self._cache)))
        while len(self._pieces) > self.max_cached:
            self._pieces.pop(next(iter(self._pieces)))
        return hit

    def _buckets_per_doubling(self, problem: PlanningProblem) -> int:
        """Knot buckets per doubling for ``problem`` (see ``knot_buckets``; 0: exact)."""
        if self.knot_buckets is not None:
            return int(self.knot_buckets)
        cache = self.solver_cache
        if inlined(problem.t_points.size) or cache is None or not cache.enabled \
                or cache.compiler_command() is None:
            return 0
        return 8

    def work(self, problem: PlanningProblem, tr: Transcription, model: ClearanceModel,
             dog: Any | None = None) -> Workspace:
        """Default per-point data of ``problem`` for transcription ``tr``."""
        team, lim = problem.team, problem.limits
        tp = problem.t_points
        if dog is None:
            dog = problem.route.sample(tp)
        # The field's stated error bound (resolution / sqrt 2) is a worst case for curved
        # boundaries; along flat walls bilinear interpolation is exact. The NLP therefore
        # demands only a small margin and the dense FCL check decides; where it finds a
        # shortfall the requirement is raised there by that much (see _tighten).
        P = tp.size
        lbx, ubx = tr.lbx.copy(), tr.ubx.copy()
        return Workspace(problem=problem, tr=tr, model=model,
                     h=problem.knot_intervals,
                     dog=dog_parameters(dog), geofence=_geofence(problem.scene),
                     required=np.full(P, team.min_obstacle_distance + lim.clearance_margin),
                     speed=np.full(P, team.v_max * lim.speed_fraction),
                     accel=np.full(P, team.a_max * lim.speed_fraction),
                     shape_margin=np.full(P, lim.margin),
                     lambda_margin=np.full(P, lim.lambda_margin), lbx=lbx, ubx=ubx)

    def scp(self, wk: Workspace, x0: np.ndarray, attempts: list[_Attempt], name: str, *,
            scale: float = 1.0, warm: SolveResult | None = None,
            iterations: int | None = None, until_feasible: bool = False) -> SolveResult:
        """Solve with the obstacle model re-linearised until it agrees with the field.

        With ``until_feasible`` the first solve that clears the field (within ``scp_tol``) is
        returned without the passes that would only lower the cost: for a start that a later
        stage solves again from.

        Returns the last solve (``success`` False if a solve failed or the model did not
        converge within ``iterations``; ``model_agrees`` says which).
        """
        x = x0
        res: SolveResult | None = None
        n = self.scp_iterations if iterations is None else iterations
        prev_f = math.inf
        for it in range(max(1, n)):
            xy_before = self._xy(wk, x)
            # a start that a later stage solves again needs feasibility, not optimality
            res = wk.tr.run(x, wk.params(x, scale), wk.lbx, wk.ubx,
                            None if warm is None else warm.lam_x,
                            None if warm is None else warm.lam_g, start=until_feasible)
            wk.iterates.append(res.x)
            short = wk.clearance_shortfall(res.x) if scale >= 1.0 else 0.0
            moved = float(np.max(np.linalg.norm(self._xy(wk, res.x) - xy_before, axis=-1)))
            attempts.append(_Attempt(f"{name}-{it + 1}", res.status, res.iterations,
                                     res.time_s, res.f, res.max_violation, short))
            if not res.solved:
                return res
            x = res.x
            warm = res
            small_gain = it > 0 and prev_f - res.f <= self.scp_gain * abs(prev_f)
            prev_f = res.f
            # in free space the model is exact: nothing to re-linearise
            if short <= self.scp_tol and (moved <= 10.0 * self.scp_tol or small_gain
                                          or wk.model.field is None or until_feasible):
                return replace(res, model_agrees=True)
            if it >= 2 and short > self.scp_tol and moved <= 10.0 * self.scp_tol:
                break  # stalled with a shortfall: the model agrees, the shape cannot fit
        return replace(res, model_agrees=wk.clearance_shortfall(x) <= self.scp_tol)

    @staticmethod
    def _xy(wk: Workspace, x: np.ndarray) -> np.ndarray:
        values = wk.tr.point_values(x, wk.problem.team.z_d)[0]
        return drone_xy(wk.problem.team, values, wk.dog)

    # -- solve -----------------------------------------------------------------------------------
    @staticmethod
    def _passages(problem: PlanningProblem, stats: dict[str, Any],
                  passages: list[Any] | None = None) -> list[Any]:
        """The route's passages near the planned interval (their widths and the team's
        narrowest passable width; ``passages`` when already found), recorded in ``stats``;
        none in free space."""
        if problem.scene is None:
            return []
        from planner.optimise.limits import mission_passages

        t_pre = time.perf_counter()
        if passages is None:
            passages = mission_passages(problem)
        stats["precheck_time_s"] = time.perf_counter() - t_pre
        stats["passages"] = [{"t": p.t, "x": p.x, "y": p.y, "width_m": p.width_m,
                              "required_m": p.required_m, "passable": p.passable}
                             for p in passages]
        return passages

    def _first_solution(self, problem: PlanningProblem, wk: Workspace, passages: list[Any],
                        model: ClearanceModel, attempts: list[_Attempt], ends: Any,
                        stats: dict[str, Any]) -> tuple[SolveResult | None, Any]:
        """A first solution that meets the obstacle model, from the guess that fits the
        passages, else the narrowest, else the shape search's path (first where the plan
        starts or ends in a chosen shape); each directly, else by a homotopy on the clearance
        (solved relaxed, then tightened back to the requirement).

        Where the shape search was left out (both ends fit), it runs only when the first two
        starts fail. Returns the solution (``None`` if none solves) and the end shapes, whose
        ``reason`` is then the search's refusal if it found none.
        """
        from planner.optimise.ends import search_guess

        tried: list[np.ndarray] = []
        # the steady stage solves again from this start where the shape is tight, and
        # :meth:`_steady` finishes the passes where it is not
        early = self._steadies(wk)
        modes = ["fit", "narrowest", "search"]
        if ends.path is not None and (ends.start_chosen or ends.end_chosen):
            modes = ["search", "fit", "narrowest"]
        for mode in modes:
            if mode == "search" and not ends.searched:
                ends = self._ends(problem, model.field, stats, search=True)
                if ends.reason:
                    return None, ends
            if mode == "search" and ends.path is None:
                continue
            guess = search_guess(problem, ends) if mode == "search" else \
                initial_guess(problem, passages, model, mode=mode)
            x0 = wk.tr.pack(*guess, wk.h)
            # the same start would only repeat the same solves (fit = narrowest where the
            # fitting shape is the narrowest one)
            if any(np.allclose(x0, x) for x in tried):
                continue
            tried.append(x0)
            r = self.scp(wk, x0, attempts, f"guess-{mode}", until_feasible=early)
            if r.success:
                return r, ends
            x_h = x0
            for frac in (0.5, 0.8, 1.0):
                r = self.scp(wk, x_h, attempts, f"homotopy-{mode}-{frac:.1f}", scale=frac,
                             until_feasible=early)
                if not r.success:
                    break
                x_h = r.x
            else:
                return r, ends
        return None, ends

    def _steadies(self, wk: Workspace) -> bool:
        """Whether :meth:`_steady` solves the first solution again (obstacles and a steady
        acceleration limit)."""
        return self.options.steady_accel > 0.0 and wk.model.field is not None

    def _steady(self, wk: Workspace, sol: SolveResult, attempts: list[_Attempt],
                stats: dict[str, Any]) -> SolveResult:
        """The first solution re-solved with the shape held steady where it is tight (see
        :attr:`NLPOptions.steady_accel`). Where nothing is tight or that re-solve fails (the
        acceleration limits are then restored), the first solution's remaining passes (it
        stopped at its first feasible one), or ``sol`` itself if they fail."""
        a_low = self.options.steady_accel
        if not self._steadies(wk):
            return sol
        team, tp = wk.problem.team, wk.problem.t_points
        d, _ = wk.model.evaluate(self._xy(wk, sol.x))
        tight = tp[np.min(d, axis=1) - wk.required <= _STEADY_SPARE_M]
        if tight.size:
            near = _distance_to(tp, tight) <= _STEADY_WINDOW_S
            # a rigid team's acceleration in G: the dog's own, its turning's centripetal and
            # angular terms at the team's reach; only the shape's own change is held down
            reach = max(team.l1_0, team.l0)
            rigid = np.linalg.norm(wk.dog[:, 6:8], axis=1) \
                + (np.abs(wk.dog[:, 9]) + wk.dog[:, 8] ** 2) * reach
            saved = wk.accel.copy()
            wk.accel[near] = np.minimum(wk.accel[near], rigid[near] + a_low)
            r = self.scp(wk, sol.x, attempts, "steady", warm=sol)
            stats["steady"] = {"points": int(near.sum()), "solved": bool(r.success)}
            if r.success:
                return r
            wk.accel[:] = saved
        # the first solution stopped at its first feasible pass: finish its passes
        r = self.scp(wk, sol.x, attempts, "polish", warm=sol)
        return r if r.success else sol

    @staticmethod
    def _ends(problem: PlanningProblem, field_: Any, stats: dict[str, Any], *,
              search: bool = False) -> Any:
        """:func:`planner.optimise.ends.choose_ends`, timed and described in ``stats``
        (``shape_search_time_s`` adds up both calls where the search ran later)."""
        from planner.optimise.ends import choose_ends

        t_s = time.perf_counter()
        ends = choose_ends(problem, field_, search=search)
        stats["shape_search_time_s"] = stats.get("shape_search_time_s", 0.0) \
            + time.perf_counter() - t_s
        stats["shape_searched"] = ends.searched
        stats.update(ends.describe())
        return ends

    def _refine(self, problem: PlanningProblem, wk: Workspace, sol: SolveResult,
                attempts: list[_Attempt], stats: dict[str, Any]) -> tuple[Any, ...]:
        """Verify the smoothed plan densely and solve again with raised demands where it
        fails; then, while its predicted PX4-tracked flight falls short, raise the demands by
        the tracker's losses (the tracker tube) and solve again. The last plan whose desired
        motion passed is kept when a later solve fails.

        Returns ``(sol, plan, values, report, verified)``.
        """
        from planner.optimise import tube

        team, tr = problem.team, wk.tr
        values, rates, accels = tr.unpack(sol.x, team.z_d)
        refinements = passes = 0
        best: tuple[Any, ...] | None = None
        while True:
            plan = _smoothed(problem.t_knots, values, rates, accels)
            if not self.options.verify:
                return sol, plan, values, None, False
            t_v = time.perf_counter()
            report = _verify(problem, plan, self.options.verify_dt)
            stats["verify_time_s"] = stats.get("verify_time_s", 0.0) + time.perf_counter() - t_v
            attempts[-1].verified = bool(report.ok)
            attempts[-1].violations = len(report.violations)
            if report.ok:
                best = (sol, plan, values, report, True)
                if self.options.tube_passes == 0:
                    break
                t_v = time.perf_counter()
                check = tube.check_tracked(problem, plan, self.options.verify_dt)
                stats["tube_time_s"] = stats.get("tube_time_s", 0.0) + time.perf_counter() - t_v
                stats["tracker_tube"] = dict(check.describe(), passes=passes)
                if check.ok or passes >= self.options.tube_passes:
                    break
                passes += 1
                r = tube.tube_pass(problem, wk, check, lambda name, s=sol: self.scp(
                    wk, s.x, attempts, name, warm=s), f"tube-{passes}")
                if r is None:
                    break
            else:
                if refinements >= self.options.max_refinements \
                        or not _tighten(problem, report, wk):
                    break
                refinements += 1
                r = self.scp(wk, sol.x, attempts, f"refine-{refinements}", warm=sol)
                if not r.success:
                    break
            sol = r
            values, rates, accels = tr.unpack(sol.x, team.z_d)
        return best if best is not None else (sol, plan, values, report, False)

    def solve(self, problem: PlanningProblem) -> PlanResult:
        """Plan, verify, refine; see the module docstring. With
        :attr:`NLPOptions.first_subsamples` below ``problem.subsamples``, first with that
        many points per interval, then, only if that finds no verified plan, with the
        problem's own; and where every solve of that converged but the dense verification
        refused the plan, last with :attr:`NLPOptions.dense_subsamples` points.

        Returns
        -------
        PlanResult
            ``success`` only for a densely verified plan; ``infeasible`` with a located reason
            when a passage is narrower than the team can pass or no verified plan was found;
            ``failed`` when the solver broke down in free space. ``stats["subsamples"]`` is
            the points per interval of the NLP that made the result; ``stats["first_try"]``
            what the first try found where it was not kept; ``stats["dense_try"]`` what the
            last try with :attr:`NLPOptions.dense_subsamples` points found, where it was made
            (its time and iterations count in the result's either way).
        """
        from planner.optimise.limits import mission_passages

        passages = mission_passages(problem)
        result = self._solve_tries(problem, passages)
        dense = int(self.options.dense_subsamples)
        if result.success or not result.stats.get("dense_failed") \
                or dense <= int(result.stats.get("subsamples", problem.subsamples)):
            return result
        t_all = time.perf_counter()
        retried = self._solve(replace(problem, subsamples=dense), passages)
        kept = retried if retried.success else result
        stats = dict(kept.stats, dense_try=_try_summary(dense, retried))
        if retried.success and "first_try" in result.stats:
            stats["first_try"] = result.stats["first_try"]
        stats["total_time_s"] = float(result.stats.get("total_time_s", 0.0)) \
            + time.perf_counter() - t_all
        return replace(kept, solve_time_s=result.solve_time_s + retried.solve_time_s,
                       iterations=result.iterations + retried.iterations, stats=stats)

    def _solve_tries(self, problem: PlanningProblem, passages: list[Any]) -> PlanResult:
        """:meth:`solve` without its last, denser try: the first try with fewer points per
        interval (where it is made) and the problem's own."""
        first = _first_try_points(self.options, problem)
        if not first:
            return self._solve(problem, passages)
        t_all = time.perf_counter()
        ratio = float(self.options.first_try_width_ratio)
        near = [p for p in passages if p.width_m < ratio * p.required_m]
        if near:
            p = min(near, key=lambda q: q.width_m / q.required_m)
            result = self._solve(problem, passages)
            result.stats["first_try"] = {
                "subsamples": first, "status": "skipped",
                "reason": f"the passage at x = {p.x:.2f} m, y = {p.y:.2f} m is {p.width_m:.2f} m "
                          f"wide, under {ratio:g} x the {p.required_m:.2f} m this team needs"}
            return result
        tried = self._solve(replace(problem, subsamples=first), passages)
        tracked = tried.stats.get("tracker_tube", {}).get("predicted_ok", True)
        if (tried.success and tracked) or tried.stats.get("refused"):
            # a verified plan, or a refusal that more points would not change (the passage
            # check, the shape search finding no shapes)
            return tried
        result = self._solve(problem, passages)
        stats = dict(result.stats, first_try=_try_summary(first, tried),
                     total_time_s=time.perf_counter() - t_all)
        return replace(result, solve_time_s=result.solve_time_s + tried.solve_time_s,
                       iterations=result.iterations + tried.iterations, stats=stats)

    def _solve(self, problem: PlanningProblem, passages: list[Any] | None = None
               ) -> PlanResult:
        """:meth:`solve` with the problem's own points per interval (no first try); the
        route's ``passages`` when already found."""
        t_all = time.perf_counter()
        team = problem.team
        stats: dict[str, Any] = {"solver": self.options.solver, "hessian": self.options.hessian,
                                 "subsamples": problem.subsamples}
        passages = self._passages(problem, stats, passages)
        if self.options.precheck:
            from planner.optimise.limits import mission_refusal

            why = mission_refusal(problem, passages)
            if why:
                return _refusal(problem, why, stats, t_all)
        t_b = time.perf_counter()
        field_ = self.distance_field(problem)
        model = ClearanceModel(field_)
        stats["field_time_s"] = time.perf_counter() - t_b
        if problem.knot_times is None:
            knots = knots_by_need(problem, model, self.options.open_spacing,
                                  self.options.open_clearance)
            if knots.size < problem.n_knots:
                stats["uniform_knots"] = problem.n_knots
                problem = replace(problem, knot_times=tuple(knots))
        stats["knots"] = problem.n_knots
        t_b = time.perf_counter()
        tr = self.transcription(problem)
        stats["build_time_s"] = time.perf_counter() - t_b
        stats["n_variables"], stats["n_constraints"] = tr.n_x, tr.n_g
        # whether the flight volume's rows are in the NLP (see NLPOptions.fence_rows)
        stats["fence_rows"] = tr.fence
        ends = self._ends(problem, field_, stats)
        if ends.reason:
            return _refusal(problem, ends.reason, stats, t_all)
        problem = replace(problem, initial=ends.start)
        wk = self.work(problem, tr, model)
        # start at the given (or chosen) shape at rest; end at rest (the plan holds after tf),
        # in the pinned shape if there is one
        wk.fix_knot(0, ends.start, np.zeros(5), np.zeros(5))
        wk.fix_knot(-1, ends.end, np.zeros(5), np.zeros(5))
        _ease_the_start(wk, ends.start)
        attempts: list[_Attempt] = []

        sol, ends = self._first_solution(problem, wk, passages, model, attempts, ends, stats)

        def finish(**kw: Any) -> PlanResult:
            stats["attempts"] = [a.__dict__ for a in attempts]
            stats["total_time_s"] = time.perf_counter() - t_all
            return PlanResult(planner="nlp", t_knots=problem.t_knots,
                              solve_time_s=float(sum(a.time_s for a in attempts)),
                              iterations=int(sum(a.iterations for a in attempts)), stats=stats,
                              **kw)

        if ends.reason:
            # the shape search, run once the NLP's own starts failed, found no shapes
            stats["refused"] = True
            return finish(success=False, status="infeasible", plan=None,
                          knots=np.zeros((0, 5)), reason=ends.reason)
        if sol is None:
            worst = _worst_of(wk)
            return finish(success=False, status="infeasible", plan=None,
                          knots=np.zeros((0, 5)), worst_constraint=worst.to_dict(),
                          reason=_no_convergence_reason(attempts, worst))

        sol = self._steady(wk, sol, attempts, stats)
        values, rates, accels = tr.unpack(sol.x, team.z_d)
        stats.update(ends.describe(values[-1]))
        sol, plan, values, report, verified = self._refine(problem, wk, sol, attempts, stats)

        stats["return_status"] = sol.status
        stats["objective"] = sol.f
        if report is not None:
            stats["verification"] = _report_summary(report)
        if verified:
            return finish(success=True, status="ok", plan=plan, knots=values)
        if not self.options.verify:
            return finish(success=False, status="failed", plan=plan, knots=values,
                          reason="verification was switched off; the plan is unverified")
        # every solve converged: the dense check between the points alone refused the plan
        stats["dense_failed"] = True
        return finish(success=False, status="infeasible", plan=None, knots=values,
                      reason="no plan passed the dense verification: "
                             + _first_violation(report))


def _try_summary(subsamples: int, tried: PlanResult) -> dict[str, Any]:
    """``stats["first_try"]`` or ``stats["dense_try"]``: what a try with ``subsamples`` points
    per interval found (its status, reason, iterations and times)."""
    return {"subsamples": subsamples, "status": tried.status, "reason": tried.reason,
            "iterations": tried.iterations, "solve_time_s": tried.solve_time_s,
            "total_time_s": tried.stats.get("total_time_s")}


def _first_try_points(options: NLPOptions, problem: PlanningProblem) -> int:
    """Points per interval of the first try (:attr:`NLPOptions.first_subsamples`), or 0 where
    there is none (not below the problem's own)."""
    first = int(options.first_subsamples)
    return first if 0 < first < problem.subsamples else 0


def _refusal(problem: PlanningProblem, reason: str, stats: dict[str, Any],
             t_all: float) -> PlanResult:
    """The refusal before any solve: no plan exists, for ``reason`` (a place and a cause)."""
    stats["total_time_s"] = time.perf_counter() - t_all
    stats["refused"] = True
    return PlanResult(success=False, status="infeasible", planner="nlp", plan=None,
                      t_knots=problem.t_knots, knots=np.zeros((0, 5)), solve_time_s=0.0,
                      iterations=0, reason=reason, stats=stats)


def solve(problem: PlanningProblem, options: NLPOptions | None = None,
          planner: NLPPlanner | None = None) -> PlanResult:
    """Plan ``problem`` with the NLP (a fresh :class:`NLPPlanner` unless one is given)."""
    if planner is None:
        planner = NLPPlanner(options or NLPOptions())
    elif options is not None and options != planner.options:
        raise ConfigError("give either options or a planner, not a planner with other options",
                          field="nlp.options")
    return planner.solve(problem)


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def route_region(problem: PlanningProblem, pad: float | None = None) -> tuple[float, ...]:
    """Region the distance field must cover: the route's box grown by the team's reach, m."""
    t = np.linspace(problem.t0, problem.tf, max(50, int(problem.horizon / 0.1)))
    pos = problem.route.sample(t).position
    team = problem.team
    if pad is None:
        pad = max(team.l1_0, team.l0) + team.min_obstacle_distance + 1.0
    return (float(pos[:, 0].min() - pad), float(pos[:, 1].min() - pad),
            float(pos[:, 0].max() + pad), float(pos[:, 1].max() + pad))


def _smoothed(t_knots: np.ndarray, values: np.ndarray, rates: np.ndarray,
              accels: np.ndarray) -> Any:
    from planner.model.smoothing import SmoothedPlan

    return SmoothedPlan.from_knots(t_knots, values, rates=rates, accels=accels)


def _verify(problem: PlanningProblem, plan: Any, dt: float) -> Any:
    """The dense check of ``plan``'s desired motion, its smallest clearance exact (for the
    result's stats). Checked once per plan of the loop: its report is the result's. (A
    bound of the clearance where it is clear of the limit, then a second, exact check of the
    kept plan, cost 11 + 12 ms on the 2.1 m gap and 34 + 45 ms on the depot's route, against
    12 and 45 ms for one exact check.)"""
    from planner.model.smoothing import desired_trajectory
    from planner.verification.checks import verify_desired

    desired = desired_trajectory(problem.team, plan, problem.route, dt=dt)
    return verify_desired(problem.team, problem.scene, desired, exact_minimum=True)


def _ease_the_start(wk: Workspace, start: np.ndarray) -> None:
    """Let the clearance margin grow in from what the pinned start gives (in place).

    The plan starts at rest in ``start`` (design values, ``(5,)``), so its drones have at
    ``t0`` the clearance that shape has, whatever margin the limits ask for. Where that is
    less than the requirement, the demand above the bare requirement
    (``team.min_obstacle_distance``) is met from the start's least field distance over
    :data:`_MARGIN_RAMP_S`, rising linearly to the full demand. Without it a re-plan's grown
    ``clearance_margin`` (``--disturbances dog``: the margin for a dog that strays, which it
    has not at the start) could not hold at ``t0`` on a route that starts near a wall, and
    the NLP did not converge ("clearance of q3 at t = 0.0 s: 0.2 m, needs 0.385 m"). The
    dense verification still checks the bare clearance everywhere."""
    if wk.model.field is None:
        return
    team = wk.problem.team
    d0, _ = wk.model.evaluate(drone_xy(team, np.asarray(start, float)[None, :], wk.dog[:1]))
    bare = team.min_obstacle_distance
    tp = wk.problem.t_points
    rise = np.clip((tp - tp[0]) / _MARGIN_RAMP_S, 0.0, 1.0)
    wk.required[:] = np.minimum(wk.required,
                                max(float(np.min(d0)), bare) + (wk.required - bare) * rise)


def _tighten(problem: PlanningProblem, report: Any, wk: Workspace) -> bool:
    """Raise the demands near each violation (in place); True when something changed.

    Each violation's interval ``[t_start, t_end]``, widened by the knot interval there, gets more
    clearance, a lower speed or acceleration limit, or a larger shape margin, as its kind says.
    """
    tp, tk = problem.t_points, problem.t_knots
    team = problem.team
    steps = {"clearance": (wk.required, 0.03),
             "speed": (wk.speed, -0.03 * team.v_max),
             "acceleration": (wk.accel, -0.05 * team.a_max),
             "enclosure": (wk.shape_margin, 0.01), "separation": (wk.shape_margin, 0.01),
             "lambda2": (wk.lambda_margin, 0.005), "lambda2_affine": (wk.lambda_margin, 0.005)}
    changed = False
    for v in report.violations:
        if v.kind == "geofence" and wk.tr.fence:
            # a centre outside between knots: the knots keep every centre further inside
            wk.fence_inset += abs(float(v.limit) - float(v.value)) + 0.02
            changed = True
            continue
        arr, step = steps.get(str(v.kind), (None, 0.0))
        if arr is None or step == 0.0:
            continue
        deficit = abs(float(v.limit) - float(v.value)) if v.kind == "clearance" else 0.0
        # one knot interval either side (the local one, where the knots are spaced by need)
        seg = np.clip(np.searchsorted(tk, [float(v.t_start), float(v.t_end)]) - 1, 0,
                      tk.size - 2)
        h = float(np.max(np.diff(tk)[seg]))
        near = (tp >= float(v.t_start) - h) & (tp <= float(v.t_end) + h)
        arr[near] += step + math.copysign(deficit, step)
        changed = changed or bool(near.any())
    return changed


def _worst_of(wk: Workspace) -> Any:
    """The worst constraint (:mod:`planner.optimise.constraint_index`) of the iterate of
    ``wk`` whose worst constraint is least violated."""
    from planner.optimise.constraint_index import ConstraintIndex, worst_constraint

    index = ConstraintIndex.from_transcription(wk.tr)
    return min((worst_constraint(wk.tr, wk, x, index) for x in wk.iterates),
               key=lambda w: w.violation)


def _no_convergence_reason(attempts: list[_Attempt], worst: Any) -> str:
    """``the NLP did not converge (<status> after <n> solves); worst constraint: ...``."""
    status = attempts[-1].status
    if status in CONVERGED_STATUSES:  # solved, but the obstacle model never settled
        status += ", the obstacle model unsettled"
    head = f"the NLP did not converge ({status} after {len(attempts)} solves)"
    if worst.violation <= 1e-6:
        return (f"{head}; every constraint is met at its best iterate, the tightest: "
                f"{worst.describe()}")
    return f"{head}; worst constraint: {worst.describe()}"


def _report_summary(report: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"ok": bool(report.ok), "violations": len(report.violations)}
    for name in ("min_clearance_m", "min_separation_m", "min_lambda2", "min_enclosure_margin_m",
                 "max_speed_mps", "max_accel_mps2"):
        if hasattr(report, name):
            val = getattr(report, name)
            out[name] = None if val is None else float(val)
    return out


def _first_violation(report: Any) -> str:
    if report is None or not report.violations:
        return "unknown"
    v = report.violations[0]
    return str(getattr(v, "message", None) or v)


def plan_scenario(scenario: Any, settings: Any, *, progress: Any) -> PlanResult:
    """The ``nlp`` planner of the registry (:mod:`planner.planners`).

    ``settings.problem`` overrides the scenario's :class:`PlanningProblem` and
    ``settings.options`` is the :class:`NLPOptions`.
    """
    problem = settings.problem_for(scenario)
    first = _first_try_points(settings.options or NLPOptions(), problem)
    where = f"constraints at {problem.t_points.size} points"
    if first:
        coarse = replace(problem, subsamples=first).t_points.size
        where = f"constraints at {coarse} points first (at {problem.t_points.size} near the " \
                "limit, or if no plan passes)"
    progress(f"NLP over [{problem.t0:.1f}, {problem.tf:.1f}] s with up to {problem.n_knots} "
             f"knots, {where}; solving and verifying")
    return solve(problem, settings.options)
