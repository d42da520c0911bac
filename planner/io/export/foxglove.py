"""A Foxglove recording of a plan: ``plan.mcap`` and a layout that opens it with no set-up.

Written with the Foxglove SDK (``foxglove-sdk``), whose MCAP writer and message schemas are the
ones the Foxglove app reads; nothing here encodes MCAP by hand. Times in the recording are plan
times (``t = 0`` at the epoch), ns.

Topics (``foxglove.*`` schemas, protobuf-encoded, except ``/formation`` which is JSON):

- ``/scene`` (``foxglove.SceneUpdate``, once at the start): every obstacle (boxes and cylinders as
  primitives, meshes and prisms as triangle lists, the rectangles of an occupancy grid as boxes),
  the flight volume as a wire box, and the desired and tracked paths as lines.
- ``/map`` (``foxglove.Grid``, once, only for a scene with an occupancy grid): the grid itself,
  field ``occupancy`` (0 free, 50 unknown, 100 occupied).
- ``/tf`` (``foxglove.FrameTransforms``, every sample): ``world`` -> ``dog`` (the dog's frame L),
  ``world`` -> ``q1`` ... ``qN`` (each drone, yawed with the dog's heading).
- ``/team`` (``foxglove.SceneUpdate``, every sample): the dog and the desired drones as spheres of
  radius ``r_dog`` and ``r_drone``, the tracked drones as smaller spheres, and the boundary
  triangle ``q1 q2 q3`` as a closed line.
- ``/formation`` (JSON, every sample): ``lambda1``, ``lambda2``, ``lambda_min``, ``clearance_m``
  (smallest clearance of a drone's sphere to the obstacles, FCL; absent without obstacles),
  ``separation_m`` (closest pair of drone centres), ``enclosure_margin_m``, each limit beside
  its series, and the design variables ``l2, l3, theta2, theta3, z_d``, ready for a Plot panel
  (``/formation.lambda2``).

``layout.json`` beside the recording is a Foxglove layout (import it with *Layout -> Import from
file*): a 3-D panel following ``world`` beside plots of lambda, clearance, separation and
enclosure margin against their limits.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import ConfigError
from planner.io.export._input import ExportTrajectory, as_export_trajectory

__all__ = ["FORMATION_TOPIC", "LAYOUT_FILE", "MCAP_FILE", "TOPICS", "export_foxglove",
           "formation_series", "foxglove_layout"]

#: The recording's file name inside the export folder.
MCAP_FILE = "plan.mcap"
#: The layout's file name inside the export folder.
LAYOUT_FILE = "layout.json"
#: The JSON topic of the scalar series.
FORMATION_TOPIC = "/formation"
#: Every topic and its schema name (``/map`` only with an occupancy grid).
TOPICS = {"/scene": "foxglove.SceneUpdate", "/map": "foxglove.Grid",
          "/tf": "foxglove.FrameTransforms", "/team": "foxglove.SceneUpdate",
          FORMATION_TOPIC: "planner.FormationSample"}

#: Scalar fields of ``/formation`` with their units (also the JSON schema's descriptions).
_SERIES = {"lambda1": "larger eigenvalue of the strain U, 1",
           "lambda2": "smaller eigenvalue of the strain U, 1",
           "lambda_min": "the team's lower limit of lambda2, 1",
           "clearance_m": "smallest gap between a drone's sphere and an obstacle, m",
           "clearance_limit_m": "the team's clearance, m",
           "separation_m": "closest pair of drone centres, m",
           "d_sep_m": "the team's separation limit, m",
           "enclosure_margin_m": "signed distance of the dog inside the boundary triangle, m",
           "r_dog_m": "the team's enclosure limit, m",
           "l2": "design variable l2, m", "l3": "design variable l3, m",
           "theta2": "design variable theta2, rad", "theta3": "design variable theta3, rad",
           "z_d": "formation altitude, m"}

_GREY = (0.55, 0.58, 0.62, 0.85)
_VOLUME = (0.2, 0.45, 0.9, 0.8)
_DOG = (0.85, 0.45, 0.1, 1.0)
_TRIANGLE = (0.1, 0.6, 0.3, 1.0)
_TRACKED = (0.15, 0.15, 0.15, 0.9)


def _drone_color(i: int, n: int) -> tuple[float, float, float, float]:
    import matplotlib

    r, g, b, _ = matplotlib.colormaps["tab10"](i % 10)
    return (float(r), float(g), float(b), 1.0)


def formation_series(traj: ExportTrajectory, team: Any, formation: Any,
                     scene: Any = None) -> dict[str, np.ndarray]:
    """The scalar series of ``/formation``, one value per sample of ``traj``.

    Parameters
    ----------
    traj
        The checked desired trajectory, ``T`` samples.
    team
        The :class:`planner.model.formation.Team` (limits, radii, the Jacobian).
    formation
        The :class:`planner.model.formation.FormationSample` at the same times.
    scene
        The scene; without it ``clearance_m`` is NaN.

    Returns
    -------
    Each key of the module's series list -> shape ``(T,)``.
    """
    from planner.io.outputs import FORMATION_COLUMNS, formation_table
    from planner.model.formation import pairwise_separations

    table = formation_table(team, formation, traj.positions, traj.dog_position)
    col = {name: table[:, k] for k, name in enumerate(FORMATION_COLUMNS)}
    T, N, _ = traj.positions.shape
    if scene is not None and scene.obstacles:
        gaps = scene.clearance(traj.positions.reshape(-1, 3), radius=team.r_drone)
        clearance = np.asarray(gaps, float).reshape(T, N).min(axis=1)
    else:
        clearance = np.full(T, np.nan)
    dist, _ = pairwise_separations(traj.positions)
    out = {"lambda1": col["lambda1"], "lambda2": col["lambda2"],
           "lambda_min": np.full(T, team.lambda_min), "clearance_m": clearance,
           "clearance_limit_m": np.full(T, team.clearance),
           "separation_m": np.asarray(dist, float).reshape(T, -1).min(axis=1),
           "d_sep_m": np.full(T, team.d_sep),
           "enclosure_margin_m": col["enclosure_margin"], "r_dog_m": np.full(T, team.r_dog)}
    out.update({k: col[k] for k in ("l2", "l3", "theta2", "theta3", "z_d")})
    return out


# ----------------------------------------------------------------------------------------------
# messages
# ----------------------------------------------------------------------------------------------
def _stamp(t: float) -> Any:
    from foxglove.messages import Timestamp

    ns = int(round(t * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _pose(xyz: Sequence[float], yaw: float = 0.0, quat: Sequence[float] | None = None) -> Any:
    from foxglove.messages import Pose, Quaternion, Vector3

    q = quat if quat is not None else (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))
    return Pose(position=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                       w=float(q[3])))


def _color(rgba: Sequence[float]) -> Any:
    from foxglove.messages import Color

    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _points(xyz: np.ndarray) -> list[Any]:
    from foxglove.messages import Point3

    return [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(xyz)]


def _triangles(mesh: Any) -> Any:
    from foxglove.messages import TriangleListPrimitive

    tri = np.asarray(mesh.triangles, float).reshape(-1, 3)
    return TriangleListPrimitive(pose=_pose((0, 0, 0)), points=_points(tri), color=_color(_GREY))


def _obstacle_entity(k: int, obs: Any, t0: float) -> Any:
    """One obstacle as a scene entity ``obstacle/<k>`` in ``world``."""
    from foxglove.messages import CubePrimitive, CylinderPrimitive, SceneEntity, Vector3

    cubes, cylinders, triangles = [], [], []
    kind = getattr(obs, "kind", "")
    if kind == "box":
        cubes.append(CubePrimitive(pose=_pose(obs.center, obs.yaw),
                                   size=Vector3(x=obs.size[0], y=obs.size[1], z=obs.size[2]),
                                   color=_color(_GREY)))
    elif kind == "cylinder":
        d = 2.0 * obs.radius
        cylinders.append(CylinderPrimitive(pose=_pose(obs.center),
                                           size=Vector3(x=d, y=d, z=obs.height),
                                           bottom_scale=1.0, top_scale=1.0, color=_color(_GREY)))
    elif kind == "occupancy_grid":
        ox, oy, yaw = obs.origin
        c, s = math.cos(yaw), math.sin(yaw)
        for x0, y0, x1, y1 in np.asarray(obs.rectangles, float):
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            cubes.append(CubePrimitive(
                pose=_pose((ox + c * cx - s * cy, oy + s * cx + c * cy, 0.5 * obs.height), yaw),
                size=Vector3(x=x1 - x0, y=y1 - y0, z=obs.height), color=_color(_GREY)))
    else:
        from planner.io.geometry import obstacle_mesh

        mesh = obstacle_mesh(obs)  # meshes and prisms
        if mesh is not None:
            triangles.append(_triangles(mesh))
    return SceneEntity(timestamp=_stamp(t0), frame_id="world", id=f"obstacle/{k}",
                       cubes=cubes, cylinders=cylinders, triangles=triangles)


def _static_scene(traj: ExportTrajectory, scene: Any, tracked: Any) -> Any:
    """Obstacles, flight volume and paths: the one message of ``/scene``."""
    from foxglove.messages import LinePrimitive, LinePrimitiveLineType, SceneEntity, SceneUpdate

    t0 = float(traj.t[0])
    entities = [_obstacle_entity(k, o, t0) for k, o in enumerate(scene.obstacles)] \
        if scene is not None else []
    if scene is not None and scene.bounds is not None:
        from planner.io.geometry import box_edges

        edges = box_edges(scene.bounds.lower, scene.bounds.upper).reshape(-1, 3)
        entities.append(SceneEntity(
            timestamp=_stamp(t0), frame_id="world", id="flight_volume",
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose((0, 0, 0)),
                                 thickness=0.03, points=_points(edges),
                                 color=_color(_VOLUME))]))
    n = traj.n_agents
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)),
                           thickness=0.03, points=_points(traj.positions[:, i]),
                           color=_color(_drone_color(i, n))) for i in range(n)]
    dog = np.column_stack([traj.dog_position, np.zeros(traj.t.size)])
    lines.append(LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)),
                               thickness=0.04, points=_points(dog), color=_color(_DOG)))
    entities.append(SceneEntity(timestamp=_stamp(t0), frame_id="world", id="paths/desired",
                                lines=lines))
    if tracked is not None:
        tp = np.asarray(tracked.positions, float)
        entities.append(SceneEntity(
            timestamp=_stamp(t0), frame_id="world", id="paths/tracked",
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)),
                                 thickness=0.015, points=_points(tp[:, i]),
                                 color=_color(_TRACKED)) for i in range(tp.shape[1])]))
    return SceneUpdate(entities=entities)


def _occupancy_grid(obs: Any, t0: float) -> Any:
    """An occupancy grid's cells as a ``foxglove.Grid`` (rows upwards in y, as Foxglove wants)."""
    from foxglove.messages import Grid, PackedElementField, PackedElementFieldNumericType, Vector2

    cells = np.asarray(obs.grid.cells)[::-1]  # image row 0 is the top; Grid row 0 the bottom
    value = np.where(cells == 1, 100, np.where(cells == -1, 50, 0)).astype(np.uint8)
    rows, cols = value.shape
    res = float(obs.grid.info.resolution)
    ox, oy, yaw = obs.origin
    return Grid(timestamp=_stamp(t0), frame_id="world", pose=_pose((ox, oy, 0.0), yaw),
                column_count=cols, cell_size=Vector2(x=res, y=res), row_stride=cols,
                cell_stride=1, fields=[PackedElementField(
                    name="occupancy", offset=0, type=PackedElementFieldNumericType.Uint8)],
                data=value.tobytes())


