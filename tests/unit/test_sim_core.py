"""Lidar, physics, truth, coverage, starts and the Simulator tick, without Zenoh."""

from __future__ import annotations

import numpy as np
import pytest

from realm_swarm.config import load_config
from realm_swarm.radio import RELINK_TICKS
from sim_server.builtin_worlds import builtin_world
from sim_server.coverage import Coverage
from sim_server.lidar import LidarSpec, scan_all
from sim_server.physics import move
from sim_server.sim import Simulator, load_world
from sim_server.starts import StartError, auto_starts, check_starts
from sim_server.truth import ground_truth, unweighted_lambda2
from sim_server.world import GridWorld, PolygonWorld, rectangle

ROOM = PolygonWorld("room", (0.0, 0.0, 10.0, 10.0), [rectangle(4.9, 0.0, 5.1, 8.0)])


def test_lidar_marks_returns_on_other_robots_and_matches_walls_elsewhere():
    spec = LidarSpec(beams=360, max_range_m=20.0)
    pos = np.array([[2.0, 5.0], [4.0, 5.0]])
    scans = scan_all(ROOM, pos, np.zeros(2), spec, 0.3, np.random.default_rng(0))
    east = 180  # angle 0 is beam index B/2 (angles start at -pi)
    assert scans.robot_hit[0, east]
    assert scans.ranges_m[0, east] == pytest.approx(2.0 - 0.3, abs=1e-9)
    west = 0
    assert not scans.robot_hit[0, west]
    assert scans.ranges_m[0, west] == pytest.approx(2.0, abs=1e-9)
    # Robot 1 looking east sees the wall at x = 4.9.
    assert scans.ranges_m[1, east] == pytest.approx(0.9, abs=1e-9)
    assert not scans.robot_hit[1, east]
    # Hits on robot 0 span the beams whose rays cross its disc: about 2 asin(0.3/2) wide.
    width = np.degrees(2 * np.arcsin(0.3 / 2.0))
    assert abs(scans.robot_hit[1].sum() - width) <= 2


def test_lidar_noise_is_seeded_and_no_return_stays_max_range():
    open_world = PolygonWorld("open", (-50.0, -50.0, 50.0, 50.0), [])
    spec = LidarSpec(beams=64, max_range_m=5.0, noise_std_m=0.05)
    pos = np.array([[0.0, 0.0]])
    a = scan_all(ROOM, np.array([[2.0, 5.0]]), np.zeros(1), spec, 0.3, np.random.default_rng(1))
    b = scan_all(ROOM, np.array([[2.0, 5.0]]), np.zeros(1), spec, 0.3, np.random.default_rng(1))
    np.testing.assert_array_equal(a.ranges_m, b.ranges_m)
    exact = scan_all(ROOM, np.array([[2.0, 5.0]]), np.zeros(1), LidarSpec(64, 5.0), 0.3, np.random.default_rng(1))
    diff = (a.ranges_m - exact.ranges_m)[exact.ranges_m < 5.0]
    assert 0.02 < diff.std() < 0.08
    empty = scan_all(open_world, pos, np.zeros(1), spec, 0.3, np.random.default_rng(2))
    assert np.all(empty.ranges_m == 5.0)


def test_lidar_beams_rotate_with_yaw():
    spec = LidarSpec(beams=360, max_range_m=20.0)
    pos = np.array([[2.0, 5.0]])
    turned = scan_all(ROOM, pos, np.array([np.pi / 2]), spec, 0.3, np.random.default_rng(0))
    # Body angle 0 now points north (y = 10 is 5 m away); body angle -pi/2 points east to the wall at 4.9.
    assert turned.ranges_m[0, 180] == pytest.approx(5.0, abs=1e-9)
    assert turned.ranges_m[0, 90] == pytest.approx(2.9, abs=1e-9)


def test_physics_clips_speed_and_integrates():
    res = move(ROOM, np.array([[1.0, 1.0]]), np.array([[3.0, 4.0]]), 0.1, 1.0, 0.3)
    assert res.speed_clipped[0]
    np.testing.assert_allclose(res.positions[0], [1.06, 1.08])
    ok = move(ROOM, np.array([[1.0, 1.0]]), np.array([[0.5, 0.0]]), 0.1, 1.0, 0.3)
    assert not ok.speed_clipped[0]
    np.testing.assert_allclose(ok.positions[0], [1.05, 1.0])


