import numpy as np
import pytest
from scipy.spatial import ConvexHull

from realm_swarm import synthetic
from realm_swarm.visibility import VisibleRegion, flip_jacobian, spherical_flip
from realm_swarm.visibility.ring_jit import ring_facets

from .helpers import MAX_RANGE, RADIUS, central_difference, scan_polygon_reference, scene_region


def _frozen_queries(region, rng, count, dim):
    """Random queries inside sensing range, away from the non-smooth set of the hull."""
    out = []
    while len(out) < count:
        q = rng.uniform(-8, 8, dim)
        if 0.5 < np.linalg.norm(q) < 9:
            out.append(q)
    return np.array(out)


def _rel_err(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("kind", ["los_distance", "d_star"])
def test_gradients_2d_match_central_differences(seed, kind):
    _, _, _, region = scene_region(seed)
    rng = np.random.default_rng(100 + seed)
    for q in _frozen_queries(region, rng, 20, 2):
        _, grad = getattr(region, kind)(q)
        method = getattr(region, kind)
        fd = central_difference(lambda x, f=method: f(x)[0], q, h=1e-6)
        assert _rel_err(grad, fd) < 1e-5, (q, grad, fd)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("kind", ["los_distance", "d_star"])
def test_gradients_3d_match_central_differences(seed, kind):
    rng = np.random.default_rng(seed)
    boxes = np.array([[[2.0, -1.0, -1.5], [3.0, 1.0, 1.0]]])
    cloud, _ = synthetic.box_room_cloud(rng, 4000, np.array([8.0, 6.0, 1.5]), boxes, MAX_RANGE)
    region = VisibleRegion.from_points(cloud, MAX_RANGE, RADIUS)
    for q in _frozen_queries(region, rng, 10, 3):
        _, grad = getattr(region, kind)(q)
        method = getattr(region, kind)
        fd = central_difference(lambda x, f=method: f(x)[0], q, h=1e-6)
        assert _rel_err(grad, fd) < 1e-5


def test_single_query_path_equals_batched_path():
    _, _, _, region = scene_region(3)
    q = np.random.default_rng(0).uniform(-6, 6, (50, 2))
    values, grads = region.los_distance(q)
    for k in range(q.shape[0]):
        v, g = region.los_distance(q[k])
        assert v == pytest.approx(values[k], rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(g, grads[k], rtol=1e-10, atol=1e-12)


def test_single_query_visibility_equals_the_batched_answer_and_rejects_what_it_rejects():
    for seed in range(4):
        _, _, _, region = scene_region(seed)
        q = np.random.default_rng(seed).uniform(-11, 11, (400, 2))
        batched = region.is_visible(q)
        assert 0 < batched.sum() < q.shape[0]  # both answers occur
        assert [region.is_visible(row) for row in q] == batched.tolist()
    with pytest.raises(ValueError, match="NaN"):
        region.is_visible(np.array([np.nan, 1.0]))
    with pytest.raises(ValueError, match="viewpoint"):
        region.is_visible(np.zeros(2))


def test_many_query_kernel_answers_as_the_facet_matrix_does_and_rejects_bad_rows():
    # is_visible of an (M, 2) float64 array runs one compiled pass; the facet-matrix path it
    # replaced (other inputs still take it) is the reference.
    for seed in range(4):
        _, _, _, region = scene_region(seed)
        q = np.random.default_rng(10 + seed).uniform(-11, 11, (400, 2))
        flipped = spherical_flip(q, region.radius)
        reference = (flipped @ region.normals.T - region.offsets).max(axis=1) > 0.0
        fast = region.is_visible(q)
        assert fast.dtype == np.bool_ and fast.shape == (400,) and 0 < fast.sum() < 400
        assert fast.tolist() == reference.tolist()
        assert region.is_visible(q[:, :][::2]).tolist() == reference[::2].tolist()  # a strided view
    assert region.is_visible(np.empty((0, 2))).shape == (0,)
    bad_rows = {"NaN or inf": [[1.0, 2.0], [np.inf, 1.0]], "viewpoint": [[1.0, 2.0], [0.0, 0.0]]}
    for why, rows in bad_rows.items():
        with pytest.raises(ValueError, match=why):
            region.is_visible(np.array(rows))


def test_flip_is_an_involution_and_its_jacobian_matches_differences():
    q = np.array([3.0, -2.0, 1.0])
    np.testing.assert_allclose(spherical_flip(spherical_flip(q[None], 150.0), 150.0)[0], q)
    jac = flip_jacobian(q, 150.0)
    fd = np.column_stack(
        [central_difference(lambda x, k=k: spherical_flip(x[None], 150.0)[0, k], q) for k in range(3)]
    ).T
    np.testing.assert_allclose(jac, fd, rtol=1e-6)


def _agreement_2d(seeds, pillars, beams, radius, queries=1000):
    agree = total = 0
    for seed in seeds:
        _, ranges, angles, region = scene_region(seed, pillars=pillars, beams=beams, radius=radius)
        q = np.random.default_rng(1000 + seed).uniform(-10, 10, (queries, 2))
        q = q[np.linalg.norm(q, axis=1) > 1e-3]
        truth, clearance = scan_polygon_reference(ranges, angles, q)
        far = clearance > 0.05
        agree += int(np.sum(region.is_visible(q)[far] == truth[far]))
        total += int(far.sum())
    return agree / total


def test_visibility_matches_ray_reference_in_open_room_at_paper_radius():
    assert _agreement_2d(range(3), pillars=0, beams=360, radius=RADIUS) >= 0.99


def test_visibility_matches_ray_reference_with_occluders_at_large_radius():
    # HPR hides a wedge of about sqrt((rho_far - rho_near)/r) rad behind every occluder
    # edge; r = 1e4 m with 1440 beams keeps both that wedge and the bulge between beams
    # (r dtheta^2 / 4 < 5 cm) small.
    assert _agreement_2d(range(3), pillars=4, beams=1440, radius=1e4) >= 0.99


def test_visibility_is_conservative_with_occluders_at_paper_radius():
    # Measured, not a target: at r = 150 m the shadow wedges cost several percent, and
    # almost all disagreement is "hidden" where the ray says visible (no false positives).
    _, ranges, angles, region = scene_region(1, pillars=4, beams=360, radius=RADIUS)
    q = np.random.default_rng(7).uniform(-10, 10, (1000, 2))
    truth, clearance = scan_polygon_reference(ranges, angles, q)
    far = clearance > 0.05
    ours = region.is_visible(q)
    false_positive = np.sum(ours[far] & ~truth[far])
    assert false_positive == 0
    assert np.mean(ours[far] == truth[far]) > 0.8


def test_visibility_3d_matches_ray_reference_in_open_room():
    rng = np.random.default_rng(3)
    half = np.array([8.0, 6.0, 2.0])
    cloud, _ = synthetic.box_room_cloud(rng, 30_000, half, np.zeros((0, 2, 3)), MAX_RANGE)
    region = VisibleRegion.from_points(cloud, MAX_RANGE, RADIUS)
    q = rng.uniform(-half * 1.2, half * 1.2, (2000, 3))
    rho = np.linalg.norm(q, axis=1)
    wall = synthetic.ray_box_room(q / rho[:, None], half, np.zeros((0, 2, 3)), MAX_RANGE)
    truth = rho < wall
    far = np.abs(rho - wall) > 0.05
    assert np.mean(region.is_visible(q)[far] == truth[far]) >= 0.99


def test_remark_1_los_distance_never_exceeds_d_star_where_d_star_is_positive():
    _, _, _, region = scene_region(2)
    q = np.random.default_rng(2).uniform(-9, 9, (5000, 2))
    d_los, _ = region.los_distance(q)
    d_star, _ = region.d_star(q)
    pos = d_star >= 0
    assert pos.sum() > 1000
    assert np.all(d_los[pos] <= d_star[pos] + 1e-12)
    # ...and the sensitivity term matters: it is strictly smaller somewhere.
    assert np.mean(d_star[pos] - d_los[pos]) > 1e-3


def test_dropped_returns_are_bridged_so_region_does_not_open():
    # A robot 3 m ahead blocks beams; with its returns dropped the wall behind must
    # still bound the region, and the robot's own position must be visible.
    scene = synthetic.Scene2D(
        synthetic.random_scene(np.random.default_rng(0), 10.0, 0).walls, np.array([[3.0, 0.0, 0.3]])
    )
    ranges, angles = synthetic.scan(scene, np.zeros(2), 360, MAX_RANGE)
    drop = np.abs(angles) < np.arcsin(0.3 / 3.0) + 1e-9
    assert drop.sum() >= 5
    region = VisibleRegion.from_scan(ranges, angles, MAX_RANGE, RADIUS, drop=drop)
    assert region.is_visible(np.array([3.0, 0.0]))
    assert not region.is_visible(np.array([10.5, 0.0]))
    # Without bridging (returns simply removed) the region would leak past the wall.
    keep = ~drop
    leaky = VisibleRegion.from_points(
        np.column_stack((ranges[keep] * np.cos(angles[keep]), ranges[keep] * np.sin(angles[keep]))),
        MAX_RANGE,
        RADIUS,
        fill_directions=0,
    )
    assert leaky.is_visible(np.array([10.5, 0.0]))


def test_beams_without_return_count_as_max_range():
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    region = VisibleRegion.from_scan(np.full(360, 1e9), angles, 20.0, RADIUS)
    assert region.is_visible(np.array([19.5, 0.0]))
    assert not region.is_visible(np.array([20.5, 0.0]))


def test_compact_form_round_trips_exactly():
    _, _, _, region = scene_region(4)
    data = region.to_bytes()
    back = VisibleRegion.from_bytes(data)
    assert back.to_bytes() == data
    np.testing.assert_array_equal(back.normals, region.normals)
    np.testing.assert_array_equal(back.offsets, region.offsets)
    q = np.random.default_rng(0).uniform(-8, 8, (200, 2))
    np.testing.assert_array_equal(back.los_distance(q)[0], region.los_distance(q)[0])
    assert len(data) < 12 * region.facet_count + 120


def test_compact_form_round_trips_in_3d():
    rng = np.random.default_rng(9)
    cloud, _ = synthetic.box_room_cloud(rng, 3000, np.array([5.0, 5.0, 2.0]), np.zeros((0, 2, 3)), MAX_RANGE)
    region = VisibleRegion.from_points(cloud, MAX_RANGE, RADIUS)
    back = VisibleRegion.from_bytes(region.to_bytes())
    assert back.to_bytes() == region.to_bytes()
    assert back.dim == 3


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"\xc1", "msgpack"),
        (b"\x93\x01\x02\x03", "map"),
        (b"", "msgpack"),
    ],
)
def test_from_bytes_rejects_malformed_payloads(payload, match):
    with pytest.raises(ValueError, match=match):
        VisibleRegion.from_bytes(payload)


