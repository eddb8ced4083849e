"""Agent benchmark: one robot's control step with 6 neighbours, (de)serialisation included.

Measured with lidar noise, so every scan and region is new (the worst case, robots in
motion); a second row gives the same team standing still with noise-free scans.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from agents.harness import InProcessTeam
from realm_swarm.config import load_config
from realm_swarm.messages import Odom, Scan
from realm_swarm.robot_messages import Est, State
from sim_server.sim import load_world

TARGET_P99_MS = 5.0


def control_step_ms(ticks: int = 150, noise_m: float = 0.01) -> tuple[np.ndarray, np.ndarray, int, int, int]:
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
    node = team.nodes[0]
    times, cpu = [], []
    state_size = scan_size = 0
    for _ in range(ticks):
        obs = team.sim.sense()
        lidar = team.sim.lidar
        scan = Scan(0, obs.tick, obs.t_s, float(lidar.angles[0]), 2 * np.pi / lidar.beams, lidar.max_range_m,
                    obs.scans.ranges_m[0], obs.scans.robot_hit[0]).to_bytes()
        x0, y0 = (float(v) for v in obs.positions[0])
        odom = Odom(0, obs.tick, obs.t_s, x0, y0, 0.0).to_bytes()
        # Neighbours' messages as they would arrive this tick (built outside the timed part).
        others = team.nodes[1:]
        for n in others:
            x, y = obs.positions[n.robot_id]
            n.on_odom(Odom(n.robot_id, obs.tick, obs.t_s, float(x), float(y), 0.0))
            n.on_scan(Scan(n.robot_id, obs.tick, obs.t_s, float(lidar.angles[0]), 2 * np.pi / lidar.beams,
                           lidar.max_range_m, obs.scans.ranges_m[n.robot_id], obs.scans.robot_hit[n.robot_id]))
        states = [s.to_bytes() for s in (n.state_msg() for n in others) if s is not None]
        rounds = node.est_rounds
        est_in = [[n.est_msg(obs.tick * rounds + r).to_bytes() for n in others] for r in range(rounds)]
        start, start_cpu = time.perf_counter(), time.thread_time()
        node.on_odom(Odom.from_bytes(odom))
        node.on_scan(Scan.from_bytes(scan))
        mine = node.state_msg()
        assert mine is not None
        state_size, scan_size = len(mine.to_bytes()), len(scan)
        for payload in states:
            node.on_state(State.from_bytes(payload))
        node.prepare_edges()
        for r in range(rounds):
            node.est_msg(obs.tick * rounds + r).to_bytes()
            for payload in est_in[r]:
                node.on_est(Est.from_bytes(payload))
            node.est_round()
        cmd, tel = node.command()
        cmd.to_bytes()
        tel.to_bytes()
        times.append((time.perf_counter() - start) * 1e3)
        cpu.append((time.thread_time() - start_cpu) * 1e3)
        team.sim.advance(np.zeros((7, 2)), np.zeros(7))
    return np.array(times), np.array(cpu), state_size, scan_size, node.est_rounds


def run(print_fn: Callable[[str], None] = print) -> dict[str, float]:
    """Print the control-step table: wall time (the target's measure) and CPU time side by side."""
    times, cpu, state_size, scan_size, rounds = control_step_ms(ticks=300)
    p50, p99 = float(np.percentile(times, 50)), float(np.percentile(times, 99))
    c50, c99 = float(np.percentile(cpu, 50)), float(np.percentile(cpu, 99))
    verdict = "met" if p99 <= TARGET_P99_MS else "MISSED"
    label = f"agent control step, 6 neighbours, {rounds} estimator rounds"
    print_fn(f"{label:<56} p50 {p50:6.2f} ms  p99 {p99:6.2f} ms"
             f"  target p99 <= {TARGET_P99_MS:.0f} ms: {verdict}")
    print_fn(f"{'  the same steps, CPU time of the thread':<56} p50 {c50:6.2f} ms  p99 {c99:6.2f} ms"
             f"  ({'met' if c99 <= TARGET_P99_MS else 'MISSED'} on CPU time)")
    still, _, _, _, _ = control_step_ms(ticks=150, noise_m=0.0)
    print_fn(f"{'  robots standing still, noise-free scans (memos answer)':<56} p50 {np.percentile(still, 50):6.2f} ms"
             f"  p99 {np.percentile(still, 99):6.2f} ms")
    print_fn(f"{'state message (pose + flipped hull) vs raw scan':<56} {state_size} B vs {scan_size} B")
    return {"control_step_p50_ms": p50, "control_step_p99_ms": p99, "control_step_cpu_p50_ms": c50,
            "control_step_cpu_p99_ms": c99, "control_step_still_p50_ms": float(np.percentile(still, 50)),
            "state_bytes": state_size, "scan_bytes": scan_size}
