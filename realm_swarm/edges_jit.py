"""Compiled (numba) LoS distances of one robot's A_ij row: ``edges.edge_row``'s per-neighbour loop.

The numpy loop spent about 46 us per neighbour on small-array calls round the two compiled
one-query distances it asks for (13 neighbours: 857 us a row, 252 us of it in the distances;
measured in the 16-robot office demo). Here the frame changes and both distances of every
neighbour are one compiled pass round the same kernel (``distance._los_single``). The weights
stay numpy: numpy's vectorised cos and sin differ from the compiled ones in the last bit, and
the row is meant to be the same to the bit (tested). Planar regions, ``los`` distance only.
"""

from __future__ import annotations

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
    starts = np.zeros(m + 1, dtype=np.int64)
    np.cumsum([a[0].shape[0] for a in parts], out=starts[1:])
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


def warm_up() -> None:
    """Compile now, not on a robot's first control tick."""
    scan = np.full(36, 5.0)
    region = VisibleRegion.from_scan(scan, np.linspace(-np.pi, np.pi, 36, endpoint=False), 10.0, 150.0)
    distances_2d(np.zeros(2), np.eye(2), region, np.array([[1.0, 0.5]]), np.eye(2)[None], [region])
