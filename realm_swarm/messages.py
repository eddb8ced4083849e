"""Messages between the sim and the robots: frozen dataclasses, msgpack on the wire.

``to_bytes()`` encodes with the schema version; ``from_bytes()`` validates types,
shapes, finite values and size limits and raises ``DecodeError`` naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray
from realm_swarm.wire import (
    DecodeError,
    bits_bytes,
    f32_bytes,
    field_map,
    get_bits,
    get_bool,
    get_f32_array,
    get_float,
    get_int,
    get_str,
    pack,
    unpack,
)

MAX_ROBOTS = 1024
"""Robot ids are in [0, MAX_ROBOTS)."""
MAX_BEAMS = 8192
"""Largest scan accepted."""
MAX_TICK = 2**48
RADIO_MODELS = ("range", "range+los", "none")


@dataclass(frozen=True)
class Scan:
    """One planar lidar scan of robot ``robot_id`` at sim tick ``tick``."""

    KIND: ClassVar[str] = "scan"
    robot_id: int
    tick: int
    t_s: float
    """Sim time [s]."""
    angle_min_rad: float
    """Angle of beam 0 [rad; body frame]."""
    angle_increment_rad: float
    max_range_m: float
    ranges_m: FloatArray = field(repr=False)
    """(B,) [m]; ``>= max_range_m`` is no return."""
    robot_hit: BoolArray = field(repr=False)
    """(B,) True where the return is another robot's body."""
    odom: Odom | None = None
    """The robot's odometry of the same tick, riding along (the sim's scans carry it, so a robot
    needs one message per tick, not two; ``robot/<id>/odom`` is still published). Its
    ``robot_id``, ``tick`` and ``t_s`` are the scan's."""
    links_tick: int | None = None
    """Tick of the newest ``sim/links`` table the sim had sent with this scan (the sim's scans carry
    it). Zenoh orders samples per key, not across keys: a robot that ran a tick on the scan before
    the table reached it computed alone (no links yet) while its teammates counted on it. A robot
    holds the scan until that table is in."""

    @property
    def angles_rad(self) -> FloatArray:
        """(B,) beam angles [rad; body frame]."""
        index = np.arange(self.ranges_m.size, dtype=np.float64)
        out: FloatArray = self.angle_min_rad + index * self.angle_increment_rad
        return out

    def to_bytes(self) -> bytes:
        """Encode (ranges as float32)."""
        return pack(
            self.KIND,
            {
                "robot_id": self.robot_id,
                "tick": self.tick,
                "t_s": self.t_s,
                "angle_min_rad": self.angle_min_rad,
                "angle_increment_rad": self.angle_increment_rad,
                "max_range_m": self.max_range_m,
                "ranges_m": f32_bytes(self.ranges_m),
                "robot_hit": bits_bytes(self.robot_hit),
                **({} if self.odom is None else {"odom": self.odom.motion()}),
                **({} if self.links_tick is None else {"links_tick": self.links_tick}),
            },
        )

    @classmethod
    def from_bytes(cls, payload: bytes) -> Scan:
        """Decode and validate."""
        d = unpack(cls.KIND, payload)
        ranges = get_f32_array(cls.KIND, d, "ranges_m", MAX_BEAMS, lo=0.0)
        if ranges.size < 8:
            raise DecodeError(f"{cls.KIND}.ranges_m: needs at least 8 beams, got {ranges.size}")
        robot_id = get_int(cls.KIND, d, "robot_id", 0, MAX_ROBOTS - 1)
        tick = get_int(cls.KIND, d, "tick", 0, MAX_TICK)
        t_s = get_float(cls.KIND, d, "t_s", 0.0)
        odom = None
        if "odom" in d:
            motion = d["odom"]
            if not isinstance(motion, dict):
                raise DecodeError(f"{cls.KIND}.odom: expected a map, got {type(motion).__name__}")
            odom = Odom.from_motion(f"{cls.KIND}.odom", robot_id, tick, t_s, motion)
        links_tick = get_int(cls.KIND, d, "links_tick", 0, tick) if "links_tick" in d else None
        return cls(
            robot_id,
            tick,
            t_s,
            get_float(cls.KIND, d, "angle_min_rad", -10.0, 10.0),
            get_float(cls.KIND, d, "angle_increment_rad", 1e-6, 1.0),
            get_float(cls.KIND, d, "max_range_m", 1e-3, 1e4),
            ranges,
            get_bits(cls.KIND, d, "robot_hit", ranges.size),
            odom,
            links_tick,
        )


