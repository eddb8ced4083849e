import math
import struct

import numpy as np
import pytest

from realm_swarm.frontier import Frontier, Pick, choose, frontier_mask, frontiers
from realm_swarm.mapping import GridSpec
from realm_swarm.planner import GridPlanner, PlannerParams, cells_near, waypoint
from realm_swarm.team import HAS_TARGET, HOLDING, LEADS, Record, TeamTable, elect, parse_records

SPEC = GridSpec(0.0, 0.0, 0.2, 64, 64)  # 12.8 x 12.8 m
P = PlannerParams(radius_m=0.3, clearance_m=0.1)


def maze() -> np.ndarray:
    """Walls: a vertical wall at x = 6 m with one gap at y in [10, 11.4] m."""
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    occ[:, 30] = True
    occ[50:57, 30] = False
    return occ


def test_planner_goes_round_the_wall_through_the_gap():
    occ = maze()
    g = GridPlanner(SPEC, P)
    g.set_map(occ, np.ones_like(occ))
    start, goal = np.array([2.0, 2.0]), np.array([10.0, 2.0])
    assert g.grow(start)
    plan = g.path_to(goal, 0.3)
    assert plan is not None
    assert np.linalg.norm(plan.points[-1] - goal) <= 0.3
    assert plan.points[:, 1].max() > 10.0  # through the gap
    # the straight distance is 8 m; round the wall it is at least 2 x hypot(4, 8.6)
    assert plan.length_m >= 2 * np.hypot(4.0, 8.6) - 0.5
    cells = SPEC.cell_of(plan.points)
    assert not g.blocked[cells[:, 0], cells[:, 1]].any()


def test_unknown_space_is_attemptable_and_replanning_sees_a_discovered_wall():
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    known = np.zeros_like(occ)  # nothing seen yet: plan straight through unknown space
    g = GridPlanner(SPEC, P)
    g.set_map(occ, known)
    start, goal = np.array([2.0, 2.0]), np.array([10.0, 2.0])
    g.grow(start)
    first = g.path_to(goal, 0.3)
    assert first is not None and first.length_m < 8.5
    occ = maze()  # the corridor turns out blocked except for the gap
    g.set_map(occ, np.ones_like(occ))
    g.grow(start)
    second = g.path_to(goal, 0.3)
    assert second is not None and second.length_m > first.length_m + 5.0


def test_walled_off_goal_is_unreachable():
    occ = maze()
    occ[50:57, 30] = True  # close the gap
    g = GridPlanner(SPEC, P)
    g.set_map(occ, np.ones_like(occ))
    g.grow(np.array([2.0, 2.0]))
    assert g.path_to(np.array([10.0, 2.0]), 0.3) is None


def test_waypoint_is_the_farthest_straight_reachable_path_point():
    occ = maze()
    g = GridPlanner(SPEC, P)
    g.set_map(occ, np.ones_like(occ))
    start = np.array([2.0, 2.0])
    g.grow(start)
    plan = g.path_to(np.array([10.0, 2.0]), 0.3)
    wp = waypoint(g, start, plan, lookahead_m=30.0)
    assert g.segment_free(plan.points[0], wp)
    assert wp[0] < 6.0  # not through the wall
    assert np.linalg.norm(wp - start) > 3.0


def test_a_waypoint_through_a_wall_only_the_scan_has_seen_is_not_taken():
    # Nothing known on the map: the plan runs straight east. The robot's own scan sees a thin
    # wall across the way 1 m ahead (not yet on the map): the waypoint stops short of it.
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    g = GridPlanner(SPEC, P)
    g.set_map(occ, np.zeros_like(occ))
    start = np.array([2.0, 2.0])
    g.grow(start)
    plan = g.path_to(np.array([10.0, 2.0]), 0.3)
    assert plan is not None
    blind = waypoint(g, start, plan, lookahead_m=5.0)
    assert blind[0] > 6.0
    scan = np.column_stack((np.full(41, 3.0), np.linspace(1.0, 3.0, 41)))  # x = 3 m, y in [1, 3]
    wp = waypoint(g, start, plan, lookahead_m=5.0, scan=scan, clearance_m=0.3)
    assert wp[0] <= 3.0 - 0.3 + 1e-9


