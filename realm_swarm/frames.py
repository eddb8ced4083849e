"""Frame helpers: body <-> world for positions and gradients, in 2D (yaw) and 3D."""

from __future__ import annotations

import numpy as np

from realm_swarm.arraytypes import FloatArray, Rotation, Vector


def rot2(yaw: float) -> Rotation:
    """Rotation (2, 2) taking body-frame vectors to the world frame for heading ``yaw`` [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def rot3_zyx(yaw: float, pitch: float, roll: float) -> Rotation:
    """Rotation (3, 3) body -> world from Z-Y-X Euler angles [rad]."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    result: Rotation = rz @ ry @ rx
    return result


def to_body(point: Vector, origin: Vector, rotation: Rotation) -> Vector:
    """q_ji = R_j^T (q_i - q_j): ``point`` [m; world] in the frame at ``origin`` with ``rotation``."""
    result: Vector = rotation.T @ (point - origin)
    return result


def gradient_to_world(gradient_body: FloatArray, rotation: Rotation) -> FloatArray:
    """D f/d q_i [world] from d f/d q_ji [body of j]: (R_j^T)^T g = R_j g."""
    result: FloatArray = rotation @ gradient_body
    return result


def check_rotation(name: str, rotation: FloatArray, dim: int) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``rotation`` is a proper (dim, dim) rotation."""
    if rotation.shape != (dim, dim):
        raise ValueError(f"{name}: expected shape ({dim}, {dim}), got {rotation.shape}")
    if not np.all(np.isfinite(rotation)):
        raise ValueError(f"{name}: contains NaN or inf")
    if not np.allclose(rotation.T @ rotation, np.eye(dim), atol=1e-6) or np.linalg.det(rotation) < 0:
        raise ValueError(f"{name}: not a proper rotation matrix")
