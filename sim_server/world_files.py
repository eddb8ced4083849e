"""Worlds from files: polygon worlds in TOML and ROS map_server maps.

A polygon world file::

    name = "warehouse"
    bounds = [0.0, 0.0, 30.0, 20.0]      # x_min, y_min, x_max, y_max [m]
    start = [2.0, 2.0]                   # optional anchor for auto-placed starts
    [[obstacle]]
    rect = [5.0, 5.0, 6.0, 15.0]         # x0, y0, x1, y1 [m]
    [[obstacle]]
    polygon = [[10, 2], [14, 2], [12, 6]]

Unknown keys are errors. A map's unknown cells and everything outside its image are obstacles.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from realm_swarm.config import read_toml_file
from sim_server.builtin_worlds import BuiltinWorld
from sim_server.mapfile import load_map_yaml
from sim_server.world import GridWorld, Polygon, PolygonWorld, World, rectangle


class WorldFileError(ValueError):
    """A world file that cannot be used; the message names the file and the problem."""


def load_polygon_toml(path: str | Path) -> BuiltinWorld:
    """Load a polygon world from TOML (see the module docstring for the format)."""
    path = Path(path)
    data = read_toml_file(path, "world file", WorldFileError)
    unknown = set(data) - {"name", "bounds", "start", "obstacle"}
    if unknown:
        raise WorldFileError(f"{path}: unknown key(s) {sorted(unknown)}; allowed: name, bounds, start, obstacle")
    bounds = _numbers(path, "bounds", data.get("bounds"), 4)
    obstacles = [_obstacle(path, k, item) for k, item in enumerate(data.get("obstacle", []))]
    name = data.get("name", path.stem)
    if not isinstance(name, str):
        raise WorldFileError(f"{path}: name must be a string")
    try:
        world = PolygonWorld(name, (bounds[0], bounds[1], bounds[2], bounds[3]), obstacles)
    except ValueError as exc:
        raise WorldFileError(f"{path}: {exc}") from None
    x0, y0, x1, y1 = world.bounds
    start = data.get("start")
    anchor = _numbers(path, "start", start, 2) if start is not None else [(x0 + x1) / 2.0, (y0 + y1) / 2.0]
    return BuiltinWorld(world, (anchor[0], anchor[1]))


def _numbers(path: Path, key: str, value: Any, count: int) -> list[float]:
    ok = isinstance(value, list) and len(value) == count
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) and _finite(v) for v in value)
    if not ok:
        raise WorldFileError(f"{path}: {key} must be a list of {count} finite numbers, got {value!r}")
    return [float(v) for v in value]


def _finite(v: float) -> bool:
    try:
        return math.isfinite(float(v)) and abs(float(v)) < 1e7
    except OverflowError:
        return False


def _obstacle(path: Path, k: int, item: Any) -> Polygon:
    if not isinstance(item, dict) or len(item) != 1 or next(iter(item)) not in ("rect", "polygon"):
        raise WorldFileError(f"{path}: obstacle {k} must have exactly one of 'rect' or 'polygon', got {item!r}")
    if "rect" in item:
        x0, y0, x1, y1 = _numbers(path, f"obstacle {k} rect", item["rect"], 4)
        if x0 == x1 or y0 == y1:
            raise WorldFileError(f"{path}: obstacle {k} rect has zero area")
        return rectangle(x0, y0, x1, y1)
    verts = item["polygon"]
    if not isinstance(verts, list) or len(verts) < 3:
        raise WorldFileError(f"{path}: obstacle {k} polygon needs at least 3 vertices")
    pts = [_numbers(path, f"obstacle {k} vertex {i}", v, 2) for i, v in enumerate(verts)]
    return Polygon(np.array(pts))


def load_map_world(path: str | Path) -> BuiltinWorld:
    """A GridWorld from a ROS map_server yaml; the start anchor is the free cell farthest from walls.

    Raises ``sim_server.mapfile.MapError`` (a ValueError) naming the file on bad input.
    """
    occ = load_map_yaml(path)
    world = GridWorld(Path(path).stem, occ.obstacle, occ.resolution_m, occ.origin_xy)
    # The deepest free cell is a safe default anchor on an unknown map.
    clear = world.index.clear[1:-1, 1:-1]
    row, col = np.unravel_index(int(np.argmax(clear)), clear.shape)
    centre = occ.cell_center(np.array([row]), np.array([col]))[0]
    return BuiltinWorld(world, (float(centre[0]), float(centre[1])))


def world_summary(world: World) -> str:
    """One line naming the world, its kind and size."""
    w, h = world.size_m
    kind = "grid" if isinstance(world, GridWorld) else "polygons"
    return f"{world.name} ({kind}, {w:.1f} x {h:.1f} m)"
