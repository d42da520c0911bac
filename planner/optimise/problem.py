"""The planning problem, described once and independently of how it is solved.

Following rockit's separation, this module only *describes* what is wanted: the scene, the
dog's route, the team, the limits, the cost weights and the time grid. :mod:`planner.optimise.nlp`
transcribes a :class:`PlanningProblem` into a CasADi NLP and solves it; :mod:`planner.optimise.mpc`
re-solves the same description over a receding horizon.

Everything here is a frozen dataclass validated on construction; bad values raise
:class:`planner.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import DESIGN_VARIABLES, Team
from planner.validation import number as _number

__all__ = ["CostWeights", "Limits", "PlanningProblem", "FENCE_INSET_M"]

#: How far inside the flight volume's sides (x, y) a drone's centre is kept, m: by the NLP's
#: rows at the knots at first (a violation found between knots by the dense check raises it),
#: and by the end shapes and the shape search. The verification checks the centres (as PX4's
#: geofence does); this small inset covers the centres' excursion between knots. The floor and
#: the ceiling (free altitude) keep a drone's radius: the ground is the volume's floor. It was
#: the drone's radius, which refused routes that carry agent 1 (placed by the route alone)
#: within a radius of a wall of the volume although every centre stayed inside (campaign
#: maps-001 at seed 31 with a drawn team, maps-019 of the 200-case campaign at seed 1).
FENCE_INSET_M = 0.05


@dataclass(frozen=True)
class CostWeights:
    """Weights of the NLP's cost, integrated over time (each term is multiplied by the knot
    spacing, so the cost is an integral in s and independent of how finely the grid is cut).

    The cost says: stay undeformed (the team is most useful at its reference shape), do not
    rotate the triangle about the dog without need, and move smoothly.
    """

    length: float = 1.0
    """On ``(l2 - l0)^2 + (l3 - l0)^2``; 1/(m^2 s)."""
    spread: float = 0.5
    """On ``((theta3 - theta2) - (theta3_0 - theta2_0))^2``, the opening of the triangle at the
    dog; 1/(rad^2 s)."""
    rotation: float = 2.0
    """On ``((theta2 + theta3)/2 - (theta2_0 + theta3_0)/2)^2``, rotation of agents 2 and 3
    about the dog (needless rotation); 1/(rad^2 s)."""
    altitude: float = 1.0
    """On ``(z_d - team.z_d)^2`` when the altitude is free; 1/(m^2 s)."""
    rate: float = 0.5
    """On the squared rates of all design variables; s/m^2 (s/rad^2 for angles)."""
    accel: float = 0.2
    """On the squared accelerations of all design variables; s^3/m^2 (s^3/rad^2)."""
    jerk: float = 0.05
    """On the squared jerk of all design variables, integrated exactly over every segment;
    s^5/m^2 (s^5/rad^2)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _number(f"weights.{f.name}", getattr(self, f.name),
                                                     nonnegative=True))


