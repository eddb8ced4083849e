"""Fault injection settings: scheduled signals to robot processes and radio partitions.

The ``[faults]`` section of a scenario (and ``--fault`` on the command line):

- ``[[faults.signal]]``: at sim time ``at_s`` the launch supervisor sends robot ``robot``'s
  process SIGKILL (``action = "kill"``), SIGSTOP (``"stop"``; SIGCONT follows ``for_s``
  later when ``for_s > 0``) or SIGCONT (``"cont"``).
- ``[[faults.partition]]``: between sim times ``from_s`` and ``until_s`` the sim's radio
  links no pair of robots that sit in different ``groups``; a robot named in no group
  keeps its links.

Message loss, delay and jitter are radio settings (``radio.loss``, ``radio.delay_s``,
``radio.jitter_s`` and per link ``[[radio.link]]``); ``--fault`` writes those too.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Literal

SignalAction = Literal["kill", "stop", "cont"]
ACTIONS: tuple[SignalAction, ...] = ("kill", "stop", "cont")


@dataclass(frozen=True)
class SignalEvent:
    """Send robot ``robot``'s process a signal at sim time ``at_s`` [s]."""

    robot: int
    at_s: float
    """Sim time [s] at which the signal is sent."""
    action: SignalAction = "kill"
    """``kill`` (SIGKILL), ``stop`` (SIGSTOP) or ``cont`` (SIGCONT)."""
    for_s: float = 0.0
    """``stop`` only: sim time [s] until SIGCONT follows (0: stays stopped)."""

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ValueError(f"faults.signal: action must be one of {list(ACTIONS)}, got {self.action!r}")
        if self.robot < 0:
            raise ValueError(f"faults.signal: robot must be >= 0, got {self.robot}")
        if not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise ValueError(f"faults.signal: at_s must be >= 0, got {self.at_s}")
        if not (math.isfinite(self.for_s) and self.for_s >= 0):
            raise ValueError(f"faults.signal: for_s must be >= 0, got {self.for_s}")
        if self.for_s > 0 and self.action != "stop":
            raise ValueError(f"faults.signal: for_s applies to action 'stop' only, not {self.action!r}")


@dataclass(frozen=True)
class Partition:
    """Robots in different ``groups`` cannot hear each other for sim time [from_s, until_s)."""

    groups: list[list[int]]
    from_s: float
    until_s: float

    def __post_init__(self) -> None:
        if len(self.groups) < 2 or any(not g for g in self.groups):
            raise ValueError(f"faults.partition: needs at least two non-empty groups, got {self.groups!r}")
        flat = [r for g in self.groups for r in g]
        if len(set(flat)) != len(flat) or min(flat) < 0:
            raise ValueError(f"faults.partition: a robot may be in one group only (ids >= 0), got {self.groups!r}")
        if not 0 <= self.from_s < self.until_s:
            raise ValueError(f"faults.partition: needs 0 <= from_s < until_s, got [{self.from_s}, {self.until_s})")

    def active(self, t_s: float) -> bool:
        """Whether the partition holds at sim time ``t_s`` [s]."""
        return self.from_s <= t_s < self.until_s

    def splits(self, a: int, b: int) -> bool:
        """Whether robots ``a`` and ``b`` sit in different groups."""
        ga = next((k for k, g in enumerate(self.groups) if a in g), None)
        gb = next((k for k, g in enumerate(self.groups) if b in g), None)
        return ga is not None and gb is not None and ga != gb


@dataclass(frozen=True)
class FaultsConfig:
    """Scheduled faults of a run (none by default)."""

    signal: list[SignalEvent] = field(default_factory=list)
    partition: list[Partition] = field(default_factory=list)

    def check_team(self, count: int) -> None:
        """ValueError naming the entry when a fault names a robot outside the team of ``count``."""
        for k, s in enumerate(self.signal):
            if s.robot >= count:
                raise ValueError(f"faults.signal[{k}]: robot {s.robot} is not in the team of {count}")
        for k, p in enumerate(self.partition):
            bad = [r for g in p.groups for r in g if r >= count]
            if bad:
                raise ValueError(f"faults.partition[{k}]: robot(s) {bad} not in the team of {count}")

    def partitioned(self, a: int, b: int, t_s: float) -> bool:
        """Whether a partition cuts the link between ``a`` and ``b`` at sim time ``t_s``."""
        return any(p.active(t_s) and p.splits(a, b) for p in self.partition)


_NUM = r"(\d+(?:\.\d*)?|\.\d+)"
_SIGNAL = re.compile(rf"(kill|stop|cont):(\d+)@{_NUM}(?:\+{_NUM})?")
_PARTITION = re.compile(rf"partition:([\d,/]+)@{_NUM}-{_NUM}")
_LOSS = re.compile(rf"loss:{_NUM}")
_DELAY = re.compile(rf"delay:{_NUM}(?:~{_NUM})?")

FAULT_HELP = (
    "inject a fault (repeatable): kill:ROBOT@T, stop:ROBOT@T[+DURATION], cont:ROBOT@T, "
    "partition:0,1/2,3@T0-T1, loss:P (every link), delay:S[~JITTER] (every link) [s, sim time]"
)


def fault_overrides(specs: list[str]) -> list[str]:
    """``--set`` overrides (``+=`` appends to the scenario's lists) for ``--fault`` specs.

    ValueError naming the spec when one does not parse.
    """
    out: list[str] = []
    for spec in specs:
        text = spec.strip()
        if m := _SIGNAL.fullmatch(text):
            action, robot, at_s, for_s = m.groups()
            if for_s is not None and action != "stop":
                raise ValueError(f"--fault {spec!r}: +DURATION applies to stop only")
            entry = f'{{robot = {int(robot)}, at_s = {float(at_s)}, action = "{action}", for_s = {float(for_s or 0)}}}'
            out.append(f"faults.signal+=[{entry}]")
        elif m := _PARTITION.fullmatch(text):
            groups_text, t0, t1 = m.groups()
            try:
                groups = [[int(r) for r in g.split(",")] for g in groups_text.split("/")]
            except ValueError:
                raise ValueError(f"--fault {spec!r}: groups must be robot ids like 0,1/2,3") from None
            entry = f"{{groups = {json.dumps(groups)}, from_s = {float(t0)}, until_s = {float(t1)}}}"
            out.append(f"faults.partition+=[{entry}]")
        elif m := _LOSS.fullmatch(text):
            out.append(f"radio.loss={float(m.group(1))}")
        elif m := _DELAY.fullmatch(text):
            delay, jitter = m.groups()
            out.append(f"radio.delay_s={float(delay)}")
            out.append(f"radio.jitter_s={float(jitter or 0)}")
        else:
            raise ValueError(f"--fault {spec!r}: not a fault; expected one of: {FAULT_HELP.split(': ', 1)[1]}")
    return out
