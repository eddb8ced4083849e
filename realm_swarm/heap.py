"""Garbage-collector set-up for the long-running processes (robots, sim)."""

from __future__ import annotations

import gc


def freeze_startup_objects() -> int:
    """Move everything allocated so far out of the collector's reach; returns how many objects.

    Call once start-up (imports, kernel compiles, world and map set-up) is done. Those objects
    live as long as the process, yet every full collection walked them: in a 16-robot
    in-process team one took 90 ms (a missed real-time tick) and the collector 2.5 % of the
    CPU; frozen, 0 full collections and about half the collector's time in the same run.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
