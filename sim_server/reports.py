"""The agent side of the run directory, from the robots' telemetry (the sim only records it).

Per tick: the centralized lambda2 and v2 of the A_ij the agents report (symmetrised), each
robot's estimate, |u_c| and |u_n| [m/s] per robot, the leader's id (lowest id claiming the
role; null if none), goals reached so far and in all, and false edges (beta_ij > 0 where
the true segment is occluded). Over the run: estimator error percentiles, control step
times, bytes per robot per second.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from realm_swarm.connectivity import fiedler
from realm_swarm.robot_messages import Telemetry
from sim_server.truth import Truth


class AgentReports:
    """Telemetry by tick, and the run-level statistics derived from it."""

    def __init__(self, robots: int, dt_s: float) -> None:
        self.robots = robots
        self.dt_s = dt_s
        self.by_tick: dict[int, dict[int, Telemetry]] = {}
        self.rel_errors: list[float] = []
        self.lag_errors: list[float] = []
        """|lambda2(A_{t-1}) - lambda2(A_t)| / lambda2(A_t): the error of an exact value one tick late."""
        self._last_lambda2: float | None = None
        self.robot_ticks = 0
        self.trusted_ticks = 0
        self.step_ms: list[float] = []
        self.false_edges = 0
        self.bytes_last: dict[int, int] = {}
        self.ticks = 0
        self.reporters: set[int] = set()
        self.goals: dict[int, tuple[int, int]] = {}
        self.goals_left: dict[int, int] = {}
        self.guard_cuts: dict[int, int] = {}
        self.invalid: dict[int, int] = {}
        self.explore: dict[int, str] = {}
        self.unreachable: dict[int, int] = {}
        self.replayed: dict[int, int] = {}
        self.blind_holds: dict[int, int] = {}
        self.body_holds: dict[int, int] = {}
        self.peer_age_max_s = 0.0
        """Oldest neighbour state any robot's command could use in the run [s, sim time]."""
        self.failsafe: dict[int, tuple[int, int]] = {}
        """MAVLink robots: (failsafe holds, link losses) so far."""

    def add(self, tel: Telemetry) -> None:
        """Store one robot's telemetry."""
        self.by_tick.setdefault(tel.tick, {})[tel.robot_id] = tel
        self.reporters.add(tel.robot_id)
        self.bytes_last[tel.robot_id] = max(self.bytes_last.get(tel.robot_id, 0), tel.bytes_sent)
        self.goals[tel.robot_id] = (tel.goals_reached, tel.goals_total)
        self.goals_left[tel.robot_id] = tel.goals_left
        self.guard_cuts[tel.robot_id] = tel.guard_cuts
        self.invalid[tel.robot_id] = tel.invalid_messages
        self.explore[tel.robot_id] = tel.explore
        self.unreachable[tel.robot_id] = tel.goals_unreachable
        self.failsafe[tel.robot_id] = (tel.failsafe_holds, tel.link_losses)
        self.replayed[tel.robot_id] = tel.replayed
        self.blind_holds[tel.robot_id] = tel.blind_holds
        self.body_holds[tel.robot_id] = tel.body_holds

    def all_goals_done(self, robots: int) -> bool:
        """Every robot has reported and has nothing left: goals (it had some) or exploration (done)."""
        total = sum(g[1] for g in self.goals.values())
        explored = self.explore_status() == "complete"
        return len(self.goals_left) == robots and (total > 0 or explored) and not any(self.goals_left.values())

    def explore_status(self) -> str | None:
        """``complete`` (every robot's map shows no reachable frontier), ``incomplete``, or None (not exploring)."""
        states = set(self.explore.values())
        if not states or states == {"off"}:
            return None
        return "complete" if states == {"done"} else "incomplete"

    def has(self, tick: int, robot: int) -> bool:
        """Whether ``robot`` reported ``tick``."""
        return robot in self.by_tick.get(tick, {})

    def record(self, tick: int, truth: Truth) -> dict[str, Any]:
        """The agent fields of ``metrics.jsonl`` for ``tick`` (and count them for the summary)."""
        tels = self.by_tick.pop(tick, {})
        for old in [k for k in self.by_tick if k < tick]:
            del self.by_tick[old]
        self.ticks += 1
        out: dict[str, Any] = {
            "weighted_lambda2": None,
            "weighted_v2": {},
            "lambda2_est": {str(i): t.lambda2_est for i, t in sorted(tels.items())},
            "v2_est": {str(i): t.v2 for i, t in sorted(tels.items())},
            "trusted": {str(i): t.trusted for i, t in sorted(tels.items())},
            "uc_norm": {str(i): t.uc_norm for i, t in sorted(tels.items())},
            "un_norm": {str(i): t.un_norm for i, t in sorted(tels.items())},
            "leader": min((i for i, t in tels.items() if t.role == "leader"), default=None),
            "goals_reached": sum(t.goals_reached for t in tels.values()) if tels else None,
            "goals_total": sum(t.goals_total for t in tels.values()) if tels else None,
            "false_edges": 0,
            "peer_age_s": {str(i): {str(j): a for j, a in t.peer_age_s.items()} for i, t in sorted(tels.items())},
        }
        self.peer_age_max_s = max([self.peer_age_max_s, *(a for t in tels.values() for a in t.peer_age_s.values())])
        if not tels:
            return out
        ids = sorted(tels)
        index = {r: k for k, r in enumerate(ids)}
        a = np.zeros((len(ids), len(ids)))
        false = set()
        for i, t in tels.items():
            self.step_ms.append(t.step_ms)
            for j, w in t.row.items():
                if j in index:
                    a[index[i], index[j]] += 0.5 * w
                    a[index[j], index[i]] += 0.5 * w
            for j, b in t.beta.items():
                if b > 0.0 and 0 <= j < truth.los.shape[0] and not truth.los[i, j]:
                    false.add((min(i, j), max(i, j)))
        self.false_edges += len(false)
        out["false_edges"] = len(false)
        self.robot_ticks += len(tels)
        self.trusted_ticks += sum(1 for t in tels.values() if t.trusted)
        if len(ids) >= 2:
            lam, v2 = fiedler(a)
            out["weighted_lambda2"] = lam
            out["weighted_v2"] = {str(r): float(v2[index[r]]) for r in ids}
            if lam > 1e-9:
                for t in tels.values():
                    if t.trusted:
                        self.rel_errors.append(abs(t.lambda2_est - lam) / lam)
                if self._last_lambda2 is not None:
                    self.lag_errors.append(abs(self._last_lambda2 - lam) / lam)
            self._last_lambda2 = lam
        else:
            self._last_lambda2 = None
        return out

    def summary(self) -> dict[str, Any]:
        """The agent fields of ``summary.json``."""
        def pct(values: list[float], q: float) -> float | None:
            return float(np.percentile(values, q)) if values else None

        sim_s = self.ticks * self.dt_s
        total_bytes = sum(self.bytes_last.values())
        per_robot = total_bytes / max(len(self.bytes_last), 1) / sim_s if sim_s > 0 and self.bytes_last else None
        return {
            "false_edges": self.false_edges,
            "lambda2_est_rel_error_p50": pct(self.rel_errors, 50),
            "lambda2_est_rel_error_p95": pct(self.rel_errors, 95),
            "lambda2_one_tick_late_rel_error_p95": pct(self.lag_errors, 95),
            "trusted_fraction": self.trusted_ticks / self.robot_ticks if self.robot_ticks else None,
            "control_step_ms_p50": pct(self.step_ms, 50),
            "control_step_ms_p99": pct(self.step_ms, 99),
            "bytes_per_robot_per_s": per_robot,
            "goals_reached": sum(g[0] for g in self.goals.values()) if self.goals else None,
            "goals_total": sum(g[1] for g in self.goals.values()) if self.goals else None,
            "agent_invalid_messages": sum(self.invalid.values()),
            "guard_cuts": sum(self.guard_cuts.values()),
            "exploration": self.explore_status(),
            "goals_unreachable": sum(self.unreachable.values()),
            "failsafe_holds": sum(h for h, _ in self.failsafe.values()),
            "link_losses": sum(n for _, n in self.failsafe.values()),
            "replayed_messages": sum(self.replayed.values()),
            "blind_holds": sum(self.blind_holds.values()),
            "body_holds": sum(self.body_holds.values()),
            "peer_age_max_s": self.peer_age_max_s,
        }
