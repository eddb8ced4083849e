"""The planner's numba-compiled Dijkstra field against a plain Python reference."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from realm_swarm.mapping import GridSpec
from realm_swarm.planner import GridPlanner, PlannerParams, _dijkstra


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
    field, bound = _dijkstra(cost, blocked, 18, 26, NO_GOAL, 0, 0)
    assert bound == math.inf
    ref = _reference(cost, blocked, 18, 26)
    assert np.array_equal(field, ref)
    assert np.isinf(field[blocked]).all() and np.isfinite(field).sum() > 100


def test_a_walled_in_start_reaches_nothing_and_corners_are_not_cut() -> None:
    blocked = np.zeros((5, 5), dtype=bool)
    blocked[1, 1:4] = blocked[3, 1:4] = blocked[2, 1] = blocked[2, 3] = True
    field, _ = _dijkstra(np.ones((5, 5)), blocked, 2, 2, NO_GOAL, 0, 0)
    assert field[2, 2] == 0.0 and np.isinf(np.delete(field.ravel(), 12)).all()
    open_grid = np.zeros((3, 3), dtype=bool)
    open_grid[0, 1] = True  # the diagonal (1, 1) -> (0, 2) would cut its corner: 1 + sqrt 2
    field, _ = _dijkstra(np.ones((3, 3)), open_grid, 1, 0, NO_GOAL, 0, 0)
    assert field[0, 2] == 3.0 and math.isclose(field[2, 2], 1 + math.sqrt(2))


NO_GOAL = np.zeros((0, 0), dtype=np.bool_)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_a_field_grown_toward_a_goal_gives_the_complete_fields_paths_to_every_goal(seed: int) -> None:
    """Stopped early at the goal, the field's final part gives the same path as the complete field;
    a path to any other cell (beyond what was grown) is the complete field's too."""
    rng = np.random.default_rng(seed)
    spec = GridSpec(0.0, 0.0, 0.2, 40, 60)
    occupied = rng.random((40, 60)) < 0.015
    occupied[:, 30] = True
    occupied[5:9, 30] = False  # one door in a wall across the grid
    full, part = GridPlanner(spec, PlannerParams()), GridPlanner(spec, PlannerParams())
    known = np.ones_like(occupied)
    for p in (full, part):
        p.set_map(occupied, known)
    free = np.argwhere(~full.blocked)
    start = spec.centre_of(free[rng.integers(free.shape[0])][None, :])[0]
    assert full.grow(start)
    reached = np.argwhere(np.isfinite(full.field))
    goals = spec.centre_of(reached[rng.choice(reached.shape[0], 12, replace=False)])
    goals = np.vstack((goals, spec.centre_of(np.argwhere(full.blocked)[:1])))  # and one nobody reaches
    assert part.grow(start, goals[0], 0.4)
    assert math.isfinite(part._final_below)  # it did stop early
    grown = np.isfinite(part.field).sum()
    assert grown < np.isfinite(full.field).sum()
    for goal in goals:  # the first within the grown part, the others mostly beyond it
        a, b = full.path_to(goal, 0.4), part.path_to(goal, 0.4)
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert np.array_equal(a.points, b.points) and a.length_m == b.length_m
    assert np.array_equal(part.complete_field(), full.field)
