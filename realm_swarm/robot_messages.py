"""Messages between robots and from operators: state, estimator rounds, goals, telemetry.

Same conventions as ``realm_swarm.messages``: frozen dataclasses, msgpack with a schema
version, decoders that validate and raise ``DecodeError`` naming the field. A goal also
arrives as JSON text from any Zenoh client; ``Goal.parse`` tells the two apart by content.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Literal

import numpy as np

from realm_swarm.est_wire import vars_from_wire, vars_to_wire
from realm_swarm.estimator import EstimatorVars
from realm_swarm.mapping import CHUNK
from realm_swarm.messages import MAX_ROBOTS, MAX_TICK
from realm_swarm.team import Record, parse_records
from realm_swarm.visibility import VisibleRegion
from realm_swarm.wire import DecodeError, field_map, get_bool, get_float, get_int, get_str, pack, unpack

Role = Literal["leader", "follower"]
MAX_REGION_BYTES = 256 * 1024



MAX_DECODED_REGIONS = 64
"""Regions kept decoded by their wire bytes (``State.visible_region``)."""
_DECODED_REGIONS: dict[bytes, VisibleRegion] = {}
"""A robot standing still with the same scan sends the same region bytes tick after tick (61 % of
the regions sent in the 16-robot office demo, measured), and a region is immutable: decoded once."""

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
    est: EstimatorVars | None = None
    """The estimator variables for the next round (pipelined exchange), or None."""
    hops: int = -1
    """Hops to the leader along the tree (0: the leader; -1: no route known)."""
    route_cost: float = -1.0
    """Cost of the route to the leader, sum of squared edge lengths [m^2] (-1: none)."""
    parent: int = -1
    """The neighbour this robot follows toward the leader (-1: none)."""
    trail_seq: int = 0
    """Sequence number of the first trail point."""
    trail: bytes = field(default=b"", repr=False)
    """Recent path [m; world] as float32 (K, 2), oldest first."""
    team: bytes = field(default=b"", repr=False)
    """The robot's flooded team table (``realm_swarm.team``: every robot's newest record)."""
    pull: int = -1
    """realm: the child whose edge stopped this robot's last step (it should close up), -1: none."""

    def team_records(self) -> list[Record]:
        """The team table's records (parsed once: on decode, or on first use)."""
        cached = self.__dict__.get("_team")
        if cached is None:
            cached = parse_records(self.team, MAX_ROBOTS - 1)
            object.__setattr__(self, "_team", cached)
        return cached

    def trail_points(self) -> np.ndarray:
        """The trail as (K, 2) float64."""
        return np.frombuffer(self.trail, dtype="<f4").astype(np.float64).reshape(-1, 2)

    def to_bytes(self) -> bytes:
        """Encode."""
        d = field_map(self)
        d["est"] = None if self.est is None else vars_to_wire(self.est)
        return pack(self.KIND, d)

    def visible_region(self) -> VisibleRegion:
        """The decoded region (raises ``DecodeError`` if it is malformed); decoded once per message."""
        cached = self.__dict__.get("_region")
        if cached is not None:
            return cached  # type: ignore[no-any-return]
        region = _DECODED_REGIONS.get(self.region)
        if region is None:
            try:
                region = VisibleRegion.from_bytes(self.region)
            except (ValueError, TypeError, KeyError) as exc:
                raise DecodeError(f"state.region: {exc}") from None
            if len(_DECODED_REGIONS) >= MAX_DECODED_REGIONS:
                _DECODED_REGIONS.clear()
            _DECODED_REGIONS[self.region] = region
        object.__setattr__(self, "_region", region)
        return region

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
        team, records = _team_table(k, d.get("team", b""))
        scalars = _state_scalars(d)
        if scalars is None:  # something is not what a well-formed sender puts there: the getters say what
            scalars = (
                get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1), get_int(k, d, "tick", 0, MAX_TICK),
                get_float(k, d, "t_s", 0.0), get_float(k, d, "x_m", -1e6, 1e6), get_float(k, d, "y_m", -1e6, 1e6),
                get_float(k, d, "yaw_rad", -100.0, 100.0), get_float(k, d, "gamma", 0.0, 1.0),
                get_float(k, d, "goal_dist_m", -1.0, 1e7), get_float(k, d, "lambda2_est", 0.0, 1e6),
                get_bool(k, d, "trusted"), get_int(k, d, "hops", -1, MAX_ROBOTS),
                get_float(k, d, "route_cost", -1.0, 1e9),
                get_int(k, d, "parent", -1, MAX_ROBOTS - 1), get_int(k, d, "trail_seq", 0, 2**62),
                get_int(k, d, "pull", -1, MAX_ROBOTS - 1),
            )
        robot_id, tick, t_s, x_m, y_m, yaw, gamma, goal_dist, lam, trusted, hops, route, parent, seq, pull = scalars
        est = None if d.get("est") is None else vars_from_wire(f"{k}.est", d["est"])
        # Every field set at once, as the constructor would (its 20 frozen setattrs cost 4 us a state;
        # ``_STATE_FIELDS`` is the class's own field list, in order).
        msg = object.__new__(cls)
        msg.__dict__.update(zip(_STATE_FIELDS, (
            robot_id, tick, t_s, x_m, y_m, yaw, region, gamma, role, goal_dist, lam, trusted, est, hops, route,
            parent, seq, _trail_bytes(k, d.get("trail")), team, pull), strict=True))
        msg.__dict__["_team"] = records
        if msg.est is not None and msg.est.robot_id != msg.robot_id:
            raise DecodeError(f"{k}.est.robot_id: {msg.est.robot_id} in robot {msg.robot_id}'s state")
        msg.visible_region()
        return msg


