"""How large an input this machine can plan for, checked before any of the work starts.

Every stage's memory grows with one size of the input: the map's cells (reading and classifying
the image), the cells of the grid a ``start``/``goal`` route is planned on (a distance field and a
graph per cell), and the route's duration (knots of the NLP, samples of the desired and tracked
motion). :class:`ResourceLimits` turns a memory budget into the largest of each, from the costs
per unit measured on this project (``python -m benchmarks.fuzz`` records them again in its
``limits.json``), and :func:`machine_limits` takes the budget from this machine: half of the
smaller of its physical memory and the process's address-space limit (``ulimit -v``).

Coordinates and sizes in scene files are bounded too (:data:`MAX_COORDINATE_M`): FCL's box and
cylinder distance code crashes the process (a segfault, no message) on sizes from about 1e155 m,
and no indoor scene comes near a thousand kilometres.
"""

from __future__ import annotations

import math
import os
import resource
from dataclasses import dataclass

from planner.validation import number

__all__ = ["ResourceLimits", "machine_limits", "MAX_COORDINATE_M", "MIN_SIZE_M", "MAX_NAME_CHARS",
           "MAX_OBSTACLES", "BYTES_PER_MAP_CELL", "BYTES_PER_ROUTE_GRID_CELL",
           "BYTES_PER_ROUTE_SECOND", "KNOT_SPACING_S"]

#: Largest absolute coordinate, size, radius or height accepted in a scene or map, m.
MAX_COORDINATE_M = 1.0e6
#: Smallest size, radius, height or thickness of an obstacle, m: below it trimesh and shapely
#: treat a solid as degenerate (a prism 1e-63 m tall).
MIN_SIZE_M = 1.0e-6
#: Most obstacles listed in one scene file: each costs about 7 ms to load, place in the
#: collision world and cut at flight altitude (5,000 boxes: 37 s for the quintic planner), so
#: the 20,000 of a runaway generator would run for minutes. An occupancy grid is one obstacle
#: however many cells it has.
MAX_OBSTACLES = 5000
#: Longest scene ``name`` (it titles every figure), characters.
MAX_NAME_CHARS = 200
#: Peak memory per cell of a ROS map while it is read and merged into rectangles, bytes
#: (a 3000 x 3000 map with waypoints: 0.36 GB above the interpreter's, 40 bytes per cell).
BYTES_PER_MAP_CELL = 48.0
#: Peak memory per cell of the grid a start/goal route is planned on, bytes (two distance
#: fields and an 8-connected graph; a 3000 x 3000 map: 3.5 GB, about 390 bytes per cell).
BYTES_PER_ROUTE_GRID_CELL = 400.0
#: Peak memory per second of the dog's route for the NLP (the largest of the planners, knots
#: every :data:`KNOT_SPACING_S`), with tracking, verification and figures, bytes
#: (a 33 s route: 217 MB, a 133 s route: 425 MB).
BYTES_PER_ROUTE_SECOND = 2.2e6
#: The optimiser's default knot spacing, s, for the knot count the duration limit implies.
KNOT_SPACING_S = 0.5


@dataclass(frozen=True)
class ResourceLimits:
    """The largest inputs accepted for a memory budget.

    Attributes
    ----------
    memory_bytes
        The budget, bytes, > 0.
    """

    memory_bytes: float
    """Memory the run may use, bytes."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "memory_bytes",
                           number("limits.memory_bytes", self.memory_bytes, positive=True))

    @property
    def max_map_cells(self) -> int:
        """Most cells (width x height pixels) of a ROS map image."""
        return int(self.memory_bytes // BYTES_PER_MAP_CELL)

    @property
    def max_route_grid_cells(self) -> int:
        """Most cells of the grid a start/goal route is planned on."""
        return int(self.memory_bytes // BYTES_PER_ROUTE_GRID_CELL)

    @property
    def max_route_duration_s(self) -> float:
        """Longest walk of the dog, s (route length over speed, or a trajectory's span)."""
        return self.memory_bytes / BYTES_PER_ROUTE_SECOND

    @property
    def max_knots(self) -> int:
        """Knots of the NLP at :data:`KNOT_SPACING_S` over the longest route."""
        return int(self.max_route_duration_s / KNOT_SPACING_S) + 1

    def describe(self) -> dict[str, float]:
        """Every limit by name (for ``limits.json`` and messages)."""
        return {"memory_bytes": self.memory_bytes, "max_map_cells": self.max_map_cells,
                "max_route_grid_cells": self.max_route_grid_cells,
                "max_route_duration_s": self.max_route_duration_s,
                "max_knots": self.max_knots, "max_coordinate_m": MAX_COORDINATE_M}


def machine_memory_bytes() -> float:
    """The smaller of physical memory and the address-space limit (``RLIMIT_AS``), bytes."""
    try:
        physical = float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        physical = math.inf
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    cap = math.inf if soft == resource.RLIM_INFINITY else float(soft)
    total = min(physical, cap)
    return total if math.isfinite(total) else 8.0 * 2**30


def machine_limits() -> ResourceLimits:
    """:class:`ResourceLimits` for half of :func:`machine_memory_bytes`.

    Half, because the interpreter, CasADi and the libraries take their share and the page cache
    and other programs need room.
    """
    return ResourceLimits(0.5 * machine_memory_bytes())
