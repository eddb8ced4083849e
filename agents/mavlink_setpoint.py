"""The one place a velocity setpoint for a MAVLink vehicle is made: finite, bounded, in local NED.

Every SET_POSITION_TARGET_LOCAL_NED the adapter sends is a ``Setpoint`` built by
``velocity_setpoint``; nothing else constructs one. Pure, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from realm_swarm.mavlink_link import TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_NO_YAW_RATE, mavlink
from realm_swarm.ned import enu_to_ned, yaw_rate_enu_to_ned

YAW_RATE_MAX_RPS = math.pi
"""Largest yaw rate sent [rad/s]."""
FLOAT32_MARGIN = 1e-6
"""A capped speed is set this fraction below U_max: MAVLink carries float32, whose rounding
(relative 6e-8) must not lift it above the bound on the vehicle side."""


@dataclass(frozen=True)
class Setpoint:
    """Velocity-only setpoint [m/s, rad/s; local NED], ready to pack."""

    vx_mps: float
    """North [m/s]."""
    vy_mps: float
    """East [m/s]."""
    vz_mps: float
    """Down [m/s] (0: hold altitude)."""
    yaw_rate_rps: float
    """Clockwise seen from above [rad/s]; ignored by the vehicle unless ``type_mask`` uses it."""
    type_mask: int
    frame: int = mavlink.MAV_FRAME_LOCAL_NED
    problem: str | None = None
    """Why the command had to be changed (non-finite -> hold; too fast -> scaled), None if sent as given."""

    @property
    def speed_mps(self) -> float:
        """Horizontal speed [m/s]."""
        return math.hypot(self.vx_mps, self.vy_mps)


def hold_setpoint(use_yaw_rate: bool = False) -> Setpoint:
    """Zero velocity (and zero yaw rate): the failsafe hold."""
    return Setpoint(0.0, 0.0, 0.0, 0.0, TYPE_MASK_VELOCITY if use_yaw_rate else TYPE_MASK_VELOCITY_NO_YAW_RATE)


def velocity_setpoint(
    vx_world: float, vy_world: float, yaw_rate_world: float, u_max_mps: float, use_yaw_rate: bool = False
) -> Setpoint:
    """A setpoint for a command [m/s, rad/s; world frame, ENU]: NaN/inf -> hold, speed capped at ``u_max_mps``.

    The horizontal speed of the result never exceeds ``u_max_mps``, also once rounded to float32
    for the wire (a faster command keeps its direction, at ``u_max_mps (1 - FLOAT32_MARGIN)``);
    the yaw rate is capped at ``YAW_RATE_MAX_RPS``. ``problem`` says what was changed.
    """
    if not (math.isfinite(u_max_mps) and u_max_mps > 0):
        raise ValueError(f"u_max_mps: must be finite and > 0, got {u_max_mps}")
    mask = TYPE_MASK_VELOCITY if use_yaw_rate else TYPE_MASK_VELOCITY_NO_YAW_RATE
    values = (vx_world, vy_world, yaw_rate_world)
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        held = hold_setpoint(use_yaw_rate)
        return Setpoint(0.0, 0.0, 0.0, 0.0, held.type_mask, problem=f"non-finite command {values!r}: holding")
    problem = None
    vx, vy = float(vx_world), float(vy_world)
    speed = math.hypot(vx, vy)
    if speed > u_max_mps * (1.0 - FLOAT32_MARGIN):
        k = u_max_mps / speed * (1.0 - FLOAT32_MARGIN)
        vx, vy = vx * k, vy * k
        problem = f"speed {speed:.3g} m/s above U_max {u_max_mps:.3g} m/s: scaled down"
    rate = float(yaw_rate_world) if use_yaw_rate else 0.0
    if abs(rate) > YAW_RATE_MAX_RPS:
        rate = math.copysign(YAW_RATE_MAX_RPS, rate)
        problem = problem or f"yaw rate {yaw_rate_world:.3g} rad/s capped at {YAW_RATE_MAX_RPS:.3g}"
    n, e = enu_to_ned(vx, vy)
    return Setpoint(n, e, 0.0, yaw_rate_enu_to_ned(rate), mask, problem=problem)
