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
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from realm_swarm.estimator import MAX_RESULTS, EstimatorVars, PeriodResult, Terms
from realm_swarm.mapping import CHUNK
from realm_swarm.messages import MAX_ROBOTS, MAX_TICK
from realm_swarm.team import Record, parse_records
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
        d["est"] = None if self.est is None else _vars_dict(self.est)
        return pack(self.KIND, d)

    def visible_region(self) -> VisibleRegion:
        """The decoded region (raises ``DecodeError`` if it is malformed); decoded once per message."""
        cached = self.__dict__.get("_region")
        if cached is not None:
            return cached  # type: ignore[no-any-return]
        try:
            region = VisibleRegion.from_bytes(self.region)
        except (ValueError, TypeError, KeyError) as exc:
            raise DecodeError(f"state.region: {exc}") from None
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
            None if d.get("est") is None else _parse_vars(f"{k}.est", d["est"]),
            get_int(k, d, "hops", -1, MAX_ROBOTS),
            get_float(k, d, "route_cost", -1.0, 1e9),
            get_int(k, d, "parent", -1, MAX_ROBOTS - 1),
            get_int(k, d, "trail_seq", 0, 2**62),
            _trail_bytes(k, d.get("trail")),
            team,
            get_int(k, d, "pull", -1, MAX_ROBOTS - 1),
        )
        object.__setattr__(msg, "_team", records)
        if msg.est is not None and msg.est.robot_id != msg.robot_id:
            raise DecodeError(f"{k}.est.robot_id: {msg.est.robot_id} in robot {msg.robot_id}'s state")
        msg.visible_region()
        return msg


def _vars_dict(v: EstimatorVars) -> dict[str, Any]:
    """Wire form of estimator variables: the table as uint16 ids and float64 (K, 5) terms."""
    ids = sorted(v.table)
    terms = [x for i in ids for x in v.table[i]]
    out: dict[str, Any] = {
        "robot_id": v.robot_id, "epoch": v.epoch, "round": v.round, "x": v.x,
        "table_ids": struct.pack(f"<{len(ids)}H", *ids), "table_terms": struct.pack(f"<{len(terms)}d", *terms),
        "row": None, "gen": v.gen, "table_period": v.table_period, "table_gen": v.table_gen,
        "results": b"".join(struct.pack(_RESULT_FORMAT, r.period, r.base_gen, r.mean, r.max_dev, r.norm2, r.lambda2,
                                        r.residual, r.top_degree, r.min_degree) for r in v.results),
    }
    if v.row is not None:
        row_ids = sorted(v.row)
        out["row"] = [struct.pack(f"<{len(row_ids)}H", *row_ids),
                      struct.pack(f"<{len(row_ids)}d", *(v.row[j] for j in row_ids))]
    return out


_RESULT_FORMAT = "<2q7d"
"""One period result on the wire: period, base generation, mean, max |x - mean|, |x - mean|^2, lambda2,
residual (+inf: collapsed), top and least weighted degree."""
_RESULT_SIZE = struct.calcsize(_RESULT_FORMAT)


_PARSED_CACHE = 256
"""Distinct packed results / weight rows a decoder remembers (``_parse_results``, ``_parse_row``)."""
_results_seen: dict[bytes, tuple[PeriodResult, ...]] = {}
_rows_seen: dict[tuple[bytes, bytes], dict[int, float]] = {}


def _remember(cache: dict[Any, Any], raw: Any, value: Any) -> None:
    if len(cache) >= _PARSED_CACHE:
        cache.clear()
    cache[raw] = value


def _parse_results(k: str, raw: Any) -> tuple[PeriodResult, ...]:
    """Flooded period results: at most ``MAX_RESULTS``, each checked field by field.

    The same packed results reach a robot from every neighbour, round after round (they are
    flooded): bytes already validated are answered from a small cache (the parse is pure).
    """
    if raw is None:
        return ()
    if isinstance(raw, bytes) and (hit := _results_seen.get(raw)) is not None:
        return hit
    if not isinstance(raw, bytes) or len(raw) % _RESULT_SIZE or len(raw) > MAX_RESULTS * _RESULT_SIZE:
        raise DecodeError(f"{k}.results: expected at most {MAX_RESULTS} packed results of {_RESULT_SIZE} bytes")
    out = []
    for period, base, mean, dev, norm2, lam, residual, degree, least in struct.iter_unpack(_RESULT_FORMAT, raw):
        ok = (0 <= period <= 2**62 and -1 <= base < period and abs(mean) <= 1e150 and 0.0 <= dev <= 1e150
              and 0.0 <= norm2 <= 1e300 and 0.0 <= lam <= 1e6 and residual >= 0.0
              and 0.0 <= least <= degree <= MAX_ROBOTS)
        if not ok:  # NaN fails every comparison
            raise DecodeError(f"{k}.results: a field is NaN, infinite or out of range (period {period})")
        out.append(PeriodResult(period, base, mean, dev, norm2, lam, residual, degree, least))
    if len({r.period for r in out}) != len(out):
        raise DecodeError(f"{k}.results: periods must be distinct")
    parsed = tuple(out)
    _remember(_results_seen, raw, parsed)
    return parsed


