"""Checks of numeric configuration fields, shared by every frozen configuration dataclass and
by the scene parser: one place says what a valid number is and how a bad one is reported."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from planner.errors import ConfigError, InputError

__all__ = ["number", "short_repr"]


def number(field: str, value: Any, *, positive: bool = False, nonnegative: bool = False,
           optional: bool = False, unit: str = "", file: str | None = None,
           error: type[InputError] = ConfigError,
           bound: float | None = None) -> float | None:
    """``value`` as a finite float, or an error naming ``field`` (and ``file``).

    Parameters
    ----------
    field
        Dotted name shown in the message, e.g. ``limits.clearance_margin``.
    positive, nonnegative
        Also require ``> 0`` or ``>= 0``.
    optional
        ``None`` passes through unchanged.
    unit
        Unit named in the bound's message (``must be > 0 m/s``), e.g. ``"m"``, ``"s"``.
    file
        The input file the value came from, named in the message.
    error
        The :class:`planner.errors.InputError` subclass raised (``SceneError`` for scene
        files); default :class:`ConfigError`.
    bound
        Also require ``|value| <= bound`` (scene coordinates and sizes: FCL crashes the process
        on huge ones, see ``environments.resources``).
    """
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"expected a number, got {short_repr(value)}", file=file, field=field)
    try:
        value = float(value)
    except OverflowError:  # an integer such as 10**400
        raise error(f"number too large for a float, got {short_repr(value)}", file=file,
                    field=field) from None
    if not math.isfinite(value):
        raise error(f"expected a finite number, got {value!r}", file=file, field=field)
    suffix = f" {unit}" if unit else ""
    if bound is not None and abs(value) > bound:
        raise error(f"must be within +-{bound:g}{suffix}, got {value:g}", file=file,
                    field=field)
    if positive and value <= 0.0:
        raise error(f"must be > 0{suffix}, got {value!r}", file=file, field=field)
    if nonnegative and value < 0.0:
        raise error(f"must be >= 0{suffix}, got {value!r}", file=file, field=field)
    return value


def short_repr(value: Any, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters (a 400-digit integer stays one short line)."""
    try:
        text = repr(value)
    except ValueError:  # an integer beyond Python's digit limit for str()
        return "an integer with thousands of digits"
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"
