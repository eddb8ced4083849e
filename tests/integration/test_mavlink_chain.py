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
