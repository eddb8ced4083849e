"""Scalar edge-weight potentials and LoS-distance fusion, each with its derivatives.

Every function takes floats or arrays (broadcast) and returns the value together with
its derivative(s). Paper references: alpha (comm range) and gamma* (collision) from
the appendix, whose printed labels are swapped; beta is eq. (7); fusion is eq. (6).
The raised cosines use the argument pi (x - lo)/(hi - lo) (the print misplaces pi).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from realm_swarm.arraytypes import FloatArray


def _ramp_up(x: Any, lo: float, hi: float, gain: float) -> tuple[FloatArray, FloatArray]:
    """gain/2 (1 - cos(pi (x - lo)/(hi - lo))) on [lo, hi], 0 below, gain above."""
    xa = np.asarray(x, dtype=np.float64)
    s = np.clip((xa - lo) / (hi - lo), 0.0, 1.0)
    inside = (xa > lo) & (xa < hi)
    value = 0.5 * gain * (1.0 - np.cos(np.pi * s))
    slope = np.where(inside, 0.5 * gain * np.pi / (hi - lo) * np.sin(np.pi * s), 0.0)
    return value, slope


def alpha_comm(d: Any, d_min: float, d_max: float, k_alpha: float) -> tuple[FloatArray, FloatArray]:
    """Communication weight alpha(d) [-] and d alpha/d d [1/m]: k_alpha up to d_min, 0 past d_max."""
    up, slope = _ramp_up(d, d_min, d_max, k_alpha)
    return k_alpha - up, -slope


def gamma_star(d: Any, d_min: float, d_max: float, k_gamma: float) -> tuple[FloatArray, FloatArray]:
    """Collision weight gamma*(d) and its derivative: 0 up to d_min, k_gamma past d_max."""
    return _ramp_up(d, d_min, d_max, k_gamma)


def beta_los(d: Any, d_min: float, d_max: float, k_s: float) -> tuple[FloatArray, FloatArray]:
    """Eq. (7): LoS weight beta(d) of a fused LoS distance and its derivative."""
    return _ramp_up(d, d_min, d_max, k_s)


def fusion(a: Any, b: Any, c: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. (6): ((a + c) b + (b + c) a)/(a + b + 2c), with df/da and df/db.

    df/da = 2 (b + c)^2 / (a + b + 2c)^2 (and symmetrically). For a, b >= -c the value
    lies between min(a, b) and their mean. Defined where a + b + 2c > 0.
    """
    aa = np.asarray(a, dtype=np.float64)
    bb = np.asarray(b, dtype=np.float64)
    s = aa + bb + 2.0 * c
    if np.any(s <= 0.0):
        raise ValueError(f"fusion: a + b + 2c must be > 0 (got a={a}, b={b}, c={c})")
    value = (2.0 * aa * bb + c * (aa + bb)) / s
    return value, 2.0 * (bb + c) ** 2 / s**2, 2.0 * (aa + c) ** 2 / s**2


def softmin(a: Any, b: Any, beta: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """-(1/beta) log(exp(-beta a) + exp(-beta b)) and its partials (stable)."""
    aa = np.asarray(a, dtype=np.float64)
    bb = np.asarray(b, dtype=np.float64)
    lo = np.minimum(aa, bb)
    value = lo - np.log(np.exp(-beta * (aa - lo)) + np.exp(-beta * (bb - lo))) / beta
    da = 1.0 / (1.0 + np.exp(-beta * (bb - aa)))  # = exp(-beta a) / (exp(-beta a) + exp(-beta b))
    return value, da, 1.0 - da
