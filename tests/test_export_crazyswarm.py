"""Crazyswarm2 export: 7th-order Hermite pieces re-evaluated against the exact motion."""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import numpy as np
import pytest
from circle_route import make_desired
from scipy.interpolate import BPoly

from environments.routes import StraightRoute
from planner.errors import ConfigError, InputError
from planner.io.export.crazyswarm import (
    CSV_HEADER,
    MAX_PIECES,
    export_crazyswarm,
    fit_crazyswarm,
    halve_piece,
    hermite7,
    read_crazyswarm_csv,
)
from planner.io.export.frames import LocalOrigin
from planner.model.formation import Team, team_motion
from planner.model.schedule import paper_mixed_schedule


@pytest.fixture(scope="module")
def desired() -> SimpleNamespace:
    return make_desired(np.linspace(0.0, 35.0, 701))


@pytest.fixture(scope="module")
def exported(desired: SimpleNamespace, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("crazyswarm")
    return out, export_crazyswarm(desired, out, team=Team())


def test_hermite7_matches_scipy_and_its_end_conditions() -> None:
    rng = np.random.default_rng(3)
    h = 1.7
    start, end = rng.normal(size=(2, 4, 3))
    c = hermite7(h, start, end)
    assert c.shape == (3, 8)
    ref = BPoly.from_derivatives([0.0, h], np.stack([start, end]))  # (2, 4 derivs, 3)
    tau = np.linspace(0.0, h, 57)
    for nu in range(4):
        ours = np.stack([np.polynomial.polynomial.polyval(
            tau, np.polynomial.polynomial.polyder(c[k], nu)) for k in range(3)], -1)
        np.testing.assert_allclose(ours, ref(tau, nu), atol=1e-9)
        np.testing.assert_allclose(ours[0], start[nu], atol=1e-9)
        np.testing.assert_allclose(ours[-1], end[nu], atol=1e-9)


def test_csv_format(desired, exported) -> None:
    out, paths = exported
    assert [p.name for p in paths] == ["q1.csv", "q2.csv", "q3.csv", "crazyswarm_export.json"]
    lines = (out / "q2.csv").read_text().splitlines()
    assert lines[0] == CSV_HEADER
    assert lines[0].split(",")[:3] == ["Duration", "x^0", "x^1"]
    assert lines[0].split(",")[-1] == "yaw^7" and len(lines[0].split(",")) == 33
    # what Trajectory.loadcsv does: skip one row, 33 columns
    data = np.loadtxt(out / "q2.csv", delimiter=",", skiprows=1, usecols=range(33), ndmin=2)
    assert data.shape[0] == len(lines) - 1 <= MAX_PIECES
    assert np.sum(data[:, 0]) == pytest.approx(35.0, abs=1e-5)
    # the text holds exactly the float32 values the Crazyflie will store
    fitted = fit_crazyswarm(desired)[0][1]
    np.testing.assert_array_equal(data[:, 1:].astype(np.float32),
                                  fitted.coefficients.reshape(-1, 32).astype(np.float32))
    np.testing.assert_array_equal(data[:, 0].astype(np.float32),
                                  fitted.durations.astype(np.float32))


def test_reevaluated_csv_matches_the_exact_motion_within_1mm(desired, exported) -> None:
    out, _ = exported
    # between the plan's samples too: the exact motion at 10x the sample rate
    t = np.linspace(0.0, 35.0, 7001)
    exact = make_desired(t)
    for i in range(3):
        tr = read_crazyswarm_csv(out / f"q{i + 1}.csv")
        got = tr.evaluate(t)
        err = np.linalg.norm(got[:, :3] - exact.motion.positions[:, i], axis=1)
        assert err.max() <= 1e-3
        # every drone faces the dog's heading
        assert np.max(np.abs(got[:, 3] - exact.dog.heading)) <= 1e-3
        vel = tr.evaluate(t, nu=1)[:, :3]
        assert np.max(np.abs(vel - exact.motion.velocities[:, i])) < 5e-3
        # the Crazyflie evaluates in float32: Horner's rule in float32 stays within 1 mm too
        b = tr.breaks
        k = np.clip(np.searchsorted(b, t, side="right") - 1, 0, tr.n_pieces - 1)
        tau = (t - b[k]).astype(np.float32)
        c = tr.coefficients[k, :3].astype(np.float32)  # (M, 3, 8)
        f32 = np.zeros((t.size, 3), np.float32)
        for j in range(7, -1, -1):
            f32 = f32 * tau[:, None] + c[:, :, j]
        assert f32.dtype == np.float32
        assert np.max(np.linalg.norm(f32 - exact.motion.positions[:, i], axis=1)) <= 1e-3


def test_pieces_join_continuously(exported) -> None:
    out, _ = exported
    for i in range(3):
        tr = read_crazyswarm_csv(out / f"q{i + 1}.csv")
        assert tr.n_pieces >= 1
        for k in range(tr.n_pieces - 1):
            h = tr.durations[k]
            for nu, tol in enumerate((1e-5, 1e-4, 1e-3, 1e-2)):
                c = tr.coefficients[k]
                end = [np.polynomial.polynomial.polyval(h, np.polynomial.polynomial.polyder(
                    c[a], nu)) for a in range(4)]
                nxt = [np.polynomial.polynomial.polyder(tr.coefficients[k + 1][a], nu)[0]
                       for a in range(4)]
                np.testing.assert_allclose(end, nxt, atol=tol,
                                           err_msg=f"q{i + 1} join {k} derivative {nu}")


def test_manifest(exported) -> None:
    out, _ = exported
    doc = json.loads((out / "crazyswarm_export.json").read_text())
    assert doc["split"] is False and doc["n_parts"] == 1
    assert doc["within_tolerance"] is True and doc["max_error_m"] <= 1e-3
    assert [f["file"] for f in doc["files"]] == ["q1.csv", "q2.csv", "q3.csv"]
    assert all(f["n_pieces"] <= MAX_PIECES for f in doc["files"])
    assert doc["limits"]["within_limits"] is True


def test_split_into_parts_when_pieces_run_out(desired, tmp_path, caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="planner.io.export.crazyswarm"):
        paths = export_crazyswarm(desired, tmp_path, max_pieces=3)
    assert "split into" in caplog.text
    doc = json.loads((tmp_path / "crazyswarm_export.json").read_text())
    assert doc["split"] is True and doc["n_parts"] >= 2
    n = doc["n_parts"]
    assert [p.name for p in paths[:3]] == ["q1_part1.csv", "q2_part1.csv", "q3_part1.csv"]
    assert len(paths) == 3 * n + 1
    starts = doc["part_start_times_s"]
    assert starts[0] == 0.0 and all(b > a for a, b in zip(starts[:-1], starts[1:], strict=True))
    t = np.linspace(0.0, 35.0, 3501)
    exact = make_desired(t)
    for i in range(3):
        parts = []
        for k in range(n):
            entry = next(f for f in doc["files"] if f["agent"] == f"q{i + 1}"
                         and f["part"] == k + 1)
            tr = read_crazyswarm_csv(tmp_path / entry["file"], t_start=entry["t_start_s"])
            assert tr.n_pieces <= 3
            # parts of every drone cover the same windows
            assert entry["t_start_s"] == starts[k]
            parts.append(tr)
        for a, b in zip(parts[:-1], parts[1:], strict=True):
            assert a.breaks[-1] == pytest.approx(b.t_start, abs=1e-5)
            for nu in range(4):
                np.testing.assert_allclose(a.evaluate(a.breaks[-1:], nu),
                                           b.evaluate(b.breaks[:1], nu), atol=1e-3 * 10**nu)
        assert parts[-1].breaks[-1] == pytest.approx(35.0, abs=1e-4)
        for tr in parts:
            sel = (t >= tr.breaks[0]) & (t <= tr.breaks[-1])
            err = np.linalg.norm(tr.evaluate(t[sel])[:, :3] - exact.motion.positions[sel, i],
                                 axis=1)
            assert err.max() <= 1e-3


def test_fit_options(desired) -> None:
    # a tighter tolerance needs at least as many pieces and still meets it
    loose = fit_crazyswarm(desired, tolerance_m=1e-2)[0]
    tight = fit_crazyswarm(desired, tolerance_m=1e-4, max_pieces=200)[0]
    for a, b in zip(loose, tight, strict=True):
        assert b.n_pieces >= a.n_pieces
        assert a.max_error_m <= 1e-2 and b.max_error_m <= 1e-4
    # origin and yaw
    shifted = fit_crazyswarm(desired, origin=LocalOrigin(position=(1.0, -2.0, 0.5)),
                             yaw="zero")[0][0]
    base = fit_crazyswarm(desired)[0][0]
    tt = np.linspace(0.0, 35.0, 71)
    np.testing.assert_allclose(shifted.evaluate(tt)[:, :3] - base.evaluate(tt)[:, :3],
                               np.broadcast_to([-1.0, 2.0, -0.5], (71, 3)), atol=2e-3)
    np.testing.assert_allclose(shifted.evaluate(tt)[:, 3], 0.0, atol=1e-9)


def test_inconsistent_samples_are_reported(tmp_path, caplog) -> None:
    # A route that starts walking at full speed (ramp_s=0): the velocity steps from 0 to
    # 0.3 m/s between the first two samples, which no smooth curve through them can follow.
    team, route = Team(), StraightRoute(speed=0.3, length=3.0, ramp_s=0.0)
    t = np.linspace(0.0, 10.0, 201)
    f = paper_mixed_schedule(team).sample(t)
    dog = route.sample(t)
    desired = SimpleNamespace(t=t, dog=dog, motion=team_motion(team, f, dog))
    export_crazyswarm(desired, tmp_path)
    doc = json.loads((tmp_path / "crazyswarm_export.json").read_text())
    # trapezoid residual of the first interval: h * dv / 2 = 0.05 * 0.3 / 2
    np.testing.assert_allclose(doc["kinematic_residual_m"], 0.0075, rtol=1e-6)


def test_bad_options(desired, tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"crazyswarm.max_pieces: expected an integer >= 2"):
        fit_crazyswarm(desired, max_pieces=0)
    with pytest.raises(ConfigError, match=r"crazyswarm.max_pieces: expected an integer >= 2"):
        fit_crazyswarm(desired, max_pieces=True)
    with pytest.raises(ConfigError, match=r"crazyswarm.tolerance_m: must be > 0, got -0.001"):
        fit_crazyswarm(desired, tolerance_m=-1e-3)
    with pytest.raises(ConfigError, match=r"crazyswarm.yaw_tolerance_rad: expected a finite"):
        fit_crazyswarm(desired, yaw_tolerance_rad=float("inf"))
    with pytest.raises(ConfigError, match=r"crazyswarm.yaw: unknown yaw mode 'none'"):
        fit_crazyswarm(desired, yaw="none")
    with pytest.raises(ConfigError, match=r"crazyswarm.origin: expected a LocalOrigin"):
        fit_crazyswarm(desired, origin="lab")
    (tmp_path / "short.csv").write_text(CSV_HEADER + "\n1.0,2.0,3.0\n")
    with pytest.raises(InputError, match=r"short.csv: columns: expected 33 columns"):
        read_crazyswarm_csv(tmp_path / "short.csv")
    (tmp_path / "neg.csv").write_text(CSV_HEADER + "\n" + ",".join(["-1.0"] + ["0"] * 32) + "\n")
    with pytest.raises(InputError, match=r"neg.csv: row 2.Duration: piece 0 has duration -1.0"):
        read_crazyswarm_csv(tmp_path / "neg.csv")
    (tmp_path / "text.csv").write_text(CSV_HEADER + "\nx,y\n")
    with pytest.raises(InputError, match=r"text.csv: not a numeric trajectory table"):
        read_crazyswarm_csv(tmp_path / "text.csv")


# ----------------------------------------------------------------------------------------------
# read the way Crazyswarm2's loader reads
# ----------------------------------------------------------------------------------------------
def _loader_pieces(path) -> list[tuple[float, np.ndarray]]:
    """What ``uav_trajectory.Trajectory.loadcsv`` does: ``np.loadtxt`` of the rows after the
    header, 33 columns, then row by row a duration and the x, y, z, yaw coefficient blocks.
    (Written from its documented behaviour; the loader itself is not a dependency.)"""
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=range(33))
    return [(float(row[0]), row[1:].reshape(4, 8)) for row in data]


