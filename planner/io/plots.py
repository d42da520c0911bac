"""Figures of a plan, like the paper's (matplotlib, Agg backend, PNG).

Nothing in the core imports this module. Every function takes the objects the pipeline
produces (``desired`` from ``planner.pipeline.desired_trajectory``, ``tracked`` from
``planner.pipeline.track`` or ``None``) and returns a matplotlib ``Figure``;
:func:`write_figures` draws them all into a folder.

Figures (file names under ``plots/``):

``positions.png``
    x, y, z of every drone and the dog against time, desired dashed, tracked solid (the
    paper's Figs. 3-5 and 9-10).
``local_positions.png``
    The same in the dog's frame L (``c1`` along its heading), where the deformation shows
    without the walk (the paper's Figs. 9-10 of the mixed run).
``design.png``
    The planned design variables ``l2, l3`` against ``l_min`` and ``l0``, and ``theta2,
    theta3`` against their reference values (the NLP moves all four).
``jacobian.png``
    The elements of ``Q(t)`` (the paper's Fig. 6).
``eigenvalues.png``
    ``lambda1``, ``lambda2`` of ``U(t)`` against ``lambda_min`` (the paper's Fig. 7), with the
    tracked team's ``lambda2`` rebuilt from its positions.
``top_view.png``
    Obstacles cut at the flight altitude, the dog's route, the team's paths, and snapshots of
    the formation triangle with each drone's collision disk and the dog's enclosure disk.
``safety.png``
    Smallest clearance to obstacles, smallest separation between drones and the enclosure
    margin against time, each against its limit.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from planner.model.formation import (
    Team,
    enclosure_margin,
    jacobian,
    jacobian_from_positions,
    pairwise_separations,
    polar_decomposition,
    strain_eigenvalues,
)

__all__ = [
    "agent_colors",
    "snapshot_times",
    "clearance_series",
    "plot_positions",
    "plot_local_positions",
    "plot_design_variables",
    "plot_jacobian",
    "plot_eigenvalues",
    "plot_top_view",
    "top_view_size",
    "setup_top_view",
    "draw_formation",
    "plot_safety",
    "write_figures",
    "plot_scene",
    "write_scene_figure",
    "draw_footprint",
]

_DOG_COLOR = "black"
_DPI = 130


def _figure(figsize: tuple[float, float]) -> Figure:
    # A bare Figure renders through the Agg canvas on savefig: no pyplot, no global figure
    # registry, no backend switch, nothing to close.
    return Figure(figsize=figsize, layout="constrained")


def agent_colors(n: int) -> list[Any]:
    """One colour per drone ``q1..qN`` (matplotlib's tab10 cycle)."""
    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _tracked_parts(tracked: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    if tracked is None:
        return None
    return (np.asarray(tracked.t), np.asarray(tracked.positions),
            np.asarray(tracked.dog_position), np.asarray(tracked.dog_heading))


# ----------------------------------------------------------------------------------------------
# time series
# ----------------------------------------------------------------------------------------------
def plot_positions(team: Team, desired: Any, tracked: Any = None) -> Figure:
    """x, y, z in G against time: desired dashed, tracked solid, per drone and the dog."""
    fig = _figure((9, 8))
    axes = fig.subplots(3, 1, sharex=True)
    colors = agent_colors(team.n_agents)
    t = desired.t
    pos = desired.motion.positions
    dog = desired.dog.position
    tr = _tracked_parts(tracked)
    for k, (ax, axis) in enumerate(zip(axes, "xyz", strict=True)):
        for i, name in enumerate(team.agent_names):
            ax.plot(t, pos[:, i, k], "--", color=colors[i], lw=1.2, label=f"{name} desired")
            if tr is not None:
                ax.plot(tr[0], tr[1][:, i, k], "-", color=colors[i], lw=1.0, alpha=0.85,
                        label=f"{name} tracked")
        dog_k = dog[:, k] if k < 2 else np.zeros_like(t)
        ax.plot(t, dog_k, "--", color=_DOG_COLOR, lw=1.2, label="dog desired")
        if tr is not None:
            tr_dog = tr[2][:, k] if k < 2 else np.zeros_like(tr[0])
            ax.plot(tr[0], tr_dog, "-", color=_DOG_COLOR, lw=1.0, alpha=0.7,
                    label="dog as walked")
        ax.set_ylabel(f"{axis} [m]")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t [s]")
    axes[0].set_title("Positions in G: desired (dashed) and tracked (solid)")
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def _to_local(pos: np.ndarray, dog: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """``R(theta0)^T (p_i - d)``: positions in the dog's frame L, shape ``(T, N, 2)``."""
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    rel = pos[..., :2] - dog[:, None, :]
    return np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], -1)


def plot_local_positions(team: Team, desired: Any, tracked: Any = None) -> Figure:
    """Positions in the dog's frame L against time (the paper's Figs. 9-10 of the mixed run)."""
    fig = _figure((9, 6))
    axes = fig.subplots(2, 1, sharex=True)
    colors = agent_colors(team.n_agents)
    local = _to_local(desired.motion.positions, desired.dog.position, desired.dog.heading)
    tr = _tracked_parts(tracked)
    tr_local = None if tr is None else _to_local(tr[1], tr[2], tr[3])
    for k, (ax, axis) in enumerate(zip(axes, ("c1", "c2"), strict=True)):
        for i, name in enumerate(team.agent_names):
            ax.plot(desired.t, local[:, i, k], "--", color=colors[i], lw=1.2,
                    label=f"{name} desired")
            if tr_local is not None:
                ax.plot(tr[0], tr_local[:, i, k], "-", color=colors[i], lw=1.0, alpha=0.85,
                        label=f"{name} tracked")
        ax.set_ylabel(f"local {axis} position [m]")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t [s]")
    axes[0].set_title("Positions in the dog's frame L: desired (dashed) and tracked (solid)")
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def _q_and_polar(team: Team, desired: Any) -> tuple[np.ndarray, Any]:
    v = desired.formation.values
    Q = np.asarray(jacobian(team, v[:, 0], v[:, 1], v[:, 2], v[:, 3])).reshape(-1, 2, 2)
    return Q, polar_decomposition(Q)


def plot_design_variables(team: Team, desired: Any) -> Figure:
    """The planned ``l2, l3`` (against ``l_min`` and ``l0``) and ``theta2, theta3`` over time."""
    fig = _figure((8, 5.5))
    ax_l, ax_th = fig.subplots(2, 1, sharex=True)
    v = desired.formation.values
    ax_l.plot(desired.t, v[:, 0], "-", lw=1.6, color="tab:orange", label="$l_2$")
    ax_l.plot(desired.t, v[:, 1], "-", lw=1.6, color="tab:green", label="$l_3$")
    ax_l.axhline(team.l0, color="0.3", ls="--", lw=1.0, label=f"$l_0$ = {team.l0:g} m")
    ax_l.axhline(team.l_min, color="r", ls=":", lw=1.2, label=f"$l_{{min}}$ = {team.l_min:g} m")
    ax_l.set_ylabel("length [m]")
    ax_th.plot(desired.t, np.degrees(v[:, 2]), "-", lw=1.6, color="tab:orange",
               label=r"$\theta_2$")
    ax_th.plot(desired.t, np.degrees(v[:, 3]), "-", lw=1.6, color="tab:green",
               label=r"$\theta_3$")
    for ref in (team.theta2_0, team.theta3_0):
        ax_th.axhline(np.degrees(ref), color="0.3", ls="--", lw=1.0)
    ax_th.set_ylabel("angle in L [deg]")
    ax_th.set_xlabel("time t [s]")
    ax_l.set_title(r"Design variables: $l_2, l_3$ and $\theta_2, \theta_3$ (dashed: reference)")
    for ax in (ax_l, ax_th):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return fig


def plot_jacobian(team: Team, desired: Any) -> Figure:
    """The four elements of the Jacobian ``Q(t)`` against time."""
    Q, _ = _q_and_polar(team, desired)
    fig = _figure((8, 4.2))
    ax = fig.subplots()
    for (r, c), style in zip(((0, 0), (0, 1), (1, 0), (1, 1)), ("-", "--", "-.", ":"),
                             strict=True):
        ax.plot(desired.t, Q[:, r, c], style, lw=1.6, label=f"$Q_{{{r + 1}{c + 1}}}$")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("element of Q [-]")
    ax.set_title("Elements of the Jacobian Q(t)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return fig


def plot_eigenvalues(team: Team, desired: Any, tracked: Any = None) -> Figure:
    """``lambda1``, ``lambda2`` of ``U(t)`` against ``lambda_min``."""
    _, pd = _q_and_polar(team, desired)
    fig = _figure((8, 4.2))
    ax = fig.subplots()
    ax.plot(desired.t, pd.lambda1, "-", lw=1.8, color="tab:blue", label=r"$\lambda_1$ planned")
    ax.plot(desired.t, pd.lambda2, "-", lw=1.8, color="tab:orange",
            label=r"$\lambda_2$ planned")
    tr = _tracked_parts(tracked)
    if tr is not None:
        lam2 = strain_eigenvalues(jacobian_from_positions(team, tr[1], tr[2], tr[3]))[1]
        ax.plot(tr[0], lam2, "-", lw=0.9, color="tab:red", alpha=0.8,
                label=r"$\lambda_2$ tracked (from positions)")
    ax.axhline(team.lambda_min, color="k", ls="--", lw=1.2,
               label=rf"$\lambda_{{min}}$ = {team.lambda_min:g}")
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("eigenvalue of U [-]")
    ax.set_title(r"Eigenvalues $\lambda_1 \geq \lambda_2$ of U(t) against $\lambda_{min}$")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return fig


# ----------------------------------------------------------------------------------------------
# obstacles and clearance
# ----------------------------------------------------------------------------------------------
def _footprint(scene: Any, z: float) -> Any:
    if scene is None or not hasattr(scene, "footprint"):
        return None
    geom = scene.footprint(z)
    return None if geom is None or geom.is_empty else geom


def _polygons(geom: Any) -> list[Any]:
    if geom is None:
        return []
    if geom.geom_type == "Polygon":
        return [geom]
    if hasattr(geom, "geoms"):
        return [p for g in geom.geoms for p in _polygons(g)]
    return []


def draw_footprint(ax: Any, geom: Any, **style: Any) -> None:
    """Fill the obstacle cross-section ``geom`` (shapely) on ``ax``; holes stay empty."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    kw = {"facecolor": "0.55", "edgecolor": "0.25", "lw": 0.6, "zorder": 1}
    kw.update(style)
    first = True
    for poly in _polygons(geom):
        rings = [np.asarray(poly.exterior.coords)] + [np.asarray(r.coords)
                                                      for r in poly.interiors]
        verts = np.concatenate(rings)
        codes = np.concatenate([[MplPath.MOVETO] + [MplPath.LINETO] * (len(r) - 2)
                                + [MplPath.CLOSEPOLY] for r in rings])
        ax.add_patch(PathPatch(MplPath(verts, codes), label="obstacles" if first else None,
                               **kw))
        first = False


def clearance_series(scenario: Any, t: np.ndarray, positions: np.ndarray,
                     stride: int = 1) -> tuple[np.ndarray, np.ndarray] | None:
    """Smallest horizontal clearance of any drone's sphere to the obstacles against time.

    Measured in the plane of each drone's altitude with shapely against
    ``scene.footprint(z)`` (the figure's view; the verdict in ``report.json`` comes from the
    3-D FCL checks of ``planner.verification.checks``). Negative inside an obstacle.

    Parameters
    ----------
    t
        Shape ``(T,)``, s.
    positions
        Shape ``(T, N, 3)``, m.
    stride
        Use every ``stride``-th sample.

    Returns
    -------
    ``(t_used (T',), clearance (T',))`` in s and m, or ``None`` without obstacles.
    """
    import shapely

    scene = scenario.scene
    z = float(np.median(positions[:, :, 2]))
    geom = _footprint(scene, z)
    if geom is None:
        return None
    shapely.prepare(geom)
    t_used = t[::stride]
    p = positions[::stride]
    pts = shapely.points(p[..., 0].ravel(), p[..., 1].ravel())
    dist = shapely.distance(geom, pts)
    inside = shapely.contains(geom, pts)
    if np.any(inside):
        dist[inside] = -shapely.distance(geom.boundary, pts[inside])
    r = scenario.team.r_drone
    return t_used, dist.reshape(p.shape[0], p.shape[1]).min(axis=1) - r


def _violations(report: Any, kinds: Sequence[str]) -> list[dict[str, Any]]:
    if not isinstance(report, dict):
        return []
    return [v for v in report.get("violations", []) or []
            if isinstance(v, dict) and v.get("kind") in kinds]


def plot_safety(scenario: Any, desired: Any, tracked: Any = None,
                report: dict[str, Any] | None = None) -> Figure:
    """Clearance, separation and enclosure margin against time, each against its limit.

    Parameters
    ----------
    report
        The ``report.json`` content; its violations of each kind are shaded on their panel.
    """
    team = scenario.team
    fig = _figure((9, 8))
    axes = fig.subplots(3, 1, sharex=True)
    series = [("desired", "--", desired.t, desired.motion.positions, desired.dog.position)]
    tr = _tracked_parts(tracked)
    if tr is not None:
        series.append(("tracked", "-", tr[0], tr[1], tr[2]))
    has_obstacles = False
    for label, style, t, pos, dog in series:
        # Clearance needs a geometric query per drone and sample; 0.1 s resolves the figure.
        stride = max(1, int(round(0.1 / max(float(np.median(np.diff(t))), 1e-6))))
        c = clearance_series(scenario, t, pos, stride=stride)
        if c is not None:
            has_obstacles = True
            axes[0].plot(c[0], c[1], style, lw=1.3, label=f"{label}")
        d, _ = pairwise_separations(pos)
        axes[1].plot(t, d.min(axis=1), style, lw=1.3, label=f"{label}")
        axes[2].plot(t, enclosure_margin(pos, dog), style, lw=1.3, label=f"{label}")
    if has_obstacles:
        axes[0].axhline(team.clearance, color="r", ls=":", lw=1.3,
                        label=f"required clearance {team.clearance:g} m")
    else:
        axes[0].text(0.5, 0.5, "free space: no obstacles", ha="center", va="center",
                     transform=axes[0].transAxes, color="0.4")
    axes[1].axhline(team.d_sep, color="r", ls=":", lw=1.3, label=f"d_sep = {team.d_sep:.3f} m")
    axes[2].axhline(team.r_dog, color="r", ls=":", lw=1.3, label=f"r_dog = {team.r_dog:g} m")
    for ax, kinds in zip(axes, (("clearance",), ("separation",), ("enclosure",)),
                         strict=True):
        for k, v in enumerate(_violations(report, kinds)):
            ax.axvspan(v["t_start"], max(v["t_end"], v["t_start"] + 0.05), color="r",
                       alpha=0.15, lw=0, label="violation (verifier)" if k == 0 else None)
    axes[0].set_ylabel("clearance [m]")
    axes[1].set_ylabel("min separation [m]")
    axes[2].set_ylabel("enclosure margin [m]")
    axes[0].set_title("Smallest drone-obstacle clearance (at flight altitude), drone-drone "
                      "separation and dog enclosure margin", fontsize=10)
    axes[-1].set_xlabel("time t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    return fig


# ----------------------------------------------------------------------------------------------
# top view
# ----------------------------------------------------------------------------------------------
def snapshot_times(scenario: Any, desired: Any, count: int = 6) -> np.ndarray:
    """Times for formation snapshots: evenly spaced, one moved to the most deformed moment.

    The interior time nearest to the smallest ``lambda2`` is replaced by it, so the snapshot
    of the tightest shape is shown without crowding its neighbours.

    Returns
    -------
    Sorted times, s, shape ``(K,)`` with ``2 <= K <= count``: fewer when the dog walks less
    than ``1.5 l0`` between evenly spaced snapshots.
    """
    t = desired.t
    # Snapshots about 1.5 l0 apart along the dog's path at most, so they do not pile up on a
    # short walk (the paper's hardware run moves the dog 1 m).
    walked = float(np.sum(np.linalg.norm(np.diff(desired.dog.position, axis=0), axis=1)))
    count = int(np.clip(walked / (1.5 * scenario.team.l0), 1, max(count, 2) - 1)) + 1
    times = np.linspace(t[0], t[-1], count)
    _, pd = _q_and_polar(scenario.team, desired)
    tightest = float(t[int(np.argmin(pd.lambda2))])
    if times.size > 2:
        k = 1 + int(np.argmin(np.abs(times[1:-1] - tightest)))
        times[k] = tightest
    return np.unique(times)


def _at(t: np.ndarray, t_ref: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (shape ``(T_ref, k)``) interpolated to times ``t``, shape ``(T, k)``."""
    return np.stack([np.interp(t, t_ref, values[:, j]) for j in range(values.shape[1])], -1)


def _index_at(t: np.ndarray, when: float) -> int:
    return int(np.clip(np.searchsorted(t, when), 0, t.size - 1))


def draw_formation(ax: Any, team: Team, positions: np.ndarray, dog: np.ndarray,
                   colors: Sequence[Any], *, alpha: float = 1.0, label: bool = False,
                   text: str | None = None) -> list[Any]:
    """One formation snapshot: triangle of agents 1-3, drone disks, the dog's enclosure disk.

    Parameters
    ----------
    positions
        Shape ``(N, 2|3)``, m.
    dog
        Shape ``(2,)``, m.

    Returns
    -------
    The artists added.
    """
    artists = [ax.add_patch(Polygon(positions[:3, :2], closed=True, fill=False,
                                    edgecolor="tab:purple", lw=1.2, alpha=alpha,
                                    label="formation triangle" if label else None, zorder=4,
                                    gid="formation-triangle"))]
    for i, p in enumerate(positions):
        artists.append(ax.add_patch(Circle(p[:2], team.r_drone, facecolor=colors[i],
                                           edgecolor="none", alpha=0.35 * alpha, zorder=3,
                                           label=("drone disk r_drone" if label and i == 0
                                                  else None))))
    artists.append(ax.add_patch(Circle(dog, team.r_dog, facecolor="none",
                                       edgecolor=_DOG_COLOR, lw=1.0, alpha=alpha, zorder=4,
                                       label="dog enclosure disk r_dog" if label else None)))
    artists.append(ax.plot(*dog, "o", color=_DOG_COLOR, ms=3, alpha=alpha, zorder=5)[0])
    if text:
        artists.append(ax.text(dog[0], dog[1] - team.r_dog - 0.05, text, ha="center",
                               va="top", fontsize=7, color="0.2", zorder=6))
    return artists


def _extent_of(points: np.ndarray, pad: float) -> tuple[float, float, float, float]:
    x0, y0 = points.min(axis=0) - pad
    x1, y1 = points.max(axis=0) + pad
    return float(x0), float(x1), float(y0), float(y1)


def _extent(scenario: Any, desired: Any, tracked: Any) -> tuple[float, float, float, float]:
    pts = [desired.motion.positions[..., :2].reshape(-1, 2), desired.dog.position]
    if tracked is not None:
        pts.append(np.asarray(tracked.positions)[..., :2].reshape(-1, 2))
    return _extent_of(np.concatenate(pts), scenario.team.r_drone + 0.75)


def _setup_axes(ax: Any, scenario: Any, z: float,
                extent: tuple[float, float, float, float]) -> None:
    draw_footprint(ax, _footprint(scenario.scene, z))
    bounds = getattr(scenario.scene, "bounds", None) if scenario.scene is not None else None
    if bounds is not None:
        lo, hi = _bounds_xy(bounds)
        if lo is not None:
            ax.add_patch(Polygon([(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]),
                                  (lo[0], hi[1])], closed=True, fill=False, ls="--",
                                 edgecolor="0.4", lw=0.8, label="flight volume"))
    x0, x1, y0, y1 = extent
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.25)


