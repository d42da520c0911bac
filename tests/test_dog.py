"""The dog as walked (planner.simulate.dog): one route, two ways of deviating from the plan."""

from __future__ import annotations

import math

import numpy as np
import pytest
from circle_route import circle_dog

from environments.routes import StraightRoute, WaypointRoute
from planner.errors import ConfigError
from planner.simulate.dog import (
    MIN_RATE,
    DeviatedRoute,
    DogDeviation,
    PlannedDog,
    Progress,
    WaveDeviation,
)

# a route that turns both ways with smooth corners and starts and stops smoothly: heading,
# heading rate and heading acceleration all vary, and the nominal route is C2
TURNING = WaypointRoute(np.array([[0.0, 0.0], [3.0, 0.0], [4.0, 2.5], [7.0, 2.0]]),
                        speed=0.4, corner_radius=0.8, ramp_s=2.0)
# a planned dog known only as a callable (a desired trajectory's dog_at): a circle
CIRCLE = PlannedDog(circle_dog, 40.0)

WALKS = {
    "wave": lambda route: WaveDeviation(lateral_m=0.3, speed_factor=1.25, period_s=7.0,
                                        phase=0.4, ramp_s=2.0).walk(route),
    "noise": lambda route: DogDeviation(lateral_std_m=0.2, speed_std=0.1, speed_bias=-0.1,
                                        period_s=3.0).walk(route, np.random.default_rng(5)),
}


