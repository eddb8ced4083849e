"""SwarmLogger into a real .rrd file, read back with rerun's reader; the subscriber's decoding."""

from __future__ import annotations

import numpy as np
import rerun as rr

from realm_swarm.config import ZenohConfig
from realm_swarm.messages import TruthMsg
from realm_swarm.robot_messages import State, Telemetry
from realm_swarm.transport import Bus, Inbound, zenoh_config
from realm_swarm.visibility import VisibleRegion
from realm_swarm.viz.logger import SwarmLogger, symmetric_weights, weight_rgb, weighted_lambda2
from realm_swarm.viz.subscriber import VizSubscriber
from tests.rrd import read_rrd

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
    import pytest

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
