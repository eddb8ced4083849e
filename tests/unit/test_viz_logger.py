"""SwarmLogger into a real .rrd file, read back with rerun's reader; the subscriber's decoding."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import rerun as rr

from realm_swarm.config import ZenohConfig
from realm_swarm.mapping import FREE, OCCUPIED, GridSpec, OccupancyMap
from realm_swarm.messages import MAX_ROBOTS, TruthMsg
from realm_swarm.robot_messages import MapDelta, State, Telemetry
from realm_swarm.team import HAS_TARGET, HOLDING, Record, TeamTable
from realm_swarm.transport import Bus, Inbound, zenoh_config
from realm_swarm.visibility import VisibleRegion
from realm_swarm.viz.logger import SwarmLogger, symmetric_weights, weight_rgb, weighted_lambda2
from realm_swarm.viz.subscriber import VizSubscriber
from realm_swarm.viz.team_map import FREE_GREY, OCCUPIED_GREY, RECORDER_OWNER, UNKNOWN_GREY, TeamMap
from tests.rrd import image_at, read_rrd

ANGLES = np.linspace(-np.pi, np.pi, 360, endpoint=False)
ROOM = VisibleRegion.from_scan(np.full(360, 4.0), ANGLES, 10.0, 150.0).to_bytes()  # a round room, r = 4 m
POS = {0: (0.0, 0.0), 1: (2.0, 0.0), 2: (0.0, 2.0)}


def state(i: int, tick: int, yaw: float = 0.0) -> State:
    x, y = POS[i]
    return State(i, tick, 0.1 * tick, x, y, yaw, ROOM, 1.0, "leader" if i == 0 else "follower", -1.0, 1.0, True)


def tel(i: int, tick: int, row: dict[int, float]) -> Telemetry:
    return Telemetry(i, tick, 0.1 * tick, 1.5, 0.5, True, row, {j: 1.0 for j in row}, 0.1 * i, 0.5, 1.0,
                     "leader" if i == 0 else "follower", 0, 0)


def truth(tick: int, edges: tuple[tuple[int, int], ...]) -> TruthMsg:
    return TruthMsg(tick, 0.1 * tick, POS, edges, True, 1.0 + tick, 0.1, 0)


def record(tmp_path, steps) -> tuple[dict, set]:
    rec = rr.RecordingStream("test-viz")
    rec.save(tmp_path / "t.rrd")
    logger = SwarmLogger(rec)
    steps(logger)
    logger.flush()
    rec.flush()
    rec.disconnect()
    return read_rrd(tmp_path / "t.rrd")


def test_edges_are_coloured_by_weight_and_false_and_lost_edges_are_flagged(tmp_path):
    def steps(lg: SwarmLogger) -> None:
        lg.on_truth(truth(0, ((0, 1), (0, 2))), 100.0)
        for i in range(3):
            lg.on_state(state(i, 0), 100.0)
        lg.on_telemetry(tel(0, 0, {1: 0.8, 2: 0.6}), 100.0)
        lg.on_telemetry(tel(1, 0, {0: 0.8}), 100.0)
        lg.on_telemetry(tel(2, 0, {0: 0.6}), 100.0)
        lg.on_truth(truth(0, ((0, 1), (0, 2))), 100.05)  # a lockstep resend: skipped
        # Tick 1: the true edge 0-2 breaks, while robot 1 claims a neighbour 2 the truth lacks.
        lg.on_truth(truth(1, ((0, 1),)), 100.1)
        lg.on_telemetry(tel(0, 1, {1: 0.8}), 100.1)
        lg.on_telemetry(tel(1, 1, {0: 0.8, 2: 0.4}), 100.1)
        lg.on_telemetry(tel(2, 1, {1: 0.4}), 100.1)

    rows, static = record(tmp_path, steps)
    assert "/world" in static
    assert rows["/plots/lambda2/true"]["tick"] == [0, 1]
    assert [v[0] for v in rows["/plots/lambda2/true"]["Scalars:scalars"]] == [1.0, 2.0]
    weighted = rows["/world/edges/weighted"]
    assert weighted["tick"] == [0, 1]
    assert [sorted(x) for x in weighted["LineStrips2D:labels"]] == [["0-1 A=0.80", "0-2 A=0.60"],
                                                                    ["0-1 A=0.80", "1-2 A=0.40"]]
    false = rows["/world/edges/false"]["LineStrips2D:strips"]
    assert false[0] in ([], None) and np.allclose(false[1], [[POS[1], POS[2]]])
    lost = rows["/world/edges/lost"]["LineStrips2D:strips"]
    assert lost[0] in ([], None) and np.allclose(lost[1], [[POS[0], POS[2]]])
    assert [v[0] for v in rows["/plots/leader"]["Scalars:scalars"]] == [0.0, 0.0]
    assert np.allclose([v[0] for v in rows["/plots/uc/2"]["Scalars:scalars"]], [0.2, 0.2])
    # Timelines: sim time in ns, wall time as a timestamp.
    assert rows["/plots/lambda2/true"]["sim_time"] == [0, 100_000_000]
    assert rows["/world/robots/1"]["wall_time"][0] == 100_000_000_000


def test_region_is_the_back_flipped_hull_in_the_world_frame(tmp_path):
    def steps(lg: SwarmLogger) -> None:
        lg.on_state(state(1, 3, yaw=1.0), 5.0)
        lg.on_state(state(1, 3, yaw=1.0), 5.0)  # same tick again: skipped

    rows, _ = record(tmp_path, steps)
    region = rows["/world/robots/1/region"]
    assert region["tick"] == [3]
    ring = np.array(region["LineStrips2D:strips"][0][0])
    r = np.linalg.norm(ring - POS[1], axis=1)
    assert ring.shape[0] > 30 and np.allclose(r, 4.0, atol=0.01)  # the 4 m room around robot 1
    heading = rows["/world/robots/1/heading"]["Arrows2D:vectors"][0][0]
    assert np.allclose(np.arctan2(heading[1], heading[0]), 1.0, atol=1e-5)


def test_weights_helpers():
    tels = {0: tel(0, 0, {1: 1.0}), 1: tel(1, 0, {0: 0.5}), 2: tel(2, 0, {})}
    assert symmetric_weights(tels) == {(0, 1): 0.75}
    assert weighted_lambda2(tels) == 0.0  # robot 2 is isolated
    assert weighted_lambda2({0: tels[0]}) is None
    colours = weight_rgb(np.array([0.0, 0.5, 1.0, 3.0]))
    assert colours[0, 0] > colours[0, 1] and colours[2, 1] > colours[2, 0] and (colours[3] == colours[2]).all()


def test_malformed_samples_are_counted_not_fatal(tmp_path):
    rec = rr.RecordingStream("test-viz-bad")
    rec.save(tmp_path / "bad.rrd")
    bus = Bus(zenoh_config(ZenohConfig(multicast_scouting=False)))
    try:
        sub = VizSubscriber("s", bus, SwarmLogger(rec), wall=lambda: 1.0)
        sub.handle(Inbound("realm/s/sim/truth", b"\xc1junk"))
        sub.handle(Inbound("realm/s/robot/0/state", state(1, 0).to_bytes()))  # robot 1's state on robot 0's key
        sub.handle(Inbound("realm/s/robot/x/telemetry", tel(0, 0, {}).to_bytes()))
        sub.handle(Inbound("realm/s/robot/0/telemetry", tel(0, 0, {}).to_bytes()))
        assert sub.invalid_messages == 3
        assert sub.logger.counts.telemetry == 1
    finally:
        bus.close()
        rec.disconnect()


def test_exploration_hooks_write_their_entities(tmp_path):
    def steps(lg: SwarmLogger) -> None:
        grid = np.full((4, 6), np.nan)
        grid[0, :] = 1.0
        grid[1:, :] = 0.0
        lg.log_occupancy(2, 7, 0.7, 1.0, grid, 0.5, (-1.0, -1.0))
        lg.log_frontiers(2, 7, 0.7, 1.0, np.array([[1.0, 1.0], [2.0, 1.5]]))
        lg.log_target(2, 7, 0.7, 1.0, (3.0, 4.0))
        lg.log_path(2, 7, 0.7, 1.0, np.array([[0.0, 0.0], [1.0, 1.0], [3.0, 4.0]]))
        lg.log_target(2, 8, 0.8, 1.1, None)

    rows, _ = record(tmp_path, steps)
    assert rows["/world/robots/2/frontiers"]["Points2D:positions"][0] == [[1.0, 1.0], [2.0, 1.5]]
    assert rows["/world/robots/2/path"]["tick"] == [7]
    assert rows["/world/robots/2/target"]["tick"] == [7, 8]  # set, then cleared
    assert rows["/world/robots/2/occupancy"]["tick"] == [7]


def test_entity_paths_are_checked():
    from realm_swarm import entities

    assert entities.robot_part(3, "region") == "world/robots/3/region"
    assert entities.lambda2_est(1) == "plots/lambda2/est/1"
    with pytest.raises(ValueError, match="part"):
        entities.robot_part(0, "map")


def test_without_a_sim_ticks_move_on_with_telemetry_and_edges_join_the_state_poses(tmp_path):
    n_ticks = 12

    def steps(lg: SwarmLogger) -> None:
        for k in range(n_ticks):
            for i in range(2):
                lg.on_state(state(i, k), 10.0 + k)
                lg.on_telemetry(tel(i, k, {1 - i: 0.5}), 10.0 + k)
        # Before the final flush the ticks up to n - 1 - TELEMETRY_HELD are out already.
        assert lg.counts.ticks_flushed == n_ticks - 5

    rows, _ = record(tmp_path, steps)
    weighted = rows["/world/edges/weighted"]
    assert weighted["tick"] == list(range(n_ticks))
    assert np.allclose(weighted["LineStrips2D:strips"][0], [[POS[0], POS[1]]])
    assert "/world/edges/false" not in rows  # nothing to judge edges by without truth


def test_a_robot_whose_token_goes_is_cleared_from_the_map_and_logged(tmp_path):
    rec = rr.RecordingStream("test-viz-gone")
    rec.save(tmp_path / "gone.rrd")
    bus = Bus(zenoh_config(ZenohConfig(multicast_scouting=False)))
    try:
        sub = VizSubscriber("s", bus, SwarmLogger(rec), wall=lambda: 3.0)
        sub.handle(Inbound("realm/s/alive/1", b""))
        sub.handle(Inbound("realm/s/sim/truth", truth(4, ()).to_bytes()))
        sub.handle(Inbound("realm/s/robot/1/state", state(1, 4).to_bytes()))
        sub.handle(Inbound("realm/s/alive/1", b"", deleted=True))
        sub.handle(Inbound("realm/s/alive/x", b""))  # malformed: counted
        sub.handle(Inbound("realm/s/alive/x", b"", deleted=True))  # its removal: not counted again
        assert sub.invalid_messages == 1
    finally:
        bus.close()
        rec.flush()
        rec.disconnect()
    rows, _ = read_rrd(tmp_path / "gone.rrd")
    assert rows["/events"]["TextLog:text"] == [["robot 1 alive"], ["robot 1 gone"]]
    assert rows["/events"]["tick"] == [0, 4]
    assert any(k.startswith("Clear") for k in rows["/world/robots/1"])


def test_reading_back_keeps_a_clear_chunk_ahead_of_the_pose_chunk_aligned_with_its_ticks(tmp_path):
    # Chunks flushed together leave rerun's batcher in an order that changes per process; force the
    # bad order (the Clear first) so the reader must pad each chunk's missing columns where its rows are.
    rec = rr.RecordingStream("test-viz-order")
    rec.save(tmp_path / "order.rrd")
    rec.set_time("tick", sequence=5)
    rec.log("world/robots/0", rr.Clear(recursive=True))
    rec.flush()
    for k in (3, 4, 5):
        rec.set_time("tick", sequence=k)
        rec.log("world/robots/0", rr.Points2D([[float(k), 0.0]]))
    rec.flush()
    rec.disconnect()
    robot = read_rrd(tmp_path / "order.rrd")[0]["/world/robots/0"]
    assert robot["tick"] == [3, 4, 5, 5]
    assert [p[0][0] if p else None for p in robot["Points2D:positions"]] == [3.0, 4.0, None, 5.0]  # log order
    assert robot["Clear:is_recursive"][2] == [True] and robot["Clear:is_recursive"][3] is None


def with_team(st: State, *records: Record) -> State:
    table = TeamTable()
    for r in records:
        table.put(r)
    return dataclasses.replace(st, team=table.to_bytes())


def test_a_robots_target_is_its_own_team_record_logged_when_it_changes(tmp_path):
    def steps(lg: SwarmLogger) -> None:
        # Robot 1 relays robot 0's target: it is robot 0's, not robot 1's.
        lg.on_state(with_team(state(1, 0), Record(0, 0, 6.0, 6.0, 3.0, HAS_TARGET), Record(1, 0)), 1.0)
        lg.on_state(with_team(state(0, 0), Record(0, 0, 6.0, 6.0, 3.0, HAS_TARGET)), 1.0)
        lg.on_state(with_team(state(0, 1), Record(0, 1, 6.0, 6.0, 2.9, HAS_TARGET)), 1.1)  # same: not again
        lg.on_state(with_team(state(0, 2), Record(0, 2, 7.5, 6.0, 2.0, HAS_TARGET | HOLDING)), 1.2)
        lg.on_state(with_team(state(0, 3), Record(0, 3, 7.5, 6.0, 2.0, 0)), 1.3)  # stood down: cleared
        lg.on_state(with_team(state(0, 4), Record(0, 4, 7.5, 6.0, 2.0, 0)), 1.4)

    rows, _ = record(tmp_path, steps)
    target = rows["/world/robots/0/target"]
    assert target["tick"] == [0, 2, 3]
    assert target["Points2D:positions"][:2] == [[[6.0, 6.0]], [[7.5, 6.0]]]
    assert target["Points2D:labels"][0] == ["target 0"]
    assert any(k.startswith("Clear") for k in target) and target["Points2D:positions"][2] is None
    assert "/world/robots/1/target" not in rows


SPEC = GridSpec.covering((0.0, 0.0, 8.0, 6.0), 0.2)
RING = np.linspace(-np.pi, np.pi, 180, endpoint=False)


def robot_map(owner: int, xy: tuple[float, float]) -> OccupancyMap:
    """Robot ``owner``'s map after three scans of a 2 m round room around ``xy``."""
    m = OccupancyMap(SPEC, owner)
    for _ in range(3):
        m.integrate(np.array(xy), 0.0, np.full(RING.size, 2.0), RING, 10.0)
    return m


