"""Real-time team benchmark: sim + N robot processes at 10 Hz on this machine."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "demo.toml"
"""The navigation scenario (robot 0 follows goals, the rest keep LoS): the estimator is measured in motion."""

CASES: tuple[tuple[int, str], ...] = ((4, "auto"), (8, "auto"), (16, "auto"), (16, "sync"))


def run(
    print_fn: Callable[[str], None] = print, cases: tuple[tuple[int, str], ...] = CASES, sim_s: float = 30.0
) -> list[dict[str, object]]:
    """Launch each (team size, exchange) in real time; print missed ticks, estimator error, CPU and traffic."""
    print_fn(
        f"{'real-time team, office, 10 Hz, leader moving':<46} {'N':>3} {'exchange':>9} {'missed ticks':>13} "
        f"{'late robot-ticks':>16} {'l2 err p50/p95':>15} {'trusted':>8} {'1 tick late':>12} {'CPU/robot':>10} "
        f"{'running':>8} {'sim':>6} {'B/robot/s':>10} {'step p99 ms':>12}"
    )
    out_rows = []
    for n, exchange in cases:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            subprocess.run(
                [sys.executable, "-m", "realm_swarm.cli", "launch", str(CONFIG), "--out", str(out), "--no-record",
                 "--no-plots",
                 "--set", f"robots.count={n}", "--set", f"run.duration_s={sim_s}", "--set", "run.lockstep=false",
                 "--set", f'agent.exchange="{exchange}"'],
                capture_output=True, text=True, timeout=900,
            )
            s = json.loads((out / "summary.json").read_text())
        resolved = exchange if exchange != "auto" else ("pipelined" if n > 8 else "sync")
        p50, p95 = s.get("lambda2_est_rel_error_p50"), s.get("lambda2_est_rel_error_p95")
        err_s = f"{p50:.1%}/{p95:.1%}" if p50 is not None and p95 is not None else "never trusted"
        ticks = max(int(s["ticks"]), 1)
        late = s.get("late_robot_ticks") or 0
        cpu = s.get("robot_cpu_fraction_mean")
        step = s.get("control_step_ms_p99")
        print_fn(
            f"{'launch ' + s.get('status', '?'):<46} {n:>3} {resolved:>9} {s['missed_ticks']:>6}/{ticks:<6} "
            f"{late / (ticks * n):>16.2%} {err_s:>15} {_pct(s.get('trusted_fraction')):>8} "
            f"{_pct(s.get('lambda2_one_tick_late_rel_error_p95')):>12} "
            f"{cpu if cpu is not None else float('nan'):>10.3f} {_num(s.get('robot_cpu_fraction_running_mean')):>8} "
            f"{_num(s.get('sim_cpu_fraction_running')):>6} {s.get('bytes_per_robot_per_s') or 0:>10.0f}"
            f" {step if step is not None else float('nan'):>12.1f}"
        )
        if s.get("error"):
            print_fn(f"  run failed: {s['error']}")
        out_rows.append({"robots": n, "exchange": resolved, **s})
    print_fn("(missed ticks: the sim ran late, or some robot's command for the tick was not in by its end;")
    print_fn(" CPU/robot includes start-up; running (robots) and sim: CPU per wall second from the first tick on;")
    print_fn(" l2 err: trusted estimates against lambda2 of the agents' own A_ij;")
    print_fn(" trusted: share of robot-ticks with a trusted estimate; 1 tick late: p95 relative error of the")
    print_fn(" exact lambda2 of the previous tick's A_ij against this tick's, the floor of an estimate one tick old;")
    print_fn(" no recorder: it is a viewer's tool, and it costs about 12% of a core in real time)")
    return out_rows


def _pct(value: object) -> str:
    return f"{value:.1%}" if isinstance(value, float) else "-"


def _num(value: object) -> str:
    return f"{value:.3f}" if isinstance(value, float) else "-"
