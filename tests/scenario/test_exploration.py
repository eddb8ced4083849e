"""Exploration: the team maps a small world to completion with line of sight kept."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.harness import InProcessTeam
from realm_swarm.config import load_config
from sim_server.sim import load_world

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "explore_two_room.toml"


def test_three_robots_explore_the_two_rooms_to_completion_with_los_kept():
    cfg = load_config(CONFIG)
    team = InProcessTeam(cfg, load_world(cfg), seed=cfg.run.seed)
    disconnected = false_edges = 0
    picks_seen: list[list[tuple[float, float] | None]] = []
    agreed = 0
    ticks = 0
    for ticks in range(1, 1201):  # noqa: B007 - the count is used after the loop
        entry = team.step()
        disconnected += not entry.obs.truth.connected
        for tel in entry.telemetry:
            false_edges += sum(1 for j, b in tel.beta.items() if b > 0 and not entry.obs.truth.los[tel.robot_id, j])
        agreed += len({n.leader for n in team.nodes}) == 1
        picks_seen.append([(n.goal.x_m, n.goal.y_m) if n.goal is not None else None for n in team.nodes])
        if all(n.explore_state() == "done" for n in team.nodes):
            break
    else:
        raise AssertionError(f"exploration not done after {ticks} ticks (coverage {team.sim.coverage.fraction:.1%})")
    assert team.sim.coverage.fraction >= 0.95
    assert disconnected == 0 and false_edges == 0
    assert team.sim.counters.collisions == 0
    # Every robot's map holds what the team saw: their fused maps agree on the known free cells.
    free = [n.map.free() for n in team.nodes]
    agree = np.mean([np.mean(free[0] == f) for f in free[1:]])
    assert agree > 0.99
    # Picks settle on distinct targets: in most ticks no two robots share one.
    distinct = [len({p for p in row if p}) == sum(p is not None for p in row) for row in picks_seen[50:]]
    assert np.mean(distinct) > 0.8
    # The flooded team table gives every robot the same leader (one tree, not two).
    assert agreed / ticks > 0.95
