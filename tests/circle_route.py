"""A desired trajectory with a turning dog, shared by the export tests.

The dog walks a circle of ``RADIUS`` at angular rate ``OMEGA`` facing along its path, so the
local frame L turns in G and heading and yaw rate are not trivial; the team flies the paper's
Table II schedule around it.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from environments.routes import DogState
from planner.model.formation import Team, team_motion
from planner.model.schedule import paper_mixed_schedule

OMEGA = 0.05  # rad/s
RADIUS = 4.0  # m


def circle_dog(t: np.ndarray) -> DogState:
    """The dog on a circle of RADIUS at angular rate OMEGA, facing along its path."""
    c, s = np.cos(OMEGA * t), np.sin(OMEGA * t)
    return DogState(t=t, position=RADIUS * np.column_stack([c, s]),
                    velocity=RADIUS * OMEGA * np.column_stack([-s, c]),
                    acceleration=-RADIUS * OMEGA**2 * np.column_stack([c, s]),
                    heading=OMEGA * t + 0.5 * math.pi, heading_rate=np.full(t.size, OMEGA),
                    heading_accel=np.zeros(t.size))


def make_desired(t: np.ndarray, team: Team | None = None) -> SimpleNamespace:
    """Desired-trajectory look-alike (``t``, ``dog``, ``formation``, ``motion``) at times ``t``."""
    team = team or Team()
    f = paper_mixed_schedule(team).sample(t)
    dog = circle_dog(t)
    return SimpleNamespace(t=t, dog=dog, formation=f, motion=team_motion(team, f, dog))
