"""The MAVLink adapter flying the simulated MAVLink fleet, all real processes over UDP loopback.

Vehicle-side facts (mode, arming, setpoint rate, type mask, frame, values) are what the sim's
vehicles recorded (summary.json ``mavlink_vehicles``) or what a relay between the two saw.
"""

from __future__ import annotations

import json
import math
import socket
import time
import uuid

import numpy as np
import pytest

from realm_swarm.mavlink_link import PX4_MAIN_OFFBOARD, TYPE_MASK_VELOCITY_NO_YAW_RATE, mavlink, px4_main_mode
from tests.integration.mavlink_peers import Relay, free_udp_base
from tests.integration.procs import ROOT, free_port, loopback_args, running, spawn, stop, wait_for

START = (2.0, 2.0)
GOAL = (8.0, 5.0)


def common(swarm: str, *extra: str) -> list[str]:
    args = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=1",
            "--set", f"robots.starts=[[{START[0]}, {START[1]}]]",
            "--set", f"agent.goals=[{{robot=0, x={GOAL[0]}, y={GOAL[1]}}}]", "--set", "run.stop_when_done=false"]
    for e in extra:
        args += ["--set", e]
    return args


def positions(out) -> list[tuple[float, float]]:
    path = out / "metrics.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(tuple(json.loads(line)["positions"]["0"]))
        except (ValueError, KeyError):
            pass  # a line being written
    return rows


def moved(out, metres: float) -> bool:
    p = positions(out)
    return bool(p) and math.dist(p[-1], START) > metres


def text(path) -> str:
    return path.read_text() if path.exists() else ""


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_adapter_sets_mode_arms_and_streams_velocity_setpoints_the_vehicle_flies(tmp_path, autopilot):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    zport, mport = free_port(), free_udp_base(1)
    # PX4 also takes off (the adapter waits for the height before the robot goes live).
    takeoff = 1.0 if autopilot == "px4" else 0.0
    args = common(swarm, f'mavlink.sim_autopilot="{autopilot}"', f"mavlink.takeoff_alt_m={takeoff}")
    out = tmp_path / "run"
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", "--mavlink", str(mport), "--out", str(out),
                 *args, *loopback_args(zport, listen=True)], tmp_path / "sim.log")
    agent = spawn(["-m", "realm_swarm.cli", "agent", "--id", "0", "--vehicle", f"mavlink:udpout:127.0.0.1:{mport}",
                   *args, *loopback_args(zport, listen=False)], tmp_path / "agent.log")
    with running(agent, sim):
        wait_for(lambda: "vehicle ready" in text(tmp_path / "agent.log"), 60, "the vehicle to be set up")
        wait_for(lambda: moved(out, 1.5), 60, "the robot to move 1.5 m")
        assert agent.poll() is None and sim.poll() is None
        assert stop(sim) == 130  # interrupted: writes summary.json
        assert stop(agent) == 0  # SIGINT: a last hold setpoint, the link closed, a clean exit
    summary = json.loads((out / "summary.json").read_text())
    v = summary["mavlink_vehicles"]["0"]
    assert v["system_id"] == 1 and v["armed"] and v["guided"]
    if autopilot == "px4":
        assert px4_main_mode(v["custom_mode"]) == PX4_MAIN_OFFBOARD
    else:
        assert v["custom_mode"] == 4  # ArduCopter GUIDED
    # The commands the adapter sent: stream intervals, the mode, arming.
    assert {"511", "176", "400"} <= set(v["commands"])
    assert ("22" in v["commands"]) == (takeoff > 0) and v["alt_m"] == takeoff
    # The stream as the vehicle received it: >= 10 Hz (configured 20), no gap a PX4 would time out on.
    assert v["setpoint_rate_hz"] >= 15.0, v
    assert v["setpoint_max_gap_s"] < 0.25, v
    assert v["type_masks"] == [TYPE_MASK_VELOCITY_NO_YAW_RATE] and v["frames"] == [mavlink.MAV_FRAME_LOCAL_NED]
    assert v["setpoints_invalid"] == 0 and v["setpoints_accepted"] > 20
    assert 0.1 < v["max_speed_mps"] <= 1.0 + 1e-6  # robots.u_max_mps
    # Values: the goal lies east-north-east of the start, so the vehicle got +east more than +north.
    n, e, d = v["last_setpoint_ned"]
    assert e > 0.05 and e > n > -0.05 and d == 0.0
    # ...and the robot went that way in the world frame.
    p = np.array(positions(out)[-1])
    assert np.dot(p - START, np.subtract(GOAL, START)) > 0.9 * np.linalg.norm(p - START) * np.linalg.norm(
        np.subtract(GOAL, START))


