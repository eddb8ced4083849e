"""Zenoh sessions built from config, with counted publishing and queue-fed subscriptions.

Zenoh runs callbacks on its own threads; ours only copy the payload into a queue, so the
node's thread does all the work (never block or call zenoh inside a callback).

A process that did not run for a while (SIGSTOP, a VM pause, starvation) reopens its session
when it runs again (``StallWatch``): its peers have dropped it after the link lease, but its
own session may still hold the old links. Zenoh then adds a peer's redial to the stale
transport instead of opening a new one, so it never declares its token and subscribers to
the peer again, which has forgotten them: the peer stays linked to a robot it cannot see or
reach (seen in the freeze test as a token missing for 20-60+ s after SIGCONT, 1 run in 4).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import zenoh

from realm_swarm import secure
from realm_swarm.config import ZenohConfig

log = logging.getLogger("realm.transport")

HANDSHAKE_TIMEOUT_MS = 2000
"""Zenoh link open/accept timeout [ms] (``zenoh_config``)."""
BULK_CAPACITY = 1024
"""Samples a bulk subscription holds before zenoh's receive thread waits for the reader (about 50 s
of one teammate's states and map deltas at 10 Hz)."""
MAX_BATCH = 4096
"""Most samples one ``drain`` with ``keep_newest`` takes from the queues (the rest wait for the next)."""

STALL_OF_LEASE = 0.75
"""A stall of this share of the link lease reopens the session: a peer drops us 0.75 to 1 lease after
our last message (keep-alives go every lease / 4), so a shorter stall cannot have been noticed (at
half a lease, every process of a run on this loaded machine reopened now and then, the sim too)."""
WATCH_PERIOD_S = 0.1
"""How often [s, wall] the stall watch samples the clocks."""


@dataclass
class StallWatch:
    """Notices gaps in which this process did not run, from samples of its clocks. Pure: no thread, no clock.

    Between two samples the process did not run for about the wall time minus the CPU time it
    used (all threads): a gap counts when that is at least ``threshold_s``. A thread holding the
    GIL delays the samples too, but uses the CPU time it delays them by.
    """

    threshold_s: float
    busy: tuple[float, float] | None = None
    """The last sample's (wall time, CPU time) [s] since the one before, when that was at least
    ``threshold_s`` of wall time but the process was running (busy, not stopped)."""
    _last: tuple[float, float] | None = None

    def observe(self, wall_s: float, cpu_s: float) -> float | None:
        """Take one sample (monotonic wall time, process CPU time) [s]; the gap [s] if the process was stopped."""
        last, self._last = self._last, (wall_s, cpu_s)
        self.busy = None
        if last is None:
            return None
        gap, cpu = wall_s - last[0], cpu_s - last[1]
        if gap < self.threshold_s:
            return None
        if gap - cpu >= self.threshold_s:
            return gap
        self.busy = (gap, cpu)
        return None


class Inbound(NamedTuple):
    """A received sample: key, payload bytes, and whether it was a DELETE (liveliness gone).

    A named tuple, not a frozen dataclass: one is built per sample received, and the tuple
    is built in C (a frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``).
    """

    key: str
    payload: bytes
    deleted: bool = False