_TERM_BOUNDS = ((-1e150, 1e150), (0.0, 1e300), (-1e300, 1e300), (0.0, 1e300), (0.0, float(MAX_ROBOTS)))
"""Allowed range of each table term: x, x^2, x L x, (L x)^2, weighted degree."""


def _parse_vars(k: str, d: Any) -> EstimatorVars:
    """Validate the wire form of estimator variables (``k`` names the field in errors).

    Tables hold a few dozen numbers, so the checks run on Python tuples: numpy's per-call
    overhead made this decoder the largest part of a control step (42 decodes per tick).
    """
    if not isinstance(d, dict):
        raise DecodeError(f"{k}: expected a map")
    raw_ids, raw_terms = d.get("table_ids"), d.get("table_terms")
    if not isinstance(raw_ids, bytes) or len(raw_ids) % 2 or len(raw_ids) > 2 * MAX_ROBOTS:
        raise DecodeError(f"{k}.table_ids: expected at most {MAX_ROBOTS} uint16 ids")
    n = len(raw_ids) // 2
    if not isinstance(raw_terms, bytes) or len(raw_terms) != 40 * n:
        raise DecodeError(f"{k}.table_terms: expected {n} rows of 5 float64")
    ids = _distinct_ids(f"{k}.table_ids", raw_ids)
    flat = struct.unpack(f"<{5 * n}d", raw_terms)
    # A NaN or inf term makes the sum non-finite (terms in range cannot overflow it), and with
    # the sum finite, min and max of each column decide the ranges (NaN would confuse them).
    if n and not _terms_in_range(flat):
        if not all(map(math.isfinite, flat)):
            raise DecodeError(f"{k}.table_terms: contains NaN or inf")
        raise DecodeError(
            f"{k}.table_terms: a term is outside its range (x^2, (L x)^2 >= 0; degree <= {MAX_ROBOTS})")
    table: dict[int, Terms] = {i: flat[5 * r:5 * r + 5] for r, i in enumerate(ids)}
    return EstimatorVars(
        get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1),
        get_int(k, d, "epoch", 0, 2**62),
        get_int(k, d, "round", 0, 2**62),
        get_float(k, d, "x", -1e150, 1e150),
        table,
        _parse_row(k, d.get("row")),
        _optional_int(k, d, "gen"),
        _optional_int(k, d, "table_period"),
        _optional_int(k, d, "table_gen"),
        _parse_results(k, d.get("results")),
    )


def _terms_in_range(flat: tuple[float, ...]) -> bool:
    """Whether every term of a flat (K, 5) table is finite and within ``_TERM_BOUNDS`` (K >= 1).

    A NaN or inf term makes the sum non-finite (terms in range cannot overflow it); with the
    sum finite, each column's min and max decide (NaN would confuse them). Unrolled: this runs
    for every estimator round from every neighbour.
    """
    if not math.isfinite(sum(flat)):
        return False
    x, x2, xlx, lx2, degree = flat[0::5], flat[1::5], flat[2::5], flat[3::5], flat[4::5]
    return (-1e150 <= min(x) and max(x) <= 1e150 and 0.0 <= min(x2) and max(x2) <= 1e300
            and -1e300 <= min(xlx) and max(xlx) <= 1e300 and 0.0 <= min(lx2) and max(lx2) <= 1e300
            and 0.0 <= min(degree) and max(degree) <= _TERM_BOUNDS[4][1])


def _optional_int(k: str, d: dict[str, Any], name: str) -> int:
    """An integer field in [-1, 2^62] that may be absent (-1: none)."""
    value = d.get(name, -1)
    if type(value) is int and -1 <= value <= 2**62:
        return value
    return get_int(k, {name: value}, name, -1, 2**62)  # raises, naming what is wrong


