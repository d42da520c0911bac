"""report.html: written for every run, self-contained, and drawn by a real headless Chromium.

The browser tests open the page from disk with Debian's ``chromium`` over the DevTools protocol
(``tests/browser.py``), take screenshots and read the page's state: the verdict and the scene are
drawn, the slider moves the team to the positions of ``trajectory.csv``, nothing is fetched from
the network and the console stays free of errors. Without Chromium they skip naming why, except
under ``QFP_REQUIRE_CHROMIUM=1`` (``.ci/run``), where they fail.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from browser import Page, find_chromium
from PIL import Image

from planner import pipeline
from planner.io.outputs import read_tidy_csv
from planner.io.report_html import MAX_FRAMES, REPORT_FILE

READY = "document.getElementById('scene') && document.getElementById('scene').dataset.ready"


@pytest.fixture(scope="module")
def ok_run(tmp_path_factory) -> SimpleNamespace:
    out = tmp_path_factory.mktemp("html") / "ok"
    outcome = pipeline.run("paper-mixed-v0", out, planner="quintic")
    assert outcome.status == "ok", outcome.report["reason"]
    return SimpleNamespace(out=out, report=json.loads((out / "report.json").read_text()))


@pytest.fixture(scope="module")
def bad_run(tmp_path_factory) -> SimpleNamespace:
    # The paper's phase-2 shape has lambda2 = 0.390 (DESIGN.md section 2): below 0.4.
    out = tmp_path_factory.mktemp("html") / "bad"
    outcome = pipeline.run("paper-mixed-v0", out, planner="quintic", plots=False,
                           team={"lambda_min": 0.4})
    assert outcome.status == "infeasible"
    return SimpleNamespace(out=out, report=json.loads((out / "report.json").read_text()))


@pytest.fixture(scope="module")
def page():
    browser = Page(find_chromium())
    browser.shown = set()
    yield browser
    browser.close()


def _show(page: Page, path: Path) -> None:
    """Open ``path`` unless it is the page shown (each load of plotly.js costs seconds)."""
    if page.evaluate("location.href") != path.resolve().as_uri():
        page.open(path, READY)
        page.shown.add(path.resolve().as_uri())


def _external_references(text: str) -> list[str]:
    """``src``/``href`` of tags that would load something: all must be inline."""
    refs = re.findall(r"<(?:script|link|img|iframe|source)\b[^>]*?\b(?:src|href)=\"([^\"]*)\"",
                      text)
    return [r for r in refs if not r.startswith(("data:", "#"))]


def test_every_run_writes_a_self_contained_report(ok_run, bad_run):
    for run in (ok_run, bad_run):
        text = (run.out / REPORT_FILE).read_text(encoding="utf-8")
        assert _external_references(text) == []
        assert "Plotly" in text  # plotly.js itself is in the file
        assert f'data-status="{run.report["status"]}"' in text
    ok_text = (ok_run.out / REPORT_FILE).read_text(encoding="utf-8")
    # every figure, inlined
    figures = [f for f in ok_run.report["figures"] if f.endswith(".png")]
    assert len(figures) == 7
    assert len(re.findall(r'<img alt="[^"]*" src="data:image/png;base64,', ok_text)) == 7
    # the tracker row says which acceleration feed-forward the verified flight was given
    assert "<th>Tracker</th><td>px4, acceleration feed-forward x 1.20</td>" in ok_text


def _rect(page: Page, selector: str) -> tuple[int, int, int, int]:
    r = page.evaluate(f"(() => {{ const b = document.querySelector('{selector}')"
                      ".getBoundingClientRect(); return [b.left, b.top, b.right, b.bottom]; })()")
    return tuple(int(round(v)) for v in r)


def _crop(shot: Path, box: tuple[int, int, int, int]) -> np.ndarray:
    return np.asarray(Image.open(shot).convert("RGB").crop(box), dtype=float)


def test_scene_and_verdict_are_drawn(page, ok_run, tmp_path):
    _show(page, ok_run.out / REPORT_FILE)
    shot = page.screenshot(tmp_path / "report.png")
    assert page.evaluate("document.getElementById('verdict').textContent") == "Verified safe"
    badge = _crop(shot, _rect(page, "#verdict")).reshape(-1, 3).mean(axis=0)
    assert badge[1] > badge[0] + 30 and badge[1] > badge[2] + 30  # drawn green
    # the scene: a WebGL canvas, and pixels of obstacles and paths in it, not a blank card
    assert page.evaluate("document.querySelectorAll('#scene canvas').length") >= 1
    scene = _crop(shot, _rect(page, "#scene"))
    coloured = np.abs(scene - 255.0).max(axis=2) > 40
    assert coloured.mean() > 0.05
    grey = (np.ptp(scene, axis=2) < 14) & (scene.mean(axis=2) > 60) & (scene.mean(axis=2) < 190)
    assert grey.mean() > 0.01  # the walls of paper-mixed-v0, shaded grey
    # the numbers of report.json, as the table shows them
    cells = page.evaluate("Array.from(document.querySelectorAll('#numbers tr'))"
                          ".map(r => Array.from(r.cells).map(c => c.textContent.trim()))")
    values = {row[0]: row[1] for row in cells[1:]}
    rep = ok_run.report
    assert values["Smallest clearance to obstacles (m)"] == f"{rep['min_clearance_m']:.3f}"
    assert values["Smallest strain eigenvalue lambda2"] == f"{rep['min_lambda2']:.3f}"
    assert values["Largest tracking error (m)"] == f"{rep['max_tracking_error_m']:.3f}"
    assert page.evaluate("document.querySelectorAll('#numbers tr.fail').length") == 0


def test_slider_moves_the_team_to_the_plan(page, ok_run, tmp_path):
    _show(page, ok_run.out / REPORT_FILE)
    before = page.screenshot(tmp_path / "t0.png")
    t, agents, values = read_tidy_csv(ok_run.out / "trajectory.csv")
    drones = "(() => { const gd = document.getElementById('scene');" \
             " const tr = gd.data.find(d => d.name === 'drones (desired)');" \
             " return [tr.x, tr.y, tr.z]; })()"
    k = MAX_FRAMES // 2  # the slider's middle frame (the run has more samples)
    page.evaluate(f"(() => {{ const s = document.getElementById('slider'); s.value = '{k}';"
                  " s.dispatchEvent(new Event('input')); })()")
    assert page.evaluate("document.getElementById('scene').dataset.frame") == str(k)
    when = float(page.evaluate("document.getElementById('time').textContent")
                 .removeprefix("t = ").removesuffix(" s"))
    row = int(np.argmin(np.abs(t - when)))
    assert abs(t[row] - when) < 0.005
    got = np.array(page.evaluate(drones)).T  # (N, 3)
    expected = values[row, [agents.index(f"q{i}") for i in (1, 2, 3)], :3]
    np.testing.assert_allclose(got, expected, atol=1e-3)
    # and it shows: the scene's pixels changed where the team moved
    after = page.screenshot(tmp_path / "t1.png")
    box = _rect(page, "#scene")
    changed = np.abs(_crop(before, box) - _crop(after, box)).max(axis=2) > 30
    assert changed.mean() > 0.002


def test_a_rejected_plan_says_why(page, bad_run, tmp_path):
    _show(page, bad_run.out / REPORT_FILE)
    shot = page.screenshot(tmp_path / "bad.png")
    assert page.evaluate("document.getElementById('verdict').textContent") == "No safe plan"
    assert page.evaluate("document.getElementById('reason').textContent") == \
        bad_run.report["reason"]
    badge = _crop(shot, _rect(page, "#verdict")).reshape(-1, 3).mean(axis=0)
    assert badge[0] > badge[1] + 30  # drawn red
    failing = page.evaluate("Array.from(document.querySelectorAll('#numbers tr.fail'))"
                            ".map(r => r.cells[0].textContent)")
    assert failing == ["Smallest strain eigenvalue lambda2"]
    assert "not verified" in page.evaluate("document.querySelector('.warn').textContent")


def test_the_pages_are_offline_and_error_free(page, ok_run, bad_run):
    # every event since the browser started: both reports loaded, the slider moved
    for run in (ok_run, bad_run):
        if (run.out / REPORT_FILE).resolve().as_uri() not in page.shown:
            _show(page, run.out / REPORT_FILE)
    assert page.errors() == []
    urls = page.requested_urls()
    assert {u for u in urls if u.startswith("file:")} >= {
        (r.out / REPORT_FILE).resolve().as_uri() for r in (ok_run, bad_run)}
    assert all(u.startswith(("file:", "data:")) for u in urls), urls
