"""Which constraint of the transcribed NLP is which, and the worst one of an iterate.

When the NLP does not converge, the user is told the worst violated constraint of the best
iterate: its family (clearance of a drone, separation of a pair, lambda2, enclosure, speed or
acceleration limit, flight volume, continuity of the Hermite segments, variable bounds), where
(time and the dog's position) and by how much (the value against its limit, in physical
units). The constraint values are the transcription's own (its ``g`` and its bounds, evaluated
with :meth:`planner.optimise.transcription.Transcription.constraint_function`); this module
only maps each row of ``g`` and each entry of ``x`` back to its family, agent(s) and
constraint point, by an index built from the same names and ordering the transcription
used to build them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from planner.model.formation import affine_jacobian, jacobian, strain_eigenvalues

__all__ = ["ConstraintIndex", "WorstConstraint", "worst_constraint"]

#: Variable parts of a point's ``3 n_d`` numbers, and the design variables' names.
_PARTS = ("value", "rate", "acceleration")
_DESIGN = ("l2", "l3", "theta2", "theta3", "z_d")


@dataclass(frozen=True)
class WorstConstraint:
    """The worst violated (or, if none is, the tightest) constraint of an iterate.

    Attributes
    ----------
    name
        The transcription's name of the constraint (``clearance_q2``, ``separation_12``,
        ``lambda_det``, ``speed_q1``, ``bound_l2``, ...).
    family
        What it limits, in words (``clearance``, ``separation``, ``lambda2``, ...).
    agents
        The drones involved (``("q2",)``, ``("q1", "q2")``; empty for a shape-wide one).
    t
        Time of the constraint point, s.
    x, y
        The dog's position there, m (global frame).
    value
        The constrained quantity at the iterate, in ``unit``.
    limit
        Its limit, in ``unit``.
    unit
        ``m``, ``m/s``, ``m/s^2``, ``rad`` or ``1``.
    upper
        True when ``limit`` is an upper limit (speed, acceleration, upper bounds).
    violation
        By how much the NLP's own (scaled) constraint is violated; <= 0 when it is met.
    """

    name: str
    family: str
    agents: tuple[str, ...]
    t: float
    x: float
    y: float
    value: float
    limit: float
    unit: str
    upper: bool
    violation: float

    def describe(self) -> str:
        """One phrase: ``clearance of q2 at t = 12.4 s (dog at x = 6.02, y = 0.11 m): 0.04 m,
        needs 0.10 m``."""
        who = (" of " + " and ".join(self.agents)) if self.agents else ""
        need = "at most" if self.upper else "needs"
        return (f"{self.family}{who} at t = {self.t:.1f} s (dog at x = {self.x:.2f}, "
                f"y = {self.y:.2f} m): {self.value:.3g} {self.unit}, {need} "
                f"{self.limit:.3g} {self.unit}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready ``{name, family, agents, t, x, y, value, limit, unit, upper,
        violation}``."""
        d = asdict(self)
        d["agents"] = list(self.agents)
        return d


@dataclass(frozen=True)
class ConstraintIndex:
    """Point, name and (for variables) part of every row of ``g`` and entry of ``x``.

    Built by :meth:`from_transcription` from the transcription's names (``g_names`` at the
    knots, ``g_names_inner`` inside the intervals) and its ordering: first the ``3 n_d (P - K)``
    linear equalities of the lifted points (column-major over the sub-points), then every
    point's constraints in point order; ``x`` holds the knots' numbers, the sub-points'
    numbers, then the ``P N`` clearance slacks (agent fastest).

    Attributes
    ----------
    g_point, g_name
        Constraint point and name of every row of ``g``, shapes ``(n_g,)``.
    x_point, x_name
        Constraint point and name of every entry of ``x``, shapes ``(n_x,)``.
    slack_of
        For every row of ``g``, the entry of ``x`` holding its elastic slack, or -1.
    """

    g_point: np.ndarray
    g_name: np.ndarray
    x_point: np.ndarray
    x_name: np.ndarray
    slack_of: np.ndarray

    @classmethod
    def from_transcription(cls, tr: Any) -> ConstraintIndex:
        """The index of :class:`planner.optimise.transcription.Transcription` ``tr``."""
        nd, K, P, N = tr.n_design, tr.n_knots, tr.n_points, tr.team.n_agents
        m = 3 * nd
        knot_pts = np.flatnonzero(tr.point_knot >= 0)
        sub_pts = np.flatnonzero(tr.point_sub >= 0)
        comp = [f"{_PARTS[c // nd]}_{_DESIGN[c % nd]}" for c in range(m)]
        x_point = np.r_[np.repeat(knot_pts, m), np.repeat(sub_pts, m),
                        np.repeat(np.arange(P), N)]
        x_name = np.array(comp * (K + sub_pts.size)
                          + [f"slack_q{a + 1}" for a in range(N)] * P, dtype=object)
        g_point = [np.repeat(sub_pts, m)]
        g_name = [np.array([f"continuity_{c}" for c in comp] * sub_pts.size, dtype=object)]
        slack_of: list[int] = [-1] * tr.n_eq
        slack0 = m * P
        for i in range(P):
            names = tr.g_names if tr.point_knot[i] >= 0 else tr.g_names_inner
            g_point.append(np.full(len(names), i))
            g_name.append(np.array(names, dtype=object))
            for nm in names:
                slack_of.append(slack0 + i * N + int(nm[len("clearance_q"):]) - 1
                                if nm.startswith("clearance_q") else -1)
        return cls(g_point=np.concatenate(g_point), g_name=np.concatenate(g_name),
                   x_point=x_point, x_name=x_name, slack_of=np.asarray(slack_of))


