"""The simulator core: one tick is sense -> truth -> (commands) -> physics. No I/O, no clock.

The Zenoh runner (``sim_server.runner``) publishes what ``sense`` returns, collects the
robots' commands, and calls ``advance``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from realm_swarm.arraytypes import FloatArray, Points
from realm_swarm.config import Config
from realm_swarm.messages import Link
from realm_swarm.radio import RELINK_TICKS
from sim_server.builtin_worlds import BuiltinWorld, builtin_world
from sim_server.coverage import Coverage
from sim_server.lidar import LidarSpec, Scans, scan_all
from sim_server.physics import move
from sim_server.starts import auto_starts, check_starts
from sim_server.truth import Truth, ground_truth
from sim_server.world_files import load_map_world, load_polygon_toml

log = logging.getLogger("realm.sim")

MAX_EVENTS = 1000
"""Collision messages kept in memory (all are logged; the count is never capped)."""


def load_world(cfg: Config, base: Path | None = None) -> BuiltinWorld:
    """The world the config names; relative file paths resolve against ``base``."""
    def resolve(p: str) -> Path:
        path = Path(p)
        return path if path.is_absolute() or base is None else base / path

    if cfg.world.map:
        return load_map_world(resolve(cfg.world.map))
    if cfg.world.file:
        return load_polygon_toml(resolve(cfg.world.file))
    return builtin_world(cfg.world.builtin)


@dataclass(frozen=True)
class Observation:
    """What the sim knows at the start of tick ``tick`` (before commands)."""

    tick: int
    t_s: float
    positions: Points
    """(N, 2) [m; world]."""
    yaws: FloatArray
    """(N,) [rad]."""
    velocities: Points
    """(N, 2) last applied velocity [m/s; world]."""
    scans: Scans
    truth: Truth
    links: tuple[Link, ...]
    coverage: float
    forming: tuple[tuple[int, int], ...] = ()
    """Pairs (a < b) in reach whose link is new this tick: it carries messages from the next tick."""


@dataclass
class Counters:
    """Cumulative event counts of a run."""

    collisions: int = 0
    """Contact events: a robot's move blocked after a tick in which it was not blocked."""
    speed_clipped: int = 0
    """Commands above U_max that were scaled down."""
    blocked_ticks: int = 0
    """Robot-ticks spent blocked."""
    events: list[str] = field(default_factory=list)


