"""Every Zenoh key expression the project uses, built and parsed in one place.

rerun entity paths are built by the sibling module ``realm_swarm.entities``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

RobotTopic = Literal["scan", "odom", "cmd_vel", "state", "est", "goal", "telemetry", "map"]
SimTopic = Literal["truth", "links", "clock"]
ROBOT_TOPICS: tuple[str, ...] = ("scan", "odom", "cmd_vel", "state", "est", "goal", "telemetry", "map")
SIM_TOPICS: tuple[str, ...] = ("truth", "links", "clock")

_SWARM = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_ID = re.compile(r"0|[1-9][0-9]{0,5}")


def check_swarm(swarm: str) -> str:
    """Return ``swarm`` if it is a valid swarm name (letters, digits, '_', '-'), else raise ValueError."""
    if not isinstance(swarm, str) or not _SWARM.fullmatch(swarm):
        raise ValueError(f"swarm name {swarm!r}: use 1-64 letters, digits, '_' or '-'")
    return swarm


def robot(swarm: str, robot_id: int, topic: RobotTopic) -> str:
    """``realm/<swarm>/robot/<id>/<topic>``."""
    return f"realm/{check_swarm(swarm)}/robot/{int(robot_id)}/{topic}"


def robots_all(swarm: str, topic: RobotTopic) -> str:
    """Wildcard over every robot's ``topic``."""
    return f"realm/{check_swarm(swarm)}/robot/*/{topic}"


def sim(swarm: str, topic: SimTopic) -> str:
    """``realm/<swarm>/sim/<topic>``."""
    return f"realm/{check_swarm(swarm)}/sim/{topic}"


def alive(swarm: str, robot_id: int) -> str:
    """Liveliness token of one robot."""
    return f"realm/{check_swarm(swarm)}/alive/{int(robot_id)}"


def alive_all(swarm: str) -> str:
    """Wildcard over every robot's liveliness token."""
    return f"realm/{check_swarm(swarm)}/alive/*"


@dataclass(frozen=True)
class RobotKey:
    """A parsed robot key."""

    swarm: str
    robot_id: int
    topic: str


_PARSED: dict[str, RobotKey] = {}
"""Robot keys parsed so far (a process hears a few per teammate, each many times a second)."""
_MAX_PARSED = 4096


def parse_robot(key: str) -> RobotKey:
    """Parse ``realm/<swarm>/robot/<id>/<topic>``; ValueError if it is not one."""
    if type(key) is str and (hit := _PARSED.get(key)) is not None:
        return hit
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != "realm" or parts[2] != "robot" or parts[4] not in ROBOT_TOPICS:
        raise ValueError(f"not a robot key: {key!r}")
    if not _ID.fullmatch(parts[3]):
        raise ValueError(f"robot key {key!r}: id must be a non-negative integer")
    parsed = RobotKey(check_swarm(parts[1]), int(parts[3]), parts[4])
    if type(key) is str and len(_PARSED) < _MAX_PARSED:
        _PARSED[key] = parsed  # only well-formed keys, and boundedly many: garbage keys are parsed each time
    return parsed


def is_alive(key: str) -> bool:
    """Whether ``key`` is under ``realm/<swarm>/alive/`` (well-formed or not)."""
    parts = str(key).split("/")
    return len(parts) >= 3 and parts[0] == "realm" and parts[2] == "alive"


def parse_alive(key: str) -> int:
    """Robot id of a liveliness key; ValueError if it is not one."""
    parts = str(key).split("/")
    shaped = len(parts) == 4 and parts[0] == "realm" and parts[2] == "alive"
    if not (shaped and _SWARM.fullmatch(parts[1]) and _ID.fullmatch(parts[3])):
        raise ValueError(f"not a liveliness key: {key!r}")
    return int(parts[3])
