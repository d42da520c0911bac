"""Figures of a suite run (matplotlib, Agg): read ``results.json``'s document, write PNGs.

* ``success_vs_width_<family>.png``: verified success against the swept width, one row per
  planner, with the physical limit (and the fixed-theta and paper-shape bounds) as vertical
  lines;
* ``solve_time_vs_width_<family>.png``: solve time against width;
* ``narrowest_passed.png``: narrowest width passed per planner and family, over the limit;
* ``scaling_drones.png`` / ``scaling_route.png``: solve time against the number of drones and
  the route length.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_plots", "main"]

_COLOURS = {"paper": "tab:gray", "fixed-theta": "tab:orange", "nlp": "tab:blue",
            "mpc": "tab:green", "ompl": "tab:purple"}
#: Marker by run status; all filled kinds, drawn hollow when the run did not succeed.
_MARKERS = {"ok": "o", "unsafe": "X", "rejected": "o", "infeasible": "s", "failed": "s",
            "timeout": "v", "error": "D"}


def _figure(*args: Any, **kwargs: Any) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kwargs)


def _close(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _limit_label(fam: dict[str, Any]) -> str:
    """``physical limit along the route`` (the oracle's) or ``straight-gap bound``."""
    method = str(fam.get("limit_method") or "")
    return "physical limit along the route" if method.startswith("oracle") else \
        "physical limit (straight-gap bound)"


def _bounds(ax: Any, fam: dict[str, Any]) -> None:
    keys = [("limit_m", "-", _limit_label(fam)), ("fixed_theta_m", "--", "fixed-theta bound"),
            ("paper_shape_m", ":", "paper shape")]
    if fam.get("straight_limit_m") and fam.get("straight_limit_m") != fam.get("limit_m"):
        keys.append(("straight_limit_m", "-.", "straight-gap bound"))
    for key, style, label in keys:
        v = fam.get(key)
        if v:
            ax.axvline(v, color="k", linestyle=style, linewidth=1.0, label=f"{label} {v:.3f} m")


def _success_plot(name: str, fam: dict[str, Any], folder: Path) -> Path | None:
    planners = [p for p, s in fam["planners"].items() if s["available"] and s["runs"]]
    if not planners:
        return None
    fig, ax = _figure(figsize=(8, 1.2 + 0.55 * len(planners)))
    for row, p in enumerate(planners):
        for r in fam["planners"][p]["runs"]:
            if r["x_value"] is None:
                continue
            ok = r["success"]
            ax.scatter([r["x_value"]], [row], marker=_MARKERS.get(r["status"], "o"),
                       color=_COLOURS.get(p, "k") if ok else "white",
                       edgecolors=_COLOURS.get(p, "k"), s=45, zorder=3)
    _bounds(ax, fam)
    ax.set_yticks(range(len(planners)), planners)
    ax.set_ylim(-0.7, len(planners) - 0.3)
    ax.set_xlabel(fam.get("x_label", "passage width (m)"))
    ax.set_title(f"{name}: verified success (filled) against width\n"
                 "hollow: failed (X unsafe, square no plan, v timeout)", fontsize=9)
    ax.invert_xaxis()
    ax.grid(axis="x", alpha=0.3)
    ax.legend(loc="upper left", fontsize=7, bbox_to_anchor=(1.0, 1.0))
    return _close(fig, folder / f"success_vs_width_{name}.png")


def _time_plot(name: str, fam: dict[str, Any], folder: Path, file: str,
               log_x: bool = False) -> Path | None:
    drawn = False
    fig, ax = _figure(figsize=(7, 4))
    for p, s in fam["planners"].items():
        pts = sorted((r["x_value"], r["solve_time_s"], r["success"]) for r in s["runs"]
                     if r["x_value"] is not None and r["solve_time_s"] is not None)
        if not pts:
            continue
        x, y, ok = (np.array(v) for v in zip(*pts, strict=True))
        ax.plot(x, y, "-", color=_COLOURS.get(p, "k"), alpha=0.6, label=p)
        ax.scatter(x[ok], y[ok], color=_COLOURS.get(p, "k"), s=20)
        ax.scatter(x[~ok], y[~ok], facecolors="white", edgecolors=_COLOURS.get(p, "k"), s=20)
        drawn = True
    if not drawn:
        import matplotlib.pyplot as plt

        plt.close(fig)
        return None
    if fam.get("limit_m"):
        _bounds(ax, fam)
        ax.invert_xaxis()
    ax.set_yscale("log")
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel(fam.get("x_label", "passage width (m)"))
    ax.set_ylabel("solve time (s, log)")
    ax.set_title(f"{name}: solve time (filled: verified success)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return _close(fig, folder / file)


def _narrowest_plot(results: dict[str, Any], folder: Path) -> Path | None:
    fams = {n: f for n, f in results["families"].items() if f.get("limit_m")}
    if not fams:
        return None
    planners = list(next(iter(fams.values()))["planners"])
    fig, ax = _figure(figsize=(max(7, 1.2 * len(fams)), 4.5))
    width = 0.8 / max(1, len(planners))
    x = np.arange(len(fams))
    for k, p in enumerate(planners):
        vals = [f["planners"][p]["narrowest_passed_m"] for f in fams.values()]
        h = [np.nan if v is None else v for v in vals]
        ax.bar(x + (k - (len(planners) - 1) / 2) * width, h, width, color=_COLOURS.get(p, "k"),
               label=p)
    methods = {f.get("limit_method") for f in fams.values()}
    what = ("straight-gap bound at each family's offset" if methods == {"straight-gap bound"}
            else "physical limit (each family's own)")
    for j, f in enumerate(fams.values()):
        ax.hlines(f["limit_m"], j - 0.45, j + 0.45, colors="k", linewidth=1.5,
                  label=what if j == 0 else None)
    ax.set_xticks(x, list(fams), rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("narrowest width passed (m)")
    lo = min(f["limit_m"] for f in fams.values())
    ax.set_ylim(0.9 * lo, None)
    ax.set_title("Narrowest passage passed (verified on the tracked trajectory)")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(axis="y", alpha=0.3)
    return _close(fig, folder / "narrowest_passed.png")


def write_plots(results: dict[str, Any], out: str | os.PathLike) -> list[Path]:
    """Every figure of a run into ``out``; returns the files written."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path | None] = []
    for name, fam in results["families"].items():
        if name == "scaling-drones":
            paths.append(_time_plot(name, fam, folder, "scaling_drones.png"))
        elif name == "scaling-route":
            paths.append(_time_plot(name, fam, folder, "scaling_route.png", log_x=True))
        else:
            paths.append(_success_plot(name, fam, folder))
            paths.append(_time_plot(name, fam, folder, f"solve_time_vs_width_{name}.png"))
    paths.append(_narrowest_plot(results, folder))
    return [p for p in paths if p is not None]


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.plots DIR``: redraw the figures of a finished run."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m benchmarks.plots")
    ap.add_argument("out", help="folder holding results.json")
    args = ap.parse_args(argv)
    path = Path(args.out) / "results.json"
    try:
        results = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        print(f"{path}: cannot read results: {exc}", file=__import__("sys").stderr)
        return 2
    for p in write_plots(results, args.out):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
