"""The files a micro-benchmark leaves: its summary as JSON and one CSV row per measured call,
and the machine it ran on."""

from __future__ import annotations

import csv
import json
import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def write_summary_and_rows(out: str | Path, stem: str, summary: dict[str, Any],
                           rows: Sequence[dict[str, Any]]) -> Path:
    """Write ``OUT/STEM.json`` (``summary``, numbers as floats) and ``OUT/STEM.csv`` (``rows``,
    the columns those of the first row), creating ``out``; returns ``out`` as a path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(summary, indent=2, default=float))
    with open(out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return out


def machine() -> dict[str, Any]:
    """The machine a benchmark ran on, for its summary: cores, the load averages over 1, 5
    and 15 minutes (NaN where the platform has none) and the Python version."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"cpus": os.cpu_count(), "load_avg_1_5_15": list(load),
            "python": platform.python_version()}