def test_link_loss_makes_the_adapter_hold_and_it_resumes_when_the_link_returns(tmp_path):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    zport, mport = free_port(), free_udp_base(1)
    relay = Relay(mport)
    args = common(swarm, "mavlink.link_timeout_s=1.0", "mavlink.telemetry_timeout_s=5.0")
    out = tmp_path / "run"
    log = tmp_path / "agent.log"
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", "--mavlink", str(mport), "--out", str(out),
                 *args, *loopback_args(zport, listen=True)], tmp_path / "sim.log")
    agent = spawn(["-m", "realm_swarm.cli", "agent", "--id", "0", "--vehicle", f"mavlink:udpout:127.0.0.1:{relay.port}",
                   *args, *loopback_args(zport, listen=False)], log)
    try:
        with running(agent, sim):
            wait_for(lambda: "vehicle ready" in text(log), 60, "the vehicle to be set up")

            def flying(since: float) -> bool:
                return any(abs(s.msg.vx) + abs(s.msg.vy) > 0.05 for s in relay.setpoints(since))

            wait_for(lambda: flying(0.0), 60, "non-zero setpoints")
            cut = time.monotonic()
            relay.cut.set()  # the vehicle stops answering
            wait_for(lambda: "link lost" in text(log), 10, "the adapter to notice the link loss")
            lost = time.monotonic()
            time.sleep(1.0)  # let the hold stream for a second (the condition is the record below)
            held = relay.setpoints(lost + 0.05)
            assert len(held) >= 10  # still streaming at >= 10 Hz while the link is down
            assert all(s.msg.vx == 0.0 and s.msg.vy == 0.0 and s.msg.vz == 0.0 for s in held)
            assert lost - cut < 1.0 + 1.5  # link_timeout_s plus polling
            restored = time.monotonic()
            relay.cut.clear()
            wait_for(lambda: "link back" in text(log), 10, "the adapter to see the link again")
            wait_for(lambda: flying(restored), 20, "non-zero setpoints after the link returned")
            # Garbage and NaN telemetry from the "vehicle" are counted and logged, never fatal.
            nan_pose = mavlink.MAVLink(None, srcSystem=1, srcComponent=1).local_position_ned_encode(
                10, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)
            relay.inject(nan_pose.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
            wait_for(lambda: "non-finite LOCAL_POSITION_NED" in text(log), 10, "the NaN pose to be counted")
            relay.inject(b"\xfd\x09garbage-not-mavlink\x00\xff")
            wait_for(lambda: "bad data" in text(log), 10, "the garbage to be counted")
            after = time.monotonic()
            wait_for(lambda: flying(after), 10, "the adapter to keep flying")
            assert agent.poll() is None
    finally:
        relay.close()
    assert "failsafe hold: link lost" in text(log)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mavsdk_connects_reads_telemetry_arms_and_px4_offboard_flies(tmp_path, autopilot):
    import subprocess
    import sys

    swarm = f"t{uuid.uuid4().hex[:8]}"
    zport, mport = free_port(), free_udp_base(2)
    # Two robots: MAVSDK talks to the second (system id 2, port base + 1).
    args = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=2",
            "--set", "robots.starts=[[2.0, 2.0], [3.0, 5.0]]", "--set", f'mavlink.sim_autopilot="{autopilot}"']
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", "--mavlink", str(mport), *args,
                 *loopback_args(zport, listen=True)], tmp_path / "sim.log")
    client = [sys.executable, "tests/integration/mavsdk_client.py", str(mport + 1)]
    if autopilot == "px4":
        client.append("--offboard")
    with running(sim):
        wait_for(lambda: "MAVLink fleet" in text(tmp_path / "sim.log"), 60, "the fleet to be up")
        done = subprocess.run(client, capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert sim.poll() is None
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["version"].startswith("v4.")
    assert out["autopilot_found"] and out["connected"] and out["system_id"] == 2
    assert out["autopilot_type"] == ("PX4" if autopilot == "px4" else "ARDUPILOT")
    # Robot 1 stands at world (3, 5): 5 m north, 3 m east of the shared local origin.
    assert math.isclose(out["north_m"], 5.0, abs_tol=0.01) and math.isclose(out["east_m"], 3.0, abs_tol=0.01)
    assert out["latitude_deg"] > 47.39 and out["longitude_deg"] > 8.54
    assert out["is_armable"] and out["armed_before"] is False
    assert out["arm"] == "SUCCESS" and out["armed_after"] is True
    if autopilot == "px4":
        assert out["offboard_start"] == "SUCCESS"
        assert out["velocity_north_m_s"] == pytest.approx(0.5, abs=0.05)
        assert abs(out["velocity_east_m_s"]) < 0.05


def test_mavproxy_routes_heartbeats_telemetry_and_commands_and_the_vehicle_counts_bad_input(tmp_path):
    import sys
    from pathlib import Path

    from realm_swarm.mavlink_link import connect

    swarm = f"t{uuid.uuid4().hex[:8]}"
    zport, mport, cport = free_port(), free_udp_base(1), free_udp_base(1)
    args = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=1", "--set", "robots.starts=[[3.0, 5.0]]"]
    out = tmp_path / "run"
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", "--mavlink", str(mport), "--out", str(out), *args,
                 *loopback_args(zport, listen=True)], tmp_path / "sim.log")
    client = connect(f"udpin:127.0.0.1:{cport}", 250, 190)
    mavproxy = Path(sys.executable).parent / "mavproxy.py"
    proxy = spawn([str(mavproxy), f"--master=udpout:127.0.0.1:{mport}", f"--out=udpout:127.0.0.1:{cport}",
                   "--daemon", "--non-interactive", f"--state-basedir={tmp_path}",
                   f"--logfile={tmp_path / 'mav.tlog'}"],
                  tmp_path / "mavproxy.log")
    seen: dict[str, object] = {}

    def pump() -> None:
        while (m := client.recv_match(blocking=False)) is not None:
            if m.get_srcSystem() == 1:
                seen[m.get_type()] = m

    try:
        with running(proxy, sim):
            wait_for(lambda: (pump() or True) and {"HEARTBEAT", "LOCAL_POSITION_NED", "OBSTACLE_DISTANCE",
                                                   "ATTITUDE", "SYS_STATUS"} <= set(seen), 60,
                     "the vehicle's heartbeat and telemetry through MAVProxy")
            hb = seen["HEARTBEAT"]
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == mavlink.MAV_TYPE_QUADROTOR
            assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            pos = seen["LOCAL_POSITION_NED"]
            assert math.isclose(pos.x, 5.0, abs_tol=1e-3) and math.isclose(pos.y, 3.0, abs_tol=1e-3)

            def acked(cmd: int) -> bool:
                pump()
                return "COMMAND_ACK" in seen and seen["COMMAND_ACK"].command == cmd

            def command(cmd: int, *params: float) -> object:
                # UDP through a router: send again (as a GCS does) until the answer comes back.
                seen.pop("COMMAND_ACK", None)
                for _ in range(20):
                    client.mav.command_long_send(1, 1, cmd, 0, *params, *([0.0] * (7 - len(params))))
                    try:
                        wait_for(lambda: acked(cmd), 1.0, f"COMMAND_ACK for {cmd}")
                        return seen["COMMAND_ACK"]
                    except AssertionError:
                        continue
                raise AssertionError(f"no COMMAND_ACK for command {cmd} through MAVProxy")

            ack = command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.target_system == 250
            seen.pop("HEARTBEAT")
            wait_for(lambda: (pump() or True) and "HEARTBEAT" in seen
                     and bool(seen["HEARTBEAT"].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), 10,
                     "an armed HEARTBEAT")
            ack = command(mavlink.MAV_CMD_DO_SET_SERVO, 5.0, 1500.0)
            assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
            # Bad input straight at the vehicle port: garbage bytes and a NaN setpoint.
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                bad = mavlink.MAVLink(None, srcSystem=251, srcComponent=1).set_position_target_local_ned_encode(
                    0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, math.nan, 0.0, 0.0, 0, 0, 0, 0, 0)
                raw.sendto(bad.pack(mavlink.MAVLink(None, srcSystem=251, srcComponent=1)), ("127.0.0.1", mport))
                # (garbage last: pymavlink's parser reads a link as one stream, so a bogus length in
                # it swallows the start of the next datagram, which is then counted as bad data too)
                raw.sendto(b"\xfe\x21not a mavlink frame at all", ("127.0.0.1", mport))
            ack = command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)  # and it still answers
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert sim.poll() is None and proxy.poll() is None
            assert stop(sim) == 130
    finally:
        client.close()
    v = json.loads((out / "summary.json").read_text())["mavlink_vehicles"]["0"]
    assert v["invalid_messages"] >= 1 and v["setpoints_invalid"] == 1 and v["setpoints_accepted"] == 0


