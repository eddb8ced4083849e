"""One simulated MAVLink vehicle's flight logic: modes, arming, takeoff, setpoints. No I/O, no clock.

Semantics follow the chosen autopilot family (``mavlink.sim_autopilot``):
- **ArduPilot copter**: boots in STABILIZE; GUIDED (custom_mode 4) through MAV_CMD_DO_SET_MODE or
  SET_MODE at any time; velocity setpoints drive it only when armed in GUIDED; a setpoint timeout
  stops it (zero velocity) and it stays in GUIDED.
- **PX4**: boots in POSCTL; OFFBOARD (main mode 6) is granted only while setpoints are streaming
  (one within the last ``PX4_OFFBOARD_PROOF_S``), as PX4 does; setpoints are stored in any mode
  but drive it only when armed in OFFBOARD; a setpoint timeout in OFFBOARD drops it to AUTO.LOITER
  (PX4's offboard-loss failsafe), stopped.
Takeoff (MAV_CMD_NAV_TAKEOFF) needs the vehicle armed (ArduPilot: in GUIDED); the height ramps
at ``CLIMB_MPS``; the planar physics of the sim are unaffected. Times are passed in: ``now``
[s, wall monotonic] for link timing, sim time for the climb.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from realm_swarm.mavlink_link import (
    ARDUPILOT_COPTER_MODES,
    PX4_MAIN_AUTO,
    PX4_SUB_AUTO_LOITER,
    Personality,
    in_guided,
    mavlink,
    px4_custom_mode,
)
from realm_swarm.ned import ned_to_enu

PX4_OFFBOARD_PROOF_S = 0.5
CLIMB_MPS = 1.0
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
POSITION_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VELOCITY_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE)
ACCEL_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                 | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
SETPOINT_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED)
RATE_WINDOW = 200
"""Setpoint arrival times kept for the rate statistics."""


@dataclass(frozen=True)
class SetpointIn:
    """A received SET_POSITION_TARGET_LOCAL_NED (the fields the vehicle uses)."""

    time_boot_ms: int
    frame: int
    type_mask: int
    vx: float
    vy: float
    vz: float
    yaw_rate: float


@dataclass
class SetpointStats:
    """What the vehicle side saw of the setpoint stream (for tests and summary.json)."""

    received: int = 0
    accepted: int = 0
    refused: int = 0
    """Well-formed setpoints refused because the vehicle was not armed in GUIDED/OFFBOARD."""
    invalid: int = 0
    """Setpoints it cannot fly: position targets, unknown frames, non-finite values."""
    timeouts: int = 0
    type_masks: set[int] = field(default_factory=set)
    frames: set[int] = field(default_factory=set)
    max_speed_mps: float = 0.0
    arrivals: list[float] = field(default_factory=list)
    """Wall times [s] of the last ``RATE_WINDOW`` setpoints."""
    last: SetpointIn | None = None

    def rate_hz(self) -> float:
        """Mean setpoint rate over the kept window [Hz] (0 with fewer than two)."""
        if len(self.arrivals) < 2 or self.arrivals[-1] <= self.arrivals[0]:
            return 0.0
        return (len(self.arrivals) - 1) / (self.arrivals[-1] - self.arrivals[0])

    def max_gap_s(self) -> float:
        """Longest gap between consecutive setpoints in the window [s]."""
        gaps = [b - a for a, b in zip(self.arrivals, self.arrivals[1:], strict=False)]
        return max(gaps, default=0.0)


class VehicleLogic:
    """Flight state of one simulated vehicle (system id ``robot_id + 1``)."""

    def __init__(self, robot_id: int, personality: Personality, setpoint_timeout_s: float) -> None:
        self.robot_id = robot_id
        self.system_id = robot_id + 1
        self.p = personality
        self.setpoint_timeout_s = setpoint_timeout_s
        self.armed = False
        self.custom_mode = personality.initial_mode
        self.alt_m = 0.0
        self.alt_target_m = 0.0
        self.yaw_ned = 0.0
        """Current heading [rad; NED] (for body-frame setpoints)."""
        self._sp: SetpointIn | None = None
        self._sp_wall = -math.inf
        self._timed_out = True
        self.by_tag: dict[int, tuple[float, float, float]] = {}
        """Lockstep: the first accepted command stamped with each time_boot_ms (world vx, vy, yaw rate)."""
        self.answered_ms = -1
        """Largest time_boot_ms stamp on any setpoint received (the robot's answer, lockstep)."""
        self.stats = SetpointStats()
        self.driven = False
        """A setpoint has been received: MAVLink, not cmd_vel, moves this robot."""

    # ---- state --------------------------------------------------------------------------
    @property
    def guided(self) -> bool:
        """In the setpoint-taking mode (GUIDED / OFFBOARD)."""
        return in_guided(self.p, self.custom_mode)

    def base_mode(self) -> int:
        """HEARTBEAT.base_mode."""
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.guided:
            flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return int(flags)

    def system_status(self) -> int:
        """HEARTBEAT.system_status."""
        return int(mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY)

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state."""
        if not self.armed or (self.alt_m <= 0.0 and self.alt_target_m <= 0.0):
            return int(mavlink.MAV_LANDED_STATE_ON_GROUND)
        if self.alt_m < self.alt_target_m - 0.05:
            return int(mavlink.MAV_LANDED_STATE_TAKEOFF)
        return int(mavlink.MAV_LANDED_STATE_IN_AIR)

    # ---- inputs -------------------------------------------------------------------------
    def set_mode(self, custom_mode: int, now: float) -> int:
        """A mode request; returns a MAV_RESULT."""
        if self.p.name == "px4" and in_guided(self.p, custom_mode) and now - self._sp_wall > PX4_OFFBOARD_PROOF_S:
            return int(DENIED)  # PX4: no offboard without a setpoint stream
        if self.p.name == "ardupilot" and custom_mode not in _ARDUPILOT_KNOWN:
            return int(UNSUPPORTED)
        self.custom_mode = custom_mode
        return int(ACCEPTED)

    def command(self, command: int, params: tuple[float, ...], now: float) -> int:
        """A COMMAND_LONG this logic owns (mode, arm, takeoff); returns a MAV_RESULT."""
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(params[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return int(UNSUPPORTED)
            custom = int(params[1])
            if self.p.name == "px4":
                custom = px4_custom_mode(int(params[1]), int(params[2]))
            return self.set_mode(custom, now)
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = params[0] >= 0.5
            if not arm and self.alt_m > 0.1 and params[1] != 21196:
                return int(DENIED)  # no disarming in the air without the force magic number
            self.armed = arm
            if not arm:
                self.alt_m = self.alt_target_m = 0.0
            return int(ACCEPTED)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            height = float(params[6])
            if not self.armed or (self.p.name == "ardupilot" and not self.guided):
                return int(DENIED)
            if not (math.isfinite(height) and 0.0 < height <= 500.0):
                return int(DENIED)
            self.alt_target_m = height
            return int(ACCEPTED)
        return int(UNSUPPORTED)

    def on_setpoint(self, sp: SetpointIn, now: float) -> bool:
        """A velocity setpoint (``now`` [s, wall]); True when it drives the vehicle."""
        st = self.stats
        st.received += 1
        st.arrivals.append(now)
        del st.arrivals[:-RATE_WINDOW]
        st.type_masks.add(sp.type_mask)
        st.frames.add(sp.frame)
        st.last = sp
        self.driven = True
        self.answered_ms = max(self.answered_ms, sp.time_boot_ms)
        values = (sp.vx, sp.vy, sp.vz, sp.yaw_rate)
        flyable = (sp.frame in SETPOINT_FRAMES and sp.type_mask & POSITION_IGNORED == POSITION_IGNORED
                   and not sp.type_mask & VELOCITY_IGNORED and sp.type_mask & ACCEL_IGNORED == ACCEL_IGNORED
                   and all(math.isfinite(v) for v in values))
        if not flyable:
            st.invalid += 1
            return False
        # PX4 keeps the stream as the "offboard signal" in any mode; it only flies it in OFFBOARD.
        self._sp, self._sp_wall, self._timed_out = sp, now, False
        if not (self.armed and self.guided):
            st.refused += 1
            return False
        st.accepted += 1
        vx, vy, rate = self._world(sp)
        st.max_speed_mps = max(st.max_speed_mps, math.hypot(vx, vy))
        if sp.time_boot_ms not in self.by_tag:
            self.by_tag[sp.time_boot_ms] = (vx, vy, rate)
            if len(self.by_tag) > 64:
                del self.by_tag[min(self.by_tag)]
        return True

    def _world(self, sp: SetpointIn) -> tuple[float, float, float]:
        n, e = sp.vx, sp.vy
        if sp.frame == mavlink.MAV_FRAME_BODY_NED:  # x forward, y right, rotated by the heading
            c, s = math.cos(self.yaw_ned), math.sin(self.yaw_ned)
            n, e = c * sp.vx - s * sp.vy, s * sp.vx + c * sp.vy
        vx, vy = ned_to_enu(n, e)
        ignore_rate = sp.type_mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        rate = 0.0 if ignore_rate else -sp.yaw_rate  # clockwise (NED) -> counter-clockwise (world)
        return vx, vy, rate

    # ---- outputs ------------------------------------------------------------------------
    def velocity(self, now: float, tag_ms: int | None = None) -> tuple[float, float, float]:
        """World velocity [m/s] and yaw rate [rad/s] to apply now: zero unless armed, guided, setpoint fresh.

        ``tag_ms`` (lockstep): prefer the first command stamped for that tick.
        """
        if not (self.armed and self.guided):
            return (0.0, 0.0, 0.0)
        if self._sp is None or now - self._sp_wall > self.setpoint_timeout_s:
            if not self._timed_out and self._sp is not None:
                self._timed_out = True
                self.stats.timeouts += 1
                if self.p.name == "px4":
                    self.custom_mode = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
            return (0.0, 0.0, 0.0)
        if tag_ms is not None and tag_ms in self.by_tag:
            return self.by_tag[tag_ms]
        return self._world(self._sp)

    def climb(self, dt_s: float) -> None:
        """Move the height toward the takeoff target for ``dt_s`` [s, sim time]."""
        step = CLIMB_MPS * dt_s
        self.alt_m = min(self.alt_target_m, self.alt_m + step) if self.armed else 0.0

    def summary(self) -> dict[str, object]:
        """Vehicle-side numbers for summary.json."""
        st = self.stats
        return {
            "system_id": self.system_id, "armed": self.armed, "alt_m": self.alt_m, "guided": self.guided,
            "custom_mode": self.custom_mode,
            "setpoints_received": st.received, "setpoints_accepted": st.accepted, "setpoints_refused": st.refused,
            "setpoints_invalid": st.invalid, "setpoint_timeouts": st.timeouts, "setpoint_rate_hz": st.rate_hz(),
            "setpoint_max_gap_s": st.max_gap_s(), "type_masks": sorted(st.type_masks), "frames": sorted(st.frames),
            "max_speed_mps": st.max_speed_mps,
            "last_setpoint_ned": None if st.last is None else [st.last.vx, st.last.vy, st.last.vz],
        }


_ARDUPILOT_KNOWN = set(ARDUPILOT_COPTER_MODES.values())
