"""Distances of a query to a flipped hull given as facets n_k . x <= b_k.

All functions take queries ``q`` (M, D) [m; region's body frame] and return values
(M,) and gradients dvalue/dq (M, D) [body frame], exact for the smooth formulas:
the log-sum-exp is evaluated with its maximum subtracted, and gradients go through
the flip Jacobian (2r/|q|) I - (2r/|q|^3) q q^T - I.
"""

from __future__ import annotations

import numpy as np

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

    Holds alpha n_k, alpha b_k and [n_k, 1]; one query then needs one mat-vec, one
    exp and one (2, K) x (K, D+1) product, the rest is scalar arithmetic on D values.
    """

    def __init__(self, normals: FloatArray, offsets: FloatArray, radius: float, alpha: float) -> None:
        """Precompute for facets ``normals`` (K, D), ``offsets`` (K,)."""
        self.alpha = alpha
        self.radius = radius
        self.scaled_normals = alpha * normals
        self.scaled_offsets = alpha * offsets
        self.extended = np.column_stack((normals, np.ones(normals.shape[0])))
        self.dim = normals.shape[1]

    def los_distance(self, q: FloatArray) -> tuple[float, FloatArray]:
        """Same value and gradient as ``los_distance`` for one query q (D,) [m; body frame]."""
        alpha, two_r, dim = self.alpha, 2.0 * self.radius, self.dim
        qs = q.tolist()
        rho2 = sum(x * x for x in qs)
        rho = rho2**0.5
        scale = two_r / rho - 1.0
        fnorm = max(abs(two_r - rho), 1e-300)
        ad = self.scaled_normals @ (q * scale) - self.scaled_offsets  # alpha d_k
        m = ad.max()
        e = np.exp(ad - m)
        weights = np.empty((2, e.shape[0]))
        weights[0] = e
        np.multiply(e, ad + self.scaled_offsets, out=weights[1])  # e_k alpha (n_k . q')
        sums = (weights @ self.extended).tolist()
        total = sums[0][dim]
        lse = (float(m) + np.log(total)) / alpha
        c_hat = sums[1][dim] / (alpha * total * fnorm)
        n_hat = [v / total for v in sums[0][:dim]]
        wcos_n = [v / (alpha * total * fnorm) for v in sums[1][:dim]]
        grad_f = [
            c_hat * nh + lse * ((nh - c_hat * x * scale / fnorm) / fnorm + alpha * (wc - c_hat * nh))
            for nh, x, wc in zip(n_hat, qs, wcos_n, strict=True)
        ]
        qg = sum(x * g for x, g in zip(qs, grad_f, strict=True))
        k = two_r / (rho2 * rho) * qg
        grad = np.array([scale * g - k * x for g, x in zip(grad_f, qs, strict=True)])
        return float(lse * c_hat), grad
