"""Robot agent processes over Zenoh with the simulator: the distributed estimator, for real."""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from tests.integration.procs import free_port, loopback_args, running, spawn, wait_for


def run_team(tmp, count: int, duration: float, extra: list[str]) -> list[dict]:
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    common = ["--set", f'run.swarm="{swarm}"', "--set", f"robots.count={count}", *extra]
    out = tmp / "run"
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--lockstep", "--duration", str(duration), "--out", str(out),
                 *common, *loopback_args(port, listen=True)], tmp / "sim.log")
    agents = [
        spawn(["-m", "realm_swarm.cli", "agent", "--id", str(i), *common, *loopback_args(port, listen=False)],
              tmp / f"agent{i}.log")
        for i in range(count)
    ]
    with running(sim, *agents):
        wait_for(lambda: sim.poll() is not None, 240, "the lockstep run to finish")
        assert all(a.poll() is None for a in agents), "an agent died during the run"
    assert sim.returncode == 0, (tmp / "sim.log").read_text()[-3000:]
    codes = [a.returncode for a in agents]
    logs = {i: (tmp / f"agent{i}.log").read_text()[-600:] for i, c in enumerate(codes) if c != 0}
    assert all(c == 0 for c in codes), f"agents did not stop cleanly on SIGINT: {codes} {logs}"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["missed_ticks"] == 0 and summary["invalid_messages"] == 0, (tmp / "sim.log").read_text()[-2000:]
    return [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]


# A row along y = 5 through the door of the two-room world: pairs farther than 10 m fade out
# (alpha), so the weighted graph is banded and its lambda2 is simple (a clear v2 to find).
ROWS = {
    4: "[[3.0, 5.0], [8.0, 5.0], [12.0, 5.0], [17.0, 5.0]]",
    8: "[[1.5, 5.0], [3.6, 5.0], [5.7, 5.0], [7.8, 5.0], [12.2, 5.0], [14.3, 5.0], [16.4, 5.0], [18.5, 5.0]]",
}


@pytest.mark.parametrize("count", [4, 8])
def test_every_robot_estimates_lambda2_and_v2_of_the_team_graph(tmp_path, count):
    # Robots hold their positions (no goals, no connectivity gain): a fixed weighted graph.
    lines = run_team(tmp_path, count, 2.0, ["--set", "agent.k_c=0.0", "--set", f"robots.starts={ROWS[count]}"])
    last = lines[-1]
    lam = last["weighted_lambda2"]
    assert lam is not None and lam > 0.1
    est = last["lambda2_est"]
    assert sorted(est) == sorted(str(i) for i in range(count))
    for i, value in est.items():
        assert abs(value - lam) / lam < 0.01, (i, value, lam)
    assert all(last["trusted"].values())
    v_hat = np.array([last["v2_est"][str(i)] for i in range(count)])
    v_ref = np.array([last["weighted_v2"][str(i)] for i in range(count)])
    assert abs(v_hat @ v_ref) / np.linalg.norm(v_hat) >= 0.99
    # Nobody moved: positions of the first and last tick agree.
    assert last["positions"] == lines[0]["positions"]


