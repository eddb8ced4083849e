"""Worlds the simulator owns: polygon obstacles or an occupancy grid, one interface.

Both answer the same questions the sim asks every tick: where does a ray stop, is a
segment clear, how far is a point from the nearest obstacle, and which coverage cells
are free. Everything outside the world's bounds is obstacle.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray, IntArray, Points
from realm_swarm.validate import finite_array
from sim_server import polygons, polygons_jit
from sim_server.gridcast import GridIndex
from sim_server.gridcast_jit import cast_cells


class World(ABC):
    """Static obstacles in the plane [m; world frame]."""

    name: str
    bounds: tuple[float, float, float, float]
    """(x_min, y_min, x_max, y_max) [m]; outside is obstacle."""

    @abstractmethod
    def cast(self, origins: Points, dirs: FloatArray, max_range: float) -> FloatArray:
        """Range (N, B) [m] from each origin (N, 2) along its unit ``dirs`` (N, B, 2); ``max_range`` if no hit.

        A ray from inside an obstacle returns 0.
        """

    @abstractmethod
    def segment_clear(self, p: Points, q: Points) -> BoolArray:
        """(P,) True where the closed segment p-q (P, 2) touches no obstacle."""

    @abstractmethod
    def clearance(self, points: Points) -> FloatArray:
        """(P,) distance [m] from each point to the nearest obstacle; 0 inside one."""

    @abstractmethod
    def free_mask(self, centres: Points) -> BoolArray:
        """(P,) True where the point lies in free space (used to sample coverage cells)."""

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) [m] of the bounds."""
        x0, y0, x1, y1 = self.bounds
        return x1 - x0, y1 - y0


@dataclass(frozen=True)
class Polygon:
    """A closed obstacle ring (K, 2) [m; world], K >= 3, either orientation."""

    vertices: FloatArray

    def __post_init__(self) -> None:
        v = finite_array("polygon vertices", self.vertices, ndim=2, last_dim=2, min_rows=3)
        # A repeated vertex (e.g. the ring closed by repeating the first) makes a zero-length edge.
        keep = np.any(v != np.roll(v, 1, axis=0), axis=1)
        v = v[keep]
        area = 0.5 * abs(float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])))
        if v.shape[0] < 3 or area < 1e-9:
            raise ValueError(f"polygon vertices: need at least 3 distinct vertices enclosing an area, got {v.tolist()}")
        object.__setattr__(self, "vertices", v)

    def edges(self) -> tuple[Points, Points]:
        """Start and end points (K, 2) of the ring's edges."""
        return self.vertices, np.roll(self.vertices, -1, axis=0)


def rectangle(x0: float, y0: float, x1: float, y1: float) -> Polygon:
    """Axis-aligned box with opposite corners (x0, y0), (x1, y1) [m]."""
    lo_x, hi_x = min(x0, x1), max(x0, x1)
    lo_y, hi_y = min(y0, y1), max(y0, y1)
    return Polygon(np.array([[lo_x, lo_y], [hi_x, lo_y], [hi_x, hi_y], [lo_x, hi_y]]))


@dataclass
class PolygonWorld(World):
    """Polygon obstacles inside rectangular bounds; every test is exact."""

    name: str
    bounds: tuple[float, float, float, float]
    obstacles: Sequence[Polygon]
    _seg_a: Points = field(init=False, repr=False)
    _seg_b: Points = field(init=False, repr=False)
    _ring_a: Points = field(init=False, repr=False)
    _ring_b: Points = field(init=False, repr=False)
    _ring_starts: IntArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = (float(b) for b in self.bounds)
        if not (np.isfinite([x0, y0, x1, y1]).all() and x1 > x0 and y1 > y0):
            raise ValueError(f"world {self.name!r}: bounds must be finite with x_max > x_min, y_max > y_min")
        self.bounds = (x0, y0, x1, y1)
        outer = rectangle(x0, y0, x1, y1).edges()
        rings = [p.edges() for p in self.obstacles]
        sizes = [r[0].shape[0] for r in rings]
        self._ring_starts = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.intp)
        self._ring_a = np.concatenate([r[0] for r in rings]) if rings else np.zeros((0, 2))
        self._ring_b = np.concatenate([r[1] for r in rings]) if rings else np.zeros((0, 2))
        self._seg_a = np.concatenate((outer[0], self._ring_a))
        self._seg_b = np.concatenate((outer[1], self._ring_b))

    @property
    def segments(self) -> tuple[Points, Points]:
        """All obstacle edges, bounds included: start and end points (M, 2) [m]."""
        return self._seg_a, self._seg_b

    def cast(self, origins: Points, dirs: FloatArray, max_range: float) -> FloatArray:
        """See ``World.cast``; segments farther than ``max_range`` are culled per origin."""
        out = np.empty(dirs.shape[:2])
        inside = ~self.free_mask(origins)
        for k, origin in enumerate(origins):
            if inside[k]:
                out[k] = 0.0
                continue
            near = polygons_jit.near_segments(origin, self._seg_a, self._seg_b, float(max_range))
            out[k] = polygons_jit.cast_segments(origin, dirs[k], max_range, self._seg_a[near], self._seg_b[near])
        return out

    def segment_clear(self, p: Points, q: Points) -> BoolArray:
        """See ``World.segment_clear``."""
        blocked = polygons.segments_blocked(p, q, self._seg_a, self._seg_b)
        clear: BoolArray = ~blocked & self.free_mask(p) & self.free_mask(q)
        return clear

    def clearance(self, points: Points) -> FloatArray:
        """See ``World.clearance``."""
        dist = polygons.point_segment_distance(points, self._seg_a, self._seg_b)
        out: FloatArray = np.where(self.free_mask(points), dist, 0.0)
        return out

    def free_mask(self, centres: Points) -> BoolArray:
        """See ``World.free_mask``; a point exactly on an obstacle edge may count either way."""
        x0, y0, x1, y1 = self.bounds
        in_bounds = (centres[:, 0] > x0) & (centres[:, 0] < x1) & (centres[:, 1] > y0) & (centres[:, 1] < y1)
        inside = polygons.points_in_polygons(centres, self._ring_a, self._ring_b, self._ring_starts)
        free: BoolArray = in_bounds & ~inside
        return free