def _loader_eval(pieces, t: np.ndarray) -> np.ndarray:
    """Piece-by-piece evaluation as the loader's ``eval``: find the piece, Horner in it."""
    out = np.empty((t.size, 4))
    for m, tm in enumerate(t):
        start = 0.0
        for k, (dur, c) in enumerate(pieces):
            if tm <= start + dur or k == len(pieces) - 1:
                tau = min(tm - start, dur)
                out[m] = [np.polynomial.polynomial.polyval(tau, c[j]) for j in range(4)]
                break
            start += dur
    return out


def test_every_part_of_a_split_mission_loads_in_the_crazyswarm2_loader(desired, tmp_path):
    export_crazyswarm(desired, tmp_path, max_pieces=2)
    doc = json.loads((tmp_path / "crazyswarm_export.json").read_text())
    assert doc["n_parts"] >= 3
    t = np.linspace(0.0, 35.0, 1401)
    for entry in doc["files"]:
        pieces = _loader_pieces(tmp_path / entry["file"])  # fails on a one-row file
        assert len(pieces) == entry["n_pieces"] >= 2
        t0 = entry["t_start_s"]
        sel = (t >= t0) & (t <= t0 + entry["duration_s"])
        got = _loader_eval(pieces, t[sel] - t0)[:, :3]
        i = int(entry["agent"][1:]) - 1
        err = np.linalg.norm(got - make_desired(t[sel]).motion.positions[:, i], axis=1)
        assert err.max() <= 1e-3