def setup_top_view(ax: Any, scenario: Any, desired: Any, tracked: Any = None) -> None:
    """Axes, obstacles (cut at the flight altitude) and the flight volume of a top view."""
    z = float(np.median(desired.motion.positions[:, :, 2]))
    _setup_axes(ax, scenario, z, _extent(scenario, desired, tracked))


def plot_scene(scenario: Any, report: dict[str, Any] | None = None) -> Figure:
    """Top view of the task alone, for a run that produced no trajectory.

    Obstacles at the team's altitude, the dog's route, the team's reference triangle at the
    start, and the passages the planner measured (``report["plan"]["stats"]["passages"]``)
    with their widths, the impassable ones in red.
    """
    team = scenario.team
    t = np.linspace(0.0, float(scenario.route.duration), 400)
    dog = scenario.route.sample(t)
    extent = _extent_of(dog.position, team.l1_0 + team.r_drone + 0.5)
    x0, x1, y0, y1 = extent
    aspect = (y1 - y0) / max(x1 - x0, 1e-6)
    width = 12.0 if aspect < 1.0 else 9.0
    fig = _figure((width, float(np.clip((width - 2.5) * aspect + 1.2, 3.0, 10.0))))
    ax = fig.subplots()
    _setup_axes(ax, scenario, team.z_d, extent)
    ax.plot(dog.position[:, 0], dog.position[:, 1], "-", color=_DOG_COLOR, lw=1.6,
            label="dog route", zorder=2)
    c, s = np.cos(dog.heading[0]), np.sin(dog.heading[0])
    ref = team.reference_positions()
    start = dog.position[0] + ref @ np.array([[c, s], [-s, c]])
    draw_formation(ax, team, start, dog.position[0], agent_colors(team.n_agents), label=True,
                   text="reference shape at t = 0")
    passages = (((report or {}).get("plan") or {}).get("stats") or {}).get("passages") or []
    labelled: set[str] = set()
    for p in passages:
        ok = bool(p.get("passable", True))
        label = "passable passage" if ok else "impassable passage"
        ax.plot(p["x"], p["y"], marker="o" if ok else "X", ms=9, ls="none", zorder=7,
                color="tab:green" if ok else "tab:red",
                label=None if label in labelled else label)
        labelled.add(label)
        ax.annotate(f"{p['width_m']:.2f} m (needs {p['required_m']:.2f})", (p["x"], p["y"]),
                    xytext=(6, 6), textcoords="offset points", fontsize=8,
                    color="tab:green" if ok else "tab:red", zorder=8)
    status = (report or {}).get("status", "")
    ax.set_title(f"{scenario.name}: no trajectory ({status})" if status else scenario.name)
    reason = (report or {}).get("reason")
    if reason:
        fig.suptitle(reason, fontsize=9, color="tab:red", wrap=True)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def write_scene_figure(folder: str | os.PathLike, scenario: Any,
                       report: dict[str, Any] | None = None) -> list[Path]:
    """Draw :func:`plot_scene` to ``folder/top_view.png``; returns the file written."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "top_view.png"
    plot_scene(scenario, report).savefig(path, dpi=_DPI, bbox_inches="tight")
    return [path]


def _bounds_xy(bounds: Any) -> tuple[Any, Any]:
    for lo_name, hi_name in (("min", "max"), ("lower", "upper"), ("lo", "hi")):
        lo, hi = getattr(bounds, lo_name, None), getattr(bounds, hi_name, None)
        if lo is not None and hi is not None:
            return np.asarray(lo, float)[:2], np.asarray(hi, float)[:2]
    arr = np.asarray(bounds, dtype=float) if not hasattr(bounds, "__dict__") else None
    if arr is not None and arr.shape == (2, 3):
        return arr[0, :2], arr[1, :2]
    return None, None


def top_view_size(scenario: Any, desired: Any, tracked: Any = None,
                  legend_in: float = 2.5) -> tuple[float, float]:
    """Figure size, inches, that fits the scene's aspect with equal axes and a side legend."""
    x0, x1, y0, y1 = _extent(scenario, desired, tracked)
    aspect = (y1 - y0) / max(x1 - x0, 1e-6)
    width = 12.0 if aspect < 1.0 else 9.0
    return width, float(np.clip((width - legend_in) * aspect + 1.2, 3.0, 10.0))


