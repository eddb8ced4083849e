import numpy as np

from realm_swarm import synthetic


def _slow_cast(scene, origin, direction, max_range):
    """Loop reference: nearest hit over every wall and pillar, one ray at a time."""
    best = max_range
    for a, b in scene.walls:
        e = b - a
        den = direction[0] * e[1] - direction[1] * e[0]
        if den == 0:
            continue
        rel = a - origin
        t = (rel[0] * e[1] - rel[1] * e[0]) / den
        s = (rel[0] * direction[1] - rel[1] * direction[0]) / den
        if t > 0 and 0 <= s <= 1:
            best = min(best, t)
    for cx, cy, rad in scene.pillars:
        c = np.array([cx, cy]) - origin
        proj = direction @ c
        disc = proj**2 - (c @ c - rad**2)
        if disc < 0:
            continue
        for t in (proj - np.sqrt(disc), proj + np.sqrt(disc)):
            if t > 0:
                best = min(best, t)
                break
    return best


def test_vectorised_ray_cast_matches_loop_reference():
    rng = np.random.default_rng(0)
    for _ in range(5):
        scene = synthetic.random_scene(rng, 10.0, 6)
        origin = rng.uniform(-2, 2, 2)
        angles = rng.uniform(-np.pi, np.pi, 200)
        dirs = np.column_stack((np.cos(angles), np.sin(angles)))
        fast = synthetic.cast_rays(scene, origin, dirs, 30.0)
        slow = np.array([_slow_cast(scene, origin, d, 30.0) for d in dirs])
        np.testing.assert_allclose(fast, slow, rtol=1e-12)


def test_box_room_ranges_hit_walls_and_boxes():
    dirs = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    boxes = np.array([[[2.0, -1.0, -1.0], [3.0, 1.0, 1.0]]])
    ranges = synthetic.ray_box_room(dirs, np.array([8.0, 6.0, 2.0]), boxes, 30.0)
    np.testing.assert_allclose(ranges, [2.0, 6.0, 2.0])
