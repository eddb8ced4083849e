"""Estimator benchmark: rounds to 1% error for N robots on an in-process bus, next to the central solve."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from realm_swarm.connectivity import fiedler
from realm_swarm.estimator import FiedlerEstimator


def _graph(n: int, rng: np.random.Generator) -> np.ndarray:
    while True:
        a = np.triu(rng.uniform(0.05, 1.0, (n, n)) * (rng.random((n, n)) < min(0.45, 3.0 / n)), 1)
        a = a + a.T
        if fiedler(a)[0] > 1e-3:
            return a


def rounds_to_one_percent(adj: np.ndarray, seed: int, max_rounds: int = 20000) -> tuple[int, float]:
    """(rounds until every robot is within 1% of lambda2 with |cos(v2)| >= 0.99, seconds per round)."""
    n = adj.shape[0]
    lam, v2 = fiedler(adj)
    ests = [FiedlerEstimator(i, n, np.random.default_rng(seed * 1000 + i)) for i in range(n)]
    nbr_ids = [np.flatnonzero(adj[i] > 0) for i in range(n)]
    start = time.perf_counter()
    for r in range(1, max_rounds + 1):
        msgs = [e.vars() for e in ests]
        for e, ids in zip(ests, nbr_ids, strict=True):
            e.update({int(j): float(adj[e.robot_id, j]) for j in ids}, {int(j): msgs[j] for j in ids})
        if r % ests[0].period == 0:
            x = np.array([e.v2 for e in ests])
            err = max(abs(e.lambda2 - lam) / lam for e in ests)
            cos = abs(float(x @ v2)) / max(float(np.linalg.norm(x)), 1e-300)
            if err <= 0.01 and cos >= 0.99:
                return r, (time.perf_counter() - start) / r
    return max_rounds, (time.perf_counter() - start) / max_rounds


def run(print_fn: Callable[[str], None] = print) -> dict[str, float]:
    """Print rounds and times for N = 4, 8, 16 (median over 5 random graphs)."""
    rng = np.random.default_rng(11)
    print_fn(
        f"{'estimator (in-process bus)':<28} {'N':>3} {'rounds to 1%':>13} {'periods':>12} "
        f"{'us/robot-round':>15} {'central eigh [us]':>18}"
    )
    out: dict[str, float] = {}
    for n in (4, 8, 16):
        rounds, per_round, central = [], [], []
        for k in range(5):
            adj = _graph(n, rng)
            r, t = rounds_to_one_percent(adj, seed=k)
            rounds.append(r)
            per_round.append(t / n * 1e6)
            t0 = time.perf_counter()
            for _ in range(200):
                fiedler(adj)
            central.append((time.perf_counter() - t0) / 200 * 1e6)
        med = float(np.median(rounds))
        print_fn(
            f"{'flooding power iteration':<28} {n:>3} {med:>13.0f} {med / n:>12.1f} "
            f"{np.median(per_round):>15.1f} {np.median(central):>18.1f}"
        )
        out[f"rounds_{n}"] = med
    return out