@dataclass(frozen=True)
class Limits:
    """Margins and bounds of the problem beyond the team's own parameters (:class:`Team`).

    The team gives ``l_min``, ``l0``, ``lambda_min``, ``d_sep``, ``r_drone``, ``clearance``,
    ``r_dog``, ``v_max`` and ``a_max``; these fields say how strictly the optimiser keeps them,
    so that the densely verified plan holds them between the points the NLP sees.
    """

    theta_gap_min: float = 0.35
    """Least ``theta3 - theta2``, rad (agents 2 and 3 never swap sides)."""
    det_min: float = 0.02
    """Least ``det Q`` (no reflection, kept away from singular), dimensionless."""
    clearance_margin: float = 0.005
    """Extra obstacle clearance the NLP demands on top of ``r_drone + clearance``, m (the
    plan is then verified against the exact geometry with FCL, and the demand is raised
    wherever that check finds a shortfall)."""
    margin: float = 0.005
    """Extra margin on the enclosure and separation constraints, m."""
    length_margin: float = 0.001
    """The NLP keeps ``l2, l3`` this far inside ``[l_min, l0]`` at its points, m."""
    lambda_margin: float = 0.002
    """Extra margin on ``lambda_min`` at the NLP's points (dimensionless)."""
    speed_fraction: float = 0.97
    """The NLP bounds the speed by ``speed_fraction * v_max`` and the acceleration by
    ``speed_fraction * a_max`` at its points, so the dense check between them holds;
    dimensionless, in (0, 1]."""
    z_min: float = 0.5
    """Lowest formation altitude when the altitude is a design variable, m."""
    z_max: float = 3.0
    """Highest formation altitude when the altitude is a design variable, m."""
    vz_max: float = 0.5
    """Vertical speed limit when the altitude is free, m/s."""

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _number(f"limits.{f.name}", getattr(self, f.name),
                                                     nonnegative=True))
        for name in ("theta_gap_min", "det_min", "vz_max"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"must be > 0, got {getattr(self, name)!r}",
                                  field=f"limits.{name}")
        if not 0.0 < self.speed_fraction <= 1.0:
            raise ConfigError(f"must be in (0, 1], got {self.speed_fraction!r}",
                              field="limits.speed_fraction")
        if self.z_max <= self.z_min:
            raise ConfigError(f"need z_max > z_min, got z_min={self.z_min!r}, "
                              f"z_max={self.z_max!r}", field="limits.z_max")


