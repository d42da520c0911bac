"""Receding-horizon form of the NLP, and its closed-loop simulation with a dog that deviates.

:class:`MPCController` holds one :class:`planner.optimise.transcription.Transcription` of a
short horizon (4-6 s), built once. Every control period it takes the dog's *measured* state,
predicts the dog's path over the horizon (the planned route, shifted by the measured lateral
offset and run at the measured speed), fixes the first knot at the formation's current state
(value, rate and acceleration, so the commanded formation stays C2), re-linearises the obstacle
model at the previous solution shifted in time, and takes one real-time iteration (``scheme =
"rti"``, the default: one linearisation of the horizon NLP and one sparse QP solved by OSQP,
warm-started) or solves the NLP with IPOPT (``scheme = "nlp"``). Every result is checked before
it is flown (for the RTI the nonlinear constraints at the new iterate; for both the distance
field against the required clearance, and the deadline); when a step fails the check, or takes
longer than the control period allows, the team keeps flying the previous solution (which was
feasible for the previous prediction) and the step is counted as a fallback. The first knot of
every new solution is the flown state exactly, and a fallback keeps the flown plan, so the
reference is continuous in value, rate and acceleration across every re-plan and fallback.

:func:`simulate` runs the loop against a dog that walks off its planned route
(:class:`DeviatedRoute`) and verifies the formation actually flown around the actual dog
densely (:func:`planner.verification.checks.verify_desired`), returning a
:class:`planner.results.PlanResult` whose ``closed_loop`` holds the loop's record;
:func:`closed_loop_trials` runs N seeded simulations and counts the runs that hold every
constraint.

The tracker's lag. A horizon that meets its limits with millimetres to spare was flown by a
PX4 cascade fed the plain planned accelerations a few centimetres behind wherever the drones
accelerate, and the MPC compresses late (it sees a passage only when the passage enters its
horizon), so near the limit the tracked flight fell short where the desired one did not. The
default cascade is now fed the feed-forward that cancels PX4's D term
(:func:`planner.simulate.px4.acceleration_setpoint`) and follows the plan to a fraction of a
millimetre while no limit acts; the rehearsal then rarely finds anything to raise.
:func:`rehearse` runs the loop on the nominal route before the mission, predicts that flight's
PX4-tracked error (:func:`planner.optimise.tube.check_tracked`) and, where it falls short,
raises the demand and limits the drones' acceleration along the route there
(:class:`planner.optimise.tube.RouteTube`, the NLP's tracker tube keyed by route time) and
rehearses again; every horizon of the real loop then demands what the tube holds at the route
times its predicted dog reaches.

The mission plan as a guide (``MPCSettings.guide``, off by default). Even with the tube, a
horizon that sees a passage only when it enters compresses in its last seconds. With the guide
the ``mpc`` planner plans the mission once with the NLP (:func:`mission_guide`) and every warm
step starts from that plan, sampled at the route
times the predicted dog reaches, where the predicted dog keeps to its route: blended with the
shifted previous solution by a weight that falls from 1 to 0 as the predicted dog's distance
from the route grows to ``MPCSettings.guide_blend_m``, so a dog that strays leaves the horizon
its own solution, and the start never jumps between the two.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from environments.routes import DogState
from planner.errors import ConfigError
from planner.model.formation import FormationSample, team_motion
from planner.optimise.nlp import (
    ClearanceModel,
    NLPOptions,
    NLPPlanner,
    SolveResult,
    Workspace,
    initial_guess,
    route_region,
)
from planner.optimise.problem import PlanningProblem
from planner.optimise.tube import RouteTube
from planner.results import ClosedLoop, PlanResult
from planner.simulate.dog import DeviatedRoute

__all__ = [
    "MPCSettings",
    "MPCStep",
    "MPCController",
    "DeviatedRoute",
    "ExecutedPlan",
    "simulate",
    "rehearse",
    "mission_guide",
    "plan_scenario",
    "closed_loop_trials",
    "TrialSummary",
    "worst_violation",
]


#: The warm step's schemes (see :attr:`MPCSettings.scheme`).
SCHEMES = ("rti", "nlp")
#: Name prefixes of the horizon's constraint rows that hold the shape itself, wherever the
#: dog is (:meth:`_RealTimeIteration.shape_violation`; teams of any size).
SHAPE_ROWS = ("theta_order", "lambda_", "det_q", "enclosure_", "separation_")
#: How the dog's sideways offset is predicted (:attr:`MPCSettings.lateral_model`).
LATERAL_MODELS = ("linear", "harmonic")


def _positive(name: str, value: Any, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or math.isnan(float(value)) or (math.isinf(float(value)) and not allow_inf) \
            or float(value) <= 0.0:
        raise ConfigError(f"must be a positive number, got {value!r}", field=name)
    return float(value)


@dataclass(frozen=True)
class MPCSettings:
    """How the receding-horizon controller runs.

    Attributes
    ----------
    horizon_s
        Length of the predicted horizon, s, in [1, 20].
    period_s
        Control period: the NLP is re-solved every this many seconds, s.
    max_solve_s
        A solve that takes longer is treated as late: its result is dropped and the previous
        solution flown on, s (wall time; ``inf`` never drops).
    max_iter
        IPOPT iteration limit per step.
    lateral_lookahead_s
        With ``lateral_model = "linear"``, the dog's measured sideways rate is extrapolated
        over this much of the horizon, s, and the offset then held.
    lateral_model
        How the dog's sideways offset from its route is predicted over the horizon:
        ``"linear"`` (extrapolated at its measured rate over ``lateral_lookahead_s``, then
        held) or ``"harmonic"`` (it swings back towards the route like an undamped spring of
        period ``lateral_period_s``: ``e(tau) = e0 cos(w tau) + (de0 / w) sin(w tau)``,
        ``w = 2 pi / lateral_period_s``, exact for a dog weaving as one sinusoid of that
        period; it turns back at the peak of a swing, which the linear one runs past).
    lateral_period_s
        The period of the ``harmonic`` prediction, s, > 0 (``--disturbances dog`` weaves in
        waves of 3-9 s).
    accept_tol
        A step's solution is flown only if the distance field (not the linear model) misses
        the required clearance by at most this, m; else one more linearisation is solved
        within the time budget, then the previous solution is kept.
    dual_warm_start
        Also start IPOPT from the previous step's multipliers (``warm_start_init_point``);
        otherwise only the primal solution is shifted.
    scheme
        ``rti`` (the default, real-time iteration: each warm step linearises the horizon NLP
        once at the shifted previous solution and solves one sparse QP with OSQP, set up
        once and warm-started) or ``nlp`` (each warm step runs IPOPT to convergence, at most
        ``max_iter`` iterations; several times slower per step). The cold first step is a
        full solve either way.
    rti_violation_tol
        An RTI step is flown only if the nonlinear constraints hold at its solution to
        within this, in their scaled units (order one; for the distance-like ones, m).
    rti_iterations
        Most real-time iterations in one step: the first, and more from its result while
        the step fails its check (a step that passes is flown at once; an iteration costs a
        few milliseconds). The count alone bounds a step's work, not the wall clock, so a
        seeded loop flies the same formation on any machine and under any load; the clock
        only decides whether a step is late (``max_solve_s``). Before, another iteration
        was begun only if it should end within a tenth of ``max_solve_s``: a loaded machine
        made fewer, and a run moved with the load. ``bench_mpc --runs 100``, the two rules
        side by side: 75 of 75 oracle-feasible runs held either way, 766 fallback steps
        against 724, step p99 15.4 against 14.8 ms, max 27.8 against 22.9 ms, none late.
    tube_passes
        Most rehearsals of the loop on the nominal route that grow the tracker tube
        (:func:`rehearse`) after the first, the ``mpc`` planner's; 0 rehearses nothing and
        the loop flies without a tube.
    guide
        Whether the ``mpc`` planner plans the mission with the NLP first and starts every
        warm step from that plan where the predicted dog keeps to its route
        (:func:`mission_guide`; none where the NLP finds no verified plan). It lets the
        loop pass the narrowest gaps the NLP passes with the dog on its route. A step whose
        guided start leaves it past the team's speed or acceleration limits (densely, with
        10 % to spare) is solved again from the shifted previous solution
        (:attr:`MPCStep.guide`): without that, the blended starts of a dog straying as
        ``--disturbances dog`` walks it gave the flown formation accelerations past the
        limit (``bench_mpc --compare 2.3 2.0``: 10 of 16 runs held). With it and the dense
        check of every warm step (``limits``), 39 of 40 (unguided 40, the open-loop NLP 38;
        ``benchmarks/results/mpc/4003fd9/``).
    guide_blend_m
        The guide's weight in a warm step's start falls linearly from 1 to 0 as the predicted
        dog's largest distance from its route over the horizon grows to this, m.
    stray_margin_m, stray_lambda_margin
        Extra margins on the separation and enclosure constraints (m) and on lambda2
        (dimensionless) that a horizon demands where the predicted dog strays from its
        route, in proportion to its largest distance from it up to ``guide_blend_m`` (all of
        them beyond; :attr:`MPCStep.stray_share`), for a tracker that lags the plan off the
        route, where the rehearsed tracker tube (``tube_passes``) does not reach. 0 by
        default: the PX4 cascade is fed the acceleration that cancels its D term
        (:func:`planner.simulate.px4.acceleration_setpoint`) and no longer lags. Fed the plain
        accelerations it flew the formation a few centimetres behind where the drones
        accelerate, and margins of 0.025 m and 0.028 held 197 of the 209 oracle-feasible loops
        of ``bench_mpc --runs 100`` over seeds 0-299 (the horizons they made infeasible beside
        the wall fell back); with the compensated feed-forward and no margins, 209 of 209
        (``benchmarks/results/mpc/059b188/``).
    speed_margin_window_s
        The horizon's speed bound, and the dense check's, are lowered by the largest error
        the dog's prediction made in a drone's speed over the last this many seconds, s,
        and their acceleration bound by the largest error it made in a drone's
        acceleration over the same window (each step compares the flown formation at its
        time around the dog the previous step predicted and around the dog measured now;
        :attr:`MPCStep.speed_margin`, :attr:`MPCStep.accel_margin`). The flown formation's
        speed and acceleration are the planned ones around the walked dog, so a plan that
        keeps a limit only around the predicted dog leaves it by that error; 0: neither
        margin. Speeds: ``bench_mpc --compare 2.3 2.0 --runs 20 --planners mpc``, with and
        without the margin side by side: 40 of 40 tracked flights held against 39 (the miss,
        2.0 m seed 14, flew 1.005 m/s, the prediction 0.03-0.05 m/s off the walked dog's
        drone speeds at 18.2-18.8 s); ``bench_mpc --runs 100``: the same runs held, 669
        fallback steps against 652, about 0.3 ms a step. Accelerations: without their
        margin, ``bench_mpc --held-out pillar-forest-v0 --seed 9 --runs 1`` flew q2 at
        2.014 m/s^2 at 30.6 s against 2.0 (1.760 around the dog the step before
        predicted; the prediction's acceleration error in the 2 s before up to
        0.45 m/s^2); with it, 13 of that run's 13 oracle-feasible walks held
        (``--held-out pillar-forest-v0 corridor-turn-v0 paper-mixed-v0 --runs 5 --seed 5``;
        ``benchmarks/README.md``). One window serves both: the two errors come from the
        same prediction, measured in the same comparison.
    rescue
        With ``scheme = "rti"``: where a warm step fails its check and the previous plan,
        under the new prediction, misses the field's clearance requirement by more than
        ``accept_tol`` (flying on would take a drone towards an obstacle), the step is solved
        again by IPOPT on one linearisation at the shifted previous solution (at most
        ``max_iter`` iterations; tens of milliseconds, inside the period), and
        flown if it passes its check and keeps the team's limits densely
        (:attr:`MPCStep.rescue`). It is tried once per run of failed steps: not again after
        a try that failed, until a step is flown. Without it, a few real-time
        iterations that did not converge there left the loop flying a plan made for where
        the dog was: three walks of ``bench_mpc --campaign 20 --runs 2 --seed 21`` that the
        open-loop NLP held (a U-corridor, a depot map, a forest) flew a drone 0.007-0.082 m
        inside the clearance it needs.
    """

    horizon_s: float = 5.0
    period_s: float = 0.2
    max_solve_s: float = 0.2
    max_iter: int = 60
    lateral_lookahead_s: float = 1.0
    lateral_model: str = "linear"
    lateral_period_s: float = 6.0
    accept_tol: float = 0.01
    dual_warm_start: bool = True
    scheme: str = "rti"
    rti_violation_tol: float = 1e-3
    rti_iterations: int = 4
    tube_passes: int = 3
    guide: bool = True
    guide_blend_m: float = 0.1
    stray_margin_m: float = 0.0
    stray_lambda_margin: float = 0.0
    speed_margin_window_s: float = 2.0
    rescue: bool = True

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ConfigError(f"unknown scheme {self.scheme!r}, expected rti or nlp",
                              field="mpc.scheme")
        for name in ("guide", "rescue"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ConfigError(f"expected true or false, got {getattr(self, name)!r}",
                                  field=f"mpc.{name}")
        if self.lateral_model not in LATERAL_MODELS:
            raise ConfigError(f"unknown model {self.lateral_model!r}, expected linear or "
                              "harmonic", field="mpc.lateral_model")
        for name in ("horizon_s", "period_s", "max_solve_s", "lateral_lookahead_s",
                     "lateral_period_s", "accept_tol", "rti_violation_tol", "guide_blend_m"):
            object.__setattr__(self, name, _positive(f"mpc.{name}", getattr(self, name),
                                                     allow_inf=name == "max_solve_s"))
        if not 1.0 <= self.horizon_s <= 20.0:
            raise ConfigError(f"must be in [1, 20] s, got {self.horizon_s!r}",
                              field="mpc.horizon_s")
        if self.period_s > self.horizon_s / 2.0:
            raise ConfigError(f"must be at most half the horizon, got {self.period_s!r} s",
                              field="mpc.period_s")
        for name in ("max_iter", "rti_iterations", "tube_passes"):
            v = getattr(self, name)
            low = 0 if name == "tube_passes" else 1
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                what = "a positive integer" if low else "an integer >= 0"
                raise ConfigError(f"expected {what}, got {v!r}", field=f"mpc.{name}")
        for name in ("speed_margin_window_s", "stray_margin_m", "stray_lambda_margin"):
            w = getattr(self, name)
            if isinstance(w, bool) or not isinstance(w, (int, float, np.integer, np.floating)) \
                    or not 0.0 <= float(w) < math.inf:
                raise ConfigError(f"expected a finite number >= 0, got {w!r}",
                                  field=f"mpc.{name}")
            object.__setattr__(self, name, float(w))


@dataclass(frozen=True)
class MPCStep:
    """What one control step did.

    Attributes
    ----------
    t
        Time of the step, s.
    solve_time_s
        Wall time of the solve (including re-linearising and packing), s.
    iterations
        IPOPT iterations.
    status
        Solver status.
    accepted
        False when the team flew on the previous solution (failed, slack left, or late).
    rejected_because
        ``""`` when accepted, else ``solver`` | ``late`` | ``constraints`` (an RTI step
        whose solution breaks a nonlinear constraint by more than
        ``rti_violation_tol``) | ``model`` (the distance field
        misses the required clearance by more than ``accept_tol`` at the solution; the previous
        plan flown on) | ``model-flown`` (the same, but the new solution misses it by less
        than the previous plan does under the new prediction and keeps the team's speed and
        acceleration limits densely, as below, so the new one is flown) |
        ``constraints-flown`` (an RTI step that breaks a nonlinear constraint, but less than
        the previous plan does under the new prediction, and keeps every drone's speed and
        acceleration within the team's limits densely over the horizon: flown, counted as a
        fallback) | ``limits`` (a step that passed its check at the constraint points but
        leaves the team's speed or acceleration limits between them, densely over the
        horizon around the predicted dog).
    cpu_time_s
        Processor time of the step, s (the wall time less what other processes took while
        it waited for a core: the figure to compare across differently loaded runs).
    guide
        ``""`` without a guide's start (no guide, the cold step, or the predicted dog off
        the route), ``guided`` (the step was solved from the start blended with the guide)
        or ``refused`` (that step failed its check or left the team's speed and
        acceleration limits with too little room, and was solved again from the shifted
        previous solution).
    speed_margin
        How far below the team's speed limit the step kept the horizon (and its dense
        check) for the dog's prediction error, m/s (``MPCSettings.speed_margin_window_s``).
    accel_margin
        The same for the team's acceleration limit, m/s^2 (the error the dog's prediction
        made in a drone's horizontal acceleration over the same window).
    stray_share
        The share of ``MPCSettings.stray_margin_m`` and ``stray_lambda_margin`` the step's
        horizon demanded: 0 with the predicted dog on its route, 1 where it strays
        ``guide_blend_m`` or more from it.
    rescue
        ``""`` (none tried), ``flown`` (the step failed its check where the previous plan
        misses the clearance requirement, and IPOPT's solve of it passed and was flown:
        :attr:`MPCSettings.rescue`) or ``failed`` (that solve did not pass either; the step
        went on as without it).
    """

    t: float
    solve_time_s: float
    iterations: int
    status: str
    accepted: bool
    rejected_because: str = ""
    cpu_time_s: float = 0.0
    guide: str = ""
    speed_margin: float = 0.0
    accel_margin: float = 0.0
    stray_share: float = 0.0
    rescue: str = ""


def hermite_sampling_matrices(t_knots: np.ndarray, t: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The quintic Hermite segments through knots at ``t_knots`` sampled at ``t``, as matrices.

    Parameters
    ----------
    t_knots
        Knot times, s, shape ``(K,)``, increasing.
    t
        Sample times within ``[t_knots[0], t_knots[-1]]``, s, shape ``(T,)``.

    Returns
    -------
    Three matrices of shape ``(T, 3 K)`` that take the knots' values, rates and accelerations
    stacked, shape ``(3 K, n)``, to the values, rates and accelerations at ``t`` (what
    :class:`planner.model.smoothing.SmoothedPlan` gives for the same knots).
    """
    from planner.model.quintic import hermite_basis

    t_knots, t = np.asarray(t_knots, float), np.asarray(t, float)
    K, T = t_knots.size, t.size
    seg = np.clip(np.searchsorted(t_knots, t, side="right") - 1, 0, K - 2)
    h = t_knots[seg + 1] - t_knots[seg]
    s = np.clip((t - t_knots[seg]) / h, 0.0, 1.0)
    rows = np.arange(T)
    # the basis acts on (p0, h v0, h^2 a0, p1, h v1, h^2 a1): which stacked row, and its scale
    ends = ((0, 0, 1.0), (1, 0, h), (2, 0, h * h), (0, 1, 1.0), (1, 1, h), (2, 1, h * h))
    maps = []
    for d in range(3):
        basis = hermite_basis(s, d) / h[:, None] ** d
        m = np.zeros((T, 3 * K))
        for j, (part, end, scale) in enumerate(ends):
            np.add.at(m, (rows, part * K + seg + end), basis[:, j] * scale)
        maps.append(m)
    return maps[0], maps[1], maps[2]


