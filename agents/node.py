"""One robot's logic, with no middleware: handlers for each input and explicit outputs.

A tick, as the runner drives it, in the ``sync`` exchange:
``on_links`` / ``on_odom`` / ``on_scan`` (own sensing) -> ``state_msg()`` to the
neighbours -> ``on_state`` for theirs -> ``prepare_edges()`` (A_ij row) ->
``est_rounds`` x (``est_msg()`` out, ``on_est`` in, ``est_round()``) ->
``command()`` -> cmd_vel and telemetry. In the ``pipelined`` exchange nothing waits
for this tick's neighbour states: ``on_scan`` -> ``prepare_edges()`` with the latest
states -> ``pipelined_round()`` (the estimator variables rode in the neighbours'
previous states) -> ``command()`` -> ``state_msg()`` (carrying the variables for the
next round). Messages from peers the radio says are unlinked are dropped before any
of this sees them.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agents.navigator import Navigator
from agents.realm_control import TREE_CLEARANCE_M, RealmControl
from agents.stale_guard import blocking_peer, silent_peers
from realm_swarm.arraytypes import BoolArray, FloatArray, Vector
from realm_swarm.config import Config
from realm_swarm.connectivity import combine_command, connectivity_velocity, lambda2_gradient
from realm_swarm.edges import EdgeRow, Neighbour, edge_row
from realm_swarm.estimator import EstimatorVars, FiedlerEstimator
from realm_swarm.follow import body_scale, segment_clearance
from realm_swarm.frames import rot2
from realm_swarm.frontier import Pick
from realm_swarm.mapping import GridSpec, OccupancyMap
from realm_swarm.messages import CmdVel, Links, Odom, Scan
from realm_swarm.radio import RadioFilter
from realm_swarm.robot_messages import Est, Goal, MapDelta, Role, State, Telemetry
from realm_swarm.team import EXPLORE_DONE, HAS_TARGET, HOLDING, LAST_STAGE, LEADS, Record, TeamTable, elect
from realm_swarm.visibility import VisibleRegion

log = logging.getLogger("realm.agent")

@dataclass
class _Peer:
    state: State
    region: VisibleRegion
    received_tick: int


@dataclass
class _GoalSlot:
    goal: Goal
    reached_at_s: float | None = None
    frontier: bool = False
    """An exploration target (picked from the map), not an operator's goal."""


