"""The MAVLink adapter driven message by message, with an injected clock and a recording link (no sockets)."""

from __future__ import annotations

import math

import numpy as np

from agents.mavlink_vehicle import MavlinkVehicle
from realm_swarm.config import load_config
from realm_swarm.mavlink_link import TYPE_MASK_VELOCITY_NO_YAW_RATE, mavlink
from realm_swarm.messages import CmdVel, Odom, Scan
from realm_swarm.transport import Inbound
from sim_server.mav_sectors import scan_to_sectors

M = mavlink


class RecordingLink:
    """Stands in for a pymavlink connection: what the adapter sends is decoded and kept."""

    def __init__(self) -> None:
        self.mav = M.MAVLink(self, 255, 191)
        self._parser = M.MAVLink(None)
        self.sent: list[object] = []

    def write(self, data: bytes) -> None:
        self.sent += self._parser.parse_buffer(data) or []

    def of(self, kind: str) -> list:
        return [m for m in self.sent if m.get_type() == kind]


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


VEHICLE = M.MAVLink(None, srcSystem=1, srcComponent=1)


def from_vehicle(msg):
    """A message as the adapter receives it (packed and parsed, so the header names system 1)."""
    return M.MAVLink(None).parse_buffer(msg.pack(VEHICLE))[0]


def heartbeat(custom_mode: int, armed: bool):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return from_vehicle(VEHICLE.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                                 custom_mode, M.MAV_STATE_STANDBY))


def telemetry(stamp_ms: int, north: float, east: float, yaw_ned: float) -> list:
    angles = -np.pi + np.arange(360) * np.pi / 180
    ranges = np.full(360, 10.0)
    ranges[180] = 2.0  # straight ahead
    msgs = [from_vehicle(VEHICLE.obstacle_distance_encode(stamp_ms * 1000, 0, s.distances_cm, 1, s.min_cm, s.max_cm,
                                                          s.increment_deg, s.angle_offset_deg, M.MAV_FRAME_BODY_FRD))
            for s in scan_to_sectors(ranges, np.zeros(360, bool), angles, 10.0, 1.0)]
    msgs.append(from_vehicle(VEHICLE.attitude_encode(stamp_ms, 0, 0, yaw_ned, 0, 0, 0)))
    msgs.append(from_vehicle(VEHICLE.local_position_ned_encode(stamp_ms, north, east, 0.0, 0.1, 0.2, 0.0)))
    return msgs


def make(*overrides: str):
    cfg = load_config(None, ["robots.count=2", 'run.swarm="unit"', *overrides])
    clock = Clock()
    inbox: list[Inbound] = []
    v = MavlinkVehicle(cfg, 1, "udpout:127.0.0.1:1", inbox.append, clock=clock, wall=lambda: 5000.0)
    v.conn = RecordingLink()
    return v, clock, inbox


