"""``realm status``: a live table of the swarm found over Zenoh (liveliness, states, telemetry).

``SwarmTable`` is the bookkeeping with no I/O (tests drive it directly); ``main`` is the
Zenoh loop around it. A robot whose liveliness token disappears (its process died or its
session's lease ran out) is shown as ``gone``; a robot the config expects that was never
seen alive is ``missing``.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

from realm_swarm import keys
from realm_swarm.config import Config
from realm_swarm.robot_messages import State, Telemetry
from realm_swarm.transport import Bus, Inbound, zenoh_config
from realm_swarm.wire import DecodeError

log = logging.getLogger("realm.status")

COLUMNS = ("robot", "alive", "neighbours", "lambda2_est", "role", "goal", "last_msg_s", "invalid")


@dataclass
class RobotRow:
    """What the table knows about one robot."""

    robot_id: int
    tokens: int = 0
    ever_alive: bool = False
    gone_at: float | None = None
    """Monotonic time [s] the last token went away."""
    last_msg: float | None = None
    state: State | None = None
    telemetry: Telemetry | None = None

    @property
    def alive(self) -> str:
        """``yes``, ``gone`` (token lost), ``no token`` (heard but never alive) or ``missing``."""
        if self.tokens > 0:
            return "yes"
        if self.ever_alive:
            return "gone"
        return "no token" if self.last_msg is not None else "missing"


class SwarmTable:
    """Liveliness and the latest state and telemetry per robot."""

    def __init__(self, expected: int = 0) -> None:
        self.rows: dict[int, RobotRow] = {i: RobotRow(i) for i in range(expected)}
        self.invalid_messages = 0
        """Samples this tool could not decode."""
        self.events: list[str] = []
        self._tokens: Counter[int] = Counter()

    def _row(self, rid: int) -> RobotRow:
        return self.rows.setdefault(rid, RobotRow(rid))

    def on_alive(self, rid: int, deleted: bool, now: float) -> None:
        """A liveliness token of ``rid`` appeared or (``deleted``) went away."""
        row = self._row(rid)
        before = row.alive
        row.tokens = max(row.tokens + (-1 if deleted else 1), 0)
        if row.tokens > 0:
            row.ever_alive = True
            row.gone_at = None
        elif deleted:
            row.gone_at = now
        if row.alive != before:
            self.events.append(f"robot {rid}: {row.alive}")

    def on_state(self, st: State, now: float) -> None:
        """A robot's state."""
        row = self._row(st.robot_id)
        row.state, row.last_msg = st, now

    def on_telemetry(self, tel: Telemetry, now: float) -> None:
        """A robot's telemetry."""
        row = self._row(tel.robot_id)
        row.telemetry, row.last_msg = tel, now

    def table(self, now: float) -> list[dict[str, str]]:
        """One dict per robot, keyed by ``COLUMNS``, as display strings."""
        out = []
        for rid in sorted(self.rows):
            r = self.rows[rid]
            st, tel = r.state, r.telemetry
            neighbours = ",".join(str(j) for j, a in sorted(tel.row.items()) if a > 0) if tel else ""
            lam = tel.lambda2_est if tel else (st.lambda2_est if st else None)
            trusted = tel.trusted if tel else (st.trusted if st else False)
            goal = "-"
            if tel is not None and tel.goals_total:
                goal = f"{tel.goals_reached}/{tel.goals_total}"
            if st is not None and st.goal_dist_m >= 0:
                goal += f" {st.goal_dist_m:.1f}m"
            out.append({
                "robot": str(rid),
                "alive": r.alive,
                "neighbours": neighbours or "-",
                "lambda2_est": "-" if lam is None else f"{lam:.3f}{'' if trusted else '?'}",
                "role": tel.role if tel else (st.role if st else "-"),
                "goal": goal,
                "last_msg_s": "-" if r.last_msg is None else f"{now - r.last_msg:.1f}",
                "invalid": str(tel.invalid_messages) if tel else "-",
            })
        return out

    def render(self, now: float, swarm: str) -> str:
        """The table as aligned text, with a header line."""
        rows = self.table(now)
        widths = {c: max([len(c)] + [len(r[c]) for r in rows]) for c in COLUMNS}
        head = "  ".join(c.ljust(widths[c]) for c in COLUMNS)
        lines = [f"swarm {swarm}: {sum(r['alive'] == 'yes' for r in rows)} alive of {len(rows)} "
                 f"(undecodable samples: {self.invalid_messages})", head]
        lines += ["  ".join(r[c].ljust(widths[c]) for c in COLUMNS) for r in rows]
        return "\n".join(lines)

    def complete(self) -> bool:
        """Every robot with a token has been heard (state and telemetry) and at least one is alive."""
        alive = [r for r in self.rows.values() if r.tokens > 0]
        return bool(alive) and all(r.state is not None and r.telemetry is not None for r in alive)


