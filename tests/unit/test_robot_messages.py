"""State, estimator-round, goal and telemetry messages: round trips and hostile input."""

from __future__ import annotations

import dataclasses
import math
import struct

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from realm_swarm.estimator import MAX_RESULTS, EstimatorVars, PeriodResult
from realm_swarm.robot_messages import Est, Goal, State, Telemetry
from realm_swarm.visibility import VisibleRegion
from realm_swarm.wire import DecodeError
from tests.fuzz import fuzz_settings


def region_bytes() -> bytes:
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    return VisibleRegion.from_scan(np.full(90, 4.0), angles, 10.0, 150.0).to_bytes()


def state(**kw) -> State:
    base = dict(robot_id=2, tick=7, t_s=0.7, x_m=1.0, y_m=-2.0, yaw_rad=0.1, region=region_bytes(), gamma=0.9,
                role="leader", goal_dist_m=3.5, lambda2_est=0.8, trusted=True)
    base.update(kw)
    return State(**base)


def test_state_round_trips_and_its_region_decodes():
    s = state()
    back = State.from_bytes(s.to_bytes())
    assert back == s
    assert back.visible_region().is_visible(np.array([1.0, 0.0]))



def test_every_state_field_comes_back_in_its_place_and_ints_in_float_fields_too():
    # Distinct values in every field: a decoder that set one field from another's value fails.
    trail = np.array([[1.0, 2.0], [3.0, 4.0]], dtype="<f4").tobytes()
    s = state(hops=3, route_cost=12.5, parent=4, trail_seq=99, trail=trail, pull=5, gamma=0.25, goal_dist_m=-1.0)
    back = State.from_bytes(s.to_bytes())
    assert back == s
    names = [f.name for f in dataclasses.fields(State)]
    assert [getattr(back, n) for n in names] == [getattr(s, n) for n in names]
    assert back.team_records() == s.team_records()
    # A sender that writes integral numbers as msgpack ints (another implementation) decodes the same.
    d = msgpack.unpackb(s.to_bytes(), raw=False)
    d.update(x_m=3, t_s=1, route_cost=-1)
    back = State.from_bytes(msgpack.packb(d, use_bin_type=True))
    assert (back.x_m, back.t_s, back.route_cost) == (3.0, 1.0, -1.0) and type(back.x_m) is float
    # Bad scalars are still named (the checks behind the fast path).
    for key, value in (("tick", -1), ("hops", 17.0), ("pull", -2), ("trusted", 1), ("yaw_rad", math.inf),
                       ("t_s", math.nan), ("lambda2_est", -0.5), ("robot_id", True)):
        bad = dict(d, **{key: value})
        with pytest.raises(DecodeError, match=f"state.{key}"):
            State.from_bytes(msgpack.packb(bad, use_bin_type=True))

@pytest.mark.parametrize(
    ("change", "needle"),
    [({"role": "boss"}, "state.role"), ({"gamma": 1.5}, "state.gamma"), ({"region": b"junk"}, "state.region"),
     ({"x_m": math.nan}, "state.x_m")],
)
def test_state_rejects_bad_fields(change, needle):
    with pytest.raises(DecodeError, match=needle):
        State.from_bytes(state(**change).to_bytes())


def test_est_round_trips():
    v = EstimatorVars(3, 1, 42, -0.25, {3: (-0.25, 0.0625, 0.1, 0.2, 1.5, 0.0), 0: (0.5, 0.25, -0.2, 0.3, 2.0, 4.0)})
    back = Est.from_bytes(Est(v).to_bytes()).vars
    assert back == v


def _result(period: int, **change: float) -> PeriodResult:
    fields = {"mean": 0.1, "max_dev": 1.2, "norm2": 2.0, "lambda2": 0.6, "residual": 0.01, "top_degree": 2.0,
              "min_degree": 1.0, "reused": 0.0, **change}
    return PeriodResult(period, period - 1, **fields)


def test_est_round_trips_generations_and_flooded_results():
    collapsed = _result(9, max_dev=0.0, norm2=0.0, lambda2=0.0, residual=math.inf)
    v = EstimatorVars(3, 1, 42, -0.25, {3: (-0.25, 0.0625, 0.1, 0.2, 1.5, 0.0)}, {0: 0.5}, gen=9, table_period=10,
                      table_gen=9, results=(_result(8), collapsed))
    back = Est.from_bytes(Est(v).to_bytes()).vars
    assert back == v and back.results[1].collapsed


