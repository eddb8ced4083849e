"""Frontiers on a shared map and targets chosen without a central allocator, with no I/O.

A frontier cell is a free cell next to an unknown one that a robot can stand in (not in
the blocked band); clusters of them (8-connected) are candidate targets. Each robot bids
for targets with its own path cost and publishes its pick; a target within
``separation_m`` of a pick made by a robot with a lower cost (ties: lower id) is taken.
Since every robot reads the same flooded picks, the picks settle on distinct targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from realm_swarm.arraytypes import BoolArray, FloatArray
from realm_swarm.mapping import GridSpec


@dataclass(frozen=True)
class Frontier:
    """A frontier cluster: where to go [m; world], how much it may reveal, what it costs."""

    x_m: float
    y_m: float
    size_m: float
    """Frontier length [m] (cells x cell size)."""
    cost_m: float
    """Path length from the robot [m]."""


@dataclass(frozen=True)
class Pick:
    """A robot's published target and its cost [m]."""

    robot: int
    x_m: float
    y_m: float
    cost_m: float


def frontier_mask(free: BoolArray, known: BoolArray, blocked: BoolArray) -> BoolArray:
    """(rows, cols) free, unblocked cells with an unknown 4-neighbour."""
    unknown = ~known
    edge = np.zeros_like(free)
    edge[1:, :] |= unknown[:-1, :]
    edge[:-1, :] |= unknown[1:, :]
    edge[:, 1:] |= unknown[:, :-1]
    edge[:, :-1] |= unknown[:, 1:]
    out: BoolArray = free & ~blocked & edge
    return out


GAIN_WINDOW = 9
"""Cells per side of the window in which a frontier cell's unknown neighbours are counted."""


def frontiers(spec: GridSpec, mask: BoolArray, distance_m: FloatArray, min_cells: int,
              known: BoolArray | None = None, min_gain_cells: int = 0, min_depth_m: float = 0.0) -> list[Frontier]:
    """Clusters of ``mask`` with at least ``min_cells`` cells and a reachable cell.

    ``distance_m`` (rows, cols) is the path cost from the robot (inf: unreachable). A
    cluster's target is its reachable cell nearest the cluster's centroid. With ``known``,
    a cluster counts only if one of its cells has at least ``min_gain_cells`` unknown cells
    in the ``GAIN_WINDOW`` square around it: slivers of unknown behind a wall corner that
    no pose can see into (measured: a score of them kept an explored office "unfinished")
    are not worth a trip. Nor, with ``min_depth_m``, is unknown space nowhere in that window
    farther than ``min_depth_m`` from a known cell: the inside of a 1 m shelf whose faces
    grazing beams have cleared (the face cells read free, the inside is never seen; measured:
    12 such frontiers kept the explored large world "exploring" for 10 minutes at 99%).
    """
    labels, count = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    if count == 0:
        return []
    gain = None
    if known is not None and min_gain_cells > 0:
        gain = ndimage.uniform_filter((~known).astype(np.float64), size=GAIN_WINDOW, mode="constant") * GAIN_WINDOW**2
    depth = None
    if known is not None and min_depth_m > 0 and not known.all():
        inside = np.asarray(ndimage.distance_transform_edt(~known), dtype=np.float64) * spec.cell_m
        depth = ndimage.maximum_filter(inside, size=GAIN_WINDOW, mode="constant")
    out = []
    objects = ndimage.find_objects(labels)
    for k, sl in enumerate(objects, start=1):
        if sl is None:
            continue
        sub = labels[sl] == k
        cells = np.argwhere(sub) + np.array([sl[0].start, sl[1].start])
        if cells.shape[0] < min_cells:
            continue
        if gain is not None and gain[cells[:, 0], cells[:, 1]].max() < min_gain_cells - 1e-6:
            continue
        if depth is not None and depth[cells[:, 0], cells[:, 1]].max() < min_depth_m - 1e-9:
            continue
        d = distance_m[cells[:, 0], cells[:, 1]]
        ok = np.isfinite(d)
        if not ok.any():
            continue
        centroid = cells.mean(axis=0)
        near = cells[ok][np.argmin(np.hypot(*(cells[ok] - centroid).T))]
        x, y = spec.centre_of(near[None, :])[0]
        out.append(Frontier(float(x), float(y), cells.shape[0] * spec.cell_m,
                            float(distance_m[near[0], near[1]])))
    return out


KEEP_M = 1.5
"""An option within this of a robot's current target [m] is that target, moved as the map grew."""


def choose(robot: int, options: list[Frontier], picks: list[Pick], separation_m: float,
           gain_per_m: float, gain_cap_m: float, current: tuple[float, float] | None = None,
           keep_bonus_m: float = 2.0, committed: bool = False, leader: int = -1) -> Frontier | None:
    """The best option for ``robot`` that no robot with a better bid has picked.

    Utility = ``gain_per_m`` x min(size, ``gain_cap_m``) - cost, plus ``keep_bonus_m`` for
    the option within ``KEEP_M`` of the robot's ``current`` target (no dithering between two
    similar frontiers). An option within ``separation_m`` of another robot's pick is taken
    when that robot's cost to its pick is lower than ours to the option (or equal and its
    id is lower). ``committed`` (the leader): the option nearest ``current`` within
    ``KEEP_M`` is kept whatever the others bid and whatever else scores higher.

    ``leader`` (the team's leader, -1: none): its pick outranks every bid. The leader chooses
    as if nobody else had picked, and an option near its pick is taken for everyone else
    whatever they bid. With followers that trail the leader rather than drive to their own
    picks (the ``realm`` controller), a follower's cheaper bid only kept the leader off the
    frontier nearest it, and the team went to a farther one and came back later (measured).
    """
    if committed and current is not None and options:
        near = min(options, key=lambda f: np.hypot(f.x_m - current[0], f.y_m - current[1]))
        if np.hypot(near.x_m - current[0], near.y_m - current[1]) <= KEEP_M:
            return near

    def utility(f: Frontier) -> float:
        u = gain_per_m * min(f.size_m, gain_cap_m) - f.cost_m
        if current is not None and np.hypot(f.x_m - current[0], f.y_m - current[1]) <= KEEP_M:
            u += keep_bonus_m
        return u

    ranked = sorted(options, key=lambda f: -utility(f))
    others = [] if robot == leader else [p for p in picks if p.robot != robot]
    for f in ranked:
        taken = False
        for p in others:
            if np.hypot(p.x_m - f.x_m, p.y_m - f.y_m) <= separation_m and (
                p.robot == leader or p.cost_m < f.cost_m or (p.cost_m == f.cost_m and p.robot < robot)
            ):
                taken = True
                break
        if not taken:
            return f
    return None
