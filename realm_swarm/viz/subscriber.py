"""``realm viz``: subscribe to a running swarm over Zenoh and stream it to rerun.

The Zenoh callbacks only queue samples (``Bus``); this loop decodes them (truth, states,
telemetry, map deltas and the robots' liveliness tokens) and hands them to ``SwarmLogger``. A
malformed message is counted and logged, never fatal. The recording goes to an ``.rrd``
file, a spawned viewer, or a viewer already running at a URL.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import rerun as rr

from realm_swarm import keys
from realm_swarm.config import Config
from realm_swarm.mapping import GridSpec
from realm_swarm.messages import TruthMsg
from realm_swarm.robot_messages import MapDelta, State, Telemetry
from realm_swarm.transport import Bus, Inbound, zenoh_config
from realm_swarm.viz.blueprint import default_blueprint
from realm_swarm.viz.logger import SwarmLogger
from realm_swarm.wire import DecodeError

log = logging.getLogger("realm.viz")

APP_ID = "realm-swarm"
"""rerun application id: every swarm's recording shares the default blueprint."""
READY = "viz: subscribed"
"""Logged once the subscriptions are declared (``realm launch`` waits for it)."""


@dataclass(frozen=True)
class Sink:
    """Where the recording goes: ``save`` to a file, ``spawn`` a viewer, or ``connect`` to a viewer URL."""

    kind: Literal["save", "spawn", "connect"]
    target: str = ""


def open_recording(sink: Sink, swarm: str) -> rr.RecordingStream:
    """A recording stream for ``swarm`` attached to ``sink``, with the default blueprint."""
    # A file gains nothing from small low-latency chunks (each costs ~1 KB of Arrow header).
    batching = rr.ChunkBatcherConfig(flush_tick=1.0, flush_num_bytes=8 << 20) if sink.kind == "save" else None
    rec = rr.RecordingStream(APP_ID, batcher_config=batching)
    blueprint = default_blueprint()
    if sink.kind == "save":
        Path(sink.target).parent.mkdir(parents=True, exist_ok=True)
        rec.save(sink.target, default_blueprint=blueprint)
    elif sink.kind == "spawn":
        rec.spawn(default_blueprint=blueprint)
    else:
        rec.connect_grpc(sink.target or None, default_blueprint=blueprint)
    rec.send_recording_name(f"swarm {swarm}")
    return rec