def test_est_without_the_loss_fields_decodes_with_none_of_them():
    raw = msgpack.unpackb(Est(EstimatorVars(3, 1, 42, -0.25, {})).to_bytes())
    for key in ("gen", "table_period", "table_gen", "results"):
        del raw[key]
    back = Est.from_bytes(msgpack.packb(raw)).vars
    assert (back.gen, back.table_period, back.table_gen, back.results) == (-1, -1, -1, ())


@pytest.mark.parametrize(
    ("results", "needle"),
    [
        ((_result(5, lambda2=math.nan),), "NaN"),
        ((_result(5, mean=math.inf),), "NaN, infinite"),
        ((_result(5, residual=-1.0),), "out of range"),
        ((_result(5, min_degree=3.0),), "out of range"),  # least degree above the top one
        ((_result(5), _result(5)), "distinct"),
        (tuple(_result(p) for p in range(MAX_RESULTS + 1)), "at most"),
    ],
)
def test_est_rejects_bad_results(results, needle):
    payload = Est(EstimatorVars(3, 1, 42, -0.25, {}, results=results)).to_bytes()
    with pytest.raises(DecodeError, match=needle):
        Est.from_bytes(payload)


def test_est_carries_the_senders_degree_and_drifts_and_an_older_sender_has_neither():
    v = EstimatorVars(3, 1, 42, -0.25, {}, degree=2.75, drifts=((4, 0.125), (5, 0.0)))
    back = Est.from_bytes(Est(v).to_bytes()).vars
    assert (back.degree, back.drifts) == (2.75, ((4, 0.125), (5, 0.0)))
    raw = msgpack.unpackb(Est(v).to_bytes())
    for key in ("degree", "drifts"):
        del raw[key]
    back = Est.from_bytes(msgpack.packb(raw)).vars
    assert (back.degree, back.drifts) == (-1.0, ())


@pytest.mark.parametrize("value", [math.nan, math.inf, -0.5, 1e9, "2", True, None])
def test_est_rejects_a_bad_degree(value):
    raw = msgpack.unpackb(Est(EstimatorVars(3, 1, 42, -0.25, {})).to_bytes())
    with pytest.raises(DecodeError, match="degree"):
        Est.from_bytes(msgpack.packb(dict(raw, degree=value)))


@pytest.mark.parametrize("drifts", [((1, math.nan),), ((1, -0.5),), ((-1, 0.5),), ((1, 1e9),), ((2, 0.1), (2, 0.2)),
                                    tuple((p, 0.1) for p in range(5))])
def test_est_rejects_bad_drifts(drifts):
    raw = msgpack.unpackb(Est(EstimatorVars(3, 1, 42, -0.25, {})).to_bytes())
    packed = b"".join(struct.pack("<qd", p, d) for p, d in drifts)
    with pytest.raises(DecodeError, match="drifts"):
        Est.from_bytes(msgpack.packb(dict(raw, drifts=packed)))
    with pytest.raises(DecodeError, match="drifts"):
        Est.from_bytes(msgpack.packb(dict(raw, drifts="x")))


def test_est_rejects_bad_generations():
    raw = msgpack.unpackb(Est(EstimatorVars(3, 1, 42, -0.25, {})).to_bytes())
    for key, value in [("gen", -2), ("table_period", "3"), ("table_gen", 2**63), ("results", [1, 2])]:
        with pytest.raises(DecodeError, match=key):
            Est.from_bytes(msgpack.packb(dict(raw, **{key: value})))


def test_est_rejects_malformed_tables():
    v = EstimatorVars(3, 1, 42, -0.25, {3: (-0.25, 0.0625, 0.1, 0.2, 1.5, 0.0)})
    raw = msgpack.unpackb(Est(v).to_bytes())
    for key, value, needle in [
        ("table_terms", np.array([[1.0, -1.0, 0.0, 0.0, 1.0, 0.0]]).tobytes(), "outside its range"),  # x^2 < 0
        ("table_terms", np.array([[np.nan, 1.0, 0.0, 0.0, 1.0, 0.0]]).tobytes(), "NaN"),
        ("table_terms", b"\x00" * 24, "rows of 6"),
        ("table_ids", b"\x03", "uint16"),
        ("table_ids", np.array([9999], dtype="<u2").tobytes(), "below"),
        ("table_ids", [3], "uint16"),
    ]:
        bad = dict(raw)
        bad[key] = value
        with pytest.raises(DecodeError, match=needle):
            Est.from_bytes(msgpack.packb(bad))
    two = dict(raw, table_ids=np.array([3, 3], dtype="<u2").tobytes(), table_terms=np.zeros(12).tobytes())
    with pytest.raises(DecodeError, match="distinct"):
        Est.from_bytes(msgpack.packb(two))


