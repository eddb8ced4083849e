"""Per-peer subscriptions from the sim's radio tables (agents/peer_links.py)."""

from __future__ import annotations

import pytest

from agents.peer_links import PeerSubscriptions
from realm_swarm.messages import Link, Links
from realm_swarm.radio import RELINK_TICKS
from realm_swarm.wire import DecodeError, pack

ME = 2


class _Recorder:
    def __init__(self) -> None:
        self.subscribed: set[int] = set()
        self.calls: list[tuple[str, int]] = []

    def sub(self, j: int) -> None:
        assert j not in self.subscribed and j != ME
        self.subscribed.add(j)
        self.calls.append(("+", j))

    def unsub(self, j: int) -> None:
        self.subscribed.remove(j)
        self.calls.append(("-", j))


def _subs() -> tuple[PeerSubscriptions, _Recorder]:
    rec = _Recorder()
    return PeerSubscriptions(ME, rec.sub, rec.unsub), rec


def _table(tick: int, linked: tuple[tuple[int, int], ...] = (), forming: tuple[tuple[int, int], ...] = ()) -> Links:
    return Links(tick, 0.1 * tick, "range+los", tuple(Link(a, b) for a, b in linked), forming)


def test_subscribes_to_linked_and_forming_peers_only() -> None:
    subs, rec = _subs()
    subs.update(_table(0, linked=((1, ME), (3, 4)), forming=((ME, 5), (0, 1))))
    assert rec.subscribed == subs.peers == {1, 5}  # 3-4 and 0-1 do not involve this robot


def test_a_peer_out_of_reach_is_kept_relink_ticks_then_dropped() -> None:
    subs, rec = _subs()
    subs.update(_table(0, linked=((1, ME),)))
    for t in range(1, RELINK_TICKS + 1):  # last in reach at tick 0
        subs.update(_table(t))
        assert rec.subscribed == {1}, t
    subs.update(_table(RELINK_TICKS + 1))
    assert rec.subscribed == set()
    assert rec.calls == [("+", 1), ("-", 1)]


def test_a_link_back_within_relink_ticks_finds_its_subscription() -> None:
    subs, rec = _subs()
    subs.update(_table(0, linked=((1, ME),)))
    subs.update(_table(RELINK_TICKS, linked=()))
    subs.update(_table(RELINK_TICKS + 1, linked=((1, ME),)))
    assert rec.calls == [("+", 1)]


def test_tables_that_skip_unchanged_ticks_count_a_peer_in_reach_until_the_change() -> None:
    # The sim sends a table when it changes: 0-2 was up from tick 0 through tick 49.
    subs, rec = _subs()
    subs.update(_table(0, linked=((0, ME),)))
    subs.update(_table(50))
    subs.update(_table(49 + RELINK_TICKS))
    assert rec.subscribed == {0}
    subs.update(_table(50 + RELINK_TICKS))
    assert rec.subscribed == set()


def test_an_older_or_repeated_table_changes_nothing() -> None:
    subs, rec = _subs()
    subs.update(_table(10, linked=((1, ME),)))
    subs.update(_table(10, linked=((1, ME),)))  # a lockstep resend
    subs.update(_table(3))
    assert rec.calls == [("+", 1)]


def test_links_forming_round_trips_and_is_validated() -> None:
    msg = Links(4, 0.4, "range", (Link(0, 1),), ((1, 3), (0, 2)))
    assert Links.from_bytes(msg.to_bytes()) == msg
    assert Links.from_bytes(Links(4, 0.4, "range", ()).to_bytes()).forming == ()
    for bad in ([[1, 1]], [[0]], [[0, -1]], [[0, True]], "x", [[0, 1.0]], [[0, 5000]]):
        payload = pack("links", {"tick": 1, "t_s": 0.1, "model": "range", "links": [], "forming": bad})
        with pytest.raises(DecodeError, match=r"links\.forming"):
            Links.from_bytes(payload)


def test_a_robot_decodes_only_its_own_links_and_still_rejects_its_bad_rows() -> None:
    table = Links(7, 0.7, "range", (Link(0, 1, 0.1), Link(1, 2), Link(2, 3, 0.0, 0.05), Link(0, 3)))
    mine = Links.from_bytes(table.to_bytes(), only=3)
    assert mine.links == (Link(2, 3, 0.0, 0.05), Link(0, 3))
    assert (mine.tick, mine.t_s, mine.model) == (7, 0.7, "range")
    assert Links.from_bytes(table.to_bytes(), only=9).links == ()
    # A row naming robot 3 is checked as before; garbage that is no row at all is never skipped.
    for rows in ([[3, 1, 2.0, 0.0]], [[1, 3, 0.0, float("nan")]], [[3, 3, 0.0, 0.0]], [[True, 3, 0.0, 0.0]],
                 ["x"], [[3]]):
        payload = pack("links", {"tick": 1, "t_s": 0.1, "model": "range", "links": [[0, 1, 0.0, 0.0], *rows]})
        with pytest.raises(DecodeError, match=r"links"):
            Links.from_bytes(payload, only=3)
