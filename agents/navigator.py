"""One robot's way to its goal on its own map: replanning, waypoints, frontier targets.

Holds the planner and the exploration state; the node feeds it the map, the pose and
the team's picks, and asks it for the waypoint, the path cost (role election) and the
frontier target (exploration). No I/O.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from realm_swarm.arraytypes import BoolArray, FloatArray
from realm_swarm.config import Config
from realm_swarm.follow import GuardParams
from realm_swarm.frontier import KEEP_M, Frontier, Pick, choose, frontier_mask, frontiers
from realm_swarm.mapping import OccupancyMap
from realm_swarm.planner import GridPlanner, Plan, PlannerParams, waypoint

log = logging.getLogger("realm.agent")


class Navigator:
    """Plans for robot ``robot_id`` on ``omap`` every ``planner.replan_every_ticks`` ticks."""

    def __init__(self, cfg: Config, robot_id: int, omap: OccupancyMap) -> None:
        self.cfg = cfg
        self.robot_id = robot_id
        self.map = omap
        self.planner = GridPlanner(omap.spec, PlannerParams(
            radius_m=cfg.robots.radius_m, clearance_m=cfg.planner.clearance_m, unknown_cost=cfg.planner.unknown_cost,
            scan_gap_m=GuardParams().wall_gap_m))
        self.plan: Plan | None = None
        self.plan_goal: tuple[float, float] | None = None
        every = cfg.planner.replan_every_ticks
        self.next_replan = robot_id * every // max(cfg.robots.count, 1) % every
        """Replans are staggered over the team: robots that pick frontiers on the same tick
        cannot see each other's new picks and all chose the same one (measured)."""
        self.failures = 0
        """Replans in a row that found no path to the current goal."""
        self._blocked_until: np.ndarray | None = None
        """(rows, cols) tick until which the own scans' returns keep a cell blocked (``planner.scan_memory_s``)."""
        self.target: Frontier | None = None
        """Exploration: the frontier this robot is headed for."""
        self.visited: list[tuple[float, float, float]] = []
        """Exploration: (x, y [m], until [s, sim]) frontier targets not to pick again (reached:
        for good; given up after a stall: for ``explore.retry_after_s``, since the team may
        stand elsewhere by then, doubled for each earlier give-up of the same one: ``give_up``)."""
        self.left: list[tuple[float, float, float]] = []
        """Exploration: (x, y [m], until [s, sim]) targets this robot switched away from, not to be
        switched back to before then (``explore.switch_back_s``)."""
        self.dropped: tuple[float, float] | None = None
        """Exploration: the frontier given up for good most recently (told to the team: ``learn_dropped``)."""
        self.no_frontier_since: float | None = None
        self.squeezed = False
        """Exploration: the planner reads the map with ``planner.end_clearance_m`` (``_squeeze``)."""
        plan = cfg.planner
        self.stages: list[tuple[float, float]] = []
        """(clearance, scan gap) [m] of the end phase's stages still to come (``_squeeze``)."""
        if plan.end_clearance_m >= 0.0:
            self.stages.append((plan.end_clearance_m, GuardParams().wall_gap_m))
            if plan.last_clearance_m >= 0.0:
                gap = plan.last_scan_gap_m if plan.last_scan_gap_m >= 0.0 else GuardParams().wall_gap_m
                self.stages.append((plan.last_clearance_m, gap))
        self.last_stage = False
        """In the last stage of two (``planner.last_clearance_m``)."""
        self.options = 0
        """Reachable frontier clusters at the last pick."""
        self._picked_from: tuple[float, float] | None = None
        """Where the robot was at its last frontier pick [m; world]."""
        self.plan_ms = 0.0
        self.grown_tick = -(2**62)
        """Tick of the last replan (the cost field is grown from where the robot was then)."""

    def due(self, tick: int) -> bool:
        """Whether this tick replans."""
        return tick >= self.next_replan

    def replan(self, tick: int, position: FloatArray, goal: tuple[float, float] | None,
               explore: tuple[float, list[Pick], bool, int] | None = None, returns: FloatArray | None = None,
               teammates: FloatArray | None = None, toward: tuple[FloatArray, float] | None = None) -> None:
        """Re-read the map and grow the cost field from ``position``; path to ``goal`` if any.

        ``explore`` = (now [s], the team's picks, whether this robot keeps its target as the
        leader (``explore.leader_commits``), the leader whose pick outranks every bid or -1):
        without a goal, re-pick the frontier
        target first and plan to it. ``returns`` (M, 2) [m; world]: the own latest scan
        returns, whose surroundings are blocked at their own precision (``GridPlanner.set_map``);
        ``teammates`` (K, 2) [m; world]: the neighbours' positions, dear to pass (picking a
        frontier only: the cost then says which robot is in front). ``toward`` = (where [m; world],
        tolerance [m]) the field is read next without a goal (a lost robot's way back): the field
        is grown only that far, as it is toward ``goal`` (``GridPlanner.grow``).
        """
        start = time.perf_counter()
        self.next_replan = tick + self.cfg.planner.replan_every_ticks
        self.grown_tick = tick
        remembered = self._remember_returns(tick, returns)  # this scan's band included: not measured twice
        points = self.map.obstacle_points() if self.cfg.planner.subcell_obstacles else None
        self.planner.set_map(self.map.occupied(), self.map.known(), returns if remembered is None else None,
                             teammates if explore is not None else None, remembered, points)
        self.plan = None
        tolerance = self.cfg.agent.goal_tolerance_m + 0.2
        if explore is not None:
            grown = self.planner.grow(position)  # the frontiers' bids read the whole field
        elif goal is not None:
            grown = self.planner.grow(position, np.array(goal), tolerance)
        else:
            grown = self.planner.grow(position, *toward) if toward is not None else self.planner.grow(position)
        if not grown:
            log.debug("robot %d: no free cell around its position on its map", self.robot_id)
        if explore is not None and goal is None:
            self._picked_from = (float(position[0]), float(position[1]))
            target = self.pick_frontier(*explore) if grown else self.target
            goal = (target.x_m, target.y_m) if target is not None else None
        self.plan_goal = goal
        if grown and goal is not None:
            self.plan = self.planner.path_to(np.array(goal), tolerance)
        if goal is not None:
            self.failures = 0 if self.plan is not None else self.failures + 1
        self.plan_ms = (time.perf_counter() - start) * 1e3

    def _remember_returns(self, tick: int, returns: FloatArray | None) -> BoolArray | None:
        """Cells blocked by the scans of the last ``planner.scan_memory_s`` (this one's included); None: off."""
        memory = round(self.cfg.planner.scan_memory_s / self.cfg.run.dt_s)
        if memory <= 0:
            return None
        if self._blocked_until is None:
            self._blocked_until = np.full((self.map.spec.rows, self.map.spec.cols), -(2**62), dtype=np.int64)
        if returns is not None and returns.shape[0]:
            self._blocked_until[self.planner.returns_band(returns)] = tick + memory
        out: BoolArray = self._blocked_until >= tick
        return out

    def field_fresh(self, tick: int) -> bool:
        """Whether the cost field was grown within the last replan period (robots without a goal skip replans)."""
        return self.planner.field is not None and tick - self.grown_tick <= self.cfg.planner.replan_every_ticks

    @property
    def unreachable(self) -> bool:
        """The current goal failed ``planner.unreachable_after`` replans in a row."""
        return self.failures >= self.cfg.planner.unreachable_after

    def cost_m(self, position: FloatArray, goal: tuple[float, float]) -> float:
        """Path cost to ``goal`` [m] from the last plan, corrected for the distance driven since."""
        if self.plan is None or self.plan_goal != goal:
            return float(math.hypot(goal[0] - position[0], goal[1] - position[1]))
        pts = self.plan.points
        d = np.linalg.norm(pts - position, axis=1)
        k = int(np.argmin(d))
        rest = float(np.sum(np.linalg.norm(np.diff(pts[k:], axis=0), axis=1))) if pts.shape[0] > k + 1 else 0.0
        return float(d[k]) + rest

    def velocity(self, position: FloatArray, goal: tuple[float, float], speed_mps: float,
                 scan: FloatArray | None = None) -> FloatArray:
        """Toward the waypoint on the plan (or straight at the goal without one) [m/s; world].

        ``scan``: the robot's own returns [m; world]; the waypoint must be clear of them too.
        """
        g = np.asarray(goal, dtype=float)
        target = g
        if self.plan is not None and self.plan_goal == goal and self.plan.points.shape[0] > 1:
            target = waypoint(self.planner, position, self.plan, self.cfg.planner.lookahead_m, scan,
                              self.cfg.robots.radius_m)
            if float(np.linalg.norm(target - position)) < 0.05:
                target = g
        delta = target - position
        dist = float(np.linalg.norm(delta))
        if dist < 1e-9:
            return np.zeros(2)
        to_goal = float(np.linalg.norm(g - position))
        out: FloatArray = delta / dist * min(speed_mps, max(to_goal, 0.05))
        return out

    # ---- exploration ----------------------------------------------------------------
    def pick_frontier(self, t_s: float, picks: list[Pick], leading: bool = False, leader: int = -1) -> Frontier | None:
        """Re-pick the frontier target from the field grown in the last ``replan``; None if none is left.

        A ``leading`` robot (with ``explore.leader_commits``) keeps its target while it is still
        a frontier (``choose``'s ``committed``): in the Willow map's clutter the leader re-picked
        among similar small frontiers nearly every replan, and its followers' bids displaced it
        from its own (measured).
        """
        e = self.cfg.explore
        if self.planner.field is None:
            return self.target
        mask = frontier_mask(self.map.free(), self.map.known(), self.planner.blocked)
        dist = self.planner.complete_field() * self.map.spec.cell_m
        options = [f for f in frontiers(self.map.spec, mask, dist, e.min_frontier_cells, self.map.known(),
                                        e.min_gain_cells, e.min_depth_m)
                   if all(math.hypot(f.x_m - x, f.y_m - y) > 1.0 for x, y, until in self.visited if t_s < until)]
        keep = (self.target.x_m, self.target.y_m) if self.target is not None else None
        self.left = [(x, y, until) for x, y, until in self.left if t_s < until]

        def pick(among: list[Frontier]) -> Frontier | None:
            return choose(self.robot_id, among, picks, e.separation_m, e.gain_per_m, e.gain_cap_m, keep,
                          committed=leading, leader=leader)

        # Not back to a target left a moment ago while another is to be had: ``explore.switch_back_s``.
        open_ = [f for f in options if all(math.hypot(f.x_m - x, f.y_m - y) > KEEP_M for x, y, _ in self.left)]
        self.target = pick(open_)
        if self.target is None and len(open_) < len(options):
            self.target = pick(options)  # every other one is taken or none is left
        if keep is not None and self.target is not None and e.switch_back_s > 0.0 \
                and math.hypot(self.target.x_m - keep[0], self.target.y_m - keep[1]) > KEEP_M:
            # Left while still a frontier and not taken by a teammate's pick: the robot's own change of mind.
            still = [f for f in options if math.hypot(f.x_m - keep[0], f.y_m - keep[1]) <= KEEP_M]
            if still and pick(still[:1]) is not None:
                self.left.append((keep[0], keep[1], t_s + e.switch_back_s))
        self.options = len(options)
        if keep is not None and not options and e.vanished_retry_s > 0.0 and self._picked_from is not None \
                and math.hypot(keep[0] - self._picked_from[0], keep[1] - self._picked_from[1]) > 1.0:
            # Unreachable from here on the own map, not reached: not again for a while (the config's why).
            log.info("robot %d: frontier (%.1f, %.1f) no longer reachable on its map; not picking it for %.0fs",
                     self.robot_id, keep[0], keep[1], e.vanished_retry_s)
            self.avoid(keep[0], keep[1], t_s + e.vanished_retry_s)
        # Done means no reachable frontier at all (every one taken by others is not done).
        if options:
            self.no_frontier_since = None
        elif self.no_frontier_since is None:
            self.no_frontier_since = t_s
        return self.target

    def _squeeze(self) -> bool:
        """Switch to the end phase's next stage (when exploration would be done); True if it switched now.

        The map's distances are cell centre to cell centre (0.2 m cells): a doorway a few
        centimetres wider than the robot's disc plus ``clearance_m`` can read closed, and what
        lies behind it stays unseen. On the Willow map one robot alone covered 94.95 % with an
        end clearance of 0.05 m against 94.29 % without (done at 1310 s against 828 s). The
        stages: ``planner.end_clearance_m``, then ``planner.last_clearance_m`` with
        ``planner.last_scan_gap_m``.
        """
        if not self.stages:
            return False
        clearance, gap = self.stages.pop(0)
        if self.squeezed:
            # The last stage opens passages the first read shut: every target avoided for good so
            # far (given up, or reached, if it is still a frontier) may be picked once more, and
            # only this stage's give-ups count from now on.
            self.last_stage = True
            self.visited = [v for v in self.visited if v[2] != math.inf]
            self.dropped = None
        self.squeezed = True
        before = self.planner.params
        self.planner.params = dataclasses.replace(before, clearance_m=clearance, scan_gap_m=gap)
        log.info("robot %d: no frontier left with clearance %.2f m (%.2f m to its scan returns); "
                 "trying %.2f m (%.2f m)", self.robot_id, before.clearance_m, before.scan_gap_m, clearance, gap)
        return True

    def avoid(self, x_m: float, y_m: float, until_s: float) -> None:
        """Do not pick the frontier at (x, y) [m] again before sim time ``until_s`` [s] (inf: never)."""
        self.visited.append((x_m, y_m, until_s))

    def done_with(self, x_m: float, y_m: float) -> None:
        """The target at (x, y) [m] is reached and held, or unreachable: never again; the next pick starts afresh."""
        self.avoid(x_m, y_m, math.inf)
        self.target = None
        self.left.clear()  # whatever it turned away from on its way here may be the next best now

    def give_up(self, x_m: float, y_m: float, now_s: float, retry_s: float) -> float:
        """Avoid the frontier at (x, y) after a stall: ``retry_s``, doubled for each earlier give-up within 1 m.

        A pocket seen through a gap too narrow to pass stays a frontier: with a fixed retry time a
        robot alone in the Willow map gave up 12 targets in its first 250 s, the same pockets
        again once their retry time had run out (measured). Once the planner reads the map with
        ``planner.end_clearance_m``, a frontier given up is avoided for good. Returns the time
        until which it is avoided [s, sim].
        """
        earlier = sum(1 for x, y, _ in self.visited if math.hypot(x - x_m, y - y_m) <= 1.0)
        # With the end clearance the robot is trying the last, narrowest ways: one try each.
        until = math.inf if self.squeezed else now_s + retry_s * 2.0 ** min(earlier, 16)
        self.visited.append((x_m, y_m, until))
        if until == math.inf:
            self.dropped = (x_m, y_m)
        return until

    def learn_dropped(self, points: list[tuple[float, float]]) -> int:
        """Avoid for good the frontiers teammates gave up for good (x, y [m]); returns how many were new.

        With ``planner.end_clearance_m`` each robot used to try every narrow frontier itself: on
        the Willow map, one team run tried 50 of them 130 times, one 8 times (measured), while
        coverage stayed flat for its last 300 s. In the last stage the caller passes only the
        give-ups of teammates in that stage too.
        """
        new = 0
        for x_m, y_m in points:
            if not any(until == math.inf and math.hypot(x - x_m, y - y_m) <= 0.05 for x, y, until in self.visited):
                self.visited.append((x_m, y_m, math.inf))
                new += 1
        return new

    def explore_done(self, t_s: float) -> bool:
        """No reachable frontier on the map for ``explore.done_after_s`` (with the end clearance too, if set)."""
        done = self.no_frontier_since is not None and t_s - self.no_frontier_since >= self.cfg.explore.done_after_s
        if done and self._squeeze():
            self.no_frontier_since = None  # the next replans read the map with the end clearance
            return False
        return done
