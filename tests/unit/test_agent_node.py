"""Agent nodes against the in-process simulator: estimator, hold-still, goals, roles, liveliness, radio."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.harness import InProcessTeam
from realm_swarm.config import load_config
from realm_swarm.messages import Scan
from realm_swarm.robot_messages import Goal
from sim_server.sim import load_world


def team(*overrides: str, seed: int = 1) -> InProcessTeam:
    cfg = load_config(None, ["robots.count=4", *overrides])
    return InProcessTeam(cfg, load_world(cfg), seed=seed)


def test_robots_hold_still_until_the_estimate_is_trusted_then_it_matches_the_weighted_graph():
    t = team()
    first = t.step()
    assert not any(tel.trusted for tel in first.telemetry)
    assert np.all(first.commands == 0.0)
    for _ in range(10):
        entry = t.step()
    assert all(tel.trusted for tel in entry.telemetry)
    ref = entry.weighted_lambda2
    assert ref > 0.5
    for tel in entry.telemetry:
        assert abs(tel.lambda2_est - ref) / ref < 0.01
    v2 = np.array([tel.v2 for tel in entry.telemetry])
    assert np.linalg.norm(v2) == pytest.approx(1.0, abs=1e-6)


def test_leader_heads_for_its_goal_and_the_team_stays_connected_without_collisions():
    t = team()
    for _ in range(5):
        t.step()
    assert t.goal(0, 7.0, 5.0) is None
    start = t.sim.positions[0].copy()
    connected = []
    for _ in range(60):
        entry = t.step()
        connected.append(entry.obs.truth.connected)
    assert entry.telemetry[0].role == "leader"
    assert all(tel.role == "follower" for tel in entry.telemetry[1:])
    assert t.sim.positions[0, 0] > start[0] + 1.5
    assert all(connected)
    assert t.sim.counters.collisions == 0


def test_goals_outside_the_world_are_rejected_with_a_reason():
    t = team()
    reason = t.nodes[1].on_goal(Goal(50.0, 5.0))
    assert reason is not None and "outside the world" in reason
    assert t.nodes[1].goal is None


def test_a_dead_robot_is_dropped_and_the_estimator_reconverges_for_the_rest():
    t = team()
    for _ in range(8):
        t.step()
    t.kill(3)  # its process is gone; its body stays in the sim
    for _ in range(12):
        entry = t.step()
    assert len(entry.telemetry) == 3
    assert all(3 not in tel.row for tel in entry.telemetry)
    assert all(tel.trusted for tel in entry.telemetry)
    ref = entry.weighted_lambda2
    assert all(abs(tel.lambda2_est - ref) / ref < 0.01 for tel in entry.telemetry)


def test_radio_filter_drops_states_from_robots_out_of_sight():
    # Robots 0 and 1 in the left room, 2 and 3 in the right room, the door out of line.
    starts = "robots.starts=[[2.0, 2.0], [3.0, 2.0], [17.0, 2.0], [18.0, 2.0]]"
    t = team(starts, 'radio.model="range+los"', "radio.comm_range_m=30.0")
    t.step()
    assert set(t.nodes[0].peers) == set()  # links form on the first tick: they carry from the next
    t.step()
    assert set(t.nodes[0].peers) == {1}
    assert set(t.nodes[2].peers) == {3}
    # With the filter off every robot hears every other (as on one machine without the sim's radio).
    t2 = team(starts, 'radio.model="range+los"', "radio.comm_range_m=30.0", "radio.filter=false")
    t2.step()
    assert set(t2.nodes[0].peers) == {1, 2, 3}


def test_a_split_team_never_trusts_its_estimate_and_holds_still():
    starts = "robots.starts=[[2.0, 2.0], [3.0, 2.0], [17.0, 2.0], [18.0, 2.0]]"
    t = team(starts, 'radio.model="range+los"', "radio.comm_range_m=30.0")
    for _ in range(10):
        entry = t.step()
    assert not any(tel.trusted for tel in entry.telemetry)
    assert np.all(entry.commands == 0.0)


def test_auto_exchange_is_sync_in_lockstep_and_for_small_real_time_teams():
    assert not team("run.lockstep=true", "robots.count=12").nodes[0].pipelined
    assert not team("robots.count=8").nodes[0].pipelined
    assert team("robots.count=9").nodes[0].pipelined
    assert team('agent.exchange="pipelined"').nodes[0].pipelined
    assert not team('agent.exchange="sync"', "robots.count=12").nodes[0].pipelined


def test_pipelined_exchange_converges_to_the_weighted_lambda2_of_a_still_team():
    """One estimator round per tick from the neighbours' previous states; a still team is exact."""
    t = team('agent.exchange="pipelined"', "agent.k_c=0.0")
    for _ in range(60):
        entry = t.step()
    assert all(tel.trusted for tel in entry.telemetry)
    for tel in entry.telemetry:
        assert tel.lambda2_est == pytest.approx(entry.weighted_lambda2, rel=1e-3)
    assert all(n.est_missing == 0 for n in t.nodes)  # every previous state was in