@dataclass(frozen=True)
class Odom:
    """Pose and velocity of one robot [m, rad, m/s; world frame] at tick ``tick``."""

    KIND: ClassVar[str] = "odom"
    robot_id: int
    tick: int
    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0

    def to_bytes(self) -> bytes:
        """Encode."""
        return pack(self.KIND, field_map(self))

    @classmethod
    def from_bytes(cls, payload: bytes) -> Odom:
        """Decode and validate."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        return cls.from_motion(
            k, get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1), get_int(k, d, "tick", 0, MAX_TICK),
            get_float(k, d, "t_s", 0.0), d,
        )

    def motion(self) -> dict[str, float]:
        """Pose and velocity fields only (what a scan carries)."""
        return {"x_m": self.x_m, "y_m": self.y_m, "yaw_rad": self.yaw_rad, "vx_mps": self.vx_mps, "vy_mps": self.vy_mps}

    @classmethod
    def from_motion(cls, k: str, robot_id: int, tick: int, t_s: float, d: dict[str, Any]) -> Odom:
        """Validate the pose and velocity fields of ``d`` (``k`` names it in errors)."""
        return cls(
            robot_id,
            tick,
            t_s,
            get_float(k, d, "x_m", -1e6, 1e6),
            get_float(k, d, "y_m", -1e6, 1e6),
            get_float(k, d, "yaw_rad", -100.0, 100.0),
            get_float(k, d, "vx_mps", -1e3, 1e3),
            get_float(k, d, "vy_mps", -1e3, 1e3),
        )


@dataclass(frozen=True)
class CmdVel:
    """Velocity command [m/s, rad/s; world frame] answering sim tick ``tick``."""

    KIND: ClassVar[str] = "cmd_vel"
    robot_id: int
    tick: int
    vx_mps: float
    vy_mps: float
    yaw_rate_rps: float = 0.0

    def to_bytes(self) -> bytes:
        """Encode."""
        return pack(self.KIND, field_map(self))

    @classmethod
    def from_bytes(cls, payload: bytes) -> CmdVel:
        """Decode and validate (speed limits are the sim's job; values must be finite)."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        return cls(
            get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1),
            get_int(k, d, "tick", 0, MAX_TICK),
            get_float(k, d, "vx_mps", -1e3, 1e3),
            get_float(k, d, "vy_mps", -1e3, 1e3),
            get_float(k, d, "yaw_rate_rps", -100.0, 100.0),
        )


@dataclass(frozen=True)
class Clock:
    """Sim time: tick ``tick`` starts at ``t_s`` and lasts ``dt_s``."""

    KIND: ClassVar[str] = "clock"
    tick: int
    t_s: float
    dt_s: float
    lockstep: bool

    def to_bytes(self) -> bytes:
        """Encode."""
        return pack(self.KIND, field_map(self))

    @classmethod
    def from_bytes(cls, payload: bytes) -> Clock:
        """Decode and validate."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        return cls(
            get_int(k, d, "tick", 0, MAX_TICK),
            get_float(k, d, "t_s", 0.0),
            get_float(k, d, "dt_s", 1e-4, 10.0),
            get_bool(k, d, "lockstep"),
        )


@dataclass(frozen=True)
class Link:
    """A radio link between robots ``a`` < ``b``: loss probability, added delay [s] and its jitter [s]."""

    a: int
    b: int
    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    """Each message's delay is uniform in ``delay_s`` +/- ``jitter_s`` (never below 0)."""


