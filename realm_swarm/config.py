"""Scenario configuration: strict TOML into frozen, nested dataclasses.

Unknown sections or keys are errors naming them; values are type-checked; each section
validates its own ranges. ``--set section.key=value`` overrides are parsed as TOML values
(bare words fall back to strings).
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from realm_swarm.edges import EdgeParams
from realm_swarm.faults import FaultsConfig
from realm_swarm.follow import GuardParams
from realm_swarm.goal_policy import GoalPolicyConfig
from realm_swarm.keys import check_swarm

GUARD_WALL_GAP_M = GuardParams().wall_gap_m


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the key."""


@dataclass(frozen=True)
class RunConfig:
    """Run-wide settings."""

    swarm: str = "realm"
    seed: int = 0
    dt_s: float = 0.1
    """Sim tick [s]."""
    duration_s: float = 60.0
    """Sim time to run [s]; 0 runs until stopped."""
    lockstep: bool = False
    lockstep_timeout_s: float = 2.0
    """Wall time [s] the sim waits for every live robot's answer to a tick before moving on (counted)."""
    start_timeout_s: float = 30.0
    """Wall time [s] a lockstep sim waits for all robots to come alive before it gives up."""
    stop_when_done: bool = True
    """End the run as soon as every robot reports its goals reached and held (if any were given)."""
    wait_for_team: bool = False
    """Real time too: start the clock only once every robot is alive (``realm launch`` sets it)."""
    robot_niceness: int = 5
    """``realm launch`` runs the robot processes at this niceness (0-19) above the sim's. The sim
    stands for the physical world, which takes no robot's CPU: at equal priority 16 robots on
    2 cores starved it, and its ticks ran late (measured: 92 of 200 overran, 1 at niceness 5)."""

    def __post_init__(self) -> None:
        check_swarm(self.swarm)
        _positive("run.dt_s", self.dt_s)
        if not 1e-4 <= self.dt_s <= 10.0:
            raise ConfigError(f"run.dt_s: must be in [0.0001, 10] s, got {self.dt_s}")
        _positive("run.duration_s", self.duration_s, allow_zero=True)
        _positive("run.lockstep_timeout_s", self.lockstep_timeout_s)
        _positive("run.start_timeout_s", self.start_timeout_s)
        if isinstance(self.robot_niceness, bool) or not 0 <= self.robot_niceness <= 19:
            raise ConfigError(f"run.robot_niceness: must be an integer in [0, 19], got {self.robot_niceness!r}")


@dataclass(frozen=True)
class WorldConfig:
    """Exactly one of ``builtin``, ``map`` (ROS map_server yaml) or ``file`` (polygon TOML)."""

    builtin: str = "two_room"
    map: str = ""
    file: str = ""

    def __post_init__(self) -> None:
        chosen = [k for k in ("map", "file") if getattr(self, k)]
        if len(chosen) > 1:
            raise ConfigError("world: give only one of world.map and world.file")


@dataclass(frozen=True)
class RobotsConfig:
    """The team."""

    count: int = 4
    radius_m: float = 0.3
    u_max_mps: float = 1.0
    """Speed limit U_max [m/s]."""
    starts: list[list[float]] = field(default_factory=list)
    """Explicit starts [[x, y], ...] [m; world]; empty = place automatically."""
    start_anchor: list[float] = field(default_factory=list)
    """Where auto-placed starts cluster [x, y] [m]; empty = the world's default."""
    start_spacing_m: float = 1.2

    def __post_init__(self) -> None:
        if not 1 <= self.count <= 256:
            raise ConfigError(f"robots.count: must be in [1, 256], got {self.count}")
        _positive("robots.radius_m", self.radius_m)
        _positive("robots.u_max_mps", self.u_max_mps)
        _positive("robots.start_spacing_m", self.start_spacing_m)
        if self.starts and (len(self.starts) != self.count or any(len(s) != 2 for s in self.starts)):
            raise ConfigError(f"robots.starts: expected {self.count} [x, y] pairs, got {self.starts!r}")
        if self.start_anchor and len(self.start_anchor) != 2:
            raise ConfigError("robots.start_anchor: expected [x, y]")


@dataclass(frozen=True)
class LidarConfig:
    """Simulated planar lidar."""

    beams: int = 360
    max_range_m: float = 10.0
    noise_std_m: float = 0.0

    def __post_init__(self) -> None:
        if not 8 <= self.beams <= 8192:
            raise ConfigError(f"lidar.beams: must be in [8, 8192], got {self.beams}")
        if not 1e-3 <= self.max_range_m <= 1e4:
            raise ConfigError(f"lidar.max_range_m: must be in [0.001, 10000] m, got {self.max_range_m}")
        _positive("lidar.noise_std_m", self.noise_std_m, allow_zero=True)