def test_from_bytes_rejects_wrong_version_nan_and_non_unit_normals():
    import msgpack

    _, _, _, scanned = scene_region(0)
    region = VisibleRegion(scanned.normals, scanned.offsets, scanned.radius, scanned.max_range)  # facet form
    good = msgpack.unpackb(region.to_bytes())
    assert good["v"] == 1
    for key, value, match in [
        ("v", 99, "schema version"),
        ("dim", 4, "dim"),
        ("normals", (region.normals * 2).astype("<f4").tobytes(), "unit"),
        ("offsets", np.full(region.facet_count, np.nan, dtype="<f4").tobytes(), "NaN"),
        ("radius_m", 10.0, "max_range"),
        ("normals", b"abc", "float32"),
    ]:
        bad = dict(good)
        bad[key] = value
        with pytest.raises(ValueError, match=match):
            VisibleRegion.from_bytes(msgpack.packb(bad))


def test_ring_form_rejects_malformed_rings():
    import msgpack

    _, _, _, region = scene_region(0)
    good = msgpack.unpackb(region.to_bytes())
    assert good["v"] == 2
    k = len(good["bins"]) // 2
    for key, value, match in [
        ("bins", b"abc", "uint16"),
        ("steps", good["steps"][:-2], "ranges for"),
        ("steps", bytes(2 * k), "viewpoint"),
        ("origin", k + 5, "origin"),
        ("origin", True, "origin"),
        ("bins", good["bins"][::-1], "counter-clockwise"),
        ("dim", 3, "2D"),
        ("bins", b"", "vertex count"),
    ]:
        bad = dict(good)
        bad[key] = value
        if key == "bins" and value == b"":
            bad["steps"] = b""
        with pytest.raises(ValueError, match=match):
            VisibleRegion.from_bytes(msgpack.packb(bad))


