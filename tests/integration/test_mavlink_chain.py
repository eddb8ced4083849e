"""The whole frame chain in one process: sim state -> simulated vehicle -> UDP -> adapter -> the node's Odom/Scan.

A real ``Simulator`` (turned to a non-zero yaw), the real ``MavlinkFleet`` and the real
``MavlinkVehicle`` over loopback UDP: the odometry and scan the agent would receive must be the
sim's own (the scan to the centimetre of the wire), and a world-frame command must come back
out of the vehicle as the same world velocity.
"""

from __future__ import annotations

import math
import queue
import threading

import numpy as np

from agents.mavlink_vehicle import MavlinkVehicle
from realm_swarm.config import load_config
from realm_swarm.messages import CmdVel, Odom, Scan
from realm_swarm.transport import Inbound
from sim_server.mav_fleet import MavlinkFleet
from sim_server.sim import Simulator, load_world
from tests.integration.mavlink_peers import free_udp_base
from tests.integration.procs import wait_for


def test_odometry_and_scan_reach_the_agent_unchanged_and_commands_come_back_in_the_world_frame():
    cfg = load_config(None, ["robots.count=2", "robots.starts=[[3.0, 4.0], [6.0, 5.0]]", "run.swarm=\"chain\""])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    sim.yaws[:] = [0.7, -2.0]  # not facing east: the body frames differ from the world's
    base = free_udp_base(2)
    fleet = MavlinkFleet(cfg, base)
    fleet.start()
    inbox: queue.Queue[Inbound] = queue.Queue()
    vehicle = MavlinkVehicle(cfg, 1, f"udpout:127.0.0.1:{base + 1}", inbox.put)
    stop = threading.Event()
    try:
        obs = sim.sense()
        fleet.on_tick(obs, sim.lidar.angles, sim.lidar.max_range_m)
        vehicle.open(stop)
        got: dict[str, object] = {}

        def received() -> bool:
            while not inbox.empty():
                item = inbox.get()
                got[item.key.rsplit("/", 1)[1]] = item
            return {"odom", "scan"} <= set(got)

        wait_for(received, 10, "odometry and a scan from the vehicle")
        odom = Odom.from_bytes(got["odom"].payload)
        scan = Scan.from_bytes(got["scan"].payload)
        assert odom.robot_id == scan.robot_id == 1 and odom.tick == scan.tick == 0
        assert math.isclose(odom.x_m, 6.0, abs_tol=1e-5) and math.isclose(odom.y_m, 5.0, abs_tol=1e-5)
        assert math.isclose(math.cos(odom.yaw_rad - (-2.0)), 1.0, abs_tol=1e-9)
        assert np.allclose(scan.angles_rad, sim.lidar.angles)  # same beams, body frame FLU
        keep = ~obs.scans.robot_hit[1]
        assert np.array_equal(scan.robot_hit, obs.scans.robot_hit[1])  # robots' bodies are unknown, dropped
        assert np.allclose(scan.ranges_m[keep], obs.scans.ranges_m[1][keep], atol=0.005 + 1e-6)
        # A command toward world (+x, -y) arrives at the vehicle as that world velocity.
        vehicle.command(CmdVel(1, 0, 0.3, -0.4), peers_stale=False)
        wait_for(lambda: fleet.velocity(1, None)[:2] != (0.0, 0.0), 10, "the setpoint to reach the vehicle")
        vx, vy, _ = fleet.velocity(1, None)
        assert math.isclose(vx, 0.3, abs_tol=1e-6) and math.isclose(vy, -0.4, abs_tol=1e-6)
        # In lockstep the vehicle flies the command stamped for the tick it answers.
        assert fleet.answered(1, obs.t_s) and not fleet.answered(1, obs.t_s + cfg.run.dt_s)
        assert fleet.velocity(1, obs.t_s)[:2] == (vx, vy)
        assert fleet.velocity(0, None) == (0.0, 0.0, 0.0)  # robot 0 has no one flying it
    finally:
        stop.set()
        vehicle.close()
        fleet.close()


def test_the_fleet_answers_message_requests_and_interval_changes():
    import time

    from realm_swarm.mavlink_link import connect, mavlink

    M = mavlink
    cfg = load_config(None, ["robots.count=1", "robots.starts=[[3.0, 4.0]]"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    base = free_udp_base(1)
    fleet = MavlinkFleet(cfg, base)
    fleet.start()
    gcs = connect(f"udpout:127.0.0.1:{base}", 200, 190)
    try:
        fleet.on_tick(sim.sense(), sim.lidar.angles, sim.lidar.max_range_m)
        got: list = []

        def pump() -> None:
            while (m := gcs.recv_match(blocking=False)) is not None:
                got.append((time.monotonic(), m))

        def ask(command: int, *params: float):
            got.clear()
            gcs.mav.command_long_send(1, 1, command, 0, *params, *([0.0] * (7 - len(params))))
            wait_for(lambda: (pump() or True) and any(m.get_type() == "COMMAND_ACK" for _, m in got), 5, "an ack")
            return next(m for _, m in got if m.get_type() == "COMMAND_ACK")

        gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # tells the vehicle where we are
        ack = ask(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == M.MAV_RESULT_ACCEPTED and ack.target_system == 200
        wait_for(lambda: (pump() or True) and any(m.get_type() == "AUTOPILOT_VERSION" for _, m in got), 5,
                 "AUTOPILOT_VERSION")
        version = next(m for _, m in got if m.get_type() == "AUTOPILOT_VERSION")
        assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert ask(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == M.MAV_RESULT_ACCEPTED
        assert ask(M.MAV_CMD_REQUEST_MESSAGE, 9999).result == M.MAV_RESULT_UNSUPPORTED
        assert ask(M.MAV_CMD_DO_SET_SERVO, 1, 1500).result == M.MAV_RESULT_UNSUPPORTED
        # ATTITUDE at 50 Hz, then off.
        assert ask(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20_000).result == M.MAV_RESULT_ACCEPTED
        got.clear()
        start = time.monotonic()
        wait_for(lambda: (pump() or True) and time.monotonic() - start > 1.0, 5, "a second of telemetry")
        rate = sum(1 for _, m in got if m.get_type() == "ATTITUDE") / (time.monotonic() - start)
        assert 35.0 < rate < 65.0, rate
        assert ask(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1).result == M.MAV_RESULT_ACCEPTED
        got.clear()
        start = time.monotonic()
        wait_for(lambda: (pump() or True) and time.monotonic() - start > 0.5, 5, "half a second of telemetry")
        kinds = {m.get_type() for _, m in got}
        assert "ATTITUDE" not in kinds and "LOCAL_POSITION_NED" in kinds
    finally:
        gcs.close()
        fleet.close()
