"""World (ENU-like) <-> local NED: the mapping the MAVLink adapter and the simulated fleet share."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from realm_swarm.ned import (
    EARTH_RADIUS_M,
    enu_to_ned,
    frd_bearings_to_flu_angles,
    local_ned_to_geodetic,
    local_ned_to_world,
    ned_to_enu,
    world_to_local_ned,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
    yaw_rate_enu_to_ned,
)

finite = st.floats(-1e4, 1e4, allow_nan=False)


def test_axes_swap_north_is_world_y_and_east_is_world_x():
    assert ned_to_enu(3.0, 0.0) == (0.0, 3.0)  # 3 m north = world +y
    assert ned_to_enu(0.0, 2.0) == (2.0, 0.0)  # 2 m east = world +x
    assert enu_to_ned(2.0, 3.0) == (3.0, 2.0)


def test_headings_facing_north_east_south_west():
    assert math.isclose(yaw_ned_to_enu(0.0), math.pi / 2)            # north
    assert math.isclose(yaw_ned_to_enu(math.pi / 2), 0.0, abs_tol=1e-12)  # east
    assert math.isclose(abs(yaw_ned_to_enu(math.pi)), math.pi / 2) and yaw_ned_to_enu(math.pi) < 0  # south
    assert math.isclose(abs(yaw_ned_to_enu(-math.pi / 2)), math.pi)  # west


def test_yaw_rate_sign_flips_between_z_up_and_z_down():
    assert yaw_rate_enu_to_ned(0.5) == -0.5


@given(finite, finite)
def test_vector_conversions_round_trip(x, y):
    assert enu_to_ned(*ned_to_enu(x, y)) == (x, y)


@given(st.floats(-20, 20, allow_nan=False))
def test_yaw_conversions_round_trip_and_wrap(a):
    back = yaw_ned_to_enu(yaw_enu_to_ned(a))
    assert -math.pi <= back < math.pi
    assert math.isclose(math.cos(back), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(back), math.sin(a), abs_tol=1e-9)


@given(finite, finite, finite, finite)
def test_world_and_local_ned_with_an_origin_round_trip(x, y, ox, oy):
    n, e = world_to_local_ned(x, y, (ox, oy))
    assert math.isclose(n, y - oy, abs_tol=1e-9) and math.isclose(e, x - ox, abs_tol=1e-9)
    xw, yw = local_ned_to_world(n, e, (ox, oy))
    assert math.isclose(xw, x, abs_tol=1e-6) and math.isclose(yw, y, abs_tol=1e-6)


def test_body_frd_bearings_are_clockwise_flu_angles_counter_clockwise():
    out = frd_bearings_to_flu_angles(np.array([0.0, math.pi / 2]))
    assert np.allclose(out, [0.0, -math.pi / 2])  # 90 deg to the right is -90 deg in FLU


def test_geodetic_offsets_match_the_earth_radius():
    lat, lon = local_ned_to_geodetic(1000.0, 0.0, 0.0, 0.0)
    assert math.isclose(math.radians(lat) * EARTH_RADIUS_M, 1000.0, rel_tol=1e-12) and lon == 0.0
    lat, lon = local_ned_to_geodetic(0.0, 1000.0, 60.0, 10.0)
    assert lat == 60.0
    assert math.isclose(math.radians(lon - 10.0) * EARTH_RADIUS_M * 0.5, 1000.0, rel_tol=1e-9)
