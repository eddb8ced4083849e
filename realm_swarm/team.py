"""Team-wide facts by flooding: each robot's latest record, relayed hop by hop, with no I/O.

A record says where a robot is headed, what its path there costs, and whether it is
holding, exploring or done. Each robot writes its own record every tick and keeps, for
every other robot, the record with the newest stamp it has heard (directly or relayed),
and sends the whole table in its state. Over a connected team each table holds every
robot's record at most ``diameter`` ticks old, so decisions computed from the table alone
(``elect``) come out the same on every robot. One-hop comparison could crown two leaders
(two robots, each nearest its goal among its own neighbours) and split the tree.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

HAS_TARGET = 1
HOLDING = 2
LEADS = 4
"""The robot acts as the leader (it keeps the role until it holds its target: ``elect``)."""
EXPLORE_DONE = 8
"""The robot's map shows no reachable frontier."""
LAST_STAGE = 16
"""The robot reads its map as the end phase's last stage does (``planner.last_clearance_m``): its
give-up for good counts for teammates in that stage too, a give-up of the stages before does not."""

_RECORD = struct.Struct("<HHqfffff")
"""One packed record: robot, flags, stamp [tick], target x, y [m], cost [m], dropped x, y [m] (32 B)."""
MAX_RECORDS = 256


class Record(NamedTuple):
    """Robot ``robot``'s own account at its tick ``stamp``: target [m; world], cost [m], flags.

    A named tuple: every state carries the whole team's records, and a frozen dataclass's
    constructor made decoding them a measurable part of a 16-robot tick.
    """

    robot: int
    stamp: int
    x_m: float = math.nan
    y_m: float = math.nan
    cost_m: float = -1.0
    flags: int = 0
    dropped_x_m: float = math.nan
    """The frontier target [m; world] this robot gave up for good most recently (NaN: none): with
    ``planner.end_clearance_m`` the team tries each of the last narrow frontiers once, not once
    per robot (``Navigator.give_up``)."""
    dropped_y_m: float = math.nan

    def has(self, flag: int) -> bool:
        """Whether ``flag`` is set."""
        return bool(self.flags & flag)


class TeamTable:
    """The newest record of each robot known to one robot."""

    def __init__(self) -> None:
        self.records: dict[int, Record] = {}

    def put(self, rec: Record) -> bool:
        """Keep ``rec`` if it is newer than the one held for its robot; True if it was."""
        old = self.records.get(rec.robot)
        if old is rec or (old is not None and old.stamp >= rec.stamp):
            return False
        self.records[rec.robot] = rec
        return True

    def merge(self, records: list[Record], skip: int) -> None:
        """Take the newer of each relayed record (never robot ``skip``'s own, which it writes itself)."""
        for rec in records:
            if rec.robot != skip:
                self.put(rec)

    def fresh(self, now: int, max_age: int, alive: set[int]) -> list[Record]:
        """Records of live robots at most ``max_age`` ticks older than ``now``."""
        return [r for r in self.records.values() if r.robot in alive and now - r.stamp <= max_age]

    def drop(self, robot: int) -> None:
        """Forget a robot that is gone."""
        self.records.pop(robot, None)

    def to_bytes(self) -> bytes:
        """Packed records (little-endian; 32 B each)."""
        return b"".join(_RECORD.pack(r.robot, r.flags, r.stamp, r.x_m, r.y_m, r.cost_m, r.dropped_x_m, r.dropped_y_m)
                        for r in sorted(self.records.values(), key=lambda r: r.robot))


_SEEN: dict[bytes, Record] = {}
"""Records decoded and checked before, by their 32 packed bytes (a flooded table repeats them: most
records of a 16-robot state were in the teammate's previous state, or in another teammate's)."""
_SEEN_MAX = 4096


def parse_records(raw: object, max_robot: int) -> list[Record]:
    """Decode a packed table; ValueError naming the problem.

    Each record is checked once, the first time its bytes arrive; a repeat is the same
    ``Record`` object (so ``TeamTable.put`` passes it over by identity).
    """
    if not isinstance(raw, bytes | bytearray) or len(raw) % _RECORD.size:
        raise ValueError(f"team table: expected packed records of {_RECORD.size} bytes")
    if len(raw) > MAX_RECORDS * _RECORD.size:
        raise ValueError(f"team table: {len(raw) // _RECORD.size} records (at most {MAX_RECORDS})")
    data = bytes(raw)
    size = _RECORD.size
    seen = _SEEN
    out = []
    for k in range(0, len(data), size):
        chunk = data[k:k + size]
        rec = seen.get(chunk)
        if rec is None:
            rec = _checked(chunk)
            if len(seen) >= _SEEN_MAX:
                seen.clear()
            seen[chunk] = rec
        out.append(rec)
    robots = {r[0] for r in out}
    if len(robots) != len(out) or (out and max(robots) > max_robot):
        raise ValueError(f"team table: robot ids must be distinct and at most {max_robot}")
    return out


def _checked(chunk: bytes) -> Record:
    """One packed record, checked (NaN fails every comparison, so it is told apart where allowed)."""
    r, f, st, x, y, c, dx, dy = _RECORD.unpack(chunk)
    if st < 0 or f > 31:
        raise ValueError("team table: negative stamp or unknown flags")
    for name, v in (("x", x), ("y", y), ("dropped x", dx), ("dropped y", dy)):
        if v == v and not -1e6 <= v <= 1e6:  # NaN: no target
            raise ValueError(f"team table: {name} must be NaN (none) or finite within 1e6 m")
    if not -1.0 <= c <= 1e7:  # NaN and inf fail
        raise ValueError("team table: cost must be finite in [-1, 1e7] m")
    return tuple.__new__(Record, (r, st, x, y, c, f, dx, dy))


def elect(records: list[Record]) -> int:
    """The leader: once chosen, it leads until it holds its target or has none.

    With no robot leading, the robot nearest its target among those that have one and are
    not holding takes over (the paper's role rule, applied at hand-over only: re-electing
    every tick from records one or more ticks old crowned two leaders whenever targets
    changed). Of two robots that both claim the role (a transient), the cheaper keeps it.
    -1 when no robot has a target.
    """
    cands = [r for r in records if r.has(HAS_TARGET) and not r.has(HOLDING) and r.cost_m >= 0]
    if not cands:
        return -1
    leading = [r for r in cands if r.has(LEADS)]
    return min(leading or cands, key=lambda r: (r.cost_m, r.robot)).robot