def delta(m: OccupancyMap, tick: int) -> MapDelta:
    """What the robot sends (over the wire and back)."""
    return MapDelta.from_bytes(MapDelta.build(m.owner, tick, m.take_pending(4096)).to_bytes())


def test_the_team_map_is_the_sum_of_every_robots_newest_layer():
    assert RECORDER_OWNER >= MAX_ROBOTS  # no robot's layer is mistaken for the recorder's own
    a, b = robot_map(0, (2.0, 3.0)), robot_map(1, (6.0, 3.0))
    team = TeamMap(SPEC)
    assert team.merge(delta(a, 5)) > 0 and team.merge(delta(b, 5)) > 0
    stale = MapDelta.build(0, 5, [(0, cr, cc, 1, a.chunk_data(0, cr, cc)) for cr, cc in [(0, 0)]])
    assert team.merge(stale) == 0  # an older version of a chunk held is not taken
    fused = a.layers[0].astype(np.int32) + b.layers[1]  # brute force: the sum of the layers
    want = np.where(fused > OCCUPIED, OCCUPIED_GREY, np.where(fused < FREE, FREE_GREY, UNKNOWN_GREY))
    image = team.image()
    assert image.shape == (SPEC.rows, SPEC.cols) and np.array_equal(image, want)
    assert not team.changed
    r, c = SPEC.cell_of(np.array([[2.0, 3.0], [6.0, 3.0]])).T
    assert (image[r, c] == FREE_GREY).all()  # each robot's own cell is free, row 0 at the bottom
    r, c = SPEC.cell_of(np.array([[2.0, 5.05]]))[0]
    assert image[r, c] == OCCUPIED_GREY  # the room's wall 2 m north of robot 0
    bad = MapDelta.build(1, 6, [(1, 99, 0, 9, b.chunk_data(1, 0, 0))])
    with pytest.raises(ValueError, match="outside"):
        team.merge(bad)


