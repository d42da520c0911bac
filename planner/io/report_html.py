"""``report.html``: one self-contained page per run (opens offline, no network at all).

What it shows: the verdict and its reason, the numbers of ``report.json`` against the team's
limits (with when, where and which agents), an interactive 3-D view of the scene (obstacles,
flight volume, desired and tracked paths, the narrowest places) with a time slider and a play
button that move the team and its formation triangle, and the figures of ``plots/``.

The 3-D view is drawn with plotly.js, inlined from the ``plotly`` Python package (its bundled
``plotly.min.js``), and the figures are inlined as PNG data URIs, so the file is all there is.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from string import Template
from typing import Any

import numpy as np

__all__ = ["MAX_FRAMES", "REPORT_FILE", "render_report_html", "scene_traces",
           "write_report_html"]

#: The report's file name in an output folder.
REPORT_FILE = "report.html"
#: Most time steps the slider offers (longer runs are subsampled evenly, ends kept).
MAX_FRAMES = 600

_TAB10 = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
          "#7f7f7f", "#bcbd22", "#17becf")
_VERDICTS = {"ok": ("Verified safe", "ok"), "infeasible": ("No safe plan", "bad"),
             "failed": ("Failed", "bad")}
#: (report key, label, team limit, "min"/"max": which side of the limit is safe, where-key).
_NUMBERS = (("min_clearance_m", "Smallest clearance to obstacles (m)", "clearance", "min",
             "clearance"),
            ("min_separation_m", "Closest pair of drones (m)", "d_sep", "min", "separation"),
            ("min_lambda2", "Smallest strain eigenvalue lambda2", "lambda_min", "min",
             "lambda2"),
            ("min_enclosure_margin_m", "Dog inside the triangle by (m)", "r_dog", "min",
             "enclosure"),
            ("max_speed_mps", "Largest drone speed (m/s)", "v_max", "max", "speed"),
            ("max_accel_mps2", "Largest drone acceleration (m/s^2)", "a_max", "max", "accel"),
            ("min_geofence_margin_m", "Inside the flight volume by (m)", None, "min",
             "geofence"),
            ("max_tracking_error_m", "Largest tracking error (m)", None, None, "tracking"))


def _round(a: np.ndarray, digits: int = 4) -> list[Any]:
    return np.round(np.asarray(a, float), digits).tolist()


def _mesh_trace(scene: Any) -> dict[str, Any] | None:
    """Every obstacle in one ``mesh3d`` trace (one draw call, one legend entry)."""
    from planner.io.geometry import obstacle_mesh

    verts, faces, offset = [], [], 0
    for obs in scene.obstacles:
        mesh = obstacle_mesh(obs)
        if mesh is None:
            continue
        verts.append(np.asarray(mesh.vertices, float))
        faces.append(np.asarray(mesh.faces, int) + offset)
        offset += len(mesh.vertices)
    if not verts:
        return None
    v, f = np.vstack(verts), np.vstack(faces)
    return {"type": "mesh3d", "name": "obstacles", "x": _round(v[:, 0], 3),
            "y": _round(v[:, 1], 3), "z": _round(v[:, 2], 3), "i": f[:, 0].tolist(),
            "j": f[:, 1].tolist(), "k": f[:, 2].tolist(), "color": "#8a929c", "opacity": 1.0,
            "flatshading": True, "showlegend": True, "hoverinfo": "skip",
            "lighting": {"ambient": 0.55, "diffuse": 0.7, "specular": 0.05},
            "lightposition": {"x": 1000, "y": 2000, "z": 4000}}


def _volume_trace(bounds: Any) -> dict[str, Any]:
    from planner.io.geometry import box_edges

    edges = box_edges(bounds.lower, bounds.upper)
    # one line trace: the edges separated by gaps (None)
    xs, ys, zs = ([v for e in edges for v in (e[0][k], e[1][k], None)] for k in range(3))
    return {"type": "scatter3d", "mode": "lines", "name": "flight volume", "x": xs, "y": ys,
            "z": zs, "line": {"color": "#4a78c8", "width": 2, "dash": "dot"},
            "hoverinfo": "skip"}


def _line(name: str, xyz: np.ndarray, color: str, width: float, dash: str = "solid",
          group: str | None = None, show: bool = True) -> dict[str, Any]:
    return {"type": "scatter3d", "mode": "lines", "name": name, "x": _round(xyz[:, 0]),
            "y": _round(xyz[:, 1]), "z": _round(xyz[:, 2]),
            "line": {"color": color, "width": width, "dash": dash}, "legendgroup": group,
            "showlegend": show, "hoverinfo": "name"}


def _where_trace(report: Mapping[str, Any]) -> dict[str, Any] | None:
    where = ((report.get("verification") or {}).get("where") or {})
    pts = [(k, w) for k, w in where.items()
           if isinstance(w, Mapping) and w.get("position") is not None]
    if not pts:
        return None
    xyz = np.array([w["position"] for _, w in pts], float)
    text = [f"{k}: {w.get('value', float('nan')):.3f} at t = {w.get('t', float('nan')):.2f} s"
            f" ({', '.join(w.get('agents') or [])}, {w.get('trajectory', '')})"
            for k, w in pts]
    return {"type": "scatter3d", "mode": "markers", "name": "narrowest places",
            "x": _round(xyz[:, 0]), "y": _round(xyz[:, 1]), "z": _round(xyz[:, 2]),
            "text": text, "hoverinfo": "text",
            "marker": {"symbol": "diamond", "size": 5, "color": "#c0392b"}}


def scene_traces(scenario: Any, desired: Any, tracked: Any,
                 report: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The static plotly traces: obstacles, flight volume, paths, the narrowest places.

    Returns
    -------
    Plotly trace dicts (JSON types); the three moving traces are added by the page.
    """
    traces: list[dict[str, Any]] = []
    scene = getattr(scenario, "scene", None)
    if scene is not None:
        mesh = _mesh_trace(scene)
        if mesh is not None:
            traces.append(mesh)
        if scene.bounds is not None:
            traces.append(_volume_trace(scene.bounds))
    if desired is not None:
        pos = np.asarray(desired.motion.positions, float)
        dog = np.column_stack([desired.dog.position, np.zeros(len(desired.t))])
        traces.append(_line("dog path", dog, "#222222", 4))
        for i in range(pos.shape[1]):
            traces.append(_line(f"q{i + 1} desired", pos[:, i], _TAB10[i % 10], 4))
    if tracked is not None:
        tp = np.asarray(tracked.positions, float)
        for i in range(tp.shape[1]):
            traces.append(_line("tracked", tp[:, i], _TAB10[i % 10], 2, "dash", "tracked",
                                i == 0))
    where = _where_trace(report)
    if where is not None:
        traces.append(where)
    return traces


