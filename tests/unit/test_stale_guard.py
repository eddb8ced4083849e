"""The silent-teammate guard: a step that could meet a teammate's reachable disc is refused."""

from __future__ import annotations

import numpy as np

from agents.stale_guard import SilentPeer, blocking_peer, silent_peers

R, U = 0.3, 1.0


def test_a_step_toward_a_recently_silent_teammate_is_refused_and_away_is_allowed() -> None:
    p = np.zeros(2)
    peer = SilentPeer(3, np.array([1.5, 0.0]), age_s=0.5)  # reach 0.5 + 0.6 + 0.1 = 1.2 m
    assert blocking_peer(p, np.array([0.1, 0.0]), [peer], R, U, horizon_s=2.0) is None  # 1.4 m off
    assert blocking_peer(p, np.array([0.35, 0.0]), [peer], R, U, horizon_s=2.0) == 3  # 1.15 m off
    assert blocking_peer(p, np.array([-0.1, 0.0]), [peer], R, U, horizon_s=2.0) is None


def test_the_reachable_disc_covers_the_time_until_the_step_is_taken() -> None:
    p, step = np.zeros(2), np.array([0.1, 0.0])
    peer = SilentPeer(3, np.array([1.4, 0.0]), age_s=0.5)  # 1.3 m off after the step; reach 1.2 m
    assert blocking_peer(p, step, [peer], R, U, horizon_s=2.0) is None
    assert blocking_peer(p, step, [peer], R, U, horizon_s=2.0, latency_s=0.2) == 3  # reach 1.4 m


def test_the_reachable_disc_grows_with_age_until_the_horizon() -> None:
    p, step = np.zeros(2), np.array([0.1, 0.0])
    far = [SilentPeer(1, np.array([3.0, 0.0]), age_s=a) for a in (0.5, 2.5, 3.5)]
    assert [blocking_peer(p, step, [f], R, U, horizon_s=3.0) for f in far] == [None, 1, None]


def test_silent_peers_are_the_alive_teammates_not_heard_this_exchange() -> None:
    last = {0: (0.0, 0.0, 1.0), 1: (1.0, 0.0, 1.9), 2: (2.0, 0.0, 1.5), 3: (3.0, 0.0, 1.0)}
    out = silent_peers(2.0, heard={1}, alive={0, 1, 2}, me=0, last=last)
    assert [(s.robot_id, s.age_s) for s in out] == [(2, 0.5)]
    np.testing.assert_array_equal(out[0].position, [2.0, 0.0])
