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
from numpy.typing import NDArray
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
    runs: NDArray[np.int32]
    """(4, H + 2, W + 2) free strip lengths [cells] towards +x, -x, +y, -y: how many cells,
    starting at this one, are free in this row (column) and the rows (columns) either side."""
    resolution_m: float
    origin_xy: tuple[float, float]

    @classmethod
    def build(cls, obstacle: BoolArray, resolution_m: float, origin_xy: tuple[float, float]) -> GridIndex:
        """Index an (H, W) obstacle mask whose outside counts as obstacle."""
        padded = np.pad(np.asarray(obstacle, dtype=bool), 1, constant_values=True)
        clear = np.asarray(ndimage.distance_transform_edt(~padded), dtype=np.float64)
        free = ~padded
        runs = np.stack((
            _strip_runs(free),
            _strip_runs(free[:, ::-1])[:, ::-1],
            _strip_runs(free.T).T,
            _strip_runs(free.T[:, ::-1])[:, ::-1].T,
        ))
        return cls(padded, clear, runs, float(resolution_m), (float(origin_xy[0]), float(origin_xy[1])))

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


def _strip_runs(free: BoolArray) -> NDArray[np.int32]:
    """Free cells from each cell towards +column in its row and both neighbour rows (0 on the rim)."""
    h, w = free.shape
    run = np.zeros((h, w), dtype=np.int32)
    run[:, w - 1] = free[:, w - 1]
    for c in range(w - 2, -1, -1):
        run[:, c] = (run[:, c + 1] + 1) * free[:, c]
    strip = np.zeros_like(run)
    strip[1:-1] = np.minimum(np.minimum(run[:-2], run[1:-1]), run[2:])
    return strip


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
    inside = touches_blocked(index, start)
    result[inside] = 0.0
    act = np.flatnonzero(~inside)
    d = dirs[act]
    with np.errstate(divide="ignore"):
        inv = np.where(d != 0.0, 1.0 / np.where(d != 0.0, d, 1.0), np.inf)
    # Per-ray state in two arrays so compaction is two gathers: floats and ints.
    # floats: ox, oy, dx, dy, inv_x, inv_y, t, lim; ints: column, row, step_c, step_r.
    f = np.column_stack((start[act], d, inv, np.zeros(act.size), cap[act]))
    # Major axis picks the strip table: 0 +x, 1 -x, 2 +y, 3 -y.
    x_major = np.abs(d[:, 0]) >= np.abs(d[:, 1])
    table = np.where(x_major, np.where(d[:, 0] > 0, 0, 1), np.where(d[:, 1] > 0, 2, 3))
    # A ray running exactly along a grid line touches the cells on both sides of it.
    s0 = start[act]
    on_vline = (d[:, 0] == 0.0) & (s0[:, 0] == np.floor(s0[:, 0]))
    on_hline = (d[:, 1] == 0.0) & (s0[:, 1] == np.floor(s0[:, 1]))
    k = np.column_stack((
        col[act], row[act], np.where(d[:, 0] > 0, 1, -1), np.where(d[:, 1] > 0, 1, -1), table, x_major,
        on_vline, on_hline,
    ))
    k = k.astype(np.intp)
    live = np.ones(act.size, dtype=bool)
    while act.size:
        c, r = k[:, 0], k[:, 1]
        t, lim = f[:, 6], f[:, 7]
        # Obstacle squares lie >= clear - sqrt(2)/2 from this cell's centre, and the ray's
        # point is |p - centre| from it.
        p = f[:, 0:2] + t[:, None] * f[:, 2:4]
        off = p - (k[:, 0:2] + 0.5)
        jump = index.clear[r, c] - (np.sqrt(0.5) + 1e-6) - np.hypot(off[:, 0], off[:, 1])
        jump = np.maximum(jump, _strip_jump(index, f, k, p))
        far = jump >= _MIN_JUMP
        # Jump: the disc of radius ``jump`` round the point is free, so land anywhere in it.
        t_far = np.minimum(t + jump, lim)
        # A live ray's jump lands in free space inside the ring; finished rays never jump
        # (their cell is blocked, so the jump is negative), so no clamping is needed.
        land = f[:, 0:2] + t_far[:, None] * f[:, 2:4]
        c_far = np.floor(land[:, 0]).astype(np.intp)
        r_far = np.floor(land[:, 1]).astype(np.intp)
        hit, t_walk, c_walk, r_walk = _walk_one_cell(index.blocked, f, k)
        t_new = np.where(far, t_far, t_walk)
        f[:, 6] = t_new
        k[:, 0] = np.where(far, c_far, c_walk)
        k[:, 1] = np.where(far, r_far, r_walk)
        done = ((hit & ~far) | (t_new >= lim)) & live
        if done.any():
            result[act[done]] = np.minimum(t_new[done], lim[done])
            live &= ~done
            # Finished rays keep riding along until enough have finished to make a gather pay.
            if live.sum() * 4 <= live.size * 3:
                act, f, k = act[live], f[live], k[live]
                live = np.ones(act.size, dtype=bool)
        if not live.any():
            break
    out: FloatArray = result * index.resolution_m
    return out


