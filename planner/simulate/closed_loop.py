"""Fly a desired trajectory in simulation: double-integrator drones under a PX4-style cascade
or an OSQP linear MPC, with seeded disturbances.

This module is the loop: :func:`track` steps a :class:`planner.simulate.drones.DroneModel`
under a :class:`planner.simulate.drones.Controller` (:mod:`planner.simulate.px4`,
:mod:`planner.simulate.osqp_tracker` or your own, as in Gymnasium and do-mpc) with the
disturbances of :mod:`planner.simulate.disturbances`; :func:`check_plugins` checks your own
parts before a long run.

Units: SI throughout, positions in the global frame G (ENU, z up).

Example::

    from environments.registry import make
    from planner.model.smoothing import desired_trajectory
    from planner.simulate.closed_loop import track
    from planner.simulate.disturbances import Disturbances
    from planner.verification.checks import verify

    sc = make("paper-mixed-v0")
    desired = desired_trajectory(sc.team, sc.baseline, sc.route)
    tracked = track(desired, sc.team, "mpc", Disturbances.lab(seed=1))
    report = verify(sc.team, sc.scene, desired, tracked)
"""

from __future__ import annotations

import inspect
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.errors import ConfigError, SolverError
from planner.model.formation import Team, team_motion
from planner.simulate.disturbances import Disturbances
from planner.simulate.dog import DeviatedRoute, PlannedDog
from planner.simulate.drones import DoubleIntegrator, DroneState, ReferenceWindow
from planner.simulate.px4 import PX4Cascade
from planner.validation import number as _number

__all__ = ["TrackedTrajectory", "track", "walk_dog", "check_plugins"]


