"""Shared helpers for the unit tests: scenes, references and finite differences."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from realm_swarm import synthetic
from realm_swarm.visibility import VisibleRegion

MAX_RANGE = 30.0
RADIUS = 150.0


def central_difference(fn: Callable[[np.ndarray], float], x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Gradient of scalar ``fn`` at ``x`` by central differences."""
    grad = np.zeros_like(x)
    for k in range(x.shape[0]):
        e = np.zeros_like(x)
        e[k] = h
        grad[k] = (fn(x + e) - fn(x - e)) / (2 * h)
    return grad


def scene_region(seed: int, pillars: int = 4, beams: int = 360, radius: float = RADIUS):
    rng = np.random.default_rng(seed)
    scene = synthetic.random_scene(rng, half_size=10.0, pillars=pillars)
    ranges, angles = synthetic.scan(scene, np.zeros(2), beams, MAX_RANGE)
    return scene, ranges, angles, VisibleRegion.from_scan(ranges, angles, MAX_RANGE, radius)


def scan_polygon_reference(ranges: np.ndarray, angles: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slow reference: is each query inside the scan polygon, and its distance to the polygon edge.

    The scan polygon joins consecutive returns; a query is visible iff it lies before
    the polygon edge along its own ray (loop over queries, obviously correct).
    """
    pts = np.column_stack((ranges * np.cos(angles), ranges * np.sin(angles)))
    n = pts.shape[0]
    inside = np.zeros(q.shape[0], dtype=bool)
    clearance = np.zeros(q.shape[0])
    for i, p in enumerate(q):
        theta = np.arctan2(p[1], p[0])
        k = int(np.searchsorted(angles, theta, side="right")) - 1
        a, b = pts[k % n], pts[(k + 1) % n]
        d = np.array([np.cos(theta), np.sin(theta)])
        e = b - a
        t = (a[0] * e[1] - a[1] * e[0]) / (d[0] * e[1] - d[1] * e[0])
        inside[i] = np.linalg.norm(p) < t
        # Euclidean distance to the closed polygon boundary.
        starts = pts
        ends = np.roll(pts, -1, axis=0)
        seg = ends - starts
        s = np.clip(np.einsum("ij,ij->i", p - starts, seg) / np.einsum("ij,ij->i", seg, seg), 0, 1)
        clearance[i] = np.min(np.linalg.norm(p - (starts + s[:, None] * seg), axis=1))
    return inside, clearance
