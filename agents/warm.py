"""Compile the robots' numba kernels once, before a launch starts many robot processes.

A fresh checkout has no numba compile cache: sixteen robot processes compiling the same
kernels at once on two cores took longer than ``run.start_timeout_s`` (30 s) and the launch
failed. ``python -m agents.warm`` compiles them in one process; the robots then load the cache.
"""

from __future__ import annotations

import sys

from realm_swarm import edges_jit, follow, mapping, planner
from realm_swarm.visibility import distance, ring_jit


def warm_up(with_map: bool) -> None:
    """Compile (or load from the cache) every kernel a robot runs; the map's only ``with_map``."""
    distance.warm_up()
    ring_jit.warm_up()
    edges_jit.warm_up()
    follow.warm_up()
    if with_map:
        mapping.warm_up()
        planner.warm_up()


if __name__ == "__main__":
    warm_up(with_map="--map" in sys.argv[1:])