def test_frontiers_cluster_the_known_free_edge_and_picks_are_distinct():
    known = np.zeros((SPEC.rows, SPEC.cols), bool)
    known[:, :20] = True  # the west 4 m are seen and free
    free = known.copy()
    blocked = np.zeros_like(known)
    blocked[30:34, :20] = True  # a wall splits the seen edge in two
    mask = frontier_mask(free, known, blocked)
    assert mask[:, 19].sum() == SPEC.rows - 4 and not mask[:, :19].any()
    g = GridPlanner(SPEC, P)
    g.set_map(np.zeros_like(known), known)
    g.grow(np.array([1.0, 1.0]))
    found = frontiers(SPEC, mask, g.field * SPEC.cell_m, min_cells=4)
    assert len(found) == 2
    assert all(abs(f.x_m - 3.9) < 0.2 for f in found)
    a = choose(0, found, [], 3.0, 0.5, 10.0)
    b = choose(1, found, [Pick(0, a.x_m, a.y_m, a.cost_m)], 3.0, 0.5, 10.0)
    assert a is not None and b is not None and (a.x_m, a.y_m) != (b.x_m, b.y_m)


def test_a_cheaper_bid_takes_the_frontier_and_ties_go_to_the_lower_id():
    f = Frontier(5.0, 5.0, 4.0, 6.0)
    assert choose(1, [f], [Pick(0, 5.2, 5.0, 4.0)], 3.0, 0.5, 10.0) is None
    assert choose(1, [f], [Pick(0, 5.2, 5.0, 9.0)], 3.0, 0.5, 10.0) == f
    assert choose(1, [f], [Pick(0, 5.0, 5.0, 6.0)], 3.0, 0.5, 10.0) is None
    assert choose(0, [f], [Pick(1, 5.0, 5.0, 6.0)], 3.0, 0.5, 10.0) == f


def test_the_leaders_pick_outranks_every_bid_and_picks_stay_distinct():
    near = Frontier(5.0, 5.0, 4.0, 6.0)  # the leader's best option: a follower bids less for it
    far = Frontier(15.0, 5.0, 4.0, 16.0)
    follower_bid = Pick(2, 5.2, 5.0, 2.0)
    assert choose(1, [near, far], [follower_bid], 3.0, 0.5, 10.0) == far  # without a leader: the cheaper bid wins
    assert choose(1, [near, far], [follower_bid], 3.0, 0.5, 10.0, leader=1) == near  # the leader ignores bids
    # Robot 2, cheaper to the leader's pick, does not take it: it picks another (distinct targets).
    leader_pick = Pick(1, near.x_m, near.y_m, near.cost_m)
    mine = Frontier(5.1, 5.0, 4.0, 2.0)
    assert choose(2, [mine, far], [leader_pick], 3.0, 0.5, 10.0, leader=1) == far
    assert choose(2, [mine, far], [leader_pick], 3.0, 0.5, 10.0) == mine  # no leader: its cheaper bid keeps it


def test_team_table_keeps_the_newest_record_and_round_trips():
    t = TeamTable()
    assert t.put(Record(3, 10, 1.0, 2.0, 5.0, HAS_TARGET))
    assert not t.put(Record(3, 9, 0.0, 0.0, 1.0, 0))
    t.merge([Record(3, 12, 1.0, 2.0, 4.0, HAS_TARGET), Record(0, 99, flags=0)], skip=0)
    assert t.records[3].stamp == 12 and 0 not in t.records
    back = parse_records(t.to_bytes(), 1023)
    assert back[0].robot == 3 and back[0].cost_m == 4.0 and back[0].has(HAS_TARGET)
    assert math.isnan(back[0].dropped_x_m) and math.isnan(back[0].dropped_y_m)  # none given up
    t.put(Record(3, 13, 1.0, 2.0, 4.0, HAS_TARGET, 7.25, -3.5))
    back = parse_records(t.to_bytes(), 1023)
    assert (back[0].dropped_x_m, back[0].dropped_y_m) == (7.25, -3.5)


