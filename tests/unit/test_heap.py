from __future__ import annotations

import gc

from realm_swarm.heap import freeze_startup_objects


def test_start_up_objects_leave_the_collectors_reach_and_later_ones_do_not() -> None:
    before = [[k] for k in range(100)]
    try:
        frozen = freeze_startup_objects()
        after = [[k] for k in range(100)]
        tracked = {id(o) for o in gc.get_objects()}
        assert frozen >= len(before)
        assert not any(id(o) in tracked for o in before)
        assert all(id(o) in tracked for o in after)
    finally:
        gc.unfreeze()
