import numpy as np
import pytest
from scipy.spatial import ConvexHull

from realm_swarm.visibility import hull2d
from realm_swarm.visibility.hull2d import ORIGIN, star_hull_2d


def _random_star(rng, n, spread, gap=None):
    angles = np.sort(rng.uniform(-np.pi, np.pi, n))
    if gap is not None:
        angles = np.sort(rng.uniform(-np.pi, -np.pi + 2 * np.pi - gap, n))
    radii = 300 - rng.uniform(0, spread, n)
    return np.column_stack((radii * np.cos(angles), radii * np.sin(angles))), angles


def _qhull_vertices(points):
    hull = ConvexHull(np.vstack((points, np.zeros((1, 2)))))
    return {int(v) if v < points.shape[0] else ORIGIN for v in hull.vertices}


@pytest.mark.parametrize("seed", range(40))
def test_star_hull_matches_qhull_on_random_flipped_sets(seed):
    rng = np.random.default_rng(seed)
    gap = 3.5 if seed % 4 == 0 else None  # every fourth case puts the viewpoint on the hull
    pts, ang = _random_star(rng, int(rng.integers(5, 800)), spread=float(rng.uniform(0.5, 60)), gap=gap)
    ours = star_hull_2d(pts, ang)
    assert set(ours.tolist()) == _qhull_vertices(pts)
    verts = np.vstack((pts, np.zeros((1, 2))))[ours]
    edges = np.roll(verts, -1, axis=0) - verts
    turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    assert np.all(turns > 0), "hull must come out counter-clockwise and strictly convex"


def test_star_hull_qhull_fallback_gives_same_hull(monkeypatch):
    rng = np.random.default_rng(5)
    pts, ang = _random_star(rng, 500, spread=40.0)
    expected = star_hull_2d(pts, ang)
    monkeypatch.setattr(hull2d, "MAX_PASSES", 1)
    fallback = star_hull_2d(pts, ang)
    assert fallback.tolist() == expected.tolist()


@pytest.mark.parametrize("seed", range(12))
def test_star_hull_matches_qhull_on_flipped_cluttered_scans(seed):
    # Pillar shadows leave long locally-convex hidden chains: the tangent step's case.
    from realm_swarm import synthetic
    from realm_swarm.visibility.augment import scan_polar

    rng = np.random.default_rng(seed)
    scene = synthetic.random_scene(rng, half_size=12.0, pillars=8)
    ranges, angles = synthetic.scan(scene, rng.uniform(-1, 1, 2), 1440 if seed % 2 else 360, 30.0)
    ang, rho = scan_polar(ranges, angles, 30.0)
    flipped = np.column_stack(((300 - rho) * np.cos(ang), (300 - rho) * np.sin(ang)))
    assert set(star_hull_2d(flipped, ang).tolist()) == _qhull_vertices(flipped)
