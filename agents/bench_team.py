"""Real-time team benchmark: sim + N robot processes at 10 Hz on this machine."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "office.toml"


def run(print_fn: Callable[[str], None] = print, counts: tuple[int, ...] = (4, 8, 16), sim_s: float = 15.0) -> None:
    """Launch each team size in real time and print missed ticks, estimator error, CPU and traffic."""
    print_fn(
        f"{'real-time team (office, 10 Hz)':<32} {'N':>3} {'missed ticks':>13} {'l2 err p95':>11} "
        f"{'CPU/robot':>10} {'B/robot/s':>10} {'step p99 ms':>12}"
    )
    for n in counts:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            subprocess.run(
                [sys.executable, "-m", "realm_swarm.cli", "launch", str(CONFIG), "--out", str(out),
                 "--set", f"robots.count={n}", "--set", f"run.duration_s={sim_s}"],
                capture_output=True, text=True, timeout=600,
            )
            s = json.loads((out / "summary.json").read_text())
        err = s.get("lambda2_est_rel_error_p95")
        missed = f"{s['missed_ticks']}/{s['ticks']}"
        err_s = f"{err:.2%}" if err is not None else "never trusted"
        cpu = s.get("robot_cpu_fraction_mean")
        step = s.get("control_step_ms_p99")
        cpu_f = cpu if cpu is not None else float("nan")
        step_f = step if step is not None else float("nan")
        print_fn(
            f"{'launch, no goals':<32} {n:>3} {missed:>13} {err_s:>11} {cpu_f:>10.3f} "
            f"{s.get('bytes_per_robot_per_s') or 0:>10.0f} {step_f:>12.1f}"
        )