def test_the_team_map_is_logged_every_two_sim_seconds_and_at_the_end(tmp_path):
    a = OccupancyMap(SPEC, 0)

    def steps(lg: SwarmLogger) -> None:
        lg.track_team_map(SPEC)
        for k in range(30):  # 3 s at 10 Hz, a delta every tick
            lg.on_truth(truth(k, ()), 10.0 + 0.1 * k)
            # Beams at the 2 m max range hit nothing (a ring of returns moving with the robot
            # would be walls the map keeps: the worlds are static).
            a.integrate(np.array([2.0 + 0.1 * k, 3.0]), 0.0, np.full(RING.size, 2.0), RING, 2.0)
            lg.on_map(delta(a, k), 10.0 + 0.1 * k)
        assert lg.counts.map_deltas == 30 and lg.counts.maps_logged == 2  # at t = 0 s and 2 s

    rows, _ = record(tmp_path, steps)
    team = rows["/world/team_map"]
    assert team["tick"] == [0, 20, 29]  # ...and the news since, at flush
    assert team["sim_time"] == [0, 2_000_000_000, 2_900_000_000]
    assert np.allclose(team["Transform3D:scale"][0], [[SPEC.cell_m, SPEC.cell_m, 1.0]])
    assert np.allclose(team["Transform3D:translation"][0], [[SPEC.x0_m, SPEC.y0_m, 0.0]])
    last = image_at(team, 2)
    assert last.shape == (SPEC.rows, SPEC.cols)
    r, c = SPEC.cell_of(np.array([[2.0, 3.0], [4.9, 3.0], [7.5, 3.0]])).T
    assert list(last[r, c]) == [FREE_GREY, FREE_GREY, UNKNOWN_GREY]  # the path seen, beyond it not


