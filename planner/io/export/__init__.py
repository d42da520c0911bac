"""Flight-stack exports of a desired trajectory: PX4 offboard, Crazyswarm2, and lab-local setpoints.

Each exporter takes the desired trajectory (any object with ``t``, ``dog`` and ``motion``, e.g.
:class:`planner.model.smoothing.DesiredTrajectory`) and a folder:

- :func:`export_px4`: ``px4_msgs/msg/TrajectorySetpoint`` setpoints in PX4's NED frame, CSV per
  drone and a ROS 2 bag (:mod:`planner.io.export.px4`, frames in :mod:`planner.io.export.frames`).
- :func:`export_crazyswarm`: piecewise 7th-order polynomial CSVs for Crazyswarm2's
  ``uploadTrajectory`` (:mod:`planner.io.export.crazyswarm`).
- :func:`export_local`: the paper's mixed virtual-hardware setpoints in the dog's frame, checked
  against a lab volume (:mod:`planner.io.export.local`).
- :func:`export_foxglove`: a Foxglove recording (``plan.mcap``: scene, frames, team, paths and
  the formation's scalar series) and a layout for it (:mod:`planner.io.export.foxglove`).

:func:`export_all` runs any subset, each into ``out_dir/<format>/``, and is what
``plan-from-map --export px4,crazyswarm,local,foxglove`` calls. See ``planner/io/export/README.md``.
"""

from __future__ import annotations

import difflib
import inspect
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from planner.errors import ConfigError, InputError

__all__ = [
    "FORMATS",
    "LabVolume",
    "LocalExportResult",
    "LocalOrigin",
    "export_all",
    "export_crazyswarm",
    "export_foxglove",
    "export_local",
    "export_px4",
    "fit_crazyswarm",
    "parse_formats",
    "px4_setpoints",
]

#: Where each public name lives. The exporters are imported on first use (PEP 562), so that
#: ``planner.pipeline``, which reads :data:`FORMATS`, does not import rosbags, the MCAP writer
#: and the rest for a run that exports nothing (about 0.2 s of every ``plan-from-map``).
_LAZY = {"LabVolume": "local", "LocalExportResult": "local", "export_local": "local",
         "LocalOrigin": "frames", "export_crazyswarm": "crazyswarm",
         "fit_crazyswarm": "crazyswarm", "export_foxglove": "foxglove", "export_px4": "px4",
         "px4_setpoints": "px4"}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"{__name__}.{module}"), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


#: Format names accepted by :func:`export_all`, ``planner.run`` and ``--export``, in the order
#: they run (the one list of them; ``planner.pipeline.EXPORTS`` is this tuple).
FORMATS: tuple[str, ...] = ("px4", "crazyswarm", "local", "foxglove")

#: Arguments :func:`export_all` fills in itself for every exporter that takes them.
_CONTEXT = ("desired", "out_dir", "team", "scene", "tracked")


def _exporters() -> dict[str, Callable[..., Any]]:
    from planner.io.export.crazyswarm import export_crazyswarm
    from planner.io.export.foxglove import export_foxglove
    from planner.io.export.local import export_local
    from planner.io.export.px4 import export_px4

    return {"px4": export_px4, "crazyswarm": export_crazyswarm, "local": export_local,
            "foxglove": export_foxglove}


def parse_formats(formats: str | Sequence[str], *, option: str = "--export") -> tuple[str, ...]:
    """Check export format names; accepts ``"px4,local"`` or ``["px4", "local"]``.

    Returns
    -------
    The distinct names in the order given.

    Raises
    ------
    InputError
        Naming ``option``, for an unknown name (with a did-you-mean) or an empty list.
    """
    if isinstance(formats, str):
        names = [f.strip() for f in formats.split(",")]
    elif isinstance(formats, Sequence):
        names = [f.strip() if isinstance(f, str) else f for f in formats]
    else:
        raise InputError(f"expected format names ({', '.join(FORMATS)}), got {formats!r}",
                         field=option)
    out: list[str] = []
    for name in names:
        if not isinstance(name, str) or not name:
            raise InputError(f"empty or non-text format name in {formats!r}; choose from "
                             f"{', '.join(FORMATS)}", field=option)
        key = name.lower()
        if key not in FORMATS:
            close = difflib.get_close_matches(key, FORMATS, n=1, cutoff=0.5)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise InputError(f"unknown export format '{name}'{hint} (choose from "
                             f"{', '.join(FORMATS)})", field=option)
        if key not in out:
            out.append(key)
    if not out:
        raise InputError(f"no export format given; choose from {', '.join(FORMATS)}",
                         field=option)
    return tuple(out)


