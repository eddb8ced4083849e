"""Freeze detection: a SIGSTOPped robot's liveliness token goes within 1.5 s (1 s link lease) and returns on SIGCONT.

The lease is ``zenoh.lease_ms`` (1000 ms; Zenoh's default is 10 s) with Zenoh's default of 4
keep-alives per lease, so a silent link is closed 1 to 1.25 s after its last message. The
resumed robot reopens its Zenoh session (``transport.StallWatch``): with its old links kept,
a peer's redial joined the stale transport and its token stayed unseen for 20-60+ s.
"""

from __future__ import annotations

import re
import signal
import time
import uuid
from pathlib import Path

import pytest

from realm_swarm import keys
from realm_swarm.transport import Bus, Inbound
from tests.integration.procs import free_port, loopback_args, running, spawn, wait_for
from tests.integration.secure_net import client, make_credentials, pump, secure_sets, tls_args

DETECT_S = 1.5
"""Deadline [s, wall] for the others to see a frozen robot's token go."""
REJOIN_S = 10.0
"""Deadline [s, wall] for the resumed robot's token to come back."""


class Tokens:
    """Liveliness tokens of the swarm as one observer sees them, with the time each last changed."""

    def __init__(self, bus: Bus, swarm: str) -> None:
        self.bus = bus
        self.alive: set[int] = set()
        self.changed: dict[int, float] = {}
        bus.subscribe_liveliness(keys.alive_all(swarm))

    def file(self, item: Inbound) -> None:
        rid = keys.parse_alive(item.key)
        (self.alive.discard if item.deleted else self.alive.add)(rid)
        self.changed[rid] = time.monotonic()


def _reopened_as(log: Path, k: int) -> str | None:
    """The Zenoh id of the session the process logging to ``log`` reopened the ``k``-th time (None: not yet)."""
    ids = re.findall(r"Zenoh session reopened as (\w+)", log.read_text())
    return ids[k - 1] if len(ids) >= k else None


def _peers(bus: Bus) -> set[str]:
    """Zenoh ids of the peers ``bus`` has a session with."""
    return {str(z) for z in bus.session.info.peers_zid()}


@pytest.mark.parametrize("secured", [False, True], ids=["tcp", "secure"])
def test_a_frozen_robot_is_noticed_within_the_lease_and_rejoins_when_resumed(tmp_path, secured):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    common = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=2",
              "--set", "robots.starts=[[2.0, 2.0], [4.0, 3.0]]", "--set", "agent.k_c=0.0"]
    if secured:
        creds = make_credentials(tmp_path / "creds", 2)
        common += secure_sets(creds)
        sim_net, agent_net = tls_args(port, listen=True), tls_args(port, listen=False)
    else:
        sim_net, agent_net = loopback_args(port, listen=True), loopback_args(port, listen=False)
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", *common, *sim_net], tmp_path / "sim.log")
    agents = [spawn(["-m", "realm_swarm.cli", "agent", "--id", str(i), *common, *agent_net], tmp_path / f"agent{i}.log")
              for i in (0, 1)]
    with running(sim, *agents):
        wait_for(lambda: all("joined: heard" in (tmp_path / f"agent{i}.log").read_text() for i in (0, 1)), 60,
                 "both robots to join")
        bus = client(port, creds, "operator", "tls") if secured else client(port, None, "", "tcp")
        try:
            tokens = Tokens(bus, swarm)
            assert pump(bus, tokens.file, lambda: tokens.alive == {0, 1}, 60), f"tokens seen: {tokens.alive}"
            latencies, rejoins = [], []
            for k in (1, 2):
                frozen_at = time.monotonic()
                agents[1].send_signal(signal.SIGSTOP)
                try:
                    gone = pump(bus, tokens.file, lambda: 1 not in tokens.alive, DETECT_S + 3.0)
                    assert gone, "robot 1's token never went while it was frozen"
                    latencies.append(tokens.changed[1] - frozen_at)
                finally:
                    resumed_at = time.monotonic()
                    agents[1].send_signal(signal.SIGCONT)
                # Back means as the new session it reopens on resuming (its old links may be stale):
                # linked to this observer, with its token seen.
                log = tmp_path / "agent1.log"

                def back(log: Path = log, k: int = k) -> bool:
                    return 1 in tokens.alive and _reopened_as(log, k) in _peers(bus)

                rejoined = pump(bus, tokens.file, back, REJOIN_S)
                assert rejoined, (f"robot 1 not back {REJOIN_S:.0f} s after SIGCONT: token {1 in tokens.alive}, "
                                  f"new session {_reopened_as(log, k)}, linked to {_peers(bus)}")
                rejoins.append(tokens.changed[1] - resumed_at)
            print(f"freeze detected after {[round(x, 3) for x in latencies]} s; token back after "
                  f"{[round(x, 3) for x in rejoins]} s")
            # Gone by the lease (1 s, a keep-alive every 0.25 s), not before, and within DETECT_S.
            assert all(0.7 < x < DETECT_S for x in latencies), latencies
            assert tokens.alive == {0, 1}
        finally:
            bus.close()
        # The robot processes saw it too (their logs are polled, so allow a little more than the lease).
        wait_for(lambda: "robot 1 is gone" in (tmp_path / "agent0.log").read_text(), 5, "robot 0 to drop robot 1")
        wait_for(lambda: "robot 1 is gone" in (tmp_path / "sim.log").read_text(), 5, "the sim to drop robot 1")
        assert all(a.poll() is None for a in agents), "a robot died after the freeze"