_NONE = (math.nan, math.nan)


@pytest.mark.parametrize(("fields", "why"), [
    ((3, 0, 1, 0.0, 0.0, 1.0, *_NONE, 3, 0, 2, 0.0, 0.0, 1.0, *_NONE), "distinct"),
    ((2000, 0, 1, 0.0, 0.0, 1.0, *_NONE), "at most 1023"),
    ((3, 32, 1, 0.0, 0.0, 1.0, *_NONE), "unknown flags"),
    ((3, 0, -1, 0.0, 0.0, 1.0, *_NONE), "negative stamp"),
    ((3, 0, 1, math.inf, 0.0, 1.0, *_NONE), "x must be NaN"),
    ((3, 0, 1, 0.0, 2e6, 1.0, *_NONE), "y must be NaN"),
    ((3, 0, 1, 0.0, 0.0, math.nan, *_NONE), "cost"),
    ((3, 0, 1, 0.0, 0.0, -2.0, *_NONE), "cost"),
    ((3, 0, 1, 0.0, 0.0, 1.0, math.inf, 0.0), "dropped x must be NaN"),
    ((3, 0, 1, 0.0, 0.0, 1.0, 0.0, -3e6), "dropped y must be NaN"),
])
def test_team_table_decoder_rejects_bad_records(fields, why):
    raw = struct.pack("<" + "HHqfffff" * (len(fields) // 8), *fields)
    with pytest.raises(ValueError, match=why):
        parse_records(raw, 1023)
    with pytest.raises(ValueError, match="32 bytes"):
        parse_records(raw + b"x", 1023)


def test_election_is_the_nearest_to_its_target_and_the_leader_keeps_it_until_it_holds():
    recs = [Record(0, 1, 0, 0, 5.0, HAS_TARGET), Record(1, 1, 0, 0, 3.0, HAS_TARGET), Record(2, 1)]
    assert elect(recs) == 1
    recs[0] = Record(0, 2, 0, 0, 5.0, HAS_TARGET | LEADS)
    assert elect(recs) == 0  # the leader keeps the role
    recs[0] = Record(0, 3, 0, 0, 0.1, HAS_TARGET | LEADS | HOLDING)
    assert elect(recs) == 1  # ...until it holds its target
    assert elect([Record(2, 1)]) == -1


def test_frontier_slivers_behind_a_corner_carry_no_gain():
    known = np.ones((SPEC.rows, SPEC.cols), bool)
    known[10:12, 20:26] = False  # a 2-cell sliver of unknown (behind a wall corner)
    known[40:, 40:] = False  # a big unknown room
    free = known.copy()
    blocked = np.zeros_like(known)
    mask = frontier_mask(free, known, blocked)
    dist = np.zeros(known.shape)
    everything = frontiers(SPEC, mask, dist, min_cells=4)
    worth = frontiers(SPEC, mask, dist, min_cells=4, known=known, min_gain_cells=24)
    assert len(everything) == 2 and len(worth) == 1
    assert worth[0].x_m > 7.0 and worth[0].y_m > 7.0


def _post_gap(width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A wall at x = 6.05 m across the grid, open for ``width_m`` about y = 6.3 m: map and scan returns."""
    ys = np.concatenate((np.arange(0.05, 6.3 - width_m / 2, 0.02), np.arange(6.3 + width_m / 2, 12.75, 0.02)))
    returns = np.column_stack((np.full(ys.size, 6.05), ys))
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    cells = SPEC.cell_of(returns)
    occ[cells[:, 0], cells[:, 1]] = True
    return occ, returns


def test_a_gap_the_step_guard_refuses_is_blocked_when_the_scan_sees_its_sides():
    # 0.7 m between the returns: the map (0.2 m cells) leaves a free cell 0.4 m from the occupied
    # ones on both sides, but the returns are 0.35 m from it, under radius + wall gap (0.38 m).
    occ, returns = _post_gap(0.7)
    start, goal = np.array([3.0, 6.3]), np.array([9.0, 6.3])
    g = GridPlanner(SPEC, P)
    g.set_map(occ, np.ones_like(occ))
    assert g.grow(start) and g.path_to(goal, 0.3) is not None  # the map alone lets it through
    g.set_map(occ, np.ones_like(occ), returns)
    assert g.grow(start)
    assert g.path_to(goal, 0.3) is None
    # A 1 m door (the office's) stays open: its middle is 0.5 m from either jamb.
    occ, returns = _post_gap(1.0)
    g.set_map(occ, np.ones_like(occ), returns)
    assert g.grow(start)
    plan = g.path_to(goal, 0.3)
    assert plan is not None
    assert np.min(np.linalg.norm(plan.points[:, None, :] - returns[None, :, :], axis=2)) >= P.radius_m + P.scan_gap_m


def test_cells_near_matches_a_loop_over_cells():
    rng = np.random.default_rng(3)
    returns = rng.uniform(0.5, 12.0, size=(30, 2))
    band = cells_near(SPEC, returns, 0.38)
    ref = np.zeros_like(band)
    for r in range(SPEC.rows):
        for c in range(SPEC.cols):
            x, y = SPEC.centre_of(np.array([[r, c]]))[0]
            ref[r, c] = any(math.hypot(x - px, y - py) < 0.38 for px, py in returns)
    assert np.array_equal(band, ref)
    assert not cells_near(SPEC, np.zeros((0, 2)), 0.38).any()


def test_a_frontier_past_a_teammate_in_a_corridor_costs_more_than_one_behind():
    # A 1 m corridor along y = 6.3 m (walls at y = 5.7 and 6.9); a teammate 2 m ahead at x = 6.
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    occ[SPEC.cell_of(np.array([[0.0, 5.7]]))[0, 0], :] = True
    occ[SPEC.cell_of(np.array([[0.0, 6.9]]))[0, 0], :] = True
    start, ahead, behind = np.array([4.0, 6.3]), np.array([9.0, 6.3]), np.array([0.5, 6.3])
    g = GridPlanner(SPEC, P)
    g.set_map(occ, np.ones_like(occ))
    g.grow(start)
    free_ahead, free_behind = g.path_to(ahead, 0.3), g.path_to(behind, 0.3)
    assert free_ahead is not None and free_behind is not None
    assert free_ahead.length_m > free_behind.length_m  # 5 m against 3.5 m
    g.set_map(occ, np.ones_like(occ), teammates=np.array([[6.0, 6.3]]))
    g.grow(start)
    past, back = g.path_to(ahead, 0.3), g.path_to(behind, 0.3)
    assert past is not None and back is not None  # still reachable: the cost only weighs
    assert past.length_m > free_ahead.length_m + 10.0
    assert back.length_m == pytest.approx(free_behind.length_m)
    # In the open the way goes round the teammate for little more.
    g.set_map(np.zeros_like(occ), np.ones_like(occ), teammates=np.array([[6.0, 6.3]]))
    g.grow(start)
    round_it = g.path_to(ahead, 0.3)
    assert round_it is not None and round_it.length_m < 5.0 + 1.5


def test_the_never_seen_inside_of_a_shelf_is_no_frontier_but_an_unseen_room_is():
    # A 1 m x 8 m shelf whose lower face grazing beams have read as free: four rows of unknown
    # inside (0.8 m) behind free cells, more than min_gain_cells in the window, never visible.
    known = np.ones((SPEC.rows, SPEC.cols), bool)
    free = known.copy()
    free[20, 10:50] = False  # upper face: occupied
    known[16:20, 10:50] = False  # inside: unknown
    free[16:20, 10:50] = False
    known[48:, 48:] = False  # an unseen room
    free[48:, 48:] = False
    mask = frontier_mask(free, known, np.zeros_like(known))
    dist = np.zeros(known.shape)
    both = frontiers(SPEC, mask, dist, min_cells=4, known=known, min_gain_cells=24)
    assert len(both) == 2
    room = frontiers(SPEC, mask, dist, min_cells=4, known=known, min_gain_cells=24, min_depth_m=0.5)
    assert len(room) == 1 and room[0].x_m > 9.0 and room[0].y_m > 9.0


def test_the_leader_keeps_its_frontier_against_cheaper_bids_and_better_options():
    mine = Frontier(5.0, 5.0, 4.0, 6.0)
    better = Frontier(1.0, 1.0, 8.0, 1.0)  # bigger and nearer: the better option on utility alone
    bid = [Pick(0, 5.2, 5.0, 2.0)]  # a teammate nearer to it picked it too
    assert choose(1, [mine, better], bid, 3.0, 0.5, 10.0, current=(5.3, 5.1)) == better
    assert choose(1, [mine, better], bid, 3.0, 0.5, 10.0, current=(5.3, 5.1), committed=True) == mine
    # Committed only to a target that is still a frontier (within 1.5 m of where it was).
    assert choose(1, [mine, better], [], 3.0, 0.5, 10.0, current=(8.0, 8.0), committed=True) == better


def test_a_gap_the_scan_found_too_narrow_stays_blocked_for_the_scan_memory():
    from agents.navigator import Navigator
    from realm_swarm.config import load_config
    from realm_swarm.mapping import OccupancyMap

    cfg = load_config(None, ["planner.scan_memory_s=3.0", "robots.radius_m=0.3"])  # default: off
    nav = Navigator(cfg, 0, OccupancyMap(SPEC, 0))
    # Returns on both sides of a 0.6 m gap at x = 6 m: a 0.6 m disc with the scan gap cannot pass.
    returns = np.array([[6.0, y] for y in np.arange(0.0, 12.8, 0.1) if abs(y - 6.0) >= 0.3])
    gap = SPEC.cell_of(np.array([[6.0, 6.0]]))[0]
    nav.replan(0, np.array([2.0, 6.0]), (10.0, 6.0), returns=returns)
    assert nav.planner.blocked[gap[0], gap[1]]
    nav.replan(20, np.array([2.0, 6.0]), (10.0, 6.0), returns=np.zeros((0, 2)))  # 2 s later, returns out of view
    assert nav.planner.blocked[gap[0], gap[1]]
    assert nav.plan is None  # no way round: the wall of returns spans the map
    nav.replan(31, np.array([2.0, 6.0]), (10.0, 6.0), returns=np.zeros((0, 2)))  # 3.1 s after the last sight
    assert not nav.planner.blocked[gap[0], gap[1]] and nav.plan is not None
    off = Navigator(load_config(None, ["planner.scan_memory_s=0.0"]), 0, OccupancyMap(SPEC, 0))
    off.replan(0, np.array([2.0, 6.0]), (10.0, 6.0), returns=returns)
    off.replan(1, np.array([2.0, 6.0]), (10.0, 6.0), returns=np.zeros((0, 2)))
    assert not off.planner.blocked[gap[0], gap[1]]


def test_a_frontier_given_up_again_is_avoided_twice_as_long_each_time():
    from agents.navigator import Navigator
    from realm_swarm.config import load_config
    from realm_swarm.mapping import OccupancyMap

    nav = Navigator(load_config(None, []), 0, OccupancyMap(SPEC, 0))
    # Behind a gap too narrow to pass, a pocket is given up, comes back after the retry time, fails again...
    assert nav.give_up(4.0, 4.0, 100.0, 45.0) == 145.0
    assert nav.give_up(4.3, 4.2, 200.0, 45.0) == 290.0  # the same pocket (moved as the map grew): doubled
    assert nav.give_up(4.1, 4.0, 300.0, 45.0) == 480.0
    assert nav.give_up(9.0, 9.0, 300.0, 45.0) == 345.0  # another one: the plain retry time


def test_with_the_end_clearance_a_frontier_one_robot_gave_up_for_good_is_not_tried_by_the_others():
    from agents.navigator import Navigator
    from realm_swarm.config import load_config
    from realm_swarm.mapping import OccupancyMap

    cfg = load_config(None, ["planner.end_clearance_m=0.05"])
    before = Navigator(cfg, 0, OccupancyMap(SPEC, 0))
    before.give_up(4.0, 4.0, 100.0, 45.0)
    assert before.dropped is None  # before the end phase a give-up is for a while only: not told
    nav, mate = Navigator(cfg, 0, OccupancyMap(SPEC, 0)), Navigator(cfg, 1, OccupancyMap(SPEC, 0))
    nav.squeezed = True
    assert nav.give_up(4.0, 4.0, 100.0, 45.0) == math.inf and nav.dropped == (4.0, 4.0)
    record = parse_records(_packed(Record(0, 5, dropped_x_m=4.0, dropped_y_m=4.0)), 1023)[0]
    assert mate.learn_dropped([(record.dropped_x_m, record.dropped_y_m)]) == 1
    assert mate.learn_dropped([(record.dropped_x_m, record.dropped_y_m)]) == 0  # heard again: known
    assert (4.0, 4.0, math.inf) in mate.visited


def _packed(rec: Record) -> bytes:
    t = TeamTable()
    t.put(rec)
    return t.to_bytes()


class _FixedMap:
    """A map that is what it is: occupied and known cells set by the test."""

    def __init__(self, occupied: np.ndarray, known: np.ndarray) -> None:
        self.spec = SPEC
        self._occ, self._known = occupied, known

    def occupied(self) -> np.ndarray:
        return self._occ

    def known(self) -> np.ndarray:
        return self._known

    def free(self) -> np.ndarray:
        return self._known & ~self._occ


def test_with_an_end_clearance_the_robot_tries_a_narrower_gap_before_it_calls_exploration_done():
    from agents.navigator import Navigator
    from realm_swarm.config import load_config

    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    occ[:, 30] = True  # a wall at x = 6 m with a one-cell gap at y = 6.5 m (0.2 m from both sides)
    occ[32, 30] = False
    known = np.zeros_like(occ)
    known[:, :34] = True  # seen: this side and a strip behind the wall; unknown beyond x = 6.8 m
    base = ["robots.radius_m=0.15", "planner.clearance_m=0.1", "explore.enabled=true", "explore.done_after_s=1.0"]
    results = {}
    for end in (-1.0, 0.0):
        nav = Navigator(load_config(None, [*base, f"planner.end_clearance_m={end}"]), 0, _FixedMap(occ, known))
        nav.replan(0, np.array([2.0, 6.5]), None, explore=(0.0, [], False, -1))
        assert nav.target is None  # 0.25 m of reach: the gap reads closed
        assert nav.explore_done(1.0) is (end < 0)  # off: done; on: not yet, the map is read again
        nav.replan(10, np.array([2.0, 6.5]), None, explore=(1.0, [], False, -1))
        results[end] = nav.target
        assert nav.explore_done(2.5) is (nav.target is None)
    assert results[-1.0] is None
    target = results[0.0]
    assert target is not None and target.x_m > 6.2  # through the gap at the robot's own radius


def test_the_last_stage_opens_a_doorway_whose_cell_centres_all_fall_too_near_a_jamb():
    from agents.navigator import Navigator
    from realm_swarm.config import load_config

    # Jambs' returns at y = 6.25 and 6.95 m (0.7 m apart, as the Willow map's room at (44.7, 3.4) m):
    # a robot of 0.2 m radius keeps the guard's 0.08 m for centres in y 6.53-6.67 m, but the cells' centres
    # (6.5, 6.7) lie 0.2 m from an occupied cell's and 0.25 m from a jamb. Unknown beyond x = 6.8 m.
    ys = np.concatenate((np.arange(0.05, 6.26, 0.02), np.arange(6.95, 12.75, 0.02)))
    returns = np.column_stack((np.full(ys.size, 6.05), ys))
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    cells = SPEC.cell_of(returns)
    occ[cells[:, 0], cells[:, 1]] = True
    assert not occ[32:34, 30].any() and occ[31, 30] and occ[34, 30]
    known = np.zeros_like(occ)
    known[:, :34] = True
    base = ["robots.radius_m=0.2", "planner.clearance_m=0.1", "planner.end_clearance_m=0.05", "explore.enabled=true",
            "explore.done_after_s=1.0"]
    start = np.array([2.0, 6.6])
    targets = {}
    for last in (None, (0.0, -1.0), (0.0, 0.03)):
        sets = [] if last is None else [f"planner.last_clearance_m={last[0]}", f"planner.last_scan_gap_m={last[1]}"]
        nav = Navigator(load_config(None, [*base, *sets]), 0, _FixedMap(occ, known))
        nav.replan(0, start, None, explore=(0.0, [], False, -1), returns=returns)
        assert nav.target is None and not nav.explore_done(1.0)  # shut at 0.3 m of reach: the end clearance next
        nav.replan(10, start, None, explore=(1.0, [], False, -1), returns=returns)
        assert nav.target is None and not nav.last_stage  # shut at 0.25 m too
        nav.give_up(9.0, 9.0, 1.5, 45.0)  # a give-up for good in the first stage...
        assert nav.dropped == (9.0, 9.0)
        assert nav.explore_done(2.0) is (last is None)
        if last is not None:
            assert nav.last_stage and nav.dropped is None
            assert not any(until == math.inf for *_, until in nav.visited)  # ...is tried once more in the last
            nav.replan(20, start, None, explore=(2.0, [], False, -1), returns=returns)
        targets[last] = nav.target
    assert targets[None] is None
    assert targets[(0.0, -1.0)] is None  # the map reads open without clearance, the returns at 0.28 m do not
    assert targets[(0.0, 0.03)] is not None and targets[(0.0, 0.03)].x_m > 6.2
    for bad, why in (("planner.last_scan_gap_m=0.1", "last_scan_gap_m"),
                     ("planner.last_clearance_m=0.08", "last_clearance_m")):
        with pytest.raises(ValueError, match=why):
            load_config(None, [*base, bad])


def _doorway_plan(radius_m: float, free_rows: range, faces: tuple[float, float] | None):
    """Plan through a wall at x = 6.0-6.2 m whose doorway is ``free_rows``; ``faces``: the jambs' returns' y."""
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    occ[:, 30] = True
    occ[free_rows, 30] = False
    g = GridPlanner(SPEC, PlannerParams(radius_m=radius_m, clearance_m=0.1))
    if faces is None:
        g.set_map(occ, np.ones_like(occ))
    else:
        points = np.full((SPEC.rows, SPEC.cols, 2), np.nan)
        rows = np.flatnonzero(occ[:, 30])
        points[rows, 30] = SPEC.centre_of(np.column_stack((rows, np.full(rows.size, 30))))
        points[free_rows.start - 1, 30] = (6.1, faces[0])
        points[free_rows.stop, 30] = (6.1, faces[1])
        g.set_map(occ, np.ones_like(occ), points=points)
    y = SPEC.y0_m + 0.5 * (free_rows.start + free_rows.stop) * SPEC.cell_m
    assert g.grow(np.array([2.0, y]))
    return g.path_to(np.array([10.0, y]), 0.3)


def test_obstacle_points_open_a_doorway_the_cell_centres_read_closed_and_close_one_they_read_open():
    # Two free cells (y 6.2-6.6 m), reach 0.25 m: 0.2 m from the doorway's cells to the jambs' centres.
    assert _doorway_plan(0.15, range(31, 33), None) is None
    wide = _doorway_plan(0.15, range(31, 33), (6.0, 6.8))  # the faces 0.8 m apart
    assert wide is not None and np.all(np.abs(wide.points[np.abs(wide.points[:, 0] - 6.1) < 0.15, 1] - 6.4) <= 0.2)
    # Three free cells (y 6.2-6.8 m), reach 0.35 m: the centres read 0.4 m, the faces are 0.31 m away.
    assert _doorway_plan(0.25, range(31, 34), None) is not None
    assert _doorway_plan(0.25, range(31, 34), (6.19, 6.81)) is None


def test_a_robot_does_not_switch_back_to_the_frontier_it_just_left():
    from agents.navigator import Navigator
    from realm_swarm.config import load_config

    # A corridor along y = 6.4 m from x = 1 m to 11.8 m, unknown past both ends: two frontiers.
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    occ[27, :] = occ[37, :] = True
    known = np.zeros_like(occ)
    known[27:38, 5:60] = True
    base = ["robots.radius_m=0.15", "explore.enabled=true"]

    def picks(switch_back_s: float) -> list[str]:
        nav = Navigator(load_config(None, [*base, f"explore.switch_back_s={switch_back_s}"]), 0, _FixedMap(occ, known))
        out = []
        for tick, (x, t_s) in enumerate([(3.0, 0.0), (10.0, 1.0), (3.0, 2.0), (3.0, 40.0)]):
            nav.replan(tick * 10, np.array([x, 6.4]), None, explore=(t_s, [], False, -1))
            assert nav.target is not None
            out.append("west" if nav.target.x_m < 6.0 else "east")
        return out

    # The cheaper end flips as the robot goes (a stand-in for a plan that flickers): off, the pick flips back
    # at once; on, the west end it left waits until the switch-back time has run out.
    assert picks(0.0) == ["west", "east", "west", "west"]
    assert picks(30.0) == ["west", "east", "east", "west"]

    nav = Navigator(load_config(None, base), 0, _FixedMap(occ, known))

    def at(x: float, t_s: float, bids: list[Pick] | None = None) -> Frontier:
        nav.replan(round(t_s * 10), np.array([x, 6.4]), None, explore=(t_s, bids or [], False, -1))
        assert nav.target is not None
        return nav.target

    assert at(3.0, 0.0).x_m < 6.0
    east = at(10.0, 1.0)
    assert east.x_m > 6.0 and len(nav.left) == 1  # the west end is left
    # A teammate with a cheaper bid takes the east end: the west one, left or not, is better than nothing.
    assert at(3.0, 2.0, [Pick(1, east.x_m, east.y_m, 0.5)]).x_m < 6.0
    assert len(nav.left) == 1  # ...and the east end, taken from it, is not one it turned away from
    assert at(10.0, 3.0).x_m > 6.0
    nav.done_with(east.x_m, east.y_m)  # reached: what it turned away from on the way is fair game again
    assert nav.left == [] and at(3.0, 4.0).x_m < 6.0


def test_a_frontier_that_stops_being_reachable_far_off_is_not_picked_again_for_a_while():
    from agents.navigator import Navigator
    from realm_swarm.config import load_config

    # A corridor along y = 6.4 m, unknown past its east end only: one frontier. Its way then reads shut
    # (a stand-in for the own scan's blocked band at a doorway), then open again (a teammate's map).
    occ = np.zeros((SPEC.rows, SPEC.cols), bool)
    occ[27, :] = occ[37, :] = True
    occ[27:38, 4] = True
    known = np.zeros_like(occ)
    known[27:38, 4:60] = True
    shut = occ.copy()
    shut[27:38, 40] = True
    base = ["robots.radius_m=0.15", "explore.enabled=true"]

    def picks(retry_s: float) -> list[bool]:
        cfg = load_config(None, [*base, f"explore.vanished_retry_s={retry_s}"])
        out = []
        for tick, (grid, t_s) in enumerate([(occ, 0.0), (shut, 1.0), (occ, 2.0), (occ, 50.0)]):
            nav = navs.setdefault(retry_s, Navigator(cfg, 0, _FixedMap(grid, known)))
            nav.map = _FixedMap(grid, known)
            nav.replan(tick * 10, np.array([3.0, 6.4]), None, explore=(t_s, [], False, -1))
            out.append(nav.target is not None)
        return out

    navs: dict[float, Navigator] = {}
    assert picks(0.0) == [True, False, True, True]  # off: picked again the moment it reads open
    assert picks(45.0) == [True, False, False, True]  # on: not until the 45 s have run out
    with pytest.raises(ValueError, match="vanished_retry_s"):
        load_config(None, ["explore.vanished_retry_s=-1"])
