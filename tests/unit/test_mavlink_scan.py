"""Lidar scan -> OBSTACLE_DISTANCE sectors (sim side) -> planar scan (adapter side), against slow loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.mavlink_scan import ObstacleAssembler, SectorError, distance_sensor_scan
from realm_swarm.mavlink_link import UINT16_MAX, mavlink
from sim_server.mav_sectors import scan_to_sectors

BODY = mavlink.MAV_FRAME_BODY_FRD
BEAMS = 360
ANGLES = -np.pi + np.arange(BEAMS) * 2 * np.pi / BEAMS  # the sim lidar's beams [rad; FLU]
MAX = 10.0


def scan(seed: int = 0):
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.3, 12.0, BEAMS)  # some beyond MAX: no return
    ranges[ranges >= MAX] = MAX
    hit = rng.random(BEAMS) < 0.05
    return ranges, hit


def assemble(messages, yaw=0.0, frame=BODY, stamp=1000):
    asm = ObstacleAssembler()
    out = None
    for m in messages:
        got = asm.add(stamp, m.distances_cm, m.increment_deg, m.angle_offset_deg, m.min_cm, m.max_cm, frame, yaw)
        if got is not None:
            out = got
    return out


def test_a_360_beam_scan_goes_out_as_five_messages_and_comes_back_beam_for_beam():
    ranges, hit = scan()
    msgs = scan_to_sectors(ranges, hit, ANGLES, MAX, 1.0)
    assert len(msgs) == 5 and [m.angle_offset_deg for m in msgs] == [0.0, 72.0, 144.0, 216.0, 288.0]
    assert all(len(m.distances_cm) == 72 for m in msgs)
    out = assemble(msgs)
    assert out is not None and out.ranges_m.size == BEAMS
    assert math.isclose(out.angle_min_rad, -math.pi) and math.isclose(out.angle_increment_rad, math.radians(1))
    assert np.array_equal(out.unknown, hit)  # returns on robots cannot be told apart: unknown, dropped
    keep = ~hit
    assert np.allclose(out.ranges_m[keep], ranges[keep], atol=0.005 + 1e-9)  # centimetres on the wire
    assert out.max_range_m == MAX


def test_coarse_sectors_hold_the_nearest_return_of_their_beams_like_a_slow_loop():
    ranges, hit = scan(1)
    msgs = scan_to_sectors(ranges, hit, ANGLES, MAX, 5.0)
    assert len(msgs) == 1
    sectors = msgs[0].distances_cm
    for k in range(72):
        # Sector k covers bearings (5k - 2.5, 5k + 2.5] clockwise from the front = FLU angles -bearing.
        members = [j for j in range(BEAMS) if round(-math.degrees(ANGLES[j]) / 5.0) % 72 == k]
        real = [ranges[j] for j in members if not hit[j]]
        if not real:
            assert sectors[k] == UINT16_MAX
        elif min(real) >= MAX:
            assert sectors[k] == msgs[0].max_cm + 1
        else:
            assert sectors[k] == round(min(real) * 100)


def test_nothing_seen_reads_max_range_and_unknown_is_flagged():
    ranges = np.full(BEAMS, MAX)
    hit = np.zeros(BEAMS, bool)
    hit[:5] = True  # beams at -180..-176 deg
    out = assemble(scan_to_sectors(ranges, hit, ANGLES, MAX, 1.0))
    assert np.all(out.ranges_m == MAX)
    assert out.unknown.sum() == 5


def test_north_aligned_sectors_are_turned_into_the_body_frame():
    # One obstacle 2 m due north (bearing 0 from north); the vehicle faces east (world yaw 0).
    d = [1001] * 72
    d[0] = 200
    asm = ObstacleAssembler()
    out = asm.add(1, d, 5.0, 0.0, 10, 1000, mavlink.MAV_FRAME_GLOBAL, 0.0)
    j = int(np.argmin(out.ranges_m))
    flu = out.angle_min_rad + j * out.angle_increment_rad
    assert math.isclose(flu, math.pi / 2, abs_tol=1e-9)  # north is to the left of an east-facing vehicle


def test_a_scan_is_complete_only_when_every_sector_came():
    ranges, hit = scan(2)
    msgs = scan_to_sectors(ranges, hit, ANGLES, MAX, 1.0)
    asm = ObstacleAssembler()
    for m in msgs[:4]:
        assert asm.add(5, m.distances_cm, 1.0, m.angle_offset_deg, m.min_cm, m.max_cm, BODY, 0.0) is None
    # A newer scan starts before the last part of the old one: the old one is dropped, counted.
    m = msgs[0]
    assert asm.add(6, m.distances_cm, 1.0, m.angle_offset_deg, m.min_cm, m.max_cm, BODY, 0.0) is None
    assert asm.incomplete == 1


@pytest.mark.parametrize(("inc", "offset", "mx", "frame", "why"), [
    (0.0, 0.0, 1000, BODY, "does not divide"),
    (7.0, 0.0, 1000, BODY, "does not divide"),
    (-5.0, 0.0, 1000, BODY, "negative"),
    (math.nan, 0.0, 1000, BODY, "not finite"),
    (5.0, 0.0, 0, BODY, "make no sense"),
    (5.0, 0.0, 1000, 99, "frame"),
])
def test_messages_that_do_not_describe_a_scan_are_refused(inc, offset, mx, frame, why):
    with pytest.raises(SectorError, match=why):
        ObstacleAssembler().add(1, [100] * 72, inc, offset, 10, mx, frame, 0.0)


def test_sim_side_refuses_what_the_wire_cannot_carry():
    with pytest.raises(ValueError, match="increment_deg"):
        scan_to_sectors(np.ones(BEAMS), np.zeros(BEAMS, bool), ANGLES, MAX, 7.0)
    with pytest.raises(ValueError, match="max_range_m"):
        scan_to_sectors(np.ones(BEAMS), np.zeros(BEAMS, bool), ANGLES, 1000.0, 1.0)


def test_distance_sensors_make_an_eight_beam_scan():
    out = distance_sensor_scan({0: (1.5, 10.0), 2: (10.0, 10.0)}, 7)  # front 1.5 m; right: nothing seen
    angles = out.angle_min_rad + np.arange(8) * out.angle_increment_rad
    front = int(np.argmin(np.abs(angles)))
    right = int(np.argmin(np.abs(angles + math.pi / 2)))
    assert out.ranges_m[front] == 1.5 and not out.unknown[front]
    assert out.ranges_m[right] == 10.0 and not out.unknown[right]
    assert out.unknown.sum() == 6
    with pytest.raises(SectorError):
        distance_sensor_scan({9: (1.0, 2.0)}, 0)
