"""Every exception the library raises on purpose, in one module.

The command line maps them to exit codes (DESIGN.md section 4): an :class:`InputError`
(or subclass) is bad input and exits 2 with its one-line message; an
:class:`InfeasibleError` means no safe plan exists or was found and exits 3; anything
else derived from :class:`PlannerError` exits 1.
"""

from __future__ import annotations

import os

__all__ = [
    "PlannerError",
    "InputError",
    "SceneError",
    "ConfigError",
    "InfeasibleError",
    "SolverError",
    "PlannerWarning",
    "SolverCacheWarning",
]


class PlannerError(Exception):
    """Base class of every error this project raises deliberately."""


class InputError(PlannerError, ValueError):
    """Bad input from the user: a file, a field or an option is invalid.

    Parameters
    ----------
    problem
        What is wrong and, where it helps, what was expected.
    file
        The file the bad value came from, if any (shown by its name as given).
    field
        Dotted path of the offending field, e.g. ``obstacles[3].size``.
    """

    def __init__(self, problem: str, *, file: str | os.PathLike | None = None,
                 field: str | None = None) -> None:
        self.problem = str(problem)
        self.file = None if file is None else os.fspath(file)
        self.field = field
        super().__init__(self._compose())

    def _compose(self) -> str:
        parts = [p for p in (self.file, self.field) if p]
        prefix = ": ".join(parts)
        # One line, always: the CLI prints it as the whole message.
        text = self.problem.replace("\n", " ")
        return f"{prefix}: {text}" if prefix else text


class SceneError(InputError):
    """A scene file, map, mesh or route file is unreadable or invalid."""


class ConfigError(InputError):
    """A configuration value (team, limits, solver options) is invalid."""


class InfeasibleError(PlannerError):
    """No safe plan exists or none was found.

    Parameters
    ----------
    reason
        Names where and why, e.g. ``"the gap at x = 6.00 m is 1.35 m wide; this team
        needs at least 1.46 m"``.
    location
        Optional ``(x, y)`` in the global frame, metres, of the blocking place.
    """

    def __init__(self, reason: str, *, location: tuple[float, float] | None = None) -> None:
        self.reason = str(reason)
        self.location = location
        super().__init__(self.reason)


class SolverError(PlannerError):
    """A numerical solver failed in a way that is not a statement about feasibility."""


class PlannerWarning(UserWarning):
    """Something the user should know that does not stop the run; ``plan-from-map`` prints each
    one as one line on stderr (library warnings only with ``-v``)."""


class SolverCacheWarning(PlannerWarning, RuntimeWarning):
    """Compiled solvers are unavailable; solvers are built in memory (slower start)."""
