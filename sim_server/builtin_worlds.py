"""Built-in polygon worlds, written for this project.

- ``two_room``: 20 x 10 m, two rooms joined by a 1.5 m door (for tests).
- ``office``: 40 x 57 m, a ladder of 3 m corridors with sharp turns between blocks of
  small rooms (after the paper's Env. 2). ``OFFICE_ROUTE`` goes round four corners.
- ``large``: 87 x 69 m, six halls with shelving joined by wide openings (after Env. 1).
- ``forest``: 40 x 40 m, an open field of about 150 trunks.

Each world has a start anchor: auto-placed starts cluster around it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim_server.world import Polygon, PolygonWorld, World, rectangle

WALL_M = 0.2
"""Wall thickness [m]."""


@dataclass(frozen=True)
class BuiltinWorld:
    """A world with its default start anchor [m; world] and a documented route, if any."""

    world: World
    start_anchor: tuple[float, float]
    route: tuple[tuple[float, float], ...] = ()


def wall(x0: float, y0: float, x1: float, y1: float, doors: tuple[tuple[float, float], ...] = ()) -> list[Polygon]:
    """An axis-aligned wall from (x0, y0) to (x1, y1) [m], centred on that line.

    ``doors`` are (centre, width) [m] along the wall's axis; each leaves a gap.
    """
    horizontal = y0 == y1
    if not horizontal and x0 != x1:
        raise ValueError("wall: only axis-aligned walls are supported")
    lo, hi = (min(x0, x1), max(x0, x1)) if horizontal else (min(y0, y1), max(y0, y1))
    cuts = sorted((c - w / 2.0, c + w / 2.0) for c, w in doors)
    pieces: list[tuple[float, float]] = []
    cursor = lo
    for a, b in cuts:
        if a > cursor:
            pieces.append((cursor, a))
        cursor = max(cursor, b)
    if hi > cursor:
        pieces.append((cursor, hi))
    h = WALL_M / 2.0
    if horizontal:
        return [rectangle(a, y0 - h, b, y0 + h) for a, b in pieces]
    return [rectangle(x0 - h, a, x0 + h, b) for a, b in pieces]


def room_block(
    x0: float, y0: float, x1: float, y1: float, rooms: int, door_south: bool, door_north: bool
) -> list[Polygon]:
    """A block of ``rooms`` rooms side by side along x, 1 m doors onto the chosen long sides."""
    width = (x1 - x0) / rooms
    centres = tuple((x0 + (k + 0.5) * width, 1.0) for k in range(rooms))
    out = wall(x0, y0, x1, y0, centres if door_south else ())
    out += wall(x0, y1, x1, y1, centres if door_north else ())
    out += wall(x0, y0, x0, y1) + wall(x1, y0, x1, y1)
    for k in range(1, rooms):
        x = x0 + k * width
        out += wall(x, y0, x, y1)
    return out


def two_room() -> BuiltinWorld:
    """Two 10 x 10 m rooms; door 1.5 m wide at x = 10, y = 5; one pillar in the right room."""
    obstacles = wall(10.0, 0.0, 10.0, 10.0, doors=((5.0, 1.5),))
    obstacles.append(rectangle(14.0, 3.0, 15.0, 4.0))
    return BuiltinWorld(PolygonWorld("two_room", (0.0, 0.0, 20.0, 10.0), obstacles), (3.0, 5.0))


OFFICE_ROUTE = ((5.5, 19.5), (34.5, 19.5), (34.5, 37.5), (5.5, 37.5), (5.5, 52.5))
"""Five goals [m] from the office's start anchor, each reached round a 90 degree corner."""


def office() -> BuiltinWorld:
    """40 x 57 m: corridors x in [4, 7] and [33, 36], y in [3, 6], [18, 21], [36, 39], [51, 54]."""
    solid = [
        rectangle(0.0, 0.0, 4.0, 57.0),
        rectangle(36.0, 0.0, 40.0, 57.0),
        rectangle(4.0, 0.0, 36.0, 3.0),
        rectangle(4.0, 54.0, 36.0, 57.0),
    ]
    blocks = [
        room_block(7.0, 6.0, 33.0, 18.0, rooms=4, door_south=True, door_north=False),
        room_block(7.0, 21.0, 33.0, 36.0, rooms=5, door_south=False, door_north=True),
        room_block(7.0, 39.0, 33.0, 51.0, rooms=4, door_south=True, door_north=True),
    ]
    obstacles = solid + [p for block in blocks for p in block]
    # Cabinets in the corridors' far ends make the turns tighter.
    obstacles += [rectangle(33.0, 3.0, 36.0, 3.8), rectangle(4.0, 53.2, 7.0, 54.0)]
    world = PolygonWorld("office", (0.0, 0.0, 40.0, 57.0), obstacles)
    return BuiltinWorld(world, (5.5, 8.0), OFFICE_ROUTE)


def large() -> BuiltinWorld:
    """87 x 69 m: a 3 x 2 grid of halls, 4 m openings between them, rows of shelves inside."""
    width, height = 87.0, 69.0
    hall_w, hall_h = width / 3.0, height / 2.0
    obstacles: list[Polygon] = []
    for k in (1, 2):
        x = k * hall_w
        obstacles += wall(x, 0.0, x, height, doors=((hall_h / 2.0, 4.0), (hall_h * 1.5, 4.0)))
    obstacles += wall(0.0, hall_h, width, hall_h, doors=tuple((hall_w * (k + 0.5), 4.0) for k in range(3)))
    for col in range(3):
        for row in range(2):
            x0, y0 = col * hall_w, row * hall_h
            # Three rows of 8 m shelves, leaving 4 m aisles and the door axes free.
            for shelf_row in range(3):
                y = y0 + 7.0 + shelf_row * 9.0
                for x_start in (x0 + 3.0, x0 + 17.5):
                    obstacles.append(rectangle(x_start, y, x_start + 8.0, y + 1.0))
    return BuiltinWorld(PolygonWorld("large", (0.0, 0.0, width, height), obstacles), (4.0, 3.0))


def forest(seed: int = 7) -> BuiltinWorld:
    """40 x 40 m field of octagonal trunks (radius 0.2-0.6 m), at least 1.6 m apart, clear near (3, 3)."""
    rng = np.random.default_rng(seed)
    trunks: list[tuple[float, float, float]] = []
    attempts = 0
    while len(trunks) < 150 and attempts < 20000:
        attempts += 1
        x, y = rng.uniform(1.5, 38.5, size=2)
        r = float(rng.uniform(0.2, 0.6))
        if np.hypot(x - 3.0, y - 3.0) < 4.0:
            continue
        if all(np.hypot(x - a, y - b) >= r + c + 1.6 for a, b, c in trunks):
            trunks.append((float(x), float(y), r))
    angles = np.arange(8) * (np.pi / 4.0) + np.pi / 8.0
    obstacles = [Polygon(np.column_stack((x + r * np.cos(angles), y + r * np.sin(angles)))) for x, y, r in trunks]
    return BuiltinWorld(PolygonWorld("forest", (0.0, 0.0, 40.0, 40.0), obstacles), (3.0, 3.0))


BUILTIN: dict[str, Callable[[], BuiltinWorld]] = {
    "two_room": two_room,
    "office": office,
    "large": large,
    "forest": forest,
}
"""Built-in worlds by name."""


def builtin_world(name: str) -> BuiltinWorld:
    """The built-in world called ``name``; a ValueError lists the valid names."""
    try:
        factory = BUILTIN[name]
    except KeyError:
        raise ValueError(f"unknown built-in world {name!r}; choose one of {sorted(BUILTIN)}") from None
    return factory()