def plot_top_view(scenario: Any, desired: Any, tracked: Any = None,
                  times: Sequence[float] | None = None,
                  report: dict[str, Any] | None = None) -> Figure:
    """Top view: obstacles, the dog's route, the team's paths, formation snapshots.

    Parameters
    ----------
    times
        Snapshot times, s; default :func:`snapshot_times`.
    report
        The ``report.json`` content: the place of the narrowest clearance is marked, and
        every violation's worst place.
    """
    team = scenario.team
    colors = agent_colors(team.n_agents)
    fig = _figure(top_view_size(scenario, desired, tracked))
    ax = fig.subplots()
    setup_top_view(ax, scenario, desired, tracked)
    ax.plot(desired.dog.position[:, 0], desired.dog.position[:, 1], "-", color=_DOG_COLOR,
            lw=1.6, label="dog route", zorder=2)
    tr = _tracked_parts(tracked)
    if tr is not None and not np.allclose(_at(tr[0], desired.t, desired.dog.position), tr[2],
                                          atol=1e-6):
        ax.plot(tr[2][:, 0], tr[2][:, 1], "-", color="0.45", lw=1.2, zorder=2,
                label="dog as walked")
    for i, name in enumerate(team.agent_names):
        p = desired.motion.positions[:, i]
        ax.plot(p[:, 0], p[:, 1], "--", color=colors[i], lw=1.0, zorder=2,
                label=f"{name} desired")
        if tr is not None:
            ax.plot(tr[1][:, i, 0], tr[1][:, i, 1], "-", color=colors[i], lw=0.9, alpha=0.8,
                    zorder=2, label=f"{name} tracked")
    times = snapshot_times(scenario, desired) if times is None else np.asarray(times, float)
    for k, when in enumerate(times):
        j = _index_at(desired.t, float(when))
        draw_formation(ax, team, desired.motion.positions[j], desired.dog.position[j], colors,
                       label=(k == 0), text=f"t = {desired.t[j]:.1f} s")
    where = ((report or {}).get("verification") or {}).get("where", {}) if isinstance(
        report, dict) else {}
    if where.get("clearance"):
        x, y = where["clearance"]["position"][:2]
        ax.plot(x, y, marker="x", color="tab:red", ms=9, mew=2, ls="none", zorder=7,
                label=f"narrowest clearance {where['clearance']['value']:.3f} m")
    bad = _violations(report, ("clearance", "separation", "enclosure", "lambda2", "geofence"))
    if bad:
        xy = np.array([v["position"][:2] for v in bad])
        ax.plot(xy[:, 0], xy[:, 1], marker="o", mfc="none", mec="red", ms=12, mew=1.5,
                ls="none", zorder=7, label="violation (worst place)")
    ax.set_title(f"Top view of {scenario.name}: route, paths and formation snapshots")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


