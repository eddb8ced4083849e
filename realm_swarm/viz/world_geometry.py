"""The true world drawn once, statically, from the scenario config (what the sim loads too)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from realm_swarm.config import Config
from realm_swarm.viz.logger import SwarmLogger

if TYPE_CHECKING:
    from sim_server.world import World


def log_world(logger: SwarmLogger, cfg: Config, base: Path | None) -> World:
    """Draw ``cfg``'s world (file paths relative to ``base``); returns it (its bounds size the team map)."""
    from sim_server.sim import load_world
    from sim_server.world import GridWorld, PolygonWorld

    world = load_world(cfg, base).world
    if isinstance(world, PolygonWorld):
        logger.log_obstacles([p.vertices for p in world.obstacles], world.bounds)
    elif isinstance(world, GridWorld):
        logger.log_grid(world.obstacle, world.resolution_m, world.origin_xy)
    return world
