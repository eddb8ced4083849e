"""Which goals a robot takes: the ``[goal_policy]`` section and its check (pure, no I/O).

The network's access control decides who may send a goal at all; this is the robot's own
rule on top, whatever the network lets through: whether goals from the network are taken,
and the area [m; world] a goal must lie in. Scenario goals (``[[agent.goals]]``) are
checked against the area when the config loads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class GoalPolicyConfig:
    """The robot's goal rules."""

    accept_remote: bool = True
    """Take goals sent over the network (put or query on ``robot/<id>/goal``); false: only the
    scenario's ``[[agent.goals]]``."""
    area: list[list[float]] = field(default_factory=list)
    """Polygon [[x, y], ...] [m; world] (at least 3 corners) a goal must lie in (edges count as
    inside); empty: anywhere in the world's bounds."""

    def __post_init__(self) -> None:
        if self.area:
            if len(self.area) < 3 or any(len(p) != 2 for p in self.area):
                raise ValueError(f"goal_policy.area: expected at least 3 [x, y] corners, got {self.area!r}")
            if _signed_area(self.area) == 0.0:
                raise ValueError("goal_policy.area: the corners enclose no area")

    def refusal(self, x_m: float, y_m: float, remote: bool) -> str | None:
        """Why a goal at (``x_m``, ``y_m``) [m; world] is refused, or None when it is allowed."""
        if remote and not self.accept_remote:
            return "goals from the network are disabled on this robot (goal_policy.accept_remote = false)"
        if self.area and not inside(self.area, x_m, y_m):
            return f"goal ({x_m:.2f}, {y_m:.2f}) is outside the allowed goal area (goal_policy.area)"
        return None


def inside(polygon: list[list[float]], x_m: float, y_m: float) -> bool:
    """Whether (x, y) lies in ``polygon`` (corners [m]; the boundary counts as inside)."""
    if not (math.isfinite(x_m) and math.isfinite(y_m)):
        return False
    if _on_boundary(polygon, x_m, y_m):
        return True
    # Even-odd rule: count the edges a ray from (x, y) towards +x crosses.
    crossings = 0
    for k, (ax, ay) in enumerate(polygon):
        bx, by = polygon[(k + 1) % len(polygon)]
        if (ay > y_m) != (by > y_m) and x_m < ax + (y_m - ay) * (bx - ax) / (by - ay):
            crossings += 1
    return crossings % 2 == 1


def _on_boundary(polygon: list[list[float]], x: float, y: float, tol: float = 1e-9) -> bool:
    for k, (ax, ay) in enumerate(polygon):
        bx, by = polygon[(k + 1) % len(polygon)]
        cross = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
        if abs(cross) <= tol * max(1.0, math.hypot(bx - ax, by - ay)) and \
                min(ax, bx) - tol <= x <= max(ax, bx) + tol and min(ay, by) - tol <= y <= max(ay, by) + tol:
            return True
    return False


def _signed_area(polygon: list[list[float]]) -> float:
    return 0.5 * sum(ax * by - bx * ay for (ax, ay), (bx, by) in zip(polygon, polygon[1:] + polygon[:1], strict=True))