def _strip_jump(index: GridIndex, f: FloatArray, k: IntArray, p: FloatArray) -> FloatArray:
    """Distance [cells] each ray can go while staying inside its free 3-cell-wide strip.

    A ray along its major axis from cell (r, c) stays in rows r - 1 .. r + 1 (x-major) until
    it crosses their outer edges, and those rows are free for ``runs`` cells ahead: the
    shorter of the two exits is free (minus a hair, so the walk takes the next cell).
    """
    c, r, step_c, step_r, table, x_major = k[:, 0], k[:, 1], k[:, 2], k[:, 3], k[:, 4], k[:, 5].astype(bool)
    run = index.runs[table, r, c].astype(np.float64)
    major_pos = np.where(x_major, p[:, 0], p[:, 1])
    major_cell = np.where(x_major, c, r)
    major_step = np.where(x_major, step_c, step_r)
    major_inv = np.abs(np.where(x_major, f[:, 4], f[:, 5]))
    minor_pos = np.where(x_major, p[:, 1], p[:, 0])
    minor_cell = np.where(x_major, r, c)
    minor_step = np.where(x_major, step_r, step_c)
    minor_inv = np.abs(np.where(x_major, f[:, 5], f[:, 4]))
    # End of the free run along the major axis (cell-boundary coordinate).
    major_end = np.where(major_step > 0, major_cell + run, major_cell + 1 - run)
    minor_end = np.where(minor_step > 0, minor_cell + 2, minor_cell - 1)
    with np.errstate(invalid="ignore"):
        t_major = np.abs(major_end - major_pos) * major_inv
        t_minor = np.where(np.isfinite(minor_inv), np.abs(minor_end - minor_pos) * minor_inv, np.inf)
    out: FloatArray = np.where(run > 0, np.minimum(t_major, t_minor) - 1e-7, 0.0)
    return out


def _walk_one_cell(blocked: BoolArray, f: FloatArray, k: IntArray) -> tuple[BoolArray, FloatArray, IntArray, IntArray]:
    """Advance each ray to the next cell; return (hit, t at the new cell's entry, column, row).

    ``f`` and ``k`` are the ray state of ``cast_grid``; an axis-parallel ray has inf in
    ``inv`` and never crosses that axis' boundaries.
    """
    c, r, step_c, step_r = k[:, 0], k[:, 1], k[:, 2], k[:, 3]
    t = f[:, 6]
    with np.errstate(invalid="ignore"):
        tx = np.where(np.isfinite(f[:, 4]), (c + (step_c > 0) - f[:, 0]) * f[:, 4], np.inf)
        ty = np.where(np.isfinite(f[:, 5]), (r + (step_r > 0) - f[:, 1]) * f[:, 5], np.inf)
    tx = np.maximum(tx, t)
    ty = np.maximum(ty, t)
    corner = np.abs(tx - ty) <= _CORNER_EPS
    go_x = (tx < ty) | corner
    go_y = (ty < tx) | corner
    # Live rays stop on the obstacle ring round the map; finished ones ride along until the
    # next compaction and must not walk off the array.
    h, w = blocked.shape
    nc = np.clip(c + np.where(go_x, step_c, 0), 0, w - 1)
    nr = np.clip(r + np.where(go_y, step_r, 0), 0, h - 1)
    hit = blocked[nr, nc] | (corner & (blocked[r, nc] | blocked[nr, c]))
    hit |= (k[:, 6] == 1) & blocked[nr, np.maximum(nc - 1, 0)]
    hit |= (k[:, 7] == 1) & blocked[np.maximum(nr - 1, 0), nc]
    return hit, np.minimum(tx, ty), nc, nr


def touches_blocked(index: GridIndex, uv: FloatArray) -> BoolArray:
    """(N,) True where a point (padded cell coordinates) lies in or on the edge of a blocked cell."""
    h, w = index.blocked.shape
    col = np.floor(uv[:, 0]).astype(np.intp)
    row = np.floor(uv[:, 1]).astype(np.intp)
    col_lo = np.where(uv[:, 0] == col, col - 1, col)
    row_lo = np.where(uv[:, 1] == row, row - 1, row)
    out = np.zeros(uv.shape[0], dtype=bool)
    for cc in (col, col_lo):
        for rr in (row, row_lo):
            inside = (cc >= 0) & (cc < w) & (rr >= 0) & (rr < h)
            out |= ~inside | index.blocked[np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)]
    return out


def cast_grid_reference(index: GridIndex, origin: FloatArray, direction: FloatArray, max_range: float) -> float:
    """Slow per-ray cell walk with the same conventions as ``cast_grid`` (for tests)."""
    res = index.resolution_m
    u0, v0 = (float(x) for x in index.to_cells(origin[None, :])[0])
    dx, dy = float(direction[0]), float(direction[1])
    col, row = int(np.floor(u0)), int(np.floor(v0))
    if touches_blocked(index, np.array([[u0, v0]]))[0]:
        return 0.0
    on_vline = dx == 0 and u0 == col
    on_hline = dy == 0 and v0 == row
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
        if (on_vline and index.blocked[row, col - 1]) or (on_hline and index.blocked[row - 1, col]):
            return t * res
    return max_range
