"""The visible region's boundary in real space, and signed distances to it in metres.

The region's boundary is the back-flip of the flipped hull's surface. A flat hull
facet maps back to a curved piece, bulging away from the viewpoint, so the boundary
is sampled: each facet is subdivided in flipped space finely enough that the
back-flipped samples are about ``spacing`` metres apart, and the samples are joined
into a polyline (2D) or triangle mesh (3D). Distances are exact to that mesh.
"""

from __future__ import annotations

import numpy as np

from realm_swarm.arraytypes import FloatArray, IntArray
from realm_swarm.visibility.flip import spherical_flip

MAX_SAMPLES = 400_000
"""Budget on boundary samples per region; spacing is coarsened to stay within it."""


def boundary_polyline(flipped_vertices: FloatArray, radius: float, spacing: float) -> FloatArray:
    """Closed polyline (S, 2) [m; body frame] tracing the 2D region's boundary.

    ``flipped_vertices`` (K, 2) are the flipped hull's vertices counter-clockwise;
    the origin may be one of them (its back-flip is at infinity, so samples within
    1e-9 m of it are skipped).
    """
    a = flipped_vertices
    b = np.roll(flipped_vertices, -1, axis=0)
    na = np.linalg.norm(a, axis=1)
    nb = np.linalg.norm(b, axis=1)
    cosang = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-300)
    span = np.arccos(np.clip(cosang, -1.0, 1.0))
    ra = np.where(na > 0, 2 * radius - na, 2 * radius)
    rb = np.where(nb > 0, 2 * radius - nb, 2 * radius)
    bulge = 2 * radius * (1 - np.cos(span / 2))
    length = span * (np.maximum(ra, rb) + bulge) + np.abs(ra - rb)
    counts = np.clip(np.ceil(length / spacing), 1, None).astype(np.intp)
    total = int(counts.sum())
    if total > MAX_SAMPLES:
        counts = np.maximum(1, (counts * (MAX_SAMPLES / total)).astype(np.intp))
    edge = np.repeat(np.arange(a.shape[0]), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    t = (np.arange(edge.shape[0]) - start) / counts[edge]
    pts = a[edge] + t[:, None] * (b[edge] - a[edge])
    pts = pts[np.linalg.norm(pts, axis=1) > 1e-9]
    result: FloatArray = spherical_flip(pts, radius)
    return result


def polyline_distance(polyline: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unsigned distance (M,) from queries q (M, 2) to a closed polyline, and closest points (M, 2)."""
    a = polyline
    ab = np.roll(polyline, -1, axis=0) - a
    ab_len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    dist = np.empty(q.shape[0])
    closest = np.empty_like(q)
    for i, p in enumerate(q):
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / ab_len2, 0.0, 1.0)
        c = a + t[:, None] * ab
        d2 = np.einsum("ij,ij->i", p - c, p - c)
        k = int(np.argmin(d2))
        dist[i] = np.sqrt(d2[k])
        closest[i] = c[k]
    return dist, closest


def boundary_mesh(flipped_vertices: FloatArray, triangles: IntArray, radius: float, spacing: float) -> FloatArray:
    """Triangles (T, 3, 3) [m; body frame] approximating the 3D region's boundary."""
    tri = flipped_vertices[triangles]  # (F, 3, 3) flipped space
    safe = np.where(np.linalg.norm(tri, axis=2, keepdims=True) > 1e-9, tri, 1.0)
    real = spherical_flip(safe, radius)
    edges = np.stack([real[:, 1] - real[:, 0], real[:, 2] - real[:, 1], real[:, 0] - real[:, 2]], axis=1)
    longest = np.linalg.norm(edges, axis=2).max(axis=1)
    levels = np.clip(np.ceil(longest / spacing), 1, 24).astype(np.intp)
    total = int((levels**2).sum())
    if total > MAX_SAMPLES:
        levels = np.maximum(1, (levels * np.sqrt(MAX_SAMPLES / total)).astype(np.intp))
    pieces = []
    for level in np.unique(levels):
        sel = tri[levels == level]
        bary = _subdivision(int(level))  # (S, 3, 3) barycentric corners of sub-triangles
        sub = np.einsum("stc,fcd->fstd", bary, sel).reshape(-1, 3, 3)
        pieces.append(sub)
    sub_all = np.concatenate(pieces, axis=0)
    flat = sub_all.reshape(-1, 3)
    keep = np.linalg.norm(flat, axis=1) > 1e-9
    flat = np.where(keep[:, None], flat, 1.0)
    back = spherical_flip(flat, radius).reshape(-1, 3, 3)
    ok = keep.reshape(-1, 3).all(axis=1)
    mesh: FloatArray = back[ok]
    return mesh


def _subdivision(level: int) -> FloatArray:
    """Barycentric corner weights (level^2, 3, 3) of a triangle split ``level`` times per side."""
    out = []
    for i in range(level):
        for j in range(level - i):
            p0 = (i, j)
            p1 = (i + 1, j)
            p2 = (i, j + 1)
            out.append([p0, p1, p2])
            if j < level - i - 1:
                out.append([p1, (i + 1, j + 1), p2])
    ij = np.asarray(out, dtype=np.float64) / level  # (S, 3 corners, 2)
    return np.concatenate([1.0 - ij.sum(axis=2, keepdims=True), ij], axis=2)


def mesh_distance(mesh: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unsigned distance (M,) from queries q (M, 3) to triangles (T, 3, 3), and closest points."""
    a, b, c = mesh[:, 0], mesh[:, 1], mesh[:, 2]
    ab, ac, bc = b - a, c - a, c - b
    dist = np.empty(q.shape[0])
    closest = np.empty_like(q)
    for i, p in enumerate(q):
        cp = _closest_on_triangles(p, a, b, c, ab, ac, bc)
        d2 = np.einsum("ij,ij->i", p - cp, p - cp)
        k = int(np.argmin(d2))
        dist[i] = np.sqrt(d2[k])
        closest[i] = cp[k]
    return dist, closest


def _closest_on_triangles(
    p: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray, ab: FloatArray, ac: FloatArray, bc: FloatArray
) -> FloatArray:
    """Closest point on each triangle to p (Ericson's Voronoi-region test, vectorised)."""

    def dot(x: FloatArray, y: FloatArray) -> FloatArray:
        out: FloatArray = np.einsum("ij,ij->i", x, y)
        return out

    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        out = a + ab * v[:, None] + ac * w[:, None]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out = np.where(((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0))[:, None], b + bc * t_bc[:, None], out)
        t_ac = d2 / (d2 - d6)
        out = np.where(((vb <= 0) & (d2 >= 0) & (d6 <= 0))[:, None], a + ac * t_ac[:, None], out)
        out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
        t_ab = d1 / (d1 - d3)
        out = np.where(((vc <= 0) & (d1 >= 0) & (d3 <= 0))[:, None], a + ab * t_ab[:, None], out)
        out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
        out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    result: FloatArray = out
    return result
