"""Coverage: the fraction of reachable free area that has been inside some robot's scan."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from realm_swarm.arraytypes import BoolArray, FloatArray, Points
from sim_server.world import World


class Coverage:
    """A coverage grid over the world's bounds at ``cell_m`` [m].

    Reachable cells are those a robot of ``radius_m`` can get to from the starts (free
    space eroded by the radius, 4-connected to a start) plus the band it can touch
    (dilated back by the radius), restricted to free space. A cell is covered once its
    centre lies within the range of the scan beam pointing at it.
    """

    def __init__(self, world: World, starts: Points, radius_m: float, max_range_m: float, cell_m: float = 0.2) -> None:
        x0, y0, x1, y1 = world.bounds
        self.cell_m = float(cell_m)
        self.origin = np.array([x0, y0])
        w = max(int(np.ceil((x1 - x0) / cell_m)), 1)
        h = max(int(np.ceil((y1 - y0) / cell_m)), 1)
        cols, rows = np.meshgrid(np.arange(w), np.arange(h))
        centres = self.origin + (np.column_stack((cols.ravel(), rows.ravel())) + 0.5) * cell_m
        free = world.free_mask(centres).reshape(h, w)
        depth = np.asarray(ndimage.distance_transform_edt(free), dtype=np.float64) * cell_m
        core = free & (depth >= radius_m)
        labels, _ = ndimage.label(core)
        start_cells = self._cells(starts)
        ok = (start_cells[:, 0] >= 0) & (start_cells[:, 0] < h) & (start_cells[:, 1] >= 0) & (start_cells[:, 1] < w)
        ids = {int(labels[r, c]) for r, c in start_cells[ok]} - {0}
        reach = np.isin(labels, sorted(ids)) if ids else np.zeros_like(core)
        grow = int(np.ceil(radius_m / cell_m)) + 1
        reach = ndimage.binary_dilation(reach, iterations=grow) & free
        self.reachable: BoolArray = reach
        self.covered: BoolArray = np.zeros_like(reach)
        self.total = int(reach.sum())
        span = int(np.ceil(max_range_m / cell_m)) + 1
        dc, dr = np.meshgrid(np.arange(-span, span + 1), np.arange(-span, span + 1))
        keep = np.hypot(dc, dr) * cell_m <= max_range_m + 2 * cell_m
        self._stencil = np.column_stack((dr[keep], dc[keep]))

    def _cells(self, points: Points) -> np.ndarray:
        rc = np.floor((points - self.origin) / self.cell_m).astype(np.intp)
        out: np.ndarray = rc[:, ::-1]
        return out

    def update(self, positions: Points, yaws: FloatArray, ranges_m: FloatArray, angles: FloatArray) -> float:
        """Mark what each robot's scan (N, B) [m] at ``angles`` (B,) [rad; body] covers; return the fraction."""
        h, w = self.covered.shape
        beams = angles.size
        step = 2.0 * np.pi / beams
        for p, yaw, ranges in zip(positions, yaws, ranges_m, strict=True):
            cell = self._cells(p[None, :])[0]
            rc = cell[None, :] + self._stencil
            inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
            rc = rc[inside]
            rc = rc[self.reachable[rc[:, 0], rc[:, 1]] & ~self.covered[rc[:, 0], rc[:, 1]]]
            if rc.size == 0:
                continue
            rel = self.origin + (rc[:, ::-1] + 0.5) * self.cell_m - p
            dist = np.hypot(rel[:, 0], rel[:, 1])
            beam = np.round((np.arctan2(rel[:, 1], rel[:, 0]) - yaw - angles[0]) / step).astype(np.intp) % beams
            seen = dist <= ranges[beam]
            self.covered[rc[seen, 0], rc[seen, 1]] = True
        return self.fraction

    @property
    def fraction(self) -> float:
        """Covered share of the reachable cells, in [0, 1]; 0 when nothing is reachable."""
        return float(self.covered.sum() / self.total) if self.total else 0.0

    def covered_area_m2(self) -> FloatArray:
        """Covered and reachable area [m^2] as a 2-vector."""
        a = self.cell_m**2
        return np.array([self.covered.sum() * a, self.total * a])
