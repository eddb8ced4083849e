"""Log-odds occupancy mapping, one robot's and the team's, with no I/O.

Each robot integrates its own scans into its own layer. Layers travel between one-hop
neighbours in chunks (``CHUNK`` x ``CHUNK`` cells) stamped with a version; a robot keeps
the newest copy of every other robot's layer chunk it has heard of and relays what it
newly learnt. The fused map is the sum of all layers (independent observations add in
log-odds), so every robot of a connected team converges to the map of everything the
team has seen, and relaying a chunk twice changes nothing (versions dedup).

Log-odds are int16 in units of ``LOGODDS_UNIT``; a layer is clamped to +-``LAYER_CLAMP``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from realm_swarm.arraytypes import BoolArray, FloatArray, IntArray

CHUNK = 16
"""Cells per side of a shared chunk."""
LOGODDS_UNIT = 0.05
HIT = 17
"""Log-odds added to the cell a beam ends in (0.85)."""
MISS = 8
"""Log-odds taken from every cell a beam crosses before its end (0.4)."""
LATCH = 3 * HIT
"""An own-layer cell hit this much (three returns net) is a wall for good: later beams crossing it
are not counted against it. The worlds are static (returns on robots never reach the map), and a
beam grazing a thin wall crosses the free part of the wall's cells: the office's 0.2 m walls
got holes from misses along them, and a robot's plan went back and forth between the holes
(measured: the free reference's robot 0 paced a wall for 300 s). """
LAYER_CLAMP = 100
"""A layer's log-odds stay in [-5, 5], so one robot's layer never saturates the team's."""
OCCUPIED = 10
"""Fused log-odds above this read as occupied (0.5, about p = 0.62)."""
FREE = -10
"""Fused log-odds below this read as free."""


@dataclass(frozen=True)
class GridSpec:
    """The map's frame: cell (row r, col c) covers [x0 + c s, x0 + (c+1) s) x [y0 + r s, ...)."""

    x0_m: float
    y0_m: float
    cell_m: float
    rows: int
    cols: int

    @classmethod
    def covering(cls, box: tuple[float, float, float, float], cell_m: float, margin_m: float = 1.0) -> GridSpec:
        """A grid over ``box`` = (x0, y0, x1, y1) [m] plus ``margin_m``, whole chunks."""
        if not (cell_m > 0 and math.isfinite(cell_m)):
            raise ValueError(f"map cell size must be a positive number of metres, got {cell_m}")
        x0, y0, x1, y1 = (float(v) for v in box)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"map box {box}: needs x1 > x0 and y1 > y0")
        span = CHUNK * cell_m
        cols = math.ceil((x1 - x0 + 2 * margin_m) / span) * CHUNK
        rows = math.ceil((y1 - y0 + 2 * margin_m) / span) * CHUNK
        if rows * cols > 64_000_000:
            raise ValueError(f"map of {rows} x {cols} cells at {cell_m} m is too large")
        return cls(x0 - margin_m, y0 - margin_m, float(cell_m), rows, cols)

    @property
    def chunk_shape(self) -> tuple[int, int]:
        """Chunks per (column, row) of the grid."""
        return self.rows // CHUNK, self.cols // CHUNK

    def cell_of(self, points: FloatArray) -> IntArray:
        """(N, 2) [row, col] of points (N, 2) [m; world] (may be out of the grid)."""
        pts = np.atleast_2d(points)
        c = np.floor((pts[:, 0] - self.x0_m) / self.cell_m)
        r = np.floor((pts[:, 1] - self.y0_m) / self.cell_m)
        out: IntArray = np.column_stack((r, c)).astype(np.int64)
        return out

    def centre_of(self, cells: IntArray) -> FloatArray:
        """(N, 2) [m; world] centres of cells (N, 2) [row, col]."""
        rc = np.atleast_2d(cells)
        out: FloatArray = np.column_stack(
            (self.x0_m + (rc[:, 1] + 0.5) * self.cell_m, self.y0_m + (rc[:, 0] + 0.5) * self.cell_m)
        )
        return out

    def inside(self, cells: IntArray) -> BoolArray:
        """Which cells (N, 2) [row, col] are in the grid."""
        rc = np.atleast_2d(cells)
        out: BoolArray = (rc[:, 0] >= 0) & (rc[:, 0] < self.rows) & (rc[:, 1] >= 0) & (rc[:, 1] < self.cols)
        return out


