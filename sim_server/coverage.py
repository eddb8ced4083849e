"""Coverage: the fraction of reachable free area that has been inside some robot's scan."""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy import ndimage

from realm_swarm.arraytypes import BoolArray, FloatArray, IntArray, Points
from sim_server.world import GridWorld, World


@njit(cache=True, nogil=True)
def _mark_seen(todo: np.ndarray, base: int, stencil: np.ndarray, stencil_xy: np.ndarray, off_x: float, off_y: float,
               yaw: float, angle0: float, step: float, ranges: np.ndarray) -> int:  # pragma: no cover - compiled
    """Clear the still-to-cover cells of one robot's stencil that its scan reaches; how many."""
    beams = ranges.shape[0]
    count = 0
    for k in range(stencil.shape[0]):
        i = base + stencil[k]
        if not todo[i]:
            continue
        x = stencil_xy[k, 0] + off_x
        y = stencil_xy[k, 1] + off_y
        beam = int(np.rint((np.arctan2(y, x) - yaw - angle0) / step)) % beams
        if np.hypot(x, y) <= ranges[beam]:
            todo[i] = False
            count += 1
    return count


class Coverage:
    """A coverage grid over the world's bounds at ``cell_m`` [m].

    Reachable cells are those a robot of ``radius_m`` can get to from the starts (free
    space eroded by the radius, 4-connected to a start) plus the band it can touch
    (dilated back by the radius), restricted to free space. A cell is covered once its
    centre lies within the range of the scan beam pointing at it.

    On a map file finer than the coverage grid (``GridWorld``) reachability is worked out
    at the map's own resolution and then read at the coverage cells' centres
    (``fine_reachable``): sampled at 0.2 m cell centres, the Willow Garage map's one-pixel
    clutter (chair legs, 0.05 m) was mostly missed and narrow gaps read wider than they
    are, so 13 % of its "reachable" area (174 of 1314 m^2) lay where a 0.6 m disc does
    not fit (measured; polygon worlds are sampled at the cells as before: on the office and
    the forest, 0.05 m sampling changed the set by under 1 %).
    """

    def __init__(self, world: World, starts: Points, radius_m: float, max_range_m: float, cell_m: float = 0.2) -> None:
        x0, y0, x1, y1 = world.bounds
        self.cell_m = float(cell_m)
        self.origin = np.array([x0, y0])
        w = max(int(np.ceil((x1 - x0) / cell_m)), 1)
        h = max(int(np.ceil((y1 - y0) / cell_m)), 1)
        cols, rows = np.meshgrid(np.arange(w), np.arange(h))
        centres = self.origin + (np.column_stack((cols.ravel(), rows.ravel())) + 0.5) * cell_m
        free = world.free_mask(centres).reshape(h, w)
        self.reachable: BoolArray
        if isinstance(world, GridWorld) and world.resolution_m < 0.75 * cell_m:
            self.reachable = fine_reachable(world, starts, radius_m, centres).reshape(h, w) & free
        else:
            depth = np.asarray(ndimage.distance_transform_edt(free), dtype=np.float64) * cell_m
            core = free & (depth >= radius_m)
            reach = _start_components(core, self._cells(starts))
            grow = int(np.ceil(radius_m / cell_m)) + 1
            # Grow only through free cells (4-connected), so the band never leaks through a wall.
            self.reachable = ndimage.binary_dilation(reach, iterations=grow, mask=free) & free
        self.total = int(self.reachable.sum())
        # A padded flat "still to cover" mask lets a fixed stencil index it without bounds checks.
        span = int(np.ceil(max_range_m / cell_m)) + 1
        self._span = span
        self._todo = np.pad(self.reachable, span, constant_values=False)
        self._width = self._todo.shape[1]
        self._todo_flat = self._todo.reshape(-1)
        dc, dr = np.meshgrid(np.arange(-span, span + 1), np.arange(-span, span + 1))
        keep = np.hypot(dc, dr) * cell_m <= max_range_m + 2 * cell_m
        self._stencil_flat: IntArray = (dr[keep] * self._width + dc[keep]).astype(np.intp)
        self._stencil_xy = np.column_stack((dc[keep], dr[keep])) * cell_m
        self._covered = 0

    def _cells(self, points: Points) -> np.ndarray:
        rc = np.floor((points - self.origin) / self.cell_m).astype(np.intp)
        out: np.ndarray = rc[:, ::-1]
        return out

    def update(self, positions: Points, yaws: FloatArray, ranges_m: FloatArray, angles: FloatArray) -> float:
        """Mark what each robot's scan (N, B) [m] at ``angles`` (B,) [rad; body] covers; return the fraction."""
        h, w = self.reachable.shape
        for p, yaw, ranges in zip(positions, yaws, ranges_m, strict=True):
            r, c = self._cells(p[None, :])[0]
            if not (0 <= r < h and 0 <= c < w):
                continue
            base = (r + self._span) * self._width + (c + self._span)
            centre = self.origin + (np.array([c, r]) + 0.5) * self.cell_m
            off = centre - p
            self._covered += _mark_seen(self._todo_flat, base, self._stencil_flat, self._stencil_xy,
                                        float(off[0]), float(off[1]), float(yaw), float(angles[0]),
                                        2.0 * np.pi / angles.size, np.ascontiguousarray(ranges, dtype=np.float64))
        return self.fraction

    def update_reference(self, positions: Points, yaws: FloatArray, ranges_m: FloatArray, angles: FloatArray) -> float:
        """``update`` in numpy (the reference the compiled stencil walk is tested against)."""
        beams = angles.size
        step = 2.0 * np.pi / beams
        h, w = self.reachable.shape
        for p, yaw, ranges in zip(positions, yaws, ranges_m, strict=True):
            r, c = self._cells(p[None, :])[0]
            if not (0 <= r < h and 0 <= c < w):
                continue
            base = (r + self._span) * self._width + (c + self._span)
            idx = base + self._stencil_flat
            pick = self._todo_flat[idx]
            if not pick.any():
                continue
            centre = self.origin + (np.array([c, r]) + 0.5) * self.cell_m
            rel = self._stencil_xy[pick] + (centre - p)
            dist = np.hypot(rel[:, 0], rel[:, 1])
            beam = np.round((np.arctan2(rel[:, 1], rel[:, 0]) - yaw - angles[0]) / step).astype(np.intp) % beams
            seen = idx[pick][dist <= ranges[beam]]
            self._todo_flat[seen] = False
            self._covered += seen.size
        return self.fraction

    @property
    def covered(self) -> BoolArray:
        """(H, W) cells covered so far (reachable ones only)."""
        s = self._span
        inner = self._todo[s:-s, s:-s]
        out: BoolArray = self.reachable & ~inner
        return out

    @property
    def fraction(self) -> float:
        """Covered share of the reachable cells, in [0, 1]; 0 when nothing is reachable."""
        return self._covered / self.total if self.total else 0.0


