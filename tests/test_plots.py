"""Figures and animation: content checks on the artists, and files that are real images."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest
import shapely
from PIL import Image

from planner import pipeline
from planner.errors import ConfigError
from planner.io import plots
from planner.io.animation import animation_frames, write_animation


@pytest.fixture(scope="module")
def mixed():
    scenario = pipeline.load("paper-mixed-v0")
    desired = pipeline.desired_trajectory(scenario, pipeline.plan(scenario, "quintic"))
    return scenario, desired


@dataclass(frozen=True)
class _BoxScene:
    """A stand-in scene: one 1 m x 1 m block centred at (5, 2.5), at every altitude."""

    name: str = "block"
    bounds: object = None

    def footprint(self, z: float):
        return shapely.box(4.5, 2.0, 5.5, 3.0)


def _labels(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_positions_figure_has_units_and_every_agent(mixed):
    scenario, desired = mixed
    fig = plots.plot_positions(scenario.team, desired)
    assert [ax.get_ylabel() for ax in fig.axes] == ["x [m]", "y [m]", "z [m]"]
    assert fig.axes[-1].get_xlabel() == "time t [s]"
    assert _labels(fig.axes[0]) == ["q1 desired", "q2 desired", "q3 desired", "dog desired"]
    # The z row of q1 is the flight altitude throughout.
    q1_z = fig.axes[2].get_lines()[0].get_ydata()
    np.testing.assert_allclose(q1_z, 1.5)


def test_eigenvalue_figure_draws_lambda_min_and_the_planned_minimum(mixed):
    scenario, desired = mixed
    fig = plots.plot_eigenvalues(scenario.team, desired)
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_allclose(lines[r"$\lambda_{min}$ = 0.35"].get_ydata(), 0.35)
    assert float(np.min(lines[r"$\lambda_2$ planned"].get_ydata())) == pytest.approx(0.390,
                                                                                     abs=1e-3)
    assert float(np.min(lines[r"$\lambda_1$ planned"].get_ydata())) == pytest.approx(0.574,
                                                                                     abs=1e-3)


def test_jacobian_figure_matches_the_paper_q_at_the_hold(mixed):
    scenario, desired = mixed
    ax = plots.plot_jacobian(scenario.team, desired).axes[0]
    k = int(np.searchsorted(desired.t, 20.0))
    q = {ln.get_label(): ln.get_ydata()[k] for ln in ax.get_lines()}
    # DESIGN.md section 2 at (l2, l3) = (0.5, 0.7).
    assert q["$Q_{11}$"] == pytest.approx(0.48, abs=1e-4)
    assert q["$Q_{12}$"] == pytest.approx(0.8 * 0.2887 * 0.2, abs=1e-4)
    assert q["$Q_{21}$"] == pytest.approx(0.8 * 0.8660 * 0.2, abs=1e-4)
    assert q["$Q_{22}$"] == pytest.approx(0.48, abs=1e-4)


def test_snapshot_times_include_the_most_deformed_moment(mixed):
    scenario, desired = mixed
    times = plots.snapshot_times(scenario, desired, count=4)
    assert times.size == 4 and times[0] == 0.0 and times[-1] == pytest.approx(35.0)
    assert np.all(np.diff(times) > 0)
    # lambda2 is smallest while the contracted shape is held (15-25 s).
    assert np.any((times >= 15.0) & (times <= 25.0))


def test_clearance_series_against_a_known_block(mixed):
    scenario, _ = mixed
    stand_in = type(scenario)(name="block", scene=_BoxScene(), route=scenario.route,
                              team=scenario.team)
    t = np.array([0.0, 1.0, 2.0])
    # One drone 1.0 m left of the block's face, then 0.2 m, then inside it (0.3 m deep).
    pos = np.array([[[3.5, 2.5, 1.5]], [[4.3, 2.5, 1.5]], [[4.8, 2.5, 1.5]]])
    t_used, clearance = plots.clearance_series(stand_in, t, pos)
    np.testing.assert_allclose(t_used, t)
    np.testing.assert_allclose(clearance, np.array([1.0, 0.2, -0.3]) - 0.25, atol=1e-12)
    free = dataclasses.replace(scenario, scene=None)
    assert plots.clearance_series(free, t, pos) is None


def test_top_view_draws_obstacles_and_snapshots(mixed):
    scenario, desired = mixed
    stand_in = type(scenario)(name="block", scene=_BoxScene(), route=scenario.route,
                              team=scenario.team)
    fig = plots.plot_top_view(stand_in, desired, times=[0.0, 20.0])
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
    labels = _labels(ax)
    for expected in ("obstacles", "dog route", "q1 desired", "formation triangle",
                     "dog enclosure disk r_dog"):
        assert expected in labels
    triangles = [p for p in ax.patches if p.get_gid() == "formation-triangle"]
    assert len(triangles) == 2
    np.testing.assert_allclose(triangles[1].get_xy()[:3], desired.motion.positions[
        int(np.searchsorted(desired.t, 20.0)), :3, :2], atol=1e-12)


def test_write_figures_writes_pngs(tmp_path, mixed):
    scenario, desired = mixed
    written = plots.write_figures(tmp_path / "plots", scenario, desired)
    assert [p.name for p in written] == ["positions.png", "local_positions.png", "design.png",
                                         "jacobian.png", "eigenvalues.png", "top_view.png",
                                         "safety.png"]
    for path in written:
        with Image.open(path) as im:
            assert im.format == "PNG" and im.size[0] > 600 and im.size[1] > 300


def test_animation_frames_cover_the_mission():
    t = np.linspace(0.0, 35.0, 1751)
    idx = animation_frames(t, fps=10.0, speedup=4.0, max_frames=240)
    assert idx[0] == 0 and idx[-1] == t.size - 1 and np.all(np.diff(idx) > 0)
    assert idx.size == 89  # 35 s / 4 * 10 frames/s + 1
    assert animation_frames(t, fps=10.0, speedup=1.0, max_frames=50).size == 50


def test_animation_writes_a_gif(tmp_path, mixed):
    scenario, desired = mixed
    written = write_animation(tmp_path, scenario, desired, fps=4.0, speedup=10.0, dpi=40,
                              mp4=False)
    assert written == [tmp_path / "top_view.gif"]
    with Image.open(written[0]) as im:
        assert im.format == "GIF" and im.n_frames == 15  # 35 s / 10 * 4 + 1


def test_animation_rejects_bad_settings(tmp_path, mixed):
    scenario, desired = mixed
    with pytest.raises(ConfigError, match="fps and speedup must be > 0"):
        write_animation(tmp_path, scenario, desired, fps=0.0)
    with pytest.raises(ConfigError, match="max_frames must be >= 2"):
        write_animation(tmp_path, scenario, desired, max_frames=1)


def test_scene_figure_marks_the_impassable_passage(mixed):
    scenario, _ = mixed
    report = {"status": "infeasible", "reason": "the gap at x = 5.70 m is too narrow",
              "plan": {"stats": {"passages": [
                  {"x": 5.7, "y": 0.0, "width_m": 1.3, "required_m": 1.46, "passable": False},
                  {"x": 8.0, "y": 0.0, "width_m": 2.2, "required_m": 1.46, "passable": True}]}}}
    fig = plots.plot_scene(scenario, report)
    ax = fig.axes[0]
    labels = _labels(ax)
    assert "impassable passage" in labels and "passable passage" in labels
    assert "obstacles" in labels and "dog route" in labels
    bad = [ln for ln in ax.get_lines() if ln.get_label() == "impassable passage"][0]
    assert (bad.get_xdata()[0], bad.get_ydata()[0]) == (5.7, 0.0)
    assert "1.30 m (needs 1.46)" in [t.get_text() for t in ax.texts]
    assert ax.get_title() == "paper-mixed-v0: no trajectory (infeasible)"


def test_local_positions_are_the_papers_s_i(mixed):
    scenario, desired = mixed
    fig = plots.plot_local_positions(scenario.team, desired)
    k = int(np.searchsorted(desired.t, 20.0))
    c1 = {ln.get_label(): ln.get_ydata()[k] for ln in fig.axes[0].get_lines()}
    c2 = {ln.get_label(): ln.get_ydata()[k] for ln in fig.axes[1].get_lines()}
    # s_1 = (l1_0, 0); s_2 = l2 (cos theta2, sin theta2) with l2 = 0.5, theta2 = 2 pi / 3.
    assert (c1["q1 desired"], c2["q1 desired"]) == pytest.approx((1.25, 0.0), abs=1e-9)
    assert (c1["q2 desired"], c2["q2 desired"]) == pytest.approx((-0.25, 0.5 * 3 ** 0.5 / 2),
                                                                 abs=1e-9)
    assert fig.axes[1].get_ylabel() == "local c2 position [m]"


def test_short_walks_get_few_snapshots():
    scenario = pipeline.load("paper-hardware-v0")  # the dog walks 1 m in 35 s
    desired = pipeline.desired_trajectory(scenario, pipeline.plan(scenario, "quintic"))
    np.testing.assert_allclose(plots.snapshot_times(scenario, desired), [0.0, 35.0])


def test_mp4_without_ffmpeg_is_refused(tmp_path, mixed, monkeypatch):
    import planner.io.animation

    monkeypatch.setattr(planner.io.animation.shutil, "which", lambda name: None)
    scenario, desired = mixed
    with pytest.raises(ConfigError, match="animation.mp4: an MP4 needs ffmpeg on the PATH"):
        write_animation(tmp_path, scenario, desired, mp4=True)
    assert list(tmp_path.iterdir()) == []


def test_design_figure_shows_the_papers_schedule(mixed):
    scenario, desired = mixed
    fig = plots.plot_design_variables(scenario.team, desired)
    ax_l, ax_th = fig.axes
    lines = {ln.get_label(): ln.get_ydata() for ln in ax_l.get_lines()}
    assert float(np.min(lines["$l_2$"])) == pytest.approx(0.5, abs=1e-12)
    assert float(np.min(lines["$l_3$"])) == pytest.approx(0.7, abs=1e-12)
    angles = {ln.get_label(): ln.get_ydata() for ln in ax_th.get_lines()}
    np.testing.assert_allclose(angles[r"$\theta_2$"], 120.0)  # held by the paper's schedule
    np.testing.assert_allclose(angles[r"$\theta_3$"], 240.0)
    assert (ax_l.get_ylabel(), ax_th.get_ylabel()) == ("length [m]", "angle in L [deg]")


def test_top_view_draws_the_dog_as_walked_only_when_it_strayed(mixed):
    from types import SimpleNamespace

    scenario, desired = mixed

    def flown(offset):
        dog = desired.dog.position + np.array([0.0, offset])
        return SimpleNamespace(t=desired.t, positions=desired.motion.positions,
                               dog_position=dog, dog_heading=desired.dog.heading)

    labels = _labels(plots.plot_top_view(scenario, desired, flown(0.0)).axes[0])
    assert "dog as walked" not in labels and "q1 tracked" in labels
    labels = _labels(plots.plot_top_view(scenario, desired, flown(0.1)).axes[0])
    assert "dog as walked" in labels