class GridWorld(World):
    """An occupancy grid: ``obstacle`` (H, W) bool, row 0 at the bottom, cells closed squares."""

    def __init__(self, name: str, obstacle: BoolArray, resolution_m: float, origin_xy: tuple[float, float]) -> None:
        obstacle = np.asarray(obstacle, dtype=bool)
        if obstacle.ndim != 2 or obstacle.size == 0:
            raise ValueError(f"world {name!r}: obstacle grid must be a non-empty 2D array, got {obstacle.shape}")
        self.name = name
        self.obstacle = obstacle
        self.resolution_m = float(resolution_m)
        self.origin_xy = (float(origin_xy[0]), float(origin_xy[1]))
        h, w = obstacle.shape
        ox, oy = self.origin_xy
        self.bounds = (ox, oy, ox + w * self.resolution_m, oy + h * self.resolution_m)
        self.index = GridIndex.build(obstacle, self.resolution_m, self.origin_xy)

    def cast(self, origins: Points, dirs: FloatArray, max_range: float) -> FloatArray:
        """See ``World.cast``."""
        n, b = dirs.shape[:2]
        rep = np.repeat(origins, b, axis=0)
        flat = self._cast(rep, dirs.reshape(-1, 2), np.full(n * b, float(max_range)))
        return flat.reshape(n, b)

    def _cast(self, origins: Points, dirs: Points, caps_m: FloatArray) -> FloatArray:
        """Compiled per-ray walk (``gridcast_jit``); distances [m]."""
        res = self.index.resolution_m
        caps_cells = caps_m / res
        cells = cast_cells(self.index.blocked, self.index.clear, self.index.to_cells(origins), dirs, caps_cells)
        # No hit returns the cap itself: (cap / res) * res can round below cap, which made
        # about 6% of short free segments read "blocked" (false collisions) and free beams
        # read as returns a hair short of max range.
        out: FloatArray = np.where(cells >= caps_cells, caps_m, cells * res)
        return out

    def segment_clear(self, p: Points, q: Points) -> BoolArray:
        """See ``World.segment_clear``: a supercover walk from p to q with diagonal gaps closed."""
        delta = q - p
        length = np.hypot(delta[:, 0], delta[:, 1])
        safe = np.where(length > 0, length, 1.0)
        dirs = np.where(length[:, None] > 0, delta / safe[:, None], np.array([1.0, 0.0]))
        # Cast a hair past q so an obstacle square touching q itself counts (closed squares).
        cap = length + 1e-9
        hit = self._cast(p, dirs, cap)
        clear: BoolArray = (hit >= cap) & self.free_mask(p) & self.free_mask(q)
        return clear

    def clearance(self, points: Points) -> FloatArray:
        """See ``World.clearance``: exact distance to the nearest obstacle square."""
        out = np.empty(points.shape[0])
        res = self.resolution_m
        uv = self.index.to_cells(points)
        col, row = self.index.cell_of(uv)
        approx = self.index.clear[row, col]
        for k in range(points.shape[0]):
            # The nearest obstacle square lies within (distance-field value + 1) cells.
            reach = int(np.ceil(approx[k] + 1.5))
            r0, r1 = max(row[k] - reach, 0), min(row[k] + reach + 1, self.index.blocked.shape[0])
            c0, c1 = max(col[k] - reach, 0), min(col[k] + reach + 1, self.index.blocked.shape[1])
            rr, cc = np.nonzero(self.index.blocked[r0:r1, c0:c1])
            if rr.size == 0:
                out[k] = np.inf
                continue
            lo_u, lo_v = cc + c0, rr + r0
            du = np.maximum(np.maximum(lo_u - uv[k, 0], uv[k, 0] - (lo_u + 1)), 0.0)
            dv = np.maximum(np.maximum(lo_v - uv[k, 1], uv[k, 1] - (lo_v + 1)), 0.0)
            out[k] = float(np.sqrt(du * du + dv * dv).min()) * res
        return out

    def free_mask(self, centres: Points) -> BoolArray:
        """See ``World.free_mask``."""
        col, row = self.index.cell_of(self.index.to_cells(centres))
        free: BoolArray = ~self.index.blocked[row, col]
        return free
