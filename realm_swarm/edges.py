"""One robot's row of the weighted graph: A_ij = alpha_ij beta_ij gamma_ij and dA_ij/dq_i.

Robot i needs, per one-hop neighbour j, only what j broadcasts: position, rotation,
visible region and gamma_j (the product of j's collision weights, obstacle included).

Which dependence is differentiated: robot i moves only through q_ji = R_j^T (q_i - q_j)
(i inside j's region), as in the paper. i's own region is treated as fixed in the
world, so d dhat_ij / d q_i = 0: differentiating it with the hull frozen in i's body
frame would drag the occluders along with i and point the wrong way at corners.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from realm_swarm import edges_jit
from realm_swarm.arraytypes import FloatArray, Rotation, Vector
from realm_swarm.frames import gradient_to_world, to_body
from realm_swarm.validate import finite_array
from realm_swarm.visibility import VisibleRegion
from realm_swarm.weights import alpha_comm, beta_los, fusion, gamma_star, softmin


@dataclass(frozen=True)
class EdgeParams:
    """Potential parameters. Distances in metres, LoS distances in flipped-space metres."""

    comm_min_m: float = 10.0
    comm_max_m: float = 14.0
    k_alpha: float = 1.0
    coll_min_m: float = 0.5
    coll_max_m: float = 1.2
    k_gamma: float = 1.0
    los_min: float = 0.2
    los_max: float = 4.0
    k_s: float = 1.0
    fusion: Literal["realm", "softmin"] = "realm"
    fusion_c: float = 3.0
    softmin_beta: float = 3.0
    distance: Literal["los", "dstar"] = "los"

    def __post_init__(self) -> None:
        """Reject inconsistent ranges and unknown variants, naming the field."""
        for lo, hi in (("comm_min_m", "comm_max_m"), ("coll_min_m", "coll_max_m"), ("los_min", "los_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (np.isfinite(a) and np.isfinite(b) and 0.0 <= a < b):
                raise ValueError(f"{lo}/{hi}: need 0 <= {lo} < {hi}, got {a} and {b}")
        for name in ("k_alpha", "k_gamma", "k_s", "softmin_beta"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be > 0, got {value}")
        if not (np.isfinite(self.fusion_c) and self.fusion_c >= 0.0):
            raise ValueError(f"fusion_c: must be >= 0, got {self.fusion_c}")
        if self.fusion not in ("realm", "softmin"):
            raise ValueError(f"fusion: must be 'realm' or 'softmin', got {self.fusion!r}")
        if self.distance not in ("los", "dstar"):
            raise ValueError(f"distance: must be 'los' or 'dstar', got {self.distance!r}")


@dataclass(frozen=True)
class Neighbour:
    """What robot i knows of neighbour j (all world frame)."""

    position: Vector
    """q_j [m; world]."""
    rotation: Rotation
    """R_j (D, D), body -> world, of the pose the region was built at."""
    region: VisibleRegion
    """j's visible region in its body frame."""
    gamma: float
    """gamma_j: product of j's collision weights over its neighbours and obstacle [-]."""
    region_origin: Vector | None = None
    """Where j's region is anchored [m; world]; defaults to ``position``."""


@dataclass(frozen=True)
class EdgeRow:
    """Robot i's edges to its m neighbours; arrays are (m,) or (m, D) [world frame]."""

    weight: FloatArray
    gradient: FloatArray
    """dA_ij/dq_i (m, D)."""
    alpha: FloatArray
    beta: FloatArray
    gamma: FloatArray
    los_ij: FloatArray
    """dhat_ij: j inside i's region."""
    los_ji: FloatArray
    """dhat_ji: i inside j's region."""
    fused: FloatArray
    gamma_i: float
    """Product of i's collision weights (neighbours and obstacle), to broadcast."""


def _distance(region: VisibleRegion, q: Vector, kind: str) -> tuple[float, FloatArray]:
    if kind == "los":
        value, grad = region.los_distance(q)
    else:
        value, grad = region.d_star(q)
    return float(value), grad