@dataclass(frozen=True, eq=False)
class TrackedTrajectory:
    """The simulated flight, at the desired trajectory's sample times.

    Attributes
    ----------
    t
        Sample times, s, shape ``(T,)`` (those of the desired trajectory).
    positions, velocities, accelerations
        True (not measured) motion of every drone, shape ``(T, N, 3)``; m, m/s, m/s^2, in G.
    dog_position
        The dog as flown, m, shape ``(T, 2)``.
    dog_heading
        Its heading, rad, shape ``(T,)``.
    controller
        Name of the controller (``px4``, ``mpc`` or the plugged-in one's ``name``).
    step_times_s
        Wall time of every controller call, s, shape ``(C,)``.
    reference_positions
        The reference the drones were asked to follow (the plan around the dog as flown),
        shape ``(T, N, 3)``; equal to the desired positions when the dog walks as planned.
    dt
        Integration step used, s.
    stats
        Controller statistics (e.g. OSQP solves, fallbacks, iterations), JSON-serialisable.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    dog_position: np.ndarray
    dog_heading: np.ndarray
    controller: str
    step_times_s: np.ndarray
    reference_positions: np.ndarray | None = None
    dt: float = 0.01
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def tracking_error(self) -> np.ndarray:
        """Distance of each drone from its reference, m, shape ``(T, N)``."""
        ref = self.reference_positions
        if ref is None:
            raise ConfigError("this tracked trajectory has no reference positions",
                              field="tracked.reference_positions")
        return np.linalg.norm(self.positions - ref, axis=-1)


def _make_controller(controller: Any, team: Team) -> Any:
    if isinstance(controller, str):
        if controller == "px4":
            return PX4Cascade.for_team(team)
        if controller == "mpc":
            # OSQP and its code generator load only for the runs that track with it
            from planner.simulate.osqp_tracker import OSQPTracker

            return OSQPTracker.for_team(team)
        raise ConfigError(f"unknown controller '{controller}', expected px4 or mpc (or a "
                          "Controller instance)", field="tracker")
    if not (callable(getattr(controller, "command", None))
            and callable(getattr(controller, "reset", None))):
        raise ConfigError(f"{type(controller).__name__} is not a Controller (needs reset() and "
                          "command(t, state, reference))", field="tracker")
    return controller


def _accepts_disturbance(model: Any) -> bool:
    """Whether ``model.step`` takes a third (disturbance) argument."""
    try:
        sig = inspect.signature(model.step)
    except (TypeError, ValueError, AttributeError):
        return True
    params = list(sig.parameters.values())
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        return True
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 3


def check_plugins(*, model: Any = None, controller: Any = None, n_agents: int = 3,
                  dt: float = 0.01) -> None:
    """Check a user's :class:`DroneModel` and/or :class:`Controller` before a long run.

    Like Gymnasium's environment checker: the model is reset to a hover of ``n_agents``
    drones and stepped; the controller is reset and asked for a command towards a reference
    1 m away. Shapes must be ``(N, 3)`` and every number finite.

    Raises
    ------
    ConfigError
        Naming the plug-in and what is wrong.
    """
    p0 = np.column_stack([np.arange(n_agents, dtype=float), np.zeros(n_agents),
                          np.full(n_agents, 1.5)])
    hover = DroneState(p0, np.zeros_like(p0), np.zeros_like(p0))

    def ok(arr: Any, what: str, field_name: str) -> None:
        a = np.asarray(arr, dtype=float) if arr is not None else None
        if a is None or a.shape != (n_agents, 3):
            shape = None if a is None else a.shape
            raise ConfigError(f"{what} has shape {shape}, expected ({n_agents}, 3)",
                              field=field_name)
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{what} is not finite", field=field_name)

    if model is not None:
        name = type(model).__name__
        for attr in ("reset", "step"):
            if not callable(getattr(model, attr, None)):
                raise ConfigError(f"{name} has no {attr}() (a DroneModel needs reset(state), "
                                  "step(command, dt[, disturbance]) and state)", field="model")
        model.reset(hover)
        cmd = np.zeros((n_agents, 3))
        s = model.step(cmd, dt, np.zeros_like(cmd)) if _accepts_disturbance(model) \
            else model.step(cmd, dt)
        for label, st in (("step()", s), ("state", model.state)):
            for f in ("positions", "velocities", "accelerations"):
                ok(getattr(st, f, None), f"{name}.{label}.{f}", "model")
    if controller is not None:
        ctrl = _make_controller(controller, Team())
        name = type(ctrl).__name__
        ctrl.reset()
        ref_p = (p0 + np.array([1.0, 0.0, 0.0]))[None]
        window = ReferenceWindow(np.array([0.0]), ref_p, np.zeros_like(ref_p),
                                 np.zeros_like(ref_p))
        u = ctrl.command(0.0, hover, window)
        ok(u, f"{name}.command()", "tracker")
        if not np.all(np.asarray(u, float)[:, 0] > 0.0):
            raise ConfigError(f"{name}.command() does not accelerate towards a reference 1 m "
                              "ahead in +x", field="tracker")


def _resamplers(desired: Any) -> tuple[Any, Any]:
    """``(dog_at, formation_at)`` of a desired trajectory, also for look-alikes without them
    (anything with ``t``, ``dog`` and ``formation``): then interpolated from the samples."""
    from planner.model.smoothing import DesiredTrajectory

    if all(callable(getattr(desired, name, None)) for name in ("dog_at", "formation_at")):
        return desired.dog_at, desired.formation_at
    try:
        proxy = DesiredTrajectory(t=np.asarray(desired.t, float), dog=desired.dog,
                                  formation=desired.formation, motion=desired.motion)
    except AttributeError as exc:
        raise ConfigError(f"not a desired trajectory ({exc})", field="desired") from None
    return proxy.dog_at, proxy.formation_at


def track(desired: Any, team: Team, controller: Any = "px4", disturbances: Disturbances | None
          = None, dt: float = 0.01, seed: int = 0, *, model: Any = None) -> TrackedTrajectory:
    """Fly ``desired`` with simulated drones and return what they did.

    Parameters
    ----------
    desired
        A :class:`planner.model.smoothing.DesiredTrajectory`.
    team
        The team (limits and geometry).
    controller
        ``"px4"`` (:class:`PX4Cascade` with the team's limits), ``"mpc"``
        (:class:`planner.simulate.osqp_tracker.OSQPTracker`) or any :class:`Controller`.
    disturbances
        Seeded wind, measurement noise, delay and the dog's deviation; ``None`` for none.
    dt
        Largest integration step, s; the step actually used divides the spacing of the
        desired samples (so results come out at exactly those times).
    seed
        Seed of the random draws when ``disturbances.seed`` is ``None``.
    model
        A :class:`DroneModel`; default :meth:`DoubleIntegrator.for_team` (the team's limits,
        no lag).

    Returns
    -------
    TrackedTrajectory
        At the desired trajectory's sample times. The drones start on the reference (its
        position, velocity and acceleration at ``t = 0``).

    Raises
    ------
    ConfigError
        Unknown controller, bad ``dt``.
    SolverError
        The simulation diverged (non-finite state).
    """
    dt = _number("track.dt", dt, positive=True)
    ctrl = _make_controller(controller, team)
    dist = disturbances if disturbances is not None else Disturbances()
    if not isinstance(dist, Disturbances):
        raise ConfigError(f"expected Disturbances or None, got {type(disturbances).__name__}",
                          field="track.disturbances")
    rng = np.random.default_rng(dist.seed if dist.seed is not None else seed)
    t_out = np.asarray(desired.t, dtype=float)
    n = int(desired.motion.positions.shape[1])
    if t_out.size < 2:
        raise ConfigError("the desired trajectory needs at least 2 samples", field="desired.t")
    if n != team.n_agents:
        raise ConfigError(f"the desired trajectory has {n} drones, the team {team.n_agents}",
                          field="desired.motion")
    grid = _Grid.for_outputs(t_out, dt, float(getattr(ctrl, "horizon_s", 0.0) or 0.0))

    # the dog as flown and the reference around it
    dog_at, formation_at = _resamplers(desired)
    if dist.dog is not None:
        route = getattr(desired, "route", None)
        nominal = route if route is not None else PlannedDog(dog_at, float(t_out[-1]))
        dog = _walk(dist, _nominal_of(nominal, dist), rng).sample(grid.t_ext)
    else:
        dog = dog_at(grid.t_ext)
    ref = team_motion(team, formation_at(grid.t_ext), dog)
    wind = dist.wind(rng, grid.t_fine, n)
    shape = (grid.t_fine.size, n, 3)
    noise_p = (rng.normal(0.0, dist.position_noise_m, size=shape)
               if dist.position_noise_m > 0.0 else None)
    noise_v = (rng.normal(0.0, dist.velocity_noise_mps, size=shape)
               if dist.velocity_noise_mps > 0.0 else None)

    mdl = model if model is not None else DoubleIntegrator.for_team(team)
    takes_wind = _accepts_disturbance(mdl)
    if not takes_wind and np.any(wind):
        raise ConfigError(f"{type(mdl).__name__}.step(command, dt) takes no disturbance, but "
                          "the disturbances include wind", field="track.model")
    P, V, A, step_times = _fly(mdl, ctrl, grid, ref, wind if takes_wind else None,
                               noise_p, noise_v, dist.delay_steps)
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(V))):
        raise SolverError("the simulated flight diverged (non-finite drone state)")
    Po, Vo, Ao, Ro, dpos, dhead = (grid.at_outputs(y, t_out) for y in (
        P, V, A, ref.positions, dog.position, dog.heading))
    return TrackedTrajectory(t=t_out, positions=Po, velocities=Vo, accelerations=Ao,
                             dog_position=dpos, dog_heading=dhead,
                             controller=str(getattr(ctrl, "name", type(ctrl).__name__)),
                             step_times_s=np.asarray(step_times), reference_positions=Ro,
                             dt=grid.h, stats=_controller_stats(ctrl))


def walk_dog(nominal: Any, disturbances: Disturbances | None, seed: int = 0) -> Any:
    """The dog as :func:`track` walks it: ``nominal`` under ``disturbances.dog``, drawn from
    the same seeded numbers (so a planner that closes its loop on the dog, the tracker and
    the verification all see one walk).

    Parameters
    ----------
    nominal
        The planned route (a :class:`environments.routes.DogTrajectory`).
    disturbances
        The flight's disturbances; ``None`` or without a dog: the dog walks as planned.
    seed
        The seed :func:`track` is given (used when ``disturbances.seed`` is ``None``).

    Returns
    -------
    planner.simulate.dog.DeviatedRoute or None
        ``None`` when the disturbances do not move the dog.
    """
    if disturbances is None or disturbances.dog is None:
        return None
    rng = np.random.default_rng(disturbances.seed if disturbances.seed is not None else seed)
    return _walk(disturbances, _nominal_of(nominal, disturbances), rng)


def _nominal_of(route: Any, dist: Disturbances) -> Any:
    """The planned route under ``route``: a route already walked by ``dist.dog`` (a plan made
    in closed loop around the dog as walked, :func:`walk_dog`) is walked again from its
    nominal, drawing the same numbers, rather than deviated twice."""
    walked = isinstance(route, DeviatedRoute) and route.deviation == dist.dog
    return route.nominal if walked else route


def _walk(dist: Disturbances, nominal: Any, rng: np.random.Generator) -> Any:
    """``nominal`` walked by ``dist.dog``; draws from ``rng`` unless the deviation has its
    own seed (a wave draws nothing and has none)."""
    own_seed = getattr(dist.dog, "seed", None)
    dog_rng = np.random.default_rng(own_seed) if own_seed is not None else rng
    return dist.dog.walk(nominal, dog_rng)


@dataclass(frozen=True, eq=False)
class _Grid:
    """The integration grid of one flight.

    Attributes
    ----------
    h
        Integration step, s.
    t_fine
        Simulated times, s, shape ``(F,)``.
    t_ext
        ``t_fine`` continued by the controller's preview, s, shape ``(F + n_pre,)``.
    n_pre
        Samples of reference a controller call sees.
    out_idx
        Indices of the output times in ``t_fine`` (``None``: outputs are interpolated).
    """

    h: float
    t_fine: np.ndarray
    t_ext: np.ndarray
    n_pre: int
    out_idx: np.ndarray | None

    @classmethod
    def for_outputs(cls, t_out: np.ndarray, dt: float, horizon_s: float) -> _Grid:
        """Subdivide each output interval so outputs land on grid points (when uniform)."""
        gaps = np.diff(t_out)
        if np.allclose(gaps, gaps[0], rtol=1e-9, atol=1e-12):
            sub = max(1, int(math.ceil(gaps[0] / dt - 1e-9)))
            h = float(gaps[0]) / sub
            n_fine = (t_out.size - 1) * sub + 1
            out_idx = np.arange(t_out.size) * sub
        else:
            h = dt
            n_fine = int(math.ceil((t_out[-1] - t_out[0]) / h - 1e-9)) + 1
            out_idx = None
        n_pre = int(math.ceil(horizon_s / h - 1e-9)) + 1
        return cls(h=h, t_fine=t_out[0] + h * np.arange(n_fine),
                   t_ext=t_out[0] + h * np.arange(n_fine + n_pre), n_pre=n_pre, out_idx=out_idx)

    def at_outputs(self, y: np.ndarray, t_out: np.ndarray) -> np.ndarray:
        """Samples ``y`` (on ``t_fine`` or ``t_ext``, leading axis) at the output times."""
        if self.out_idx is not None:
            return y[self.out_idx]
        flat = y.reshape(y.shape[0], -1)
        return np.stack([np.interp(t_out, self.t_ext[:y.shape[0]], c) for c in flat.T],
                        -1).reshape((t_out.size,) + y.shape[1:])


def _fly(mdl: Any, ctrl: Any, grid: _Grid, ref: Any, wind: np.ndarray | None,
         noise_p: np.ndarray | None, noise_v: np.ndarray | None,
         delay_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """Step model and controller over the grid from the reference's first sample.

    Returns
    -------
    P, V, A
        True positions, velocities and accelerations, shape ``(F, N, 3)`` each.
    step_times
        Wall time of every controller call, s.
    """
    ref_p, ref_v, ref_a = ref.positions, ref.velocities, ref.accelerations
    n_fine, n_pre, h = grid.t_fine.size, grid.n_pre, grid.h
    start = DroneState(ref_p[0].copy(), ref_v[0].copy(), ref_a[0].copy())
    mdl.reset(start)
    ctrl.reset()
    period = getattr(ctrl, "period_s", None)
    every = 1 if not period else max(1, int(round(float(period) / h)))
    n = ref_p.shape[1]
    P, V, A = (np.empty((n_fine, n, 3)) for _ in range(3))
    P[0], V[0], A[0] = start.positions, start.velocities, start.accelerations
    step_times: list[float] = []
    # commands act delay_steps steps late; the queue starts on the reference's feed-forward
    queue: deque[np.ndarray] = deque([ref_a[0].copy()] * delay_steps)
    state = start
    cmd = ref_a[0].copy()
    for k in range(n_fine - 1):
        if k % every == 0:
            meas = state
            if noise_p is not None or noise_v is not None:
                meas = DroneState(
                    state.positions + (noise_p[k] if noise_p is not None else 0.0),
                    state.velocities + (noise_v[k] if noise_v is not None else 0.0),
                    state.accelerations)
            window = ReferenceWindow(grid.t_ext[k:k + n_pre], ref_p[k:k + n_pre],
                                     ref_v[k:k + n_pre], ref_a[k:k + n_pre])
            c0 = time.perf_counter()
            cmd = np.asarray(ctrl.command(float(grid.t_fine[k]), meas, window), dtype=float)
            step_times.append(time.perf_counter() - c0)
        if delay_steps:
            queue.append(cmd)
            applied = queue.popleft()
        else:
            applied = cmd
        state = mdl.step(applied, h, wind[k]) if wind is not None else mdl.step(applied, h)
        P[k + 1], V[k + 1], A[k + 1] = state.positions, state.velocities, state.accelerations
    return P, V, A, step_times


def _controller_stats(ctrl: Any) -> dict[str, Any]:
    """The controller's own statistics plus summaries of its iterations and OSQP times."""
    stats = dict(getattr(ctrl, "stats", {}) or {})
    iters = getattr(ctrl, "iterations", None)
    if iters:
        stats["iterations_median"] = float(np.median(iters))
        stats["iterations_max"] = int(np.max(iters))
    osqp_times = getattr(ctrl, "osqp_times_s", None)
    if osqp_times:
        stats["osqp_solve_time_median_s"] = float(np.median(osqp_times))
        stats["osqp_solve_time_p99_s"] = float(np.percentile(osqp_times, 99))
    return stats
