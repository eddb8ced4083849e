"""End to end: the 4-robot navigation demo with every robot flying a simulated MAVLink vehicle.

``realm launch configs/demo.toml --lockstep --mavlink BASE``: the sim exposes robot i on UDP
127.0.0.1:BASE+i; each robot process runs ``--vehicle mavlink:udpout:127.0.0.1:BASE+i`` (odometry from
LOCAL_POSITION_NED + ATTITUDE, scans from OBSTACLE_DISTANCE, commands as SET_POSITION_TARGET_LOCAL_NED).
About 75 s of wall time here. No recorder and no plots (``tests/integration/test_viz.py`` covers
those): the recorder alone took about 30 % of a core in this lockstep run.
"""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from pathlib import Path

from realm_swarm.mavlink_link import TYPE_MASK_VELOCITY_NO_YAW_RATE, mavlink
from tests.integration.mavlink_peers import free_udp_base

DEMO = Path(__file__).resolve().parents[2] / "configs" / "demo.toml"


def test_demo_over_mavlink_keeps_true_los_on_every_tick_and_reaches_every_goal(tmp_path):
    out = tmp_path / "run"
    base = free_udp_base(4)
    args = [sys.executable, "-m", "realm_swarm.cli", "launch", str(DEMO), "--lockstep", "--mavlink", str(base),
            "--out", str(out), "--no-record", "--no-plots", "--set", f'run.swarm="t{uuid.uuid4().hex[:8]}"']
    done = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert summary["status"] == "completed" and len(lines) == summary["ticks"] > 1000
    assert all(line["true_connected"] for line in lines) and summary["connected_fraction"] == 1.0
    assert summary["goals_total"] == 5 and summary["goals_reached"] == 5
    assert summary["collisions"] == 0 and summary["false_edges"] == 0
    assert summary["missed_ticks"] == 0 and summary["invalid_messages"] == 0
    assert summary["speed_clipped"] == 0  # the adapter bounded every setpoint by U_max itself
    assert summary["failsafe_holds"] == 0 and summary["link_losses"] == 0  # no false alarm in 1500 ticks
    assert all(code == 0 for code in summary["robot_exit_codes"].values())
    vehicles = summary["mavlink_vehicles"]
    assert sorted(vehicles) == ["0", "1", "2", "3"]
    for v in vehicles.values():
        assert v["armed"] and v["guided"] and v["setpoints_invalid"] == 0 and v["invalid_messages"] == 0
        assert v["setpoints_accepted"] >= summary["ticks"]  # at least one per tick, streamed at >= 10 Hz
        assert v["setpoint_rate_hz"] >= 10.0
        assert v["type_masks"] == [TYPE_MASK_VELOCITY_NO_YAW_RATE] and v["frames"] == [mavlink.MAV_FRAME_LOCAL_NED]
        assert v["max_speed_mps"] <= 1.0
    # Robots really were driven through MAVLink: the leader went all the way to the last goal.
    assert abs(lines[-1]["positions"]["0"][1] - 52.5) < 1.0
