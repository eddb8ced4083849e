import numpy as np
import pytest
from scipy.optimize import linprog

from realm_swarm.visibility import hidden_point_removal


def _brute_force_hpr(points, viewpoint, radius):
    """Independent reference: flip, then a point is visible iff no convex combination
    of the other flipped points and the viewpoint reproduces it (one LP per point)."""
    rel = points - viewpoint
    norms = np.linalg.norm(rel, axis=1, keepdims=True)
    flipped = rel + 2 * (radius - norms) * rel / norms
    cloud = np.vstack((flipped, np.zeros((1, points.shape[1]))))
    visible = []
    for i in range(points.shape[0]):
        others = np.delete(cloud, i, axis=0)
        a_eq = np.vstack((others.T, np.ones(others.shape[0])))
        b_eq = np.append(cloud[i], 1.0)
        res = linprog(np.zeros(others.shape[0]), A_eq=a_eq, b_eq=b_eq, bounds=(0, None), method="highs")
        if res.status != 0:  # infeasible: an extreme point
            visible.append(i)
    return np.array(visible, dtype=int)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("dim", [2, 3])
def test_hidden_point_removal_matches_brute_force(seed, dim):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(80, dim)) * 3.0
    viewpoint = rng.normal(size=dim) * 0.5
    radius = 20.0 * float(np.max(np.linalg.norm(points - viewpoint, axis=1)))
    ours = hidden_point_removal(points, viewpoint, radius)
    np.testing.assert_array_equal(ours, _brute_force_hpr(points, viewpoint, radius))
    assert 0 < ours.shape[0] < points.shape[0]


def test_hidden_point_removal_hides_the_far_side_of_a_sphere():
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(2000, 3))
    sphere = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    eye = np.array([0.0, 0.0, 5.0])
    seen = hidden_point_removal(sphere, eye, 500.0)
    # Points facing the eye (z > 0.3) are visible, the far hemisphere is not.
    z = sphere[seen, 2]
    assert np.all(z > 0.1)
    facing = np.flatnonzero(sphere[:, 2] > 0.5)
    assert np.isin(facing, seen).mean() > 0.97


def test_hidden_point_removal_rejects_bad_input():
    pts = np.ones((5, 3))
    with pytest.raises(ValueError, match="radius"):
        hidden_point_removal(np.eye(3), np.zeros(3), 0.5)
    with pytest.raises(ValueError, match="points"):
        hidden_point_removal(np.zeros((4, 3)), np.zeros(3), 10.0)
    with pytest.raises(ValueError, match="viewpoint"):
        hidden_point_removal(pts, np.array([0.0, np.nan, 0.0]), 10.0)
    with pytest.raises(ValueError, match="points"):
        hidden_point_removal(np.zeros((0, 3)), np.zeros(3), 10.0)
