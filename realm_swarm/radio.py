"""The simulated radio, agent side: drop messages from peers the sim says are unlinked.

On one machine every Zenoh peer hears every other, so in simulation the sim publishes
the physical links and each agent's transport applies them (with per-link loss and
delay) before any robot logic sees a message. With real robots the filter is off.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from realm_swarm.messages import Links

T = TypeVar("T")

RELINK_TICKS = 20
"""A pair out of reach for more than this many sim ticks forms a new link when it is back in reach:
the sim lists it as forming for one tick (it carries nothing yet), and an agent keeps its
subscription to a peer for this many ticks after their link was last up or forming, so a link
that comes back sooner finds the subscription in place."""


@dataclass
class RadioStats:
    """Why messages were dropped."""

    admitted: int = 0
    unlinked: int = 0
    lost: int = 0
    no_links_yet: int = 0


@dataclass
class RadioFilter(Generic[T]):
    """Admit, drop or delay messages from peer robots according to the latest ``Links``."""

    self_id: int
    rng: np.random.Generator
    stats: RadioStats = field(default_factory=RadioStats)
    _links: dict[int, tuple[float, float, float]] | None = None
    """Per linked peer: (loss, delay [s], jitter [s])."""
    _queue: list[tuple[float, int, T]] = field(default_factory=list)
    _seq: itertools.count[int] = field(default_factory=itertools.count)

    def update(self, links: Links) -> None:
        """Replace the link table with the sim's latest."""
        table: dict[int, tuple[float, float, float]] = {}
        for link in links.links:
            if link.a == self.self_id:
                table[link.b] = (link.loss, link.delay_s, link.jitter_s)
            elif link.b == self.self_id:
                table[link.a] = (link.loss, link.delay_s, link.jitter_s)
        self._links = table

    def linked(self, peer: int) -> bool:
        """Whether ``peer`` is currently linked to this robot."""
        return self._links is not None and peer in self._links

    def lossless(self) -> bool:
        """Whether no current link drops messages (a missing message then is only late)."""
        return self._links is None or all(params[0] <= 0.0 for params in self._links.values())

    def delays(self, peer: int) -> bool:
        """Whether the link to ``peer`` delays messages (then use ``offer``/``release``, not ``admit``)."""
        params = self._links.get(peer) if self._links is not None else None
        return params is not None and (params[1] > 0.0 or params[2] > 0.0)

    def next_due(self) -> float | None:
        """When the earliest queued item is due [s, the clock of ``offer``], None if none is queued."""
        return self._queue[0][0] if self._queue else None

    def admit(self, peer: int) -> bool:
        """Immediate verdict on one message from ``peer`` (linked and not lost); delays ignored."""
        if self._links is None:
            self.stats.no_links_yet += 1
            return False
        params = self._links.get(peer)
        if params is None:
            self.stats.unlinked += 1
            return False
        if params[0] > 0.0 and self.rng.random() < params[0]:
            self.stats.lost += 1
            return False
        self.stats.admitted += 1
        return True

    def offer(self, peer: int, item: T, now_s: float) -> None:
        """Queue ``item`` from ``peer`` received at ``now_s``, unless unlinked or lost."""
        if self._links is None:
            self.stats.no_links_yet += 1
            return
        params = self._links.get(peer)
        if params is None:
            self.stats.unlinked += 1
            return
        loss, delay, jitter = params
        if loss > 0.0 and self.rng.random() < loss:
            self.stats.lost += 1
            return
        if jitter > 0.0:
            # Uniform in delay +/- jitter, never negative: jittered messages can overtake each other.
            delay = max(delay + jitter * (2.0 * self.rng.random() - 1.0), 0.0)
        heapq.heappush(self._queue, (now_s + delay, next(self._seq), item))

    def release(self, now_s: float) -> list[T]:
        """Items whose delay has passed, in order of release time (arrival order for equal delays)."""
        out: list[T] = []
        while self._queue and self._queue[0][0] <= now_s:
            out.append(heapq.heappop(self._queue)[2])
        self.stats.admitted += len(out)
        return out
