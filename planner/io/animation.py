"""Animation of the top view: the team deforming around the dog along its route.

GIF through matplotlib's ``PillowWriter`` always; MP4 through ``FFMpegWriter`` as well when an
``ffmpeg`` executable is on the PATH. Nothing in the core imports this module.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.figure import Figure

from planner.errors import ConfigError
from planner.io.plots import agent_colors, draw_formation, setup_top_view, top_view_size

__all__ = ["animation_frames", "write_animation"]


def animation_frames(t: np.ndarray, fps: float, speedup: float,
                     max_frames: int) -> np.ndarray:
    """Sample indices into ``t`` for the frames of an animation.

    Parameters
    ----------
    t
        Sample times, s, shape ``(T,)``, increasing.
    fps
        Frames per second of the movie.
    speedup
        Mission seconds per movie second.
    max_frames
        Upper bound on the frame count (the step grows to respect it).

    Returns
    -------
    Indices, shape ``(F,)``, increasing, first and last sample included.
    """
    duration = float(t[-1] - t[0])
    n = int(np.clip(round(duration / speedup * fps) + 1, 2, max_frames))
    wanted = np.linspace(t[0], t[-1], n)
    return np.unique(np.clip(np.searchsorted(t, wanted), 0, t.size - 1))


def write_animation(folder: str | os.PathLike, scenario: Any, desired: Any, tracked: Any = None,
                    *, fps: float = 10.0, speedup: float = 4.0, max_frames: int = 240,
                    dpi: int = 80, mp4: bool | None = None) -> list[Path]:
    """Render the top view over time to ``folder/top_view.gif`` (and ``.mp4``).

    Each frame shows the obstacles, the dog's route, the trails flown so far (tracked if given,
    else desired), the formation triangle, each drone's collision disk and the dog's enclosure
    disk, and the time.

    Parameters
    ----------
    scenario
        The planned scenario (``team``, ``scene``, ``name``).
    desired, tracked
        The desired motion and the tracked motion (or ``None``).
    fps
        Frames per second, > 0.
    speedup
        Mission seconds per movie second, > 0 (4: a 35 s mission plays in about 9 s).
    max_frames
        Upper bound on the frame count, >= 2 (bounds the render time).
    dpi
        Resolution.
    mp4
        Write an MP4 too: ``None`` when ``ffmpeg`` is found, else as given.

    Returns
    -------
    The files written.

    Raises
    ------
    ConfigError
        A non-positive ``fps``/``speedup`` or ``max_frames < 2``; ``mp4=True`` without ffmpeg.
    """
    if not fps > 0 or not speedup > 0:
        raise ConfigError(f"fps and speedup must be > 0, got {fps!r}, {speedup!r}",
                          field="animation")
    if max_frames < 2:
        raise ConfigError(f"max_frames must be >= 2, got {max_frames!r}", field="animation")
    has_ffmpeg = shutil.which("ffmpeg") is not None
    if mp4 is None:
        mp4 = has_ffmpeg
    elif mp4 and not has_ffmpeg:
        raise ConfigError("an MP4 needs ffmpeg on the PATH", field="animation.mp4")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)

    team = scenario.team
    colors = agent_colors(team.n_agents)
    if tracked is not None:
        t, pos, dog = (np.asarray(tracked.t), np.asarray(tracked.positions),
                       np.asarray(tracked.dog_position))
    else:
        t, pos, dog = desired.t, desired.motion.positions, desired.dog.position
    frames = animation_frames(t, fps, speedup, max_frames)

    fig = Figure(figsize=top_view_size(scenario, desired, tracked, legend_in=1.5),
                 layout="constrained")
    ax = fig.subplots()
    setup_top_view(ax, scenario, desired, tracked)
    ax.plot(desired.dog.position[:, 0], desired.dog.position[:, 1], "-", color="0.6", lw=1.0,
            label="dog route")
    trails = [ax.plot([], [], "-", color=colors[i], lw=1.0, label=name)[0]
              for i, name in enumerate(team.agent_names)]
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    title = ax.set_title(f"{scenario.name}: t = {t[-1]:5.1f} s (desired)")
    # Lay out once, then freeze: re-solving the constrained layout every frame costs more
    # than drawing the frame.
    fig.draw_without_rendering()
    fig.set_layout_engine("none")
    live: list[Any] = []

    def draw(k: int) -> None:
        for artist in live:
            artist.remove()
        live.clear()
        j = int(frames[k])
        for i, line in enumerate(trails):
            line.set_data(pos[: j + 1, i, 0], pos[: j + 1, i, 1])
        live.extend(draw_formation(ax, team, pos[j], dog[j], colors))
        title.set_text(f"{scenario.name}: t = {t[j]:5.1f} s"
                       + (" (tracked)" if tracked is not None else " (desired)"))

    writers: list[tuple[Path, Any]] = [(folder / "top_view.gif", PillowWriter(fps=fps))]
    if mp4:
        writers.append((folder / "top_view.mp4", FFMpegWriter(fps=fps)))
    for path, writer in writers:
        # The writer's own loop draws each frame once; Animation.save would draw it twice.
        with writer.saving(fig, path, dpi):
            for k in range(len(frames)):
                draw(k)
                writer.grab_frame()
    return [path for path, _ in writers]
