"""Start-up check that a robot has joined its swarm rather than running alone.

A Zenoh peer whose links all fail (wrong endpoint, a certificate the others do not trust, a
wrong password) still opens its session; it is just alone. A robot therefore waits, up to
``zenoh.join_timeout_s``, until it hears the sim (links, odometry or a scan) or a
teammate's liveliness token answers a query (the node's own ``alive`` set starts as the whole
team, so it cannot tell); otherwise it stops with ``ISOLATED_EXIT`` and a message that
says what it did and did not reach. A supervisor (``realm launch``, systemd) sees the code.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

from realm_swarm import keys

if TYPE_CHECKING:
    from agents.runner import AgentRunner

ISOLATED_EXIT = 3
"""Exit code of a robot that found neither the sim nor a teammate within the deadline."""


class IsolatedError(RuntimeError):
    """The robot is alone on the network; the message says what it reached."""


def expects_company(runner: AgentRunner) -> bool:
    """Whether anyone should answer: the sim (a simulated vehicle) or a teammate (a team of two or more)."""
    return runner.vehicle is None or runner.cfg.robots.count > 1


def teammates(runner: AgentRunner, timeout_s: float = 0.5) -> list[int]:
    """Other robots of the team whose liveliness token answers a query (waits up to ``timeout_s``)."""
    found: set[int] = set()
    for reply in runner.bus.session.liveliness().get(keys.alive_all(runner.swarm), timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            rid = keys.parse_alive(str(reply.ok.key_expr))
        except ValueError:
            continue  # a malformed token is the runner's to count, not a teammate
        if rid != runner.me and rid < runner.cfg.robots.count:
            found.add(rid)
    return sorted(found)


def heard_sim(runner: AgentRunner) -> bool:
    """Whether a message of the sim has arrived (its radio links; odometry or a scan unless a vehicle sends those)."""
    p = runner.pending
    return p.links is not None or (runner.vehicle is None and (p.scan is not None or p.odom is not None))


def await_swarm(runner: AgentRunner, stop: threading.Event, timeout_s: float) -> str:
    """Drain the bus until the sim or a teammate is heard; returns what was found.

    Raises IsolatedError after ``timeout_s`` [s, wall] (0: wait as long as it takes). What
    arrives meanwhile is filed as usual, so the first tick finds its scan.
    """
    if not expects_company(runner):
        return "nobody expected (a single robot flying its own vehicle)"
    deadline = time.monotonic() + timeout_s if timeout_s > 0 else float("inf")
    while not stop.is_set():
        found = []
        if heard_sim(runner):
            found.append("the sim")
        if mates := teammates(runner):
            found.append(f"robot(s) {mates}")
        if found:
            return " and ".join(found)
        left = deadline - time.monotonic()
        if left <= 0:
            raise IsolatedError(diagnosis(runner, timeout_s))
        runner.drain(min(left, 0.1))
    return "nothing (stopped while waiting)"


def diagnosis(runner: AgentRunner, timeout_s: float) -> str:
    """What an isolated robot reached, and where to look."""
    info = runner.bus.session.info
    nodes = len(list(info.peers_zid())) + len(list(info.routers_zid()))
    swarm = runner.cfg.run.swarm
    if nodes == 0:
        endpoints = runner.cfg.zenoh.connect or ["(none configured; multicast scouting only)"]
        return (f"robot {runner.me} is isolated: no Zenoh link to any peer or router within {timeout_s:.1f}s "
                f"(connect endpoints {endpoints}). Either nothing listens there, or the links were refused: "
                "TLS certificate, user/password or protocol mismatch (a Zenoh peer whose authentication "
                "fails still opens its session, alone)")
    return (f"robot {runner.me} is isolated: linked to {nodes} Zenoh node(s) but heard neither the sim nor a "
            f"teammate of swarm {swarm!r} within {timeout_s:.1f}s (another swarm name, or access control "
            "refusing this identity?)")
