"""The tracker tube: plans whose PX4-tracked flight keeps every limit the plan keeps.

The NLP's plan meets its limits with millimetres to spare; a PX4 cascade fed the plan's own
accelerations flies it a few centimetres behind wherever the drones accelerate
(:mod:`planner.simulate.tracking_error`), so the tracked flight fell short near the limit and
the pipeline had to re-plan. The default tracker is now fed the feed-forward that cancels PX4's
D term (:func:`planner.simulate.px4.acceleration_setpoint`) and follows the plan to a fraction
of a millimetre while no limit acts, so the tube rarely has anything to do; it stays for the
flights where the cascade saturates (the prediction is then the simulated cascade) and for a
cascade fed the plain accelerations. Here, after
the NLP's plan has passed the dense check of its desired motion, its tracked flight is
predicted (exactly, by the cascade's linear error dynamics, while no limit of the cascade
acts; by the simulated cascade itself otherwise) and checked with the same dense
verification. Where the predicted flight falls short, the drones' acceleration over the
seconds before and during the shortfall is limited (PX4's D term acts on the measured
acceleration, so that is what the tracker lags by) and the demand that fell short (obstacle
clearance, separation, enclosure, lambda2) is raised there by the shortfall plus a little
slack, and the NLP is solved again. Only parameters of the NLP change (no
rebuild). The pipeline still flies and verifies the plan for real; this only makes the first
plan the one that passes.

The MPC has no single plan to re-solve: its horizons are solved one after another as the dog
walks. :class:`RouteTube` holds the same raised demands and acceleration limits keyed by the
time along the nominal route, found by rehearsing the closed loop on that route
(:func:`planner.optimise.mpc.rehearse`); each horizon then demands them at the route times its
predicted dog reaches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["TubeCheck", "check_tracked", "tighten_tube", "tube_pass", "MODES", "RouteTube"]

#: Slack added to each loss when the demand is raised (m for distances, 1 for lambda): the
#: re-solved plan moves a little and its own tracking error with it.
_SLACK_M = 0.003
_SLACK_LAMBDA = 0.003


@dataclass(frozen=True, eq=False)
class TubeCheck:
    """The predicted tracked flight of one plan.

    Attributes
    ----------
    ok
        The predicted tracked flight passes the dense verification.
    linear
        The prediction is the cascade's linear model (no limit acts); else the cascade was
        simulated.
    report
        The verification report of the predicted tracked motion (and the tracking error).
    desired
        The desired trajectory checked (:func:`planner.model.smoothing.desired_trajectory`).
    error
        Predicted tracked minus desired positions at ``desired.t``, m, shape ``(T, N, 3)``.
    """

    ok: bool
    linear: bool
    report: Any
    desired: Any
    error: np.ndarray

    def describe(self) -> dict[str, Any]:
        """JSON summary for the plan's stats (the smallest clearance exact where it is below
        the limit, else a lower bound at or above it: see ``verify``'s ``exact_minimum``)."""
        r = self.report
        return {"predicted_ok": bool(self.ok), "linear_model": bool(self.linear),
                "predicted_max_error_m": float(np.max(np.linalg.norm(self.error, axis=-1))),
                "predicted_min_separation_m": r.min_separation_m,
                "predicted_min_lambda2": r.min_lambda2,
                "predicted_min_enclosure_margin_m": r.min_enclosure_margin_m,
                "predicted_min_clearance_m": r.min_clearance_m,
                "predicted_violations": len(r.violations)}


def check_tracked(problem: Any, plan: Any, dt: float = 0.02) -> TubeCheck:
    """Predict the PX4-tracked flight of ``plan`` (default cascade, the team's limits) and
    verify it densely (its desired motion is the caller's to verify: :meth:`NLPPlanner._refine`
    checks it first)."""
    from planner.model.smoothing import desired_trajectory
    from planner.simulate.tracking_error import predict_tracking, predicted_tracked
    from planner.verification.checks import verify

    team = problem.team
    desired = desired_trajectory(team, plan, problem.route, dt=dt)
    pred = predict_tracking(team, plan, problem.route, float(desired.t[-1]))
    if pred.linear:
        tracked = predicted_tracked(desired, pred)
    else:
        from planner.simulate.closed_loop import track

        tracked = track(desired, team, "px4")
    # the verdict and the violations are all the tube needs (exact either way); the caller
    # has just verified the desired motion, so only the predicted flight is checked
    report = verify(team, problem.scene, desired, tracked, exact_minimum=False,
                    check_desired=False)
    error = np.asarray(tracked.positions) - np.asarray(desired.motion.positions)
    return TubeCheck(ok=bool(report.ok), linear=pred.linear, report=report, desired=desired,
                     error=error)


#: Kinds of tracked shortfall the tube answers, as the verification names them.
_KINDS = ("clearance", "separation", "enclosure", "lambda2", "lambda2_affine")
#: The tracker's error at a time depends on the accelerations of the seconds before it (the
#: cascade's slowest pole is about -0.21 1/s, its oscillatory pair -0.64 +- 1.03j 1/s), s.
_LOOKBACK_S = 3.0
_LOOKAHEAD_S = 0.5
#: Each pass limits the drones' acceleration near a predicted shortfall to this fraction of the
#: largest the plan has there, and never below the floor (m/s^2).
_ACCEL_FRACTION = 0.6
_ACCEL_FLOOR = 0.05


#: What a tube pass changes, tried in this order until the re-solved NLP converges.
MODES = ("both", "accel", "margins")
#: The arrays a pass tightens, in a workspace and in a :class:`RouteTube` alike.
TUBE_FIELDS = ("required", "shape_margin", "lambda_margin", "accel")


