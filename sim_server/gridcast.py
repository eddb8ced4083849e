"""Ray casting on an occupancy grid: distance-field jumps, then an exact cell walk.

Cells are closed squares. Far from obstacles a ray jumps by a step the Euclidean
distance transform proves free; near them it walks cell by cell (Amanatides-Woo). When
a ray passes exactly through a cell corner both side cells are tested, so it never slips
through a diagonal gap between two occupied pixels (a supercover traversal). The result
equals a plain cell walk; ``tests/unit/test_world.py`` checks that against a slow loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from realm_swarm.arraytypes import BoolArray, FloatArray, IntArray, Points

# |tx - ty| below this (cell units) is a corner crossing.
_CORNER_EPS = 1e-9
# A jump shorter than one cell is not worth it; walk instead.
_MIN_JUMP = 1.0


@dataclass(frozen=True)
class GridIndex:
    """Obstacle grid padded with one ring of obstacle cells, plus its distance field.

    ``blocked`` (H + 2, W + 2) bool; ``clear`` (H + 2, W + 2) float: distance [cells]
    from each cell centre to the nearest obstacle cell centre. Index (r + 1, c + 1) is
    map cell (row r, column c); row 0 is the bottom (y = origin y).
    """

    blocked: BoolArray
    clear: FloatArray
    resolution_m: float
    origin_xy: tuple[float, float]

    @classmethod
    def build(cls, obstacle: BoolArray, resolution_m: float, origin_xy: tuple[float, float]) -> GridIndex:
        """Index an (H, W) obstacle mask whose outside counts as obstacle."""
        padded = np.pad(np.asarray(obstacle, dtype=bool), 1, constant_values=True)
        clear = np.asarray(ndimage.distance_transform_edt(~padded), dtype=np.float64)
        return cls(padded, clear, float(resolution_m), (float(origin_xy[0]), float(origin_xy[1])))

    def to_cells(self, points: Points) -> FloatArray:
        """(N, 2) world points [m] to padded continuous cell coordinates (u = column, v = row)."""
        out: FloatArray = (points - np.asarray(self.origin_xy)) / self.resolution_m + 1.0
        return out

    def cell_of(self, uv: FloatArray) -> tuple[IntArray, IntArray]:
        """Padded (column, row) of continuous coordinates, clamped to the padding ring."""
        h, w = self.blocked.shape
        col = np.clip(np.floor(uv[:, 0]).astype(np.intp), 0, w - 1)
        row = np.clip(np.floor(uv[:, 1]).astype(np.intp), 0, h - 1)
        return col, row


def cast_grid(index: GridIndex, origins: Points, dirs: Points, max_range: FloatArray) -> FloatArray:
    """Distance (R,) [m] along unit ``dirs`` (R, 2) from ``origins`` (R, 2) to the first obstacle cell.

    ``max_range`` (R,) [m] caps each ray; a ray that hits nothing returns its cap. A ray
    starting inside an obstacle cell returns 0.
    """
    n = origins.shape[0]
    cap = np.broadcast_to(np.asarray(max_range, dtype=np.float64), (n,)) / index.resolution_m
    result = cap.copy()
    start = index.to_cells(origins)
    col, row = index.cell_of(start)
    inside = index.blocked[row, col]
    result[inside] = 0.0
    act = np.flatnonzero(~inside)
    o = start[act]
    d = dirs[act]
    c, r = col[act], row[act]
    t = np.zeros(act.size)
    lim = cap[act]
    step_c = np.where(d[:, 0] > 0, 1, -1).astype(np.intp)
    step_r = np.where(d[:, 1] > 0, 1, -1).astype(np.intp)
    with np.errstate(divide="ignore"):
        inv_x = np.where(d[:, 0] != 0.0, 1.0 / np.where(d[:, 0] != 0.0, d[:, 0], 1.0), np.inf)
        inv_y = np.where(d[:, 1] != 0.0, 1.0 / np.where(d[:, 1] != 0.0, d[:, 1], 1.0), np.inf)
    while act.size:
        jump = index.clear[r, c] - np.sqrt(2.0) - 1e-6
        far = jump >= _MIN_JUMP
        # Jump: the disc of radius ``jump`` around the point is free, so land anywhere on it.
        if far.any():
            t_far = np.minimum(t[far] + jump[far], lim[far])
            t[far] = t_far
            p = o[far] + t_far[:, None] * d[far]
            c[far], r[far] = index.cell_of(p)
        near = ~far
        hit = np.zeros(act.size, dtype=bool)
        if near.any():
            hit[near], t[near], c[near], r[near] = _walk_one_cell(
                index.blocked, o[near], d[near], t[near], c[near], r[near],
                step_c[near], step_r[near], inv_x[near], inv_y[near],
            )
        done = hit | (t >= lim)
        if done.any():
            result[act[done]] = np.minimum(t[done], lim[done])
            keep = ~done
            act, o, d, c, r, t, lim = act[keep], o[keep], d[keep], c[keep], r[keep], t[keep], lim[keep]
            step_c, step_r, inv_x, inv_y = step_c[keep], step_r[keep], inv_x[keep], inv_y[keep]
    out: FloatArray = result * index.resolution_m
    return out


def _walk_one_cell(
    blocked: BoolArray,
    o: FloatArray,
    d: FloatArray,
    t: FloatArray,
    c: IntArray,
    r: IntArray,
    step_c: IntArray,
    step_r: IntArray,
    inv_x: FloatArray,
    inv_y: FloatArray,
) -> tuple[BoolArray, FloatArray, IntArray, IntArray]:
    """Advance each ray to the next cell; return (hit, t at the new cell's entry, column, row)."""
    bound_x = c + (step_c > 0)
    bound_y = r + (step_r > 0)
    # inv_* is inf for an axis-parallel ray: that boundary is never crossed.
    with np.errstate(invalid="ignore"):
        tx = np.maximum(np.where(np.isfinite(inv_x), (bound_x - o[:, 0]) * inv_x, np.inf), t)
        ty = np.maximum(np.where(np.isfinite(inv_y), (bound_y - o[:, 1]) * inv_y, np.inf), t)
    corner = np.abs(tx - ty) <= _CORNER_EPS
    go_x = (tx < ty) & ~corner
    go_y = (ty < tx) & ~corner
    t_new = np.minimum(tx, ty)
    h, w = blocked.shape
    nc = np.clip(c + np.where(go_x | corner, step_c, 0), 0, w - 1)
    nr = np.clip(r + np.where(go_y | corner, step_r, 0), 0, h - 1)
    hit = blocked[nr, nc]
    # Through a corner: either side cell closes the gap.
    side = corner & (blocked[r, nc] | blocked[nr, c])
    return hit | side, t_new, nc, nr


def cast_grid_reference(index: GridIndex, origin: FloatArray, direction: FloatArray, max_range: float) -> float:
    """Slow per-ray cell walk with the same conventions as ``cast_grid`` (for tests)."""
    res = index.resolution_m
    u0, v0 = (float(x) for x in index.to_cells(origin[None, :])[0])
    dx, dy = float(direction[0]), float(direction[1])
    h, w = index.blocked.shape
    col, row = int(np.floor(u0)), int(np.floor(v0))
    if not (0 <= col < w and 0 <= row < h) or index.blocked[row, col]:
        return 0.0
    cap = max_range / res
    t = 0.0
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    while t < cap:
        tx = ((col + (sx > 0)) - u0) / dx if dx != 0 else np.inf
        ty = ((row + (sy > 0)) - v0) / dy if dy != 0 else np.inf
        tx, ty = max(tx, t), max(ty, t)
        t = min(tx, ty)
        if t >= cap:
            break
        if abs(tx - ty) <= _CORNER_EPS:
            if index.blocked[row, col + sx] or index.blocked[row + sy, col]:
                return t * res
            col, row = col + sx, row + sy
        elif tx < ty:
            col += sx
        else:
            row += sy
        if index.blocked[row, col]:
            return t * res
    return max_range