class _Segment:
    """One accepted solution: knot data at absolute times, evaluated as quintic Hermite
    segments (held at its last knot after the horizon)."""

    def __init__(self, t_knots: np.ndarray, values: np.ndarray, rates: np.ndarray,
                 accels: np.ndarray) -> None:
        from planner.model.smoothing import SmoothedPlan

        self.t0 = float(t_knots[0])
        self.tf = float(t_knots[-1])
        # every rate and acceleration is given: the constructor's quintics, without the spline
        # from_knots would fit only to choose the missing ones
        self.plan = SmoothedPlan(np.asarray(t_knots, float), values, rates, accels)

    def sample(self, t: np.ndarray) -> FormationSample:
        return self.plan.sample(np.asarray(t, float))


class ExecutedPlan:
    """The formation actually commanded over a run: each accepted MPC solution from its own
    start time until the next accepted one (a :class:`planner.results.FormationPlan`)."""

    def __init__(self) -> None:
        self._starts: list[float] = []
        self._segments: list[_Segment] = []

    def append(self, t_from: float, segment: _Segment) -> None:
        """Fly ``segment`` from ``t_from`` on, s."""
        self._starts.append(float(t_from))
        self._segments.append(segment)

    @property
    def t0(self) -> float:
        return self._starts[0] if self._starts else 0.0

    @property
    def tf(self) -> float:
        return self._segments[-1].tf if self._segments else 0.0

    def sample(self, t: Any) -> FormationSample:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        idx = np.clip(np.searchsorted(np.asarray(self._starts), t, side="right") - 1, 0,
                      len(self._starts) - 1)
        vals = np.zeros((t.size, 5))
        rates = np.zeros_like(vals)
        accs = np.zeros_like(vals)
        for k in np.unique(idx):
            sel = idx == k
            s = self._segments[k].sample(t[sel])
            vals[sel], rates[sel], accs[sel] = s.values, s.rates, s.accels
        return FormationSample(t=t, values=vals, rates=rates, accels=accs)