def test_a_piece_halved_is_the_same_polynomial():
    rng = np.random.default_rng(7)
    c = rng.normal(size=(4, 8))
    first, second = halve_piece(c, 0.3)
    tau = np.linspace(0.0, 0.15, 31)
    np.testing.assert_allclose(np.polynomial.polynomial.polyval(tau, first.T).T,
                               np.polynomial.polynomial.polyval(tau, c.T).T, atol=1e-12)
    np.testing.assert_allclose(np.polynomial.polynomial.polyval(tau, second.T).T,
                               np.polynomial.polynomial.polyval(tau + 0.15, c.T).T, atol=1e-5)


def test_a_short_mission_still_has_two_pieces_a_file(tmp_path):
    # three samples 0.05 s apart fit in one piece; the file gets two, split at the middle one
    desired = make_desired(np.array([0.0, 0.05, 0.1]))
    export_crazyswarm(desired, tmp_path)
    for i in (1, 2, 3):
        pieces = _loader_pieces(tmp_path / f"q{i}.csv")
        assert [round(d, 6) for d, _ in pieces] == [0.05, 0.05]
        got = _loader_eval(pieces, desired.t)[:, :3]
        np.testing.assert_allclose(got, desired.motion.positions[:, i - 1], atol=1e-6)


def test_limits_are_those_of_the_polynomials_as_written(tmp_path):
    """A full-speed start: the plan's samples step from rest to v_max; the pieces cannot."""
    team = Team()
    route = StraightRoute(speed=team.v_max, length=8.0, ramp_s=0.0)
    t = np.linspace(0.0, 10.0, 201)
    f = paper_mixed_schedule(team).sample(t)
    dog = route.sample(t)
    desired = SimpleNamespace(t=t, dog=dog, motion=team_motion(team, f, dog))
    export_crazyswarm(desired, tmp_path, team=team)
    doc = json.loads((tmp_path / "crazyswarm_export.json").read_text())
    limits = doc["limits"]
    # recompute from the files the way a reader would: dense evaluation of each polynomial
    worst = 0.0
    for entry in doc["files"]:
        assert len(_loader_pieces(tmp_path / entry["file"])) >= 2  # Crazyswarm2 loads it
        tr = read_crazyswarm_csv(tmp_path / entry["file"], t_start=entry["t_start_s"])
        tt = np.linspace(tr.breaks[0], tr.breaks[-1], 4001)
        worst = max(worst, float(np.max(np.linalg.norm(tr.evaluate(tt, 2)[:, :2], axis=1))))
    assert limits["max_horizontal_accel_mps2"] == pytest.approx(worst, rel=0.02)
    assert limits["max_horizontal_accel_mps2"] > team.a_max  # the step shows
    assert limits["within_limits"] is False
