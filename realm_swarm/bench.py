"""``realm bench``: the math core's speed, each against its baseline in the same run.

Timings are medians over repeats of ``perf_counter`` loops; machines here are noisy,
so compare the ratio columns, which are measured side by side.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from scipy.spatial import ConvexHull

from realm_swarm import synthetic
from realm_swarm.connectivity import connectivity_velocity, lambda2_gradient
from realm_swarm.edges import EdgeParams, Neighbour, edge_row
from realm_swarm.frames import rot2
from realm_swarm.visibility import VisibleRegion, spherical_flip

FLIP_RADIUS = 150.0
MAX_RANGE = 30.0


def _time_us(fn: Callable[[], object], min_total_s: float = 0.2, repeats: int = 5) -> float:
    """Median time per call [us] over ``repeats`` loops of at least ``min_total_s`` each."""
    fn()
    n = 1
    while True:
        start = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - start > min_total_s / repeats:
            break
        n *= 2
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append((time.perf_counter() - start) / n * 1e6)
    return float(np.median(samples))


def _scan_case(beams: int, pillars: int, rng: np.random.Generator) -> tuple[list[str], list[float]]:
    scene = synthetic.random_scene(rng, half_size=12.0, pillars=pillars)
    ranges, angles = synthetic.scan(scene, np.zeros(2), beams, MAX_RANGE)
    ours = _time_us(lambda: VisibleRegion.from_scan(ranges, angles, MAX_RANGE, FLIP_RADIUS))
    pts = np.column_stack((ranges * np.cos(angles), ranges * np.sin(angles)))
    flipped = np.vstack((spherical_flip(pts, FLIP_RADIUS), np.zeros((1, 2))))
    qhull = _time_us(lambda: ConvexHull(flipped))
    where = f"{pillars} pillars" if pillars else "bare room"
    return [f"region, {beams}-beam scan, {where}", "scipy ConvexHull on the flipped points"], [ours, qhull]


def run(print_fn: Callable[[str], None] = print) -> dict[str, float]:
    """Run every benchmark, print a table, return the numbers [us]."""
    rng = np.random.default_rng(7)
    rows: list[tuple[str, float, str, float | None, str]] = []
    results: dict[str, float] = {}

    for beams, pillars, target in ((360, 0, "<= 100 us, >= 2x"), (360, 8, "<= 100 us, >= 2x"), (1440, 8, "")):
        (name, base_name), (ours, qhull) = _scan_case(beams, pillars, rng)
        rows.append((name, ours, base_name, qhull, target))
        results[f"region_{beams}_{pillars}_us"], results[f"qhull_{beams}_{pillars}_us"] = ours, qhull

    boxes = np.array([[[2.0, -1.0, -1.5], [3.0, 1.0, 1.0]], [[-4.0, 2.0, -1.5], [-3.0, 3.5, 0.5]]])
    cloud, _ = synthetic.box_room_cloud(rng, 30_000, np.array([8.0, 6.0, 1.5]), boxes, MAX_RANGE)
    ours3 = _time_us(lambda: VisibleRegion.from_points(cloud, MAX_RANGE, FLIP_RADIUS), min_total_s=1.0)
    flipped3 = np.vstack((spherical_flip(cloud, FLIP_RADIUS), np.zeros((1, 3))))
    qhull3 = _time_us(lambda: ConvexHull(flipped3), min_total_s=1.0)
    rows.append(("region from 30k-point 3D cloud", ours3, "scipy ConvexHull on the flipped cloud", qhull3, ""))
    results["region_cloud30k_us"], results["qhull_cloud30k_us"] = ours3, qhull3

    scene = synthetic.random_scene(rng, half_size=12.0, pillars=8)
    ranges, angles = synthetic.scan(scene, np.zeros(2), 360, MAX_RANGE)
    region = VisibleRegion.from_scan(ranges, angles, MAX_RANGE, FLIP_RADIUS)
    queries = [np.array([np.cos(t), np.sin(t)]) * 2.0 for t in rng.uniform(-np.pi, np.pi, 64)]
    counter = iter(range(10**12))
    los = _time_us(lambda: region.los_distance(queries[next(counter) % 64]))
    batch = np.array(queries)
    los_batch = _time_us(lambda: region.los_distance(batch)) / batch.shape[0]
    rows.append(("los_distance + gradient, one query", los, "batched path, per query (64)", los_batch, "<= 20 us"))
    results["los_distance_us"], results["los_distance_batched_us"] = los, los_batch

    params = EdgeParams()
    nb_positions = [np.array([np.cos(t), np.sin(t)]) * 3.0 for t in np.linspace(0, 2 * np.pi, 6, endpoint=False)]
    neighbours = []
    for k, p in enumerate(nb_positions):
        r_k, a_k = synthetic.scan(scene, p, 360, MAX_RANGE)
        reg_k = VisibleRegion.from_scan(r_k, a_k, MAX_RANGE, FLIP_RADIUS)
        neighbours.append(Neighbour(p, rot2(0.0), reg_k, 1.0 - 0.01 * k))
    v2 = np.linspace(-0.5, 0.5, 7)
    rot = rot2(0.0)
    origin = np.zeros(2)
    obstacle = np.array([0.0, 2.5])

    def velocity() -> object:
        row = edge_row(origin, rot, region, neighbours, params, obstacle)
        grad = lambda2_gradient(row.gradient, v2[0], v2[1:])
        return connectivity_velocity(grad, 0.8, 0.05)

    cv = _time_us(velocity)
    rows.append(("connectivity velocity, 6 neighbours", cv, "", None, "<= 500 us"))
    results["connectivity_velocity_us"] = cv

    print_fn(f"{'benchmark':<40} {'ours [us]':>10}  {'baseline':<40} {'base [us]':>10} {'ratio':>7}  target")
    print_fn("(ratio = baseline / ours; > 1 means ours is faster)")
    for name, ours, base_name, base, target in rows:
        base_s = f"{base:10.1f}" if base is not None else " " * 10
        ratio = f"{base / ours:6.2f}x" if base is not None else " " * 7
        print_fn(f"{name:<40} {ours:10.1f}  {base_name:<40} {base_s} {ratio}  {target}")
    return results
