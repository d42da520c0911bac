"""Checks of numeric configuration fields, shared by every frozen configuration dataclass."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from planner.errors import ConfigError

__all__ = ["number"]


def number(field: str, value: Any, *, positive: bool = False, nonnegative: bool = False,
           optional: bool = False) -> float | None:
    """``value`` as a finite float, or a :class:`ConfigError` naming ``field``.

    Parameters
    ----------
    field
        Dotted name shown in the message, e.g. ``limits.clearance_margin``.
    positive, nonnegative
        Also require ``> 0`` or ``>= 0``.
    optional
        ``None`` passes through unchanged.
    """
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"expected a number, got {value!r}", field=field)
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"expected a finite number, got {value!r}", field=field)
    if positive and value <= 0.0:
        raise ConfigError(f"must be > 0, got {value!r}", field=field)
    if nonnegative and value < 0.0:
        raise ConfigError(f"must be >= 0, got {value!r}", field=field)
    return value
