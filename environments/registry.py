"""Named, versioned scenarios shared by the CLI, the benchmarks and the tests (like Gymnasium).

There is no module-level registry object: :func:`builtin_registry` builds a fresh one, so no
state leaks between callers. Register your own with :meth:`Registry.register`.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from planner.errors import InputError
from planner.model.formation import Team
from planner.results import FormationPlan

__all__ = ["Scenario", "Registry", "builtin_registry", "make", "names"]

_NAME = re.compile(r"^[a-z0-9][a-z0-9.\-]*-v\d+$")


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


@dataclass
class Registry:
    """Scenario factories by versioned name."""

    factories: dict[str, tuple[Callable[..., Scenario], str]] = field(default_factory=dict)

    def register(self, name: str, factory: Callable[..., Scenario], description: str = "") -> None:
        """Add a factory under ``name`` (lower case, ending in ``-vN``)."""
        if not _NAME.match(name):
            raise InputError(f"scenario name '{name}' must be lower case and end in -vN",
                             field="name")
        if name in self.factories:
            raise InputError(f"scenario '{name}' is already registered", field="name")
        self.factories[name] = (factory, description)

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self.factories)

    def describe(self) -> dict[str, str]:
        """Name to one-line description."""
        return {n: self.factories[n][1] for n in self.names()}

    def __contains__(self, name: object) -> bool:
        return name in self.factories

    def make(self, name: str, **kwargs: Any) -> Scenario:
        """Build the scenario ``name``; keyword arguments go to its factory."""
        if name not in self.factories:
            close = difflib.get_close_matches(name, self.names(), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise InputError(f"no scenario named '{name}'{hint}", field="scenario")
        return self.factories[name][0](**kwargs)


def _paper_hardware(team: Team | None = None) -> Scenario:
    from environments.routes import StraightRoute
    from planner.model.schedule import paper_hardware_schedule

    team = team or Team()
    # Table I: rigid formation for 35 s; the dog walks the lab's 1 m box in the hardware run.
    route = StraightRoute(start=(-0.5, 0.0), heading=0.0, speed=1.0 / 35.0, length=1.0)
    return Scenario(name="paper-hardware-v0", scene=None, route=route, team=team,
                    baseline=paper_hardware_schedule(team),
                    description="Paper Table I: rigid team (l = 1.25 m) follows the dog 35 s",
                    metadata={"paper": "Table I"})


#: The virtual narrow passage of paper-mixed-v0: walls across y outside ``|y| < GAP / 2``
#: over ``x in PASSAGE_X``, m. The dog (0.3 m/s from x = 0) holds the phase-2 shape (l2 = 0.5,
#: l3 = 0.7) for t in [15, 25] s, when agents 2 and 3 are between x = 4.15 and 7.25 m; the walls
#: start 0.55 m after the first and end 0.65 m before the last, so the schedule's desired motion
#: keeps more than r_drone + clearance from them (checked in tests/test_registry.py).
PAPER_MIXED_GAP = 2.2
PAPER_MIXED_PASSAGE_X = (4.8, 6.6)


def _paper_mixed(team: Team | None = None) -> Scenario:
    from environments.obstacles import Box
    from environments.routes import StraightRoute
    from environments.scene import Bounds, Scene
    from planner.model.schedule import paper_mixed_schedule

    team = team or Team()
    route = StraightRoute(start=(0.0, 0.0), heading=0.0, speed=0.3, length=0.3 * 35.0)
    x0, x1 = PAPER_MIXED_PASSAGE_X
    half, span, height = 0.5 * PAPER_MIXED_GAP, 4.0, 3.0
    # Walls reach 1 m past the flight volume so nothing slips round their ends.
    walls = tuple(Box(center=(0.5 * (x0 + x1), side * 0.5 * (half + span + 1.0), 0.5 * height),
                      size=(x1 - x0, span + 1.0 - half, height)) for side in (1.0, -1.0))
    lead = team.l1_0 + team.min_obstacle_distance + 1.0
    scene = Scene(name="paper-mixed-v0", source="paper-mixed-v0", obstacles=walls,
                  bounds=Bounds((-lead, -span, 0.0), (route.length + lead, span, height)))
    return Scenario(name="paper-mixed-v0", scene=scene, route=route, team=team,
                    baseline=paper_mixed_schedule(team),
                    description="Paper Table II: contract 5-15 s to (0.5, 0.7), hold through a "
                                "virtual 2.2 m passage, expand",
                    metadata={"paper": "Table II", "gap_width": PAPER_MIXED_GAP,
                              "passage_x": PAPER_MIXED_PASSAGE_X, "gap_centre_y": 0.0})


def _narrow_gap(**kwargs: Any) -> Scenario:
    from environments.generators import narrow_gap

    return narrow_gap(**kwargs)


def _slalom(**kwargs: Any) -> Scenario:
    from environments.generators import slalom

    return slalom(**kwargs)


def _corridor_turn(**kwargs: Any) -> Scenario:
    from environments.generators import corridor_turn

    return corridor_turn(**kwargs)


def _pillar_forest(**kwargs: Any) -> Scenario:
    from environments.generators import pillar_forest

    return pillar_forest(**kwargs)


def _doorway(**kwargs: Any) -> Scenario:
    from environments.generators import doorway

    return doorway(**kwargs)


def _bundled(file: str, name: str, description: str) -> Callable[..., Scenario]:
    """Factory of a scenario stored as a bundled scene file (``environments/scenes``)."""

    def factory(team: Team | dict | None = None, start: Any = None, goal: Any = None,
                speed: float | None = None) -> Scenario:
        import dataclasses

        from environments.generators import SCENES_DIR
        from environments.scene import load

        overrides = team.to_dict() if isinstance(team, Team) else team
        sc = load(SCENES_DIR / file, start=start, goal=goal, speed=speed, team=overrides)
        return dataclasses.replace(sc, name=name, description=description,
                                   metadata={**sc.metadata, "scene_file": file})

    return factory


def builtin_registry() -> Registry:
    """A fresh registry with every built-in scenario."""
    reg = Registry()
    reg.register("paper-hardware-v0", _paper_hardware, _paper_hardware().description)
    reg.register("paper-mixed-v0", _paper_mixed, _paper_mixed().description)
    reg.register("narrow-gap-v0", _narrow_gap,
                 "Wall across the flight volume with one gap (width, offset, gap_length)")
    reg.register("slalom-v0", _slalom,
                 "Corridor with baffles from alternate walls; the dog weaves through")
    reg.register("corridor-turn-v0", _corridor_turn,
                 "L-shaped corridor narrower than the team, with a 90-degree turn")
    reg.register("pillar-forest-v0", _pillar_forest,
                 "Seeded random pillars around a straight walk with a passable channel")
    reg.register("doorway-v0", _doorway, "Wall mesh (STL) with a 2.0 m door")
    depot = "Real SLAM map (Nav2 depot), route planned between the pillar rows"
    reg.register("depot-v0", _bundled("depot.yaml", "depot-v0", depot), depot)
    tb3 = "Real SLAM map (Nav2 TurtleBot3 sandbox), low walls; the dog threads the pillars"
    reg.register("tb3-sandbox-v0", _bundled("tb3_sandbox.yaml", "tb3-sandbox-v0", tb3), tb3)
    return reg


def make(name: str, **kwargs: Any) -> Scenario:
    """Build a built-in scenario by name."""
    return builtin_registry().make(name, **kwargs)


def names() -> list[str]:
    """Names of the built-in scenarios."""
    return builtin_registry().names()
