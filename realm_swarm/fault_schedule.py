"""The launch supervisor's fault schedule: which signal goes to which robot at what sim time.

Pure: the supervisor tells it the sim time it last saw (from ``metrics.jsonl``) and sends
the signals it returns; the events it records go into ``summary.json`` (``faults``).
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field

from realm_swarm.faults import FaultsConfig

SIGNALS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}


@dataclass(frozen=True)
class Due:
    """A signal to send now."""

    robot: int
    action: str
    at_s: float
    """Scheduled sim time [s]."""

    @property
    def signum(self) -> signal.Signals:
        """The signal for ``action``."""
        return SIGNALS[self.action]


@dataclass
class SignalSchedule:
    """Pending signals in sim-time order; a ``stop`` with ``for_s`` brings its own ``cont``."""

    pending: list[Due] = field(default_factory=list)
    events: list[dict[str, object]] = field(default_factory=list)
    """What was sent: robot, action, scheduled and observed sim time [s], wall time since launch [s], Unix time."""
    stopped: set[int] = field(default_factory=set)
    """Robots whose process is SIGSTOPped now."""

    @classmethod
    def from_config(cls, faults: FaultsConfig) -> SignalSchedule:
        """The schedule of ``faults.signal``."""
        items = []
        for s in faults.signal:
            items.append(Due(s.robot, s.action, s.at_s))
            if s.action == "stop" and s.for_s > 0:
                items.append(Due(s.robot, "cont", s.at_s + s.for_s))
        # Stable: at equal times the configured order holds (a stop before its cont).
        return cls(sorted(items, key=lambda d: d.at_s))

    def due(self, sim_t_s: float | None) -> list[Due]:
        """Signals whose time has come at sim time ``sim_t_s`` [s] (None: the sim has not started)."""
        if sim_t_s is None:
            return []
        out = [d for d in self.pending if d.at_s <= sim_t_s + 1e-9]
        self.pending = self.pending[len(out):]
        return out

    def sent(self, due: Due, sim_t_s: float, wall_s: float, delivered: bool) -> None:
        """Record that ``due`` was sent at sim time ``sim_t_s`` (``delivered``: the process was there)."""
        if delivered and due.action == "stop":
            self.stopped.add(due.robot)
        elif due.action in ("cont", "kill"):
            self.stopped.discard(due.robot)
        self.events.append({
            "robot": due.robot, "action": due.action, "at_s": due.at_s, "sim_t_s": round(sim_t_s, 6),
            "wall_s": round(wall_s, 3), "unix_s": round(time.time(), 3), "delivered": delivered,
        })