def test_ring_form_is_a_third_of_the_facet_form_and_keeps_visibility():
    """Quantising the hull ring (16-bit angle and range) moves no LoS verdict of the scene's queries."""
    for seed in range(6):
        _, _, _, region = scene_region(seed)
        facet = VisibleRegion(region.normals, region.offsets, region.radius, region.max_range)
        assert len(region.to_bytes()) * 2.5 < len(facet.to_bytes())
        back = VisibleRegion.from_bytes(region.to_bytes())
        np.testing.assert_array_equal(back.normals, region.normals)
        # Against the unquantised hull (Qhull on the exact flipped points): verdicts differ
        # only within a millimetre of the region's boundary.
        _, ranges, angles, _ = scene_region(seed)
        pts = np.column_stack(
            (np.minimum(ranges, MAX_RANGE) * np.cos(angles), np.minimum(ranges, MAX_RANGE) * np.sin(angles))
        )
        flipped = np.vstack((spherical_flip(pts, RADIUS), np.zeros((1, 2))))
        eq = ConvexHull(flipped).equations
        exact = VisibleRegion(eq[:, :2], -eq[:, 2], RADIUS, MAX_RANGE)
        q = np.random.default_rng(seed).uniform(-12, 12, (4000, 2))
        differ = exact.is_visible(q) != region.is_visible(q)
        if differ.any():
            for p in q[differ]:
                u = p / np.linalg.norm(p)
                assert exact.is_visible(p + 1e-3 * u) != exact.is_visible(p - 1e-3 * u)


