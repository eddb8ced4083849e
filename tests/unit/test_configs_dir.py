"""Every scenario under configs/ loads strictly and builds a simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from realm_swarm.config import load_config
from sim_server.sim import Simulator, load_world

CONFIGS = sorted((Path(__file__).resolve().parents[2] / "configs").glob("*.toml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_scenario_config_loads_and_builds_a_simulator(path):
    cfg = load_config(path)
    if cfg.world.map and not (path.parent / cfg.world.map).exists():
        pytest.skip(f"{path.name}: map {cfg.world.map} not present (the shared maps live outside the project)")
    world = load_world(cfg, path.parent)
    sim = Simulator(cfg, world, np.random.default_rng(cfg.run.seed))
    obs = sim.sense()
    assert obs.truth.connected
    assert obs.scans.ranges_m.shape == (cfg.robots.count, cfg.lidar.beams)


def test_configs_dir_is_not_empty():
    assert len(CONFIGS) >= 5
