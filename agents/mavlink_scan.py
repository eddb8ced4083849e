"""OBSTACLE_DISTANCE and DISTANCE_SENSOR readings -> the planar scan the visible region needs. Pure.

OBSTACLE_DISTANCE (MAVLink common): ``distances[k]`` [cm] of sector k at bearing
``angle_offset + k * increment`` [deg], clockwise from the vehicle's front (``MAV_FRAME_BODY_FRD``)
or from north (``MAV_FRAME_GLOBAL`` / ``MAV_FRAME_LOCAL_NED``, the message's default). A value of
``max_distance + 1`` means no obstacle in range; ``UINT16_MAX`` means unknown. Several messages
with the same ``time_usec`` and different ``angle_offset`` make up one scan of more than 72 sectors.

The scan that comes out is in the body frame FLU (angles counter-clockwise from the front), with
beams from -pi in steps of the sector width, as the simulator's lidar: no obstacle reads as
``max_range``, unknown sectors are flagged so the visible region drops them (as it drops returns
on other robots).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray
from realm_swarm.mavlink_link import UINT16_MAX, mavlink
from realm_swarm.ned import yaw_enu_to_ned

MAX_BEAMS = 3600
"""Finest grid accepted (0.1 deg sectors)."""
NORTH_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_LOCAL_NED)
BODY_FRAMES = (mavlink.MAV_FRAME_BODY_FRD,)


class SectorError(ValueError):
    """An OBSTACLE_DISTANCE or DISTANCE_SENSOR message that cannot be used (the text says why)."""


@dataclass(frozen=True)
class PlanarScan:
    """One assembled scan [m; body frame FLU]."""

    stamp_us: int
    """Sender's timestamp of the readings [us]."""
    angle_min_rad: float
    angle_increment_rad: float
    max_range_m: float
    ranges_m: FloatArray = field(repr=False)
    """(B,) [m]; ``max_range_m`` where nothing was seen."""
    unknown: BoolArray = field(repr=False)
    """(B,) sectors without a reading (to drop)."""


@dataclass
class _Partial:
    stamp_us: int
    increment_deg: float
    max_range_m: float
    ranges: FloatArray
    covered: BoolArray
    unknown: BoolArray


class ObstacleAssembler:
    """Collects OBSTACLE_DISTANCE messages into complete 360-degree ``PlanarScan``s."""

    def __init__(self) -> None:
        self._partial: _Partial | None = None
        self.incomplete = 0
        """Scans abandoned because a newer timestamp came before they covered 360 degrees."""

    def add(
        self,
        time_usec: int,
        distances_cm: list[int],
        increment_deg: float,
        angle_offset_deg: float,
        min_cm: int,
        max_cm: int,
        frame: int,
        yaw_world_rad: float,
    ) -> PlanarScan | None:
        """Add one message (``increment_deg``: ``increment_f`` if non-zero else ``increment``).

        ``yaw_world_rad`` is the vehicle's yaw [rad; world] (used for north-aligned frames).
        Returns the scan once every sector of the grid has been read, else None; raises
        ``SectorError`` for a message that does not describe a scan.
        """
        if not (math.isfinite(increment_deg) and math.isfinite(angle_offset_deg)):
            raise SectorError("increment or angle_offset is not finite")
        if increment_deg < 0:
            raise SectorError("counter-clockwise (negative) increments are not supported")
        beams = round(360.0 / increment_deg) if increment_deg > 0 else 0
        if not 8 <= beams <= MAX_BEAMS or abs(beams * increment_deg - 360.0) > 1e-3 * increment_deg * beams:
            raise SectorError(f"increment {increment_deg} deg does not divide 360 into 8..{MAX_BEAMS} sectors")
        if not 0 < max_cm < UINT16_MAX - 1 or not 0 <= min_cm <= max_cm:
            raise SectorError(f"min/max distance {min_cm}/{max_cm} cm make no sense")
        if frame in BODY_FRAMES:
            front = 0.0
        elif frame in NORTH_FRAMES:
            front = math.degrees(yaw_enu_to_ned(yaw_world_rad))  # bearing of the front, cw from north
        else:
            raise SectorError(f"frame {frame} is not body FRD or north-aligned")
        max_m = max_cm / 100.0
        p = self._partial
        if p is not None and (p.stamp_us != time_usec or p.increment_deg != increment_deg or p.max_range_m != max_m):
            if p.stamp_us != time_usec:
                self.incomplete += 1
            p = None
        if p is None:
            p = _Partial(time_usec, increment_deg, max_m, np.full(beams, max_m), np.zeros(beams, bool),
                         np.zeros(beams, bool))
            self._partial = p
        d = np.asarray(distances_cm, dtype=np.int64)[:beams]  # entries past a full turn are padding
        used = d != UINT16_MAX
        # Bearing clockwise from the front -> FLU angle -bearing -> beam index from -pi.
        bearings = angle_offset_deg + np.arange(d.size) * increment_deg - front
        index = np.mod(np.rint((180.0 - bearings) / increment_deg).astype(np.int64), beams)
        rng = np.where(d > max_cm, max_m, d / 100.0)
        p.ranges[index[used]] = rng[used]
        p.unknown[index[used]] = False
        p.covered[index[used]] = True
        # A sector the sender marks unknown is unknown (not free space), unless another message read it.
        unread = index[~used]
        unread = unread[~p.covered[unread]]
        p.unknown[unread] = True
        p.covered[unread] = True
        if not p.covered.all():
            return None
        self._partial = None
        inc = math.radians(increment_deg)
        return PlanarScan(time_usec, -math.pi, inc, max_m, p.ranges.copy(), p.unknown.copy())


DISTANCE_SENSOR_SECTORS = 8
"""DISTANCE_SENSOR orientations used: MAV_SENSOR_ROTATION_NONE (front) .. YAW_315, 45 degrees apart."""


def distance_sensor_scan(readings: dict[int, tuple[float, float]], stamp_us: int) -> PlanarScan:
    """An 8-beam scan from DISTANCE_SENSOR readings {orientation 0..7: (distance [m], max [m])}.

    Orientation k looks at bearing 45 k degrees clockwise from the front; orientations without
    a reading are unknown. A reading at or beyond its max is "nothing seen".
    """
    max_m = max((m for _, m in readings.values()), default=1.0)
    ranges = np.full(DISTANCE_SENSOR_SECTORS, max_m)
    unknown = np.ones(DISTANCE_SENSOR_SECTORS, dtype=bool)
    for orientation, (dist, cap) in readings.items():
        if not 0 <= orientation < DISTANCE_SENSOR_SECTORS:
            raise SectorError(f"orientation {orientation} is not a planar one")
        j = (4 - orientation) % DISTANCE_SENSOR_SECTORS  # bearing 45 k cw -> FLU index from -pi
        ranges[j] = max_m if dist >= cap else dist
        unknown[j] = False
    return PlanarScan(stamp_us, -math.pi, 2 * math.pi / DISTANCE_SENSOR_SECTORS, max_m, ranges, unknown)