def test_setup_then_ticks_then_commands_then_stall_and_link_loss():
    v, clock, inbox = make()
    link = v.conn
    v._handle(heartbeat(0, armed=False))  # ArduCopter in STABILIZE
    assert v.target == (1, 1)
    asked = [int(m.param1) for m in link.of("COMMAND_LONG") if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert asked == [32, 30, 330, 132] and all(m.param2 == 100_000 for m in link.of("COMMAND_LONG")[:4])
    v._periodic(clock(), 0.05)
    mode = [m for m in link.of("COMMAND_LONG") if m.command == M.MAV_CMD_DO_SET_MODE]
    assert len(mode) == 1 and mode[0].param2 == 4 and mode[0].target_system == 1
    hold = link.of("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert (hold.vx, hold.vy, hold.vz) == (0, 0, 0) and v.hold == "no command yet"
    v._handle(from_vehicle(VEHICLE.command_ack_encode(M.MAV_CMD_DO_SET_MODE, 0, 0, 0, 255, 191)))
    clock.t += 0.05
    v._periodic(clock(), 0.05)
    arm = next(m for m in link.of("COMMAND_LONG") if m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert arm.param1 == 1
    v._handle(heartbeat(4, armed=True))
    assert v._configured()
    # Telemetry of vehicle time 2.001 s makes tick 20 (dt 0.1 s): odometry and a scan in the inbox.
    for m in telemetry(2001, north=5.0, east=3.0, yaw_ned=math.pi / 2):
        v._handle(m)
    assert [i.key for i in inbox] == ["realm/unit/robot/1/odom", "realm/unit/robot/1/scan"]
    odom, scan = Odom.from_bytes(inbox[0].payload), Scan.from_bytes(inbox[1].payload)
    assert odom.tick == scan.tick == 20 and math.isclose(odom.t_s, 2.001)
    assert (odom.x_m, odom.y_m) == (3.0, 5.0) and abs(odom.yaw_rad) < 1e-6  # facing east (float32 yaw)
    assert math.isclose(odom.vx_mps, 0.2, rel_tol=1e-6) and math.isclose(odom.vy_mps, 0.1, rel_tol=1e-6)
    ahead = int(np.argmin(scan.ranges_m))
    assert math.isclose(scan.angles_rad[ahead], 0.0, abs_tol=1e-9) and scan.ranges_m[ahead] == 2.0
    # The same telemetry again (a resend) is not a new tick.
    for m in telemetry(2001, 5.0, 3.0, math.pi / 2):
        v._handle(m)
    assert len(inbox) == 2
    # The agent's command: world (0.3 east, 0.4 north) -> NED (0.4, 0.3), stamped with the tick's telemetry time.
    v.command(CmdVel(1, 20, 0.3, 0.4), peers_stale=False)
    clock.t += 0.01
    v._periodic(clock(), 0.05)
    sp = link.of("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert math.isclose(sp.vx, 0.4, rel_tol=1e-6) and math.isclose(sp.vy, 0.3, rel_tol=1e-6) and sp.vz == 0
    assert sp.time_boot_ms == 2001 and sp.type_mask == TYPE_MASK_VELOCITY_NO_YAW_RATE
    assert sp.coordinate_frame == M.MAV_FRAME_LOCAL_NED and sp.target_system == 1 and v.hold is None
    # Vehicle time moves on 0.7 s without a new command from the node: the control loop stalled.
    for m in telemetry(2701, 5.0, 3.0, math.pi / 2):
        v._handle(m)
    clock.t += 0.05
    v._periodic(clock(), 0.05)
    sp = link.of("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert (sp.vx, sp.vy) == (0, 0) and v.hold.startswith("control loop stalled") and v.stats.holds == 1
    v.command(CmdVel(1, 27, 0.3, 0.4), peers_stale=False)
    clock.t += 0.05
    v._periodic(clock(), 0.05)
    assert v.hold is None and link.of("SET_POSITION_TARGET_LOCAL_NED")[-1].vx > 0.3
    # No heartbeat for link_timeout_s (3 s): link lost, hold, counted; a heartbeat brings it back.
    clock.t += 3.1
    v._periodic(clock(), 0.05)
    assert v.hold.startswith("link lost") and v.stats.link_losses == 1 and not v.link_up
    assert (link.of("SET_POSITION_TARGET_LOCAL_NED")[-1].vx, link.of("SET_POSITION_TARGET_LOCAL_NED")[-1].vy) == (0, 0)
    v._handle(heartbeat(4, armed=True))
    for m in telemetry(5801, 5.0, 3.0, math.pi / 2):
        v._handle(m)
    v.command(CmdVel(1, 58, 0.3, 0.4), peers_stale=False)
    clock.t += 0.05
    v._periodic(clock(), 0.05)
    assert v.link_up and v.hold is None


def test_a_lockstep_pause_is_not_a_stall_and_stale_neighbours_hold():
    v, clock, _ = make()
    v._handle(heartbeat(4, armed=True))
    for m in telemetry(1001, 0.0, 0.0, 0.0):
        v._handle(m)
    v.command(CmdVel(1, 10, 0.1, 0.0), peers_stale=False)
    # A lockstep sim waiting 1 s for another robot: wall time runs, vehicle time stands still.
    clock.t += 1.0  # > stall_s (0.5 s), < telemetry_timeout_s (1.5 s)
    v._handle(heartbeat(4, armed=True))
    v._periodic(clock(), 0.05)
    assert v.hold is None
    v.command(CmdVel(1, 10, 0.1, 0.0), peers_stale=True)
    v._periodic(clock(), 0.05)
    assert v.hold == "neighbour data stale"
    clock.t += 1.0  # now no new pose for 2 s: telemetry stopped (reported before stale neighbours)
    v._handle(heartbeat(4, armed=True))
    v._periodic(clock(), 0.05)
    assert v.hold.startswith("telemetry stopped")


def test_vehicle_time_going_backwards_holds():
    v, clock, _ = make()
    v._handle(heartbeat(4, armed=True))
    for m in telemetry(90001, 0.0, 0.0, 0.0):
        v._handle(m)
    v.command(CmdVel(1, 900, 0.1, 0.0), peers_stale=False)
    v._periodic(clock(), 0.05)
    assert v.hold is None
    for m in telemetry(2001, 0.0, 0.0, 0.0):  # the autopilot rebooted
        v._handle(m)
    clock.t += 0.05
    v._periodic(clock(), 0.05)
    assert v.hold is not None and v.hold.startswith("control loop stalled")


def test_target_system_picks_one_vehicle_on_a_shared_link():
    v, _, _ = make("mavlink.target_system=3")
    v._handle(heartbeat(4, armed=True))  # system 1: not ours
    assert v.target is None
    other = M.MAVLink(None, srcSystem=3, srcComponent=1)
    hb = other.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0)
    v._handle(M.MAVLink(None).parse_buffer(hb.pack(other))[0])
    assert v.target == (3, 1) and v.personality.name == "px4"


def test_nan_or_garbage_telemetry_is_counted_not_fatal():
    v, _, inbox = make()
    v._handle(heartbeat(4, armed=True))
    garbage = M.MAVLink(None)
    garbage.robust_parsing = True
    bad_data = garbage.parse_buffer(b"\xfd\x05\x00\x00junkjunkjunk") or []
    nan_pose = from_vehicle(VEHICLE.local_position_ned_encode(5, math.nan, 0, 0, 0, 0, 0))
    v.conn.recv_msg = iter([nan_pose, *bad_data, None]).__next__
    v._receive()
    assert v.stats.invalid_messages == 1 + len(bad_data) and inbox == []


def test_wall_clock_ticks_for_a_team_of_real_vehicles():
    cfg = load_config(None, ["robots.count=2", 'run.swarm="unit"', 'mavlink.tick_clock="wall"'])
    clock = Clock()
    wall = [1_700_000_000.05]
    inbox: list[Inbound] = []
    v = MavlinkVehicle(cfg, 0, "udpout:127.0.0.1:1", inbox.append, clock=clock, wall=lambda: wall[0])
    v.conn = RecordingLink()
    v._handle(heartbeat(4, armed=True))
    for m in telemetry(123456, 1.0, 2.0, 0.0):  # the vehicle's own boot time does not matter
        v._handle(m)
    assert inbox == []  # wall ticks come from the I/O loop, not from the telemetry
    wall[0] += 0.1
    v._periodic(clock(), 0.05)
    odom = Odom.from_bytes(inbox[0].payload)
    assert odom.tick == 17_000_000_001 and (odom.x_m, odom.y_m) == (2.0, 1.0)
    v._periodic(clock(), 0.05)
    assert len(inbox) == 2  # one tick per wall period
    v.command(CmdVel(0, odom.tick, 0.2, 0.0), peers_stale=False)
    v._periodic(clock(), 0.05)
    assert v.hold is None
    clock.t += 0.6  # > stall_s without a new command from the node (the pose stays fresh)
    v._handle(heartbeat(4, armed=True))
    for m in telemetry(124056, 1.0, 2.0, 0.0):
        v._handle(m)
    v._periodic(clock(), 0.05)
    assert v.hold is not None and v.hold.startswith("control loop stalled")