def _distinct_ids(k: str, raw: bytes) -> tuple[int, ...]:
    """Little-endian uint16 robot ids, each below ``MAX_ROBOTS`` and none repeated."""
    ids: tuple[int, ...] = struct.unpack(f"<{len(raw) // 2}H", raw)
    if (ids and max(ids) >= MAX_ROBOTS) or len(set(ids)) != len(ids):
        raise DecodeError(f"{k}: ids must be distinct and below {MAX_ROBOTS}")
    return ids


def _parse_row(k: str, raw: Any) -> dict[int, float] | None:
    """The sender's A row (ids, weights); repeated in every round of a tick, so cached like the results."""
    if raw is None:
        return None
    if isinstance(raw, list) and len(raw) == 2 and isinstance(raw[0], bytes) and isinstance(raw[1], bytes):
        hit = _rows_seen.get((raw[0], raw[1]))
        if hit is not None:
            return dict(hit)
    if not (isinstance(raw, list) and len(raw) == 2 and all(isinstance(b, bytes) for b in raw)):
        raise DecodeError(f"{k}.row: expected [uint16 ids, float64 weights] or nil")
    if len(raw[0]) % 2 or len(raw[0]) > 2 * MAX_ROBOTS or len(raw[1]) != 4 * len(raw[0]):
        raise DecodeError(f"{k}.row: ids and weights do not match (at most {MAX_ROBOTS})")
    ids = _distinct_ids(f"{k}.row", raw[0])
    w = struct.unpack(f"<{len(ids)}d", raw[1])
    if not all(0.0 <= x <= 1e6 for x in w):
        raise DecodeError(f"{k}.row: weights must be finite and in [0, 1e6]")
    row = dict(zip(ids, w, strict=True))
    _remember(_rows_seen, (raw[0], raw[1]), row)
    return dict(row)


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

    def blocks(self) -> list[tuple[int, int, int, int, bytes]]:
        """(owner, chunk row, chunk col, version, int16 bytes) per chunk."""
        size = CHUNK * CHUNK * 2
        raw = self.__dict__["_raw"]
        return [(o, r, c, v, raw[k * size:(k + 1) * size]) for k, (o, r, c, v) in enumerate(self.chunks)]

    @classmethod
    def from_bytes(cls, payload: bytes) -> MapDelta:
        """Decode and validate (decompression is bounded by the declared chunk count)."""
        d = unpack(cls.KIND, payload)
        k = cls.KIND
        raw_ids, data = d.get("chunks"), d.get("data")
        if not isinstance(raw_ids, bytes) or len(raw_ids) % 32 or len(raw_ids) > 32 * MAX_MAP_CHUNKS:
            raise DecodeError(f"{k}.chunks: expected at most {MAX_MAP_CHUNKS} int64 (owner, row, col, version)")
        ids = np.frombuffer(raw_ids, dtype="<i8").reshape(-1, 4)
        if np.any(ids < 0) or np.any(ids[:, 0] >= MAX_ROBOTS) or np.any(ids[:, 1:3] >= 1 << 20):
            raise DecodeError(f"{k}.chunks: owner, row, col out of range")
        if not isinstance(data, bytes):
            raise DecodeError(f"{k}.data: expected bytes")
        size = ids.shape[0] * CHUNK * CHUNK * 2
        inflate = zlib.decompressobj()
        try:
            raw = inflate.decompress(data, size + 1)
        except zlib.error as exc:
            raise DecodeError(f"{k}.data: not zlib data ({exc})") from None
        if len(raw) != size or inflate.unconsumed_tail:
            raise DecodeError(f"{k}.data: {len(raw)} bytes of chunks, expected {size}")
        msg = cls(get_int(k, d, "robot_id", 0, MAX_ROBOTS - 1), get_int(k, d, "tick", 0, MAX_TICK),
                  [tuple(int(v) for v in row) for row in ids.tolist()], data)  # type: ignore[misc]
        object.__setattr__(msg, "_raw", raw)
        return msg


MAX_MAP_CHUNKS = 4096


@dataclass(frozen=True)
class Est:
    """One estimator round of robot ``vars.robot_id``."""

    KIND: ClassVar[str] = "est"
    vars: EstimatorVars

    def to_bytes(self) -> bytes:
        """Encode."""
        return pack(self.KIND, _vars_dict(self.vars))

    @classmethod
    def from_bytes(cls, payload: bytes) -> Est:
        """Decode and validate."""
        return cls(_parse_vars(cls.KIND, unpack(cls.KIND, payload)))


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