def _at(t_from: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``values (T', N, 3)`` at times ``t_from`` linearly interpolated to ``t (T,)``."""
    flat = values.reshape(values.shape[0], -1)
    out = np.column_stack([np.interp(t, t_from, flat[:, j]) for j in range(flat.shape[1])])
    return out.reshape(t.size, *values.shape[1:])


def _team_update(k: int, traj: ExportTrajectory, team: Any, tracked_at: np.ndarray | None
                 ) -> Any:
    """The dog, the drones and the boundary triangle at sample ``k``."""
    from foxglove.messages import (
        LinePrimitive,
        LinePrimitiveLineType,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
        Vector3,
    )

    stamp, n = _stamp(float(traj.t[k])), traj.n_agents
    d = 2.0 * team.r_drone
    spheres = [SpherePrimitive(pose=_pose(traj.positions[k, i]), size=Vector3(x=d, y=d, z=d),
                               color=_color(_drone_color(i, n)[:3] + (0.6,)))
               for i in range(n)]
    dd = 2.0 * team.r_dog
    dog = np.append(traj.dog_position[k], 0.0)
    spheres.append(SpherePrimitive(pose=_pose(dog), size=Vector3(x=dd, y=dd, z=dd),
                                   color=_color(_DOG)))
    entities = [SceneEntity(timestamp=stamp, frame_id="world", id="team/desired",
                            spheres=spheres)]
    tri = traj.positions[k, [0, 1, 2, 0]]
    entities.append(SceneEntity(
        timestamp=stamp, frame_id="world", id="team/triangle",
        lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)),
                             thickness=0.03, points=_points(tri), color=_color(_TRIANGLE))]))
    if tracked_at is not None:
        s = 0.5 * d
        entities.append(SceneEntity(
            timestamp=stamp, frame_id="world", id="team/tracked",
            spheres=[SpherePrimitive(pose=_pose(tracked_at[k, i]), size=Vector3(x=s, y=s, z=s),
                                     color=_color(_TRACKED)) for i in range(n)]))
    return SceneUpdate(entities=entities)


