"""The realm controller's step choices that need a robot around them: turned steps, closing up."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from agents.realm_control import TURN_RAD, RealmControl
from realm_swarm.follow import GuardParams, guard_step


def wall(x0: float, y0: float, x1: float, y1: float, step: float = 0.02) -> np.ndarray:
    """Scan-like returns along a segment."""
    n = int(np.hypot(x1 - x0, y1 - y0) / step) + 1
    return np.column_stack((np.linspace(x0, x1, n), np.linspace(y0, y1, n)))


def robot(obstacles: np.ndarray, position=(0.0, 0.0)) -> RealmControl:
    """A controller on a stand-in node: the fields the step choices read, no neighbours' regions."""
    cfg = SimpleNamespace(run=SimpleNamespace(dt_s=0.1), robots=SimpleNamespace(radius_m=0.25),
                          agent=SimpleNamespace(follow_speed_mps=1.0), planner=SimpleNamespace(lookahead_m=2.0))
    node = SimpleNamespace(cfg=cfg, obstacles=obstacles, position=np.array(position), robot_id=0, tick=100,
                           alive={0, 1}, nav=None)
    return RealmControl(node)  # type: ignore[arg-type]


def test_a_refused_step_is_taken_turned_when_a_turn_keeps_the_edge():
    # The child at (3, 0) is seen past a door jamb (a wall along x = 1.5 from y = 0.28 up).
    # Stepping north narrows the line of sight below the margin; a step turned well to the side
    # keeps it.
    jamb = wall(1.5, 0.28, 1.5, 3.0)
    ctl = robot(jamb)
    p, child = np.array([0.0, 0.0]), np.array([3.0, 0.0])
    u = np.array([0.0, 1.0])
    kept = [(child, GuardParams().margin_m)]
    assert guard_step(p, u * 0.1, kept, [child], jamb, 0.25, ctl.guard)[1] == "line of sight"
    c = ctl._turned(p, u, kept, [child], {})
    assert c is not None
    np.testing.assert_allclose(np.linalg.norm(c), 1.0)
    angle = np.arccos(np.clip(c @ u, -1.0, 1.0))
    assert min(abs(angle - a) for a in TURN_RAD) < 1e-9 and c @ u > 0.0  # one of the turns, still forward
    assert guard_step(p, c * 0.1, kept, [child], jamb, 0.25, ctl.guard) == (1.0, "")
    # The way it turned is tried first the next time (no zigzag).
    side = np.sign(u[0] * c[1] - u[1] * c[0])
    assert ctl._turn_side == side
    again = ctl._turned(p, u, kept, [child], {})
    assert again is not None and np.sign(u[0] * again[1] - u[1] * again[0]) == side


def test_no_turn_is_taken_when_every_turn_breaks_the_edge():
    jamb = wall(1.5, 0.251, 1.5, 3.0)  # the line of sight barely clears the margin: any move north breaks it
    ctl = robot(jamb)
    child = np.array([3.0, 0.0])
    assert ctl._turned(np.zeros(2), np.array([0.0, 1.0]), [(child, 0.25)], [child], {}) is None


def test_a_child_near_the_keep_range_or_past_a_jamb_has_a_tight_edge():
    ctl = robot(np.zeros((0, 2)))
    keep = ctl.guard.keep_range_m
    assert ctl._tight(np.array([keep - 1.0, 0.0]))
    assert not ctl._tight(np.array([keep - 2.0, 0.0]))
    jamb = robot(wall(1.5, 0.3, 1.5, 3.0))
    assert jamb._tight(np.array([3.0, 0.0]))  # 0.3 m of clearance: under twice the margin
    assert not robot(wall(1.5, 1.0, 1.5, 3.0))._tight(np.array([3.0, 0.0]))


def test_closing_up_goes_straight_when_clear_and_asks_for_a_plan_past_a_jamb():
    ctl = robot(np.zeros((0, 2)))
    step = ctl._close_up(np.array([3.0, 0.0]))
    assert step is not None and step[0] > 0.0 and abs(step[1]) < 1e-12 and not ctl.closing
    blocked = robot(wall(1.5, -0.1, 1.5, 3.0))  # the jamb on the straight way, no planner field yet
    assert blocked._close_up(np.array([3.0, 0.0])) is None and blocked.closing
