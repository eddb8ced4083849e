"""The simulator as a real process over Zenoh, driven by two stub agent processes."""

from __future__ import annotations

import json
import math
import uuid
from pathlib import Path

import msgpack
import pytest

from realm_swarm import keys
from realm_swarm.config import ZenohConfig
from realm_swarm.messages import CmdVel, TruthMsg
from realm_swarm.transport import Bus, zenoh_config
from tests.integration.procs import free_port, loopback_args, running, spawn, wait_for

STARTS = "robots.starts=[[3.0, 5.0], [6.0, 5.0]]"  # two_room world: both in the left room, facing each other
VEL = [(0.5, 0.0), (0.0, -0.5)]


def run_lockstep(tmp: Path, tag: str, seed: int = 3, duration: float = 2.0) -> tuple[Path, list[Path], int]:
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    out = tmp / f"run_{tag}"
    sim = spawn(
        [
            "-m", "realm_swarm.cli", "sim", "--lockstep", "--duration", str(duration), "--out", str(out),
            "--set", f'run.swarm="{swarm}"', "--set", "robots.count=2", "--set", STARTS,
            "--set", f"run.seed={seed}", "--set", "lidar.noise_std_m=0.02", "--set", "run.lockstep_timeout_s=10",
            *loopback_args(port, listen=True),
        ],
        tmp / f"sim_{tag}.log",
    )
    stubs, records = [], []
    for i, (vx, vy) in enumerate(VEL):
        rec = tmp / f"stub_{tag}_{i}.jsonl"
        records.append(rec)
        stubs.append(
            spawn(
                ["-m", "tests.integration.agent_stub", "--swarm", swarm, "--id", str(i), "--vx", str(vx),
                 "--vy", str(vy), "--out", str(rec), *loopback_args(port, listen=False)[2:]],
                tmp / f"stub_{tag}_{i}.log",
            )
        )
    with running(sim, *stubs):
        wait_for(lambda: sim.poll() is not None, 90, "the lockstep sim to finish")
    return out, records, int(sim.returncode)


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lockstep")
    return [run_lockstep(tmp, tag) for tag in ("a", "b")]


