"""Per-peer subscriptions over real Zenoh sessions on loopback (agents/peer_links.py, Bus bulk channels).

One session plays the sim and two teammates; the other is robot 0's runner. Robot 1 is linked
from the start; robot 2 is out of reach, then its link forms. Zenoh must never deliver robot 2's
states while it is unreachable, and must deliver the first state its new link carries.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import pytest

from agents.node import AgentNode
from agents.runner import AgentRunner
from realm_swarm import keys
from realm_swarm.config import ZenohConfig, load_config
from realm_swarm.messages import Link, Links
from realm_swarm.robot_messages import State
from realm_swarm.transport import Bus, zenoh_config
from tests.integration.procs import free_port
from tests.unit.test_fuzz_decoders import VALID

SWARM = "peersubs"
DEADLINE_S = 10.0


def _until(runner: AgentRunner, done: Callable[[], bool], what: str) -> None:
    end = time.monotonic() + DEADLINE_S
    while not done():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        runner.drain(0.01)


def _put_until(sim: Bus, runner: AgentRunner, table: Links, done: Callable[[], bool], what: str) -> None:
    end = time.monotonic() + DEADLINE_S
    while not done():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        sim.put(keys.sim(SWARM, "links"), table.to_bytes())
        runner.drain(0.05)


@pytest.mark.parametrize("exchange", ["pipelined", "sync"])
def test_an_unreachable_peer_is_never_delivered_and_a_new_link_is_heard_from_its_first_tick(exchange: str) -> None:
    port = free_port()
    cfg = load_config(None, [f'run.swarm="{SWARM}"', "robots.count=3", "mapping.enabled=false",
                             "planner.enabled=false", f'agent.exchange="{exchange}"'])
    sim = Bus(zenoh_config(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)))
    bus = Bus(zenoh_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)))
    try:
        node = AgentNode(cfg, 0, np.random.default_rng(0))
        runner = AgentRunner(cfg, node, bus)
        assert not any("/robot/*/" in k for k in bus.subscriptions)  # no wildcard with the radio filter on
        pubs = {j: sim.session.declare_publisher(keys.robot(SWARM, j, "state")) for j in (1, 2)}
        links = sim.session.declare_publisher(keys.sim(SWARM, "links"))
        # A put that no known subscriber matches is dropped: wait until the runner's subscription to the
        # radio table has reached the sim's session (under load in CI the first table was put before it).
        end = time.monotonic() + DEADLINE_S
        while not links.matching_status.matching:
            assert time.monotonic() < end, "the runner's links subscription never reached the sim's session"
            time.sleep(0.005)
        state = VALID["state"]
        assert isinstance(state, State)

        def tick(t: int, linked: tuple[tuple[int, int], ...], forming: tuple[tuple[int, int], ...] = ()) -> None:
            links.put(Links(t, 0.1 * t, "range", tuple(Link(a, b) for a, b in linked), forming).to_bytes())
            _until(runner, lambda: runner.pending.links is not None and runner.pending.links.tick == t, "links")
            if 0 in {a for pair in (*linked, *forming) for a in pair}:
                # The subscriptions the table asked for have reached the publishers' session.
                for j in runner.peer_subs.peers if runner.peer_subs else ():
                    end = time.monotonic() + DEADLINE_S
                    while not pubs[j].matching_status.matching:
                        assert time.monotonic() < end, f"robot {j}'s state never matched a subscriber"
                        time.sleep(0.005)
            for j, pub in pubs.items():
                pub.put(dataclasses.replace(state, robot_id=j, tick=t, t_s=0.1 * t, est=None).to_bytes())
            _until(runner, lambda: 1 in node.peers and node.peers[1].state.tick == t, "robot 1's state")

        for t in range(5):
            tick(t, linked=((0, 1),))
        key2 = keys.robot(SWARM, 2, "state")
        assert bus.recv_msgs[key2] == 0 and 2 not in node.peers
        assert node.radio.stats.unlinked == 0  # nothing from robot 2 even reached the radio filter
        assert not pubs[2].matching_status.matching
        tick(5, linked=((0, 1),), forming=((0, 2),))
        assert 2 in runner.peer_subs.peers if runner.peer_subs else False
        tick(6, linked=((0, 1), (0, 2)))
        _until(runner, lambda: 2 in node.peers and node.peers[2].state.tick == 6, "robot 2's first carried state")
        assert bus.recv_msgs[keys.robot(SWARM, 1, "state")] == 7
        assert node.invalid_messages == 0
    finally:
        bus.close()
        sim.close()


def test_a_state_put_before_the_neighbour_subscribed_is_heard_through_the_lockstep_resend() -> None:
    """Zenoh drops a put no known subscriber matches; a waiting robot puts its tick's messages again."""
    port = free_port()
    cfg = load_config(None, [f'run.swarm="{SWARM}"', "robots.count=2", "mapping.enabled=false",
                             "planner.enabled=false", 'agent.exchange="sync"', "run.lockstep=true"])
    sim = Bus(zenoh_config(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)))
    buses = [Bus(zenoh_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)))
             for _ in range(2)]
    try:
        r0, r1 = (AgentRunner(cfg, AgentNode(cfg, i, np.random.default_rng(i)), buses[i]) for i in range(2))
        state = VALID["state"]
        assert isinstance(state, State)
        payload = dataclasses.replace(state, robot_id=1, tick=1, t_s=0.1, est=None).to_bytes()
        r1._put_exchange("state", payload)  # robot 0 has no links table yet: not subscribed, the put is lost
        # The link forms at tick 0 and carries from tick 1 (robot 1's put is a state of tick 1).
        # The sim's tables are put until robot 0 has them (a put before its subscription reached the
        # sim's session is dropped: it happened under load in CI); a table put twice is the same table.
        _put_until(sim, r0, Links(0, 0.0, "range", (), ((0, 1),)),
                   lambda: r0.peer_subs is not None and 1 in r0.peer_subs.peers, "robot 0's subscription to robot 1")
        _put_until(sim, r0, Links(1, 0.1, "range", (Link(0, 1),)),
                   lambda: r0.pending.links is not None and r0.pending.links.tick == 1, "the tick-1 links")
        end = time.monotonic() + DEADLINE_S
        while buses[1].session.declare_publisher(keys.robot(SWARM, 1, "state")).matching_status.matching is False:
            assert time.monotonic() < end, "robot 0's subscription never reached robot 1"
            time.sleep(0.01)
        r0.drain(0.2)
        assert 1 not in r0.node.peers  # the first put went nowhere
        resends = 0
        while 1 not in r0.node.peers:
            assert time.monotonic() < end, "robot 1's resent state never arrived"
            r1._resend_at = 0.0  # as after PEER_RESEND_S of waiting
            r1._resend_due()
            resends += 1
            r0.drain(0.05)
        assert r1.resent == resends and r0.node.peers[1].state.tick == 1
        r1._resend_at = 0.0
        r1._resend_due()  # one more copy: recognised and dropped, not counted as a replay
        _until(r0, lambda: r0.copies >= 1, "the copy")
        assert r0.node.replayed == 0 and r0.node.invalid_messages == 0
        # Not in lockstep, or over lossy links, nothing is put again.
        r1.cfg = load_config(None, [f'run.swarm="{SWARM}"', "robots.count=2", 'agent.exchange="sync"'])
        r1._resend_at = 0.0
        r1._resend_due()
        assert r1.resent == resends + 1
    finally:
        for b in buses:
            b.close()
        sim.close()