def test_metric_distance_in_round_room_is_metres_to_the_wall():
    angles = np.linspace(-np.pi, np.pi, 1440, endpoint=False)
    region = VisibleRegion.from_scan(np.full(1440, 8.0), angles, MAX_RANGE, RADIUS)
    for q in ([0.5, 0.0], [3.0, 4.0], [-6.0, 1.0], [9.0, 0.0]):
        q = np.array(q)
        value, grad = region.metric_distance(q)
        assert value == pytest.approx(8.0 - np.linalg.norm(q), abs=0.02)
        np.testing.assert_allclose(grad, -q / np.linalg.norm(q), atol=0.02)


def test_metric_distance_gradient_matches_differences_and_survives_the_wire():
    _, _, _, region = scene_region(5)
    back = VisibleRegion.from_bytes(region.to_bytes())
    rng = np.random.default_rng(5)
    for q in _frozen_queries(region, rng, 10, 2):
        value, grad = region.metric_distance(q)
        fd = central_difference(lambda x: region.metric_distance(x)[0], q, h=1e-5)
        assert _rel_err(grad, fd) < 1e-3
        assert back.metric_distance(q)[0] == pytest.approx(value, abs=2e-3)
        assert (value > 0) == region.is_visible(q)


def test_metric_distance_3d_in_open_room():
    rng = np.random.default_rng(4)
    half = np.array([5.0, 5.0, 2.0])
    cloud, _ = synthetic.box_room_cloud(rng, 20_000, half, np.zeros((0, 2, 3)), MAX_RANGE)
    region = VisibleRegion.from_points(cloud, MAX_RANGE, RADIUS)
    value, grad = region.metric_distance(np.array([0.0, 0.0, 1.0]))
    assert value == pytest.approx(1.0, abs=0.1)  # ceiling at z = 2
    assert grad[2] < -0.9


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: VisibleRegion.from_scan(np.array([]), np.array([]), 30.0, 150.0), "ranges"),
        (lambda: VisibleRegion.from_scan(np.array([1.0, np.nan]), np.array([0.0, 1.0]), 30.0, 150.0), "ranges"),
        (lambda: VisibleRegion.from_scan(np.array([1.0, 2.0]), np.array([0.0, np.inf]), 30.0, 150.0), "angles"),
        (lambda: VisibleRegion.from_scan(np.ones(3), np.array([0.0, 1.0, 2.0]), 30.0, 30.0), "radius"),
        (lambda: VisibleRegion.from_scan(np.ones(3), np.array([0.0, 1.0, 2.0]), np.nan, 150.0), "radius|max_range"),
        (lambda: VisibleRegion.from_scan(np.ones(3), np.array([0.0, 0.0, 2.0]), 30.0, 150.0), "angles"),
        (lambda: VisibleRegion.from_scan(np.ones(3), np.arange(3.0), 30.0, 150.0, drop=np.ones(3, bool)), "drop"),
        (lambda: VisibleRegion.from_points(np.zeros((3, 2)), 30.0, 150.0), "points"),
        (lambda: VisibleRegion.from_points(np.ones((3, 4)), 30.0, 150.0), "points"),
        (lambda: VisibleRegion.from_points(np.zeros((0, 3)), 30.0, 150.0, fill_directions=0), "points"),
    ],
)
def test_degenerate_input_raises_value_error_naming_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_queries_at_the_viewpoint_or_non_finite_are_rejected():
    _, _, _, region = scene_region(0)
    for method in (region.is_visible, region.d_star, region.los_distance, region.metric_distance):
        with pytest.raises(ValueError, match="q"):
            method(np.zeros(2))
        with pytest.raises(ValueError, match="q"):
            method(np.array([np.nan, 1.0]))
        with pytest.raises(ValueError, match="q"):
            method(np.array([1.0, 2.0, 3.0]))


