"""Named, versioned scenarios shared by the CLI, the benchmarks and the tests (like Gymnasium).

An entry is a name, a one-line description and an *entry point*: a ``"module:callable"``
string resolved only when the scenario is built (as in Gymnasium's registry), so listing the
scenarios imports none of them. A callable is accepted too, for factories defined in a test
or a notebook.

There is no module-level registry object: :func:`builtin_registry` builds a fresh one, so no
state leaks between callers. Register your own with :meth:`Registry.register`.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from planner.errors import InputError

__all__ = ["EntryPoint", "Registry", "builtin_registry", "make", "names"]

_NAME = re.compile(r"^[a-z0-9][a-z0-9.\-]*-v\d+$")
_ENTRY_POINT = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")

#: A scenario factory: ``"package.module:function"`` or the function itself. It takes the
#: scenario's parameters as keywords (``team``: a Team, or a mapping of overrides merged onto
#: the scenario's own team) and returns an :class:`environments.scenario.Scenario`.
EntryPoint = str | Callable[..., Any]


def _resolve(name: str, entry_point: EntryPoint) -> Callable[..., Any]:
    """The factory an entry point names (imports its module)."""
    if callable(entry_point):
        return entry_point
    module, _, attr = entry_point.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise InputError(f"scenario '{name}': cannot resolve entry point '{entry_point}' "
                         f"({exc.__class__.__name__}: {exc})", field="entry_point") from None


@dataclass
class Registry:
    """Scenario entry points by versioned name.

    Attributes
    ----------
    entries
        Name to ``(entry point, description)``.
    """

    entries: dict[str, tuple[EntryPoint, str]] = field(default_factory=dict)

    def register(self, name: str, entry_point: EntryPoint, description: str = "") -> None:
        """Add ``entry_point`` under ``name`` (lower case, ending in ``-vN``).

        Raises
        ------
        InputError
            A malformed or taken name, or an entry point that is neither ``"module:callable"``
            nor a callable. The entry point itself is not imported here.
        """
        if not _NAME.match(name):
            raise InputError(f"scenario name '{name}' must be lower case and end in -vN",
                             field="name")
        if name in self.entries:
            raise InputError(f"scenario '{name}' is already registered", field="name")
        if not callable(entry_point) and not (isinstance(entry_point, str)
                                              and _ENTRY_POINT.match(entry_point)):
            raise InputError(f"scenario '{name}': entry point must be 'module:callable' or a "
                             f"callable, got {entry_point!r}", field="entry_point")
        self.entries[name] = (entry_point, description)

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self.entries)

    def describe(self) -> dict[str, str]:
        """Name to one-line description (imports no entry point)."""
        return {n: self.entries[n][1] for n in self.names()}

    def __contains__(self, name: object) -> bool:
        return name in self.entries

    def make(self, name: str, **kwargs: Any) -> Any:
        """Build the scenario ``name`` once; keyword arguments go to its factory.

        Returns
        -------
        Scenario
            An :class:`environments.scenario.Scenario`; one its factory left without a
            ``description`` gets the registered one.
        """
        if name not in self.entries:
            close = difflib.get_close_matches(name, self.names(), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise InputError(f"no scenario named '{name}'{hint}", field="scenario")
        entry_point, description = self.entries[name]
        scenario = _resolve(name, entry_point)(**kwargs)
        if description and not getattr(scenario, "description", "x"):
            scenario = dataclasses.replace(scenario, description=description)
        return scenario


_GEN = "environments.generators"

#: The built-in scenarios: name, entry point, description.
_BUILTIN = (
    ("paper-hardware-v0", f"{_GEN}:paper_hardware",
     "Paper Table I: rigid team (l = 1.25 m) follows the dog 35 s"),
    ("paper-mixed-v0", f"{_GEN}:paper_mixed",
     "Paper Table II: contract 5-15 s to (0.5, 0.7), hold through a virtual 2.2 m passage, "
     "expand"),
    ("narrow-gap-v0", f"{_GEN}:narrow_gap",
     "Wall across the flight volume with one gap (width, offset, gap_length)"),
    ("slalom-v0", f"{_GEN}:slalom",
     "Corridor with baffles from alternate walls; the dog weaves through"),
    ("corridor-turn-v0", f"{_GEN}:corridor_turn",
     "L-shaped corridor narrower than the team, with a 90-degree turn"),
    ("pillar-forest-v0", f"{_GEN}:pillar_forest",
     "Seeded random pillars around a straight walk with a passable channel"),
    ("pillar-forest-v1", f"{_GEN}:pillar_forest_narrows",
     "The pillar forest with its channel pinched by pillar pairs: the route meets its width"),
    ("doorway-v0", f"{_GEN}:doorway", "Wall mesh (STL) with a 2.0 m door"),
    ("depot-v0", f"{_GEN}:depot",
     "Real SLAM map (Nav2 depot), route planned between the pillar rows"),
    ("tb3-sandbox-v0", f"{_GEN}:tb3_sandbox",
     "Real SLAM map (Nav2 TurtleBot3 sandbox), low walls; the dog threads the pillars"),
)


def builtin_registry() -> Registry:
    """A fresh registry with every built-in scenario (nothing is imported or built)."""
    reg = Registry()
    for name, entry_point, description in _BUILTIN:
        reg.register(name, entry_point, description)
    return reg


def make(name: str, **kwargs: Any) -> Any:
    """Build a built-in scenario by name (an :class:`environments.scenario.Scenario`)."""
    return builtin_registry().make(name, **kwargs)


def names() -> list[str]:
    """Names of the built-in scenarios."""
    return builtin_registry().names()
