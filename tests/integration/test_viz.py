"""rerun recordings, `realm status` and plots against real sim and robot processes over Zenoh."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest
import rerun as rr
from PIL import Image

from realm_swarm.plots.render import SIZES
from tests.integration.procs import ROOT, free_port, loopback_args, running, spawn, wait_for
from tests.rrd import image_at, read_rrd


def test_a_short_launch_records_robots_regions_edges_and_lambda2_and_writes_the_plots(tmp_path):
    cfg = tmp_path / "scenario.toml"
    cfg.write_text(
        f'[run]\nswarm = "t{uuid.uuid4().hex[:8]}"\nduration_s = 3.0\n[robots]\ncount = 3\n'
        "starts = [[3.0, 5.0], [5.0, 5.0], [7.0, 5.0]]\n[[agent.goals]]\nrobot = 0\nx = 6.0\ny = 6.0\n"
    )
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "realm_swarm.cli", "launch", str(cfg), "--lockstep", "--out", str(out),
         "--progress-every", "1"],
        cwd=ROOT, capture_output=True, text=True, timeout=180,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    # Progress went to stderr as plain lines (not a TTY here), the summary names the recording.
    assert re.search(r"run  t=\d+\.\d/3s", proc.stderr), proc.stderr[-2000:]
    assert "\r" not in proc.stderr
    assert f"recording: {out / 'recording.rrd'}" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recording"] == "recording.rrd" and summary["ticks"] == 30
    assert 0.0 < summary["recorder_cpu_fraction"] < 2.0
    metrics = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    ticks = [m["tick"] for m in metrics]

    reader = rr.chunk.RrdReader(out / "recording.rrd")
    assert [e.application_id for e in reader.recordings()] == ["realm-swarm"]
    assert len(reader.blueprints()) == 1  # the default layout travels with the recording
    rows, static = read_rrd(out / "recording.rrd")
    assert {"/world", "/world/map"} <= static
    # Every tick the sim ran is in the recording, once: the recorder subscribed before tick 0.
    assert rows["/plots/lambda2/true"]["tick"] == ticks
    true_l2 = [v[0] for v in rows["/plots/lambda2/true"]["Scalars:scalars"]]
    assert np.allclose(true_l2, [m["true_lambda2"] for m in metrics])
    assert max(true_l2) > 0.1
    # The robots came alive before the first tick and went when launch stopped them, before the recorder.
    events = [text[0] for text in rows["/events"]["TextLog:text"]]
    assert sorted(events[:3]) == [f"robot {i} alive" for i in range(3)]
    assert sorted(events[3:]) == [f"robot {i} gone" for i in range(3)]
    for i in range(3):
        robot = rows[f"/world/robots/{i}"]
        posed = [k for k, p in enumerate(robot["Points2D:positions"]) if p is not None]  # the rest: the Clear
        assert [robot["tick"][k] for k in posed] == ticks and len(robot["tick"]) == len(ticks) + 1
        assert all(robot["Points2D:labels"][k] == [str(i)] for k in posed)
        xy = np.array([robot["Points2D:positions"][k][0] for k in posed])
        want = np.array([m["positions"][str(i)] for m in metrics])
        assert np.abs(xy - want).max() < 0.05  # the robot's state pose is the sim's pose of the tick
        region = rows[f"/world/robots/{i}/region"]
        assert region["tick"] == ticks
        for k, strips in enumerate(region["LineStrips2D:strips"]):
            ring = np.array(strips[0])
            assert ring.shape[0] >= 4 and np.allclose(ring[0], ring[-1])  # closed polygon
            reach = np.linalg.norm(ring - xy[k], axis=1)
            assert reach.max() <= 10.0 + 0.05 and reach.min() > 0.2  # within lidar range, not on the robot
        est = rows[f"/plots/lambda2/est/{i}"]
        assert est["tick"] == ticks
        recorded = dict(zip(est["tick"], (v[0] for v in est["Scalars:scalars"]), strict=True))
        # The sim records a robot's telemetry once it has heard from it; the recorder hears every one.
        sim_side = {m["tick"]: m["lambda2_est"][str(i)] for m in metrics if str(i) in m["lambda2_est"]}
        assert len(sim_side) >= len(ticks) - 2
        assert all(math.isclose(recorded[k], v, rel_tol=1e-12) for k, v in sim_side.items())
        assert len(rows[f"/plots/uc/{i}"]["tick"]) == len(ticks)
    edges = rows["/world/edges/weighted"]
    assert edges["tick"] == ticks
    # Three robots 2 m apart in one room: the agents' graph is complete, each edge labelled with its A_ij.
    last = edges["LineStrips2D:labels"][-1]
    assert sorted(lab.split()[0] for lab in last) == ["0-1", "0-2", "1-2"]
    assert all(0.0 < float(lab.split("A=")[1]) <= 1.0 for lab in last)
    assert all(s == [] or s is None for s in rows["/world/edges/false"]["LineStrips2D:strips"])
    weighted = [v[0] for v in rows["/plots/lambda2/weighted"]["Scalars:scalars"]]
    assert np.allclose(weighted[-1], metrics[-1]["weighted_lambda2"])
    assert all(v[0] == 0 for v in rows["/plots/leader"]["Scalars:scalars"])
    # Robot 0's target is its goal, from its own team record; the others have none.
    target = rows["/world/robots/0/target"]
    assert target["Points2D:positions"][0] == [[6.0, 6.0]] and target["tick"][0] <= 2
    assert "/world/robots/1/target" not in rows and "/world/robots/2/target" not in rows
    # The team map fused from the robots' map deltas, every ~2 s of sim time and at the end.
    team_map = rows["/world/team_map"]
    assert 2 <= len(team_map["tick"]) <= 3 and team_map["tick"] == sorted(team_map["tick"])
    _assert_free_around(image_at(team_map, -1), team_map, [(3.0, 5.0), (5.0, 5.0), (7.0, 5.0)])

    for name, (w, h) in SIZES.items():
        path = out / "plots" / name
        assert path.stat().st_size > 10_000, name
        with Image.open(path) as im:
            assert im.size == (w, h), name
    # The metrics carry what the control plots need.
    assert set(metrics[-1]["uc_norm"]) == {"0", "1", "2"} and metrics[-1]["leader"] == 0


def _assert_free_around(image: np.ndarray, columns: dict, points: list[tuple[float, float]]) -> None:
    """The map image reads free within 0.5 m of each point [m; world] (and is not all free)."""
    from realm_swarm.viz.team_map import FREE_GREY, UNKNOWN_GREY

    x0, y0, _ = columns["Transform3D:translation"][-1][0]
    cell = columns["Transform3D:scale"][-1][0][0]
    for x, y in points:
        r, c = int((y - y0) / cell), int((x - x0) / cell)
        near = image[r - 2:r + 3, c - 2:c + 3]
        assert (near == FREE_GREY).all(), (x, y, near)
    assert (image == UNKNOWN_GREY).any()


def test_an_exploring_launch_records_the_robots_frontier_targets_and_a_growing_team_map(tmp_path):
    cfg = tmp_path / "explore.toml"
    cfg.write_text(
        f'[run]\nswarm = "t{uuid.uuid4().hex[:8]}"\nduration_s = 5.0\n[world]\nbuiltin = "two_room"\n'
        "[robots]\ncount = 2\nstarts = [[3.0, 5.0], [4.5, 5.0]]\n[explore]\nenabled = true\n"
    )
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "realm_swarm.cli", "launch", str(cfg), "--lockstep", "--out", str(out),
         "--no-plots", "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=180,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    done = re.search(r"(\d+) map deltas \((\d+) maps logged\)", (out / "logs" / "recorder.out").read_text())
    assert done and int(done.group(1)) > 0, (out / "logs" / "recorder.out").read_text()[-2000:]
    rows, _ = read_rrd(out / "recording.rrd")
    team_map = rows["/world/team_map"]
    assert len(team_map["tick"]) == int(done.group(2)) >= 3  # ~2 s apart over 5 s, and the news at the end
    first, last = image_at(team_map, 0), image_at(team_map, -1)
    _assert_free_around(last, team_map, [(3.0, 5.0), (4.5, 5.0)])
    assert (last != first).sum() > 100  # the robots kept mapping
    # The robots picked frontier targets on their maps: in the two rooms (20 x 10 m), away from the starts.
    picked = 0
    for i, start in enumerate([(3.0, 5.0), (4.5, 5.0)]):
        path = f"/world/robots/{i}/target"
        targets = [p[0] for p in rows[path]["Points2D:positions"] if p is not None] if path in rows else []
        assert all(0 < x < 20 and 0 < y < 10 and math.dist((x, y), start) > 0.5 for x, y in targets), (i, targets)
        picked += len(targets)
    assert picked >= 1


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    """A real-time sim and three robots (held still: no goals, no connectivity gain)."""
    tmp = tmp_path_factory.mktemp("swarm")
    name = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    common = ["--set", f'run.swarm="{name}"', "--set", "robots.count=3", "--set", "agent.k_c=0.0",
              "--set", "robots.starts=[[3.0, 5.0], [5.0, 5.0], [7.0, 5.0]]"]
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", *common, *loopback_args(port, listen=True)],
                tmp / "sim.log")
    agents = [spawn(["-m", "realm_swarm.cli", "agent", "--id", str(i), *common, *loopback_args(port, listen=False)],
                    tmp / f"agent{i}.log") for i in range(3)]
    with running(sim, *agents):
        for i in range(3):
            wait_for(lambda i=i: "up in swarm" in (tmp / f"agent{i}.log").read_text(), 60, f"robot {i} to start")
        yield {"tmp": tmp, "name": name, "port": port, "agents": agents, "common": common}


def _tool(swarm, *args: str) -> list[str]:
    """Arguments of ``python`` for a realm tool attached to the swarm."""
    return ["-m", "realm_swarm.cli", *args, "--swarm", swarm["name"], *loopback_args(swarm["port"], listen=False)]


def test_realm_viz_save_attached_to_a_running_swarm_writes_a_readable_recording(swarm):
    rrd = swarm["tmp"] / "live.rrd"
    log = swarm["tmp"] / "viz.log"
    viz = spawn(_tool(swarm, "viz", "--save", str(rrd), "--duration", "4", *swarm["common"]), log)
    with running(viz):
        wait_for(lambda: "viz: subscribed" in log.read_text(), 60, "realm viz to subscribe")
        wait_for(lambda: viz.poll() is not None, 60, "realm viz to end after its 4 s")
    assert viz.returncode == 0, log.read_text()[-2000:]
    done = re.search(r"viz done: (\d+) truths, (\d+) states, (\d+) telemetry, \d+ ticks, (\d+) invalid",
                     log.read_text())
    assert done, log.read_text()[-2000:]
    truths, states, _, invalid = (int(g) for g in done.groups())
    assert truths >= 10 and invalid == 0  # 10 Hz for 4 s
    rows, _ = read_rrd(rrd)
    assert len(rows["/plots/lambda2/true"]["tick"]) == truths
    assert sum(sum(p is not None for p in rows[f"/world/robots/{i}"]["Points2D:positions"]) for i in range(3)) == states
    for i, start in enumerate(([3.0, 5.0], [5.0, 5.0], [7.0, 5.0])):
        xy = np.array([p[0] for p in rows[f"/world/robots/{i}"]["Points2D:positions"] if p is not None])
        assert xy.shape[0] >= 3 and np.abs(xy - start).max() < 1.0
        assert len(rows[f"/world/robots/{i}/region"]["tick"]) == xy.shape[0]
    ticks = rows["/plots/lambda2/true"]["tick"]
    assert ticks == sorted(set(ticks)) and ticks[-1] - ticks[0] >= len(ticks) - 1


def test_realm_status_lists_every_robot_and_marks_a_sigkilled_one_gone(swarm):
    once = subprocess.run([sys.executable, *_tool(swarm, "status", "--once", "--wait", "20")], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert once.returncode == 0, once.stderr[-2000:]
    table = {line.split()[0]: line.split() for line in once.stdout.splitlines()[2:]}
    assert sorted(table) == ["0", "1", "2"], once.stdout
    for i in "012":
        assert table[i][1] == "yes", once.stdout
        assert sorted(table[i][2].split(",")) == sorted(j for j in "012" if j != i), once.stdout  # neighbours
    log = swarm["tmp"] / "status.log"
    live = spawn(_tool(swarm, "status", "--interval", "0.5"), log)
    with running(live):
        wait_for(lambda: "3 alive of 3" in log.read_text(), 30, "the live table to show three robots")
        victim = swarm["agents"][2]
        killed = time.monotonic()
        os.kill(victim.pid, signal.SIGKILL)
        wait_for(lambda: "robot 2: gone" in log.read_text(), 10, "status to mark robot 2 gone")
        latency = time.monotonic() - killed
        wait_for(lambda: "2 alive of 3" in log.read_text(), 10, "a table with robot 2 gone")
    assert latency < 2.0, latency
    last = log.read_text().split("swarm ")[-1]
    row2 = next(line for line in last.splitlines() if line.startswith("2 "))
    assert row2.split()[1] == "gone"
    print(f"status marked the SIGKILLed robot gone after {latency * 1e3:.0f} ms")
