"""Wire messages: exact round trips, and every malformed payload is a DecodeError naming the field."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from realm_swarm.messages import MAX_BEAMS, MAX_ROBOTS, Clock, CmdVel, Link, Links, Odom, Scan, TruthMsg
from realm_swarm.wire import MAX_PAYLOAD_BYTES, SCHEMA_VERSION, DecodeError, f32_bytes
from tests.fuzz import fuzz_settings

MESSAGE_TYPES = (Scan, Odom, CmdVel, Clock, Links, TruthMsg)


def _f32(x: float) -> float:
    return float(np.float32(x))


def _scan(beams: int = 13, seed: int = 0) -> Scan:
    rng = np.random.default_rng(seed)
    return Scan(
        robot_id=7,
        tick=123456,
        t_s=12.3,
        angle_min_rad=-math.pi,
        angle_increment_rad=2 * math.pi / beams,
        max_range_m=10.0,
        ranges_m=rng.uniform(0.0, 12.0, beams),
        robot_hit=rng.random(beams) < 0.4,
    )


def _truth() -> TruthMsg:
    return TruthMsg(
        tick=9,
        t_s=0.9,
        positions={0: (1.5, -2.25), 3: (0.1, 0.2), 1023: (-7.0, 8.0)},
        true_edges=((0, 3), (3, 1023)),
        true_connected=True,
        true_lambda2=0.42,
        coverage=0.25,
        collisions=2,
    )


def _raw(kind: str, **fields: Any) -> bytes:
    """A payload with the right header and exactly ``fields`` (no help from to_bytes)."""
    return msgpack.packb({"v": SCHEMA_VERSION, "kind": kind, **fields}, use_bin_type=True)


def _body(msg: Any) -> dict[str, Any]:
    """The decoded map of a valid message, to be tampered with."""
    return msgpack.unpackb(msg.to_bytes(), raw=False, strict_map_key=True)


def _repack(body: dict[str, Any]) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


VALID = {
    "scan": _scan(),
    "odom": Odom(robot_id=3, tick=10, t_s=1.0, x_m=1.25, y_m=-3.5, yaw_rad=0.7, vx_mps=0.3, vy_mps=-0.2),
    "cmd_vel": CmdVel(robot_id=3, tick=10, vx_mps=0.5, vy_mps=-0.5, yaw_rate_rps=0.1),
    "clock": Clock(tick=10, t_s=1.0, dt_s=0.1, lockstep=True),
    "links": Links(tick=10, t_s=1.0, model="range+los", links=(Link(0, 1, 0.1, 0.05), Link(1, 2))),
    "truth": _truth(),
}
CLASSES = {cls.KIND: cls for cls in MESSAGE_TYPES}


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("beams", [8, 9, 13, 16, 360, 361, MAX_BEAMS])
def test_scan_round_trip_rounds_ranges_to_float32_and_keeps_every_hit_flag(beams: int) -> None:
    scan = _scan(beams, seed=beams)
    out = Scan.from_bytes(scan.to_bytes())
    assert out.robot_id == scan.robot_id and out.tick == scan.tick
    assert (out.t_s, out.angle_min_rad, out.angle_increment_rad, out.max_range_m) == (
        scan.t_s,
        scan.angle_min_rad,
        scan.angle_increment_rad,
        scan.max_range_m,
    )
    assert out.ranges_m.dtype == np.float64 and out.ranges_m.shape == (beams,)
    np.testing.assert_array_equal(out.ranges_m, scan.ranges_m.astype(np.float32).astype(np.float64))
    assert out.robot_hit.dtype == np.bool_ and out.robot_hit.shape == (beams,)
    np.testing.assert_array_equal(out.robot_hit, scan.robot_hit)


def test_scan_hit_flags_are_msb_first_and_padded_to_whole_bytes() -> None:
    hits = np.zeros(11, dtype=bool)
    hits[[0, 8, 10]] = True
    scan = Scan(0, 0, 0.0, 0.0, 0.1, 5.0, np.ones(11), hits)
    body = _body(scan)
    assert body["robot_hit"] == bytes([0b10000000, 0b10100000])
    assert body["ranges_m"] == np.ones(11, dtype="<f4").tobytes()
    np.testing.assert_array_equal(Scan.from_bytes(scan.to_bytes()).robot_hit, hits)


def test_scan_angles_follow_min_and_increment() -> None:
    scan = Scan.from_bytes(_scan(8).to_bytes())
    np.testing.assert_allclose(scan.angles_rad, -math.pi + np.arange(8) * (2 * math.pi / 8))


@pytest.mark.parametrize("kind", ["odom", "cmd_vel", "clock", "links", "truth"])
def test_scalar_messages_round_trip_exactly(kind: str) -> None:
    msg = VALID[kind]
    assert type(msg).from_bytes(msg.to_bytes()) == msg


def test_links_decoder_orders_each_pair_low_id_first() -> None:
    out = Links.from_bytes(_raw("links", tick=1, t_s=0.0, model="range", links=[[5, 2, 0.0, 0.0]]))
    assert out.links == (Link(2, 5, 0.0, 0.0),)


def test_links_with_no_pairs_round_trips() -> None:
    msg = Links(0, 0.0, "none", ())
    assert Links.from_bytes(msg.to_bytes()) == msg


def test_truth_positions_cross_the_wire_with_integer_ids() -> None:
    out = TruthMsg.from_bytes(_truth().to_bytes())
    assert set(out.positions) == {0, 3, 1023}
    assert all(type(k) is int for k in out.positions)
    assert out.positions[3] == (0.1, 0.2)


def test_decoders_accept_bytearray_and_memoryview() -> None:
    payload = VALID["odom"].to_bytes()
    assert Odom.from_bytes(bytearray(payload)) == VALID["odom"]
    assert Odom.from_bytes(memoryview(payload)) == VALID["odom"]


def test_integer_valued_floats_are_accepted_and_become_float() -> None:
    out = Odom.from_bytes(_raw("odom", robot_id=0, tick=0, t_s=1, x_m=2, y_m=3, yaw_rad=0, vx_mps=0, vy_mps=0))
    assert type(out.x_m) is float and out.x_m == 2.0


# ---------------------------------------------------------------- header and envelope


@pytest.mark.parametrize("kind", list(VALID))
@pytest.mark.parametrize("version", [0, 2, "1", None, 1.0, True])
def test_wrong_schema_version_is_rejected(kind: str, version: Any) -> None:
    body = _body(VALID[kind])
    body["v"] = version
    with pytest.raises(DecodeError, match="schema version"):
        CLASSES[kind].from_bytes(_repack(body))


def test_missing_schema_version_is_rejected() -> None:
    body = _body(VALID["odom"])
    del body["v"]
    with pytest.raises(DecodeError, match=r"^odom: schema version None"):
        Odom.from_bytes(_repack(body))


@pytest.mark.parametrize("kind", list(VALID))
def test_payload_of_another_kind_is_rejected(kind: str) -> None:
    other = "clock" if kind != "clock" else "odom"
    with pytest.raises(DecodeError, match=rf"^{kind}: message kind is '{other}'"):
        CLASSES[kind].from_bytes(VALID[other].to_bytes())


@pytest.mark.parametrize(
    ("payload", "pattern"),
    [
        (b"", "not valid msgpack"),
        (b"\xc1", "not valid msgpack"),
        (msgpack.packb([1, 2, 3]), "expected a map"),
        (msgpack.packb({1: 2}), "not valid msgpack"),  # non-string map keys
        (VALID["odom"].to_bytes() + b"\x00", "not valid msgpack"),  # trailing data
        (VALID["odom"].to_bytes()[:-3], "not valid msgpack"),  # truncated
    ],
)
def test_garbage_envelopes_are_rejected(payload: bytes, pattern: str) -> None:
    with pytest.raises(DecodeError, match=pattern):
        Odom.from_bytes(payload)


def test_non_bytes_payload_is_rejected() -> None:
    with pytest.raises(DecodeError, match="payload must be bytes"):
        Odom.from_bytes("not bytes")  # type: ignore[arg-type]


def test_payload_larger_than_limit_is_rejected_before_decoding() -> None:
    body = _body(VALID["odom"])
    body["padding"] = b"x" * MAX_PAYLOAD_BYTES
    with pytest.raises(DecodeError, match=rf"exceeds {MAX_PAYLOAD_BYTES}"):
        Odom.from_bytes(_repack(body))


def test_payload_just_under_limit_still_decodes() -> None:
    body = _body(VALID["odom"])
    body["padding"] = b""
    overhead = len(_repack(body))
    body["padding"] = b"x" * (MAX_PAYLOAD_BYTES - overhead - 8)
    payload = _repack(body)
    assert len(payload) <= MAX_PAYLOAD_BYTES
    assert Odom.from_bytes(payload) == VALID["odom"]


# ---------------------------------------------------------------- field validation


_MISSING = object()


def _tampered(kind: str, key: str, value: Any) -> bytes:
    body = _body(VALID[kind])
    if value is _MISSING:
        del body[key]
    else:
        body[key] = value
    return _repack(body)


@pytest.mark.parametrize(
    ("kind", "key", "value", "pattern"),
    [
        # missing fields
        ("scan", "ranges_m", _MISSING, r"scan\.ranges_m: expected float32 bytes, got nothing \(missing\)"),
        ("scan", "robot_hit", _MISSING, r"scan\.robot_hit: expected 2 bytes"),
        ("scan", "max_range_m", _MISSING, r"scan\.max_range_m: expected a number, got nothing"),
        ("odom", "vy_mps", _MISSING, r"odom\.vy_mps: expected a number, got nothing"),
        ("cmd_vel", "robot_id", _MISSING, r"cmd_vel\.robot_id: expected an integer, got nothing"),
        ("clock", "lockstep", _MISSING, r"clock\.lockstep: expected a boolean, got nothing"),
        ("links", "links", _MISSING, r"links\.links: expected a list"),
        ("links", "model", _MISSING, r"links\.model: expected text"),
        ("truth", "positions", _MISSING, r"truth\.positions: expected a map"),
        ("truth", "true_edges", _MISSING, r"truth\.true_edges: expected a list"),
        ("truth", "collisions", _MISSING, r"truth\.collisions: expected an integer"),
        # wrong types
        ("odom", "x_m", "1.0", r"odom\.x_m: expected a number, got '1.0'"),
        ("odom", "t_s", True, r"odom\.t_s: expected a number, got True"),
        ("odom", "tick", True, r"odom\.tick: expected an integer, got True"),
        ("odom", "robot_id", 3.0, r"odom\.robot_id: expected an integer, got 3.0"),
        ("odom", "yaw_rad", None, r"odom\.yaw_rad: expected a number"),
        ("odom", "y_m", [1.0], r"odom\.y_m: expected a number"),
        ("cmd_vel", "vx_mps", b"\x00\x00\x80?", r"cmd_vel\.vx_mps: expected a number"),
        ("cmd_vel", "tick", False, r"cmd_vel\.tick: expected an integer, got False"),
        ("clock", "lockstep", 1, r"clock\.lockstep: expected a boolean, got 1"),
        ("clock", "dt_s", "0.1", r"clock\.dt_s: expected a number"),
        ("scan", "ranges_m", [1.0] * 8, r"scan\.ranges_m: expected float32 bytes"),
        ("scan", "ranges_m", b"\x00" * 33, r"scan\.ranges_m: expected float32 bytes"),  # not a multiple of 4
        ("scan", "robot_hit", [True] * 13, r"scan\.robot_hit: expected 2 bytes"),
        ("scan", "robot_hit", b"\x00", r"scan\.robot_hit: expected 2 bytes"),  # 13 flags need 2 bytes
        ("scan", "robot_hit", b"\x00" * 3, r"scan\.robot_hit: expected 2 bytes"),
        ("links", "model", 7, r"links\.model: expected text"),
        ("links", "model", "x" * 33, r"links\.model: expected text of at most 32"),
        ("links", "links", {"0": [0, 1, 0.0, 0.0]}, r"links\.links: expected a list"),
        ("truth", "true_connected", 1, r"truth\.true_connected: expected a boolean"),
        ("truth", "positions", [[0, 1.0, 2.0]], r"truth\.positions: expected a map"),
        # non-finite values
        ("odom", "x_m", math.nan, r"odom\.x_m: must be finite, got nan"),
        ("odom", "vx_mps", math.inf, r"odom\.vx_mps: must be finite, got inf"),
        ("cmd_vel", "vy_mps", -math.inf, r"cmd_vel\.vy_mps: must be finite, got -inf"),
        ("clock", "t_s", math.nan, r"clock\.t_s: must be finite"),
        ("scan", "t_s", math.inf, r"scan\.t_s: must be finite"),
        ("truth", "true_lambda2", math.nan, r"truth\.true_lambda2: must be finite"),
        ("truth", "coverage", math.inf, r"truth\.coverage: must be finite"),
        # out of range
        ("odom", "robot_id", MAX_ROBOTS, rf"odom\.robot_id: {MAX_ROBOTS} outside \[0, {MAX_ROBOTS - 1}\]"),
        ("odom", "robot_id", -1, r"odom\.robot_id: -1 outside"),
        ("scan", "robot_id", MAX_ROBOTS, r"scan\.robot_id: 1024 outside"),
        ("cmd_vel", "robot_id", 2**40, r"cmd_vel\.robot_id: .* outside"),
        ("odom", "tick", -1, r"odom\.tick: -1 outside"),
        ("odom", "t_s", -0.5, r"odom\.t_s: -0.5 outside"),
        ("odom", "x_m", 2e6, r"odom\.x_m: .* outside"),
        ("clock", "dt_s", 0.0, r"clock\.dt_s: 0.0 outside"),
        ("clock", "dt_s", 11.0, r"clock\.dt_s: 11.0 outside"),
        ("scan", "max_range_m", 0.0, r"scan\.max_range_m: 0.0 outside"),
        ("scan", "angle_increment_rad", 0.0, r"scan\.angle_increment_rad: 0.0 outside"),
        ("truth", "coverage", 1.5, r"truth\.coverage: 1.5 outside"),
        ("truth", "true_lambda2", -0.1, r"truth\.true_lambda2: -0.1 outside"),
        ("truth", "collisions", -1, r"truth\.collisions: -1 outside"),
    ],
)
def test_bad_field_is_rejected_naming_the_field(kind: str, key: str, value: Any, pattern: str) -> None:
    with pytest.raises(DecodeError, match=pattern):
        CLASSES[kind].from_bytes(_tampered(kind, key, value))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("where", [0, 5, 12])
def test_scan_non_finite_range_inside_float32_bytes_is_rejected(bad: float, where: int) -> None:
    ranges = np.full(13, 3.0, dtype="<f4")
    ranges[where] = bad
    with pytest.raises(DecodeError, match=r"scan\.ranges_m: contains NaN or inf"):
        Scan.from_bytes(_tampered("scan", "ranges_m", ranges.tobytes()))


def test_scan_negative_range_is_rejected() -> None:
    ranges = np.full(13, 3.0, dtype="<f4")
    ranges[4] = -0.01
    with pytest.raises(DecodeError, match=r"scan\.ranges_m: values must be >= 0"):
        Scan.from_bytes(_tampered("scan", "ranges_m", ranges.tobytes()))


def test_scan_zero_range_is_accepted() -> None:
    body = _body(VALID["scan"])
    body["ranges_m"] = f32_bytes(np.zeros(13))
    assert np.all(Scan.from_bytes(_repack(body)).ranges_m == 0.0)


def test_scan_with_more_than_max_beams_is_rejected() -> None:
    n = MAX_BEAMS + 1
    payload = _raw(
        "scan",
        robot_id=0,
        tick=0,
        t_s=0.0,
        angle_min_rad=0.0,
        angle_increment_rad=0.001,
        max_range_m=5.0,
        ranges_m=f32_bytes(np.ones(n)),
        robot_hit=bytes((n + 7) // 8),
    )
    with pytest.raises(DecodeError, match=rf"scan\.ranges_m: {n} values exceed the limit of {MAX_BEAMS}"):
        Scan.from_bytes(payload)


def test_scan_with_fewer_than_eight_beams_is_rejected() -> None:
    body = _body(VALID["scan"])
    body["ranges_m"] = f32_bytes(np.ones(7))
    body["robot_hit"] = b"\x00"
    with pytest.raises(DecodeError, match=r"scan\.ranges_m: needs at least 8 beams, got 7"):
        Scan.from_bytes(_repack(body))


def test_scan_hit_mask_must_match_beam_count() -> None:
    # 16 beams need exactly 2 bytes of flags; 13-beam flags (2 bytes) fit, 1 byte does not.
    body = _body(_scan(16))
    body["robot_hit"] = b"\xff"
    with pytest.raises(DecodeError, match=r"scan\.robot_hit: expected 2 bytes of packed flags"):
        Scan.from_bytes(_repack(body))


@pytest.mark.parametrize(
    ("row", "pattern"),
    [
        ([3, 3, 0.0, 0.0], r"links\.links\[1\]: a robot cannot link to itself"),
        ([0, 1, 0.0], r"links\.links\[1\]: expected \[a, b, loss, delay_s, jitter_s\]"),
        ([0, 1, 0.0, 0.0, 0.0, 0.0], r"links\.links\[1\]: expected \[a, b, loss, delay_s, jitter_s\]"),
        ({"a": 0, "b": 1}, r"links\.links\[1\]: expected \[a, b, loss, delay_s, jitter_s\]"),
        ([0, 1, 0.0, 0.0, -0.01], r"links\.links\[1\]\.jitter_s: -0.01 outside"),
        ([0, 1, 0.0, 0.0, math.nan], r"links\.links\[1\]\.jitter_s: must be finite"),
        ([0, MAX_ROBOTS, 0.0, 0.0], r"links\.links\[1\]\.b: 1024 outside"),
        ([-1, 2, 0.0, 0.0], r"links\.links\[1\]\.a: -1 outside"),
        ([0, True, 0.0, 0.0], r"links\.links\[1\]\.b: expected an integer, got True"),
        ([0, 1, 1.5, 0.0], r"links\.links\[1\]\.loss: 1.5 outside \[0.0, 1.0\]"),
        ([0, 1, -0.1, 0.0], r"links\.links\[1\]\.loss: -0.1 outside"),
        ([0, 1, math.nan, 0.0], r"links\.links\[1\]\.loss: must be finite"),
        ([0, 1, 0.0, -1.0], r"links\.links\[1\]\.delay_s: -1.0 outside"),
        ([0, 1, 0.0, 61.0], r"links\.links\[1\]\.delay_s: 61.0 outside"),
        ([0, 1, 0.0, math.inf], r"links\.links\[1\]\.delay_s: must be finite"),
        ([0, 1, "0.1", 0.0], r"links\.links\[1\]\.loss: expected a number"),
    ],
)
def test_links_bad_row_is_rejected_naming_its_index(row: Any, pattern: str) -> None:
    payload = _raw("links", tick=0, t_s=0.0, model="range", links=[[0, 1, 0.0, 0.0], row])
    with pytest.raises(DecodeError, match=pattern):
        Links.from_bytes(payload)


@pytest.mark.parametrize(
    ("edges", "pattern"),
    [
        ([[0, 2]], r"truth\.true_edges\[0\]: expected a pair of known robot ids, got \[0, 2\]"),
        ([[0, 1], [1, 5]], r"truth\.true_edges\[1\]: expected a pair of known robot ids"),
        ([[0]], r"truth\.true_edges\[0\]"),
        ([[0, 1, 1]], r"truth\.true_edges\[0\]"),
        ([[0, "1"]], r"truth\.true_edges\[0\]"),
        ([[0, True]], r"truth\.true_edges\[0\]"),  # True == 1 is a known id, but not an integer id
        ([[0, 1.0]], r"truth\.true_edges\[0\]"),
        ([(0, 1), 7], r"truth\.true_edges\[1\]"),
    ],
)
def test_truth_edge_naming_unknown_or_malformed_robot_is_rejected(edges: Any, pattern: str) -> None:
    body = _body(TruthMsg(0, 0.0, {0: (0.0, 0.0), 1: (1.0, 0.0)}, (), True, 1.0, 0.0, 0))
    body["true_edges"] = edges
    with pytest.raises(DecodeError, match=pattern):
        TruthMsg.from_bytes(_repack(body))


@pytest.mark.parametrize(
    ("positions", "pattern"),
    [
        ({"0": [0.0]}, r"truth\.positions\[0\]\.x: expected a number"),
        ({"0": [0.0, 1.0, 2.0]}, r"truth\.positions\[0\]\.x: expected a number"),
        ({"0": "here"}, r"truth\.positions\[0\]\.x: expected a number"),
        ({"0": [0.0, math.nan]}, r"truth\.positions\[0\]\.y: must be finite"),
        ({"0": [math.inf, 0.0]}, r"truth\.positions\[0\]\.x: must be finite"),
        ({"0": ["1", 0.0]}, r"truth\.positions\[0\]\.x: expected a number"),
        ({"1024": [0.0, 0.0]}, r"truth\.positions\.id: 1024 outside"),
        ({"-1": [0.0, 0.0]}, r"truth\.positions\.id: expected an integer, got '-1'"),
        ({"one": [0.0, 0.0]}, r"truth\.positions\.id: expected an integer, got 'one'"),
        ({"\u0663": [0.0, 0.0]}, r"truth\.positions\.id: expected an integer"),  # Arabic-Indic 3
        ({b"0": [0.0, 0.0]}, r"truth\.positions\.id: expected an integer"),
    ],
)
def test_truth_bad_position_is_rejected_naming_the_robot(positions: Any, pattern: str) -> None:
    body = _body(_truth())
    body["positions"] = positions
    body["true_edges"] = []
    with pytest.raises(DecodeError, match=pattern):
        TruthMsg.from_bytes(_repack(body))


def test_truth_with_more_than_max_robots_is_rejected() -> None:
    body = _body(_truth())
    body["positions"] = {str(i): [0.0, 0.0] for i in range(MAX_ROBOTS + 1)}
    body["true_edges"] = []
    with pytest.raises(DecodeError, match=rf"truth\.positions: expected a map of at most {MAX_ROBOTS}"):
        TruthMsg.from_bytes(_repack(body))


def test_error_is_a_value_error_for_callers_that_catch_broadly() -> None:
    assert issubclass(DecodeError, ValueError)


# ---------------------------------------------------------------- fuzzing: DecodeError or a valid message

_scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=40)
)
_structures = st.recursive(
    _scalars,
    lambda children: st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=10), children, max_size=6),
    max_leaves=25,
)

_FIELDS = {
    "scan": ["robot_id", "tick", "t_s", "angle_min_rad", "angle_increment_rad", "max_range_m", "ranges_m", "robot_hit"],
    "odom": ["robot_id", "tick", "t_s", "x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps"],
    "cmd_vel": ["robot_id", "tick", "vx_mps", "vy_mps", "yaw_rate_rps"],
    "clock": ["tick", "t_s", "dt_s", "lockstep"],
    "links": ["tick", "t_s", "model", "links"],
    "truth": ["tick", "t_s", "positions", "true_edges", "true_connected", "true_lambda2", "coverage", "collisions"],
}

_small_ints = st.integers(min_value=-2, max_value=MAX_ROBOTS + 1)
_field_values = (
    _structures
    | _small_ints
    | st.floats(min_value=-2.0, max_value=12.0)
    | st.binary(min_size=4, max_size=64).filter(lambda b: len(b) % 4 == 0)
    | st.lists(st.lists(_small_ints | st.floats(allow_nan=True), min_size=2, max_size=4), max_size=4)
    | st.dictionaries(st.sampled_from(["0", "1", "2", "x", "1024"]), st.lists(st.floats(), max_size=3), max_size=3)
)


def _near_valid(kind: str) -> st.SearchStrategy[bytes]:
    """Right header and a valid body with one to three fields replaced by random values or removed."""
    valid = _body(VALID[kind])
    names = _FIELDS[kind]

    @st.composite
    def build(draw: st.DrawFn) -> bytes:
        body = dict(valid)
        for name in draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True)):
            if draw(st.booleans()) and draw(st.booleans()):
                del body[name]
            else:
                body[name] = draw(_field_values)
        return msgpack.packb(body, use_bin_type=True)

    return build()


def _random_fields(kind: str) -> st.SearchStrategy[bytes]:
    """Right header, any subset of the fields, each a random value."""
    one = {name: _field_values for name in _FIELDS[kind]}
    return st.fixed_dictionaries({"v": st.just(SCHEMA_VERSION), "kind": st.just(kind)}, optional=one).map(
        lambda body: msgpack.packb(body, use_bin_type=True)
    )


def _payloads(kind: str) -> st.SearchStrategy[bytes]:
    return st.one_of(
        st.binary(max_size=200),
        _structures.map(lambda s: msgpack.packb(s, use_bin_type=True)),
        _random_fields(kind),
        _near_valid(kind),
    )


def _check_decodes_or_rejects(cls: Any, payload: bytes) -> None:
    try:
        msg = cls.from_bytes(payload)
    except DecodeError:
        return
    assert isinstance(msg, cls)
    # Anything accepted is a valid message: it survives its own round trip.
    again = cls.from_bytes(msg.to_bytes())
    if cls is Scan:
        np.testing.assert_array_equal(again.ranges_m, msg.ranges_m)
        np.testing.assert_array_equal(again.robot_hit, msg.robot_hit)
        assert np.all(np.isfinite(msg.ranges_m)) and np.all(msg.ranges_m >= 0.0)
        assert 8 <= msg.ranges_m.size <= MAX_BEAMS and msg.robot_hit.shape == msg.ranges_m.shape
    else:
        assert again == msg


_FUZZ = fuzz_settings(200)


@_FUZZ
@given(payload=_payloads("scan"))
def test_fuzz_scan_decodes_or_raises_decode_error(payload: bytes) -> None:
    _check_decodes_or_rejects(Scan, payload)


@_FUZZ
@given(payload=_payloads("odom"))
def test_fuzz_odom_decodes_or_raises_decode_error(payload: bytes) -> None:
    _check_decodes_or_rejects(Odom, payload)


@_FUZZ
@given(payload=_payloads("cmd_vel"))
def test_fuzz_cmd_vel_decodes_or_raises_decode_error(payload: bytes) -> None:
    _check_decodes_or_rejects(CmdVel, payload)


@_FUZZ
@given(payload=_payloads("clock"))
def test_fuzz_clock_decodes_or_raises_decode_error(payload: bytes) -> None:
    _check_decodes_or_rejects(Clock, payload)


@_FUZZ
@given(payload=_payloads("links"))
def test_fuzz_links_decodes_or_raises_decode_error(payload: bytes) -> None:
    _check_decodes_or_rejects(Links, payload)


@_FUZZ
@given(payload=_payloads("truth"))
def test_fuzz_truth_decodes_or_raises_decode_error(payload: bytes) -> None:
    _check_decodes_or_rejects(TruthMsg, payload)


# ---------------------------------------------------------------- property round trips

_finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=100, deadline=None)
@given(
    robot_id=st.integers(0, MAX_ROBOTS - 1),
    tick=st.integers(0, 2**48),
    t_s=st.floats(0.0, 1e9),
    xy=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)),
    yaw=st.floats(-100.0, 100.0),
    v=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
)
def test_odom_round_trips_for_any_in_range_values(robot_id, tick, t_s, xy, yaw, v) -> None:
    msg = Odom(robot_id, tick, t_s, xy[0], xy[1], yaw, v[0], v[1])
    assert Odom.from_bytes(msg.to_bytes()) == msg


@settings(max_examples=100, deadline=None)
@given(
    beams=st.integers(8, 300),
    data=st.data(),
)
def test_scan_round_trips_for_any_beam_count(beams: int, data: st.DataObject) -> None:
    ranges = np.array(data.draw(st.lists(st.floats(0.0, 1e4, width=32), min_size=beams, max_size=beams)))
    hits = np.array(data.draw(st.lists(st.booleans(), min_size=beams, max_size=beams)), dtype=bool)
    scan = Scan(1, 2, 0.5, -1.0, 0.01, 30.0, ranges, hits)
    out = Scan.from_bytes(scan.to_bytes())
    np.testing.assert_array_equal(out.ranges_m, ranges)
    np.testing.assert_array_equal(out.robot_hit, hits)


@settings(max_examples=100, deadline=None)
@given(
    pairs=st.lists(
        st.tuples(st.integers(0, MAX_ROBOTS - 1), st.integers(0, MAX_ROBOTS - 1), st.floats(0, 1), st.floats(0, 60))
        .filter(lambda r: r[0] != r[1])
        .map(lambda r: Link(min(r[0], r[1]), max(r[0], r[1]), r[2], r[3])),
        max_size=20,
    ),
    model=st.sampled_from(["range", "range+los", "none"]),
)
def test_links_round_trip_for_any_valid_table(pairs: list[Link], model: str) -> None:
    msg = Links(5, 0.5, model, tuple(pairs))
    assert Links.from_bytes(msg.to_bytes()) == msg


@settings(max_examples=100, deadline=None)
@given(
    positions=st.dictionaries(st.integers(0, MAX_ROBOTS - 1), st.tuples(_finite, _finite), min_size=1, max_size=30),
    data=st.data(),
)
def test_truth_round_trips_for_any_valid_team(positions: dict[int, tuple[float, float]], data: st.DataObject) -> None:
    ids = sorted(positions)
    edges = data.draw(st.lists(st.tuples(st.sampled_from(ids), st.sampled_from(ids)), max_size=20))
    msg = TruthMsg(3, 0.3, positions, tuple(edges), False, 0.0, 1.0, 5)
    assert TruthMsg.from_bytes(msg.to_bytes()) == msg


def test_float32_rounding_is_what_scan_applies() -> None:
    value = 0.1
    scan = Scan(0, 0, 0.0, 0.0, 0.1, 5.0, np.full(8, value), np.zeros(8, dtype=bool))
    out = Scan.from_bytes(scan.to_bytes())
    assert out.ranges_m[0] == _f32(value) != value


@pytest.mark.parametrize(("row", "why"), [
    ([2, 2, 0.0, 0.0], r"links\[1\]: a robot cannot link to itself"),
    ([True, 2, 0.0, 0.0], r"links\[1\]\.a: expected an integer"),
    ([1, 2, float("nan"), 0.0], r"links\[1\]\.loss: must be finite"),
    ([1, 2, 1.5, 0.0], r"links\[1\]\.loss: 1.5 outside"),
    ([1, 2, 0.0, -1.0], r"links\[1\]\.delay_s"),
    ([1, 5000, 0.0, 0.0], r"links\[1\]\.b"),
    ([1, 2, 0.0], r"links\[1\]: expected \[a, b, loss, delay_s, jitter_s\]"),
])
def test_links_decoder_names_the_bad_row(row, why):
    good = Links(3, 0.3, "range", (Link(0, 1, 0.1, 0.02),)).to_bytes()
    d = msgpack.unpackb(good)
    d["links"].append(row)
    with pytest.raises(DecodeError, match=why):
        Links.from_bytes(msgpack.packb(d))
    back = Links.from_bytes(good)
    assert back.links == (Link(0, 1, 0.1, 0.02),) and back.tick == 3
