"""The realm controller's geometry: trails, the tree to the leader, the step guard."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from realm_swarm.follow import (
    GuardParams,
    RouteOffer,
    Trail,
    any_in_triangle,
    body_scale,
    choose_route,
    follow_target,
    guard_step,
    move_clearance,
    segment_clearance,
    unheard_body,
)

P = GuardParams()
R = 0.3


def wall(x0: float, y0: float, x1: float, y1: float, step: float = 0.05) -> np.ndarray:
    """Scan-like returns along a segment."""
    n = int(np.hypot(x1 - x0, y1 - y0) / step) + 1
    return np.column_stack((np.linspace(x0, x1, n), np.linspace(y0, y1, n)))


def test_trail_records_every_spacing_and_keeps_sequence_numbers_past_capacity():
    t = Trail(spacing_m=0.5, capacity=4)
    for x in np.arange(0.0, 5.0, 0.1):
        t.record(np.array([x, 0.0]))
    assert len(t.points) == 4
    assert t.first_seq == 10 - 4 + 0  # points at 0, 0.5, ..., 4.5: 10 recorded, 6 dropped
    assert t.points[-1][0] == 4.5


def test_route_to_the_leader_prefers_chains_and_ignores_its_own_followers():
    assert choose_route(5, True, {}, 4) == (0.0, -1, 0)
    # Leader 0 is 4 m away (cost 16); robot 1 is 1.5 m away and 2 m from the leader (cost 4):
    # through robot 1 costs 4 + 2.25 < 16.
    offers = {0: RouteOffer(0.0, 0, -1, 4.0), 1: RouteOffer(4.0, 1, 0, 1.5)}
    assert choose_route(5, False, offers, 6) == (6.25, 1, 2)
    # Split horizon: robot 1 follows us, so it is no route.
    offers[1] = RouteOffer(4.0, 1, 5, 1.5)
    assert choose_route(5, False, offers, 6) == (16.0, 0, 1)
    # Nobody with a route, or a route as long as the team (counting to infinity): none.
    assert choose_route(5, False, {2: RouteOffer(-1.0, -1, -1, 1.0)}, 6) == (-1.0, -1, -1)
    assert choose_route(5, False, {2: RouteOffer(30.0, 5, 3, 1.0)}, 6) == (-1.0, -1, -1)


def test_segment_and_triangle_tests():
    pts = np.array([[1.0, 0.2], [5.0, 5.0]])
    assert segment_clearance(pts, np.array([0.0, 0.0]), np.array([2.0, 0.0])) == np.float64(0.2)
    assert any_in_triangle(pts, np.array([0.0, 0.0]), np.array([2.0, 0.0]), np.array([1.0, 1.0]))
    assert not any_in_triangle(pts, np.array([0.0, 0.0]), np.array([2.0, 0.0]), np.array([1.0, -1.0]))
    assert segment_clearance(np.zeros((0, 2)), np.zeros(2), np.ones(2)) == float("inf")
    # Against the plain sign test on random triangles (either orientation) and points.
    rng = np.random.default_rng(3)
    answers = set()
    for _ in range(300):
        pts, (a, b, c) = rng.uniform(-3, 3, (20, 2)), rng.uniform(-3, 3, (3, 2))
        cross = np.stack([(v1[0] - v0[0]) * (pts[:, 1] - v0[1]) - (v1[1] - v0[1]) * (pts[:, 0] - v0[0])
                          for v0, v1 in ((a, b), (b, c), (c, a))])
        inside = bool(np.any(np.all(cross > 0, axis=0) | np.all(cross < 0, axis=0)))
        assert any_in_triangle(pts, a, b, c) is inside
        answers.add(inside)
    assert answers == {True, False}


def test_follower_takes_the_oldest_visible_reachable_point_and_never_goes_back():
    # Parent went east along y = 0 then north round a corner at x = 5; the follower is at (1, 0).
    trail = np.array([[x, 0.0] for x in np.arange(0.0, 5.01, 0.5)] + [[5.0, y] for y in np.arange(0.5, 3.01, 0.5)])
    parent = trail[-1]
    me = np.array([1.0, 0.0])
    # The corner block (x < 4.6, y > 0.4) hides the northern leg from the follower.
    visible = ~((trail[:, 1] > 0.4) & (trail[:, 0] > 4.9))
    corner = np.zeros((0, 2))
    seq, point = follow_target(trail, 100, -1, parent, me, visible, corner, 1.0, 0.4)
    # Points within 0.3 m of the follower (x = 1.0) count as passed; 0.0 and 0.5 are behind it.
    assert seq == 103 and np.allclose(point, [1.5, 0.0])
    # The pointer only moves forward.
    seq2, _ = follow_target(trail, 100, 106, parent, me, visible, corner, 1.0, 0.4)
    assert seq2 == 106
    # A return within the disc's clearance of the straight line blocks every point along it:
    # the follower gets no target (and waits) rather than scraping the obstacle.
    assert follow_target(trail, 100, -1, parent, me, visible, np.array([[1.6, 0.3]]), 1.0, 0.4) is None
    # A return 0.5 m off the line blocks nothing.
    assert follow_target(trail, 100, -1, parent, me, visible, np.array([[1.6, 0.5]]), 1.0, 0.4)[0] == 103
    # Nothing visible far enough from the parent: no target.
    assert follow_target(trail, 100, -1, parent, me, np.zeros(len(trail), bool), corner, 1.0, 0.4) is None


def test_guard_refuses_a_step_that_puts_a_wall_between_the_robot_and_a_kept_neighbour():
    # The robot at (0, 0) sees its child at (0, -4); a wall corner at (0.5, -2): walls along x = 0.5
    # for y < -2. Stepping east (+x) would put the corner between them.
    walls = wall(0.5, -2.0, 0.5, -6.0)
    me = np.array([0.0, 0.0])
    child = np.array([0.0, -4.0])
    scale, why = guard_step(me, np.array([1.2, 0.0]), [(child, 0.25)], [child], walls, R, P)
    assert scale < 1.0 and why == "line of sight"
    # Check the verdict geometrically: after the allowed step the segment to the child is clear.
    after = me + scale * np.array([1.2, 0.0])
    assert segment_clearance(walls, after, child) > 0.0
    # Stepping north (away from the corner) is fine.
    assert guard_step(me, np.array([0.0, 0.1]), [(child, 0.25)], [child], walls, R, P) == (1.0, "")


def test_guard_keeps_range_and_disc_gaps():
    me = np.array([0.0, 0.0])
    far = np.array([-9.45, 0.0])
    scale, why = guard_step(me, np.array([0.1, 0.0]), [(far, 0.25)], [far], np.zeros((0, 2)), R, P)
    assert why == "range" and scale < 1.0
    near = np.array([0.9, 0.0])
    scale, why = guard_step(me, np.array([0.1, 0.0]), [], [near], np.zeros((0, 2)), R, P)
    assert why == "robot gap" and scale < 1.0
    # Moving away from a close robot is always allowed.
    assert guard_step(me, np.array([-0.1, 0.0]), [], [near], np.zeros((0, 2)), R, P) == (1.0, "")
    # A wall too close ahead stops the step; backing off is allowed.
    w = np.array([[0.45, 0.0]])
    assert guard_step(me, np.array([0.1, 0.0]), [], [], w, R, P)[1] == "wall gap"
    assert guard_step(me, np.array([-0.1, 0.0]), [], [], w, R, P) == (1.0, "")


def test_slide_past_turns_a_head_on_velocity_sideways_and_keeps_the_side():
    from realm_swarm.follow import slide_past

    sides: dict[int, float] = {}
    me = np.array([0.0, 0.0])
    blocker = {7: np.array([0.0, 0.8])}
    walls = wall(-1.5, -2.0, -1.5, 2.0)  # a wall on the left: go right
    u = slide_past(me, np.array([0.0, 0.5]), blocker, walls, 1.2, sides)
    assert u[1] == 0.0 and u[0] > 0.4
    assert sides == {7: -1.0} or sides == {7: 1.0}
    again = slide_past(me, np.array([0.0, 0.5]), blocker, wall(1.5, -2.0, 1.5, 2.0), 1.2, sides)
    np.testing.assert_allclose(again, u)  # sticky: the side does not flip with the room
    # Moving away from the blocker, or with nobody near, passes unchanged.
    np.testing.assert_allclose(slide_past(me, np.array([0.0, -0.5]), blocker, walls, 1.2, {}), [0.0, -0.5])
    np.testing.assert_allclose(slide_past(me, np.array([0.0, 0.5]), {}, walls, 1.2, {}), [0.0, 0.5])


def test_slide_past_blends_its_turn_in_beyond_the_reach_so_the_command_is_continuous():
    from realm_swarm.follow import slide_past

    me, u, walls = np.array([0.0, 0.0]), np.array([0.0, 0.5]), wall(-1.5, -2.0, -1.5, 2.0)

    def at(dist: float) -> np.ndarray:
        return slide_past(me, u, {7: np.array([0.0, dist])}, walls, 1.0, {}, ramp_m=0.4)

    np.testing.assert_allclose(at(1.0), at(0.9))  # within the reach: the full turn
    np.testing.assert_allclose(at(1.4), u)  # past reach + ramp: untouched
    np.testing.assert_allclose(at(1.2), 0.5 * (at(1.0) + u))  # half way: half the turn
    # No jump anywhere across the reach (a switch there made runs diverge on a millimetre).
    steps = [at(d) for d in np.linspace(0.9, 1.5, 121)]
    assert max(float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(steps)) < 0.02


def test_slide_along_walls_drops_only_the_part_into_the_wall():
    from realm_swarm.follow import slide_along_walls

    me = np.array([0.0, 0.0])
    w = wall(-2.0, 0.4, 2.0, 0.4)  # a wall 0.4 m ahead (+y)
    u = slide_along_walls(me, np.array([0.3, 0.4]), w, 0.55)
    assert u[1] <= 0.0 and u[0] > 0.2  # nothing left into the wall; it runs along it
    np.testing.assert_allclose(slide_along_walls(me, np.array([0.3, -0.4]), w, 0.55), [0.3, -0.4])


def test_segment_clearance_matches_dense_sampling_of_the_segment():
    rng = np.random.default_rng(5)
    for _ in range(50):
        pts = rng.uniform(-3, 3, (int(rng.integers(1, 40)), 2))
        a, b = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)
        along = a + np.linspace(0, 1, 20001)[:, None] * (b - a)
        brute = np.min(np.linalg.norm(pts[:, None, :] - along[None], axis=2))
        assert segment_clearance(pts, a, b) == pytest.approx(brute, abs=1e-3)
    assert segment_clearance(np.zeros((0, 2)), a, b) == np.inf
    assert segment_clearance(np.array([[1.0, 1.0]]), np.zeros(2), np.zeros(2)) == pytest.approx(np.sqrt(2))


def test_a_move_keeps_the_wanted_clearance_or_what_the_robot_has_now():
    walls = wall(-5.0, 0.5, 5.0, 0.5)  # a wall 0.5 m north of the robot
    me = np.zeros(2)
    assert move_clearance(walls, me, 0.38) == 0.38
    near = np.array([0.0, 0.15])  # 0.35 m from the wall: a corridor's off-centre robot
    got = move_clearance(walls, near, 0.38)
    assert got < 0.35 and got == pytest.approx(0.33)
    # ... so a point along the corridor is in reach for it, and none further into the wall.
    assert segment_clearance(walls, near, np.array([3.0, 0.15])) >= got
    assert segment_clearance(walls, near, np.array([3.0, 0.3])) < got
    assert move_clearance(np.zeros((0, 2)), me, 0.38) == 0.38


def disc(centre: tuple[float, float], radius: float = R, seen_from: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Scan returns on the half of a robot's disc that faces ``seen_from``."""
    c, o = np.array(centre), np.array(seen_from)
    facing = np.arctan2(*(o - c)[::-1])
    a = facing + np.linspace(-np.pi / 2, np.pi / 2, 31)
    return c + radius * np.column_stack((np.cos(a), np.sin(a)))


