"""Turn raw sensor data into the augmented point set whose flip defines a region.

Augmentation closes the region: a beam with no return becomes a point at max range,
returns dropped on purpose (hits on other robots) are bridged from their kept
neighbours, and directions a cloud does not cover get a point at max range. Without
it the flipped hull would leave those sectors open out to the flip radius.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from realm_swarm.arraytypes import BoolArray, FloatArray, Points
from realm_swarm.validate import finite_array, positive_scalar

TWO_PI = 2.0 * np.pi


def scan_polar(
    ranges: FloatArray,
    angles: FloatArray,
    max_range: float,
    drop: BoolArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Augmented scan as (angles (N,) [rad] sorted in [-pi, pi), ranges (N,) [m]).

    ``ranges`` (N,) [m]: a value >= ``max_range`` means "no return" and is placed at
    max range. ``angles`` (N,) [rad; body frame], distinct modulo 2 pi. ``drop`` (N,)
    marks returns to discard (hits on other robots); each one is replaced by the range
    interpolated linearly in angle between the nearest kept beams on either side, so
    the robot-shaped hole does not open the region.
    """
    max_range = positive_scalar("max_range", max_range)
    rng = finite_array("ranges", ranges, ndim=1)
    ang = finite_array("angles", angles, ndim=1)
    if rng.shape[0] == 0:
        raise ValueError("ranges: scan is empty")
    if ang.shape != rng.shape:
        raise ValueError(f"angles: shape {ang.shape} does not match ranges {rng.shape}")
    if np.any(rng <= 0.0):
        raise ValueError("ranges: every range must be > 0 (encode 'no return' as >= max_range)")
    if drop is None:
        keep = None
    else:
        drop_arr = np.asarray(drop)
        if drop_arr.shape != rng.shape or drop_arr.dtype != np.bool_:
            raise ValueError(f"drop: expected a bool mask of shape {rng.shape}")
        keep = ~drop_arr
        if not keep.any():
            raise ValueError("drop: every return is dropped; the scan holds no usable return")
    rng = np.minimum(rng, max_range)
    wrapped = ang
    if ang[0] < -np.pi or ang[-1] >= np.pi or np.any(ang[1:] <= ang[:-1]):
        wrapped = (ang + np.pi) % TWO_PI - np.pi
        order = np.argsort(wrapped, kind="stable")
        wrapped, rng = wrapped[order], rng[order]
        keep = None if keep is None else keep[order]
        if wrapped.shape[0] > 1 and np.any(np.diff(wrapped) <= 0.0):
            raise ValueError("angles: beam angles must be distinct modulo 2 pi")
    if keep is not None and not keep.all():
        rng = _bridge_dropped(wrapped, rng, keep)
    return wrapped, rng


def scan_points(ranges: FloatArray, angles: FloatArray, max_range: float, drop: BoolArray | None = None) -> Points:
    """Augmented scan points (N, 2) [m; body frame] sorted by angle (see ``scan_polar``)."""
    ang, rng = scan_polar(ranges, angles, max_range, drop)
    return np.column_stack((rng * np.cos(ang), rng * np.sin(ang)))


def _bridge_dropped(angles: FloatArray, ranges: FloatArray, keep: BoolArray) -> FloatArray:
    """Fill dropped beams by linear interpolation (in angle, circularly) of kept ranges."""
    kept = np.flatnonzero(keep)
    n = ranges.shape[0]
    # Index of the last kept beam at or before each beam (circular) and the next after it.
    pos = np.searchsorted(kept, np.arange(n), side="right") - 1
    prev = kept[pos % kept.shape[0]]
    nxt = kept[(pos + 1) % kept.shape[0]]
    span = (angles[nxt] - angles[prev]) % TWO_PI
    span = np.where(span == 0.0, TWO_PI, span)
    t = ((angles - angles[prev]) % TWO_PI) / span
    filled = ranges[prev] + t * (ranges[nxt] - ranges[prev])
    result: FloatArray = np.where(keep, ranges, filled)
    return result


def fibonacci_directions(count: int, dim: int) -> Points:
    """``count`` near-uniform unit directions (count, dim), dim 2 (circle) or 3 (sphere)."""
    if dim == 2:
        theta = np.arange(count) * (TWO_PI / count) - np.pi
        return np.column_stack((np.cos(theta), np.sin(theta)))
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    s = np.sqrt(1.0 - z * z)
    return np.column_stack((s * np.cos(phi), s * np.sin(phi), z))


def cloud_points(points: Points, max_range: float, fill_directions: int) -> Points:
    """Augmented cloud (M, D) [m; body frame] from ``points`` (N, D), D = 2 or 3.

    Points beyond ``max_range`` are pulled back onto it along their ray. Each of
    ``fill_directions`` near-uniform directions with no point within about half the
    lattice spacing gets a point at max range, so uncovered sectors stay closed.
    """
    max_range = positive_scalar("max_range", max_range)
    pts = finite_array("points", points, ndim=2, last_dim=(2, 3))
    if fill_directions < 0:
        raise ValueError(f"fill_directions: must be >= 0, got {fill_directions}")
    norms = np.linalg.norm(pts, axis=1)
    if np.any(norms == 0.0):
        raise ValueError("points: a point coincides with the viewpoint")
    scale = np.minimum(1.0, max_range / norms) if norms.size else norms
    pts = pts * scale[:, None]
    dim = pts.shape[1]
    if fill_directions == 0:
        if pts.shape[0] == 0:
            raise ValueError("points: cloud is empty and fill_directions is 0")
        result: Points = pts
        return result
    dirs = fibonacci_directions(fill_directions, dim)
    if pts.shape[0] == 0:
        return dirs * max_range
    unit = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    spacing = TWO_PI / fill_directions if dim == 2 else np.sqrt(4.0 * np.pi / fill_directions)
    dist, _ = cKDTree(unit).query(dirs, k=1)
    empty = dist > 0.75 * spacing
    out: Points = np.vstack((pts, dirs[empty] * max_range))
    return out
