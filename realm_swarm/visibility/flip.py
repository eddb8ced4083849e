"""Spherical flipping q' = 2r q/|q| - q and its Jacobian (Katz et al. 2007)."""

from __future__ import annotations

import numpy as np

from realm_swarm.arraytypes import FloatArray


def spherical_flip(points: FloatArray, radius: float) -> FloatArray:
    """Flip ``points`` (N, D) [m; viewpoint frame] about the sphere of ``radius`` [m].

    The map is an involution for |q| < 2r and keeps each point on its ray from the
    viewpoint. Points at the viewpoint are undefined; callers reject them first.
    """
    norms = np.linalg.norm(points, axis=-1, keepdims=True)
    result: FloatArray = points * (2.0 * radius / norms - 1.0)
    return result


def flip_jacobian(q: FloatArray, radius: float) -> FloatArray:
    """Jacobian dq'/dq (D, D) of the flip at ``q`` (D,) [m]; symmetric.

    (2r/|q|) I - (2r/|q|^3) q q^T - I: tangential motion is magnified by
    (2r - |q|)/|q| and radial motion reversed.
    """
    rho = float(np.linalg.norm(q))
    dim = q.shape[0]
    jac: FloatArray = (2.0 * radius / rho - 1.0) * np.eye(dim) - (2.0 * radius / rho**3) * np.outer(q, q)
    return jac