def test_map_deltas_are_decoded_only_with_a_grid_and_a_bad_one_is_counted(tmp_path):
    rec = rr.RecordingStream("test-viz-map")
    rec.save(tmp_path / "map.rrd")
    bus = Bus(zenoh_config(ZenohConfig(multicast_scouting=False)))
    try:
        logger = SwarmLogger(rec)
        sub = VizSubscriber("s", bus, logger, wall=lambda: 1.0)
        good = MapDelta.build(0, 0, robot_map(0, (2.0, 3.0)).take_pending(4096)).to_bytes()
        sub.handle(Inbound("realm/s/robot/0/map", b"\xc1junk"))  # no grid: not even decoded
        assert sub.invalid_messages == 0
        logger.track_team_map(SPEC)
        sub.handle(Inbound("realm/s/robot/0/map", b"\xc1junk"))
        sub.handle(Inbound("realm/s/robot/1/map", good))  # robot 0's delta on robot 1's key
        sub.handle(Inbound("realm/s/robot/0/map", good))
        assert sub.invalid_messages == 2 and logger.counts.map_deltas == 1
        assert logger.team_map is not None and logger.team_map.chunks_taken > 0
    finally:
        bus.close()
        rec.disconnect()


def test_a_robots_telemetry_trailing_the_next_truths_still_counts_for_its_tick(tmp_path):
    def steps(lg: SwarmLogger) -> None:
        for i in range(3):
            lg.on_liveliness(i, True, 1.0)
        lg.on_truth(truth(0, ()), 1.0)
        for i in range(3):
            lg.on_telemetry(tel(i, 0, {}), 1.0)
        assert lg.counts.ticks_flushed == 1  # complete: out at once, no truth of a later tick needed
        lg.on_telemetry(tel(0, 0, {}), 1.2)  # a second answer to tick 0 (after its tick went out): skipped
        assert lg.counts.repeats == 1
        for k in range(1, 5):  # robot 0's reports reach the recorder late (by another route than the sim's)
            lg.on_truth(truth(k, ()), 1.0 + k)
            for i in (1, 2):
                lg.on_telemetry(tel(i, k, {}), 1.0 + k)
        assert lg.counts.ticks_flushed == 1  # tick 1 waits for robot 0 (and holds the ticks after it)
        lg.on_telemetry(tel(0, 1, {}), 5.5)  # robot 0's report of tick 1, three truths late
        assert lg.counts.ticks_flushed == 2
        for k in range(2, 5):
            lg.on_telemetry(tel(0, k, {}), 5.5)
        assert lg.counts.ticks_flushed == 5
        lg.on_truth(truth(5, ()), 6.0)
        for i in (0, 1):
            lg.on_telemetry(tel(i, 5, {}), 6.0)
        lg.on_liveliness(2, False, 6.1)  # robot 2 is gone: tick 5 is complete without it
        assert lg.counts.ticks_flushed == 6

    rows, _ = record(tmp_path, steps)
    assert [v[0] for v in rows["/plots/leader"]["Scalars:scalars"]] == [0.0] * 6  # robot 0 leads every tick
    assert rows["/plots/lambda2/est/0"]["tick"] == [0, 1, 2, 3, 4, 5]
