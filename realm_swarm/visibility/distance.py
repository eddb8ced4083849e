"""Distances of a query to a flipped hull given as facets n_k . x <= b_k.

All functions take queries ``q`` (M, D) [m; region's body frame] and return values
(M,) and gradients dvalue/dq (M, D) [body frame], exact for the smooth formulas:
the log-sum-exp is evaluated with its maximum subtracted, and gradients go through
the flip Jacobian (2r/|q|) I - (2r/|q|^3) q q^T - I.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from realm_swarm.arraytypes import FloatArray


def facet_distances(normals: FloatArray, offsets: FloatArray, flipped: FloatArray) -> FloatArray:
    """Signed distances d_k = n_k . q' - b_k (M, K) of flipped queries (M, D)."""
    d: FloatArray = flipped @ normals.T - offsets
    return d


def _flip_rows(q: FloatArray, radius: float) -> tuple[FloatArray, FloatArray]:
    rho = np.linalg.norm(q, axis=1)
    return q * (2.0 * radius / rho - 1.0)[:, None], rho


def _back_through_flip(q: FloatArray, rho: FloatArray, grad_flipped: FloatArray, radius: float) -> FloatArray:
    """Chain rule g^T J for rows of q with the (symmetric) flip Jacobian J."""
    qg = np.einsum("ij,ij->i", q, grad_flipped)
    out: FloatArray = (2.0 * radius / rho - 1.0)[:, None] * grad_flipped - (2.0 * radius / rho**3 * qg)[:, None] * q
    return out


def _softmax_rows(d: FloatArray, alpha: float) -> tuple[FloatArray, FloatArray]:
    """Return (LSE_alpha(d) per row, softmax weights per row), max subtracted."""
    m = d.max(axis=1)
    e = np.exp(alpha * (d - m[:, None]))
    s = e.sum(axis=1)
    return m + np.log(s) / alpha, e / s[:, None]


def d_star(
    normals: FloatArray, offsets: FloatArray, q: FloatArray, radius: float, alpha: float
) -> tuple[FloatArray, FloatArray]:
    """Eq. (1): (1/alpha) log sum_k exp(alpha d_k) and its gradient w.r.t. q."""
    flipped, rho = _flip_rows(q, radius)
    lse, w = _softmax_rows(facet_distances(normals, offsets, flipped), alpha)
    return lse, _back_through_flip(q, rho, w @ normals, radius)


def los_distance(
    normals: FloatArray, offsets: FloatArray, q: FloatArray, radius: float, alpha: float
) -> tuple[FloatArray, FloatArray]:
    """Eq. (3): LSE(d_k) * sum_k w_k cos(theta_k), w = softmax(alpha d), and its gradient.

    cos(theta_k) = n_r . n_k with n_r = q'/|q'|. With n_hat = sum w_k n_k and
    C = sum w_k cos(theta_k), the gradient w.r.t. q' is
    C n_hat + LSE [ (n_hat - C n_r)/|q'| + alpha (sum_k w_k cos(theta_k) n_k - C n_hat) ]
    (the third term as finite differences confirm, not as printed in eq. (4)).
    """
    flipped, rho = _flip_rows(q, radius)
    lse, w = _softmax_rows(facet_distances(normals, offsets, flipped), alpha)
    fnorm = np.maximum(np.linalg.norm(flipped, axis=1), 1e-300)
    n_r = flipped / fnorm[:, None]
    cos = n_r @ normals.T
    wcos = w * cos
    c_hat = wcos.sum(axis=1)
    n_hat = w @ normals
    grad_f = c_hat[:, None] * n_hat + lse[:, None] * (
        (n_hat - c_hat[:, None] * n_r) / fnorm[:, None] + alpha * (wcos @ normals - c_hat[:, None] * n_hat)
    )
    return lse * c_hat, _back_through_flip(q, rho, grad_f, radius)


class SingleQueryKernel:
    """Precomputed facet arrays for fast one-query LoS distances (the control hot path).

    Holds alpha n_k and alpha b_k; one query is then one compiled pass over the facets
    (``_los_single``): about 1 us against 26 us for the numpy version of the same sums,
    and a control tick asks 2 per neighbour.
    """

    def __init__(self, normals: FloatArray, offsets: FloatArray, radius: float, alpha: float) -> None:
        """Precompute for facets ``normals`` (K, D), ``offsets`` (K,)."""
        self.alpha = alpha
        self.radius = radius
        self.normals = np.ascontiguousarray(normals, dtype=np.float64)
        self.scaled_normals = alpha * self.normals
        self.scaled_offsets = np.ascontiguousarray(alpha * offsets, dtype=np.float64)
        self.dim = normals.shape[1]

    def los_distance(self, q: FloatArray) -> tuple[float, FloatArray]:
        """Same value and gradient as ``los_distance`` for one query q (D,) [m; body frame]."""
        grad = np.empty(self.dim)
        value = _los_single(self.normals, self.scaled_normals, self.scaled_offsets, q, self.alpha,
                            2.0 * self.radius, grad)
        return float(value), grad


