"""Ray casting, segment LoS and clearance against slow references and shapely."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point
from shapely.geometry import Polygon as ShapelyPolygon

from sim_server import polygons, polygons_jit
from sim_server.builtin_worlds import BUILTIN, OFFICE_ROUTE, builtin_world
from sim_server.gridcast import cast_grid_reference
from sim_server.world import GridWorld, Polygon, PolygonWorld, rectangle


def random_polygon_world(rng: np.random.Generator, boxes: int = 25, size: float = 20.0) -> PolygonWorld:
    obstacles: list[Polygon] = []
    for _ in range(boxes):
        x, y = rng.uniform(0.5, size - 2.5, 2)
        if rng.random() < 0.5:
            obstacles.append(rectangle(x, y, x + rng.uniform(0.1, 2.0), y + rng.uniform(0.1, 2.0)))
        else:
            k = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = rng.uniform(0.2, 1.0, k)
            obstacles.append(Polygon(np.column_stack((x + 1 + rad * np.cos(ang), y + 1 + rad * np.sin(ang)))))
    return PolygonWorld("random", (0.0, 0.0, size, size), obstacles)


def free_points(world, rng: np.random.Generator, count: int) -> np.ndarray:
    out = []
    x0, y0, x1, y1 = world.bounds
    while len(out) < count:
        p = rng.uniform([x0, y0], [x1, y1])
        if world.free_mask(p[None, :])[0] and world.clearance(p[None, :])[0] > 1e-3:
            out.append(p)
    return np.array(out)


def shapely_obstacles(world: PolygonWorld):
    x0, y0, x1, y1 = world.bounds
    outside = shapely.box(x0 - 100, y0 - 100, x1 + 100, y1 + 100).difference(shapely.box(x0, y0, x1, y1))
    return shapely.unary_union([ShapelyPolygon(p.vertices) for p in world.obstacles] + [outside])


def test_polygon_cast_matches_shapely_and_a_per_ray_loop():
    rng = np.random.default_rng(3)
    world = random_polygon_world(rng)
    geometry = shapely_obstacles(world)
    seg_a, seg_b = world.segments
    origins = free_points(world, rng, 6)
    angles = rng.uniform(-np.pi, np.pi, (6, 60))
    dirs = np.stack((np.cos(angles), np.sin(angles)), axis=-1)
    got = world.cast(origins, dirs, 8.0)
    for i, o in enumerate(origins):
        for b in range(60):
            ray = LineString([o, o + 8.0 * dirs[i, b]])
            hit = ray.intersection(geometry.boundary)
            expect = 8.0 if hit.is_empty else min(o_dist for o_dist in [Point(o).distance(hit)])
            assert got[i, b] == pytest.approx(expect, abs=1e-9)
            loop = 8.0
            for a, e in zip(seg_a, seg_b, strict=True):
                t = _ray_segment(o, dirs[i, b], a, e)
                if t is not None:
                    loop = min(loop, t)
            assert got[i, b] == pytest.approx(loop, abs=1e-9)


def _ray_segment(o, d, a, b):
    e = b - a
    den = d[0] * e[1] - d[1] * e[0]
    if den == 0:
        return None
    w = a - o
    t = (w[0] * e[1] - w[1] * e[0]) / den
    s = (w[0] * d[1] - w[1] * d[0]) / den
    return t if t >= 0 and 0 <= s <= 1 else None


def test_polygon_segment_clear_and_clearance_match_shapely():
    rng = np.random.default_rng(4)
    world = random_polygon_world(rng)
    geometry = shapely_obstacles(world)
    p = free_points(world, rng, 300)
    q = free_points(world, rng, 300)
    got = world.segment_clear(p, q)
    expect = np.array([not LineString([a, b]).intersects(geometry) for a, b in zip(p, q, strict=True)])
    assert got.sum() > 20 and (~got).sum() > 20  # both outcomes exercised
    np.testing.assert_array_equal(got, expect)
    clear = world.clearance(p)
    np.testing.assert_allclose(clear, [geometry.distance(Point(a)) for a in p], atol=1e-9)


def test_polygon_inside_obstacle_is_not_free_and_casts_zero():
    world = PolygonWorld("box", (0, 0, 10, 10), [rectangle(4, 4, 6, 6)])
    inside = np.array([[5.0, 5.0]])
    assert not world.free_mask(inside)[0]
    assert world.clearance(inside)[0] == 0.0
    assert world.cast(inside, np.array([[[1.0, 0.0]]]), 5.0)[0, 0] == 0.0
    assert not world.free_mask(np.array([[-1.0, 5.0]]))[0]  # outside the bounds


def test_ray_through_a_shared_vertex_does_not_slip_between_polygons():
    # Two squares touching at the corner (5, 5); the diagonal ray from (2, 8) to (8, 2) passes it.
    world = PolygonWorld("touch", (0, 0, 10, 10), [rectangle(3, 3, 5, 5), rectangle(5, 5, 7, 7)])
    o = np.array([[2.0, 8.0]])
    d = np.array([[[1.0, -1.0]]]) / np.sqrt(2)
    assert world.cast(o, d, 20.0)[0, 0] == pytest.approx(np.hypot(3, 3), abs=1e-9)
    assert not world.segment_clear(o, np.array([[8.0, 2.0]]))[0]


def test_segments_blocked_counts_collinear_overlap_and_touching():
    a = np.array([[0.0, 0.0]])
    b = np.array([[2.0, 0.0]])
    p = np.array([[1.0, 0.0], [3.0, 0.0], [2.0, -1.0], [0.5, 1.0]])
    q = np.array([[5.0, 0.0], [5.0, 0.0], [2.0, 1.0], [1.5, 1.0]])
    np.testing.assert_array_equal(polygons.segments_blocked(p, q, a, b), [True, False, True, False])


# ---- grids -------------------------------------------------------------------------------------


def box_entry(o, d, lo, hi):
    """Liang-Barsky: entry parameter of ray o + t d into the closed box [lo, hi], or None."""
    t0, t1 = 0.0, np.inf
    for k in range(2):
        if d[k] == 0:
            if not lo[k] <= o[k] <= hi[k]:
                return None
            continue
        a, b = (lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    return t0 if t0 <= t1 else None


def grid_reference_by_boxes(world: GridWorld, o, d, max_range):
    """First obstacle square the ray touches (closed squares, outside the image is obstacle)."""
    res = world.resolution_m
    ox, oy = world.origin_xy
    _h, _w = world.obstacle.shape
    padded = np.pad(world.obstacle, 1, constant_values=True)
    best = max_range
    rows, cols = np.nonzero(padded)
    lo = np.column_stack((ox + (cols - 1) * res, oy + (rows - 1) * res))
    end = o + d * max_range
    near = (lo[:, 0] <= max(o[0], end[0]) + res) & (lo[:, 0] + res >= min(o[0], end[0]) - res)
    near &= (lo[:, 1] <= max(o[1], end[1]) + res) & (lo[:, 1] + res >= min(o[1], end[1]) - res)
    for cell in lo[near]:
        t = box_entry(o, d, cell, cell + res)
        if t is not None:
            best = min(best, t)
    return best


@pytest.fixture(scope="module")
def clutter_grid() -> GridWorld:
    rng = np.random.default_rng(11)
    occ = rng.random((160, 200)) < 0.03
    occ[40:42, 20:180] = True
    occ[60:140, 100] = True
    return GridWorld("clutter", occ, 0.05, (-3.0, 2.0))


def test_grid_cast_matches_box_reference_and_cell_walk(clutter_grid):
    rng = np.random.default_rng(5)
    origins = free_points(clutter_grid, rng, 5)
    angles = rng.uniform(-np.pi, np.pi, (5, 40))
    dirs = np.stack((np.cos(angles), np.sin(angles)), axis=-1)
    got = clutter_grid.cast(origins, dirs, 6.0)
    res = clutter_grid.resolution_m
    for i in range(5):
        for b in range(40):
            walk = cast_grid_reference(clutter_grid.index, origins[i], dirs[i, b], 6.0)
            boxes = grid_reference_by_boxes(clutter_grid, origins[i], dirs[i, b], 6.0)
            assert abs(got[i, b] - walk) <= 1e-9
            assert abs(got[i, b] - boxes) <= res  # within one cell of the exact squares
            assert abs(got[i, b] - boxes) <= 1e-6  # and in fact exact here


def test_grid_ray_never_slips_through_a_diagonal_gap():
    occ = np.zeros((10, 10), dtype=bool)
    occ[4, 5] = True
    occ[5, 4] = True  # diagonal neighbours: they touch only at the corner (5, 5) in cell units
    world = GridWorld("diag", occ, 1.0, (0.0, 0.0))
    # The diagonal x = y meets both cells only at their shared corner (5, 5).
    o = np.array([[2.0, 2.0]])
    d = np.array([[[1.0, 1.0]]]) / np.sqrt(2)
    hit = world.cast(o, d, 20.0)[0, 0]
    assert hit == pytest.approx(np.hypot(3, 3), abs=1e-9)
    assert not world.segment_clear(o, np.array([[8.0, 8.0]]))[0]
    assert not world.segment_clear(np.array([[8.0, 8.0]]), o)[0]
    # Stopping just short of the corner is clear; the free cells beyond are reachable round it.
    assert world.segment_clear(o, np.array([[4.9, 4.9]]))[0]
    assert world.segment_clear(np.array([[5.5, 5.5]]), np.array([[8.0, 8.0]]))[0]


def test_grid_segment_clear_matches_supercover_box_reference(clutter_grid):
    rng = np.random.default_rng(6)
    p = free_points(clutter_grid, rng, 150)
    q = free_points(clutter_grid, rng, 150)
    got = clutter_grid.segment_clear(p, q)
    expect = []
    for a, b in zip(p, q, strict=True):
        length = float(np.linalg.norm(b - a))
        hit = grid_reference_by_boxes(clutter_grid, a, (b - a) / length, length)
        expect.append(hit >= length)
    assert got.sum() > 10 and (~got).sum() > 10
    np.testing.assert_array_equal(got, expect)


def test_grid_clearance_is_exact_distance_to_squares(clutter_grid):
    rng = np.random.default_rng(7)
    pts = free_points(clutter_grid, rng, 40)
    res = clutter_grid.resolution_m
    ox, oy = clutter_grid.origin_xy
    padded = np.pad(clutter_grid.obstacle, 1, constant_values=True)
    rows, cols = np.nonzero(padded)
    lo = np.column_stack((ox + (cols - 1) * res, oy + (rows - 1) * res))
    for p, c in zip(pts, clutter_grid.clearance(pts), strict=True):
        d = np.maximum(np.maximum(lo - p, p - (lo + res)), 0.0)
        assert c == pytest.approx(np.hypot(d[:, 0], d[:, 1]).min(), abs=1e-9)


# ---- built-in worlds ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "size"), [("two_room", (20, 10)), ("office", (40, 57)), ("large", (87, 69)), ("forest", (40, 40))]
)
def test_builtin_world_sizes_and_anchor_in_free_space(name, size):
    bw = builtin_world(name)
    assert bw.world.size_m == pytest.approx(size)
    anchor = np.array([bw.start_anchor])
    assert bw.world.free_mask(anchor)[0]
    assert bw.world.clearance(anchor)[0] > 0.5


def test_unknown_builtin_world_lists_the_choices():
    with pytest.raises(ValueError, match="office"):
        builtin_world("offfice")


def test_office_route_turns_corners_each_leg_is_clear_but_not_the_shortcut():
    bw = builtin_world("office")
    pts = np.array([bw.start_anchor, *OFFICE_ROUTE])
    legs = bw.world.segment_clear(pts[:-1], pts[1:])
    assert legs.all()
    # Each goal is out of sight from the goal two back: the team must turn a corner.
    assert not bw.world.segment_clear(pts[:-2], pts[2:]).any()


def test_builtin_worlds_free_space_is_one_piece():
    from scipy import ndimage

    for name in BUILTIN:
        world = builtin_world(name).world
        x0, y0, x1, y1 = world.bounds
        xs, ys = np.meshgrid(np.arange(x0 + 0.1, x1, 0.2), np.arange(y0 + 0.1, y1, 0.2))
        pts = np.column_stack((xs.ravel(), ys.ravel()))
        free = ndimage.distance_transform_edt(world.free_mask(pts).reshape(xs.shape)) * 0.2 >= 0.35
        labels, _count = ndimage.label(free)
        sizes = np.bincount(labels.ravel())[1:]
        assert sizes.max() / free.sum() > 0.9, name


def test_repeated_closing_vertex_does_not_block_distant_segments():
    tri = Polygon(np.array([[10.0, 2.0], [14.0, 2.0], [12.0, 6.0], [10.0, 2.0]]))
    assert tri.vertices.shape == (3, 2)
    world = PolygonWorld("tri", (0.0, 0.0, 20.0, 20.0), [tri])
    assert world.segment_clear(np.array([[8.0, 1.0]]), np.array([[11.0, 8.0]]))[0]


def test_degenerate_polygons_are_refused():
    with pytest.raises(ValueError, match="enclosing an area"):
        Polygon(np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]))


def lattice_grid() -> GridWorld:
    occ = np.random.default_rng(2).random((30, 30)) < 0.15
    return GridWorld("lattice", occ, 1.0, (0.0, 0.0))


def test_grid_rays_along_grid_lines_and_through_lattice_points_are_closed_squares():
    world = lattice_grid()
    dirs = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1)], dtype=float)
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    pts = np.array([[x, y] for x in np.arange(1.0, 29.0, 0.5) for y in np.arange(1.0, 29.0, 0.5)])
    got = world.cast(pts, np.broadcast_to(dirs, (pts.shape[0], 8, 2)), 8.0)
    sample = np.random.default_rng(3).choice(pts.shape[0], 250, replace=False)
    for i in sample:
        for b in range(8):
            expect = grid_reference_by_boxes(world, pts[i], dirs[b], 8.0)
            assert got[i, b] == pytest.approx(expect, abs=1e-9), (pts[i], dirs[b])
            assert cast_grid_reference(world.index, pts[i], dirs[b], 8.0) == pytest.approx(expect, abs=1e-9)


def test_grid_segment_clear_does_not_depend_on_direction():
    world = lattice_grid()
    pts = np.array([[x, y] for x in np.arange(1.0, 29.0, 0.5) for y in np.arange(1.0, 29.0, 0.5)])
    pts = pts[world.free_mask(pts)]
    rng = np.random.default_rng(4)
    i, j = rng.integers(0, len(pts), 20000), rng.integers(0, len(pts), 20000)
    np.testing.assert_array_equal(world.segment_clear(pts[i], pts[j]), world.segment_clear(pts[j], pts[i]))


def test_zero_length_segments_are_clear_in_free_space_without_warnings():
    import warnings

    world = lattice_grid()
    grid = np.array([[x + 0.25, y + 0.25] for x in range(1, 29) for y in range(1, 29)])
    p = grid[world.free_mask(grid)][:5]
    assert len(p) == 5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert world.segment_clear(p, p).all()


def test_compiled_and_vectorised_grid_casters_agree(clutter_grid):
    from sim_server.gridcast import cast_grid

    rng = np.random.default_rng(8)
    origins = free_points(clutter_grid, rng, 8)
    angles = rng.uniform(-np.pi, np.pi, (8, 90))
    dirs = np.stack((np.cos(angles), np.sin(angles)), axis=-1)
    compiled = clutter_grid.cast(origins, dirs, 6.0)
    vectorised = cast_grid(clutter_grid.index, np.repeat(origins, 90, axis=0), dirs.reshape(-1, 2), np.full(720, 6.0))
    np.testing.assert_allclose(compiled.reshape(-1), vectorised, atol=1e-9)


def test_grid_short_free_segments_are_clear_and_free_beams_reach_max_range_exactly():
    """Regression: (cap / res) * res rounding below cap made ~6% of short free moves "blocked"."""
    grid = np.zeros((80, 80), dtype=bool)
    grid[:, 0] = grid[:, -1] = grid[0, :] = grid[-1, :] = True
    world = GridWorld("box", grid, 0.05, (0.0, 0.0))
    rng = np.random.default_rng(3)
    p = rng.uniform(1.0, 3.0, (5000, 2))
    step = rng.uniform(-0.02, 0.02, (5000, 2))
    assert world.segment_clear(p, p + step).all()
    angles = rng.uniform(-np.pi, np.pi, (1, 500))
    dirs = np.stack((np.cos(angles), np.sin(angles)), axis=-1)
    ranges = world.cast(np.array([[2.0, 2.0]]), dirs, 0.7)
    assert np.all(ranges == 0.7)


def test_compiled_polygon_kernels_equal_the_numpy_references():
    from sim_server.lidar import robot_bodies_reference

    rng = np.random.default_rng(11)
    world = random_polygon_world(rng)
    for origin in free_points(world, rng, 20):
        angles = rng.uniform(-np.pi, np.pi, 180)
        dirs = np.column_stack((np.cos(angles), np.sin(angles)))
        ref = polygons.cast_segments(origin, dirs, 8.0, world._seg_a, world._seg_b)
        np.testing.assert_array_equal(polygons_jit.cast_segments(origin, dirs, 8.0, world._seg_a, world._seg_b), ref)
    # Rays through a shared vertex and along an edge (the closed-set rules).
    square_a = np.array([[1.0, -1.0], [1.0, 1.0]])
    square_b = np.array([[1.0, 1.0], [3.0, 1.0]])
    dirs = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]) / np.array([[np.sqrt(2)], [1.0], [1.0]])
    np.testing.assert_array_equal(polygons_jit.cast_segments(np.zeros(2), dirs, 5.0, square_a, square_b),
                                  polygons.cast_segments(np.zeros(2), dirs, 5.0, square_a, square_b))
    positions = rng.uniform(0, 6, (9, 2))
    angles = rng.uniform(-np.pi, np.pi, (9, 120))
    beams = np.stack((np.cos(angles), np.sin(angles)), axis=-1)
    np.testing.assert_allclose(polygons_jit.robot_bodies(positions, beams, 0.3),
                               robot_bodies_reference(positions, beams, 0.3), rtol=1e-12)
    assert np.isinf(polygons_jit.robot_bodies(positions[:1], beams[:1], 0.3)).all()


def test_the_compiled_segment_culling_keeps_what_the_numpy_distances_keep():
    rng = np.random.default_rng(5)
    a = rng.uniform(-20, 20, (400, 2))
    b = a + rng.uniform(-3, 3, (400, 2))
    b[:5] = a[:5]  # degenerate segments (points)
    for origin in rng.uniform(-20, 20, (20, 2)):
        ref = polygons.point_segment_distance_each(origin, a, b) <= 10.0
        assert np.array_equal(polygons_jit.near_segments(origin, a, b, 10.0), ref)