@pytest.mark.parametrize("column", range(6))
@pytest.mark.parametrize("value", [-1e301, 1e301, math.inf, -math.inf, math.nan])
def test_est_rejects_a_bad_term_in_any_column_of_any_row(column, value):
    terms = np.array([[0.5, 0.25, -0.2, 0.3, 2.0, 0.0], [-0.25, 0.0625, 0.1, 0.2, 1.5, 3.0],
                      [0.1, 0.01, 0.0, 0.0, 1.0, 0.0]])
    raw = msgpack.unpackb(Est(EstimatorVars(3, 1, 42, -0.25, {0: (0.0,) * 6})).to_bytes())
    for row in range(3):
        bad = terms.copy()
        bad[row, column] = value
        payload = msgpack.packb(dict(raw, table_ids=np.array([0, 3, 5], dtype="<u2").tobytes(),
                                     table_terms=bad.tobytes()))
        with pytest.raises(DecodeError, match="NaN or inf" if not math.isfinite(value) else "outside its range"):
            Est.from_bytes(payload)
    good = msgpack.packb(dict(raw, table_ids=np.array([0, 3, 5], dtype="<u2").tobytes(), table_terms=terms.tobytes()))
    assert Est.from_bytes(good).vars.table[5] == tuple(terms[2])


def test_flooded_results_and_rows_decoded_again_are_equal_and_not_shared():
    v = EstimatorVars(3, 1, 42, -0.25, {3: (-0.25, 0.0625, 0.1, 0.2, 1.5, 0.0)}, {0: 0.5, 7: 0.25}, gen=9,
                      table_period=10, table_gen=9, results=(_result(8), _result(9)))
    payload = Est(v).to_bytes()
    first = Est.from_bytes(payload).vars
    assert first.row is not None
    first.row[0] = 99.0  # a receiver that changes what it got does not change what the next one gets
    again = Est.from_bytes(payload).vars
    assert again == v and again.results == v.results
    raw = msgpack.unpackb(payload)
    nan_row = [raw["row"][0], np.array([0.5, np.nan]).tobytes()]
    with pytest.raises(DecodeError, match="weights"):
        Est.from_bytes(msgpack.packb(dict(raw, row=nan_row)))
    shifted = [raw["row"][0] + raw["row"][1][:2], raw["row"][1][2:]]  # the same bytes split elsewhere
    with pytest.raises(DecodeError, match="row"):
        Est.from_bytes(msgpack.packb(dict(raw, row=shifted)))


def test_a_flooded_table_decoded_again_is_equal_and_not_shared_and_a_changed_one_is_checked_again():
    terms = {0: (0.5, 0.25, -0.2, 0.3, 2.0, 0.0), 3: (-0.25, 0.0625, 0.1, 0.2, 1.5, 0.0)}
    payload = Est(EstimatorVars(3, 1, 42, -0.25, dict(terms))).to_bytes()
    first = Est.from_bytes(payload).vars
    first.table[0] = (9.0,) * 6  # a receiver that changes what it got does not change what the next one gets
    del first.table[3]
    assert Est.from_bytes(payload).vars.table == terms
    raw = msgpack.unpackb(payload)
    bad = bytearray(raw["table_terms"])
    bad[8:16] = np.array([-1.0]).tobytes()  # x^2 of robot 0 below zero, the ids as before
    with pytest.raises(DecodeError, match="outside its range"):
        Est.from_bytes(msgpack.packb(dict(raw, table_terms=bytes(bad))))
    assert Est.from_bytes(payload).vars.table == terms