@dataclass(frozen=True)
class Links:
    """Which pairs the radio joins at tick ``tick`` (model ``range``, ``range+los`` or ``none``).

    ``forming``: pairs (a < b) the radio reaches this tick whose link is new (down for more than
    ``radio.RELINK_TICKS`` ticks, or never up): it carries messages from the next tick on. An
    agent subscribes to a forming peer's keys now, so its first message is heard (Zenoh
    delivers only to declared subscribers, and a declaration takes a moment to spread).
    """

    KIND: ClassVar[str] = "links"
    tick: int
    t_s: float
    model: str
    links: tuple[Link, ...]
    forming: tuple[tuple[int, int], ...] = ()

    def to_bytes(self) -> bytes:
        """Encode."""
        rows = [[link.a, link.b, link.loss, link.delay_s, link.jitter_s] for link in self.links]
        d: dict[str, Any] = {"tick": self.tick, "t_s": self.t_s, "model": self.model, "links": rows}
        if self.forming:
            d["forming"] = [[a, b] for a, b in self.forming]
        return pack(self.KIND, d)

    @classmethod
    def from_bytes(cls, payload: bytes, only: int | None = None) -> Links:
        """Decode and validate.

        ``only``: keep just the links of robot ``only`` (what a robot's radio filter reads).
        Rows between two other robots are skipped unread and unchecked: every robot got the
        whole table every tick, 120 rows for 16 robots, and checking them all was 5 % of a
        robot's tick (measured in process, 16 robots).
        """
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        rows = d.get("links")
        if not isinstance(rows, list) or len(rows) > MAX_ROBOTS * 64:
            raise DecodeError(f"{k}.links: expected a list of at most {MAX_ROBOTS * 64} links")
        if only is not None:
            rows = [row for row in rows if type(row) is not list or len(row) < 2 or only in (row[0], row[1])]
        links = _links_fast(rows)
        for n, row in enumerate(rows if links is None else ()):
            # Rows without jitter_s come from senders before jitter existed.
            if not isinstance(row, list) or len(row) not in (4, 5):
                raise DecodeError(f"{k}.links[{n}]: expected [a, b, loss, delay_s, jitter_s]")
            item = dict(zip(("a", "b", "loss", "delay_s", "jitter_s"), [*row, 0.0][:5], strict=True))
            a = get_int(f"{k}.links[{n}]", item, "a", 0, MAX_ROBOTS - 1)
            b = get_int(f"{k}.links[{n}]", item, "b", 0, MAX_ROBOTS - 1)
            if a == b:
                raise DecodeError(f"{k}.links[{n}]: a robot cannot link to itself")
            get_float(f"{k}.links[{n}]", item, "loss", 0.0, 1.0)
            get_float(f"{k}.links[{n}]", item, "delay_s", 0.0, 60.0)
            get_float(f"{k}.links[{n}]", item, "jitter_s", 0.0, 60.0)
        if links is None:  # the row checks agree with the fast pass, so they raised above
            raise DecodeError(f"{k}.links: a malformed row")
        tick, t_s = get_int(k, d, "tick", 0, MAX_TICK), get_float(k, d, "t_s", 0.0)
        model = get_str(k, d, "model", 32)
        if model not in RADIO_MODELS:
            raise DecodeError(f"{k}.model: {model!r} is not one of {list(RADIO_MODELS)}")
        return cls(tick, t_s, model, tuple(links), _pairs(f"{k}.forming", d.get("forming", [])))


def _pairs(where: str, rows: Any) -> tuple[tuple[int, int], ...]:
    """Robot pairs [[a, b], ...] as sorted tuples; DecodeError on anything else."""
    if not isinstance(rows, list) or len(rows) > MAX_ROBOTS * 64:
        raise DecodeError(f"{where}: expected a list of at most {MAX_ROBOTS * 64} pairs")
    out = []
    for n, row in enumerate(rows):
        if type(row) is not list or len(row) != 2:
            raise DecodeError(f"{where}[{n}]: expected [a, b]")
        a, b = row
        if type(a) is not int or type(b) is not int or a == b or not (0 <= a < MAX_ROBOTS and 0 <= b < MAX_ROBOTS):
            raise DecodeError(f"{where}[{n}]: expected two different robot ids in [0, {MAX_ROBOTS})")
        out.append((min(a, b), max(a, b)))
    return tuple(out)


