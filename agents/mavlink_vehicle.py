"""The MAVLink vehicle adapter: a robot's scan and odometry come from an autopilot, its cmd_vel goes to it.

``realm agent CONFIG --id I --vehicle mavlink:URL``. The agent's node and runner are the same as
with the simulator; this adapter only replaces where ``Odom``/``Scan`` come from (it injects
them into the runner's inbox, as if they had come over Zenoh) and where the command goes.

One I/O thread: reads MAVLink (HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE, OBSTACLE_DISTANCE,
DISTANCE_SENSOR, COMMAND_ACK), sends its own HEARTBEAT at 1 Hz, streams
SET_POSITION_TARGET_LOCAL_NED (velocity only, ``MAV_FRAME_LOCAL_NED``) at
``mavlink.setpoint_rate_hz`` whatever the agent's tick, keeps the vehicle in GUIDED/OFFBOARD and
armed when configured (re-sending the request at most once a second while the HEARTBEAT says
otherwise: the same path sets it up and restores it after a link loss), and turns the
telemetry into control ticks (``mavlink.tick_clock``). ``failsafe.hold_reason`` decides when
it streams zero velocity instead of the command.

Frames: see ``realm_swarm.ned`` (vehicle local NED origin at ``mavlink.origins[I]`` in the world).
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agents.failsafe import FailsafeInputs, hold_reason
from agents.mavlink_scan import ObstacleAssembler, PlanarScan, SectorError, distance_sensor_scan
from agents.mavlink_setpoint import Setpoint, hold_setpoint, velocity_setpoint
from realm_swarm import keys
from realm_swarm.config import Config
from realm_swarm.mavlink_link import (
    ARDUPILOT,
    Personality,
    connect,
    in_guided,
    mavlink,
    personality_of,
    px4_main_mode,
)
from realm_swarm.messages import CmdVel, Odom, Scan
from realm_swarm.ned import local_ned_to_world, ned_to_enu, yaw_ned_to_enu
from realm_swarm.transport import Inbound

log = logging.getLogger("realm.agent.mavlink")
M = mavlink
COMPANION_COMPONENT = M.MAV_COMP_ID_ONBOARD_COMPUTER
REQUEST_EVERY_S = 1.0
"""Mode/arm requests are repeated at most this often while the vehicle is not yet as configured."""
STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE", "OBSTACLE_DISTANCE", "DISTANCE_SENSOR")
SCAN_MAX_AGE_S = 1.0
"""A scan older than this [s, wall] is not used for a tick."""


class VehicleError(RuntimeError):
    """The vehicle could not be reached or set up (the message says what to check)."""


@dataclass
class VehicleStats:
    """Counters of the adapter (reported in the agent's telemetry and log)."""

    setpoints_sent: int = 0
    holds: int = 0
    """Times it went from flying the command to holding."""
    link_losses: int = 0
    invalid_messages: int = 0
    clipped_commands: int = 0
    """Commands that were non-finite or above U_max (changed by ``velocity_setpoint``)."""
    ticks: int = 0
    incomplete_scans: int = 0
    acks: dict[int, int] = field(default_factory=dict)
    """Last COMMAND_ACK result by command id."""


def parse_vehicle(spec: str) -> str | None:
    """``sim`` -> None; ``mavlink:URL`` -> URL; ValueError otherwise."""
    if spec == "sim":
        return None
    kind, sep, url = spec.partition(":")
    if kind != "mavlink" or not sep or not url:
        raise ValueError(f"--vehicle {spec!r}: expected 'sim' or 'mavlink:<connection>' (e.g. "
                         "mavlink:udpin:0.0.0.0:14550, mavlink:udpout:127.0.0.1:14560, mavlink:tcp:127.0.0.1:5760)")
    return url


class MavlinkVehicle:
    """Robot ``robot_id``'s MAVLink vehicle at ``url``; ``inject`` takes the Odom/Scan samples for the runner."""

    def __init__(self, cfg: Config, robot_id: int, url: str, inject: Callable[[Inbound], None],
                 clock: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time) -> None:
        self.cfg = cfg
        self.mc = cfg.mavlink
        self.robot_id = robot_id
        self.url = url
        self.inject = inject
        self.clock = clock
        self.wall = wall
        self.origin = self.mc.origin(robot_id)
        self.stats = VehicleStats()
        self.conn: Any = None
        self.target: tuple[int, int] | None = None
        """(system, component) of the autopilot, from its first HEARTBEAT."""
        self.personality: Personality = ARDUPILOT
        self.armed = False
        self.custom_mode = 0
        self.last_heartbeat = -math.inf
        self.link_up = False
        self.hold: str | None = "no command yet"
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._assembler = ObstacleAssembler()
        self._ranges: dict[int, tuple[float, float]] = {}
        self._scan: tuple[PlanarScan, float] | None = None
        self._pose: tuple[int, float, float, float, float] | None = None
        """(time_boot_ms, x_ned, y_ned, vx_ned, vy_ned) of the newest LOCAL_POSITION_NED."""
        self._yaw_ned = 0.0
        self._last_tick = -1
        self._t0_wall = wall()
        self._command: Setpoint | None = None
        self._command_stamp_ms: int | None = None
        self._peers_stale = False
        self._next_setpoint = 0.0
        self._next_heartbeat = 0.0
        self._next_request = 0.0
        self._interval_answers: list[int] = []
        """MAV_RESULT of each SET_MESSAGE_INTERVAL answered."""
        self._stamp_for_tick: dict[int, int] = {}
        """Vehicle time_boot_ms of the telemetry each tick was made from (setpoints carry it)."""
        self._last_command_wall = -math.inf
        self._z_ned: float | None = None
        self._pose_wall = math.inf
        """Wall time [s] the newest pose stamp arrived."""

    # ---- set-up -------------------------------------------------------------------------
    def open(self, stop: threading.Event | None = None) -> None:
        """Connect, wait for HEARTBEAT, request streams, set mode/arm/takeoff as configured.

        Raises ``VehicleError`` naming what failed. The I/O thread runs from here on.
        """
        try:
            self.conn = connect(self.url, self.mc.source_system, COMPANION_COMPONENT)
        except (ValueError, OSError) as exc:
            raise VehicleError(f"robot {self.robot_id}: cannot open MAVLink connection {self.url!r}: {exc}") from None
        self._thread = threading.Thread(target=self._run, name=f"mavlink-{self.robot_id}", daemon=True)
        self._thread.start()
        stop = stop or threading.Event()
        self._wait(lambda: self.target is not None, self.mc.heartbeat_wait_s, stop,
                   f"no HEARTBEAT from an autopilot on {self.url} within {self.mc.heartbeat_wait_s:.0f} s "
                   "(is the vehicle up? udpin listens, udpout sends first: is it the right way round?)")
        log.info("robot %d: vehicle on %s is system %d component %d (%s)", self.robot_id, self.url,
                 *(self.target or (0, 0)), self.personality.name)
        self._wait(lambda: len(self._interval_answers) >= len(STREAMS), 3.0, stop, "", required=False)
        accepted = self._interval_answers.count(M.MAV_RESULT_ACCEPTED)
        if accepted < len(STREAMS):
            log.info("robot %d: vehicle accepted %d of %d SET_MESSAGE_INTERVAL requests (%s); the rest run at its "
                     "own rates", self.robot_id, accepted, len(STREAMS), ", ".join(STREAMS))
        ready = self.mc.heartbeat_wait_s + 10.0
        self._wait(self._configured, ready, stop,
                   f"vehicle on {self.url} did not reach the configured state within {ready:.0f} s "
                   f"(set_mode={self.mc.set_mode}, arm={self.mc.arm}; last ACKs {self.stats.acks})")
        if self.mc.takeoff_alt_m > 0:
            self._command_long(M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, self.mc.takeoff_alt_m))
            self._wait(self._at_altitude, 60.0, stop, f"vehicle did not reach {self.mc.takeoff_alt_m} m within 60 s")
        log.info("robot %d: vehicle ready (mode %d, armed %s)", self.robot_id, self.custom_mode, self.armed)

    def _wait(self, done: Callable[[], bool], timeout_s: float, stop: threading.Event, error: str,
              required: bool = True) -> None:
        deadline = self.clock() + timeout_s
        while not done():
            if stop.is_set():
                raise VehicleError(f"robot {self.robot_id}: stopped while setting up the vehicle")
            if self.clock() > deadline:
                if required:
                    raise VehicleError(f"robot {self.robot_id}: {error}")
                return
            stop.wait(0.02)

    def _configured(self) -> bool:
        with self._lock:
            mode_ok = not self.mc.set_mode or in_guided(self.personality, self.custom_mode)
            return self.link_up and mode_ok and (self.armed or not self.mc.arm)

    def _at_altitude(self) -> bool:
        with self._lock:
            return self._z_ned is not None and -self._z_ned >= 0.95 * self.mc.takeoff_alt_m

    def close(self) -> None:
        """Stop streaming (a last hold setpoint goes out) and close the connection."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.conn is not None:
            if self.target is not None:
                self._send_setpoint(hold_setpoint(self.mc.yaw_rate), self._command_stamp_ms or 0)
            self.conn.close()

    # ---- the runner's side --------------------------------------------------------------
    def command(self, cmd: CmdVel, peers_stale: bool) -> None:
        """The agent's command for its latest tick [m/s, rad/s; world]; streamed until the next one."""
        sp = velocity_setpoint(cmd.vx_mps, cmd.vy_mps, cmd.yaw_rate_rps, self.cfg.robots.u_max_mps, self.mc.yaw_rate)
        if sp.problem is not None:
            self.stats.clipped_commands += 1
            n = self.stats.clipped_commands
            # Speeds just above U_max are routine (the controller's sum is bounded by the vehicle);
            # a non-finite command is a bug worth a warning.
            level = logging.WARNING if "non-finite" in sp.problem else logging.DEBUG
            if n <= 10 or n % 100 == 0:
                log.log(level, "robot %d: command #%d changed before sending: %s", self.robot_id, n, sp.problem)
        with self._lock:
            self._command = sp
            self._command_stamp_ms = self._stamp_for_tick.get(cmd.tick, self._command_stamp_ms)
            self._peers_stale = peers_stale
            self._last_command_wall = self.clock()
            self._next_setpoint = 0.0  # send it at the I/O thread's next pass (<= 10 ms), not a period later

    # ---- the I/O thread -----------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.mc.setpoint_rate_hz
        while not self._stop.is_set():
            now = self.clock()
            self._periodic(now, period)
            fd = getattr(self.conn, "fd", None)
            timeout = min(period / 4, 0.01)
            try:
                if fd is not None:
                    select.select([fd], [], [], timeout)
                else:
                    self._stop.wait(timeout)
            except (OSError, ValueError):
                self._stop.wait(timeout)  # a TCP link being re-opened
            self._receive()

    def _receive(self) -> None:
        for _ in range(500):
            try:
                msg = self.conn.recv_msg()
            except Exception as exc:  # pymavlink raises assorted errors on malformed input or a dropped link
                self._invalid(f"{type(exc).__name__}: {exc}")
                return
            if msg is None:
                return
            try:
                self._handle(msg)
            except (ValueError, TypeError, OverflowError, IndexError, SectorError) as exc:
                self._invalid(f"{msg.get_type()}: {exc}")

    def _invalid(self, why: str) -> None:
        self.stats.invalid_messages += 1
        n = self.stats.invalid_messages
        if n <= 10 or n % 100 == 0:
            log.warning("robot %d: invalid MAVLink #%d: %s", self.robot_id, n, why)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._invalid(f"bad data ({getattr(msg, 'reason', '?')})")
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            if msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER) or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                return
            if self.target is None:
                if self.mc.target_system and src[0] != self.mc.target_system:
                    return
                self.target = src
                self.personality = personality_of(msg.autopilot)
                self._request_streams()
            if src != self.target:
                return
            with self._lock:
                self.last_heartbeat = self.clock()
                self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                self.custom_mode = int(msg.custom_mode)
            if not self.link_up:
                if self.stats.link_losses:
                    log.warning("robot %d: link back (HEARTBEAT again); resuming", self.robot_id)
                self.link_up = True
            return
        if self.target is None or src[0] != self.target[0]:
            return
        if kind == "COMMAND_ACK":
            if msg.target_system not in (0, self.mc.source_system):
                return  # an answer to another client of the same vehicle
            self.stats.acks[int(msg.command)] = int(msg.result)
            if msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                self._interval_answers.append(int(msg.result))
                return
            if msg.result == M.MAV_RESULT_ACCEPTED:
                # Take the new state now rather than at the next (1 Hz) HEARTBEAT; it stays authoritative.
                with self._lock:
                    if msg.command == M.MAV_CMD_DO_SET_MODE:
                        self.custom_mode = self.personality.guided_mode
                    elif msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                        self.armed = True
                self._next_request = 0.0
            else:
                log.warning("robot %d: vehicle answered command %d with result %d", self.robot_id, msg.command,
                            msg.result)
        elif kind == "LOCAL_POSITION_NED":
            values = (msg.x, msg.y, msg.z, msg.vx, msg.vy)
            if not all(math.isfinite(v) for v in values):
                raise ValueError("non-finite LOCAL_POSITION_NED")
            with self._lock:
                if self._pose is None or int(msg.time_boot_ms) != self._pose[0]:
                    self._pose_wall = self.clock()
                self._pose = (int(msg.time_boot_ms), msg.x, msg.y, msg.vx, msg.vy)
                self._z_ned = float(msg.z)
            if self.mc.tick_clock == "vehicle":
                self._tick(int(msg.time_boot_ms) // round(self.cfg.run.dt_s * 1000), msg.time_boot_ms / 1000.0)
        elif kind == "ATTITUDE":
            if not math.isfinite(msg.yaw):
                raise ValueError("non-finite ATTITUDE.yaw")
            self._yaw_ned = float(msg.yaw)
        elif kind == "OBSTACLE_DISTANCE":
            inc = float(msg.increment_f) if msg.increment_f else float(msg.increment)
            scan = self._assembler.add(int(msg.time_usec), list(msg.distances), inc, float(msg.angle_offset),
                                       int(msg.min_distance), int(msg.max_distance), int(msg.frame),
                                       yaw_ned_to_enu(self._yaw_ned))
            self.stats.incomplete_scans = self._assembler.incomplete
            if scan is not None:
                self._scan = (scan, self.clock())
        elif kind == "DISTANCE_SENSOR":
            if 0 <= msg.orientation < 8 and msg.max_distance > 0:
                self._ranges[int(msg.orientation)] = (msg.current_distance / 100.0, msg.max_distance / 100.0)
                if self._scan is None or self._scan[0].ranges_m.size == 8:
                    self._scan = (distance_sensor_scan(dict(self._ranges), int(msg.time_boot_ms) * 1000), self.clock())

    def _request_streams(self) -> None:
        interval_us = self.mc.telemetry_interval_s * 1e6
        ids = {"LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
               "OBSTACLE_DISTANCE": M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE,
               "DISTANCE_SENSOR": M.MAVLINK_MSG_ID_DISTANCE_SENSOR}
        for name in STREAMS:
            self._command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, (ids[name], interval_us, 0, 0, 0, 0, 0))

    def _tick(self, tick: int, t_s: float) -> None:
        """Hand the runner tick ``tick`` (odometry + the latest scan) if it is new and a scan is there."""
        if tick <= self._last_tick or self._pose is None or self._scan is None:
            return
        scan, seen = self._scan
        if self.clock() - seen > SCAN_MAX_AGE_S:
            return
        stamp, xn, yn, vxn, vyn = self._pose
        x, y = local_ned_to_world(xn, yn, self.origin)
        vx, vy = ned_to_enu(vxn, vyn)
        yaw = yaw_ned_to_enu(self._yaw_ned)
        try:
            odom = Odom(self.robot_id, tick, max(t_s, 0.0), x, y, yaw, vx, vy)
            out = Scan(self.robot_id, tick, max(t_s, 0.0), scan.angle_min_rad, scan.angle_increment_rad,
                       scan.max_range_m, scan.ranges_m, scan.unknown)
            s = self.cfg.run.swarm
            odom_bytes, scan_bytes = odom.to_bytes(), out.to_bytes()
        except (ValueError, OverflowError) as exc:
            self._invalid(f"telemetry does not make a tick: {exc}")
            return
        self._last_tick = tick
        self.stats.ticks += 1
        with self._lock:
            self._stamp_for_tick[tick] = stamp
            for old in [k for k in self._stamp_for_tick if k < tick - 50]:
                del self._stamp_for_tick[old]
        self.inject(Inbound(keys.robot(s, self.robot_id, "odom"), odom_bytes))
        self.inject(Inbound(keys.robot(s, self.robot_id, "scan"), scan_bytes))

    def _periodic(self, now: float, period: float) -> None:
        if self.target is None:
            if now >= self._next_heartbeat:  # udpout: our heartbeat tells the vehicle where we are
                self._heartbeat()
                self._next_heartbeat = now + 0.5
            return
        if now >= self._next_heartbeat:
            self._heartbeat()
            self._next_heartbeat = now + 1.0
        if self.mc.tick_clock == "wall" and self._pose is not None:
            t = self.wall()
            self._tick(math.floor(t / self.cfg.run.dt_s), t - self._t0_wall)
        with self._lock:
            reason = hold_reason(FailsafeInputs(
                now, self.last_heartbeat, self.mc.link_timeout_s, now - self._pose_wall, self.mc.telemetry_timeout_s,
                self._command_age(now), self.mc.stall_s, self._peers_stale,
            ))
            command = self._command
        if reason is not None and reason.startswith("link lost") and self.link_up:
            self.link_up = False
            self.stats.link_losses += 1
            log.warning("robot %d: %s: holding", self.robot_id, reason)
        if (reason is None) != (self.hold is None):
            if reason is not None:
                self.stats.holds += 1
                log.warning("robot %d: failsafe hold: %s", self.robot_id, reason)
            else:
                log.info("robot %d: failsafe cleared (%s); flying the agent's commands", self.robot_id, self.hold)
        self.hold = reason
        if self.link_up:
            self._reconcile(now)
        if now >= self._next_setpoint:
            sp = command if reason is None and command is not None else hold_setpoint(self.mc.yaw_rate)
            self._send_setpoint(sp, self._command_stamp_ms or 0)
            self._next_setpoint = now + period

    def _command_age(self, now: float) -> float | None:
        """The last command's age [s] in the clock ticks come from (None: no command yet)."""
        if self._command is None:
            return None
        if self.mc.tick_clock == "wall":
            return now - self._last_command_wall
        if self._command_stamp_ms is None or self._pose is None:
            return 0.0
        age = (self._pose[0] - self._command_stamp_ms) / 1000.0
        # Vehicle time going backwards (an autopilot reboot): its ticks stop until the clock
        # catches up, so the last command must not be flown meanwhile.
        return math.inf if age < 0 else age

    def _reconcile(self, now: float) -> None:
        """Ask again, at most once a second, for the mode and arming the config wants."""
        if now < self._next_request:
            return
        with self._lock:
            guided = in_guided(self.personality, self.custom_mode)
            armed = self.armed
        if self.mc.set_mode and not guided:
            p = self.personality
            if p.name == "px4":
                params = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_main_mode(p.guided_mode), 0, 0, 0, 0, 0)
            else:
                params = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, p.guided_mode, 0, 0, 0, 0, 0)
            self._command_long(M.MAV_CMD_DO_SET_MODE, params)
            self._next_request = now + REQUEST_EVERY_S
        elif self.mc.arm and not armed and (guided or not self.mc.set_mode):
            self._command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0))
            self._next_request = now + REQUEST_EVERY_S

    # ---- sending (the only writers to the link) -----------------------------------------
    def _heartbeat(self) -> None:
        with self._send_lock:
            self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                         M.MAV_STATE_ACTIVE)

    def _command_long(self, command: int, params: tuple[float, ...]) -> None:
        assert self.target is not None
        with self._send_lock:
            self.conn.mav.command_long_send(self.target[0], self.target[1], command, 0, *params)

    def _send_setpoint(self, sp: Setpoint, stamp_ms: int) -> None:
        """Pack one ``Setpoint`` (made only by ``velocity_setpoint``/``hold_setpoint``: finite, <= U_max)."""
        assert self.target is not None
        with self._send_lock:  # ignored fields (the type mask says so) are 0, never NaN
            self.conn.mav.set_position_target_local_ned_send(
                stamp_ms & 0xFFFFFFFF, self.target[0], self.target[1], sp.frame, sp.type_mask,
                0.0, 0.0, 0.0, sp.vx_mps, sp.vy_mps, sp.vz_mps, 0.0, 0.0, 0.0, 0.0, sp.yaw_rate_rps,
            )
        self.stats.setpoints_sent += 1
