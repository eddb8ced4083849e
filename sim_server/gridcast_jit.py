"""Compiled grid ray casting (numba): the same walk as ``gridcast``, one ray at a time.

Semantics are those of ``gridcast.cast_grid_reference``: cells are closed squares, a ray
through a cell corner tests both side cells (no slipping through diagonal gaps), a ray
along a grid line touches the cells on both sides, and far from obstacles the ray jumps
by a distance the distance field proves free. The vectorised numpy version in
``gridcast`` is kept for the benchmark's side-by-side row.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from realm_swarm.arraytypes import BoolArray, FloatArray

_CORNER_EPS = 1e-9


@njit(cache=True, nogil=True)
def _touches(blocked: np.ndarray, u: float, v: float) -> bool:  # pragma: no cover - compiled
    h, w = blocked.shape
    c = math.floor(u)
    r = math.floor(v)
    cs = (c, c - 1 if u == c else c)
    rs = (r, r - 1 if v == r else r)
    for cc in cs:
        for rr in rs:
            if cc < 0 or cc >= w or rr < 0 or rr >= h or blocked[rr, cc]:
                return True
    return False


@njit(cache=True, nogil=True)
def _cast_one(blocked: np.ndarray, clear: np.ndarray, u0: float, v0: float, dx: float, dy: float,
              cap: float) -> float:  # pragma: no cover - compiled
    if _touches(blocked, u0, v0):
        return 0.0
    col = math.floor(u0)
    row = math.floor(v0)
    on_v = dx == 0.0 and u0 == col
    on_h = dy == 0.0 and v0 == row
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    t = 0.0
    half_diag = math.sqrt(0.5) + 1e-6
    while t < cap:
        px = u0 + t * dx
        py = v0 + t * dy
        jump = clear[row, col] - half_diag - math.hypot(px - (col + 0.5), py - (row + 0.5))
        if jump >= 1.0:
            t = min(t + jump, cap)
            if t >= cap:
                return cap
            col = math.floor(u0 + t * dx)
            row = math.floor(v0 + t * dy)
            continue
        tx = ((col + (1 if sx > 0 else 0)) - u0) / dx if dx != 0.0 else math.inf
        ty = ((row + (1 if sy > 0 else 0)) - v0) / dy if dy != 0.0 else math.inf
        tx = max(tx, t)
        ty = max(ty, t)
        t = min(tx, ty)
        if t >= cap:
            return cap
        if abs(tx - ty) <= _CORNER_EPS:
            if blocked[row, col + sx] or blocked[row + sy, col]:
                return t
            col += sx
            row += sy
        elif tx < ty:
            col += sx
        else:
            row += sy
        if blocked[row, col]:
            return t
        if (on_v and blocked[row, col - 1]) or (on_h and blocked[row - 1, col]):
            return t
    return cap


@njit(cache=True, nogil=True)
def _cast_all(blocked: np.ndarray, clear: np.ndarray, uv: np.ndarray, dirs: np.ndarray,
              caps: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    out = np.empty(uv.shape[0])
    for k in range(uv.shape[0]):
        out[k] = _cast_one(blocked, clear, uv[k, 0], uv[k, 1], dirs[k, 0], dirs[k, 1], caps[k])
    return out


def cast_cells(blocked: BoolArray, clear: FloatArray, uv: FloatArray, dirs: FloatArray, caps: FloatArray) -> FloatArray:
    """Distances [cells] for rays from padded cell coordinates ``uv`` (R, 2) along unit ``dirs`` (R, 2)."""
    out: FloatArray = _cast_all(
        np.ascontiguousarray(blocked), np.ascontiguousarray(clear, dtype=np.float64),
        np.ascontiguousarray(uv, dtype=np.float64), np.ascontiguousarray(dirs, dtype=np.float64),
        np.ascontiguousarray(caps, dtype=np.float64),
    )
    return out
