"""Frame conversions for the flight-stack exports: the planner's ENU world frame to PX4's NED.

The planner works in the global frame G: ENU (x east, y north, z up), the frame motion-capture
systems and Crazyswarm use. PX4's local frame is NED (x north, y east, z down) and its yaw is
measured from north, clockwise seen from above. Between the two, with both frames sharing one
origin::

    x_ned =  y_enu          v_ned, a_ned, jerk_ned: the same permutation and sign
    y_ned =  x_enu
    z_ned = -z_enu
    yaw_ned = pi/2 - yaw_enu   (wrapped to [-pi, pi))
    yawspeed_ned = -yawspeed_enu

A yaw of 0 in ENU (facing +x, east) is a yaw of +pi/2 in NED; a yaw of pi/2 in ENU (facing
north) is 0 in NED.

PX4's local origin is rarely the planner's world origin: with motion capture it is the mocap
frame's origin, in multi-vehicle simulation each vehicle's own spawn point. :class:`LocalOrigin`
gives that origin (and the yaw of its x axis) in G; positions are taken relative to it before the
axes are swapped, and yaws are taken relative to its yaw.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.errors import ConfigError
from planner.validation import number

__all__ = [
    "LocalOrigin",
    "wrap_angle",
    "enu_to_ned_vector",
    "ned_to_enu_vector",
    "enu_to_ned_position",
    "enu_to_ned_yaw",
    "enu_to_ned_yawspeed",
    "world_to_origin",
]


def _finite_vector(value: object, size: int, field: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"expected {size} numbers, got {value!r}", field=field) from None
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"expected {size} finite numbers, got {value!r}", field=field)
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class LocalOrigin:
    """Where a flight controller's local frame sits in the planner's world frame G (ENU).

    Attributes
    ----------
    position
        Origin of the local frame in G, ``(x, y, z)``, m.
    yaw
        Heading of the local frame's x axis (its "east") in G, rad, counter-clockwise from G's
        x axis. 0 when the mocap or simulator frame is aligned with G.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Origin of the local frame in G, m."""
    yaw: float = 0.0
    """Rotation of the local frame about z relative to G, rad."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "position",
                           _finite_vector(self.position, 3, "origin.position"))
        object.__setattr__(self, "yaw", number("origin.yaw", self.yaw))

    @classmethod
    def coerce(cls, value: LocalOrigin | Sequence[float] | None, field: str = "origin"
               ) -> LocalOrigin:
        """Accept a :class:`LocalOrigin`, an ``(x, y, z)`` triple or ``None`` (G itself)."""
        if value is None:
            return cls()
        if isinstance(value, LocalOrigin):
            return value
        try:
            return cls(position=tuple(value))  # type: ignore[arg-type]
        except (TypeError, ConfigError):
            raise ConfigError(f"expected a LocalOrigin or [x, y, z] in m, got {value!r}",
                              field=field) from None


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``, rad, same shape as ``angle``."""
    a = np.asarray(angle, dtype=float)
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def enu_to_ned_vector(v: np.ndarray) -> np.ndarray:
    """Swap a vector's axes from ENU to NED, shape ``(..., 3)`` in, same out (any unit).

    Use it for velocities, accelerations and jerks, and for positions already relative to the
    common origin.
    """
    v = np.asarray(v, dtype=float)
    if v.shape[-1:] != (3,):
        raise ConfigError(f"expected vectors of shape (..., 3), got {v.shape}", field="vector")
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu_vector(v: np.ndarray) -> np.ndarray:
    """The inverse of :func:`enu_to_ned_vector` (the map is its own inverse), shape ``(..., 3)``."""
    return enu_to_ned_vector(v)


def world_to_origin(v: np.ndarray, origin: LocalOrigin, *, is_position: bool) -> np.ndarray:
    """Express ENU vectors of G in the ENU axes of ``origin``'s frame, shape ``(..., 3)``.

    Positions (``is_position=True``) are also shifted by the origin; free vectors
    (velocities, accelerations) are only rotated.
    """
    v = np.asarray(v, dtype=float)
    if is_position:
        v = v - np.asarray(origin.position)
    if origin.yaw == 0.0:
        return v
    c, s = math.cos(origin.yaw), math.sin(origin.yaw)
    # R(yaw)^T applied to the horizontal part: the frame is rotated by +yaw in G.
    x = c * v[..., 0] + s * v[..., 1]
    y = -s * v[..., 0] + c * v[..., 1]
    return np.stack([x, y, v[..., 2]], axis=-1)


def enu_to_ned_position(p: np.ndarray, origin: LocalOrigin | None = None) -> np.ndarray:
    """Positions in G (ENU, m) to PX4's local NED frame at ``origin``, shape ``(..., 3)``."""
    return enu_to_ned_vector(world_to_origin(p, origin or LocalOrigin(), is_position=True))


def enu_to_ned_yaw(yaw: np.ndarray | float, origin: LocalOrigin | None = None) -> np.ndarray:
    """Yaw in G (ENU, from x counter-clockwise, rad) to PX4 yaw (from north clockwise, rad).

    ``yaw_ned = wrap(pi/2 - (yaw_enu - origin.yaw))`` in ``[-pi, pi)``; NaN stays NaN (PX4 reads
    it as "yaw not controlled").
    """
    origin = origin or LocalOrigin()
    return wrap_angle(0.5 * math.pi - (np.asarray(yaw, dtype=float) - origin.yaw))


def enu_to_ned_yawspeed(yaw_rate: np.ndarray | float) -> np.ndarray:
    """Yaw rate about ENU's z (up) to yaw rate about NED's z (down), rad/s: the sign flips."""
    return -np.asarray(yaw_rate, dtype=float)
