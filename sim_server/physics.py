"""Single-integrator motion with speed limit and collision stops."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray, Points
from sim_server.world import World

SUBSTEP_OF_RADIUS = 0.25
"""Obstacle clearance is checked every ``0.25 r`` along a move: a disc can then graze a
corner by at most r (1 - sqrt(1 - 1/64)), under 1% of its radius."""


@dataclass(frozen=True)
class MoveResult:
    """Outcome of one physics step for N robots."""

    positions: Points
    """(N, 2) new positions [m; world]."""
    speed_clipped: BoolArray
    """(N,) True where the command exceeded U_max and was scaled down."""
    blocked_obstacle: BoolArray
    """(N,) True where the move would have hit an obstacle; that robot stayed put."""
    blocked_robot: BoolArray
    """(N,) True where the move would have hit another robot; that robot stayed put."""


def clip_speed(velocities: Points, u_max: float) -> tuple[Points, BoolArray]:
    """Scale each velocity (N, 2) [m/s] down to at most ``u_max``; return it and the clipped mask."""
    speed = np.hypot(velocities[:, 0], velocities[:, 1])
    over = speed > u_max
    scale = np.where(over, u_max / np.where(over, speed, 1.0), 1.0)
    return velocities * scale[:, None], over


def move(world: World, positions: Points, velocities: Points, dt_s: float, u_max: float, radius_m: float) -> MoveResult:
    """q(t+1) = q(t) + dt u with |u| <= U_max; a move into an obstacle or a robot is cancelled.

    The disc is swept: obstacle clearance >= radius at sub-steps of a quarter radius and
    a clear centre path (no tunnelling through thin walls); for robot pairs, the closest
    approach during the step must not go below 2 r while the gap is shrinking (so robots
    that start too close may still move apart). Cancelling one move can cause a conflict
    with a robot that stays put, so conflicts are resolved until none is left.
    """
    u, clipped = clip_speed(velocities, u_max)
    step = dt_s * u
    length = np.hypot(step[:, 0], step[:, 1])
    moving = length > 0.0
    blocked_obs = np.zeros(positions.shape[0], dtype=bool)
    if moving.any():
        idx = np.flatnonzero(moving)
        subs = np.maximum(np.ceil(length[idx] / (SUBSTEP_OF_RADIUS * radius_m)), 1).astype(np.intp)
        owner = np.repeat(np.arange(idx.size), subs)
        frac = (np.arange(subs.sum()) - np.repeat(np.cumsum(subs) - subs, subs) + 1) / np.repeat(subs, subs)
        samples = positions[idx][owner] + frac[:, None] * step[idx][owner]
        ok_sample = world.clearance(samples) >= radius_m
        ok = np.logical_and.reduceat(ok_sample, np.cumsum(subs) - subs)
        ok &= world.segment_clear(positions[idx], positions[idx] + step[idx])
        blocked_obs[idx] = ~ok
    blocked_rob = np.zeros(positions.shape[0], dtype=bool)
    for _ in range(positions.shape[0] + 1):
        disp = np.where((blocked_obs | blocked_rob)[:, None], 0.0, step)
        clash = _pair_clashes(positions, disp, radius_m) & moving & ~blocked_obs & ~blocked_rob
        if not clash.any():
            break
        blocked_rob |= clash
    final = np.where((blocked_obs | blocked_rob)[:, None], positions, positions + step)
    return MoveResult(final, clipped, blocked_obs, blocked_rob)


def _pair_clashes(positions: Points, disp: Points, radius_m: float) -> BoolArray:
    """(N,) robots whose displacement (N, 2) brings some pair closer than 2 r while closing in."""
    rel = positions[:, None, :] - positions[None, :, :]  # (N, N, 2)
    drel = disp[:, None, :] - disp[None, :, :]
    dd = np.einsum("ijk,ijk->ij", drel, drel)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(-np.einsum("ijk,ijk->ij", rel, drel) / dd, 0.0, 1.0)
    s = np.where(dd > 0, s, 0.0)
    closest = rel + s[..., None] * drel
    gap = np.hypot(closest[..., 0], closest[..., 1])
    closing = np.einsum("ijk,ijk->ij", rel, drel) < 0.0
    bad = (gap < 2.0 * radius_m) & closing
    np.fill_diagonal(bad, False)
    movers = np.hypot(disp[:, 0], disp[:, 1]) > 0.0
    # Both movers of a clashing pair stop; a parked robot is not "blocked".
    out: BoolArray = bad.any(axis=1) & movers
    return out


def speed(velocities: Points) -> FloatArray:
    """(N,) speed [m/s]."""
    out: FloatArray = np.hypot(velocities[:, 0], velocities[:, 1])
    return out
