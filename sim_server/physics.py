"""Single-integrator motion with speed limit and collision stops."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray, Points
from sim_server.world import World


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

    The world check covers the end pose (clearance >= radius) and the straight path (no
    tunnelling through a thin wall). Cancelling one move can cause another conflict with a
    robot that stays put, so robot conflicts are resolved until none is left.
    """
    u, clipped = clip_speed(velocities, u_max)
    moving = np.hypot(u[:, 0], u[:, 1]) > 0.0
    proposed = positions + dt_s * u
    blocked_obs = np.zeros(positions.shape[0], dtype=bool)
    if moving.any():
        idx = np.flatnonzero(moving)
        ok = world.clearance(proposed[idx]) >= radius_m
        ok &= world.segment_clear(positions[idx], proposed[idx])
        blocked_obs[idx] = ~ok
    final = np.where(blocked_obs[:, None], positions, proposed)
    blocked_rob = np.zeros(positions.shape[0], dtype=bool)
    for _ in range(positions.shape[0] + 1):
        gap = np.hypot(*(final[:, None, :] - final[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(gap, np.inf)
        clash = (gap < 2.0 * radius_m).any(axis=1) & moving & ~blocked_obs & ~blocked_rob
        if not clash.any():
            break
        blocked_rob |= clash
        final = np.where(clash[:, None], positions, final)
    return MoveResult(final, clipped, blocked_obs, blocked_rob)


def speed(velocities: Points) -> FloatArray:
    """(N,) speed [m/s]."""
    out: FloatArray = np.hypot(velocities[:, 0], velocities[:, 1])
    return out