class Simulator:
    """World, robots and their physics for one run."""

    def __init__(self, cfg: Config, world: BuiltinWorld, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.world = world.world
        self.rng = rng
        self.lidar = LidarSpec(cfg.lidar.beams, cfg.lidar.max_range_m, cfg.lidar.noise_std_m)
        radius = cfg.robots.radius_m
        if cfg.robots.starts:
            starts = np.array(cfg.robots.starts, dtype=np.float64)
            check_starts(self.world, starts, radius)
        else:
            anchor = tuple(cfg.robots.start_anchor) if cfg.robots.start_anchor else world.start_anchor
            starts = auto_starts(
                self.world, (float(anchor[0]), float(anchor[1])), cfg.robots.count, radius,
                cfg.robots.start_spacing_m, cfg.radio.comm_range_m,
            )
        self.starts = starts
        self.positions = starts.copy()
        self.yaws = np.zeros(cfg.robots.count)
        self.velocities = np.zeros_like(starts)
        self.tick = 0
        self.coverage = Coverage(self.world, starts, radius, cfg.lidar.max_range_m, cfg.coverage.cell_m)
        self.counters = Counters()
        self._was_blocked = np.zeros(cfg.robots.count, dtype=bool)
        for k, o in enumerate(cfg.radio.link):
            if o.a == o.b or not (0 <= o.a < cfg.robots.count and 0 <= o.b < cfg.robots.count):
                raise ValueError(
                    f"radio.link[{k}]: a={o.a}, b={o.b} must be two different robots in [0, {cfg.robots.count})"
                )
        overrides = {(min(o.a, o.b), max(o.a, o.b)): o for o in cfg.radio.link}
        self._link_params = {k: (o.loss, o.delay_s, o.jitter_s) for k, o in overrides.items()}
        r = cfg.radio
        self._default_link = (r.loss, r.delay_s, r.jitter_s)
        self._link_last: dict[tuple[int, int], int] = {}
        """Per pair: the last tick it was in reach."""
        self._link_since: dict[tuple[int, int], int] = {}
        """Per pair: the tick its current link formed."""

    @property
    def t_s(self) -> float:
        """Sim time [s] at the start of the current tick."""
        return self.tick * self.cfg.run.dt_s

    def sense(self) -> Observation:
        """Scans, truth, radio links and coverage at the current poses."""
        scans = scan_all(self.world, self.positions, self.yaws, self.lidar, self.cfg.robots.radius_m, self.rng)
        truth = ground_truth(self.world, self.positions, self.cfg.radio.comm_range_m)
        cov = self.coverage.update(self.positions, self.yaws, scans.ranges_m, self.lidar.angles)
        links, forming = self.links(truth)
        return Observation(
            self.tick, self.t_s, self.positions.copy(), self.yaws.copy(), self.velocities.copy(),
            scans, truth, links, cov, forming,
        )

    def links(self, truth: Truth) -> tuple[tuple[Link, ...], tuple[tuple[int, int], ...]]:
        """Radio links under the configured model (per-link loss, delay, jitter), and the pairs forming.

        A ``faults.partition`` active now cuts every link between its groups. A pair that comes
        into reach after more than ``RELINK_TICKS`` ticks out of it (or for the first time) is
        forming for one tick before it carries messages: link acquisition, which gives every
        agent a tick to subscribe to the new peer (so its first message is never raced).
        Idempotent within a tick.
        """
        n = self.positions.shape[0]
        model = self.cfg.radio.model
        faults = self.cfg.faults
        out = []
        forming: list[tuple[int, int]] = []
        for i in range(n):
            for j in range(i + 1, n):
                if model != "none" and truth.ranges_m[i, j] > self.cfg.radio.comm_range_m:
                    continue
                if model == "range+los" and not truth.los[i, j]:
                    continue
                if faults.partition and faults.partitioned(i, j, self.t_s):
                    continue
                last = self._link_last.get((i, j))
                if last is None or (last < self.tick and self.tick - last - 1 > RELINK_TICKS):
                    self._link_since[(i, j)] = self.tick
                self._link_last[(i, j)] = self.tick
                if self._link_since[(i, j)] == self.tick:
                    forming.append((i, j))
                else:
                    out.append(Link(i, j, *self._link_params.get((i, j), self._default_link)))
        return tuple(out), tuple(forming)

    def advance(self, velocities: Points, yaw_rates: FloatArray) -> None:
        """Apply commands (N, 2) [m/s; world] and yaw rates (N,) [rad/s] for one tick."""
        cfg = self.cfg
        res = move(self.world, self.positions, velocities, cfg.run.dt_s, cfg.robots.u_max_mps, cfg.robots.radius_m)
        blocked = res.blocked_obstacle | res.blocked_robot
        self.counters.speed_clipped += int(res.speed_clipped.sum())
        self.counters.blocked_ticks += int(blocked.sum())
        for i in np.flatnonzero(blocked & ~self._was_blocked):
            what = "an obstacle" if res.blocked_obstacle[i] else "another robot"
            msg = f"tick {self.tick}: robot {i} at ({self.positions[i, 0]:.2f}, {self.positions[i, 1]:.2f}) hit {what}"
            log.warning(msg)
            if len(self.counters.events) < MAX_EVENTS:
                self.counters.events.append(msg)
            self.counters.collisions += 1
        self._was_blocked = blocked
        self.velocities = (res.positions - self.positions) / cfg.run.dt_s
        self.positions = res.positions
        max_rate = 2.0 * np.pi / cfg.run.dt_s
        yaws = self.yaws + cfg.run.dt_s * np.clip(yaw_rates, -max_rate, max_rate)
        self.yaws = np.mod(yaws + np.pi, 2 * np.pi) - np.pi
        self.tick += 1
