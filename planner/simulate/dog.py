"""The dog that does not walk its planned route: one model of the route as walked.

The dog walks its nominal route ``r`` with its own progress ``sigma(t)`` (the nominal route's
time it has reached; faster or slower than planned) and a smooth sideways offset ``e(sigma)``
along the route's left normal ``n(sigma)``: it is at ``r(sigma) + e(sigma) n(sigma)``
(:class:`DeviatedRoute`, a :class:`environments.routes.DogTrajectory`). Its velocity and
acceleration are the analytic derivatives of that position (chain rule through ``sigma``, the
heading's turn of ``n``), so they are consistent with it by construction.

The two signals are :class:`Progress` (``sigma = t + bias int ramp + ramp (D(t) - D(0))``, the
lead ``D`` a sum of sinusoids whose rate is the random speed error) and :class:`Offset`
(``e = window(sigma) w(sigma)``, ``w`` a sum of sinusoids, the window ramping in smoothly so the
dog starts where planned). Two specifications make them:

* :class:`WaveDeviation`: one lateral wave and a constant speed factor, ramping in and out (the
  dog starts and stops on its route); the dog against which the receding-horizon planner is
  flown in closed loop (:func:`planner.optimise.mpc.closed_loop_trials`), seeded by
  :meth:`WaveDeviation.random` (or :meth:`DeviatedRoute.random`).
* :class:`DogDeviation`: the offset and the speed error seeded smooth noise
  (:meth:`planner.simulate.noise.Sinusoids.noise`), for the simulated flight's disturbances
  (``planner.simulate.disturbances.Disturbances.dog``); the drones follow the dog as measured.

Both have ``walk(nominal, rng) -> DeviatedRoute``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from environments.routes import DogState
from planner.errors import ConfigError
from planner.model.quintic import smoothstep_derivatives, smoothstep_integral
from planner.simulate.noise import Sinusoids
from planner.validation import number as _number

__all__ = ["DeviatedRoute", "DogDeviation", "Offset", "PlannedDog", "Progress",
           "WaveDeviation", "MIN_RATE"]

#: The slowest a deviated dog may walk, as a fraction of its planned speed: its progress never
#: stalls or runs backwards.
MIN_RATE = 0.05
#: ``max over x in [0, 1] of d/dx (x beta(x))`` for the smoothstep ``beta``: the worst speed a
#: progress lead ``D`` ramped in as ``beta (D(t) - D(0))`` adds, per unit of ``max |D'|``.
_RAMPED_LEAD_GAIN = 16.0 / 9.0
#: Sinusoids in each of :class:`DogDeviation`'s noise signals.
_NOISE_WAVES = 4


def _ramp(x: np.ndarray, ramp_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The smoothstep ramp from 0 at ``x <= 0`` to 1 at ``x >= ramp_s`` and its first two
    derivatives in ``x``; ``ramp_s <= 0`` is no ramp (ones and zeros)."""
    if ramp_s <= 0.0:
        one = np.ones_like(x)
        return one, 0.0 * one, 0.0 * one
    b, db, ddb = smoothstep_derivatives(x / ramp_s)
    return b, db / ramp_s, ddb / ramp_s**2


def _slowest_rate(bias: float, ramp_s: float, peak: float) -> float:
    """A lower bound of ``sigma'`` of a :class:`Progress` whose speed noise is bounded by
    ``peak``: ``1 + min(bias, 0) - gain peak``."""
    gain = _RAMPED_LEAD_GAIN if ramp_s > 0.0 else 1.0
    return 1.0 + min(bias, 0.0) - gain * peak


