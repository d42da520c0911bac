"""What the PX4 cascade will do to a desired trajectory, predicted without flying it.

Below its limits the cascade of :class:`planner.simulate.px4.PX4Cascade` on the
double-integrator drones of :class:`planner.simulate.drones.DoubleIntegrator` (no lag) is a
linear time-invariant discrete system, so the tracking error along a desired trajectory is a
linear filter of the trajectory's own sampled derivatives. Per axis, with ``e_p = p_ref - p``,
``e_v = v_ref - v``, ``e_a = a_ref - a`` (``a`` the acceleration the D term measures: the last
command) and ``I`` the velocity integrator, one control step ``h`` is::

    s     = kd a_ref - kp kv e_p - kv e_v - kd e_a - I        (a_ref - command)
    e_p' = e_p + h e_v + h^2/2 s + w1,   w1 = p_ref(k+1) - p_ref(k) - h v_ref - h^2/2 a_ref
    e_v' = e_v + h s + w2,               w2 = v_ref(k+1) - v_ref(k) - h a_ref
    e_a' = s + w3,                       w3 = a_ref(k+1) - a_ref(k)
    I'   = I + ki h (e_v + kp e_p)

The driving term ``kd a_ref`` is what PX4's D term leaves of the feed-forward: it acts on the
*measured* acceleration (``MPC_XY_VEL_D_ACC``), so while a drone accelerates as planned it
subtracts ``kd a`` from the feed-forward, and the P/I loops must make that up from a position
error (about ``kd / (kp kv) = 0.117 s^2`` times the acceleration before the integrator takes
over, over some seconds): measured on near-limit gaps, centimetres. The cascade therefore gets
the feed-forward ``(1 + kd) a_ref`` (:func:`planner.simulate.px4.acceleration_setpoint`, the
default ``d_compensation``), which cancels that term: ``s`` loses its ``kd a_ref`` and the
error is driven by the sample-and-hold terms ``w1..w3`` alone (the D term meets each step's
change of acceleration one step late), a fraction of a millimetre while no limit acts (0.36 mm
on a centred gap at 1.05 x the team's limit). ``d_compensation=False`` predicts the cascade
fed the plain acceleration. The drones start on the reference, so the error starts at zero.
The prediction equals the simulated flight (to the round-off of the reference, micrometres)
while no limit acts; :attr:`TrackingPrediction.linear` says whether one would (velocity
set-point or command over ``v_max`` / ``a_max``, where the cascade saturates and the
prediction is no longer exact).

:func:`error_bound` is the a-priori form: the l1 norm of the error's impulse response from
each input times the input's largest magnitude bounds the error along any trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.errors import ConfigError
from planner.model.formation import Team, team_motion
from planner.simulate.px4 import PX4Gains, acceleration_scale
from planner.validation import number as _number

__all__ = ["TrackingPrediction", "error_system", "predict_tracking", "predicted_tracked",
           "error_bound"]


def error_system(gains: PX4Gains, h: float, vertical: bool = False,
                 d_compensation: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The cascade's error dynamics over one step: ``x' = F x + G w``.

    Parameters
    ----------
    gains
        PX4 gains (horizontal ones, or vertical ones with ``vertical``).
    h
        Control step, s.
    d_compensation
        The feed-forward is ``(1 + kd) a_ref`` (:func:`planner.simulate.px4.acceleration_setpoint`):
        the input ``a_ref`` then drives nothing (its column of ``G`` is zero).

    Returns
    -------
    F, G
        Shapes ``(4, 4)`` and ``(4, 4)``; state ``(e_p, e_v, e_a, I)`` (m, m/s, m/s^2, m/s^2),
        input ``(w1, w2, w3, a_ref)`` (m, m/s, m/s^2, m/s^2), as in the module docstring.
    """
    if vertical:
        kp, kv, ki, kd = gains.mpc_z_p, gains.mpc_z_vel_p_acc, gains.mpc_z_vel_i_acc, \
            gains.mpc_z_vel_d_acc
    else:
        kp, kv, ki, kd = gains.mpc_xy_p, gains.mpc_xy_vel_p_acc, gains.mpc_xy_vel_i_acc, \
            gains.mpc_xy_vel_d_acc
    # s = S x + (1 + kd - c) a_ref with the feed-forward c a_ref and S the row below: kd a_ref
    # for the plain feed-forward, nothing for the compensated one (c = 1 + kd)
    drive = 1.0 + kd - float(acceleration_scale(gains, d_compensation)[2 if vertical else 0])
    S = np.array([-kp * kv, -kv, -kd, -1.0])
    F = np.zeros((4, 4))
    F[0] = np.array([1.0, h, 0.0, 0.0]) + 0.5 * h * h * S
    F[1] = np.array([0.0, 1.0, 0.0, 0.0]) + h * S
    F[2] = S
    F[3] = [ki * h * kp, ki * h, 0.0, 1.0]
    G = np.zeros((4, 4))
    G[0, 0] = G[1, 1] = G[2, 2] = 1.0
    G[:3, 3] = np.array([0.5 * h * h, h, 1.0]) * drive
    return F, G