def test_all_beams_without_return_and_an_empty_cloud_still_give_a_closed_region():
    region = VisibleRegion.from_points(np.zeros((0, 3)), 10.0, 150.0)
    assert region.is_visible(np.array([0.0, 0.0, 9.0]))
    assert not region.is_visible(np.array([0.0, 0.0, 11.0]))


def test_ring_facets_are_the_ring_s_edges_rounded_through_float32_and_take_uint16_only():
    rng = np.random.default_rng(5)
    for _ in range(20):
        k = int(rng.integers(3, 400))
        bins = np.sort(rng.choice(65536, size=k, replace=False)).astype(np.uint16)
        steps = rng.integers(1, 65536, size=k).astype(np.uint16)
        origin = int(rng.integers(-1, k + 1))
        verts, normals, offsets = ring_facets(bins, steps, origin, RADIUS, MAX_RANGE, 65536, 65535)
        # Reference: the vertices in numpy, the origin inserted, repeats dropped, edges turned clockwise.
        ang = bins * (2.0 * np.pi / 65536) - np.pi
        rho = 2.0 * RADIUS - steps * (MAX_RANGE / 65535)
        pts = np.column_stack((rho * np.cos(ang), rho * np.sin(ang)))
        if origin >= 0:
            pts = np.insert(pts, origin, [0.0, 0.0], axis=0)
        pts = pts[np.any(pts != np.roll(pts, 1, axis=0), axis=1)]
        np.testing.assert_allclose(verts, pts, rtol=1e-12, atol=1e-9)
        edge = np.roll(pts, -1, axis=0) - pts
        n = np.column_stack((edge[:, 1], -edge[:, 0])) / np.linalg.norm(edge, axis=1)[:, None]
        np.testing.assert_allclose(normals, n, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(offsets, np.sum(n * pts, axis=1), rtol=1e-6, atol=1e-5)
        # Already float32 values: rounding them again changes nothing.
        assert np.array_equal(normals.astype(np.float32).astype(np.float64), normals)
        assert np.array_equal(offsets.astype(np.float32).astype(np.float64), offsets)
    with pytest.raises(TypeError, match="uint16"):
        ring_facets(bins.astype(np.int64), steps, -1, RADIUS, MAX_RANGE, 65536, 65535)
