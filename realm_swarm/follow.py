"""The ``realm`` controller's geometric parts: trails, a spanning tree to the leader, a step guard.

Pure functions and small records, no I/O; ``agents.node`` wires them to messages.

- **Tree.** Each robot's hop count to the leader (0 for the leader) is one more than the
  smallest among its neighbours in the agents' own graph (beta_ij > 0); its *parent* is the
  nearest such neighbour one hop closer. Hop counts and parents ride in the state messages,
  so every robot knows its parent and its children from one-hop data only.
- **Trail.** Every robot records its own path (a point every ``spacing_m``) and shares the
  recent part. A follower steers toward the *oldest* point of its parent's trail that it can
  see in its own visible region, that its disc can reach in a straight line (no scan return
  near the segment) and that lies at least ``standoff_m`` from the parent; a pointer into the
  trail only moves forward, so a follower never walks back.
- **Guard.** A robot keeps the tree edges it is part of (to its parent and its children): a
  step to p' is taken only if no return of its own scan lies inside the triangle (p, p', q_j)
  and the segment p'-q_j keeps ``margin_m`` from every return (or no less than p-q_j had): an
  obstacle on p'-q_j would be hit by some beam from p, so these returns are the only ones that
  can block it. q_j must also stay within ``keep_range_m``, and the step keeps clear of every
  neighbour and obstacle. Otherwise the step is halved, down to standing still. Both ends of a
  tree edge guard it, each against the other's last reported position; with steps shorter
  than the margin, the simultaneous moves of both ends stay covered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from realm_swarm.arraytypes import FloatArray, Vector


@dataclass
class Trail:
    """A robot's own recent path [m; world]: ``points[k]`` has sequence number ``first_seq + k``."""

    spacing_m: float = 0.25
    capacity: int = 64
    first_seq: int = 0
    points: list[tuple[float, float]] = field(default_factory=list)

    def record(self, position: Vector) -> None:
        """Append ``position`` if it is ``spacing_m`` from the last point; drop the oldest past capacity."""
        p = (float(position[0]), float(position[1]))
        if self.points and np.hypot(p[0] - self.points[-1][0], p[1] - self.points[-1][1]) < self.spacing_m:
            return
        self.points.append(p)
        if len(self.points) > self.capacity:
            drop = len(self.points) - self.capacity
            del self.points[:drop]
            self.first_seq += drop

    def array(self) -> FloatArray:
        """The points as (K, 2)."""
        return np.array(self.points, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class RouteOffer:
    """What a seen neighbour says of its route to the leader (from its state)."""

    route_cost: float
    """Sum of squared edge lengths to the leader [m^2]; < 0: no route."""
    hops: int
    parent: int
    distance_m: float
    """Its distance from the robot choosing [m]."""


def choose_route(me: int, is_leader: bool, offers: dict[int, RouteOffer], team_size: int) -> tuple[float, int, int]:
    """(route cost, parent id, hops) of the cheapest route to the leader; (-1, -1, -1) for none.

    Edge cost d^2 makes chains: a robot behind another attaches to it rather than to a leader
    far ahead. Split horizon (a neighbour whose parent is ``me`` is no route) and a bound on
    hops (counting to infinity ends as "no route"). Ties go to the lower id.
    """
    if is_leader:
        return 0.0, -1, 0
    cost, parent, hops = -1.0, -1, -1
    for j in sorted(offers):
        o = offers[j]
        if o.parent == me or o.route_cost < 0 or o.hops < 0:
            continue
        c = o.route_cost + o.distance_m * o.distance_m
        if cost < 0 or c < cost:
            cost, parent, hops = c, j, o.hops + 1
    if hops >= team_size:
        return -1.0, -1, -1
    return cost, parent, hops


@njit(cache=True, nogil=True)
def _min_segment_distance(points: FloatArray, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from the nearest of ``points`` (M, 2) to the segment a-b (inf for none; compiled)."""
    ux, uy = bx - ax, by - ay
    denom = ux * ux + uy * uy
    best = np.inf
    for k in range(points.shape[0]):
        px, py = points[k, 0] - ax, points[k, 1] - ay
        t = 0.0 if denom == 0.0 else min(max((px * ux + py * uy) / denom, 0.0), 1.0)
        dx, dy = px - t * ux, py - t * uy
        best = min(best, dx * dx + dy * dy)
    return float(np.sqrt(best))


@njit(cache=True, nogil=True)
def _min_point_distance(points: FloatArray, x: float, y: float) -> float:  # pragma: no cover - compiled
    """Distance from (x, y) to the nearest of ``points`` (M >= 1, 2): numpy's row norms' minimum, to the bit."""
    best = np.inf
    for k in range(points.shape[0]):
        dx, dy = points[k, 0] - x, points[k, 1] - y
        d2 = dx * dx + dy * dy
        if d2 != d2:
            return np.nan  # numpy's min propagates NaN
        best = min(best, d2)
    return float(np.sqrt(best))  # sqrt is monotone and correctly rounded: the root of the least square


def nearest_distance(points: FloatArray, p: FloatArray) -> float:
    """Distance [m] from ``p`` (2,) to the nearest of ``points`` (M >= 1, 2) (NaN if a point is NaN, as numpy)."""
    return float(_min_point_distance(np.ascontiguousarray(points, dtype=np.float64), float(p[0]), float(p[1])))


def segment_clearance(obstacles: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """Distance [m] from the nearest obstacle point (M, 2) to the segment a-b (inf without points)."""
    return float(_min_segment_distance(np.ascontiguousarray(obstacles, dtype=np.float64),
                                       float(a[0]), float(a[1]), float(b[0]), float(b[1])))


def warm_up() -> None:
    """Compile the segment clearance now (numba), not on a robot's first tick."""
    segment_clearance(np.array([[1.0, 1.0]]), np.zeros(2), np.ones(2))
    _min_point_distance(np.array([[1.0, 1.0]]), 0.0, 0.0)
    any_in_triangle(np.array([[1.0, 1.0]]), np.zeros(2), np.ones(2), np.array([0.0, 2.0]))


def any_in_triangle(obstacles: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> bool:
    """Whether some obstacle point lies strictly inside the triangle (a, b, c)."""
    if obstacles.shape[0] == 0:
        return False
    return bool(_any_in_triangle(np.ascontiguousarray(obstacles, dtype=np.float64), float(a[0]), float(a[1]),
                                 float(b[0]), float(b[1]), float(c[0]), float(c[1])))


@njit(cache=True, nogil=True)
def _any_in_triangle(points: FloatArray, ax: float, ay: float, bx: float, by: float, cx: float,
                     cy: float) -> bool:  # pragma: no cover - compiled
    """Some point strictly on the same side of all three edges (either orientation); compiled.

    The guard asks it for every kept edge at every step scale it tries (six times a tick for a
    follower in a 16-robot team): numpy's per-call overhead was most of its time.
    """
    for k in range(points.shape[0]):
        px, py = points[k, 0], points[k, 1]
        c0 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        c1 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
        c2 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
        if (c0 > 0 and c1 > 0 and c2 > 0) or (c0 < 0 and c1 < 0 and c2 < 0):
            return True
    return False


def move_clearance(obstacles: FloatArray, p: FloatArray, wanted_m: float, hair_m: float = 0.02) -> float:
    """The clearance [m] a straight move from ``p`` must keep: ``wanted_m``, or less if ``p`` has less.

    A segment from ``p`` is never clearer than ``p`` itself: a robot standing a little nearer a
    wall than ``wanted_m`` (off-centre in a narrow corridor) found no trail point reachable at
    all and stood still for good (measured, Willow map). It may still move where it keeps the
    clearance it has now, less a hair.
    """
    if obstacles.shape[0] == 0:
        return wanted_m
    here = nearest_distance(obstacles, p)
    return min(wanted_m, here - hair_m)


def segment_reachable(obstacles: FloatArray, p: FloatArray, target: FloatArray, clearance_m: float) -> bool:
    """Whether a disc can drive straight from p to ``target``: no obstacle point within ``clearance_m``."""
    if obstacles.shape[0] == 0:
        return True
    return segment_clearance(obstacles, p, target) >= clearance_m


def follow_target(
    trail: FloatArray,
    first_seq: int,
    pointer: int,
    parent: FloatArray,
    position: FloatArray,
    visible: np.ndarray,
    obstacles: FloatArray,
    standoff_m: float,
    clearance_m: float,
    reached_m: float = 0.3,
) -> tuple[int, FloatArray] | None:
    """(sequence number, point) of the trail point to steer to, or None.

    ``visible`` (K,) says which trail points lie in the follower's own visible region.
    The oldest point at or after ``pointer`` that is visible, straight-line reachable and
    at least ``standoff_m`` from the parent wins; points within ``reached_m`` of the
    follower count as passed.
    """
    k = trail.shape[0]
    if k == 0:
        return None
    seqs = first_seq + np.arange(k)
    near = np.linalg.norm(trail - position, axis=1) <= reached_m
    passed = np.flatnonzero(near & (seqs >= pointer))
    start = max(pointer, int(seqs[passed[-1]]) + 1) if passed.shape[0] else pointer
    far_from_parent = np.linalg.norm(trail - parent, axis=1) >= standoff_m
    for idx in np.flatnonzero((seqs >= start) & visible & far_from_parent):
        if segment_reachable(obstacles, position, trail[idx], clearance_m):
            return int(seqs[idx]), trail[idx]
    return None


@dataclass(frozen=True)
class GuardParams:
    """Tuning of the step guard."""

    margin_m: float = 0.25
    """Obstacle clearance [m] a robot keeps on the edges to its children (above the per-tick step)."""
    parent_margin_m: float = 0.1
    """...and on the edge to its parent, which it may thin down to this while catching up."""
    keep_range_m: float = 9.5
    """A kept neighbour must stay within this distance [m] (inside the comm weight's flat part)."""
    robot_gap_m: float = 0.25
    """Extra gap [m] kept between robot discs."""
    wall_gap_m: float = 0.08
    """Extra gap [m] kept between the robot's disc and any scan return."""


def guard_step(
    position: FloatArray,
    step: FloatArray,
    kept: list[tuple[FloatArray, float]],
    others: list[FloatArray],
    obstacles: FloatArray,
    radius_m: float,
    params: GuardParams,
) -> tuple[float, str]:
    """The largest scale in (1, 1/2, 1/4, 1/8, 0) of ``step`` [m] that keeps every edge in ``kept``.

    ``kept``: (position, clearance [m]) of the neighbours whose edges must hold; ``others``: every
    neighbour (for the disc gap); ``obstacles`` (M, 2): own scan returns [m; world].
    Returns (scale, reason the full step was refused or "").
    """
    d_now = nearest_distance(obstacles, position) if obstacles.shape[0] else math.inf

    def why_not(scale: float) -> str:
        p_next = position + scale * step
        for q in others:
            gap_next = math.hypot(*(p_next - q))
            if gap_next < 2 * radius_m + params.robot_gap_m and gap_next < math.hypot(*(position - q)):
                return "robot gap"
        if obstacles.shape[0]:
            d_next = nearest_distance(obstacles, p_next)
            if d_next < radius_m + params.wall_gap_m and d_next < d_now:
                return "wall gap"
        for q, margin in kept:
            why = edge_breaks(position, p_next, q, margin, obstacles, params)
            if why:
                return why
        return ""

    first = why_not(1.0)
    if not first:
        return 1.0, ""
    for scale in (0.5, 0.25, 0.125):
        if not why_not(scale):
            return scale, first
    return 0.0, first


def body_scale(position: FloatArray, step: FloatArray, bodies: FloatArray, reach_m: float) -> float:
    """The largest scale in (1, 1/2, 1/4, 1/8, 0) of ``step`` [m] that keeps clear of ``bodies``.

    ``bodies`` (M, 2) [m; world]: scan returns on other robots' discs. A scaled step is refused
    when it ends nearer than ``reach_m`` to the nearest of them and nearer than the robot is now
    (moving away, or along at the same distance, is always allowed). No bodies: 1.
    """
    if bodies.shape[0] == 0:
        return 1.0
    d_now = nearest_distance(bodies, position)
    for scale in (1.0, 0.5, 0.25, 0.125):
        d_next = nearest_distance(bodies, position + scale * step)
        if d_next >= reach_m or d_next >= d_now:
            return scale
    return 0.0


def edge_breaks(position: FloatArray, p_next: FloatArray, q: FloatArray, margin_m: float, obstacles: FloatArray,
                params: GuardParams) -> str:
    """Why the step ``position`` -> ``p_next`` breaks the edge to ``q``, or "" if it holds.

    Reasons: "range" or "line of sight" (clearance below ``margin_m`` [m] and shrinking).
    """
    now = math.hypot(*(q - position))
    after = math.hypot(*(q - p_next))
    if after > params.keep_range_m and after > now:
        return "range"
    # An obstacle on the new segment p'-q would be hit by some beam from p, so it is
    # either a return inside the triangle (p, p', q) or near the segment itself.
    if any_in_triangle(obstacles, position, p_next, q):
        return "line of sight"
    clear_next = segment_clearance(obstacles, p_next, q)
    if clear_next < margin_m and clear_next < segment_clearance(obstacles, position, q):
        return "line of sight"
    return ""


SLIDE_RAMP_M = 0.15
"""Distance [m] beyond a slide's reach over which ``slide_past`` blends its turn in."""


def repulsion(position: FloatArray, others: list[FloatArray], reach_m: float, gain: float) -> FloatArray:
    """Push [m/s] away from neighbours closer than ``reach_m``, growing linearly as they get closer."""
    out = np.zeros(2)
    for q in others:
        d = position - q
        dist = math.hypot(*d)
        if 1e-9 < dist < reach_m:
            out += gain * (1.0 - dist / reach_m) * d / dist
    return out


def slide_past(
    position: FloatArray,
    u: FloatArray,
    others: dict[int, FloatArray],
    obstacles: FloatArray,
    reach_m: float,
    sides: dict[int, float],
    ramp_m: float = SLIDE_RAMP_M,
) -> FloatArray:
    """Turn a velocity that runs into a close robot into one that goes round it.

    For the nearest neighbour within ``reach_m`` that ``u`` [m/s] heads into, the component
    toward it is replaced by a sideways one of the same speed; the side is the one with more
    room in the robot's own scan, and sticks (``sides``, by neighbour id) so the robot does not
    dither in the middle of a corridor. Between ``reach_m`` and ``reach_m + ramp_m`` the turn
    is blended in linearly, so the command is continuous in the positions (a switch at the
    reach made runs from the same start diverge on a millimetre's difference: measured, the
    distributed and centralized demo runs a full step apart at tick 3). Other velocities pass
    unchanged.
    """
    speed = math.hypot(*u)
    if speed < 1e-9:
        return u
    best = None
    for j, q in others.items():
        d = q - position
        dist = math.hypot(*d)
        if 1e-9 < dist < reach_m + ramp_m and float(u @ d) > 0.0 and (best is None or dist < best[1]):
            best = (j, dist, d / dist)
    if best is None:
        return u
    j, dist, e = best
    side = np.array([-e[1], e[0]])
    if j not in sides:
        sign = 1.0
        rel = obstacles - position
        level = rel[np.abs(rel @ e) < 1.0] if rel.shape[0] else rel
        if level.shape[0]:
            along = level @ side
            plus = float(np.min(along[along > 0], initial=np.inf))
            minus = float(np.min(-along[along < 0], initial=np.inf))
            sign = 1.0 if plus >= minus else -1.0
        sides[j] = sign
    tangential = u - float(u @ e) * e
    slid = tangential + sides[j] * max(speed - math.hypot(*tangential), 0.0) * side
    w = 1.0 if dist <= reach_m else max(0.0, (reach_m + ramp_m - dist) / max(ramp_m, 1e-9))
    out: FloatArray = u + w * (slid - u)
    return out


def unheard_body(position: FloatArray, bodies: FloatArray, heard: list[FloatArray], radius_m: float,
                 match_m: float) -> FloatArray | None:
    """Centre [m; world] of the nearest robot the scan sees where no heard neighbour is; None if none.

    ``bodies`` (M, 2): scan returns on robots [m; world]; ``heard``: the neighbours' reported
    positions [m; world]. A return within ``radius_m + match_m`` of one of them is that
    neighbour. The centre is put one radius behind the nearest other return, along its beam.
    """
    if bodies.shape[0] == 0:
        return None
    keep = np.ones(bodies.shape[0], dtype=bool)
    for q in heard:
        keep &= np.linalg.norm(bodies - q, axis=1) > radius_m + match_m
    if not keep.any():
        return None
    rel = bodies[keep] - position
    dist = np.linalg.norm(rel, axis=1)
    k = int(np.argmin(dist))
    out: FloatArray = bodies[keep][k] + radius_m * rel[k] / max(float(dist[k]), 1e-9)
    return out


def slide_along_walls(position: FloatArray, u: FloatArray, obstacles: FloatArray, reach_m: float) -> FloatArray:
    """Remove the part of ``u`` [m/s] that heads into scan returns closer than ``reach_m``.

    What is left runs along the wall, so a robot pressed against a corner by its goal
    direction slides round it instead of stopping at the guard's wall gap.
    """
    if obstacles.shape[0] == 0:
        return u
    rel = obstacles - position
    dist = np.linalg.norm(rel, axis=1)
    close = np.flatnonzero(dist < reach_m)
    out = u.copy()
    for k in close[np.argsort(dist[close])][:8]:
        e = rel[k] / max(dist[k], 1e-9)
        into = float(out @ e)
        if into > 0.0:
            out = out - into * e
    return out
