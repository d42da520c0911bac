"""The planning task every loader and generator returns: where, the dog's route, the team.

A :class:`Scenario` comes from :func:`planner.pipeline.load` (a registered name or a file),
from :mod:`environments.scene` (a file), from :mod:`environments.generators` or from a
:class:`environments.registry.Registry` entry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from planner.model.formation import Team
from planner.results import FormationPlan

__all__ = ["Scenario"]


@dataclass(frozen=True)
class Scenario:
    """A complete planning task: where, the dog's route, the team.

    Attributes
    ----------
    name
        Registered name (``narrow-gap-v0``) or the scene file's ``name``.
    scene
        An :class:`environments.scene.Scene` (obstacles, flight volume), or ``None`` for free
        space.
    route
        The dog's route, a :class:`environments.routes.DogTrajectory`.
    team
        Team parameters.
    baseline
        The paper's schedule for this scenario when it has one (a
        :class:`planner.model.schedule.PhaseSchedule`), else ``None``.
    description
        One line for ``--list`` and the README.
    metadata
        Generator parameters (e.g. ``{"width": 1.6, "offset": 0.0, "gap_x": 6.0}``).
    """

    name: str
    scene: Any
    route: Any
    team: Team = field(default_factory=Team)
    baseline: FormationPlan | None = None
    description: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """Mission length, s: the dog's route, or the baseline schedule if that is longer."""
        d = float(self.route.duration)
        if self.baseline is not None:
            d = max(d, float(self.baseline.tf))
        return d