def worst_constraint(tr: Any, wk: Any, x: np.ndarray, index: ConstraintIndex | None = None
                     ) -> WorstConstraint:
    """The worst constraint of iterate ``x`` at the full requirement.

    The transcription's ``g`` is evaluated at the plan of ``x``'s knots (the points inside
    the intervals re-lifted from them, so the continuity rows hold) with the parameters of
    workspace ``wk`` at scale 1 (the obstacle model linearised at the iterate itself, so a
    clearance row is the distance field there less the requirement); a clearance row counts
    without its elastic slack. Rows and variable bounds are ranked by their violation in
    the NLP's own units (``lbg - g``, ``g - ubg``, ``lbx - x``, ``x - ubx``), the measure
    IPOPT holds to ``constr_viol_tol``.

    Parameters
    ----------
    tr
        The :class:`planner.optimise.transcription.Transcription`.
    wk
        The :class:`planner.optimise.nlp.Workspace` of the solve (per-point demands, dog).
    x
        Decision vector, shape ``(n_x,)``.
    """
    index = index or ConstraintIndex.from_transcription(tr)
    # The knots are the plan (the points inside the intervals are lifted copies tied to
    # them by equalities): evaluate the plan they define, with the points re-lifted.
    x = np.r_[tr.pack(*tr.unpack(x, wk.problem.team.z_d), wk.h)[:3 * tr.n_design
                                                                 * tr.n_points],
              np.asarray(x, float)[3 * tr.n_design * tr.n_points:]]
    g = np.asarray(tr.constraint_function()(x, wk.params(x, 1.0))).ravel()
    has_slack = index.slack_of >= 0
    g = g - np.where(has_slack, x[np.maximum(index.slack_of, 0)], 0.0)
    viol_g = np.maximum(tr.lbg - g, g - tr.ubg)
    viol_x = np.maximum(wk.lbx - x, x - wk.ubx)
    viol_x[np.char.startswith(index.x_name.astype(str), "slack")] = -np.inf  # the elastic part
    ig, ix = int(np.argmax(viol_g)), int(np.argmax(viol_x))
    if viol_x[ix] > viol_g[ig]:
        return _bound(tr, wk, index, x, ix, float(viol_x[ix]))
    return _row(tr, wk, index, x, ig, float(g[ig]), float(viol_g[ig]))


def _where(wk: Any, i: int) -> tuple[float, float, float]:
    return (float(wk.problem.t_points[i]), float(wk.dog[i, 0]), float(wk.dog[i, 1]))


def _bound(tr: Any, wk: Any, index: ConstraintIndex, x: np.ndarray, j: int,
           viol: float) -> WorstConstraint:
    name = str(index.x_name[j])
    upper = x[j] > wk.ubx[j]
    return WorstConstraint(name=f"bound_{name}", family=f"bound on {_variable(name)}",
                           agents=(), t=_where(wk, int(index.x_point[j]))[0],
                           x=_where(wk, int(index.x_point[j]))[1],
                           y=_where(wk, int(index.x_point[j]))[2], value=float(x[j]),
                           limit=float(wk.ubx[j] if upper else wk.lbx[j]), unit=_unit(name),
                           upper=bool(upper), violation=viol)