@dataclass(frozen=True)
class LinkOverride:
    """Loss, delay and delay jitter for one pair of robots."""

    a: int
    b: int
    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0


@dataclass(frozen=True)
class RadioConfig:
    """Which pairs can talk: ``range``, ``range+los`` or ``none`` (every pair linked)."""

    model: Literal["range", "range+los", "none"] = "range+los"
    comm_range_m: float = 14.0
    """Radio range [m]; the default matches ``edges.comm_max_m`` (alpha reaches 0 there)."""
    loss: float = 0.0
    """Default per-message loss probability on a link."""
    delay_s: float = 0.0
    """Default added delay per link [s, wall]."""
    filter: bool = True
    """Agents drop messages from peers the sim says are unlinked (simulation only)."""
    link: list[LinkOverride] = field(default_factory=list)
    jitter_s: float = 0.0
    """Default delay jitter per link [s]: each message's delay is uniform in delay_s +/- jitter_s (>= 0)."""

    def __post_init__(self) -> None:
        _positive("radio.comm_range_m", self.comm_range_m)
        losses = [("radio.loss", self.loss)] + [(f"radio.link[{k}].loss", o.loss) for k, o in enumerate(self.link)]
        for name, value in losses:
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{name}: must be in [0, 1], got {value}")
        delays = [("radio.delay_s", self.delay_s), ("radio.jitter_s", self.jitter_s)]
        delays += [(f"radio.link[{k}].delay_s", o.delay_s) for k, o in enumerate(self.link)]
        delays += [(f"radio.link[{k}].jitter_s", o.jitter_s) for k, o in enumerate(self.link)]
        for name, value in delays:
            if not 0.0 <= value <= 60.0:  # the Links decoder accepts delays in [0, 60] s
                raise ConfigError(f"{name}: must be in [0, 60] s, got {value}")


@dataclass(frozen=True)
class CoverageConfig:
    """Coverage grid."""

    cell_m: float = 0.2

    def __post_init__(self) -> None:
        _positive("coverage.cell_m", self.cell_m)


@dataclass(frozen=True)
class ZenohConfig:
    """How each process opens its Zenoh session."""

    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    multicast_scouting: bool = True
    lease_ms: int = 1000
    """Link lease [ms]: a frozen peer is noticed after about this long (Zenoh's default is 10000)."""
    config_file: str = ""
    """A Zenoh JSON5 config file applied first (TLS, access control); ``mode``, the endpoints,
    ``multicast_scouting``, ``lease_ms`` and ``shared_memory`` here override it."""
    launch_topology: Literal["star", "mesh"] = "star"
    """How ``realm launch`` wires its processes on loopback when the config names no endpoints:
    ``star`` (each robot a Zenoh client of the sim, which routes: 17 links for 16 robots, about
    12% less CPU than a mesh at 16 robots here) or ``mesh`` (every process a peer of every other)."""
    secure_dir: str = ""
    """Credentials directory from ``realm certs`` (TLS certificates, user/password): each process
    authenticates as its own identity (needs a secured ``config_file``; see docs/security.md)."""
    identity: str = ""
    """Identity in ``secure_dir`` to authenticate as; empty: the process's role (sim, robot-<id>, operator)."""
    join_timeout_s: float = 20.0
    """A robot that has heard neither the sim nor a teammate this long [s, wall] after start-up
    stops with exit code 3 (isolated: e.g. its authentication failed); 0 = wait forever."""
    shared_memory: bool = False
    """Zenoh's shared-memory transport (``transport/shared_memory/enabled``; on by default in
    zenoh 1.x, where puts above 3 KB go through a 16 MB pool between processes on one host). Off
    here: our messages are a few KB, and each process set its pool up (mlock and page faults
    in its receive thread, seen with ``perf``) 0.5-1 s after its first large message. With 16
    robots that happened in all of them at once: their receive threads took 2.1-2.3 of the 2
    cores for 0.2 s, and ticks 4-11 of every real-time run were missed (0.0-0.1 core without).
    16 robots, pipelined, real time, 30 s, missed ticks of 300 in alternating runs, on / off:
    8 / 2, 8 / 93 (the VM slowed down in that run: 0.083 core per robot), 11 / 9, 53 / 5."""

    def __post_init__(self) -> None:
        if not 100 <= self.lease_ms <= 600_000:
            raise ConfigError(f"zenoh.lease_ms: must be in [100, 600000], got {self.lease_ms}")
        _positive("zenoh.join_timeout_s", self.join_timeout_s, allow_zero=True)
        if self.secure_dir and not self.config_file:
            raise ConfigError("zenoh.secure_dir needs zenoh.config_file (e.g. configs/zenoh/secure.json5)")
        if self.secure_dir and self.multicast_scouting:
            # A peer connects to whatever it discovers, and the accepting side asks for no password.
            raise ConfigError("zenoh.secure_dir needs zenoh.multicast_scouting = false (a peer found by "
                              "multicast would be connected to without giving a password)")
        if self.launch_topology not in ("star", "mesh"):
            raise ConfigError(f"zenoh.launch_topology: must be 'star' or 'mesh', got {self.launch_topology!r}")


