"""The paper's planner: quintic blends of the design variables over fixed phases.

``beta(tau) = 6 tau^5 - 15 tau^4 + 10 tau^3`` moves each design variable from its value at the
start of a phase to its target at the end, with zero rate and acceleration at both ends. Values
hold between phases. Rates and accelerations are analytic.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import DESIGN_VARIABLES, FormationSample, Team
from planner.model.quintic import smoothstep_derivatives
from planner.validation import number

__all__ = [
    "Phase",
    "PhaseSchedule",
    "paper_hardware_schedule",
    "paper_mixed_schedule",
]


@dataclass(frozen=True)
class Phase:
    """One blend: the named design variables move to ``targets`` over ``[t0, tf]``.

    Attributes
    ----------
    t0, tf
        Start and end of the phase, s; ``tf > t0``.
    targets
        Target values by design-variable name (``l2``, ``l3`` in m; ``theta2``, ``theta3`` in
        rad; ``z_d`` in m). Variables not named hold their value.
    name
        Free text (``contract``, ``hold``, ``expand``).
    """

    t0: float
    tf: float
    targets: Mapping[str, float] = field(default_factory=dict)
    name: str = ""

    def __post_init__(self) -> None:
        for attr in ("t0", "tf"):
            object.__setattr__(self, attr, number(f"phase.{attr}", getattr(self, attr)))
        if self.tf <= self.t0:
            raise ConfigError(f"need tf > t0, got t0={self.t0}, tf={self.tf}", field="phase.tf")
        for key in self.targets:
            if key not in DESIGN_VARIABLES:
                raise ConfigError(f"unknown design variable '{key}', expected one of "
                                  f"{', '.join(DESIGN_VARIABLES)}", field=f"phase.targets.{key}")
        object.__setattr__(self, "targets", {key: number(f"phase.targets.{key}", value)
                                             for key, value in self.targets.items()})


@dataclass(frozen=True)
class PhaseSchedule:
    """A sequence of non-overlapping quintic phases from an initial shape.

    Attributes
    ----------
    initial
        Design variables at the start, shape ``(5,)``: ``(l2, l3, theta2, theta3, z_d)``.
    phases
        In ascending time, not overlapping.
    t_end
        End of the mission, s (the schedule holds its last values until then).
    """

    initial: np.ndarray
    phases: tuple[Phase, ...]
    t_end: float

    def __post_init__(self) -> None:
        init = np.asarray(self.initial, dtype=float).reshape(-1)
        if init.shape != (len(DESIGN_VARIABLES),) or not np.all(np.isfinite(init)):
            raise ConfigError(f"expected {len(DESIGN_VARIABLES)} finite initial values, got "
                              f"{self.initial!r}", field="schedule.initial")
        object.__setattr__(self, "initial", init)
        object.__setattr__(self, "phases", tuple(self.phases))
        for k in range(1, len(self.phases)):
            if self.phases[k].t0 < self.phases[k - 1].tf - 1e-12:
                raise ConfigError(f"phase {k} starts at {self.phases[k].t0} s before phase "
                                  f"{k - 1} ends at {self.phases[k - 1].tf} s",
                                  field=f"schedule.phases[{k}].t0")

    @property
    def t0(self) -> float:
        """Start of the mission, s (always 0)."""
        return 0.0

    @property
    def tf(self) -> float:
        """End of the mission, s."""
        return float(self.t_end)

    def knot_values(self) -> np.ndarray:
        """Design variables at the start and at the end of every phase, shape ``(K, 5)``."""
        out = [self.initial.copy()]
        cur = self.initial.copy()
        for ph in self.phases:
            for key, val in ph.targets.items():
                cur[DESIGN_VARIABLES.index(key)] = val
            out.append(cur.copy())
        return np.array(out)

    def sample(self, t: Sequence[float] | np.ndarray) -> FormationSample:
        """Values, rates and accelerations at times ``t`` (shape ``(T,)``, s)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        vals = np.tile(self.initial, (t.size, 1))
        rates = np.zeros_like(vals)
        accs = np.zeros_like(vals)
        start = self.initial.copy()
        for ph in self.phases:
            end = start.copy()
            for key, val in ph.targets.items():
                end[DESIGN_VARIABLES.index(key)] = val
            T = ph.tf - ph.t0
            beta, db, ddb = smoothstep_derivatives((t - ph.t0) / T)
            after = t >= ph.t0
            delta = end - start
            vals[after] = start + beta[after, None] * delta
            rates[after] = db[after, None] * delta / T
            accs[after] = ddb[after, None] * delta / T**2
            start = end
        return FormationSample(t=t, values=vals, rates=rates, accels=accs)


def paper_hardware_schedule(team: Team, t_end: float = 35.0) -> PhaseSchedule:
    """Table I: the rigid run, ``l2 = l3 = l0`` over ``[0, 35] s``."""
    return PhaseSchedule(initial=team.reference_design(),
                         phases=(Phase(0.0, 35.0, {"l2": team.l0, "l3": team.l0}, "rigid"),),
                         t_end=t_end)


def paper_mixed_schedule(team: Team, t_end: float = 35.0, *, l2: float = 0.5, l3: float = 0.7,
                         start: float = 5.0, duration: float = 10.0,
                         hold: float = 10.0) -> PhaseSchedule:
    """Table II: contract over ``[5, 15] s`` to ``(0.5, 0.7)``, hold to 25 s, expand to 35 s.

    ``start``, ``duration`` and ``hold`` shift and stretch the three windows (the benchmark
    places them around a gap); the defaults are the paper's.
    """
    t1, t2, t3 = start + duration, start + duration + hold, start + 2 * duration + hold
    return PhaseSchedule(
        initial=team.reference_design(),
        phases=(
            Phase(start, t1, {"l2": l2, "l3": l3}, "contract"),
            Phase(t1, t2, {}, "hold"),
            Phase(t2, t3, {"l2": team.l0, "l3": team.l0}, "expand"),
        ),
        t_end=max(t_end, t3),
    )
