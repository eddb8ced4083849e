"""Weighted-graph connectivity: Laplacian, Fiedler pair, its gradient, the velocity.

Degenerate cases are part of the contract (after networkx's
``algebraic_connectivity``): fewer than two nodes raises, a disconnected graph gives
lambda2 = 0.0 exactly, n = 2 has the closed form lambda2 = 2 A_01, v2 = (1, -1)/sqrt 2.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.sparse.csgraph import connected_components

from realm_swarm.arraytypes import FloatArray, Vector
from realm_swarm.validate import finite_array, finite_scalar, positive_scalar


def _adjacency(name: str, adjacency: Any) -> FloatArray:
    a = finite_array(name, adjacency, ndim=2)
    n = a.shape[0]
    if a.shape != (n, n):
        raise ValueError(f"{name}: must be square, got shape {a.shape}")
    if not np.allclose(a, a.T, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{name}: must be symmetric")
    off = a[~np.eye(n, dtype=bool)]
    if np.any(off < 0.0):
        raise ValueError(f"{name}: weights must be >= 0")
    return a


def laplacian(adjacency: Any) -> FloatArray:
    """L = D - A (n, n) of a symmetric, non-negative adjacency; the diagonal of A is ignored."""
    a = _adjacency("adjacency", adjacency).copy()
    np.fill_diagonal(a, 0.0)
    lap: FloatArray = np.diag(a.sum(axis=1)) - a
    return lap


def fiedler(adjacency: Any) -> tuple[float, FloatArray]:
    """(lambda2, v2) of the weighted Laplacian; v2 (n,) has unit norm.

    v2's sign is fixed so its first entry above 1e-12 in magnitude is positive. When
    lambda2 is (near) repeated, v2 is one vector of the eigenspace and the gradient
    built from it is not well defined: callers should look at ``spectral_gap``.
    """
    lap = laplacian(adjacency)
    n = lap.shape[0]
    if n < 2:
        raise ValueError(f"adjacency: lambda2 needs at least 2 nodes, got {n}")
    if n == 2:
        return float(-2.0 * lap[0, 1]), np.array([1.0, -1.0]) / np.sqrt(2.0)
    values, vectors = np.linalg.eigh(lap)
    v2 = vectors[:, 1]
    lead = np.flatnonzero(np.abs(v2) > 1e-12)
    if lead.size and v2[lead[0]] < 0:
        v2 = -v2
    linked = -lap > 0.0
    np.fill_diagonal(linked, False)
    components, _ = connected_components(linked, directed=False)
    lambda2 = 0.0 if components > 1 else float(values[1])
    return lambda2, v2


def spectral_gap(adjacency: Any) -> float:
    """lambda3 - lambda2 (0 for n = 2 there is no lambda3, so +inf)."""
    lap = laplacian(adjacency)
    if lap.shape[0] < 3:
        return float("inf")
    values = np.linalg.eigvalsh(lap)
    return float(values[2] - values[1])


def lambda2_gradient(dA_dqi: Any, v2_i: float, v2_neighbours: Any) -> Vector:
    """D lambda2 / d q_i = sum_j dA_ij/dq_i (v2_i - v2_j)^2 over i's neighbours.

    ``dA_dqi`` (m, D) [1/m; world], ``v2_neighbours`` (m,). Exact when only the
    edges incident to i depend on q_i (no coupling through the collision products).
    """
    grads = finite_array("dA_dqi", dA_dqi, ndim=2)
    v_j = finite_array("v2_neighbours", v2_neighbours, ndim=1)
    if v_j.shape[0] != grads.shape[0]:
        raise ValueError(f"v2_neighbours: {v_j.shape[0]} values for {grads.shape[0]} edges")
    v_i = finite_scalar("v2_i", v2_i)
    result: Vector = ((v_i - v_j) ** 2) @ grads
    return result


def lambda2_gradient_full(dA_dq: Any, v2: Any) -> FloatArray:
    """Centralized d lambda2 / d q_k (n, D) from dA_ij/dq_k (n, n, n, D) and v2 (n,).

    d lambda2 = v2^T dL v2 = sum_{i<j} dA_ij (v2_i - v2_j)^2 (simple lambda2).
    """
    grads = finite_array("dA_dq", dA_dq, ndim=4)
    v = finite_array("v2", v2, ndim=1)
    sq = (v[:, None] - v[None, :]) ** 2
    result: FloatArray = 0.5 * np.einsum("ij,ijkd->kd", sq, grads)
    return result


def connectivity_velocity(grad_lambda2: Any, lambda2: float, lambda2_min: float, min_gap: float = 1e-3) -> Vector:
    """u_c = -dV/dlambda2 * d lambda2/dq_i with V = 1/(lambda2 - lambda2_min).

    -dV/dlambda2 = +1/(lambda2 - lambda2_min)^2, so u_c ascends lambda2 (the printed
    eq. (8) carries a sign slip). The gap is floored at ``min_gap`` so the gain stays
    finite at or below the barrier; the combined command is clipped to U_max anyway.
    """
    grad = finite_array("grad_lambda2", grad_lambda2, ndim=1)
    lam = finite_scalar("lambda2", lambda2)
    lam_min = finite_scalar("lambda2_min", lambda2_min)
    gap = max(lam - lam_min, positive_scalar("min_gap", min_gap))
    result: Vector = grad / gap**2
    return result


def combine_command(u_c: Any, u_n: Any, k_c: float, k_n: float, u_max: float) -> Vector:
    """k_c u_c + k_n u_n, scaled down (direction kept) so its norm is at most ``u_max`` [m/s]."""
    c = finite_array("u_c", u_c, ndim=1)
    nav = finite_array("u_n", u_n, ndim=1, last_dim=c.shape[0])
    u = finite_scalar("k_c", k_c) * c + finite_scalar("k_n", k_n) * nav
    limit = positive_scalar("u_max", u_max)
    norm = math.hypot(*u)
    if norm > limit:
        # A hair under the limit: limit / norm rounded up would leave |u| one ulp above U_max,
        # which the sim counts as a clipped (too fast) command (measured: 201 in one demo).
        u = u * (limit / norm * (1.0 - 1e-12))
    return u
