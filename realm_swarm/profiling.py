"""``REALM_PROFILE_DIR``: run a process's loop under cProfile and keep the stats."""

from __future__ import annotations

import cProfile
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

log = logging.getLogger("realm.profile")

PROFILE_ENV = "REALM_PROFILE_DIR"
"""Set to a directory: each robot writes ``robot-<id>.prof`` there and the sim ``sim.prof``."""

T = TypeVar("T")


def profile_path(name: str) -> Path | None:
    """Where this process writes its stats (``<dir>/<name>.prof``), or None when profiling is off."""
    where = os.environ.get(PROFILE_ENV)
    return Path(where) / f"{name}.prof" if where else None


def run_maybe_profiled(name: str, loop: Callable[[], T]) -> T:
    """``loop()``; under cProfile when ``REALM_PROFILE_DIR`` is set (stats written when it returns or fails).

    Timed by the CPU time of the calling thread, not the wall clock: with 17 processes on 2
    cores a wall-clock profile counts the time a function was preempted (a state decode took
    2.6 ms by the wall clock in a 16-robot run against 0.2 ms in one process; measured).
    """
    out = profile_path(name)
    if out is None:
        return loop()
    profile = cProfile.Profile(time.thread_time)
    profile.enable()
    try:
        return loop()
    finally:
        profile.disable()
        profile.dump_stats(out)
        log.info("%s: profile written to %s", name, out)