def edge_row(
    position: Vector,
    rotation: Rotation,
    region: VisibleRegion,
    neighbours: list[Neighbour],
    params: EdgeParams,
    obstacle: Vector | None = None,
    region_origin: Vector | None = None,
    compiled: bool = True,
) -> EdgeRow:
    """A_ij and dA_ij/dq_i for robot i at ``position`` (D,) [m; world] with ``rotation``.

    ``obstacle`` (D,) [m; world] is i's nearest obstacle point, a static virtual
    neighbour in gamma_i. ``region_origin`` anchors i's own region (default: i's
    position). Raises ``ValueError`` for coincident robots or non-finite input.
    ``compiled``: with planar regions and the ``los`` distance the per-neighbour distances
    take one compiled pass (``edges_jit``, the same to the bit), and with the realm fusion so do the
    weights (``edges_jit.row_weights_2d``); False asks each region and computes the weights with numpy.
    """
    q_i = finite_array("position", position, ndim=1, last_dim=region.dim)
    dim = q_i.shape[0]
    own_origin = q_i if region_origin is None else finite_array("region_origin", region_origin, ndim=1)
    m = len(neighbours)
    try:
        q_j = np.array([nb.position for nb in neighbours], dtype=np.float64).reshape(m, dim)
    except ValueError:
        raise ValueError(f"neighbour.position: expected {m} positions of shape ({dim},)") from None
    if not np.isfinite(q_j).all():
        raise ValueError("neighbour.position: contains NaN or inf")
    fast = (compiled and dim == 2 and params.distance == "los" and region_origin is None
            and all(nb.region_origin is None and nb.region.dim == 2 for nb in neighbours))
    compiled_weights = fast and params.fusion == "realm"
    if compiled_weights:
        coincident = edges_jit.any_coincident(q_i, q_j)
    else:
        diff = q_i - q_j
        dist = np.linalg.norm(diff, axis=1)
        coincident = bool(np.any(dist == 0.0))
    if coincident:
        raise ValueError("neighbours: a neighbour's position coincides with this robot's")
    for nb in neighbours:
        if not np.isfinite(nb.gamma) or nb.gamma < 0.0:
            raise ValueError(f"neighbours: gamma {nb.gamma} must be finite and >= 0")
    gammas = np.array([nb.gamma for nb in neighbours], dtype=np.float64)
    p_obs, d_obs = None, -1.0
    if obstacle is not None:
        p_obs = finite_array("obstacle", obstacle, ndim=1, last_dim=dim)
        d_obs = math.hypot(*(q_i - p_obs))
        if d_obs == 0.0:
            raise ValueError("obstacle: coincides with the robot's position")
    if compiled_weights:
        rot_j = np.array([nb.rotation for nb in neighbours], dtype=np.float64).reshape(m, 2, 2)
        los_ij, los_ji, grad_ji = edges_jit.distances_2d(q_i, rotation, region, q_j, rot_j,
                                                         [nb.region for nb in neighbours])
        weight, gradient, alpha, beta, gamma, fused, gamma_i = edges_jit.row_weights_2d(
            q_i, q_j, gammas, p_obs, d_obs, los_ij, los_ji, grad_ji, _kernel_params(params))
        return EdgeRow(weight, gradient, alpha, beta, gamma, los_ij, los_ji, fused, gamma_i)

    unit = diff / dist[:, None] if m else diff
    alpha, dalpha = alpha_comm(dist, params.comm_min_m, params.comm_max_m, params.k_alpha)
    gstar, dgstar = gamma_star(dist, params.coll_min_m, params.coll_max_m, params.k_gamma)
    factors = list(gstar)
    slopes = [dgstar[k] * unit[k] for k in range(m)]
    if p_obs is not None:
        g_obs, dg_obs = gamma_star(d_obs, params.coll_min_m, params.coll_max_m, params.k_gamma)
        factors.append(float(g_obs))
        slopes.append(float(dg_obs) * (q_i - p_obs) / d_obs)
    gamma_i, dgamma_i = _product_and_gradient(np.asarray(factors, dtype=np.float64), slopes, dim)

    if fast:
        rot_j = np.array([nb.rotation for nb in neighbours], dtype=np.float64).reshape(m, 2, 2)
        los_ij, los_ji, grad_ji = edges_jit.distances_2d(q_i, rotation, region, q_j, rot_j,
                                                         [nb.region for nb in neighbours])
    else:
        los_ij, los_ji, grad_ji = _distances(q_i, own_origin, rotation, region, q_j, neighbours, params)
    gamma_rest = np.where(gstar > 0.0, gammas / np.where(gstar > 0.0, gstar, 1.0), 0.0)  # gamma_{j/i}

    fused, dfused = _fuse(los_ij, los_ji, params)
    beta, dbeta = beta_los(fused, params.los_min, params.los_max, params.k_s)
    seen = (los_ij >= params.los_min) & (los_ji >= params.los_min)  # eq. (6) holds only here
    beta = np.where(seen, beta, 0.0)
    dbeta_dq = np.where(seen, dbeta * dfused, 0.0)[:, None] * grad_ji
    gamma = gamma_i * gamma_rest
    dgamma = gamma_rest[:, None] * dgamma_i[None, :]
    dalpha_dq = dalpha[:, None] * unit
    weight = alpha * beta * gamma
    gradient = (
        (beta * gamma)[:, None] * dalpha_dq + (alpha * beta)[:, None] * dgamma + (alpha * gamma)[:, None] * dbeta_dq
    )
    return EdgeRow(weight, gradient, alpha, beta, gamma, los_ij, los_ji, fused, gamma_i)


@functools.lru_cache(maxsize=16)
def _kernel_params(params: EdgeParams) -> FloatArray:
    """The edge parameters as ``edges_jit.row_weights_2d`` takes them (built once per parameter set; read-only)."""
    out = np.array([params.comm_min_m, params.comm_max_m, params.k_alpha, params.coll_min_m, params.coll_max_m,
                    params.k_gamma, params.los_min, params.los_max, params.k_s, params.fusion_c], dtype=np.float64)
    out.setflags(write=False)
    return out


