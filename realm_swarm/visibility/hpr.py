"""Katz et al. 2007 hidden point removal, with Open3D's conventions."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import ConvexHull

from realm_swarm.arraytypes import IntArray
from realm_swarm.validate import finite_array, positive_scalar
from realm_swarm.visibility.flip import spherical_flip


def hidden_point_removal(points: Any, viewpoint: Any, radius: float) -> IntArray:
    """Indices (sorted) of ``points`` (N, D) visible from ``viewpoint`` (D,), D = 2 or 3.

    As in Open3D's ``hidden_point_removal``: points are shifted to the viewpoint,
    flipped about a sphere of absolute ``radius`` [m], the viewpoint is added, and
    the visible points are the original points on the convex hull. ``radius`` must
    exceed the farthest point's distance; a point at the viewpoint is an error.
    """
    pts = finite_array("points", points, ndim=2, last_dim=(2, 3), min_rows=1)
    eye = finite_array("viewpoint", viewpoint, ndim=1, last_dim=pts.shape[1])
    r = positive_scalar("radius", radius)
    rel = pts - eye
    norms = np.linalg.norm(rel, axis=1)
    if np.any(norms == 0.0):
        raise ValueError("points: a point coincides with the viewpoint")
    if r <= norms.max():
        raise ValueError(f"radius: {r} m must exceed the farthest point's distance {norms.max():.6g} m")
    if pts.shape[0] < pts.shape[1]:
        return np.arange(pts.shape[0], dtype=np.intp)  # too few points to hide any
    flipped = np.vstack((spherical_flip(rel, r), np.zeros((1, pts.shape[1]))))
    try:
        hull = ConvexHull(flipped)
    except Exception as exc:  # Qhull: degenerate (e.g. all points collinear with the viewpoint)
        raise ValueError(f"points: degenerate configuration for a hull ({exc.__class__.__name__})") from None
    vertices = hull.vertices[hull.vertices < pts.shape[0]]
    return np.sort(vertices).astype(np.intp)
