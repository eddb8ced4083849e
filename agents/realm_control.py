"""The ``realm`` controller of one robot: tree to the leader, trail following, step guard.

The geometry lives in ``realm_swarm.follow``; this class holds the per-robot state (own
trail, place in the tree, parent's last trail) and turns a node's latest inputs into a
command. It reads the node (pose, region, scan returns, neighbour states) and changes only
its own state.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np

from realm_swarm.arraytypes import FloatArray
from realm_swarm.connectivity import combine_command
from realm_swarm.follow import (
    SLIDE_RAMP_M,
    GuardParams,
    RouteOffer,
    Trail,
    choose_route,
    edge_breaks,
    follow_target,
    guard_step,
    move_clearance,
    repulsion,
    segment_clearance,
    slide_along_walls,
    slide_past,
    unheard_body,
)
from realm_swarm.frames import rot2
from realm_swarm.planner import waypoint
from realm_swarm.robot_messages import State

if TYPE_CHECKING:
    from agents.node import AgentNode, _Peer

log = logging.getLogger("realm.agent")

TREE_CLEARANCE_M = 0.1
"""A neighbour is in the robot's own line of sight when no scan return is this close to the segment."""


CLOSE_UP_M = 0.3
"""A pulled follower closes up on its parent to this gap between the two robots' discs [m]."""
BODY_MATCH_M = 0.3
"""A scan return on a robot within this of a heard neighbour's disc [m] is that neighbour (its state
is at most a tick or two old: U_max x 0.2 s)."""


TURN_RAD = (np.deg2rad(25.0), np.deg2rad(50.0), np.deg2rad(75.0))
"""A refused step is tried turned by these angles, each way, before it is cut (``_turned``)."""
REJOIN_TOLERANCE_M = 1.0
"""A lost robot's plan ends within this of where its last parent was heard [m]."""
TIGHT_RANGE_M = 1.5
"""A follower this close [m] to the keep range of its blocked parent closes up on it."""
PARENT_SLACK_M = 1.0
"""Range slack [m] of the edge to the current parent in the tree (hysteresis)."""
VIEW_RING_M = 0.15
"""Radius [m] of the ring of points whose visibility to the tree neighbours a step must keep."""
_RING = np.vstack(([0.0, 0.0], VIEW_RING_M * np.column_stack((np.cos(np.arange(8) * np.pi / 4),
                                                             np.sin(np.arange(8) * np.pi / 4)))))


