"""The time law of a waypoint route: how fast the dog walks where along its path.

A drone rigidly attached to the dog at local offset ``r`` (x ahead, y to the left) moves at
``v_p = v A(s)`` and accelerates at ``a_p = v' A(s) + v^2 B(s)`` in the dog's frame, with
``kappa`` the path's curvature, ``kappa_s`` its rate along the path,
``omega = v kappa`` and ``omega' = v^2 kappa_s + v' kappa``:

    A = (1 - kappa r_y, kappa r_x)
    B = (-kappa_s r_y - kappa^2 r_x, kappa + kappa_s r_x - kappa^2 r_y)

(``v_dog + omega x r`` and ``v' t + v^2 kappa n + omega' x r - omega^2 r``). At a tight corner
agent 1, fixed ``l1_0`` ahead of the dog, is swung round far faster than the dog walks, and no
team shape can help. :func:`speed_cap` gives the speed along the path that keeps every such point
within a safe fraction of the drones' limits (``|A| v <= f v_max``, ``|B| v^2 <= f a_max / 2``,
the other half left for ``v'``), a forward-backward pass bounds ``v'`` by what is left
(``|v'| |A| <= f a_max - |B| v^2``) and by the dog's own acceleration limit, and a moving
minimum followed by two moving averages makes it smooth (C1) without ever raising it.

:class:`ProfiledProgress` walks the route with that cap on top of the plain ramp-cruise-ramp
law ``S(tau)``: the route's clock ``tau`` runs at ``tau' = g(S(tau)) = cap(S) / speed``, so the
dog walks ``s = S(tau)`` at ``v = S'(tau) g`` (the plain law exactly where the cap is the
cruise speed, the ramps at the ends kept), with ``v' = S''(tau) g^2 + S'(tau)^2 g_s g``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.validation import number

__all__ = ["SpeedLimits", "ProfiledProgress", "speed_cap", "point_factors", "attached_motion",
           "DEFAULT_SAFE_FRACTION", "DEFAULT_DOG_A_MAX"]

#: Fraction of the drones' ``v_max`` and ``a_max`` a point rigidly attached to the dog may use:
#: the rest is left for the team's changes of shape and for the NLP's own tighter limits.
DEFAULT_SAFE_FRACTION = 0.8
#: The dog's own acceleration limit along its path when it slows for a corner, m/s^2 (the
#: default ramp's 0.28 m/s^2 at 0.3 m/s stays within it).
DEFAULT_DOG_A_MAX = 0.5
#: Step of the path grid the cap is computed on, m (a smooth corner is at least ~0.5 m long).
_DS = 0.01
#: Half-width of each of the two moving averages that smooth the cap, m.
_SMOOTH_M = 0.15
#: Step of the route clock's table, s.
_DTAU = 0.01


@dataclass(frozen=True)
class SpeedLimits:
    """Limits on the points rigidly attached to the dog, for :func:`speed_cap`.

    Attributes
    ----------
    offsets
        Local positions ``(x, y)`` of the points in the dog's frame, m (agent 1 at
        ``(l1_0, 0)`` and the reference shape's agents: :meth:`for_team`).
    v_max, a_max
        The drones' horizontal speed (m/s) and acceleration (m/s^2) limits, > 0.
    fraction
        Fraction of ``v_max`` and ``a_max`` the points may use, in (0, 1].
    dog_a_max
        The dog's own acceleration limit along its path, m/s^2, > 0.
    """

    offsets: tuple[tuple[float, float], ...]
    v_max: float
    a_max: float
    fraction: float = DEFAULT_SAFE_FRACTION
    dog_a_max: float = DEFAULT_DOG_A_MAX

    def __post_init__(self) -> None:
        pts = np.asarray(self.offsets, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise ConfigError(f"expected finite (x, y) offsets, got {self.offsets!r}",
                              field="speed_limits.offsets")
        object.__setattr__(self, "offsets", tuple((float(x), float(y)) for x, y in pts))
        for name in ("v_max", "a_max", "dog_a_max"):
            number(f"speed_limits.{name}", getattr(self, name), positive=True)
        frac = number("speed_limits.fraction", self.fraction, positive=True)
        if frac > 1.0:
            raise ConfigError(f"must be in (0, 1], got {self.fraction!r}",
                              field="speed_limits.fraction")

    @classmethod
    def for_team(cls, team: Any, fraction: float = DEFAULT_SAFE_FRACTION,
                 dog_a_max: float = DEFAULT_DOG_A_MAX) -> SpeedLimits:
        """The team's reference shape (agent 1 at ``(l1_0, 0)`` included) and its limits."""
        pts = np.asarray(team.reference_positions(), dtype=float)
        return cls(tuple(map(tuple, pts)), float(team.v_max), float(team.a_max), fraction,
                   dog_a_max)

    def scaled(self, factor: float) -> SpeedLimits:
        """The same limits with ``fraction`` times ``factor``."""
        return SpeedLimits(self.offsets, self.v_max, self.a_max, self.fraction * factor,
                           self.dog_a_max)