_STATE_FIELDS = tuple(f.name for f in fields(State))


def _state_scalars(d: dict[str, Any]) -> tuple[Any, ...] | None:
    """A state's 15 scalar fields when each has the type and range a well-formed sender gives it, else None.

    One combined test per field (NaN and inf fail the ranges) instead of 15 getter calls:
    every linked neighbour's state is decoded every tick (up to 15 at 16 robots). Anything else
    (an int where a float belongs, a bad value) goes through the getters, which convert or raise.
    """
    g = d.get
    robot_id, tick, hops, parent = g("robot_id"), g("tick"), g("hops"), g("parent")
    seq, pull = g("trail_seq"), g("pull")
    t_s, x, y, yaw, gamma = g("t_s"), g("x_m"), g("y_m"), g("yaw_rad"), g("gamma")
    goal_dist, lam, route, trusted = g("goal_dist_m"), g("lambda2_est"), g("route_cost"), g("trusted")
    if (type(robot_id) is int and 0 <= robot_id < MAX_ROBOTS and type(tick) is int and 0 <= tick <= MAX_TICK
            and type(hops) is int and -1 <= hops <= MAX_ROBOTS and type(parent) is int and -1 <= parent < MAX_ROBOTS
            and type(seq) is int and 0 <= seq <= 2**62 and type(pull) is int and -1 <= pull < MAX_ROBOTS
            and type(t_s) is float and 0.0 <= t_s < math.inf and type(x) is float and -1e6 <= x <= 1e6
            and type(y) is float and -1e6 <= y <= 1e6 and type(yaw) is float and -100.0 <= yaw <= 100.0
            and type(gamma) is float and 0.0 <= gamma <= 1.0 and type(goal_dist) is float and -1.0 <= goal_dist <= 1e7
            and type(lam) is float and 0.0 <= lam <= 1e6 and type(route) is float and -1.0 <= route <= 1e9
            and type(trusted) is bool):
        return robot_id, tick, t_s, x, y, yaw, gamma, goal_dist, lam, trusted, hops, route, parent, seq, pull
    return None


MAX_TRAIL_POINTS = 256


