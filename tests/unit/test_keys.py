"""Zenoh key expressions: the exact DESIGN layout, parse round trips, and rejection of bad names and keys."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from realm_swarm import keys
from realm_swarm.keys import ROBOT_TOPICS, SIM_TOPICS, RobotKey, check_swarm, parse_alive, parse_robot


@pytest.mark.parametrize(
    ("topic", "expected"),
    [
        ("scan", "realm/blue/robot/3/scan"),
        ("odom", "realm/blue/robot/3/odom"),
        ("cmd_vel", "realm/blue/robot/3/cmd_vel"),
        ("state", "realm/blue/robot/3/state"),
        ("est", "realm/blue/robot/3/est"),
        ("goal", "realm/blue/robot/3/goal"),
        ("telemetry", "realm/blue/robot/3/telemetry"),
    ],
)
def test_robot_keys_follow_the_design_layout(topic: str, expected: str) -> None:
    assert keys.robot("blue", 3, topic) == expected  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("topic", "expected"),
    [("truth", "realm/blue/sim/truth"), ("links", "realm/blue/sim/links"), ("clock", "realm/blue/sim/clock")],
)
def test_sim_keys_follow_the_design_layout(topic: str, expected: str) -> None:
    assert keys.sim("blue", topic) == expected  # type: ignore[arg-type]


def test_topic_lists_are_exactly_the_design_topics() -> None:
    # DESIGN's topics plus "map" (map deltas between one-hop neighbours, exploration issue)
    assert ROBOT_TOPICS == ("scan", "odom", "cmd_vel", "state", "est", "goal", "telemetry", "map")
    assert SIM_TOPICS == ("truth", "links", "clock")


def test_liveliness_keys_follow_the_design_layout() -> None:
    assert keys.alive("realm", 0) == "realm/realm/alive/0"
    assert keys.alive("team-7_b", 1023) == "realm/team-7_b/alive/1023"
    assert keys.alive_all("team-7_b") == "realm/team-7_b/alive/*"


def test_wildcards_match_one_chunk_per_robot() -> None:
    assert keys.robots_all("blue", "state") == "realm/blue/robot/*/state"
    assert keys.robots_all("blue", "cmd_vel") == "realm/blue/robot/*/cmd_vel"


def test_numpy_integer_ids_are_written_as_plain_integers() -> None:
    assert keys.robot("blue", np.int64(12), "scan") == "realm/blue/robot/12/scan"
    assert keys.alive("blue", np.uint16(5)) == "realm/blue/alive/5"


@settings(max_examples=200, deadline=None)
@given(
    swarm=st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True),
    robot_id=st.integers(0, 999_999),
    topic=st.sampled_from(ROBOT_TOPICS),
)
def test_parse_robot_inverts_robot(swarm: str, robot_id: int, topic: str) -> None:
    key = keys.robot(swarm, robot_id, topic)  # type: ignore[arg-type]
    assert parse_robot(key) == RobotKey(swarm, robot_id, topic)


@settings(max_examples=200, deadline=None)
@given(swarm=st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True), robot_id=st.integers(0, 999_999))
def test_parse_alive_inverts_alive(swarm: str, robot_id: int) -> None:
    assert parse_alive(keys.alive(swarm, robot_id)) == robot_id


def _good_or_bad(good: list[str], bad: list[str]) -> st.SearchStrategy[str]:
    return st.sampled_from(good) | st.sampled_from(bad)


_BAD_IDS = ["", "*", "03", "007", "-1", "+1", "1.0", " 3", "3\n", "1234567", "\u0663", "\u00b2", "\uff13"]
_keyish = st.tuples(
    _good_or_bad(["realm"], ["Realm", "", "realm "]),
    _good_or_bad(["blue", "a-b_1", "0"], ["", "*", "**", "a b", "a.b", "x\n"]),
    _good_or_bad(["robot", "alive"], ["sim", "robots", ""]),
    _good_or_bad(["0", "3", "1023", "999999"], _BAD_IDS),
    st.lists(_good_or_bad(list(ROBOT_TOPICS), ["Scan", "truth", "", "*"]), max_size=2),
).map(lambda t: "/".join([*t[:4], *t[4]]))


@settings(max_examples=300, deadline=None)
@given(
    key=st.text(st.sampled_from("realm/robotaliv0123456789_-*$\n\u0663\u00b2scanodomcmd_vel"), max_size=40) | _keyish
)
def test_parse_accepts_only_canonical_keys(key: str) -> None:
    # Whatever parses is exactly what the builder would produce for it: one key per robot and topic.
    try:
        parsed = parse_robot(key)
    except ValueError:
        pass
    else:
        assert keys.robot(parsed.swarm, parsed.robot_id, parsed.topic) == key  # type: ignore[arg-type]
    try:
        robot_id = parse_alive(key)
    except ValueError:
        pass
    else:
        assert keys.alive(key.split("/")[1], robot_id) == key


@pytest.mark.parametrize(
    "swarm",
    [
        "",
        "a/b",
        "a b",
        "realm*",
        "**",
        "$*",
        "a?b",
        "a#b",
        "dot.ted",
        "ünïcode",
        "x" * 65,
        "realm\n",
        "\nrealm",
        None,
        7,
    ],
)
def test_bad_swarm_names_are_rejected_by_every_builder(swarm: object) -> None:
    for build in (
        lambda: check_swarm(swarm),  # type: ignore[arg-type]
        lambda: keys.robot(swarm, 0, "scan"),  # type: ignore[arg-type]
        lambda: keys.robots_all(swarm, "scan"),  # type: ignore[arg-type]
        lambda: keys.sim(swarm, "clock"),  # type: ignore[arg-type]
        lambda: keys.alive(swarm, 0),  # type: ignore[arg-type]
        lambda: keys.alive_all(swarm),  # type: ignore[arg-type]
    ):
        with pytest.raises(ValueError, match="swarm name"):
            build()


@pytest.mark.parametrize("swarm", ["a", "realm", "Team_7-b", "0", "-", "_", "x" * 64])
def test_good_swarm_names_are_accepted(swarm: str) -> None:
    assert check_swarm(swarm) == swarm


@pytest.mark.parametrize(
    "key",
    [
        "",
        "realm",
        "realm/blue/robot/3",
        "realm/blue/robot/3/scan/extra",
        "realm/blue/robot//scan",
        "realm/blue/robot/*/scan",
        "realm/blue/robot/-1/scan",
        "realm/blue/robot/+1/scan",
        "realm/blue/robot/1.0/scan",
        "realm/blue/robot/ 1/scan",
        "realm/blue/robot/03/scan",
        "realm/blue/robot/1234567/scan",
        "realm/blue/robot/\u0663/scan",  # Arabic-Indic digit three
        "realm/blue/robot/\u00b2/scan",  # superscript two
        "realm/blue/robot/3/lidar",
        "realm/blue/robot/3/Scan",
        "realm/blue/robots/3/scan",
        "realm/blue/sim/3/scan",
        "Realm/blue/robot/3/scan",
        "other/blue/robot/3/scan",
        "realm/a b/robot/3/scan",
        "realm//robot/3/scan",
        "realm/*/robot/3/scan",
        "/realm/blue/robot/3/scan",
        "realm/blue/robot/3/scan/",
        "realm/blue/alive/3",
    ],
)
def test_malformed_robot_keys_are_rejected(key: str) -> None:
    with pytest.raises(ValueError):
        parse_robot(key)


@pytest.mark.parametrize(
    "key",
    [
        "",
        "realm/blue/alive",
        "realm/blue/alive/",
        "realm/blue/alive/*",
        "realm/blue/alive/-2",
        "realm/blue/alive/007",
        "realm/blue/alive/1234567",
        "realm/blue/alive/\u0663",
        "realm/blue/alive/3/extra",
        "realm/blue/robot/3",
        "other/blue/alive/3",
        "realm/blue/alive/3\n",
        "realm/a b/alive/3",
        "realm//alive/3",
        "realm/*/alive/3",
    ],
)
def test_malformed_liveliness_keys_are_rejected(key: str) -> None:
    with pytest.raises(ValueError, match="not a liveliness key"):
        parse_alive(key)


def test_robot_key_with_bad_swarm_is_rejected_even_if_shaped_right() -> None:
    with pytest.raises(ValueError, match="swarm name"):
        parse_robot("realm/a.b/robot/3/scan")


def test_largest_and_zero_ids_parse() -> None:
    assert parse_robot("realm/blue/robot/0/goal") == RobotKey("blue", 0, "goal")
    assert parse_robot("realm/blue/robot/999999/est").robot_id == 999_999
    assert parse_alive("realm/blue/alive/0") == 0


def test_parsed_keys_are_remembered_and_bad_ones_are_rejected_every_time() -> None:
    key = "realm/memo/robot/7/state"
    first = parse_robot(key)
    assert parse_robot(key) is first and first == RobotKey("memo", 7, "state")
    for bad in ("realm/memo/robot/07/state", "realm/memo/robot/7/nope", "realm/m emo/robot/7/state"):
        for _ in range(2):  # never remembered: rejected again with the same reason
            with pytest.raises(ValueError):
                parse_robot(bad)
        assert bad not in keys._PARSED
    before = len(keys._PARSED)
    for k in range(keys._MAX_PARSED + 10):
        parse_robot(f"realm/flood/robot/{k}/odom")
    assert len(keys._PARSED) <= max(before, keys._MAX_PARSED)  # bounded whatever keys arrive
