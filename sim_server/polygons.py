"""Exact geometry kernels on line segments: ray casting, segment tests, clearance.

Obstacles are closed sets: a ray or segment that touches an obstacle boundary, even at a
single vertex, is blocked. All kernels are vectorised; ``tests/unit/test_world.py``
checks each against a slow loop and against shapely.
"""

from __future__ import annotations

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray, IntArray, Points

# Segment-parameter slack so a ray through a shared vertex of two edges hits one of them
# despite rounding (a few ulps at world scale), never slipping between them.
_S_EPS = 1e-12


def cast_segments(origin: FloatArray, dirs: Points, max_range: float, seg_a: Points, seg_b: Points) -> FloatArray:
    """Distance (R,) [m] from ``origin`` (2,) along unit ``dirs`` (R, 2) to the first segment.

    Segments run from ``seg_a`` (M, 2) to ``seg_b`` (M, 2) [m; world frame]. Rays that
    hit nothing within ``max_range`` return ``max_range``. Touching a segment counts.
    """
    result = np.full(dirs.shape[0], float(max_range))
    if seg_a.shape[0] == 0 or dirs.shape[0] == 0:
        return result
    a = seg_a - origin
    e = seg_b - seg_a
    # origin + t d = a + s e; Cramer's rule with 2D cross products, (R, M) arrays.
    denom = dirs[:, 0:1] * e[None, :, 1] - dirs[:, 1:2] * e[None, :, 0]
    cross_ae = (a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0])[None, :]
    cross_ad = a[None, :, 0] * dirs[:, 1:2] - a[None, :, 1] * dirs[:, 0:1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross_ae / denom
        s = cross_ad / denom
    ok = (denom != 0.0) & (t >= 0.0) & (s >= -_S_EPS) & (s <= 1.0 + _S_EPS)
    if ok.any():
        hit = np.where(ok, t, np.inf).min(axis=1)
        np.minimum(result, hit, out=result)
    return result


def _orient(
    ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray, cx: FloatArray, cy: FloatArray
) -> FloatArray:
    """Twice the signed area of triangle a, b, c (broadcasting)."""
    out: FloatArray = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    return out


def segments_blocked(p: Points, q: Points, seg_a: Points, seg_b: Points) -> BoolArray:
    """(P,) True where segment p-q (P, 2) touches any obstacle edge seg_a-seg_b (M, 2).

    Closed test: collinear overlap and touching at an end point both count as blocked.
    """
    blocked = np.zeros(p.shape[0], dtype=bool)
    if p.shape[0] == 0 or seg_a.shape[0] == 0:
        return blocked
    px, py = p[:, 0:1], p[:, 1:2]
    qx, qy = q[:, 0:1], q[:, 1:2]
    ax, ay = seg_a[None, :, 0], seg_a[None, :, 1]
    bx, by = seg_b[None, :, 0], seg_b[None, :, 1]
    d1 = _orient(ax, ay, bx, by, px, py)
    d2 = _orient(ax, ay, bx, by, qx, qy)
    d3 = _orient(px, py, qx, qy, ax, ay)
    d4 = _orient(px, py, qx, qy, bx, by)
    proper = (d1 * d2 <= 0.0) & (d3 * d4 <= 0.0)
    # Both orientation products are zero for collinear pairs; those intersect only if
    # their bounding boxes overlap.
    collinear = (d1 == 0.0) & (d2 == 0.0)
    boxes = (
        (np.minimum(px, qx) <= np.maximum(ax, bx))
        & (np.minimum(ax, bx) <= np.maximum(px, qx))
        & (np.minimum(py, qy) <= np.maximum(ay, by))
        & (np.minimum(ay, by) <= np.maximum(py, qy))
    )
    hit = np.where(collinear, boxes, proper)
    out: BoolArray = np.asarray(hit.any(axis=1))
    return out


def point_segment_distance(points: Points, seg_a: Points, seg_b: Points) -> FloatArray:
    """(P,) distance [m] from each point (P, 2) to the nearest segment (M, 2); inf if M = 0."""
    if seg_a.shape[0] == 0:
        return np.full(points.shape[0], np.inf)
    e = seg_b - seg_a  # (M, 2)
    ee = np.einsum("ij,ij->i", e, e)
    rel = points[:, None, :] - seg_a[None, :, :]  # (P, M, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.einsum("pmk,mk->pm", rel, e) / ee[None, :], 0.0, 1.0)
    s = np.where(ee[None, :] > 0, s, 0.0)
    diff = rel - s[..., None] * e[None, :, :]
    dist: FloatArray = np.sqrt(np.einsum("pmk,pmk->pm", diff, diff)).min(axis=1)
    return dist


def points_in_polygons(points: Points, seg_a: Points, seg_b: Points, ring_starts: IntArray) -> BoolArray:
    """(P,) True where a point (P, 2) is inside at least one ring (even-odd within each ring).

    The rings' edges are passed together; ring k's edges start at ``ring_starts[k]``.
    Counting per ring keeps overlapping obstacles solid where they overlap.
    """
    if seg_a.shape[0] == 0:
        return np.zeros(points.shape[0], dtype=bool)
    x = points[:, 0:1]
    y = points[:, 1:2]
    ax, ay = seg_a[None, :, 0], seg_a[None, :, 1]
    bx, by = seg_b[None, :, 0], seg_b[None, :, 1]
    straddle = (ay > y) != (by > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ax + (y - ay) * (bx - ax) / (by - ay)
    crossings = (straddle & (x < x_cross)).astype(np.intp)
    per_ring = np.add.reduceat(crossings, ring_starts, axis=1)
    inside: BoolArray = ((per_ring % 2) == 1).any(axis=1)
    return inside


def point_segment_distance_each(point: FloatArray, seg_a: Points, seg_b: Points) -> FloatArray:
    """(M,) distance [m] from one point (2,) to each segment (M, 2)."""
    e = seg_b - seg_a
    ee = np.einsum("ij,ij->i", e, e)
    rel = point[None, :] - seg_a
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.einsum("ij,ij->i", rel, e) / ee, 0.0, 1.0)
    s = np.where(ee > 0, s, 0.0)
    diff = rel - s[:, None] * e
    dist: FloatArray = np.hypot(diff[:, 0], diff[:, 1])
    return dist