def _trail_bytes(k: str, raw: Any) -> bytes:
    if not isinstance(raw, bytes) or len(raw) % 8 or len(raw) > 8 * MAX_TRAIL_POINTS:
        raise DecodeError(f"{k}.trail: expected float32 (K, 2) with K <= {MAX_TRAIL_POINTS}")
    if raw:
        # Struct and min/max: numpy's per-call overhead was most of this check for a few points.
        pts = struct.unpack(f"<{len(raw) // 4}f", raw)
        if not (math.isfinite(sum(pts)) and -1e6 <= min(pts) and max(pts) <= 1e6):
            raise DecodeError(f"{k}.trail: points must be finite and within 1e6 m")
    return raw


def _team_table(k: str, raw: Any) -> tuple[bytes, list[Record]]:
    """The packed team table and its records (parsed once, here)."""
    try:
        records = parse_records(raw, MAX_ROBOTS - 1)
    except ValueError as exc:
        raise DecodeError(f"{k}.team: {exc}") from None
    return bytes(raw), records


@dataclass(frozen=True)
class MapDelta:
    """Map chunks robot ``robot_id`` sends on: (layer owner, chunk row, chunk col, version) + data.

    ``data`` is the zlib-compressed concatenation of the chunks' int16 log-odds
    (``CHUNK`` x ``CHUNK`` each, row-major, little-endian).
    """

    KIND: ClassVar[str] = "map"
    robot_id: int
    tick: int
    chunks: list[tuple[int, int, int, int]]
    data: bytes = field(repr=False)

    @classmethod
    def build(cls, robot_id: int, tick: int, items: list[tuple[int, int, int, int, bytes]]) -> MapDelta:
        """From ``OccupancyMap.take_pending`` output."""
        raw = b"".join(d for *_, d in items)
        msg = cls(robot_id, tick, [(o, r, c, v) for o, r, c, v, _ in items], zlib.compress(raw, 6))
        object.__setattr__(msg, "_raw", raw)
        return msg

    def to_bytes(self) -> bytes:
        """Encode."""
        ids = np.array(self.chunks, dtype="<i8").reshape(-1, 4)
        return pack(self.KIND, {"robot_id": self.robot_id, "tick": self.tick, "chunks": ids.tobytes(),
                                "data": self.data})

    def blocks(
        self, wanted: Callable[[int, int, int, int], bool] | None = None
    ) -> list[tuple[int, int, int, int, bytes]]:
        """(owner, chunk row, chunk col, version, int16 bytes) per chunk (only those ``wanted`` says yes to)."""
        size = CHUNK * CHUNK * 2
        raw = self.__dict__["_raw"]
        return [(o, r, c, v, raw[k * size:(k + 1) * size]) for k, (o, r, c, v) in enumerate(self.chunks)
                if wanted is None or wanted(o, r, c, v)]

    @classmethod
    def peek(cls, payload: bytes) -> tuple[int, list[tuple[int, int, int, int]]]:
        """The sender and the (owner, chunk row, chunk col, version) list, validated; data not decompressed.

        Chunks are relayed hop by hop, so most of those a robot hears it already holds
        (measured, 16 robots: 88 % of the chunks received, and every chunk of 49 % of the
        deltas): the receiver decompresses a delta only if it brings news.
        """
        d = unpack(cls.KIND, payload)
        return get_int(cls.KIND, d, "robot_id", 0, MAX_ROBOTS - 1), _chunk_ids(d)

    @classmethod
    def from_bytes(cls, payload: bytes) -> MapDelta:
        """Decode and validate (decompression is bounded by the declared chunk count)."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        chunks = _chunk_ids(d)
        data = d.get("data")
        if not isinstance(data, bytes):
            raise DecodeError(f"{k}.data: expected bytes")
        size = len(chunks) * CHUNK * CHUNK * 2
        inflate = zlib.decompressobj()
        try:
            raw = inflate.decompress(data, size + 1)
        except zlib.error as exc:
            raise DecodeError(f"{k}.data: not zlib data ({exc})") from None
        if len(raw) != size or inflate.unconsumed_tail:
            raise DecodeError(f"{k}.data: {len(raw)} bytes of chunks, expected {size}")
        msg = cls(get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1), get_int(k, d, "tick", 0, MAX_TICK), chunks, data)
        object.__setattr__(msg, "_raw", raw)
        return msg


MAX_MAP_CHUNKS = 4096


def _chunk_ids(d: dict[str, Any]) -> list[tuple[int, int, int, int]]:
    """A map delta's packed (owner, chunk row, chunk col, version) int64 rows, checked."""
    k, raw_ids = MapDelta.KIND, d.get("chunks")
    if not isinstance(raw_ids, bytes) or len(raw_ids) % 32 or len(raw_ids) > 32 * MAX_MAP_CHUNKS:
        raise DecodeError(f"{k}.chunks: expected at most {MAX_MAP_CHUNKS} int64 (owner, row, col, version)")
    rows = [tuple(row) for row in np.frombuffer(raw_ids, dtype="<i8").reshape(-1, 4).tolist()]
    # Checked in Python: for the few chunks of a delta, numpy's per-call overhead was most of it.
    for owner, row, col, version in rows:
        if not (0 <= owner < MAX_ROBOTS and 0 <= row < 1 << 20 and 0 <= col < 1 << 20 and version >= 0):
            raise DecodeError(f"{k}.chunks: owner, row, col out of range")
    return rows