def test_lockstep_sim_moves_robots_as_commanded(lockstep_runs):
    out, _records, code = lockstep_runs[0]
    assert code == 0, (out / "logs" / "sim.log").read_text()
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(lines) == 20
    for tick, line in enumerate(lines):
        assert line["tick"] == tick and line["t"] == pytest.approx(0.1 * tick)
        for i, (x0, y0) in enumerate([(3.0, 5.0), (6.0, 5.0)]):
            vx, vy = VEL[i]
            assert line["positions"][str(i)] == pytest.approx([x0 + vx * 0.1 * tick, y0 + vy * 0.1 * tick], abs=1e-9)
        assert line["true_connected"] and line["true_edges"] == [[0, 1]] and line["true_los"] == [[0, 1]]
        assert line["true_lambda2"] == pytest.approx(2.0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["ticks"] == 20
    assert summary["missed_ticks"] == 0 and summary["collisions"] == 0 and summary["invalid_messages"] == 0
    assert summary["connected_fraction"] == 1.0
    assert 0.0 < summary["coverage"] <= 1.0


def test_stub_agents_saw_their_scans_and_odometry_over_zenoh(lockstep_runs):
    out, records, _ = lockstep_runs[0]
    metrics = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    for i, rec in enumerate(records):
        seen = [json.loads(x) for x in rec.read_text().splitlines()]
        odoms = {r["odom"]: (r["x"], r["y"]) for r in seen if "odom" in r}
        scans = {r["scan"]: r for r in seen if "scan" in r}
        assert set(range(20)) <= set(scans) and set(range(20)) <= set(odoms)
        for tick, (x, y) in odoms.items():
            assert [x, y] == pytest.approx(metrics[tick]["positions"][str(i)], abs=1e-12)
        truths = {r["truth"]: r for r in seen if "truth" in r}
        assert set(range(20)) <= set(truths)
        for tick in range(20):
            assert truths[tick]["positions"] == metrics[tick]["positions"]
            assert truths[tick]["edges"] == metrics[tick]["true_edges"]
        # The two robots face each other 3 m apart: each scan has returns marked as the other robot.
        assert all(scans[t]["robot_hits"] >= 3 for t in range(20))
        assert all(scans[t]["beams"] == 360 for t in range(20))


def test_lockstep_runs_with_the_same_seed_write_identical_metrics(lockstep_runs):
    (a, _, _), (b, _, _) = lockstep_runs
    assert (a / "metrics.jsonl").read_bytes() == (b / "metrics.jsonl").read_bytes()


def test_sim_survives_bad_input_on_every_subscribed_key_and_counts_it(tmp_path):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    out = tmp_path / "run"
    sim = spawn(
        ["-m", "realm_swarm.cli", "sim", "--duration", "0", "--out", str(out), "--set", f'run.swarm="{swarm}"',
         "--set", "robots.count=2", "--set", STARTS, *loopback_args(port, listen=True)],
        tmp_path / "sim.log",
    )
    conf = ZenohConfig(listen=["tcp/127.0.0.1:0"], connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
    with running(sim):
        bus = Bus(zenoh_config(conf))
        try:
            bus.subscribe(keys.sim(swarm, "truth"))
            wait_for(lambda: not bus.inbox.empty(), 30, "truth from the sim")
            # In real time the sim applies a command only if it answers a recent tick (agent.stale_s).
            now_tick = TruthMsg.from_bytes(bus.inbox.get().payload).tick
            good = CmdVel(0, now_tick, 0.2, 0.0).to_bytes()
            nan = msgpack.packb({"v": 1, "kind": "cmd_vel", "robot_id": 0, "tick": 0, "vx_mps": math.nan,
                                 "vy_mps": 0.0, "yaw_rate_rps": 0.0})
            old = msgpack.packb({"v": 0, "kind": "cmd_vel", "robot_id": 0, "tick": 0, "vx_mps": 0.1,
                                 "vy_mps": 0.0, "yaw_rate_rps": 0.0})
            bad = [
                (keys.robot(swarm, 0, "cmd_vel"), b"\xc1\xff garbage"),
                (keys.robot(swarm, 0, "cmd_vel"), nan),
                (keys.robot(swarm, 0, "cmd_vel"), old),
                (keys.robot(swarm, 0, "cmd_vel"), msgpack.packb([1, 2, 3])),
                (keys.robot(swarm, 1, "cmd_vel"), good),  # id in the key and in the payload disagree
                (keys.robot(swarm, 7, "cmd_vel"), CmdVel(7, 0, 0.1, 0.0).to_bytes()),  # unknown robot
                (keys.robot(swarm, 0, "cmd_vel"), b"x" * (2 << 20)),  # oversize
            ]
            for key, payload in bad:
                bus.put(key, payload)
            bus.declare_token(f"realm/{swarm}/alive/notanumber")
            bus.put(keys.robot(swarm, 0, "cmd_vel"), good)
            start_x = 3.0

            def moved() -> bool:
                latest = None
                while not bus.inbox.empty():
                    latest = bus.inbox.get()
                if latest is None:
                    return False
                truth = TruthMsg.from_bytes(latest.payload)
                return truth.positions[0][0] > start_x + 0.01

            # The good command still drives robot 0 after all the garbage: the sim kept running.
            wait_for(moved, 30, "robot 0 to move after bad input")
            assert sim.poll() is None
        finally:
            bus.close()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["invalid_messages"] == len(bad) + 1
    log = (out / "logs" / "sim.log").read_text()
    needles = ("not valid msgpack", "must be finite", "schema version 0", "expected a map", "(team has 2)",
               "key for robot 1", "exceeds", "not a liveliness key")
    for needle in needles:
        assert needle in log, needle


WORLD_ARGS = [
    ("two_room", ["--set", 'world.builtin="two_room"']),
    ("office", ["--set", 'world.builtin="office"']),
    ("large", ["--set", 'world.builtin="large"']),
    ("forest", ["--set", 'world.builtin="forest"']),
    ("map", ["--map", str(Path(__file__).resolve().parents[3] / "shared/maps/aws_small_house/map.yaml")]),
]


@pytest.mark.parametrize(("name", "world_args"), WORLD_ARGS, ids=[w[0] for w in WORLD_ARGS])
def test_realm_sim_runs_on_every_builtin_world_and_a_map_file(tmp_path, name, world_args):
    if name == "map" and not Path(world_args[1]).exists():
        pytest.skip(f"shared map {world_args[1]} not present")
    out = tmp_path / "run"
    sim = spawn(
        ["-m", "realm_swarm.cli", "sim", "--duration", "0.5", "--out", str(out), *world_args,
         *loopback_args(free_port(), listen=True)],
        tmp_path / "sim.log",
    )
    with running(sim):
        wait_for(lambda: sim.poll() is not None, 60, f"realm sim on {name} to finish")
    assert sim.returncode == 0, (tmp_path / "sim.log").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["ticks"] == 5
    assert summary["world"] == (name if name != "map" else "map")
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 5 and json.loads(lines[0])["true_connected"]


def test_realm_sim_reports_a_bad_map_and_exits_nonzero(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                   "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    out = tmp_path / "run"
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--map", str(bad), "--out", str(out),
                 *loopback_args(free_port(), listen=True)], tmp_path / "sim.log")
    with running(sim):
        wait_for(lambda: sim.poll() is not None, 60, "realm sim to fail")
    assert sim.returncode == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "missing.pgm" in summary["error"]


def test_real_time_sim_serves_scans_and_follows_commands(tmp_path):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    out = tmp_path / "run"
    sim = spawn(
        ["-m", "realm_swarm.cli", "sim", "--duration", "3", "--out", str(out), "--set", f'run.swarm="{swarm}"',
         "--set", "robots.count=1", "--set", "robots.starts=[[2.0, 2.0]]", *loopback_args(port, listen=True)],
        tmp_path / "sim.log",
    )
    rec = tmp_path / "stub.jsonl"
    stub = spawn(
        ["-m", "tests.integration.agent_stub", "--swarm", swarm, "--id", "0", "--vx", "0.5", "--out", str(rec),
         *loopback_args(port, listen=False)[2:]],
        tmp_path / "stub.log",
    )
    with running(sim, stub):
        wait_for(lambda: sim.poll() is not None, 60, "the real-time sim to finish")
    assert sim.returncode == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == 30 and not summary["lockstep"]
    seen = [json.loads(x) for x in rec.read_text().splitlines()]
    scans = [r for r in seen if "scan" in r]
    odoms = sorted((r["odom"], r["x"]) for r in seen if "odom" in r)
    assert len(scans) >= 20  # the stub joined late at worst by a second
    # Once commands flow, x grows by 0.5 m/s * 0.1 s per tick (a few ticks may miss the answer).
    (t0, x0), (t1, x1) = odoms[0], odoms[-1]
    steps = (x1 - x0) / 0.05
    assert t1 - t0 - 5 <= steps <= t1 - t0 + 1e-6


def test_lockstep_run_fails_with_a_reason_when_every_robot_is_gone(tmp_path):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    out = tmp_path / "run"
    sim = spawn(
        ["-m", "realm_swarm.cli", "sim", "--lockstep", "--duration", "0", "--out", str(out),
         "--set", f'run.swarm="{swarm}"', "--set", "robots.count=1", "--set", "robots.starts=[[2.0, 2.0]]",
         *loopback_args(port, listen=True)],
        tmp_path / "sim.log",
    )
    rec = tmp_path / "stub.jsonl"
    stub = spawn(
        ["-m", "tests.integration.agent_stub", "--swarm", swarm, "--id", "0", "--vx", "0.2", "--out", str(rec),
         *loopback_args(port, listen=False)[2:]],
        tmp_path / "stub.log",
    )
    with running(sim, stub):
        wait_for(lambda: rec.exists() and rec.read_text().count('"scan"') >= 5, 60, "the stub to answer a few ticks")
        stub.kill()  # SIGKILL: its liveliness token disappears
        wait_for(lambda: sim.poll() is not None, 30, "the lockstep sim to notice the team is gone")
    assert sim.returncode == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "every robot is gone" in summary["error"]
    assert summary["ticks"] >= 5


def test_lockstep_start_interrupted_is_reported_as_interrupted(tmp_path):
    out = tmp_path / "run"
    sim = spawn(
        ["-m", "realm_swarm.cli", "sim", "--lockstep", "--out", str(out), "--set", "run.start_timeout_s=60",
         *loopback_args(free_port(), listen=True)],
        tmp_path / "sim.log",
    )
    with running(sim):
        wait_for(lambda: "world two_room" in (tmp_path / "sim.log").read_text(), 30, "the sim to start")
    assert sim.returncode == 130
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