def _check_options(options: Mapping[str, Mapping[str, Any]] | None,
                   formats: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    if options is None:
        return {f: {} for f in formats}
    if not isinstance(options, Mapping):
        raise ConfigError(f"expected a mapping of format -> keyword options, got "
                          f"{type(options).__name__}", field="export.options")
    funcs = _exporters()
    out: dict[str, dict[str, Any]] = {f: {} for f in formats}
    for fmt, kwargs in options.items():
        if fmt not in FORMATS:
            close = difflib.get_close_matches(str(fmt), FORMATS, n=1, cutoff=0.5)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ConfigError(f"options for unknown format '{fmt}'{hint}",
                              field="export.options")
        if not isinstance(kwargs, Mapping):
            raise ConfigError(f"expected a mapping of keyword options, got {kwargs!r}",
                              field=f"export.options.{fmt}")
        params = [p for p in inspect.signature(funcs[fmt]).parameters
                  if p not in _CONTEXT]
        for key in kwargs:
            if key not in params:
                close = difflib.get_close_matches(str(key), params, n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ConfigError(f"unknown option '{key}' for the {fmt} export{hint}",
                                  field=f"export.options.{fmt}.{key}")
        if fmt in out:
            out[fmt] = dict(kwargs)
    return out


def export_all(desired: Any, out_dir: str | Path,
               formats: str | Sequence[str] = FORMATS, *,
               options: Mapping[str, Mapping[str, Any]] | None = None,
               team: Any | None = None, scene: Any | None = None, tracked: Any | None = None,
               option_name: str = "--export") -> dict[str, list[Path]]:
    """Run the chosen exports, each into ``out_dir/<format>/``.

    Every format is written into a temporary folder beside its destination and moved into
    place only when all formats succeeded, so a failure leaves no partial export and an earlier
    export of the same format is replaced only by a complete one.

    Parameters
    ----------
    desired
        The desired trajectory (``t``, ``dog``, ``motion``).
    out_dir
        Parent folder (``DIR/export`` for ``plan-from-map``).
    formats
        Any of :data:`FORMATS`, as a sequence or a comma-separated string.
    options
        Keyword options per format, e.g. ``{"px4": {"rate_hz": 100.0}, "local":
        {"lab_volume": LabVolume(size=(4, 4, 2))}}``; unknown keys are rejected.
    team
        The :class:`planner.model.formation.Team`, passed to every exporter (speed and acceleration
        limits in the manifests, the drone radius as the lab margin).
    scene, tracked
        The :class:`environments.scene.Scene` and the simulated flight, passed to the exporters
        that draw them (``foxglove``); either may be None.
    option_name
        How the caller names the format list in error messages (the CLI's ``--export``).

    Returns
    -------
    Paths written per format (for ``local``, :attr:`LocalExportResult.paths`).

    Raises
    ------
    InputError
        Unknown format (naming ``option_name``), unknown option, bad trajectory or option value.
    """
    from planner.io.export._input import as_export_trajectory
    from planner.io.export.local import LocalExportResult

    fmts = parse_formats(formats, option=option_name)
    opts = _check_options(options, fmts)
    as_export_trajectory(desired)  # fail on a bad trajectory before creating anything
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    funcs = _exporters()
    staged: dict[str, tuple[Path, list[Path]]] = {}
    try:
        for fmt in fmts:
            tmp = Path(tempfile.mkdtemp(prefix=f".{fmt}-", dir=out_dir))
            tmp.chmod(0o755)  # mkdtemp's 0700 would stay on the final folder
            staged[fmt] = (tmp, [])
            takes = inspect.signature(funcs[fmt]).parameters
            extra = {k: v for k, v in (("scene", scene), ("tracked", tracked)) if k in takes}
            result = funcs[fmt](desired, tmp, team=team, **extra, **opts[fmt])
            paths = list(result.paths) if isinstance(result, LocalExportResult) else result
            staged[fmt] = (tmp, [Path(p).relative_to(tmp) for p in paths])
    except BaseException:
        for tmp, _ in staged.values():
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    written: dict[str, list[Path]] = {}
    for fmt, (tmp, rel) in staged.items():
        dest = out_dir / fmt
        if dest.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{fmt}-old-", dir=out_dir))
            dest.rename(old / fmt)
            tmp.rename(dest)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(dest)
        written[fmt] = [dest / r for r in rel]
    return written