@dataclass(frozen=True)
class Est:
    """One estimator round of robot ``vars.robot_id``."""

    KIND: ClassVar[str] = "est"
    vars: EstimatorVars

    def to_bytes(self) -> bytes:
        """Encode."""
        return pack(self.KIND, vars_to_wire(self.vars))

    @classmethod
    def from_bytes(cls, payload: bytes) -> Est:
        """Decode and validate."""
        return cls(vars_from_wire(cls.KIND, unpack(cls.KIND, payload)))


MAX_GOAL_SEQ = 2**62
"""Largest goal sequence number (``realm goal`` sends the wall clock in ns: ~1.8e18 in 2026)."""


@dataclass(frozen=True)
class Goal:
    """A goal position [m; world] to hold for ``hold_s`` seconds once reached.

    ``seq``: optional, increasing with every goal its sender sends (``realm goal`` uses the wall
    clock in ns). A robot refuses a goal whose ``seq`` is below the highest it has taken (a
    replayed or overtaken old goal); the same ``seq`` again is answered as a duplicate and not
    queued twice (a client's retry). A goal without ``seq`` (plain JSON from any Zenoh client)
    is taken as before, and cannot be told from its replay.
    """

    KIND: ClassVar[str] = "goal"
    x_m: float
    y_m: float
    hold_s: float = 0.0
    seq: int | None = None

    def to_bytes(self) -> bytes:
        """Encode as msgpack (``seq`` only when set)."""
        body: dict[str, Any] = {"x_m": self.x_m, "y_m": self.y_m, "hold_s": self.hold_s}
        if self.seq is not None:
            body["seq"] = self.seq
        return pack(self.KIND, body)

    def to_json(self) -> bytes:
        """The JSON form any Zenoh client can send (``seq`` only when set)."""
        body: dict[str, Any] = {"x": self.x_m, "y": self.y_m, "hold_s": self.hold_s}
        if self.seq is not None:
            body["seq"] = self.seq
        return json.dumps(body).encode()

    @classmethod
    def parse(cls, payload: bytes) -> Goal:
        """Decode JSON text or msgpack, told apart by content.

        JSON: ``{"x": 3, "y": -1.5, "hold_s": 5, "seq": 17}``, ``hold_s`` and ``seq`` optional.
        """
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
            unknown = set(data) - {"x", "y", "hold_s", "seq"}
            if unknown:
                raise DecodeError(f"goal: unknown field(s) {sorted(unknown)}; expected x, y, hold_s, seq")
            return cls(
                get_float("goal", data, "x", -1e6, 1e6),
                get_float("goal", data, "y", -1e6, 1e6),
                get_float("goal", {"hold_s": data.get("hold_s", 0.0)}, "hold_s", 0.0, 1e6),
                _goal_seq(data),
            )
        d = unpack(cls.KIND, bytes(payload))
        return cls(
            get_float(cls.KIND, d, "x_m", -1e6, 1e6),
            get_float(cls.KIND, d, "y_m", -1e6, 1e6),
            get_float(cls.KIND, d, "hold_s", 0.0, 1e6),
            _goal_seq(d),
        )


