"""The simulated MAVLink fleet: robot i of the sim is a MAVLink vehicle on UDP 127.0.0.1:BASE_PORT+i.

System id i + 1, component 1 (autopilot). One thread does all MAVLink I/O: it answers
commands, takes setpoints into each vehicle's ``VehicleLogic`` and sends telemetry at standard
rates (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, GPS_RAW_INT 1 Hz; GLOBAL_POSITION_INT 5 Hz;
LOCAL_POSITION_NED, ATTITUDE, OBSTACLE_DISTANCE at ``mavlink.telemetry_interval_s`` and at once
on every new sim tick; HOME_POSITION every 5 s; rates changeable by MAV_CMD_SET_MESSAGE_INTERVAL).
The sim runner hands it each tick's observation (``on_tick``) and asks it for the velocities
of the robots it drives (``velocities``); the sim tick itself stays free of I/O.

Each vehicle's local NED origin is the world origin; its ``time_boot_ms`` is sim time + 1 ms
(``stamp_ms``): the adapter stamps each setpoint with the time of the telemetry it answers, so a
setpoint stamped 0 (sent before any command was computed) never answers tick 0 in lockstep.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from realm_swarm.config import Config
from realm_swarm.mavlink_link import ARDUPILOT, PX4, connect, mavlink
from realm_swarm.ned import local_ned_to_geodetic, world_to_local_ned, yaw_enu_to_ned
from sim_server.mav_sectors import SectorMessage, scan_to_sectors
from sim_server.mav_vehicle import ACCEPTED, UNSUPPORTED, SetpointIn, VehicleLogic
from sim_server.sim import Observation

log = logging.getLogger("realm.sim.mavlink")

M = mavlink
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
           | M.MAV_SYS_STATUS_SENSOR_PROXIMITY | M.MAV_SYS_STATUS_PREARM_CHECK)
TICK_MESSAGES = ("OBSTACLE_DISTANCE", "ATTITUDE", "LOCAL_POSITION_NED")
"""Sent at once on a new sim tick, in this order (the adapter ticks on LOCAL_POSITION_NED)."""
POSITION_MESSAGES = ("OBSTACLE_DISTANCE", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_RAW_INT")
"""Not sent before the sim's first tick (no position yet)."""
MESSAGE_IDS = {
    "HEARTBEAT": M.MAVLINK_MSG_ID_HEARTBEAT, "SYS_STATUS": M.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "GPS_RAW_INT": M.MAVLINK_MSG_ID_GPS_RAW_INT,
    "GLOBAL_POSITION_INT": M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "HOME_POSITION": M.MAVLINK_MSG_ID_HOME_POSITION,
    "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "OBSTACLE_DISTANCE": M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE, "AUTOPILOT_VERSION": M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
}
NAMES = {v: k for k, v in MESSAGE_IDS.items()}
DEFAULT_INTERVALS = {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "GPS_RAW_INT": 1.0,
                     "GLOBAL_POSITION_INT": 0.2, "HOME_POSITION": 5.0}
OWN_COMMANDS = (M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF)
MAX_SECTOR_MESSAGES = 50


@dataclass
class _Snapshot:
    t_ms: int = 0
    x_ned: float = 0.0
    y_ned: float = 0.0
    vx_ned: float = 0.0
    vy_ned: float = 0.0
    yaw_ned: float = 0.0
    sectors: list[SectorMessage] = field(default_factory=list)


@dataclass
class _Vehicle:
    conn: Any
    logic: VehicleLogic
    port: int
    snap: _Snapshot | None = None
    """The latest sim state (None before the first tick: no position telemetry then)."""
    intervals: dict[str, float] = field(default_factory=dict)
    due: dict[str, float] = field(default_factory=dict)
    invalid: int = 0
    commands: dict[int, int] = field(default_factory=dict)
    """COMMAND_LONG/INT seen, by command id."""
    unsupported: int = 0


def stamp_ms(t_s: float) -> int:
    """The vehicles' time_boot_ms [ms] at sim time ``t_s`` [s]."""
    return round(t_s * 1000.0) + 1