@dataclass(frozen=True)
class GoalEntry:
    """One goal of the scenario's sequence for robot ``robot``."""

    robot: int
    x: float
    y: float
    hold_s: float = 0.0


@dataclass(frozen=True)
class AgentConfig:
    """The robot process: region, controller and estimator settings."""

    flip_radius_m: float = 150.0
    """Absolute flip radius r of the visible region [m]; must exceed lidar.max_range_m."""
    stale_s: float = 1.0
    """A neighbour state older than this [s, sim time] is not used."""
    k_c: float = 1.0
    """Gain on the connectivity velocity."""
    k_n: float = 0.3
    """Navigation gain of a follower."""
    k_n_leader: float = 1.0
    """Navigation gain of the leader (the robot nearest its goal)."""
    nav_speed_mps: float = 0.5
    """Bound on the navigation velocity before gains [m/s]."""
    lambda2_min: float = 0.05
    goal_tolerance_m: float = 0.3
    est_rounds: int = 0
    """Estimator rounds per control tick in the ``sync`` exchange; 0 = one flooding period per tick
    (team size rounds) in real time, three in lockstep (no deadline there)."""
    exchange: str = "auto"
    """How neighbours' data meets each tick: ``sync`` (wait for every linked neighbour's state of
    this tick, then ``est_rounds`` estimator exchanges: exact, one tick is several round trips),
    ``pipelined`` (no waits: use each neighbour's state of the previous tick, whose estimator
    variables ride along; one round per tick, one message per robot per tick, but lambda2 comes
    a flooding period, n ticks, late) or ``auto`` (sync in lockstep and for real-time teams of up
    to ``sync_max_team``, pipelined for larger real-time teams)."""
    sync_max_team: int = 8
    """``auto`` exchange: the largest real-time team that runs sync (n + 1 exchanges per tick fit
    in a 10 Hz period for 8 robot processes on 2 cores, not for 16: measured)."""
    peer_wait_s: float = 0.02
    """Pipelined exchange: longest wait [s, wall] for a linked neighbour's previous-tick state."""
    controller: str = "realm"
    """``realm`` (trail-following followers, a step guard on the tree edges to the leader, plus
    k_c u_c), ``paper`` (the printed method: k_c u_c + k_n u_n with role-based k_n) or ``free``
    (no line of sight kept: every robot to its own goal, avoiding walls and teammates; the
    reference for the same task without the LoS constraint)."""
    standoff_m: float = 0.7
    """realm: a follower steers to its parent's trail no closer than this to the parent [m]."""
    follow_speed_mps: float = 0.8
    """realm: a follower's speed toward its trail point [m/s] (above nav_speed_mps: it catches up)."""
    start_wait_s: float = 5.0
    """realm: sim time [s] after which a robot with a route to the leader starts even if its
    estimate was never trusted (u_c stays off until it is)."""
    los_gate: bool = True
    """An edge needs, besides beta_ij > 0, no own scan return within 0.1 m of the segment to the
    neighbour (removes the visible region's false positives at corners)."""
    uc_max_mps: float = 0.3
    """realm: bound on |k_c u_c| [m/s]: the connectivity velocity nudges, the guard keeps the edges."""
    guard: bool = True
    """realm: the step guard on the tree edges (off only for the ablation)."""
    follow: bool = True
    """realm: followers steer along their parent's trail (off: only k_c u_c moves them; ablation)."""
    stall_s: float = 5.0
    """A leader whose path cost has not fallen by ``stall_m`` in this long [s] is stalled: it gives up
    an exploration target, or stands down as leader this long for an operator's goal."""
    stall_m: float = 0.3
    goals: list[GoalEntry] = field(default_factory=list)
    """Goal sequence of the scenario (``[[agent.goals]]`` tables), queued in order per robot."""

    def __post_init__(self) -> None:
        for name in ("flip_radius_m", "stale_s", "k_n", "k_n_leader", "nav_speed_mps", "goal_tolerance_m"):
            _positive(f"agent.{name}", getattr(self, name))
        _positive("agent.k_c", self.k_c, allow_zero=True)
        _positive("agent.lambda2_min", self.lambda2_min, allow_zero=True)
        if self.controller not in ("realm", "paper", "free"):
            raise ConfigError(f"agent.controller: must be 'realm', 'paper' or 'free', got {self.controller!r}")
        _positive("agent.standoff_m", self.standoff_m)
        _positive("agent.follow_speed_mps", self.follow_speed_mps)
        _positive("agent.uc_max_mps", self.uc_max_mps, allow_zero=True)
        _positive("agent.start_wait_s", self.start_wait_s, allow_zero=True)
        if self.exchange not in ("auto", "sync", "pipelined"):
            raise ConfigError(f"agent.exchange: must be 'auto', 'sync' or 'pipelined', got {self.exchange!r}")
        _positive("agent.peer_wait_s", self.peer_wait_s, allow_zero=True)
        if not 0 <= self.est_rounds <= 10_000:
            raise ConfigError(f"agent.est_rounds: must be in [0, 10000], got {self.est_rounds}")
        for k, g in enumerate(self.goals):
            if g.robot < 0 or g.hold_s < 0:
                raise ConfigError(f"agent.goals[{k}]: robot must be >= 0 and hold_s >= 0")