def _goal_seq(d: dict[str, Any]) -> int | None:
    """The optional sequence number: absent or null -> None, else an integer in [0, MAX_GOAL_SEQ]."""
    if d.get("seq") is None:
        return None
    return get_int("goal", d, "seq", 0, MAX_GOAL_SEQ)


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
    goals_left: int = 0
    """Goals not yet reached and held (0: the robot's task list is done)."""
    guard_cuts: int = 0
    """realm controller: ticks so far in which the step guard cut the wanted step."""
    explore: str = "off"
    """Exploration: ``off``, ``exploring`` or ``done`` (the robot's map has no reachable frontier)."""
    goals_unreachable: int = 0
    """Goals dropped because the map shows them walled off."""
    failsafe_holds: int = 0
    """MAVLink vehicle: times so far the adapter switched to holding (link lost, stall, stale data)."""
    link_losses: int = 0
    """MAVLink vehicle: times so far the vehicle's HEARTBEAT stopped for ``mavlink.link_timeout_s``."""
    holding: bool = False
    """MAVLink vehicle: the adapter is holding (zero velocity) instead of flying the command."""
    replayed: int = 0
    """Neighbour states dropped so far as replays, duplicates or overtaken by a newer one."""
    peer_age_s: dict[int, float] = field(default_factory=dict)
    """Age [s, sim time] of each neighbour state the tick's command could use (at most ``agent.stale_s``)."""
    blind_holds: int = 0
    """Ticks so far the robot held still because a teammate gone silent could be in its way."""
    body_holds: int = 0
    """Ticks so far the robot's step was cut because it closed in on a robot its own scan sees."""

    def to_bytes(self) -> bytes:
        """Encode."""
        body: dict[str, Any] = field_map(self)
        body["row"] = {str(j): float(a) for j, a in self.row.items()}
        body["beta"] = {str(j): float(b) for j, b in self.beta.items()}
        body["peer_age_s"] = {str(j): float(a) for j, a in self.peer_age_s.items()}
        return pack(self.KIND, body)

    @classmethod
    def from_bytes(cls, payload: bytes) -> Telemetry:
        """Decode and validate."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        maps = {}
        for name in ("row", "beta", "peer_age_s"):
            raw = d.get(name, {}) if name == "peer_age_s" else d.get(name)  # peer_age_s: optional (newer)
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
            get_int(k, d, "goals_left", 0, 1_000_000),
            get_int(k, d, "guard_cuts", 0),
            _explore(k, d),
            get_int(k, d, "goals_unreachable", 0, 1_000_000),
            # Added with the MAVLink adapter: optional, so older senders still decode.
            get_int(k, d, "failsafe_holds", 0) if "failsafe_holds" in d else 0,
            get_int(k, d, "link_losses", 0) if "link_losses" in d else 0,
            get_bool(k, d, "holding") if "holding" in d else False,
            # Added with fault injection: optional too.
            get_int(k, d, "replayed", 0) if "replayed" in d else 0,
            _ages(k, maps["peer_age_s"]),
            get_int(k, d, "blind_holds", 0) if "blind_holds" in d else 0,
            get_int(k, d, "body_holds", 0) if "body_holds" in d else 0,
        )


def _ages(k: str, ages: dict[int, float]) -> dict[int, float]:
    if any(not 0.0 <= a <= 1e9 for a in ages.values()):
        raise DecodeError(f"{k}.peer_age_s: ages must be in [0, 1e9] s")
    return ages


def _explore(k: str, d: dict[str, Any]) -> str:
    value = get_str(k, d, "explore", 16)
    if value not in ("off", "exploring", "done"):
        raise DecodeError(f"{k}.explore: {value!r} is not 'off', 'exploring' or 'done'")
    return value