class MavlinkFleet:
    """Every robot of the sim as a MAVLink vehicle; call ``start`` then ``close``."""

    def __init__(self, cfg: Config, base_port: int, host: str = "127.0.0.1") -> None:
        if not 1 <= base_port <= 65535 - cfg.robots.count:
            last = base_port + cfg.robots.count - 1
            raise ValueError(f"--mavlink {base_port}: ports {base_port}..{last} are not valid")
        mc = cfg.mavlink
        self.cfg = cfg
        self.personality = PX4 if mc.sim_autopilot == "px4" else ARDUPILOT
        tel = mc.telemetry_interval_s
        self.vehicles: list[_Vehicle] = []
        try:
            for i in range(cfg.robots.count):
                conn = connect(f"udpin:{host}:{base_port + i}", i + 1, M.MAV_COMP_ID_AUTOPILOT1)
                v = _Vehicle(conn, VehicleLogic(i, self.personality, mc.sim_setpoint_timeout_s), base_port + i)
                v.intervals = {**DEFAULT_INTERVALS, **dict.fromkeys(TICK_MESSAGES, tel)}
                v.due = dict.fromkeys(v.intervals, 0.0)
                self.vehicles.append(v)
        except OSError as exc:
            self._close_sockets()
            raise OSError(f"--mavlink {base_port}: cannot bind UDP port ({exc})") from None
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-fleet", daemon=True)
        self.boot = time.monotonic()
        log.info("MAVLink fleet (%s semantics): robots 0..%d on udp 127.0.0.1:%d..%d, system ids 1..%d",
                 self.personality.name, cfg.robots.count - 1, base_port, base_port + cfg.robots.count - 1,
                 cfg.robots.count)

    # ---- the sim's side ---------------------------------------------------------------
    def start(self) -> None:
        """Start the I/O thread."""
        self._thread.start()

    def close(self) -> None:
        """Stop the thread and close the ports."""
        self._stop.set()
        self._wake()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._close_sockets()
        self._wake_r.close()
        self._wake_w.close()

    def _close_sockets(self) -> None:
        for v in self.vehicles:
            v.conn.close()

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def on_tick(self, obs: Observation, angles_rad: Any, max_range_m: float) -> None:
        """New sim state for tick ``obs.tick``: positions, scans (``angles_rad`` (B,) [rad; body FLU])."""
        inc = self.cfg.mavlink.sim_obstacle_increment_deg
        snaps = []
        for i in range(len(self.vehicles)):
            x, y = world_to_local_ned(float(obs.positions[i, 0]), float(obs.positions[i, 1]), (0.0, 0.0))
            vn, ve = world_to_local_ned(float(obs.velocities[i, 0]), float(obs.velocities[i, 1]), (0.0, 0.0))
            sectors = scan_to_sectors(obs.scans.ranges_m[i], obs.scans.robot_hit[i], angles_rad, max_range_m, inc)
            snaps.append(_Snapshot(stamp_ms(obs.t_s), x, y, vn, ve, yaw_enu_to_ned(float(obs.yaws[i])), sectors))
        with self._lock:
            for v, snap in zip(self.vehicles, snaps, strict=True):
                v.snap = snap
                v.logic.yaw_ned = snap.yaw_ned
                v.logic.climb(self.cfg.run.dt_s)
                for name in TICK_MESSAGES:
                    if v.intervals.get(name, -1.0) > 0:
                        v.due[name] = 0.0
        self._wake()

    def driven(self, robot_id: int) -> bool:
        """Whether MAVLink setpoints (not cmd_vel) move this robot."""
        with self._lock:
            return self.vehicles[robot_id].logic.driven

    def answered(self, robot_id: int, t_s: float) -> bool:
        """Lockstep: a setpoint stamped with the tick's time (or later) has arrived from robot ``robot_id``."""
        with self._lock:
            return self.vehicles[robot_id].logic.answered_ms >= stamp_ms(t_s)

    def velocity(self, robot_id: int, t_s: float | None) -> tuple[float, float, float]:
        """World velocity [m/s] and yaw rate [rad/s] for robot ``robot_id`` (``t_s``: the lockstep tick's time)."""
        with self._lock:
            tag = None if t_s is None else stamp_ms(t_s)
            return self.vehicles[robot_id].logic.velocity(time.monotonic(), tag)

    def summary(self) -> dict[str, dict[str, object]]:
        """Vehicle-side statistics by robot id (summary.json ``mavlink_vehicles``)."""
        with self._lock:
            out = {}
            for i, v in enumerate(self.vehicles):
                out[str(i)] = {**v.logic.summary(), "port": v.port, "invalid_messages": v.invalid,
                               "unsupported_commands": v.unsupported,
                               "commands": {str(k): n for k, n in sorted(v.commands.items())}}
            return out

    # ---- the I/O thread ---------------------------------------------------------------
    def _run(self) -> None:
        socks = {v.conn.port.fileno(): v for v in self.vehicles}
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                next_due = now + 0.05
                for v in self.vehicles:
                    next_due = min(next_due, self._send_due(v, now))
            try:
                ready, _, _ = select.select([self._wake_r, *[v.conn.port for v in self.vehicles]], [], [],
                                            max(0.0, next_due - time.monotonic()))
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                raise
            for r in ready:
                if r is self._wake_r:
                    try:
                        while self._wake_r.recv(4096):
                            pass
                    except BlockingIOError:
                        pass
                    continue
                v = socks[r.fileno()]
                with self._lock:
                    self._receive(v)

    def _receive(self, v: _Vehicle) -> None:
        for _ in range(200):
            try:
                msg = v.conn.recv_msg()
            except Exception as exc:  # pymavlink raises assorted errors on malformed input
                self._invalid(v, f"unparsable input ({type(exc).__name__}: {exc})")
                continue
            if msg is None:
                return
            try:
                self._handle(v, msg)
            except (ValueError, TypeError, OverflowError, IndexError) as exc:
                self._invalid(v, f"{msg.get_type()}: {exc}")

    def _invalid(self, v: _Vehicle, why: str) -> None:
        v.invalid += 1
        if v.invalid <= 10 or v.invalid % 100 == 0:
            log.warning("vehicle %d: invalid MAVLink #%d: %s", v.logic.robot_id, v.invalid, why)

    def _handle(self, v: _Vehicle, msg: Any) -> None:
        kind = msg.get_type()
        sysid = v.logic.system_id
        now = time.monotonic()
        if kind == "BAD_DATA":
            self._invalid(v, f"bad data ({getattr(msg, 'reason', '?')})")
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, sysid) or msg.target_component not in (0, M.MAV_COMP_ID_AUTOPILOT1):
                return
            if kind == "COMMAND_LONG":
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            else:
                params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            result = self._command(v, int(msg.command), params, now)
            v.commands[int(msg.command)] = v.commands.get(int(msg.command), 0) + 1
            if result == UNSUPPORTED:
                v.unsupported += 1
            v.conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "SET_MODE":
            if msg.target_system == sysid and msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                v.logic.set_mode(int(msg.custom_mode), now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system not in (0, sysid):
                return
            sp = SetpointIn(int(msg.time_boot_ms), int(msg.coordinate_frame), int(msg.type_mask), float(msg.vx),
                            float(msg.vy), float(msg.vz), float(msg.yaw_rate))
            v.logic.on_setpoint(sp, now)

    def _command(self, v: _Vehicle, command: int, params: tuple[float, ...], now: float) -> int:
        if command in OWN_COMMANDS:
            return v.logic.command(command, params, now)
        if not all(math.isfinite(p) for p in params[:2]):
            return int(M.MAV_RESULT_DENIED)
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = NAMES.get(int(params[0]))
            if name is None or name == "AUTOPILOT_VERSION":
                return int(UNSUPPORTED)
            us = params[1]
            default = DEFAULT_INTERVALS.get(name, self.cfg.mavlink.telemetry_interval_s)
            v.intervals[name] = default if us == 0 else (-1.0 if us < 0 else max(us / 1e6, 0.005))
            v.due[name] = 0.0
            return int(ACCEPTED)
        if command == M.MAV_CMD_REQUEST_MESSAGE:
            name = NAMES.get(int(params[0]))
            if name is None:
                return int(UNSUPPORTED)
            self._send(v, name)
            return int(ACCEPTED)
        if command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(v, "AUTOPILOT_VERSION")
            return int(ACCEPTED)
        return int(UNSUPPORTED)

    def _send_due(self, v: _Vehicle, now: float) -> float:
        """Send what is due; returns when the next message is due [s, monotonic]."""
        nxt = math.inf
        for name, interval in v.intervals.items():
            if interval <= 0:
                continue
            if v.due.get(name, 0.0) <= now:
                self._send(v, name)
                v.due[name] = now + interval
            nxt = min(nxt, v.due[name])
        return nxt

    def _send(self, v: _Vehicle, name: str) -> None:
        mav, lg = v.conn.mav, v.logic
        mc = self.cfg.mavlink
        s = v.snap if v.snap is not None else _Snapshot()
        boot_ms = s.t_ms
        if v.snap is None and name in POSITION_MESSAGES:
            return
        if name == "HEARTBEAT":
            mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, self.personality.autopilot, lg.base_mode(), lg.custom_mode,
                               lg.system_status())
        elif name == "SYS_STATUS":
            mav.sys_status_send(SENSORS, SENSORS, SENSORS, 100, 12600, 100, 100, 0, 0, 0, 0, 0, 0)
        elif name == "EXTENDED_SYS_STATE":
            mav.extended_sys_state_send(M.MAV_VTOL_STATE_MC, lg.landed_state())
        elif name == "GPS_RAW_INT":
            lat, lon = local_ned_to_geodetic(s.x_ned, s.y_ned, mc.sim_home_lat_deg, mc.sim_home_lon_deg)
            mav.gps_raw_int_send(boot_ms * 1000, M.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7),
                                 round(lg.alt_m * 1000), 80, 120, 0, 65535, 14)
        elif name == "GLOBAL_POSITION_INT":
            lat, lon = local_ned_to_geodetic(s.x_ned, s.y_ned, mc.sim_home_lat_deg, mc.sim_home_lon_deg)
            hdg = round(math.degrees(s.yaw_ned) % 360.0 * 100) % 36000
            mav.global_position_int_send(boot_ms, round(lat * 1e7), round(lon * 1e7), round(lg.alt_m * 1000),
                                         round(lg.alt_m * 1000), round(s.vx_ned * 100), round(s.vy_ned * 100), 0, hdg)
        elif name == "HOME_POSITION":
            mav.home_position_send(round(mc.sim_home_lat_deg * 1e7), round(mc.sim_home_lon_deg * 1e7), 0, 0.0, 0.0,
                                   0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, boot_ms * 1000)
        elif name == "LOCAL_POSITION_NED":
            mav.local_position_ned_send(boot_ms, s.x_ned, s.y_ned, -lg.alt_m, s.vx_ned, s.vy_ned, 0.0)
        elif name == "ATTITUDE":
            mav.attitude_send(boot_ms, 0.0, 0.0, s.yaw_ned, 0.0, 0.0, 0.0)
        elif name == "OBSTACLE_DISTANCE":
            for sm in s.sectors[:MAX_SECTOR_MESSAGES]:
                mav.obstacle_distance_send(boot_ms * 1000, M.MAV_DISTANCE_SENSOR_LASER, sm.distances_cm,
                                           min(round(sm.increment_deg), 255), sm.min_cm, sm.max_cm,
                                           sm.increment_deg, sm.angle_offset_deg, M.MAV_FRAME_BODY_FRD)
        elif name == "AUTOPILOT_VERSION":
            caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
            mav.autopilot_version_send(caps, 0x04050000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                       lg.system_id)

