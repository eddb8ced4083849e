"""The distributed estimator under lost messages: reuse, flooded results, damped delayed edges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from realm_swarm.connectivity import fiedler
from realm_swarm.estimator import EstimatorParams, EstimatorVars, FiedlerEstimator, PeriodResult
from tests.unit.test_estimator import path, random_weighted, run_rounds


def lossy_run(adj: np.ndarray, rounds: int, loss: float, params: EstimatorParams | None = None,
              seed: int = 0) -> tuple[list[FiedlerEstimator], list[float], list[float]]:
    """Every message is lost with probability ``loss``; returns the estimators, the errors of all
    robot-rounds of the second half and those of the trusted ones."""
    n = adj.shape[0]
    rng = np.random.default_rng(seed)
    ests = [FiedlerEstimator(i, n, np.random.default_rng(seed * 1000 + i), params or EstimatorParams())
            for i in range(n)]
    lam = fiedler(adj)[0]
    errors, trusted = [], []
    for r in range(rounds):
        msgs = {e.robot_id: e.vars() for e in ests}
        for e in ests:
            i = e.robot_id
            heard = {j: msgs[j] for j in range(n) if j != i and adj[i, j] > 0 and rng.random() >= loss}
            e.update({j: float(adj[i, j]) for j in range(n) if adj[i, j] > 0}, heard)
        if r >= rounds // 2:
            for e in ests:
                err = abs(e.lambda2 - lam) / lam
                errors.append(err)
                if e.trusted:
                    trusted.append(err)
    return ests, errors, trusted


@pytest.mark.parametrize("seed", [0, 1])
def test_estimate_under_20_percent_loss_is_close_and_trusted_estimates_closer(seed):
    adj = random_weighted(6, np.random.default_rng(3))
    _, errors, trusted = lossy_run(adj, 600, 0.2, seed=seed)
    assert len(trusted) / len(errors) > 0.08
    assert np.percentile(trusted, 95) < 0.08
    assert np.median(errors) < 0.03


def test_reusing_last_values_beats_dropping_the_round():
    """The reuse is what makes the difference: without it (reuse_rounds = 0) the same losses
    leave the estimate far off and never trusted."""
    adj = random_weighted(6, np.random.default_rng(3))
    _, err_reuse, tr_reuse = lossy_run(adj, 600, 0.2)
    _, err_drop, tr_drop = lossy_run(adj, 600, 0.2, EstimatorParams(reuse_rounds=0))
    assert np.median(err_reuse) < 0.25 * np.median(err_drop)
    assert len(tr_reuse) > 2 * len(tr_drop) + 50


def test_an_estimate_far_above_fiedlers_bound_is_not_trusted():
    """lambda2 <= n / (n - 1) min degree: a quotient far above it comes from another mode (the
    iterate settled on lambda_max under delayed values), however small its residual."""
    ests = run_rounds(path(4), 200)
    assert all(e.trusted for e in ests)
    e = ests[0]
    top = PeriodResult(e._est_period + 1, e.gen, 0.0, 1.0, 1.0, 3.4, 0.01, 2.0, 1.0)  # lambda_max of P4
    e._learn(top)
    assert e.lambda2 == 3.4 and not e.trusted
    ok = PeriodResult(e._est_period + 1, e.gen, 0.0, 1.0, 1.0, 0.59, 0.01, 2.0, 1.0)
    e._learn(ok)
    assert e._bounded
    run_rounds(path(4), 12, ests=ests)
    assert all(e.trusted for e in ests)  # real results again


def test_a_well_connected_team_under_loss_keeps_its_step_small_enough_to_reuse_values():
    """Regression: K4 has 1 - eps lambda2 = 0.33 at eps = 0.499 / degree, so a value one round old
    was 3x the current one; under 20 % loss the estimate went to 2-10x lambda2."""
    adj = np.ones((4, 4)) - np.eye(4)
    ests, errors, _ = lossy_run(adj, 400, 0.2, seed=2)
    assert all(e._eps * e.lambda2 <= 0.27 for e in ests)  # eps is from the result before the newest
    assert np.median(errors) < 0.05 and np.percentile(errors, 95) < 0.2
    _, errors_fast, _ = lossy_run(adj, 400, 0.2, EstimatorParams(max_step=1.0), seed=2)
    assert np.median(errors_fast) > 5 * np.median(errors)


def test_lossless_runs_are_unchanged_by_the_loss_machinery():
    adj = path(5)
    ests = run_rounds(adj, 300)
    assert all(e.reused == 0 and e.resyncs == 0 for e in ests)
    assert all(e.trusted and e.lambda2 == pytest.approx(2 - 2 * math.cos(math.pi / 5), rel=1e-9) for e in ests)


def test_a_robot_with_an_incomplete_table_takes_the_neighbours_result():
    """Robot 0 (end of a path) misses every message of one period's flooding rounds: its own
    table is incomplete, but robot 1's result reaches it a round later, identical."""
    adj = path(4)
    ests = run_rounds(adj, 200)
    lam = 2 - 2 * math.cos(math.pi / 4)
    start = ests[0].round
    assert start % 4 == 0
    for r in range(start, start + 5):
        msgs = {e.robot_id: e.vars() for e in ests}
        for e in ests:
            i = e.robot_id
            heard = {j: msgs[j] for j in (i - 1, i + 1) if j in msgs and not (i == 0 and r < start + 4)}
            e.update({j: 1.0 for j in (i - 1, i + 1) if 0 <= j < 4}, heard, reusable=())
        if r == start + 3:
            assert not ests[0].complete and ests[1].complete
    period = start // 4
    assert ests[0]._est_period == period == ests[1]._est_period
    # The same numbers as robot 1's (robot 0's one-sided steps make them differ from lam a little).
    assert ests[0].lambda2 == ests[1].lambda2 == pytest.approx(lam, rel=0.5)
    assert ests[0].residual == ests[1].residual and ests[0].gen == ests[1].gen