def tighten_tube(problem: Any, wk: Any, check: TubeCheck, mode: str = "both") -> bool:
    """Where the predicted tracked flight falls short, raise the demand that fell short by the
    shortfall (``mode`` ``margins``) and/or limit the drones' acceleration (the cause of the
    tracker's error: PX4's D term on the measured acceleration) over the seconds before and
    during the shortfall (``accel``), in place in ``wk``; True when something changed.

    The acceleration limit is a fraction of the largest acceleration the desired motion has
    there, so each pass roughly scales the tracking error there by that fraction.
    """
    t = np.asarray(check.desired.t, float)
    tp = problem.t_points
    acc = np.max(np.hypot(check.desired.motion.accelerations[..., 0],
                          check.desired.motion.accelerations[..., 1]), axis=1)     # (T,)
    h = float(tp[1] - tp[0]) if tp.size > 1 else 0.0
    window = np.zeros(tp.size, bool)
    changed = False
    for v in check.report.violations:
        if v.trajectory != "tracked" or v.kind not in _KINDS:
            continue
        window |= (tp >= float(v.t_start) - _LOOKBACK_S) & (tp <= float(v.t_end) + _LOOKAHEAD_S)
        # and the demand itself, where it fell short, by the shortfall: what the smoother
        # plan still loses there
        arr, slack = {"clearance": (wk.required, _SLACK_M), "separation": (wk.shape_margin,
                      _SLACK_M), "enclosure": (wk.shape_margin, _SLACK_M)}.get(
                          v.kind, (wk.lambda_margin, _SLACK_LAMBDA))
        if mode == "accel":
            continue
        at = (tp >= float(v.t_start) - h) & (tp <= float(v.t_end) + h)
        arr[at] += abs(float(v.limit) - float(v.value)) + slack
        changed = changed or bool(at.any())
    if not window.any() or mode == "margins":
        return changed
    near = (t >= tp[window].min()) & (t <= tp[window].max())
    peak = float(np.max(acc[near])) if near.any() else 0.0
    limit = max(_ACCEL_FLOOR, _ACCEL_FRACTION * peak)
    lower = window & (wk.accel > limit + 1e-9)
    wk.accel[lower] = limit
    return changed or bool(lower.any())


def tube_pass(problem: Any, wk: Any, check: TubeCheck, solve: Any, name: str) -> Any:
    """One pass of the tube: tighten ``wk`` (each of :data:`MODES` in turn, the workspace's
    demands restored between them) and ``solve(name)``; the first converged solve, or
    ``None`` (``wk`` then as it was)."""
    saved = _snapshot(wk)
    for mode in MODES:
        if tighten_tube(problem, wk, check, mode):
            r = solve(f"{name}-{mode}")
            if r.success:
                return r
        _restore(wk, saved)
    return None


def _snapshot(holder: Any) -> dict[str, np.ndarray]:
    """Copies of the :data:`TUBE_FIELDS` arrays of a workspace or a :class:`RouteTube`."""
    return {k: getattr(holder, k).copy() for k in TUBE_FIELDS}


def _restore(holder: Any, saved: dict[str, np.ndarray]) -> None:
    """Put back the arrays of a :func:`_snapshot` into ``holder``, in place."""
    for k in TUBE_FIELDS:
        getattr(holder, k)[:] = saved[k]


class RouteTube:
    """Raised demands and acceleration limits along a mission's nominal route, for the MPC.

    The arrays are over the mission's constraint points ``t`` (route time, s) and have the
    names :func:`tighten_tube` raises in a workspace, so a predicted tracked shortfall of a
    rehearsal of the whole closed loop tightens them, through :func:`tube_pass`, the way it
    tightens the NLP's. Here
    ``required``, ``shape_margin`` and ``lambda_margin`` are what is added to a horizon's own
    demands (m, m, 1) and ``accel`` the limit on the drones' acceleration (m/s^2, ``inf``: none).

    Parameters
    ----------
    t
        The mission's constraint points, s, shape ``(P,)``, increasing.
    """

    def __init__(self, t: np.ndarray) -> None:
        self.t = np.asarray(t, float)
        P = self.t.size
        self.required = np.zeros(P)
        self.shape_margin = np.zeros(P)
        self.lambda_margin = np.zeros(P)
        self.accel = np.full(P, np.inf)

    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of the tube's arrays (:data:`TUBE_FIELDS`), for :meth:`restore`."""
        return _snapshot(self)

    def restore(self, saved: dict[str, np.ndarray]) -> None:
        """Put back the arrays of a :meth:`snapshot`, in place."""
        _restore(self, saved)

    @property
    def active(self) -> bool:
        """Whether anything is raised or limited."""
        return bool(np.any(self.required) or np.any(self.shape_margin)
                    or np.any(self.lambda_margin) or np.isfinite(self.accel).any())

    def apply(self, wk: Any, route_t: np.ndarray) -> None:
        """Raise ``wk``'s demands, in place, at points whose predicted dog is at route times
        ``route_t`` (s, shape ``(P_h,)``, the horizon's points): each gets what the nearest
        mission points on either side have, the larger (a raise covers the whole gap between
        two mission points it touches, as in :func:`tighten_tube`)."""
        if not self.active:
            return
        s = np.clip(np.asarray(route_t, float), self.t[0], self.t[-1])
        hi = np.clip(np.searchsorted(self.t, s), 0, self.t.size - 1)
        lo = np.clip(hi - 1, 0, self.t.size - 1)
        for k in ("required", "shape_margin", "lambda_margin"):
            a = getattr(self, k)
            getattr(wk, k)[:] += np.maximum(a[lo], a[hi])
        wk.accel[:] = np.minimum(wk.accel, np.minimum(self.accel[lo], self.accel[hi]))
