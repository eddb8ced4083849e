"""The paper's navigation scenario in lockstep: robot processes over Zenoh vs the centralized reference.

Both controllers run as real processes, and for both the processes must track the centralized
reference (exact lambda2/v2, in process) within 0.5 m over the first 200 ticks and reach the
same goals.
"""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from agents.harness import InProcessTeam
from realm_swarm.config import load_config
from sim_server.sim import load_world

DEMO = Path(__file__).resolve().parents[2] / "configs" / "demo.toml"
TICKS = 250


@pytest.fixture(scope="module", params=["paper", "realm"])
def runs(tmp_path_factory, request):
    tmp = tmp_path_factory.mktemp("nav")
    overrides = [f"run.duration_s={TICKS / 10}", f'run.swarm="t{uuid.uuid4().hex[:8]}"',
                 f'agent.controller="{request.param}"']
    out = tmp / "run"
    args = [sys.executable, "-m", "realm_swarm.cli", "launch", str(DEMO), "--lockstep", "--out", str(out),
            "--no-record", "--no-plots"]  # the recorder and plots have tests of their own (test_viz)
    for o in overrides:
        args += ["--set", o]
    done = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:]
    distributed = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    summary = json.loads((out / "summary.json").read_text())
    cfg = load_config(DEMO, overrides)
    team = InProcessTeam(cfg, load_world(cfg, DEMO.parent), centralized=True)
    central = [team.step() for _ in range(TICKS)]
    same = InProcessTeam(cfg, load_world(cfg, DEMO.parent))  # the distributed estimator, in one process
    harness = [same.sim.positions.copy()]  # metrics line t: the positions after t ticks
    for _ in range(TICKS - 1):
        same.step()
        harness.append(same.sim.positions.copy())
    return distributed, summary, central, team, request.param, harness


def test_navigation_keeps_true_los_with_no_collisions_and_no_false_edges(runs):
    distributed, summary, _, _, _, _ = runs
    assert len(distributed) == TICKS
    assert all(line["true_connected"] for line in distributed)
    assert summary["connected_fraction"] == 1.0
    assert summary["collisions"] == 0 and summary["false_edges"] == 0
    assert summary["missed_ticks"] == 0 and summary["invalid_messages"] == 0
    assert summary["goals_total"] == 5
    # The leader makes progress toward its first goal (5.5, 19.5) from (5.5, 8.0).
    assert distributed[-1]["positions"]["0"][1] > distributed[0]["positions"]["0"][1] + 3.0


def test_robot_processes_follow_the_centralized_reference(runs):
    distributed, summary, central, team, _, _ = runs
    deviation = [
        max(np.hypot(*(np.array(line["positions"][str(i)]) - entry.obs.positions[i])) for i in range(4))
        for line, entry in zip(distributed[:200], central[:200], strict=True)
    ]
    # Both within 0.5 m for the first 200 ticks (the bound). realm's discrete choices
    # (slide side, step cut, turned step) flip on small differences, so it holds only because
    # lockstep runs two estimator periods per tick and the slide past a teammate is continuous
    # (median 4.6 m apart over 250 ticks without them; 0.24 m at most with them, in process).
    assert max(deviation) < 0.5, [round(d, 2) for d in deviation]
    assert all(entry.obs.truth.connected for entry in central)
    reached_central = sum(node.goals_reached for node in team.nodes)
    assert summary["goals_reached"] == reached_central


def test_robot_processes_repeat_the_in_process_team_to_the_bit(runs):
    # The same distributed controller in one process (the harness delivers in id order) and as
    # robot processes over Zenoh (arrival order varies): neighbours are kept and summed in id
    # order, so a lockstep run of processes is the same run, to the last bit, every time.
    distributed, _, _, _, _, harness = runs
    for tick, (line, pos) in enumerate(zip(distributed[1:], harness[1:], strict=True), start=1):
        got = [line["positions"][str(i)] for i in range(4)]
        assert got == pos.tolist(), tick
