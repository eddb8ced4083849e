"""The recorder's copy of the team map: every robot's shared layer chunks, fused as the robots fuse them.

The recorder is one more listener on the robots' ``map`` deltas: it keeps the newest
version of each (owner, chunk) in a ``realm_swarm.mapping.OccupancyMap`` of its own (an
owner id no robot has, so every robot's layer is taken) and never relays. The grid must
be the robots' own: ``GridSpec.covering(world bounds, mapping.cell_m)``.
"""

from __future__ import annotations

import numpy as np

from realm_swarm.mapping import GridSpec, OccupancyMap
from realm_swarm.robot_messages import MapDelta

RECORDER_OWNER = 0xFFFF
"""The recorder's own (always empty) layer: beyond any robot id (``messages.MAX_ROBOTS`` = 1024)."""
FREE_GREY = 245
OCCUPIED_GREY = 40
UNKNOWN_GREY = 128
"""Image values of free, occupied and unknown cells (the static grid world uses 245 and 40 too)."""
MAP_EVERY_S = 2.0
"""The fused map is logged at most once per this much sim time [s] (an image per tick costs CPU)."""


class TeamMap:
    """The fused map of every robot's layer, fed by ``MapDelta`` messages."""

    def __init__(self, spec: GridSpec) -> None:
        self.spec = spec
        self.map = OccupancyMap(spec, RECORDER_OWNER)
        self.chunks_taken = 0
        self.changed = False
        """Chunks were taken since the last ``image``."""

    def merge(self, delta: MapDelta) -> int:
        """Take every chunk of ``delta`` newer than the one held; returns how many.

        Raises ValueError on a chunk outside the grid or with bad data (the chunks before it
        are kept: each is valid on its own).
        """
        taken = 0
        for owner, cr, cc, version, data in delta.blocks():
            taken += self.map.merge_chunk(owner, cr, cc, version, data)
        self.map.pending.clear()  # the recorder relays nothing
        self.chunks_taken += taken
        self.changed = self.changed or taken > 0
        return taken

    def image(self) -> np.ndarray:
        """(rows, cols) uint8: free, occupied or unknown grey per cell, row 0 at the bottom (y0)."""
        self.changed = False
        out = np.full((self.spec.rows, self.spec.cols), UNKNOWN_GREY, dtype=np.uint8)
        out[self.map.free()] = FREE_GREY
        out[self.map.occupied()] = OCCUPIED_GREY
        return out
