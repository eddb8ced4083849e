"""The bus reopens its Zenoh session after the process was stopped (a peer may have dropped it)."""

from __future__ import annotations

import time

import pytest

from realm_swarm.config import ZenohConfig
from realm_swarm.transport import Bus, Inbound, StallWatch, zenoh_config
from tests.integration.procs import free_port


def test_stall_watch_counts_a_gap_the_process_did_not_run_in_not_one_it_was_busy_in():
    watch = StallWatch(threshold_s=0.5)
    assert watch.observe(10.0, 1.0) is None  # the first sample only starts the watch
    assert watch.observe(10.1, 1.05) is None
    assert watch.observe(11.3, 1.06) == pytest.approx(1.2)  # SIGSTOP: 1.2 s without CPU
    assert watch.busy is None
    assert watch.observe(12.5, 2.2) is None  # 1.2 s late, 1.14 s of CPU: a thread held the GIL
    assert watch.busy == pytest.approx((1.2, 1.14))
    assert watch.observe(13.3, 2.45) == pytest.approx(0.8)  # 0.25 s of CPU in 0.8 s: not running 0.55 s
    assert watch.observe(13.4, 2.46) is None and watch.busy is None


def _wait(bus: Bus, seen: list[Inbound], until, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not until():
        if time.monotonic() > deadline:
            return False
        bus.drain(seen.append, 0.05)
    return True


def test_a_reopened_bus_is_a_new_session_with_the_same_declarations_and_its_tokens_come_back():
    port = free_port()
    a = Bus(zenoh_config(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)))
    b = Bus(zenoh_config(ZenohConfig(listen=["tcp/127.0.0.1:0"], connect=[f"tcp/127.0.0.1:{port}"],
                                     multicast_scouting=False)))
    try:
        at_a: list[Inbound] = []
        at_b: list[Inbound] = []
        a.subscribe_liveliness("t/alive/*")
        a.declare_token("t/alive/a")
        b.subscribe_liveliness("t/alive/*")
        b.declare_token("t/alive/b")
        b.subscribe("t/data")

        def tokens(seen: list[Inbound]) -> set[str]:
            alive: set[str] = set()
            for item in seen:
                if item.key.startswith("t/alive/"):
                    (alive.discard if item.deleted else alive.add)(item.key)
            return alive

        assert _wait(a, at_a, lambda: tokens(at_a) == {"t/alive/a", "t/alive/b"})
        assert _wait(b, at_b, lambda: tokens(at_b) == {"t/alive/a", "t/alive/b"})
        old = str(b.session.zid())
        b.reopen()
        assert b.reopens == 1 and str(b.session.zid()) != old
        # b first hears every token it knew as gone (its old session's view ended), then the current ones.
        n = len(at_b)
        assert _wait(b, at_b, lambda: tokens(at_b[n:]) == {"t/alive/a", "t/alive/b"})
        assert [i.key for i in at_b[n:n + 2] if i.deleted] == ["t/alive/a", "t/alive/b"]
        # a sees b's token go with the old session and come back with the new one; b's subscriber works.
        assert _wait(a, at_a, lambda: any(i.deleted and i.key == "t/alive/b" for i in at_a))
        assert _wait(a, at_a, lambda: "t/alive/b" in tokens(at_a))

        def got_data() -> bool:
            a.put("t/data", b"hello")
            return any(i.key == "t/data" and i.payload == b"hello" for i in at_b)

        assert _wait(b, at_b, got_data)
    finally:
        b.close()
        a.close()


def test_a_drain_that_keeps_the_newest_skips_superseded_samples_and_keeps_the_order_of_the_rest():
    bus = Bus(zenoh_config(ZenohConfig(multicast_scouting=False)))
    try:
        arrivals = ["scan/1", "state/1", "map/1", "scan/2", "state/2", "state/3", "map/2", "scan/3"]
        for name in arrivals:
            topic, n = name.split("/")
            bus.inbox.put(Inbound(f"r/{topic}", n.encode()))
        handled: list[Inbound] = []
        limits = {"r/scan": 1, "r/state": 2}
        bus.drain(handled.append, 0.0, keep_newest=lambda key: limits.get(key, 0))
        assert [(i.key, i.payload) for i in handled] == [
            ("r/map", b"1"), ("r/state", b"2"), ("r/state", b"3"), ("r/map", b"2"), ("r/scan", b"3")]
        assert bus.superseded == {"r/scan": 2, "r/state": 1}
        bus.inbox.put(Inbound("r/scan", b"4"))
        bus.drain(handled.append, 0.0)  # without keep_newest: every sample, one by one
        assert handled[-1].payload == b"4" and bus.superseded["r/scan"] == 2
    finally:
        bus.close()


def test_zenoh_shared_memory_is_off_unless_asked_for() -> None:
    import json

    assert json.loads(zenoh_config(ZenohConfig()).get_json("transport/shared_memory/enabled")) is False
    assert json.loads(zenoh_config(ZenohConfig(shared_memory=True)).get_json("transport/shared_memory/enabled"))
