"""Agent benchmark: one robot's control step with 6 neighbours, (de)serialisation included.

The whole team of 7 runs the sync tick in process (states, every estimator round, commands),
and robot 0's share of it is timed: its own scan, what it sends, decoding what it receives, its
rounds and its command. (Until December 2026 the neighbours' messages were built without their
estimators running: their tables never grew and their rows never reached robot 0, which
undercounted the estimator's work.) Measured with lidar noise, so every scan and region is new
(the worst case, robots in motion); a second row gives the same team standing still with
noise-free scans.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from agents.harness import InProcessTeam
from agents.node import AgentNode
from realm_swarm.config import load_config
from realm_swarm.messages import Links, Odom, Scan
from realm_swarm.robot_messages import Est, State
from sim_server.sim import load_world

TARGET_P99_MS = 5.0


class StepTimes(NamedTuple):
    """What ``control_step_ms`` measured: per-tick times [ms] and the message sizes [B]."""

    wall: np.ndarray
    cpu: np.ndarray
    mapping: np.ndarray
    """The own scan's map integration, after the command (outside the step, as in the runner)."""
    state_bytes: int
    scan_bytes: int
    rounds: int
    trusted: float
    """Share of the ticks whose command had robot 0's estimate trusted (the estimator runs team-wide)."""


class _Stopwatch:
    """Wall and thread CPU time [ms] summed over the ``with`` blocks it times."""

    def __init__(self) -> None:
        self.wall = self.cpu = 0.0
        self._on = True

    def only(self, on: bool) -> _Stopwatch:
        """The next block is timed only if ``on``."""
        self._on = on
        return self

    def __enter__(self) -> None:
        self._start = (time.perf_counter(), time.thread_time())

    def __exit__(self, *exc: object) -> None:
        if self._on:
            self.wall += time.perf_counter() - self._start[0]
            self.cpu += time.thread_time() - self._start[1]
        self._on = True

    def take(self) -> tuple[float, float]:
        """The sums since the last take [ms], and start again."""
        out = (self.wall * 1e3, self.cpu * 1e3)
        self.wall = self.cpu = 0.0
        return out


def _deliver(nodes: list[AgentNode], timed: AgentNode, clock: _Stopwatch, wire: dict[int, bytes],
             receive: Callable[[AgentNode, bytes], None], then: Callable[[AgentNode], None]) -> None:
    """Every node takes what its radio admits of ``wire`` (sender -> payload), then ``then``; ``timed`` is timed."""
    for n in nodes:
        with clock.only(n is timed):
            for j, payload in wire.items():
                if j != n.robot_id and n.admits(j):
                    receive(n, payload)
            then(n)


