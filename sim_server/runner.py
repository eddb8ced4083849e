"""The simulator process: a thin Zenoh loop around ``Simulator``.

Per tick: sense -> publish links, odom, scans, truth, clock -> collect cmd_vel (lockstep:
every live robot's answer to this tick or a timeout; real time: the latest fresh command
when the period ends) -> physics. Bad input is counted and logged, never fatal.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from realm_swarm import heap, keys, profiling
from realm_swarm.config import Config, to_toml
from realm_swarm.messages import Clock, CmdVel, Links, Odom, Scan, TruthMsg
from realm_swarm.robot_messages import Telemetry
from realm_swarm.transport import Bus, Inbound
from realm_swarm.wire import DecodeError
from sim_server.reports import AgentReports
from sim_server.rundir import RunDir, Summary, tick_record
from sim_server.sim import Observation, Simulator

if TYPE_CHECKING:
    from sim_server.mav_fleet import MavlinkFleet

log = logging.getLogger("realm.sim")

CMD_FRESH_S = 0.5
"""Real time: a command older than this [s, wall] is treated as zero."""
RESEND_S = 0.25
"""Lockstep: resend a tick's scan to robots that have not answered after this long [s, wall]."""
CLOCK_EVERY_TICKS = 10
"""The clock (sim time, lockstep or not) goes out every this many ticks: every robot receives it,
and at 16 robots one message per robot-tick is about 5% of a robot's messaging."""
LINKS_REFRESH_TICKS = 10
"""The radio table goes out when it changes, and at least every this many ticks (for robots that
start late); every robot receives and decodes it."""


@dataclass
class _Cmd:
    tick: int
    v: tuple[float, float]
    yaw_rate: float
    wall_s: float
    applied: bool = False
    """Real time: the step was taken once already (``SimRunner.commands``)."""


@dataclass
class SimStats:
    """Counters of the process (not of the physics)."""

    invalid_messages: int = 0
    missed_ticks: int = 0
    """Lockstep ticks that timed out waiting for a robot."""
    overruns: int = 0
    """Real-time ticks the sim itself finished late."""
    late_ticks: int = 0
    """Real-time ticks in which some live robot's command for the tick was not in by its end."""
    late_robot_ticks: int = 0
    stale_commands: int = 0
    """Real time: robot-ticks whose newest command answered a tick older than agent.stale_s (zero instead)."""
    spent_commands: int = 0
    """Real time: robot-ticks whose newest command had been applied already (zero instead of a repeat)."""
    ticks_missed: int = 0
    """Ticks with any of the above (each tick counted once)."""
    tick_ms: list[float] = field(default_factory=list)