@dataclass(frozen=True)
class MappingConfig:
    """Each robot's occupancy map and how it is shared with the one-hop neighbours."""

    enabled: bool = True
    cell_m: float = 0.2
    """Map cell size [m]."""
    share_every_ticks: int = 5
    """A map delta goes to the neighbours every this many ticks (own news first, then relays)."""
    max_chunks: int = 64
    """At most this many 16 x 16 chunks per delta (the rest wait for the next one)."""

    def __post_init__(self) -> None:
        _positive("mapping.cell_m", self.cell_m)
        if not 0.02 <= self.cell_m <= 2.0:
            raise ConfigError(f"mapping.cell_m: must be in [0.02, 2] m, got {self.cell_m}")
        if not 1 <= self.share_every_ticks <= 1000:
            raise ConfigError(f"mapping.share_every_ticks: must be in [1, 1000], got {self.share_every_ticks}")
        if not 1 <= self.max_chunks <= 4096:
            raise ConfigError(f"mapping.max_chunks: must be in [1, 4096], got {self.max_chunks}")


@dataclass(frozen=True)
class PlannerConfig:
    """Path planning on the robot's own map (unknown space attemptable)."""

    enabled: bool = True
    """Off: a goal is steered to in a straight line (walls only slid along)."""
    replan_every_ticks: int = 10
    lookahead_m: float = 6.0
    """The waypoint is the farthest path point within this path length that is in straight reach."""
    clearance_m: float = 0.1
    """Gap kept to obstacles beyond the robot radius [m]."""
    end_clearance_m: float = -1.0
    """Exploration: the gap kept once no frontier is reachable with ``clearance_m`` (-1: off; at
    most ``clearance_m``). The robot then tries the narrower passages before it calls its
    exploration done, each frontier once for the whole team; the step guard still keeps its wall
    gap to every scan return. On in ``configs/explore_willow.toml`` (4 of 5 seeds past 95 %)."""
    last_clearance_m: float = -1.0
    """Exploration: a last stage, once no frontier is left with ``end_clearance_m`` either (-1: off;
    at most ``end_clearance_m``): the map is read again with this clearance and the own scan
    returns with ``last_scan_gap_m``, and each frontier that opens is tried once by the team. A
    stage of its own, not a smaller end clearance: tried straight away, 0 m took Willow seed 4 to
    94.26 % against 94.99 % (likely, not traced: shortcuts the guard does not pass, and frontiers
    given up for good that 0.05 m reached the long way round)."""
    last_scan_gap_m: float = -1.0
    """The gap to the own latest scan returns below which a cell is blocked in the last stage (-1:
    the step guard's wall gap, 0.08 m; else at most that). A cell is blocked when its centre is that
    close; with 0.2 m cells a 0.75 m doorway whose cell centres all lie 0.25 m from a jamb reads
    shut, though a robot of 0.2 m radius keeps the guard's gap over 0.14 m of it (the Willow map's room at
    (44.7, 3.4) m). The step guard keeps its own wall gap either way."""
    subcell_obstacles: bool = False
    """Measure the blocked band from where the own returns lie in each occupied cell (their mean),
    not from the cell's centre (with 0.2 m cells a passage reads up to a cell wider or narrower
    than it is). Cells only teammates saw keep their centre (map deltas carry log-odds only).
    Off by default: on the Willow map one robot alone covered 94.73 % with it against 94.29 %,
    but a team of 4 was slower (82 % against 91 % at 1000 s, seed 1)."""
    unknown_cost: float = 1.0
    """Cost factor of unknown cells (1: as free)."""
    unreachable_after: int = 3
    """A goal is dropped (reported unreachable) after this many replans in a row find no path."""
    scan_memory_s: float = 0.0
    """Cells the robot's own scan returns have blocked (too near a return for its disc) stay blocked
    this long [s, sim] after the last scan that blocked them (0: the latest scan only). With the
    latest scan only, a 0.7 m gap reopened as soon as the robot backed away from it, and its plan
    flipped between the gap and the long way round every few ticks (measured, Willow map). Off by
    default: with 60 s and ``explore.leader_commits``, Willow seed 1 reached 37.6 % instead of 32 %
    by 540 s (still stuck), the office took 539 / 713 s instead of 852 / 588 s (seeds 1, 2), and the
    house ended at 95.9 % instead of 96.5 %: not yet a measured gain."""

    def __post_init__(self) -> None:
        _positive("planner.scan_memory_s", self.scan_memory_s, allow_zero=True)
        if not 1 <= self.replan_every_ticks <= 1000:
            raise ConfigError(f"planner.replan_every_ticks: must be in [1, 1000], got {self.replan_every_ticks}")
        _positive("planner.lookahead_m", self.lookahead_m)
        _positive("planner.clearance_m", self.clearance_m, allow_zero=True)
        if self.end_clearance_m != -1.0 and not 0.0 <= self.end_clearance_m <= self.clearance_m:
            raise ConfigError(f"planner.end_clearance_m: must be -1 (off) or in [0, planner.clearance_m = "
                              f"{self.clearance_m}], got {self.end_clearance_m}")
        if self.last_clearance_m != -1.0 and not (self.end_clearance_m != -1.0
                                                  and 0.0 <= self.last_clearance_m <= self.end_clearance_m):
            raise ConfigError(f"planner.last_clearance_m: must be -1 (off) or in [0, planner.end_clearance_m = "
                              f"{self.end_clearance_m}] with the end clearance on, got {self.last_clearance_m}")
        if self.last_scan_gap_m != -1.0 and not 0.0 <= self.last_scan_gap_m <= GUARD_WALL_GAP_M:
            raise ConfigError(f"planner.last_scan_gap_m: must be -1 (the guard's) or in [0, {GUARD_WALL_GAP_M}] "
                              f"(the step guard's wall gap), got {self.last_scan_gap_m}")
        if not 1.0 <= self.unknown_cost <= 100.0:
            raise ConfigError(f"planner.unknown_cost: must be in [1, 100], got {self.unknown_cost}")
        if not 1 <= self.unreachable_after <= 1000:
            raise ConfigError(f"planner.unreachable_after: must be in [1, 1000], got {self.unreachable_after}")


