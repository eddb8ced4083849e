"""Hostile input on every key a robot subscribes to, through the agent runner's own handler (no Zenoh).

Every sample is either used or counted (invalid, replayed, or dropped by the radio), the handler
never raises, and nothing it holds goes backwards or turns invalid: the neighbour's state only
gets newer, goals stay inside the world, the radio table comes only from valid links messages.
"""

from __future__ import annotations

import threading
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.node import AgentNode
from agents.runner import LINKS_WAIT_S, AgentRunner
from realm_swarm import keys
from realm_swarm.config import load_config
from realm_swarm.messages import Link, Links, Scan
from realm_swarm.robot_messages import Goal, State
from realm_swarm.transport import Inbound
from realm_swarm.wire import DecodeError
from tests.fuzz import fuzz_settings
from tests.unit.test_fuzz_decoders import DECODERS, VALID, _any_msgpack, _mutated_bytes, _mutated_fields

SWARM = "fz"


class FakeBus:
    """What ``AgentRunner`` needs of a ``Bus``: subscriptions are no-ops, puts are kept."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def subscribe(self, key: str, bulk: bool = False) -> None:
        pass

    def unsubscribe(self, key: str) -> None:
        pass

    def subscribe_liveliness(self, key: str) -> None:
        pass

    def declare_token(self, key: str) -> None:
        pass

    def declare_queryable(self, key: str, callback: Any) -> None:
        pass

    def put(self, key: str, payload: bytes) -> None:
        self.sent.append((key, payload))

    def drain(self, handle: Any, timeout_s: float, keep_newest: Any = None) -> None:
        """Nothing arrives: just wait out ``timeout_s``."""
        threading.Event().wait(max(timeout_s, 0.0))


def _runner() -> AgentRunner:
    cfg = load_config(None, [f'run.swarm="{SWARM}"', "robots.count=3", "mapping.enabled=false",
                             "planner.enabled=false"])
    node = AgentNode(cfg, 0, np.random.default_rng(0))
    node.set_world_box((0.0, 0.0, 20.0, 10.0))
    runner = AgentRunner(cfg, node, FakeBus())  # type: ignore[arg-type]
    runner.handle(Inbound(keys.sim(SWARM, "links"), Links(1, 0.1, "range+los", (Link(0, 1), Link(0, 2))).to_bytes()))
    state = VALID["state"]
    runner.handle(Inbound(keys.robot(SWARM, 1, "state"), _as(state, robot_id=1, tick=50, est=None).to_bytes()))
    assert node.peers[1].state.tick == 50 and node.invalid_messages == 0
    return runner


def _as(state: State, **changes: Any) -> State:
    import dataclasses

    return dataclasses.replace(state, **changes)


# (key, message kind whose decoder that key uses)
TARGETS = [
    (keys.robot(SWARM, 0, "scan"), "scan"), (keys.robot(SWARM, 0, "odom"), "odom"),
    (keys.robot(SWARM, 0, "goal"), "goal"), (keys.sim(SWARM, "links"), "links"), (keys.sim(SWARM, "clock"), "clock"),
    (keys.robot(SWARM, 1, "state"), "state"), (keys.robot(SWARM, 2, "state"), "state"),
    (keys.robot(SWARM, 1, "est"), "est"), (keys.robot(SWARM, 2, "map"), "map"),
]


def _retag(kind: str, payload: bytes, robot: int) -> bytes:
    """Put a valid body's robot id to the key's robot (else every sample is rejected for the id alone)."""
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:
        return payload
    if isinstance(body, dict) and "robot_id" in body and kind in ("state", "map", "est"):
        body["robot_id"] = robot
        if isinstance(body.get("est"), dict):
            body["est"]["robot_id"] = robot
        return msgpack.packb(body, use_bin_type=True)
    return payload


@st.composite
def _sample(draw: st.DrawFn) -> tuple[str, str, bytes]:
    key, kind = draw(st.sampled_from(TARGETS))
    payload = draw(_mutated_fields(kind) | _mutated_bytes(kind) | _any_msgpack | st.binary(max_size=64))
    robot = keys.parse_robot(key).robot_id if "/robot/" in key else 0
    return key, kind, _retag(kind, payload, robot)


def _decodes(kind: str, payload: bytes) -> bool:
    try:
        DECODERS[kind](payload)
    except DecodeError:
        return False
    return True


@fuzz_settings(300)
@given(samples=st.lists(_sample(), min_size=1, max_size=8))
def test_fuzz_every_subscribed_key_is_used_or_counted_and_nothing_goes_bad(samples) -> None:
    runner = _runner()
    node = runner.node
    def accounted() -> int:
        """Samples rejected as invalid, dropped by the simulated radio (counted there), or in its delay queue,
        and map deltas left compressed for bringing nothing new (this robot keeps no map)."""
        r = node.radio.stats
        return (node.invalid_messages + r.lost + r.unlinked + r.no_links_yet + len(node.radio._queue)
                + runner.maps_known)

    for key, kind, payload in samples:
        before, before_tick = accounted(), node.peers[1].state.tick
        runner.handle(Inbound(key, payload))  # never raises
        if not _decodes(kind, payload):
            assert accounted() == before + 1, (key, payload[:80])
        # Held things stay valid and never go backwards.
        assert node.peers[1].state.tick >= before_tick
        assert all(0 <= g.goal.x_m <= 20 and 0 <= g.goal.y_m <= 10 for g in node.goals)
        for peer in node.peers.values():
            State.from_bytes(peer.state.to_bytes())
    # The robot can still build and send its messages.
    runner.handle(Inbound(keys.robot(SWARM, 0, "goal"), Goal(3.0, 4.0).to_json()))
    assert node.goals and node.goals[-1].goal == Goal(3.0, 4.0)


def test_replayed_and_duplicate_neighbour_states_are_counted_and_never_used() -> None:
    runner = _runner()
    node = runner.node
    key = keys.robot(SWARM, 1, "state")
    old = _as(VALID["state"], robot_id=1, tick=40, est=None, x_m=9.0)
    runner.handle(Inbound(key, old.to_bytes()))  # replay of an older tick
    runner.handle(Inbound(key, _as(VALID["state"], robot_id=1, tick=50, est=None, x_m=9.0).to_bytes()))  # same tick
    assert node.replayed == 2 and node.invalid_messages == 0
    assert node.peers[1].state.tick == 50 and node.peers[1].state.x_m == 1.0
    assert runner.pending.states[1].tick == 50
    newer = _as(VALID["state"], robot_id=1, tick=51, est=None, x_m=1.5)
    runner.handle(Inbound(key, newer.to_bytes()))
    assert node.peers[1].state.x_m == 1.5 and node.replayed == 2


def test_delayed_links_hold_peer_messages_until_due() -> None:
    import time

    runner = _runner()
    node = runner.node
    links = Links(2, 0.2, "range+los", (Link(0, 1, 0.0, 0.2, 0.0), Link(0, 2)))
    runner.handle(Inbound(keys.sim(SWARM, "links"), links.to_bytes()))
    newer = _as(VALID["state"], robot_id=1, tick=60, est=None)
    sent = time.monotonic()
    runner.handle(Inbound(keys.robot(SWARM, 1, "state"), newer.to_bytes()))
    assert node.peers[1].state.tick == 50  # still in flight
    while node.peers[1].state.tick != 60:
        assert time.monotonic() - sent < 2.0, "the delayed state never arrived"
        runner.drain(0.05)
    assert time.monotonic() - sent >= 0.2 - 1e-3


def test_a_state_from_the_future_is_dropped_counted_and_does_not_block_real_ones() -> None:
    from realm_swarm.messages import Odom

    runner = _runner()
    node = runner.node
    node.on_odom(Odom(0, 52, 5.2, 2.0, 2.0, 0.0))
    key = keys.robot(SWARM, 1, "state")
    forged = _as(VALID["state"], robot_id=1, tick=2**40, est=None, x_m=9.0)
    runner.handle(Inbound(key, forged.to_bytes()))
    assert node.invalid_messages == 1 and node.peers[1].state.tick == 50
    runner.handle(Inbound(key, _as(VALID["state"], robot_id=1, tick=52, est=None).to_bytes()))
    assert node.peers[1].state.tick == 52 and 1 in node.fresh_peers()


def test_a_future_state_held_from_before_the_first_odometry_is_not_fresh_and_is_replaced() -> None:
    from realm_swarm.messages import Odom

    runner = _runner()  # holds robot 1's state of tick 50 from before this robot's first odometry
    node = runner.node
    node.on_odom(Odom(0, 5, 0.5, 2.0, 2.0, 0.0))  # we are at tick 5: tick 50 is 4.5 s ahead
    assert 1 not in node.fresh_peers()
    runner.handle(Inbound(keys.robot(SWARM, 1, "state"), _as(VALID["state"], robot_id=1, tick=5, est=None).to_bytes()))
    assert node.peers[1].state.tick == 5 and 1 in node.fresh_peers() and node.replayed == 0


_goal_item = st.tuples(st.integers(0, 20), st.integers(0, 10), st.none() | st.integers(0, 50), st.booleans())


@fuzz_settings(300)
@given(items=st.lists(_goal_item, min_size=1, max_size=12))
def test_fuzz_goal_sequence_numbers_only_newer_goals_are_queued_and_every_refusal_is_counted(items) -> None:
    """Goals with random, repeated and out-of-order ``seq`` (JSON or msgpack) through the runner:
    the sequenced goals queued have strictly increasing ``seq``, each refusal is counted once in
    ``goal_replays`` and ``invalid_messages``, and goals without ``seq`` are always taken."""
    runner = _runner()
    node = runner.node
    newest: int | None = None
    for x, y, seq, as_json in items:
        goal = Goal(float(x), float(y), 0.0, seq)
        before = (len(node.goals), node.goal_replays, node.invalid_messages)
        answer = runner.goal_verdict(goal.to_json() if as_json else goal.to_bytes())
        queued = len(node.goals) - before[0]
        refused = node.goal_replays - before[1]
        assert node.invalid_messages - before[2] == refused
        if seq is None:
            assert answer.startswith("accepted") and queued == 1
        elif newest is not None and seq < newest:
            assert answer.startswith("rejected") and "not newer" in answer and refused == 1 and queued == 0
        else:
            assert refused + queued <= 1
            if queued:
                newest = seq
            else:  # the newest seq again: its very goal is a duplicate (accepted), another one is refused
                assert seq == newest and (answer.startswith("accepted") != bool(refused))
    sequenced = [s.goal.seq for s in node.goals if s.goal.seq is not None]
    assert sequenced == sorted(set(sequenced))


def _scan(tick: int, links_tick: int | None) -> bytes:
    ranges = np.full(16, 5.0)
    return Scan(0, tick, 0.1 * tick, -np.pi, 2 * np.pi / 16, 10.0, ranges, np.zeros(16, dtype=bool),
                links_tick=links_tick).to_bytes()


@pytest.mark.parametrize("lockstep", [True, False])
def test_a_scan_waits_for_the_radio_table_it_names(lockstep: bool) -> None:
    # Zenoh orders samples per key only: the tick-2 table may reach a robot after the tick-2 scan.
    runner = _runner()  # holds the tick-1 table
    runner.sim_lockstep = lockstep
    runner.handle(Inbound(keys.robot(SWARM, 0, "scan"), _scan(2, links_tick=2)))
    assert runner.pending.scan is not None and runner.pending.scan.links_tick == 2
    assert not runner._links_ready(runner.pending.scan)
    assert runner.links_waits == 1
    if lockstep:
        # No deadline: it waits for the table (the sim sends it again with the scan's resend).
        runner._scan_at -= 10.0
        assert not runner._links_ready(runner.pending.scan) and runner.links_late == 0
        runner.handle(Inbound(keys.sim(SWARM, "links"), Links(2, 0.2, "range+los", (Link(0, 1),)).to_bytes()))
        assert runner._links_ready(runner.pending.scan)
        assert runner.node.radio.linked(1) and not runner.node.radio.linked(2)
    else:
        # Real time: at most LINKS_WAIT_S, then on with the table held, counted.
        runner._scan_at -= 2 * LINKS_WAIT_S
        assert runner._links_ready(runner.pending.scan) and runner.links_late == 1
    assert runner.links_waits == 1  # one scan, counted once
    # A table already in (or a scan naming none, as a MAVLink vehicle's) does not wait.
    assert runner._links_ready(Scan.from_bytes(_scan(3, links_tick=1)))
    assert runner._links_ready(Scan.from_bytes(_scan(3, links_tick=None)))


def test_a_scan_naming_a_table_of_a_later_tick_is_rejected() -> None:
    assert Scan.from_bytes(_scan(5, links_tick=5)).links_tick == 5
    assert Scan.from_bytes(_scan(5, links_tick=None)).links_tick is None
    with pytest.raises(DecodeError, match="links_tick"):
        Scan.from_bytes(_scan(5, links_tick=6))


def test_a_map_delta_is_decompressed_only_when_it_brings_a_chunk_this_robot_does_not_hold() -> None:
    import zlib

    from realm_swarm.mapping import CHUNK
    from realm_swarm.robot_messages import MapDelta

    cfg = load_config(None, [f'run.swarm="{SWARM}"', "robots.count=3", "mapping.enabled=true"])
    node = AgentNode(cfg, 0, np.random.default_rng(0))
    node.set_world_box((0.0, 0.0, 20.0, 10.0))
    runner = AgentRunner(cfg, node, FakeBus())  # type: ignore[arg-type]
    assert node.map is not None
    runner.handle(Inbound(keys.sim(SWARM, "links"), Links(1, 0.1, "range+los", (Link(0, 1), Link(0, 2))).to_bytes()))
    key = keys.robot(SWARM, 2, "map")
    block = np.full((CHUNK, CHUNK), 7, "<i2").tobytes()
    runner.handle(Inbound(key, MapDelta.build(2, 3, [(2, 0, 0, 4, block)]).to_bytes()))
    assert node.map.version(2, 0, 0) == 4 and node.invalid_messages == 0 and runner.maps_known == 0
    # The same chunk again (relayed by another robot), with a body that would not decompress: not opened.
    stale = MapDelta(2, 4, [(2, 0, 0, 4)], b"not zlib")
    runner.handle(Inbound(key, stale.to_bytes()))
    assert runner.maps_known == 1 and node.invalid_messages == 0 and node.map.version(2, 0, 0) == 4
    # One chunk in it is news: the whole delta is decoded, and the bad body is rejected and counted.
    news = MapDelta(2, 5, [(2, 0, 0, 4), (2, 0, 1, 1)], b"not zlib")
    runner.handle(Inbound(key, news.to_bytes()))
    assert node.invalid_messages == 1 and node.map.version(2, 0, 1) == 0
    good = MapDelta(2, 6, [(2, 0, 0, 4), (2, 0, 1, 1)], zlib.compress(block + block))
    runner.handle(Inbound(key, good.to_bytes()))
    assert node.map.version(2, 0, 1) == 1 and runner.maps_known == 1
    # A header that does not parse is rejected before anything else.
    runner.handle(Inbound(key, MapDelta(2, 7, [(2, -1, 0, 1)], b"").to_bytes()))
    assert node.invalid_messages == 2
