"""A linear MPC tracker of the whole team on OSQP (a :class:`planner.simulate.drones.Controller`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from planner.errors import ConfigError
from planner.model.formation import Team
from planner.simulate.drones import DroneState, ReferenceWindow, clamp, saturate_xy
from planner.simulate.px4 import PX4Cascade
from planner.validation import number as _number

__all__ = ["OSQPTracker"]


_OCTAGON = np.array([[math.cos(k * math.pi / 4.0), math.sin(k * math.pi / 4.0)]
                     for k in range(4)])
# An octagon of apothem r cos(pi/8) lies inside the disc of radius r: the linear stand-in for
# the horizontal norm limits.
_OCT_APOTHEM = math.cos(math.pi / 8.0)


class OSQPTracker:
    """Linear MPC of the whole team on OSQP, set up once and updated every solve.

    The prediction model is every drone's double integrator (plus the first-order lag of the
    acceleration when ``lag_s > 0``), discretised exactly at ``step_s`` over ``horizon_steps``
    stages. Cost: weighted squared errors to the reference position and velocity at every
    stage (``terminal_weight`` times at the last), and to the reference acceleration as the
    input's feed-forward. Constraints: the commanded acceleration inside an octagon inscribed
    in the ``a_max`` disc (and ``|a_z| <= a_max_z``); the predicted velocity inside the octagon
    of ``v_max`` (and ``|v_z| <= v_max_z``), softened by one slack per drone and stage with
    an L1 penalty so the problem stays feasible after a gust. All drones are stacked in one
    sparse QP (block diagonal), solved by ``osqp.OSQP`` set up once with
    ``warm_starting=True, polishing=False``. The unknowns are the deviations from the
    reference (state minus reference state, input minus reference acceleration), so the cost
    never changes and each solve only moves the bounds (``update(l=, u=)``): the measured
    state, the reference's own defect against the model, and the limits shifted by the
    reference. Warm-started from the previous solution, a solve typically converges in one
    or a few iterations.

    When a solve does not return a usable solution, the command falls back to the PX4
    cascade for that period (counted in :attr:`stats`). Per solve it records the wall time of
    the whole step (``solve_times_s``: updates, solve, extraction), OSQP's own solve time
    (``osqp_times_s``) and the iterations (``iterations``).

    Parameters
    ----------
    v_max, a_max, v_max_z, a_max_z
        Limits, m/s and m/s^2 (vertical default: the horizontal ones).
    step_s
        Length of one prediction stage, s.
    horizon_steps
        Number of stages (horizon ``horizon_steps * step_s``, 1-2 s is sensible).
    period_s
        Time between solves, s; the first input is held in between.
    weight_position, weight_velocity, weight_accel
        Cost weights, 1/m^2, s^2/m^2, s^4/m^2.
    terminal_weight
        Multiplier of the last stage's state weights.
    slack_weight
        L1 penalty of the velocity-limit slack, s/m.
    lag_s
        Actuator lag in the prediction model, s (match the plant's).
    eps
        OSQP's ``eps_abs`` and ``eps_rel`` (on the deviations from the reference: m, m/s).
    max_iter, check_termination
        OSQP's iteration limit and how often it checks convergence (warm-started solves
        converge in a few iterations, so check often).
    """

    name = "mpc"

    def __init__(self, *, v_max: float = 1.0, a_max: float = 2.0, v_max_z: float | None = None,
                 a_max_z: float | None = None, step_s: float = 0.1, horizon_steps: int = 15,
                 period_s: float = 0.02, weight_position: float = 100.0,
                 weight_velocity: float = 10.0, weight_accel: float = 1.0,
                 terminal_weight: float = 5.0, slack_weight: float = 1000.0, lag_s: float = 0.0,
                 eps: float = 1e-3, max_iter: int = 4000, check_termination: int = 1) -> None:
        self.v_max = _number("mpc.v_max", v_max, positive=True)
        self.a_max = _number("mpc.a_max", a_max, positive=True)
        self.v_max_z = _number("mpc.v_max_z", self.v_max if v_max_z is None else v_max_z,
                               positive=True)
        self.a_max_z = _number("mpc.a_max_z", self.a_max if a_max_z is None else a_max_z,
                               positive=True)
        self.step_s = _number("mpc.step_s", step_s, positive=True)
        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, (int, np.integer)) \
                or horizon_steps < 1:
            raise ConfigError(f"must be an integer >= 1, got {horizon_steps!r}",
                              field="mpc.horizon_steps")
        self.horizon_steps = int(horizon_steps)
        self.period_s = _number("mpc.period_s", period_s, positive=True)
        self.weight_position = _number("mpc.weight_position", weight_position, positive=True)
        self.weight_velocity = _number("mpc.weight_velocity", weight_velocity, nonnegative=True)
        self.weight_accel = _number("mpc.weight_accel", weight_accel, positive=True)
        self.terminal_weight = _number("mpc.terminal_weight", terminal_weight, positive=True)
        self.slack_weight = _number("mpc.slack_weight", slack_weight, positive=True)
        self.lag_s = _number("mpc.lag_s", lag_s, nonnegative=True)
        self.eps = _number("mpc.eps", eps, positive=True)
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) \
                or max_iter < 1:
            raise ConfigError(f"must be an integer >= 1, got {max_iter!r}", field="mpc.max_iter")
        self.max_iter = int(max_iter)
        if isinstance(check_termination, bool) or not isinstance(check_termination,
                                                                 (int, np.integer)) \
                or check_termination < 1:
            raise ConfigError(f"must be an integer >= 1, got {check_termination!r}",
                              field="mpc.check_termination")
        self.check_termination = int(check_termination)
        self._fallback = PX4Cascade(v_max=self.v_max, a_max=self.a_max, v_max_z=self.v_max_z,
                                    a_max_z=self.a_max_z)
        self._n: int | None = None
        self.reset()

    @classmethod
    def for_team(cls, team: Team, **kwargs: Any) -> OSQPTracker:
        """With the team's ``v_max`` and ``a_max``."""
        return cls(v_max=team.v_max, a_max=team.a_max, **kwargs)

    @property
    def horizon_s(self) -> float:
        """Length of the prediction, s."""
        return self.horizon_steps * self.step_s

    def reset(self) -> None:
        self._fallback.reset()
        self.solve_times_s: list[float] = []
        self.osqp_times_s: list[float] = []
        self.iterations: list[int] = []
        self.stats: dict[str, Any] = {"solves": 0, "fallbacks": 0, "statuses": {}}
        # set the problem up afresh at the next command: OSQP's adapted step size and warm
        # start would otherwise carry over, and a run would depend on the previous one
        self._n = None

    # -- problem structure --------------------------------------------------------------------
    def _discrete_model(self) -> tuple[np.ndarray, np.ndarray]:
        nx = 9 if self.lag_s > 0.0 else 6
        Ac = np.zeros((nx, nx))
        Bc = np.zeros((nx, 3))
        Ac[0:3, 3:6] = np.eye(3)
        if self.lag_s > 0.0:
            Ac[3:6, 6:9] = np.eye(3)
            Ac[6:9, 6:9] = -np.eye(3) / self.lag_s
            Bc[6:9, :] = np.eye(3) / self.lag_s
        else:
            Bc[3:6, :] = np.eye(3)
        # exact zero-order-hold discretisation via the augmented matrix exponential
        M = np.zeros((nx + 3, nx + 3))
        M[:nx, :nx] = Ac
        M[:nx, nx:] = Bc
        E = scipy.linalg.expm(M * self.step_s)
        return E[:nx, :nx], E[:nx, nx:]

    def _setup(self, n: int) -> None:
        H = self.horizon_steps
        Ad, Bd = self._discrete_model()
        nx = Ad.shape[0]
        nX, nU, nS = nx * (H + 1), 3 * H, H
        nz = nX + nU + nS  # per drone
        # cost
        qx = np.zeros(nx)
        qx[0:3] = self.weight_position
        qx[3:6] = self.weight_velocity
        qdiag = np.concatenate([np.tile(qx, H), self.terminal_weight * qx])
        P1 = sp.diags(np.concatenate([qdiag, np.full(nU, self.weight_accel), np.zeros(nS)]))
        # dynamics: -x_{k+1} + A x_k + B u_k = 0, x_0 = x_meas
        Ax = sp.kron(sp.eye(H + 1), -sp.eye(nx)) + sp.kron(sp.eye(H + 1, k=-1), sp.csc_matrix(Ad))
        Bu = sp.kron(sp.vstack([sp.csc_matrix((1, H)), sp.eye(H)]), sp.csc_matrix(Bd))
        Aeq = sp.hstack([Ax, Bu, sp.csc_matrix((nX, nS))])
        # input octagon and z box
        Gu = np.zeros((5, 3))
        Gu[:4, :2] = _OCTAGON
        Gu[4, 2] = 1.0
        Ain_u = sp.hstack([sp.csc_matrix((5 * H, nX)), sp.kron(sp.eye(H), Gu),
                           sp.csc_matrix((5 * H, nS))])
        # velocity octagon and z box at stages 1..H, softened: |g v| <= vmax + s
        Gv = np.zeros((5, nx))
        Gv[:4, 3:5] = _OCTAGON
        Gv[4, 5] = 1.0
        Vk = sp.hstack([sp.csc_matrix((5 * H, nx)), sp.kron(sp.eye(H), Gv)])
        ones5 = sp.csc_matrix(np.ones((5, 1)))
        Sv = sp.kron(sp.eye(H), ones5)
        A_vup = sp.hstack([Vk, sp.csc_matrix((5 * H, nU)), -Sv])   # g v - s <= vmax
        A_vlo = sp.hstack([Vk, sp.csc_matrix((5 * H, nU)), Sv])    # g v + s >= -vmax
        A_s = sp.hstack([sp.csc_matrix((nS, nX + nU)), sp.eye(nS)])
        A1 = sp.vstack([Aeq, Ain_u, A_vup, A_vlo, A_s]).tocsc()
        P = sp.kron(sp.eye(n), P1, format="csc")
        A = sp.kron(sp.eye(n), A1, format="csc")
        # The decision variables are the deviations from the reference (x - x_ref, u - a_ref):
        # the cost is then constant (q only carries the slack penalty), the solution is near
        # zero and changes little between solves, and only the bounds move with the reference.
        q1 = np.concatenate([np.zeros(nX + nU), np.full(nS, self.slack_weight)])
        self._q = np.tile(q1, n)
        self._Ad, self._Bd = Ad, Bd
        self._Gu, self._Gv = Gu, Gv[:, 3:6]
        self._ub_u = np.r_[np.full(4, self.a_max * _OCT_APOTHEM), self.a_max_z]      # (5,)
        self._vlim = np.r_[np.full(4, self.v_max * _OCT_APOTHEM), self.v_max_z]      # (5,)
        self._lo = np.zeros((n, A1.shape[0]))
        self._up = np.zeros((n, A1.shape[0]))
        # row blocks: dynamics (nX), input (5H), g v - s <= . (5H), g v + s >= . (5H), s >= 0
        self._lo[:, nX + 5 * H:nX + 10 * H] = -np.inf
        self._up[:, nX + 10 * H:nX + 15 * H] = np.inf
        self._up[:, nX + 15 * H:] = np.inf
        self._dims = dict(nx=nx, nX=nX, nU=nU, nS=nS, nz=nz, m1=A1.shape[0], H=H)
        prob = osqp.OSQP()
        prob.setup(P, self._q, A, self._lo.ravel(), self._up.ravel(), warm_starting=True,
                   polishing=False, eps_abs=self.eps, eps_rel=self.eps, max_iter=self.max_iter,
                   verbose=False, check_termination=self.check_termination)
        self._prob = prob
        self._n = n
        self._idx_u0 = np.arange(n)[:, None] * nz + nX + np.arange(3)[None, :]       # (n, 3)

    # -- control ------------------------------------------------------------------------------
    def command(self, t: float, state: DroneState, reference: ReferenceWindow) -> np.ndarray:
        n = state.n_agents
        if self._n != n:
            self._setup(n)
        d = self._dims
        H, nx, nX = d["H"], d["nx"], d["nX"]
        t0 = time.perf_counter()
        # reference at the stage times (nearest window sample)
        tw = reference.t
        dtw = (tw[-1] - tw[0]) / max(tw.size - 1, 1) if tw.size > 1 else self.step_s
        idx = np.minimum(np.rint(np.arange(H + 1) * self.step_s / max(dtw, 1e-12)).astype(int),
                         tw.size - 1)
        pr = reference.positions[idx].transpose(1, 0, 2)      # (n, H+1, 3)
        vr = reference.velocities[idx].transpose(1, 0, 2)
        ar = reference.accelerations[idx].transpose(1, 0, 2)
        xr = np.concatenate([pr, vr] + ([ar] if nx == 9 else []), axis=2)   # (n, H+1, nx)
        ur = ar[:, :H]                                                    # (n, H, 3)
        x0 = np.concatenate([state.positions, state.velocities]
                            + ([state.accelerations] if nx == 9 else []), axis=1)
        # dynamics rows in deviations: -dx_k + A dx_{k-1} + B du_{k-1} = x_ref,k - A x_ref,k-1
        # - B u_ref,k-1 (zero for a reference that obeys the model); row 0: -dx_0 = x_ref,0 - x0
        rhs = np.empty((n, H + 1, nx))
        rhs[:, 0] = xr[:, 0] - x0
        rhs[:, 1:] = xr[:, 1:] - xr[:, :-1] @ self._Ad.T - ur @ self._Bd.T
        lo, up = self._lo, self._up
        lo[:, :nX] = rhs.reshape(n, -1)
        up[:, :nX] = lo[:, :nX]
        gu = (ur @ self._Gu.T).reshape(n, -1)                             # (n, 5H)
        ub = np.tile(self._ub_u, H)
        lo[:, nX:nX + 5 * H] = -ub - gu
        up[:, nX:nX + 5 * H] = ub - gu
        gv = (vr[:, 1:] @ self._Gv.T).reshape(n, -1)                      # (n, 5H)
        vl = np.tile(self._vlim, H)
        up[:, nX + 5 * H:nX + 10 * H] = vl - gv
        lo[:, nX + 10 * H:nX + 15 * H] = -vl - gv
        self._prob.update(l=lo.ravel(), u=up.ravel())
        res = self._prob.solve(raise_error=False)
        status = str(res.info.status)
        self.stats["solves"] += 1
        self.stats["statuses"][status] = self.stats["statuses"].get(status, 0) + 1
        self.iterations.append(int(res.info.iter))
        self.osqp_times_s.append(float(res.info.solve_time))
        x = res.x
        usable = x is not None and np.all(np.isfinite(x)) and status in (
            "solved", "solved inaccurate", "maximum iterations reached")
        if usable:
            u = np.asarray(x)[self._idx_u0] + ur[:, 0]
            # the octagon is an inner bound; clip anyway against round-off of the solver
            u = saturate_xy(u, self.a_max).copy()
            u[:, 2] = clamp(u[:, 2], -self.a_max_z, self.a_max_z)
            self._fallback._t_last = float(t)
        else:
            self.stats["fallbacks"] += 1
            u = self._fallback.command(t, state, reference)
        self.solve_times_s.append(time.perf_counter() - t0)
        return u
