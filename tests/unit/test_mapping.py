import numpy as np
import pytest

from realm_swarm.mapping import CHUNK, HIT, LATCH, LAYER_CLAMP, MISS, OCCUPIED, GridSpec, OccupancyMap, ray_cells
from realm_swarm.robot_messages import MapDelta
from realm_swarm.wire import DecodeError

SPEC = GridSpec.covering((0.0, 0.0, 10.0, 8.0), 0.2)


def sampled_cells(spec, origin, end, step=1e-4):
    """Brute force: every cell a densely sampled segment passes through."""
    n = int(np.ceil(np.linalg.norm(end - origin) / step)) + 1
    pts = origin + np.linspace(0.0, 1.0, n)[:, None] * (end - origin)
    rc = spec.cell_of(pts)
    rc = rc[spec.inside(rc)]
    return {int(r * spec.cols + c) for r, c in rc}


def test_ray_walk_marks_the_cells_a_densely_sampled_ray_crosses():
    rng = np.random.default_rng(3)
    origin = np.array([4.03, 3.91])
    for _ in range(200):
        a = rng.uniform(-np.pi, np.pi)
        end = origin + rng.uniform(0.1, 4.0) * np.array([np.cos(a), np.sin(a)])
        free, occ = ray_cells(SPEC, origin, end[None, :], np.array([True]))
        walk = set(free.tolist()) | set(occ.tolist())
        ref = sampled_cells(SPEC, origin, end)
        # the sampled ray can skip a corner clipped by less than its step; the walk never skips a cell
        assert ref <= walk
        assert len(walk - ref) <= 1
        end_cell = SPEC.cell_of(end[None, :])[0]
        assert occ.tolist() == [int(end_cell[0] * SPEC.cols + end_cell[1])]


def test_ray_end_cell_stays_occupied_when_another_beam_crosses_it():
    origin = np.array([1.01, 1.01])
    ends = np.array([[3.01, 1.01], [5.01, 1.01]])  # the first beam's end cell lies on the second beam
    free, occ = ray_cells(SPEC, origin, ends, np.array([True, True]))
    first_end = SPEC.cell_of(ends[:1])[0]
    assert int(first_end[0] * SPEC.cols + first_end[1]) in occ.tolist()
    assert not set(free.tolist()) & set(occ.tolist())


def _scans(rng, k):
    """k random scans in a box room: (position, yaw, ranges, angles, max range)."""
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    out = []
    for _ in range(k):
        p = rng.uniform([1.0, 1.0], [9.0, 7.0])
        yaw = rng.uniform(-np.pi, np.pi)
        world = angles + yaw
        # distance to the walls of [0, 10] x [0, 8] along each beam
        tx = np.where(np.cos(world) > 0, (10 - p[0]) / np.cos(world), -p[0] / np.minimum(np.cos(world), -1e-12))
        ty = np.where(np.sin(world) > 0, (8 - p[1]) / np.sin(world), -p[1] / np.minimum(np.sin(world), -1e-12))
        ranges = np.minimum(tx, ty)
        ranges[rng.random(ranges.size) < 0.1] = 5.0  # some beams see nothing within the max range
        out.append((p, yaw, np.minimum(ranges, 5.0), angles, 5.0))
    return out


def test_layer_counts_hits_and_misses_once_per_scan_and_clamps():
    m = OccupancyMap(SPEC, 0)
    p, yaw, ranges, angles, max_r = _scans(np.random.default_rng(1), 1)[0]
    m.integrate(p, yaw, ranges, angles, max_r)
    layer = m.layers[0]
    assert set(np.unique(layer).tolist()) <= {0, -MISS, HIT}
    for _ in range(30):
        m.integrate(p, yaw, ranges, angles, max_r)
    assert np.abs(m.layers[0]).max() == LAYER_CLAMP
    assert np.array_equal(m.fused, m.layers[0].astype(np.int32))