def _take_off_shape(problem: PlanningProblem, field_: Any) -> np.ndarray:
    """:attr:`MPCController.start_design` of ``problem`` in the distance field ``field_``
    (``None`` in free space)."""
    if field_ is None or problem.scene is None:
        return np.asarray(problem.initial, float)
    from planner.optimise.ends import choose_ends

    # a refusal (a pinned shape that collides, no shape path) keeps the mission's shape: the
    # loop then fails its checks and the flight's verification says where
    return np.asarray(choose_ends(problem, field_, search=False).start, float)


class MPCController:
    """Receding-horizon formation planner on one horizon NLP built once.

    Parameters
    ----------
    problem
        The mission: scene, nominal route, team, limits, weights. The horizon NLP uses its
        ``knot_spacing``, ``subsamples`` and ``limits`` as they are (the ``mpc`` planner of
        :mod:`planner.planners` defaults them to 0.5 s, 2 and ``clearance_margin`` 0.02 m, the
        extra clearance absorbing prediction error between steps and the dips between
        constraint points that the dense verification sees). The distance field is
        built once over the nominal route's reach plus ``deviation_pad`` metres.
    settings
        Horizon, period and limits of the loop.
    options
        Solver options (``max_iter`` is taken from the settings).
    deviation_pad
        How far the dog may stray from its nominal route and still be inside the field, m.
    guide
        A plan of the whole mission (``sample(t)`` of route time, e.g. the NLP's,
        :func:`mission_guide`) that warm steps start from where the predicted dog keeps to its
        route (see ``MPCSettings.guide_blend_m``); ``None``: none.
    passages
        The passages of the mission's route (:func:`planner.optimise.limits.route_passages`)
        when already found; ``None``: found here.
    """

    def __init__(self, problem: PlanningProblem, settings: MPCSettings | None = None,
                 options: NLPOptions | None = None, deviation_pad: float = 1.0,
                 guide: Any | None = None, passages: list[Any] | None = None) -> None:
        self.settings = st = settings or MPCSettings()
        opts = replace(_as_measured(options or NLPOptions()), max_iter=st.max_iter,
                       max_refinements=0)
        self.mission = problem
        self.team = problem.team
        self._planner = NLPPlanner(opts, scp_iterations=1, scp_tol=st.accept_tol)
        if problem.final is not None:
            # every horizon pins only its first knot (the flown state); a shape pinned at the
            # mission's end would be silently ignored
            raise ConfigError("the MPC does not pin the end shape; leave it unset or plan "
                              "with the nlp planner", field="problem.final")
        if problem.knot_spacing > 0.5 * st.horizon_s:
            raise ConfigError(f"need at least 2 intervals in the MPC's horizon, got "
                              f"knot_spacing {problem.knot_spacing} s for horizon "
                              f"{st.horizon_s} s", field="problem.knot_spacing")
        self.horizon = replace(problem, t0=0.0, tf=st.horizon_s)
        t_b = time.perf_counter()
        self.tr = self._planner.transcription(self.horizon)
        region = route_region(problem)
        region = (region[0] - deviation_pad, region[1] - deviation_pad,
                  region[2] + deviation_pad, region[3] + deviation_pad)
        field_ = self._planner.distance_field(problem, region)
        self.model = ClearanceModel(field_)
        #: The shape the team takes off in, ``(5,)``: the mission's (``problem.initial``)
        #: where it is pinned or clears the obstacles at the route's start, else the one the
        #: NLP chooses there (:func:`planner.optimise.ends.choose_ends`). Held at the
        #: reference shape inside a corridor, every step of the loop failed its check.
        self.start_design = _take_off_shape(problem, field_)
        # the mission's passages, once: the horizon's guess takes the shape that fits each
        # one's sides where the predicted route comes near it (see _passage_guess)
        self._passages = _mission_passages(problem, passages)
        # the real-time iteration's QP functions are part of the build, not of the first
        # warm step (deriving them took 0.3-0.9 s: the one late step of every run's process)
        self._rti_solver: _RealTimeIteration | None = \
            _RealTimeIteration(self.tr) if st.scheme == "rti" else None
        if self._rti_solver is not None and st.rescue:
            # so is the rescue's IPOPT (MPCSettings.rescue): built in memory on the first
            # rescue, it took 0.13 s of a 0.18 s step, which a busier process made late
            self.tr.start_solver()
        self.build_time_s = time.perf_counter() - t_b
        self.h = float(self.horizon.t_knots[1] - self.horizon.t_knots[0])
        self._tau_knots = self.horizon.t_knots - self.horizon.t0
        self._tau_points = self.horizon.t_points - self.horizon.t0
        from planner.model.smoothing import VERIFY_SAMPLE_SPACING_S

        # the dense verification's own spacing, for the dense check of every warm step
        # (_within_limits), and the horizon's quintics sampled there as matrices
        self._tau_dense = np.arange(0.0, st.horizon_s + 1e-9, VERIFY_SAMPLE_SPACING_S)
        self._dense_maps = hermite_sampling_matrices(self._tau_knots, self._tau_dense)
        self._route_t = np.linspace(0.0, float(problem.route.duration),
                                    max(200, int(problem.route.duration / 0.05) + 1))
        self._route_s = problem.route.sample(self._route_t)
        self._s_guess = 0.0
        # (route time now, s; the rate the dog runs along the route) of the last prediction
        self._projection = (0.0, 1.0)
        self._current: _Segment | None = None
        self._pending: _Segment | None = None
        self._last: Any = None
        # the last step's prediction, and (time, s; error in the drone speeds it made, m/s;
        # error in their accelerations, m/s^2) of each step in the margins' window
        self._predicted: _PredictedRoute | None = None
        self._prediction_errors: list[tuple[float, float, float]] = []
        self._speed_margin = 0.0
        self._accel_margin = 0.0
        self.steps: list[MPCStep] = []
        #: The tracker tube along the nominal route (empty until :func:`rehearse` grows it;
        #: kept by :meth:`reset`).
        self.tube = RouteTube(problem.t_points)
        self.guide = guide

    # -- prediction ------------------------------------------------------------------------------
    def predict(self, t: float, measured: DogState, tau: np.ndarray | None = None) -> DogState:
        """The dog's predicted states from time ``t``.

        The measured position is projected on the nominal route (near the last projection);
        the prediction runs along the route from there at the measured speed, with the
        measured lateral offset predicted from it and its measured rate by
        ``settings.lateral_model``.

        Parameters
        ----------
        measured
            The dog's state at ``t`` (one sample: arrays of length 1).
        tau
            Times after ``t`` to predict, s, shape ``(M,)``; default the horizon's constraint
            points.
        """
        tau_all = self._tau_points if tau is None else np.asarray(tau, float)
        pos = np.asarray(measured.position, float).reshape(-1, 2)[0]
        vel = np.asarray(measured.velocity, float).reshape(-1, 2)[0]
        rs = self._route_s
        near = np.abs(self._route_t - self._s_guess) <= 5.0
        cand = np.flatnonzero(near)
        k = cand[int(np.argmin(np.linalg.norm(rs.position[cand] - pos, axis=1)))]
        s_now = float(self._route_t[k])
        self._s_guess = s_now
        th = float(rs.heading[k])
        normal = np.array([-math.sin(th), math.cos(th)])
        lateral = float(normal @ (pos - rs.position[k]))
        lateral_rate = float(normal @ vel)
        tangent = np.array([math.cos(th), math.sin(th)])
        v_route = float(np.linalg.norm(rs.velocity[k]))
        along = float(tangent @ vel)
        ratio = 1.0 if v_route < 1e-6 else float(np.clip(along / v_route, 0.3, 2.0))
        self._projection = (s_now, ratio)
        s = s_now + ratio * tau_all
        nom = self.mission.route.sample(s)
        n = np.stack([-np.sin(nom.heading), np.cos(nom.heading)], -1)
        dn = -nom.heading_rate[:, None] * np.stack([np.cos(nom.heading), np.sin(nom.heading)], -1)
        e, de = self._lateral(tau_all, lateral, lateral_rate)
        position = nom.position + e[:, None] * n
        velocity = ratio * (nom.velocity + e[:, None] * dn) + de[:, None] * n
        return DogState(t=t + tau_all, position=position, velocity=velocity,
                        acceleration=ratio**2 * nom.acceleration, heading=nom.heading,
                        heading_rate=ratio * nom.heading_rate,
                        heading_accel=ratio**2 * nom.heading_accel)

    def _lateral(self, tau: np.ndarray, e0: float, rate: float
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The predicted sideways offset, m, and its rate, m/s, at ``tau`` after a measured
        offset ``e0`` and rate ``rate`` (:attr:`MPCSettings.lateral_model`)."""
        st = self.settings
        if st.lateral_model == "harmonic":
            w = 2.0 * math.pi / st.lateral_period_s
            c, s = np.cos(w * tau), np.sin(w * tau)
            return e0 * c + rate / w * s, rate * c - e0 * w * s
        # extrapolated at the measured rate over the first second of the horizon and then
        # held (a walking dog does not drift sideways for long)
        e = e0 + rate * np.minimum(tau, st.lateral_lookahead_s)
        return e, np.where(tau < st.lateral_lookahead_s, rate, 0.0)

    # -- control -----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous solution (the next step starts cold)."""
        self._s_guess = 0.0
        self._current = None
        self._pending = None
        self._last = None
        self._predicted = None
        self._prediction_errors = []
        self._speed_margin = 0.0
        self._accel_margin = 0.0
        self.steps = []
        if self._rti_solver is not None:
            self._rti_solver.reset()

    def _work(self, t: float, dog: DogState) -> Any:
        wk = self._planner.work(self.horizon, self.tr, self.model, dog=dog)
        return _HorizonWorkspace(**{f.name: getattr(wk, f.name) for f in fields(wk)})

    def step(self, t: float, measured: DogState, state: FormationSample | None = None
             ) -> MPCStep:
        """Re-plan from time ``t`` with the dog's measured state.

        Parameters
        ----------
        t
            Current time, s.
        measured
            The dog's measured state at ``t`` (arrays of one sample).
        state
            The formation's state at ``t`` (values, rates, accelerations of one sample);
            default: the currently flown solution at ``t`` (or :attr:`start_design` at rest
            on the first step).

        Returns
        -------
        MPCStep
            What happened; :attr:`current` is the plan to fly from ``t`` on.
        """
        # A collection of the interpreter's oldest generation takes 50-80 ms of CPU here (the
        # horizon NLP's graphs): it is deferred to between steps, where the controller idles,
        # so it cannot make a step late; the caller's setting is restored.
        collecting = gc.isenabled()
        gc.disable()
        try:
            return self._step(t, measured, state)
        finally:
            if collecting:
                gc.enable()

    def _step(self, t: float, measured: DogState, state: FormationSample | None) -> MPCStep:
        t_start, cpu_start = time.perf_counter(), time.process_time()
        tr = self.tr
        # one prediction serves the horizon's points and the passage guess
        predicted = _PredictedRoute(self, t, measured, self.settings.horizon_s)
        wk = self._work(t, predicted.sample(self._tau_points))
        self.tube.apply(wk, predicted.route_time(self._tau_points))
        v0, r0, a0 = self._start_state(t, state)
        margin, a_margin = self._prediction_margins(t, measured, v0, r0, a0)
        self._speed_margin, self._accel_margin = margin, a_margin
        self._predicted = predicted
        if margin > 0.0:
            wk.speed[:] = np.maximum(wk.speed - margin, _SPEED_FLOOR * self.team.v_max)
        if a_margin > 0.0:
            # the floor never raises a point the tracker tube limited below it
            wk.accel[:] = np.minimum(wk.accel, np.maximum(wk.accel - a_margin,
                                                          _SPEED_FLOOR * self.team.a_max))
        stray = min(1.0, predicted.stray_m() / self.settings.guide_blend_m)
        if stray > 0.0:
            wk.shape_margin[:] += stray * self.settings.stray_margin_m
            wk.lambda_margin[:] += stray * self.settings.stray_lambda_margin
        wk.fix_knot(0, v0, r0, a0)
        cold = self._current is None
        attempts: list[Any] = []
        guide = rescue = ""
        if cold:
            pb = replace(self.horizon, initial=v0)
            x0 = tr.pack(*_shift_guess(initial_guess(pb, None, None), v0, r0, a0), self.h)
            res = self._planner.scp(wk, x0, attempts, "mpc-cold", iterations=8)
            why = "" if res.success else "model" if res.solved else "solver"
        else:
            x0, x_guided = self._warm_point(t, predicted, v0, wk)
            warm = self._last if self.settings.dual_warm_start else None
            res, why = self._warm_solve(wk, x0 if x_guided is None else x_guided, warm,
                                        attempts)
            guide = "" if x_guided is None else "guided"
            if guide and (why or not self._within_limits(res.x, t, predicted,
                                                         share=_GUIDED_LIMIT_SHARE)):
                # The guide's start is the NLP's plan for the dog on its route. Where the dog
                # has strayed part-way, the blend can bend the horizon's first interval
                # sharply: accelerations past the team's limit between the constraint points,
                # and the flown dog is not the predicted one. Such a step is solved again from
                # the shifted previous solution.
                guide = "refused"
                res, why = self._warm_solve(wk, x0, warm, attempts)
                if not why and not self._within_limits(res.x, t, predicted):
                    why = "limits"
            elif not guide and not why and not self._within_limits(res.x, t, predicted):
                why = "limits"
            if why and self._needs_rescue(wk, t):
                res, why, rescue = self._rescue(wk, x0, res, why, attempts, t, predicted)
        wall = time.perf_counter() - t_start
        cpu = time.process_time() - cpu_start
        if wall > self.settings.max_solve_s and not cold:
            why = "late"
        accepted = why == ""
        if why == "model" and self._current is not None:
            # Neither plan meets the requirement under the new prediction. Fly the one that
            # misses it by less (the previous plan was made for an older prediction and may
            # be the worse of the two); the step still counts as a fallback.
            old = self._current.sample(t + self._tau_points).values
            if wk.clearance_shortfall(res.x) < wk.shortfall_of(old) and \
                    self._within_limits(res.x, t, predicted):
                why = "model-flown"
        elif why == "constraints" and self._current is not None and \
                self._rti_solver is not None and self._breaks_less(wk, res, t, predicted):
            why = "constraints-flown"
        if accepted or why in ("model-flown", "constraints-flown"):
            values, rates, accels = tr.unpack(res.x, self.team.z_d)
            self._current = _Segment(t + self._tau_knots, values, rates, accels)
            self._last = res
            self._pending = None
        elif self._current is None:
            # nothing to fall back on yet: hold the initial shape (the caller sees the failure)
            K = tr.n_knots
            self._current = _Segment(t + self._tau_knots, np.tile(v0, (K, 1)), np.zeros((K, 5)),
                                     np.zeros((K, 5)))
        elif self.settings.scheme == "rti" and why in ("constraints", "model"):
            # A real-time iteration that was not flown still moved towards the solution (its
            # QP solved): the next step linearises there, shifted, rather than at the flown
            # plan again, and starts from its multipliers.
            values, rates, accels = tr.unpack(res.x, self.team.z_d)
            self._pending = _Segment(t + self._tau_knots, values, rates, accels)
            self._last = res
        rec = MPCStep(t=float(t), solve_time_s=wall,
                      iterations=int(sum(a.iterations for a in attempts)),
                      status=res.status, accepted=accepted, rejected_because=why,
                      cpu_time_s=cpu, guide=guide, speed_margin=margin,
                      accel_margin=a_margin, stray_share=stray, rescue=rescue)
        self.steps.append(rec)
        return rec

    def _needs_rescue(self, wk: Any, t: float) -> bool:
        """Whether a warm real-time step that failed its check is solved again by IPOPT
        (:attr:`MPCSettings.rescue`): the plan flown on instead misses the field's clearance
        requirement under the new prediction by more than ``accept_tol``."""
        st = self.settings
        if not st.rescue or st.scheme != "rti" or self._current is None:
            return False
        # one try per run of failed steps: where IPOPT failed too, the steps after it rarely
        # fare better, and each try costs tens of milliseconds
        for step in reversed(self.steps):
            if step.accepted:
                break
            if step.rescue == "failed":
                return False
        old = self._current.sample(t + self._tau_points).values
        return wk.shortfall_of(old) > st.accept_tol

    def _rescue(self, wk: Any, x0: np.ndarray, res: Any, why: str, attempts: list[Any],
                t: float, predicted: _PredictedRoute) -> tuple[Any, str, str]:
        """IPOPT on one linearisation at the shifted previous solution ``x0``, to the first
        solution that clears the field (at most ``settings.max_iter`` iterations, with the
        looser optimality of the NLP's first solves: the rescue needs a plan that passes, and
        it took a fifth less time than to full optimality, for the same walks held):
        ``(its result, "", "flown")`` when it passes its check and keeps the team's limits
        densely, else the real-time step's ``(res, why, "failed")`` as they were."""
        again = self._planner.scp(wk, x0, attempts, "mpc-rescue", iterations=1,
                                  until_feasible=True)
        if again.success and self._within_limits(again.x, t, predicted):
            return again, "", "flown"
        return res, why, "failed"

    def _breaks_less(self, wk: Any, res: Any, t: float, predicted: _PredictedRoute) -> bool:
        """Whether an iteration-capped QP's step ``res`` that breaks a nonlinear constraint
        is flown all the same: only if it breaks them less than the previous plan does under
        the new prediction, misses the field's requirement no more than that plan does, keeps
        the shape's own rows (:meth:`_RealTimeIteration.shape_violation`) and the limits."""
        tr, rti = self.tr, self._rti_solver
        s = self._current.sample(t + self._tau_knots)
        x_old = tr.pack(s.values, s.rates, s.accels, self.h)
        x_old[:wk.knot_bounds(0).size] = wk.knot_bounds(0)
        old = self._current.sample(t + self._tau_points).values
        # res.g is the step's constraints at res.x under this linearisation already
        return rti.violation(x_old) > res.max_violation and \
            rti._violation(res.g, rti._shape_rows) <= self.settings.rti_violation_tol and \
            wk.clearance_shortfall(res.x) <= max(wk.shortfall_of(old),
                                                 self.settings.accept_tol) and \
            self._within_limits(res.x, t, predicted)

    def _prediction_margins(self, t: float, measured: DogState, v0: np.ndarray,
                            r0: np.ndarray, a0: np.ndarray) -> tuple[float, float]:
        """The largest errors in a drone's horizontal speed, m/s, and acceleration, m/s^2,
        that the dog's prediction made over the last ``settings.speed_margin_window_s``,
        this step's included: the formation flown at ``t`` (values ``v0``, rates ``r0``,
        accelerations ``a0``) around the dog the previous step predicted for ``t`` and
        around the dog measured at ``t``."""
        window = self.settings.speed_margin_window_s
        if window <= 0.0 or self._predicted is None:
            return 0.0, 0.0
        # one call of two samples: the same formation around the predicted and measured dog
        two = np.array([t, t])
        flown = FormationSample(t=two, values=np.tile(v0, (2, 1)), rates=np.tile(r0, (2, 1)),
                                accels=np.tile(a0, (2, 1)))
        pred = self._predicted.sample(np.array([t - self._predicted.t]))
        dogs = DogState(t=two, **{k: np.concatenate([np.asarray(getattr(pred, k), float),
                                                     np.asarray(getattr(measured, k), float)])
                                  for k in _DOG_FIELDS})
        motion = team_motion(self.team, flown, dogs)
        v, a = np.asarray(motion.velocities), np.asarray(motion.accelerations)
        speed, accel = np.hypot(v[..., 0], v[..., 1]), np.hypot(a[..., 0], a[..., 1])
        self._prediction_errors.append((t, float(np.max(np.abs(speed[1] - speed[0]))),
                                        float(np.max(np.abs(accel[1] - accel[0])))))
        self._prediction_errors = [e for e in self._prediction_errors
                                   if e[0] > t - window - 1e-9]
        return (max(e[1] for e in self._prediction_errors),
                max(e[2] for e in self._prediction_errors))

    def _within_limits(self, x: np.ndarray, t: float, predicted: _PredictedRoute,
                       share: float = 1.0) -> bool:
        """Whether the horizon's plan ``x`` keeps every drone's horizontal speed and
        acceleration within ``share`` of the team's limits densely (every
        :data:`planner.model.smoothing.VERIFY_SAMPLE_SPACING_S` over the horizon, around the
        predicted dog): the dense verification's limits, which the constraints meet only at
        their points. Every warm step is checked (``limits``), and a step flown although it
        failed its check (``model-flown``, ``constraints-flown``); about 0.6 ms."""
        tau = self._tau_dense
        knots = np.vstack(self.tr.unpack(x, self.team.z_d))
        values, rates, accels = (m @ knots for m in self._dense_maps)
        motion = team_motion(self.team, FormationSample(t=t + tau, values=values, rates=rates,
                                                        accels=accels),
                             predicted.dense_sample(tau))
        v, a = np.asarray(motion.velocities), np.asarray(motion.accelerations)
        speed, accel = np.hypot(v[..., 0], v[..., 1]), np.hypot(a[..., 0], a[..., 1])
        # the start (tau = 0) is pinned to the flown state, the same for every plan: a drone
        # that starts past a limit passes if it goes no further past it than it starts; each
        # drone is held to its own start, shape (T, N)
        v_lim = max(share * self.team.v_max - self._speed_margin,
                    _SPEED_FLOOR * self.team.v_max)
        a_lim = max(share * self.team.a_max - self._accel_margin,
                    _SPEED_FLOOR * self.team.a_max)
        return bool(np.all(speed.max(axis=0) <= np.maximum(v_lim, speed[0]))
                    and np.all(accel.max(axis=0) <= np.maximum(a_lim, accel[0])))

    def _warm_point(self, t: float, predicted: _PredictedRoute, v0: np.ndarray, wk: Any
                    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The previous step's solution shifted to ``t`` (the flown plan, or the last real-time
        iterate not flown), deformed where the passage guess is, and the same blended with
        the guide (:meth:`_guide_start`; ``None`` without one or off the route), each with
        its first knot pinned."""
        src = self._pending if self._pending is not None else self._current
        s = src.sample(t + self._tau_knots)
        values, rates, accels = _deform_where_blocked(
            (s.values, s.rates, s.accels), self._passage_guess(predicted, v0),
            self.team.reference_design())
        x0 = self.tr.pack(values, rates, accels, self.h)
        pinned = wk.knot_bounds(0)
        x0[:pinned.size] = pinned
        weight, guided = self._guide_start(predicted)
        if guided is None:
            return x0, None
        x_guided = weight * self.tr.pack(*guided, self.h) + (1.0 - weight) * x0
        x_guided[:pinned.size] = pinned
        return x0, x_guided

    def _warm_solve(self, wk: Any, x0: np.ndarray, warm: Any, attempts: list[Any]
                    ) -> tuple[Any, str]:
        """A warm step from ``x0`` by the settings' scheme (:meth:`_rti` or :meth:`_nlp`)."""
        if self.settings.scheme == "rti":
            return self._rti(wk, x0, warm, attempts)
        return self._nlp(wk, x0, warm, attempts)

    def _guide_start(self, predicted: _PredictedRoute
                     ) -> tuple[float, tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
        """The guide's weight and its values, rates and accelerations at the horizon's knots
        (sampled at the route times the predicted dog reaches, the rates scaled by the dog's
        pace along the route), or ``(0, None)`` without a guide or off the route."""
        if self.guide is None:
            return 0.0, None
        weight = float(np.clip(1.0 - predicted.stray_m() / self.settings.guide_blend_m,
                               0.0, 1.0))
        if weight <= 0.0:
            return 0.0, None
        s = self.guide.sample(predicted.route_time(self._tau_knots))
        pace = predicted.pace
        return weight, (np.asarray(s.values, float), np.asarray(s.rates, float) * pace,
                        np.asarray(s.accels, float) * pace ** 2)

    def _nlp(self, wk: Any, x0: np.ndarray, warm: Any, attempts: list[Any]
             ) -> tuple[Any, str]:
        """IPOPT to convergence on one linearisation, and on a second if the field disagrees
        with the model (whatever the clock says, as :meth:`_rti`); returns the result and
        the reason to reject it (``""`` to fly it)."""
        res = self._planner.scp(wk, x0, attempts, "mpc", warm=warm, iterations=1)
        if not res.success:
            res = self._planner.scp(wk, res.x, attempts, "mpc-again", warm=res, iterations=1)
        # Slack left in the obstacle model shows up in the field check scp already made (the
        # shortfall against the requirement, margin included), so it needs no test of its own.
        return res, "" if res.success else "model" if res.solved else "solver"

    def _rti(self, wk: Any, x0: np.ndarray, warm: Any, attempts: list[Any]
             ) -> tuple[Any, str]:
        """Real-time iterations, each from the last one's result, until one passes its check,
        the QP fails or ``settings.rti_iterations`` are done; returns the last result and
        the reason to reject it (``""`` to fly it). The wall clock decides nothing here (see
        :attr:`MPCSettings.rti_iterations`)."""
        if self._rti_solver is None:
            self._rti_solver = _RealTimeIteration(self.tr)
        st = self.settings
        res, why = self._rti_solver.step(wk, x0, warm, st)
        attempts.append(res)
        while why and why != "solver" and len(attempts) < st.rti_iterations:
            res, why = self._rti_solver.step(wk, res.x, res, st)
            attempts.append(res)
        return res, why

    def _start_state(self, t: float, state: FormationSample | None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Values, rates and accelerations, shape ``(5,)`` each, the step starts from."""
        if state is not None:
            return tuple(np.asarray(a, float).reshape(-1, 5)[0]  # type: ignore[return-value]
                         for a in (state.values, state.rates, state.accels))
        if self._current is None:
            return self.start_design.copy(), np.zeros(5), np.zeros(5)
        s = self._current.sample(np.array([t]))
        return s.values[0], s.rates[0], s.accels[0]

    def _passage_guess(self, route: _PredictedRoute, v0: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`planner.optimise.nlp.initial_guess` over the horizon along the predicted route:
        the shape that clears the field wherever the reference shape would not.

        As in the NLP's first guess, the sides of the mission passage the predicted route
        comes near choose that shape: the one closest to the reference that fits between them
        where it clears the field around the predicted dog (``mode = "fit"``), else the
        narrowest shape for the dog's offset from the passage's centre line. Without the
        passage the narrowest shape was the centred one, which left an offset gap's team
        symmetric and at its separation limit (narrow-gap-v0 1.84 m, offset 0.2 m: q2-q3
        0.77 m planned, 0.73 m flown by PX4 against 0.758 m required; 0.98 m planned with the
        offset's shape).
        """
        # the flown quintic may overshoot l0 between its knots by round-off; the guess only
        # needs a start inside the problem's range
        team = self.team
        start = np.r_[np.clip(v0[:2], team.l_min, team.l0), v0[2:]]
        pb = replace(self.horizon, route=route, initial=start)
        near = route.passages_near(self._passages)
        return initial_guess(pb, near, self.model, mode="fit" if near else "narrowest")

    @property
    def current(self) -> _Segment | None:
        """The solution being flown (sample it at any t inside the horizon)."""
        return self._current


class _RealTimeIteration:
    """One SQP iteration of the horizon NLP: the NLP linearised once at the shifted previous
    solution (the cost's own Hessian, a Gauss-Newton step: the cost is a sum of squares) and
    one sparse QP in the step ``dx`` solved by OSQP, set up once and warm-started.

    The linearisation is one CasADi function of the short horizon's SX graph, evaluated in
    one call that returns the QP's matrices as their nonzeros in OSQP's (compressed column)
    order, so a step packs nothing in Python. The nonlinear constraints are evaluated at the
    result, independently of the QP, before it may be flown.
    """

    def __init__(self, tr: Any, eps: float | None = None, max_iter: int | None = None) -> None:
        """``eps``, ``max_iter``: OSQP's tolerance and iteration cap (default
        :data:`_QP_EPS`, :data:`_QP_MAX_ITER`)."""
        import casadi as ca
        import osqp
        from scipy import sparse

        nlp = tr.graph()
        x, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        n = tr.n_x
        # QP rows: the linearised constraints, then the variable bounds (an identity block)
        A = ca.vertcat(ca.jacobian(g, x), ca.SX.eye(n))
        P = ca.triu(ca.hessian(f, x)[0])
        self._A_sp, self._P_sp = A.sparsity(), P.sparsity()
        self.linearise = _Evaluator("mpc_rti_qp", [x, p], [
            ca.gradient(f, x), g, ca.vertcat(*A.nonzeros()), ca.vertcat(*P.nonzeros())])
        self.constraints = _Evaluator("mpc_g", [x, p], [f, g])
        self.tr = tr
        # The rows of g at the horizon's first point depend on its knot, pinned to the flown
        # state, and on the measured dog: no step can change them. Where the dog has strayed
        # they can start past their bounds (the enclosure, lambda, speed: every "solver"
        # fallback of 6 marginal bench_mpc runs), which left the QP infeasible however the
        # rest of the horizon recovered; the QP keeps them where they are instead, and the
        # nonlinear check judges the points a step can change.
        from planner.optimise.constraint_index import ConstraintIndex

        index = ConstraintIndex.from_transcription(tr)
        self._pinned_rows = index.g_point == 0
        self._free_rows = ~self._pinned_rows
        self._shape_rows = self._free_rows & np.array(
            [str(name).startswith(SHAPE_ROWS) for name in index.g_name], dtype=bool)
        self._sparse = sparse
        self._osqp = osqp
        self._qp: Any = None
        self._p: Any = None
        self._p_nz: np.ndarray | None = None
        self._eps = _QP_EPS if eps is None else float(eps)
        self._max_iter = _QP_MAX_ITER if max_iter is None else int(max_iter)

    def reset(self) -> None:
        """Forget the QP's solver state (OSQP's duals, step size and factorisation): the next
        step sets the QP up afresh, as the first step of a new process would. Without it a
        loop flown after another started from the other's last duals and OSQP's adapted step
        size (``tests/test_mpc.py``: the same walk flown again after a second one took other
        iterations)."""
        self._qp = None
        self._p = None
        self._p_nz = None

    def violation(self, x: np.ndarray) -> float:
        """Largest violation of the nonlinear constraints at ``x`` under the last step's
        linearisation (its parameters), in their scaled units; 0 when all hold."""
        _, g = self.constraints(x, self._p)
        return self._violation(g)

    def shape_violation(self, x: np.ndarray) -> float:
        """Largest violation at ``x`` of the rows that hold the shape itself (named by
        :data:`SHAPE_ROWS`: its order, strain eigenvalues, orientation, enclosure and
        separations) at the points a step can change; 0 when all hold. None of them depends
        on where the dog is, so no prediction excuses breaking them: a step flown although
        it failed its check must keep them. Without that, corridor-turn-v0 seed 6 with
        ``--disturbances dog`` flew lambda2 down to 0.295 once each loop's QP started afresh
        (:meth:`reset`)."""
        _, g = self.constraints(x, self._p)
        return self._violation(g, self._shape_rows)

    def _violation(self, g: np.ndarray, rows: np.ndarray | None = None) -> float:
        """Largest violation of ``g``'s ``rows`` (default: those a step can change, not the
        pinned first point's), in their scaled units; 0 when all hold."""
        rows, tr = self._free_rows if rows is None else rows, self.tr
        return float(max(np.max(tr.lbg[rows] - g[rows]), np.max(g[rows] - tr.ubg[rows]), 0.0))

    def _matrix(self, sp: Any, data: np.ndarray) -> Any:
        colind, row = sp.get_ccs()
        # a structural entry that is zero here must stay in the pattern later updates fill
        data = np.where(data == 0.0, 1e-12, data)
        return self._sparse.csc_matrix((data, np.asarray(row), np.asarray(colind)),
                                       shape=(sp.size1(), sp.size2()))

    def step(self, wk: Any, x0: np.ndarray, warm: Any, settings: MPCSettings
             ) -> tuple[SolveResult, str]:
        """Linearise at ``x0`` (obstacle model included), solve the QP, check the result.

        Returns the iterate (its first knot set exactly to the pinned state, so the flown
        reference cannot jump by the QP's tolerance) and ``""``, ``solver`` (the QP failed),
        ``constraints`` or ``model`` (the distance field misses the requirement by more than
        ``settings.accept_tol``).
        """
        tr = self.tr
        t = time.perf_counter()
        p = self._p = wk.params(x0)
        grad, g0, a_nz, p_nz = self.linearise(x0, p)
        lo_g, up_g = tr.lbg - g0, tr.ubg - g0
        pin = self._pinned_rows
        lo_g[pin], up_g[pin] = np.minimum(lo_g[pin], 0.0), np.maximum(up_g[pin], 0.0)
        lo = np.r_[lo_g, wk.lbx - x0]
        up = np.r_[up_g, wk.ubx - x0]
        if self._qp is None:
            qp = self._osqp.OSQP()
            qp.setup(self._matrix(self._P_sp, p_nz), grad, self._matrix(self._A_sp, a_nz),
                     lo, up, warm_starting=True, eps_abs=self._eps, eps_rel=self._eps,
                     max_iter=self._max_iter, verbose=False, **_QP_SETTINGS)
            self._qp = qp
        else:
            # the cost's Hessian is constant where the cost is quadratic: pass it only when
            # it changed (OSQP then re-scales and re-factors nothing more than the rows)
            changed = {} if np.array_equal(p_nz, self._p_nz) else {"Px": p_nz}
            self._qp.update(Ax=a_nz, q=grad, l=lo, u=up, **changed)
            # the linearisation point is the shifted previous solution: the step is small
            self._qp.warm_start(x=np.zeros(tr.n_x))
        self._p_nz = p_nz
        res = self._qp.solve(raise_error=False)
        status = str(res.info.status)
        dx = res.x if res.x is not None else np.full(tr.n_x, np.nan)
        # OSQP meets the variable bounds to its tolerance only: project onto them (a box),
        # so the flown plan is inside them exactly; the nonlinear check then sees this x
        x = np.clip(np.asarray(x0, float) + np.asarray(dx, float), wk.lbx, wk.ubx)
        n0 = wk.knot_bounds(0).size
        x[:n0] = wk.knot_bounds(0)
        # whatever the QP's accuracy (an iteration-capped QP included), the projected step is
        # flown only if the nonlinear constraints and the distance field accept it below
        ok = status in _QP_SOLVED and bool(np.all(np.isfinite(x)))
        f, g = (math.nan, np.full(tr.n_g, np.nan)) if not ok else self.constraints(x, p)
        f = float(np.asarray(f).reshape(-1)[0]) if ok else f
        viol = self._violation(g) if ok else math.inf
        short = wk.clearance_shortfall(x) if ok else math.inf
        y = np.asarray(res.y, float) if res.y is not None else np.zeros(tr.n_g + tr.n_x)
        res_ = SolveResult(x=x, lam_x=y[tr.n_g:], lam_g=y[:tr.n_g],
                           f=f, g=g, status=status,
                           solved=ok and viol <= settings.rti_violation_tol, iterations=1,
                           time_s=time.perf_counter() - t, max_violation=viol,
                           model_agrees=short <= settings.accept_tol)
        why = "solver" if not ok else "constraints" if not res_.solved else \
            "" if res_.model_agrees else "model"
        return res_, why


class _HorizonWorkspace(Workspace):
    """A horizon's :class:`planner.optimise.nlp.Workspace`, whose first point is the present.

    The horizon's first knot is pinned to the flown state, so no plan changes its drones'
    clearance at the first point: the demand there is what the present gives (capped at the
    requirement). Without this, once the flown formation is short of the requirement by more
    than ``accept_tol``, every step's field check fails at that point alone, IPOPT's rows there
    cannot be met, and "fly the plan that misses less" compares two equal maxima, so the loop
    flies its stale plan on, deeper into the obstacle. (The QP already leaves the pinned rows
    out, :class:`_RealTimeIteration`.)
    """

    def drone_required(self, d: np.ndarray, scale: float = 1.0) -> np.ndarray:
        req = super().drone_required(d, scale)
        req[0] = np.minimum(req[0], d[0])
        return req


#: OSQP's statuses of a QP whose step may be taken: it is checked on the nonlinear model
#: before it is flown, so an inexact step (iteration cap) costs at most a fallback.
_QP_SOLVED = ("solved", "solved inaccurate", "maximum iterations reached")
#: OSQP's tolerance and iteration cap per step: the step is checked against the nonlinear
#: constraints to ``rti_violation_tol`` (1e-3) anyway, and on the 2.3 m gap with a straying dog
#: 1e-3 / 100 iterations flew more steps than 1e-4 / 200 (18 against 38 fallbacks in 211
#: steps), each in about half the time.
_QP_EPS = 1e-3
_QP_MAX_ITER = 100
#: Share of the team's speed and acceleration limits a step solved from the guide's start
#: may use over its horizon, densely, around the predicted dog (else it is solved again from
#: the shifted previous solution): the walked dog is not the predicted one, and with the
#: full limits the flown formation of ``bench_mpc --compare 2.3 2.0 --runs 8 --guide``
#: accelerated at 2.07-2.23 m/s^2 against 2.0 in 3 of 16 runs (0 with 0.9).
_GUIDED_LIMIT_SHARE = 0.9

#: A dog state's arrays, one row per sample (every field but the times).
_DOG_FIELDS = tuple(f.name for f in fields(DogState) if f.name != "t")

#: The lowest speed and acceleration bounds the prediction's margins leave the horizon and
#: its dense check, as shares of the team's limits (a dog measured far off its prediction
#: does not stop the team).
_SPEED_FLOOR = 0.5

#: OSQP's other settings. Termination is checked every 5 iterations, not every 25: most warm
#: steps converge in the first 5, and a step that converges between two checks stops there
#: (3 closed loops on the 1.758 m gap: mean 48 -> 32 iterations, 47 -> 37 rejected QPs).
#: Termination is OSQP's primal and dual residual test without its duality-gap test (OSQP
#: 1.0's addition): the iterate's accuracy that matters is the nonlinear check's, made
#: independently of the QP on every step (iterations at the cap 25 % -> 11 %, rejected QPs
#: 37 -> 24). Polishing off: it runs only on a converged QP and did not change the fallbacks.
_QP_SETTINGS = {"check_termination": 5, "check_dualgap": False, "polishing": False}


class _Evaluator:
    """A CasADi function of SX expressions called through its buffer interface: inputs copied
    into and outputs read from arrays allocated once (every output densified), which spares
    the per-call conversions of CasADi's matrix type (about 1 ms a step on the 40 s narrow
    gap's horizon).

    Calling it with dense arrays returns a list of fresh 1-D arrays, one per output.
    """

    def __init__(self, name: str, inputs: list[Any], outputs: list[Any]) -> None:
        import casadi as ca

        self.function = fn = ca.Function(name, inputs, [ca.densify(o) for o in outputs])
        self._in = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._out = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._buf, self._eval = fn.buffer()
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))

    def __call__(self, *args: Any) -> list[np.ndarray]:
        for a, v in zip(self._in, args, strict=True):
            a[:] = np.asarray(v, float).reshape(-1)
        self._eval()
        return [o.copy() for o in self._out]


#: Spacing of the times :func:`planner.optimise.nlp.initial_guess` samples the route at, s
#: (its ``np.arange(t0, tf + 1e-9, 0.05)``); :class:`_PredictedRoute` predicts there once.
_GUESS_DT = 0.05
#: How near the predicted route must come to a mission passage for the horizon's guess to fit
#: that passage's sides, m (the dog strays up to about 0.3 m; farther, the passage is not on
#: this prediction's path).
_PASSAGE_NEAR_M = 0.5


def _mission_passages(problem: PlanningProblem, passages: list[Any] | None = None
                      ) -> list[Any]:
    """:func:`planner.optimise.limits.route_passages` of the mission's nominal route (none in
    free space; ``passages`` when already found for it), each one's fitting shape found now:
    it is cached per team and sides, and a first search in a step took 50-60 ms."""
    if problem.scene is None:
        return []
    from planner.optimise.limits import route_passages, widest_fitting_design

    passages = list(route_passages(problem.scene, problem.route, problem.team)
                    if passages is None else passages)
    for p in passages:
        widest_fitting_design(problem.team, p.left_m, p.right_m, fixed_theta=False)
    return passages


class _PredictedRoute:
    """The controller's prediction from one measurement as a route over ``[0, duration]``.

    The prediction is made once, on the grid the passage guess samples (every
    :data:`_GUESS_DT` s); samples at grid times (the horizon's constraint points among them)
    are its rows, any other time is predicted afresh. Each predicted time depends on that
    time alone, so both give the same states.
    """

    def __init__(self, controller: MPCController, t: float, measured: DogState,
                 duration: float) -> None:
        self.controller, self.t, self.measured = controller, float(t), measured
        self.duration = float(duration)
        self._grid = np.arange(0.0, self.duration + 1e-9, _GUESS_DT)
        self._on_grid = controller.predict(self.t, measured, self._grid)
        self._s0, self._ratio = controller._projection
        self._dense: DogState | None = None
        self._stray: float | None = None

    def dense_sample(self, tau: np.ndarray) -> DogState:
        """:meth:`sample` at the controller's dense check times ``tau`` (always the same
        array), made once per prediction: a step checks up to three plans against it."""
        if self._dense is None:
            self._dense = self.sample(tau)
        return self._dense

    def stray_m(self) -> float:
        """The predicted dog's largest distance from its nominal route at the horizon's
        knots (each against the route at the route time it reaches), m; made once."""
        if self._stray is None:
            tau, route = self.controller._tau_knots, self.controller.mission.route
            ts = np.clip(self.route_time(tau), 0.0, float(route.duration))
            pred = np.asarray(self.sample(tau).position, float)[:, :2]
            nominal = np.asarray(route.sample(ts).position, float)[:, :2]
            self._stray = float(np.max(np.linalg.norm(pred - nominal, axis=1)))
        return self._stray

    def route_time(self, tau: Any) -> np.ndarray:
        """Time along the nominal route of the predicted dog ``tau`` s from now, s."""
        return self._s0 + self._ratio * np.asarray(tau, float)

    @property
    def pace(self) -> float:
        """Route seconds the predicted dog covers per second."""
        return float(self._ratio)

    def passages_near(self, passages: list[Any]) -> list[Any]:
        """The mission's ``passages`` the predicted route comes within
        :data:`_PASSAGE_NEAR_M` of, each timed (``t``) at the prediction's nearest sample,
        s from now (the predicted dog may run late, early or beside the planned route)."""
        out = []
        if not passages:
            return out
        xy = np.asarray(self._on_grid.position, float)[:, :2]
        for p in passages:
            d = np.hypot(xy[:, 0] - p.x, xy[:, 1] - p.y)
            j = int(np.argmin(d))
            if d[j] <= _PASSAGE_NEAR_M:
                out.append(replace(p, t=float(self._grid[j])))
        return out

    def sample(self, tau: Any) -> DogState:
        tau = np.atleast_1d(np.asarray(tau, float))
        k = np.rint(tau / _GUESS_DT).astype(int)
        if tau.size and k.min() >= 0 and k.max() < self._grid.size and \
                np.all(np.abs(self._grid[k] - tau) <= 1e-12):
            g = self._on_grid
            return DogState(t=self.t + tau, position=g.position[k], velocity=g.velocity[k],
                            acceleration=g.acceleration[k], heading=g.heading[k],
                            heading_rate=g.heading_rate[k], heading_accel=g.heading_accel[k])
        return self.controller.predict(self.t, self.measured, tau)


def _deform_where_blocked(warm: tuple[np.ndarray, ...], guess: tuple[np.ndarray, ...],
                          reference: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shifted solution, except at knots where the field-based guess is more deformed.

    A solution shifted from the previous step only knows the obstacles it was linearised
    against; when a passage comes into the horizon the linear model of the wall's front face
    would hold the drones back instead of letting them into the gap. Knots where the guess
    (the shape that clears the field) departs further from the reference take the guess.
    """
    dev_w = np.sum(np.abs(warm[0][:, :4] - reference[:4]), axis=1)
    dev_g = np.sum(np.abs(guess[0][:, :4] - reference[:4]), axis=1)
    take = dev_g > dev_w + 0.05
    take[0] = False
    out = tuple(np.where(take[:, None], g, w) for w, g in zip(warm, guess, strict=True))
    return out[0], out[1], out[2]


def _shift_guess(guess: tuple[np.ndarray, np.ndarray, np.ndarray], v0: np.ndarray,
                 r0: np.ndarray, a0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    values, rates, accels = (g.copy() for g in guess)
    values[0], rates[0], accels[0] = v0, r0, a0
    return values, rates, accels


# ----------------------------------------------------------------------------------------------
# closed loop
# ----------------------------------------------------------------------------------------------
def simulate(problem: PlanningProblem, route: Any | None = None,
             settings: MPCSettings | None = None, controller: MPCController | None = None,
             verify_dt: float = 0.02) -> PlanResult:
    """Run the MPC in closed loop against the dog's actual ``route`` and verify the result.

    The dog is measured exactly every control period (its state at that time); the formation
    flown between steps is the accepted solution of the last step.

    Parameters
    ----------
    problem
        The mission (its ``route`` is the nominal, planned route).
    route
        What the dog actually does (default: the nominal route).
    controller
        Reuse a built controller for the same mission (it is reset); else one is built.

    Returns
    -------
    PlanResult
        ``planner = "mpc"``; ``plan`` the executed formation (:class:`ExecutedPlan`),
        ``success`` whether the formation flown around the actual dog passed the dense
        verification, ``closed_loop`` the loop's record (:class:`planner.results.ClosedLoop`);
        ``solve_time_s`` sums the steps and the build.
    """
    from planner.model.smoothing import desired_trajectory
    from planner.planners import violations_reason
    from planner.verification.checks import verify_desired

    actual = problem.route if route is None else route
    if controller is None:
        controller = MPCController(problem, settings)
    else:
        controller.reset()
    st = controller.settings
    executed = ExecutedPlan()
    t_end = float(actual.duration)
    t = 0.0
    while t < t_end + 1e-9:
        measured = actual.sample(np.array([t]))
        controller.step(t, measured)
        executed.append(t, controller.current)
        t += st.period_s
    desired = desired_trajectory(problem.team, executed, actual, dt=verify_dt, t_end=t_end)
    report = verify_desired(problem.team, problem.scene, desired)
    steps = controller.steps
    loop = ClosedLoop(report=report, route=actual,
                      solve_times_s=np.array([s.solve_time_s for s in steps]),
                      iterations=np.array([s.iterations for s in steps], dtype=int),
                      fallbacks=int(sum(not s.accepted for s in steps)),
                      build_time_s=float(controller.build_time_s))
    ok = bool(report.ok)
    times = loop.solve_times_s
    # the first step is the cold start (several linearisations from a guess): the per-period
    # figures are over the warm steps, as benchmarks/bench_mpc.py reports them
    warm = times[1:]
    cpu = np.array([s.cpu_time_s for s in steps[1:]])
    stats = {"steps": int(times.size), "fallbacks": loop.fallbacks,
             "fallback_steps": loop.fallbacks,
             "build_time_s": loop.build_time_s, "knots": int(controller.tr.n_knots),
             "cold_step_s": float(times[0]) if times.size else None,
             "median_step_s": float(np.median(warm)) if warm.size else None,
             "p99_step_s": float(np.percentile(warm, 99)) if warm.size else None,
             "max_step_s": float(np.max(warm)) if warm.size else None,
             # the same in processor time: the wall time less what other processes took
             # while a step waited for a core (the figures to compare across loads)
             "median_step_cpu_s": float(np.median(cpu)) if cpu.size else None,
             "p99_step_cpu_s": float(np.percentile(cpu, 99)) if cpu.size else None,
             "max_step_cpu_s": float(np.max(cpu)) if cpu.size else None,
             "late_steps": int(sum(s.rejected_because == "late" for s in steps)),
             # why the other fallbacks were not flown (the step's check failed)
             "unsafe_steps": int(sum(s.rejected_because in ("solver", "constraints", "model",
                                                         "limits")
                                     for s in steps)),
             # steps solved from the guide's start, and those solved again without it
             "guided_steps": int(sum(s.guide == "guided" for s in steps)),
             "guide_refused_steps": int(sum(s.guide == "refused" for s in steps)),
             # failed steps solved again by IPOPT where flying on would near an obstacle
             # (MPCSettings.rescue): flown, and tried but not flown
             "rescued_steps": int(sum(s.rescue == "flown" for s in steps)),
             "rescue_failed_steps": int(sum(s.rescue == "failed" for s in steps)),
             # the largest speed margin a step kept for the dog's prediction error, m/s
             "max_speed_margin_mps": float(max((s.speed_margin for s in steps), default=0.0)),
             # and the largest acceleration margin, m/s^2
             "max_accel_margin_mps2": float(max((s.accel_margin for s in steps),
                                                default=0.0)),
             # steps whose horizon demanded 1 % of the stray margins or more (the dog
             # predicted a millimetre or more off its route)
             "stray_steps": int(sum(s.stray_share >= 0.01 for s in steps)),
             "scheme": st.scheme,
             "period_s": float(st.period_s)}
    return PlanResult(success=ok, status="ok" if ok else "infeasible", planner="mpc",
                      plan=executed, solve_time_s=float(times.sum()) + loop.build_time_s,
                      iterations=int(loop.iterations.sum()),
                      reason="" if ok else violations_reason(report, "the MPC's formation"),
                      stats=stats, closed_loop=loop,
                      worst_constraint=None if ok else worst_violation(report, actual))


def mission_guide(scenario: Any) -> tuple[Any | None, float]:
    """The NLP's plan of the scenario's mission (its own problem defaults), for
    :class:`MPCController`'s ``guide``; ``(None, s)`` when the NLP finds no verified plan.

    The NLP imposes its constraints at the problem's own points per interval, as the
    horizons do, without the first try at the knots only
    (:attr:`planner.optimise.nlp.NLPOptions.first_subsamples`): that plan is freer between
    knots (the 1.78 m gap at 0.2 m offset: compressing about a second later), so a guided
    horizon would start from a shape its own points refuse. Like the horizons it solves the
    NLP as the loop was measured (:func:`_as_measured`): guided by a plan made with zero
    multipliers (its knots within 1 mm of this one's at 17-20 s), the MPC on that gap
    compressed 0.08 m earlier at 19 s than its guide.

    Returns
    -------
    The plan (or ``None``) and the time the NLP took, s.
    """
    from planner.optimise.nlp import NLPOptions
    from planner.optimise.nlp import solve as nlp_solve

    t0 = time.perf_counter()
    result = nlp_solve(PlanningProblem.from_scenario(scenario),
                       _as_measured(NLPOptions(first_subsamples=0)))
    return (result.plan if result.success else None), time.perf_counter() - t0


def _as_measured(options: NLPOptions) -> NLPOptions:
    """``options`` with the NLP as the MPC's closed loop was measured (its horizons and
    :func:`mission_guide` alike): the flight volume's rows kept
    (:attr:`planner.optimise.nlp.NLPOptions.fence_rows` ``always``) and IPOPT's own
    least-squares start of the multipliers (``constr_mult_init_max`` 1000), which the NLP
    planner no longer uses; options the caller gave IPOPT still come last.

    Without the rows the held-out corridor turn's seed 6 (``bench_mpc --held-out
    corridor-turn-v0 --runs 2 --seed 5``) lost its desired separation in two runs, though
    they cannot bind there: the loop is that sensitive near the limit.
    """
    return replace(options, fence_rows="always",
                   ipopt={"constr_mult_init_max": 1000.0, **dict(options.ipopt)})


def rehearse(problem: PlanningProblem, controller: MPCController | None = None,
             settings: MPCSettings | None = None, verify_dt: float = 0.02) -> PlanResult:
    """Run the loop on the nominal route and grow the controller's tracker tube until the
    loop's predicted PX4-tracked flight keeps every limit.

    After each loop whose desired formation passed the dense check, its tracked flight is
    predicted (:func:`planner.optimise.tube.check_tracked`); where it falls short the tube
    (:attr:`MPCController.tube`) is tightened there, each of
    :data:`planner.optimise.tube.MODES` in turn until a loop with it still passes the dense
    check of its desired formation (a raised demand can leave a narrow passage no horizon
    that meets it; the tube is put back between modes), at most ``settings.tube_passes``
    times. The loop whose predicted tracked flight misses its limits by least is kept, with
    the tube it was flown with: a pass can make it worse (its hard demands can leave the
    real-time QP no solution at steps near the passage, and the loop then flies more
    fallbacks). Only the dog's planned route is used: a deviating dog meets the tube the
    rehearsal left.

    Returns
    -------
    PlanResult
        That loop (the first loop where none passed its dense check), as
        :func:`simulate` returns it, with ``stats["tracker_tube"]`` (the prediction of its
        tracked flight, the passes and loops run, and ``kept_pass``: after which pass the kept
        loop was flown, 0 for the first loop) and ``stats["tube_time_s"]`` (the loops
        after the first and the predictions, s); ``solve_time_s`` counts every loop.
    """
    from planner.optimise import tube

    if controller is None:
        controller = MPCController(problem, settings)
    passes = controller.settings.tube_passes
    first = result = simulate(problem, controller=controller, verify_dt=verify_dt)
    t_tube = time.perf_counter()
    trials: list[PlanResult] = []

    def rehearsal(_name: str) -> PlanResult:
        trials.append(simulate(problem, controller=controller, verify_dt=verify_dt))
        return trials[-1]

    n, check = 0, None
    # a pass's loop can predict a worse tracked flight than the loop before it (the loop is
    # closed: a raised demand moves every later step): the best verified loop is kept, and
    # the tube it was flown with
    best: tuple[float, PlanResult, Any, dict[str, np.ndarray], int] | None = None
    while result.success and passes > 0:
        check = tube.check_tracked(problem, result.plan, verify_dt)
        score = _tracked_shortfall(check)
        if best is None or score < best[0]:
            best = (score, result, check, controller.tube.snapshot(), n)
        if check.ok or n >= passes:
            break
        # the NLP tube's pass: each mode in turn, the tube put back when its loop fails
        better = tube.tube_pass(problem, controller.tube, check, rehearsal, f"tube-{n + 1}")
        if better is None:
            break
        result, n = better, n + 1
    kept_pass = 0
    if best is not None:
        _, result, check, kept, kept_pass = best
        controller.tube.restore(kept)
    if check is not None:
        result.stats["tracker_tube"] = dict(check.describe(), passes=n, loops=1 + len(trials),
                                            kept_pass=kept_pass)
        result.stats["tube_time_s"] = time.perf_counter() - t_tube
    spent = first.solve_time_s + sum(r.solve_time_s for r in trials)
    return replace(result, solve_time_s=float(spent))


def _tracked_shortfall(check: Any) -> float:
    """How far a predicted tracked flight misses its limits: the largest violation relative
    to its limit (0 when it passes), so loops are ranked across kinds and units."""
    return max((_excess(v) / max(abs(float(v.limit)), 1e-9) for v in check.report.violations
                if v.trajectory == "tracked"), default=0.0)


#: Units of the verification's kinds, and the kinds whose limit is an upper one.
_UNITS = {"clearance": "m", "separation": "m", "enclosure": "m", "geofence": "m",
          "lambda2": "1", "lambda2_affine": "1", "speed": "m/s", "acceleration": "m/s^2",
          "tracking": "m"}
_UPPER = ("speed", "acceleration", "tracking")


def worst_violation(report: Any, route: Any) -> dict[str, Any] | None:
    """The flown formation's worst violated constraint, as
    :attr:`planner.results.PlanResult.worst_constraint` has it (``{name, family, agents, t,
    x, y, value, limit, unit, upper, violation}``; ``x, y`` the dog's position then, m).

    The closed loop's verdict is the dense verification of what it flew, so its worst
    constraint is the verification's violation that misses its limit by most (in the
    limit's own units, as the NLP ranks its rows); ``None`` when nothing is violated.
    """
    violations = list(getattr(report, "violations", ()) or ())
    if not violations:
        return None
    v = max(violations, key=_excess)
    dog = route.sample(np.array([float(v.t)])).position[0]
    return {"name": "_".join((v.kind,) + tuple(v.agents)), "family": f"{v.trajectory} {v.kind}",
            "agents": list(v.agents), "t": float(v.t), "x": float(dog[0]), "y": float(dog[1]),
            "value": float(v.value), "limit": float(v.limit), "unit": _UNITS.get(v.kind, ""),
            "upper": v.kind in _UPPER, "violation": _excess(v)}


def _excess(v: Any) -> float:
    """By how much a verification violation misses its limit, in the limit's units (> 0)."""
    return float(v.value) - float(v.limit) if v.kind in _UPPER else \
        float(v.limit) - float(v.value)


def plan_scenario(scenario: Any, settings: Any, *, progress: Any) -> PlanResult:
    """The ``mpc`` planner of the registry (:mod:`planner.planners`): the controller run in
    closed loop along the scenario's route (:func:`simulate`), with ``settings.problem``
    (the mission) and ``settings.options`` (:class:`MPCSettings`), against the dog as it
    walks (``settings.dog``, e.g. the seeded walk of the flight's disturbances; ``None``:
    the nominal route). With ``tube_passes`` the loop is first rehearsed on the nominal route
    (:func:`rehearse`), and the mission flown with the tracker tube that left; on the nominal
    route the rehearsal's last loop is the result. With ``guide`` the NLP's plan of the
    mission (:func:`mission_guide`) guides every warm step (its time is in
    ``solve_time_s``; ``stats["guided"]`` says whether there was one)."""
    from planner.optimise.limits import mission_refusal, route_passages

    problem = settings.problem_for(scenario)
    st = settings.options or MPCSettings()
    start = time.perf_counter()
    # the NLP's refusal, before any loop: a passage narrower than the team can pass is named
    # with its width and the team's need, not as the first constraint the loop breaks there;
    # the controller's passage guess reads the same passages
    passages = [] if problem.scene is None else \
        route_passages(problem.scene, problem.route, problem.team)
    why = mission_refusal(problem, passages)
    if why:
        return PlanResult(success=False, status="infeasible", planner="mpc", plan=None,
                          t_knots=problem.t_knots, knots=np.zeros((0, 5)), solve_time_s=0.0,
                          iterations=0, reason=why,
                          stats={"refused": True, "wall_time_s": time.perf_counter() - start})
    progress(f"receding-horizon MPC: {st.horizon_s:g} s horizon with knots every "
             f"{problem.knot_spacing:g} s, re-solved every {st.period_s:g} s over "
             f"[{problem.t0:.1f}, {problem.tf:.1f}] s")
    actual = getattr(settings, "dog", None)
    if actual is not None:
        progress("the loop re-plans from the dog as it walks (the flight's seeded deviation)")
    guide, guide_s = None, 0.0
    if st.guide:
        progress("planning the mission with the NLP for the loop's guide")
        guide, guide_s = mission_guide(scenario)
    controller = MPCController(problem, st, guide=guide, passages=passages)
    if st.tube_passes > 0:
        progress("rehearsing the loop on the planned route for the tracker tube")
        result = rehearse(problem, controller)
        if actual is not None:
            rehearsal = result
            result = simulate(problem, route=actual, controller=controller)
            result = replace(result, solve_time_s=result.solve_time_s + rehearsal.solve_time_s)
            if "tracker_tube" in rehearsal.stats:
                # what the rehearsal on the planned route found, not this walk's prediction
                result.stats["tracker_tube"] = dict(rehearsal.stats["tracker_tube"],
                                                    rehearsal=True)
    else:
        result = simulate(problem, route=actual, controller=controller)
    result = replace(result, solve_time_s=result.solve_time_s + guide_s)
    result.stats.update(guided=guide is not None, guide_time_s=guide_s,
                        wall_time_s=time.perf_counter() - start)
    return result


@dataclass(frozen=True)
class TrialSummary:
    """N seeded closed-loop runs.

    Attributes
    ----------
    n_runs, n_ok
        Runs, and runs that held every constraint.
    seeds
        The seeds, shape ``(n_runs,)``.
    ok
        Per run, shape ``(n_runs,)``.
    deviations
        Per run ``(lateral_m, speed_factor)``, shape ``(n_runs, 2)``.
    solve_times_s
        Every control step of every run, s, shape ``(S,)``.
    fallbacks
        Fallback steps per run, shape ``(n_runs,)``.
    first_violation
        Per run, the first violation's message ("" when ok).
    """

    n_runs: int
    n_ok: int
    seeds: np.ndarray
    ok: np.ndarray
    deviations: np.ndarray
    solve_times_s: np.ndarray
    fallbacks: np.ndarray
    first_violation: tuple[str, ...] = field(default_factory=tuple)


def closed_loop_trials(problem: PlanningProblem, n_runs: int, *, seed: int = 0,
                       lateral_max: float = 0.3, speed_off: float = 0.3,
                       settings: MPCSettings | None = None) -> TrialSummary:
    """Run ``n_runs`` seeded closed-loop simulations (seeds ``seed .. seed + n_runs - 1``)
    with random deviations of the dog and count the runs that hold every constraint."""
    if isinstance(n_runs, bool) or not isinstance(n_runs, (int, np.integer)) or n_runs < 1:
        raise ConfigError(f"expected a positive integer, got {n_runs!r}", field="trials.n_runs")
    controller = MPCController(problem, settings)
    oks, devs, times, fb, first = [], [], [], [], []
    seeds = np.arange(seed, seed + n_runs)
    for s in seeds:
        route = DeviatedRoute.random(problem.route, int(s), lateral_max=lateral_max,
                                     speed_off=speed_off)
        res = simulate(problem, route, controller=controller)
        loop = res.closed_loop
        oks.append(res.success)
        devs.append((route.deviation.lateral_m, route.deviation.speed_factor))
        times.append(loop.solve_times_s)
        fb.append(loop.fallbacks)
        first.append("" if res.success else str(loop.report.violations[0].message))
    ok = np.array(oks, bool)
    return TrialSummary(n_runs=int(n_runs), n_ok=int(ok.sum()), seeds=seeds, ok=ok,
                        deviations=np.array(devs), solve_times_s=np.concatenate(times),
                        fallbacks=np.array(fb), first_violation=tuple(first))