def _distances(q_i: Vector, own_origin: Vector, rotation: Rotation, region: VisibleRegion, q_j: FloatArray,
               neighbours: list[Neighbour], params: EdgeParams) -> tuple[FloatArray, FloatArray, FloatArray]:
    """dhat_ij, dhat_ji and d dhat_ji / d q_i [world] per neighbour, with the regions' own methods."""
    m, dim = q_j.shape
    los_ij, los_ji, grad_ji = np.zeros(m), np.zeros(m), np.zeros((m, dim))
    for k, nb in enumerate(neighbours):
        origin_j = q_j[k] if nb.region_origin is None else np.asarray(nb.region_origin, dtype=np.float64)
        value_ji, g_body = _distance(nb.region, to_body(q_i, origin_j, nb.rotation), params.distance)
        los_ij[k], _ = _distance(region, to_body(q_j[k], own_origin, rotation), params.distance)
        los_ji[k] = value_ji
        grad_ji[k] = gradient_to_world(g_body, nb.rotation)
    return los_ij, los_ji, grad_ji


def _fuse(los_ij: FloatArray, los_ji: FloatArray, params: EdgeParams) -> tuple[FloatArray, FloatArray]:
    """Fused distance and its derivative w.r.t. dhat_ji (the term robot i moves)."""
    if los_ij.shape[0] == 0:
        return los_ij.copy(), los_ij.copy()
    if params.fusion == "softmin":
        value, _, d_ji = softmin(los_ij, los_ji, params.softmin_beta)
        return value, d_ji
    # Outside a + b + 2c > 0 the edge is gated off below anyway; keep the value finite.
    a = np.maximum(los_ij, -params.fusion_c + 1e-9)
    b = np.maximum(los_ji, -params.fusion_c + 1e-9)
    value, _, d_ji = fusion(a, b, params.fusion_c)
    return value, d_ji


def _product_and_gradient(factors: FloatArray, slopes: list[FloatArray], dim: int) -> tuple[float, FloatArray]:
    """prod_k f_k and sum_k (prod_{l != k} f_l) df_k, without dividing by a zero f_k."""
    n = factors.shape[0]
    if n == 0:
        return 1.0, np.zeros(dim)
    prefix = np.concatenate(([1.0], np.cumprod(factors)[:-1]))
    suffix = np.concatenate((np.cumprod(factors[::-1])[::-1][1:], [1.0]))
    others = prefix * suffix
    grad = np.zeros(dim)
    for k in range(n):
        grad += others[k] * slopes[k]
    return float(np.prod(factors)), grad


@dataclass(frozen=True)
class RobotSnapshot:
    """One robot as a centralized reference sees it (world frame)."""

    position: Vector
    rotation: Rotation
    region: VisibleRegion
    obstacle: Vector | None = None
    region_origin: Vector | None = None


def adjacency_matrix(robots: list[RobotSnapshot], params: EdgeParams) -> tuple[FloatArray, FloatArray]:
    """Centralized reference: A (n, n) and dA_ij/dq_i (n, n, D) from every robot's row.

    gamma_j is computed here the way each robot would publish it: over the robots it
    can hear (alpha > 0) plus its obstacle point.
    """
    n = len(robots)
    dim = robots[0].region.dim if n else 2
    pos = np.array([r.position for r in robots], dtype=np.float64).reshape(n, dim)
    gammas = np.ones(n)
    for i, r in enumerate(robots):
        d = np.linalg.norm(pos[i] - np.delete(pos, i, axis=0), axis=1)
        hears = alpha_comm(d, params.comm_min_m, params.comm_max_m, params.k_alpha)[0] > 0.0
        g = gamma_star(d[hears], params.coll_min_m, params.coll_max_m, params.k_gamma)[0]
        gammas[i] = float(np.prod(g))
        if r.obstacle is not None:
            d_obs = math.hypot(*(pos[i] - r.obstacle))
            gammas[i] *= float(gamma_star(d_obs, params.coll_min_m, params.coll_max_m, params.k_gamma)[0])
    weights = np.zeros((n, n))
    grads = np.zeros((n, n, dim))
    for i, r in enumerate(robots):
        others = [j for j in range(n) if j != i]
        d = np.linalg.norm(pos[i] - pos[others], axis=1)
        heard = [
            j
            for j, dj in zip(others, d, strict=True)
            if alpha_comm(dj, params.comm_min_m, params.comm_max_m, params.k_alpha)[0] > 0.0
        ]
        nbs = [
            Neighbour(pos[j], robots[j].rotation, robots[j].region, gammas[j], robots[j].region_origin) for j in heard
        ]
        row = edge_row(pos[i], r.rotation, r.region, nbs, params, r.obstacle, r.region_origin)
        weights[i, heard] = row.weight
        grads[i, heard] = row.gradient
    return weights, grads
