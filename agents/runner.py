"""The robot process: a thin Zenoh loop around ``AgentNode``.

Per scan (one per sim tick): own links/odom/scan -> publish state -> wait for the linked
neighbours' states of this tick -> A_ij row -> estimator rounds (publish, wait for the
neighbours' same round, update) -> publish cmd_vel and telemetry. Waits end at a
deadline, never block forever; bad messages are counted and logged; goals arrive as
puts (JSON or msgpack) or as queries that get an answer.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import zenoh

from agents import joining, warm
from agents.mavlink_vehicle import MavlinkVehicle, VehicleError
from agents.node import AgentNode, node_rng
from agents.peer_links import PeerSubscriptions
from realm_swarm import heap, keys, profiling
from realm_swarm.config import Config
from realm_swarm.messages import Clock, CmdVel, Links, Odom, Scan
from realm_swarm.robot_messages import Est, Goal, MapDelta, State, Telemetry
from realm_swarm.transport import Bus, Inbound, zenoh_config
from realm_swarm.wire import DecodeError

log = logging.getLogger("realm.agent")

WAIT_S = 0.5
"""Longest wait [s, wall] for the neighbours' part of one exchange."""
LOCKSTEP_WAIT = 0.75
"""In lockstep over lossless links, where a missing message is only late, the wait is this part
of ``run.lockstep_timeout_s`` (the sim's own wait for the tick's answers) instead: on 2 loaded
cores a neighbour's estimator round took over 0.5 s, the round went on without it and the
distributed run left the centralized one (0.86 m by tick 12, a CI run). A neighbour that leaves
(liveliness) ends the wait at once."""
PEER_RESEND_S = 0.2
"""In lockstep over lossless links, a robot that has waited this long [s, wall] (for a neighbour,
or for the sim's next scan) puts its tick's state and estimator rounds again. A put made before a
neighbour's subscription to it has reached this robot is lost for good (Zenoh does not queue for
subscribers not yet known): under load at start-up, when the first links table opens the peer
subscriptions, a neighbour's first state was missed and the estimate started 7 ticks late (the
demo's leader stood still, 0.5-0.8 m behind the centralized run). Receivers drop the copies."""
LINKS_WAIT_S = 0.03
"""Real time: longest wait [s, wall] after a scan for the radio table it names (``Scan.links_tick``);
then the tick runs on the table held (counted in ``links_late``). Lockstep waits until it is in: the
sim sends the table again with its resend of the scan."""
REAL_TIME_BUDGET = 0.7
"""Real time, sync exchange: every wait of a tick ends this many control periods after its scan
arrived, so a late neighbour costs that tick's exactness, never the next tick."""


@dataclass
class _Query:
    payload: bytes
    reply: queue.SimpleQueue[str]


@dataclass
class _Pending:
    odom: Odom | None = None
    scan: Scan | None = None
    links: Links | None = None
    states: dict[int, State] = field(default_factory=dict)
    state_bytes: dict[int, tuple[bytes, ...]] = field(default_factory=dict)
    """Per neighbour: the payloads of its last two states (a resent copy is recognised and dropped)."""
    est: dict[tuple[int, int], Est] = field(default_factory=dict)


