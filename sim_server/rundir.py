"""The truth side of the run directory: ``metrics.jsonl`` per tick and ``summary.json``.

Field names follow ../shared/DESIGN.md; ``true_los`` (pairs in true line of sight, at any
range) is extra, for judging the agents' edges. Agent-side fields (``weighted_lambda2``,
``lambda2_est``, estimator errors, control step times, bytes, false edges, goals) are
``null`` here until the agents report them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from sim_server.sim import Observation

COVERAGE_TARGET = 0.9


def tick_record(obs: Observation, collisions: int) -> dict[str, Any]:
    """The ``metrics.jsonl`` line for one tick."""
    return {
        "t": round(obs.t_s, 9),
        "tick": obs.tick,
        "positions": {str(i): [float(x), float(y)] for i, (x, y) in enumerate(obs.positions)},
        "true_edges": [list(e) for e in obs.truth.edges],
        "true_los": [[int(i), int(j)] for i, j in zip(*np.nonzero(np.triu(obs.truth.los, k=1)), strict=True)],
        "true_connected": obs.truth.connected,
        "true_lambda2": obs.truth.lambda2,
        "weighted_lambda2": None,
        "lambda2_est": {},
        "coverage": obs.coverage,
        "collisions": collisions,
    }


class Summary:
    """Accumulates the truth fields of ``summary.json`` tick by tick."""

    def __init__(self, robots: int, dt_s: float) -> None:
        self.robots = robots
        self.dt_s = dt_s
        self.ticks = 0
        self.connected_ticks = 0
        self.los_loss_events = 0
        self.min_lambda2 = math.inf
        self.coverage = 0.0
        self.time_to_90: float | None = None
        self._was_connected = True

    def add(self, obs: Observation) -> None:
        """Count one tick's truth."""
        self.ticks += 1
        connected = obs.truth.connected
        self.connected_ticks += int(connected)
        # One event each time the true graph splits (not per tick it stays split).
        self.los_loss_events += int(self._was_connected and not connected)
        self._was_connected = connected
        self.min_lambda2 = min(self.min_lambda2, obs.truth.lambda2)
        self.coverage = obs.coverage
        if self.time_to_90 is None and obs.coverage >= COVERAGE_TARGET:
            self.time_to_90 = obs.t_s

    def to_dict(self, **extra: Any) -> dict[str, Any]:
        """The summary, with the sim's counters in ``extra`` (collisions, missed ticks, status...)."""
        out: dict[str, Any] = {
            "robots": self.robots,
            "sim_time_s": round(self.ticks * self.dt_s, 9),
            "ticks": self.ticks,
            "connected_fraction": self.connected_ticks / self.ticks if self.ticks else None,
            "los_loss_events": self.los_loss_events,
            "min_true_lambda2": self.min_lambda2 if self.ticks else None,
            "false_edges": None,
            "collisions": 0,
            "coverage": self.coverage,
            "time_to_coverage_90_s": self.time_to_90,
            "goals_reached": None,
            "goals_total": None,
            "lambda2_est_rel_error_p50": None,
            "lambda2_est_rel_error_p95": None,
            "lambda2_one_tick_late_rel_error_p95": None,
            "trusted_fraction": None,
            "control_step_ms_p50": None,
            "control_step_ms_p99": None,
            "bytes_per_robot_per_s": None,
            "invalid_messages": 0,
            "missed_ticks": 0,
        }
        out.update(extra)
        return out


class RunDir:
    """A run directory being written: ``config.toml``, ``logs/``, ``metrics.jsonl``, ``summary.json``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        (self.path / "logs").mkdir(parents=True, exist_ok=True)
        # Line-buffered: progress readers and tests follow the file while the run goes on.
        self._metrics: TextIO = (self.path / "metrics.jsonl").open("w", encoding="utf-8", buffering=1)

    def write_config(self, text: str) -> None:
        """Store the resolved config."""
        (self.path / "config.toml").write_text(text, encoding="utf-8")

    def write_tick(self, record: dict[str, Any]) -> None:
        """Append one tick to ``metrics.jsonl``."""
        self._metrics.write(json.dumps(record, separators=(",", ":")) + "\n")

    def write_summary(self, summary: dict[str, Any]) -> None:
        """Write ``summary.json`` (atomically, so a reader never sees half of it)."""
        tmp = self.path / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        tmp.replace(self.path / "summary.json")

    def close(self) -> None:
        """Flush and close ``metrics.jsonl``."""
        self._metrics.close()
