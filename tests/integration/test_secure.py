"""The secured deployment (configs/zenoh/secure.json5) over real processes on 127.0.0.1.

Strangers (no credentials, a foreign CA, a wrong password, an authenticated non-member) and
non-operators cannot move a robot or give it a goal; the operator's goal is obeyed; members
hear each other. A robot whose links all fail says it is isolated and exits with code 3.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from realm_swarm import keys
from realm_swarm.messages import CmdVel, TruthMsg
from realm_swarm.robot_messages import Goal, Telemetry
from realm_swarm.transport import Bus, Inbound
from tests.integration.procs import ROOT, free_port, running, spawn, wait_for
from tests.integration.secure_net import client, linked, make_credentials, pump, secure_sets, tls_args

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="test certificates need the openssl binary")

STARTS = "[[2.0, 2.0], [4.0, 3.0], [6.0, 2.0]]"
"""Robots 0 and 1 run agents; robot 2 has none, so only a cmd_vel from the network could move it."""


class Watch:
    """The operator's view: truth positions, robot 0's telemetry and state."""

    def __init__(self, bus: Bus, swarm: str) -> None:
        self.bus = bus
        self.positions: dict[int, tuple[float, float]] = {}
        self.tick = 0
        self.telemetry: Telemetry | None = None
        self.states = 0
        bus.subscribe(keys.sim(swarm, "truth"))
        bus.subscribe(keys.robot(swarm, 0, "telemetry"))
        bus.subscribe(keys.robot(swarm, 0, "state"))

    def file(self, item: Inbound) -> None:
        if item.key.endswith("/truth"):
            truth = TruthMsg.from_bytes(item.payload)
            self.positions, self.tick = dict(truth.positions), truth.tick
        elif item.key.endswith("/telemetry"):
            self.telemetry = Telemetry.from_bytes(item.payload)
        else:
            self.states += 1

    def moved(self, robot: int, start: tuple[float, float]) -> float:
        x, y = self.positions[robot]
        return math.hypot(x - start[0], y - start[1])


def _goal_answers(bus: Bus, swarm: str, x: float, y: float, timeout_s: float = 1.0) -> list[bytes]:
    key = keys.robot(swarm, 0, "goal")
    return [r.ok.payload.to_bytes() for r in bus.session.get(key, payload=Goal(x, y).to_bytes(), timeout=timeout_s)
            if r.ok is not None]


def _realm_goal(swarm: str, port: int, creds: Path, identity: str = "",
                robot: int = 0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "realm_swarm.cli", "goal", "--swarm", swarm, str(robot), "3.5", "2.5", "--timeout", "8",
         *secure_sets(creds, identity), *tls_args(port, listen=False)],
        capture_output=True, text=True, timeout=90, cwd=ROOT,
    )


def test_strangers_cannot_command_robots_the_operator_can_and_members_hear_each_other(tmp_path):
    creds = make_credentials(tmp_path / "creds", 3, "guest")
    foreign = make_credentials(tmp_path / "foreign", 3)
    wrong = tmp_path / "wrong-password"
    shutil.copytree(creds, wrong)
    (wrong / "robot-2.password").write_text("not-the-password\n")
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    common = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=3", "--set", f"robots.starts={STARTS}",
              "--set", "agent.k_c=0.0", "--set", "run.stop_when_done=false", *secure_sets(creds)]
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", *common, *tls_args(port, listen=True)],
                tmp_path / "sim.log")
    # Robot 1 takes no goals from the network whoever sends them (its own goal policy).
    policy = {0: [], 1: ["--set", "goal_policy.accept_remote=false"]}
    agents = [spawn(["-m", "realm_swarm.cli", "agent", "--id", str(i), *common, *policy[i],
                     *tls_args(port, listen=False)], tmp_path / f"agent{i}.log") for i in (0, 1)]
    agent0_log = tmp_path / "agent0.log"
    with running(sim, *agents):
        wait_for(lambda: all("joined: heard" in (tmp_path / f"agent{i}.log").read_text() for i in (0, 1)), 60,
                 "both robots to join the secured swarm")
        watch = Watch(client(port, creds, "operator"), swarm)
        strangers: dict[str, Bus] = {}
        try:
            # Members hear each other: robot 0's edge row has robot 1 (built from robot 1's state).
            assert pump(watch.bus, watch.file, lambda: watch.telemetry is not None and 1 in watch.telemetry.row
                        and 2 in watch.positions, 30), "robot 0 never used robot 1's state"
            start2 = watch.positions[2]
            start0 = watch.positions[0]
            strangers = {
                "no credentials (plain tcp)": client(port, None, "", scheme="tcp"),
                "no credentials (tls, no certificate)": client(port, None, "", scheme="tls"),
                "a foreign CA": client(port, foreign, "robot-2"),
                "a wrong password": client(port, wrong, "robot-2"),
                "an authenticated non-member": client(port, creds, "guest"),
            }
            member = client(port, creds, "robot-2")
            strangers["a member sending a goal"] = member
            guest = strangers["an authenticated non-member"]
            guest_states: list[Inbound] = []
            guest.subscribe(keys.robot(swarm, 0, "state"))
            # The wait also gives every client time to link (or fail to).
            assert pump(watch.bus, watch.file, lambda: linked(guest) > 0 and linked(member) > 0, 10), \
                "the guest and the member never linked (their credentials are valid)"
            for name in ("no credentials (plain tcp)", "no credentials (tls, no certificate)", "a foreign CA",
                         "a wrong password"):
                assert linked(strangers[name]) == 0, f"a peer with {name} was let in"

            def intrude() -> None:
                for name, bus in strangers.items():
                    if name != "a member sending a goal":
                        bus.put(keys.robot(swarm, 2, "cmd_vel"), CmdVel(2, watch.tick, 0.8, 0.0).to_bytes())
                    bus.put(keys.robot(swarm, 0, "goal"), Goal(2.0, 4.0).to_json())
                watch.bus.put(keys.robot(swarm, 2, "cmd_vel"), CmdVel(2, watch.tick, 0.8, 0.0).to_bytes())

            states_before = watch.states
            t_end = time.monotonic() + 3.0
            pump(watch.bus, watch.file, lambda: time.monotonic() > t_end, 10, every=intrude)
            assert watch.moved(2, start2) < 0.05, "a cmd_vel from a non-member moved robot 2"
            assert watch.states > states_before, "the operator stopped receiving robot 0's state"
            guest.drain(guest_states.append, 0.1)
            assert guest_states == [], "a non-member received a member's state"
            for name, bus in strangers.items():
                assert _goal_answers(bus, swarm, 2.0, 4.0) == [], f"a goal query from {name} was answered"
            not_operator = _realm_goal(swarm, port, creds, identity="robot-1")
            assert not_operator.returncode == 1 and "did not answer" in not_operator.stderr, not_operator
            text = agent0_log.read_text()
            assert "accepted goal" not in text and "(2.00, 4.00)" not in text, text[-2000:]
            assert watch.moved(0, start0) < 0.3, "robot 0 moved before any operator goal"

            # The operator's goal is taken and obeyed.
            ok = _realm_goal(swarm, port, creds)
            assert ok.returncode == 0 and "robot 0: accepted: goal (3.50, 2.50)" in ok.stdout, ok
            refused = _realm_goal(swarm, port, creds, robot=1)
            assert refused.returncode == 1, refused
            assert "robot 1: rejected: goals from the network are disabled" in refused.stdout, refused
            assert pump(watch.bus, watch.file, lambda: math.dist(watch.positions[0], (3.5, 2.5)) < 0.4, 60), \
                f"robot 0 did not reach the operator's goal: at {watch.positions[0]}"
            # Positive control for the cmd_vel check: a member's command does move robot 2.
            assert pump(watch.bus, watch.file, lambda: watch.moved(2, start2) > 0.3, 15,
                        every=lambda: member.put(keys.robot(swarm, 2, "cmd_vel"),
                                                 CmdVel(2, watch.tick, 0.8, 0.0).to_bytes())), \
                "a member's cmd_vel did not move robot 2 either: the check above proved nothing"
        finally:
            for bus in (*strangers.values(), watch.bus):
                bus.close()
        assert all(a.poll() is None for a in agents), "a robot died during the test"
    assert "refused" not in agent0_log.read_text()  # ACL dropped the strangers' goals before the robot saw them


def test_a_robot_that_cannot_authenticate_says_it_is_isolated_and_exits_3(tmp_path):
    creds = make_credentials(tmp_path / "creds", 2, "guest")
    wrong = tmp_path / "wrong-password"
    shutil.copytree(creds, wrong)
    (wrong / "robot-0.password").write_text("not-the-password\n")
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    # A team of two whose robot 1 never starts: the robots under test have a teammate to look for, too.
    common = ["--set", f'run.swarm="{swarm}"', "--set", "robots.count=2", "--set", "zenoh.join_timeout_s=3.0"]
    sim = spawn(["-m", "realm_swarm.cli", "sim", "--duration", "0", *common, *secure_sets(creds),
                 *tls_args(port, listen=True)], tmp_path / "sim.log")
    cases = {
        "wrong-password": [*secure_sets(wrong), *tls_args(port, listen=False)],
        "plain": ["--set", "zenoh.multicast_scouting=false", "--listen", "tcp/127.0.0.1:0",
                  "--connect", f"tls/127.0.0.1:{port}"],
        "guest": [*secure_sets(creds, "guest"), *tls_args(port, listen=False)],
    }
    agents = {name: spawn(["-m", "realm_swarm.cli", "agent", "--id", "0", *common, *args], tmp_path / f"{name}.log")
              for name, args in cases.items()}
    with running(sim, *agents.values()):
        wait_for(lambda: all(a.poll() is not None for a in agents.values()), 90, "the isolated robots to give up")
        assert sim.poll() is None
    logs = {name: (tmp_path / f"{name}.log").read_text() for name in cases}
    for name, proc in agents.items():
        assert proc.returncode == 3, (name, logs[name][-2000:])
        assert "robot 0 is isolated" in logs[name], logs[name][-2000:]
    assert "no Zenoh link to any peer or router within 3.0s" in logs["wrong-password"]
    assert "no Zenoh link to any peer or router" in logs["plain"]
    # The guest's links are up (valid certificate and password) but access control lets nothing through.
    assert "linked to 1 Zenoh node(s) but heard neither the sim nor a teammate" in logs["guest"], logs["guest"]