@njit(cache=True, nogil=True)
def _mark_rays(mark: np.ndarray, touched: np.ndarray, u0: float, v0: float, ends_u: np.ndarray, ends_v: np.ndarray,
               hit: np.ndarray) -> int:  # pragma: no cover - compiled
    """Walk each ray (grid units) from (u0, v0); mark crossed cells 1 (free), end cells of hits 2.

    ``mark`` is (rows, cols) int8, all zero on entry; ``touched`` receives the flat index of
    every marked cell; returns how many. A cell a beam ends in stays occupied even if
    another beam crosses it (the occupied mark is never overwritten by a free one).
    """
    rows, cols = mark.shape
    n = 0
    for k in range(ends_u.size):
        u1 = ends_u[k]
        v1 = ends_v[k]
        du = u1 - u0
        dv = v1 - v0
        c = math.floor(u0)
        r = math.floor(v0)
        c_end = math.floor(u1)
        r_end = math.floor(v1)
        step_c = 1 if du > 0 else -1
        step_r = 1 if dv > 0 else -1
        t_dc = abs(1.0 / du) if du != 0 else math.inf
        t_dr = abs(1.0 / dv) if dv != 0 else math.inf
        t_c = ((c + 1 - u0) if du > 0 else (u0 - c)) * t_dc if du != 0 else math.inf
        t_r = ((r + 1 - v0) if dv > 0 else (v0 - r)) * t_dr if dv != 0 else math.inf
        limit = abs(c_end - c) + abs(r_end - r) + 2
        for _ in range(limit):
            if c == c_end and r == r_end:
                break
            if 0 <= r < rows and 0 <= c < cols and mark[r, c] == 0:
                mark[r, c] = 1
                touched[n] = r * cols + c
                n += 1
            if t_c < t_r:
                c += step_c
                t_c += t_dc
            else:
                r += step_r
                t_r += t_dr
        if 0 <= r_end < rows and 0 <= c_end < cols:
            if hit[k]:
                if mark[r_end, c_end] == 0:
                    touched[n] = r_end * cols + c_end
                    n += 1
                mark[r_end, c_end] = 2
            elif mark[r_end, c_end] == 0:
                mark[r_end, c_end] = 1
                touched[n] = r_end * cols + c_end
                n += 1
    return n


def ray_cells(spec: GridSpec, origin: FloatArray, ends: FloatArray, hit: BoolArray) -> tuple[IntArray, IntArray]:
    """Cells a scan marks: (flat free cells, flat occupied cells).

    Rays go from ``origin`` (2,) [m; world] to ``ends`` (B, 2) [m; world]; ``hit`` (B,) says
    which ended on an obstacle.
    """
    mark = np.zeros((spec.rows, spec.cols), dtype=np.int8)
    ends = np.atleast_2d(np.asarray(ends, dtype=np.float64))
    touched = np.empty(_touch_bound(spec, origin, ends), dtype=np.int64)
    u0 = (float(origin[0]) - spec.x0_m) / spec.cell_m
    v0 = (float(origin[1]) - spec.y0_m) / spec.cell_m
    eu = (ends[:, 0] - spec.x0_m) / spec.cell_m
    ev = (ends[:, 1] - spec.y0_m) / spec.cell_m
    n = _mark_rays(mark, touched, u0, v0, eu, ev, np.asarray(hit, dtype=np.bool_))
    idx = touched[:n]
    kind = mark.reshape(-1)[idx]
    free: IntArray = idx[kind == 1]
    occ: IntArray = idx[kind == 2]
    return free, occ


def _touch_bound(spec: GridSpec, origin: FloatArray, ends: FloatArray) -> int:
    span = np.abs(ends - np.asarray(origin)[None, :]).sum(axis=1) / spec.cell_m
    return int(np.sum(np.ceil(span) + 3)) + 1


