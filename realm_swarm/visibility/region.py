"""A robot's visible region: the complement of its flipped scan's convex hull."""

from __future__ import annotations

import math
from functools import cached_property
from typing import Any

import msgpack
import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection

from realm_swarm.arraytypes import BoolArray, FloatArray, IntArray, Points
from realm_swarm.validate import finite_array, positive_scalar
from realm_swarm.visibility import distance, metric
from realm_swarm.visibility.augment import cloud_points, scan_polar
from realm_swarm.visibility.flip import spherical_flip
from realm_swarm.visibility.hull2d import ORIGIN, star_hull_complex
from realm_swarm.visibility.ring_jit import ring_descents, ring_facets

SCHEMA_VERSION = 1
"""Wire form with float32 facets (any dimension)."""
RING_SCHEMA_VERSION = 2
"""Wire form of a 2D region as its quantised hull ring (what a 2D region sends)."""
MAX_FACETS = 200_000
ANGLE_BINS = 65536
"""A 2D ring vertex's angle is sent as one of 2^16 bins (9.6e-5 rad: 1 mm at 10 m)."""
RANGE_STEPS = 65535
"""...and its range as a 16-bit fraction of max range (0.3 mm at 20 m)."""
DEFAULT_LSE_ALPHA = 10.0
"""Log-sum-exp sharpness alpha [1/m]; the authors' prototype uses 10."""

_UNIT_TOLERANCE = 1e-5