@dataclass(frozen=True, eq=False)
class Progress:
    """The nominal route's time the dog has reached, ``sigma(t)``, with its derivatives.

    ``sigma = t + bias I(t) + R(t) (D(t) - D(0))``: ``R`` the smoothstep ramp over ``ramp_s``,
    ``I`` its integral, ``D`` the antiderivative of ``noise``. After the ramp the relative speed
    error ``sigma' - 1`` is ``bias + noise(t)``; at ``t = 0`` it is 0 (for ``ramp_s > 0``).
    """

    bias: float = 0.0
    """Constant relative speed error (0.1: 10 % faster than planned), dimensionless, > -1."""
    ramp_s: float = 0.0
    """Time over which the speed error grows from zero, s, >= 0 (0: from the start)."""
    noise: Sinusoids | None = None
    """The random part of the relative speed error as a function of ``t``, dimensionless."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "bias", _number("progress.bias", self.bias))
        object.__setattr__(self, "ramp_s", _number("progress.ramp_s", self.ramp_s,
                                                   nonnegative=True))
        if self.slowest_rate < MIN_RATE:
            raise ConfigError(f"the dog could walk slower than {MIN_RATE:g} of its plan "
                              f"(rate down to {self.slowest_rate:.3g})", field="progress")

    @property
    def slowest_rate(self) -> float:
        """A lower bound of ``sigma'`` over all ``t``, dimensionless."""
        peak = 0.0 if self.noise is None else float(np.max(self.noise.peak))
        return _slowest_rate(self.bias, self.ramp_s, peak)

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``sigma, sigma', sigma''`` at ``t >= 0`` (s), each shape ``(T,)``; s, 1, 1/s."""
        t = np.asarray(t, float)
        r, dr, ddr = _ramp(t, self.ramp_s)
        ramped = (self.ramp_s * smoothstep_integral(t / self.ramp_s)
                  + np.maximum(t - self.ramp_s, 0.0)) if self.ramp_s > 0.0 else t
        sigma, rate, accel = t + self.bias * ramped, 1.0 + self.bias * r, self.bias * dr
        if self.noise is not None:
            lead = self.noise(t, -1) - self.noise(np.zeros(1), -1)
            v, dv = self.noise(t), self.noise(t, 1)
            sigma = sigma + r * lead
            rate = rate + dr * lead + r * v
            accel = accel + ddr * lead + 2.0 * dr * v + r * dv
        return sigma, rate, accel


@dataclass(frozen=True, eq=False)
class Offset:
    """The dog's sideways offset from its route, ``e(sigma) = W(sigma) w(sigma)``, m.

    ``W`` rises smoothly (smoothstep) from 0 over the route's first ``ramp_s`` and, when
    ``end_s`` is given, falls back to 0 over the last ``ramp_s`` before it (the product of both
    ramps: C2 also when they overlap).
    """

    waves: Sinusoids
    """``w`` as a function of the route's time ``sigma`` (s), m."""
    ramp_s: float = 0.0
    """Duration of the ramp(s), s, >= 0 (0: no ramp)."""
    end_s: float | None = None
    """The route's time at which the offset has ramped out again, s; ``None``: no ramp-out."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "ramp_s", _number("offset.ramp_s", self.ramp_s,
                                                   nonnegative=True))
        object.__setattr__(self, "end_s", _number("offset.end_s", self.end_s, optional=True))

    def __call__(self, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``e, de/dsigma, d2e/dsigma2`` at ``sigma`` (s), each shape ``(T,)``; m, m/s, m/s^2."""
        sigma = np.asarray(sigma, float)
        a, da, dda = _ramp(sigma, self.ramp_s)
        if self.end_s is not None:
            b, db, ddb = _ramp(self.end_s - sigma, self.ramp_s)
            a, da, dda = a * b, da * b - a * db, dda * b - 2.0 * da * db + a * ddb
        w, dw, ddw = self.waves(sigma), self.waves(sigma, 1), self.waves(sigma, 2)
        return a * w, da * w + a * dw, dda * w + 2.0 * da * dw + a * ddw


@dataclass(frozen=True)
class PlannedDog:
    """A planned route given as a callable (e.g. a desired trajectory's ``dog_at``)."""

    sample_at: Callable[[np.ndarray], DogState]
    """``times (T,) -> DogState`` of the planned route."""
    duration: float
    """Time the dog needs for the route, s."""

    def sample(self, t: Any) -> DogState:
        return self.sample_at(np.atleast_1d(np.asarray(t, float)))