class AgentRunner:
    """Drive one ``AgentNode`` over a ``Bus``.

    ``vehicle``: a MAVLink vehicle instead of the sim's robot. It injects the robot's odometry
    and scans into the bus inbox (the same decode and node path as the sim's) and takes the
    command; the runner then neither subscribes to the sim's odom/scan nor publishes cmd_vel.
    """

    def __init__(self, cfg: Config, node: AgentNode, bus: Bus, vehicle: MavlinkVehicle | None = None) -> None:
        self.cfg = cfg
        self.node = node
        self.bus = bus
        self.vehicle = vehicle
        self._had_peers = False
        self.swarm = cfg.run.swarm
        self.me = node.robot_id
        self.pending = _Pending()
        self._tick_deadline = math.inf
        self.sim_lockstep = False
        """The sim's clock says it runs in lockstep (then waits are not bounded by the tick)."""
        self.queries: queue.SimpleQueue[_Query] = queue.SimpleQueue()
        self._answered: tuple[int, bytes | None, bytes] | None = None
        """(tick, cmd_vel, telemetry) last sent: a lockstep resend of that tick's scan gets them again."""
        self._tick_out: list[tuple[str, bytes]] = []
        """This tick's state and estimator rounds as sent (resent by ``_resend_due``)."""
        self._resend_at = math.inf
        self.resent = 0
        """Messages put again by ``_resend_due``."""
        self.copies = 0
        """Neighbour states received twice (a resend) and dropped."""
        self.maps_known = 0
        """Map deltas whose every chunk this robot held already (left compressed: ``MapDelta.peek``)."""
        self._scan_at = 0.0
        """When the pending scan arrived [s, monotonic]."""
        self.links_late = 0
        """Real-time ticks run before the radio table their scan named had arrived."""
        self.links_waits = 0
        """Ticks whose scan waited for its radio table (it arrived after the scan)."""
        self._waited_for: int | None = None
        """Tick of the last scan counted in ``links_waits``."""
        s = self.swarm
        # The sim's scan carries the odometry of its tick (robot/<id>/odom is not needed here).
        own = [] if vehicle is not None else [keys.robot(s, self.me, "scan")]
        self._newest_only = frozenset((*own, keys.robot(s, self.me, "odom"), keys.sim(s, "links"),
                                       keys.sim(s, "clock")))
        """Keys of which a drain handles only the newest queued sample (``_keep_newest``)."""
        self.peer_topics: tuple[keys.RobotTopic, ...] = ("state", "map") if node.pipelined else ("state", "est", "map")
        """A teammate's keys this robot reads (``est`` carries the sync exchange's rounds)."""
        self._bulk_peers = node.pipelined
        """Pipelined: teammates' messages are only read at the next tick (the scan starts it),
        so they need not wake the loop; they go through zenoh's cheaper FIFO channels."""
        self.peer_subs: PeerSubscriptions | None = None
        """With the simulated radio: one subscription per peer in reach instead of wildcards."""
        peer_keys = [keys.robots_all(s, topic) for topic in self.peer_topics]
        if cfg.radio.filter:
            self.peer_subs = PeerSubscriptions(self.me, self._subscribe_peer, self._unsubscribe_peer)
            peer_keys = []
        for key in (*own, keys.robot(s, self.me, "goal"), keys.sim(s, "links"), keys.sim(s, "clock")):
            bus.subscribe(key)
        for key in peer_keys:
            bus.subscribe(key, bulk=self._bulk_peers)
        bus.subscribe_liveliness(keys.alive_all(s))
        bus.declare_queryable(keys.robot(s, self.me, "goal"), self._on_query)
        bus.declare_token(keys.alive(s, self.me))

    def _subscribe_peer(self, peer: int) -> None:
        for topic in self.peer_topics:
            self.bus.subscribe(keys.robot(self.swarm, peer, topic), bulk=self._bulk_peers)

    def _unsubscribe_peer(self, peer: int) -> None:
        for topic in self.peer_topics:
            self.bus.unsubscribe(keys.robot(self.swarm, peer, topic))

    def _on_query(self, query: zenoh.Query) -> None:
        # Zenoh thread: hand the goal to the loop and wait briefly for its verdict.
        payload = query.payload.to_bytes() if query.payload is not None else b""
        reply: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.queries.put(_Query(payload, reply))
        try:
            answer = reply.get(timeout=2.0)
        except queue.Empty:
            answer = "rejected: the agent did not answer in time"
        query.reply(query.key_expr, answer.encode())

    def _reject(self, why: str) -> None:
        self.node.invalid_messages += 1
        n = self.node.invalid_messages
        if n <= 10 or n % 100 == 0:
            log.warning("robot %d rejected message #%d: %s", self.me, n, why)

    def goal_verdict(self, payload: bytes) -> str:
        """Accept or reject a goal payload; the text is the answer a client sees."""
        try:
            goal = Goal.parse(payload)
        except DecodeError as exc:
            self._reject(f"goal: {exc}")
            return f"rejected: {exc}"
        replays = self.node.goal_replays
        reason = self.cfg.goal_policy.refusal(goal.x_m, goal.y_m, remote=True) or self.node.on_goal(goal)
        if reason is not None:
            if self.node.goal_replays > replays:
                self._reject(f"goal: {reason}")  # counted with the invalid messages as well
            log.warning("robot %d refused goal (%.2f, %.2f): %s", self.me, goal.x_m, goal.y_m, reason)
            return f"rejected: {reason}"
        log.info("robot %d accepted goal (%.2f, %.2f) hold %.1fs", self.me, goal.x_m, goal.y_m, goal.hold_s)
        return f"accepted: goal ({goal.x_m:.2f}, {goal.y_m:.2f}) hold {goal.hold_s:.1f}s"

    def handle(self, item: Inbound) -> None:
        """File one inbound sample."""
        if keys.is_alive(item.key):
            try:
                rid = keys.parse_alive(item.key)
            except ValueError as exc:
                if not item.deleted:
                    self._reject(str(exc))
                return
            if rid < self.cfg.robots.count:
                self.node.on_alive(rid, not item.deleted)
            return
        try:
            if item.key.endswith("/sim/clock"):
                self.sim_lockstep = Clock.from_bytes(item.payload).lockstep
                return
            if item.key.endswith("/sim/links"):
                self.pending.links = Links.from_bytes(item.payload, only=self.me)
                self.node.on_links(self.pending.links)
                if self.peer_subs is not None:
                    self.peer_subs.update(self.pending.links)
                return
            key = keys.parse_robot(item.key)
            if key.topic == "goal":
                self.goal_verdict(item.payload)
            elif key.topic == "odom":
                self.pending.odom = Odom.from_bytes(item.payload)
            elif key.topic == "scan":
                scan = Scan.from_bytes(item.payload)
                self.pending.scan = scan
                self._scan_at = time.monotonic()
                if scan.odom is not None:
                    self.pending.odom = scan.odom
            elif key.topic in ("state", "est", "map") and key.robot_id != self.me:
                if self.cfg.radio.filter and self.node.radio.delays(key.robot_id):
                    self.node.radio.offer(key.robot_id, item, time.monotonic())  # handled when due (drain)
                    return
                if not self.node.admits(key.robot_id):
                    return
                self._peer_message(key, item)
        except (ValueError, DecodeError) as exc:
            self._reject(f"{item.key}: {exc}")

    def _peer_message(self, key: keys.RobotKey, item: Inbound) -> None:
        """A neighbour's state, estimator round or map delta that got past the radio."""
        if key.topic == "map":
            sender, chunks = MapDelta.peek(item.payload)
            if sender == key.robot_id and not self.node.map_news(sender, chunks):
                self.maps_known += 1  # relayed chunks this robot holds already: not decompressed
                return
            delta = MapDelta.from_bytes(item.payload)
            if delta.robot_id != key.robot_id:
                raise DecodeError(f"map from robot {delta.robot_id} on robot {key.robot_id}'s key")
            self.node.on_map(delta)
        elif key.topic == "state":
            state = State.from_bytes(item.payload)
            if state.robot_id != key.robot_id:
                raise DecodeError(f"state for robot {state.robot_id} on robot {key.robot_id}'s key")
            held = self.pending.states.get(state.robot_id)
            recent = self.pending.state_bytes.get(state.robot_id, ())
            if item.payload in recent:
                self.copies += 1  # a copy put again by a neighbour that waited (PEER_RESEND_S)
                return
            self.pending.state_bytes[state.robot_id] = (*recent[-1:], item.payload)
            if held is None or held.tick <= state.tick:  # a jittered radio can deliver out of order
                self.pending.states[state.robot_id] = state
            self.node.on_state(state)
        else:
            est = Est.from_bytes(item.payload)
            if est.vars.robot_id != key.robot_id:
                raise DecodeError(f"est for robot {est.vars.robot_id} on robot {key.robot_id}'s key")
            self.pending.est[(est.vars.robot_id, est.vars.round)] = est

    def _release_delayed(self) -> bool:
        """Handle the delayed peer messages now due (simulated radio delay); True if there were any."""
        released = self.node.radio.release(time.monotonic())
        for item in released:
            if isinstance(item, Inbound):
                try:
                    self._peer_message(keys.parse_robot(item.key), item)
                except (ValueError, DecodeError) as exc:
                    self._reject(f"{item.key}: {exc}")
        return bool(released)

    def drain(self, timeout_s: float) -> None:
        """Handle everything queued, waiting up to ``timeout_s`` for the first item."""
        while True:
            try:
                q = self.queries.get_nowait()
                q.reply.put(self.goal_verdict(q.payload))
            except queue.Empty:
                break
        if self.node.radio.next_due() is not None:
            # Delayed messages: return as soon as some were handled, never wait past the next one's time.
            released = self._release_delayed()
            nxt = self.node.radio.next_due()
            if released:
                timeout_s = 0.0
            elif nxt is not None:
                timeout_s = min(timeout_s, nxt - time.monotonic())
        self.bus.drain(self.handle, timeout_s, keep_newest=self._keep_newest)

    def _keep_newest(self, key: str) -> int:
        """How many queued samples of ``key`` a drain handles (0: every one; see ``Bus.drain``).

        Own scan and odometry, the radio table and the sim clock: the newest one. A teammate's
        state: the newest two (the pipelined estimator steps with the previous tick's variables,
        which ride on the state before the newest). Map deltas, estimator rounds, goals and
        liveliness: every one.
        """
        if key in self._newest_only:
            return 1
        if key.endswith("/state"):
            return 2
        return 0

    def _expected_peers(self) -> set[int]:
        """Who to wait for: linked peers (simulated radio), else peers heard from recently.

        Without the sim's radio table a robot cannot know who is in range, so it waits only
        for robots whose state reached it within ``agent.stale_s``; others never stall it.
        """
        peers = {j for j in self.node.alive if j != self.me}
        if self.cfg.radio.filter:
            return {j for j in peers if self.node.radio.linked(j)}
        return peers & set(self.node.fresh_peers())

    def _lockstep_lossless(self) -> bool:
        """Lockstep over links that lose nothing: a missing message is late, or was put too early."""
        lockstep = self.cfg.run.lockstep or self.sim_lockstep
        return lockstep and (not self.cfg.radio.filter or self.node.radio.lossless())

    def _wait(self, done: Callable[[], bool], stop: threading.Event) -> bool:
        wait = max(WAIT_S, LOCKSTEP_WAIT * self.cfg.run.lockstep_timeout_s) if self._lockstep_lossless() else WAIT_S
        deadline = min(time.monotonic() + wait, self._tick_deadline)
        while not done():
            left = deadline - time.monotonic()
            if left <= 0 or stop.is_set():
                return False
            self.drain(min(left, 0.05))
            self._resend_due()
        return True

    def _put_exchange(self, topic: keys.RobotTopic, payload: bytes) -> None:
        """Put one of this tick's exchange messages (state, estimator round), kept for a resend."""
        key = keys.robot(self.swarm, self.me, topic)
        self.bus.put(key, payload)
        self._tick_out.append((key, payload))

    def _resend_due(self) -> None:
        """Sync exchange in lockstep, lossless: put this tick's messages again every PEER_RESEND_S of waiting."""
        now = time.monotonic()
        if now < self._resend_at or not self._tick_out or self.node.pipelined or not self._lockstep_lossless():
            return
        for key, payload in self._tick_out:
            self.bus.put(key, payload)
        self.resent += len(self._tick_out)
        self._resend_at = now + PEER_RESEND_S

    def _have_round(self, index: int, peers: set[int]) -> bool:
        return all((j, index) in self.pending.est or j not in self.node.alive for j in peers)

    def tick(self, stop: threading.Event) -> None:
        """Run one control tick on the latest scan (the configured exchange)."""
        if self.node.pipelined:
            self.tick_pipelined(stop)
        else:
            self.tick_sync(stop)

    def tick_pipelined(self, stop: threading.Event) -> None:
        """One tick without waiting for this tick's neighbour states: one message out per tick.

        Waits at most ``agent.peer_wait_s`` for a linked neighbour's previous-tick state
        (normally in long before). In lockstep the state goes out before cmd_vel, so it reaches
        the neighbours before the sim's next scan does; in real time cmd_vel goes first, and the
        state, the own scan's map update (``AgentNode.flush_map``) and the map delta follow it.
        """
        scan, odom = self.pending.scan, self.pending.odom
        assert scan is not None and odom is not None
        self.pending.scan = None
        busy = time.perf_counter()
        node = self.node
        node.on_odom(odom)
        compute = time.perf_counter() - busy
        r = max(node.tick, 0)
        expected = self._expected_peers()
        deadline = time.monotonic() + self.cfg.agent.peer_wait_s
        while not all((j, r) in node.peer_est for j in expected) and not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self.drain(min(left, 0.01))
        busy = time.perf_counter()
        node.on_scan(scan)
        node.prepare_edges()
        node.pipelined_round()
        cmd, tel = node.command()
        if self.cfg.run.lockstep or self.sim_lockstep:
            self._send_state()
            self._send_map()
            self._send_command(cmd, tel, compute + time.perf_counter() - busy)
            return
        # Real time: the command is what the tick's deadline waits for. The state is needed by the
        # neighbours' next tick only, and the own scan's map update by the next replan.
        self._send_command(cmd, tel, compute + time.perf_counter() - busy)
        self._send_state()
        node.flush_map()
        self._send_map()

    def _send_state(self) -> None:
        state = self.node.state_msg()
        if state is not None:
            self.bus.put(keys.robot(self.swarm, self.me, "state"), state.to_bytes())

    def tick_sync(self, stop: threading.Event) -> None:
        """Run one control tick on the latest scan, waiting for the neighbours' exchanges."""
        lockstep = self.cfg.run.lockstep or self.sim_lockstep
        self._tick_deadline = math.inf if lockstep else time.monotonic() + REAL_TIME_BUDGET * self.cfg.run.dt_s
        scan, odom = self.pending.scan, self.pending.odom
        assert scan is not None and odom is not None
        tick = scan.tick
        self.pending.scan = None
        # Compute time of the tick, waits for the neighbours excluded (telemetry step_ms).
        busy = time.perf_counter()
        self.node.on_odom(odom)
        self.node.on_scan(scan)
        self._tick_out = []
        self._resend_at = time.monotonic() + PEER_RESEND_S
        state = self.node.state_msg()
        if state is not None:
            self._put_exchange("state", state.to_bytes())
        compute = time.perf_counter() - busy
        # A peer that misses one exchange of this tick is not waited for again until the next.
        silent: set[int] = set()
        expected = self._expected_peers()
        self._wait(lambda: all(
            (j in self.pending.states and self.pending.states[j].tick >= tick) or j not in self.node.alive
            for j in expected
        ), stop)
        silent |= {j for j in expected if j not in self.pending.states or self.pending.states[j].tick < tick}
        busy = time.perf_counter()
        self.node.prepare_edges()
        compute += time.perf_counter() - busy
        rounds = self.node.est_rounds
        for r in range(rounds):
            index = tick * rounds + r
            busy = time.perf_counter()
            self._put_exchange("est", self.node.est_msg(index).to_bytes())
            compute += time.perf_counter() - busy
            waiting = self._expected_peers() - silent
            self._wait(partial(self._have_round, index, waiting), stop)
            silent |= {j for j in waiting if (j, index) not in self.pending.est}
            busy = time.perf_counter()
            self.node.est_inbox = {j: e.vars for (j, rr), e in self.pending.est.items() if rr == index}
            self.node.est_round()
            self.pending.est = {k: v for k, v in self.pending.est.items() if k[1] > index}
            compute += time.perf_counter() - busy
        busy = time.perf_counter()
        cmd, tel = self.node.command()
        if lockstep:
            self._send_map()
            self._send_command(cmd, tel, compute + time.perf_counter() - busy)
        else:
            self._send_command(cmd, tel, compute + time.perf_counter() - busy)
            self.node.flush_map()
            self._send_map()
        # Until the next scan, a neighbour may still be waiting for one of this tick's messages.
        self._resend_at = time.monotonic() + PEER_RESEND_S

    def _links_ready(self, scan: Scan) -> bool:
        """Whether the radio table ``scan`` names is in (see ``Scan.links_tick``), or need not be waited for."""
        if not self.cfg.radio.filter or scan.links_tick is None:
            return True
        held = self.pending.links
        if held is not None and held.tick >= scan.links_tick:
            return True
        if self._waited_for != scan.tick:
            self._waited_for = scan.tick
            self.links_waits += 1
        lockstep = self.cfg.run.lockstep or self.sim_lockstep
        if not lockstep and time.monotonic() - self._scan_at > LINKS_WAIT_S:
            self.links_late += 1
            return True
        return False

    def _send_map(self) -> None:
        delta = self.node.map_msg()
        if delta is not None:
            self.bus.put(keys.robot(self.swarm, self.me, "map"), delta.to_bytes())

    def _send_command(self, cmd: CmdVel, tel: Telemetry, compute_s: float) -> None:
        """cmd_vel (or the vehicle's setpoint), then the telemetry that explains it (with the tick's compute time)."""
        cmd_bytes = None
        if self.vehicle is None:
            cmd_bytes = cmd.to_bytes()
            self.bus.put(keys.robot(self.swarm, self.me, "cmd_vel"), cmd_bytes)
        else:
            self.vehicle.command(cmd, self._peers_stale())
        sent = sum(self.bus.sent_bytes.values())
        tel = dataclasses.replace(tel, bytes_sent=int(sent), step_ms=compute_s * 1e3)
        if self.vehicle is not None:
            v = self.vehicle
            tel = dataclasses.replace(tel, failsafe_holds=v.stats.holds, link_losses=v.stats.link_losses,
                                      holding=v.hold is not None)
        tel_bytes = tel.to_bytes()
        self.bus.put(keys.robot(self.swarm, self.me, "telemetry"), tel_bytes)
        self._answered = (cmd.tick, cmd_bytes, tel_bytes)

    def _answer_again(self, tick: int) -> None:
        """A scan of a tick already run (a lockstep resend): the same answer again, node untouched.

        The lockstep sim resends a tick's scan when our answer is late or lost; running the
        tick twice stepped the estimator twice and sent a second, different telemetry (measured).
        """
        self.pending.scan = None
        if self._answered is not None and self._answered[0] == tick:
            _, cmd_bytes, tel_bytes = self._answered
            if cmd_bytes is not None:
                self.bus.put(keys.robot(self.swarm, self.me, "cmd_vel"), cmd_bytes)
            self.bus.put(keys.robot(self.swarm, self.me, "telemetry"), tel_bytes)

    def _peers_stale(self) -> bool:
        """Teammates alive, one heard before, none heard within ``agent.stale_s`` (vehicle failsafe)."""
        fresh = bool(self.node.fresh_peers())
        self._had_peers = self._had_peers or fresh
        return self._had_peers and not fresh and len(self.node.alive) > 1

    def traffic_report(self) -> str:
        """Messages received per robot-tick by topic (``state``, ``scan``, ``sim/links`` ...), for the log."""
        ticks = max(self.node.tick + 1, 1)
        by_topic: dict[str, int] = {}
        for key, n in self.bus.recv_msgs.items():
            topic = key.split("/", 2)[2] if key.startswith("realm/") else key
            topic = topic.split("/", 2)[2] if topic.startswith("robot/") else topic
            by_topic[topic] = by_topic.get(topic, 0) + n
        per_tick = ", ".join(f"{t} {n / ticks:.2f}" for t, n in sorted(by_topic.items()))
        subs = f"; peer subscription changes {self.peer_subs.changes}" if self.peer_subs is not None else ""
        return (f"robot {self.me}: {ticks} ticks, received per tick: {per_tick}{subs}; radio {self.node.radio.stats}; "
                f"replayed goals {self.node.goal_replays}; exchange messages resent {self.resent}, "
                f"copies dropped {self.copies}; map deltas with nothing new (not decompressed) {self.maps_known}; "
                f"scans that waited for their radio table {self.links_waits} "
                f"(ran without it {self.links_late}); superseded before handling: {self._superseded()}")

    def _superseded(self) -> str:
        """Samples a drain dropped because newer ones of their key were queued, by topic."""
        by_topic: dict[str, int] = {}
        for key, n in self.bus.superseded.items():
            topic = key.rsplit("/", 1)[-1]
            by_topic[topic] = by_topic.get(topic, 0) + n
        return ", ".join(f"{t} {n}" for t, n in sorted(by_topic.items())) or "none"

    def run(self, stop: threading.Event) -> None:
        """Until ``stop``: tick whenever a new scan (with its odometry) has arrived."""
        while not stop.is_set():
            self.drain(0.01 if self.pending.scan is not None else 0.1)
            self._resend_due()
            scan, odom = self.pending.scan, self.pending.odom
            if scan is not None and odom is not None and odom.tick == scan.tick:
                if self._answered is not None and scan.tick <= self._answered[0]:
                    self._answer_again(scan.tick)
                    continue
                if not self._links_ready(scan):
                    continue
                self.tick(stop)


