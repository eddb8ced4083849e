"""Progress of a long run: sim time, coverage, lambda2, goals and an ETA.

On a terminal the line is rewritten in place (at most every ``TTY_PERIOD_S``); elsewhere
(CI logs, files) a plain line is printed every ``period_s`` of wall time, so a log never
fills with carriage returns. ``MetricsTail`` follows a growing ``metrics.jsonl``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

TTY_PERIOD_S = 0.25


@dataclass(frozen=True)
class Snapshot:
    """Where a run is: sim time [s] against its cap, and what it has achieved."""

    t_s: float
    duration_s: float | None
    """Sim time cap [s] (None: open-ended)."""
    coverage: float | None = None
    lambda2: float | None = None
    connected: bool | None = None
    goals_reached: int | None = None
    goals_total: int | None = None


def eta_s(snap: Snapshot, rate: float | None) -> float | None:
    """Wall seconds left until the sim time cap at ``rate`` [sim s per wall s].

    An upper bound when goals end a run early; None when the cap or the rate is unknown.
    """
    if snap.duration_s is None or rate is None or rate <= 0.0:
        return None
    return max(snap.duration_s - snap.t_s, 0.0) / rate


def format_line(label: str, snap: Snapshot, wall_elapsed_s: float, rate: float | None = None) -> str:
    """One progress line; ``rate`` [sim s per wall s] gives the ETA."""
    parts = [label] if label else []
    cap = f"/{snap.duration_s:.0f}" if snap.duration_s else ""
    parts.append(f"t={snap.t_s:.1f}{cap}s")
    if snap.coverage is not None:
        parts.append(f"coverage {snap.coverage:.1%}")
    if snap.lambda2 is not None and math.isfinite(snap.lambda2):
        parts.append(f"lambda2 {snap.lambda2:.3f}" + ("" if snap.connected in (None, True) else " SPLIT"))
    if snap.goals_total:
        parts.append(f"goals {snap.goals_reached or 0}/{snap.goals_total}")
    eta = eta_s(snap, rate)
    parts.append(f"wall {wall_elapsed_s:.0f}s")
    if eta is not None:
        parts.append(f"eta <= {eta:.0f}s")
    return "  ".join(parts)


class Progress:
    """Shows ``Snapshot``s on ``stream``: a live line on a TTY, periodic plain lines otherwise."""

    def __init__(self, label: str = "", stream: TextIO | None = None, period_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, tty: bool | None = None) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.period_s = TTY_PERIOD_S if self.tty else period_s
        self.clock = clock
        self.started = clock()
        self._next = self.started
        self._last: Snapshot | None = None
        self._first: tuple[float, float] | None = None
        """(wall [s], sim time [s]) of the first snapshot: the rate leaves out the start-up."""
        self._width = 0
        self.lines = 0
        """Lines (or TTY redraws) written so far."""

    def update(self, snap: Snapshot, force: bool = False) -> None:
        """Show ``snap`` if the period has passed (or ``force``)."""
        self._last = snap
        now = self.clock()
        if self._first is None:
            self._first = (now, snap.t_s)
        if not force and now < self._next:
            return
        self._next = now + self.period_s
        wall0, sim0 = self._first
        rate = (snap.t_s - sim0) / (now - wall0) if now > wall0 and snap.t_s > sim0 else None
        line = format_line(self.label, snap, now - self.started, rate)
        if self.tty:
            pad = max(self._width - len(line), 0)
            self.stream.write("\r" + line + " " * pad)
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.lines += 1

    def close(self) -> None:
        """Show the last snapshot once more and end the line."""
        if self._last is not None:
            self.update(self._last, force=True)
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()


def snapshot_from_record(record: dict[str, Any], duration_s: float | None, goals_total: int | None) -> Snapshot:
    """A ``Snapshot`` from one ``metrics.jsonl`` record."""
    def num(key: str) -> float | None:
        v = record.get(key)
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None

    reached = record.get("goals_reached")
    return Snapshot(
        t_s=num("t") or 0.0,
        duration_s=duration_s,
        coverage=num("coverage"),
        lambda2=num("true_lambda2"),
        connected=record.get("true_connected") if isinstance(record.get("true_connected"), bool) else None,
        goals_reached=reached if isinstance(reached, int) else None,
        goals_total=goals_total,
    )


class MetricsTail:
    """Reads the complete lines a writer has appended to ``metrics.jsonl`` since the last call."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._partial = b""

    def last(self) -> dict[str, Any] | None:
        """The newest complete record, or None if nothing new arrived (bad lines are skipped)."""
        try:
            with self.path.open("rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except OSError:
            return None
        self._offset += len(chunk)
        data = self._partial + chunk
        lines = data.split(b"\n")
        self._partial = lines.pop()
        for raw in reversed(lines):
            try:
                rec = json.loads(raw)
            except ValueError:
                continue
            if isinstance(rec, dict):
                return rec
        return None
