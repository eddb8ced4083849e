"""The distributed lambda2/v2 estimator on an in-process synchronous bus."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from realm_swarm.connectivity import fiedler
from realm_swarm.estimator import EstimatorParams, EstimatorVars, FiedlerEstimator, PeriodResult, make_vars


def run_rounds(adj: np.ndarray, rounds: int, seed: int = 0, team=None, ests=None):
    n = adj.shape[0]
    ests = ests or [FiedlerEstimator(i, team or n, np.random.default_rng(seed * 1000 + i)) for i in range(n)]
    for _ in range(rounds):
        msgs = {e.robot_id: e.vars() for e in ests}
        for e in ests:
            i = e.robot_id
            nbrs = {j: msgs[j] for j in range(n) if j != i and adj[i, j] > 0}
            e.update({j: float(adj[i, j]) for j in nbrs}, nbrs)
    return ests


def path(n: int) -> np.ndarray:
    a = np.zeros((n, n))
    for i in range(n - 1):
        a[i, i + 1] = a[i + 1, i] = 1.0
    return a


def cycle(n: int) -> np.ndarray:
    a = path(n)
    a[0, -1] = a[-1, 0] = 1.0
    return a


def random_weighted(n: int, rng: np.random.Generator) -> np.ndarray:
    while True:
        a = np.triu(rng.uniform(0.05, 1.0, (n, n)) * (rng.random((n, n)) < 0.45), 1)
        a = a + a.T
        if fiedler(a)[0] > 1e-3:
            return a


@pytest.mark.parametrize(
    ("adj", "lam"),
    [
        (path(5), 2 - 2 * np.cos(np.pi / 5)),
        (cycle(6), 2 - 2 * np.cos(2 * np.pi / 6)),
        (np.ones((4, 4)) - np.eye(4), 4.0),
    ],
    ids=["path5", "cycle6", "K4"],
)
def test_estimator_converges_to_closed_form_lambda2(adj, lam):
    ests = run_rounds(adj, 60 * adj.shape[0])
    assert all(e.lambda2 == pytest.approx(lam, rel=1e-6) for e in ests)
    if adj.shape[0] == 5:  # cycles and K4 have repeated lambda2: any v2 in the eigenspace is right
        _, v2 = fiedler(adj)
        x = np.array([e.v2 for e in ests])
        assert np.linalg.norm(x) == pytest.approx(1.0, rel=1e-9)
        assert abs(x @ v2) > 0.999


@pytest.mark.parametrize("n", [4, 8, 16])
def test_estimator_matches_centralized_fiedler_on_random_weighted_graphs(n):
    rng = np.random.default_rng(n)
    adj = random_weighted(n, rng)
    lam, v2 = fiedler(adj)
    ests = run_rounds(adj, 80 * n, seed=n)
    est = np.array([e.lambda2 for e in ests])
    x = np.array([e.v2 for e in ests])
    assert np.max(np.abs(est - lam)) / lam < 0.01
    assert abs(x @ v2) / np.linalg.norm(x) >= 0.99
    assert all(e.trusted for e in ests)


def test_estimator_is_not_trusted_at_cold_start():
    ests = run_rounds(path(6), 6)  # one power step
    assert not any(e.trusted for e in ests)


def test_disconnected_team_is_never_trusted():
    adj = path(6)
    adj[2, 3] = adj[3, 2] = 0.0
    ests = run_rounds(adj, 600)
    assert not any(e.trusted for e in ests)
    assert not any(e.complete for e in ests)


def test_neighbours_of_another_epoch_are_ignored_and_restart_recovers():
    adj = path(4)
    ests = run_rounds(adj, 200)
    lam = 2 - 2 * np.cos(np.pi / 4)
    assert ests[0].lambda2 == pytest.approx(lam, rel=1e-6)
    # Robot 3 leaves: the others restart for a team of 3 under epoch 1.
    rest = [e for e in ests if e.robot_id != 3]
    for e in rest:
        e.restart(3, epoch=1)
    stale = EstimatorVars(3, 0, rest[0].round, 123.0, {3: (1.0, 1.0, 1.0, 1.0, 1.0, 0.0)})
    for _ in range(150):
        msgs = {e.robot_id: e.vars() for e in rest}
        for e in rest:
            i = e.robot_id
            nbrs = {j: msgs[j] for j in (i - 1, i + 1) if j in msgs}
            if i == 2:
                nbrs[3] = EstimatorVars(3, 0, e.round, 123.0, stale.table)
            e.update({j: 1.0 for j in nbrs}, nbrs)
    assert all(e.lambda2 == pytest.approx(1.0, rel=1e-6) for e in rest)  # path of 3: lambda2 = 1
    assert all(e.trusted for e in rest)


def test_an_estimate_above_the_current_degree_bound_is_not_trusted():
    # A path of 5 converges; then the end robot's only edge fades to 0.01 (round a corner). The
    # last result still says ~0.38 for a period or two, but lambda2 <= n/(n-1) min degree =
    # 0.0125 now: the faded robot refutes it at once, its neighbour a round later (when the
    # degree reaches it). The drift test is switched off here: it would refute the result too.
    adj = path(5)
    no_drift = EstimatorParams(drift_tol=1e9)
    ests = run_rounds(adj, 300, ests=[FiedlerEstimator(i, 5, np.random.default_rng(i), no_drift) for i in range(5)])
    assert all(e.trusted for e in ests)
    adj[3, 4] = adj[4, 3] = 0.01
    run_rounds(adj, 1, ests=ests)
    assert not ests[4].bounded_now and not ests[4].trusted and ests[3].trusted
    run_rounds(adj, 1, ests=ests)
    for e in ests[3:]:
        assert e.lambda2 > 0.3 and e.residual <= e.params.residual_tol  # what trust went by before
        assert not e.bounded_now and not e.trusted
    assert all(e.bounded_now for e in ests[:3])  # their one-hop degrees allow it
    run_rounds(adj, 600, ests=ests)
    lam = fiedler(adj)[0]
    assert all(e.trusted and e.lambda2 == pytest.approx(lam, rel=1e-3) for e in ests)


def test_a_result_is_not_trusted_once_the_weights_drifted_past_weyls_bound():
    # Path of 6. One far edge (0-1) moves after convergence: robot 5 learns of the drift by
    # flooding, a hop a round, and stops trusting the old result; a change too small to move
    # lambda2 by 10 % keeps every robot's trust; a fresh result under the new weights is trusted.
    adj = path(6)
    ests = run_rounds(adj, 400)
    lam0 = fiedler(adj)[0]
    assert all(e.trusted for e in ests)
    small = adj.copy()
    small[0, 1] = small[1, 0] = 1.0 + 0.02 * lam0
    run_rounds(small, 5, ests=ests)
    assert all(e.settled for e in ests)
    big = adj.copy()
    big[0, 1] = big[1, 0] = 0.6
    run_rounds(big, 1, ests=ests)
    assert not ests[0].settled and not ests[0].trusted  # its own row moved
    assert ests[5].settled  # 5 hops away: not heard yet
    run_rounds(big, 5, ests=ests)
    assert not ests[5].settled and not ests[5].trusted
    run_rounds(big, 600, ests=ests)
    lam = fiedler(big)[0]
    assert all(e.trusted and e.lambda2 == pytest.approx(lam, rel=1e-3) for e in ests)


def test_warm_start_tracks_a_slowly_changing_graph():
    rng = np.random.default_rng(5)
    adj = random_weighted(6, rng)
    ests = run_rounds(adj, 400)
    errors = []
    for _ in range(30):
        adj = np.clip(adj * (1 + 0.01 * rng.standard_normal(adj.shape)), 0, 1)
        adj = np.triu(adj, 1) + np.triu(adj, 1).T
        run_rounds(adj, 12, ests=ests)  # two power steps per "control tick"
        lam = fiedler(adj)[0]
        errors.append(max(abs(e.lambda2 - lam) / lam for e in ests))
    assert np.percentile(errors, 95) < 0.10  # the in-motion target


def test_a_period_without_edges_does_not_blow_the_iterate_up():
    """Before any neighbour is heard every degree is 0; the step must not become 0.5 / 0."""
    ests = run_rounds(np.zeros((5, 5)), 10)  # two empty periods
    assert all(abs(e.x) < 10 and e._eps < 1.0 for e in ests)
    run_rounds(path(5), 200, ests=ests)
    assert all(e.trusted and e.lambda2 == pytest.approx(2 - 2 * np.cos(np.pi / 5), rel=1e-6) for e in ests)


def test_a_robot_that_skips_rounds_spoils_only_the_periods_it_missed():
    """Robot 2 misses rounds 12..17, including the start of period 3 (rounds 15..19)."""
    adj = path(5)
    ests = run_rounds(adj, 12)
    for r in range(12, 120):
        msgs = {e.robot_id: e.vars() for e in ests if not (e.robot_id == 2 and 12 <= r < 18)}
        for e in ests:
            if e.robot_id not in msgs:
                continue
            e.round = r  # the caller numbers rounds by the tick, skipped ones included
            i = e.robot_id
            nbrs = {j: msgs[j] for j in msgs if j != i and adj[i, j] > 0}
            e.update({j: float(adj[i, j]) for j in nbrs}, nbrs)
        if r == 19:
            # Period 3 began while robot 2 was away: nobody may use it.
            assert not any(e.complete for e in ests)
    lam = 2 - 2 * np.cos(np.pi / 5)
    assert all(e.complete and e.lambda2 == pytest.approx(lam, rel=1e-3) for e in ests)


def test_a_pair_keeps_tracking_its_lambda2_as_the_weight_changes():
    # Regression: with eps = 0.5 / degree a pair has eps lambda2 = 1, the first step annihilated v2
    # and the estimate stayed at its first value, trusted, while the weight moved.
    ests = run_rounds(np.array([[0.0, 1.0], [1.0, 0.0]]), 12)
    for w in (0.8, 0.5, 0.9):
        run_rounds(np.array([[0.0, w], [w, 0.0]]), 12, ests=ests)
        assert all(e.trusted and e.lambda2 == pytest.approx(2 * w, rel=1e-6) for e in ests)


def test_a_collapsed_iterate_is_not_trusted_and_restarts_from_a_random_vector():
    adj = cycle(4)
    ests = run_rounds(adj, 40)
    assert all(e.trusted for e in ests)
    for e in ests:  # e.g. each side of a healed partition annihilated its part
        e.x = 0.0
    run_rounds(adj, 4, ests=ests)  # the period whose snapshot is all zeros
    assert not any(e.trusted for e in ests) and len({e.x for e in ests}) == 4
    run_rounds(adj, 40, ests=ests)
    assert all(e.trusted and e.lambda2 == pytest.approx(2.0, rel=1e-3) for e in ests)


def test_a_degree_that_outgrew_eps_never_blows_the_iterate_up():
    # eps comes from the last result's top degree. A team whose links were weak (the free
    # controller's spread-out office team: lambda2 ~ 1e-34, top degree 0.07, eps 7.3) stepped with
    # that eps once a link grew strong, and x was multiplied by about -(2 eps A - 1) a round: it
    # reached 1e150, which every decoder rejects. Whatever eps says, a round keeps each x_i within
    # the range of its own and its neighbours' values (step x degree <= 1).
    ests = [FiedlerEstimator(i, 2, np.random.default_rng(i)) for i in range(2)]
    weak = np.array([[0.0, 0.01], [0.01, 0.0]])
    run_rounds(weak, 40, ests=ests)
    assert ests[0]._eps > 1.0  # 0.499 / 0.01, at most max_step / lambda2 = 12.5
    for _ in range(40):
        before, gens = [e.x for e in ests], [e.gen for e in ests]
        run_rounds(weak * 200.0, 1, ests=ests)  # A = 2: eps x degree = 25
        if [e.gen for e in ests] == gens:  # no deflation (a power-of-two rescale) this round
            assert min(before) - 1e-12 <= min(e.x for e in ests) and max(e.x for e in ests) <= max(before) + 1e-12
    assert any(e.clamped > 0 for e in ests)
    run_rounds(weak * 200.0, 40, ests=ests)
    assert all(e.lambda2 == pytest.approx(4.0, rel=1e-6) for e in ests)


def test_make_vars_is_the_constructor():
    values = (3, 7, 40, 0.25, {1: (0.1, 0.01, 0.2, 0.3, 2.0, 0.0)}, {1: 0.5}, 4, 5, 4,
              (PeriodResult(5, 4, 0.0, 1.0, 2.0, 0.5, 0.01, 2.0, 1.0),), 1.5, ((5, 0.125),))
    made, built = make_vars(*values), EstimatorVars(*values)
    assert made == built and repr(made) == repr(built)
    assert list(vars(made)) == [f.name for f in dataclasses.fields(EstimatorVars)]
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.x = 1.0  # type: ignore[misc]


def _rounds_to_one_percent(adj: np.ndarray, params: EstimatorParams, limit: int = 4000) -> int:
    n = adj.shape[0]
    lam = fiedler(adj)[0]
    ests = [FiedlerEstimator(i, n, np.random.default_rng(i), params) for i in range(n)]
    for r in range(1, limit + 1):
        run_rounds(adj, 1, ests=ests)
        if all(abs(e.lambda2 - lam) <= 0.01 * lam for e in ests):
            return r
    return limit


def test_momentum_converges_faster_on_weak_graphs_and_every_robot_steps_with_the_same_beta():
    rng = np.random.default_rng(5)
    graphs = [random_weighted(12, rng) for _ in range(4)]
    plain = [_rounds_to_one_percent(a, EstimatorParams(momentum_kappa=0.0)) for a in graphs]
    fast = [_rounds_to_one_percent(a, EstimatorParams()) for a in graphs]
    assert sum(fast) < 0.75 * sum(plain), (plain, fast)
    ests = [FiedlerEstimator(i, 12, np.random.default_rng(i)) for i in range(12)]
    used = False
    for _ in range(200):
        run_rounds(graphs[0], 1, ests=ests)
        betas = {e._beta for e in ests}
        assert len(betas) == 1  # one recurrence for the team: mixed steps share no eigenvector
        used = used or betas.pop() > 0.0
    assert used and all(e.trusted for e in ests)


def test_momentum_stays_off_while_the_team_reuses_values():
    """A lost message is stood in for by an older value; its error would ring on under momentum, so a
    period whose table counts any reuse turns it off for the team (the same result everywhere)."""
    adj = random_weighted(6, np.random.default_rng(3))
    n = 6
    rng = np.random.default_rng(1)
    ests = [FiedlerEstimator(i, n, np.random.default_rng(i)) for i in range(n)]
    for _ in range(300):
        msgs = {e.robot_id: e.vars() for e in ests}
        for e in ests:
            i = e.robot_id
            heard = {j: msgs[j] for j in range(n) if j != i and adj[i, j] > 0 and rng.random() >= 0.2}
            e.update({j: float(adj[i, j]) for j in range(n) if adj[i, j] > 0}, heard)
        assert all(e._beta == 0.0 for e in ests)
    assert all(e.reused > 0 for e in ests)
    assert max(res.reused for e in ests for res in e._results.values()) > 0


def test_the_order_neighbours_are_heard_in_changes_nothing_to_the_bit():
    # Robot processes hear their neighbours in varying order; the estimate must not depend on it
    # (measured before the fix: two lockstep process runs of the demo apart in lambda2's last bits
    # from tick 1, in position from tick 14). Two identical teams, each robot fed its neighbours in
    # id order in one and in a shuffled order (new ones too) in the other: the same x every round.
    rng = np.random.default_rng(5)
    adj = random_weighted(9, rng)
    n = adj.shape[0]
    a = [FiedlerEstimator(i, n, np.random.default_rng(100 + i)) for i in range(n)]
    b = [FiedlerEstimator(i, n, np.random.default_rng(100 + i)) for i in range(n)]
    order = np.random.default_rng(6)
    for r in range(6 * n):
        msgs_a = {e.robot_id: e.vars() for e in a}
        msgs_b = {e.robot_id: e.vars() for e in b}
        for ea, eb in zip(a, b, strict=True):
            i = ea.robot_id
            ids = [j for j in range(n) if j != i and adj[i, j] > 0]
            if r < 3:  # neighbours first heard one by one over the first rounds, in no id order
                ids = [j for j in ids if j % 3 == r or r == 2]
            shuffled = list(order.permutation(ids))
            ea.update({j: float(adj[i, j]) for j in ids}, {j: msgs_a[j] for j in ids})
            eb.update({j: float(adj[i, j]) for j in shuffled}, {j: msgs_b[j] for j in shuffled})
        assert [e.x for e in a] == [e.x for e in b], r
    assert a[0].lambda2 > 0.0 and [e.lambda2 for e in a] == [e.lambda2 for e in b]  # results came, the same