def test_state_carries_estimator_variables_for_the_pipelined_exchange():
    region = VisibleRegion.from_scan(np.full(36, 5.0), np.linspace(-np.pi, np.pi, 36, endpoint=False), 10.0, 150.0)
    v = EstimatorVars(2, 7, 11, 0.5, {2: (0.5, 0.25, 0.1, 0.2, 1.0, 0.0), 0: (-0.1, 0.01, 0.0, 0.0, 2.0, 0.0)})
    state = State(2, 10, 1.0, 1.0, 2.0, 0.0, region.to_bytes(), 1.0, "leader", 3.0, 0.4, True, v)
    back = State.from_bytes(state.to_bytes())
    assert back.est == v and back == state
    assert State.from_bytes(dataclasses.replace(state, est=None).to_bytes()).est is None
    raw = msgpack.unpackb(state.to_bytes())
    raw["est"]["robot_id"] = 1
    with pytest.raises(DecodeError, match=r"est\.robot_id"):
        State.from_bytes(msgpack.packb(raw))


@pytest.mark.parametrize(
    "payload",
    [b'{"x": 3, "y": -1.5}', b'  {"x": 3.0, "y": -1.5, "hold_s": 0}', Goal(3.0, -1.5).to_bytes()],
)
def test_goal_parses_json_text_and_msgpack(payload):
    goal = Goal.parse(payload)
    assert (goal.x_m, goal.y_m, goal.hold_s) == (3.0, -1.5, 0.0)


@pytest.mark.parametrize(
    ("payload", "needle"),
    [(b'{"x": 3}', "goal.y"), (b'{"x": "3", "y": 1}', "goal.x"), (b'{"x": NaN, "y": 1}', "goal.x"),
     (b'{"x": 1, "y": 1, "speed": 2}', "unknown field"), (b'{"x": 1, "y": 1, "hold_s": -1}', "hold_s"),
     (b"{not json", "not valid JSON"), (b"[1, 2]", "goal"), (b"x" * 5000, "4096")],
)
def test_bad_goals_are_rejected_with_a_reason(payload, needle):
    with pytest.raises(DecodeError, match=needle):
        Goal.parse(payload)


@pytest.mark.parametrize("goal", [Goal(3.0, -1.5, 2.0, 17), Goal(3.0, -1.5, 2.0, 0), Goal(3.0, -1.5, 2.0)])
def test_goal_sequence_number_round_trips_in_json_and_msgpack_and_is_optional(goal):
    assert Goal.parse(goal.to_bytes()) == goal
    assert Goal.parse(goal.to_json()) == goal
    assert (b'"seq"' in goal.to_json()) == (goal.seq is not None)


def test_goal_sequence_number_from_a_plain_json_client():
    assert Goal.parse(b'{"x": 1, "y": 2, "seq": 1765650000000000000}').seq == 1765650000000000000
    assert Goal.parse(b'{"x": 1, "y": 2, "seq": null}').seq is None


@pytest.mark.parametrize(
    "payload",
    [b'{"x": 1, "y": 1, "seq": -1}', b'{"x": 1, "y": 1, "seq": 1.5}', b'{"x": 1, "y": 1, "seq": "7"}',
     b'{"x": 1, "y": 1, "seq": true}', b'{"x": 1, "y": 1, "seq": 9223372036854775807}',
     msgpack.packb({"v": 1, "kind": "goal", "x_m": 1.0, "y_m": 1.0, "hold_s": 0.0, "seq": [1]})],
)
def test_bad_goal_sequence_numbers_are_rejected_with_a_reason(payload):
    with pytest.raises(DecodeError, match=r"goal\.seq"):
        Goal.parse(payload)


def test_telemetry_round_trips():
    t = Telemetry(1, 5, 0.5, 0.7, -0.3, True, {0: 0.5, 2: 0.25}, {0: 1.0, 2: 0.5}, 0.2, 0.8, 1.5, "follower", 3, 900)
    assert Telemetry.from_bytes(t.to_bytes()) == t