class VizSubscriber:
    """Decodes truth, states, telemetry and map deltas of one swarm and feeds a ``SwarmLogger``."""

    def __init__(self, swarm: str, bus: Bus, logger: SwarmLogger, wall: Callable[[], float] = time.time) -> None:
        self.swarm = swarm
        self.bus = bus
        self.logger = logger
        self.wall = wall
        self.invalid_messages = 0
        bus.subscribe(keys.sim(swarm, "truth"))
        bus.subscribe(keys.robots_all(swarm, "state"))
        bus.subscribe(keys.robots_all(swarm, "telemetry"))
        bus.subscribe(keys.robots_all(swarm, "map"))
        bus.subscribe_liveliness(keys.alive_all(swarm))
        self._tokens: Counter[int] = Counter()

    def _reject(self, why: str) -> None:
        self.invalid_messages += 1
        n = self.invalid_messages
        if n <= 10 or n % 100 == 0:
            log.warning("viz rejected message #%d: %s", n, why)

    def handle(self, item: Inbound) -> None:
        """Decode one sample and log it."""
        now = self.wall()
        try:
            if keys.is_alive(item.key):
                self._token(keys.parse_alive(item.key), item.deleted, now)
                return
            if item.key == keys.sim(self.swarm, "truth"):
                self.logger.on_truth(TruthMsg.from_bytes(item.payload), now)
                return
            key = keys.parse_robot(item.key)
            if key.topic == "state":
                st = State.from_bytes(item.payload)
                if st.robot_id != key.robot_id:
                    raise DecodeError(f"state of robot {st.robot_id} on robot {key.robot_id}'s key")
                self.logger.on_state(st, now)
            elif key.topic == "telemetry":
                tel = Telemetry.from_bytes(item.payload)
                if tel.robot_id != key.robot_id:
                    raise DecodeError(f"telemetry of robot {tel.robot_id} on robot {key.robot_id}'s key")
                self.logger.on_telemetry(tel, now)
            elif key.topic == "map":
                if self.logger.team_map is None:
                    return  # no grid to fuse on (world unknown, or mapping off): not worth decoding
                delta = MapDelta.from_bytes(item.payload)
                if delta.robot_id != key.robot_id:
                    raise DecodeError(f"map of robot {delta.robot_id} on robot {key.robot_id}'s key")
                self.logger.on_map(delta, now)
        except (ValueError, DecodeError) as exc:
            if not item.deleted:  # a malformed token's removal is not news
                self._reject(f"{item.key}: {exc}")

    def _token(self, rid: int, deleted: bool, now: float) -> None:
        # A robot may hold more than one token (a restarted process overlapping the old one).
        was = self._tokens[rid] > 0
        self._tokens[rid] = max(self._tokens[rid] + (-1 if deleted else 1), 0)
        if (self._tokens[rid] > 0) != was:
            self.logger.on_liveliness(rid, not was, now)

    def run(self, stop: threading.Event, deadline_s: float | None = None, catch_up_s: float = 30.0) -> None:
        """Handle samples until ``stop`` is set or the monotonic ``deadline_s`` passes.

        Then what is already queued is still handled (for up to ``catch_up_s``): a recorder
        that fell behind a busy run loses nothing when it is stopped at the end.
        """
        while not stop.is_set() and (deadline_s is None or time.monotonic() < deadline_s):
            self.bus.drain(self.handle, 0.1)
        end = time.monotonic() + catch_up_s
        while not self.bus.inbox.empty() and time.monotonic() < end:
            self.bus.drain(self.handle, 0.0, budget_s=0.5)


def main(cfg: Config, sink: Sink, stop: threading.Event, base: Path | None = None,
         duration_s: float | None = None, draw_world: bool = True) -> int:
    """Record swarm ``cfg.run.swarm`` to ``sink`` until ``stop`` (or ``duration_s`` of wall time)."""
    from realm_swarm.viz.world_geometry import log_world

    swarm = cfg.run.swarm
    rec = open_recording(sink, swarm)
    logger = SwarmLogger(rec, robot_radius_m=cfg.robots.radius_m)
    if draw_world:
        try:
            world = log_world(logger, cfg, base)
            log.info("world %s drawn from the config", world.name)
            if cfg.mapping.enabled:
                # The robots' grid (agents.node.AgentNode.set_world_box), or their chunks would not line up.
                logger.track_team_map(GridSpec.covering(world.bounds, cfg.mapping.cell_m))
        except (ValueError, OSError) as exc:
            log.warning("world not drawn: %s", exc)
    bus: Bus | None = None
    sub: VizSubscriber | None = None
    cpu0 = time.process_time()
    started = time.monotonic()
    try:
        bus = Bus(zenoh_config(cfg.zenoh, role="operator"))
        sub = VizSubscriber(swarm, bus, logger)
        log.info("%s to realm/%s (%s %s)", READY, swarm, sink.kind, sink.target)
        sub.run(stop, None if duration_s is None else started + duration_s)
    finally:
        if bus is not None and not bus.close_within(3.0):
            log.warning("zenoh session did not close within 3 s")
        logger.flush()
        rec.flush(timeout_sec=10.0)
        rec.disconnect()
    elapsed = time.monotonic() - started
    c = logger.counts
    log.info(
        "viz done: %d truths, %d states, %d telemetry, %d ticks, %d invalid, %d repeats skipped, "
        "%d map deltas (%d maps logged); cpu %.2fs over %.1fs wall (%.1f%%)",
        c.truths, c.states, c.telemetry, c.ticks_flushed, sub.invalid_messages if sub else 0, c.repeats,
        c.map_deltas, c.maps_logged,
        time.process_time() - cpu0, elapsed, 100.0 * (time.process_time() - cpu0) / max(elapsed, 1e-9),
    )
    return 0
