import numpy as np
import pytest

from realm_swarm import synthetic
from realm_swarm.connectivity import connectivity_velocity, fiedler, lambda2_gradient
from realm_swarm.edges import EdgeParams, Neighbour, RobotSnapshot, adjacency_matrix, edge_row
from realm_swarm.frames import check_rotation, gradient_to_world, rot2, rot3_zyx, to_body
from realm_swarm.visibility import VisibleRegion

from .helpers import MAX_RANGE, RADIUS

PARAMS = EdgeParams(comm_min_m=4.0, comm_max_m=9.0, los_min=0.2, los_max=40.0)


def _robot_at(scene, position, yaw, beams=360):
    body = -np.pi + np.arange(beams) * (2 * np.pi / beams)
    world = body + yaw
    ranges = synthetic.cast_rays(scene, position, np.column_stack((np.cos(world), np.sin(world))), MAX_RANGE)
    region = VisibleRegion.from_scan(ranges, body, MAX_RANGE, RADIUS)
    dists = ranges
    k = int(np.argmin(dists))
    obstacle = position + dists[k] * np.array([np.cos(world[k]), np.sin(world[k])])
    return RobotSnapshot(position, rot2(yaw), region, obstacle)


def _team(seed, n=5):
    rng = np.random.default_rng(seed)
    scene = synthetic.random_scene(rng, half_size=10.0, pillars=3)
    robots = []
    while len(robots) < n:
        p = rng.uniform(-6, 6, 2)
        clear = synthetic.cast_rays(scene, p, np.array([[np.cos(t), np.sin(t)] for t in np.linspace(0, 6.28, 72)]), 5)
        if clear.min() > 1.5 and all(np.linalg.norm(p - r.position) > 1.5 for r in robots):
            robots.append(_robot_at(scene, p, rng.uniform(-np.pi, np.pi)))
    return robots


def _moved(robots, i, delta):
    """Robot i displaced, every region left where it was built (frozen in the world)."""
    out = list(robots)
    r = robots[i]
    out[i] = RobotSnapshot(r.position + delta, r.rotation, r.region, r.obstacle, region_origin=r.position)
    return out


@pytest.mark.parametrize("seed", range(8))
def test_edge_gradient_matches_finite_differences_of_the_weights(seed):
    robots = _team(seed)
    weights, grads = adjacency_matrix(robots, PARAMS)
    np.testing.assert_allclose(weights, weights.T, rtol=1e-9, atol=1e-12)
    h = 1e-6
    checked = 0
    for i in range(len(robots)):
        fd = np.zeros((len(robots), 2))
        for d in range(2):
            e = np.zeros(2)
            e[d] = h
            plus, _ = adjacency_matrix(_moved(robots, i, e), PARAMS)
            minus, _ = adjacency_matrix(_moved(robots, i, -e), PARAMS)
            fd[:, d] = (plus[i] - minus[i]) / (2 * h)
        for j in range(len(robots)):
            if j == i or weights[i, j] == 0:
                continue
            checked += 1
            err = np.linalg.norm(grads[i, j] - fd[j]) / max(np.linalg.norm(fd[j]), 1e-9)
            assert err < 1e-5 or np.linalg.norm(grads[i, j] - fd[j]) < 1e-9, (i, j, grads[i, j], fd[j])
    assert checked > 0


@pytest.mark.parametrize("seed", range(8))
def test_small_step_along_connectivity_velocity_increases_lambda2(seed):
    for attempt in range(20):  # the first connected random team from this seed
        robots = _team(seed * 100 + attempt)
        weights, grads = adjacency_matrix(robots, PARAMS)
        lam, v2 = fiedler(weights)
        if lam > 0.0:
            break
    assert lam > 0.0
    improved = 0
    for i in range(len(robots)):
        nbrs = np.flatnonzero(weights[i] > 0)
        u_c = connectivity_velocity(lambda2_gradient(grads[i, nbrs], v2[i], v2[nbrs]), lam, 0.05)
        if np.linalg.norm(u_c) < 1e-9:
            continue
        step = 1e-4 * u_c / np.linalg.norm(u_c)
        after, _ = fiedler(adjacency_matrix(_moved(robots, i, step), PARAMS)[0])
        assert after > lam
        improved += 1
    assert improved > 0