@dataclass(frozen=True)
class PlanningProblem:
    """What to plan: the team's formation over ``[t0, tf]`` around the dog's route.

    Attributes
    ----------
    route
        The dog's route, an :class:`environments.routes.DogTrajectory` (``duration``,
        ``sample(t)``).
    team
        Team geometry and limits.
    scene
        An :class:`environments.scene.Scene` (obstacles, flight volume, distance field), or
        ``None`` for free space.
    t0
        Start of the plan, s.
    tf
        End of the plan, s; ``None`` means the end of the route.
    knot_spacing
        Target spacing of the knots, s (the grid is ``linspace(t0, tf, K)`` with ``K`` the
        least count whose spacing does not exceed this), in (0, 5].
    subsamples
        Points per knot interval where every constraint is imposed (the knot itself plus
        ``subsamples - 1`` points inside), >= 1. Inside points bound how far the formation can
        move between checked points, which stops knots from jumping through thin walls.
    free_altitude
        Whether ``z_d`` is a design variable (between ``limits.z_min`` and ``limits.z_max``);
        otherwise it stays at ``team.z_d``.
    initial
        Design variables at ``t0``, shape ``(5,)``; ``None`` means the team's reference shape.
        The plan starts there at rest (zero rates and accelerations). Where the reference
        shape does not clear the obstacles at ``t0`` and no shape is given, the planner
        chooses the nearest that does (:mod:`planner.optimise.ends`).
    final
        Design variables at ``tf``, shape ``(5,)``, pinned; ``None`` (default) lets the
        planner choose the shape the team lands in.
    initial_pinned
        Whether ``initial`` is the user's (kept even where it collides: the planner then
        refuses); ``None`` means "whether ``initial`` was given".
    limits
        Margins and altitude bounds.
    weights
        Cost weights.
    field_resolution
        Cell size of the distance field the NLP uses, m, in (0, 0.5].
    knot_times
        Explicit knot times, s, strictly increasing from ``t0`` to ``tf``, shape ``(K,)``;
        ``None`` (default): the uniform grid at ``knot_spacing``. The NLP places its own where
        the route needs them (dense near obstacles and manoeuvres, sparse in open space:
        :func:`planner.optimise.nlp.knots_by_need`) unless they are given here.
    """

    route: Any
    team: Team = field(default_factory=Team)
    scene: Any = None
    t0: float = 0.0
    tf: float | None = None
    knot_spacing: float = 0.5
    subsamples: int = 2
    free_altitude: bool = False
    initial: np.ndarray | None = None
    final: np.ndarray | None = None
    initial_pinned: bool | None = None
    limits: Limits = field(default_factory=Limits)
    weights: CostWeights = field(default_factory=CostWeights)
    field_resolution: float = 0.05
    knot_times: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not (hasattr(self.route, "sample") and hasattr(self.route, "duration")):
            raise ConfigError(f"expected a dog route with sample(t) and duration, got "
                              f"{type(self.route).__name__}", field="problem.route")
        if not isinstance(self.team, Team):
            raise ConfigError(f"expected a Team, got {type(self.team).__name__}",
                              field="problem.team")
        if not isinstance(self.limits, Limits):
            raise ConfigError(f"expected Limits, got {type(self.limits).__name__}",
                              field="problem.limits")
        if not isinstance(self.weights, CostWeights):
            raise ConfigError(f"expected CostWeights, got {type(self.weights).__name__}",
                              field="problem.weights")
        object.__setattr__(self, "t0", _number("problem.t0", self.t0))
        tf = float(self.route.duration) if self.tf is None else _number("problem.tf", self.tf)
        if tf <= self.t0:
            raise ConfigError(f"need tf > t0, got t0={self.t0!r}, tf={tf!r}",
                              field="problem.tf")
        object.__setattr__(self, "tf", tf)
        h = _number("problem.knot_spacing", self.knot_spacing, positive=True)
        if h > 5.0:
            raise ConfigError(f"must be <= 5 s, got {h!r}", field="problem.knot_spacing")
        object.__setattr__(self, "knot_spacing", h)
        if self.knot_times is not None:
            object.__setattr__(self, "knot_times", self._checked_knot_times(self.knot_times))
        if isinstance(self.subsamples, bool) or not isinstance(self.subsamples,
                                                               (int, np.integer)):
            raise ConfigError(f"expected an integer, got {self.subsamples!r}",
                              field="problem.subsamples")
        if not 1 <= int(self.subsamples) <= 20:
            raise ConfigError(f"must be in [1, 20], got {self.subsamples!r}",
                              field="problem.subsamples")
        object.__setattr__(self, "subsamples", int(self.subsamples))
        self._check_size()
        object.__setattr__(self, "free_altitude", bool(self.free_altitude))
        res = _number("problem.field_resolution", self.field_resolution, positive=True)
        if res > 0.5:
            raise ConfigError(f"must be <= 0.5 m, got {res!r}", field="problem.field_resolution")
        object.__setattr__(self, "field_resolution", res)
        if self.initial_pinned is None:
            object.__setattr__(self, "initial_pinned", self.initial is not None)
        object.__setattr__(self, "initial_pinned", bool(self.initial_pinned))
        init = self.team.reference_design() if self.initial is None else \
            self._design("problem.initial", self.initial)
        if self.final is not None:
            object.__setattr__(self, "final", self._design("problem.final", self.final))
        init = init.copy()
        init.setflags(write=False)
        object.__setattr__(self, "initial", init)
        if self.free_altitude and not self.limits.z_min <= init[4] <= self.limits.z_max:
            raise ConfigError(f"initial z_d = {init[4]!r} m is outside [z_min, z_max] = "
                              f"[{self.limits.z_min}, {self.limits.z_max}] m",
                              field="problem.initial")

    def _design(self, name: str, value: Any) -> np.ndarray:
        """``value`` as 5 validated design variables, a read-only copy."""
        d = np.array(value, dtype=float).reshape(-1)
        if d.shape != (len(DESIGN_VARIABLES),) or not np.all(np.isfinite(d)):
            raise ConfigError(f"expected {len(DESIGN_VARIABLES)} finite values "
                              f"({', '.join(DESIGN_VARIABLES)}), got {value!r}", field=name)
        if not self.team.l_min <= d[0] <= self.team.l0 or \
                not self.team.l_min <= d[1] <= self.team.l0:
            raise ConfigError(f"l2 and l3 must be in [l_min, l0] = [{self.team.l_min}, "
                              f"{self.team.l0}] m, got {d[0]!r}, {d[1]!r}", field=name)
        if not d[2] < d[3]:
            raise ConfigError(f"need theta2 < theta3, got {d[2]!r}, {d[3]!r}", field=name)
        d.setflags(write=False)
        return d

    def _check_size(self) -> None:
        """Refuse, before anything is built, a knot grid larger than this machine can hold
        (the route-duration limit of :mod:`environments.resources` holds only at its knot
        spacing; a finer ``knot_spacing`` would pass it and then exhaust the memory)."""
        from environments.resources import machine_limits

        limits = machine_limits()
        knots = math.ceil(self.horizon / self.knot_spacing - 1e-9) + 1
        if knots > limits.max_knots:
            raise ConfigError(
                f"{knots} knots over {self.horizon:.1f} s at {self.knot_spacing:g} s spacing; "
                f"this machine accepts at most {limits.max_knots} knots (memory "
                f"{limits.memory_bytes / 2**30:.1f} GiB): use a larger spacing",
                field="problem.knot_spacing")

    def _checked_knot_times(self, times: Any) -> tuple[float, ...]:
        try:
            t = np.asarray(times, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"expected a sequence of times in s, got {times!r}",
                              field="problem.knot_times") from None
        if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)):
            raise ConfigError(f"expected at least two finite times in s, got {times!r}",
                              field="problem.knot_times")
        if np.any(np.diff(t) <= 0.0):
            raise ConfigError("must be strictly increasing", field="problem.knot_times")
        if abs(t[0] - self.t0) > 1e-9 or abs(t[-1] - self.tf) > 1e-9:
            raise ConfigError(f"must run from t0 = {self.t0:g} s to tf = {self.tf:g} s, got "
                              f"{t[0]:g} .. {t[-1]:g} s", field="problem.knot_times")
        if np.max(np.diff(t)) > 5.0:
            raise ConfigError("knots more than 5 s apart", field="problem.knot_times")
        t[0], t[-1] = self.t0, self.tf
        return tuple(float(v) for v in t)

    # -- the grid ------------------------------------------------------------------------------
    @property
    def horizon(self) -> float:
        """Length of the planned interval ``tf - t0``, s."""
        return float(self.tf - self.t0)

    @property
    def n_knots(self) -> int:
        """Number of knots ``K`` (>= 2)."""
        if self.knot_times is not None:
            return len(self.knot_times)
        return max(2, int(math.ceil(self.horizon / self.knot_spacing - 1e-9)) + 1)

    @property
    def t_knots(self) -> np.ndarray:
        """Knot times, s, shape ``(K,)``."""
        if self.knot_times is not None:
            return np.array(self.knot_times)
        return np.linspace(self.t0, self.tf, self.n_knots)

    @property
    def knot_intervals(self) -> np.ndarray:
        """Length of each knot interval, s, shape ``(K - 1,)``."""
        return np.diff(self.t_knots)

    @property
    def t_points(self) -> np.ndarray:
        """Times where the NLP imposes every constraint, s: the knots and ``subsamples - 1``
        evenly spaced points inside each interval.

        Shape ``((K - 1) * subsamples + 1,)``.
        """
        tk, ns = self.t_knots, int(self.subsamples)
        inner = tk[:-1, None] + np.diff(tk)[:, None] * (np.arange(ns) / ns)[None, :]
        return np.r_[inner.ravel(), tk[-1]]

    @property
    def n_design(self) -> int:
        """Number of design variables the NLP chooses: 4, or 5 with a free altitude."""
        return 5 if self.free_altitude else 4

    @classmethod
    def from_scenario(cls, scenario: Any, **kwargs: Any) -> PlanningProblem:
        """The problem of a registered :class:`environments.registry.Scenario`.

        Keyword arguments override fields (``knot_spacing``, ``limits``, ...).
        """
        kwargs.setdefault("team", scenario.team)
        return cls(route=scenario.route, scene=scenario.scene, **kwargs)
