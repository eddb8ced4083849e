"""Input checks that raise a ``ValueError`` naming the offending argument."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from realm_swarm.arraytypes import FloatArray


def finite_array(
    name: str,
    value: Any,
    *,
    ndim: int | tuple[int, ...] | None = None,
    last_dim: int | tuple[int, ...] | None = None,
    min_rows: int = 0,
) -> FloatArray:
    """Return ``value`` as a float64 array, or raise naming ``name``.

    ``ndim`` and ``last_dim`` restrict the shape; ``min_rows`` the length of axis 0.
    NaN and inf are always rejected.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if arr.ndim not in allowed:
            raise ValueError(f"{name}: expected {allowed} dimension(s), got shape {arr.shape}")
    if last_dim is not None:
        allowed_d = (last_dim,) if isinstance(last_dim, int) else last_dim
        if arr.ndim == 0 or arr.shape[-1] not in allowed_d:
            raise ValueError(f"{name}: last axis must have size in {allowed_d}, got shape {arr.shape}")
    if arr.ndim > 0 and arr.shape[0] < min_rows:
        raise ValueError(f"{name}: needs at least {min_rows} entries, got {arr.shape[0]}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return arr


def positive_scalar(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float > 0 (or >= 0), or raise naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {x}")
    if x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}: must be {bound}, got {x}")
    return x


def finite_scalar(name: str, value: Any) -> float:
    """Return ``value`` as a finite float, or raise naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not np.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {x}")
    return x
