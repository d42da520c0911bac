"""The paper's schedule placed around gaps, and the best fixed-theta schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box
from shapely.ops import unary_union

from environments.routes import StraightRoute
from environments.scenario import Scenario
from planner.errors import ConfigError, InfeasibleError
from planner.model.formation import Team, global_positions, team_motion
from planner.optimise.baselines import (
    PAPER_BLEND_S,
    BaselineSettings,
    best_fixed_theta_schedule,
    minimum_blend_duration,
    paper_schedule_for,
)
from planner.optimise.limits import shape_is_admissible

TH2, TH3 = 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0


class _Gaps:
    """Straight gaps across the x axis: ``(x_centre, length, width, centre_y)`` each."""

    def __init__(self, *gaps: tuple[float, float, float, float]) -> None:
        parts = []
        for gx, gl, w, cy in gaps:
            parts += [box(gx - gl / 2, cy + w / 2, gx + gl / 2, cy + 3.0),
                      box(gx - gl / 2, cy - 3.0, gx + gl / 2, cy - w / 2)]
        self.fp = unary_union(parts)

    def footprint(self, z: float):
        return self.fp


def _scenario(*gaps, length=12.0) -> Scenario:
    return Scenario(name="t", scene=_Gaps(*gaps), route=StraightRoute(speed=0.3, length=length,
                                                                   ramp_s=0.0))


def _drones_in(stretch, schedule, scenario, m):
    """Times (s, every 0.05 s) when any drone centre is within ``m`` of the x-stretch."""
    t = np.arange(0.0, schedule.tf, 0.05)
    fs = schedule.sample(t)
    dog = scenario.route.sample(t)
    p = global_positions(scenario.team, fs.values, dog.position, dog.heading)
    inside = np.any((p[..., 0] >= stretch[0] - m) & (p[..., 0] <= stretch[1] + m), axis=1)
    return t, fs, inside


def test_paper_schedule_is_table_two_placed_around_the_gap():
    sc = _scenario((6.0, 0.4, 1.6, 0.0))
    sched = paper_schedule_for(sc)
    names = [p.name for p in sched.phases]
    assert names == ["contract-0", "hold-0", "expand-0"]
    c, _, e = sched.phases
    assert c.tf - c.t0 == pytest.approx(PAPER_BLEND_S)
    assert e.tf - e.t0 == pytest.approx(PAPER_BLEND_S)
    assert c.targets["l2"] == 0.5 and c.targets["l3"] == 0.7
    assert c.targets["theta2"] == pytest.approx(TH2) and c.targets["theta3"] == pytest.approx(TH3)
    t, fs, inside = _drones_in((5.8, 6.2), sched, sc, sc.team.min_obstacle_distance)
    assert inside.any()
    held = fs.values[inside]
    assert held[:, :2] == pytest.approx(np.tile([0.5, 0.7], (len(held), 1)), abs=1e-9)
    # and the hold is no longer than needed plus the margins: agent 1 leads by l1_0
    assert c.tf == pytest.approx((5.8 - 0.35 - 0.2 - 1.25) / 0.3, abs=0.2)


def test_free_space_gets_the_rigid_formation():
    sched = paper_schedule_for(Scenario(name="t", scene=None, route=StraightRoute()))
    assert sched.phases == ()
    assert sched.sample(np.array([3.0])).values[0] == pytest.approx(Team().reference_design())


def test_two_close_gaps_share_one_hold_and_far_gaps_get_two():
    close = paper_schedule_for(_scenario((5.0, 0.4, 1.6, 0.0), (6.5, 0.4, 1.6, 0.0)))
    assert [p.name for p in close.phases] == ["contract-0", "hold-0", "expand-0"]
    far = paper_schedule_for(_scenario((4.0, 0.4, 1.6, 0.0), (14.0, 0.4, 1.6, 0.0), length=20.0))
    assert [p.name for p in far.phases] == ["contract-0", "hold-0", "expand-0",
                                            "contract-1", "hold-1", "expand-1"]


def test_fixed_theta_shape_fits_the_gap_with_margin():
    sc = _scenario((6.0, 0.4, 1.8, 0.0))
    settings = BaselineSettings(wall_margin_m=0.03)
    sched = best_fixed_theta_schedule(sc, settings)
    target = sched.phases[0].targets
    # l sin(theta2) + r_drone + clearance + margin = 0.9
    assert target["l2"] == pytest.approx((0.9 - 0.38) / math.sin(TH2), abs=1e-5)
    assert target["l3"] == pytest.approx(target["l2"], abs=1e-5)
    assert target["theta2"] == pytest.approx(TH2)
    t, fs, inside = _drones_in((5.8, 6.2), sched, sc, sc.team.min_obstacle_distance)
    assert np.all(np.abs(fs.values[inside, 0] - target["l2"]) < 1e-9)


def test_fixed_theta_is_asymmetric_off_centre():
    # the dog walks 0.2 m left of the gap's centre line: less room on its left
    sc = _scenario((6.0, 0.4, 2.0, -0.2))
    target = best_fixed_theta_schedule(sc).phases[0].targets
    assert target["l2"] < target["l3"]
    d = [target[k] for k in ("l2", "l3", "theta2", "theta3")]
    assert shape_is_admissible(sc.team, d)
    assert d[0] * math.sin(TH2) + 0.38 == pytest.approx(0.8, abs=1e-5)


def test_fixed_theta_blends_respect_drone_limits():
    sc = _scenario((6.0, 0.4, 1.7, 0.0))
    sched = best_fixed_theta_schedule(sc)
    t = np.arange(0.0, sched.tf, 0.01)
    mo = team_motion(sc.team, sched.sample(t), sc.route.sample(t))
    speed = np.linalg.norm(mo.velocities[..., :2], axis=-1)
    acc = np.linalg.norm(mo.accelerations[..., :2], axis=-1)
    assert speed.max() <= sc.team.v_max + 1e-9
    assert acc.max() <= sc.team.a_max + 1e-9
    # and the blends are short: the limit is active within the safety factor
    assert max(speed.max() / sc.team.v_max, acc.max() / sc.team.a_max) > 0.7


def test_fixed_theta_falls_back_to_the_narrowest_shape_when_nothing_fits():
    sc = _scenario((6.0, 0.4, 1.4, 0.0))
    exact = BaselineSettings(shape_margin_m=0.0)
    target = best_fixed_theta_schedule(sc, exact).phases[0].targets
    # enclosure-bound: l = 2 r_dog
    assert (target["l2"], target["l3"]) == pytest.approx((0.5, 0.5), abs=1e-5)
    # with a shape margin the enclosure bound moves to l = 2 (r_dog + margin)
    target = best_fixed_theta_schedule(sc, BaselineSettings(shape_margin_m=0.02)).phases[0].targets
    assert (target["l2"], target["l3"]) == pytest.approx((0.54, 0.54), abs=1e-5)


def test_minimum_blend_duration_radial_move_is_analytic():
    team = Team()
    a = np.array([1.25, 1.25, TH2, TH3])
    b = np.array([0.6, 1.25, TH2, TH3])
    # quintic: peak rate 15/8 dl/T, peak acceleration 10/sqrt(3) dl/T^2
    dl = 0.65
    expected = max(15 / 8 * dl / (team.v_max - 0.3), math.sqrt(10 / math.sqrt(3) * dl / 2.0))
    assert minimum_blend_duration(team, a, b, dog_speed=0.3) == pytest.approx(expected, rel=1e-3)
    assert minimum_blend_duration(team, a, a) == 0.0
    with pytest.raises(InfeasibleError, match="not slower than"):
        minimum_blend_duration(team, a, b, dog_speed=1.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"spacing_m": 0.0}, "baseline.spacing_m"),
    ({"wall_margin_m": -0.1}, "baseline.wall_margin_m"),
    ({"shape_margin_m": -0.1}, "baseline.shape_margin_m"),
    ({"blend_safety": 0.5}, "baseline.blend_safety"),
    ({"along_margin_m": float("nan")}, "finite"),
])
def test_settings_are_validated(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        BaselineSettings(**kwargs)
