"""The world frame (ENU-like) and a MAVLink vehicle's local NED frame, explicitly.

Frames:
- **world**: the sim's and the agents' frame. x east, y north [m]; yaw counter-clockwise from
  +x [rad] (ENU, z up). Body frame FLU: x forward, y left; scan angles counter-clockwise.
- **local NED** (``MAV_FRAME_LOCAL_NED``): a vehicle's own frame, origin at its EKF origin.
  x north, y east, z down [m]; yaw clockwise from north [rad]. Body frame FRD: x forward,
  y right; bearings clockwise.

A vehicle's local NED frame maps to the world by a translation only: its origin sits at
``origin`` [m; world] and its north is the world's +y. So
``x_world = origin_x + y_ned``, ``y_world = origin_y + x_ned``, ``yaw_world = pi/2 - yaw_ned``,
and velocities map without the origin. The simulated MAVLink fleet puts every vehicle's
origin at the world origin. Pure functions, no I/O.
"""

from __future__ import annotations

import math

from realm_swarm.arraytypes import FloatArray


def wrap_angle(a: float) -> float:
    """``a`` [rad] wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ned_to_enu(x_ned: float, y_ned: float) -> tuple[float, float]:
    """A horizontal vector NED (north, east) -> ENU (east, north): x_enu = y_ned, y_enu = x_ned."""
    return y_ned, x_ned


def enu_to_ned(x_enu: float, y_enu: float) -> tuple[float, float]:
    """A horizontal vector ENU (east, north) -> NED (north, east): x_ned = y_enu, y_ned = x_enu."""
    return y_enu, x_enu


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """Heading clockwise from north [rad] -> yaw counter-clockwise from east [rad], wrapped."""
    return wrap_angle(math.pi / 2.0 - yaw_ned)


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Yaw counter-clockwise from east [rad] -> heading clockwise from north [rad], wrapped."""
    return wrap_angle(math.pi / 2.0 - yaw_enu)


def yaw_rate_enu_to_ned(rate_enu: float) -> float:
    """Yaw rate about +z up [rad/s] -> about +z down [rad/s] (the sign flips)."""
    return -rate_enu


def local_ned_to_world(x_ned: float, y_ned: float, origin: tuple[float, float]) -> tuple[float, float]:
    """A position in a vehicle's local NED frame [m] -> world [m]; ``origin`` [m; world]."""
    e, n = ned_to_enu(x_ned, y_ned)
    return origin[0] + e, origin[1] + n


def world_to_local_ned(x_w: float, y_w: float, origin: tuple[float, float]) -> tuple[float, float]:
    """A world position [m] -> the vehicle's local NED frame [m] (north, east)."""
    return enu_to_ned(x_w - origin[0], y_w - origin[1])


def frd_bearings_to_flu_angles(bearings_rad: FloatArray) -> FloatArray:
    """(N,) body bearings clockwise from forward (FRD) [rad] -> FLU angles, counter-clockwise [rad]."""
    out: FloatArray = -bearings_rad
    return out


EARTH_RADIUS_M = 6_378_137.0
"""WGS-84 equatorial radius [m] (local tangent-plane approximation, fine over a few km)."""


def local_ned_to_geodetic(x_ned: float, y_ned: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    """A local NED position [m] around (``lat0_deg``, ``lon0_deg``) -> (lat, lon) [deg] (equirectangular)."""
    lat = lat0_deg + math.degrees(x_ned / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(y_ned / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon
