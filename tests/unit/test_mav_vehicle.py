"""The simulated vehicle's flight logic: ArduPilot-copter and PX4 mode/arming semantics, setpoints, timeouts."""

from __future__ import annotations

import math

from realm_swarm.mavlink_link import (
    ARDUPILOT,
    PX4,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_NO_YAW_RATE,
    mavlink,
    px4_main_mode,
)
from sim_server.mav_vehicle import ACCEPTED, DENIED, UNSUPPORTED, SetpointIn, VehicleLogic

M = mavlink
SET_MODE = M.MAV_CMD_DO_SET_MODE
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
CUSTOM = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


def sp(vx=0.5, vy=0.0, stamp=101, frame=M.MAV_FRAME_LOCAL_NED, mask=TYPE_MASK_VELOCITY_NO_YAW_RATE, rate=0.0):
    return SetpointIn(stamp, frame, mask, vx, vy, 0.0, rate)


def ardupilot_ready(now=0.0) -> VehicleLogic:
    v = VehicleLogic(0, ARDUPILOT, 1.0)
    assert v.command(SET_MODE, (CUSTOM, 4, 0, 0, 0, 0, 0), now) == ACCEPTED
    assert v.command(ARM, (1, 0, 0, 0, 0, 0, 0), now) == ACCEPTED
    return v


def test_ardupilot_refuses_setpoints_until_armed_in_guided():
    v = VehicleLogic(0, ARDUPILOT, 1.0)
    assert v.system_id == 1 and not v.guided and v.custom_mode == 0  # STABILIZE
    assert not v.on_setpoint(sp(), 0.0)
    assert v.command(ARM, (1, 0, 0, 0, 0, 0, 0), 0.0) == ACCEPTED
    assert not v.on_setpoint(sp(), 0.0)  # armed but not GUIDED
    assert v.velocity(0.0) == (0.0, 0.0, 0.0)
    assert v.command(SET_MODE, (CUSTOM, 4, 0, 0, 0, 0, 0), 0.0) == ACCEPTED
    assert v.guided and v.base_mode() & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert v.on_setpoint(sp(vx=0.5, vy=-0.2), 0.1)
    vx, vy, _ = v.velocity(0.2)
    assert (vx, vy) == (-0.2, 0.5)  # north 0.5, west 0.2 -> world (x east, y north)
    assert v.stats.refused == 2 and v.stats.accepted == 1


def test_setpoint_timeout_stops_the_vehicle_and_is_counted():
    v = ardupilot_ready()
    v.on_setpoint(sp(), 0.0)
    assert v.velocity(0.9) != (0.0, 0.0, 0.0)
    assert v.velocity(1.1) == (0.0, 0.0, 0.0)
    assert v.stats.timeouts == 1 and v.guided  # ArduPilot stays in GUIDED


def test_px4_grants_offboard_only_while_setpoints_stream_and_falls_back_to_loiter():
    v = VehicleLogic(2, PX4, 0.5)
    offboard = (CUSTOM, PX4_MAIN_OFFBOARD, 0, 0, 0, 0, 0)
    assert v.command(SET_MODE, offboard, 10.0) == DENIED
    v.on_setpoint(sp(), 10.0)  # stored as the offboard signal, not flown
    assert v.command(SET_MODE, offboard, 10.2) == ACCEPTED and px4_main_mode(v.custom_mode) == PX4_MAIN_OFFBOARD
    v.command(ARM, (1, 0, 0, 0, 0, 0, 0), 10.2)
    assert v.on_setpoint(sp(), 10.3)
    assert v.velocity(10.4)[1] == 0.5
    assert v.velocity(11.0) == (0.0, 0.0, 0.0)
    assert px4_main_mode(v.custom_mode) == PX4_MAIN_AUTO  # offboard loss failsafe


def test_position_targets_unknown_frames_and_nan_are_invalid():
    v = ardupilot_ready()
    assert not v.on_setpoint(sp(mask=0), 0.0)
    assert not v.on_setpoint(sp(frame=M.MAV_FRAME_GLOBAL), 0.0)
    assert not v.on_setpoint(sp(vx=math.nan), 0.0)
    assert v.stats.invalid == 3 and v.stats.accepted == 0
    assert v.velocity(0.0) == (0.0, 0.0, 0.0)


def test_body_ned_setpoints_turn_with_the_heading_and_yaw_rate_flips_sign():
    v = ardupilot_ready()
    v.yaw_ned = math.pi / 2  # facing east
    v.on_setpoint(sp(vx=1.0, frame=M.MAV_FRAME_BODY_NED, mask=TYPE_MASK_VELOCITY, rate=0.3), 0.0)
    vx, vy, rate = v.velocity(0.0)
    assert math.isclose(vx, 1.0) and abs(vy) < 1e-12  # forward = east = world +x
    assert rate == -0.3


def test_lockstep_flies_the_first_command_stamped_for_the_tick():
    v = ardupilot_ready()
    v.on_setpoint(sp(vx=0.5, stamp=201), 0.0)
    v.on_setpoint(sp(vx=0.0, stamp=201), 0.05)  # e.g. a later hold with the same stamp
    assert v.answered_ms == 201
    assert v.velocity(0.1, tag_ms=201)[1] == 0.5
    assert v.velocity(0.1)[1] == 0.0  # real time: the latest


def test_takeoff_needs_armed_guided_and_climbs():
    v = VehicleLogic(0, ARDUPILOT, 1.0)
    assert v.command(M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 2.0), 0.0) == DENIED
    v = ardupilot_ready()
    assert v.command(M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 2.0), 0.0) == ACCEPTED
    assert v.landed_state() == M.MAV_LANDED_STATE_TAKEOFF
    for _ in range(30):
        v.climb(0.1)
    assert v.alt_m == 2.0 and v.landed_state() == M.MAV_LANDED_STATE_IN_AIR
    assert v.command(ARM, (0, 0, 0, 0, 0, 0, 0), 0.0) == DENIED  # no disarm in the air


def test_unknown_commands_and_modes_are_unsupported():
    v = VehicleLogic(0, ARDUPILOT, 1.0)
    assert v.command(M.MAV_CMD_DO_SET_SERVO, (0,) * 7, 0.0) == UNSUPPORTED
    assert v.command(SET_MODE, (CUSTOM, 99, 0, 0, 0, 0, 0), 0.0) == UNSUPPORTED
    assert v.command(SET_MODE, (0, 4, 0, 0, 0, 0, 0), 0.0) == UNSUPPORTED  # no custom-mode flag


def test_vehicle_side_rate_statistics():
    v = ardupilot_ready()
    for k in range(21):
        v.on_setpoint(sp(), k * 0.05)
    assert math.isclose(v.stats.rate_hz(), 20.0)
    assert math.isclose(v.stats.max_gap_s(), 0.05)
    s = v.summary()
    assert s["type_masks"] == [TYPE_MASK_VELOCITY_NO_YAW_RATE] and s["frames"] == [M.MAV_FRAME_LOCAL_NED]