def _motion(desired: Any, tracked: Any) -> dict[str, Any] | None:
    """Team positions at the slider's times, for the page's script."""
    if desired is None:
        return None
    t = np.asarray(desired.t, float)
    idx = np.unique(np.linspace(0, t.size - 1, min(t.size, MAX_FRAMES)).round().astype(int))
    pos = np.asarray(desired.motion.positions, float)[idx]
    data: dict[str, Any] = {"t": _round(t[idx], 3), "drones": _round(pos),
                            "dog": _round(np.asarray(desired.dog.position, float)[idx])}
    if tracked is not None:
        tt, tp = np.asarray(tracked.t, float), np.asarray(tracked.positions, float)
        flat = tp.reshape(tt.size, -1)
        at = np.column_stack([np.interp(t[idx], tt, flat[:, j]) for j in range(flat.shape[1])])
        data["tracked"] = _round(at.reshape(idx.size, *tp.shape[1:]))
    return data


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return "–" if not math.isfinite(value) else f"{value:.{digits}f}"
    return html.escape(str(value))


def _numbers_rows(report: Mapping[str, Any]) -> str:
    team = report.get("team") or {}
    ver = report.get("verification") or {}
    where = ver.get("where") or {}
    rows = []
    for key, label, limit_key, side, where_key in _NUMBERS:
        value = report.get(key, ver.get(key))
        limit = team.get(limit_key) if limit_key else (0.0 if side else None)
        state = ""
        if isinstance(value, (int, float)) and isinstance(limit, (int, float)):
            good = value >= limit - 1e-12 if side == "min" else value <= limit + 1e-12
            state = "pass" if good else "fail"
        bound = "" if limit is None else f"{'&ge;' if side == 'min' else '&le;'} {_fmt(limit)}"
        w = where.get(where_key) if isinstance(where.get(where_key), Mapping) else None
        at = "" if not w else (f"t = {_fmt(w.get('t'), 2)} s, "
                               f"{_fmt(', '.join(w.get('agents') or []))} "
                               f"({_fmt(w.get('trajectory'))})")
        rows.append(f'<tr class="{state}"><th>{html.escape(label)}</th><td class="num">'
                    f'{_fmt(value)}</td><td class="num">{bound}</td><td>{at}</td></tr>')
    return "\n".join(rows)