def _transforms(k: int, traj: ExportTrajectory, names: Sequence[str]) -> Any:
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

    stamp = _stamp(float(traj.t[k]))
    yaw = float(traj.heading[k])
    q = Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))
    dx, dy = traj.dog_position[k]
    out = [FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id="dog",
                          translation=Vector3(x=float(dx), y=float(dy), z=0.0), rotation=q)]
    for i, name in enumerate(names):
        p = traj.positions[k, i]
        out.append(FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id=name,
                                  translation=Vector3(x=float(p[0]), y=float(p[1]),
                                                      z=float(p[2])), rotation=q))
    return FrameTransforms(transforms=out)


def _formation_schema() -> dict[str, Any]:
    props: dict[str, Any] = {"t": {"type": "number", "description": "plan time, s"}}
    # one plain type per field, as Foxglove's schema reader wants; a value that does not exist
    # (the clearance of a scene without obstacles) is left out of the message
    props.update({k: {"type": "number", "description": v} for k, v in _SERIES.items()})
    return {"type": "object", "title": TOPICS[FORMATION_TOPIC], "properties": props}


# ----------------------------------------------------------------------------------------------
# the layout and the export
# ----------------------------------------------------------------------------------------------
def foxglove_layout() -> str:
    """The Foxglove layout (JSON text): a 3-D view following ``world`` and four plots."""
    import foxglove.layouts as fl

    def plot(title: str, pairs: Sequence[tuple[str, str]]) -> Any:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=[
            fl.PlotSeries(value=f"{FORMATION_TOPIC}.{key}", label=label) for key, label in pairs
        ]))

    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=plot("strain eigenvalues", [("lambda1", "lambda1"),
                                                         ("lambda2", "lambda2"),
                                                         ("lambda_min", "lambda_min")])),
        fl.SplitItem(content=plot("clearance (m)", [("clearance_m", "clearance"),
                                                    ("clearance_limit_m", "limit")])),
        fl.SplitItem(content=plot("separation (m)", [("separation_m", "closest pair"),
                                                     ("d_sep_m", "d_sep")])),
        fl.SplitItem(content=plot("enclosure margin (m)", [("enclosure_margin_m", "margin"),
                                                           ("r_dog_m", "r_dog")])),
    ])
    # Shown from the start: the 3-D panel hides a topic it has no settings for.
    topics: dict[str, Any] = {name: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                              for name in ("/scene", "/team")}
    topics["/map"] = fl.BaseRendererGridTopicSettings(
        visible=True, color_mode="gradient", color_field="occupancy",
        gradient=("#ffffff00", "#202020ff"), min_value=0.0, max_value=100.0)
    three = fl.ThreeDeePanel(title="scene", config=fl.ThreeDeeConfig(follow_tf="world",
                                                                     topics=topics))
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=three, proportion=2.0), fl.SplitItem(content=plots,
                                                                  proportion=1.0)]))
    return layout.to_json()