class StatusRunner:
    """Feeds a ``SwarmTable`` from a ``Bus``."""

    def __init__(self, swarm: str, bus: Bus, table: SwarmTable, clock: Callable[[], float] = time.monotonic) -> None:
        self.swarm, self.bus, self.table, self.clock = swarm, bus, table, clock
        bus.subscribe(keys.robots_all(swarm, "state"))
        bus.subscribe(keys.robots_all(swarm, "telemetry"))
        bus.subscribe_liveliness(keys.alive_all(swarm))

    def handle(self, item: Inbound) -> None:
        """File one sample (bad ones are counted, never fatal)."""
        now = self.clock()
        try:
            if keys.is_alive(item.key):
                self.table.on_alive(keys.parse_alive(item.key), item.deleted, now)
                return
            key = keys.parse_robot(item.key)
            if key.topic == "state":
                self.table.on_state(State.from_bytes(item.payload), now)
            elif key.topic == "telemetry":
                self.table.on_telemetry(Telemetry.from_bytes(item.payload), now)
        except (ValueError, DecodeError) as exc:
            if item.deleted:
                return  # a malformed token's removal is not news
            self.table.invalid_messages += 1
            if self.table.invalid_messages <= 10:
                log.warning("status: undecodable sample on %s: %s", item.key, exc)


def main(cfg: Config, stop: threading.Event, once: bool, wait_s: float = 3.0, interval_s: float = 1.0,
         expected: int = 0, out: TextIO | None = None) -> int:
    """Show the table of swarm ``cfg.run.swarm``; ``once`` prints one table after up to ``wait_s``.

    Live: on a terminal the table is redrawn in place every ``interval_s``; otherwise it is
    printed every ``interval_s`` and every change of a robot's liveliness is printed at once.
    Returns 0, or 1 when ``once`` found no robot.
    """
    stream = out or sys.stdout
    tty = stream.isatty()
    swarm = cfg.run.swarm
    table = SwarmTable(expected)
    bus = Bus(zenoh_config(cfg.zenoh, role="operator"))
    try:
        runner = StatusRunner(swarm, bus, table)
        start = time.monotonic()
        next_draw = start + (0.0 if not once else wait_s)
        while not stop.is_set():
            bus.drain(runner.handle, 0.05)
            now = time.monotonic()
            if once:
                # Liveliness history arrives first; give the robots' messages a moment after it.
                if (table.complete() and now - start > 0.3) or now - start >= wait_s:
                    break
                continue
            for event in table.events:
                if not tty:
                    print(f"[{time.strftime('%H:%M:%S')}] {event}", file=stream, flush=True)
            table.events.clear()
            if now >= next_draw:
                text = table.render(now, swarm)
                print(("\x1b[H\x1b[2J" if tty else "") + text + ("" if tty else "\n"), file=stream, flush=True)
                next_draw = now + interval_s
    finally:
        if not bus.close_within(3.0):
            log.warning("zenoh session did not close within 3 s")
    if once:
        print(table.render(time.monotonic(), swarm), file=stream, flush=True)
        return 0 if table.rows and any(r.last_msg is not None or r.tokens for r in table.rows.values()) else 1
    return 0
