"""The single place setpoints are made: never NaN, never above U_max, velocity-only in local NED."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.mavlink_setpoint import YAW_RATE_MAX_RPS, hold_setpoint, velocity_setpoint
from realm_swarm.mavlink_link import TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_NO_YAW_RATE, mavlink

anything = st.floats(allow_nan=True, allow_infinity=True)


def test_type_masks_ignore_position_acceleration_and_yaw():
    assert TYPE_MASK_VELOCITY == 0b0000_0101_1100_0111 == 1479
    assert TYPE_MASK_VELOCITY_NO_YAW_RATE == 1479 | 2048 == 3527


def test_a_world_east_command_is_an_east_velocity_in_ned():
    sp = velocity_setpoint(0.4, 0.0, 0.0, 1.0)
    assert (sp.vx_mps, sp.vy_mps, sp.vz_mps) == (0.0, 0.4, 0.0)
    assert sp.frame == mavlink.MAV_FRAME_LOCAL_NED and sp.type_mask == TYPE_MASK_VELOCITY_NO_YAW_RATE
    assert sp.problem is None
    north = velocity_setpoint(0.0, -0.3, 0.0, 1.0)
    assert (north.vx_mps, north.vy_mps) == (-0.3, 0.0)


def test_yaw_rate_is_sent_only_when_asked_and_with_the_ned_sign():
    assert velocity_setpoint(0.0, 0.0, 0.5, 1.0).yaw_rate_rps == 0.0
    sp = velocity_setpoint(0.0, 0.0, 0.5, 1.0, use_yaw_rate=True)
    assert sp.yaw_rate_rps == -0.5 and sp.type_mask == TYPE_MASK_VELOCITY
    assert velocity_setpoint(0.0, 0.0, 50.0, 1.0, use_yaw_rate=True).yaw_rate_rps == -YAW_RATE_MAX_RPS


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_commands_become_a_hold_and_say_so(bad):
    for args in ((bad, 0.1, 0.0), (0.1, bad, 0.0), (0.1, 0.1, bad)):
        sp = velocity_setpoint(*args, 1.0, use_yaw_rate=True)
        assert (sp.vx_mps, sp.vy_mps, sp.vz_mps, sp.yaw_rate_rps) == (0.0, 0.0, 0.0, 0.0)
        assert sp.problem is not None and "non-finite" in sp.problem


def test_a_fast_command_keeps_its_direction_at_u_max():
    sp = velocity_setpoint(3.0, 4.0, 0.0, 1.0)
    assert sp.speed_mps <= 1.0 and math.isclose(sp.speed_mps, 1.0, rel_tol=1e-5)
    assert math.isclose(sp.vy_mps / sp.vx_mps, 3.0 / 4.0)  # east/north = x/y of the command
    assert "U_max" in (sp.problem or "")


@given(anything, anything, anything, st.floats(0.01, 100.0), st.booleans())
def test_whatever_comes_in_the_setpoint_is_finite_and_within_u_max_also_as_float32(vx, vy, w, u_max, yaw):
    sp = velocity_setpoint(vx, vy, w, u_max, use_yaw_rate=yaw)
    values = (sp.vx_mps, sp.vy_mps, sp.vz_mps, sp.yaw_rate_rps)
    assert all(math.isfinite(v) for v in values)
    assert sp.speed_mps <= u_max
    assert abs(sp.yaw_rate_rps) <= YAW_RATE_MAX_RPS
    # What the vehicle decodes: the float32 the message carries.
    wire = np.array([sp.vx_mps, sp.vy_mps], dtype=np.float32).astype(np.float64)
    assert float(np.hypot(*wire)) <= u_max


def test_a_packed_message_decodes_to_the_bounded_values():
    sp = velocity_setpoint(30.0, 40.0, 0.0, 1.0)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    msg = mav.set_position_target_local_ned_encode(0, 1, 1, sp.frame, sp.type_mask, 0, 0, 0, sp.vx_mps, sp.vy_mps,
                                                   sp.vz_mps, 0, 0, 0, 0, sp.yaw_rate_rps)
    back = mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0]
    assert math.hypot(back.vx, back.vy) <= 1.0 and back.type_mask == TYPE_MASK_VELOCITY_NO_YAW_RATE


def test_hold_is_all_zero():
    sp = hold_setpoint()
    assert (sp.vx_mps, sp.vy_mps, sp.vz_mps, sp.yaw_rate_rps) == (0.0, 0.0, 0.0, 0.0)


def test_bad_u_max_is_refused():
    with pytest.raises(ValueError, match="u_max_mps"):
        velocity_setpoint(0.0, 0.0, 0.0, math.nan)