def test_los_gradient_goes_through_the_neighbours_region_only():
    from realm_swarm.weights import beta_los, fusion

    a, b = _team(3, n=2)
    nb = Neighbour(b.position, b.rotation, b.region, 1.0)
    params = EdgeParams(comm_min_m=20.0, comm_max_m=25.0, coll_min_m=0.1, coll_max_m=0.2, los_min=0.2, los_max=40.0)
    row = edge_row(a.position, a.rotation, a.region, [nb], params)
    assert row.alpha[0] == 1.0 and row.gamma[0] == 1.0  # only beta varies here
    d_ji, g_body = b.region.los_distance(to_body(a.position, b.position, b.rotation))
    d_ij, _ = a.region.los_distance(to_body(b.position, a.position, a.rotation))
    f, _, df_dji = fusion(d_ij, d_ji, params.fusion_c)
    _, dbeta = beta_los(f, params.los_min, params.los_max, params.k_s)
    assert 0 < row.beta[0] < 1
    np.testing.assert_allclose(row.gradient[0], dbeta * df_dji * (b.rotation @ g_body), rtol=1e-12)


def test_edge_row_rejects_coincident_robots_and_bad_values():
    robots = _team(1, n=2)
    a, b = robots
    with pytest.raises(ValueError, match="coincides"):
        edge_row(a.position, a.rotation, a.region, [Neighbour(a.position.copy(), b.rotation, b.region, 1.0)], PARAMS)
    with pytest.raises(ValueError, match="position"):
        edge_row(np.array([np.nan, 0.0]), a.rotation, a.region, [], PARAMS)
    with pytest.raises(ValueError, match="gamma"):
        edge_row(a.position, a.rotation, a.region, [Neighbour(b.position, b.rotation, b.region, float("nan"))], PARAMS)
    with pytest.raises(ValueError, match="los_min"):
        EdgeParams(los_min=5.0, los_max=4.0)
    with pytest.raises(ValueError, match="fusion"):
        EdgeParams(fusion="avg")  # type: ignore[arg-type]


def test_softmin_and_dstar_variants_run_and_differ():
    robots = _team(2, n=3)
    base, _ = adjacency_matrix(robots, PARAMS)
    soft, _ = adjacency_matrix(robots, EdgeParams(**{**PARAMS.__dict__, "fusion": "softmin"}))
    dstar, _ = adjacency_matrix(robots, EdgeParams(**{**PARAMS.__dict__, "distance": "dstar"}))
    assert np.all(soft <= base + 1e-12)  # softmin lower-bounds the fused value
    assert not np.allclose(dstar, base)


def test_frames_round_trip_in_2d_and_3d():
    rot = rot3_zyx(0.4, -0.2, 0.9)
    check_rotation("rotation", rot, 3)
    origin = np.array([1.0, 2.0, 3.0])
    p = np.array([4.0, -1.0, 0.5])
    body = to_body(p, origin, rot)
    np.testing.assert_allclose(rot @ body + origin, p)
    # chain rule: f(q) = w . R^T (q - o) has world gradient R w
    w = np.array([0.3, -0.7, 0.2])
    np.testing.assert_allclose(gradient_to_world(w, rot), rot @ w)
    with pytest.raises(ValueError, match="rotation"):
        check_rotation("rotation", np.diag([1.0, 1.0, -1.0]), 3)
    np.testing.assert_allclose(rot2(np.pi / 2) @ np.array([1.0, 0.0]), [0.0, 1.0], atol=1e-15)


