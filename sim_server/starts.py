"""Start positions: check given ones, or place a connected, collision-free cluster."""

from __future__ import annotations

import numpy as np

from realm_swarm.arraytypes import Points
from sim_server.world import World


class StartError(ValueError):
    """Start positions that cannot be used; the message names the robot and the problem."""


def check_starts(world: World, starts: Points, radius_m: float, margin_m: float = 0.05) -> None:
    """Raise StartError unless every start is in free space, ``radius_m + margin_m`` from walls and robots."""
    need = radius_m + margin_m
    clearance = world.clearance(starts)
    for i, (p, c) in enumerate(zip(starts, clearance, strict=True)):
        if not world.free_mask(p[None, :])[0]:
            raise StartError(f"robot {i}: start ({p[0]:.2f}, {p[1]:.2f}) is inside an obstacle or outside the world")
        if c < need:
            raise StartError(
                f"robot {i}: start ({p[0]:.2f}, {p[1]:.2f}) is {c:.2f} m from an obstacle; needs >= {need:.2f} m"
            )
    for i in range(len(starts)):
        for j in range(i + 1, len(starts)):
            gap = float(np.linalg.norm(starts[i] - starts[j]))
            if gap < 2.0 * radius_m + margin_m:
                need_gap = 2 * radius_m + margin_m
                raise StartError(f"robots {i} and {j}: starts are {gap:.2f} m apart; need >= {need_gap:.2f} m")


def auto_starts(
    world: World,
    anchor: tuple[float, float],
    count: int,
    radius_m: float,
    spacing_m: float = 1.2,
    comm_range_m: float = 10.0,
) -> Points:
    """``count`` starts on a square lattice round ``anchor``, nearest first.

    Each start is clear of walls by ``radius_m`` + 0.15 m and in line of sight and comm range
    of an earlier one, so the true graph starts connected. Raises StartError if the free
    space round the anchor is too small.
    """
    # Never closer than two radii plus a margin, whatever spacing was asked for.
    spacing_m = max(spacing_m, 2.0 * radius_m + 0.1)
    reach = int(np.ceil(np.sqrt(count) * 4 + 6))
    offsets = np.array([(i, j) for i in range(-reach, reach + 1) for j in range(-reach, reach + 1)], dtype=float)
    order = np.argsort(np.hypot(offsets[:, 0], offsets[:, 1]), kind="stable")
    cand = np.asarray(anchor) + offsets[order] * spacing_m
    free = world.free_mask(cand)
    cand = cand[free]
    cand = cand[world.clearance(cand) >= radius_m + 0.15]
    chosen: list[np.ndarray] = []
    for p in cand:
        if len(chosen) == count:
            break
        if not chosen:
            chosen.append(p)
            continue
        prev = np.array(chosen)
        near = np.hypot(*(prev - p).T) <= comm_range_m
        if near.any() and world.segment_clear(prev[near], np.repeat(p[None, :], int(near.sum()), axis=0)).any():
            chosen.append(p)
    if len(chosen) < count:
        raise StartError(
            f"only {len(chosen)} of {count} robots fit round the anchor ({anchor[0]:.1f}, {anchor[1]:.1f}); "
            "give starts explicitly or choose another anchor"
        )
    return np.array(chosen)