def main(cfg: Config, robot_id: int, stop: threading.Event | None = None, vehicle_url: str | None = None) -> int:
    """Run robot ``robot_id``; returns the exit code (0 stopped cleanly, 1 failed).

    ``vehicle_url``: fly a MAVLink vehicle at this pymavlink connection string instead of the
    sim's robot. It is set up (HEARTBEAT, streams, mode, arming) before the robot declares
    itself alive, so a lockstep sim starts only once every vehicle is ready.
    """
    stop = stop or threading.Event()
    bus: Bus | None = None
    vehicle: MavlinkVehicle | None = None
    runner: AgentRunner | None = None
    try:
        from sim_server.sim import load_world

        node = AgentNode(cfg, robot_id, node_rng(cfg.run.seed, robot_id))
        try:
            node.set_world_box(load_world(cfg).world.bounds)
        except (ValueError, OSError) as exc:
            log.warning("robot %d: world bounds unknown (%s); goals are not range-checked", robot_id, exc)
        rejected = node.queue_scenario_goals()
        if rejected:
            raise ValueError(f"scenario goal rejected: {rejected[0]}")
        # Compile the numba kernels before the robot declares itself alive: the sim's lockstep
        # waits for live robots only, and a fresh checkout has no compile cache.
        warm.warm_up(with_map=node.map is not None)
        # Before the token: in real time the sim's clock starts once every robot is alive, and 16
        # robots collecting a start-up heap each at that moment missed the first ticks (measured).
        log.debug("robot %d: %d start-up objects frozen", robot_id, heap.freeze_startup_objects())
        bus = Bus(zenoh_config(cfg.zenoh, role=f"robot-{robot_id}"))
        if vehicle_url is not None:
            vehicle = MavlinkVehicle(cfg, robot_id, vehicle_url, bus.inbox.put)
            vehicle.open(stop)
        runner = AgentRunner(cfg, node, bus, vehicle)
        log.info("robot %d up in swarm %s", robot_id, cfg.run.swarm)
        log.info("robot %d joined: heard %s", robot_id, joining.await_swarm(runner, stop, cfg.zenoh.join_timeout_s))
        robot_runner = runner
        profiling.run_maybe_profiled(f"robot-{robot_id}", lambda: robot_runner.run(stop))
        return 0
    except joining.IsolatedError as exc:
        log.error("%s", exc)
        return joining.ISOLATED_EXIT
    except VehicleError as exc:
        log.error("robot %d failed: %s", robot_id, exc)
        return 0 if stop.is_set() else 1
    except (ValueError, RuntimeError, OSError) as exc:
        log.error("robot %d failed: %s", robot_id, exc)
        return 1
    finally:
        if runner is not None:
            log.info("%s", runner.traffic_report())
        if vehicle is not None:
            vehicle.close()
        if bus is not None and not bus.close_within(3.0):
            log.error("robot %d: closing the Zenoh session hung for 3 s; exiting without it", robot_id)
            logging.shutdown()
            os._exit(0)
