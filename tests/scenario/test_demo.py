"""``realm demo`` (what ``make demo`` runs): the office explored by 4 robot processes, lockstep.

The whole exploration takes about 3 min here, so this runs its first 15 s of sim time from a
directory outside the project (the demo finds its scenario in the project's ``configs/``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
import uuid

TICKS = 150


def test_realm_demo_explores_the_office_with_four_robot_processes_in_lockstep(tmp_path):
    out = tmp_path / "run"
    args = [sys.executable, "-m", "realm_swarm.cli", "demo", "--out", str(out), "--no-record", "--no-plots", "--quiet",
            "--set", f"run.duration_s={TICKS / 10}", "--set", f'run.swarm="t{uuid.uuid4().hex[:8]}"']
    done = subprocess.run(args, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert f"run directory: {out}" in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    cfg = tomllib.loads((out / "config.toml").read_text())
    assert cfg["world"]["builtin"] == "office" and cfg["explore"]["enabled"] and cfg["run"]["lockstep"]
    assert cfg["agent"]["exchange"] == "pipelined"
    assert summary["status"] == "completed" and summary["robots"] == 4 and summary["ticks"] == TICKS
    assert summary["connected_fraction"] == 1.0 and summary["collisions"] == 0 and summary["false_edges"] == 0
    assert summary["missed_ticks"] == 0 and summary["invalid_messages"] == 0
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    # The team is exploring: the map it has seen grows from the start's.
    assert lines[-1]["coverage"] > lines[0]["coverage"] + 0.03


def test_realm_demo_names_the_demos_it_knows():
    done = subprocess.run([sys.executable, "-m", "realm_swarm.cli", "demo", "nowhere"], capture_output=True, text=True)
    assert done.returncode == 2 and "invalid choice" in done.stderr and "corners" in done.stderr