def point_factors(kappa: np.ndarray, dkappa: np.ndarray,
                  offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``|A|`` and ``|B|`` of the points at ``offsets`` (see the module's docstring).

    Parameters
    ----------
    kappa, dkappa
        Curvature (1/m) and its rate along the path (1/m^2), shape ``(K,)``.
    offsets
        Shape ``(P, 2)``, m.

    Returns
    -------
    norm_a, norm_b
        Shape ``(P, K)``; dimensionless and 1/m (speed ``v |A|``, acceleration at constant
        speed ``v^2 |B|``).
    """
    rx, ry = offsets[:, 0:1], offsets[:, 1:2]
    k, dk = kappa[None, :], dkappa[None, :]
    norm_a = np.hypot(1.0 - k * ry, k * rx)
    norm_b = np.hypot(-dk * ry - k * k * rx, k + dk * rx - k * k * ry)
    return norm_a, norm_b


def speed_cap(s: np.ndarray, kappa: np.ndarray, dkappa: np.ndarray, speed: float,
              limits: SpeedLimits) -> np.ndarray:
    """The dog's speed cap along a path (see the module's docstring), m/s, shape ``(K,)``.

    Parameters
    ----------
    s
        Uniform grid of arc length, m, shape ``(K,)``.
    kappa, dkappa
        Curvature (1/m) and its rate (1/m^2) there.
    speed
        Cruise speed (the dog's own speed limit), m/s.
    """
    ds = float(s[1] - s[0]) if s.size > 1 else 1.0
    f = limits.fraction
    vlim, alim = f * limits.v_max, f * limits.a_max
    na, nb = point_factors(kappa, dkappa, np.asarray(limits.offsets, float))
    x_cap = np.full(s.size, speed * speed)
    x_cap = np.minimum(x_cap, np.min((vlim / na) ** 2, axis=0))
    with np.errstate(divide="ignore"):
        x_cap = np.minimum(x_cap, np.min(np.where(nb > 0.0, 0.5 * alim / nb, np.inf), axis=0))
    if np.all(x_cap >= speed * speed):
        return np.full(s.size, float(speed))
    x = _forward_backward(x_cap, na, nb, alim, limits.dog_a_max, ds)
    x = _smoothed_below(x, max(1, int(round(_SMOOTH_M / ds))))
    return np.sqrt(np.maximum(x, 0.0))


def _forward_backward(x_cap: np.ndarray, na: np.ndarray, nb: np.ndarray, alim: float,
                      dog_a_max: float, ds: float) -> np.ndarray:
    """``x = v^2`` below ``x_cap`` with ``|dx/ds| / 2 <= min(dog_a_max, min_p (alim - |B_p|
    x) / |A_p|)`` (the acceleration along the path left over by the turn)."""
    x = x_cap.copy()
    na_t, nb_t = na.T, nb.T

    def slack(i: int, xi: float) -> float:
        left = np.min((alim - nb_t[i] * xi) / na_t[i])
        return 2.0 * ds * max(0.0, min(dog_a_max, float(left)))

    for i in range(x.size - 1):
        if x[i + 1] > x[i]:
            x[i + 1] = min(x[i + 1], x[i] + slack(i, x[i]))
    for i in range(x.size - 1, 0, -1):
        if x[i - 1] > x[i]:
            x[i - 1] = min(x[i - 1], x[i] + slack(i, x[i]))
    return x


def _smoothed_below(x: np.ndarray, w: int) -> np.ndarray:
    """A moving minimum over ``+-2w`` samples, then two moving averages over ``+-w``: smooth,
    and nowhere above ``x`` (each average only sees minima that include the point itself)."""
    pad = np.pad(x, 2 * w, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(pad, 4 * w + 1)
    low = np.min(windows, axis=1)
    for _ in range(2):
        p = np.pad(low, w, mode="edge")
        c = np.concatenate([[0.0], np.cumsum(p)])
        low = (c[2 * w + 1:] - c[:-2 * w - 1]) / (2 * w + 1)
    return np.minimum(low, x)


@dataclass(frozen=True, eq=False)
class ProfiledProgress:
    """Distance walked along a route whose speed is capped along the path.

    Parameters
    ----------
    cap, cap_rate
        The speed cap as a function of arc length, ``s (K,) -> cap`` (m/s, ``0 < cap <=
        speed``), and its derivative ``dcap/ds`` (1/s), on the plain law's range of ``S``.
    walk
        The plain law ``tau (K,) -> (S, S', S'')`` (ramp, cruise at ``speed``, ramp), m, m/s,
        m/s^2, defined on ``[0, tau_end]``.
    speed, tau_end, t_start
        Cruise speed (m/s), the plain law's duration (s), and the time the dog starts, s.
    """

    cap: Callable[[np.ndarray], np.ndarray]
    cap_rate: Callable[[np.ndarray], np.ndarray]
    walk: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
    speed: float
    tau_end: float
    t_start: float = 0.0

    def __post_init__(self) -> None:
        from scipy.interpolate import CubicHermiteSpline

        n = max(2, int(math.ceil(self.tau_end / _DTAU)) + 1)
        tau = np.linspace(0.0, self.tau_end, n)
        g = self._rate(tau)[0]
        # t(tau) = int dtau / g (Simpson on each step: the midpoint's rate too)
        mid = self._rate(0.5 * (tau[1:] + tau[:-1]))[0]
        dt = (tau[1:] - tau[:-1]) * (1.0 / g[:-1] + 4.0 / mid + 1.0 / g[1:]) / 6.0
        t = np.concatenate([[0.0], np.cumsum(dt)])
        object.__setattr__(self, "_clock", CubicHermiteSpline(t, tau, g))
        object.__setattr__(self, "_t_end", float(t[-1]))

    @property
    def duration(self) -> float:
        """Time the dog needs, ``t_start`` included, s."""
        return self.t_start + self._t_end

    def _rate(self, tau: np.ndarray) -> tuple[np.ndarray, ...]:
        """``g = cap(S) / speed`` and ``dg/ds`` at ``tau``, with ``S, S', S''``."""
        S, dS, ddS = self.walk(tau)
        c, dc = self.cap(S), self.cap_rate(S)
        return c / self.speed, dc / self.speed, S, dS, ddS

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``s, s', s''`` at times ``t`` (s), each shape ``(T,)``; m, m/s, m/s^2."""
        u = np.clip(np.asarray(t, float) - self.t_start, 0.0, self._t_end)
        tau = np.clip(self._clock(u), 0.0, self.tau_end)
        g, dg, S, dS, ddS = self._rate(tau)
        return S, dS * g, ddS * g * g + dS * dS * dg * g


def attached_motion(dog: Any, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Speed and acceleration in G of points rigidly attached to the dog.

    Parameters
    ----------
    dog
        A :class:`environments.routes.DogState` (``T`` samples).
    offsets
        Local positions, shape ``(P, 2)``, m.

    Returns
    -------
    speed, accel
        ``|d' + w S R r|`` and ``|d'' + w' S R r - w^2 R r|``, shape ``(P, T)``; m/s, m/s^2.
    """
    c, sn = np.cos(dog.heading)[None, :], np.sin(dog.heading)[None, :]
    x, y = offsets[:, 0:1], offsets[:, 1:2]
    gx, gy = c * x - sn * y, sn * x + c * y  # R r
    w, dw = dog.heading_rate[None, :], dog.heading_accel[None, :]
    vx = dog.velocity[None, :, 0] - w * gy
    vy = dog.velocity[None, :, 1] + w * gx
    ax = dog.acceleration[None, :, 0] - dw * gy - w * w * gx
    ay = dog.acceleration[None, :, 1] + dw * gx - w * w * gy
    return np.hypot(vx, vy), np.hypot(ax, ay)
