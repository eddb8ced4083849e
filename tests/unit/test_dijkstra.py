"""The planner's numba-compiled Dijkstra field against a plain Python reference."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from realm_swarm.planner import _dijkstra


def _reference(cost: np.ndarray, blocked: np.ndarray, r0: int, c0: int) -> np.ndarray:
    rows, cols = cost.shape
    dist = np.full((rows, cols), np.inf)
    dist[r0, c0] = 0.0
    heap = [(0.0, r0 * cols + c0)]
    while heap:
        d, k = heapq.heappop(heap)
        r, c = divmod(k, cols)
        if d > dist[r, c]:
            continue
        for dr, dc in ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)):
            rr, cc = r + dr, c + dc
            if not (0 <= rr < rows and 0 <= cc < cols) or blocked[rr, cc]:
                continue
            diag = dr != 0 and dc != 0
            if diag and (blocked[r, cc] or blocked[rr, c]):
                continue  # no corner cutting
            nd = d + 0.5 * (cost[r, c] + cost[rr, cc]) * (1.4142135623730951 if diag else 1.0)
            if nd < dist[rr, cc]:
                dist[rr, cc] = nd
                heapq.heappush(heap, (nd, rr * cols + cc))
    return dist


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_field_is_the_reference_to_the_bit_on_cluttered_grids_with_ties(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (37, 53)
    # Costs on a coarse lattice give many equal-length paths, so the pop order decides ties.
    cost = 1.0 + np.round(rng.random(shape) * 4) / 2
    blocked = rng.random(shape) < 0.25
    blocked[18, 26] = False
    field = _dijkstra(cost, blocked, 18, 26)
    ref = _reference(cost, blocked, 18, 26)
    assert np.array_equal(field, ref)
    assert np.isinf(field[blocked]).all() and np.isfinite(field).sum() > 100


def test_a_walled_in_start_reaches_nothing_and_corners_are_not_cut() -> None:
    blocked = np.zeros((5, 5), dtype=bool)
    blocked[1, 1:4] = blocked[3, 1:4] = blocked[2, 1] = blocked[2, 3] = True
    field = _dijkstra(np.ones((5, 5)), blocked, 2, 2)
    assert field[2, 2] == 0.0 and np.isinf(np.delete(field.ravel(), 12)).all()
    open_grid = np.zeros((3, 3), dtype=bool)
    open_grid[0, 1] = True  # the diagonal (1, 1) -> (0, 2) would cut its corner: 1 + sqrt 2
    field = _dijkstra(np.ones((3, 3)), open_grid, 1, 0)
    assert field[0, 2] == 3.0 and math.isclose(field[2, 2], 1 + math.sqrt(2))