def test_a_wall_cell_seen_often_enough_keeps_out_beams_that_graze_it():
    # A thin wall at x = 5.05 (inside cell column 25); a beam head-on from the west ends in it.
    cell = SPEC.cell_of(np.array([[5.05, 4.1]]))[0]
    head_on = (np.array([2.0, 4.1]), 0.0, np.array([3.05]), np.array([0.0]), 10.0)
    # A beam running north along the wall's free side crosses the same cell and ends far away.
    graze = (np.array([5.01, 1.0]), np.pi / 2, np.array([6.0]), np.array([0.0]), 10.0)
    assert int(cell[0] * SPEC.cols + cell[1]) in set(ray_cells(SPEC, graze[0], np.array([[5.01, 7.0]]),
                                                               np.array([True]))[0].tolist())

    def value(m):
        return int(m.layers[0][cell[0], cell[1]])

    latched, fresh = OccupancyMap(SPEC, 0), OccupancyMap(SPEC, 0)
    for _ in range(LATCH // HIT):
        latched.integrate(*head_on)
    fresh.integrate(*head_on)
    assert value(latched) >= LATCH and value(fresh) == HIT
    for _ in range(20):
        latched.integrate(*graze)
        fresh.integrate(*graze)
    assert value(latched) >= LATCH and latched.fused[cell[0], cell[1]] > OCCUPIED  # still a wall
    assert value(fresh) < 0  # seen once only: the misses win


def test_dropped_beams_mark_nothing():
    m = OccupancyMap(SPEC, 0)
    p, yaw, ranges, angles, max_r = _scans(np.random.default_rng(2), 1)[0]
    assert m.integrate(p, yaw, ranges, angles, max_r, keep=np.zeros(angles.size, bool)) == 0
    assert not m.layers[0].any()


def test_team_map_over_relays_equals_the_sum_of_every_robots_own_map():
    """Four robots on a line 0-1-2-3 share deltas (capped, relayed, duplicated): each fused map
    ends equal to the brute-force sum of the four robots' own maps, each built alone."""
    rng = np.random.default_rng(7)
    scans = {i: _scans(rng, 6) for i in range(4)}
    maps = {i: OccupancyMap(SPEC, i) for i in range(4)}
    alone = {i: OccupancyMap(SPEC, i) for i in range(4)}
    for i in range(4):
        for s in scans[i]:
            alone[i].integrate(*s)
    links = {0: [1], 1: [0, 2], 2: [1, 3], 3: [2]}
    for rnd in range(200):
        if rnd < 6:
            for i in range(4):
                maps[i].integrate(*scans[i][rnd])
        sent = {}
        for i in range(4):
            items = maps[i].take_pending(max_chunks=7)
            if items:
                sent[i] = MapDelta.build(i, rnd, items).to_bytes()
        for i, payload in sent.items():
            for j in links[i]:
                for _ in range(2):  # duplicates change nothing
                    for o, r, c, v, data in MapDelta.from_bytes(payload).blocks():
                        maps[j].merge_chunk(o, r, c, v, data)
        if rnd > 6 and not sent:
            break
    expected = sum(alone[i].layers[i].astype(np.int32) for i in range(4))
    assert expected.any()
    for i in range(4):
        assert np.array_equal(maps[i].fused, expected), f"robot {i}"


def test_merge_rejects_bad_chunks_and_keeps_the_own_layer():
    m = OccupancyMap(SPEC, 0)
    rows, _cols = SPEC.chunk_shape
    good = np.zeros((CHUNK, CHUNK), "<i2").tobytes()
    with pytest.raises(ValueError, match="outside"):
        m.merge_chunk(1, rows, 0, 1, good)
    with pytest.raises(ValueError, match="bytes"):
        m.merge_chunk(1, 0, 0, 1, good[:-2])
    with pytest.raises(ValueError, match="log-odds"):
        m.merge_chunk(1, 0, 0, 1, np.full((CHUNK, CHUNK), 30000, "<i2").tobytes())
    edge = np.zeros((CHUNK, CHUNK), "<i2")
    edge[3, 5] = -32768  # its absolute value does not fit int16: checked in int32
    with pytest.raises(ValueError, match="log-odds"):
        m.merge_chunk(1, 0, 0, 1, edge.tobytes())
    edge[3, 5] = -LAYER_CLAMP - 1
    with pytest.raises(ValueError, match="log-odds"):
        m.merge_chunk(1, 0, 0, 1, edge.tobytes())
    assert 1 not in m.layers  # nothing of the refused chunks was kept
    assert not m.merge_chunk(0, 0, 0, 99, np.full((CHUNK, CHUNK), 5, "<i2").tobytes())
    assert not m.layers[0].any()
    assert m.merge_chunk(1, 0, 0, 2, np.full((CHUNK, CHUNK), 5, "<i2").tobytes())
    assert not m.merge_chunk(1, 0, 0, 2, np.full((CHUNK, CHUNK), 9, "<i2").tobytes())  # not newer
    assert m.fused[0, 0] == 5
    block = np.full((CHUNK, CHUNK), 5, "<i2")
    block[0, 1] = -LAYER_CLAMP
    assert m.merge_chunk(1, 0, 0, 3, block.tobytes())  # a newer version replaces the old in the sum
    assert m.fused[0, 0] == 5 and m.fused[0, 1] == -LAYER_CLAMP and m.layers[1][0, 1] == -LAYER_CLAMP


def test_map_delta_decoder_rejects_malformed_payloads():
    msg = MapDelta.build(2, 5, [(2, 0, 0, 1, np.zeros((CHUNK, CHUNK), "<i2").tobytes())])
    back = MapDelta.from_bytes(msg.to_bytes())
    assert back.chunks == [(2, 0, 0, 1)] and back.blocks()[0][4] == msg.blocks()[0][4]
    assert MapDelta.peek(msg.to_bytes()) == (2, [(2, 0, 0, 1)])
    assert back.blocks(lambda o, r, c, v: False) == []
    with pytest.raises(DecodeError, match="out of range"):
        MapDelta.peek(MapDelta(2, 5, [(2, 0, -3, 1)], msg.data).to_bytes())
    liar = MapDelta(2, 5, [(2, 0, 0, 1), (2, 0, 1, 1)], msg.data)  # declares two chunks, carries one
    with pytest.raises(DecodeError, match="expected"):
        MapDelta.from_bytes(liar.to_bytes())
    bomb = MapDelta(2, 5, [(2, 0, 0, 1)], __import__("zlib").compress(b"\0" * 10_000_000))
    with pytest.raises(DecodeError, match="expected"):
        MapDelta.from_bytes(bomb.to_bytes())
    with pytest.raises(DecodeError, match="zlib"):
        MapDelta.from_bytes(MapDelta(2, 5, [(2, 0, 0, 1)], b"not zlib").to_bytes())


def test_grid_spec_rejects_nonsense():
    with pytest.raises(ValueError, match="cell size"):
        GridSpec.covering((0, 0, 1, 1), 0.0)
    with pytest.raises(ValueError, match="x1 > x0"):
        GridSpec.covering((0, 0, 0, 1), 0.1)


def test_obstacle_points_are_the_mean_of_the_own_returns_in_a_cell_and_centres_for_teammates_cells():
    m = OccupancyMap(SPEC, 0, track_hits=True)
    # A wall face at x = 5.17 m (inside its 0.2 m cell, 0.07 m past the cell's centre), seen thrice.
    angles = np.linspace(-0.05, 0.05, 5)
    for _ in range(3):
        m.integrate(np.array([2.0, 4.0]), 0.0, 3.17 / np.cos(angles), angles, 10.0)
    pts = m.obstacle_points()
    occ = m.occupied()
    assert occ.any() and np.all(np.isfinite(pts[occ])) and np.all(np.isnan(pts[~occ]))
    assert np.allclose(pts[occ][:, 0], 5.17, atol=1e-6)  # on the face, not at the cells' centres
    expect = {tuple(rc) for rc in SPEC.cell_of(np.column_stack((np.full(5, 5.17), 4.0 + 3.17 * np.tan(angles))))}
    assert {tuple(rc) for rc in np.argwhere(occ)} == expect
    # A teammate's chunk marks a cell the own scans never reached: its point is the cell's centre.
    other = OccupancyMap(SPEC, 1)
    other.integrate(np.array([8.0, 1.0]), np.pi / 2, np.full(3, 2.0), np.array([-0.01, 0.0, 0.01]), 10.0)
    other.integrate(np.array([8.0, 1.0]), np.pi / 2, np.full(3, 2.0), np.array([-0.01, 0.0, 0.01]), 10.0)
    other.integrate(np.array([8.0, 1.0]), np.pi / 2, np.full(3, 2.0), np.array([-0.01, 0.0, 0.01]), 10.0)
    for robot, cr, cc, version, data in other.take_pending(64):
        m.merge_chunk(robot, cr, cc, version, data)
    theirs = m.occupied() & ~occ
    assert theirs.any()
    r, c = np.argwhere(theirs)[0]
    assert np.allclose(m.obstacle_points()[r, c], SPEC.centre_of(np.array([[r, c]]))[0])
    untracked = OccupancyMap(SPEC, 0)  # the default: nothing kept, every occupied cell's centre
    for _ in range(3):
        untracked.integrate(np.array([2.0, 4.0]), 0.0, 3.17 / np.cos(angles), angles, 10.0)
    cells = np.argwhere(untracked.occupied())
    assert np.allclose(untracked.obstacle_points()[cells[:, 0], cells[:, 1]], SPEC.centre_of(cells))