@dataclass(frozen=True, eq=False)
class DeviatedRoute:
    """The dog as walked: at ``r(sigma) + e(sigma) n(sigma)`` at time ``t``, ``sigma =
    progress(t)``.

    ``r`` is the nominal route and ``n`` its left normal (of its heading). The dog stands at
    the start before ``t = 0`` and at ``r(T) + e(T) n(T)`` from ``duration`` on, when its
    progress reaches the nominal route's duration ``T``. The heading is the nominal heading at
    ``sigma``. Velocity and acceleration are exact derivatives of the position, given the
    nominal route's own derivatives.

    Attributes
    ----------
    nominal
        The planned route (:class:`environments.routes.DogTrajectory`).
    progress
        ``sigma(t)``.
    offset
        ``e(sigma)``.
    deviation
        The specification it was walked from (:class:`WaveDeviation`, :class:`DogDeviation`),
        or ``None``.
    """

    nominal: Any
    progress: Progress = field(default_factory=Progress)
    offset: Offset | None = None
    deviation: Any = None
    _duration: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # SciPy's optimiser only where a deviated route is built (it costs import time)
        from scipy.optimize import brentq

        if not isinstance(self.progress, Progress):
            raise ConfigError(f"expected a Progress, got {type(self.progress).__name__}",
                              field="deviated_route.progress")
        if self.offset is not None and not isinstance(self.offset, Offset):
            raise ConfigError(f"expected an Offset or None, got {type(self.offset).__name__}",
                              field="deviated_route.offset")
        end = float(self.nominal.duration)
        if end <= 0.0:
            object.__setattr__(self, "_duration", 0.0)
            return

        def short_of_end(t: float) -> float:
            return float(self.progress(np.array([t]))[0][0]) - end

        # sigma' >= slowest_rate > 0: sigma is increasing and reaches end by end / slowest_rate
        t_end = brentq(short_of_end, 0.0, end / self.progress.slowest_rate, xtol=1e-12,
                       rtol=1e-14)
        object.__setattr__(self, "_duration", float(t_end))

    @classmethod
    def random(cls, nominal: Any, seed: int, *, lateral_max: float = 0.3,
               speed_off: float = 0.3) -> DeviatedRoute:
        """``nominal`` walked with :meth:`WaveDeviation.random` ``(seed, ...)``."""
        return WaveDeviation.random(seed, lateral_max=lateral_max,
                                    speed_off=speed_off).walk(nominal)

    @property
    def duration(self) -> float:
        """Time at which the dog's progress reaches the end of the nominal route, s."""
        return self._duration

    def _sigma(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``sigma, sigma', sigma''`` held at 0 before ``t = 0`` and at ``T`` from
        ``duration`` on."""
        sigma, rate, accel = self.progress(np.maximum(t, 0.0))
        moving = (t >= 0.0) & (t < self._duration)
        end = float(self.nominal.duration)
        return (np.where(t < 0.0, 0.0, np.where(moving, np.minimum(sigma, end), end)),
                np.where(moving, rate, 0.0), np.where(moving, accel, 0.0))

    def sample(self, t: Any) -> DogState:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        sigma, rate, accel = self._sigma(t)
        nom = self.nominal.sample(sigma)
        th, w, dw = nom.heading, nom.heading_rate, nom.heading_accel
        # d/dsigma of r + e n, with dn/dsigma = -w u (u the unit heading)
        d_sigma, dd_sigma = nom.velocity, nom.acceleration
        pos = nom.position
        if self.offset is not None:
            e, de, dde = self.offset(sigma)
            u = np.stack([np.cos(th), np.sin(th)], -1)
            n = np.stack([-np.sin(th), np.cos(th)], -1)
            pos = pos + e[:, None] * n
            d_sigma = d_sigma + de[:, None] * n - (e * w)[:, None] * u
            dd_sigma = (dd_sigma + (dde - e * w * w)[:, None] * n
                        - (2.0 * de * w + e * dw)[:, None] * u)
        return DogState(t=t, position=pos,
                        velocity=rate[:, None] * d_sigma,
                        acceleration=accel[:, None] * d_sigma + (rate * rate)[:, None] * dd_sigma,
                        heading=th, heading_rate=rate * w,
                        heading_accel=accel * w + rate * rate * dw)


@dataclass(frozen=True)
class WaveDeviation:
    """The dog walks its route ``speed_factor`` times as fast as planned, with a lateral wave.

    ``sigma = speed_factor t`` and ``e(sigma) = lateral_m W(sigma) sin(2 pi sigma / period_s +
    phase)``, ``W`` rising smoothly from 0 over the route's first ``ramp_s`` seconds and falling
    back to 0 over its last ones (the dog starts and stops on its route).
    """

    lateral_m: float = 0.0
    """Amplitude of the lateral offset, m, ``|lateral_m| <= 1``."""
    speed_factor: float = 1.0
    """Actual speed over planned speed, in [0.5, 1.5]."""
    period_s: float = 30.0
    """Period of the lateral wave in the route's time, s, > 0."""
    phase: float = 0.0
    """Phase of the wave, rad."""
    ramp_s: float = 3.0
    """Time over which the offset grows from zero (and falls back at the end), s, > 0."""

    def __post_init__(self) -> None:
        lateral = _number("deviation.lateral_m", self.lateral_m)
        if abs(lateral) > 1.0:
            raise ConfigError(f"must be at most 1 m, got {self.lateral_m!r}",
                              field="deviation.lateral_m")
        factor = _number("deviation.speed_factor", self.speed_factor)
        if not 0.5 <= factor <= 1.5:
            raise ConfigError(f"must be in [0.5, 1.5], got {self.speed_factor!r}",
                              field="deviation.speed_factor")
        object.__setattr__(self, "lateral_m", lateral)
        object.__setattr__(self, "speed_factor", factor)
        object.__setattr__(self, "phase", _number("deviation.phase", self.phase))
        for name in ("period_s", "ramp_s"):
            object.__setattr__(self, name, _number(f"deviation.{name}", getattr(self, name),
                                                   positive=True))

    @classmethod
    def random(cls, seed: int, *, lateral_max: float = 0.3,
               speed_off: float = 0.3) -> WaveDeviation:
        """A seeded wave: amplitude uniform in ``[-lateral_max, lateral_max]`` (m), speed factor
        in ``1 +- speed_off``, period uniform in 12-40 s, phase uniform."""
        rng = np.random.default_rng(seed)
        return cls(lateral_m=float(rng.uniform(-lateral_max, lateral_max)),
                   speed_factor=float(1.0 + rng.uniform(-speed_off, speed_off)),
                   period_s=float(rng.uniform(12.0, 40.0)),
                   phase=float(rng.uniform(0.0, 2.0 * math.pi)))

    def walk(self, nominal: Any, rng: np.random.Generator | None = None) -> DeviatedRoute:
        """``nominal`` as walked with this wave (deterministic: ``rng`` is not used)."""
        wave = Sinusoids(np.array([self.lateral_m]), np.array([self.period_s]),
                         np.array([self.phase]))
        return DeviatedRoute(nominal, Progress(bias=self.speed_factor - 1.0),
                             Offset(wave, self.ramp_s, end_s=float(nominal.duration)),
                             deviation=self)


@dataclass(frozen=True)
class DogDeviation:
    """The dog walks its route with its own, seeded deviation from the plan.

    The sideways offset (a function of the route's time) and the relative speed error are
    smooth noise (:meth:`planner.simulate.noise.Sinusoids.noise`, 4 waves of periods around
    ``period_s``); both ramp in smoothly over ``ramp_s`` (the dog starts where planned). The
    drones follow the dog as it is measured (``p_i = d + R(theta0) s_i``), so their reference
    moves with it.
    """

    lateral_std_m: float = 0.10
    """Standard deviation of the sideways offset from the route, m."""
    speed_std: float = 0.05
    """Standard deviation of the relative speed error (0.05 = 5 %), dimensionless; with
    ``speed_bias`` small enough that the dog never walks slower than :data:`MIN_RATE` of its
    plan (``min(speed_bias, 0) - 5.03 speed_std >= -0.95`` for ``ramp_s > 0``)."""
    speed_bias: float = 0.0
    """Constant relative speed error (0.1: 10 % faster than planned), dimensionless, > -1."""
    period_s: float = 6.0
    """Typical period of the deviation, s."""
    ramp_s: float = 2.0
    """Duration of the smooth ramp-in, s."""
    seed: int | None = None
    """Seed of the deviation; ``None``: derived from the ``track`` seed."""

    def __post_init__(self) -> None:
        for name in ("lateral_std_m", "speed_std", "ramp_s"):
            object.__setattr__(self, name, _number(f"dog_deviation.{name}", getattr(self, name),
                                                   nonnegative=True))
        object.__setattr__(self, "period_s", _number("dog_deviation.period_s", self.period_s,
                                                     positive=True))
        bias = _number("dog_deviation.speed_bias", self.speed_bias)
        if bias <= -1.0:
            raise ConfigError(f"must be > -1, got {bias!r}", field="dog_deviation.speed_bias")
        object.__setattr__(self, "speed_bias", bias)
        # the noise is bounded by sum |a_k| = std sqrt(2 x 4 waves), whatever the seed
        peak = self.speed_std * math.sqrt(2.0 * _NOISE_WAVES)
        if _slowest_rate(bias, self.ramp_s, peak) < MIN_RATE:
            raise ConfigError(f"with speed_bias {bias:g} the dog could walk slower than "
                              f"{MIN_RATE:g} of its plan, got {self.speed_std!r}",
                              field="dog_deviation.speed_std")
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or not isinstance(self.seed, (int, np.integer))):
            raise ConfigError(f"expected an integer or None, got {self.seed!r}",
                              field="dog_deviation.seed")

    def walk(self, nominal: Any, rng: np.random.Generator) -> DeviatedRoute:
        """``nominal`` as walked with a deviation drawn from ``rng`` (speed error first, then
        the offset)."""
        speed = Sinusoids.noise(rng, self.period_s, _NOISE_WAVES, std=self.speed_std)
        lateral = Sinusoids.noise(rng, self.period_s, _NOISE_WAVES, std=self.lateral_std_m)
        return DeviatedRoute(nominal, Progress(self.speed_bias, self.ramp_s, speed),
                             Offset(lateral, self.ramp_s), deviation=self)
