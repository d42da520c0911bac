"""Reading the project's YAML inputs (scene files, map YAMLs, team files, ``-O`` values) strictly.

Two departures from :func:`yaml.safe_load`, both because a safety tool must read exactly what the
user wrote (DESIGN.md section 4):

- A key given twice in one mapping is bad input. PyYAML keeps the last value silently, so a
  second ``obstacles: []`` would drop a wall. The error names the key and both lines.
- Numbers are resolved as YAML 1.2 reads them: ``1e-5`` and ``3E+2`` are floats. PyYAML follows
  YAML 1.1, which wants a dot in the mantissa and a sign in the exponent, and reads them as text.

Nesting deep enough to exhaust Python's recursion (thousands of ``[``) is reported as bad input
instead of escaping as a ``RecursionError``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import yaml

from planner.errors import InputError, SceneError

__all__ = ["parse_yaml", "read_yaml", "MAX_YAML_BYTES"]

#: Largest YAML file read, bytes: far above any scene or map YAML, far below what would strain
#: memory while parsing (PyYAML holds about 100 bytes per token).
MAX_YAML_BYTES = 16 * 1024 * 1024

# YAML 1.2 core schema floats: a dot or an exponent (plain integers stay integers); the 1.1
# forms PyYAML already knows, such as 1_000.5 and .inf, still match their own resolver.
_FLOAT_12 = re.compile(r"""^[-+]?(?:[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                                  |[0-9][0-9_]*[eE][-+]?[0-9]+
                                  |\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?)$""", re.X)


class _DuplicateKey(yaml.MarkedYAMLError):
    """A mapping repeats a key; ``first`` and ``second`` are 1-based line numbers."""

    def __init__(self, key: Any, first: int, second: int, mark: Any) -> None:
        super().__init__(problem=f"duplicate key '{key}' at lines {first} and {second}",
                         problem_mark=mark)
        self.key = key


def _with_yaml12_floats(resolvers: dict) -> dict:
    """A copy of a loader's implicit resolvers with :data:`_FLOAT_12` tried first."""
    out = {k: list(v) for k, v in resolvers.items()}
    for first in "-+0123456789.":
        out[first] = [("tag:yaml.org,2002:float", _FLOAT_12), *out.get(first, [])]
    return out


# libyaml's parser when PyYAML was built with it (about ten times faster on large files); the
# constructor and resolver below are the Python ones either way.
_BASE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _StrictLoader(_BASE_LOADER):  # type: ignore[misc, valid-type]
    """SafeLoader that refuses duplicate keys and reads YAML 1.2 floats (module docstring)."""

    # A class attribute of PyYAML's loaders; a copy, so plain SafeLoader is unchanged.
    yaml_implicit_resolvers = _with_yaml12_floats(_BASE_LOADER.yaml_implicit_resolvers)

    def construct_mapping(self, node: Any, deep: bool = False) -> dict:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            try:
                key = self.construct_object(key_node, deep=True)
                hash(key)
            except TypeError:
                continue  # SafeLoader reports an unhashable key itself
            line = key_node.start_mark.line + 1
            if key in seen and key != "<<":
                raise _DuplicateKey(key, seen[key], line, key_node.start_mark)
            seen[key] = line
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str, *, file: str | os.PathLike | None = None, field: str | None = None,
               error: type[InputError] = SceneError) -> Any:
    """Parse YAML text strictly.

    Parameters
    ----------
    text
        The document.
    file, field
        Named in every error (``field`` e.g. ``--team`` or ``-O``).
    error
        The :class:`planner.errors.InputError` subclass raised.

    Raises
    ------
    InputError
        ``error``, one line: a duplicate key (with both lines), a syntax error (with its line
        and column), or nesting too deep to read.
    """
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except _DuplicateKey as exc:
        raise error(exc.problem, file=file, field=field or str(exc.key)) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise error(f"invalid YAML{where}: {problem}", file=file, field=field) from None
    except RecursionError:
        raise error("invalid YAML: nested too deeply to read", file=file, field=field) from None
    except ValueError as exc:  # e.g. an integer beyond Python's 4300-digit conversion limit
        raise error(f"invalid YAML: {str(exc).splitlines()[0][:80]}", file=file,
                    field=field) from None


def read_yaml(path: str | os.PathLike, *, field: str | None = None,
              error: type[InputError] = SceneError, what: str = "file") -> Any:
    """Read and :func:`parse_yaml` a file; ``None`` for an empty document.

    Raises
    ------
    InputError
        ``error`` naming the file: not found, unreadable, not text, larger than
        :data:`MAX_YAML_BYTES`, or as :func:`parse_yaml`.
    """
    p = Path(path)
    file = os.fspath(path)
    try:
        size = p.stat().st_size
        if p.is_file() and size > MAX_YAML_BYTES:
            raise error(f"{what} is {size / 2**20:.0f} MiB; a YAML input may be at most "
                        f"{MAX_YAML_BYTES // 2**20} MiB", file=file, field=field)
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"no such {what}", file=file, field=field) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"cannot read the {what} ({exc.__class__.__name__})", file=file,
                    field=field) from None
    return parse_yaml(text, file=file, field=field, error=error)
