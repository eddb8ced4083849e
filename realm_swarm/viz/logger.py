"""What the swarm looks like in rerun: decoded messages in, entities on sim and wall timelines out.

``SwarmLogger`` never touches the network: a subscriber (``realm_swarm.viz.subscriber``)
hands it decoded ``TruthMsg``, ``State`` and ``Telemetry`` with the wall time of receipt.
Truth and states are logged as they come; each tick's edges and agent-side series are
logged once the tick is complete: its truth (if a sim is heard) and the telemetry of every
robot whose liveliness token is up are in. A tick still short of some robot goes out anyway
when a truth ten ticks later has arrived, telemetry five ticks later (no sim: real robots;
the edges then join the robots' own poses), or at ``flush``: messages of different
publishers reach the recorder in no fixed order (a robot's telemetry can trail the sim's
next truths, even in lockstep). Each robot's target is its
own record in its state's team table (logged when it changes); the robots' map deltas
feed a ``TeamMap`` whose fused map is logged every ``MAP_EVERY_S`` of sim time.

Timelines: ``sim_time`` (duration [s]), ``tick`` (sequence) and ``wall_time`` (timestamp
of receipt). All positions are metres in the world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import rerun as rr

from realm_swarm import entities
from realm_swarm.arraytypes import FloatArray
from realm_swarm.connectivity import fiedler
from realm_swarm.mapping import GridSpec
from realm_swarm.messages import TruthMsg
from realm_swarm.robot_messages import MapDelta, State, Telemetry
from realm_swarm.team import HAS_TARGET
from realm_swarm.viz.team_map import MAP_EVERY_S, TeamMap
from realm_swarm.wire import DecodeError

PALETTE = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
     [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]],
    dtype=np.uint8,
)
"""Robot colours by id (cycled)."""


def packed(r: int, g: int, b: int) -> np.ndarray:
    """One opaque colour as rerun's packed 0xRRGGBBAA (1,) uint32 (the cheapest form to log)."""
    return np.array([(r << 24) | (g << 16) | (b << 8) | 0xFF], dtype=np.uint32)


FALSE_EDGE = packed(255, 0, 255)
LOST_EDGE = packed(255, 0, 0)
TRUE_EDGE = packed(160, 160, 160)
BLACK = packed(0, 0, 0)
_ROBOT_COLOURS = [packed(int(c[0]), int(c[1]), int(c[2])) for c in PALETTE]
TRAIL_EVERY = 10
"""Log a robot's trail (up to 256 points) every this many ticks, not every tick."""
TICKS_HELD = 10
"""A tick short of some robot's telemetry is logged when a truth this many ticks later has arrived..."""
TELEMETRY_HELD = 5
"""...or telemetry this many ticks later (robots report a tick at slightly different times)."""


def robot_colour(robot_id: int) -> np.ndarray:
    """The colour of robot ``robot_id``, packed (see ``packed``)."""
    return _ROBOT_COLOURS[robot_id % len(_ROBOT_COLOURS)]


def weight_rgb(a: FloatArray) -> np.ndarray:
    """(E, 3) uint8 colours for edge weights ``a`` (E,): red at 0 through yellow to green at >= 1."""
    s = np.clip(np.asarray(a, dtype=np.float64), 0.0, 1.0)
    red = np.where(s < 0.5, 1.0, 2.0 - 2.0 * s)
    green = np.where(s < 0.5, 2.0 * s, 1.0)
    return np.stack([red * 230, green * 200, np.full_like(s, 40.0)], axis=1).astype(np.uint8)


def symmetric_weights(tels: dict[int, Telemetry]) -> dict[tuple[int, int], float]:
    """(A_ij + A_ji) / 2 for every pair i < j either end reports with A > 0 (unknown ends count 0)."""
    out: dict[tuple[int, int], float] = {}
    for i, tel in tels.items():
        for j, a in tel.row.items():
            if j == i:
                continue
            key = (min(i, j), max(i, j))
            out[key] = out.get(key, 0.0) + 0.5 * a
    return {k: v for k, v in out.items() if v > 0.0}