def test_telemetry_failsafe_fields_round_trip_and_are_optional_on_the_wire():
    t = Telemetry(1, 5, 0.5, 0.7, -0.3, True, {}, {}, 0.2, 0.8, 1.5, "leader", 0, 10, failsafe_holds=2,
                  link_losses=1, holding=True)
    assert Telemetry.from_bytes(t.to_bytes()) == t
    old = msgpack.unpackb(t.to_bytes())
    for key in ("failsafe_holds", "link_losses", "holding"):
        del old[key]
    back = Telemetry.from_bytes(msgpack.packb(old))  # a sender from before the MAVLink adapter
    assert back == dataclasses.replace(t, failsafe_holds=0, link_losses=0, holding=False)
    bad = msgpack.unpackb(t.to_bytes())
    bad["failsafe_holds"] = -1
    with pytest.raises(DecodeError, match="failsafe_holds"):
        Telemetry.from_bytes(msgpack.packb(bad))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**63 - 1) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


@fuzz_settings(200)
@given(st.binary(max_size=300) | json_values.map(lambda v: msgpack.packb(v, use_bin_type=True)))
def test_fuzz_every_robot_decoder_raises_only_decode_error(payload):
    for decode in (State.from_bytes, Est.from_bytes, Telemetry.from_bytes, Goal.parse):
        try:
            decode(payload)
        except DecodeError:
            pass


FIELDS = {
    "state": list(State.__dataclass_fields__),
    "est": ["robot_id", "epoch", "round", "x", "table"],
    "telemetry": list(Telemetry.__dataclass_fields__),
}


@fuzz_settings(300)
@given(st.sampled_from(sorted(FIELDS)), st.data())
def test_fuzz_right_header_random_fields_raise_only_decode_error(kind, data):
    body = {"v": 1, "kind": kind}
    for name in FIELDS[kind]:
        if data.draw(st.booleans()):
            body[name] = data.draw(json_values | st.binary(max_size=20))
    payload = msgpack.packb(body, use_bin_type=True)
    decode = {"state": State.from_bytes, "est": Est.from_bytes, "telemetry": Telemetry.from_bytes}[kind]
    try:
        decode(payload)
    except DecodeError:
        pass


def test_a_region_sent_again_is_decoded_once_and_a_bad_one_is_refused_every_time():
    """A robot standing still sends the same region bytes every tick: the receiver decodes them once."""
    a = State.from_bytes(state(tick=7).to_bytes())
    b = State.from_bytes(state(tick=8).to_bytes())
    assert a.visible_region() is b.visible_region()
    bad = state(region=b"\x81\xa1v\x63")
    for _ in range(2):
        with pytest.raises(DecodeError, match=r"state\.region"):
            bad.visible_region()


def test_a_remembered_los_distance_is_the_computed_one_and_its_gradient_a_copy():
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    region = VisibleRegion.from_scan(np.full(90, 4.0), angles, 10.0, 150.0)
    fresh = VisibleRegion.from_scan(np.full(90, 4.0), angles, 10.0, 150.0)
    q = np.array([1.5, -0.5])
    v1, g1 = region.los_distance(q)
    g1[:] = 99.0  # the caller's array: the remembered one is not touched
    v2, g2 = region.los_distance(q)
    v3, g3 = fresh.los_distance(q)
    assert v1 == v2 == v3 and np.array_equal(g2, g3)
    assert region.los_distance(-q)[0] == fresh.los_distance(-q)[0]


def test_an_older_senders_tables_and_results_without_the_reused_count_read_as_unknown():
    v = EstimatorVars(3, 1, 42, -0.25, {3: (-0.25, 0.0625, 0.1, 0.2, 1.5, 0.0)}, results=(_result(8),))
    raw = msgpack.unpackb(Est(v).to_bytes())
    old_terms = np.array([[-0.25, 0.0625, 0.1, 0.2, 1.5]]).tobytes()  # 5 float64 a row
    old_result = struct.pack("<2q7d", 8, 7, 0.1, 1.2, 2.0, 0.6, 0.01, 2.0, 1.0)  # no reused count
    back = Est.from_bytes(msgpack.packb(dict(raw, table_terms=old_terms, results=old_result))).vars
    assert back.table == {3: (-0.25, 0.0625, 0.1, 0.2, 1.5, 1.0)}
    assert back.results == (_result(8, reused=1.0),)  # unknown: no momentum after it
    assert Est.from_bytes(Est(v).to_bytes()).vars.results[0].reused == 0.0
    with pytest.raises(ValueError, match="6 numbers"):
        Est(EstimatorVars(3, 1, 42, -0.25, {3: (-0.25, 0.0625, 0.1, 0.2, 1.5)})).to_bytes()  # type: ignore[dict-item]