class OccupancyMap:
    """Robot ``owner``'s view: its own layer, the newest layers of the others, their sum."""

    def __init__(self, spec: GridSpec, owner: int, track_hits: bool = False) -> None:
        """``track_hits``: keep where the own returns fell in each cell (``obstacle_points``)."""
        self.spec = spec
        self.track_hits = track_hits
        self.owner = int(owner)
        self.layers: dict[int, np.ndarray] = {owner: np.zeros((spec.rows, spec.cols), dtype=np.int16)}
        """Robot id -> (rows, cols) int16 log-odds layer."""
        self.versions: dict[int, np.ndarray] = {owner: np.zeros(spec.chunk_shape, dtype=np.int64)}
        """Robot id -> (chunk rows, chunk cols) version of each of its layer's chunks held here."""
        self.fused = np.zeros((spec.rows, spec.cols), dtype=np.int32)
        """Sum of all layers [LOGODDS_UNIT]."""
        self.pending: set[tuple[int, int, int]] = set()
        """(robot, chunk row, chunk col) chunks to send on (own updates and news to relay)."""
        self.hit_sum = np.zeros((spec.rows, spec.cols, 2), dtype=np.float64)
        """Sum of the own scans' returns [m; world] that ended in each cell (with ``track_hits``)."""
        self.hit_count = np.zeros((spec.rows, spec.cols), dtype=np.int64)
        """How many own returns ended in each cell."""

    # ---- own sensing ----------------------------------------------------------------
    def integrate(self, position: FloatArray, yaw_rad: float, ranges_m: FloatArray, angles_rad: FloatArray,
                  max_range_m: float, keep: BoolArray | None = None) -> int:
        """Add one scan to the own layer; returns the number of cells it changed.

        ``ranges_m`` (B,) [m] at ``angles_rad`` (B,) [rad; body frame] from ``position`` (2,)
        [m; world] with heading ``yaw_rad``; a range >= ``max_range_m`` is a beam that hit
        nothing (free up to the max range); ``keep`` (B,) False drops a beam (e.g. one that hit
        a robot: neither free nor occupied space is known behind it).
        """
        ranges = np.asarray(ranges_m, dtype=np.float64)
        angles = np.asarray(angles_rad, dtype=np.float64) + float(yaw_rad)
        use = np.isfinite(ranges) if keep is None else (np.asarray(keep, dtype=bool) & np.isfinite(ranges))
        if not np.all(np.isfinite(position)) or not use.any():
            return 0
        hit = ranges[use] < max_range_m
        # A return lies on the obstacle's surface: nudge it in, so a surface on a cell border
        # marks the obstacle's cell and not the free one before it.
        r = np.where(hit, ranges[use] + 1e-3, max_range_m)
        p = np.asarray(position, dtype=np.float64)
        ends = p + np.column_stack((r * np.cos(angles[use]), r * np.sin(angles[use])))
        free, occ = ray_cells(self.spec, p, ends, hit)
        if self.track_hits:
            self._add_hits(p + (ends[hit] - p) * (ranges[use][hit] / r[hit])[:, None])
        layer = self.layers[self.owner].reshape(-1)
        cells = np.concatenate((free, occ))
        before = layer[cells].astype(np.int32)
        miss = np.where(before[:free.size] >= LATCH, 0, -MISS).astype(np.int32)
        delta = np.concatenate((miss, np.full(occ.size, HIT, np.int32)))
        after = np.clip(before + delta, -LAYER_CLAMP, LAYER_CLAMP)
        changed = after != before
        cells, before, after = cells[changed], before[changed], after[changed]
        layer[cells] = after.astype(np.int16)
        self.fused.reshape(-1)[cells] += after - before
        if cells.size:
            chunks = np.unique((cells // self.spec.cols) // CHUNK * self.spec.chunk_shape[1]
                               + (cells % self.spec.cols) // CHUNK)
            ver = self.versions[self.owner].reshape(-1)
            ver[chunks] += 1
            cw = self.spec.chunk_shape[1]
            self.pending.update((self.owner, int(k // cw), int(k % cw)) for k in chunks)
        return int(cells.size)

    def _add_hits(self, points: FloatArray) -> None:
        """Add returns (M, 2) [m; world] to the sums of the cells they lie in."""
        rc = self.spec.cell_of(points)
        inside = self.spec.inside(rc)
        flat = rc[inside, 0] * self.spec.cols + rc[inside, 1]
        np.add.at(self.hit_count.reshape(-1), flat, 1)
        np.add.at(self.hit_sum.reshape(-1, 2), flat, points[inside])

    def obstacle_points(self) -> FloatArray:
        """(rows, cols, 2) where each occupied cell's obstacle is [m; world]; NaN for the other cells.

        The mean of the own returns that ended in the cell (with ``track_hits``), or its centre
        when only teammates' layers saw it (their chunks carry log-odds only).
        """
        occ = self.occupied()
        r, c = np.nonzero(occ)
        out = np.full((self.spec.rows, self.spec.cols, 2), np.nan)
        out[r, c] = self.spec.centre_of(np.column_stack((r, c)))
        seen = occ & (self.hit_count > 0)
        out[seen] = self.hit_sum[seen] / self.hit_count[seen][:, None]
        return out

    # ---- sharing --------------------------------------------------------------------
    def chunk_data(self, robot: int, cr: int, cc: int) -> bytes:
        """Robot ``robot``'s layer chunk (cr, cc) as little-endian int16 bytes."""
        layer = self.layers[robot]
        block = layer[cr * CHUNK:(cr + 1) * CHUNK, cc * CHUNK:(cc + 1) * CHUNK]
        return block.astype("<i2").tobytes()

    def version(self, robot: int, cr: int, cc: int) -> int:
        """Version of robot ``robot``'s chunk (cr, cc) held here (0: none)."""
        v = self.versions.get(robot)
        return int(v[cr, cc]) if v is not None else 0

    def newer(self, robot: int, cr: int, cc: int, version: int) -> bool:
        """Whether robot ``robot``'s chunk (cr, cc) at ``version`` is news here (never for the own layer)."""
        return robot != self.owner and version > self.version(robot, cr, cc)

    def merge_chunk(self, robot: int, cr: int, cc: int, version: int, data: bytes) -> bool:
        """Take robot ``robot``'s chunk if it is newer than the one held; True if it was.

        The own layer is never overwritten from outside (it is authoritative here).
        Raises ValueError on a chunk outside the grid or data of the wrong size.
        """
        rows, cols = self.spec.chunk_shape
        if not (0 <= cr < rows and 0 <= cc < cols):
            raise ValueError(f"map chunk ({cr}, {cc}) is outside the {rows} x {cols} chunk grid")
        if len(data) != CHUNK * CHUNK * 2:
            raise ValueError(f"map chunk ({cr}, {cc}): {len(data)} bytes, expected {CHUNK * CHUNK * 2}")
        if robot == self.owner or version <= self.version(robot, cr, cc):
            return False
        block = np.frombuffer(data, dtype="<i2").reshape(CHUNK, CHUNK)
        if not _block_in_clamp(block):
            raise ValueError(f"map chunk ({cr}, {cc}): log-odds outside +-{LAYER_CLAMP}")
        if robot not in self.layers:
            self.layers[robot] = np.zeros((self.spec.rows, self.spec.cols), dtype=np.int16)
            self.versions[robot] = np.zeros(self.spec.chunk_shape, dtype=np.int64)
        _swap_block(self.layers[robot], self.fused, block, cr * CHUNK, cc * CHUNK)
        self.versions[robot][cr, cc] = version
        self.pending.add((robot, cr, cc))
        return True

    def take_pending(self, max_chunks: int) -> list[tuple[int, int, int, int, bytes]]:
        """Up to ``max_chunks`` chunks to send: (robot, chunk row, chunk col, version, data).

        Own chunks go first (they are news to everyone), then relayed ones.
        """
        order = sorted(self.pending, key=lambda k: (k[0] != self.owner, k))
        out = []
        for key in order[:max_chunks]:
            robot, cr, cc = key
            self.pending.discard(key)
            out.append((robot, cr, cc, self.version(robot, cr, cc), self.chunk_data(robot, cr, cc)))
        return out

    # ---- reading --------------------------------------------------------------------
    def occupied(self) -> BoolArray:
        """(rows, cols) cells read as occupied."""
        out: BoolArray = self.fused > OCCUPIED
        return out

    def free(self) -> BoolArray:
        """(rows, cols) cells read as free."""
        out: BoolArray = self.fused < FREE
        return out

    def known(self) -> BoolArray:
        """(rows, cols) cells read as free or occupied."""
        out: BoolArray = (self.fused > OCCUPIED) | (self.fused < FREE)
        return out


@njit(cache=True, nogil=True)
def _block_in_clamp(block: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Every log-odds of a received chunk within +-``LAYER_CLAMP``."""
    for r in range(block.shape[0]):
        for c in range(block.shape[1]):
            if abs(np.int32(block[r, c])) > LAYER_CLAMP:
                return False
    return True


@njit(cache=True, nogil=True)
def _swap_block(layer: np.ndarray, fused: np.ndarray, block: np.ndarray, r0: int, c0: int) -> None:  # pragma: no cover
    """Put ``block`` in ``layer`` at (r0, c0) and move ``fused`` by the change (integers: exact)."""
    for r in range(block.shape[0]):
        for c in range(block.shape[1]):
            new = np.int32(block[r, c])
            fused[r0 + r, c0 + c] += new - np.int32(layer[r0 + r, c0 + c])
            layer[r0 + r, c0 + c] = block[r, c]


def warm_up() -> None:
    """Compile the ray walk now (numba), not on the first scan.

    Without a numba cache (a fresh checkout) the first call compiles for seconds: in a
    lockstep run that was the first tick's answer, and the sim timed out on it (measured).
    """
    spec = GridSpec(0.0, 0.0, 1.0, CHUNK, CHUNK)
    ray_cells(spec, np.array([1.5, 1.5]), np.array([[4.5, 2.5]]), np.array([True]))
    grid = OccupancyMap(spec, owner=0)
    grid.merge_chunk(1, 0, 0, 1, np.zeros((CHUNK, CHUNK), dtype="<i2").tobytes())