def test_3d_edge_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    half = np.array([8.0, 6.0, 2.0])
    robots = []
    for pos, angles in [((0.0, 0.0, 0.0), (0.3, 0.0, 0.1)), ((2.5, 1.0, 0.3), (-0.6, 0.1, 0.0))]:
        pos = np.array(pos)
        cloud, _ = synthetic.box_room_cloud(rng, 3000, half - np.abs(pos), np.zeros((0, 2, 3)), MAX_RANGE)
        rot = rot3_zyx(*angles)
        region = VisibleRegion.from_points(cloud @ rot, MAX_RANGE, RADIUS)  # world -> body: R^T p
        robots.append(RobotSnapshot(pos, rot, region))
    params = EdgeParams(comm_min_m=1.0, comm_max_m=6.0, los_min=0.2, los_max=40.0)
    weights, grads = adjacency_matrix(robots, params)
    assert weights[0, 1] > 0
    h = 1e-6
    fd = np.zeros(3)
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        fd[d] = (
            adjacency_matrix(_moved(robots, 0, e), params)[0][0, 1]
            - adjacency_matrix(_moved(robots, 0, -e), params)[0][0, 1]
        ) / (2 * h)
    np.testing.assert_allclose(grads[0, 1], fd, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("fusion", ["realm", "softmin"])
def test_compiled_distances_give_the_numpy_row_to_the_bit(seed, fusion):
    # Random rotations, an obstacle point and both fusions: every field equal, not just close.
    robots = _team(seed, n=6)
    params = EdgeParams(comm_min_m=4.0, comm_max_m=9.0, los_min=0.2, los_max=40.0, fusion=fusion)
    for i, r in enumerate(robots):
        nbs = [Neighbour(o.position, o.rotation, o.region, 0.3 + 0.1 * k) for k, o in enumerate(robots) if o is not r]
        fast = edge_row(r.position, r.rotation, r.region, nbs, params, r.obstacle)
        slow = edge_row(r.position, r.rotation, r.region, nbs, params, r.obstacle, compiled=False)
        for name in ("weight", "gradient", "alpha", "beta", "gamma", "los_ij", "los_ji", "fused"):
            _same(getattr(fast, name), getattr(slow, name), (i, name))
        _same(fast.gamma_i, slow.gamma_i, (i, "gamma_i"))
        assert np.any(fast.weight > 0)  # a row with edges, not an all-zero one


def _libm_trig() -> bool:
    """Whether numpy's cos and sin are the C library's here (no AVX-512 kernels): then compiled = numpy to the bit."""
    import math

    s = np.random.default_rng(0).uniform(-4.0, 4.0, 4096)
    return bool(np.array_equal(np.cos(s), [math.cos(v) for v in s])
                and np.array_equal(np.sin(s), [math.sin(v) for v in s]))


_EXACT = _libm_trig()


def _same(a, b, what):
    """Equal to the bit where numpy's trig is the C library's (the compiled kernels' own), else within 1e-12."""
    if _EXACT:
        assert np.array_equal(a, b), what
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15, err_msg=str(what))


@pytest.mark.parametrize("seed", range(8))
def test_compiled_weights_match_numpy_inside_every_ramp(seed):
    # Neighbours inside the collision ramp (0.5-1.2 m), below it (gamma* = 0), inside the comm ramp
    # and the LoS ramp, and an obstacle point inside the collision ramp: every slope of the compiled
    # weights is non-zero somewhere, and each field is the numpy path's.
    rng = np.random.default_rng(seed)
    robots = _team(seed, n=4)
    params = EdgeParams(comm_min_m=1.0, comm_max_m=3.0, coll_min_m=0.5, coll_max_m=1.2, los_min=0.2, los_max=6.0,
                        k_alpha=1.3, k_gamma=0.9, k_s=1.1, fusion_c=2.0)
    me = robots[0]
    m = int(rng.integers(1, 12))
    dists = np.concatenate(([0.8, 0.45, 2.0], rng.uniform(0.4, 3.2, m)))  # collision ramp, below it, comm ramp
    angles = rng.uniform(-np.pi, np.pi, dists.shape[0])
    nbs = [Neighbour(me.position + d * np.array([np.cos(a), np.sin(a)]), rot2(rng.uniform(-np.pi, np.pi)),
                     robots[1 + k % 3].region, float(rng.uniform(0.0, 1.0)))
           for k, (d, a) in enumerate(zip(dists, angles, strict=True))]
    obstacle = me.position + 0.8 * np.array([np.cos(seed), np.sin(seed)])
    for obs, team in ((obstacle, nbs), (None, nbs), (obstacle, []), (None, [])):
        fast = edge_row(me.position, me.rotation, me.region, team, params, obs)
        slow = edge_row(me.position, me.rotation, me.region, team, params, obs, compiled=False)
        for name in ("weight", "gradient", "alpha", "beta", "gamma", "los_ij", "los_ji", "fused"):
            _same(getattr(fast, name), getattr(slow, name), name)
        _same(fast.gamma_i, slow.gamma_i, "gamma_i")
    full = edge_row(me.position, me.rotation, me.region, nbs, params, obstacle)
    assert full.gamma_i == 0.0  # the neighbour at 0.45 m is below the collision ramp
    ramp = edge_row(me.position, me.rotation, me.region, nbs[:1], params, obstacle)
    assert 0.0 < ramp.gamma_i < 0.9 * 0.9  # the neighbour at 0.8 m and the obstacle are both inside the ramp
    assert np.any(ramp.gradient != 0.0)
    with pytest.raises(ValueError, match="coincides"):
        edge_row(me.position, me.rotation, me.region, [*nbs, Neighbour(me.position.copy(), rot2(0.0),
                                                                       robots[1].region, 1.0)], params)


