"""Scenes: obstacles, the flight volume, and loading them from every kind of input.

A :class:`Scene` is immutable. Its collision world (:attr:`Scene.world`) and distance fields
(:meth:`Scene.distance_field`) are built on first use and cached on the instance.

:func:`load` is the one entry point for users and the command line; every problem with the input
raises :class:`planner.errors.SceneError` naming the file, the field and what was expected.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from environments.collision import CollisionWorld
from environments.obstacles import Box, Cylinder, Mesh, Obstacle, OccupancyGrid, Prism
from planner.errors import SceneError

__all__ = ["Bounds", "Scene", "Box", "Cylinder", "Prism", "Mesh", "OccupancyGrid"]


@dataclass(frozen=True)
class Bounds:
    """An axis-aligned flight volume (geofence).

    Attributes
    ----------
    lower, upper
        Corners ``(x, y, z)``, m, shape ``(3,)``, ``lower < upper`` componentwise.
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=float).ravel()
        hi = np.asarray(self.upper, dtype=float).ravel()
        if lo.shape != (3,) or hi.shape != (3,):
            raise SceneError(f"bounds need min and max of 3 numbers, got {lo.tolist()} and "
                             f"{hi.tolist()}", field="bounds")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise SceneError("bounds must be finite", field="bounds")
        if np.any(hi <= lo):
            raise SceneError(f"need bounds.min < bounds.max in every axis, got min "
                             f"{lo.tolist()}, max {hi.tolist()}", field="bounds.max")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """True for points inside or on the volume, bool ``(K,)``; ``points (K, 3)``, m."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        return np.all((p >= self.lower) & (p <= self.upper), axis=1)

    def margin(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the volume's nearest face, m, ``(K,)`` (positive inside)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        return np.min(np.minimum(p - self.lower, self.upper - p), axis=1)


@dataclass(frozen=True, eq=False)
class Scene:
    """Obstacles and flight volume of one planning task.

    Attributes
    ----------
    name
        Free text.
    source
        Where it was loaded from (a file name or registry name), or None.
    obstacles
        The obstacles (:class:`Box`, :class:`Cylinder`, :class:`Prism`, :class:`Mesh`,
        :class:`OccupancyGrid`), in G.
    bounds
        Flight volume, or None when unbounded.
    """

    name: str
    source: str | None = None
    obstacles: tuple[Obstacle, ...] = ()
    bounds: Bounds | None = None
    _fields: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", tuple(self.obstacles))

    @functools.cached_property
    def world(self) -> CollisionWorld:
        """The FCL collision world of all obstacles (built once)."""
        solids, owners = [], []
        for k, obs in enumerate(self.obstacles):
            parts = obs.solids()
            solids.extend(parts)
            owners.extend([k] * len(parts))
        return CollisionWorld(solids, owners)

    @property
    def footprint_tolerance(self) -> float:
        """How far :meth:`footprint` may reach beyond the true cross-sections, m."""
        return max((float(o.footprint_tolerance) for o in self.obstacles), default=0.0)

    def footprint(self, z: float) -> Any:
        """Union of the obstacles' cross-sections at altitude ``z`` (a shapely geometry, m)."""
        import shapely

        key = ("footprint", float(z))
        if key not in self._fields:
            parts = [o.section(float(z)) for o in self.obstacles]
            parts = [p for p in parts if not p.is_empty]
            self._fields[key] = shapely.union_all(parts) if parts else shapely.Polygon()
        return self._fields[key]

    def default_region(self, margin: float = 2.0) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` for fields: the bounds, else obstacles plus ``margin``."""
        if self.bounds is not None:
            lo, hi = self.bounds.lower, self.bounds.upper
            return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        b = self.world.bounds()
        if b is None:
            return (-margin, -margin, margin, margin)
        lo, hi = b
        return (float(lo[0]) - margin, float(lo[1]) - margin, float(hi[0]) + margin,
                float(hi[1]) + margin)

    def distance_field(self, z: float, region: tuple[float, float, float, float] | None = None,
                       resolution: float = 0.05) -> Any:
        """The :class:`environments.distance_field.DistanceField2D` at altitude ``z`` (cached).

        Parameters
        ----------
        z
            Altitude, m.
        region
            ``(xmin, ymin, xmax, ymax)``, m; None: :meth:`default_region`.
        resolution
            Grid spacing, m.
        """
        from environments.distance_field import DistanceField2D

        key = ("field", float(z), None if region is None else tuple(map(float, region)),
               float(resolution))
        if key not in self._fields:
            self._fields[key] = DistanceField2D.from_scene(self, z, region, resolution)
        return self._fields[key]

    def clearance(self, points: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """Signed distance of spheres to obstacles, m, ``(K,)`` (``world.distance``)."""
        return self.world.distance(points, radius).distance


def _finite_number(value: Any, *, file: str | None, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(f"expected a number, got {value!r}", file=file, field=field)
    if not math.isfinite(float(value)):
        raise SceneError(f"expected a finite number, got {value!r}", file=file, field=field)
    return float(value)