@dataclass(frozen=True, eq=False)
class TrackingPrediction:
    """The predicted flight of a desired trajectory under the PX4 cascade.

    Attributes
    ----------
    t
        Control times, s, shape ``(F,)`` (step ``h``).
    error
        Tracked minus desired position of every drone, m, shape ``(F, N, 3)``.
    reference
        Desired positions at ``t``, m, shape ``(F, N, 3)``.
    velocity_setpoint, command
        Largest horizontal norm over the flight of the cascade's velocity set-point (m/s) and
        acceleration command (m/s^2), as the linear model has them.
    linear
        Whether no limit of the cascade acts (both above within ``v_max`` and ``a_max``): the
        prediction is then the flight.
    """

    t: np.ndarray
    error: np.ndarray
    reference: np.ndarray
    velocity_setpoint: float
    command: float
    linear: bool

    def at(self, t: np.ndarray) -> np.ndarray:
        """The error at times ``t`` (shape ``(T,)``, s), linearly interpolated, ``(T, N, 3)``."""
        t = np.asarray(t, float)
        flat = self.error.reshape(self.t.size, -1)
        return np.stack([np.interp(t, self.t, c) for c in flat.T], -1).reshape(
            (t.size,) + self.error.shape[1:])


def _markov(F: np.ndarray, G: np.ndarray, n: int) -> np.ndarray:
    """Impulse response of ``x' = F x + G w`` from rest: ``M[k] = F^(k-1) G``, ``M[0] = 0``.

    Shape ``(n, 4, 4)``. Built by doubling (``M[m+1:2m+1] = F^m M[1:m+1]``), a dozen batched
    products rather than ``n`` small ones.
    """
    M = np.zeros((max(n, 1), 4, 4))
    if n > 1:
        M[1] = G
    m, Fm = 1, F.copy()                               # M[1:m+1] filled, Fm = F^m
    while m + 1 < n:
        k = min(m, n - 1 - m)
        M[m + 1:m + 1 + k] = Fm @ M[1:1 + k]
        m, Fm = m + k, Fm @ Fm
    return M[:n]


def _filter(F: np.ndarray, G: np.ndarray, w: np.ndarray) -> np.ndarray:
    """State response of ``x' = F x + G w`` from rest; ``w`` shape ``(T, 4, C)`` -> ``(T, 4, C)``.

    The convolution of the inputs with the impulse response (:func:`_markov`; one sample of
    delay from input to state), by FFT: the recursion is a 4-state LTI filter, and the
    transform makes it a few vectorised products instead of a Python loop over ``T`` steps.
    """
    T = w.shape[0]
    M = _markov(F, G, T)
    size = 1 << int(np.ceil(np.log2(2 * T)))
    Mf = np.fft.rfft(M, size, axis=0)                 # (f, 4, 4)
    Wf = np.fft.rfft(w, size, axis=0)                 # (f, 4, C)
    return np.fft.irfft(Mf @ Wf, size, axis=0)[:T]


