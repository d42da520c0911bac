"""The benchmark families: which scenarios, at which widths, with which team.

A family is a list of cases, each one registered scenario (``environments.registry``) with
generator parameters. The family's swept variable is a passage width (the gap of a narrow
gap, the corridor's width, a slalom opening, the pillar forest's free channel); for the real
maps the width of a case is the narrowest free width along its route, measured by
:func:`planner.optimise.limits.route_width_profile`.

Every width family also has its own physical limit, computed along its own route: the
narrowest value of its width parameter at which, at every point of the route, some admissible
team shape clears the obstacles (:class:`LimitSpec`; the suite bisects over the width with the
independent oracle, :mod:`benchmarks.oracle`, which shares no code with the planner). For a
straight gap that is :func:`planner.optimise.limits.narrowest_passable_width` at the family's
offset; at a bend it is what the bend allows (the leader, 1.25 m ahead of the dog, is what
limits the corridor turn). The real maps have no width parameter: their limit stays the
straight-gap bound with the dog centred, a lower bound on what any planner can pass there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import Team

__all__ = [
    "Case",
    "Family",
    "LimitSpec",
    "FAMILY_NAMES",
    "SCALING_FAMILIES",
    "QUICK_FAMILIES",
    "centred_widths",
    "build_families",
    "scaling_team",
]

#: Keys of the families in ``results.json``, in report order.
FAMILY_NAMES: tuple[str, ...] = (
    "narrow-gap-centred",
    "narrow-gap-offset-0.1",
    "narrow-gap-offset-0.2",
    "narrow-gap-offset-0.3",
    "corridor-turn",
    "slalom",
    "pillar-forest",
    "depot",
    "tb3-sandbox",
)
#: Families that measure solve time against problem size rather than width.
SCALING_FAMILIES: tuple[str, ...] = ("scaling-drones", "scaling-route")
#: The families quick mode runs unless told otherwise.
QUICK_FAMILIES: tuple[str, ...] = ("narrow-gap-centred", "narrow-gap-offset-0.2",
                                   "corridor-turn", "tb3-sandbox", "scaling-drones")


@dataclass(frozen=True)
class Case:
    """One scenario of a family.

    Attributes
    ----------
    family
        Family key (see :data:`FAMILY_NAMES`).
    case_id
        Unique within the family, e.g. ``w=1.520``.
    scenario
        Registered scenario name, e.g. ``narrow-gap-v0``.
    params
        Keyword arguments of the scenario's factory (picklable).
    width_m
        The swept passage width, m; ``None`` when it is measured from the scene (real maps).
    offset_m
        The dog's distance from the passage's centre line, m (positive: to its left).
    x_value
        The family's x-axis value (width for width families, number of drones or route length
        for the scaling families).
    """

    family: str
    case_id: str
    scenario: str
    params: dict[str, Any] = field(default_factory=dict)
    width_m: float | None = None
    offset_m: float = 0.0
    x_value: float | None = None


@dataclass(frozen=True)
class LimitSpec:
    """How to compute a family's physical limit along its route.

    Attributes
    ----------
    scenario
        Registered scenario name whose generator the family sweeps.
    width_param
        The generator's keyword for the swept width, m.
    variants
        Other generator keywords, one mapping per variant (e.g. one per seed); the family's
        limit is the largest of the variants' limits (the narrowest width every variant passes).
    """

    scenario: str
    width_param: str
    variants: tuple[dict[str, Any], ...] = ({},)


@dataclass(frozen=True)
class Family:
    """A named list of cases and how to plot it.

    Attributes
    ----------
    name
        Key in ``results.json``.
    description
        One line for the README and the summary.
    cases
        The cases, in sweep order.
    x_label
        Axis label of the swept variable (with unit).
    limit_offset_m
        Offset of the straight-gap bound, m; ``None``: no limit (scaling families).
    limit_spec
        How the family's own limit is computed along its route; ``None``: the straight-gap
        bound at ``limit_offset_m`` (the real maps).
    """

    name: str
    description: str
    cases: tuple[Case, ...]
    x_label: str = "passage width (m)"
    limit_offset_m: float | None = 0.0
    limit_spec: LimitSpec | None = None


def _grid(hi: float, lo: float, step: float) -> list[float]:
    n = int(math.floor((hi - lo) / step + 1e-9))
    return [round(hi - k * step, 4) for k in range(n + 1)]


def centred_widths(limit_m: float, quick: bool) -> list[float]:
    """Gap widths from 3.0 m down to below ``limit_m``; steps of 0.02 m within 0.16 m of it.

    Coarser (0.1 m, then 0.04 m) far from the limit, where every planner's verdict is settled
    by the paper's shape (1.91 m) and the fixed-theta bound (1.57 m) rather than the physical
    limit. Quick mode: a handful of widths that still straddle each bound.
    """
    if quick:
        # passed by all / failed by the paper's shape / failed by all (below the limit)
        return [2.0, 1.6, round(limit_m - 0.02, 3)]
    fine_top = round(math.ceil((limit_m + 0.16) / 0.02) * 0.02, 4)
    widths = _grid(3.0, 2.0, 0.1) + _grid(1.96, fine_top + 0.04, 0.04)
    widths += _grid(fine_top, limit_m - 0.06, 0.02)
    return sorted({round(w, 3) for w in widths}, reverse=True)


def scaling_team(n_drones: int) -> Team:
    """A team of ``n_drones`` (3 to 12) with ``n_drones - 3`` interior agents.

    Interior agents sit on the barycentric lattice of step 1/6 of the reference triangle,
    nearest the centroid first. To keep such a team admissible the drones are small
    (``r_drone = 0.12`` m) and ``d_sep = 0.3`` m; every other parameter is the default.
    """
    if isinstance(n_drones, bool) or not isinstance(n_drones, int) or not 3 <= n_drones <= 12:
        raise ConfigError(f"expected an integer from 3 to 12, got {n_drones!r}",
                          field="scaling.n_drones")
    base = Team(r_drone=0.12, d_sep=0.3)
    s0 = base.reference_positions()[:3]
    pts = []
    k = 6
    for i in range(1, k):
        for j in range(1, k - i):
            w = np.array([i, j, k - i - j]) / k
            pts.append(w @ s0)
    pts.sort(key=lambda p: (float(np.hypot(*p)), float(p[1]), float(p[0])))
    interior = tuple((float(p[0]), float(p[1])) for p in pts[: n_drones - 3])
    return Team(r_drone=0.12, d_sep=0.3, interior=interior)


def _gap_family(name: str, offset: float, limit_m: float, quick: bool,
                gap_length: float) -> Family:
    if quick and offset:
        # one width, 0.1 m above this offset's limit
        widths = [round(limit_m + 0.1, 3)]
    else:
        widths = centred_widths(limit_m, quick)
    # the gap must hold the dog's line (|offset| < width / 2)
    widths = [w for w in widths if w > 2.0 * abs(offset) + 0.05]
    cases = tuple(
        Case(family=name, case_id=f"w={w:.3f}", scenario="narrow-gap-v0",
             params={"width": w, "offset": offset, "gap_length": gap_length},
             width_m=w, offset_m=offset, x_value=w)
        for w in widths)
    where = "on the gap's centre line" if not offset else f"{offset:.1f} m off its centre line"
    spec = LimitSpec("narrow-gap-v0", "width", ({"offset": offset, "gap_length": gap_length},))
    return Family(name=name, description=f"one gap in a wall, dog {where}", cases=cases,
                  limit_offset_m=offset, limit_spec=spec)


def build_families(quick: bool, limits: dict[float, float],
                   only: Sequence[str] | None = None) -> list[Family]:
    """The families of the suite.

    Parameters
    ----------
    quick
        CI-sized sweeps (a handful of cases per family).
    limits
        Physical limit by offset, m (``{0.0: 1.458, 0.1: ...}``), for placing fine steps.
    only
        Family names to keep (default: all of :data:`FAMILY_NAMES` and the scaling families;
        in quick mode :data:`QUICK_FAMILIES`).

    Raises
    ------
    ConfigError
        For an unknown family name in ``only``.
    """
    known = FAMILY_NAMES + SCALING_FAMILIES
    if only:
        for n in only:
            if n not in known:
                raise ConfigError(f"unknown family '{n}', expected some of {', '.join(known)}",
                                  field="--families")
    # Quick mode (CI-sized, a few minutes on two cores) keeps one family of each kind.
    default = QUICK_FAMILIES if quick else known
    want = set(only) if only else set(default)
    gap_length = 1.0
    out: list[Family] = []
    for name, off in (("narrow-gap-centred", 0.0), ("narrow-gap-offset-0.1", 0.1),
                      ("narrow-gap-offset-0.2", 0.2), ("narrow-gap-offset-0.3", 0.3)):
        if name in want:
            out.append(_gap_family(name, off, limits[off], quick, gap_length))
    if "corridor-turn" in want:
        widths = [2.0] if quick else [2.6, 2.2, 2.0, 1.9, 1.8, 1.7, 1.6, 1.54, 1.5]
        out.append(Family(
            name="corridor-turn", description="L-shaped corridor with a 90-degree turn",
            cases=tuple(Case("corridor-turn", f"w={w:.3f}", "corridor-turn-v0", {"width": w},
                             width_m=w, x_value=w) for w in widths),
            limit_spec=LimitSpec("corridor-turn-v0", "width")))
    if "slalom" in want:
        widths = [2.2] if quick else [2.6, 2.2, 2.0, 1.9, 1.8, 1.7]
        out.append(Family(
            name="slalom", description="baffles from alternate walls; the dog weaves through",
            cases=tuple(Case("slalom", f"w={w:.3f}", "slalom-v0", {"passage": w}, width_m=w,
                             x_value=w) for w in widths),
            limit_spec=LimitSpec("slalom-v0", "passage")))
    if "pillar-forest" in want:
        grid = [(1.9, 0)] if quick else [(c, s) for c in (2.2, 1.9, 1.7, 1.6, 1.52)
                                         for s in (0, 1, 2)]
        # v1: the channel is pinched by pillar pairs, so the route meets exactly its width
        # (v0's channel is only a lower bound of it: 2.0-3.2 m met at a 1.6 m channel)
        out.append(Family(
            name="pillar-forest",
            description="seeded random pillars around a free channel, pinched twice",
            cases=tuple(Case("pillar-forest", f"w={c:.3f},seed={s}", "pillar-forest-v1",
                             {"channel": c, "seed": s}, width_m=c, x_value=c)
                        for c, s in grid),
            limit_spec=LimitSpec("pillar-forest-v1", "channel",
                                 tuple({"seed": s} for s in sorted({s for _, s in grid})))))
    for name, reg, pairs in (
            ("depot", "depot-v0", [None, ((28.5, 9.0), (2.0, 7.5))]),
            ("tb3-sandbox", "tb3-sandbox-v0", [None, ((2.0, -0.55), (-2.2, 0.0))])):
        if name in want:
            use = pairs[:1] if quick else pairs
            cases = []
            for k, pair in enumerate(use):
                params = {} if pair is None else {"start": pair[0], "goal": pair[1]}
                cases.append(Case(name, "default" if pair is None else f"pair-{k}", reg, params))
            out.append(Family(name=name, description=f"real SLAM map ({reg}), start/goal pairs",
                              cases=tuple(cases)))
    if "scaling-drones" in want:
        ns = [3, 6] if quick else [3, 4, 6, 8, 10, 12]
        out.append(Family(
            name="scaling-drones", description="solve time against the number of drones "
            "(interior agents; 2.4 m gap, small drones, d_sep = 0.3 m)",
            cases=tuple(Case("scaling-drones", f"n={n}", "narrow-gap-v0",
                             {"width": 2.4, "team": scaling_team(n)}, width_m=2.4,
                             x_value=float(n)) for n in ns),
            x_label="number of drones", limit_offset_m=None))
    if "scaling-route" in want:
        lengths = [8.0, 16.0] if quick else [8.0, 12.0, 24.0, 48.0]
        out.append(Family(
            name="scaling-route", description="solve time against the route length (1.8 m gap "
            "half-way)",
            cases=tuple(Case("scaling-route", f"L={L:.0f}", "narrow-gap-v0",
                             {"width": 1.8, "route_length": L}, width_m=1.8, x_value=L)
                        for L in lengths),
            x_label="route length (m)", limit_offset_m=None))
    order = {n: k for k, n in enumerate(known)}
    return sorted(out, key=lambda f: order[f.name])
