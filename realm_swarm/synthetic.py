"""Procedural scenes for tests and benchmarks: walls and round pillars, cast exactly.

This is not the simulator's lidar (that lives in ``sim_server``); it gives the math
core realistic scans and clouds with a known ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from realm_swarm.arraytypes import FloatArray, Points, Vector


@dataclass(frozen=True)
class Scene2D:
    """Line-segment walls (W, 2, 2) [m; world] and circular pillars (P, 3): x, y, radius [m]."""

    walls: FloatArray
    pillars: FloatArray


def random_scene(rng: np.random.Generator, half_size: float = 10.0, pillars: int = 6) -> Scene2D:
    """A square room of side 2 * ``half_size`` with ``pillars`` random pillars clear of the origin."""
    h = half_size
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    walls = np.stack((corners, np.roll(corners, -1, axis=0)), axis=1)
    placed: list[list[float]] = []
    while len(placed) < pillars:
        x, y = rng.uniform(-0.8 * h, 0.8 * h, size=2)
        radius = rng.uniform(0.3, 1.2)
        if np.hypot(x, y) > radius + 1.0:
            placed.append([x, y, radius])
    return Scene2D(walls, np.array(placed).reshape(-1, 3))


def cast_rays(scene: Scene2D, origin: Vector, directions: Points, max_range: float) -> FloatArray:
    """Range (R,) [m] along each unit direction (R, 2) to the first hit; ``max_range`` if none."""
    best = np.full(directions.shape[0], np.inf)
    if scene.walls.shape[0]:
        a = scene.walls[:, 0] - origin  # (W, 2)
        e = scene.walls[:, 1] - scene.walls[:, 0]
        # Solve origin + t d = a + s e for t >= 0, s in [0, 1] (2D cross products).
        denom = directions[:, None, 0] * e[None, :, 1] - directions[:, None, 1] * e[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (a[None, :, 0] * e[None, :, 1] - a[None, :, 1] * e[None, :, 0]) / denom
            s = (a[None, :, 0] * directions[:, None, 1] - a[None, :, 1] * directions[:, None, 0]) / denom
        ok = (denom != 0) & (t > 0) & (s >= 0) & (s <= 1)
        best = np.minimum(best, np.where(ok, t, np.inf).min(axis=1))
    if scene.pillars.shape[0]:
        c = scene.pillars[:, :2] - origin
        rad = scene.pillars[:, 2]
        proj = directions @ c.T  # (R, P)
        disc = proj**2 - (np.einsum("ij,ij->i", c, c) - rad**2)[None, :]
        root = np.sqrt(np.maximum(disc, 0.0))
        near = proj - root
        far = proj + root
        t = np.where(near > 0, near, far)
        ok = (disc >= 0) & (t > 0)
        best = np.minimum(best, np.where(ok, t, np.inf).min(axis=1))
    result: FloatArray = np.minimum(best, max_range)
    return result


def segment_clear(scene: Scene2D, a: Vector, b: Vector) -> bool:
    """True when the segment a-b touches no wall and no pillar (exact)."""
    d = b - a
    length = float(np.linalg.norm(d))
    if length == 0.0:
        return True
    hit = cast_rays(scene, a, (d / length)[None, :], length + 1.0)[0]
    return bool(hit > length)


def scan(scene: Scene2D, origin: Vector, beams: int, max_range: float) -> tuple[FloatArray, FloatArray]:
    """A 360 degree planar scan: (ranges (beams,) [m], angles (beams,) [rad] in [-pi, pi))."""
    angles: FloatArray = np.arange(beams, dtype=np.float64) * (2.0 * np.pi / beams) - np.pi
    dirs = np.column_stack((np.cos(angles), np.sin(angles)))
    return cast_rays(scene, origin, dirs, max_range), angles


def box_room_cloud(
    rng: np.random.Generator, count: int, half_size: Vector, boxes: FloatArray, max_range: float
) -> tuple[Points, FloatArray]:
    """Cloud (count, 3) [m; sensor frame] from random rays in an axis-aligned room with boxes.

    The sensor sits at the origin inside the room (extent +-``half_size``); ``boxes``
    (B, 2, 3) hold min/max corners. Returns the points and, for reference, their ranges.
    """
    dirs = rng.normal(size=(count, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ranges = ray_box_room(dirs, np.asarray(half_size, dtype=np.float64), boxes, max_range)
    return dirs * ranges[:, None], ranges


def ray_box_room(dirs: Points, half_size: Vector, boxes: FloatArray, max_range: float) -> FloatArray:
    """Range (R,) from the origin along unit ``dirs`` (R, 3) to the room walls or a box."""
    with np.errstate(divide="ignore", invalid="ignore"):
        exits = np.where(dirs != 0, half_size / np.abs(dirs), np.inf)
        best = exits.min(axis=1)
        for lo, hi in boxes:
            t1 = lo / dirs
            t2 = hi / dirs
            t_near = np.nanmax(np.minimum(t1, t2), axis=1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (t_far >= t_near) & (t_far > 0)
            best = np.where(hit & (t_near > 0), np.minimum(best, t_near), best)
    result: FloatArray = np.minimum(best, max_range)
    return result
