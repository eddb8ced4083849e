"""A run's ``metrics.jsonl`` as arrays (no plotting here).

Fields missing from older runs (``uc_norm``, ``un_norm``, ``leader``) come back as NaN.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from realm_swarm.arraytypes import FloatArray


@dataclass(frozen=True)
class RunSeries:
    """Per-tick series of one run; robot-indexed arrays are (T, N) with NaN where a robot did not report."""

    t_s: FloatArray
    """(T,) sim time [s]."""
    positions: FloatArray
    """(T, N, 2) [m; world]."""
    true_lambda2: FloatArray
    weighted_lambda2: FloatArray
    lambda2_est: FloatArray
    uc_norm: FloatArray
    """(T, N) |u_c| [m/s]."""
    un_norm: FloatArray
    """(T, N) |u_n| [m/s]."""
    leader: FloatArray
    """(T,) leader id (NaN: none reported)."""
    coverage: FloatArray
    true_edges: list[list[tuple[int, int]]]
    true_connected: np.ndarray

    @property
    def robots(self) -> int:
        """Team size N."""
        return int(self.positions.shape[1])


def _num(value: object) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan


def load(path: Path) -> RunSeries:
    """Read ``metrics.jsonl`` (a partial last line is ignored); ValueError if it has no complete tick."""
    records = []
    with path.open(encoding="utf-8") as f:
        for line in f:
            if not line.endswith("\n"):
                break
            records.append(json.loads(line))
    if not records:
        raise ValueError(f"{path}: no complete tick")
    n = max(len(r["positions"]) for r in records)
    t = len(records)

    def per_robot(name: str) -> FloatArray:
        out = np.full((t, n), np.nan)
        for k, r in enumerate(records):
            for key, value in (r.get(name) or {}).items():
                i = int(key)
                if i < n:
                    out[k, i] = _num(value)
        return out

    pos = np.full((t, n, 2), np.nan)
    for k, r in enumerate(records):
        for key, xy in r["positions"].items():
            pos[k, int(key)] = xy[:2]
    return RunSeries(
        t_s=np.array([_num(r["t"]) for r in records]),
        positions=pos,
        true_lambda2=np.array([_num(r.get("true_lambda2")) for r in records]),
        weighted_lambda2=np.array([_num(r.get("weighted_lambda2")) for r in records]),
        lambda2_est=per_robot("lambda2_est"),
        uc_norm=per_robot("uc_norm"),
        un_norm=per_robot("un_norm"),
        leader=np.array([_num(r.get("leader")) for r in records]),
        coverage=np.array([_num(r.get("coverage")) for r in records]),
        true_edges=[[(int(e[0]), int(e[1])) for e in r.get("true_edges", [])] for r in records],
        true_connected=np.array([bool(r.get("true_connected")) for r in records]),
    )
