"""Messages between robots and from operators: state, estimator rounds, goals, telemetry.

Same conventions as ``realm_swarm.messages``: frozen dataclasses, msgpack with a schema
version, decoders that validate and raise ``DecodeError`` naming the field. A goal also
arrives as JSON text from any Zenoh client; ``Goal.parse`` tells the two apart by content.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from realm_swarm.estimator import EstimatorVars, Terms
from realm_swarm.messages import MAX_ROBOTS, MAX_TICK
from realm_swarm.visibility import VisibleRegion
from realm_swarm.wire import DecodeError, field_map, get_bool, get_float, get_int, get_str, pack, unpack

Role = Literal["leader", "follower"]
MAX_REGION_BYTES = 256 * 1024


@dataclass(frozen=True)
class State:
    """What robot ``robot_id`` tells its one-hop neighbours each control tick."""

    KIND: ClassVar[str] = "state"
    robot_id: int
    tick: int
    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    region: bytes = field(repr=False)
    """``VisibleRegion.to_bytes()`` of the robot's own scan (body frame)."""
    gamma: float
    """gamma_i: product of the robot's collision weights, in [0, 1]."""
    role: Role
    goal_dist_m: float
    """Distance to its goal [m]; -1 when it has none (role election)."""
    lambda2_est: float
    trusted: bool

    def to_bytes(self) -> bytes:
        """Encode."""
        return pack(self.KIND, field_map(self))

    def visible_region(self) -> VisibleRegion:
        """Decode the region (raises ``DecodeError`` if it is malformed)."""
        try:
            return VisibleRegion.from_bytes(self.region)
        except (ValueError, TypeError, KeyError) as exc:
            raise DecodeError(f"state.region: {exc}") from None

    @classmethod
    def from_bytes(cls, payload: bytes) -> State:
        """Decode and validate (the region is checked by decoding it once)."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        region = d.get("region")
        if not isinstance(region, bytes) or len(region) > MAX_REGION_BYTES:
            raise DecodeError(f"{k}.region: expected at most {MAX_REGION_BYTES} bytes")
        role = get_str(k, d, "role", 16)
        if role not in ("leader", "follower"):
            raise DecodeError(f"{k}.role: {role!r} is not 'leader' or 'follower'")
        msg = cls(
            get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1),
            get_int(k, d, "tick", 0, MAX_TICK),
            get_float(k, d, "t_s", 0.0),
            get_float(k, d, "x_m", -1e6, 1e6),
            get_float(k, d, "y_m", -1e6, 1e6),
            get_float(k, d, "yaw_rad", -100.0, 100.0),
            region,
            get_float(k, d, "gamma", 0.0, 1.0),
            role,  # type: ignore[arg-type]
            get_float(k, d, "goal_dist_m", -1.0, 1e7),
            get_float(k, d, "lambda2_est", 0.0, 1e6),
            get_bool(k, d, "trusted"),
        )
        msg.visible_region()
        return msg


@dataclass(frozen=True)
class Est:
    """One estimator round of robot ``vars.robot_id``."""

    KIND: ClassVar[str] = "est"
    vars: EstimatorVars

    def to_bytes(self) -> bytes:
        """Encode (the table as [id, x, x^2, x L x, (L x)^2, degree] rows)."""
        v = self.vars
        rows = [[rid, *terms] for rid, terms in sorted(v.table.items())]
        return pack(self.KIND, {"robot_id": v.robot_id, "epoch": v.epoch, "round": v.round, "x": v.x, "table": rows})

    @classmethod
    def from_bytes(cls, payload: bytes) -> Est:
        """Decode and validate."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        rows = d.get("table")
        if not isinstance(rows, list) or len(rows) > MAX_ROBOTS:
            raise DecodeError(f"{k}.table: expected a list of at most {MAX_ROBOTS} rows")
        table: dict[int, Terms] = {}
        for n, row in enumerate(rows):
            if not isinstance(row, list) or len(row) != 6:
                raise DecodeError(f"{k}.table[{n}]: expected [id, x, x2, xlx, lx2, degree]")
            item = dict(zip(("id", "x", "x2", "xlx", "lx2", "degree"), row, strict=True))
            where = f"{k}.table[{n}]"
            rid = get_int(where, item, "id", 0, MAX_ROBOTS - 1)
            table[rid] = (
                get_float(where, item, "x", -1e150, 1e150),
                get_float(where, item, "x2", 0.0, 1e300),
                get_float(where, item, "xlx", -1e300, 1e300),
                get_float(where, item, "lx2", 0.0, 1e300),
                get_float(where, item, "degree", 0.0, float(MAX_ROBOTS)),
            )
        return cls(
            EstimatorVars(
                get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1),
                get_int(k, d, "epoch", 0, 2**62),
                get_int(k, d, "round", 0, 2**62),
                get_float(k, d, "x", -1e150, 1e150),
                table,
            )
        )


