"""Compiled (numba) pieces of one robot's A_ij row (``edges.edge_row``): its LoS distances and its weights.

The numpy loop spent about 46 us per neighbour on small-array calls round the two compiled
one-query distances it asks for (13 neighbours: 857 us a row, 252 us of it in the distances;
measured in the 16-robot office demo). Here the frame changes and both distances of every
neighbour are one compiled pass round the same kernel (``distance._los_single``). Planar
regions, ``los`` distance only.

The weights (alpha, gamma with its product gradient, the fusion of eq. (6), beta) were some 40
small numpy calls after the distances: 250 us of a 6-neighbour row's 400. ``row_weights_2d``
does them in one pass, operation for operation as ``edges.edge_row``'s numpy path writes them,
so the row comes out the same to the bit where numpy's cos and sin are the C library's (this
machine: no AVX-512; tested against the numpy path).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit

from realm_swarm.arraytypes import FloatArray
from realm_swarm.visibility import VisibleRegion
from realm_swarm.visibility.distance import _los_single


@njit(cache=True, nogil=True)
def _distances_2d(q_i: FloatArray, rot_i: FloatArray, own_n: FloatArray, own_sn: FloatArray, own_so: FloatArray,
                  own_alpha: float, own_two_r: float, q_j: FloatArray, rot_j: FloatArray, cat_n: FloatArray,
                  cat_sn: FloatArray, cat_so: FloatArray, starts: np.ndarray, alphas: FloatArray, two_rs: FloatArray,
                  los_ij: FloatArray, los_ji: FloatArray, grad_body: FloatArray) -> None:  # pragma: no cover - compiled
    """Per neighbour k: dhat_ji (i in j's region) with its gradient in j's body frame, and dhat_ij (j in i's)."""
    q_body = np.empty(2)
    g_body = np.empty(2)
    g_own = np.empty(2)
    for k in range(q_j.shape[0]):
        # q_ji = R_j^T (q_i - q_j) (numpy's R.T @ v sums the same two products: the same to the bit).
        px, py = q_i[0] - q_j[k, 0], q_i[1] - q_j[k, 1]
        q_body[0] = rot_j[k, 0, 0] * px + rot_j[k, 1, 0] * py
        q_body[1] = rot_j[k, 0, 1] * px + rot_j[k, 1, 1] * py
        a, b = starts[k], starts[k + 1]
        los_ji[k] = _los_single(cat_n[a:b], cat_sn[a:b], cat_so[a:b], q_body, alphas[k], two_rs[k], g_body)
        grad_body[k, 0], grad_body[k, 1] = g_body[0], g_body[1]
        # j inside i's own region (fixed in the world: no gradient taken).
        px, py = q_j[k, 0] - q_i[0], q_j[k, 1] - q_i[1]
        q_body[0] = rot_i[0, 0] * px + rot_i[1, 0] * py
        q_body[1] = rot_i[0, 1] * px + rot_i[1, 1] * py
        los_ij[k] = _los_single(own_n, own_sn, own_so, q_body, own_alpha, own_two_r, g_own)


def kernel_arrays(region: VisibleRegion) -> tuple[FloatArray, FloatArray, FloatArray, float, float]:
    """The region's one-query kernel arrays: normals, alpha normals, alpha offsets, alpha, 2 r."""
    k = region._kernel
    return k.normals, k.scaled_normals, k.scaled_offsets, float(k.alpha), 2.0 * float(k.radius)


def distances_2d(q_i: FloatArray, rot_i: FloatArray, region: VisibleRegion, q_j: FloatArray, rot_j: FloatArray,
                 regions: list[VisibleRegion]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """dhat_ij (m,), dhat_ji (m,) and d dhat_ji / d q_i (m, 2) [world] for robot i and its m neighbours.

    ``q_i`` (2,), ``q_j`` (m, 2) [m; world], none equal to ``q_i``; rotations body -> world (2, 2),
    (m, 2, 2); ``regions`` the neighbours' planar regions (body frames).
    """
    m = q_j.shape[0]
    parts = [kernel_arrays(r) for r in regions]
    starts = np.array([0, *itertools.accumulate(a[0].shape[0] for a in parts)], dtype=np.int64)
    if m:
        cat_n = np.concatenate([a[0] for a in parts])
        cat_sn = np.concatenate([a[1] for a in parts])
        cat_so = np.concatenate([a[2] for a in parts])
    else:
        cat_n = cat_sn = np.zeros((0, 2))
        cat_so = np.zeros(0)
    alphas = np.array([a[3] for a in parts], dtype=np.float64)
    two_rs = np.array([a[4] for a in parts], dtype=np.float64)
    los_ij, los_ji, grad_body = np.zeros(m), np.zeros(m), np.zeros((m, 2))
    own_n, own_sn, own_so, own_alpha, own_two_r = kernel_arrays(region)
    _distances_2d(q_i, np.ascontiguousarray(rot_i, dtype=np.float64), own_n, own_sn, own_so, own_alpha, own_two_r,
                  np.ascontiguousarray(q_j, dtype=np.float64), rot_j, cat_n, cat_sn, cat_so, starts, alphas, two_rs,
                  los_ij, los_ji, grad_body)
    # Back to the world frame with numpy's own R_j @ g: it runs through BLAS, whose fused multiply-adds
    # round differently from two products and a sum (45 % of random cases differ in the last bit).
    grad_ji = np.array([rot_j[k] @ grad_body[k] for k in range(m)]).reshape(m, 2)
    return los_ij, los_ji, grad_ji


@njit(cache=True, nogil=True)
def any_coincident(q_i: FloatArray, q_j: FloatArray) -> bool:  # pragma: no cover - compiled
    """Whether some row of ``q_j`` (m, 2) is at distance 0 from ``q_i`` (2,), as numpy's norm would say."""
    for k in range(q_j.shape[0]):
        dx, dy = q_i[0] - q_j[k, 0], q_i[1] - q_j[k, 1]
        if math.sqrt(dx * dx + dy * dy) == 0.0:
            return True
    return False


@njit(cache=True, nogil=True)
def _ramp(x: float, lo: float, hi: float, gain: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """``weights._ramp_up`` for one value, the same operations in the same order."""
    s = (x - lo) / (hi - lo)
    s = min(max(s, 0.0), 1.0)
    value = 0.5 * gain * (1.0 - math.cos(math.pi * s))
    slope = 0.5 * gain * math.pi / (hi - lo) * math.sin(math.pi * s) if lo < x < hi else 0.0
    return value, slope


@njit(cache=True, nogil=True)
def _row_weights_2d(q_i: FloatArray, q_j: FloatArray, gammas: FloatArray, obstacle: FloatArray, d_obs: float,
                    los_ij: FloatArray, los_ji: FloatArray, grad_ji: FloatArray, p: FloatArray,
                    weight: FloatArray, gradient: FloatArray, alpha: FloatArray, beta: FloatArray, gamma: FloatArray,
                    fused: FloatArray) -> float:  # pragma: no cover - compiled
    """Fill the row's arrays; returns gamma_i (-1: a neighbour coincides with the robot; -2: a + b + 2c <= 0).

    ``p``: comm min, max, k_alpha, collision min, max, k_gamma, LoS min, max, k_s, fusion c.
    ``d_obs`` < 0: no obstacle point.
    """
    m = q_j.shape[0]
    n = m + (1 if d_obs >= 0.0 else 0)
    factors = np.empty(n)
    slopes = np.empty((n, 2))
    unit = np.empty((m, 2))
    dalpha = np.empty(m)
    gstar = np.empty(m)
    for k in range(m):
        dx, dy = q_i[0] - q_j[k, 0], q_i[1] - q_j[k, 1]
        d = math.sqrt(dx * dx + dy * dy)  # numpy's norm of a 2-vector: the sum of the two squares
        if d == 0.0:
            return -1.0
        unit[k, 0], unit[k, 1] = dx / d, dy / d
        up, slope = _ramp(d, p[0], p[1], p[2])
        alpha[k], dalpha[k] = p[2] - up, -slope
        g, dg = _ramp(d, p[3], p[4], p[5])
        gstar[k] = g
        factors[k] = g
        slopes[k, 0], slopes[k, 1] = dg * unit[k, 0], dg * unit[k, 1]
    if d_obs >= 0.0:
        g, dg = _ramp(d_obs, p[3], p[4], p[5])
        factors[m] = g
        slopes[m, 0] = dg * (q_i[0] - obstacle[0]) / d_obs
        slopes[m, 1] = dg * (q_i[1] - obstacle[1]) / d_obs
    # gamma_i = prod_k f_k and its gradient sum_k (prod_{l != k} f_l) df_k, from prefix and suffix products.
    gamma_i = 1.0
    dgx = dgy = 0.0
    if n:
        prefix = np.empty(n)
        suffix = np.empty(n)
        prefix[0] = 1.0
        run = 1.0
        for k in range(n - 1):
            run = run * factors[k] if k else factors[0]
            prefix[k + 1] = run
        suffix[n - 1] = 1.0
        run = 1.0
        for k in range(n - 1, 0, -1):
            run = run * factors[k] if k < n - 1 else factors[n - 1]
            suffix[k - 1] = run
        for k in range(n):
            others = prefix[k] * suffix[k]
            dgx += others * slopes[k, 0]
            dgy += others * slopes[k, 1]
        gamma_i = factors[0]
        for k in range(1, n):
            gamma_i *= factors[k]
    c = p[9]
    floor = -c + 1e-9
    for k in range(m):
        rest = gammas[k] / gstar[k] if gstar[k] > 0.0 else 0.0  # gamma_{j/i}
        a, b = los_ij[k], los_ji[k]
        a = a if a >= floor or a != a else floor  # np.maximum: NaN stays NaN
        b = b if b >= floor or b != b else floor
        s = a + b + 2.0 * c
        if s <= 0.0:  # only for a fusion c so large that c - 1e-9 rounds to c
            return -2.0
        fused[k] = (2.0 * a * b + c * (a + b)) / s
        dfused = 2.0 * (a + c) ** 2 / s**2
        value, dbeta = _ramp(fused[k], p[6], p[7], p[8])
        seen = los_ij[k] >= p[6] and los_ji[k] >= p[6]
        beta[k] = value if seen else 0.0
        dbeta_dq = dbeta * dfused if seen else 0.0
        gamma[k] = gamma_i * rest
        weight[k] = alpha[k] * beta[k] * gamma[k]
        bg, ab, ag = beta[k] * gamma[k], alpha[k] * beta[k], alpha[k] * gamma[k]
        gradient[k, 0] = bg * (dalpha[k] * unit[k, 0]) + ab * (rest * dgx) + ag * (dbeta_dq * grad_ji[k, 0])
        gradient[k, 1] = bg * (dalpha[k] * unit[k, 1]) + ab * (rest * dgy) + ag * (dbeta_dq * grad_ji[k, 1])
    return gamma_i


def row_weights_2d(q_i: FloatArray, q_j: FloatArray, gammas: FloatArray, obstacle: FloatArray | None,
                   d_obs: float, los_ij: FloatArray, los_ji: FloatArray, grad_ji: FloatArray,
                   params: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
                                                FloatArray, float]:
    """weight, gradient (m, 2), alpha, beta, gamma, fused and gamma_i of a planar row with the realm fusion.

    ``params`` as ``_row_weights_2d`` takes them; ``obstacle`` (2,) [m; world] at ``d_obs`` from
    the robot, or None. Raises ``ValueError`` when a neighbour coincides with the robot.
    """
    m = q_j.shape[0]
    weight, alpha, beta, gamma, fused = (np.zeros(m) for _ in range(5))
    gradient = np.zeros((m, 2))
    gamma_i = _row_weights_2d(q_i, q_j, gammas, _NO_OBSTACLE if obstacle is None else obstacle,
                              -1.0 if obstacle is None else d_obs, los_ij, los_ji, grad_ji, params,
                              weight, gradient, alpha, beta, gamma, fused)
    if gamma_i == -1.0:
        raise ValueError("neighbours: a neighbour's position coincides with this robot's")
    if gamma_i == -2.0:
        raise ValueError(f"fusion: a + b + 2c must be > 0 (c = {params[9]})")
    return weight, gradient, alpha, beta, gamma, fused, gamma_i


_NO_OBSTACLE = np.zeros(2)


def warm_up() -> None:
    """Compile now, not on a robot's first control tick."""
    scan = np.full(36, 5.0)
    region = VisibleRegion.from_scan(scan, np.linspace(-np.pi, np.pi, 36, endpoint=False), 10.0, 150.0)
    q_j = np.array([[1.0, 0.5]])
    any_coincident(np.zeros(2), q_j)
    los_ij, los_ji, grad_ji = distances_2d(np.zeros(2), np.eye(2), region, q_j, np.eye(2)[None], [region])
    params = np.array([10.0, 14.0, 1.0, 0.5, 1.2, 1.0, 0.2, 4.0, 1.0, 3.0])
    params.setflags(write=False)  # as ``edges._kernel_params`` hands them over (numba types read-only apart)
    row_weights_2d(np.zeros(2), q_j, np.ones(1), np.array([0.0, -0.8]), 0.8, los_ij, los_ji, grad_ji, params)