def test_physics_stops_a_robot_at_a_wall_and_never_tunnels():
    start = np.array([[4.5, 4.0]])
    res = move(ROOM, start, np.array([[1.0, 0.0]]), 0.2, 1.0, 0.3)  # would end 0.1 m from the wall
    assert res.blocked_obstacle[0]
    np.testing.assert_array_equal(res.positions, start)
    # A thin wall and a big step: the end pose is clear but the path crosses the wall.
    thin = PolygonWorld("thin", (0.0, 0.0, 10.0, 10.0), [rectangle(5.0, 0.0, 5.01, 10.0)])
    jump = move(thin, np.array([[4.0, 5.0]]), np.array([[10.0, 0.0]]), 0.2, 20.0, 0.3)
    assert jump.blocked_obstacle[0]


def test_physics_robot_robot_collision_stops_both_movers():
    pos = np.array([[1.0, 5.0], [1.7, 5.0], [3.0, 3.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    res = move(ROOM, pos, vel, 0.1, 1.0, 0.3)
    assert res.blocked_robot[0] and res.blocked_robot[1] and not res.blocked_robot[2]
    np.testing.assert_allclose(res.positions[:2], pos[:2])
    np.testing.assert_allclose(res.positions[2], [3.0, 3.1])


def test_truth_graph_and_lambda2():
    # Path of 3 robots behind the wall: 0-1 and 1-2 see each other, 0-2 is blocked by the wall.
    pos = np.array([[3.0, 6.0], [5.0, 9.0], [7.0, 6.0]])
    truth = ground_truth(ROOM, pos, comm_range_m=10.0)
    assert truth.edges == [(0, 1), (1, 2)]
    assert truth.connected
    assert truth.lambda2 == pytest.approx(2 - 2 * np.cos(np.pi / 3))
    far = ground_truth(ROOM, pos, comm_range_m=3.0)
    assert not far.connected and far.lambda2 == 0.0
    complete = np.ones((4, 4), dtype=bool) & ~np.eye(4, dtype=bool)
    assert unweighted_lambda2(complete) == pytest.approx(4.0)


def test_coverage_counts_only_reachable_free_space_and_grows_to_full():
    # A sealed box on the right is free but unreachable.
    world = PolygonWorld(
        "sealed", (0.0, 0.0, 10.0, 4.0),
        [rectangle(6.0, 0.0, 6.2, 4.0)],
    )
    starts = np.array([[1.0, 2.0]])
    cov = Coverage(world, starts, 0.3, 20.0, cell_m=0.2)
    area = cov.total * 0.2**2
    assert area == pytest.approx(6.0 * 4.0, rel=0.05)
    spec = LidarSpec(360, 20.0)
    scans = scan_all(world, starts, np.zeros(1), spec, 0.3, np.random.default_rng(0))
    frac = cov.update(starts, np.zeros(1), scans.ranges_m, spec.angles)
    assert frac > 0.95
    assert cov.update(starts, np.zeros(1), scans.ranges_m, spec.angles) == frac


@pytest.mark.parametrize(("gap_m", "right_counts"), [(0.5, False), (0.8, True)])
def test_coverage_of_a_fine_map_counts_only_what_the_robots_disc_fits_into(gap_m, right_counts):
    # A 0.05 m map, 8 x 4 m: a one-pixel wall at x = 4.00-4.05 m with one gap in it. Sampled at
    # the 0.2 m coverage cells' centres (x = 3.9, 4.1 m) the wall is not there at all.
    res = 0.05
    obstacle = np.zeros((80, 160), dtype=bool)
    obstacle[:, 80] = True
    half = round(gap_m / res / 2)
    obstacle[40 - half:40 + half, 80] = False
    cov = Coverage(GridWorld("gap", obstacle, res, (0.0, 0.0)), np.array([[1.0, 2.0]]), 0.3, 20.0, cell_m=0.2)
    right = cov.reachable[:, 21:].sum() * 0.2**2  # cells right of x = 4.2 m
    left = cov.reachable[:, :20].sum() * 0.2**2
    assert left == pytest.approx(4.0 * 4.0, rel=0.05)
    if right_counts:
        assert right == pytest.approx(3.8 * 4.0, rel=0.05)
    else:
        assert right == 0.0


def test_coverage_is_partial_behind_a_wall():
    starts = np.array([[2.0, 2.0]])
    cov = Coverage(ROOM, starts, 0.3, 20.0)
    spec = LidarSpec(360, 20.0)
    scans = scan_all(ROOM, starts, np.zeros(1), spec, 0.3, np.random.default_rng(0))
    frac = cov.update(starts, np.zeros(1), scans.ranges_m, spec.angles)
    assert 0.4 < frac < 0.75


def test_auto_starts_are_clear_spaced_and_connected():
    bw = builtin_world("office")
    starts = auto_starts(bw.world, bw.start_anchor, 8, 0.3)
    check_starts(bw.world, starts, 0.3)
    assert ground_truth(bw.world, starts, 10.0).connected


def test_bad_starts_are_refused_with_the_robot_named():
    with pytest.raises(StartError, match=r"robot 1: start .* inside an obstacle"):
        check_starts(ROOM, np.array([[1.0, 1.0], [5.0, 4.0]]), 0.3)
    with pytest.raises(StartError, match=r"robot 0: start .* 0\.10 m from an obstacle"):
        check_starts(ROOM, np.array([[4.8, 4.0]]), 0.3)
    with pytest.raises(StartError, match="robots 0 and 1"):
        check_starts(ROOM, np.array([[2.0, 2.0], [2.3, 2.0]]), 0.3)
    tiny = PolygonWorld("tiny", (0.0, 0.0, 2.0, 2.0), [])
    with pytest.raises(StartError, match="only"):
        auto_starts(tiny, (1.0, 1.0), 6, 0.3)


def test_simulator_tick_moves_robots_and_counts_collision_events():
    cfg = load_config(None, ["robots.count=2", "robots.starts=[[4.0, 4.0], [2.0, 2.0]]", "run.dt_s=0.1"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    obs = sim.sense()
    assert obs.tick == 0 and obs.scans.ranges_m.shape == (2, 360)
    # Robot 0 drives into the wall at x = 10 - 0.1 door wall (two_room wall at x = 9.9).
    for _ in range(80):
        sim.advance(np.array([[1.0, 0.0], [0.0, 0.5]]), np.zeros(2))
    assert sim.positions[0, 0] <= 9.9 - 0.3 + 1e-9
    assert sim.counters.collisions == 1  # one contact event, however long it pushes
    assert sim.counters.blocked_ticks > 1
    np.testing.assert_allclose(sim.positions[1], [2.0, 6.0])
    assert sim.tick == 80 and sim.t_s == pytest.approx(8.0)


def test_simulator_radio_models():
    base = ["robots.count=3", "robots.starts=[[8.0, 2.0], [12.0, 2.0], [8.0, 5.0]]", "radio.comm_range_m=5.0"]
    for model, expect in (("none", 3), ("range", 3), ("range+los", 1)):
        cfg = load_config(None, [*base, f'radio.model="{model}"'])
        sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
        first = sim.sense()
        assert first.links == () and len(first.forming) == expect, model  # new links form for a tick
        sim.advance(np.zeros((3, 2)), np.zeros(3))
        second = sim.sense()
        assert len(second.links) == expect and second.forming == (), model
    bad = load_config(None, [*base, "radio.link=[{a = 1, b = 5, loss = 0.5}]"])
    with pytest.raises(ValueError, match=r"radio.link\[0\]: a=1, b=5"):
        Simulator(bad, load_world(bad), np.random.default_rng(0))
    cfg = load_config(None, [*base, 'radio.model="range"', "radio.loss=0.25"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    sim.sense()
    sim.advance(np.zeros((3, 2)), np.zeros(3))
    assert {link.loss for link in sim.sense().links} == {0.25}


def test_a_link_forms_for_one_tick_when_new_or_back_after_relink_ticks():
    # Robot 1 drives out of range and back: a short gap keeps the link, a long one forms it anew.
    cfg = load_config(None, ["robots.count=2", "robots.starts=[[2.0, 2.0], [4.0, 2.0]]", 'radio.model="range"',
                             "radio.comm_range_m=3.0", "robots.u_max_mps=20.0"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    out, back = np.array([[0.0, 0.0], [15.0, 0.0]]), np.array([[0.0, 0.0], [-15.0, 0.0]])
    still = np.zeros((2, 2))

    def tick(v: np.ndarray) -> tuple[int, int]:
        obs = sim.sense()
        assert sim.sense().forming == obs.forming  # idempotent within a tick
        sim.advance(v, np.zeros(2))
        return len(obs.links), len(obs.forming)

    assert tick(still) == (0, 1) and tick(out) == (1, 0)
    for _ in range(RELINK_TICKS - 1):
        assert tick(still) == (0, 0)
    assert tick(back) == (0, 0)  # out of reach for RELINK_TICKS ticks: the link is remembered
    assert tick(still) == (1, 0) and tick(out) == (1, 0)
    for _ in range(RELINK_TICKS):
        tick(still)
    assert tick(back) == (0, 0) and tick(still) == (0, 1)  # out for RELINK_TICKS + 1 ticks: formed anew
    assert tick(still) == (1, 0)


def test_physics_discs_cannot_swap_through_each_other_in_one_big_step():
    pos = np.array([[5.0, 9.0], [5.8, 9.0]])
    res = move(ROOM, pos, np.array([[1.0, 0.0], [-1.0, 0.0]]), 1.0, 1.0, 0.3)
    assert res.blocked_robot.all()
    np.testing.assert_allclose(res.positions, pos)


def test_physics_robots_that_start_too_close_may_separate():
    pos = np.array([[5.0, 9.0], [5.4, 9.0]])
    res = move(ROOM, pos, np.array([[-0.5, 0.0], [0.5, 0.0]]), 0.1, 1.0, 0.3)
    assert not res.blocked_robot.any()
    np.testing.assert_allclose(res.positions, [[4.95, 9.0], [5.45, 9.0]])


def test_physics_disc_does_not_clip_a_wall_corner():
    # The wall x in [4.9, 5.1], y <= 8 ends at y = 8; pass its tip at 0.25 m with r = 0.3.
    start = np.array([[4.5, 8.25]])
    res = move(ROOM, start, np.array([[1.0, 0.0]]), 1.0, 1.0, 0.3)
    assert res.blocked_obstacle[0]


def test_overlapping_obstacles_stay_solid_where_they_overlap():
    world = PolygonWorld("overlap", (0.0, 0.0, 20.0, 20.0), [rectangle(5, 5, 10, 10), rectangle(8, 8, 12, 12)])
    pts = np.array([[9.0, 9.0], [6.0, 6.0], [11.0, 11.0], [13.0, 13.0]])
    np.testing.assert_array_equal(world.free_mask(pts), [False, False, False, True])
    with pytest.raises(StartError, match="inside an obstacle"):
        check_starts(world, pts[:1], 0.3)


def test_auto_starts_keep_two_radii_apart_for_big_robots():
    bw = builtin_world("large")
    starts = auto_starts(bw.world, bw.start_anchor, 6, 0.7, spacing_m=1.2)
    check_starts(bw.world, starts, 0.7)


def test_compiled_coverage_update_equals_the_numpy_reference():
    from realm_swarm.config import load_config
    from sim_server.sim import Simulator, load_world

    cfg = load_config("configs/demo.toml", ["robots.count=6"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(4))
    rng = np.random.default_rng(9)
    fast = Coverage(sim.world, sim.positions, 0.3, cfg.lidar.max_range_m)
    ref = Coverage(sim.world, sim.positions, 0.3, cfg.lidar.max_range_m)
    for _ in range(40):
        obs = sim.sense()
        a = fast.update(obs.positions, obs.yaws, obs.scans.ranges_m, sim.lidar.angles)
        b = ref.update_reference(obs.positions, obs.yaws, obs.scans.ranges_m, sim.lidar.angles)
        assert a == b
        sim.advance(rng.uniform(-1, 1, (6, 2)) * 0.7, rng.uniform(-1, 1, 6))
    assert np.array_equal(fast.covered, ref.covered) and 0.0 < a < 1.0
