"""The run-level estimator statistics of the agent side of the run directory."""

from __future__ import annotations

import numpy as np
import pytest

from realm_swarm.robot_messages import Telemetry
from sim_server.reports import AgentReports
from sim_server.truth import Truth


def tel(i: int, tick: int, row: dict[int, float], estimate: float, trusted: bool) -> Telemetry:
    return Telemetry(i, tick, 0.1 * tick, estimate, 0.5, trusted, row, {j: 1.0 for j in row}, 0.0, 0.5, 1.0,
                     "leader" if i == 0 else "follower", 0, 0)


TRUTH = Truth(np.zeros((2, 2)), np.ones((2, 2), dtype=bool), [(0, 1)], True, 2.0)


def test_one_tick_late_error_and_trusted_share_follow_the_pair_weight():
    # Two robots: lambda2 = 2 A_01. A_01 = 1, then 0.5, then 0.5: lambda2 2, 1, 1.
    rep = AgentReports(2, 0.1)
    for tick, (w, trusted) in enumerate([(1.0, False), (0.5, True), (0.5, True)]):
        for i in (0, 1):
            rep.add(tel(i, tick, {1 - i: w}, 2.0 * w, trusted and i == 0))
        rep.record(tick, TRUTH)
    s = rep.summary()
    # One tick late: |2 - 1| / 1 = 100 % at tick 1, 0 at tick 2.
    assert s["lambda2_one_tick_late_rel_error_p95"] == pytest.approx(np.percentile([1.0, 0.0], 95))
    assert s["trusted_fraction"] == pytest.approx(2 / 6)
    assert s["lambda2_est_rel_error_p95"] == pytest.approx(0.0)
