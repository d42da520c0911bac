"""The files a micro-benchmark leaves: its summary as JSON and one CSV row per measured call."""

from __future__ import annotations

import csv
import json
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
