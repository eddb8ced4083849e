"""ROS map_server maps (a yaml file naming a PGM/PNG image) loaded as FREE/OCCUPIED/UNKNOWN grids.

Values follow the ROS map_server wiki and nav2_map_server's ``map_io``. Colour channels are
averaged to a lightness ``v``; the occupancy probability is ``p = (255 - v) / 255``, or ``v / 255``
with ``negate: 1`` (16-bit images use 65535; Pillow rescales a PGM ``maxval`` to full scale).

* ``trinary`` (default): ``p > occupied_thresh`` is OCCUPIED, ``p < free_thresh`` FREE, else
  UNKNOWN. As in nav2, alpha is averaged in as a fourth channel (gray counts three times).
* ``scale``: any alpha < 255 is UNKNOWN, otherwise the same thresholds on the colour average;
  nav2's graded in-between values have no place in a three-state grid and are UNKNOWN here.
* ``raw``: ``round(v)`` 0 is FREE, 100 OCCUPIED, anything else (graded 1..99 too) UNKNOWN;
  ``negate`` is ignored, as in nav2.

Keys ``image``, ``resolution``, ``origin``, ``negate``, ``occupied_thresh``, ``free_thresh`` are
required, ``mode`` is optional; other or repeated keys are errors (only YAML comments are
ignored). Only ``origin`` yaw 0 is supported.
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray
from PIL import Image, UnidentifiedImageError

FREE: int = 0
OCCUPIED: int = 1
UNKNOWN: int = -1

_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_KEYS = (*_REQUIRED, "mode")
_MODES = ("trinary", "scale", "raw")


class MapError(ValueError):
    """Raised with a message naming the file and what is wrong."""


class _Loader(yaml.SafeLoader):
    """Safe YAML loader that also reads exponent floats without a dot (``5e-2``), as yaml-cpp does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _number(value: object, what: str, where: str) -> float:
    # bool is an int in Python, but `resolution: true` is surely a mistake.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise MapError(f"{where}: {what} must be a number, got {type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise MapError(f"{where}: {what} must be finite, got {out}")
    return out


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """An axis-aligned occupancy grid in the world frame.

    Attributes:
        cells: (H, W) int8 of FREE/OCCUPIED/UNKNOWN, read-only; row 0 is the bottom row of the
            image (y = origin_y), column 0 is x = origin_x.
        resolution_m: cell edge length [m].
        origin_xy: world coordinates [m] of the lower-left corner of cell (0, 0).
        source: path of the yaml file, or ``"<array>"``.
    """

    cells: NDArray[np.int8]
    resolution_m: float
    origin_xy: tuple[float, float]
    source: str = "<array>"

    def __post_init__(self) -> None:
        where = self.source
        cells = np.asarray(self.cells)
        if cells.ndim != 2 or cells.size == 0 or not np.issubdtype(cells.dtype, np.integer):
            raise MapError(f"{where}: cells must be a non-empty 2-D integer array, got {cells.dtype} {cells.shape}")
        bad = ~np.isin(cells, (FREE, OCCUPIED, UNKNOWN))
        if bad.any():
            raise MapError(f"{where}: cells hold a value other than FREE/OCCUPIED/UNKNOWN: {cells[bad][0]}")
        res = _number(self.resolution_m, "resolution", where)
        if res <= 0.0:
            raise MapError(f"{where}: resolution must be > 0 m/cell, got {res}")
        if len(self.origin_xy) != 2:
            raise MapError(f"{where}: origin_xy must be (x, y), got {self.origin_xy!r}")
        origin = (_number(self.origin_xy[0], "origin x", where), _number(self.origin_xy[1], "origin y", where))
        # A private read-only copy keeps the frozen map from changing under its users.
        frozen = cells.astype(np.int8, copy=True)
        frozen.flags.writeable = False
        object.__setattr__(self, "cells", frozen)
        object.__setattr__(self, "resolution_m", res)
        object.__setattr__(self, "origin_xy", origin)

    @classmethod
    def from_array(
        cls, cells: ArrayLike, resolution_m: float, origin_xy: tuple[float, float], *, source: str = "<array>"
    ) -> OccupancyMap:
        """Validated map from an (H, W) array of FREE/OCCUPIED/UNKNOWN, row 0 at the bottom.

        Raises:
            MapError: if the cells, resolution or origin are not valid.
        """
        return cls(np.asarray(cells), resolution_m, origin_xy, source)

    @property
    def obstacle(self) -> NDArray[np.bool_]:
        """(H, W) True where OCCUPIED or UNKNOWN: unknown space counts as an obstacle."""
        return np.asarray(self.cells != FREE)

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the grid [m]."""
        h, w = self.cells.shape
        return (w * self.resolution_m, h * self.resolution_m)

    def counts(self) -> dict[str, int]:
        """Number of cells in each state, keys ``free``, ``occupied`` and ``unknown``."""
        states = (("free", FREE), ("occupied", OCCUPIED), ("unknown", UNKNOWN))
        return {name: int(np.count_nonzero(self.cells == value)) for name, value in states}

    def world_to_cell(self, points: ArrayLike) -> NDArray[np.intp]:
        """(N, 2) (row, col) of the cells containing world points (N, 2) [m]; no bounds check.

        Results may lie outside the grid. A point on a cell edge belongs to the cell above/right
        of it, up to floating-point rounding.

        Raises:
            ValueError: if points is not (N, 2) or not finite.
        """
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError("points must be finite")
        ox, oy = self.origin_xy
        rows = np.floor((pts[:, 1] - oy) / self.resolution_m)
        cols = np.floor((pts[:, 0] - ox) / self.resolution_m)
        return np.column_stack((rows, cols)).astype(np.intp)

    def cell_center(self, rows: ArrayLike, cols: ArrayLike) -> NDArray[np.float64]:
        """(N, 2) world xy [m] of the centres of cells (rows, cols), broadcast and flattened; no bounds check."""
        r, c = np.broadcast_arrays(np.asarray(rows, dtype=np.float64), np.asarray(cols, dtype=np.float64))
        ox, oy = self.origin_xy
        return np.column_stack((ox + (c.ravel() + 0.5) * self.resolution_m, oy + (r.ravel() + 0.5) * self.resolution_m))


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError(f"{path}: map yaml file does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"{path}: cannot read map yaml file: {exc}") from exc
    try:
        root = yaml.compose(text, Loader=_Loader)
        doc = yaml.load(text, Loader=_Loader)  # _Loader is a SafeLoader: no arbitrary objects
    except yaml.YAMLError as exc:
        detail, mark = str(exc), getattr(exc, "problem_mark", None)
        if isinstance(exc, yaml.MarkedYAMLError) and mark is not None:  # one line instead of PyYAML's excerpt
            what = " ".join(filter(None, (exc.context, exc.problem)))
            detail = f"{what} at line {mark.line + 1}, column {mark.column + 1}"
        raise MapError(f"{path}: invalid YAML syntax: {detail}") from exc
    if not isinstance(doc, dict):
        raise MapError(f"{path}: map yaml must be a mapping of keys to values, got {type(doc).__name__}")
    # PyYAML keeps the last of repeated keys without a word; the node tree still has them all.
    seen: set[str] = set()
    for key_node, _ in root.value if isinstance(root, yaml.MappingNode) else ():
        if isinstance(key_node, yaml.ScalarNode):
            if key_node.value in seen:
                raise MapError(f"{path}: duplicate key '{key_node.value}'")
            seen.add(key_node.value)
    unknown = sorted(str(k) for k in doc if k not in _KEYS)
    if unknown:
        raise MapError(f"{path}: unknown key(s) {unknown}; a map yaml has only {list(_KEYS)}")
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise MapError(f"{path}: missing required key(s) {missing}")
    return doc


def _read_image(path: Path, where: str) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, float]:
    """Colour-average lightness (H, W), alpha (H, W) or None, and the full-scale value (255 or 65535)."""
    if not path.exists():
        raise MapError(f"{where}: image file {path} does not exist")
    if path.is_file() and path.stat().st_size == 0:
        raise MapError(f"{where}: image file {path} is empty (0 bytes)")
    try:
        with Image.open(path) as opened:
            opened.load()
            im: Image.Image = opened
            if im.mode in ("1", "P", "PA"):  # bilevel and palette images: expand to real pixel values
                im = im.convert("RGBA" if im.mode == "PA" or "transparency" in im.info else "RGB")
            pixels = np.asarray(im).astype(np.float64)
            mode = im.mode
    except UnidentifiedImageError:
        raise MapError(f"{where}: image file {path} is not an image (unrecognised format)") from None
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        raise MapError(f"{where}: cannot read image file {path}: {exc}") from exc
    if pixels.size == 0:
        raise MapError(f"{where}: image file {path} has no pixels")
    if mode in ("L", "RGB"):
        return pixels.reshape(*pixels.shape[:2], -1).mean(axis=2), None, 255.0
    if mode in ("LA", "RGBA"):
        return pixels[..., :-1].mean(axis=2), pixels[..., -1], 255.0
    if mode == "I" or mode.startswith("I;16"):
        # Pillow rescales 16-bit PGM maxval to 65535; a 32-bit "I" image outside that range is not a map.
        if pixels.min() < 0 or pixels.max() > 65535:
            raise MapError(f"{where}: image file {path} has values outside 0..65535")
        return pixels, None, 65535.0
    raise MapError(f"{where}: image file {path} has unsupported pixel mode {mode!r}")


def load_map_yaml(path: str | Path) -> OccupancyMap:
    """Load a ROS map_server map: the yaml at ``path`` and the image it names.

    The image path is taken relative to the yaml's folder unless absolute. Semantics are in
    the module docstring.

    Raises:
        MapError: naming the file and the problem, for any unreadable, malformed or
            unsupported yaml or image (including a nonzero origin yaw).
    """
    yaml_path = Path(path)
    where = str(yaml_path)
    doc = _read_yaml(yaml_path)

    image = doc["image"]
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"{where}: image must be a non-empty file name, got {image!r}")
    resolution = _number(doc["resolution"], "resolution", where)
    if resolution <= 0.0:
        raise MapError(f"{where}: resolution must be > 0 m/px, got {resolution}")
    origin = doc["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapError(f"{where}: origin must be a list [x, y, yaw] of 3 numbers, got {origin!r}")
    ox, oy, yaw = (_number(v, f"origin[{i}]", where) for i, v in enumerate(origin))
    if yaw != 0.0:
        raise MapError(f"{where}: origin yaw {yaw} is unsupported (only axis-aligned maps, yaw 0)")
    negate = doc["negate"]
    # yaml-cpp (nav2) also reads true/false here; bool is an int, so those pass as 1/0.
    if not isinstance(negate, int) or negate not in (0, 1):
        raise MapError(f"{where}: negate must be 0 or 1, got {negate!r}")
    occupied_thresh = _number(doc["occupied_thresh"], "occupied_thresh", where)
    free_thresh = _number(doc["free_thresh"], "free_thresh", where)
    for name, value in (("occupied_thresh", occupied_thresh), ("free_thresh", free_thresh)):
        if not 0.0 <= value <= 1.0:
            raise MapError(f"{where}: {name} must be in [0, 1], got {value}")
    if free_thresh >= occupied_thresh:
        raise MapError(f"{where}: free_thresh {free_thresh} must be < occupied_thresh {occupied_thresh}")
    mode = doc.get("mode", "trinary")
    if mode not in _MODES:
        raise MapError(f"{where}: unknown mode {mode!r}; expected one of {list(_MODES)}")

    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    lightness, alpha, full = _read_image(image_path, where)

    cells = np.full(lightness.shape, UNKNOWN, dtype=np.int8)
    if mode == "raw":
        raw = np.floor(lightness / full * 255.0 + 0.5)  # half away from zero, like std::round
        cells[raw == 0] = FREE
        cells[raw == 100] = OCCUPIED
    else:
        if mode == "trinary" and alpha is not None:
            lightness = (3.0 * lightness + alpha) / 4.0
        p = lightness / full if negate else (full - lightness) / full
        cells[p > occupied_thresh] = OCCUPIED
        cells[p < free_thresh] = FREE
        if mode == "scale" and alpha is not None:
            cells[alpha < 255.0] = UNKNOWN
    # Image row 0 is the top; grid row 0 is the bottom (y = origin_y).
    return OccupancyMap(np.flipud(cells), resolution, (ox, oy), where)
