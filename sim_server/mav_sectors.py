"""A simulated lidar scan -> OBSTACLE_DISTANCE sectors (MAVLink's proximity message). Pure.

Sector k of a message covers bearing ``angle_offset + k * increment`` [deg] clockwise from the
vehicle's front (``MAV_FRAME_BODY_FRD``), ``increment`` degrees wide; its value is the nearest
return [cm] among the lidar beams in it. Beams on other robots are left out, as the sim's scan
flags them; a sector with only such beams is ``UINT16_MAX`` (unknown); no return in range is
``max_distance + 1``. A scan finer than 72 sectors goes out as several messages with
consecutive ``angle_offset`` (ArduPilot's and the adapter's convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray
from realm_swarm.mavlink_link import OBSTACLE_SECTORS, UINT16_MAX

MIN_DISTANCE_CM = 1


@dataclass(frozen=True)
class SectorMessage:
    """The payload of one OBSTACLE_DISTANCE."""

    distances_cm: list[int]
    increment_deg: float
    angle_offset_deg: float
    min_cm: int
    max_cm: int


def scan_to_sectors(
    ranges_m: FloatArray, robot_hit: BoolArray, angles_rad: FloatArray, max_range_m: float, increment_deg: float
) -> list[SectorMessage]:
    """Sector messages for one scan: ``ranges_m`` (B,) [m], ``robot_hit`` (B,), ``angles_rad`` (B,) [rad; FLU].

    ``increment_deg`` must divide 360 into at least 8 sectors; the last message is padded with
    ``UINT16_MAX`` past the full turn.
    """
    sectors = round(360.0 / increment_deg)
    if sectors < 8 or abs(sectors * increment_deg - 360.0) > 1e-6:
        raise ValueError(f"increment_deg {increment_deg} must divide 360 into at least 8 sectors")
    max_cm = round(max_range_m * 100.0)
    if not 0 < max_cm < UINT16_MAX - 1:
        raise ValueError(f"max_range_m {max_range_m} does not fit OBSTACLE_DISTANCE (cm in uint16)")
    bearings = np.degrees(-angles_rad)  # FLU counter-clockwise -> FRD clockwise
    index = np.mod(np.rint(bearings / increment_deg).astype(np.int64), sectors)
    near = np.full(sectors, np.inf)
    seen = np.zeros(sectors, dtype=bool)
    keep = ~robot_hit
    np.minimum.at(near, index[keep], ranges_m[keep])
    seen[index] = True
    out = np.where(np.isfinite(near), np.where(near >= max_range_m, max_cm + 1,
                                               np.clip(np.rint(near * 100.0), MIN_DISTANCE_CM, max_cm)), UINT16_MAX)
    out = np.where(seen, out, UINT16_MAX).astype(np.int64)
    messages = []
    for start in range(0, sectors, OBSTACLE_SECTORS):
        chunk = out[start:start + OBSTACLE_SECTORS].tolist()
        chunk += [UINT16_MAX] * (OBSTACLE_SECTORS - len(chunk))
        messages.append(SectorMessage(chunk, increment_deg, start * increment_deg, MIN_DISTANCE_CM, max_cm))
    return messages