class VisibleRegion:
    """Flipped-hull representation of what a robot sees, in its body frame.

    Facets are stored as float32-representable unit normals ``normals`` (K, D) and
    offsets ``offsets`` (K,) [m] of the hull of the flipped points (plus the
    viewpoint) with n_k . x <= b_k inside. A query q [m; body frame] is visible iff
    its flip q' lies outside the hull, i.e. max_k (n_k . q' - b_k) > 0. Meaningful
    for |q| < radius; the viewpoint itself is not a valid query.
    """

    def __init__(
        self,
        normals: FloatArray,
        offsets: FloatArray,
        radius: float,
        max_range: float,
        lse_alpha: float = DEFAULT_LSE_ALPHA,
        *,
        flipped_vertices: FloatArray | None = None,
        triangles: IntArray | None = None,
    ) -> None:
        """Wrap facets; most callers use ``from_scan``, ``from_points`` or ``from_bytes``."""
        self._init_checked(normals, offsets, radius, max_range, lse_alpha)
        self._flipped_vertices = flipped_vertices
        self._triangles = triangles
        self._ring: tuple[np.ndarray, np.ndarray, int] | None = None

    def _init_checked(
        self, normals: FloatArray, offsets: FloatArray, radius: float, max_range: float, lse_alpha: float
    ) -> None:
        self.radius = positive_scalar("radius", radius)
        self.max_range = positive_scalar("max_range", max_range)
        if self.radius <= self.max_range:
            raise ValueError(f"radius: flip radius {self.radius} m must exceed max_range {self.max_range} m")
        self.lse_alpha = positive_scalar("lse_alpha", lse_alpha)
        n = finite_array("normals", normals, ndim=2, last_dim=(2, 3))
        b = finite_array("offsets", offsets, ndim=1)
        if b.shape[0] != n.shape[0]:
            raise ValueError(f"offsets: {b.shape[0]} offsets for {n.shape[0]} normals")
        if not n.shape[1] + 1 <= n.shape[0] <= MAX_FACETS:
            raise ValueError(f"normals: facet count {n.shape[0]} outside [{n.shape[1] + 1}, {MAX_FACETS}]")
        if np.any(np.abs(np.linalg.norm(n, axis=1) - 1.0) > _UNIT_TOLERANCE):
            raise ValueError("normals: every facet normal must have unit length")
        # Round to what the wire carries so a sent and a received region agree exactly.
        self.normals: FloatArray = n.astype(np.float32).astype(np.float64)
        self.offsets: FloatArray = b.astype(np.float32).astype(np.float64)

    @classmethod
    def _trusted(
        cls,
        normals: FloatArray,
        offsets: FloatArray,
        radius: float,
        max_range: float,
        lse_alpha: float,
        flipped_vertices: FloatArray,
        triangles: IntArray | None = None,
        rounded: bool = False,
    ) -> VisibleRegion:
        """Build from facets this module computed itself (inputs already validated).

        ``rounded``: the normals and offsets are float32 values already (``ring_facets``), kept as given.
        """
        self = cls.__new__(cls)
        self.radius, self.max_range, self.lse_alpha = float(radius), float(max_range), float(lse_alpha)
        self.normals = normals if rounded else normals.astype(np.float32).astype(np.float64)
        self.offsets = offsets if rounded else offsets.astype(np.float32).astype(np.float64)
        self._flipped_vertices = flipped_vertices
        self._triangles = triangles
        self._ring = None
        return self

    @property
    def dim(self) -> int:
        """Spatial dimension D (2 or 3)."""
        return int(self.normals.shape[1])

    @property
    def facet_count(self) -> int:
        """Number K of hull facets."""
        return int(self.normals.shape[0])

    # ----------------------------------------------------------------- building
    @classmethod
    def from_scan(
        cls,
        ranges: FloatArray,
        angles: FloatArray,
        max_range: float,
        radius: float,
        drop: BoolArray | None = None,
        lse_alpha: float = DEFAULT_LSE_ALPHA,
    ) -> VisibleRegion:
        """Region from a planar scan (see ``augment.scan_points`` for the conventions).

        ``ranges`` (N,) [m], ``angles`` (N,) [rad; body frame], ``drop`` (N,) bool
        marks returns to discard; ``radius`` is the absolute flip radius [m] and must
        exceed ``max_range``.
        """
        _check_radius(radius, max_range)
        lse_alpha = positive_scalar("lse_alpha", lse_alpha)
        ang, rho = scan_polar(ranges, angles, max_range, drop)
        return cls._from_polar_2d(ang, rho, radius, max_range, lse_alpha)

    @classmethod
    def from_points(
        cls,
        points: Points,
        max_range: float,
        radius: float,
        fill_directions: int | None = None,
        lse_alpha: float = DEFAULT_LSE_ALPHA,
    ) -> VisibleRegion:
        """Region from a point cloud ``points`` (N, D) [m; body frame], D = 2 or 3.

        ``fill_directions`` (default 360 in 2D, 2048 in 3D) near-uniform directions
        with no point nearby get a point at ``max_range``; pass 0 for none.
        """
        _check_radius(radius, max_range)
        lse_alpha = positive_scalar("lse_alpha", lse_alpha)
        arr = finite_array("points", points, ndim=2, last_dim=(2, 3))
        dim = arr.shape[1]
        fill = (360 if dim == 2 else 2048) if fill_directions is None else int(fill_directions)
        pts = cloud_points(arr, max_range, fill)
        if dim == 2:
            ang = np.arctan2(pts[:, 1], pts[:, 0])
            rho = np.linalg.norm(pts, axis=1)
            order = np.lexsort((rho, ang))
            ang, rho = ang[order], rho[order]
            first = np.concatenate(([True], np.diff(ang) > 0.0))  # nearest point per direction
            return cls._from_polar_2d(ang[first], rho[first], radius, max_range, lse_alpha)
        return cls._from_cloud_3d(pts, radius, max_range, lse_alpha)

    @classmethod
    def _from_polar_2d(
        cls, ang: FloatArray, rho: FloatArray, radius: float, max_range: float, lse_alpha: float
    ) -> VisibleRegion:
        """Build from augmented polar points: angles (N,) strictly increasing, ranges (N,).

        The hull is found on the exact points; its vertices are then quantised to the
        wire form (``ANGLE_BINS``, ``RANGE_STEPS``) and the facets computed from those,
        so the sender works with exactly the region its neighbours decode.
        """
        flip_rho = 2.0 * radius - rho  # the flip keeps the angle and maps rho to 2r - rho
        z = flip_rho * np.cos(ang) + 1j * (flip_rho * np.sin(ang))
        idx, _ = star_hull_complex(z, ang)
        at_origin = np.flatnonzero(idx == ORIGIN)
        origin = int(at_origin[0]) if at_origin.shape[0] else -1
        verts = idx[idx != ORIGIN]
        bins = np.rint((ang[verts] + np.pi) * (ANGLE_BINS / (2.0 * np.pi))).astype(np.int64) % ANGLE_BINS
        steps = np.clip(np.rint(rho[verts] * (RANGE_STEPS / max_range)), 1, RANGE_STEPS).astype(np.int64)
        return cls._from_ring(bins.astype(np.uint16), steps.astype(np.uint16), origin, radius, max_range, lse_alpha)

    @classmethod
    def _from_ring(
        cls, bins: np.ndarray, steps: np.ndarray, origin: int, radius: float, max_range: float, lse_alpha: float
    ) -> VisibleRegion:
        """Facets of the quantised ring: vertex k at angle bin ``bins[k]``, range step ``steps[k]``.

        ``origin`` is where the viewpoint sits in the ring (-1: not a vertex). Vertices
        that quantised onto their predecessor are dropped.
        """
        verts, normals, offsets = ring_facets(bins, steps, origin, radius, max_range, ANGLE_BINS, RANGE_STEPS)
        if verts.shape[0] < 3:
            raise ValueError(f"ring: {verts.shape[0]} distinct vertices; a region needs at least 3")
        region = cls._trusted(normals, offsets, radius, max_range, lse_alpha, verts, rounded=True)
        region._ring = (bins, steps, origin)
        return region

    @classmethod
    def _from_cloud_3d(cls, pts: Points, radius: float, max_range: float, lse_alpha: float) -> VisibleRegion:
        flipped = np.vstack((spherical_flip(pts, radius), np.zeros((1, 3))))
        hull = ConvexHull(flipped)
        eq = hull.equations
        # Qhull repeats a merged facet's plane for each of its triangles; keep one.
        _, first = np.unique(eq.astype(np.float32), axis=0, return_index=True)
        keep = np.sort(first)
        return cls._trusted(eq[keep, :3], -eq[keep, 3], radius, max_range, lse_alpha, flipped, hull.simplices)

    # ------------------------------------------------------------------ queries
    def _queries(self, q: Any) -> tuple[FloatArray, bool]:
        arr = finite_array("q", q, ndim=(1, 2), last_dim=self.dim)
        single = arr.ndim == 1
        rows = arr[None, :] if single else arr
        if np.any(np.linalg.norm(rows, axis=1) == 0.0):
            raise ValueError("q: a query coincides with the viewpoint, where the flip is undefined")
        return rows, single

    def is_visible(self, q: Any) -> Any:
        """True where q (D,) or (M, D) [m; body frame] is in line of sight."""
        if isinstance(q, np.ndarray) and q.shape == (self.dim,) and q.dtype == np.float64:
            values = q.tolist()  # one query, the guard's hot path: one compiled pass
            if not all(math.isfinite(v) for v in values):
                raise ValueError("q: contains NaN or inf")
            if not any(values):
                raise ValueError("q: a query coincides with the viewpoint, where the flip is undefined")
            return bool(distance.visible_single(self._kernel.normals, self._contiguous_offsets, q, 2.0 * self.radius))
        if isinstance(q, np.ndarray) and q.ndim == 2 and q.shape[1] == self.dim and q.dtype == np.float64:
            rows = np.ascontiguousarray(q)  # many queries (the guard's ring tests): one compiled pass
            vis = np.empty(rows.shape[0], dtype=np.bool_)
            bad = distance.visible_rows(self._kernel.normals, self._contiguous_offsets, rows, 2.0 * self.radius, vis)
            if bad == 1:
                raise ValueError("q: contains NaN or inf")
            if bad == 2:
                raise ValueError("q: a query coincides with the viewpoint, where the flip is undefined")
            return vis
        rows, single = self._queries(q)
        flipped = spherical_flip(rows, self.radius)
        vis = distance.facet_distances(self.normals, self.offsets, flipped).max(axis=1) > 0.0
        return bool(vis[0]) if single else vis

    def d_star(self, q: Any) -> tuple[Any, FloatArray]:
        """Eq. (1) log-sum-exp distance (> 0 roughly means visible) and its gradient [body frame]."""
        rows, single = self._queries(q)
        val, grad = distance.d_star(self.normals, self.offsets, rows, self.radius, self.lse_alpha)
        return (float(val[0]), grad[0]) if single else (val, grad)

    def los_distance(self, q: Any) -> tuple[Any, FloatArray]:
        """Eq. (3) sensitivity-encoded LoS distance and its exact gradient [body frame].

        q (D,) gives (float, (D,)); q (M, D) gives ((M,), (M, D)).
        """
        if isinstance(q, np.ndarray) and q.shape == (self.dim,) and q.dtype == np.float64:
            values = q.tolist()
            if not all(math.isfinite(v) for v in values):
                raise ValueError("q: contains NaN or inf")
            if not any(values):
                raise ValueError("q: a query coincides with the viewpoint, where the flip is undefined")
            memo = self._los_memo
            key = q.tobytes()  # to the bit (0.0 and -0.0 are one float key)
            hit = memo.get(key)
            if hit is not None:
                return hit[0], hit[1].copy()
            value, grad = self._kernel.los_distance(q)
            if len(memo) >= MEMO_QUERIES:
                memo.clear()
            memo[key] = (value, grad.copy())
            return value, grad
        rows, single = self._queries(q)
        val, grad = distance.los_distance(self.normals, self.offsets, rows, self.radius, self.lse_alpha)
        return (float(val[0]), grad[0]) if single else (val, grad)

    @cached_property
    def _los_memo(self) -> dict[bytes, tuple[float, FloatArray]]:
        """One-query LoS distances by query (a region is immutable).

        Robots standing still ask a region the same query tick after tick: it is kept while its
        scan repeats (``AgentNode.on_scan``) and decoded once per wire form (``State.visible_region``).
        """
        return {}

    @cached_property
    def _contiguous_offsets(self) -> FloatArray:
        return np.ascontiguousarray(self.offsets, dtype=np.float64)

    @cached_property
    def _kernel(self) -> distance.SingleQueryKernel:
        return distance.SingleQueryKernel(self.normals, self.offsets, self.radius, self.lse_alpha)

    def metric_distance(self, q: Any, spacing: float = 0.02) -> tuple[Any, FloatArray]:
        """Signed distance [m] from q to the region's boundary (positive inside) and its gradient.

        The boundary is sampled every ``spacing`` metres (see ``metric``); the value
        is exact to that sampling, the gradient is the unit vector away from the
        closest boundary point (pointing inward-increasing).
        """
        rows, single = self._queries(q)
        spacing = positive_scalar("spacing", spacing)
        vis = np.atleast_1d(self.is_visible(rows))
        if self.dim == 2:
            dist, closest = metric.polyline_distance(self._boundary(spacing), rows)
        else:
            dist, closest = metric.mesh_distance(self._boundary(spacing), rows)
        away = rows - closest
        unit = away / np.maximum(dist, 1e-300)[:, None]
        sign = np.where(vis, 1.0, -1.0)
        val, grad = sign * dist, sign[:, None] * unit
        return (float(val[0]), grad[0]) if single else (val, grad)

    def boundary_polygon(self, spacing: float = 0.25, clip_m: float | None = None) -> FloatArray:
        """The 2D region's boundary as a closed polygon (S, 2) [m; body frame], counter-clockwise.

        The back-flipped hull, sampled about every ``spacing`` metres (a flat facet maps
        back to a curve). Where the viewpoint is a hull vertex the region is unbounded;
        ``clip_m`` (default ``max_range``) pulls such far samples in to that distance.
        """
        if self.dim != 2:
            raise ValueError("boundary_polygon: the region is 3D; use the boundary mesh")
        spacing = positive_scalar("spacing", spacing)
        clip = self.max_range if clip_m is None else positive_scalar("clip_m", clip_m)
        pts = self._boundary(spacing)
        norms = np.linalg.norm(pts, axis=1)
        scale = np.minimum(1.0, clip / np.maximum(norms, 1e-300))
        out: FloatArray = pts * scale[:, None]
        return out

    def _boundary(self, spacing: float) -> FloatArray:
        cache = self._boundary_cache
        if spacing not in cache:
            if self.dim == 2:
                cache[spacing] = metric.boundary_polyline(self._hull_vertices_2d, self.radius, spacing)
            else:
                verts, tris = self._hull_mesh_3d
                cache[spacing] = metric.boundary_mesh(verts, tris, self.radius, spacing)
        return cache[spacing]

    @cached_property
    def _boundary_cache(self) -> dict[float, FloatArray]:
        return {}

    @cached_property
    def _hull_vertices_2d(self) -> FloatArray:
        if self._flipped_vertices is not None:
            return self._flipped_vertices
        # Facets are stored counter-clockwise: vertex k joins facet k-1 and facet k.
        prev_n, prev_b = np.roll(self.normals, 1, axis=0), np.roll(self.offsets, 1)
        mats = np.stack((prev_n, self.normals), axis=1)
        rhs = np.stack((prev_b, self.offsets), axis=1)
        verts: FloatArray = np.asarray(np.linalg.solve(mats, rhs[..., None])[..., 0], dtype=np.float64)
        return verts

    @cached_property
    def _hull_mesh_3d(self) -> tuple[FloatArray, IntArray]:
        if self._flipped_vertices is not None and self._triangles is not None:
            return self._flipped_vertices, self._triangles
        halfspaces = np.column_stack((self.normals, -self.offsets))
        interior = _chebyshev_center(self.normals, self.offsets)
        verts = HalfspaceIntersection(halfspaces, interior).intersections
        hull = ConvexHull(verts)
        return verts, hull.simplices

    # ------------------------------------------------------------------ wire form
    def to_bytes(self) -> bytes:
        """Compact msgpack form.

        A 2D region built from a scan or cloud sends its quantised hull ring (4 B per
        vertex: 16-bit angle bin and range step); any other region sends float32
        facets (4 (D + 1) B per facet).
        """
        payload: dict[str, Any] = {
            "dim": self.dim, "radius_m": self.radius, "max_range_m": self.max_range, "lse_alpha": self.lse_alpha,
        }
        if self._ring is not None:
            bins, steps, origin = self._ring
            payload.update(v=RING_SCHEMA_VERSION, bins=bins.astype("<u2").tobytes(),
                           steps=steps.astype("<u2").tobytes(), origin=origin)
        else:
            payload.update(v=SCHEMA_VERSION, normals=self.normals.astype("<f4").tobytes(),
                           offsets=self.offsets.astype("<f4").tobytes())
        packed: bytes = msgpack.packb(payload, use_bin_type=True)
        return packed

    @classmethod
    def from_bytes(cls, data: bytes) -> VisibleRegion:
        """Decode ``to_bytes`` output; raises ``ValueError`` naming what is malformed."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ValueError(f"data: expected bytes, got {type(data).__name__}")
        try:
            msg = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
        except Exception as exc:  # msgpack raises several unrelated types
            raise ValueError(f"data: not valid msgpack ({type(exc).__name__}: {exc})") from None
        if not isinstance(msg, dict):
            raise ValueError("data: expected a msgpack map")
        version = msg.get("v")
        common = {"v", "dim", "radius_m", "max_range_m", "lse_alpha"}
        if version == RING_SCHEMA_VERSION:
            expected = common | {"bins", "steps", "origin"}
        elif version == SCHEMA_VERSION:
            expected = common | {"normals", "offsets"}
        else:
            raise ValueError(
                f"v: unsupported schema version {version!r} (expected {SCHEMA_VERSION} or {RING_SCHEMA_VERSION})"
            )
        if set(msg) != expected:
            raise ValueError(f"data: keys {sorted(msg)} differ from {sorted(expected)}")
        dim = msg["dim"]
        if dim not in (2, 3) or isinstance(dim, bool):
            raise ValueError(f"dim: must be 2 or 3, got {dim!r}")
        if version == RING_SCHEMA_VERSION:
            return cls._ring_from_wire(msg)
        for key in ("normals", "offsets"):
            if not isinstance(msg[key], bytes):
                raise ValueError(f"{key}: expected binary float32 data")
        if len(msg["normals"]) % (4 * dim) or len(msg["offsets"]) % 4:
            raise ValueError("normals: byte length is not a whole number of float32 facets")
        normals = np.frombuffer(msg["normals"], dtype="<f4").reshape(-1, dim).astype(np.float64)
        offsets = np.frombuffer(msg["offsets"], dtype="<f4").astype(np.float64)
        return cls(normals, offsets, msg["radius_m"], msg["max_range_m"], msg["lse_alpha"])

    @classmethod
    def _ring_from_wire(cls, msg: dict[str, Any]) -> VisibleRegion:
        if msg["dim"] != 2:
            raise ValueError(f"dim: a ring region is 2D, got {msg['dim']}")
        for key in ("bins", "steps"):
            if not isinstance(msg[key], bytes) or len(msg[key]) % 2:
                raise ValueError(f"{key}: expected binary uint16 data")
        if len(msg["bins"]) != len(msg["steps"]):
            raise ValueError(f"steps: {len(msg['steps']) // 2} ranges for {len(msg['bins']) // 2} angle bins")
        bins = np.frombuffer(msg["bins"], dtype="<u2").astype(np.uint16)
        steps = np.frombuffer(msg["steps"], dtype="<u2").astype(np.uint16)
        if not 2 <= bins.shape[0] <= MAX_FACETS:
            raise ValueError(f"bins: vertex count {bins.shape[0]} outside [2, {MAX_FACETS}]")
        if not steps.all():
            raise ValueError("steps: a vertex range of 0 puts it on the viewpoint")
        origin = msg["origin"]
        if not isinstance(origin, int) or isinstance(origin, bool) or not -1 <= origin <= bins.shape[0]:
            raise ValueError(f"origin: must be -1 or a ring position in [0, {bins.shape[0]}], got {origin!r}")
        radius = positive_scalar("radius_m", msg["radius_m"])
        max_range = positive_scalar("max_range_m", msg["max_range_m"])
        _check_radius(radius, max_range)
        if radius > MAX_RING_RADIUS_M:
            # The facets are computed from it and stored as float32: beyond this they overflow to inf.
            raise ValueError(f"radius_m: {radius} m exceeds {MAX_RING_RADIUS_M} m")
        lse_alpha = positive_scalar("lse_alpha", msg["lse_alpha"])
        if ring_descents(bins) > 1:  # one wrap past pi at most
            raise ValueError("bins: vertex angles are not in counter-clockwise order")
        return cls._from_ring(bins, steps, origin, radius, max_range, lse_alpha)


MEMO_QUERIES = 64
"""One-query LoS distances a region keeps (``VisibleRegion.los_distance``)."""

MAX_RING_RADIUS_M = 1e9
"""Largest flip radius a decoded ring region may have (found by fuzzing: 1e300 gave inf offsets)."""


def _check_radius(radius: float, max_range: float) -> None:
    r = positive_scalar("radius", radius)
    m = positive_scalar("max_range", max_range)
    if r <= m:
        raise ValueError(f"radius: flip radius {r} m must exceed max_range {m} m")


def _chebyshev_center(normals: FloatArray, offsets: FloatArray) -> FloatArray:
    """A strictly interior point of {x : n_k . x <= b_k} (centre of the largest ball)."""
    dim = normals.shape[1]
    cost = np.zeros(dim + 1)
    cost[-1] = -1.0
    a_ub = np.column_stack((normals, np.ones(normals.shape[0])))
    res = linprog(cost, A_ub=a_ub, b_ub=offsets, bounds=[(None, None)] * dim + [(0, None)])
    if not res.success or res.x[-1] <= 0:
        raise ValueError("normals: facets do not bound a region with an interior")
    center: FloatArray = res.x[:dim]
    return center