class AgentNode:
    """Robot ``robot_id`` of a team configured by ``cfg``."""

    def __init__(self, cfg: Config, robot_id: int, rng: np.random.Generator) -> None:
        if not 0 <= robot_id < cfg.robots.count:
            raise ValueError(f"robot id {robot_id}: the team has robots 0..{cfg.robots.count - 1}")
        self.cfg = cfg
        self.robot_id = robot_id
        self.alive: set[int] = set(range(cfg.robots.count))
        self.estimator = FiedlerEstimator(robot_id, cfg.robots.count, rng, epoch=_epoch(self.alive))
        self._weights_of: tuple[object, FiedlerEstimator, dict[int, float]] | None = None
        self.radio: RadioFilter[object] = RadioFilter(robot_id, rng)
        self.position: Vector | None = None
        self.yaw = 0.0
        self.tick = -1
        self.t_s = 0.0
        self.region: VisibleRegion | None = None
        self._region_key: tuple[bytes, bytes, float, float, float] | None = None
        """The scan ``region`` was built from (``on_scan``)."""
        self.nearest_obstacle: Vector | None = None
        self.peers: dict[int, _Peer] = {}
        self.est_inbox: dict[int, EstimatorVars] = {}
        self.peer_est: dict[tuple[int, int], EstimatorVars] = {}
        """Pipelined exchange: neighbours' estimator variables by (robot, round)."""
        self.est_missing = 0
        """Pipelined rounds in which a fresh neighbour's variables for the round were not in."""
        self.goals: list[_GoalSlot] = []
        self.goal_seq: tuple[int, Goal] | None = None
        """The sequenced goal with the highest ``seq`` taken so far."""
        self.goal_replays = 0
        """Sequenced goals refused as replayed or out of order."""
        self.row: EdgeRow | None = None
        self.row_ids: list[int] = []
        self.invalid_messages = 0
        self.replayed = 0
        self.blind_holds = 0
        """Ticks this robot held still because a silent teammate could be in its way."""
        """Neighbour states dropped because a newer (or the same) one of that robot was already held."""
        self.last_uc = np.zeros(2)
        self.last_un = np.zeros(2)
        self.step_ms = 0.0
        self.role: Role = "follower"
        self.goals_reached = 0
        self.goals_total = 0
        self.exact: tuple[float, dict[int, float]] | None = None
        """Centralized reference only: (lambda2, v2 by robot) replacing the estimator's."""
        # realm controller
        self.obstacles = np.zeros((0, 2))
        """Own scan returns [m; world] (robot hits and no-return beams left out)."""
        self.bodies = np.zeros((0, 2))
        """Own scan returns on other robots [m; world]: no obstacle to line of sight (the paper's
        model), but a teammate is there, heard from or not, and is never driven into."""
        self.body_holds = 0
        """Ticks this robot's step was cut because it would have run into a robot its own scan sees."""
        self.started = False
        """The estimate has been trusted once (the cold start is over)."""
        self.realm = RealmControl(self)
        # map, planner, team
        self.map: OccupancyMap | None = None
        self._unmapped: tuple[FloatArray, float, Scan, BoolArray] | None = None
        """The own scan not yet in the map, with the pose it was taken at (``flush_map``)."""
        self.nav: Navigator | None = None
        self.team = TeamTable()
        self.leader = -1
        """The team's leader as this robot's table elects it (-1: nobody has a target)."""
        self.leader_known = False
        """Some robot has had a target (before that, the team has nowhere to go anyway)."""
        self.goals_unreachable = 0
        self.frontier: _GoalSlot | None = None
        """Exploration: the current frontier target."""
        self.frontiers_reached = 0
        self._progress: tuple[float, float, float, float] | None = None
        """(best path cost to the goal [m], sim time [s], robot x, y [m]) when progress was last made."""
        self._progress_known = -1
        """Known cells of the own map when progress was last made (end phase only; -1: not counted)."""
        self.yield_until_s = -1.0
        """A stalled leader stands down until then (another robot with a target leads)."""
        self.stalls = 0

    # ---- inputs -------------------------------------------------------------------------
    def on_links(self, links: Links) -> None:
        """The sim's radio table (ignored when the radio filter is off)."""
        self.radio.update(links)

    def admits(self, peer: int) -> bool:
        """Whether a message from ``peer`` gets past the radio (always, with the filter off)."""
        return not self.cfg.radio.filter or self.radio.admit(peer)

    def link_up(self, peer: int) -> bool:
        """The simulated radio links ``peer`` now (a missing message was lost, not out of reach).

        Without the sim's radio (real robots) a robot cannot tell the two apart: always True,
        and the age limits alone bound what stands in for a missing message.
        """
        return not self.cfg.radio.filter or self.radio.linked(peer)

    def on_odom(self, odom: Odom) -> None:
        """Own pose for tick ``odom.tick``."""
        self.position = np.array([odom.x_m, odom.y_m])
        self.yaw = odom.yaw_rad
        self.tick = max(self.tick, odom.tick)
        self.t_s = odom.t_s

    def on_scan(self, scan: Scan) -> None:
        """Own scan: build the visible region, dropping returns that hit other robots."""
        keep = ~scan.robot_hit
        # The same scan gives the same region: a robot standing still (noise-free lidar) reuses it.
        key = (scan.ranges_m.tobytes(), scan.robot_hit.tobytes(), scan.angle_min_rad, scan.angle_increment_rad,
               scan.max_range_m)
        if self.region is None or key != self._region_key:
            self.region = VisibleRegion.from_scan(
                scan.ranges_m, scan.angles_rad, scan.max_range_m, self.cfg.agent.flip_radius_m, drop=scan.robot_hit
            )
            self._region_key = key
        real = keep & (scan.ranges_m < scan.max_range_m)
        if self.position is not None:
            world_angle = scan.angles_rad[real] + self.yaw
            r = scan.ranges_m[real]
            self.obstacles = self.position + np.column_stack((r * np.cos(world_angle), r * np.sin(world_angle)))
            hit = scan.robot_hit & (scan.ranges_m < scan.max_range_m)
            body_angle = scan.angles_rad[hit] + self.yaw
            rb = scan.ranges_m[hit]
            self.bodies = self.position + np.column_stack((rb * np.cos(body_angle), rb * np.sin(body_angle)))
            self.realm.trail.record(self.position)
            if self.map is not None:
                self.flush_map()
                self._unmapped = (self.position, self.yaw, scan, keep)
        if real.any() and self.position is not None:
            k = int(np.argmin(np.where(real, scan.ranges_m, np.inf)))
            a = scan.angles_rad[k] + self.yaw
            self.nearest_obstacle = self.position + scan.ranges_m[k] * np.array([np.cos(a), np.sin(a)])
        else:
            self.nearest_obstacle = None

    def flush_map(self) -> None:
        """Integrate the own scan ``on_scan`` left for later, if any.

        The own map takes its scan lazily: everything that reads the map (replanning, the end
        phase's progress, map deltas in and out) flushes first, so the map it reads is the one
        an integration inside ``on_scan`` would have given, and a real-time robot integrates
        after its command is out (``AgentRunner.tick_pipelined``).
        """
        pending = self._unmapped
        if pending is None or self.map is None:
            return
        self._unmapped = None
        position, yaw, scan, keep = pending
        self.map.integrate(position, yaw, scan.ranges_m, scan.angles_rad, scan.max_range_m, keep)

    def on_state(self, state: State) -> None:
        """A neighbour's state (already decoded and admitted by the radio)."""
        if state.robot_id == self.robot_id or state.robot_id not in self.alive:
            return
        old = self.peers.get(state.robot_id)
        if self._ahead(state.tick):
            # Teammates run on the same sim clock: a state from the future is corrupt or forged,
            # and kept it would block every real one (as a replay) and look fresh forever.
            self.invalid_messages += 1
            log.warning("robot %d: state of robot %d is for tick %d, ours is %d; dropped", self.robot_id,
                        state.robot_id, state.tick, self.tick)
            return
        if old is not None and old.state.tick >= state.tick and not self._ahead(old.state.tick):
            # A replay, a duplicate or overtaken by a newer state (jittered radio): never used.
            self.replayed += 1
            return
        if state.est is not None and state.est.epoch == self.estimator.epoch:
            self.peer_est[(state.robot_id, state.est.round)] = state.est
        fresh_key = state.robot_id not in self.peers
        self.peers[state.robot_id] = _Peer(state, state.visible_region(), state.tick)
        if fresh_key:
            # In id order, not order of arrival: sums over the neighbours (repulsion, the guard's
            # lists) then come out the same to the bit in every run of a lockstep team of processes.
            self.peers = dict(sorted(self.peers.items()))
        self.team.merge(state.team_records(), skip=self.robot_id)

    def map_news(self, sender: int, chunks: list[tuple[int, int, int, int]]) -> bool:
        """Whether a delta from ``sender`` with these (owner, row, col, version) chunks holds one newer than ours."""
        if self.map is None or sender == self.robot_id:
            return False
        self.flush_map()
        newer = self.map.newer
        return any(newer(o, r, c, v) for o, r, c, v in chunks)

    def on_map(self, delta: MapDelta) -> None:
        """A neighbour's map delta: take every chunk newer than the one held (bad chunks counted)."""
        if self.map is None or delta.robot_id == self.robot_id:
            return
        self.flush_map()
        for owner, cr, cc, version, data in delta.blocks(self.map.newer):
            try:
                self.map.merge_chunk(owner, cr, cc, version, data)
            except ValueError as exc:
                self.invalid_messages += 1
                log.warning("robot %d: map delta from robot %d: %s", self.robot_id, delta.robot_id, exc)
                return

    def map_msg(self) -> MapDelta | None:
        """This tick's map delta, every ``mapping.share_every_ticks`` ticks (staggered by id), if any news."""
        m = self.cfg.mapping
        if self.map is None or (self.tick + self.robot_id) % m.share_every_ticks:
            return None
        self.flush_map()
        if not self.map.pending:
            return None
        return MapDelta.build(self.robot_id, max(self.tick, 0), self.map.take_pending(m.max_chunks))

    def on_est(self, est: Est) -> None:
        """A neighbour's estimator round."""
        v = est.vars
        if v.robot_id != self.robot_id and v.robot_id in self.alive:
            self.est_inbox[v.robot_id] = v

    def on_goal(self, goal: Goal) -> str | None:
        """Queue ``goal``; returns a rejection reason, or None when accepted.

        A sequenced goal (``goal.seq``) older than the newest one taken is refused and counted in
        ``goal_replays``; the newest one again (a client's retry) is accepted without being
        queued a second time. Goals without ``seq`` are not checked.
        """
        x0, y0, x1, y1 = self._world_box()
        if not (x0 <= goal.x_m <= x1 and y0 <= goal.y_m <= y1):
            return f"goal ({goal.x_m:.2f}, {goal.y_m:.2f}) is outside the world [{x0}, {x1}] x [{y0}, {y1}]"
        if goal.seq is not None and self.goal_seq is not None:
            if goal.seq < self.goal_seq[0] or (goal.seq == self.goal_seq[0] and goal != self.goal_seq[1]):
                self.goal_replays += 1
                return (f"goal seq {goal.seq} is not newer than seq {self.goal_seq[0]} already taken "
                        "(a replayed or out-of-order old goal)")
            if goal == self.goal_seq[1]:
                return None  # the same goal again (a retry whose answer was lost): queued once
        if goal.seq is not None:
            self.goal_seq = (goal.seq, goal)
        self.goals.append(_GoalSlot(goal))
        self.goals_total += 1
        return None

    def queue_scenario_goals(self) -> list[str]:
        """Queue this robot's goals from ``agent.goals``; returns the rejection reasons (none = all queued)."""
        reasons = []
        for g in self.cfg.agent.goals:
            if g.robot == self.robot_id:
                why = self.on_goal(Goal(g.x, g.y, g.hold_s))
                if why is not None:
                    reasons.append(why)
        return reasons

    def set_world_box(self, box: tuple[float, float, float, float]) -> None:
        """Bounds [m] a goal must fall in and the map covers (the area of operations, from the scenario)."""
        self._box = box
        if self.cfg.mapping.enabled:
            self.map = OccupancyMap(GridSpec.covering(box, self.cfg.mapping.cell_m), self.robot_id,
                                    track_hits=self.cfg.planner.subcell_obstacles)
            if self.cfg.planner.enabled:
                self.nav = Navigator(self.cfg, self.robot_id, self.map)

    def _world_box(self) -> tuple[float, float, float, float]:
        return getattr(self, "_box", (-1e6, -1e6, 1e6, 1e6))

    def on_alive(self, robot_id: int, alive: bool) -> None:
        """Liveliness: a robot appeared or is gone; the estimator restarts for the new team."""
        if robot_id == self.robot_id and not alive:
            # Our own token "going" only means we lost our link to the network (e.g. the router).
            log.warning("robot %d: lost contact with the Zenoh network (own liveliness token gone)", self.robot_id)
            return
        before = set(self.alive)
        (self.alive.add if alive else self.alive.discard)(robot_id)
        if self.alive != before:
            if not alive:
                self.team.drop(robot_id)
                self.peers.pop(robot_id, None)
                self.est_inbox.pop(robot_id, None)
                self.peer_est = {k: v for k, v in self.peer_est.items() if k[0] != robot_id}
                log.warning("robot %d: robot %d is gone; team is now %s", self.robot_id, robot_id, sorted(self.alive))
            self.estimator.restart(len(self.alive), _epoch(self.alive))

    # ---- outputs ------------------------------------------------------------------------
    @property
    def guard_refusals(self) -> int:
        """realm: ticks in which the step guard cut the wanted step."""
        return int(self.realm.guard_refusals)

    @property
    def slot(self) -> _GoalSlot | None:
        """The current goal's slot: the operator's next goal, else the exploration target."""
        return self.goals[0] if self.goals else self.frontier

    @property
    def goal(self) -> Goal | None:
        """The current goal, if any."""
        slot = self.slot
        return slot.goal if slot is not None else None

    @property
    def holding(self) -> bool:
        """Reached the current goal and holding it."""
        slot = self.slot
        return slot is not None and slot.reached_at_s is not None

    @property
    def navigating(self) -> bool:
        """realm: steers to its own goal (the leader, or holding one) rather than following the tree."""
        return self.goal is not None and (self.role == "leader" or self.holding)

    def goal_distance(self) -> float:
        """Path cost to the current goal [m] (straight distance without a plan), -1 without one."""
        goal = self.goal
        if goal is None or self.position is None:
            return -1.0
        if self.nav is not None:
            return self.nav.cost_m(self.position, (goal.x_m, goal.y_m))
        return float(np.hypot(goal.x_m - self.position[0], goal.y_m - self.position[1]))

    def state_msg(self) -> State | None:
        """This tick's state for the neighbours (None before the first scan and odometry)."""
        if self.region is None or self.position is None:
            return None
        gamma = float(self.row.gamma_i) if self.row is not None else 1.0
        return State(
            self.robot_id, max(self.tick, 0), self.t_s, float(self.position[0]), float(self.position[1]), self.yaw,
            self.region.to_bytes(), min(max(gamma, 0.0), 1.0), self.role, self.goal_distance(),
            self.estimator.lambda2, self.estimator.trusted, self.estimator.vars() if self.pipelined else None,
            self.realm.hops, self.realm.route_cost, self.realm.parent, self.realm.trail.first_seq,
            self.realm.trail.array().astype("<f4").tobytes(), self.team.to_bytes(), self.realm.pull,
        )

    def fresh_peers(self) -> dict[int, _Peer]:
        """Neighbours whose state is at most ``agent.stale_s`` old (and not from the future)."""
        max_age = self.cfg.agent.stale_s / self.cfg.run.dt_s
        return {j: p for j, p in self.peers.items()
                if -max_age <= self.tick - p.received_tick <= max_age and j in self.alive}

    def _ahead(self, tick: int) -> bool:
        """``tick`` is more than ``agent.stale_s`` ahead of this robot's own (which it has)."""
        return self.tick >= 0 and tick - self.tick > self.cfg.agent.stale_s / self.cfg.run.dt_s

    def prepare_edges(self) -> None:
        """Compute this tick's A_ij row and its gradient from own sensing and current neighbours.

        Only neighbours heard in this exchange count (their state of this tick in the sync
        exchange, of the previous tick when pipelined or in real time): a robot the radio
        stopped hearing is no longer linked, and an older state would place it where it was
        (measured: false edges from states kept for up to ``stale_s`` after LoS broke).
        """
        self.row = None
        self.row_ids = []
        if self.region is None or self.position is None:
            return
        # Lockstep sync: this tick's states. A state lost on a link that is still up is stood in
        # for by the previous tick's (as real time always does), else every lost message flips
        # an edge of the Laplacian for one tick and the estimator never settles (measured at
        # 20 % loss); a link that is gone takes its edge with it at once.
        exact = self.cfg.run.lockstep and not self.pipelined
        peers = {j: p for j, p in self.fresh_peers().items()
                 if self.tick - p.state.tick <= (0 if exact and not self.link_up(j) else 1)}
        x, y = self.position.tolist()
        ids = sorted(j for j, p in peers.items() if p.state.x_m != x or p.state.y_m != y)  # none on top of us
        nbs = [
            Neighbour(
                np.array([peers[j].state.x_m, peers[j].state.y_m]), rot2(peers[j].state.yaw_rad), peers[j].region,
                peers[j].state.gamma,
            )
            for j in ids
        ]
        row = edge_row(self.position, rot2(self.yaw), self.region, nbs, self.cfg.edges, self.nearest_obstacle)
        if self.cfg.agent.los_gate and ids:
            # The visible region is a polygon through the scan's returns: a neighbour just behind
            # a corner can fall in the sliver between the beam that hit the corner and the next
            # one (measured: false edges while rounding corners). A return of the own scan next
            # to the segment means the corner is in the way: no edge.
            blocked = np.array([
                segment_clearance(self.obstacles, self.position, nb.position) < TREE_CLEARANCE_M for nb in nbs
            ])
            if blocked.any():
                keep = ~blocked
                row = dataclasses.replace(
                    row, weight=row.weight * keep, gradient=row.gradient * keep[:, None], beta=row.beta * keep
                )
        self.row = row
        self.row_ids = ids
        self._weights()  # this tick's row goes out with the estimator variables from now on

    def est_msg(self, round_index: int) -> Est:
        """The estimator variables for global round ``round_index`` (= tick x rounds per tick + r).

        Rounds are numbered from the tick, not counted locally, so robots that restarted
        at different moments still agree on which round is which.
        """
        self.estimator.round = round_index
        return Est(self.estimator.vars())

    def _weights(self) -> dict[int, float]:
        """This tick's A_ij by neighbour, handed to the estimator (built once per row: every round asks)."""
        row = self.row
        cached = self._weights_of
        if cached is not None and cached[0] is row and cached[1] is self.estimator:
            return dict(cached[2])
        weights = {}
        if row is not None:
            weights = {j: float(w) for j, w in zip(self.row_ids, row.weight, strict=True)}
        self.estimator.set_row(weights)
        self._weights_of = (row, self.estimator, weights)
        return dict(weights)

    def est_round(self) -> None:
        """One estimator round from the neighbours' variables received for it.

        A neighbour whose variables for the round were lost is stepped with its last ones
        (``EstimatorParams.reuse_rounds``), only while its state is within ``agent.stale_s``
        and the link is up.
        """
        weights = self._weights()
        fresh = set(self.fresh_peers())
        linked = {j: v for j, v in self.est_inbox.items() if j in fresh or j in weights}
        self.estimator.update(weights, linked, reusable={j for j in fresh if self.link_up(j)})

    @property
    def pipelined(self) -> bool:
        """Whether this robot uses the pipelined exchange (see ``AgentConfig.exchange``)."""
        mode = self.cfg.agent.exchange
        if mode == "auto":
            return not self.cfg.run.lockstep and self.cfg.robots.count > self.cfg.agent.sync_max_team
        return mode == "pipelined"

    def pipelined_round(self) -> None:
        """One estimator round, numbered by the tick, from the neighbours' previous-tick states.

        A neighbour's state of tick k - 1 carries its variables for round k; a neighbour
        whose variables for this round are not in is left out of the round (counted).
        """
        r = max(self.tick, 0)
        self.estimator.round = r
        weights = self._weights()
        inbox = {j: v for (j, rr), v in self.peer_est.items() if rr == r}
        self.est_missing += sum(1 for j in weights if j not in inbox)
        self.estimator.update(weights, inbox, reusable={j for j in self.fresh_peers() if self.link_up(j)})
        self.peer_est = {k: v for k, v in self.peer_est.items() if k[1] > r}

    @property
    def est_rounds(self) -> int:
        """Estimator rounds per control tick (default: one flooding period, n rounds; three in lockstep).

        Lockstep has no deadline, so the estimate gets more periods to converge in: with one, the
        demo's distributed and centralized runs went a median 4.6 m apart over 250 ticks (u_c up
        to 2x off while lambda2 moves). With the loss-tolerant step cap (eps lambda2 <= 0.25),
        in process, 250 ticks: two periods 0.48 m apart at most, three 0.19 m, four 0.12 m. Two
        periods with momentum (``EstimatorParams.momentum_kappa``) kept the demo within 0.22 m and
        made a lockstep tick 17 % cheaper, but explored the office more slowly: t90 560 / 533 /
        568 / 391 / 434 s over seeds 1-5 against 394 / 341 / 387 / 340 / 373 s with three (without
        momentum, seed 1: 464 s). A better-converged estimate gives a better u_c.
        """
        periods = 3 if self.cfg.run.lockstep else 1
        return self.cfg.agent.est_rounds or periods * max(len(self.alive), 2)

    def command(self) -> tuple[CmdVel, Telemetry]:
        """The velocity for this tick and the telemetry that explains it."""
        start = time.perf_counter()
        u_c = np.zeros(2)
        u_n = np.zeros(2)
        est = self.estimator
        self._update_goal()
        self._plan()
        self._check_progress()
        self.role = self._elect_role()
        v2_of: Callable[[int], float | None]
        if self.exact is not None:
            # Centralized reference: exact values wherever the robot's own estimator would
            # act (its cold start and trust lapses kept), so the two runs differ only in the values.
            lam, v2_all = self.exact
            trusted, v2_of = est.trusted, v2_all.get
            v2_i = v2_all[self.robot_id]
        else:
            lam, trusted, v2_of, v2_i = est.lambda2, est.trusted, est.v2_of, est.v2
        # With k_c = 0 (the no-connectivity ablation) the command uses no estimate, so nothing is
        # blind without one: holding still until it is trusted froze that team at its start
        # (office, depot: it never moved; the ablation measured a team that did not explore).
        needs_estimate = self.cfg.agent.k_c > 0.0
        if self.position is not None and trusted and self.row is not None:
            if self.row_ids:
                v2_j = [v2_of(j) for j in self.row_ids]
                if all(v is not None for v in v2_j):
                    grad = lambda2_gradient(self.row.gradient, v2_i, np.array(v2_j, dtype=float))
                    u_c = connectivity_velocity(grad, lam, self.cfg.agent.lambda2_min)
            if self.cfg.agent.controller == "paper":
                u_n = self._navigation()
        elif self.cfg.agent.controller == "paper" and not needs_estimate:
            u_n = self._navigation()
        # A robot alone has no line of sight to keep: nothing to wait for. realm also starts,
        # without u_c, once the estimate has failed to become trusted for start_wait_s (a
        # crowded start can weigh the graph down to lambda2 ~ 1e-3, where power iteration
        # takes minutes) and the robot knows its route to the leader: the guard keeps the tree.
        waited = (self.cfg.agent.controller == "realm" and self.t_s >= self.cfg.agent.start_wait_s
                  and self.realm.hops >= 0)
        if waited and not self.started and not trusted:
            log.warning("robot %d: estimate not trusted after %.1fs; moving on the guard alone (u_c off)",
                        self.robot_id, self.t_s)
        free = self.cfg.agent.controller == "free"  # keeps no line of sight: needs no estimate
        self.started = self.started or trusted or len(self.alive) == 1 or waited or free
        if self.cfg.agent.controller == "realm":
            u, u_n = self.realm.command(u_c, trusted)
        elif self.cfg.agent.controller == "free":
            u, u_n = self.realm.free_command()
        else:
            k_n = self.cfg.agent.k_n_leader if self.role == "leader" else self.cfg.agent.k_n
            moving = trusted or not needs_estimate
            u = combine_command(u_c, u_n, self.cfg.agent.k_c, k_n, self.cfg.robots.u_max_mps) if moving else u_c * 0
        u = self._body_hold(self._blind_hold(u))
        self.last_uc, self.last_un = u_c, u_n
        self.step_ms = (time.perf_counter() - start) * 1e3
        cmd = CmdVel(self.robot_id, max(self.tick, 0), float(u[0]), float(u[1]))
        row = {j: float(w) for j, w in zip(self.row_ids, self.row.weight, strict=True)} if self.row else {}
        beta = {j: float(b) for j, b in zip(self.row_ids, self.row.beta, strict=True)} if self.row else {}
        tel = Telemetry(
            self.robot_id, max(self.tick, 0), self.t_s, est.lambda2, float(np.clip(est.v2, -1.0, 1.0)), est.trusted,
            row, beta, min(math.hypot(*u_c), 1e6), min(math.hypot(*u_n), 1e6), self.step_ms,
            self.role,
            self.invalid_messages, 0, self.goals_reached + self.frontiers_reached,
            self.goals_total + self.frontiers_reached + (self.frontier is not None), self._goals_left(),
            self.realm.guard_refusals, self.explore_state(), self.goals_unreachable,
            replayed=self.replayed, peer_age_s=self.peer_ages(), blind_holds=self.blind_holds,
            body_holds=self.body_holds,
        )
        return cmd, tel

    def _blind_hold(self, u: FloatArray) -> FloatArray:
        """Zero ``u`` when its step could meet a teammate gone silent (``agents.stale_guard``)."""
        if self.position is None or not np.any(u):
            return u
        # Heard this tick or the last (0.1 s: the previous state's position is good to U_max x dt).
        heard = {j for j, p in self.peers.items() if self.tick - p.state.tick <= 1}
        last = {j: (p.state.x_m, p.state.y_m, p.state.t_s) for j, p in self.peers.items()}
        silent = silent_peers(self.t_s, heard, self.alive, self.robot_id, last)
        # The step is taken a tick after this one, two in real time under load, while a frozen robot
        # still runs on its last command (the sim takes it for up to stale_s): measured, one collision
        # with a neighbour whose 2-tick-old step met the frozen robot's last 0.1 m.
        j = blocking_peer(self.position, u * self.cfg.run.dt_s, silent, self.cfg.robots.radius_m,
                          self.cfg.robots.u_max_mps, 2.0 * self.cfg.agent.stale_s,
                          latency_s=2.0 * self.cfg.run.dt_s)
        if j is None:
            return u
        self.blind_holds += 1
        if self.blind_holds <= 10 or self.blind_holds % 100 == 0:
            log.info("robot %d: holding: robot %d went silent %.1fs ago and could be in the way (hold #%d)",
                     self.robot_id, j, self.t_s - self.peers[j].state.t_s, self.blind_holds)
        return np.zeros(2)

    def _body_hold(self, u: FloatArray) -> FloatArray:
        """Cut ``u`` so that its step does not close in on a robot this robot's own scan sees.

        The state of a frozen, silent or gone teammate is no longer used (age limit, liveliness),
        but its body is still in the scan: stepping into it was a collision (measured: one in the
        SIGSTOP fault test, a neighbour driving at the frozen robot once its state had aged out).
        """
        if self.position is None or not np.any(u):
            return u
        reach = self.cfg.robots.radius_m + self.realm.guard.robot_gap_m
        scale = body_scale(self.position, u * self.cfg.run.dt_s, self.bodies, reach)
        if scale < 1.0:
            self.body_holds += 1
            if self.body_holds <= 10 or self.body_holds % 100 == 0:
                log.info("robot %d: step cut to %.3g: a robot its scan sees is in the way (cut #%d)",
                         self.robot_id, scale, self.body_holds)
        out: FloatArray = u * scale
        return out

    def peer_ages(self) -> dict[int, float]:
        """Age [s, sim time] of each neighbour state this tick's command could use (the fresh ones)."""
        return {j: round(max(self.t_s - p.state.t_s, 0.0), 6) for j, p in sorted(self.fresh_peers().items())}

    def _goals_left(self) -> int:
        """Operator goals still to reach and hold, plus one while exploration is not done."""
        return len(self.goals) + (1 if self.explore_state() == "exploring" else 0)

    def _navigation(self) -> FloatArray:
        """Toward the current goal [m/s; world]: the planner's waypoint, or straight without a planner."""
        goal = self.goal
        if goal is None or self.position is None:
            return np.zeros(2)
        if self.nav is not None:
            return self.nav.velocity(self.position, (goal.x_m, goal.y_m), self.cfg.agent.nav_speed_mps,
                                     self.obstacles)
        delta = np.array([goal.x_m, goal.y_m]) - self.position
        dist = math.hypot(*delta)
        if dist < 1e-9:
            return np.zeros(2)
        out: FloatArray = delta / dist * min(self.cfg.agent.nav_speed_mps, dist)
        return out

    def _update_goal(self) -> None:
        """Reached (start the hold), held (next goal), or walled off (dropped, reported)."""
        slot = self.slot
        if slot is None or self.position is None:
            return
        g = slot.goal
        near = float(np.hypot(g.x_m - self.position[0], g.y_m - self.position[1]))
        tolerance = self.cfg.agent.goal_tolerance_m
        if slot.frontier:
            tolerance = max(tolerance, 1.0)  # a frontier is seen well before it is stood on
        if slot.reached_at_s is None and near <= tolerance:
            slot.reached_at_s = self.t_s
            if slot.frontier:
                self.frontiers_reached += 1
            else:
                self.goals_reached += 1
            log.info("robot %d reached %s (%.2f, %.2f)", self.robot_id, "frontier" if slot.frontier else "goal",
                     g.x_m, g.y_m)
        done = slot.reached_at_s is not None and self.t_s - slot.reached_at_s >= g.hold_s
        unreachable = slot.reached_at_s is None and self.nav is not None and self.nav.unreachable
        if unreachable and not slot.frontier:
            self.goals_unreachable += 1
            log.warning("robot %d: goal (%.2f, %.2f) is unreachable on its map; dropped", self.robot_id, g.x_m, g.y_m)
        if done or unreachable:
            if self.nav is not None:
                self.nav.failures = 0
                self.nav.next_replan = self.tick  # plan for what comes next now
                if slot.frontier:
                    self.nav.done_with(g.x_m, g.y_m)
            if slot.frontier:
                self.frontier = None
            else:
                self.goals.pop(0)

    @property
    def exploring(self) -> bool:
        """Exploration is on and the operator has given this robot no goal of its own."""
        return self.cfg.explore.enabled and not self.goals and self.nav is not None

    def _plan(self) -> None:
        """Replan when due; when exploring, that re-picks the frontier target (not while holding one)."""
        if self.nav is None or self.position is None or not self.nav.due(self.tick):
            return
        slot = self.slot
        if self.exploring and (slot is None or slot.reached_at_s is None):
            self.flush_map()
            records = self._records()
            picks = [Pick(r.robot, r.x_m, r.y_m, r.cost_m) for r in records if r.has(HAS_TARGET)]
            dropped = [(r.dropped_x_m, r.dropped_y_m) for r in records
                       if r.robot != self.robot_id and math.isfinite(r.dropped_x_m) and math.isfinite(r.dropped_y_m)
                       and (r.has(LAST_STAGE) or not self.nav.last_stage)]
            if self.nav.learn_dropped(dropped):
                log.debug("robot %d: a teammate gave up a frontier for good; not trying it", self.robot_id)
            mates = np.array([[q.state.x_m, q.state.y_m] for q in self.fresh_peers().values()]).reshape(-1, 2)
            commits = self.cfg.explore.leader_commits and self.role == "leader"
            # realm followers trail the leader, not their own picks: the leader's pick outranks every bid.
            outranks = self.cfg.explore.leader_outranks and self.cfg.agent.controller == "realm"
            leader = self.leader if outranks else -1
            self.nav.replan(self.tick, self.position, None, (self.t_s, picks, commits, leader), self.obstacles, mates)
            target = self.nav.target
            if target is None:
                self.frontier = None
            elif self.frontier is None or (self.frontier.goal.x_m, self.frontier.goal.y_m) != (target.x_m, target.y_m):
                self.frontier = _GoalSlot(Goal(target.x_m, target.y_m, self.cfg.explore.hold_s), frontier=True)
            return
        goal = self.goal
        if goal is None and not self.realm.rejoining and not self.realm.closing:
            # Nothing to plan for: without a goal the field serves only a lost robot's rejoin
            # and a pulled follower's way round a door jamb (replanned as soon as they need
            # it). Growing it every 10 ticks on every follower
            # cost 11-25 ms each time (measured; most of a follower's real-time budget).
            return
        # Only now: a robot with nothing to plan for leaves its scan to be integrated after its
        # command is out (measured: 0.29 ms of a goal-less follower's 3.7 ms control step).
        self.flush_map()
        self.nav.replan(self.tick, self.position, (goal.x_m, goal.y_m) if goal is not None else None,
                        returns=self.obstacles, toward=self.realm.plan_hint())

    def _check_progress(self) -> None:
        """A leader whose path cost has not fallen by ``agent.stall_m`` in ``agent.stall_s`` is stalled.

        Typically its target lies behind its own followers, whose edges the guard keeps:
        nobody moves. A stalled exploration target is given up (not picked again); an
        operator's goal is kept, but the robot stands down as leader for ``agent.stall_s``
        so that another robot with a target leads the team somewhere else first.
        """
        a = self.cfg.agent
        cost = self.goal_distance()
        goal = self.goal
        if self.role != "leader" or self.holding or cost < 0 or goal is None:
            self._progress = None
            return
        # A frontier target moves as the map grows (it recedes while the robot drives at it),
        # so driving counts as progress too: 1 m from where the clock started. In the end phase
        # (``planner.end_clearance_m``) new ground on the map counts instead: in front of a passage
        # that read open and closed by turns, a leader went back and forth more than 1 m for
        # 1600 s, never stalled and never gave its frontier up (measured, Willow seed 3).
        assert self.position is not None
        known = -1
        if self.nav is not None and self.nav.squeezed and self.map is not None:
            self.flush_map()
            known = int(np.count_nonzero(self.map.known()))
            advanced = self._progress is not None and known >= self._progress_known + END_PROGRESS_CELLS
        else:
            advanced = self._progress is not None and math.hypot(self.position[0] - self._progress[2],
                                                                 self.position[1] - self._progress[3]) > 1.0
        if self._progress is None or advanced or cost < self._progress[0] - a.stall_m:
            self._progress = (cost, self.t_s, float(self.position[0]), float(self.position[1]))
            self._progress_known = known
            return
        if self.t_s - self._progress[1] < a.stall_s:
            return
        self._progress = None
        self.stalls += 1
        slot = self.slot
        if slot is not None and slot.frontier and self.nav is not None:
            log.info("robot %d: no progress to frontier (%.1f, %.1f) for %.0fs; giving it up", self.robot_id,
                     slot.goal.x_m, slot.goal.y_m, a.stall_s)
            self.nav.give_up(slot.goal.x_m, slot.goal.y_m, self.t_s, self.cfg.explore.retry_after_s)
            self.nav.target = None
            self.nav.next_replan = self.tick
            self.frontier = None
        else:
            log.info("robot %d: no progress to its goal for %.0fs; standing down as leader for %.0fs",
                     self.robot_id, a.stall_s, a.stall_s)
        self.yield_until_s = self.t_s + a.stall_s
        self.role = "follower"

    def _records(self) -> list[Record]:
        """Fresh records of the team table (own included)."""
        return self.team.fresh(self.tick, 2 * len(self.alive) + 10, self.alive)

    def explore_state(self) -> str:
        """``off``, ``exploring``, or ``done`` once every live robot's map shows no reachable frontier."""
        if not self.exploring:
            return "off"
        recs = self._records()
        if len(recs) == len(self.alive) and all(r.has(EXPLORE_DONE) for r in recs):
            return "done"
        return "exploring"

    def _elect_role(self) -> Role:
        """Leader = the robot nearest its target, not holding, by the flooded team table (``team.elect``)."""
        goal = self.goal
        flags = 0
        if goal is not None and self.t_s >= self.yield_until_s:
            flags |= HAS_TARGET
        if self.holding:
            flags |= HOLDING
        if self.role == "leader":
            flags |= LEADS
        if self.exploring and self.nav is not None and self.nav.explore_done(self.t_s):
            flags |= EXPLORE_DONE
        if self.nav is not None and self.nav.last_stage:
            flags |= LAST_STAGE
        cost = self.goal_distance()
        x, y = (goal.x_m, goal.y_m) if goal is not None else (math.nan, math.nan)
        dx, dy = self.nav.dropped if self.nav is not None and self.nav.dropped is not None else (math.nan, math.nan)
        self.team.put(Record(self.robot_id, max(self.tick, 0), x, y, float(min(cost, 1e7)), flags, dx, dy))
        self.leader = elect(self._records())
        self.leader_known = self.leader_known or self.leader != -1
        return "leader" if self.leader == self.robot_id else "follower"


END_PROGRESS_CELLS = 25
"""New known map cells (1 m^2 at 0.2 m) that count as a leader's progress in the end phase."""


def _epoch(alive: set[int]) -> int:
    """Same team, same number, on every robot."""
    return zlib.crc32(",".join(str(i) for i in sorted(alive)).encode())


def node_rng(seed: int, robot_id: int) -> np.random.Generator:
    """Robot ``robot_id``'s random stream under run seed ``seed`` (its process and the in-process team alike)."""
    return np.random.default_rng(seed * 7919 + robot_id)