def weighted_lambda2(tels: dict[int, Telemetry]) -> float | None:
    """Centralized lambda2 of the symmetrised reported weights over the reporting robots (None: < 2)."""
    ids = sorted(tels)
    if len(ids) < 2:
        return None
    index = {r: k for k, r in enumerate(ids)}
    a = np.zeros((len(ids), len(ids)))
    for (i, j), w in symmetric_weights(tels).items():
        if i in index and j in index:
            a[index[i], index[j]] = a[index[j], index[i]] = w
    lam, _ = fiedler(a)
    return float(lam)


@dataclass
class _Tick:
    truth: TruthMsg | None = None
    wall_s: float = 0.0
    tels: dict[int, Telemetry] = field(default_factory=dict)


@dataclass
class LoggerCounts:
    """What the logger has written (for tests and the subscriber's closing line)."""

    truths: int = 0
    states: int = 0
    telemetry: int = 0
    ticks_flushed: int = 0
    bad_regions: int = 0
    repeats: int = 0
    """Messages for a tick already logged (a lockstep sim resends a tick's truth), skipped."""
    map_deltas: int = 0
    """Map deltas fused into the team map."""
    maps_logged: int = 0
    bad_team_tables: int = 0
    """States whose team table did not decode (no target logged from them)."""


class SwarmLogger:
    """Writes the swarm into one ``rr.RecordingStream``."""

    def __init__(self, rec: rr.RecordingStream, robot_radius_m: float = 0.3, region_spacing_m: float = 0.5) -> None:
        self.rec = rec
        self.robot_radius_m = robot_radius_m
        self.region_spacing_m = region_spacing_m
        self.counts = LoggerCounts()
        self._ticks: dict[int, _Tick] = {}
        self._prev_true: set[tuple[int, int]] | None = None
        self._last_flushed = -1
        self._last_truth = -1
        self._last_t_s = 0.0
        self._last_state: dict[int, int] = {}
        self._last_tel: dict[int, int] = {}
        self._styled: set[int] = set()
        self._poses: dict[int, tuple[float, float]] = {}
        """Latest state position [m; world] per robot (edges when no truth is heard)."""
        self._newest_tel = -1
        self._alive: set[int] = set()
        """Robots whose liveliness token is up: the telemetry a complete tick has."""
        self._now = (-1, 0.0, 0.0)
        """Newest (tick, sim time [s], wall time [s]) of a truth or state: the team map's time."""
        self._targets: dict[int, tuple[float, float]] = {}
        """Target [m; world] last logged per robot (absent: none)."""
        self.team_map: TeamMap | None = None
        self._map_logged_s = -math.inf
        # +y up on screen: rerun's 2D views draw +y downwards.
        rec.log(entities.WORLD, rr.Transform3D(mat3x3=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]), static=True)
        rec.log(entities.LAMBDA2_TRUE, rr.SeriesLines(colors=[[0, 0, 0]], names=["true lambda2"], widths=[2.0]),
                static=True)
        rec.log(entities.LAMBDA2_WEIGHTED, rr.SeriesLines(colors=[[120, 120, 120]], names=["weighted lambda2"]),
                static=True)
        rec.log(entities.LEADER, rr.SeriesPoints(names=["leader id"], markers=["circle"], marker_sizes=[2.0]),
                static=True)

    # ---- time ------------------------------------------------------------------------
    def _at(self, tick: int, t_s: float, wall_s: float) -> None:
        self.rec.set_time("tick", sequence=int(tick))
        self.rec.set_time("sim_time", duration=float(t_s))
        self.rec.set_time("wall_time", timestamp=float(wall_s))

    # ---- the static world -------------------------------------------------------------
    def log_obstacles(self, rings: list[FloatArray], bounds: tuple[float, float, float, float]) -> None:
        """Polygon world: obstacle rings (K, 2) [m] and the bounds box, as closed line strips (static)."""
        x0, y0, x1, y1 = bounds
        strips = [np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])]
        strips += [np.vstack((r, r[:1])) for r in rings]
        self.rec.log(entities.WORLD_MAP, rr.LineStrips2D(strips, colors=[[40, 40, 40]], radii=[0.05]), static=True)

    def log_grid(self, obstacle: np.ndarray, resolution_m: float, origin_xy: tuple[float, float]) -> None:
        """Grid world: ``obstacle`` (H, W) bool, row 0 at the bottom, as an image placed in metres (static)."""
        grid = np.asarray(obstacle, dtype=bool)
        image = np.where(grid, 40, 245).astype(np.uint8)
        # Image row r is drawn at y = r (downwards); with the world's y-flip, row 0 at the bottom.
        self.rec.log(
            entities.WORLD_MAP,
            rr.Transform3D(translation=[origin_xy[0], origin_xy[1], 0.0], scale=[resolution_m, resolution_m, 1.0]),
            rr.Image(image, color_model="L"),
            static=True,
        )

    def track_team_map(self, spec: GridSpec) -> None:
        """Fuse the robots' map deltas on ``spec`` (the robots' grid) and log the result."""
        self.team_map = TeamMap(spec)

    # ---- exploration ------------------------------------------------------------------------
    def log_team_map(self, tick: int, t_s: float, wall_s: float) -> None:
        """The fused team map as an image (free, occupied, unknown) placed in metres, row 0 at the bottom."""
        if self.team_map is None:
            return
        self._at(tick, t_s, wall_s)
        spec = self.team_map.spec
        self.rec.log(
            entities.TEAM_MAP,
            rr.Transform3D(translation=[spec.x0_m, spec.y0_m, 0.0], scale=[spec.cell_m, spec.cell_m, 1.0]),
            # Above a grid world's static image, translucent so the true walls show through.
            rr.Image(self.team_map.image(), color_model="L", opacity=0.6, draw_order=-5.0),
        )
        self._map_logged_s = t_s
        self.counts.maps_logged += 1

    def log_occupancy(self, robot_id: int, tick: int, t_s: float, wall_s: float, probability: np.ndarray,
                      resolution_m: float, origin_xy: tuple[float, float]) -> None:
        """A robot's occupancy map: ``probability`` (H, W) in [0, 1] (NaN unknown), row 0 at the bottom."""
        self._at(tick, t_s, wall_s)
        p = np.asarray(probability, dtype=np.float64)
        image = np.where(np.isfinite(p), 255.0 * (1.0 - np.clip(np.nan_to_num(p), 0.0, 1.0)), 128.0)
        self.rec.log(
            entities.robot_part(robot_id, "occupancy"),
            rr.Transform3D(translation=[origin_xy[0], origin_xy[1], -0.1], scale=[resolution_m, resolution_m, 1.0]),
            rr.Image(image.astype(np.uint8), color_model="L"),
        )

    def log_frontiers(self, robot_id: int, tick: int, t_s: float, wall_s: float, points: FloatArray) -> None:
        """A robot's frontier cells or cluster centres (F, 2) [m; world]."""
        self._at(tick, t_s, wall_s)
        self.rec.log(entities.robot_part(robot_id, "frontiers"),
                     rr.Points2D(np.asarray(points).reshape(-1, 2), colors=robot_colour(robot_id), radii=[0.08]))

    def log_target(self, robot_id: int, tick: int, t_s: float, wall_s: float, xy: tuple[float, float] | None) -> None:
        """A robot's assigned target [m; world]; None clears it."""
        self._at(tick, t_s, wall_s)
        path = entities.robot_part(robot_id, "target")
        if xy is None:
            self.rec.log(path, rr.Clear(recursive=False))
            return
        self.rec.log(path, rr.Points2D([xy], colors=robot_colour(robot_id), radii=[0.25],
                                       labels=[f"target {robot_id}"]))

    def log_path(self, robot_id: int, tick: int, t_s: float, wall_s: float, waypoints: FloatArray) -> None:
        """A robot's planned path (P, 2) [m; world]."""
        self._at(tick, t_s, wall_s)
        strip = np.asarray(waypoints).reshape(-1, 2)
        self.rec.log(entities.robot_part(robot_id, "path"),
                     rr.LineStrips2D([strip], colors=robot_colour(robot_id), radii=[0.04]))

    # ---- messages -----------------------------------------------------------------------
    def on_truth(self, msg: TruthMsg, wall_s: float) -> None:
        """The sim's ground truth of one tick (a repeat of a tick already logged is skipped)."""
        if msg.tick <= self._last_truth:
            self.counts.repeats += 1
            return
        self._last_truth, self._last_t_s = msg.tick, msg.t_s
        self._advance(msg.tick, msg.t_s, wall_s)
        self.counts.truths += 1
        self._at(msg.tick, msg.t_s, wall_s)
        ids = sorted(msg.positions)
        xy = np.array([msg.positions[i] for i in ids], dtype=np.float64).reshape(-1, 2)
        self.rec.log(entities.TRUTH_POSITIONS, rr.Points2D(xy, radii=[0.06], colors=BLACK))
        self.rec.log(entities.LAMBDA2_TRUE, rr.Scalars(msg.true_lambda2))
        self.rec.log(entities.COVERAGE, rr.Scalars(msg.coverage))
        true_strips = [[msg.positions[i], msg.positions[j]] for i, j in msg.true_edges]
        self.rec.log(entities.EDGES_TRUE, rr.LineStrips2D(true_strips, colors=TRUE_EDGE, radii=[0.03]))
        if msg.tick <= self._last_flushed:
            return  # its tick's edges went out without it (telemetry ran ahead)
        slot = self._ticks.setdefault(msg.tick, _Tick())
        slot.truth, slot.wall_s = msg, wall_s
        for old in sorted(k for k in self._ticks if k <= msg.tick - TICKS_HELD):
            self._flush_tick(old)
        self._flush_complete()

    def on_state(self, st: State, wall_s: float) -> None:
        """One robot's state: pose, heading, region (back-flipped hull) and trail."""
        if st.tick <= self._last_state.get(st.robot_id, -1):
            self.counts.repeats += 1
            return
        self._last_state[st.robot_id] = st.tick
        self._poses[st.robot_id] = (st.x_m, st.y_m)
        self.counts.states += 1
        self._advance(st.tick, st.t_s, wall_s)
        self._update_target(st, wall_s)
        self._at(st.tick, st.t_s, wall_s)
        rgb = robot_colour(st.robot_id)
        xy = np.array([st.x_m, st.y_m])
        self.rec.log(entities.robot(st.robot_id),
                     rr.Points2D([xy], radii=[self.robot_radius_m], colors=rgb, labels=[str(st.robot_id)]))
        heading = 2.0 * self.robot_radius_m * np.array([math.cos(st.yaw_rad), math.sin(st.yaw_rad)])
        self.rec.log(entities.robot_part(st.robot_id, "heading"), rr.Arrows2D(origins=[xy], vectors=[heading],
                                                                                colors=rgb))
        try:
            body = st.visible_region().boundary_polygon(self.region_spacing_m)
        except (DecodeError, ValueError):
            self.counts.bad_regions += 1
            return
        c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
        world = body @ np.array([[c, s], [-s, c]]) + xy
        self.rec.log(entities.robot_part(st.robot_id, "region"),
                     rr.LineStrips2D([np.vstack((world, world[:1]))], colors=rgb, radii=[0.03]))
        trail = st.trail_points()
        if trail.shape[0] >= 2 and st.tick % TRAIL_EVERY == 0:
            self.rec.log(entities.robot_part(st.robot_id, "trail"),
                         rr.LineStrips2D([trail], colors=rgb, radii=[0.02]))

    def on_telemetry(self, tel: Telemetry, wall_s: float) -> None:
        """One robot's telemetry; held until its tick is complete."""
        # A robot's reports come in tick order: an older or equal tick is a second answer to a tick
        # (kept or logged already), whether or not the tick is still held.
        if tel.tick <= self._last_tel.get(tel.robot_id, -1):
            self.counts.repeats += 1
            return
        self._last_tel[tel.robot_id] = tel.tick
        self.counts.telemetry += 1
        if tel.tick <= self._last_flushed:
            self._log_robot_series(tel, wall_s)  # its tick's edges are out already
            return
        self._ticks.setdefault(tel.tick, _Tick(wall_s=wall_s)).tels[tel.robot_id] = tel
        if tel.tick > self._newest_tel:
            self._newest_tel = tel.tick
            # No truth (real robots, or a sim not heard): telemetry alone moves the ticks on.
            for old in sorted(k for k in self._ticks if k <= tel.tick - TELEMETRY_HELD):
                self._flush_tick(old)
        self._flush_complete()

    def on_map(self, delta: MapDelta, wall_s: float) -> None:
        """One robot's map delta into the team map (ignored without ``track_team_map``).

        The map is logged at the newest tick heard (a delta carries no sim time), at most
        once per ``MAP_EVERY_S``. Raises ValueError on a chunk that does not fit the grid.
        """
        if self.team_map is None:
            return
        self.counts.map_deltas += 1
        self.team_map.merge(delta)
        tick, t_s, _ = self._now
        if self.team_map.changed and t_s - self._map_logged_s >= MAP_EVERY_S:
            self.log_team_map(max(tick, 0), t_s, wall_s)

    def on_liveliness(self, robot_id: int, alive: bool, wall_s: float) -> None:
        """A robot's liveliness token appeared or went: a text event; a robot gone is cleared from the map."""
        self._at(max(self._last_truth, 0), self._last_t_s, wall_s)
        self.rec.log(entities.EVENTS, rr.TextLog(f"robot {robot_id} {'alive' if alive else 'gone'}",
                                                 level="INFO" if alive else "WARN"))
        (self._alive.add if alive else self._alive.discard)(robot_id)
        if not alive:
            self.rec.log(entities.robot(robot_id), rr.Clear(recursive=True))
            self._poses.pop(robot_id, None)
            self._targets.pop(robot_id, None)
            # A process that comes back under its id starts its own tick count afresh.
            self._last_state.pop(robot_id, None)
            self._last_tel.pop(robot_id, None)
            self._flush_complete()  # ticks that waited for it

    def flush(self) -> None:
        """Log every held tick and the team map's news (call at the end)."""
        for tick in sorted(self._ticks):
            self._flush_tick(tick)
        if self.team_map is not None and self.team_map.changed:
            tick, t_s, wall_s = self._now
            self.log_team_map(max(tick, 0), t_s, wall_s)

    # ---- bookkeeping ----------------------------------------------------------------------
    def _complete(self, slot: _Tick) -> bool:
        has_truth = slot.truth is not None or self._last_truth < 0
        return bool(self._alive) and has_truth and self._alive <= slot.tels.keys()

    def _flush_complete(self) -> None:
        """Log the oldest held ticks while they are complete (ticks go out in order)."""
        for tick in sorted(self._ticks):
            if not self._complete(self._ticks[tick]):
                return
            self._flush_tick(tick)

    def _advance(self, tick: int, t_s: float, wall_s: float) -> None:
        if tick > self._now[0]:
            self._now = (tick, t_s, wall_s)

    def _update_target(self, st: State, wall_s: float) -> None:
        """Log robot ``st.robot_id``'s target when its own team record's target changed (or went)."""
        try:
            own = [r for r in st.team_records() if r.robot == st.robot_id]
        except (DecodeError, ValueError):
            self.counts.bad_team_tables += 1
            return
        rec = own[0] if own else None
        xy = (float(rec.x_m), float(rec.y_m)) if rec is not None and rec.has(HAS_TARGET) else None
        if xy is not None and not (math.isfinite(xy[0]) and math.isfinite(xy[1])):
            xy = None
        old = self._targets.get(st.robot_id)
        if xy == old:
            return
        if xy is None:
            del self._targets[st.robot_id]
        else:
            self._targets[st.robot_id] = xy
        self.log_target(st.robot_id, st.tick, st.t_s, wall_s, xy)

    # ---- one complete tick ----------------------------------------------------------------
    def _log_robot_series(self, tel: Telemetry, wall_s: float) -> None:
        i = tel.robot_id
        if i not in self._styled:  # each robot's series in its map colour, named
            self._styled.add(i)
            for path in (entities.lambda2_est(i), entities.uc_norm(i), entities.un_norm(i)):
                self.rec.log(path, rr.SeriesLines(colors=robot_colour(i), names=[f"robot {i}"]), static=True)
        self._at(tel.tick, tel.t_s, wall_s)
        self.rec.log(entities.lambda2_est(tel.robot_id), rr.Scalars(tel.lambda2_est))
        self.rec.log(entities.uc_norm(tel.robot_id), rr.Scalars(tel.uc_norm))
        self.rec.log(entities.un_norm(tel.robot_id), rr.Scalars(tel.un_norm))

    def _flush_tick(self, tick: int) -> None:
        slot = self._ticks.pop(tick)
        self._last_flushed = max(self._last_flushed, tick)
        self.counts.ticks_flushed += 1
        for tel in slot.tels.values():
            self._log_robot_series(tel, slot.wall_s)
        truth = slot.truth
        if not slot.tels and truth is None:
            return
        t_s = truth.t_s if truth is not None else next(iter(slot.tels.values())).t_s
        self._at(tick, t_s, slot.wall_s)
        if slot.tels:
            lam = weighted_lambda2(slot.tels)
            if lam is not None:
                self.rec.log(entities.LAMBDA2_WEIGHTED, rr.Scalars(lam))
            leaders = sorted(i for i, t in slot.tels.items() if t.role == "leader")
            self.rec.log(entities.LEADER, rr.Scalars(leaders[0] if leaders else -1))
        # Without a sim (real robots) the edges join the robots' own state poses, and there is no
        # truth to judge them by.
        pos = truth.positions if truth is not None else dict(self._poses)
        weights = {e: w for e, w in symmetric_weights(slot.tels).items() if e[0] in pos and e[1] in pos}
        pairs = sorted(weights)
        strips = [[pos[i], pos[j]] for i, j in pairs]
        w = np.array([weights[e] for e in pairs])
        self.rec.log(entities.EDGES_WEIGHTED, rr.LineStrips2D(
            strips, colors=weight_rgb(w) if pairs else None, radii=list(0.03 + 0.07 * np.clip(w, 0.0, 1.0)),
            labels=[f"{i}-{j} A={weights[(i, j)]:.2f}" for i, j in pairs]))
        if truth is None:
            return
        true_edges = {(min(i, j), max(i, j)) for i, j in truth.true_edges}
        false = [e for e in pairs if e not in true_edges]
        self.rec.log(entities.EDGES_FALSE, rr.LineStrips2D([[pos[i], pos[j]] for i, j in false],
                                                           colors=FALSE_EDGE, radii=[0.12]))
        lost = sorted(e for e in (self._prev_true or set()) - true_edges if e[0] in pos and e[1] in pos)
        self.rec.log(entities.EDGES_LOST, rr.LineStrips2D([[pos[i], pos[j]] for i, j in lost],
                                                          colors=LOST_EDGE, radii=[0.15]))
        self._prev_true = true_edges