@dataclass(frozen=True)
class ExploreConfig:
    """Frontier exploration: each robot picks a frontier target; the nearest-to-its-target leads."""

    enabled: bool = False
    hold_s: float = 0.0
    """A reached frontier target is held this long [s]."""
    leader_outranks: bool = True
    """With the ``realm`` controller the leader's pick outranks every bid (``frontier.choose``'s
    ``leader``): its followers trail it, so a follower's cheaper bid only kept the leader off the
    frontier nearest it. Measured, 4 robots, 5 seeds: office done at 559 s instead of 663 s, house
    96 s instead of 139 s; but on the Willow map 2 of 5 seeds finished in 1800 s instead of 5 of
    5, and 8 robots on the office (one run, ``make bench``) reached 95 % at 624 s instead of 387 s."""
    leader_commits: bool = False
    """The leader keeps its frontier target while it is still a frontier, whatever the others bid
    (``frontier.choose``'s ``committed``). In the Willow map's clutter the leader re-picked among
    similar frontiers nearly every replan (measured). Off by default: see ``planner.scan_memory_s``."""
    min_frontier_cells: int = 4
    """Frontier clusters smaller than this are ignored."""
    min_gain_cells: int = 24
    """...and so are clusters with fewer unknown cells than this in a 9 x 9 window round any of their
    cells (slivers behind wall corners that no pose sees into)."""
    min_depth_m: float = 0.5
    """...and so are clusters whose unknown space in that window lies nowhere farther than this
    [m] from a known cell (the inside of a shelf, whose faces grazing beams read as free)."""
    separation_m: float = 3.0
    """A target this close to another robot's cheaper pick is taken."""
    gain_per_m: float = 0.5
    """Utility per metre of frontier (up to ``gain_cap_m``) against metres of path."""
    gain_cap_m: float = 10.0
    retry_after_s: float = 45.0
    """A frontier given up after a stall may be picked again after this long [s]."""
    switch_back_s: float = 30.0
    """A robot that switched from one frontier target to another does not switch back to the one
    it left for this long [s] while other targets remain (0: off). On the maze map a leader's plan
    to its target went through a wall piece that its scan saw only while no teammate stood in the
    way: its pick flipped between two frontiers every replan, it went back and forth, stalled
    and gave the frontier up, 18 give-ups of the same two frontiers in one run (measured)."""
    done_after_s: float = 3.0
    """A robot reports exploration done after its map shows no reachable frontier this long [s]."""
    vanished_retry_s: float = 45.0
    """A target that stops being reachable on the robot's own map while the robot is more than 1 m
    from it, with no other reachable frontier left, is not picked again by that robot for this long
    [s] (0: off). On the AWS house at 2 m/s four robots took such a frontier in turns for 200 s:
    each leader's own scans shut the way to it (the planner blocks cells near the own returns)
    while a teammate's map still showed it open, and every hand-over restarted the stall clock
    (measured). The office, forest and depot (seed 1, at 2 and 0.5 m/s), the maze (seeds 1-2), the
    large world (seed 1) and Willow (seeds 1-2) gave the same results with it as without (README)."""

    def __post_init__(self) -> None:
        _positive("explore.hold_s", self.hold_s, allow_zero=True)
        if not 1 <= self.min_frontier_cells <= 10000:
            raise ConfigError(f"explore.min_frontier_cells: must be in [1, 10000], got {self.min_frontier_cells}")
        if not 0 <= self.min_gain_cells <= 81:
            raise ConfigError(f"explore.min_gain_cells: must be in [0, 81], got {self.min_gain_cells}")
        _positive("explore.min_depth_m", self.min_depth_m, allow_zero=True)
        _positive("explore.separation_m", self.separation_m, allow_zero=True)
        _positive("explore.gain_per_m", self.gain_per_m, allow_zero=True)
        _positive("explore.gain_cap_m", self.gain_cap_m)
        _positive("explore.done_after_s", self.done_after_s, allow_zero=True)
        _positive("explore.retry_after_s", self.retry_after_s, allow_zero=True)
        _positive("explore.switch_back_s", self.switch_back_s, allow_zero=True)
        _positive("explore.vanished_retry_s", self.vanished_retry_s, allow_zero=True)


