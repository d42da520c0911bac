"""Result types shared by every planner (quintic baseline, NLP, MPC, OMPL peer).

Following python-control's ``OptimalControlResult``: failure to find a plan is a result with
``success = False`` and a ``status`` and ``reason``, not an exception.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from planner.model.formation import FormationSample

__all__ = ["ClosedLoop", "FormationPlan", "PlanResult", "PlanStatus"]

PlanStatus = Literal["ok", "infeasible", "failed"]


@runtime_checkable
class FormationPlan(Protocol):
    """Anything that gives the design variables at any time: a phase schedule, smoothed knots."""

    @property
    def t0(self) -> float:
        """Start time, s."""

    @property
    def tf(self) -> float:
        """End time, s."""

    def sample(self, t: np.ndarray) -> FormationSample:
        """Values, rates and accelerations of ``(l2, l3, theta2, theta3, z_d)`` at ``t``."""


@dataclass(frozen=True)
class ClosedLoop:
    """What a closed-loop planner (the MPC) did along the route.

    Attributes
    ----------
    report
        The :class:`planner.verification.checks.Report` of the formation flown around the
        dog as it actually walked.
    route
        The dog's actual route (``sample(t)``, ``duration``).
    solve_times_s
        Wall time of every control step, s, shape ``(S,)``.
    iterations
        Solver iterations of every step, shape ``(S,)``.
    fallbacks
        Steps whose solution was not flown (the previous one was).
    build_time_s
        Building the controller (NLP and distance field), s.
    """

    report: Any
    route: Any
    solve_times_s: np.ndarray
    iterations: np.ndarray
    fallbacks: int
    build_time_s: float


@dataclass(frozen=True)
class PlanResult:
    """What a planner returns.

    Attributes
    ----------
    success
        True only when the plan was verified on the densely sampled desired trajectory
        (clearance swept with FCL, separation, lambda2, enclosure, limits).
    status
        ``ok`` | ``infeasible`` (no safe plan exists or none was found; see ``reason``) |
        ``failed`` (the solver broke down).
    planner
        ``quintic`` | ``paper`` | ``fixed-theta`` | ``nlp`` | ``mpc`` | ``ompl``.
    plan
        The formation plan (sample it at any t), or ``None`` when none was produced.
    t_knots
        Knot times, s, shape ``(K,)`` (empty if the planner has no knots).
    knots
        Design variables at the knots, shape ``(K, 5)``.
    solve_time_s
        Wall time spent solving (all attempts and re-solves), s.
    iterations
        Solver iterations summed over attempts (0 when not applicable).
    reason
        For ``infeasible``/``failed``: where and why, one sentence.
    stats
        Solver statistics and per-attempt details (JSON-serialisable).
    closed_loop
        For a closed-loop planner (``mpc``), what its loop did; else ``None``.
    worst_constraint
        When the solver did not converge: the worst violated constraint of its best iterate,
        ``{name, family, agents, t, x, y, value, limit, unit, upper, violation}`` (s, m, the
        constraint's unit; :class:`planner.optimise.constraint_index.WorstConstraint`);
        else ``None``.
    """

    success: bool
    status: PlanStatus
    planner: str
    plan: FormationPlan | None
    t_knots: np.ndarray = field(default_factory=lambda: np.zeros(0))
    knots: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    solve_time_s: float = 0.0
    iterations: int = 0
    reason: str = ""
    stats: dict[str, Any] = field(default_factory=dict)
    closed_loop: ClosedLoop | None = None
    worst_constraint: dict[str, Any] | None = None
