"""Compiled (numba) lidar kernels for polygon worlds: the sim's hot loop, one ray at a time.

Same arithmetic and the same closed-set rules as ``polygons.cast_segments`` and
``lidar.robot_bodies_reference`` (the numpy versions, kept as references for the tests
and the benchmark's side-by-side row). In a real-time run of 16 robots the numpy cast
took most of the sim's tick: (R, M) temporaries for every robot, every tick.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from realm_swarm.arraytypes import FloatArray, Points

_S_EPS = 1e-12
"""As ``polygons._S_EPS``: a ray through a shared vertex hits one of the two edges."""


@njit(cache=True, nogil=True)
def _cast_segments(origin: np.ndarray, dirs: np.ndarray, max_range: float, seg_a: np.ndarray,
                   seg_b: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    ox, oy = origin[0], origin[1]
    for r in range(dirs.shape[0]):
        dx, dy = dirs[r, 0], dirs[r, 1]
        best = max_range
        for m in range(seg_a.shape[0]):
            ax, ay = seg_a[m, 0] - ox, seg_a[m, 1] - oy
            ex, ey = seg_b[m, 0] - seg_a[m, 0], seg_b[m, 1] - seg_a[m, 1]
            denom = dx * ey - dy * ex
            if denom == 0.0:
                continue
            t = (ax * ey - ay * ex) / denom
            s = (ax * dy - ay * dx) / denom
            if t >= 0.0 and -_S_EPS <= s <= 1.0 + _S_EPS and t < best:
                best = t
        out[r] = best


def cast_segments(origin: FloatArray, dirs: Points, max_range: float, seg_a: Points, seg_b: Points) -> FloatArray:
    """See ``polygons.cast_segments`` (same inputs, same result)."""
    out = np.empty(dirs.shape[0])
    _cast_segments(np.ascontiguousarray(origin, dtype=np.float64), np.ascontiguousarray(dirs, dtype=np.float64),
                   float(max_range), np.ascontiguousarray(seg_a, dtype=np.float64),
                   np.ascontiguousarray(seg_b, dtype=np.float64), out)
    return out


@njit(cache=True, nogil=True)
def near_segments(origin: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray,
                  reach: float) -> np.ndarray:  # pragma: no cover - compiled
    """(M,) whether each segment comes within ``reach`` [m] of ``origin`` (2,).

    Culling only: a ray cast to ``reach`` cannot hit a segment farther than that, so which of
    the segments near the boundary it keeps does not change a cast (``_cast_segments`` keeps
    the nearest hit below ``reach``). Replaces a numpy pass that was 3.3 ms of a 16-robot tick.
    """
    m = seg_a.shape[0]
    out = np.empty(m, dtype=np.bool_)
    ox, oy = origin[0], origin[1]
    r2 = reach * reach
    for k in range(m):
        ax, ay = seg_a[k, 0], seg_a[k, 1]
        ex, ey = seg_b[k, 0] - ax, seg_b[k, 1] - ay
        rx, ry = ox - ax, oy - ay
        ee = ex * ex + ey * ey
        t = 0.0
        if ee > 0.0:
            t = min(max((rx * ex + ry * ey) / ee, 0.0), 1.0)
        dx, dy = rx - t * ex, ry - t * ey
        out[k] = dx * dx + dy * dy <= r2
    return out


@njit(cache=True, nogil=True)
def _robot_bodies(positions: np.ndarray, dirs: np.ndarray, radius: float,
                  out: np.ndarray) -> None:  # pragma: no cover - compiled
    n, beams = dirs.shape[0], dirs.shape[1]
    r2 = radius * radius
    for i in range(n):
        for b in range(beams):
            out[i, b] = np.inf
        for j in range(n):
            if j == i:
                continue
            rx, ry = positions[j, 0] - positions[i, 0], positions[j, 1] - positions[i, 1]
            dist2 = rx * rx + ry * ry
            for b in range(beams):
                proj = dirs[i, b, 0] * rx + dirs[i, b, 1] * ry
                disc = proj * proj - (dist2 - r2)
                if disc < 0.0:
                    continue
                near = proj - np.sqrt(disc)
                if near > 0.0 and near < out[i, b]:
                    out[i, b] = near


def robot_bodies(positions: Points, dirs: FloatArray, radius: float) -> FloatArray:
    """(N, B) distance along each robot's beams (N, B, 2) to the nearest other robot's disc; inf if none."""
    out = np.empty(dirs.shape[:2])
    _robot_bodies(np.ascontiguousarray(positions, dtype=np.float64), np.ascontiguousarray(dirs, dtype=np.float64),
                  float(radius), out)
    return out


def warm_up() -> None:
    """Compile the kernels now, not on the sim's first tick."""
    dirs = np.array([[1.0, 0.0], [0.0, 1.0]])
    near_segments(np.zeros(2), np.array([[1.0, -1.0]]), np.array([[1.0, 1.0]]), 5.0)
    cast_segments(np.zeros(2), dirs, 5.0, np.array([[1.0, -1.0]]), np.array([[1.0, 1.0]]))
    robot_bodies(np.array([[0.0, 0.0], [2.0, 0.0]]), np.stack((dirs, dirs)), 0.3)
