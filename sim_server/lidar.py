"""Planar 360 degree lidar: world hits, other robots' bodies marked, seeded range noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray, Points
from realm_swarm.validate import positive_scalar
from sim_server import polygons_jit
from sim_server.world import World


@dataclass(frozen=True)
class LidarSpec:
    """Beam count, max range [m] and Gaussian range noise std [m] (0 = exact)."""

    beams: int = 360
    max_range_m: float = 10.0
    noise_std_m: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.beams, int) or not 8 <= self.beams <= 8192:
            raise ValueError(f"lidar.beams: must be an integer in [8, 8192], got {self.beams!r}")
        positive_scalar("lidar.max_range_m", self.max_range_m)
        positive_scalar("lidar.noise_std_m", self.noise_std_m, allow_zero=True)

    @property
    def angles(self) -> FloatArray:
        """(B,) beam angles [rad; body frame], from -pi in steps of 2 pi / B."""
        out: FloatArray = -np.pi + np.arange(self.beams, dtype=np.float64) * (2.0 * np.pi / self.beams)
        return out


@dataclass(frozen=True)
class Scans:
    """One tick of scans for N robots."""

    ranges_m: FloatArray
    """(N, B) range [m]; ``max_range_m`` means no return."""
    robot_hit: BoolArray
    """(N, B) True where the return is another robot's body (the agent drops these)."""


def scan_all(
    world: World,
    positions: Points,
    yaws: FloatArray,
    spec: LidarSpec,
    robot_radius_m: float,
    rng: np.random.Generator,
) -> Scans:
    """Scan from every robot at ``positions`` (N, 2) [m; world] with headings ``yaws`` (N,) [rad]."""
    world_angles = yaws[:, None] + spec.angles[None, :]
    dirs = np.stack((np.cos(world_angles), np.sin(world_angles)), axis=-1)
    ranges = world.cast(positions, dirs, spec.max_range_m)
    body = polygons_jit.robot_bodies(positions, dirs, robot_radius_m)
    robot_hit = body < ranges
    ranges = np.minimum(ranges, body)
    returned = ranges < spec.max_range_m
    if spec.noise_std_m > 0.0:
        noisy = ranges + rng.normal(0.0, spec.noise_std_m, size=ranges.shape)
        ranges = np.where(returned, np.maximum(noisy, 1e-3), ranges)
    # A return stays a return after float32 on the wire (and after noise): keep it a
    # float32 step below max range.
    ranges = np.where(returned, np.minimum(ranges, spec.max_range_m * (1.0 - 1e-6)), ranges)
    return Scans(ranges, robot_hit)


def robot_bodies_reference(positions: Points, dirs: FloatArray, radius: float) -> FloatArray:
    """(N, B) distance along each robot's beams (N, B, 2) to the nearest other robot's disc; inf if none.

    The numpy reference of ``polygons_jit.robot_bodies`` (which the sim uses).
    """
    n = positions.shape[0]
    out = np.full(dirs.shape[:2], np.inf)
    if n < 2:
        return out
    rel = positions[None, :, :] - positions[:, None, :]  # (N, N, 2): i -> j
    proj = np.einsum("ibk,ijk->ibj", dirs, rel)  # (N, B, N)
    dist2 = np.einsum("ijk,ijk->ij", rel, rel)[:, None, :]
    disc = proj * proj - (dist2 - radius * radius)
    near = proj - np.sqrt(np.maximum(disc, 0.0))
    ok = (disc >= 0.0) & (near > 0.0)
    ok &= ~np.eye(n, dtype=bool)[:, None, :]
    hit: FloatArray = np.where(ok, near, np.inf).min(axis=2)
    return hit
