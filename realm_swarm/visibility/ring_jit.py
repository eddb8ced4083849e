"""Compiled (numba) facets of a quantised 2D ring: the decoder every neighbour's state goes through.

``ring_facets`` computes what ``VisibleRegion._from_ring`` used to compute with a dozen
small numpy calls (about 60 us per state, 15 states per tick at 16 robots).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from realm_swarm.arraytypes import FloatArray


@njit(cache=True, nogil=True)
def _ring_facets(bins: np.ndarray, steps: np.ndarray, origin: int, two_r: float, step_m: float,
                 bin_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    n = bins.shape[0] + (1 if origin >= 0 else 0)
    xs = np.empty(n)
    ys = np.empty(n)
    k = 0
    for m in range(bins.shape[0]):
        if m == origin:
            xs[k] = 0.0
            ys[k] = 0.0
            k += 1
        ang = bins[m] * bin_rad - np.pi
        rho = two_r - steps[m] * step_m
        xs[k] = rho * np.cos(ang)
        ys[k] = rho * np.sin(ang)
        k += 1
    if origin >= bins.shape[0]:
        xs[k] = 0.0
        ys[k] = 0.0
    # Drop vertices equal to their predecessor (cyclic): quantisation can merge neighbours.
    keep = np.zeros(n, dtype=np.bool_)
    count = 0
    for m in range(n):
        p = m - 1 if m > 0 else n - 1
        if n == 1 or xs[m] != xs[p] or ys[m] != ys[p]:
            keep[m] = True
            count += 1
    verts = np.empty((count, 2))
    k = 0
    for m in range(n):
        if keep[m]:
            verts[k, 0] = xs[m]
            verts[k, 1] = ys[m]
            k += 1
    normals = np.empty((count, 2))
    offsets = np.empty(count)
    for m in range(count):
        q = m + 1 if m + 1 < count else 0
        ex, ey = verts[q, 0] - verts[m, 0], verts[q, 1] - verts[m, 1]
        length = np.hypot(ex, ey)
        nx, ny = ey / length, -ex / length  # the edge turned clockwise: outward for a ccw ring
        # Rounded through float32 here, as the region keeps them (what the wire would carry).
        normals[m, 0] = np.float64(np.float32(nx))
        normals[m, 1] = np.float64(np.float32(ny))
        offsets[m] = np.float64(np.float32(nx * verts[m, 0] + ny * verts[m, 1]))
    return verts, normals, offsets


def ring_facets(bins: np.ndarray, steps: np.ndarray, origin: int, radius: float, max_range: float,
                angle_bins: int, range_steps: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Flipped vertices (K, 2), unit outward normals (K, 2) and offsets (K,) of the ring.

    Vertex m sits at angle bin ``bins[m]`` and flipped range 2r - ``steps[m]`` x step; the
    viewpoint is inserted at ring position ``origin`` (-1: not a vertex); repeated
    vertices are dropped. Fewer than 3 vertices is the caller's error to raise. ``bins`` and
    ``steps`` are uint16, as the wire carries them (passed on without a copy). Normals and offsets
    come rounded through float32, as the region keeps them.
    """
    if bins.dtype != np.uint16 or steps.dtype != np.uint16:
        raise TypeError(f"ring_facets: bins and steps must be uint16, got {bins.dtype} and {steps.dtype}")
    return _ring_facets(np.ascontiguousarray(bins), np.ascontiguousarray(steps), int(origin), 2.0 * radius,
                        max_range / range_steps, 2.0 * np.pi / angle_bins)


@njit(cache=True, nogil=True)
def ring_descents(bins: np.ndarray) -> int:  # pragma: no cover - compiled
    """How often the angle bins decrease along the ring (a counter-clockwise ring wraps once)."""
    count = 0
    for m in range(1, bins.shape[0]):
        if bins[m] < bins[m - 1]:
            count += 1
    return count


def warm_up() -> None:
    """Compile now, not on the first state."""
    bins = np.array([0, 20000, 40000], dtype=np.uint16)
    ring_facets(bins, bins + 1, 1, 150.0, 10.0, 65536, 65535)
    ring_descents(bins)
