"""The realm controller takes the team round the office's four corners with line of sight kept."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.harness import InProcessTeam
from realm_swarm.config import load_config
from sim_server.sim import load_world

DEMO = Path(__file__).resolve().parents[2] / "configs" / "demo.toml"


def run(*overrides: str, ticks: int = 2000) -> tuple[InProcessTeam, int, int, int]:
    """Run the demo in process until robot 0's goals are done; (team, ticks, disconnected ticks, false edges)."""
    cfg = load_config(DEMO, list(overrides))
    team = InProcessTeam(cfg, load_world(cfg), seed=cfg.run.seed)
    disconnected = false_edges = 0
    for tick in range(ticks):
        entry = team.step()
        disconnected += not entry.obs.truth.connected
        for tel in entry.telemetry:
            false_edges += sum(1 for j, b in tel.beta.items() if b > 0 and not entry.obs.truth.los[tel.robot_id, j])
        if not team.nodes[0].goals:
            return team, tick + 1, disconnected, false_edges
    return team, ticks, disconnected, false_edges


def test_the_team_rounds_every_corner_with_true_los_kept_and_no_collision():
    team, ticks, disconnected, false_edges = run()
    leader = team.nodes[0]
    assert leader.goals_reached == 5 and not leader.goals
    assert disconnected == 0 and false_edges == 0
    assert team.sim.counters.collisions == 0
    # Leader alone at the same speed over the same route: ~103 m at 0.8 m/s, ~130 s.
    assert ticks * 0.1 <= 2 * 130.0
    # The followers really followed: each ended within 6 m of the last goal.
    end = np.array([5.5, 52.5])
    assert all(np.linalg.norm(team.sim.positions[i] - end) < 6.0 for i in range(4))


def test_the_printed_controller_stalls_on_the_same_route():
    """The ablation that motivates the realm controller (../shared/paper/README.md)."""
    team, _, disconnected, _ = run('agent.controller="paper"', "agent.nav_speed_mps=0.5", ticks=600)
    assert team.nodes[0].goals_reached <= 2
    assert disconnected == 0


MAPS = Path(__file__).resolve().parents[3] / "shared" / "maps"
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def run_route(name: str, ticks: int, *overrides: str) -> tuple[InProcessTeam, int, int]:
    path = CONFIGS / name
    cfg = load_config(path, list(overrides))
    team = InProcessTeam(cfg, load_world(cfg, path.parent), seed=cfg.run.seed)
    disconnected = 0
    for tick in range(ticks):
        entry = team.step()
        disconnected += not entry.obs.truth.connected
        if not team.nodes[0].goals:
            return team, tick + 1, disconnected
    return team, ticks, disconnected


@pytest.mark.skipif(not MAPS.is_dir(), reason="../shared/maps is not next to the repository")
@pytest.mark.parametrize(("config", "goals"), [("house_route.toml", 4), ("maze_route.toml", 12)])
def test_the_team_rounds_the_corners_of_real_maps(config, goals):
    team, ticks, disconnected = run_route(config, 1500)
    assert team.nodes[0].goals_reached == goals and not team.nodes[0].goals
    assert disconnected == 0 and team.sim.counters.collisions == 0
    _, alone, _ = run_route(config, 1500, "robots.count=1")
    assert ticks <= 2 * alone
