"""Obstacles as triangle meshes, for the viewers (the HTML report's 3-D view, Foxglove).

The collision checks never use these: they run on the primitives of
:mod:`environments.collision`. Here a cylinder is a 48-sided prism and an occupancy grid is the
union of its merged rectangles, each a box of the wall height.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["CYLINDER_SECTIONS", "box_edges", "obstacle_mesh"]

#: Sides of the prism that draws a cylinder.
CYLINDER_SECTIONS = 48


def _yaw_transform(center: Any, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = np.asarray(center, float)
    return T


def obstacle_mesh(obstacle: Any) -> Any:
    """One obstacle of a scene as a ``trimesh.Trimesh`` in G (m).

    Parameters
    ----------
    obstacle
        A :class:`environments.obstacles.Box`, ``Cylinder``, ``Prism``, ``Mesh`` or
        ``OccupancyGrid``.

    Returns
    -------
    The mesh, or None for a kind it does not know (or an empty grid).
    """
    import trimesh

    from environments.collision import extrude_polygon

    kind = getattr(obstacle, "kind", "")
    if kind == "box":
        return trimesh.creation.box(extents=obstacle.size,
                                    transform=_yaw_transform(obstacle.center, obstacle.yaw))
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=obstacle.radius, height=obstacle.height,
                                         sections=CYLINDER_SECTIONS,
                                         transform=_yaw_transform(obstacle.center, 0.0))
    if kind == "prism":
        mesh = extrude_polygon(obstacle.shape(), obstacle.z[1] - obstacle.z[0])
        mesh.apply_translation((0.0, 0.0, obstacle.z[0]))
        return mesh
    if kind == "mesh":
        return obstacle.mesh
    if kind == "occupancy_grid":
        ox, oy, yaw = obstacle.origin
        c, s = math.cos(yaw), math.sin(yaw)
        boxes = []
        for x0, y0, x1, y1 in np.asarray(obstacle.rectangles, float):
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            centre = (ox + c * cx - s * cy, oy + s * cx + c * cy, 0.5 * obstacle.height)
            boxes.append(trimesh.creation.box(extents=(x1 - x0, y1 - y0, obstacle.height),
                                              transform=_yaw_transform(centre, yaw)))
        return trimesh.util.concatenate(boxes) if boxes else None
    return None


def box_edges(lower: Any, upper: Any) -> np.ndarray:
    """The 12 edges of an axis-aligned box (a flight volume) as point pairs.

    Returns
    -------
    Shape ``(12, 2, 3)``, m: each edge's two corners.
    """
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    # corners whose indices differ in one bit differ in one coordinate: an edge
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return corners[np.array(pairs)]