def test_a_neighbour_not_heard_this_tick_gives_no_edge():
    """The radio drops a robot out of LoS; its last state must not keep the edge alive."""
    t = team("run.lockstep=true")
    for _ in range(3):
        t.step()
    node = t.nodes[0]
    assert set(node.row_ids) == {1, 2, 3}
    stale = node.peers[3]
    node.peers[3] = dataclasses.replace(stale, state=dataclasses.replace(stale.state, tick=stale.state.tick - 2))
    node.prepare_edges()
    assert 3 not in node.row_ids and set(node.row_ids) == {1, 2}


def test_a_state_lost_on_a_live_link_is_stood_in_for_by_the_previous_one_and_a_dead_link_drops_the_edge():
    t = team("run.lockstep=true")
    for _ in range(3):
        t.step()
    node = t.nodes[0]
    assert set(node.row_ids) == {1, 2, 3} and node.radio.linked(3)
    held = node.peers[3]
    node.peers[3] = dataclasses.replace(held, state=dataclasses.replace(held.state, tick=held.state.tick - 1))
    node.prepare_edges()
    assert 3 in node.row_ids  # the link is up: this tick's state was lost, last tick's stands in
    node.radio._links = {j: p for j, p in (node.radio._links or {}).items() if j != 3}
    node.prepare_edges()
    assert 3 not in node.row_ids  # out of reach: the edge goes at once


def test_a_still_team_under_20_percent_loss_trusts_estimates_that_are_mostly_right():
    """Regression: at 20 % loss this still team's trusted estimates were more than 5 % off on
    69-75 % of trusted robot-ticks (reused nothing, flipped edges on lost states, K4-like
    graph with 1 - eps lambda2 = 0.33); now 19-23 %, with as many trusted robot-ticks."""
    t = team("radio.loss=0.2", "agent.k_c=0.0")
    trusted = errors = 0
    for k in range(80):
        entry = t.step()
        if k >= 20:
            trusted += sum(tel.trusted for tel in entry.telemetry)
            errors += sum(abs(tel.lambda2_est - entry.weighted_lambda2) > 0.05 * entry.weighted_lambda2
                          for tel in entry.telemetry if tel.trusted)
    assert trusted > 0.4 * 60 * 4
    assert errors <= 0.3 * trusted
    assert sum(n.estimator.reused for n in t.nodes) > 0


def test_a_replayed_or_older_sequenced_goal_is_refused_and_counted_and_a_retry_is_not_queued_twice():
    node = team().nodes[0]
    assert node.on_goal(Goal(5.0, 5.0, 0.0, seq=100)) is None
    assert node.on_goal(Goal(5.0, 5.0, 0.0, seq=100)) is None  # the same goal again (a lost answer's retry)
    assert len(node.goals) == 1 and node.goal_replays == 0
    why = node.on_goal(Goal(6.0, 5.0, 0.0, seq=99))  # older
    assert why is not None and "not newer than seq 100" in why and "replayed" in why
    why = node.on_goal(Goal(7.0, 5.0, 0.0, seq=100))  # same seq, other goal: a forgery or a sender bug
    assert why is not None and node.goal_replays == 2
    assert node.on_goal(Goal(8.0, 5.0)) is None  # plain goals (no seq) are taken as ever
    assert node.on_goal(Goal(8.0, 5.0, 0.0, seq=101)) is None
    assert [s.goal.x_m for s in node.goals] == [5.0, 8.0, 8.0] and node.goals_total == 3


def test_a_frontier_given_up_for_good_reaches_every_teammate_through_the_team_table():
    t = team("explore.enabled=true", "planner.end_clearance_m=0.05")
    for _ in range(3):
        t.step()
    nav = t.nodes[0].nav
    assert nav is not None
    nav.squeezed = True  # the end phase: give-ups are for good
    nav.give_up(13.25, 7.5, t.nodes[0].t_s, 45.0)
    for _ in range(25):  # flooded hop by hop, learnt at the next replan
        t.step()
    for node in t.nodes[1:]:
        assert node.nav is not None
        assert any(until == float("inf") and abs(x - 13.25) < 1e-3 and abs(y - 7.5) < 1e-3
                   for x, y, until in node.nav.visited), node.robot_id