def _variable(name: str) -> str:
    """``value_l2`` -> ``l2``, ``rate_theta2`` -> ``the rate of theta2``."""
    part, var = name.split("_", 1)
    return var if part == "value" else f"the {part} of {var}"


def _unit(name: str) -> str:
    """Unit of a variable named ``<part>_<design variable>``."""
    part, var = name.split("_", 1)
    return ("rad" if var.startswith("theta") else "m") + \
        {"value": "", "rate": "/s", "acceleration": "/s^2"}[part]


def _row(tr: Any, wk: Any, index: ConstraintIndex, x: np.ndarray, r: int, g: float,
         viol: float) -> WorstConstraint:
    """The physical value and limit of row ``r`` (value ``g`` in the NLP's units)."""
    name, i = str(index.g_name[r]), int(index.g_point[r])
    team, lim = tr.team, tr.limits
    t, dx, dy = _where(wk, i)
    agents: tuple[str, ...] = ()
    upper = False
    if name.startswith("clearance_q"):
        # surface to obstacle, as the dense check measures it (the NLP's is the centre's)
        agents, family, unit = (name.split("_")[1],), "clearance", "m"
        limit = float(wk.required[i]) - team.r_drone
        value = g + limit
    elif name.startswith(("speed_q", "accel_q")):
        agents = (name.split("_")[1],)
        speed = name.startswith("speed")
        family, unit = ("speed", "m/s") if speed else ("acceleration", "m/s^2")
        limit = float((wk.speed if speed else wk.accel)[i])
        value, upper = limit * math.sqrt(max(0.0, 1.0 - g)), True
    elif name.startswith("separation_"):
        a, b = name.split("_")[1]
        agents, family, unit = (f"q{a}", f"q{b}"), "separation", "m"
        limit = team.d_sep + float(wk.shape_margin[i])
        value = team.d_sep * math.sqrt(max(0.0, g + (limit / team.d_sep) ** 2))
    elif name.startswith("enclosure_"):
        e = int(name.split("_")[1])
        agents = (f"q{e + 1}", f"q{(e + 1) % 3 + 1}")
        family, unit = "enclosure of the dog by the edge", "m"
        limit = team.r_dog + float(wk.shape_margin[i])
        value = g + limit
    elif name.startswith(("lambda_", "det_q")):
        family, unit, value, limit = _lambda(tr, wk, x, i, name, g)
    elif name.startswith("fence_"):
        parts = name.split("_")
        agents = (parts[2],) if len(parts) > 2 else ()
        family, unit = f"distance to the flight volume's {parts[1]} wall", "m"
        limit = float(wk.fence_inset)
        value = g + limit
    elif name in ("speed_z", "accel_z"):
        speed = name == "speed_z"
        family, unit = ("climb rate", "m/s") if speed else ("vertical acceleration", "m/s^2")
        limit = float(lim.vz_max if speed else team.a_max)
        value, upper = limit * math.sqrt(max(0.0, 1.0 - g)), True
    elif name == "theta_order":
        family, unit = "angle between agents 2 and 3", "rad"
        limit = float(lim.theta_gap_min)
        value = g + limit
    else:  # continuity_<part>_<variable>: the lifted point off its Hermite segment
        var = name.split("_", 1)[1]
        family, unit = f"continuity of {_variable(var)} with its segment", _unit(var)
        value, limit, upper = abs(g), 0.0, True
    return WorstConstraint(name=name, family=family, agents=agents, t=t, x=dx, y=dy,
                           value=float(value), limit=float(limit), unit=unit, upper=upper,
                           violation=viol)


def _lambda(tr: Any, wk: Any, x: np.ndarray, i: int, name: str, g: float
            ) -> tuple[str, str, float, float]:
    """lambda2 of the strain (or det Q) at point ``i``, for the lambda rows."""
    values = tr.point_values(x, wk.problem.team.z_d)[0][i]
    jac = affine_jacobian if name.endswith("_affine") else jacobian
    Q = np.asarray(jac(tr.team, *[np.array([v]) for v in values[:4]]), float)
    if name.startswith("det_q"):
        return ("det Q" + (" (affine)" if name.endswith("_affine") else ""), "1",
                g + float(tr.limits.det_min), float(tr.limits.det_min))
    lam2 = float(strain_eigenvalues(Q)[1][0])
    family = "lambda2" + (" (affine)" if name.endswith("_affine") else "")
    return family, "1", lam2, tr.team.lambda_min + float(wk.lambda_margin[i])
