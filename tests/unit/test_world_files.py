"""Polygon worlds in TOML and ROS maps as simulator worlds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from realm_swarm.config import load_config
from sim_server.mapfile import MapError
from sim_server.sim import Simulator, load_world
from sim_server.world import GridWorld
from sim_server.world_files import WorldFileError, load_map_world, load_polygon_toml

SHARED_MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "maps"
MAPS = {
    "willow": "willow_garage/willow-full-0.05.yaml",
    "house": "aws_small_house/map.yaml",
    "depot": "nav2_depot/depot_strict.yaml",
    "maze": "movingai_maze_128_10/maze-128-128-10.yaml",
}


def shared_map(name: str) -> Path:
    path = SHARED_MAPS / MAPS[name]
    if not path.exists():
        pytest.skip(f"shared map {path} not present (the maps live outside the project)")
    return path


def test_polygon_toml_world_loads(tmp_path):
    f = tmp_path / "w.toml"
    f.write_text(
        'name = "yard"\nbounds = [0, 0, 12, 8]\nstart = [1, 1]\n'
        "[[obstacle]]\nrect = [5, 0, 6, 6]\n[[obstacle]]\npolygon = [[8, 2], [10, 2], [9, 4]]\n"
    )
    bw = load_polygon_toml(f)
    assert bw.world.name == "yard" and bw.start_anchor == (1.0, 1.0)
    assert not bw.world.free_mask(np.array([[5.5, 3.0], [9.0, 2.5]])).any()
    assert bw.world.free_mask(np.array([[5.5, 7.0]]))[0]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("bounds = [0, 0, 5]\n", "bounds must be a list of 4"),
        ("bounds = [0, 0, 5, 5]\ncolour = 1\n", "unknown key"),
        ("bounds = [0, 0, 5, 5]\n[[obstacle]]\nrect = [1, 1, 1, 2]\n", "zero area"),
        ("bounds = [0, 0, 5, 5]\n[[obstacle]]\ncircle = [1, 1, 1]\n", "exactly one of 'rect' or 'polygon'"),
        ("bounds = [0, 0, 5, 5]\n[[obstacle]]\npolygon = [[1, 1], [2, 2]]\n", "at least 3 vertices"),
        ("bounds = [5, 0, 0, 5]\n", "x_max > x_min"),
        ("bounds = [0, 0, 5, 5\n", "not valid TOML"),
    ],
)
def test_polygon_toml_errors_name_the_problem(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(WorldFileError, match=needle):
        load_polygon_toml(f)


def test_missing_world_and_map_files_are_clear_errors(tmp_path):
    with pytest.raises(WorldFileError, match="cannot read"):
        load_polygon_toml(tmp_path / "nope.toml")
    with pytest.raises(MapError, match=r"nope\.yaml"):
        load_map_world(tmp_path / "nope.yaml")


def test_map_world_outside_and_unknown_are_obstacles(tmp_path):
    img = np.full((20, 30), 254, dtype=np.uint8)
    img[5:8, 5:8] = 205  # unknown
    img[0, :] = 0  # occupied top row
    (tmp_path / "m.pgm").write_bytes(b"P5\n30 20\n255\n" + img.tobytes())
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 0.1\norigin: [1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    bw = load_map_world(tmp_path / "m.yaml")
    world = bw.world
    assert isinstance(world, GridWorld)
    assert world.bounds == pytest.approx((1.0, 2.0, 4.0, 4.0))
    # Image row 5-7 from the top is grid rows 12-14 from the bottom: y in [3.2, 3.5).
    assert not world.free_mask(np.array([[1.65, 3.35]]))[0]
    assert world.free_mask(np.array([[3.0, 2.5]]))[0]
    assert not world.free_mask(np.array([[0.5, 2.5]]))[0]  # outside the image
    # A ray leaving through the open bottom edge stops at the image border.
    r = world.cast(np.array([[3.0, 2.55]]), np.array([[[0.0, -1.0]]]), 10.0)[0, 0]
    assert r == pytest.approx(0.55, abs=1e-9)
    assert world.bounds[3] - 0.1 == pytest.approx(3.9)  # top row occupied: y in [3.9, 4.0)
    assert not world.free_mask(np.array([[3.0, 3.95]]))[0]
    assert bw.world.free_mask(np.array([bw.start_anchor]))[0]


@pytest.mark.parametrize("name", sorted(MAPS))
def test_sim_runs_on_shared_maps_with_auto_starts(name):
    path = shared_map(name)
    cfg = load_config(None, [f'world.map="{path}"', "robots.count=4"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    obs = sim.sense()
    assert obs.truth.connected
    assert 0.0 < obs.coverage < 1.0
    world = sim.world
    assert isinstance(world, GridWorld)
    # Scan end points never leave the image: everything outside it is obstacle.
    angles = sim.lidar.angles
    ends = obs.positions[:, None, :] + obs.scans.ranges_m[..., None] * np.stack(
        (np.cos(angles), np.sin(angles)), axis=-1
    )[None]
    x0, y0, x1, y1 = world.bounds
    assert (ends[..., 0] >= x0 - 1e-9).all() and (ends[..., 0] <= x1 + 1e-9).all()
    assert (ends[..., 1] >= y0 - 1e-9).all() and (ends[..., 1] <= y1 + 1e-9).all()


def test_willow_coverage_ignores_space_sealed_off_from_the_starts():
    path = shared_map("willow")
    cfg = load_config(None, [f'world.map="{path}"', "robots.count=2"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    free_area = float(sim.world.free_mask(_cell_centres(sim)).sum()) * cfg.coverage.cell_m**2
    reachable_area = sim.coverage.total * cfg.coverage.cell_m**2
    assert 0.3 * free_area < reachable_area < free_area


def _cell_centres(sim: Simulator) -> np.ndarray:
    x0, y0, x1, y1 = sim.world.bounds
    c = sim.cfg.coverage.cell_m
    xs, ys = np.meshgrid(np.arange(x0 + c / 2, x1, c), np.arange(y0 + c / 2, y1, c))
    return np.column_stack((xs.ravel(), ys.ravel()))