def _run_rows(report: Mapping[str, Any]) -> str:
    plan = report.get("plan") or {}
    tracker = report.get("tracker")
    ff = report.get("tracker_feedforward")
    if isinstance(ff, Mapping) and isinstance(ff.get("acceleration_scale"), list) and tracker:
        # the feed-forward the verified flight was given (PX4's D term cancelled)
        tracker = f"{tracker}, acceleration feed-forward x {_fmt(ff['acceleration_scale'][0], 2)}"
    items = [("Scenario", report.get("scenario")), ("Planner", report.get("planner")),
             ("Tracker", tracker), ("Disturbances", report.get("disturbances")),
             ("Seed", report.get("seed")), ("Duration (s)", report.get("duration_s")),
             ("Solve time (s)", report.get("solve_time_s")), ("Knots", plan.get("knots")),
             ("Re-plans", len(report.get("replans") or []))]
    return "\n".join(f"<tr><th>{k}</th><td>{_fmt(v, 2) if not isinstance(v, dict) else 'custom'}"
                     f"</td></tr>" for k, v in items)


def _violations_html(report: Mapping[str, Any]) -> str:
    vs = report.get("violations") or []
    if not vs:
        return ""
    items = []
    for v in vs[:50]:
        if isinstance(v, Mapping):
            text = ", ".join(f"{k} {_fmt(val)}" for k, val in v.items()
                             if not isinstance(val, (list, dict)))
        else:
            text = _fmt(v)
        items.append(f"<li>{text}</li>")
    more = f"<li>... and {len(vs) - 50} more (report.json)</li>" if len(vs) > 50 else ""
    return (f'<section class="card"><h2>Violations ({len(vs)})</h2><ul class="violations">'
            f'{"".join(items)}{more}</ul></section>')


#: Figures first in the report, in this order (the rest follow in the order given).
_FIGURE_ORDER = ("top_view", "safety", "eigenvalues", "design")


def _figures_html(figures: Sequence[Path]) -> str:
    cells = []
    rank = {name: k for k, name in enumerate(_FIGURE_ORDER)}
    for path in sorted(figures, key=lambda p: rank.get(Path(p).stem, len(rank))):
        path = Path(path)
        if path.suffix.lower() != ".png" or not path.is_file():
            continue
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        name = html.escape(path.stem.replace("_", " "))
        wide = " wide" if path.stem == "top_view" else ""
        cells.append(f'<figure class="plot{wide}" title="click to enlarge"><img alt="{name}" '
                     f'src="data:image/png;base64,{data}"><figcaption>{name}</figcaption>'
                     f'</figure>')
    if not cells:
        return ""
    return (f'<section class="card" id="figures"><h2>Figures</h2><div class="figures">'
            f'{"".join(cells)}</div></section>')