def _json_row(t: float, series: dict[str, np.ndarray], k: int) -> dict[str, Any]:
    row: dict[str, Any] = {"t": t}
    for key, values in series.items():
        v = float(values[k])
        if math.isfinite(v):
            row[key] = v
    return row


def export_foxglove(desired: Any, out_dir: str | Path, *, team: Any | None = None,
                    scene: Any | None = None, tracked: Any | None = None) -> list[Path]:
    """Write ``plan.mcap`` and ``layout.json`` into ``out_dir`` (see the module docstring).

    Parameters
    ----------
    desired
        The desired trajectory (``t``, ``dog``, ``motion``, ``formation``); one message per
        sample on ``/tf``, ``/team`` and ``/formation``.
    team
        The :class:`planner.model.formation.Team`; default the default team.
    scene
        The :class:`environments.scene.Scene` (obstacles and flight volume), or None.
    tracked
        The simulated flight (``t``, ``positions (T', N, 3)``), drawn beside the plan, or None.

    Returns
    -------
    ``[out_dir/plan.mcap, out_dir/layout.json]``.

    Raises
    ------
    InputError
        A bad trajectory, naming the attribute.
    """
    import foxglove
    from foxglove.channels import FrameTransformsChannel, GridChannel, SceneUpdateChannel

    from planner.model.formation import Team

    traj = as_export_trajectory(desired)
    team = team if team is not None else Team()
    if not hasattr(desired, "formation"):
        raise ConfigError("the Foxglove export needs the formation samples "
                          "(desired.formation)", field="desired.formation")
    series = formation_series(traj, team, desired.formation, scene)
    tracked_at = None
    if tracked is not None:
        tracked_at = _at(np.asarray(tracked.t, float), np.asarray(tracked.positions, float),
                         traj.t)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / MCAP_FILE
    names = team.agent_names[:traj.n_agents]
    t0 = float(traj.t[0])
    # A context of our own: the SDK's default one is process-wide.
    ctx = foxglove.Context()
    with foxglove.open_mcap(path, allow_overwrite=True, context=ctx):
        scene_ch = SceneUpdateChannel("/scene", context=ctx)
        tf_ch = FrameTransformsChannel("/tf", context=ctx)
        team_ch = SceneUpdateChannel("/team", context=ctx)
        form_ch = foxglove.Channel(FORMATION_TOPIC, schema=_formation_schema(), context=ctx)
        t0_ns = int(round(t0 * 1e9))
        scene_ch.log(_static_scene(traj, scene, tracked), log_time=t0_ns)
        grids = [o for o in (scene.obstacles if scene is not None else ())
                 if getattr(o, "grid", None) is not None]
        if grids:
            GridChannel("/map", context=ctx).log(_occupancy_grid(grids[0], t0), log_time=t0_ns)
        for k, t in enumerate(traj.t):
            ns = int(round(float(t) * 1e9))
            tf_ch.log(_transforms(k, traj, names), log_time=ns)
            team_ch.log(_team_update(k, traj, team, tracked_at), log_time=ns)
            form_ch.log(_json_row(float(t), series, k), log_time=ns)
    layout = out_dir / LAYOUT_FILE
    layout.write_text(json.dumps(json.loads(foxglove_layout()), indent=2) + "\n",
                      encoding="utf-8")
    return [path, layout]