def zenoh_config(cfg: ZenohConfig, listen: list[str] | None = None, connect: list[str] | None = None,
                 role: str | None = None) -> zenoh.Config:
    """A ``zenoh.Config`` from our settings; ``listen``/``connect`` override the config's lists.

    ``role``: the identity (``sim``, ``robot-<id>``, ``operator``) this process authenticates as
    when ``cfg.secure_dir`` is set and ``cfg.identity`` is not.
    """
    conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    if cfg.secure_dir:
        secure.apply_identity(conf, cfg.secure_dir, secure.identity_name(cfg.identity, role))
    conf.insert_json5("mode", json.dumps(cfg.mode))
    endpoints_listen = cfg.listen if listen is None else listen
    endpoints_connect = cfg.connect if connect is None else connect
    if endpoints_listen:
        conf.insert_json5("listen/endpoints", json.dumps(endpoints_listen))
    if endpoints_connect:
        conf.insert_json5("connect/endpoints", json.dumps(endpoints_connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(cfg.shared_memory))
    conf.insert_json5("transport/link/tx/lease", str(cfg.lease_ms))
    # A link handshake that stalls (the other end just resumed from a freeze, or dropped the
    # half-open link) is abandoned after this long and retried; zenoh's 10 s default made a
    # resumed robot rejoin 20 s late (seen in the freeze test).
    conf.insert_json5("transport/unicast/open_timeout", str(HANDSHAKE_TIMEOUT_MS))
    conf.insert_json5("transport/unicast/accept_timeout", str(HANDSHAKE_TIMEOUT_MS))
    if cfg.mode == "client":
        # A client gives up at once when its router is not up yet; keep trying for a while.
        conf.insert_json5("connect/timeout_ms", "30000")
    return conf


def lease_s(conf: zenoh.Config) -> float:
    """The link lease [s] of ``conf`` (Zenoh's default when it sets none)."""
    try:
        return float(json.loads(conf.get_json("transport/link/tx/lease"))) / 1000.0
    except (ValueError, TypeError):
        return 10.0


class Bus:
    """One Zenoh session: publishers cached per key, every message and byte counted per key.

    Every declaration (subscriber, liveliness subscriber and token, queryable) is remembered
    so that the session can be reopened after this process was stopped (``StallWatch``).
    """

    def __init__(self, conf: zenoh.Config, watch_stalls: bool = True) -> None:
        self._conf = conf
        self.session = zenoh.open(conf)
        # queue.Queue, not SimpleQueue: a main thread blocked in SimpleQueue.get(timeout) was
        # seen to stay blocked for seconds after SIGINT; Queue waits on a Condition instead.
        self.inbox: queue.Queue[Inbound] = queue.Queue()
        self._publishers: dict[str, Any] = {}
        self._handles: list[Any] = []
        self._subscribers: dict[str, Any] = {}
        self._sub_bulk: dict[str, bool] = {}
        """Each subscribed key expression and whether it is bulk (``subscribe``; replayed by ``reopen``)."""
        self._bulk: tuple[Any, ...] = ()
        """Subscribers with a zenoh FIFO channel, polled by ``drain`` (see ``subscribe``)."""
        self._lock = threading.Lock()
        self.sent_msgs: Counter[str] = Counter()
        self.sent_bytes: Counter[str] = Counter()
        self.recv_msgs: Counter[str] = Counter()
        self.recv_bytes: Counter[str] = Counter()
        self.superseded: Counter[str] = Counter()
        """Samples a ``drain`` with ``keep_newest`` dropped unhandled: newer ones of their key were queued."""
        self._declarations: list[Callable[[zenoh.Session], Any]] = []
        self._tokens_heard: set[str] = set()
        """Liveliness tokens delivered alive and not gone since (``_on_token``)."""
        self.reopens = 0
        """Sessions reopened after a stall."""
        self._stalled = threading.Event()
        self._stall_gap_s = 0.0
        self._closing = threading.Event()
        if watch_stalls:
            watch = StallWatch(STALL_OF_LEASE * lease_s(conf))
            watch.observe(time.monotonic(), time.process_time())  # covered from now (a stop can come at once)
            threading.Thread(target=self._watch, args=(watch,), name="stall-watch", daemon=True).start()

    def _watch(self, watch: StallWatch) -> None:
        while not self._closing.wait(WATCH_PERIOD_S):
            gap = watch.observe(time.monotonic(), time.process_time())
            if gap is not None:
                self._stall_gap_s = gap
                self._stalled.set()
            elif watch.busy is not None:
                log.info("stall watch: %.2f s between samples, %.2f s of CPU in it (busy, not stopped)", *watch.busy)

    def _declare(self, declaration: Callable[[zenoh.Session], Any]) -> None:
        self._declarations.append(declaration)
        self._handles.append(declaration(self.session))

    def reopen(self) -> None:
        """Close the session and open a new one with the same declarations (new Zenoh id).

        Every peer then meets a new session on fresh links, whatever it had noticed of the
        old one. The liveliness tokens this bus delivered are delivered as gone first; the
        new liveliness subscribers deliver the current ones again.
        """
        self._close_session(timeout_s=3.0)
        with self._lock:
            gone, self._tokens_heard = self._tokens_heard, set()
        for key in sorted(gone):
            self.inbox.put(Inbound(key, b"", True))
        self._publishers = {}
        self._handles = []
        self._bulk = ()
        self.session = zenoh.open(self._conf)
        self._subscribers = {key: self._open_subscriber(key, bulk) for key, bulk in self._sub_bulk.items()}
        for declaration in self._declarations:
            self._handles.append(declaration(self.session))
        self.reopens += 1

    def drain(self, handle: Callable[[Inbound], None], timeout_s: float, budget_s: float = 0.05,
              keep_newest: Callable[[str], int] | None = None) -> None:
        """Pass queued samples to ``handle``, waiting up to ``timeout_s`` for the first one.

        ``keep_newest(key)``: how many of the newest queued samples of ``key`` are worth handling
        (0: all). With it, everything queued (up to ``MAX_BATCH``) is taken at once and the older
        samples of such keys are dropped unhandled (counted in ``superseded``): a real-time
        reader that fell behind jumps to its newest scan instead of working through a backlog
        of stale ones (measured: a robot of 16 on 2 cores ran 276 ticks behind the sim, decoding
        every queued state of its 15 teammates, and never caught up). Such a drain is bounded by
        ``MAX_BATCH`` samples instead of ``budget_s`` (what it took from the queues, it handles).

        Returns when the queue is empty or after ``budget_s`` of handling, so a flood of
        messages can never keep the caller from checking its stop flag. After a stall of the
        process the session is reopened first (on the caller's thread, never in a callback).
        Bulk samples are handled first, and again before each queued one: a queued sample that
        arrived after a bulk one is handled after it (zenoh fills a FIFO channel on its receive
        thread before it dispatches a later sample to a callback), so the order of arrival is kept.
        """
        if self._stalled.is_set():
            self._stalled.clear()
            log.warning("this process did not run for %.1f s: reopening its Zenoh session (peers may have "
                        "dropped it while it kept its old links)", self._stall_gap_s)
            self.reopen()
            log.info("Zenoh session reopened as %s", self.session.zid())
        if keep_newest is not None:
            self._drain_batch(handle, timeout_s, keep_newest)
            return
        if self._bulk and self._poll_bulk(handle):
            timeout_s = 0.0
        try:
            item = self.inbox.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return
        self._poll_bulk(handle)
        handle(item)
        end = time.monotonic() + budget_s
        while time.monotonic() < end:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            self._poll_bulk(handle)
            handle(item)

    def _drain_batch(self, handle: Callable[[Inbound], None], timeout_s: float,
                     keep_newest: Callable[[str], int]) -> None:
        """``drain`` with ``keep_newest``: take what is queued (in order of arrival), handle all but the superseded."""
        batch: list[Inbound] = []
        self._poll_bulk(batch.append)
        if not batch:
            try:
                batch.append(self.inbox.get(timeout=max(timeout_s, 0.0)))
            except queue.Empty:
                return
            self._poll_bulk(batch.append)
        while len(batch) < MAX_BATCH:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                break
            self._poll_bulk(batch.append)
            batch.append(item)
        seen: Counter[str] = Counter()
        keep = [False] * len(batch)
        for k in range(len(batch) - 1, -1, -1):
            key = batch[k].key
            limit = keep_newest(key)
            seen[key] += 1
            keep[k] = limit <= 0 or seen[key] <= limit
            if not keep[k]:
                self.superseded[key] += 1
        for item, wanted in zip(batch, keep, strict=True):
            if wanted:
                handle(item)

    def _poll_bulk(self, handle: Callable[[Inbound], None]) -> int:
        """Handle every sample waiting in the bulk subscriptions' channels; returns how many."""
        n = 0
        for sub in self._bulk:
            while (sample := sub.try_recv()) is not None:
                handle(self._inbound(sample))
                n += 1
        return n

    def put(self, key: str, payload: bytes) -> None:
        """Publish ``payload`` on ``key`` (publisher declared on first use)."""
        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key)
            self._publishers[key] = pub
        pub.put(payload)
        self.sent_msgs[key] += 1
        self.sent_bytes[key] += len(payload)

    def subscribe(self, key_expr: str, bulk: bool = False) -> None:
        """Deliver samples matching ``key_expr`` to ``inbox`` (once: a second call is a no-op).

        ``bulk``: into a zenoh FIFO channel that ``drain`` polls instead. Such a sample never
        wakes a waiting ``drain`` (it is handled with the next queued sample, or at the next
        call), and costs about half the CPU of a queued one (no Python callback on zenoh's
        thread, no thread hand-off: ``python -m realm_swarm.bench_rx``). For the many messages
        a reader needs by its next tick, not the ones that start it. Kept across ``reopen``.
        """
        if key_expr in self._subscribers:
            return
        self._sub_bulk[key_expr] = bulk
        self._subscribers[key_expr] = self._open_subscriber(key_expr, bulk)

    def _open_subscriber(self, key_expr: str, bulk: bool) -> Any:
        if not bulk:
            return self.session.declare_subscriber(key_expr, self._on_sample)
        channel = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(BULK_CAPACITY))
        self._bulk = (*self._bulk, channel)
        return channel

    def unsubscribe(self, key_expr: str) -> None:
        """Stop delivering ``key_expr`` (undeclared: Zenoh stops sending its samples here)."""
        sub = self._subscribers.pop(key_expr, None)
        self._sub_bulk.pop(key_expr, None)
        if sub is not None:
            self._bulk = tuple(b for b in self._bulk if b is not sub)
            sub.undeclare()

    @property
    def subscriptions(self) -> frozenset[str]:
        """Key expressions subscribed to now."""
        return frozenset(self._subscribers)

    def subscribe_liveliness(self, key_expr: str) -> None:
        """Deliver liveliness tokens (current ones too) to ``inbox``; a lost token arrives as deleted."""
        self._declare(lambda s: s.liveliness().declare_subscriber(key_expr, self._on_token, history=True))

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token that disappears when this process dies."""
        self._declare(lambda s: s.liveliness().declare_token(key))

    def declare_queryable(self, key: str, callback: Callable[[zenoh.Query], None]) -> None:
        """Answer queries on ``key`` with ``callback`` (a Zenoh thread: hand the work to the node)."""
        self._declare(lambda s: s.declare_queryable(key, callback))

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            (self._tokens_heard.discard if sample.kind == zenoh.SampleKind.DELETE else self._tokens_heard.add)(key)
        self._on_sample(sample)

    def _inbound(self, sample: zenoh.Sample) -> Inbound:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        with self._lock:
            self.recv_msgs[key] += 1
            self.recv_bytes[key] += len(payload)
        return Inbound(key, payload, sample.kind == zenoh.SampleKind.DELETE)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self.inbox.put(self._inbound(sample))

    def close(self) -> None:
        """Undeclare everything and close the session (always call in ``finally``)."""
        self._closing.set()
        self._close_session()

    def _close_session(self, timeout_s: float | None = None) -> None:
        """Undeclare and close the current session; with ``timeout_s``, give up waiting after that long."""
        if timeout_s is not None:
            worker = threading.Thread(target=self._close_session, name="zenoh-close", daemon=True)
            worker.start()
            worker.join(timeout_s)
            if worker.is_alive():
                log.error("closing the stalled Zenoh session hung for %.0f s; opening a new one anyway", timeout_s)
            return
        for handle in [*self._subscribers.values(), *self._handles]:
            try:
                handle.undeclare()
            except Exception as exc:  # closing must go on whatever one handle does
                log.debug("undeclare failed: %s", exc)
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception as exc:
                log.debug("publisher undeclare failed: %s", exc)
        self.session.close()  # type: ignore[no-untyped-call]

    def close_within(self, timeout_s: float = 3.0) -> bool:
        """``close`` on a helper thread; False if it has not finished after ``timeout_s``.

        A robot process must end when told to: if the middleware's close hangs, the caller
        logs it and exits hard instead of lingering until SIGKILL.
        """
        worker = threading.Thread(target=self.close, name="zenoh-close", daemon=True)
        worker.start()
        worker.join(timeout_s)
        return not worker.is_alive()
