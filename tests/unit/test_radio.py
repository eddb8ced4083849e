"""The agent-side radio filter: unlinked peers dropped, seeded loss, delay queue in order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from realm_swarm.messages import Link, Links
from realm_swarm.radio import RadioFilter, RadioStats

SELF = 2


def _links(*pairs: Link, tick: int = 0) -> Links:
    return Links(tick, 0.1 * tick, "range+los", tuple(pairs))


def _radio(seed: int = 0, links: Links | None = None) -> RadioFilter[str]:
    radio: RadioFilter[str] = RadioFilter(SELF, np.random.default_rng(seed))
    if links is not None:
        radio.update(links)
    return radio


def test_nothing_is_admitted_before_the_first_links_table() -> None:
    radio = _radio()
    for peer in (0, 1, 3):
        radio.offer(peer, f"from {peer}", now_s=0.0)
        assert not radio.linked(peer)
    assert radio.release(1e9) == []
    assert radio.stats == RadioStats(admitted=0, unlinked=0, lost=0, no_links_yet=3)


def test_unlinked_peer_is_dropped_and_counted() -> None:
    radio = _radio(links=_links(Link(1, SELF), Link(3, 4)))
    radio.offer(3, "not mine: 3-4 does not involve me", 0.0)
    radio.offer(0, "never linked", 0.0)
    assert radio.release(10.0) == []
    assert radio.stats.unlinked == 2 and radio.stats.admitted == 0 and radio.stats.no_links_yet == 0
    assert not radio.linked(3) and not radio.linked(0) and not radio.linked(4)


def test_linked_peer_is_admitted_from_either_end_of_the_pair() -> None:
    radio = _radio(links=_links(Link(1, SELF), Link(SELF, 5)))
    assert radio.linked(1) and radio.linked(5)
    radio.offer(1, "low end", 0.0)
    radio.offer(5, "high end", 0.0)
    assert radio.release(0.0) == ["low end", "high end"]
    assert radio.stats == RadioStats(admitted=2)


def test_empty_links_table_drops_everyone_as_unlinked() -> None:
    radio = _radio(links=_links())
    radio.offer(1, "x", 0.0)
    assert radio.release(1.0) == []
    assert radio.stats.unlinked == 1 and radio.stats.no_links_yet == 0


def test_release_counts_admitted_once_per_item() -> None:
    radio = _radio(links=_links(Link(1, SELF)))
    for k in range(5):
        radio.offer(1, str(k), 0.0)
    assert radio.release(0.0) == ["0", "1", "2", "3", "4"]
    assert radio.release(0.0) == []
    assert radio.stats.admitted == 5


def test_zero_loss_link_never_loses_and_does_not_draw_from_the_rng() -> None:
    rng = np.random.default_rng(3)
    radio: RadioFilter[int] = RadioFilter(SELF, rng)
    radio.update(_links(Link(1, SELF, loss=0.0)))
    for k in range(1000):
        radio.offer(1, k, 0.0)
    assert radio.release(0.0) == list(range(1000))
    assert radio.stats.lost == 0
    assert rng.random() == np.random.default_rng(3).random()


def test_certain_loss_link_loses_everything() -> None:
    radio = _radio(links=_links(Link(1, SELF, loss=1.0)))
    for _ in range(100):
        radio.offer(1, "gone", 0.0)
    assert radio.release(1.0) == []
    assert radio.stats.lost == 100 and radio.stats.admitted == 0


def _lossy_run(seed: int, n: int = 10_000, loss: float = 0.5) -> tuple[RadioStats, list[int]]:
    radio: RadioFilter[int] = RadioFilter(SELF, np.random.default_rng(seed))
    radio.update(_links(Link(1, SELF, loss=loss)))
    for k in range(n):
        radio.offer(1, k, 0.0)
    return radio.stats, radio.release(0.0)


@pytest.mark.parametrize("loss", [0.5, 0.1, 0.9])
def test_lost_fraction_matches_link_loss_within_three_sigma(loss: float) -> None:
    n = 10_000
    stats, kept = _lossy_run(seed=12345, n=n, loss=loss)
    sigma = math.sqrt(loss * (1 - loss) / n)
    assert abs(stats.lost / n - loss) < 3 * sigma
    assert stats.lost + len(kept) == n and stats.admitted == len(kept)
    assert kept == sorted(kept)  # survivors keep their order


def test_same_seed_gives_the_same_losses() -> None:
    a_stats, a_kept = _lossy_run(seed=7)
    b_stats, b_kept = _lossy_run(seed=7)
    assert a_stats == b_stats and a_kept == b_kept


def test_different_seeds_give_different_losses() -> None:
    _, a_kept = _lossy_run(seed=7)
    _, b_kept = _lossy_run(seed=8)
    assert a_kept != b_kept


def test_loss_applies_per_link() -> None:
    radio: RadioFilter[tuple[int, int]] = RadioFilter(SELF, np.random.default_rng(0))
    radio.update(_links(Link(1, SELF, loss=1.0), Link(SELF, 3, loss=0.0)))
    for k in range(50):
        radio.offer(1, (1, k), 0.0)
        radio.offer(3, (3, k), 0.0)
    out = radio.release(0.0)
    assert out == [(3, k) for k in range(50)]
    assert radio.stats.lost == 50


def test_delayed_item_is_released_only_once_its_delay_has_passed() -> None:
    radio = _radio(links=_links(Link(1, SELF, delay_s=0.5)))
    radio.offer(1, "late", now_s=10.0)
    assert radio.release(10.0) == []
    assert radio.release(10.25) == []
    assert radio.release(np.nextafter(10.5, 0.0)) == []
    assert radio.stats.admitted == 0
    assert radio.release(10.5) == ["late"]
    assert radio.release(11.0) == []
    assert radio.stats.admitted == 1


def test_delayed_items_come_out_in_arrival_order() -> None:
    # Times are exact binary fractions so "t + delay" has no rounding.
    radio = _radio(links=_links(Link(1, SELF, delay_s=0.25)))
    for k, t in enumerate([0.0, 0.0, 0.125, 0.125, 0.375]):
        radio.offer(1, f"m{k}@{t}", now_s=t)
    assert radio.release(0.125) == []
    assert radio.release(0.25) == ["m0@0.0", "m1@0.0"]
    assert radio.release(0.375) == ["m2@0.125", "m3@0.125"]
    assert radio.release(0.5) == []
    assert radio.release(0.625) == ["m4@0.375"]


def test_many_equal_due_times_keep_arrival_order() -> None:
    radio: RadioFilter[int] = RadioFilter(SELF, np.random.default_rng(0))
    radio.update(_links(Link(1, SELF, delay_s=1.0), Link(3, SELF, delay_s=1.0)))
    for k in range(200):
        radio.offer(1 if k % 3 else 3, k, now_s=0.0)
    assert radio.release(1.0) == list(range(200))


def test_links_with_different_delays_release_by_due_time() -> None:
    radio = _radio(links=_links(Link(1, SELF, delay_s=1.0), Link(SELF, 3, delay_s=0.0)))
    radio.offer(1, "slow", now_s=0.0)
    radio.offer(3, "fast", now_s=0.5)
    assert radio.release(0.5) == ["fast"]
    assert radio.release(1.0) == ["slow"]


def test_new_links_table_removes_a_peer() -> None:
    radio = _radio(links=_links(Link(1, SELF), Link(SELF, 3), tick=1))
    radio.offer(1, "a", 0.0)
    radio.offer(3, "b", 0.0)
    radio.update(_links(Link(SELF, 3), tick=2))
    assert not radio.linked(1) and radio.linked(3)
    radio.offer(1, "c", 0.1)
    radio.offer(3, "d", 0.1)
    assert radio.release(1.0) == ["a", "b", "d"]
    assert radio.stats.unlinked == 1 and radio.stats.admitted == 3


def test_new_links_table_adds_a_peer_and_updates_its_parameters() -> None:
    radio = _radio(links=_links(Link(1, SELF)))
    assert not radio.linked(4)
    radio.update(_links(Link(1, SELF, delay_s=2.0), Link(SELF, 4)))
    assert radio.linked(4)
    radio.offer(1, "delayed now", 0.0)
    radio.offer(4, "new peer", 0.0)
    assert radio.release(1.0) == ["new peer"]
    assert radio.release(2.0) == ["delayed now"]


def test_own_messages_are_not_admitted_as_a_peer() -> None:
    radio = _radio(links=_links(Link(1, SELF)))
    assert not radio.linked(SELF)
    radio.offer(SELF, "echo", 0.0)
    assert radio.release(1.0) == [] and radio.stats.unlinked == 1


def test_filters_do_not_share_state() -> None:
    a, b = _radio(), _radio()
    a.update(_links(Link(1, SELF)))
    a.offer(1, "x", 0.0)
    assert not b.linked(1) and b.release(1.0) == [] and b.stats == RadioStats()


def test_lossless_only_while_no_link_of_this_robot_drops_messages() -> None:
    # (Lockstep waits for a late neighbour over lossless links: a missing message is only late.)
    assert _radio().lossless()
    assert _radio(links=_links(Link(1, SELF), Link(SELF, 5, delay_s=0.05))).lossless()
    assert not _radio(links=_links(Link(1, SELF), Link(SELF, 5, loss=0.2))).lossless()
    assert _radio(links=_links(Link(1, SELF), Link(3, 4, loss=0.2))).lossless()  # 3-4 is not mine