@dataclass(frozen=True)
class Goal:
    """A goal position [m; world] to hold for ``hold_s`` seconds once reached."""

    KIND: ClassVar[str] = "goal"
    x_m: float
    y_m: float
    hold_s: float = 0.0

    def to_bytes(self) -> bytes:
        """Encode as msgpack."""
        return pack(self.KIND, {"x_m": self.x_m, "y_m": self.y_m, "hold_s": self.hold_s})

    def to_json(self) -> bytes:
        """The JSON form any Zenoh client can send."""
        return json.dumps({"x": self.x_m, "y": self.y_m, "hold_s": self.hold_s}).encode()

    @classmethod
    def parse(cls, payload: bytes) -> Goal:
        """Decode JSON text (``{"x": 3, "y": -1.5, "hold_s": 5}``) or msgpack, told apart by content."""
        if not isinstance(payload, bytes | bytearray) or len(payload) > 4096:
            raise DecodeError("goal: payload must be at most 4096 bytes")
        text = bytes(payload).lstrip()
        if text.startswith(b"{"):
            try:
                data = json.loads(text.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise DecodeError(f"goal: not valid JSON ({exc})") from None
            if not isinstance(data, dict):
                raise DecodeError("goal: JSON must be an object")
            unknown = set(data) - {"x", "y", "hold_s"}
            if unknown:
                raise DecodeError(f"goal: unknown field(s) {sorted(unknown)}; expected x, y, hold_s")
            return cls(
                get_float("goal", data, "x", -1e6, 1e6),
                get_float("goal", data, "y", -1e6, 1e6),
                get_float("goal", {"hold_s": data.get("hold_s", 0.0)}, "hold_s", 0.0, 1e6),
            )
        d = unpack(cls.KIND, bytes(payload))
        return cls(
            get_float(cls.KIND, d, "x_m", -1e6, 1e6),
            get_float(cls.KIND, d, "y_m", -1e6, 1e6),
            get_float(cls.KIND, d, "hold_s", 0.0, 1e6),
        )


@dataclass(frozen=True)
class Telemetry:
    """Per-tick numbers of one robot, for monitors and the run directory."""

    KIND: ClassVar[str] = "telemetry"
    robot_id: int
    tick: int
    t_s: float
    lambda2_est: float
    v2: float
    trusted: bool
    row: dict[int, float]
    """A_ij for each neighbour j."""
    beta: dict[int, float]
    """beta_ij (LoS factor) for each neighbour j, for judging false edges."""
    uc_norm: float
    un_norm: float
    step_ms: float
    role: Role
    invalid_messages: int
    bytes_sent: int
    goals_reached: int = 0
    goals_total: int = 0

    def to_bytes(self) -> bytes:
        """Encode."""
        body: dict[str, Any] = field_map(self)
        body["row"] = {str(j): float(a) for j, a in self.row.items()}
        body["beta"] = {str(j): float(b) for j, b in self.beta.items()}
        return pack(self.KIND, body)

    @classmethod
    def from_bytes(cls, payload: bytes) -> Telemetry:
        """Decode and validate."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        maps = {}
        for name in ("row", "beta"):
            raw = d.get(name)
            if not isinstance(raw, dict) or len(raw) > MAX_ROBOTS:
                raise DecodeError(f"{k}.{name}: expected a map of at most {MAX_ROBOTS} entries")
            out: dict[int, float] = {}
            for key, value in raw.items():
                if not (isinstance(key, str) and key.isascii() and key.isdigit() and int(key) < MAX_ROBOTS):
                    raise DecodeError(f"{k}.{name}: key {key!r} is not a robot id")
                if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
                    raise DecodeError(f"{k}.{name}[{key}]: expected a finite number")
                out[int(key)] = float(value)
            maps[name] = out
        role = get_str(k, d, "role", 16)
        if role not in ("leader", "follower"):
            raise DecodeError(f"{k}.role: {role!r} is not 'leader' or 'follower'")
        return cls(
            get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1),
            get_int(k, d, "tick", 0, MAX_TICK),
            get_float(k, d, "t_s", 0.0),
            get_float(k, d, "lambda2_est", 0.0, 1e6),
            get_float(k, d, "v2", -1.0 - 1e-9, 1.0 + 1e-9),
            get_bool(k, d, "trusted"),
            maps["row"],
            maps["beta"],
            get_float(k, d, "uc_norm", 0.0, 1e6),
            get_float(k, d, "un_norm", 0.0, 1e6),
            get_float(k, d, "step_ms", 0.0, 1e7),
            role,  # type: ignore[arg-type]
            get_int(k, d, "invalid_messages", 0),
            get_int(k, d, "bytes_sent", 0),
            get_int(k, d, "goals_reached", 0, 1_000_000),
            get_int(k, d, "goals_total", 0, 1_000_000),
        )
