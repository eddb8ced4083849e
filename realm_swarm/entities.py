"""Every rerun entity path the project logs, built in one place (the sibling of ``keys``).

Layout: ``world/...`` is the 2D map view [m; world frame]; ``plots/...`` are time series;
``robots/<id>/...`` under ``world`` holds one robot's pose, region, target and (hooks for
data the robots do not send yet) its own map, frontiers and planned path.
"""

from __future__ import annotations

WORLD = "world"
"""Root of the map view; carries the y-flip transform so +y points up on screen."""
WORLD_MAP = "world/map"
"""Static obstacles: line strips (polygon worlds) or an image (grid worlds)."""
TRUTH_POSITIONS = "world/truth/positions"
TEAM_MAP = "world/team_map"
"""The team's fused occupancy map as the robots share it (image: free, occupied, unknown)."""
EDGES_WEIGHTED = "world/edges/weighted"
"""The agents' edges, coloured by A_ij (symmetrised from both ends' telemetry rows)."""
EDGES_TRUE = "world/edges/true"
"""The true graph (comm range and true LoS)."""
EDGES_FALSE = "world/edges/false"
"""Agent edges (A_ij > 0) that the true graph does not have."""
EDGES_LOST = "world/edges/lost"
"""True edges of the previous tick that are gone (LoS or range just broke)."""
PLOTS = "plots"
LAMBDA2 = "plots/lambda2"
LAMBDA2_TRUE = "plots/lambda2/true"
LAMBDA2_WEIGHTED = "plots/lambda2/weighted"
LEADER = "plots/leader"
COVERAGE = "plots/coverage"
EVENTS = "events"
"""Text log: robots coming alive and going (liveliness)."""


def robot(robot_id: int) -> str:
    """``world/robots/<id>``: the robot's position, radius and id label."""
    return f"world/robots/{int(robot_id)}"


def robot_part(robot_id: int, part: str) -> str:
    """``world/robots/<id>/<part>``, ``part`` one of ``ROBOT_PARTS``."""
    if part not in ROBOT_PARTS:
        raise ValueError(f"robot entity part {part!r}: expected one of {ROBOT_PARTS}")
    return f"{robot(robot_id)}/{part}"


ROBOT_PARTS: tuple[str, ...] = ("heading", "region", "trail", "occupancy", "frontiers", "target", "path")
"""``heading`` (arrow), ``region`` (back-flipped hull, line strip), ``trail``; the exploration
hooks ``occupancy`` (image), ``frontiers`` (points), ``target`` (point), ``path`` (line strip)."""


def lambda2_est(robot_id: int) -> str:
    """Robot ``robot_id``'s lambda2 estimate."""
    return f"{LAMBDA2}/est/{int(robot_id)}"


def uc_norm(robot_id: int) -> str:
    """|u_c| [m/s] of one robot."""
    return f"{PLOTS}/uc/{int(robot_id)}"


def un_norm(robot_id: int) -> str:
    """|u_n| [m/s] of one robot."""
    return f"{PLOTS}/un/{int(robot_id)}"