@njit(cache=True, nogil=True)
def visible_single(normals: FloatArray, offsets: FloatArray, q: FloatArray,
                   two_r: float) -> bool:  # pragma: no cover - compiled
    """Whether one query q (D,) [m; body frame, not the viewpoint] is outside the flipped hull.

    The same test as ``VisibleRegion.is_visible`` (max_k n_k . q' - b_k > 0, q' the flip of
    q) in one compiled pass: the guard asks it for every tree neighbour several times a tick.
    """
    rho2 = 0.0
    for d in range(q.shape[0]):
        rho2 += q[d] * q[d]
    return _outside(normals, offsets, q, two_r / np.sqrt(rho2) - 1.0)


@njit(cache=True, nogil=True)
def _outside(normals: FloatArray, offsets: FloatArray, q: FloatArray, scale: float) -> bool:  # pragma: no cover
    """Whether the flip q * scale of one query q (D,) lies outside some facet (n_k . q' - b_k > 0)."""
    for k in range(normals.shape[0]):
        dot = 0.0
        for d in range(q.shape[0]):
            dot += normals[k, d] * (q[d] * scale)
        if dot - offsets[k] > 0.0:
            return True
    return False


@njit(cache=True, nogil=True)
def visible_rows(normals: FloatArray, offsets: FloatArray, q: FloatArray, two_r: float,
                 out: np.ndarray) -> int:  # pragma: no cover - compiled
    """``visible_single`` for each row of q (M, D) into ``out`` (M,) bool; 0, or why the queries are bad.

    Returns 1 if a coordinate is NaN or inf, 2 if a row is the viewpoint (``out`` is then
    incomplete). The rows' flip is computed as the numpy path does (q (2r/|q| - 1)).
    """
    dim = q.shape[1]
    for m in range(q.shape[0]):
        rho2 = 0.0
        for d in range(dim):
            v = q[m, d]
            if not np.isfinite(v):
                return 1
            rho2 += v * v
        if rho2 == 0.0:
            return 2
        out[m] = _outside(normals, offsets, q[m], two_r / np.sqrt(rho2) - 1.0)
    return 0


@njit(cache=True, nogil=True)
def _los_single(normals: FloatArray, scaled_normals: FloatArray, scaled_offsets: FloatArray, q: FloatArray,
                alpha: float, two_r: float, grad: FloatArray) -> float:  # pragma: no cover - compiled
    """``los_distance`` for one query; writes the gradient into ``grad`` (D,), returns the value.

    With e_k = exp(alpha d_k - max) the softmax weights are e_k / sum e: the sums below
    are sum e_k, sum e_k n_k, sum e_k alpha (n_k . q') and sum e_k alpha (n_k . q') n_k.
    """
    dim = q.shape[0]
    nfac = scaled_normals.shape[0]
    rho2 = 0.0
    for d in range(dim):
        rho2 += q[d] * q[d]
    rho = np.sqrt(rho2)
    scale = two_r / rho - 1.0
    fnorm = max(abs(two_r - rho), 1e-300)
    ad = np.empty(nfac)
    top = -np.inf
    for k in range(nfac):
        dot = 0.0
        for d in range(dim):
            dot += scaled_normals[k, d] * q[d]
        ad[k] = dot * scale - scaled_offsets[k]
        top = max(top, ad[k])
    total = 0.0
    t_cos = 0.0
    s_n = np.zeros(dim)
    s_cn = np.zeros(dim)
    for k in range(nfac):
        e = np.exp(ad[k] - top)
        ec = e * (ad[k] + scaled_offsets[k])
        total += e
        t_cos += ec
        for d in range(dim):
            s_n[d] += e * normals[k, d]
            s_cn[d] += ec * normals[k, d]
    lse = (top + np.log(total)) / alpha
    norm_c = alpha * total * fnorm
    c_hat = t_cos / norm_c
    qg = 0.0
    for d in range(dim):
        nh = s_n[d] / total
        wc = s_cn[d] / norm_c
        g = c_hat * nh + lse * ((nh - c_hat * q[d] * scale / fnorm) / fnorm + alpha * (wc - c_hat * nh))
        grad[d] = g
        qg += q[d] * g
    k_back = two_r / (rho2 * rho) * qg
    for d in range(dim):
        grad[d] = scale * grad[d] - k_back * q[d]
    return float(lse * c_hat)


def warm_up() -> None:
    """Compile ``_los_single``, ``visible_single`` and ``visible_rows`` now (numba), not on a robot's first tick."""
    normals = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    SingleQueryKernel(normals, np.full(4, 300.0), 150.0, 1.0).los_distance(np.array([1.0, 0.5]))
    visible_single(normals, np.full(4, 300.0), np.array([1.0, 0.5]), 300.0)
    visible_rows(normals, np.full(4, 300.0), np.array([[1.0, 0.5]]), 300.0, np.empty(1, dtype=np.bool_))