# ----------------------------------------------------------------------------------------------
# all of them
# ----------------------------------------------------------------------------------------------
def write_figures(folder: str | os.PathLike, scenario: Any, desired: Any, tracked: Any = None,
                  report: Any = None) -> list[Path]:
    """Draw every figure into ``folder`` as PNG.

    Parameters
    ----------
    scenario
        The planned scenario (``team``, ``scene``, ``name``).
    desired, tracked
        The desired motion and the tracked motion (or ``None``).
    report
        The ``report.json`` content (or ``None``): an unverified plan is titled so, and the
        verifier's violations and narrowest place are marked.

    Returns
    -------
    The files written, in a fixed order.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    team = scenario.team
    figures = {
        "positions.png": lambda: plot_positions(team, desired, tracked),
        "local_positions.png": lambda: plot_local_positions(team, desired, tracked),
        "design.png": lambda: plot_design_variables(team, desired),
        "jacobian.png": lambda: plot_jacobian(team, desired),
        "eigenvalues.png": lambda: plot_eigenvalues(team, desired, tracked),
        "top_view.png": lambda: plot_top_view(scenario, desired, tracked, report=report),
        "safety.png": lambda: plot_safety(scenario, desired, tracked, report=report),
    }
    written = []
    for name, make in figures.items():
        fig = make()
        if report is not None and isinstance(report, dict) and report.get("status") != "ok":
            fig.suptitle(f"NOT VERIFIED (status {report.get('status')})", color="r",
                         fontsize=10)
        # "tight" keeps legends placed beside equal-aspect axes inside the image.
        fig.savefig(folder / name, dpi=_DPI, bbox_inches="tight")
        written.append(folder / name)
    return written
