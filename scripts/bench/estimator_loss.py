"""The distributed lambda2/v2 estimator under message loss: office exploration, in process.

Runs ``configs/explore.toml`` (4 robots, office) with ``agents.harness.InProcessTeam``: every
message goes through its bytes and the agents' radio filter, so ``radio.loss`` drops it as the
real transport would. Radio delay is not modelled here (the in-process team is lockstep with
no clock between sender and receiver); ``realm launch`` runs are needed for that.

Per (loss, seed) it prints one JSON line: trusted fraction of robot-ticks, relative error of
each robot's lambda2 estimate against the centralized lambda2 of the A_ij the robots report
(on ticks where that lambda2 > 0.05), distance travelled per robot, coverage, the true
connected fraction and collisions.

    python scripts/bench/estimator_loss.py --ticks 600 --loss 0 0.1 0.2 --seeds 1 2
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from agents.harness import InProcessTeam
from realm_swarm.config import load_config
from sim_server.sim import load_world

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "explore.toml"


def run(loss: float, seed: int, ticks: int, config: Path, overrides: list[str]) -> dict[str, object]:
    """One run; returns its numbers."""
    cfg = load_config(config, [f"radio.loss={loss}", f"run.seed={seed}", *overrides])
    team = InProcessTeam(cfg, load_world(cfg), seed=seed)
    trusted = robot_ticks = connected = 0
    rel_err: list[float] = []
    travelled = np.zeros(cfg.robots.count)
    last = None
    start = time.perf_counter()
    for _ in range(ticks):
        entry = team.step()
        pos = np.asarray(entry.obs.positions, dtype=float)
        if last is not None:
            travelled += np.hypot(*(pos - last).T)
        last = pos
        connected += bool(entry.obs.truth.connected)
        ref = entry.weighted_lambda2
        for tel in entry.telemetry:
            robot_ticks += 1
            trusted += bool(tel.trusted)
            if ref > 0.05:
                rel_err.append(abs(tel.lambda2_est - ref) / ref)
    err = np.array(rel_err) if rel_err else np.array([np.nan])
    return {
        "loss": loss, "seed": seed, "ticks": ticks,
        "trusted_fraction": round(trusted / max(robot_ticks, 1), 4),
        "lambda2_rel_err_p50": round(float(np.nanpercentile(err, 50)), 4),
        "lambda2_rel_err_p95": round(float(np.nanpercentile(err, 95)), 4),
        "travelled_m_mean": round(float(travelled.mean()), 2),
        "coverage": round(float(team.sim.coverage.fraction), 4),
        "connected_fraction": round(connected / ticks, 4),
        "collisions": int(team.sim.counters.collisions),
        "wall_s": round(time.perf_counter() - start, 1),
    }


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run every (loss, seed), print one JSON line each."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=600)
    p.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.1, 0.2])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    p.add_argument("--config", type=Path, default=CONFIG)
    p.add_argument("--set", dest="overrides", action="append", default=[], help="section.key=value")
    a = p.parse_args(argv)
    if a.ticks < 1:
        p.error("--ticks: must be >= 1")
    for loss in a.loss:
        if not 0.0 <= loss < 1.0:
            p.error(f"--loss: {loss} is not in [0, 1)")
    for loss in a.loss:
        for seed in a.seeds:
            print(json.dumps(run(loss, seed, a.ticks, a.config, a.overrides)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
