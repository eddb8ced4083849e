"""The exploration benchmark's rows on the small two-room world (the office rows are `make bench`)."""

from __future__ import annotations

from pathlib import Path

from agents import bench_explore

TWO_ROOM = Path(__file__).resolve().parents[2] / "configs" / "explore_two_room.toml"


def test_exploration_bench_times_coverage_mapping_and_planning_side_by_side() -> None:
    lines: list[str] = []
    runs = bench_explore.run(lines.append, cases=((3, "realm"), (3, "free")), max_ticks=1500, config=TWO_ROOM)
    assert [(r.robots, r.controller) for r in runs] == [(3, "realm"), (3, "free")]
    for r in runs:
        assert r.coverage >= 0.95 and r.ticks < 1500  # stopped at 95 %, well before the cap
        t90, t95 = r.sim_s[0.9], r.sim_s[0.95]
        assert t90 is not None and t95 is not None and 0 < t90 <= t95 <= r.ticks * 0.1 + 1e-9
        w90, w95 = r.wall_s[0.9], r.wall_s[0.95]
        assert w90 is not None and w95 is not None and 0 < w90 <= w95
        assert r.mapping_ms > 0 and r.planner_ms > 0 and r.replan_ms >= r.planner_ms
        assert r.collisions == 0
    assert runs[0].connected_fraction == 1.0  # realm keeps line of sight
    assert any("3 robots: sim time to 90 % / 95 % with LoS kept vs without" in line for line in lines)
    assert lines[0].startswith("exploration, explore_two_room")
