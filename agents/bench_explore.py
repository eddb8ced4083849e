"""Exploration benchmark: the office explored by 4 and 8 robots, with and without the LoS constraint.

In process and lockstep (the same node code and messages as the robot processes, without
Zenoh): sim time and wall time to 90 % and 95 % coverage of the reachable free space, side by
side for ``realm`` and the ``free`` controller (no line of sight kept: every robot drives to its
own frontier), and the mapping and planning time per robot-tick. A run ends at 95 % coverage,
when every robot reports its exploration done, or at the tick cap.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.harness import InProcessTeam
from realm_swarm.config import load_config
from sim_server.sim import load_world

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "explore.toml"
CASES: tuple[tuple[int, str], ...] = ((4, "realm"), (4, "free"), (8, "realm"), (8, "free"))
LEVELS = (0.9, 0.95)


@dataclass
class _Clock:
    """Accumulated wall time [s] and calls of one wrapped method."""

    total_s: float = 0.0
    calls: int = 0

    def wrap(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total_s += time.perf_counter() - start
                self.calls += 1
        return timed


@dataclass
class ExploreRun:
    """One case's numbers (times None: that coverage was not reached)."""

    robots: int
    controller: str
    ticks: int
    coverage: float
    connected_fraction: float
    collisions: int
    sim_s: dict[float, float | None] = field(default_factory=dict)
    wall_s: dict[float, float | None] = field(default_factory=dict)
    mapping_ms: float = 0.0
    """Per robot-tick: scan integration plus merging the neighbours' chunks."""
    planner_ms: float = 0.0
    """Per robot-tick, amortised over the ticks without a replan."""
    replan_ms: float = 0.0
    """Per replan."""


def explore_run(robots: int, controller: str, max_ticks: int = 12000, config: Path = CONFIG) -> ExploreRun:
    """Explore ``config``'s world with ``robots`` robots under ``controller``; timed as described above."""
    cfg = load_config(config, [f"robots.count={robots}", f'agent.controller="{controller}"', "run.lockstep=true"])
    team = InProcessTeam(cfg, load_world(cfg, config.parent))
    mapping, planning = _Clock(), _Clock()
    for node in team.nodes:
        if node.map is None:
            raise ValueError(f"{config}: mapping is off; the exploration benchmark needs it")
        node.map.integrate = mapping.wrap(node.map.integrate)  # type: ignore[method-assign]
        node.map.merge_chunk = mapping.wrap(node.map.merge_chunk)  # type: ignore[method-assign]
    wrapped: set[int] = set()
    sim_at: dict[float, float | None] = dict.fromkeys(LEVELS)
    wall_at: dict[float, float | None] = dict.fromkeys(LEVELS)
    connected = 0
    start = time.perf_counter()
    tick = 0
    for tick in range(1, max_ticks + 1):
        for node in team.nodes:
            # The navigator is made on the first scan: wrap it once it exists.
            if node.nav is not None and node.robot_id not in wrapped:
                node.nav.replan = planning.wrap(node.nav.replan)  # type: ignore[method-assign]
                wrapped.add(node.robot_id)
        entry = team.step()
        connected += bool(entry.obs.truth.connected)
        fraction = team.sim.coverage.fraction
        for level in LEVELS:
            if sim_at[level] is None and fraction >= level:
                sim_at[level] = tick * cfg.run.dt_s
                wall_at[level] = time.perf_counter() - start
        if fraction >= LEVELS[-1] or all(n.explore_state() == "done" for n in team.nodes):
            break
    robot_ticks = max(tick * robots, 1)
    return ExploreRun(
        robots, controller, tick, float(team.sim.coverage.fraction), connected / max(tick, 1),
        int(team.sim.counters.collisions), sim_at, wall_at,
        mapping_ms=mapping.total_s * 1e3 / robot_ticks,
        planner_ms=planning.total_s * 1e3 / robot_ticks,
        replan_ms=planning.total_s * 1e3 / max(planning.calls, 1),
    )


def _fmt(value: float | None) -> str:
    return f"{value:.1f}" if value is not None else "-"


def run(print_fn: Callable[[str], None] = print, cases: tuple[tuple[int, str], ...] = CASES,
        max_ticks: int = 12000, config: Path = CONFIG) -> list[ExploreRun]:
    """Run every case and print the table, with the realm / free ratios per team size."""
    title = f"exploration, {config.stem}, in process, lockstep"
    print_fn(f"{title:<42} {'N':>2} {'controller':>10} {'sim t90/t95 s':>15} "
             f"{'wall t90/t95 s':>15} {'final cov':>9} {'connected':>9} {'coll':>4} {'map ms':>7} "
             f"{'plan ms':>7} {'per replan':>10}")
    runs = []
    for robots, controller in cases:
        r = explore_run(robots, controller, max_ticks, config)
        runs.append(r)
        print_fn(f"{'':<42} {robots:>2} {controller:>10} {_fmt(r.sim_s[0.9]) + '/' + _fmt(r.sim_s[0.95]):>15} "
                 f"{_fmt(r.wall_s[0.9]) + '/' + _fmt(r.wall_s[0.95]):>15} {r.coverage:>9.1%} "
                 f"{r.connected_fraction:>9.1%} {r.collisions:>4} {r.mapping_ms:>7.2f} {r.planner_ms:>7.2f} "
                 f"{r.replan_ms:>10.1f}")
    by = {(r.robots, r.controller): r for r in runs}
    for robots in sorted({r.robots for r in runs}):
        realm, free = by.get((robots, "realm")), by.get((robots, "free"))
        if realm is None or free is None:
            continue
        ratios = []
        for level in LEVELS:
            a, b = realm.sim_s[level], free.sim_s[level]
            ratios.append(f"{a / b:.2f}x" if a is not None and b else "-")
        print_fn(f"  {robots} robots: sim time to 90 % / 95 % with LoS kept vs without: {' / '.join(ratios)}")
    print_fn("(free: no line of sight kept; map ms: scan integration + merging neighbours' chunks per robot-tick;")
    print_fn(" plan ms: replanning per robot-tick, amortised; a run stops at 95 % coverage or when exploring is done)")
    return runs
