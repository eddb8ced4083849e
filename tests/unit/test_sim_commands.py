"""The sim runner's choice of command per robot and tick (no Zenoh: a stand-in bus)."""

from __future__ import annotations

import time

import numpy as np

from realm_swarm import keys
from realm_swarm.config import load_config
from realm_swarm.messages import CmdVel
from realm_swarm.transport import Inbound
from sim_server.runner import SimRunner
from sim_server.sim import Simulator, load_world


class _Bus:
    def subscribe(self, key: str) -> None:
        pass

    def subscribe_liveliness(self, key: str) -> None:
        pass


def _runner(lockstep: bool) -> SimRunner:
    cfg = load_config(None, ['run.swarm="sc"', "robots.count=2", "robots.starts=[[2.0, 2.0], [4.0, 2.0]]",
                             f"run.lockstep={'true' if lockstep else 'false'}"])
    sim = Simulator(cfg, load_world(cfg), np.random.default_rng(0))
    return SimRunner(cfg, sim, _Bus(), None)  # type: ignore[arg-type]


def _send(runner: SimRunner, robot: int, tick: int, vx: float) -> None:
    runner.handle(Inbound(keys.robot("sc", robot, "cmd_vel"), CmdVel(robot, tick, vx, 0.0).to_bytes()))


def test_real_time_applies_fresh_commands_and_zeroes_answers_to_old_ticks() -> None:
    runner = _runner(lockstep=False)
    _send(runner, 0, 99, 0.5)  # answers the previous tick: applied
    _send(runner, 1, 60, 0.7)  # a robot resumed after a freeze answers a scan 4 s old: not applied
    _send(runner, 0, 90, 0.9)  # 1 s old (agent.stale_s): still applied ...
    _send(runner, 0, 99, 0.5)  # ... but the newest wins
    v, _ = runner.commands(100)
    assert v[0].tolist() == [0.5, 0.0] and v[1].tolist() == [0.0, 0.0]
    assert runner.stats.stale_commands == 1
    _send(runner, 0, 100, 0.4)  # a new answer, not applied yet ...
    runner.cmds[0].wall_s = time.monotonic() - 10.0  # ... but it arrived long ago: not applied either
    v, _ = runner.commands(101)
    assert v[0].tolist() == [0.0, 0.0] and runner.stats.spent_commands == 0


def test_real_time_applies_a_command_once_and_a_robot_running_late_stands_still_meanwhile() -> None:
    runner = _runner(lockstep=False)
    _send(runner, 0, 99, 0.5)
    assert runner.commands(100)[0][0].tolist() == [0.5, 0.0]
    # No newer command by the next tick: the step was checked once, from the pose it was computed at.
    assert runner.commands(101)[0][0].tolist() == [0.0, 0.0] and runner.stats.spent_commands == 1
    _send(runner, 0, 99, 0.5)  # a copy of the same answer is not a new step
    assert runner.commands(102)[0][0].tolist() == [0.0, 0.0] and runner.stats.spent_commands == 2
    _send(runner, 0, 101, 0.3)  # the next answer, one tick late: taken
    assert runner.commands(102)[0][0].tolist() == [0.3, 0.0]


def test_lockstep_applies_only_the_answer_to_this_tick() -> None:
    runner = _runner(lockstep=True)
    _send(runner, 0, 7, 0.5)
    _send(runner, 1, 6, 0.7)
    v, _ = runner.commands(7)
    assert v.tolist() == [[0.5, 0.0], [0.0, 0.0]] and runner.stats.stale_commands == 0