def predict_tracking(team: Team, plan: object, route: object, t_end: float, *,
                     gains: PX4Gains | None = None, dt: float = 0.01,
                     d_compensation: bool = True) -> TrackingPrediction:
    """The PX4-tracked error of ``plan`` around ``route``, predicted by the linear model.

    Parameters
    ----------
    team
        The team (geometry; ``v_max``, ``a_max`` are the cascade's limits, as in
        :meth:`planner.simulate.px4.PX4Cascade.for_team`).
    plan
        A :class:`planner.results.FormationPlan` (``sample(t)``).
    route
        The dog's route (``sample(t)``).
    t_end
        End of the flight, s (the flight starts at 0, on the reference).
    gains
        PX4 gains (PX4's defaults when omitted).
    dt
        Control step, s (:func:`planner.simulate.closed_loop.track` uses 0.01 s).
    d_compensation
        As :class:`planner.simulate.px4.PX4Cascade`'s (the feed-forward that cancels the D
        term on the plan; the default tracker's).

    Returns
    -------
    TrackingPrediction
    """
    g = gains if gains is not None else PX4Gains()
    if not isinstance(g, PX4Gains):
        raise ConfigError(f"expected PX4Gains, got {type(gains).__name__}", field="px4.gains")
    h = _number("tracking_error.dt", dt, positive=True, unit="s")
    t_end = _number("tracking_error.t_end", t_end, positive=True, unit="s")
    n = max(2, int(np.ceil(t_end / h - 1e-9)) + 1)
    t = h * np.arange(n)
    # one sample past the end: the last step's increments need it
    te = h * np.arange(n + 1)
    motion = team_motion(team, plan.sample(te), route.sample(te))
    P, V, A = motion.positions, motion.velocities, motion.accelerations      # (n+1, N, 3)
    w = np.stack([P[1:] - P[:-1] - h * V[:-1] - 0.5 * h * h * A[:-1],
                  V[1:] - V[:-1] - h * A[:-1], A[1:] - A[:-1], A[:-1]], 1)  # (n, 4, N, 3)
    N = P.shape[1]
    x = np.zeros((n, 4, N, 3))
    for axis, vertical in ((slice(0, 2), False), (slice(2, 3), True)):
        F, G = error_system(g, h, vertical, d_compensation)
        sub = w[:, :, :, axis].reshape(n, 4, -1)
        # strictly proper: the state at step k sees inputs up to k - 1 (x[0] = 0, on the
        # reference)
        x[:, :, :, axis] = _filter(F, G, sub).reshape(n, 4, N, -1)
    e_p, e_v = x[:, 0], x[:, 1]
    kp = np.array([g.mpc_xy_p, g.mpc_xy_p, g.mpc_z_p])
    kv = np.array([g.mpc_xy_vel_p_acc, g.mpc_xy_vel_p_acc, g.mpc_z_vel_p_acc])
    kd = np.array([g.mpc_xy_vel_d_acc, g.mpc_xy_vel_d_acc, g.mpc_z_vel_d_acc])
    v_sp = V[:-1] + kp * e_p
    # the command the cascade gives: a_ref - s, its feed-forward c a_ref (c = 1 + kd with
    # the compensation, which cancels the D term's kd a_ref)
    c = acceleration_scale(g, d_compensation)
    s = -kp * kv * e_p - kv * e_v - kd * x[:, 2] - x[:, 3] + (1.0 + kd - c) * A[:-1]
    u = A[:-1] - s
    vsp = float(np.max(np.hypot(v_sp[..., 0], v_sp[..., 1])))
    cmd = float(np.max(np.hypot(u[..., 0], u[..., 1])))
    v_next = float(np.max(np.hypot(V[:-1, :, 0] - e_v[..., 0] + h * u[..., 0],
                                   V[:-1, :, 1] - e_v[..., 1] + h * u[..., 1])))
    linear = vsp <= team.v_max and cmd <= team.a_max and v_next <= team.v_max
    return TrackingPrediction(t=t, error=-e_p, reference=P[:-1], velocity_setpoint=vsp,
                              command=cmd, linear=bool(linear))


def predicted_tracked(desired: object, prediction: TrackingPrediction) -> object:
    """A :class:`planner.simulate.closed_loop.TrackedTrajectory` of the predicted flight at the
    desired trajectory's sample times, for :func:`planner.verification.checks.verify`."""
    from planner.simulate.closed_loop import TrackedTrajectory

    t = np.asarray(desired.t, float)
    ref = np.asarray(desired.motion.positions)
    e = prediction.at(t)
    return TrackedTrajectory(t=t, positions=ref + e,
                             velocities=np.asarray(desired.motion.velocities),
                             accelerations=np.asarray(desired.motion.accelerations),
                             dog_position=np.asarray(desired.dog.position),
                             dog_heading=np.asarray(desired.dog.heading),
                             controller="px4-linear", step_times_s=np.zeros(0),
                             reference_positions=ref, dt=float(prediction.t[1] - prediction.t[0]),
                             stats={"linear": prediction.linear})


def error_bound(gains: PX4Gains | None = None, dt: float = 0.01, horizon_s: float = 60.0,
                vertical: bool = False, d_compensation: bool = True) -> np.ndarray:
    """A-priori bound: ``|e_p| <= sum_j gain[j] * max |w_j|`` along any trajectory, per axis.

    Returns
    -------
    Shape ``(4,)``: the l1 norms of the position error's impulse responses from ``w1``, ``w2``,
    ``w3`` and ``a_ref`` (dimensionless, s, s^2, s^2), over ``horizon_s``; the last is zero
    with ``d_compensation`` (the cascade's default feed-forward).
    """
    g = gains if gains is not None else PX4Gains()
    h = _number("tracking_error.dt", dt, positive=True, unit="s")
    F, G = error_system(g, h, vertical, d_compensation)
    n = int(np.ceil(horizon_s / h))
    # the l1 norm of e_p's response to a unit impulse on each input
    return np.abs(_markov(F, G, n + 1)[1:, 0, :]).sum(axis=0)