@dataclass(frozen=True)
class MavlinkConfig:
    """MAVLink vehicles: the adapter (``realm agent --vehicle mavlink:URL``) and the simulated fleet.

    The fleet is ``realm sim --mavlink BASE_PORT``; keys starting ``sim_`` are its settings.
    """

    heartbeat_wait_s: float = 10.0
    """Adapter: wall time [s] to wait for the vehicle's first HEARTBEAT before giving up."""
    link_timeout_s: float = 3.0
    """Adapter: no HEARTBEAT for this long [s, wall] = link lost: hold, report, wait for it to return."""
    setpoint_rate_hz: float = 20.0
    """Adapter: velocity setpoints per second [Hz, wall], whatever the agent's tick (PX4 offboard needs >= 2)."""
    telemetry_timeout_s: float = 1.5
    """Adapter: hold when no new pose telemetry has come for this long [s, wall] (a lockstep sim waiting
    longer than this for a slow robot shows up as a hold that is never flown: the sim applies the
    setpoint stamped for the tick, which came first)."""
    stall_s: float = 0.5
    """Adapter: hold when the last command answers vehicle telemetry older than this [s, vehicle time]."""
    telemetry_interval_s: float = 0.1
    """Adapter: interval asked for LOCAL_POSITION_NED, ATTITUDE, OBSTACLE_DISTANCE (SET_MESSAGE_INTERVAL) [s]."""
    set_mode: bool = True
    """Adapter: switch the vehicle to GUIDED (ArduPilot) or OFFBOARD (PX4) before commanding it."""
    arm: bool = True
    """Adapter: arm the vehicle (after the mode switch)."""
    takeoff_alt_m: float = 0.0
    """Adapter: take off to this height [m] after arming (0: no takeoff, e.g. a rover or a planar robot)."""
    yaw_rate: bool = False
    """Adapter: send the agent's yaw rate (type mask uses yaw_rate); off: heading is left alone."""
    tick_clock: Literal["vehicle", "wall"] = "vehicle"
    """Adapter: where control ticks come from: ``vehicle`` (LOCAL_POSITION_NED.time_boot_ms / dt: the
    simulated fleet's time_boot_ms is sim time, so ticks match the sim's, lockstep too) or ``wall``
    (Unix time / dt: a team of real vehicles booted at different times, clocks NTP-synchronised)."""
    origins: list[list[float]] = field(default_factory=list)
    """Adapter: per robot id, where its vehicle's local NED origin lies [[x, y], ...] [m; world]
    (north = world +y); empty = every origin at the world origin (the simulated fleet)."""
    source_system: int = 255
    """Adapter: MAVLink system id the adapter sends as (component 191, onboard computer)."""
    target_system: int = 0
    """Adapter: the vehicle's system id; 0 = the first autopilot heard (one vehicle per connection)."""
    sim_autopilot: Literal["ardupilot", "px4"] = "ardupilot"
    """Simulated fleet: ArduPilot-copter (GUIDED, custom_mode 4) or PX4 (OFFBOARD) semantics."""
    sim_setpoint_timeout_s: float = 1.0
    """Simulated fleet: no setpoint for this long [s, wall] -> the vehicle stops (zero velocity)."""
    sim_obstacle_increment_deg: float = 1.0
    """Simulated fleet: OBSTACLE_DISTANCE sector width [deg]; 1 sends a 360-beam scan as five 72-sector
    messages, 5 sends one message."""
    sim_home_lat_deg: float = 47.397742
    sim_home_lon_deg: float = 8.545594
    """Simulated fleet: geodetic position of the world origin (GLOBAL_POSITION_INT, HOME_POSITION)."""

    def __post_init__(self) -> None:
        for name in ("heartbeat_wait_s", "link_timeout_s", "telemetry_timeout_s", "stall_s", "telemetry_interval_s",
                     "sim_setpoint_timeout_s", "sim_obstacle_increment_deg"):
            _positive(f"mavlink.{name}", getattr(self, name))
        if not 10.0 <= self.setpoint_rate_hz <= 200.0:
            raise ConfigError(f"mavlink.setpoint_rate_hz: must be in [10, 200] Hz, got {self.setpoint_rate_hz}")
        _positive("mavlink.takeoff_alt_m", self.takeoff_alt_m, allow_zero=True)
        if self.tick_clock not in ("vehicle", "wall"):
            raise ConfigError(f"mavlink.tick_clock: must be 'vehicle' or 'wall', got {self.tick_clock!r}")
        if self.sim_autopilot not in ("ardupilot", "px4"):
            raise ConfigError(f"mavlink.sim_autopilot: must be 'ardupilot' or 'px4', got {self.sim_autopilot!r}")
        if any(len(o) != 2 for o in self.origins):
            raise ConfigError("mavlink.origins: expected [x, y] pairs")
        if not 1 <= self.source_system <= 255:
            raise ConfigError(f"mavlink.source_system: must be in [1, 255], got {self.source_system}")
        if not 0 <= self.target_system <= 255:
            raise ConfigError(f"mavlink.target_system: must be in [0, 255], got {self.target_system}")
        sectors = 360.0 / self.sim_obstacle_increment_deg
        if abs(sectors - round(sectors)) > 1e-9 or not 8 <= round(sectors) <= 3600:
            raise ConfigError(f"mavlink.sim_obstacle_increment_deg: must divide 360 into 8..3600 sectors, "
                              f"got {self.sim_obstacle_increment_deg}")
        if not (-90 <= self.sim_home_lat_deg <= 90 and -180 <= self.sim_home_lon_deg <= 180):
            raise ConfigError("mavlink.sim_home_lat_deg/sim_home_lon_deg: not a position on Earth")

    def origin(self, robot_id: int) -> tuple[float, float]:
        """Robot ``robot_id``'s local NED origin [m; world]."""
        if not self.origins:
            return (0.0, 0.0)
        x, y = self.origins[robot_id]
        return (float(x), float(y))


