"""Planning in partly unknown space, in the spirit of the FAR planner, with no I/O.

Plan on the robot's current map with unknown cells traversable and occupied cells
inflated by the robot's radius; cells near obstacles cost more (paths keep to the middle
of corridors, where line of sight to the team is widest). Replanning is cheap (one
Dijkstra field from the robot, numba-compiled), so the caller replans as the map grows.
The robot steers to the farthest point of the path it can reach in a straight line
(``waypoint``). A goal whose every cell near it is walled off is unreachable.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import ndimage

from realm_swarm.arraytypes import BoolArray, FloatArray, IntArray
from realm_swarm.follow import move_clearance, segment_clearance
from realm_swarm.mapping import GridSpec

_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class PlannerParams:
    """How the planner reads the map."""

    radius_m: float = 0.3
    """Robot radius [m]: cells closer than this (+ ``clearance_m``) to an obstacle are blocked."""
    clearance_m: float = 0.1
    """Extra gap to obstacles [m]."""
    comfort_m: float = 0.8
    """Cells within this of the blocked band cost up to ``1 + near_cost`` (keeps paths centred)."""
    near_cost: float = 3.0
    unknown_cost: float = 1.0
    """Cost factor of an unknown cell (1: as free, the FAR planner's attemptable space)."""
    scan_gap_m: float = 0.08
    """Cells whose centre is closer than ``radius_m`` + this to one of the robot's own scan
    returns are blocked too (the step guard's wall gap, at the returns' own precision)."""
    teammate_reach_m: float = 0.8
    """Cells whose centre is within this of a teammate's position [m] cost ``teammate_cost`` more."""
    teammate_cost: float = 20.0
    """Extra cost factor of a cell next to a teammate: going round one in the open costs little,
    passing one in a corridor (where robots cannot pass) costs as much as ~16 m of free way."""


@njit(cache=True, nogil=True)
def _dijkstra(cost: np.ndarray, blocked: np.ndarray, r0: int, c0: int, goal: np.ndarray, g0: int,
              h0: int) -> tuple[np.ndarray, float]:  # pragma: no cover
    """Path length field [cells x cost] from (r0, c0), 8-connected, no corner cutting; inf where unreachable.

    ``goal`` (h, w) marks goal cells in the window at row ``g0``, column ``h0`` (an empty array: none).
    The search stops once it pops a cell farther than the nearest goal cell found; it returns
    that distance, the bound below which every value of the field is final (inf: complete).
    """
    rows, cols = cost.shape
    dist = np.full((rows, cols), np.inf)
    dist[r0, c0] = 0.0
    heap = [(0.0, r0 * cols + c0)]
    drs = (-1, -1, -1, 0, 0, 1, 1, 1)
    dcs = (-1, 0, 1, -1, 1, -1, 0, 1)
    gh, gw = goal.shape
    best = np.inf
    if 0 <= r0 - g0 < gh and 0 <= c0 - h0 < gw and goal[r0 - g0, c0 - h0]:
        best = 0.0
    while heap:
        d, k = heapq.heappop(heap)
        if d > best:
            return dist, d
        r = k // cols
        c = k % cols
        if d > dist[r, c]:
            continue
        for m in range(8):
            rr = r + drs[m]
            cc = c + dcs[m]
            if rr < 0 or rr >= rows or cc < 0 or cc >= cols or blocked[rr, cc]:
                continue
            diag = drs[m] != 0 and dcs[m] != 0
            if diag and (blocked[r, cc] or blocked[rr, c]):
                continue
            step = 0.5 * (cost[r, c] + cost[rr, cc]) * (1.4142135623730951 if diag else 1.0)
            nd = d + step
            if nd < dist[rr, cc]:
                dist[rr, cc] = nd
                heapq.heappush(heap, (nd, rr * cols + cc))
                if nd < best and 0 <= rr - g0 < gh and 0 <= cc - h0 < gw and goal[rr - g0, cc - h0]:
                    best = nd
    return dist, np.inf


@njit(cache=True, nogil=True)
def _near_points(points: np.ndarray, x0: float, y0: float, cell: float, reach: float) -> np.ndarray:  # pragma: no cover
    """(rows, cols) cells whose centre is closer than ``reach`` [m] to the point of an occupied cell.

    ``points`` (rows, cols, 2) [m; world] holds each occupied cell's obstacle point, NaN elsewhere;
    only points with a free 8-neighbour matter (inner cells of a wall are farther than its face).
    """
    rows, cols = points.shape[0], points.shape[1]
    out = np.zeros((rows, cols), dtype=np.bool_)
    k = math.ceil(reach / cell) + 1
    r2 = reach * reach
    for r in range(rows):
        for c in range(cols):
            px = points[r, c, 0]
            if px != px:
                continue
            inner = True
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < rows and 0 <= cc < cols and points[rr, cc, 0] != points[rr, cc, 0]:
                        inner = False
            out[r, c] = True
            if inner:
                continue
            py = points[r, c, 1]
            for rr in range(max(r - k, 0), min(r + k + 1, rows)):
                dy = y0 + (rr + 0.5) * cell - py
                for cc in range(max(c - k, 0), min(c + k + 1, cols)):
                    dx = x0 + (cc + 0.5) * cell - px
                    if dx * dx + dy * dy < r2:
                        out[rr, cc] = True
    return out


@njit(cache=True, nogil=True)
def _descend(dist: np.ndarray, r: int, c: int, max_steps: int) -> np.ndarray:  # pragma: no cover
    """Cells from (r, c) down the field to its zero, steepest neighbour each step."""
    rows, cols = dist.shape
    out = np.empty((max_steps + 1, 2), dtype=np.int64)
    out[0, 0] = r
    out[0, 1] = c
    n = 1
    for _ in range(max_steps):
        if dist[r, c] == 0.0:
            break
        best = dist[r, c]
        br, bc = r, c
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr = r + dr
                cc = c + dc
                if (dr or dc) and 0 <= rr < rows and 0 <= cc < cols and dist[rr, cc] < best:
                    best = dist[rr, cc]
                    br, bc = rr, cc
        if br == r and bc == c:
            break
        r, c = br, bc
        out[n, 0] = r
        out[n, 1] = c
        n += 1
    return out[:n]


@dataclass
class Plan:
    """A path [m; world] from the robot (first point) to the goal cell reached (last point)."""

    points: FloatArray
    length_m: float


class GridPlanner:
    """Blocked cells and costs of one map reading; Dijkstra fields from the robot."""

    def __init__(self, spec: GridSpec, params: PlannerParams) -> None:
        self.spec = spec
        self.params = params
        self.blocked: BoolArray = np.zeros((spec.rows, spec.cols), dtype=bool)
        self.cost: FloatArray = np.ones((spec.rows, spec.cols))
        self.field: FloatArray | None = None
        self._final_below = math.inf
        """Values of ``field`` below this are final (inf: the field is complete; see ``grow``)."""
        self._origin: tuple[int, int] | None = None

    def set_map(self, occupied: BoolArray, known: BoolArray, returns: FloatArray | None = None,
                teammates: FloatArray | None = None, remembered: BoolArray | None = None,
                points: FloatArray | None = None) -> None:
        """New map reading: (rows, cols) occupied and known (free or occupied) cells.

        ``returns`` (M, 2) [m; world]: the robot's own latest scan returns. The map's distances
        are cell centre to cell centre, so a cell two cells from an occupied one may lie 0.3 m
        from the return in it: the planner took 0.7 m gaps between clutter that the step guard
        (``radius_m`` + wall gap to every return) never lets the robot through, and the team
        stood at one for 10 minutes (measured, Willow Garage map). Near the returns the band
        is therefore measured from the returns themselves. ``teammates`` (K, 2) [m; world]: the
        neighbours' positions, whose cells cost more (``teammate_cost``). ``remembered``
        (rows, cols): cells earlier scans' returns blocked (``returns_band``), blocked too.
        ``points`` (rows, cols, 2) [m; world]: where in each occupied cell its obstacle is
        (``OccupancyMap.obstacle_points``; NaN for the other cells): the blocked band is then
        measured from those points instead of the cell centres (``planner.subcell_obstacles``).
        """
        p = self.params
        s = self.spec.cell_m
        if occupied.any():
            gap = np.asarray(ndimage.distance_transform_edt(~occupied), dtype=np.float64) * s
        else:
            gap = np.full(occupied.shape, np.inf)
        reach = p.radius_m + p.clearance_m
        if points is not None:
            self.blocked = _near_points(points, self.spec.x0_m, self.spec.y0_m, s, reach)
        else:
            self.blocked = gap < reach
        if returns is not None and returns.shape[0]:
            self.blocked |= self.returns_band(returns)
        if remembered is not None:
            self.blocked |= remembered
        near = np.clip(1.0 - (gap - reach) / max(p.comfort_m, 1e-9), 0.0, 1.0)
        cost = 1.0 + p.near_cost * near
        self.cost = np.where(known, cost, cost * p.unknown_cost)
        if teammates is not None and teammates.shape[0]:
            self.cost = self.cost + p.teammate_cost * cells_near(self.spec, teammates, p.teammate_reach_m)
        self.field = None
        self._final_below = math.inf
        self._origin = None

    def returns_band(self, returns: FloatArray) -> BoolArray:
        """(rows, cols) cells too near scan ``returns`` (M, 2) [m; world] for the robot's disc (radius + scan gap)."""
        return cells_near(self.spec, returns, self.params.radius_m + self.params.scan_gap_m)

    def start_cell(self, position: FloatArray) -> tuple[int, int] | None:
        """The robot's cell, or the nearest unblocked cell within 0.6 m when it is in the blocked band."""
        rc = self.spec.cell_of(np.asarray(position, dtype=float))[0]
        if not self.spec.inside(rc[None, :])[0]:
            return None
        r, c = int(rc[0]), int(rc[1])
        if not self.blocked[r, c]:
            return r, c
        reach = math.ceil(0.6 / self.spec.cell_m)
        r0, r1 = max(r - reach, 0), min(r + reach + 1, self.spec.rows)
        c0, c1 = max(c - reach, 0), min(c + reach + 1, self.spec.cols)
        free = np.argwhere(~self.blocked[r0:r1, c0:c1])
        if free.size == 0:
            return None
        d = np.hypot(free[:, 0] + r0 - r, free[:, 1] + c0 - c)
        k = int(np.argmin(d))
        return int(free[k, 0] + r0), int(free[k, 1] + c0)

    def grow(self, position: FloatArray, toward: FloatArray | None = None, tolerance_m: float = 0.0) -> bool:
        """Dijkstra field from the robot's cell; False if the robot is off the map or walled in.

        ``toward`` (2,) [m; world]: the goal the next ``path_to`` asks for (with ``tolerance_m``);
        the field is then grown only as far as the cheapest cell near it. A ``path_to`` that
        needs more (another goal) completes the field first, so every answer is the one of the
        complete field. A replan to a goal 20 m off on the office grid settled a fraction of
        its 57 000 cells.
        """
        start = self.start_cell(position)
        if start is None:
            self.field = None
            return False
        window = self._goal_window(np.asarray(toward, dtype=float), tolerance_m) if toward is not None else None
        if window is None:
            goal, g0, h0 = np.zeros((0, 0), dtype=np.bool_), 0, 0
        else:
            (g0, _, h0, _), goal = window
        self.field, self._final_below = _dijkstra(self.cost, self.blocked, start[0], start[1], goal, g0, h0)
        self._origin = start
        return True

    def complete_field(self) -> FloatArray:
        """The whole field (grown on if ``grow`` stopped early); needs ``grow``."""
        assert self.field is not None and self._origin is not None, "call grow() first"
        if math.isfinite(self._final_below):
            self.field, self._final_below = _dijkstra(self.cost, self.blocked, *self._origin,
                                                      np.zeros((0, 0), dtype=np.bool_), 0, 0)
        return self.field

    def _goal_window(self, goal: FloatArray, tolerance_m: float) -> tuple[tuple[int, int, int, int], BoolArray] | None:
        """The cells ``path_to`` picks among: ((r0, r1, c0, c1), near (r1 - r0, c1 - c0)); None if off the map."""
        reach = max(math.ceil(tolerance_m / self.spec.cell_m), 0)
        gr, gc = (int(v) for v in self.spec.cell_of(goal)[0])
        r0, r1 = max(gr - reach, 0), min(gr + reach + 1, self.spec.rows)
        c0, c1 = max(gc - reach, 0), min(gc + reach + 1, self.spec.cols)
        if r0 >= r1 or c0 >= c1:
            return None
        rr, cc = np.meshgrid(np.arange(r0, r1), np.arange(c0, c1), indexing="ij")
        centres = self.spec.centre_of(np.column_stack((rr.ravel(), cc.ravel())))
        near = (np.hypot(*(centres - goal).T) <= max(tolerance_m, 0.5 * self.spec.cell_m * _SQRT2))
        return (r0, r1, c0, c1), near.reshape(r1 - r0, c1 - c0)

    def distance_m(self, cells: IntArray) -> FloatArray:
        """Path cost [m] of cells (N, 2) [row, col] from the robot (inf: unreachable); needs ``grow``."""
        field = self.complete_field()
        rc = np.atleast_2d(cells)
        inside = self.spec.inside(rc)
        out = np.full(rc.shape[0], np.inf)
        out[inside] = field[rc[inside, 0], rc[inside, 1]] * self.spec.cell_m
        return out

    def path_to(self, goal: FloatArray, tolerance_m: float) -> Plan | None:
        """Cheapest path to the goal, or to the cheapest reachable cell within ``tolerance_m`` of it.

        None when no cell that near the goal is reachable (the goal is walled off, or off the map).
        """
        assert self.field is not None, "call grow() first"
        found = self._goal_window(np.asarray(goal, dtype=float), tolerance_m)
        if found is None:
            return None
        (r0, r1, c0, c1), near = found
        score = np.where(near, self.field[r0:r1, c0:c1], np.inf)
        if not float(score.min()) < self._final_below:
            # Every value below the bound is final, and so is the descent from one (it only
            # steps to lower values); past it the field grown toward another goal is not.
            self.complete_field()
            score = np.where(near, self.field[r0:r1, c0:c1], np.inf)
        if not np.isfinite(score).any():
            return None
        k = int(np.argmin(score))
        r, c = divmod(k, score.shape[1])
        cells = _descend(self.field, r + r0, c + c0, self.spec.rows * self.spec.cols)[::-1]
        pts = self.spec.centre_of(cells)
        return Plan(pts, float(self.field[r + r0, c + c0] * self.spec.cell_m))

    def segment_free(self, a: FloatArray, b: FloatArray) -> bool:
        """Whether the straight segment a -> b [m; world] stays out of blocked cells."""
        n = max(math.ceil(float(np.linalg.norm(np.asarray(b) - a)) / (0.5 * self.spec.cell_m)), 1)
        t = np.linspace(0.0, 1.0, n + 1)[:, None]
        cells = self.spec.cell_of(np.asarray(a) + t * (np.asarray(b) - np.asarray(a)))
        inside = self.spec.inside(cells)
        if not inside.all():
            return False
        return not bool(self.blocked[cells[:, 0], cells[:, 1]].any())


def cells_near(spec: GridSpec, points: FloatArray, reach_m: float) -> BoolArray:
    """(rows, cols) cells whose centre lies closer than ``reach_m`` to any of ``points`` (M, 2) [m; world]."""
    out: BoolArray = np.zeros((spec.rows, spec.cols), dtype=bool)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if pts.shape[0] == 0 or reach_m <= 0.0:
        return out
    k = math.ceil(reach_m / spec.cell_m) + 1
    dr, dc = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij")
    offsets = np.column_stack((dr.ravel(), dc.ravel()))
    cells = (spec.cell_of(pts)[:, None, :] + offsets[None, :, :]).reshape(-1, 2)
    near = np.hypot(*(spec.centre_of(cells) - np.repeat(pts, offsets.shape[0], axis=0)).T) < reach_m
    cells = cells[near & spec.inside(cells)]
    out[cells[:, 0], cells[:, 1]] = True
    return out


def waypoint(planner: GridPlanner, position: FloatArray, plan: Plan, lookahead_m: float,
             scan: FloatArray | None = None, clearance_m: float = 0.0) -> FloatArray:
    """The farthest point of ``plan`` within ``lookahead_m`` (path length) the robot reaches straight.

    Straight on the map, and, with ``scan`` (M, 2) [m; world], also clear of the robot's own
    scan returns by ``clearance_m``: a thin wall the map has not marked yet (seen end-on)
    let a waypoint through it win, and the robot pressed against the wall for good
    (measured, office). Falls back to the path's next cell when no farther point is in
    straight reach. ``position`` (2,) [m; world] is only used when the path is empty.
    """
    pts = plan.points
    if pts.shape[0] == 0:
        out: FloatArray = np.asarray(position, dtype=float)
        return out
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1) if pts.shape[0] > 1 else np.zeros(0)
    along = np.concatenate(([0.0], np.cumsum(seg)))
    last = int(np.searchsorted(along, lookahead_m, side="right")) - 1
    # From the path's first cell: the robot itself may stand in the blocked band by a wall.
    here = np.asarray(position, dtype=float)
    clear = 0.0 if scan is None else move_clearance(scan, here, clearance_m)
    for k in range(max(last, 0), 0, -1):
        if planner.segment_free(pts[0], pts[k]) and (scan is None or segment_clearance(scan, here, pts[k]) >= clear):
            pick: FloatArray = pts[k]
            return pick
    nxt: FloatArray = pts[min(1, pts.shape[0] - 1)]
    return nxt


def warm_up() -> None:
    """Compile the Dijkstra field and the descent now (numba), not on the first replan."""
    blocked = np.zeros((3, 3), dtype=bool)
    field, _ = _dijkstra(np.ones((3, 3)), blocked, 0, 0, np.zeros((0, 0), dtype=np.bool_), 0, 0)
    _descend(field, 2, 2, 9)
    _near_points(np.full((3, 3, 2), np.nan), 0.0, 0.0, 0.2, 0.3)