def _oscillating_leader(squeezed: bool, reveal: bool) -> tuple[int, bool]:
    """Robot 0 leads to a frontier, going back and forth 1.5 m with no cost gained for 12 s.

    Returns its stalls and whether it gave the frontier up for good.
    """
    from agents.node import _GoalSlot

    t = team("explore.enabled=true", "planner.end_clearance_m=0.05", "agent.stall_s=5.0")
    for _ in range(3):
        t.step()
    node = t.nodes[0]
    assert node.nav is not None and node.map is not None
    node.nav.squeezed = squeezed
    node.frontier = _GoalSlot(Goal(15.0, 5.0), frontier=True)
    node.role = "leader"
    node.goal_distance = lambda: 9.0  # type: ignore[method-assign]  # the cost never falls
    unknown = iter(np.argwhere(~node.map.known()))
    for k in range(120):
        node.t_s = 100.0 + 0.1 * k
        node.position = np.array([3.0 + 1.5 * ((k // 10) % 2), 5.0])
        if reveal and k % 10 == 0:  # the map grows: 30 cells of new ground on each swing
            for _ in range(30):
                r, c = next(unknown)
                node.map.fused[r, c] = -100
        node._check_progress()
    return node.stalls, any(abs(x - 15.0) < 1e-9 and until == float("inf") for x, _, until in node.nav.visited)


def test_a_leader_going_back_and_forth_in_the_end_phase_stalls_unless_it_sees_new_ground():
    assert _oscillating_leader(squeezed=False, reveal=False) == (0, False)  # before the end phase: moving counts
    assert _oscillating_leader(squeezed=True, reveal=False) == (1, True)  # end phase: 5 s without new ground
    assert _oscillating_leader(squeezed=True, reveal=True) == (0, False)  # ...and new ground is progress


def test_the_own_scan_reaches_the_map_lazily_but_before_anything_reads_it():
    """on_scan leaves the scan for later (a real-time robot integrates after its command is out);
    a map read flushes it, so the map read is the one an integration in on_scan would give."""
    lazy = team("explore.enabled=true")
    eager = team("explore.enabled=true")
    for t in (lazy, eager):
        for _ in range(3):
            t.step()
    node, ref = lazy.nodes[1], eager.nodes[1]
    assert node.map is not None and ref.map is not None
    obs = lazy.sim.sense()
    lidar = lazy.sim.lidar
    # Returns at half range: walls where the map has free space, so the scan changes the map.
    scan = Scan(1, obs.tick, obs.t_s, float(lidar.angles[0]), 2 * np.pi / lidar.beams, lidar.max_range_m,
                0.5 * obs.scans.ranges_m[1], obs.scans.robot_hit[1])
    before = node.map.fused.copy()
    node.on_scan(scan)
    ref.on_scan(scan)
    ref.flush_map()
    assert node._unmapped is not None
    assert np.array_equal(node.map.fused, before)  # not in yet
    assert not np.array_equal(ref.map.fused, before)
    node.on_scan(scan)  # a second scan flushes the first before it waits itself
    node.flush_map()
    ref.on_scan(scan)
    ref.flush_map()
    assert node._unmapped is None
    assert np.array_equal(node.map.fused, ref.map.fused)
    assert node.map.pending == ref.map.pending


@pytest.mark.parametrize(("k_c", "moves"), [("1.0", False), ("0.0", True)])
def test_the_printed_controller_holds_while_untrusted_unless_it_has_no_connectivity_term(k_c, moves):
    """The no-connectivity ablation (k_c = 0) uses no estimate: waiting for one froze it at its start."""
    starts = "robots.starts=[[2.0, 2.0], [3.0, 2.0], [17.0, 2.0], [18.0, 2.0]]"
    t = team(starts, 'radio.model="range+los"', "radio.comm_range_m=30.0", 'agent.controller="paper"',
             f"agent.k_c={k_c}")
    t.step()
    assert t.goal(0, 2.0, 4.0) is None
    start = t.sim.positions[0].copy()
    for _ in range(15):
        entry = t.step()
    assert not any(tel.trusted for tel in entry.telemetry)  # a split team: never trusted
    assert (t.sim.positions[0, 1] > start[1] + 0.3) == moves
    assert t.sim.counters.collisions == 0