def _start_components(core: BoolArray, start_cells: IntArray) -> BoolArray:
    """The 4-connected components of ``core`` that hold a start cell (N, 2) [row, col]."""
    h, w = core.shape
    labels, _ = ndimage.label(core)
    ok = (start_cells[:, 0] >= 0) & (start_cells[:, 0] < h) & (start_cells[:, 1] >= 0) & (start_cells[:, 1] < w)
    ids = {int(labels[r, c]) for r, c in start_cells[ok]} - {0}
    out: BoolArray = np.isin(labels, sorted(ids)) if ids else np.zeros_like(core)
    return out


def fine_reachable(world: GridWorld, starts: Points, radius_m: float, points: Points) -> BoolArray:
    """(P,) whether each point lies where a disc of ``radius_m`` from the starts can reach, at the map's resolution.

    A map cell is a centre the disc can take if its centre is at least ``radius_m`` from every
    obstacle square (centre-to-centre distance less half a cell); the reachable band is every
    free cell within ``radius_m`` of such a centre connected to a start. Points outside the
    map are not reachable.
    """
    res = world.resolution_m
    free = ~world.obstacle
    half = 0.5 * res
    depth = np.asarray(ndimage.distance_transform_edt(free), dtype=np.float64) * res - half
    core = free & (depth >= radius_m)
    ox, oy = world.origin_xy
    start_cells = np.floor((np.asarray(starts, dtype=float) - (ox, oy)) / res).astype(np.intp)[:, ::-1]
    reach = _start_components(core, start_cells)
    if not reach.any():
        return np.zeros(points.shape[0], dtype=bool)
    band = free & (np.asarray(ndimage.distance_transform_edt(~reach), dtype=np.float64) * res <= radius_m + half)
    h, w = free.shape
    col = np.floor((points[:, 0] - ox) / res).astype(np.intp)
    row = np.floor((points[:, 1] - oy) / res).astype(np.intp)
    inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    out = np.zeros(points.shape[0], dtype=bool)
    out[inside] = band[row[inside], col[inside]]
    return out


def warm_up() -> None:
    """Compile the stencil walk now, not on the sim's first tick."""
    todo = np.ones(9, dtype=bool)
    _mark_seen(todo, 4, np.array([-1, 0, 1], dtype=np.intp), np.zeros((3, 2)), 0.1, 0.0, 0.0, 0.0, 0.5, np.ones(4))