def control_step_ms(ticks: int = 150, noise_m: float = 0.01) -> StepTimes:
    """Wall and CPU times [ms] of robot 0's step in a team of 7 in one room (6 neighbours); state and scan sizes.

    The CPU time (this thread's) leaves out what the machine took away: on this VM the wall
    time's tail follows other load and the hypervisor's steal, not the step. ``noise_m``: lidar
    noise [m]. The team stands still; with noise every scan is new, as for robots in motion (no
    region is kept or decoded from memory, ``AgentNode.on_scan``, ``State.visible_region``); at
    0 the scans repeat and those memos answer.
    """
    starts = "[[3.0, 5.0], [4.2, 5.0], [1.8, 5.0], [3.0, 6.2], [3.0, 3.8], [4.2, 6.2], [1.8, 3.8]]"
    cfg = load_config(None, ["robots.count=7", f"robots.starts={starts}", "agent.k_c=0.0",
                             f"lidar.noise_std_m={noise_m}"])
    team = InProcessTeam(cfg, load_world(cfg))
    for _ in range(5):
        team.step()
    node, others = team.nodes[0], team.nodes[1:]
    times, cpu, mapping = [], [], []
    state_size = scan_size = 0
    clock = _Stopwatch()
    trusted = 0
    for _ in range(ticks):
        obs = team.sim.sense()
        links = Links(obs.tick, obs.t_s, cfg.radio.model, obs.links, obs.forming).to_bytes()
        lidar = team.sim.lidar
        scans = [Scan(i, obs.tick, obs.t_s, float(lidar.angles[0]), 2 * np.pi / lidar.beams, lidar.max_range_m,
                      obs.scans.ranges_m[i], obs.scans.robot_hit[i]).to_bytes() for i in range(7)]
        odoms = [Odom(i, obs.tick, obs.t_s, float(x), float(y), 0.0).to_bytes()
                 for i, (x, y) in enumerate(obs.positions)]
        for n in team.nodes:
            n.on_links(Links.from_bytes(links, only=n.robot_id))
        # The whole team runs the sync tick as the runner does (the harness's order); only
        # robot 0's share is timed: its own sensing, decoding what it receives, its rounds, its command.
        with clock:
            node.on_odom(Odom.from_bytes(odoms[0]))
            node.on_scan(Scan.from_bytes(scans[0]))
            mine = node.state_msg()
            assert mine is not None
            wire = {0: mine.to_bytes()}
        state_size, scan_size = len(wire[0]), len(scans[0])
        for n in others:
            n.on_odom(Odom.from_bytes(odoms[n.robot_id]))
            n.on_scan(Scan.from_bytes(scans[n.robot_id]))
            if (s := n.state_msg()) is not None:
                wire[n.robot_id] = s.to_bytes()
        _deliver(team.nodes, node, clock, wire, lambda n, p: n.on_state(State.from_bytes(p)), AgentNode.prepare_edges)
        rounds = node.est_rounds
        for r in range(rounds):
            with clock:
                outs = {0: node.est_msg(obs.tick * rounds + r).to_bytes()}
            outs.update({n.robot_id: n.est_msg(obs.tick * rounds + r).to_bytes() for n in others})
            _deliver(team.nodes, node, clock, outs, lambda n, p: n.on_est(Est.from_bytes(p)), AgentNode.est_round)
        with clock:
            cmd, tel = node.command()
            cmd.to_bytes()
            tel.to_bytes()
        trusted += tel.trusted
        wall, thread = clock.take()
        times.append(wall)
        cpu.append(thread)
        # As the real-time runner does: the own scan goes into the map after the command is out.
        start = time.perf_counter()
        node.flush_map()
        mapping.append((time.perf_counter() - start) * 1e3)
        for n in others:
            n.command()
            n.flush_map()
        team.sim.advance(np.zeros((7, 2)), np.zeros(7))
    return StepTimes(np.array(times), np.array(cpu), np.array(mapping), state_size, scan_size, node.est_rounds,
                     trusted / max(ticks, 1))


def run(print_fn: Callable[[str], None] = print) -> dict[str, float]:
    """Print the control-step table: wall time (the target's measure) and CPU time side by side."""
    times, cpu, mapping, state_size, scan_size, rounds, trusted = control_step_ms(ticks=300)
    p50, p99 = float(np.percentile(times, 50)), float(np.percentile(times, 99))
    c50, c99 = float(np.percentile(cpu, 50)), float(np.percentile(cpu, 99))
    verdict = "met" if p99 <= TARGET_P99_MS else "MISSED"
    label = f"agent control step, 6 neighbours, {rounds} estimator rounds"
    print_fn(f"(robot 0 of a sync team of 7 standing in one room, every robot running; its estimate trusted"
             f" on {trusted:.0%} of the {len(times)} ticks)")
    print_fn(f"{label:<56} p50 {p50:6.2f} ms  p99 {p99:6.2f} ms"
             f"  target p99 <= {TARGET_P99_MS:.0f} ms: {verdict}")
    print_fn(f"{'  the same steps, CPU time of the thread':<56} p50 {c50:6.2f} ms  p99 {c99:6.2f} ms"
             f"  ({'met' if c99 <= TARGET_P99_MS else 'MISSED'} on CPU time)")
    print_fn(f"{'  the own scan into the map, after the command':<56} p50 {np.percentile(mapping, 50):6.2f} ms"
             f"  p99 {np.percentile(mapping, 99):6.2f} ms  (outside the step, as in the runner)")
    still = control_step_ms(ticks=150, noise_m=0.0).wall
    print_fn(f"{'  robots standing still, noise-free scans (memos answer)':<56} p50 {np.percentile(still, 50):6.2f} ms"
             f"  p99 {np.percentile(still, 99):6.2f} ms")
    print_fn(f"{'state message (pose + flipped hull) vs raw scan':<56} {state_size} B vs {scan_size} B")
    return {"control_step_p50_ms": p50, "control_step_p99_ms": p99, "control_step_cpu_p50_ms": c50,
            "control_step_cpu_p99_ms": c99, "control_step_still_p50_ms": float(np.percentile(still, 50)),
            "map_integrate_p50_ms": float(np.percentile(mapping, 50)), "state_bytes": state_size,
            "scan_bytes": scan_size, "trusted_fraction": trusted}