def test_variables_older_than_reuse_rounds_or_not_reusable_are_not_used():
    est = FiedlerEstimator(0, 2, np.random.default_rng(0), EstimatorParams(reuse_rounds=2))
    est.x = 1.0
    old = EstimatorVars(1, 0, 0, 5.0, {})
    est.update({1: 1.0}, {1: old})  # round 0: fresh
    assert est.reused == 0
    x_before = est.x
    est.update({1: 1.0}, {}, reusable=())  # round 1: robot 1 not reusable (its state is stale)
    assert est.x == x_before and est.reused == 0
    est.update({1: 1.0}, {})  # round 2: reused (2 rounds old)
    assert est.reused == 1 and est.x != x_before
    x_before = est.x
    est.update({1: 1.0}, {})  # round 3: 3 rounds old: dropped
    assert est.reused == 1 and est.x == x_before


def test_variables_from_the_future_or_another_epoch_are_ignored():
    est = FiedlerEstimator(0, 2, np.random.default_rng(0))
    est.x = 1.0
    est.update({1: 1.0}, {1: EstimatorVars(1, 0, 7, 5.0, {})})
    est.update({1: 1.0}, {1: EstimatorVars(1, 3, 1, 5.0, {})})
    assert est.x == 1.0 and not est._heard


def test_a_neighbour_one_deflation_behind_is_carried_forward_exactly():
    est = FiedlerEstimator(0, 2, np.random.default_rng(0))
    est._affine = {4: (-1, 0.5, 0.25)}
    est.gen = 4
    assert est._carry(2.5, -1) == pytest.approx((2.5 - 0.5) * 0.25)
    assert est._carry(2.5, 4) == 2.5
    assert est._carry(2.5, 5) is None  # ahead of us: unknown
    assert est._carry(2.5, 2) is None  # a generation not on our chain


def test_a_collapsed_result_from_a_neighbour_restarts_the_iterate():
    est = FiedlerEstimator(0, 2, np.random.default_rng(0))
    collapsed = PeriodResult(3, -1, 0.0, 0.0, 0.0, 0.0, math.inf, 1.0, 1.0)
    est.round = 16
    x0 = est.x
    est.update({1: 1.0}, {1: EstimatorVars(1, 0, 16, 0.0, {}, results=(collapsed,))})
    assert est.gen == 3 and est.x != x0 and not est.trusted
