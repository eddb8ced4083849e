"""Hostile input for every decoder: each payload decodes to a valid message or raises DecodeError, nothing else.

One test per message type and attack, so the nightly run (``make fuzz``) gives each message type
10,000 cases per attack. Attacks: a valid payload with fields replaced by hostile values (NaN, inf,
huge integers, wrong types, huge byte arrays, NaN-filled arrays, wrong schema version or kind) or
removed; a valid payload with bytes flipped, cut or inserted; random msgpack structures.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from realm_swarm.estimator import EstimatorVars, PeriodResult
from realm_swarm.mapping import CHUNK
from realm_swarm.messages import Clock, CmdVel, Link, Links, Odom, Scan, TruthMsg
from realm_swarm.robot_messages import Est, Goal, MapDelta, State, Telemetry
from realm_swarm.team import Record, TeamTable
from realm_swarm.visibility import VisibleRegion
from realm_swarm.wire import DecodeError
from tests.fuzz import fuzz_settings


def _state() -> State:
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    region = VisibleRegion.from_scan(np.full(90, 4.0), angles, 10.0, 150.0).to_bytes()
    team = TeamTable()
    team.put(Record(2, 7, 1.0, 2.0, 3.0, 1))
    est = EstimatorVars(2, 5, 8, 0.3, {2: (0.3, 0.09, 0.1, 0.2, 1.5, 0.0)}, {1: 0.5})
    trail = np.array([[0.0, 0.0], [1.0, -2.0]], dtype="<f4").tobytes()
    return State(2, 7, 0.7, 1.0, -2.0, 0.1, region, 0.9, "leader", 3.5, 0.8, True, est, 0, 0.0, -1, 3, trail,
                 team.to_bytes(), -1)


def _map_delta() -> MapDelta:
    block = np.arange(CHUNK * CHUNK, dtype="<i2").tobytes()
    return MapDelta.build(1, 40, [(1, 2, 3, 4, block), (0, 0, 1, 9, block)])


def _telemetry() -> Telemetry:
    return Telemetry(1, 5, 0.5, 0.7, 0.2, True, {0: 0.5}, {0: 1.0}, 0.1, 0.2, 3.0, "follower", 2, 999, 1, 2, 1, 0,
                     "exploring", 0, 0, 0, False, 3, {0: 0.1}, 4)


VALID: dict[str, Any] = {
    "scan": Scan(3, 10, 1.0, -math.pi, 2 * math.pi / 16, 10.0, np.linspace(0.5, 12.0, 16), np.arange(16) % 3 == 0),
    "odom": Odom(1, 5, 0.5, 1.0, 2.0, 0.3, 0.1, -0.1),
    "cmd_vel": CmdVel(1, 5, 0.4, -0.2, 0.1),
    "clock": Clock(5, 0.5, 0.1, True),
    "links": Links(5, 0.5, "range+los", (Link(0, 1, 0.2, 0.05, 0.02), Link(1, 3))),
    "truth": TruthMsg(5, 0.5, {0: (1.0, 2.0), 1: (3.0, 4.0)}, ((0, 1),), True, 2.0, 0.3, 1),
    "state": _state(),
    "est": Est(EstimatorVars(2, 5, 8, 0.3, {2: (0.3, 0.09, 0.1, 0.2, 1.5, 0.0), 4: (0.1, 0.01, 0.0, 0.0, 0.5, 2.0)},
                             None, 1, 2, 1, (PeriodResult(1, 0, 0.1, 1.2, 2.0, 0.6, 0.01, 2.0, 1.0, 0.0),))),
    "map": _map_delta(),
    "telemetry": _telemetry(),
    "goal": Goal(1.0, 2.0, 3.0, 42),
}
DECODERS: dict[str, Callable[[bytes], Any]] = {
    "scan": Scan.from_bytes, "odom": Odom.from_bytes, "cmd_vel": CmdVel.from_bytes, "clock": Clock.from_bytes,
    "links": Links.from_bytes, "truth": TruthMsg.from_bytes, "state": State.from_bytes, "est": Est.from_bytes,
    "map": MapDelta.from_bytes, "telemetry": Telemetry.from_bytes, "goal": Goal.parse,
}
KINDS = sorted(DECODERS)


def _huge(n: int, fill: float = 0.0) -> bytes:
    return np.full(n, fill, dtype="<f4").tobytes()


_hostile = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 2**63 - 1, -(2**63), 2**64 - 1, 1e308, -1e308, -1, 0, True,
                     None, "", "leader", "x" * 300, b"", [], {}, [[]], {"0": math.nan}]),
    st.integers(-(2**63), 2**64 - 1), st.floats(), st.text(max_size=8), st.binary(max_size=64),
    st.builds(_huge, st.sampled_from([2, 8, 4096, 1 << 18, (1 << 18) + 1]), st.sampled_from([0.0, math.nan, -1.0])),
    st.lists(st.floats() | st.integers(-(2**63), 2**64 - 1), max_size=6),
    st.lists(st.lists(st.integers(-2, 2000) | st.floats(), max_size=6), max_size=4),
    st.dictionaries(st.text(max_size=4) | st.sampled_from(["0", "1", "1023", "1024"]), st.floats(), max_size=4),
)


def _body(kind: str) -> dict[str, Any]:
    return msgpack.unpackb(VALID[kind].to_bytes(), raw=False, strict_map_key=False)


@st.composite
def _mutated_fields(draw: st.DrawFn, kind: str) -> bytes:
    """A valid body with one to three fields (the header ``v`` and ``kind`` too) replaced or removed."""
    body = _body(kind)
    names = sorted(body)
    for name in draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True)):
        if draw(st.integers(0, 4)) == 0:
            del body[name]
        else:
            body[name] = draw(_hostile)
    out: bytes = msgpack.packb(body, use_bin_type=True)
    return out


@st.composite
def _mutated_bytes(draw: st.DrawFn, kind: str) -> bytes:
    """A valid payload with bytes flipped, cut short or inserted."""
    data = bytearray(VALID[kind].to_bytes() if kind != "goal" or draw(st.booleans()) else VALID[kind].to_json())
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "cut", "insert"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip" and data:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del data[at:]
        else:
            data[at:at] = draw(st.binary(min_size=1, max_size=8))
    return bytes(data)


_any_msgpack = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=6)
    | st.binary(max_size=16),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=16,
).map(lambda v: msgpack.packb(v, use_bin_type=True))


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, list | tuple):
        return all(_finite(v) for v in value)
    return True


def _check(kind: str, payload: bytes) -> None:
    try:
        msg = DECODERS[kind](payload)
    except DecodeError:
        return
    # Accepted: a valid message of its type, finite everywhere, that survives its own round trip.
    again = DECODERS[kind](msg.to_bytes())
    assert _finite(msgpack.unpackb(msg.to_bytes(), raw=False, strict_map_key=False))
    if kind == "scan":
        np.testing.assert_array_equal(again.ranges_m, msg.ranges_m)
        assert np.all(np.isfinite(msg.ranges_m)) and msg.robot_hit.shape == msg.ranges_m.shape
    elif kind == "map":
        assert again.chunks == msg.chunks and again.blocks() == msg.blocks()
    else:
        assert again == msg
    if kind == "state":
        msg.visible_region()  # the hull decodes (the decoder already checked it)


def test_every_valid_sample_decodes() -> None:
    for kind in KINDS:
        _check(kind, VALID[kind].to_bytes())
        DECODERS[kind](VALID[kind].to_bytes())


@pytest.mark.parametrize("kind", KINDS)
@fuzz_settings(60)
@given(data=st.data())
def test_fuzz_hostile_field_values(kind: str, data: st.DataObject) -> None:
    _check(kind, data.draw(_mutated_fields(kind)))


@pytest.mark.parametrize("kind", KINDS)
@fuzz_settings(60)
@given(data=st.data())
def test_fuzz_corrupted_bytes(kind: str, data: st.DataObject) -> None:
    _check(kind, data.draw(_mutated_bytes(kind)))


@pytest.mark.parametrize("kind", KINDS)
@fuzz_settings(30)
@given(payload=_any_msgpack | st.binary(max_size=200))
def test_fuzz_random_structures(kind: str, payload: bytes) -> None:
    _check(kind, payload)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("version", [0, 2, -1, "1", 1.0, None, True])
def test_wrong_schema_version_is_rejected_naming_it(kind: str, version: Any) -> None:
    body = _body(kind)
    body["v"] = version
    with pytest.raises(DecodeError, match="schema version"):
        DECODERS[kind](msgpack.packb(body, use_bin_type=True))


@pytest.mark.parametrize("kind", KINDS)
def test_oversized_payload_is_rejected_before_decoding(kind: str) -> None:
    with pytest.raises(DecodeError, match=r"exceeds|at most"):
        DECODERS[kind](b"\x80" + b"\x00" * (1 << 21))


def test_a_ring_region_with_a_huge_flip_radius_is_rejected_not_overflowed_to_inf() -> None:
    # Found by the nightly fuzz: radius_m = 1e300 decoded, with float32 facet offsets of inf.
    body = msgpack.unpackb(VALID["state"].region, raw=False)
    body["radius_m"] = 1e300
    with pytest.raises(ValueError, match="radius_m"):
        VisibleRegion.from_bytes(msgpack.packb(body, use_bin_type=True))
    state = _body("state")
    state["region"] = msgpack.packb(body, use_bin_type=True)
    with pytest.raises(DecodeError, match=r"state\.region"):
        State.from_bytes(msgpack.packb(state, use_bin_type=True))
