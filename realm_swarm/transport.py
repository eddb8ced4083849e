"""Zenoh sessions built from config, with counted publishing and queue-fed subscriptions.

Zenoh runs callbacks on its own threads; ours only copy the payload into a queue, so the
node's thread does all the work (never block or call zenoh inside a callback).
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
from typing import Any

import zenoh

from realm_swarm import secure
from realm_swarm.config import ZenohConfig

log = logging.getLogger("realm.transport")

HANDSHAKE_TIMEOUT_MS = 2000
"""Zenoh link open/accept timeout [ms] (``zenoh_config``)."""
BULK_CAPACITY = 1024
"""Samples a bulk subscription holds before zenoh's receive thread waits for the reader (about 50 s
of one teammate's states and map deltas at 10 Hz)."""


@dataclass(frozen=True)
class Inbound:
    """A received sample: key, payload bytes, and whether it was a DELETE (liveliness gone)."""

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


class Bus:
    """One Zenoh session: publishers cached per key, every message and byte counted per key."""

    def __init__(self, conf: zenoh.Config) -> None:
        self.session = zenoh.open(conf)
        # queue.Queue, not SimpleQueue: a main thread blocked in SimpleQueue.get(timeout) was
        # seen to stay blocked for seconds after SIGINT; Queue waits on a Condition instead.
        self.inbox: queue.Queue[Inbound] = queue.Queue()
        self._publishers: dict[str, Any] = {}
        self._handles: list[Any] = []
        self._subscribers: dict[str, Any] = {}
        self._bulk: tuple[Any, ...] = ()
        """Subscribers with a zenoh FIFO channel, polled by ``drain`` (see ``subscribe``)."""
        self._lock = threading.Lock()
        self.sent_msgs: Counter[str] = Counter()
        self.sent_bytes: Counter[str] = Counter()
        self.recv_msgs: Counter[str] = Counter()
        self.recv_bytes: Counter[str] = Counter()

    def drain(self, handle: Callable[[Inbound], None], timeout_s: float, budget_s: float = 0.05) -> None:
        """Pass queued samples to ``handle``, waiting up to ``timeout_s`` for the first one.

        Returns when the queue is empty or after ``budget_s`` of handling, so a flood of
        messages can never keep the caller from checking its stop flag. Bulk samples are
        handled first, and again before each queued one: a queued sample that arrived after a
        bulk one is handled after it (zenoh fills a FIFO channel on its receive thread before
        it dispatches a later sample to a callback), so the order of arrival is kept.
        """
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
        a reader needs by its next tick, not the ones that start it.
        """
        if key_expr in self._subscribers:
            return
        if bulk:
            channel = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(BULK_CAPACITY))
            self._bulk = (*self._bulk, channel)
            self._subscribers[key_expr] = channel
        else:
            self._subscribers[key_expr] = self.session.declare_subscriber(key_expr, self._on_sample)

    def unsubscribe(self, key_expr: str) -> None:
        """Stop delivering ``key_expr`` (undeclared: Zenoh stops sending its samples here)."""
        sub = self._subscribers.pop(key_expr, None)
        if sub is not None:
            self._bulk = tuple(b for b in self._bulk if b is not sub)
            sub.undeclare()

    @property
    def subscriptions(self) -> frozenset[str]:
        """Key expressions subscribed to now."""
        return frozenset(self._subscribers)

    def subscribe_liveliness(self, key_expr: str) -> None:
        """Deliver liveliness tokens (current ones too) to ``inbox``; a lost token arrives as deleted."""
        sub = self.session.liveliness().declare_subscriber(key_expr, self._on_sample, history=True)
        self._handles.append(sub)

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token that disappears when this process dies."""
        self._handles.append(self.session.liveliness().declare_token(key))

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
