"""ROS ``map_server`` / Nav2 occupancy grids: reading them and merging occupied cells.

The YAML names an image (PGM/PNG/...) and gives ``resolution`` (m/cell), ``origin``
``[x, y, yaw]`` (the pose of the lower-left pixel in G), ``negate``, ``occupied_thresh``,
``free_thresh`` and ``mode`` (``trinary`` default, ``scale`` or ``raw``).

Classification follows Nav2 (DESIGN.md section 6): with ``shade`` in ``[0, 1]``,
``occ = 1 - shade`` (or ``shade`` when ``negate``); occupied if ``occ > occupied_thresh``, free
if ``occ < free_thresh``, unknown otherwise. In ``raw`` mode the pixel value is the occupancy in
percent and 255 is unknown. Two deliberate departures, both towards safety and both because a
binary collision world has no "partly occupied": in ``scale`` mode cells between the thresholds
are unknown, and the grey 205 that Nav2's map saver writes for unknown cells is always unknown
(with the saver's default ``free_thresh = 0.25`` Nav2 itself would load it as free). Unknown cells
are then treated as the scene says (``unknown: occupied`` by default, or ``free``).

Image row 0 is the top of the map (largest y). Occupied cells are merged greedily into
axis-aligned rectangles (widest run first, then grown downwards), which keeps the collision
geometry small: a few hundred boxes for a real map instead of thousands of cells.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from environments.resources import MAX_COORDINATE_M
from planner.errors import SceneError
from planner.validation import number

__all__ = ["MapInfo", "OccupancyMap", "read_map_yaml", "read_map", "merge_rectangles",
           "UNKNOWN", "FREE", "OCCUPIED", "SAVER_UNKNOWN"]

FREE, OCCUPIED, UNKNOWN = 0, 1, -1
#: The grey value Nav2's map saver writes for unknown cells.
SAVER_UNKNOWN = 205

_MAP_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode")


@dataclass(frozen=True)
class MapInfo:
    """The fields of a map YAML, validated.

    Attributes
    ----------
    image
        Path of the image (resolved against the YAML's folder).
    resolution
        Cell size, m, > 0.
    origin
        ``(x, y, yaw)`` of the lower-left pixel in G; m, m, rad.
    negate
        Invert the shade.
    occupied_thresh, free_thresh
        Nav2 thresholds in ``[0, 1]``, ``free_thresh <= occupied_thresh``.
    mode
        ``trinary``, ``scale`` or ``raw``.
    file
        The YAML file.
    """

    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str
    file: str


@dataclass(frozen=True)
class OccupancyMap:
    """A classified grid.

    Attributes
    ----------
    cells
        ``FREE`` (0), ``OCCUPIED`` (1) or ``UNKNOWN`` (-1), shape ``(H, W)``, int8; row 0 is the
        top of the image (largest y).
    info
        The map's YAML fields.
    """

    cells: np.ndarray
    info: MapInfo

    @property
    def shape(self) -> tuple[int, int]:
        return self.cells.shape

    def occupied(self, unknown: str = "occupied") -> np.ndarray:
        """Bool ``(H, W)``: occupied cells, unknown ones counted as ``unknown`` says."""
        occ = self.cells == OCCUPIED
        if unknown == "occupied":
            occ = occ | (self.cells == UNKNOWN)
        return occ

    def rectangles(self, unknown: str = "occupied") -> np.ndarray:
        """Occupied space as rectangles in the map frame, ``(R, 4)`` of ``(x0, y0, x1, y1)``, m.

        The map frame has its origin at the lower-left corner of the image; G is reached by
        rotating by ``origin[2]`` and translating by ``origin[:2]``.
        """
        H = self.cells.shape[0]
        res = self.info.resolution
        r = merge_rectangles(self.occupied(unknown))  # rows/cols in image indices
        if not len(r):
            return np.zeros((0, 4))
        r0, c0, r1, c1 = r.T.astype(float)  # half-open [r0, r1) x [c0, c1)
        return np.column_stack([c0 * res, (H - r1) * res, c1 * res, (H - r0) * res])

    def extent(self) -> tuple[float, float, float, float]:
        """Map-frame extent ``(0, 0, W res, H res)``, m."""
        H, W = self.cells.shape
        return (0.0, 0.0, W * self.info.resolution, H * self.info.resolution)

    def to_global(self, xy: np.ndarray) -> np.ndarray:
        """Map-frame points ``(K, 2)`` to G, m."""
        ox, oy, yaw = self.info.origin
        c, s = math.cos(yaw), math.sin(yaw)
        p = np.atleast_2d(np.asarray(xy, float))
        return np.column_stack([ox + c * p[:, 0] - s * p[:, 1], oy + s * p[:, 0] + c * p[:, 1]])


def merge_rectangles(mask: np.ndarray) -> np.ndarray:
    """Cover the True cells of a mask by disjoint rectangles, greedily.

    Scanning row-major, each uncovered cell starts a rectangle as wide as its run of uncovered
    True cells in that row; it then grows down while the whole span below is True and
    uncovered.

    Parameters
    ----------
    mask
        Bool, shape ``(H, W)``.

    Returns
    -------
    Shape ``(R, 4)`` int: ``(row0, col0, row1, col1)``, half-open.
    """
    m = np.asarray(mask, dtype=bool).copy()
    H, W = m.shape
    out: list[tuple[int, int, int, int]] = []
    rows, cols = np.nonzero(m)
    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        if not m[r, c]:
            continue
        run = m[r, c:]
        width = int(np.argmin(run)) if not run.all() else run.size
        r1 = r + 1
        while r1 < H and m[r1, c:c + width].all():
            r1 += 1
        m[r:r1, c:c + width] = False
        out.append((r, c, r1, c + width))
    return np.asarray(out, dtype=int).reshape(-1, 4)


def _number(data: dict, key: str, file: str, default: Any = None) -> float:
    if key not in data:
        if default is None:
            raise SceneError("missing required field", file=file, field=key)
        return default
    return number(key, data[key], file=file, error=SceneError, bound=MAX_COORDINATE_M)


def read_map_yaml(path: str | Path, data: dict | None = None) -> MapInfo:
    """Read and validate a map YAML (``data``: already parsed contents)."""
    import difflib

    path = Path(path)
    file = str(path)
    if data is None:
        from planner.io.yamlfile import read_yaml

        data = read_yaml(path, error=SceneError, what="map file")
    if not isinstance(data, dict):
        raise SceneError("expected a mapping of map fields", file=file)
    for key in data:
        if key not in _MAP_KEYS:
            close = difflib.get_close_matches(str(key), _MAP_KEYS, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise SceneError(f"unknown map field '{key}'{hint}", file=file, field=str(key))
    if "image" not in data:
        raise SceneError("missing required field", file=file, field="image")
    if not isinstance(data["image"], str) or not data["image"]:
        raise SceneError(f"expected an image file name, got {data['image']!r}", file=file,
                         field="image")
    res = number("resolution", _number(data, "resolution", file), positive=True, unit="m/cell",
                 file=file, error=SceneError)
    origin = data.get("origin", [0.0, 0.0, 0.0])
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise SceneError(f"expected [x, y, yaw] of finite numbers, got {str(origin)[:60]}",
                         file=file, field="origin")
    origin = [number("origin", v, file=file, error=SceneError, bound=MAX_COORDINATE_M)
              for v in origin]
    negate = data.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise SceneError(f"expected 0 or 1, got {negate!r}", file=file, field="negate")
    occ = _number(data, "occupied_thresh", file, 0.65)
    free = _number(data, "free_thresh", file, 0.25)
    for key, v in (("occupied_thresh", occ), ("free_thresh", free)):
        if not 0.0 <= v <= 1.0:
            raise SceneError(f"must be in [0, 1], got {v!r}", file=file, field=key)
    if free > occ:
        raise SceneError(f"free_thresh ({free}) must not exceed occupied_thresh ({occ})",
                         file=file, field="free_thresh")
    mode = data.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        close = difflib.get_close_matches(str(mode), ("trinary", "scale", "raw"), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise SceneError(f"unknown mode {mode!r}, expected trinary, scale or raw{hint}",
                         file=file, field="mode")
    image = Path(data["image"])
    if not image.is_absolute():
        image = path.parent / image
    return MapInfo(image=image, resolution=res, origin=tuple(float(v) for v in origin),
                   negate=bool(negate), occupied_thresh=occ, free_thresh=free, mode=mode,
                   file=file)


def _check_map_size(size: tuple[int, int], info: MapInfo) -> None:
    """Refuse a map this machine cannot hold, before its image is decoded."""
    from environments import resources

    width, height = size
    limit = resources.machine_limits().max_map_cells
    if width * height > limit:
        raise SceneError(f"the map is {width} x {height} = {width * height:.3g} cells; this "
                         f"machine reads maps of at most {limit:.3g} cells (README, resource "
                         "limits)", file=str(info.image), field="image")
    extent = max(width, height) * info.resolution
    if extent > MAX_COORDINATE_M:
        raise SceneError(f"{max(width, height)} cells at {info.resolution:g} m span "
                         f"{extent:.3g} m; at most {MAX_COORDINATE_M:g} m", file=info.file,
                         field="resolution")


def read_map(path: str | Path, data: dict | None = None) -> OccupancyMap:
    """Read a map YAML and its image and classify every cell (Nav2 rules, see module doc)."""
    from PIL import Image, UnidentifiedImageError

    info = read_map_yaml(path, data)
    img_file = str(info.image)
    try:
        with warnings.catch_warnings():
            # Pillow warns (and from 2x its limit raises) on huge images; the map size is
            # checked against this machine's memory below instead, before decoding.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            im = Image.open(info.image)
        with im:
            _check_map_size(im.size, info)
            im.load()
            bands = im.getbands()
            alpha = np.asarray(im.getchannel("A"), dtype=np.uint8) if "A" in bands else None
            if im.mode in ("I;16", "I;16B", "I"):
                raise SceneError(f"unsupported {im.mode} image; expected 8-bit grey or colour",
                                 file=img_file, field="image")
            grey = np.asarray(im.convert("RGB"), dtype=float).mean(axis=2)
    except FileNotFoundError:
        raise SceneError(f"image '{info.image.name}' not found", file=info.file,
                         field="image") from None
    except SceneError:
        raise
    except Image.DecompressionBombError:
        from environments import resources

        limit = min(resources.machine_limits().max_map_cells, 2 * (Image.MAX_IMAGE_PIXELS or 0))
        raise SceneError(f"the image has more than {2 * (Image.MAX_IMAGE_PIXELS or 0):.3g} "
                         f"pixels; maps of at most {limit:.3g} cells are read (README, "
                         "resource limits)", file=img_file, field="image") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise SceneError(f"cannot read the image ({exc.__class__.__name__}: truncated or not "
                         "an image)", file=img_file, field="image") from None
    if grey.ndim != 2 or min(grey.shape) < 1:
        raise SceneError("the image is empty", file=img_file, field="image")
    cells = np.full(grey.shape, UNKNOWN, dtype=np.int8)
    if info.mode == "raw":
        # The pixel is the occupancy in percent; above 100 (Nav2 writes 255) is unknown.
        cells[grey < info.free_thresh * 100.0] = FREE
        cells[grey > info.occupied_thresh * 100.0] = OCCUPIED
        cells[grey > 100.0] = UNKNOWN
    else:
        shade = grey / 255.0
        occ = shade if info.negate else 1.0 - shade
        cells[occ < info.free_thresh] = FREE
        cells[occ > info.occupied_thresh] = OCCUPIED
        cells[np.rint(grey).astype(int) == SAVER_UNKNOWN] = UNKNOWN
    if alpha is not None:
        cells[alpha == 0] = UNKNOWN
    return OccupancyMap(cells=cells, info=info)
