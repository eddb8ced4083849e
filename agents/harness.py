"""The simulator and a team of ``AgentNode``s in one process, messages passed as bytes.

No Zenoh: this is the in-memory bus for tests and benchmarks of the node logic. Every
message still goes through ``to_bytes`` / ``from_bytes`` and the radio filter, so what
a node sees is what it would see over the network in lockstep.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents.node import AgentNode, node_rng
from realm_swarm.config import Config
from realm_swarm.connectivity import fiedler
from realm_swarm.messages import CmdVel, Links, Odom, Scan
from realm_swarm.robot_messages import Est, Goal, MapDelta, State, Telemetry
from sim_server.builtin_worlds import BuiltinWorld
from sim_server.sim import Observation, Simulator


@dataclass
class TickLog:
    """What one tick looked like."""

    obs: Observation
    telemetry: list[Telemetry]
    weighted_lambda2: float
    """lambda2 of the A_ij the agents report (symmetrised), the estimator's reference."""
    commands: np.ndarray = field(repr=False)


class InProcessTeam:
    """Run ``cfg.robots.count`` nodes against a ``Simulator`` in lockstep."""

    def __init__(self, cfg: Config, world: BuiltinWorld, seed: int | None = None, centralized: bool = False) -> None:
        """``seed``: the nodes' random streams (default ``run.seed``, as the robot processes seed them).

        ``centralized``: the controller gets the exact lambda2/v2 of the team's A (the reference).
        """
        self.cfg = cfg
        self.centralized = centralized
        self.sim = Simulator(cfg, world, np.random.default_rng(cfg.run.seed))
        seed = cfg.run.seed if seed is None else seed
        self.nodes = [AgentNode(cfg, i, node_rng(seed, i)) for i in range(cfg.robots.count)]
        for node in self.nodes:
            node.set_world_box(self.sim.world.bounds)
            rejected = node.queue_scenario_goals()
            if rejected:
                raise ValueError(f"robot {node.robot_id}: scenario goal rejected: {rejected[0]}")
        self.log: list[TickLog] = []
        self.dead: set[int] = set()

    def kill(self, robot: int) -> None:
        """Robot ``robot``'s process dies: it stops sending and commanding; the others see its token go."""
        self.dead.add(robot)
        for node in self.live_nodes():
            node.on_alive(robot, False)

    def live_nodes(self) -> list[AgentNode]:
        """Nodes whose process is running."""
        return [n for n in self.nodes if n.robot_id not in self.dead]

    def goal(self, robot: int, x: float, y: float, hold_s: float = 0.0) -> str | None:
        """Send a goal as JSON text, as any Zenoh client would."""
        return self.nodes[robot].on_goal(Goal.parse(Goal(x, y, hold_s).to_json()))

    def step(self) -> TickLog:
        """One lockstep tick."""
        obs = self.sim.sense()
        links = Links(obs.tick, obs.t_s, self.cfg.radio.model, obs.links, obs.forming).to_bytes()
        lidar = self.sim.lidar
        live = self.live_nodes()
        for node in live:
            i = node.robot_id
            node.on_links(Links.from_bytes(links, only=i))
            x, y = obs.positions[i]
            node.on_odom(Odom.from_bytes(Odom(i, obs.tick, obs.t_s, float(x), float(y), float(obs.yaws[i])).to_bytes()))
            scan = Scan(i, obs.tick, obs.t_s, float(lidar.angles[0]), 2 * np.pi / lidar.beams, lidar.max_range_m,
                        obs.scans.ranges_m[i], obs.scans.robot_hit[i])
            node.on_scan(Scan.from_bytes(scan.to_bytes()))
        self._share_maps(live)
        if live and live[0].pipelined and not self.centralized:
            return self._finish_pipelined(obs, live)
        wire = {}
        for n in live:
            s = n.state_msg()
            if s is not None:
                wire[n.robot_id] = s.to_bytes()
        for node in live:
            for j, payload in wire.items():
                if j != node.robot_id and node.admits(j):
                    node.on_state(State.from_bytes(payload))
            node.prepare_edges()
        if self.centralized and len(live) >= 2:
            ids = [n.robot_id for n in live]
            index = {r: k for k, r in enumerate(ids)}
            a = np.zeros((len(ids), len(ids)))
            for n in live:
                if n.row is not None:
                    for j, w in zip(n.row_ids, n.row.weight, strict=True):
                        if j in index:
                            a[index[n.robot_id], index[j]] += 0.5 * w
                            a[index[j], index[n.robot_id]] += 0.5 * w
            lam, v2 = fiedler(a)
            for n in live:
                n.exact = (lam, {r: float(v2[index[r]]) for r in ids})
        # The centralized reference runs the estimator too, only to start when the distributed
        # team would (its cold start); from then on the exact values replace the estimate.
        rounds = live[0].est_rounds if live else 0
        for r in range(rounds):
            outs = {n.robot_id: n.est_msg(obs.tick * rounds + r).to_bytes() for n in live}
            for node in live:
                for j, payload in outs.items():
                    if j != node.robot_id and node.admits(j):
                        node.on_est(Est.from_bytes(payload))
                node.est_round()
        return self._command(obs, live)

    def _share_maps(self, live: list[AgentNode]) -> None:
        """Map deltas of the robots due this tick, to their linked neighbours."""
        wire = {n.robot_id: d.to_bytes() for n in live if (d := n.map_msg()) is not None}
        for node in live:
            for j, payload in wire.items():
                if j != node.robot_id and node.admits(j):
                    node.on_map(MapDelta.from_bytes(payload))

    def _finish_pipelined(self, obs: Observation, live: list[AgentNode]) -> TickLog:
        """Pipelined exchange: every node works from the others' previous-tick states, then sends its own."""
        for node in live:
            node.prepare_edges()
            node.pipelined_round()
        entry = self._command(obs, live)
        wire = {n.robot_id: s.to_bytes() for n in live if (s := n.state_msg()) is not None}
        for node in live:
            for j, payload in wire.items():
                if j != node.robot_id and node.admits(j):
                    node.on_state(State.from_bytes(payload))
        return entry

    def _command(self, obs: Observation, live: list[AgentNode]) -> TickLog:
        tels = []
        v = np.zeros((len(self.nodes), 2))
        for node in live:
            cmd, tel = node.command()
            cmd = CmdVel.from_bytes(cmd.to_bytes())
            v[cmd.robot_id] = (cmd.vx_mps, cmd.vy_mps)
            tels.append(Telemetry.from_bytes(tel.to_bytes()))
        self.sim.advance(v, np.zeros(len(self.nodes)))
        entry = TickLog(obs, tels, weighted_lambda2(tels, [n.robot_id for n in live]), v)
        self.log.append(entry)
        return entry


def weighted_lambda2(telemetry: list[Telemetry], robots: list[int]) -> float:
    """lambda2 of the agents' reported A_ij among ``robots``, symmetrised as (A_ij + A_ji) / 2."""
    n = len(robots)
    index = {r: k for k, r in enumerate(robots)}
    a = np.zeros((n, n))
    for t in telemetry:
        for j, w in t.row.items():
            if t.robot_id in index and j in index:
                a[index[t.robot_id], index[j]] += 0.5 * w
                a[index[j], index[t.robot_id]] += 0.5 * w
    if n < 2:
        return 0.0
    return fiedler(a)[0]
