"""The agent benchmark's control step: the whole team runs, robot 0's share is timed (numbers: `make bench`)."""

from __future__ import annotations

import numpy as np

from agents import bench


def test_control_step_bench_runs_the_team_and_maps_after_the_command() -> None:
    t = bench.control_step_ms(ticks=12)
    assert len(t.wall) == len(t.cpu) == len(t.mapping) == 12
    assert np.all(t.wall > 0) and np.all(np.isfinite(t.cpu))
    assert t.rounds == 7  # one flooding period of 7 robots a tick (real-time sync)
    # Every neighbour runs its estimator too, so robot 0's estimate converges and is trusted.
    assert t.trusted > 0.5
    # Robot 0 has no goal: its scan goes into the map after the command, outside the timed step.
    assert np.median(t.mapping) > 0.05
    assert t.state_bytes > 0 and t.scan_bytes > 0