@pytest.mark.parametrize("nominal", [TURNING, CIRCLE], ids=["turning", "circle"])
@pytest.mark.parametrize("kind", sorted(WALKS))
def test_velocity_and_acceleration_are_the_derivatives_of_the_position(kind: str,
                                                                      nominal) -> None:
    dog = WALKS[kind](nominal)
    t = np.linspace(0.05, dog.duration - 0.05, 400)
    h = 1e-4
    mid, lo, hi = dog.sample(t), dog.sample(t - h), dog.sample(t + h)

    def central(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (b - a) / (2.0 * h)

    # central differences are exact to O(h^2 x third derivative), here below 2e-7 m/s^2
    for value, rate, tol in (("position", "velocity", 1e-7), ("velocity", "acceleration", 5e-7),
                             ("heading", "heading_rate", 1e-8),
                             ("heading_rate", "heading_accel", 1e-8)):
        np.testing.assert_allclose(getattr(mid, rate),
                                   central(getattr(lo, value), getattr(hi, value)),
                                   rtol=0.0, atol=tol, err_msg=rate)
    # and the deviation is really there: the dog is off its route and off its schedule
    planned = nominal.sample(t)
    assert np.max(np.linalg.norm(mid.position - planned.position, axis=1)) > 0.1


def test_the_wave_starts_and_stops_on_the_route_at_its_speed_factor() -> None:
    dev = WaveDeviation(lateral_m=-0.25, speed_factor=0.8, period_s=5.0, phase=1.0, ramp_s=3.0)
    dog = dev.walk(TURNING)
    assert dog.deviation is dev
    assert dog.duration == pytest.approx(TURNING.duration / 0.8, rel=1e-12)
    ends = dog.sample(np.array([-1.0, 0.0, dog.duration, dog.duration + 5.0]))
    planned = TURNING.sample(np.array([0.0, 0.0, TURNING.duration, TURNING.duration]))
    np.testing.assert_allclose(ends.position, planned.position, atol=1e-12)
    np.testing.assert_allclose(ends.velocity, 0.0, atol=1e-12)
    # in between: within the amplitude of its left normal, and using all of it
    t = np.linspace(0.0, dog.duration, 4001)
    s, on = dog.sample(t), TURNING.sample(0.8 * t)
    normal = np.stack([-np.sin(on.heading), np.cos(on.heading)], -1)
    e = np.sum((s.position - on.position) * normal, axis=1)
    np.testing.assert_allclose(s.position, on.position + e[:, None] * normal, atol=1e-12)
    assert np.max(np.abs(e)) <= 0.25 + 1e-12
    assert np.max(np.abs(e)) > 0.2


def test_no_deviation_is_the_nominal_route() -> None:
    route = StraightRoute(start=(1.0, -2.0), heading=0.3, speed=0.5, length=4.0, ramp_s=1.0)
    t = np.linspace(-1.0, 10.0, 57)
    for dog in (DeviatedRoute(route), WaveDeviation().walk(route),
                DogDeviation(lateral_std_m=0.0, speed_std=0.0).walk(route,
                                                                     np.random.default_rng(0))):
        assert dog.duration == pytest.approx(route.duration, rel=1e-12)
        got, ref = dog.sample(t), route.sample(t)
        for name in ("position", "velocity", "acceleration", "heading", "heading_rate"):
            np.testing.assert_allclose(getattr(got, name), getattr(ref, name), atol=1e-12)


def test_seeded_noise_ramps_in_is_deterministic_and_has_the_documented_spread() -> None:
    route = StraightRoute(speed=0.5, length=1000.0)  # along x: the offset is y
    dev = DogDeviation(lateral_std_m=0.15, speed_std=0.08, speed_bias=0.1, period_s=6.0,
                       ramp_s=2.0)
    a = dev.walk(route, np.random.default_rng(3))
    b = dev.walk(route, np.random.default_rng(3))
    c = dev.walk(route, np.random.default_rng(4))
    t = np.linspace(0.0, 1500.0, 150001)
    sa, sb, sc = a.sample(t), b.sample(t), c.sample(t)
    np.testing.assert_array_equal(sa.position, sb.position)
    assert np.max(np.abs(sa.position - sc.position)) > 0.1
    # the dog starts where and as planned (the ramp-in)
    start = route.sample(np.array([0.0, 1e-3]))
    np.testing.assert_allclose(sa.position[0], start.position[0], atol=1e-15)
    np.testing.assert_allclose(a.sample(np.array([1e-3])).velocity[0], start.velocity[1],
                               atol=1e-5)
    # after the ramp: offset std lateral_std_m, speed error mean speed_bias and std speed_std
    # (a sum of sinusoids has those time averages whatever the seed; 1500 s is 250 periods)
    after = (t > 2.0) & (t < a.duration)
    speed_err = sa.velocity[after, 0] / route.speed - 1.0
    assert np.std(sa.position[after, 1]) == pytest.approx(0.15, rel=0.05)
    assert np.mean(sa.position[after, 1]) == pytest.approx(0.0, abs=0.01)
    assert np.mean(speed_err) == pytest.approx(0.1, abs=0.005)
    assert np.std(speed_err) == pytest.approx(0.08, rel=0.05)
    assert np.min(speed_err) + 1.0 >= a.progress.slowest_rate >= MIN_RATE


def test_heading_follows_the_progress_along_the_route() -> None:
    dog = WALKS["noise"](TURNING)
    t = np.linspace(0.0, dog.duration, 801)
    s = dog.sample(t)
    sigma = dog.progress(t)[0]
    np.testing.assert_allclose(s.heading, TURNING.sample(np.minimum(sigma, TURNING.duration))
                               .heading, atol=1e-12)
    # the dog reaches the end of its route at its duration and stays there
    np.testing.assert_allclose(dog.sample(np.array([dog.duration, dog.duration + 3.0])).position,
                               dog.sample(np.array([dog.duration] * 2)).position, atol=1e-12)


@pytest.mark.parametrize(("make", "match"), [
    (lambda: DogDeviation(speed_std=0.3),
     "dog_deviation.speed_std: with speed_bias 0 the dog could walk slower than 0.05"),
    (lambda: DogDeviation(speed_bias=-0.9),
     "dog_deviation.speed_std: with speed_bias -0.9 the dog could walk slower"),
    (lambda: Progress(bias=-0.96), "progress: the dog could walk slower than 0.05"),
    (lambda: Progress(ramp_s=-1.0), "progress.ramp_s: must be >= 0"),
    (lambda: DeviatedRoute(StraightRoute(), progress=1.2),
     "deviated_route.progress: expected a Progress"),
    (lambda: WaveDeviation(lateral_m="0.1"), "deviation.lateral_m: expected a number"),
    (lambda: WaveDeviation(phase=math.inf), "deviation.phase: expected a finite number"),
    (lambda: WaveDeviation(ramp_s=0.0), "deviation.ramp_s: must be > 0"),
])
def test_bad_deviations_are_refused(make, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make()
