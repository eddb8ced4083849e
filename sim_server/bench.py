"""Simulator benchmark: one tick (scans for all robots + truth + coverage) vs a per-ray reference.

The reference casts each beam on its own (a Python cell walk on grids, one ray against
all segments on polygons) and tests each pair on its own, so the ratio shows what the
vectorised kernels buy. Both run in the same process, side by side.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

from realm_swarm.config import load_config
from sim_server import polygons
from sim_server.gridcast import cast_grid, cast_grid_reference
from sim_server.sim import Simulator, load_world
from sim_server.world import GridWorld, PolygonWorld

WILLOW = Path(__file__).resolve().parents[2] / "shared" / "maps" / "willow_garage" / "willow-full-0.05.yaml"
TARGET_MS = 10.0


def _reference_tick(sim: Simulator) -> None:
    world, spec = sim.world, sim.lidar
    for p, yaw in zip(sim.positions, sim.yaws, strict=True):
        for a in spec.angles:
            d = np.array([np.cos(yaw + a), np.sin(yaw + a)])
            if isinstance(world, GridWorld):
                cast_grid_reference(world.index, p, d, spec.max_range_m)
            elif isinstance(world, PolygonWorld):
                seg_a, seg_b = world.segments
                polygons.cast_segments(p, d[None, :], spec.max_range_m, seg_a, seg_b)
    n = sim.positions.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            world.segment_clear(sim.positions[i : i + 1], sim.positions[j : j + 1])


def _median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1e3)
    return float(np.median(samples))


def run(print_fn: Callable[[str], None] = print, reference: bool = True) -> dict[str, float]:
    """Print the tick-time table; returns {case: ms}."""
    worlds: list[tuple[str, list[str]]] = [("office (built-in polygons)", ['world.builtin="office"'])]
    if WILLOW.exists():
        worlds.append(("Willow Garage map, 0.05 m", [f'world.map="{WILLOW}"']))
    else:
        print_fn(f"(skipping the Willow Garage map: {WILLOW} not found)")
    head = "sim tick: scans + truth + coverage"
    print_fn(f"{head:<44} {'robots':>6} {'ours [ms]':>10} {'ref [ms]':>10} {'ratio':>7}  target")
    results: dict[str, float] = {}
    for label, overrides in worlds:
        for count in (4, 16, 32):
            cfg = load_config(None, [*overrides, f"robots.count={count}", "lidar.beams=360"])
            sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
            ours = _median_ms(sim.sense, repeats=15)
            ref = _median_ms(partial(_reference_tick, sim), repeats=1) if reference else float("nan")
            verdict = "met" if ours <= TARGET_MS else "MISSED"
            target = f"<= {TARGET_MS:.0f} ms: {verdict}" if count == 16 else ""
            ratio = ref / ours if reference else float("nan")
            print_fn(f"{label:<44} {count:>6} {ours:10.2f} {ref:10.1f} {ratio:6.1f}x  {target}")
            results[f"{label}/{count}"] = ours
    if WILLOW.exists():
        cfg = load_config(None, [f'world.map="{WILLOW}"', "robots.count=16"])
        sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
        world = sim.world
        assert isinstance(world, GridWorld)
        angles = sim.lidar.angles
        dirs = np.tile(np.stack((np.cos(angles), np.sin(angles)), axis=-1), (16, 1))
        origins = np.repeat(sim.positions, angles.size, axis=0)
        caps = np.full(origins.shape[0], cfg.lidar.max_range_m)
        compiled = _median_ms(partial(world.cast, sim.positions, dirs.reshape(16, -1, 2), cfg.lidar.max_range_m), 15)
        vectorised = _median_ms(partial(cast_grid, world.index, origins, dirs, caps), 15)
        print_fn(f"{'Willow, 16 x 360 rays only: compiled walk':<44} {'':>6} {compiled:10.2f} {vectorised:10.1f} "
                 f"{vectorised / compiled:6.1f}x  (ref = vectorised numpy caster)")
    return results