def _json_for_script(value: Any) -> str:
    # "</" would end the script element early.
    return json.dumps(value, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def render_report_html(scenario: Any, desired: Any, tracked: Any, report: Mapping[str, Any],
                       figures: Sequence[Path] = ()) -> str:
    """The page as text (see the module docstring; arguments as :func:`write_report_html`)."""
    from plotly.offline import get_plotlyjs

    from planner.io.outputs import json_safe

    report = json_safe(dict(report))
    status = str(report.get("status", "failed"))
    verdict, tone = _VERDICTS.get(status, (status, "bad"))
    reason = report.get("reason") or ("The desired and the tracked motion passed every dense "
                                      "check (clearance, separation, lambda2, enclosure, "
                                      "flight volume, speed and acceleration limits).")
    unverified = desired is not None and status != "ok"
    team = getattr(scenario, "team", None)
    payload = {"traces": scene_traces(scenario, desired, tracked, report),
               "motion": _motion(desired, tracked),
               "r_drone": float(team.r_drone) if team is not None else 0.25,
               "colors": list(_TAB10), "unverified": unverified}
    name = report.get("scenario") or getattr(scenario, "name", "plan")
    return _PAGE.substitute(
        title=html.escape(f"{name}: {verdict}"), name=html.escape(str(name)),
        verdict=html.escape(verdict), tone=tone, reason=html.escape(str(reason)),
        status=html.escape(status), planner=html.escape(str(report.get("planner", ""))),
        numbers=_numbers_rows(report), run=_run_rows(report),
        violations=_violations_html(report), figures=_figures_html(figures),
        team=html.escape(json.dumps(report.get("team"), indent=2)),
        report_json=html.escape(json.dumps(report, indent=2)),
        unverified='<p class="warn">The paths shown were not verified safe (they are kept '
                   'under unverified/).</p>' if unverified else "",
        css=_CSS, plotly=get_plotlyjs(), data=_json_for_script(payload), script=_SCRIPT)


def write_report_html(path: str | Path, scenario: Any, desired: Any, tracked: Any,
                      report: Mapping[str, Any], figures: Sequence[str | Path] = ()) -> Path:
    """Write ``report.html``.

    Parameters
    ----------
    path
        The file to write.
    scenario
        The scenario (``name``, ``scene``, ``team``), or None when loading it failed.
    desired, tracked
        The desired motion (``t (T,)``, ``dog``, ``motion.positions (T, N, 3)``) and the
        simulated flight (``t (T',)``, ``positions (T', N, 3)``); either may be None.
    report
        The content of ``report.json``.
    figures
        PNG files to inline (``plots/*.png``); missing files are left out.

    Returns
    -------
    ``path``.
    """
    path = Path(path)
    text = render_report_html(scenario, desired, tracked, report, [Path(f) for f in figures])
    path.write_text(text, encoding="utf-8")
    return path


_CSS = """
:root { --ok: #1e7d43; --bad: #b3261e; --ink: #1d232b; --muted: #5f6b7a; --line: #dfe3e8; }
* { box-sizing: border-box; }
body { margin: 0; font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif;
       color: var(--ink); background: #f3f5f8; }
header { padding: 18px 28px; background: #fff; border-bottom: 1px solid var(--line);
         display: flex; gap: 18px; align-items: center; flex-wrap: wrap; }
header h1 { font-size: 20px; margin: 0; font-weight: 600; }
.badge { padding: 5px 14px; border-radius: 999px; color: #fff; font-weight: 700;
         letter-spacing: .02em; }
.badge.ok { background: var(--ok); } .badge.bad { background: var(--bad); }
.reason { flex-basis: 100%; margin: 0; color: var(--muted); }
.reason.bad { color: var(--bad); font-weight: 500; }
main { padding: 18px 28px 40px; display: grid; gap: 18px;
       grid-template-columns: minmax(0, 1.9fr) minmax(340px, 1fr); }
.card { background: #fff; border: 1px solid var(--line); border-radius: 10px; padding: 14px 18px; }
.card h2 { font-size: 15px; margin: 0 0 10px; text-transform: uppercase; letter-spacing: .04em;
           color: var(--muted); }
.wide { grid-column: 1 / -1; }
#scene { height: 640px; }
.controls { display: flex; gap: 12px; align-items: center; margin-top: 8px; }
.controls input[type=range] { flex: 1; }
.controls button { border: 1px solid var(--line); background: #fff; border-radius: 6px;
                   padding: 4px 14px; font: inherit; cursor: pointer; }
#time { font-variant-numeric: tabular-nums; min-width: 92px; text-align: right; }
table { border-collapse: collapse; width: 100%; }
th, td { text-align: left; padding: 5px 6px; border-bottom: 1px solid var(--line);
         vertical-align: top; }
th { font-weight: 500; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.pass td.num:first-of-type { color: var(--ok); font-weight: 600; }
tr.fail td.num:first-of-type { color: var(--bad); font-weight: 700; }
tr.fail { background: #fdf0ef; }
.hint { color: var(--muted); font-size: 13px; margin: 6px 0 0; }
.warn { color: var(--bad); margin: 0 0 6px; }
.figures { display: grid; grid-template-columns: repeat(auto-fill, minmax(330px, 1fr));
           gap: 14px; }
figure { margin: 0; } figure.wide { grid-column: 1 / -1; }
figure img { width: 100%; border: 1px solid var(--line); border-radius: 6px; }
figure.wide img { width: auto; max-width: 100%; max-height: 520px; display: block;
                  margin: 0 auto; }
figcaption { color: var(--muted); font-size: 13px; text-align: center; }
figure.plot { cursor: zoom-in; }
figure.zoom { position: fixed; inset: 0; margin: 0; background: rgba(0,0,0,.8); z-index: 10;
              display: flex; align-items: center; justify-content: center; cursor: zoom-out; }
figure.zoom img { width: auto; max-width: 96vw; max-height: 96vh; background: #fff; }
figure.zoom figcaption { display: none; }
details pre { max-height: 420px; overflow: auto; background: #f7f8fa; padding: 10px;
              border-radius: 6px; font-size: 12px; }
ul.violations { margin: 0; padding-left: 18px; font-size: 13px; }
@media (max-width: 1000px) { main { grid-template-columns: 1fr; } }
"""

_SCRIPT = r"""
(function () {
  const data = JSON.parse(document.getElementById('report-data').textContent);
  const gd = document.getElementById('scene');
  const m = data.motion;
  const traces = data.traces.slice();
  const n = m ? m.drones[0].length : 0;
  const first = traces.length;
  if (m) {
    const k = 0;
    traces.push({type: 'scatter3d', mode: 'lines', name: 'formation triangle',
                 x: [], y: [], z: [], line: {color: '#1e7d43', width: 6}, hoverinfo: 'skip'});
    traces.push({type: 'scatter3d', mode: 'markers', name: 'drones (desired)',
                 x: [], y: [], z: [], text: [], hoverinfo: 'text',
                 marker: {size: 9, color: data.colors.slice(0, n), opacity: 0.95,
                          line: {color: '#111', width: 1}}});
    traces.push({type: 'scatter3d', mode: 'markers', name: 'dog', x: [], y: [], z: [],
                 hoverinfo: 'name', marker: {size: 8, color: '#222', symbol: 'square'}});
    if (m.tracked) {
      traces.push({type: 'scatter3d', mode: 'markers', name: 'drones (tracked)',
                   x: [], y: [], z: [], hoverinfo: 'name',
                   marker: {size: 4, color: '#111', symbol: 'circle-open'}});
    }
  }
  const layout = {margin: {l: 0, r: 0, t: 0, b: 0}, paper_bgcolor: '#fff',
                  legend: {orientation: 'h', x: 0, y: 0, yanchor: 'top', font: {size: 12}},
                  scene: {aspectmode: 'data', xaxis: {title: {text: 'x (m)'}},
                          yaxis: {title: {text: 'y (m)'}}, zaxis: {title: {text: 'z (m)'}},
                          camera: {eye: {x: -1.0, y: -2.35, z: 2.0},
                                   center: {x: 0, y: 0, z: -0.1}}},
                  uirevision: 'keep'};
  function frame(k) {
    const d = m.drones[k];
    const tri = [0, 1, 2, 0].map(i => d[i]);
    const out = [
      {x: tri.map(p => p[0]), y: tri.map(p => p[1]), z: tri.map(p => p[2])},
      {x: d.map(p => p[0]), y: d.map(p => p[1]), z: d.map(p => p[2]),
       text: d.map((p, i) => 'q' + (i + 1) + ' at t = ' + m.t[k].toFixed(2) + ' s')},
      {x: [m.dog[k][0]], y: [m.dog[k][1]], z: [0]}];
    if (m.tracked) {
      const q = m.tracked[k];
      out.push({x: q.map(p => p[0]), y: q.map(p => p[1]), z: q.map(p => p[2])});
    }
    return out;
  }
  function show(k) {
    const f = frame(k);
    const upd = {x: f.map(u => u.x), y: f.map(u => u.y), z: f.map(u => u.z)};
    const idx = f.map((_, j) => first + j);
    Plotly.restyle(gd, upd, idx);
    document.getElementById('time').textContent = 't = ' + m.t[k].toFixed(2) + ' s';
    gd.dataset.frame = String(k);
  }
  document.querySelectorAll('figure.plot').forEach(
    f => f.addEventListener('click', () => f.classList.toggle('zoom')));
  Plotly.newPlot(gd, traces, layout, {responsive: true, displaylogo: false}).then(function () {
    const slider = document.getElementById('slider');
    const play = document.getElementById('play');
    if (!m) {
      document.querySelector('.controls').style.display = 'none';
      gd.dataset.ready = '1';
      return;
    }
    slider.max = String(m.t.length - 1);
    slider.addEventListener('input', () => show(parseInt(slider.value, 10)));
    let timer = null;
    play.addEventListener('click', function () {
      if (timer) { clearInterval(timer); timer = null; play.textContent = 'Play'; return; }
      play.textContent = 'Pause';
      const dt = 1000 * (m.t[m.t.length - 1] - m.t[0]) / Math.max(m.t.length - 1, 1);
      timer = setInterval(function () {
        let k = parseInt(slider.value, 10) + 1;
        if (k >= m.t.length) { k = 0; }
        slider.value = String(k);
        show(k);
      }, Math.max(dt, 30));
    });
    show(0);
    gd.dataset.ready = '1';
  });
})();
"""

_PAGE = Template("""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>$title</title>
<style>$css</style>
<script>$plotly</script>
</head>
<body>
<header>
  <h1>$name</h1>
  <span class="badge $tone" id="verdict" data-status="$status">$verdict</span>
  <span class="hint">planner: $planner</span>
  <p class="reason $tone" id="reason">$reason</p>
</header>
<main>
  <section class="card">
    <h2>Scene and team</h2>
    $unverified
    <div id="scene"></div>
    <div class="controls">
      <button id="play" type="button">Play</button>
      <input id="slider" type="range" min="0" max="0" value="0" step="1"
             aria-label="time">
      <span id="time">t = 0.00 s</span>
    </div>
    <p class="hint">Drag to rotate, scroll to zoom; click a legend entry to hide it. Diamonds
      mark where each check came closest to its limit.</p>
  </section>
  <div>
    <section class="card">
      <h2>Checks against the limits</h2>
      <table id="numbers">
        <tr><th></th><td class="num"><b>value</b></td><td class="num"><b>limit</b></td>
          <td><b>when, who</b></td></tr>
        $numbers
      </table>
    </section>
    <section class="card" style="margin-top: 18px">
      <h2>Run</h2>
      <table>$run</table>
      <details><summary>Team parameters</summary><pre>$team</pre></details>
      <details><summary>report.json</summary><pre>$report_json</pre></details>
    </section>
  </div>
  <div class="wide">$violations</div>
  <div class="wide">$figures</div>
</main>
<script type="application/json" id="report-data">$data</script>
<script>$script</script>
</body>
</html>
""")
