"""Convex hull of points sorted by angle around a viewpoint at the origin.

Points sorted by angle around the origin form a polygon that is star-shaped from the
origin (once the origin itself is inserted into an angular gap of pi or more). A
reflex vertex of such a polygon is never a hull vertex, so every reflex vertex can be
dropped at once, vectorised, until none is left; what remains is the convex hull.
Each pass is a few numpy calls; passes needed grow with the nesting depth of
concavities, not with the point count, which is what makes this faster than Qhull
on flipped scans.

A hidden chain that is locally convex (a wall in a pillar's shadow) would lose only
its end vertex per pass. So from pass ``TANGENT_AFTER`` on, once at most
``MAX_TANGENT_ROWS`` reflex vertices remain (long chains, not bulk noise), a pass also
follows the tangent from the vertex beside each reflex vertex (the occluder) across
the next ``WINDOW`` vertices: everything
angularly between the occluder and its tangent point lies inside the triangle they
span with the viewpoint, hence inside the hull, and goes in the same pass. After
``MAX_PASSES`` passes the survivors go to Qhull (same result, bounded worst case).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from realm_swarm.arraytypes import FloatArray, IntArray

ORIGIN = -1
"""Index used for the origin (viewpoint) in the returned vertex list."""

ComplexArray = np.ndarray

MAX_PASSES = 32
WINDOW = 48
MAX_TANGENT_ROWS = 24
TANGENT_AFTER = 3


def star_hull_2d(points: FloatArray, angles: FloatArray) -> IntArray:
    """Hull vertex indices (K,), counter-clockwise, of ``points`` (N, 2) plus the origin.

    ``angles`` (N,) [rad] must be the points' polar angles, strictly increasing. The
    origin appears as ``ORIGIN`` when it is a hull vertex. Collinear points are not
    vertices (as in Qhull's output).
    """
    idx, _ = star_hull_complex(points[:, 0] + 1j * points[:, 1], angles)
    return idx


def star_hull_complex(z: ComplexArray, angles: FloatArray) -> tuple[IntArray, ComplexArray]:
    """``star_hull_2d`` on complex points z = x + iy (N,); returns indices and vertices."""
    n = z.shape[0]
    idx = np.arange(n, dtype=np.intp)
    if n >= 2:
        gaps = np.empty(n)
        gaps[:-1] = angles[1:] - angles[:-1]
        gaps[-1] = angles[0] + 2.0 * np.pi - angles[-1]
        widest = int(np.argmax(gaps))
        if gaps[widest] >= np.pi:
            # The viewpoint is on the hull: put it where the polygon opens.
            idx = np.insert(idx, widest + 1, ORIGIN)
            z = np.insert(z, widest + 1, 0.0)
    else:
        idx = np.array([0, ORIGIN], dtype=np.intp)
        z = np.append(z, 0.0)
    for passes in range(MAX_PASSES):
        if idx.shape[0] <= 3:
            return idx, z
        ring = np.concatenate((z[-1:], z, z[:1]))
        edges = ring[1:] - ring[:-1]
        # Turn at each vertex: Im(conj(incoming) * outgoing) > 0 is a left (convex) turn.
        convex = (edges[:-1].conjugate() * edges[1:]).imag > 0.0
        if np.count_nonzero(convex) == convex.shape[0]:
            return idx, z
        reflex = np.flatnonzero(~convex)
        keep = convex
        n = z.shape[0]
        if passes >= TANGENT_AFTER and n > 8 and reflex.shape[0] <= MAX_TANGENT_ROWS:
            keep = keep & ~_shadowed(z, reflex)
            mirrored = _shadowed(z[::-1].conjugate(), n - 1 - reflex)
            keep = keep & ~mirrored[::-1]
        idx = idx[keep]
        z = z[keep]
    # Qhull on the survivors (plus the origin, already among them or strictly inside).
    pts = np.column_stack((np.append(z.real, 0.0), np.append(z.imag, 0.0)))
    order = ConvexHull(pts).vertices  # counter-clockwise in 2D
    ring_idx = np.append(idx, ORIGIN)[order]
    start = int(np.argmin(np.where(ring_idx == ORIGIN, np.iinfo(np.intp).max, ring_idx)))
    # Start the ring at the first scan index, keeping the angular order callers expect.
    return np.roll(ring_idx, -start), np.roll(np.append(z, 0.0)[order], -start)


def _shadowed(z: ComplexArray, reflex: IntArray) -> np.ndarray:
    """Vertices hidden by the forward tangent from the vertex before each reflex vertex.

    ``z`` (N,) counter-clockwise around the origin, ``reflex`` indices of reflex
    vertices. From occluder P = z[i - 1] the tangent point T is the vertex, among the
    next ``WINDOW``, whose direction from P turns furthest clockwise; every vertex
    between P and T is left of P -> T, so inside triangle (0, P, T).
    """
    n = z.shape[0]
    width = min(WINDOW, n - 2)
    occluder = (reflex - 1) % n
    p = z[occluder]
    usable = p != 0  # the viewpoint itself cannot be an occluder here
    occluder, p = occluder[usable], p[usable]
    hidden = np.zeros(n, dtype=bool)
    if occluder.shape[0] == 0:
        return hidden
    window = (occluder[:, None] + np.arange(1, width + 1)[None, :]) % n
    # Direction from P relative to P's counter-clockwise tangent i P / |P|.
    rel = (z[window] - p[:, None]) * (-1j * p.conjugate() / np.abs(p))[:, None]
    turn = np.angle(rel)
    t = np.argmin(turn, axis=1)
    tangent = z[window[np.arange(window.shape[0]), t]]
    valid = (p.conjugate() * tangent).imag > 0.0  # P -> T spans less than pi
    between = (np.arange(width)[None, :] < t[:, None]) & valid[:, None]
    hidden[window[between]] = True
    return hidden