@dataclass(frozen=True)
class Config:
    """A whole scenario."""

    run: RunConfig = field(default_factory=RunConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    robots: RobotsConfig = field(default_factory=RobotsConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    radio: RadioConfig = field(default_factory=RadioConfig)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    edges: EdgeParams = field(default_factory=EdgeParams)
    agent: AgentConfig = field(default_factory=AgentConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    goal_policy: GoalPolicyConfig = field(default_factory=GoalPolicyConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)

    def __post_init__(self) -> None:
        self.faults.check_team(self.robots.count)
        if self.explore.enabled and not (self.mapping.enabled and self.planner.enabled):
            raise ConfigError("explore.enabled needs mapping.enabled and planner.enabled")
        if self.planner.enabled and not self.mapping.enabled:
            raise ConfigError("planner.enabled needs mapping.enabled (it plans on the robot's map)")
        if self.mavlink.origins and len(self.mavlink.origins) != self.robots.count:
            raise ConfigError(f"mavlink.origins: expected {self.robots.count} [x, y] pairs (one per robot), "
                              f"got {len(self.mavlink.origins)}")
        for k, g in enumerate(self.agent.goals):
            if g.robot >= self.robots.count:
                raise ConfigError(f"agent.goals[{k}]: robot {g.robot} is not in the team of {self.robots.count}")
            refused = self.goal_policy.refusal(g.x, g.y, remote=False)
            if refused:
                raise ConfigError(f"agent.goals[{k}]: {refused}")
        if self.agent.flip_radius_m <= self.lidar.max_range_m:
            raise ConfigError(
                f"agent.flip_radius_m ({self.agent.flip_radius_m}) must exceed "
                f"lidar.max_range_m ({self.lidar.max_range_m})"
            )


def _positive(name: str, value: float, allow_zero: bool = False) -> None:
    if not (value > 0 or (allow_zero and value == 0)) or value != value or value in (float("inf"),):
        raise ConfigError(f"{name}: must be {'>= 0' if allow_zero else '> 0'} and finite, got {value}")


def read_toml_file(path: Path, what: str, error: type[ValueError]) -> dict[str, Any]:
    """Parse TOML file ``path``; ``error`` names the file and whether it was unreadable or not TOML."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Load ``path`` (or the defaults) and apply ``section.key=value`` overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        data = read_toml_file(path, "config", ConfigError)
    for item in overrides:
        _apply_override(data, item)
    where = str(path) if path is not None else "config"
    try:
        return build(Config, data, "")
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except ValueError as exc:  # section validators from the math core
        raise ConfigError(f"{where}: {exc}") from None


def _apply_override(data: dict[str, Any], item: str) -> None:
    """``section.key=value`` sets; ``section.key+=[...]`` appends to a list (e.g. ``faults.signal``)."""
    key, sep, text = item.partition("=")
    append = key.endswith("+")
    key = key[:-1] if append else key
    parts = key.strip().split(".")
    if not sep or len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"x = {text}")["x"]
    except tomllib.TOMLDecodeError:
        value = text
    section = data.setdefault(parts[0], {})
    if not isinstance(section, dict):
        raise ConfigError(f"--set {item!r}: {parts[0]} is not a section")
    if append:
        old = section.get(parts[1], [])
        if not isinstance(value, list) or not isinstance(old, list):
            raise ConfigError(f"--set {item!r}: += appends a list to a list")
        value = old + value
    section[parts[1]] = value


T = typing.TypeVar("T")


def build(cls: type[T], data: Any, where: str) -> T:
    """Build dataclass ``cls`` from a TOML table, rejecting unknown keys and wrong types."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'config'}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"unknown key(s) {', '.join(_join(where, k) for k in unknown)}; allowed: {sorted(fields)}")
    kwargs = {name: _coerce(hints[name], value, _join(where, name)) for name, value in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return build(tp, value, where)  # type: ignore[arg-type]
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{where}: must be one of {list(get_args(tp))}, got {value!r}")
        return value
    if origin is list:
        (inner,) = get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return [_coerce(inner, v, f"{where}[{k}]") for k, v in enumerate(value)]
    if origin in (typing.Union, types.UnionType):
        for option in get_args(tp):
            try:
                return _coerce(option, value, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: {value!r} does not match {tp}")
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        try:
            x = float(value)
        except OverflowError:
            raise ConfigError(f"{where}: {value!r} is too large") from None
        if x != x or x in (float("inf"), float("-inf")):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return x
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported config type {tp}")


def to_toml(cfg: Any) -> str:
    """The resolved config as TOML text (for the run directory)."""
    lines: list[str] = []
    for f in dataclasses.fields(cfg):
        section = getattr(cfg, f.name)
        lines.append(f"[{f.name}]")
        tables: list[tuple[str, list[Any]]] = []
        for g in dataclasses.fields(section):
            value = getattr(section, g.name)
            if isinstance(value, list) and value and dataclasses.is_dataclass(value[0]):
                tables.append((g.name, value))
                continue
            lines.append(f"{g.name} = {_toml_value(value)}")
        for name, items in tables:
            for item in items:
                lines.append(f"[[{f.name}.{name}]]")
                lines += [f"{h.name} = {_toml_value(getattr(item, h.name))}" for h in dataclasses.fields(item)]
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        text = value.replace("\\", "\\\\").replace('"', '\\"')
        return '"' + "".join(f"\\u{ord(c):04x}" if c < " " or c == "\x7f" else c for c in text) + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")