class SimRunner:
    """Runs a ``Simulator`` against a Zenoh ``Bus`` until the duration ends or ``stop`` is set."""

    def __init__(self, cfg: Config, sim: Simulator, bus: Bus, rundir: RunDir | None) -> None:
        self.cfg = cfg
        self.sim = sim
        self.bus = bus
        self.rundir = rundir
        self.swarm = cfg.run.swarm
        self.alive: set[int] = set()
        self.tokens: Counter[int] = Counter()
        self.lost: list[dict[str, float | int]] = []
        self.cmds: dict[int, _Cmd] = {}
        self.stats = SimStats()
        self._tick_missed = False
        self.done_at_s: float | None = None
        """Sim time [s] at which every goal was reached and held (None: not done)."""
        self.summary = Summary(cfg.robots.count, cfg.run.dt_s)
        self.reports = AgentReports(cfg.robots.count, cfg.run.dt_s)
        self._pending_record: tuple[Observation, int] | None = None
        self._links_sent: tuple[int, tuple[object, ...]] | None = None
        """(tick, table) of the radio table last published."""
        self.fleet: MavlinkFleet | None = None
        """Simulated MAVLink vehicles (``--mavlink``): a robot they drive ignores cmd_vel."""
        bus.subscribe(keys.robots_all(self.swarm, "cmd_vel"))
        bus.subscribe(keys.robots_all(self.swarm, "telemetry"))
        bus.subscribe_liveliness(keys.alive_all(self.swarm))

    # ---- input -------------------------------------------------------------------------
    def _reject(self, why: str) -> None:
        self.stats.invalid_messages += 1
        n = self.stats.invalid_messages
        if n <= 10 or n % 100 == 0:
            log.warning("rejected message #%d: %s", n, why)

    def handle(self, item: Inbound) -> None:
        """Apply one inbound sample (liveliness change or cmd_vel)."""
        if keys.is_alive(item.key):
            self._handle_token(item)
            return
        if item.key.endswith("/telemetry"):
            self._handle_telemetry(item)
            return
        try:
            key = keys.parse_robot(item.key)
            cmd = CmdVel.from_bytes(item.payload)
        except (ValueError, DecodeError) as exc:
            self._reject(f"{item.key}: {exc}")
            return
        if key.robot_id != cmd.robot_id:
            self._reject(f"{item.key}: payload is for robot {cmd.robot_id}, key for robot {key.robot_id}")
            return
        if cmd.robot_id >= self.cfg.robots.count:
            self._reject(f"{item.key}: unknown robot {cmd.robot_id} (team has {self.cfg.robots.count})")
            return
        old = self.cmds.get(cmd.robot_id)
        if old is not None and old.tick > cmd.tick:
            return  # a late answer to an older tick never replaces a newer command
        spent = old is not None and old.tick == cmd.tick and old.applied  # a copy of a command taken: not again
        self.cmds[cmd.robot_id] = _Cmd(cmd.tick, (cmd.vx_mps, cmd.vy_mps), cmd.yaw_rate_rps, time.monotonic(), spent)

    def _handle_telemetry(self, item: Inbound) -> None:
        try:
            key = keys.parse_robot(item.key)
            tel = Telemetry.from_bytes(item.payload)
        except (ValueError, DecodeError) as exc:
            self._reject(f"{item.key}: {exc}")
            return
        if key.robot_id != tel.robot_id or tel.robot_id >= self.cfg.robots.count:
            self._reject(f"{item.key}: telemetry of robot {tel.robot_id} does not belong here")
            return
        self.reports.add(tel)

    def _handle_token(self, item: Inbound) -> None:
        try:
            rid = keys.parse_alive(item.key)
        except ValueError as exc:
            # A malformed token was counted when it appeared; its removal is not news.
            if not item.deleted:
                self._reject(str(exc))
            return
        if rid >= self.cfg.robots.count:
            if not item.deleted:
                self._reject(f"liveliness of unknown robot {rid}")
            return
        # A robot may hold more than one token (e.g. a restarted process overlapping the old one).
        self.tokens[rid] += -1 if item.deleted else 1
        if self.tokens[rid] > 0:
            self.alive.add(rid)
        elif rid in self.alive:
            log.warning("robot %d is gone (liveliness token lost) at t=%.1fs", rid, self.sim.t_s)
            self.alive.discard(rid)
            self.lost.append({"robot": rid, "t_s": round(self.sim.t_s, 9), "tick": self.sim.tick})

    def _drain(self, timeout_s: float) -> None:
        self.bus.drain(self.handle, timeout_s)

    # ---- output ------------------------------------------------------------------------
    def publish(self, obs: Observation, robots: list[int] | None = None) -> None:
        """Links (when changed), each robot's odometry and scan (carrying the odometry), truth, the clock.

        The radio table goes out when it changes or ``LINKS_REFRESH_TICKS`` after the last one, the
        clock every ``CLOCK_EVERY_TICKS``; a resend sends both.

        ``robots`` limits the per-robot part (a lockstep resend to robots that did not answer).
        """
        s, lidar = self.swarm, self.sim.lidar
        table = (obs.links, obs.forming)
        sent = self._links_sent
        if robots is not None or sent is None or sent[1] != table or obs.tick - sent[0] >= LINKS_REFRESH_TICKS:
            links = Links(obs.tick, obs.t_s, self.cfg.radio.model, obs.links, obs.forming)
            self.bus.put(keys.sim(s, "links"), links.to_bytes())
            self._links_sent = (obs.tick, table)
        for i in range(obs.positions.shape[0]) if robots is None else robots:
            x, y = obs.positions[i]
            vx, vy = obs.velocities[i]
            odom = Odom(i, obs.tick, obs.t_s, float(x), float(y), float(obs.yaws[i]), float(vx), float(vy))
            # For other consumers: robots read the copy in their scan.
            self.bus.put(keys.robot(s, i, "odom"), odom.to_bytes())
            scan = Scan(
                i, obs.tick, obs.t_s, float(lidar.angles[0]), 2.0 * np.pi / lidar.beams, lidar.max_range_m,
                obs.scans.ranges_m[i], obs.scans.robot_hit[i], odom, self._links_sent[0] if self._links_sent else None,
            )
            self.bus.put(keys.robot(s, i, "scan"), scan.to_bytes())
        truth = TruthMsg(
            obs.tick, obs.t_s, {i: (float(p[0]), float(p[1])) for i, p in enumerate(obs.positions)},
            tuple(obs.truth.edges), obs.truth.connected, obs.truth.lambda2, obs.coverage, self.sim.counters.collisions,
        )
        self.bus.put(keys.sim(s, "truth"), truth.to_bytes())
        if obs.tick % CLOCK_EVERY_TICKS == 0 or robots is not None:
            clock = Clock(obs.tick, obs.t_s, self.cfg.run.dt_s, self.cfg.run.lockstep)
            self.bus.put(keys.sim(s, "clock"), clock.to_bytes())

    # ---- loop --------------------------------------------------------------------------
    def wait_for_robots(self, stop: threading.Event) -> None:
        """Before the first tick (lockstep or ``run.wait_for_team``): wait for the whole team.

        RuntimeError when a robot has not come alive within ``run.start_timeout_s``.
        """
        deadline = time.monotonic() + self.cfg.run.start_timeout_s
        want = set(range(self.cfg.robots.count))
        while not want <= self.alive and not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                missing = sorted(want - self.alive)
                raise RuntimeError(f"robot(s) {missing} did not come alive within {self.cfg.run.start_timeout_s:.1f}s")
            self._drain(min(left, 0.1))

    def commands(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        """Velocities (N, 2) and yaw rates (N,) to apply for ``tick``; missing ones are zero."""
        n = self.cfg.robots.count
        v = np.zeros((n, 2))
        w = np.zeros(n)
        now = time.monotonic()
        if not self.cfg.run.lockstep:
            late = [i for i in self.alive if not self._answered(i, tick)]
            if late:
                self.stats.late_ticks += 1
                self.stats.late_robot_ticks += len(late)
                self._tick_missed = True
        stale_ticks = max(1, round(self.cfg.agent.stale_s / self.cfg.run.dt_s))
        for i, cmd in self.cmds.items():
            # Real time: fresh by arrival and answering a tick at most agent.stale_s old (a robot resumed
            # after a freeze sends answers to scans it got before it froze: those are not applied),
            # and applied once. A command is one tick's step, checked by the robot's guard from the
            # pose it was computed at; a robot running late used to have its last command repeated
            # every tick until the next one came, steps nobody had checked (measured: robots of an
            # overloaded 8-robot run met at full speed).
            fresh = (cmd.tick == tick if self.cfg.run.lockstep
                     else now - cmd.wall_s <= CMD_FRESH_S and tick - cmd.tick <= stale_ticks)
            if not self.cfg.run.lockstep and now - cmd.wall_s <= CMD_FRESH_S and not fresh:
                self.stats.stale_commands += 1
            if fresh and cmd.applied:
                self.stats.spent_commands += 1
            elif fresh:
                v[i] = cmd.v
                w[i] = cmd.yaw_rate
                cmd.applied = not self.cfg.run.lockstep
        if self.fleet is not None:
            t_s = tick * self.cfg.run.dt_s
            for i in range(n):
                if self.fleet.driven(i):
                    vx, vy, rate = self.fleet.velocity(i, t_s if self.cfg.run.lockstep else None)
                    v[i], w[i] = (vx, vy), rate
        return v, w

    def _answered(self, robot_id: int, tick: int) -> bool:
        """Robot ``robot_id``'s command for ``tick`` is in: cmd_vel, or a MAVLink setpoint stamped for it."""
        cmd = self.cmds.get(robot_id)
        if cmd is not None and cmd.tick == tick:
            return True
        return self.fleet is not None and self.fleet.answered(robot_id, tick * self.cfg.run.dt_s)

    def gather_lockstep(self, obs: Observation, stop: threading.Event) -> None:
        """Wait until every live robot has answered ``obs.tick``, or the lockstep timeout (counted).

        Robots that have not answered get their scan and odometry again every
        ``RESEND_S``, so a message lost in flight costs a delay, not the tick.
        """
        tick = obs.tick
        deadline = time.monotonic() + self.cfg.run.lockstep_timeout_s
        resend = time.monotonic() + RESEND_S
        while not stop.is_set():
            if not self.alive:
                raise RuntimeError(f"tick {tick}: every robot is gone; a lockstep run cannot go on")
            pending = sorted(
                i for i in self.alive
                if not self._answered(i, tick)
                # Robots that report telemetry are waited for until their report of this tick is in.
                or (i in self.reports.reporters and not self.reports.has(tick, i))
            )
            if not pending:
                return
            if time.monotonic() >= resend:
                self.publish(obs, pending)
                resend = time.monotonic() + RESEND_S
            left = deadline - time.monotonic()
            if left <= 0:
                self.stats.missed_ticks += 1
                self._tick_missed = True
                log.warning(
                    "tick %d: no answer from robot(s) %s within %.2fs",
                    tick, sorted(pending), self.cfg.run.lockstep_timeout_s,
                )
                return
            # MAVLink answers arrive on the fleet's thread, not the bus: poll them often.
            poll = 0.005 if self.fleet is not None else 0.1
            self._drain(min(left, poll, max(resend - time.monotonic(), 0.0)))

    def run(self, stop: threading.Event, max_ticks: int | None) -> str:
        """Run until done; returns the status ("completed", "interrupted" or "failed")."""
        if self.cfg.run.lockstep or self.cfg.run.wait_for_team:
            self.wait_for_robots(stop)
        dt = self.cfg.run.dt_s
        start, start_tick = time.monotonic(), self.sim.tick
        progress_every = max((max_ticks or 0) // 10, 1)
        while max_ticks is None or self.sim.tick < max_ticks:
            if stop.is_set():
                self.flush_record()
                return "interrupted"
            t0 = time.perf_counter()
            self._tick_missed = False
            self._drain(0.0)
            obs = self.sim.sense()
            self.publish(obs)
            if self.fleet is not None:
                self.fleet.on_tick(obs, self.sim.lidar.angles, self.sim.lidar.max_range_m)
            self.summary.add(obs)
            self.stats.tick_ms.append((time.perf_counter() - t0) * 1e3)
            if self.cfg.run.lockstep:
                self.gather_lockstep(obs, stop)
            else:
                deadline = start + (obs.tick + 1 - start_tick) * dt
                if time.monotonic() > deadline:
                    # Late: count it and re-anchor the schedule rather than burst to catch up.
                    self.stats.overruns += 1
                    self._tick_missed = True
                    start, start_tick = time.monotonic(), obs.tick + 1
                    deadline = start
                while (left := deadline - time.monotonic()) > 0 and not stop.is_set():
                    self._drain(left)
            v, w = self.commands(obs.tick)
            self.stats.ticks_missed += self._tick_missed
            # Lockstep has every report of this tick by now; in real time a report may still
            # be on its way, so a tick's record is written one tick late.
            self._record_later(obs)
            if self.cfg.run.lockstep:
                self.flush_record()
            self.sim.advance(v, w)
            if self.cfg.run.stop_when_done and self.reports.all_goals_done(len(self.alive) or self.cfg.robots.count):
                self.flush_record()
                self.done_at_s = self.sim.t_s
                log.info("every goal reached and held at t=%.1fs; the run ends", self.sim.t_s)
                return "completed"
            if max_ticks and self.sim.tick % progress_every == 0:
                log.info(
                    "tick %d/%d  t=%.1fs  coverage=%.2f  lambda2=%.3f  connected=%s",
                    self.sim.tick, max_ticks, self.sim.t_s, obs.coverage, obs.truth.lambda2, obs.truth.connected,
                )
        self.flush_record()
        return "completed"

    def _record_later(self, obs: Observation) -> None:
        self.flush_record()
        self._pending_record = (obs, self.sim.counters.collisions)

    def flush_record(self) -> None:
        """Write the held-back tick record, if any."""
        held = self._pending_record
        self._pending_record = None
        if held is None:
            return
        obs, collisions = held
        agent_fields = self.reports.record(obs.tick, obs.truth)
        if self.rundir is not None:
            self.rundir.write_tick({**tick_record(obs, collisions), **agent_fields})

    def summary_dict(self, status: str, error: str | None) -> dict[str, object]:
        """summary.json contents."""
        ticks_ms = np.array(self.stats.tick_ms) if self.stats.tick_ms else np.zeros(1)
        agent = self.reports.summary()
        return self.summary.to_dict(
            **agent,
            collisions=self.sim.counters.collisions,
            invalid_messages=self.stats.invalid_messages + agent["agent_invalid_messages"],
            sim_invalid_messages=self.stats.invalid_messages,
            robots_lost=self.lost,
            missed_ticks=self.stats.ticks_missed,
            lockstep_timeouts=self.stats.missed_ticks,
            goals_done_at_s=self.done_at_s,
            sim_overruns=self.stats.overruns,
            late_robot_ticks=self.stats.late_robot_ticks,
            stale_commands=self.stats.stale_commands,
            spent_commands=self.stats.spent_commands,
            speed_clipped=self.sim.counters.speed_clipped,
            sim_tick_ms_p50=float(np.percentile(ticks_ms, 50)),
            sim_tick_ms_p99=float(np.percentile(ticks_ms, 99)),
            world=self.sim.world.name,
            lockstep=self.cfg.run.lockstep,
            **({"mavlink_vehicles": self.fleet.summary()} if self.fleet is not None else {}),
            status=status,
            error=error,
        )


def main(
    cfg: Config,
    out: Path | None = None,
    base: Path | None = None,
    stop: threading.Event | None = None,
    mavlink_port: int | None = None,
) -> int:
    """Run the sim process for ``cfg``; returns the exit code (0 completed, 1 failed, 130 interrupted).

    ``mavlink_port``: also expose robot i as a simulated MAVLink vehicle on UDP 127.0.0.1:port+i.
    """
    from realm_swarm.transport import zenoh_config
    from sim_server import coverage, polygons_jit
    from sim_server.sim import load_world

    stop = stop or threading.Event()
    rundir = RunDir(out) if out is not None else None
    handler: logging.Handler | None = None
    if rundir is not None:
        handler = logging.FileHandler(rundir.path / "logs" / "sim.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logging.getLogger("realm").addHandler(handler)
        rundir.write_config(to_toml(cfg))
    runner: SimRunner | None = None
    status, error = "failed", None
    bus: Bus | None = None
    try:
        world = load_world(cfg, base)
        sim = Simulator(cfg, world, np.random.default_rng(cfg.run.seed))
        polygons_jit.warm_up()  # compile the lidar and coverage kernels before the first tick
        coverage.warm_up()
        log.info("world %s, %d robots at %s", sim.world.name, cfg.robots.count, np.round(sim.starts, 2).tolist())
        bus = Bus(zenoh_config(cfg.zenoh, role="sim"))
        runner = SimRunner(cfg, sim, bus, rundir)
        if mavlink_port is not None:
            from sim_server.mav_fleet import MavlinkFleet

            runner.fleet = MavlinkFleet(cfg, mavlink_port)
            runner.fleet.start()
        ticks = round(cfg.run.duration_s / cfg.run.dt_s) if cfg.run.duration_s > 0 else None
        heap.freeze_startup_objects()
        sim_runner = runner
        status = profiling.run_maybe_profiled("sim", lambda: sim_runner.run(stop, ticks))
    except (ValueError, RuntimeError, OSError) as exc:
        error = str(exc)
        log.error("sim failed: %s", exc)
    except Exception as exc:  # zenoh errors and anything unforeseen: report, never a bare traceback
        error = f"{type(exc).__name__}: {exc}"
        log.exception("sim failed")
    finally:
        if runner is not None and runner.fleet is not None:
            runner.fleet.close()
        if bus is not None:
            bus.close()
        if rundir is not None:
            if runner is not None:
                summary = runner.summary_dict(status, error)
            else:
                summary = Summary(cfg.robots.count, cfg.run.dt_s).to_dict(status=status, error=error)
            rundir.write_summary(summary)
            rundir.close()
        if handler is not None:
            logging.getLogger("realm").removeHandler(handler)
            handler.close()
    return {"completed": 0, "interrupted": 130}.get(status, 1)
