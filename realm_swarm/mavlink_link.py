"""What the MAVLink adapter and the simulated MAVLink fleet share: MAVLink 2, constants, flight modes.

pymavlink picks its wire protocol when ``mavutil`` is first imported, from the ``MAVLINK20``
environment variable; OBSTACLE_DISTANCE (id 330) only exists in MAVLink 2, so this module
sets it before importing pymavlink. Import pymavlink through ``mavutil()`` here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Literal

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil as _mavutil

if _mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # someone imported mavutil before us
    _mavutil.set_dialect("ardupilotmega")

mavlink: Any = _mavutil.mavlink
"""The pymavlink dialect module (message classes and enums)."""

Autopilot = Literal["ardupilot", "px4"]

# SET_POSITION_TARGET_LOCAL_NED type mask: velocity only (position, acceleration, yaw ignored).
TYPE_MASK_VELOCITY = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
"""1479: vx, vy, vz and yaw_rate used."""
TYPE_MASK_VELOCITY_NO_YAW_RATE = TYPE_MASK_VELOCITY | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
"""3527: vx, vy, vz only."""

UINT16_MAX = 65535
"""OBSTACLE_DISTANCE: sector unknown / not used."""
OBSTACLE_SECTORS = 72
"""Array length of OBSTACLE_DISTANCE.distances."""

ARDUPILOT_COPTER_GUIDED = 4
ARDUPILOT_COPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9,
                          "BRAKE": 17}
"""ArduCopter custom_mode numbers (HEARTBEAT.custom_mode)."""
PX4_MAIN_MANUAL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 1, 3, 4, 6
PX4_SUB_AUTO_LOITER = 3


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode: main mode in byte 2, sub mode in byte 3."""
    return (main << 16) | (sub << 24)


def px4_main_mode(custom_mode: int) -> int:
    """The PX4 main mode of a HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF


PX4_OFFBOARD = px4_custom_mode(PX4_MAIN_OFFBOARD)


@dataclass(frozen=True)
class Personality:
    """How one autopilot family names things on the wire."""

    name: Autopilot
    autopilot: int
    """HEARTBEAT.autopilot (MAV_AUTOPILOT_*)."""
    guided_mode: int
    """custom_mode of the mode that takes velocity setpoints (GUIDED / OFFBOARD)."""
    initial_mode: int
    """custom_mode after boot (STABILIZE / POSCTL)."""


ARDUPILOT = Personality("ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUPILOT_COPTER_GUIDED,
                        ARDUPILOT_COPTER_MODES["STABILIZE"])
PX4 = Personality("px4", mavlink.MAV_AUTOPILOT_PX4, PX4_OFFBOARD, px4_custom_mode(PX4_MAIN_POSCTL))


def personality_of(autopilot: int) -> Personality:
    """The personality for a HEARTBEAT.autopilot value (anything not PX4 is treated as ArduPilot)."""
    return PX4 if autopilot == mavlink.MAV_AUTOPILOT_PX4 else ARDUPILOT


def in_guided(p: Personality, custom_mode: int) -> bool:
    """Whether ``custom_mode`` is the setpoint-taking mode of ``p``."""
    if p.name == "px4":
        return px4_main_mode(custom_mode) == PX4_MAIN_OFFBOARD
    return custom_mode == p.guided_mode


def connect(url: str, source_system: int, source_component: int) -> Any:
    """A MAVLink 2 pymavlink connection for ``url``.

    ``url``: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT`` or a serial device with
    ``,BAUD``. ValueError on a malformed URL, OSError if it cannot open.
    """
    if not url or url.strip() != url:
        raise ValueError(f"MAVLink connection {url!r}: expected e.g. udpin:0.0.0.0:14550 or tcp:127.0.0.1:5760")
    device, _, baud = url.partition(",")
    kwargs: dict[str, Any] = {"source_system": source_system, "source_component": source_component}
    if baud:
        if not baud.isdigit():
            raise ValueError(f"MAVLink connection {url!r}: baud rate {baud!r} is not a number")
        kwargs["baud"] = int(baud)
    if device.startswith("tcp:"):
        kwargs["autoreconnect"] = True
    try:
        return _mavutil.mavlink_connection(device, **kwargs)
    except (ValueError, IndexError) as exc:
        raise ValueError(f"MAVLink connection {url!r}: {exc}") from None
