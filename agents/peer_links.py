"""Which teammates' keys a robot subscribes to when the sim plays the radio.

Subscribing to ``robot/*/state`` made every robot receive (and pay for, about 0.1-0.25 ms of
CPU each in zenoh-python) every teammate's messages, then drop those of unlinked peers. With
the radio filter on, a robot subscribes instead to the peers its radio reaches: linked or
forming in the sim's latest table, or in reach within the last ``RELINK_TICKS`` ticks (so a
link that flickers keeps its subscription). Zenoh then does not send the others' samples at
all. A new link is listed as forming for one tick before it carries anything, which gives the
subscription a tick to reach the publisher: the first message on a new link is never raced.
"""

from __future__ import annotations

from collections.abc import Callable

from realm_swarm.messages import Links
from realm_swarm.radio import RELINK_TICKS


class PeerSubscriptions:
    """Keep one subscription per reachable peer, driven by the sim's ``Links`` tables.

    ``subscribe(j)`` / ``unsubscribe(j)`` declare and undeclare peer ``j``'s keys. Tables may
    skip ticks (the sim sends one when the table changes, and a periodic refresh): a peer that
    was in the previous table and is not in this one was in reach until the tick before it.
    """

    def __init__(self, self_id: int, subscribe: Callable[[int], None], unsubscribe: Callable[[int], None],
                 memory_ticks: int = RELINK_TICKS) -> None:
        self.self_id = self_id
        self._subscribe = subscribe
        self._unsubscribe = unsubscribe
        self.memory_ticks = memory_ticks
        self.peers: set[int] = set()
        """Peers subscribed to now."""
        self._last: dict[int, int] = {}
        """Per peer: the last tick it was linked or forming."""
        self._reach: set[int] = set()
        self._tick = -1
        self.changes = 0
        """Subscribe and unsubscribe calls so far."""

    def update(self, links: Links) -> None:
        """Apply one table: subscribe to peers newly in reach, drop those out of reach too long."""
        t = links.tick
        if t < self._tick:
            return  # an older table (a resend overtaken by the next one) changes nothing
        me = self.self_id
        reach = {link.b if link.a == me else link.a for link in links.links if me in (link.a, link.b)}
        reach |= {b if a == me else a for a, b in links.forming if me in (a, b)}
        for j in self._reach - reach:
            self._last[j] = max(self._last[j], t - 1)
        for j in reach:
            self._last[j] = t
        self._reach, self._tick = reach, t
        want = {j for j, last in self._last.items() if t - last <= self.memory_ticks}
        for j in sorted(want - self.peers):
            self._subscribe(j)
            self.changes += 1
        for j in sorted(self.peers - want):
            self._unsubscribe(j)
            self._last.pop(j, None)
            self.changes += 1
        self.peers = want