class RealmControl:
    """The realm controller's state and step for ``node``."""

    def __init__(self, node: AgentNode) -> None:
        """Fresh state: no trail, no place in the tree."""
        self.node = node
        self.trail = Trail()
        self.hops = -1
        self.route_cost = -1.0
        self.parent = -1
        self.trail_ptr = -1
        self.guard = GuardParams()
        self.guard_refusals = 0
        """Ticks in which the guard cut the wanted step."""
        self.last_guard = ""
        self.pull = -1
        """The child whose edge cut this robot's last step (told to close up), -1: none."""
        self._last_parent: State | None = None
        self.lost_ticks = 0
        """Ticks in a row without a route to the leader."""
        self._slide_sides: dict[int, float] = {}
        self._body_side: dict[int, float] = {}
        """Side (``slide_past``) this robot goes round an unheard robot its scan sees."""
        self._tree_tick: dict[int, int] = {}
        """Neighbour -> last tick its edge to this robot was a tree edge (``_tree_ids``)."""
        self._turn_side = 1.0
        """The way (+1 left, -1 right) the last refused step was turned; tried first next time."""
        self.closing = False
        """Closing up on the parent this tick (the planner's field is kept fresh for it)."""
        self._route_since = -(2**62)
        """Tick this robot last found a route to the leader after having none (``_tree_ids``)."""

    def command(self, u_c: FloatArray, trusted: bool) -> tuple[FloatArray, FloatArray]:
        """realm: own goal or the parent's trail, neighbour repulsion, k_c u_c, then the step guard.

        Holds still until the estimate is first trusted; after that a lapse of trust only
        drops u_c (the guard, built on the robot's own scan, keeps the tree edges meanwhile).
        Returns (command, navigation part).
        """
        zero = np.zeros(2)
        self.closing = False
        self._update_tree()
        if not self.node.started or self.node.position is None:
            return zero, zero
        if self.node.leader == -1 and self.node.leader_known and (self.node.fresh_peers() or self._last_parent is None):
            # Nobody has a target: there is no tree, so no edge is guarded. Hold still (a robot
            # that hears nobody at all is cut off instead: it goes back to its last parent).
            return zero, zero
        if 0 < self.lost_ticks <= 2 * len(self.node.alive) + 5 and not self.node.navigating:
            # A new leader re-roots the tree hop by hop: for a few ticks a robot finds no route
            # (its old child is still its neighbours' parent). Moving then, unguarded, split the
            # team (measured); the routes come back within a flooding period.
            return zero, zero
        a = self.node.cfg.agent
        p = self.node.position
        peers = self.node.fresh_peers()
        if self.node.navigating:
            u_n = self.node._navigation() * (a.k_n_leader if self.node.role == "leader" else 1.0)
        else:
            u_n = self._follow(peers) if a.follow else np.zeros(2)
        u_n, others = self._avoid(p, u_n, peers)
        # u_c only nudges: near walls 1 / (lambda2 - lambda2_min)^2 can be large and would
        # override the navigation (robots dithered in place in a 2.5 m maze corridor).
        push = a.k_c * u_c if trusted else np.zeros(2)
        norm = math.hypot(*push)
        if norm > a.uc_max_mps:
            push = push * (a.uc_max_mps / norm)
        u = combine_command(push, u_n, 1.0, 1.0, self.node.cfg.robots.u_max_mps)
        kept = self._kept(peers)
        scale, why = 1.0, ""
        if a.guard:
            scale, why = guard_step(p, u * self.node.cfg.run.dt_s, kept, others, self.node.obstacles,
                                    self.node.cfg.robots.radius_m, self.guard)
        if a.guard and scale > 0.0:
            seen = self._seen_scale(p, u * self.node.cfg.run.dt_s, scale, peers)
            if seen < scale:
                scale, why = seen, why or "neighbour's view"
        self.last_guard = why if scale < 1.0 else ""
        self.pull = self._blocking_child(p, u * self.node.cfg.run.dt_s, peers) if scale < 1.0 else -1
        if scale < 1.0:
            self.guard_refusals += 1
            log.debug("robot %d: step cut to %.3g (%s)", self.node.robot_id, scale, why)
            turned = self._turned(p, u, kept, others, peers) if a.guard else None
            if turned is not None:
                u, scale = turned, 1.0
                self.last_guard = why + " (turned)"
        out: FloatArray = u * scale
        return out, u_n

    def _avoid(self, p: FloatArray, u_n: FloatArray, peers: dict[int, _Peer]) -> tuple[FloatArray, list[FloatArray]]:
        """``u_n`` slid past teammates and along walls, with teammate repulsion; and their positions."""
        radius = self.node.cfg.robots.radius_m
        near = {j: np.array([q.state.x_m, q.state.y_m]) for j, q in peers.items()}
        others = list(near.values())
        u_n = slide_past(p, u_n, near, self.node.obstacles, 2 * radius + 0.6, self._slide_sides)
        self._slide_sides = {j: v for j, v in self._slide_sides.items()
                             if j in near and math.hypot(*(near[j] - p)) < 2 * radius + 0.6 + SLIDE_RAMP_M + 0.1}
        u_n = u_n + repulsion(p, others, reach_m=2 * radius + 0.5, gain=0.5)
        # A robot the scan sees where no neighbour is heard (frozen, or its state too old to use):
        # go round it as round a neighbour (the node's last cut keeps the gap if this does not).
        body = unheard_body(p, self.node.bodies, others, radius, BODY_MATCH_M)
        if body is None:
            self._body_side = {}
        else:
            u_n = slide_past(p, u_n, {-1: body}, self.node.obstacles, 2 * radius + 0.6, self._body_side)
        return slide_along_walls(p, u_n, self.node.obstacles, radius + 0.25), others

    def free_command(self) -> tuple[FloatArray, FloatArray]:
        """free: to its own goal on its own plan, teammates and walls avoided, no line of sight kept.

        The reference "the same task without the LoS constraint": every robot with a goal
        drives to it at once, whatever its role. Returns (command, navigation part).
        """
        zero = np.zeros(2)
        p = self.node.position
        if p is None or self.node.goal is None:
            return zero, zero
        u_n = self.node._navigation()
        u, others = self._avoid(p, u_n, self.node.fresh_peers())
        u = combine_command(zero, u, 1.0, 1.0, self.node.cfg.robots.u_max_mps)
        scale, _ = guard_step(p, u * self.node.cfg.run.dt_s, [], others, self.node.obstacles,
                              self.node.cfg.robots.radius_m, self.guard)
        out: FloatArray = u * scale
        return out, u_n

    def _turned(self, p: FloatArray, u: FloatArray, kept: list[tuple[FloatArray, float]], others: list[FloatArray],
                peers: dict[int, _Peer]) -> FloatArray | None:
        """``u`` turned by the smallest of ``TURN_RAD`` (either way) at which the guard takes it whole.

        The guard only shortens a step; a leader whose straight step would cut a child's line
        of sight at a door jamb stood still for good, where a step a little to the side keeps
        the edge and still makes way (measured: office spread runs jammed at doors). The way
        turned last time is tried first, so a robot does not zigzag. None: no turn is taken.
        """
        dt = self.node.cfg.run.dt_s
        radius = self.node.cfg.robots.radius_m
        for angle in TURN_RAD:
            for side in (self._turn_side, -self._turn_side):
                c: FloatArray = rot2(side * angle) @ u
                if guard_step(p, c * dt, kept, others, self.node.obstacles, radius, self.guard)[0] < 1.0:
                    continue
                if self._seen_scale(p, c * dt, 1.0, peers) < 1.0:
                    continue
                self._turn_side = side
                return c
        return None

    def _seen_scale(self, p: FloatArray, step: FloatArray, scale: float, peers: dict[int, _Peer]) -> float:
        """The largest of scale, scale/2, scale/4, scale/8, 0 at which no tree neighbour sees less of us.

        The own-scan guard cannot see an obstacle that only the other end's scan hits (a door
        jamb right next to the parent: the child's beams miss it; measured, the one LoS break
        left in an office exploration). So the step must not shrink how much of the robot's
        disc (centre and a ring at ``VIEW_RING_M``) lies in each tree neighbour's own visible
        region, unless all of it stays there.
        """
        tree = [peers[j] for j in sorted(self._tree_ids(peers))]
        if not tree:
            return scale
        scales = (0.0, scale, scale / 2, scale / 4, scale / 8)  # 0: where the robot is now
        ring = _RING.shape[0]
        # One visibility query per neighbour for all five positions: (neighbours, positions) counts.
        pts = (p + np.outer(scales, step))[:, None, :] + _RING[None, :, :]
        counts = np.empty((len(tree), len(scales)), dtype=np.int64)
        for k, q in enumerate(tree):
            body = (pts.reshape(-1, 2) - np.array([q.state.x_m, q.state.y_m])) @ rot2(q.state.yaw_rad)
            counts[k] = np.asarray(q.region.is_visible(body)).reshape(len(scales), ring).sum(axis=1)
        need = np.minimum(counts[:, 0], ring)
        for m, s in enumerate(scales[1:], start=1):
            if np.all(counts[:, m] >= need):
                return s
        return 0.0

    def _blocking_child(self, p: FloatArray, step: FloatArray, peers: dict[int, _Peer]) -> int:
        """The child whose edge the full step would break (the nearest such), -1 if none."""
        best, best_d = -1, np.inf
        for j, q in peers.items():
            if q.state.parent != self.node.robot_id:
                continue
            other = np.array([q.state.x_m, q.state.y_m])
            if edge_breaks(p, p + step, other, self.guard.margin_m, self.node.obstacles, self.guard):
                d = math.hypot(*(other - p))
                if d < best_d:
                    best, best_d = j, d
        return best

    def _linked(self) -> dict[int, float]:
        """Neighbours the robot sees itself, by its own scan, and their distances [m].

        In line of sight: no return of the robot's own scan within ``TREE_CLEARANCE_M`` of
        the segment to the neighbour's reported position, which is within the guard's keep
        range. This is the relation the guard maintains, so the tree is built on it (the
        HPR-based beta_ij is conservative: about 30% of true lines of sight read 0).
        Current tree neighbours (the parent, and children: either may become the other when
        a new leader re-roots the tree) stay linked a little longer (``PARENT_SLACK_M`` of
        range, any clearance at all): an edge the guard holds at the keep range flickered out
        of the tree, and with it out of the guard, and the team came apart (measured).
        """
        if self.node.position is None:
            return {}
        out = {}
        peers = self.node.fresh_peers()
        tree = self._tree_ids(peers)
        for j, q in peers.items():
            other = np.array([q.state.x_m, q.state.y_m])
            d = math.hypot(*(other - self.node.position))
            keep, clear = self.guard.keep_range_m, TREE_CLEARANCE_M
            if j in tree:
                keep, clear = keep + PARENT_SLACK_M, 0.02
            if 0.0 < d <= keep and segment_clearance(self.node.obstacles, self.node.position, other) >= clear:
                out[j] = d
        return out

    def _update_tree(self) -> None:
        """Parent = the seen neighbour with the cheapest route to the leader (``choose_route``)."""
        linked = self._linked()
        peers = self.node.fresh_peers()
        offers = {
            j: RouteOffer(peers[j].state.route_cost, peers[j].state.hops, peers[j].state.parent, d)
            for j, d in linked.items()
        }
        is_leader = self.node.role == "leader" and self.node.goal is not None
        cost, parent, hops = choose_route(self.node.robot_id, is_leader, offers, len(self.node.alive))
        if hops >= 0 > self.hops:
            self._route_since = self.node.tick
        self.hops, self.route_cost = hops, cost
        self.lost_ticks = self.lost_ticks + 1 if hops < 0 else 0
        if parent != self.parent:
            self.trail_ptr = -1  # a new parent's trail: start from its oldest point
            if parent == -1 and self.parent in peers:
                log.info("robot %d: lost its route through parent %d", self.node.robot_id, self.parent)
            self.parent = parent
        if self.parent in peers:
            self._last_parent = peers[self.parent].state
        me = self.node.robot_id
        for j, q in peers.items():
            if j == self.parent or q.state.parent == me:
                self._tree_tick[j] = self.node.tick

    def _tree_ids(self, peers: dict[int, _Peer]) -> set[int]:
        """Neighbours whose edge to this robot is, or was within ``_sticky_ticks``, a tree edge.

        When the leader changes, the tree re-roots hop by hop and for a while an edge belongs
        to neither end's tree: nobody guarded it, the range slack was gone with it, and robots
        found themselves just beyond the keep range of the robot they had followed, with no
        route left (measured: the one disconnection of a spread-targets run). Such an edge
        stays guarded, with its slack, until the new tree has formed.

        Likewise, just after this robot found a route (a new leader, or a tree forming after a
        spell without one), a neighbour still without a route is about to join through it:
        its edge is guarded too. Otherwise a robot made leader after a spell with no leader
        drove off before anyone was its child and cut the team (measured, office spread run).
        """
        me, now, window = self.node.robot_id, self.node.tick, self._sticky_ticks()
        joining = self.hops >= 0 and now - self._route_since <= window
        return {j for j, q in peers.items()
                if j == self.parent or q.state.parent == me or now - self._tree_tick.get(j, -(2**62)) <= window
                or (joining and q.state.hops < 0 and self._sees(q.state))}

    def _sees(self, q: State) -> bool:
        """``q`` is within the keep range and in this robot's own line of sight (``_linked``'s test)."""
        p = self.node.position
        if p is None:
            return False
        other = np.array([q.x_m, q.y_m])
        d = math.hypot(*(other - p))
        clear = segment_clearance(self.node.obstacles, p, other)
        return 0.0 < d <= self.guard.keep_range_m and clear >= TREE_CLEARANCE_M

    def _sticky_ticks(self) -> int:
        """How long an edge stays guarded after it left the tree: twice the re-rooting grace."""
        return 2 * (2 * len(self.node.alive) + 5)

    def _kept(self, peers: dict[int, _Peer]) -> list[tuple[FloatArray, float]]:
        """Tree edges this robot guards, with the clearance each needs.

        Edges to its children get the full margin; the edge to its parent a small one: the
        child catching up along the parent's trail is how a waiting chain gets moving again.
        """
        kept = [(np.array([q.state.x_m, q.state.y_m]), self.guard.margin_m)
                for q in peers.values() if q.state.parent == self.node.robot_id]
        if self.parent in peers:
            q = peers[self.parent].state
            kept.append((np.array([q.x_m, q.y_m]), self.guard.parent_margin_m))
        for j in self._tree_ids(peers):  # edges that just left the tree: line of sight only
            if j != self.parent and peers[j].state.parent != self.node.robot_id:
                kept.append((np.array([peers[j].state.x_m, peers[j].state.y_m]), self.guard.parent_margin_m))
        return kept

    def _close_up(self, parent: FloatArray) -> FloatArray | None:
        """Pulled by the parent (its step would break our edge): toward it, down to ``CLOSE_UP_M``.

        Straight if the way is clear, else along the map's plan to it (a door jamb between the
        two: the straight close-up could not start, and the chain stood still; measured, office
        spread run). None when there is neither.
        """
        p = self.node.position
        assert p is not None
        delta = parent - p
        d = math.hypot(*delta)
        gap = 2 * self.node.cfg.robots.radius_m + CLOSE_UP_M
        if d <= gap:
            return None
        speed = min(self.node.cfg.agent.follow_speed_mps, (d - gap) / self.node.cfg.run.dt_s)
        if segment_clearance(self.node.obstacles, p, parent) >= self.node.cfg.robots.radius_m:
            out: FloatArray = delta / d * speed
            return out
        self.closing = True
        nav = self.node.nav
        if nav is None or not nav.field_fresh(self.node.tick):
            return None
        plan = nav.planner.path_to(parent, gap)
        if plan is None or plan.points.shape[0] < 2:
            return None
        target = waypoint(nav.planner, p, plan, self.node.cfg.planner.lookahead_m) - p
        norm = math.hypot(*target)
        if norm < 1e-6:
            return None
        step: FloatArray = target / norm * min(speed, norm / self.node.cfg.run.dt_s)
        return step

    def _tight(self, parent: FloatArray) -> bool:
        """The edge to the parent is near the keep range, or its line of sight near the margin."""
        p = self.node.position
        assert p is not None
        if math.hypot(*(parent - p)) > self.guard.keep_range_m - TIGHT_RANGE_M:
            return True
        return segment_clearance(self.node.obstacles, p, parent) < 2 * self.guard.margin_m

    @property
    def rejoining(self) -> bool:
        """No route to the leader, and a last parent to head back to (``_rejoin``)."""
        return self.hops < 0 and self._last_parent is not None

    def plan_hint(self) -> tuple[FloatArray, float] | None:
        """Where this robot reads its map's plan next without a goal, and how near (``Navigator.replan``).

        A lost robot heads for its last parent (``_rejoin``); else None (the plan is read anywhere).
        """
        if self.rejoining and self._last_parent is not None:
            return np.array([self._last_parent.x_m, self._last_parent.y_m]), REJOIN_TOLERANCE_M
        return None

    def _rejoin(self, last: State) -> FloatArray:
        """No route to the leader: head for where the last parent was last heard, on the map's plan.

        (Retracing the last parent's trail from its oldest point, as before the map existed,
        walked lost robots away from the team after a change of leader: measured.)
        """
        p = self.node.position
        assert p is not None
        goal = np.array([last.x_m, last.y_m])
        target = goal
        nav = self.node.nav
        if nav is not None and nav.field_fresh(self.node.tick):
            plan = nav.planner.path_to(goal, REJOIN_TOLERANCE_M)
            if plan is not None and plan.points.shape[0] > 1:
                target = waypoint(nav.planner, p, plan, self.node.cfg.planner.lookahead_m)
        delta = target - p
        d = math.hypot(*delta)
        if d < 1e-6 or math.hypot(*(goal - p)) < 2 * self.node.cfg.robots.radius_m + CLOSE_UP_M:
            return np.zeros(2)
        out: FloatArray = delta / d * min(self.node.cfg.agent.follow_speed_mps, d / self.node.cfg.run.dt_s)
        return out

    def _follow(self, peers: dict[int, _Peer]) -> FloatArray:
        """Toward the oldest visible, reachable point of the parent's trail (standoff kept).

        A robot that lost every route to the leader retraces the last trail it had from
        its last parent, which leads back toward where the team went.
        """
        if self.node.position is None or self.node.region is None:
            return np.zeros(2)
        if self.parent in peers:
            st = peers[self.parent].state
        elif self.rejoining:
            assert self._last_parent is not None
            return self._rejoin(self._last_parent)
        else:
            return np.zeros(2)
        trail = st.trail_points()
        parent = np.array([st.x_m, st.y_m])
        # Pulled: the parent's step would break this edge. The parent names one child only
        # (the nearest); another child whose own edge is tight closes up too, or the parent
        # stayed stuck on it (a child at the keep range; measured, office spread run).
        if st.pull == self.node.robot_id or (st.pull != -1 and self._tight(parent)):
            closer = self._close_up(parent)
            if closer is not None:
                return closer
        if trail.shape[0] == 0:
            return np.zeros(2)
        rel = trail - self.node.position
        body = rel @ rot2(self.node.yaw)  # world -> body: R^T q, row-wise q R
        dist = np.linalg.norm(rel, axis=1)
        visible = np.zeros(trail.shape[0], dtype=bool)
        ok = dist > 1e-6
        if ok.any():
            visible[ok] = np.atleast_1d(self.node.region.is_visible(body[ok]))
        # The parent has driven its trail: a point is in reach if the way keeps the robot's
        # disc clear (the guard's wall gap, 8 cm more, ruled out whole corridors of the
        # Willow map, where robots stood still for good).
        clearance = move_clearance(self.node.obstacles, self.node.position, self.node.cfg.robots.radius_m + 0.03)
        pick = follow_target(trail, st.trail_seq, self.trail_ptr, parent, self.node.position, visible,
                             self.node.obstacles, self.node.cfg.agent.standoff_m, clearance)
        if pick is None:
            return np.zeros(2)
        self.trail_ptr, target = pick
        delta = target - self.node.position
        d = math.hypot(*delta)
        speed = min(self.node.cfg.agent.follow_speed_mps, d / self.node.cfg.run.dt_s)
        out: FloatArray = delta / max(d, 1e-9) * speed
        return out
