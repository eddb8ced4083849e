"""The distributed estimator alone, under message loss, on recorded weight sequences.

Closed-loop runs diverge (the controller's discrete choices flip on tiny estimate
differences), so two estimator versions are best compared on the same inputs: this records
the symmetrised A_ij the robots of an office exploration report every tick (in-process
team, no loss; cached in ``--cache``) and replays them to four ``FiedlerEstimator``s, four
rounds per tick as the sync exchange runs them, dropping every estimator message with
probability ``loss``. Error is |lambda2_est - lambda2(A_t)| / lambda2(A_t) on ticks with
lambda2(A_t) > 0.05 after tick 50, for every robot and for the trusted ones.

    python scripts/bench/estimator_replay.py --loss 0 0.1 0.2 --seeds 1 2 --ticks 600
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from pathlib import Path

import numpy as np

from realm_swarm.connectivity import fiedler
from realm_swarm.estimator import FiedlerEstimator

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "explore.toml"


def record(seed: int, ticks: int) -> list[np.ndarray]:
    """The (4, 4) symmetrised weights of every tick of a lossless exploration run."""
    from agents.harness import InProcessTeam
    from realm_swarm.config import load_config
    from sim_server.sim import load_world

    cfg = load_config(CONFIG, [f"run.seed={seed}"])
    team = InProcessTeam(cfg, load_world(cfg), seed=seed)
    n = cfg.robots.count
    out = []
    for _ in range(ticks):
        entry = team.step()
        a = np.zeros((n, n))
        for tel in entry.telemetry:
            for j, w in tel.row.items():
                a[tel.robot_id, j] += 0.5 * w
                a[j, tel.robot_id] += 0.5 * w
        out.append(a)
    return out


def replay(seq: list[np.ndarray], loss: float, seed: int) -> dict[str, float]:
    """Four estimators on ``seq``, four rounds a tick, each message lost with probability ``loss``."""
    n = seq[0].shape[0]
    rng = np.random.default_rng(seed)
    ests = [FiedlerEstimator(i, n, np.random.default_rng(7919 + i)) for i in range(n)]
    errors: list[float] = []
    trusted: list[float] = []
    for t, a in enumerate(seq):
        for r in range(n):
            for e in ests:
                e.round = t * n + r
            msgs = {e.robot_id: e.vars() for e in ests}
            for e in ests:
                i = e.robot_id
                heard = {j: msgs[j] for j in range(n) if j != i and a[i, j] > 0 and rng.random() >= loss}
                e.update({j: float(a[i, j]) for j in range(n) if a[i, j] > 0}, heard)
        lam = fiedler(a)[0]
        if lam > 0.05 and t > 50:
            for e in ests:
                err = abs(e.lambda2 - lam) / lam
                errors.append(err)
                if e.trusted:
                    trusted.append(err)
    tr = np.array(trusted) if trusted else np.array([np.nan])
    return {
        "trusted_fraction": round(len(trusted) / max(len(errors), 1), 4),
        "err_p50": round(float(np.median(errors)), 4), "err_p95": round(float(np.percentile(errors, 95)), 4),
        "trusted_err_p50": round(float(np.nanmedian(tr)), 4),
        "trusted_err_p95": round(float(np.nanpercentile(tr, 95)), 4),
    }


def main(argv: list[str] | None = None) -> int:
    """Record (or load) the sequences, replay every (loss, run seed, loss seed), print JSON lines."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=600)
    p.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.1, 0.2])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="exploration run seeds")
    p.add_argument("--loss-seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--cache", type=Path, default=Path("runs/bench/estimator_replay.pkl"))
    a = p.parse_args(argv)
    if a.ticks < 60:
        p.error("--ticks: must be >= 60")
    for loss in a.loss:
        if not 0.0 <= loss < 1.0:
            p.error(f"--loss: {loss} is not in [0, 1)")
    cache: dict[tuple[int, int], list[np.ndarray]] = {}
    if a.cache.exists():
        cache = pickle.loads(a.cache.read_bytes())
    for seed in a.seeds:
        if (seed, a.ticks) not in cache:
            cache[(seed, a.ticks)] = record(seed, a.ticks)
            a.cache.parent.mkdir(parents=True, exist_ok=True)
            a.cache.write_bytes(pickle.dumps(cache))
    for loss in a.loss:
        for seed in a.seeds:
            rows = [replay(cache[(seed, a.ticks)], loss, s) for s in a.loss_seeds]
            mean = {k: round(float(np.mean([r[k] for r in rows])), 4) for k in rows[0]}
            print(json.dumps({"loss": loss, "seed": seed, **mean}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