def test_body_scale_refuses_a_step_into_a_robot_the_scan_sees_and_allows_away_and_along():
    p, bodies = np.zeros(2), disc((1.0, 0.0))  # nearest return 0.7 m ahead
    reach = R + P.robot_gap_m  # 0.55 m from its surface: centres 0.85 m apart
    assert body_scale(p, np.array([0.1, 0.0]), bodies, reach) == 1.0  # 0.6 m left
    assert body_scale(p, np.array([0.2, 0.0]), bodies, reach) == 0.5  # 0.5 m left; half the step 0.6 m
    near = np.array([0.2, 0.0])  # 0.5 m from it
    assert body_scale(near, np.array([0.1, 0.0]), bodies, reach) == 0.0
    assert body_scale(near, np.array([-0.1, 0.0]), bodies, reach) == 1.0
    assert body_scale(near, np.array([0.0, 0.1]), bodies, reach) == 1.0  # along: no nearer
    assert body_scale(p, np.array([5.0, 0.0]), np.zeros((0, 2)), reach) == 1.0


def test_unheard_body_is_the_nearest_robot_in_the_scan_that_no_heard_neighbour_explains():
    p = np.zeros(2)
    bodies = np.vstack((disc((1.0, 0.0)), disc((0.0, 2.0))))
    np.testing.assert_allclose(unheard_body(p, bodies, [], R, 0.3), [1.0, 0.0], atol=1e-9)
    # A neighbour heard where the near one is (a state 0.2 m off): the far body is the unheard one.
    np.testing.assert_allclose(unheard_body(p, bodies, [np.array([1.2, 0.0])], R, 0.3), [0.0, 2.0], atol=1e-9)
    assert unheard_body(p, bodies, [np.array([1.0, 0.1]), np.array([0.0, 2.0])], R, 0.3) is None
    assert unheard_body(p, np.zeros((0, 2)), [], R, 0.3) is None


def test_the_compiled_nearest_return_is_numpys_including_nan():
    from realm_swarm.follow import _min_point_distance

    rng = np.random.default_rng(3)
    for _ in range(200):
        pts = rng.normal(0.0, 3.0, (int(rng.integers(1, 60)), 2))
        x, y = rng.normal(0.0, 3.0, 2)
        assert _min_point_distance(pts, x, y) == float(np.linalg.norm(pts - [x, y], axis=1).min())
    pts[0, 1] = np.nan
    assert np.isnan(_min_point_distance(pts, 0.0, 0.0))  # as numpy's min: a NaN return is not skipped
