import networkx as nx
import numpy as np
import pytest

from realm_swarm.connectivity import (
    combine_command,
    connectivity_velocity,
    fiedler,
    lambda2_gradient,
    lambda2_gradient_full,
    laplacian,
)


def _path(n):
    a = np.zeros((n, n))
    for i in range(n - 1):
        a[i, i + 1] = a[i + 1, i] = 1
    return a


@pytest.mark.parametrize("n", range(3, 12))
def test_closed_forms_path_cycle_complete(n):
    path = _path(n)
    cycle = path.copy()
    cycle[0, -1] = cycle[-1, 0] = 1
    complete = np.ones((n, n)) - np.eye(n)
    assert fiedler(path)[0] == pytest.approx(2 - 2 * np.cos(np.pi / n))
    assert fiedler(cycle)[0] == pytest.approx(2 - 2 * np.cos(2 * np.pi / n))
    assert fiedler(complete)[0] == pytest.approx(n)


@pytest.mark.parametrize("seed", range(10))
def test_weighted_lambda2_matches_networkx(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 10))
    a = rng.uniform(0, 2, (n, n)) * (rng.uniform(size=(n, n)) < 0.6)
    a = np.triu(a, 1)
    a = a + a.T
    graph = nx.from_numpy_array(a)
    if not nx.is_connected(graph):
        assert fiedler(a)[0] == 0.0
        return
    lam, v2 = fiedler(a)
    assert lam == pytest.approx(nx.algebraic_connectivity(graph, weight="weight", tol=1e-12), rel=1e-7)
    assert np.linalg.norm(v2) == pytest.approx(1.0)
    np.testing.assert_allclose(laplacian(a) @ v2, lam * v2, atol=1e-9)


def test_degenerate_graphs():
    with pytest.raises(ValueError, match="2 nodes"):
        fiedler(np.zeros((1, 1)))
    lam, v2 = fiedler(np.array([[0, 0.7], [0.7, 0]]))
    assert lam == pytest.approx(1.4)
    np.testing.assert_allclose(v2, [2**-0.5, -(2**-0.5)])
    disconnected = np.zeros((4, 4))
    disconnected[0, 1] = disconnected[1, 0] = disconnected[2, 3] = disconnected[3, 2] = 1.0
    assert fiedler(disconnected)[0] == 0.0
    with pytest.raises(ValueError, match="symmetric"):
        fiedler(np.array([[0, 1, 0], [0, 0, 1], [0, 1, 0]], dtype=float))
    with pytest.raises(ValueError, match="NaN"):
        fiedler(np.array([[0, np.nan], [np.nan, 0]]))
    with pytest.raises(ValueError, match=">= 0"):
        fiedler(np.array([[0, -1.0], [-1.0, 0]]))


def _random_positions_adjacency(q, length=3.0):
    """A smooth A(q): Gaussian weights on distance, to test the eigenvalue derivative."""
    d2 = np.sum((q[:, None] - q[None]) ** 2, axis=2)
    a = np.exp(-d2 / length**2)
    np.fill_diagonal(a, 0)
    return a


def _analytic_dA(q, length=3.0):
    n, dim = q.shape
    a = _random_positions_adjacency(q, length)
    grads = np.zeros((n, n, n, dim))
    for i in range(n):
        for j in range(n):
            if i != j:
                g = -2 * (q[i] - q[j]) / length**2 * a[i, j]
                grads[i, j, i] = g
                grads[i, j, j] = -g
    return grads


@pytest.mark.parametrize("seed", range(5))
def test_lambda2_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3, 3, (6, 2))
    _, v2 = fiedler(_random_positions_adjacency(q))
    full = lambda2_gradient_full(_analytic_dA(q), v2)
    h = 1e-6
    for k in range(6):
        for d in range(2):
            e = np.zeros_like(q)
            e[k, d] = h
            fd = (fiedler(_random_positions_adjacency(q + e))[0] - fiedler(_random_positions_adjacency(q - e))[0]) / (
                2 * h
            )
            assert full[k, d] == pytest.approx(fd, rel=1e-5, abs=1e-9)
        # per-robot form from robot k's own row equals the centralized one here
        others = [j for j in range(6) if j != k]
        row = _analytic_dA(q)[k, others, k]
        np.testing.assert_allclose(lambda2_gradient(row, v2[k], v2[others]), full[k], rtol=1e-9, atol=1e-12)


def test_connectivity_velocity_ascends_lambda2_and_grows_near_the_barrier():
    grad = np.array([0.3, -0.4])
    far = connectivity_velocity(grad, 1.0, 0.05)
    near = connectivity_velocity(grad, 0.1, 0.05)
    assert far @ grad > 0  # same direction as d lambda2/dq: ascent (the print's minus is a slip)
    assert np.linalg.norm(near) > 100 * np.linalg.norm(far)
    floor = connectivity_velocity(grad, 0.0, 0.05, min_gap=1e-3)
    np.testing.assert_allclose(floor, grad / 1e-6)


def test_combined_command_is_clipped_to_u_max_keeping_direction():
    u = combine_command(np.array([30.0, 0.0]), np.array([0.0, 1.0]), 1.0, 2.0, 0.5)
    assert np.linalg.norm(u) == pytest.approx(0.5)
    np.testing.assert_allclose(u / np.linalg.norm(u), np.array([30.0, 2.0]) / np.hypot(30, 2))
    small = combine_command(np.array([0.1, 0.0]), np.array([0.0, 0.1]), 1.0, 1.0, 0.5)
    np.testing.assert_allclose(small, [0.1, 0.1])
    with pytest.raises(ValueError, match="u_n"):
        combine_command(np.zeros(2), np.array([np.nan, 0.0]), 1.0, 1.0, 0.5)


def test_combined_command_never_exceeds_u_max_even_by_rounding():
    rng = np.random.default_rng(0)
    for _ in range(20000):
        u = combine_command(rng.normal(size=2) * 5, rng.normal(size=2) * 5, 1.0, 1.0, 1.0)
        assert np.hypot(*u) <= 1.0  # strictly what the sim checks (it counted 201 one-ulp overshoots)
