"""Never step where a teammate gone silent could be. Pure: positions in, a verdict out.

A robot's lidar drops the returns on other robots (they must not block its visible region),
so it knows where its teammates are only from their states. A teammate that is alive but not
heard in this exchange (lost messages, a freeze, a partition of the radio) may have moved up
to U_max x the age of its last state since: its reachable disc. If this tick's step could
meet that disc, the robot holds still (zero velocity) instead of moving blind. After
``horizon_s`` the old state says nothing any more (a frozen or dead robot's liveliness token is
gone by then; a partitioned one is the radio's to bring back) and is no longer considered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from realm_swarm.arraytypes import FloatArray
from realm_swarm.follow import segment_clearance


@dataclass(frozen=True)
class SilentPeer:
    """A teammate's last known position [m; world] and how old it is [s, sim time]."""

    robot_id: int
    position: FloatArray
    age_s: float


def blocking_peer(p: FloatArray, step: FloatArray, silent: list[SilentPeer], radius_m: float, u_max_mps: float,
                  horizon_s: float, margin_m: float = 0.1, latency_s: float = 0.0) -> int | None:
    """The first silent teammate whose reachable disc this step (``p`` -> ``p + step`` [m]) could meet.

    Reach = U_max x (age + ``latency_s``) + both radii + ``margin_m``: the step is taken up to
    ``latency_s`` after this tick [s], while the teammate may still move. Peers older than
    ``horizon_s`` are skipped. None: the step is clear of every silent teammate.
    """
    for peer in silent:
        if peer.age_s > horizon_s:
            continue
        reach = u_max_mps * (peer.age_s + latency_s) + 2.0 * radius_m + margin_m
        if segment_clearance(peer.position[None, :], p, p + step) < reach:
            return peer.robot_id
    return None


def silent_peers(t_s: float, heard: set[int], alive: set[int], me: int,
                 last: dict[int, tuple[float, float, float]]) -> list[SilentPeer]:
    """Alive teammates not in ``heard`` with a last state (x, y [m], t [s]) in ``last``."""
    return [
        SilentPeer(j, np.array([x, y]), max(t_s - t, 0.0))
        for j, (x, y, t) in sorted(last.items()) if j in alive and j != me and j not in heard
    ]
