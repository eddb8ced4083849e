"""The layout a recording opens with: the map on the left, lambda2 and the controls on the right."""

from __future__ import annotations

import rerun.blueprint as rrb

from realm_swarm import entities


def default_blueprint() -> rrb.Blueprint:
    """The map view beside the series and the liveliness events.

    Map: world, robots, regions, edges. Series: lambda2 (true, weighted, estimates),
    |u_c|, |u_n|, leader and coverage.
    """
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="map", origin="/", contents=[f"{entities.WORLD}/**"]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="lambda2", origin=entities.LAMBDA2),
                rrb.TimeSeriesView(name="|u_c| [m/s]", origin=f"{entities.PLOTS}/uc"),
                rrb.TimeSeriesView(name="|u_n| [m/s]", origin=f"{entities.PLOTS}/un"),
                rrb.TimeSeriesView(name="leader, coverage", contents=[entities.LEADER, entities.COVERAGE]),
                rrb.TextLogView(name="events", origin=entities.EVENTS),
                row_shares=[3, 2, 2, 1, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