def test_the_compiled_weights_refuse_a_fusion_constant_that_leaves_no_room():
    # c so large that -c + 1e-9 rounds to -c: a + b + 2c can reach 0; numpy's fusion raises, so must the kernel.
    robots = _team(1, n=3)
    r = robots[0]
    nbs = [Neighbour(o.position, o.rotation, o.region, 1.0) for o in robots[1:]]
    huge = EdgeParams(comm_min_m=4.0, comm_max_m=9.0, los_min=0.2, los_max=40.0, fusion_c=1e12)
    row = edge_row(r.position, r.rotation, r.region, nbs, huge)  # LoS distances above -c: fine
    assert np.all(np.isfinite(row.weight))
    with pytest.raises(ValueError, match="a \\+ b \\+ 2c"):
        from realm_swarm import edges_jit
        edges_jit.row_weights_2d(r.position, np.array([o.position for o in robots[1:]]), np.ones(2), None, -1.0,
                                 np.full(2, -2e12), np.full(2, -2e12), np.zeros((2, 2)),
                                 np.array([4.0, 9.0, 1.0, 0.5, 1.2, 1.0, 0.2, 40.0, 1.0, 1e12]))


def test_rows_the_compiled_pass_does_not_cover_still_use_the_regions():
    # d_star and regions anchored away from the robot go through each region's own method.
    robots = _team(3, n=4)
    r = robots[0]
    nbs = [Neighbour(o.position, o.rotation, o.region, 1.0) for o in robots[1:]]
    dstar = EdgeParams(comm_min_m=4.0, comm_max_m=9.0, los_min=0.2, los_max=40.0, distance="dstar")
    row = edge_row(r.position, r.rotation, r.region, nbs, dstar)
    for k, nb in enumerate(nbs):
        assert row.los_ji[k] == pytest.approx(float(nb.region.d_star(to_body(r.position, nb.position, nb.rotation))[0]))
    anchored = edge_row(r.position + 0.05, r.rotation, r.region, nbs, PARAMS, region_origin=r.position)
    direct = r.region.los_distance(to_body(nbs[0].position, r.position, r.rotation))[0]
    assert anchored.los_ij[0] == pytest.approx(direct)


def test_edge_row_names_a_bad_neighbour_position():
    a, b = _team(1, n=2)
    with pytest.raises(ValueError, match=r"neighbour\.position"):
        edge_row(a.position, a.rotation, a.region, [Neighbour(np.array([np.inf, 0.0]), b.rotation, b.region, 1.0)],
                 PARAMS)
    with pytest.raises(ValueError, match=r"neighbour\.position"):
        edge_row(a.position, a.rotation, a.region, [Neighbour(np.zeros(3), b.rotation, b.region, 1.0)], PARAMS)