def _links_fast(rows: list[Any]) -> list[Link] | None:
    """Links from valid rows in one cheap pass; None at the first doubtful row.

    Every robot decodes the whole table every tick (120 rows for 16 robots): the per-field
    checks cost about 1.2 ms per tick. ``Links.from_bytes`` re-checks a refused table row
    by row, so errors still name the field. Rows of 4 (no jitter) are accepted.
    """
    out = []
    for row in rows:
        if type(row) is not list or len(row) not in (4, 5):
            return None
        a, b, loss, delay, jitter = row if len(row) == 5 else (*row, 0.0)
        if type(a) is not int or type(b) is not int or a == b or not (0 <= a < MAX_ROBOTS and 0 <= b < MAX_ROBOTS):
            return None
        if type(loss) not in (float, int) or type(delay) not in (float, int) or type(jitter) not in (float, int):
            return None
        if not (0.0 <= loss <= 1.0 and 0.0 <= delay <= 60.0 and 0.0 <= jitter <= 60.0):  # NaN fails too
            return None
        out.append(Link(min(a, b), max(a, b), float(loss), float(delay), float(jitter)))
    return out


@dataclass(frozen=True)
class TruthMsg:
    """Ground truth at tick ``tick`` (for monitors and the run directory; robots never read it)."""

    KIND: ClassVar[str] = "truth"
    tick: int
    t_s: float
    positions: dict[int, tuple[float, float]]
    true_edges: tuple[tuple[int, int], ...]
    true_connected: bool
    true_lambda2: float
    coverage: float
    collisions: int

    def to_bytes(self) -> bytes:
        """Encode."""
        body: dict[str, Any] = {
            "tick": self.tick,
            "t_s": self.t_s,
            "positions": {str(int(i)): [float(x), float(y)] for i, (x, y) in self.positions.items()},
            "true_edges": [list(e) for e in self.true_edges],
            "true_connected": self.true_connected,
            "true_lambda2": self.true_lambda2,
            "coverage": self.coverage,
            "collisions": self.collisions,
        }
        return pack(self.KIND, body)

    @classmethod
    def from_bytes(cls, payload: bytes) -> TruthMsg:
        """Decode and validate."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        raw_pos = d.get("positions")
        if not isinstance(raw_pos, dict) or len(raw_pos) > MAX_ROBOTS:
            raise DecodeError(f"{k}.positions: expected a map of at most {MAX_ROBOTS} robots")
        positions: dict[int, tuple[float, float]] = {}
        for rid, xy in raw_pos.items():
            rid = int(rid) if isinstance(rid, str) and rid.isascii() and rid.isdigit() and len(rid) <= 6 else rid
            item = {"id": rid, "x": xy[0] if isinstance(xy, list) and len(xy) == 2 else None}
            item["y"] = xy[1] if item["x"] is not None else None
            i = get_int(f"{k}.positions", item, "id", 0, MAX_ROBOTS - 1)
            positions[i] = (get_float(f"{k}.positions[{i}]", item, "x"), get_float(f"{k}.positions[{i}]", item, "y"))
        raw_edges = d.get("true_edges")
        if not isinstance(raw_edges, list) or len(raw_edges) > MAX_ROBOTS * MAX_ROBOTS // 2:
            raise DecodeError(f"{k}.true_edges: expected a list of pairs")
        edges = []
        for n, e in enumerate(raw_edges):
            if not (isinstance(e, list) and len(e) == 2 and all(type(v) is int and v in positions for v in e)):
                raise DecodeError(f"{k}.true_edges[{n}]: expected a pair of known robot ids, got {e!r}")
            edges.append((int(e[0]), int(e[1])))
        return cls(
            get_int(k, d, "tick", 0, MAX_TICK),
            get_float(k, d, "t_s", 0.0),
            positions,
            tuple(edges),
            get_bool(k, d, "true_connected"),
            get_float(k, d, "true_lambda2", 0.0),
            get_float(k, d, "coverage", 0.0, 1.0),
            get_int(k, d, "collisions", 0),
        )
