import numpy as np
import pytest

from realm_swarm.visibility import VisibleRegion

ANGLES = np.linspace(-np.pi, np.pi, 360, endpoint=False)


def test_boundary_polygon_of_a_round_room_is_the_room():
    region = VisibleRegion.from_scan(np.full(360, 6.0), ANGLES, 10.0, 150.0)
    poly = region.boundary_polygon(0.2)
    assert np.allclose(np.linalg.norm(poly, axis=1), 6.0, atol=1e-3)
    turn = np.unwrap(np.arctan2(poly[:, 1], poly[:, 0]))
    assert np.all(np.diff(turn) >= 0) and turn[-1] - turn[0] > 2 * np.pi - 0.1  # counter-clockwise, once round


def test_boundary_polygon_bounds_what_is_visible():
    ranges = np.full(360, 8.0)
    ranges[80:120] = 3.0  # a wall close by on one side
    region = VisibleRegion.from_scan(ranges, ANGLES, 10.0, 150.0)
    poly = region.boundary_polygon(0.1)
    radial = np.linalg.norm(poly, axis=1)
    assert 2.9 < radial.min() and radial.max() <= 10.0 + 1e-9
    # Points a little inside the boundary are visible, a little outside are not.
    unit = poly / radial[:, None]
    assert np.mean(region.is_visible(poly - 0.05 * unit)) > 0.97
    assert np.mean(region.is_visible(poly + 0.05 * unit)) < 0.03


def test_boundary_polygon_clips_an_open_region_to_max_range():
    ranges = np.full(360, 12.0)  # no returns at all: only the augmented ring at max range
    region = VisibleRegion.from_scan(ranges, ANGLES, 10.0, 150.0)
    assert np.linalg.norm(region.boundary_polygon(), axis=1).max() <= 10.0 + 1e-9
    with pytest.raises(ValueError, match="spacing"):
        region.boundary_polygon(0.0)
