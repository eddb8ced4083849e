"""Ground truth every tick: pairwise range and true LoS, the true graph, its lambda2."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray, Points
from sim_server.world import World


@dataclass(frozen=True)
class Truth:
    """The true communication/LoS graph of N robots."""

    ranges_m: FloatArray
    """(N, N) pairwise distance [m]."""
    los: BoolArray
    """(N, N) symmetric: the segment between the pair touches no obstacle."""
    edges: list[tuple[int, int]]
    """Index pairs (i < j) in comm range and in true LoS."""
    connected: bool
    """The true graph is connected (True for fewer than two robots)."""
    lambda2: float
    """Second-smallest eigenvalue of the unweighted true Laplacian; 0 if disconnected or N < 2."""


def ground_truth(world: World, positions: Points, comm_range_m: float) -> Truth:
    """Compute the truth for robots at ``positions`` (N, 2) [m; world]."""
    n = positions.shape[0]
    diff = positions[:, None, :] - positions[None, :, :]
    ranges = np.hypot(diff[..., 0], diff[..., 1])
    iu, ju = np.triu_indices(n, k=1)
    los = np.eye(n, dtype=bool)
    if iu.size:
        clear = world.segment_clear(positions[iu], positions[ju])
        los[iu, ju] = clear
        los[ju, iu] = clear
    adj = los & (ranges <= comm_range_m)
    np.fill_diagonal(adj, False)
    edges = [(int(i), int(j)) for i, j in zip(iu, ju, strict=True) if adj[i, j]]
    lam2 = unweighted_lambda2(adj)
    connected = n < 2 or lam2 > 1e-9
    return Truth(ranges, los, edges, bool(connected), lam2 if connected else 0.0)


def unweighted_lambda2(adj: BoolArray) -> float:
    """lambda2 of the Laplacian of a 0/1 adjacency (N, N); 0.0 for N < 2."""
    n = adj.shape[0]
    if n < 2:
        return 0.0
    a = adj.astype(np.float64)
    lap = np.diag(a.sum(axis=1)) - a
    vals = np.linalg.eigvalsh(lap)
    return float(max(vals[1], 0.0))