def test_an_agent_whose_vehicle_never_answers_exits_with_a_clear_error(tmp_path):
    import subprocess
    import sys

    mport = free_udp_base(1)  # nothing listens there
    args = [sys.executable, "-m", "realm_swarm.cli", "agent", "--id", "0",
            "--vehicle", f"mavlink:udpout:127.0.0.1:{mport}",
            "--set", f'run.swarm="t{uuid.uuid4().hex[:8]}"', "--set", "robots.count=1",
            "--set", "mavlink.heartbeat_wait_s=1.5", *loopback_args(free_port(), listen=True)]
    done = subprocess.run(args, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 1
    assert "no HEARTBEAT from an autopilot on udpout:127.0.0.1" in done.stderr and "within 2 s" in done.stderr
    bad = subprocess.run([*args[:7], "mavlink", *args[8:]], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert bad.returncode == 2 and "expected 'sim' or 'mavlink:<connection>'" in bad.stderr


@pytest.mark.parametrize("link", ["udpin", "tcp"])
def test_the_adapter_flies_through_mavproxy_over_udpin_and_tcp(tmp_path, link):
    import sys
    from pathlib import Path

    swarm = f"t{uuid.uuid4().hex[:8]}"
    zport, mport = free_port(), free_udp_base(1)
    aport = free_udp_base(1) if link == "udpin" else free_port()
    out_arg = f"--out=udpout:127.0.0.1:{aport}" if link == "udpin" else f"--out=tcpin:127.0.0.1:{aport}"
    args = common(swarm)
    out = tmp_path / "run"
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", "--mavlink", str(mport), "--out", str(out),
                 *args, *loopback_args(zport, listen=True)], tmp_path / "sim.log")
    mavproxy = Path(sys.executable).parent / "mavproxy.py"
    proxy = spawn([str(mavproxy), f"--master=udpout:127.0.0.1:{mport}", out_arg, "--daemon", "--non-interactive",
                   f"--state-basedir={tmp_path}", f"--logfile={tmp_path / 'mav.tlog'}"], tmp_path / "mavproxy.log")
    agent = spawn(["-m", "realm_swarm.cli", "agent", "--id", "0", "--vehicle", f"mavlink:{link}:127.0.0.1:{aport}",
                   *args, *loopback_args(zport, listen=False)], tmp_path / "agent.log")
    with running(agent, proxy, sim):
        wait_for(lambda: "vehicle ready" in text(tmp_path / "agent.log"), 90, "the vehicle to be set up via MAVProxy")
        wait_for(lambda: moved(out, 1.0), 60, "the robot to move 1 m")
        assert stop(sim) == 130
    v = json.loads((out / "summary.json").read_text())["mavlink_vehicles"]["0"]
    assert v["armed"] and v["guided"] and v["setpoints_accepted"] > 10 and v["setpoints_invalid"] == 0
    assert v["setpoint_rate_hz"] >= 10.0