def test_goals_from_realm_goal_and_from_zenoh_cli_reach_the_agent(tmp_path):
    import shutil
    import subprocess
    import sys

    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    # The run must outlive the goals: with stop_when_done the sim (the router) ended once the first goal
    # was held, racing the zenoh-cli puts still to come (seen failing under load).
    common = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=1", "--set", "robots.starts=[[2.0, 2.0]]",
              "--set", "run.stop_when_done=false"]
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", *common, *loopback_args(port, listen=True)],
                tmp_path / "sim.log")
    agent = spawn(["-m", "realm_swarm.cli", "agent", "--id", "0", *common, *loopback_args(port, listen=False)],
                  tmp_path / "agent.log")
    client = loopback_args(port, listen=False)
    with running(sim, agent):
        wait_for(lambda: "up in swarm" in (tmp_path / "agent.log").read_text(), 30, "the agent to start")

        def realm_goal(*args: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run(
                [sys.executable, "-m", "realm_swarm.cli", "goal", "--swarm", swarm, *args, *client],
                capture_output=True, text=True, timeout=60,
            )

        ok = realm_goal("0", "4.0", "2.5", "--hold", "1")
        assert ok.returncode == 0, ok.stderr
        assert "robot 0: accepted: goal (4.00, 2.50) hold 1.0s" in ok.stdout
        bad = realm_goal("0", "400.0", "2.5")
        assert bad.returncode == 1 and "rejected" in bad.stdout and "outside the world" in bad.stdout
        # An independent client: PyPI's zenoh-cli puts plain JSON text.
        zenoh_cli = shutil.which("zenoh") or str(Path(sys.executable).parent / "zenoh")
        log = tmp_path / "agent.log"

        def put_until(value: str, seen: str) -> None:
            # A one-shot client may publish before it has a route to the robot; publish again until it lands.
            deadline = time.monotonic() + 60
            while seen not in log.read_text():
                assert time.monotonic() < deadline, f"{value} never reached the agent"
                done = subprocess.run(
                    [zenoh_cli, "--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0",
                     "--cfg", "scouting/multicast/enabled:false", "put", "-k", f"realm/{swarm}/robot/0/goal",
                     "-v", value],
                    capture_output=True, text=True, timeout=60,
                )
                assert done.returncode == 0, done.stderr

        put_until('{"x": 3, "y": 1.5}', "accepted goal (3.00, 1.50)")
        put_until('{"x": "three"}', "goal.x: expected a number")
        # realm goal sent a sequence number (the wall clock in ns): an older one is a replay, refused;
        # plain JSON without one is still taken.
        put_until('{"x": 3.5, "y": 1.5, "seq": 1}', "refused goal (3.50, 1.50): goal seq 1 is not newer than seq")
        put_until('{"x": 3.25, "y": 1.5}', "accepted goal (3.25, 1.50)")
        newer = realm_goal("0", "4.5", "2.5")
        assert newer.returncode == 0 and "accepted" in newer.stdout, newer.stderr
        assert agent.poll() is None


def test_realm_launch_runs_a_scenario_and_a_sigkilled_robot_is_dropped_by_the_others(tmp_path):
    import signal
    import subprocess
    import sys

    cfg = tmp_path / "scenario.toml"
    cfg.write_text(
        f'[run]\nswarm = "t{uuid.uuid4().hex[:8]}"\nduration_s = 6.0\n[robots]\ncount = 3\n'
        "[[agent.goals]]\nrobot = 0\nx = 6.0\ny = 5.0\n"
    )
    out = tmp_path / "run"
    launch = subprocess.Popen(
        [sys.executable, "-m", "realm_swarm.cli", "launch", str(cfg), "--lockstep", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        metrics = out / "metrics.jsonl"
        wait_for(lambda: metrics.exists() and metrics.read_text().count("\n") >= 10, 120, "the run to get going")
        # Find robot 2's process and SIGKILL it.
        pids = subprocess.run(["pgrep", "-f", f"agent {cfg} --id 2"], capture_output=True, text=True).stdout.split()
        assert pids, "robot 2's process not found"
        killed_at = time.monotonic()
        for pid in pids:
            os.kill(int(pid), signal.SIGKILL)
        logs = [out / "logs" / f"agent{i}.out" for i in (0, 1)]
        wait_for(lambda: all("robot 2 is gone" in p.read_text() for p in logs), 10, "the others to notice robot 2")
        assert time.monotonic() - killed_at < 2.0 + 0.5  # noticed within ~2 s (polling adds a little)
        text, _ = launch.communicate(timeout=180)
    finally:
        if launch.poll() is None:
            launch.send_signal(signal.SIGINT)
            launch.wait(timeout=30)
    assert launch.returncode == 0, text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["ticks"] == 60
    assert summary["robot_exit_codes"]["2"] == -9
    # CPU from the first tick on, of the robots still running at the end (robot 2's is gone).
    assert 0.0 < summary["robot_cpu_fraction_running_mean"] < 2.0 and 0.0 < summary["sim_cpu_fraction_running"] < 2.0
    assert [entry["robot"] for entry in summary["robots_lost"]] == [2]
    assert summary["goals_total"] == 1
    assert "connected_fraction" in text and "run directory" in text
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert set(lines[-1]["lambda2_est"]) == {"0", "1"}  # robot 2 no longer reports
    assert all(lines[-1]["trusted"].values())
    for name in ("sim.out", "agent0.out", "agent1.out", "agent2.out", "sim.log"):
        assert (out / "logs" / name).exists()
    assert (out / "config.toml").exists()


def test_hull_received_is_what_the_robot_built_and_garbage_on_every_key_is_counted(tmp_path):
    import dataclasses
    import math

    import msgpack

    from realm_swarm import keys
    from realm_swarm.config import ZenohConfig
    from realm_swarm.messages import Odom, Scan
    from realm_swarm.robot_messages import State, Telemetry
    from realm_swarm.transport import Bus, zenoh_config
    from realm_swarm.visibility import VisibleRegion
    from realm_swarm.wire import DecodeError

    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    common = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=2",
              "--set", "robots.starts=[[2.0, 2.0], [4.0, 3.0]]", "--set", "agent.k_c=0.0"]
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", *common, *loopback_args(port, listen=True)],
                tmp_path / "sim.log")
    agents = [spawn(["-m", "realm_swarm.cli", "agent", "--id", str(i), *common, *loopback_args(port, listen=False)],
                    tmp_path / f"agent{i}.log") for i in range(2)]
    conf = ZenohConfig(listen=["tcp/127.0.0.1:0"], connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
    with running(sim, *agents):
        bus = Bus(zenoh_config(conf))
        try:
            for key in (keys.robot(swarm, 1, "state"), keys.robot(swarm, 1, "scan"), keys.robot(swarm, 0, "telemetry")):
                bus.subscribe(key)
            scans: dict[int, Scan] = {}
            states: dict[int, State] = {}
            telemetry: list[Telemetry] = []

            def file(item) -> None:
                if item.key.endswith("/scan"):
                    s = Scan.from_bytes(item.payload)
                    scans[s.tick] = s
                elif item.key.endswith("/state"):
                    st = State.from_bytes(item.payload)
                    states[st.tick] = st
                else:
                    telemetry.append(Telemetry.from_bytes(item.payload))

            def collect() -> None:
                while not bus.inbox.empty():
                    try:
                        file(bus.inbox.get())
                    except DecodeError:
                        pass  # our own garbage, heard back

            def matched() -> bool:
                collect()
                return bool(set(scans) & set(states)) and bool(telemetry)

            wait_for(matched, 60, "a state and the scan it was built from")
            tick = max(set(scans) & set(states))
            scan = scans[tick]
            built = VisibleRegion.from_scan(scan.ranges_m, scan.angles_rad, scan.max_range_m, 150.0,
                                            drop=scan.robot_hit).to_bytes()
            assert states[tick].region == built
            # Garbage on every key robot 0 listens to.
            nan_est = msgpack.packb({"v": 1, "kind": "est", "robot_id": 1, "epoch": 0, "round": 0, "x": math.nan,
                                     "table": []})
            garbage = [
                (keys.robot(swarm, 0, "scan"), b"\xc1junk"),
                # Robot 0 reads its odometry from its scan (it does not listen to robot/0/odom).
                (keys.robot(swarm, 0, "scan"), dataclasses.replace(
                    scan, robot_id=0, odom=Odom(0, scan.tick, scan.t_s, math.nan, 0.0, 0.0)).to_bytes()),
                (keys.robot(swarm, 0, "goal"), b'{"x": "north"}'),
                (keys.robot(swarm, 1, "state"), msgpack.packb({"v": 1, "kind": "state", "robot_id": 1})),
                (keys.robot(swarm, 1, "est"), nan_est),
                (keys.sim(swarm, "links"), msgpack.packb({"v": 9, "kind": "links"})),
                (keys.sim(swarm, "clock"), msgpack.packb({"v": 1, "kind": "clock", "tick": 1, "t_s": math.inf})),
                (keys.robot(swarm, 1, "map"), msgpack.packb({"v": 1, "kind": "map", "robot_id": 1, "tick": 0,
                                                            "chunks": b"\x00" * 32, "data": b"not zlib"})),
                (keys.robot(swarm, 1, "state"), b"\x92" * 1000),
            ]
            def send() -> None:
                for key, payload in garbage:
                    bus.put(key, payload)
                # A replay: robot 1's state of an earlier tick, sent again. Counted, never used.
                bus.put(keys.robot(swarm, 1, "state"), states[min(states)].to_bytes())

            send()
            bus.declare_token(f"realm/{swarm}/alive/xyz")
            resend = [time.monotonic() + 10.0]

            def counted() -> bool:
                collect()
                if time.monotonic() > resend[0]:
                    # Under CI load a starved agent reopens its Zenoh session (the stall watch)
                    # and puts made meanwhile are lost (failed once in a clean-clone run): send
                    # the batch again; counting stays cumulative.
                    send()
                    resend[0] = time.monotonic() + 10.0
                return (bool(telemetry) and telemetry[-1].invalid_messages >= len(garbage) + 1
                        and telemetry[-1].replayed >= 1)

            try:
                wait_for(counted, 40, "robot 0 to count every bad message")
            except AssertionError as exc:
                tail = (tmp_path / "agent0.log").read_text()[-3000:]
                last = telemetry[-1] if telemetry else None
                raise AssertionError(f"{exc}; last telemetry {last}; log:\n{tail}") from exc
            assert all(a.poll() is None for a in agents)
            before = telemetry[-1].tick
            wait_for(lambda: (collect() or True) and telemetry[-1].tick > before + 5, 30, "robot 0 to keep ticking")
        finally:
            bus.close()
