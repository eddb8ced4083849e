import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from realm_swarm.weights import alpha_comm, beta_los, fusion, gamma_star, softmin

finite = st.floats(min_value=0.0, max_value=50.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(a=finite, b=finite, c=st.floats(min_value=0.0, max_value=20.0))
def test_fusion_is_symmetric_and_between_min_and_mean(a, b, c):
    if a + b + 2 * c <= 1e-9:
        return
    f_ab = fusion(a, b, c)[0]
    f_ba = fusion(b, a, c)[0]
    assert f_ab == pytest.approx(f_ba, rel=1e-12, abs=1e-12)
    assert min(a, b) - 1e-9 <= f_ab <= (a + b) / 2 + 1e-9


@settings(max_examples=200, deadline=None)
@given(a=st.floats(0.01, 20), b=st.floats(0.01, 20), c=st.floats(0.0, 10.0))
def test_fusion_partials_match_differences(a, b, c):
    _, da, db = fusion(a, b, c)
    h = 1e-6
    assert da == pytest.approx((fusion(a + h, b, c)[0] - fusion(a - h, b, c)[0]) / (2 * h), rel=1e-5, abs=1e-8)
    assert db == pytest.approx((fusion(a, b + h, c)[0] - fusion(a, b - h, c)[0]) / (2 * h), rel=1e-5, abs=1e-8)


@settings(max_examples=200, deadline=None)
@given(a=st.floats(-5, 20), b=st.floats(-5, 20), beta=st.floats(0.1, 10))
def test_softmin_partials_match_differences_and_lower_bound_min(a, b, beta):
    value, da, db = softmin(a, b, beta)
    h = 1e-6
    assert da == pytest.approx((softmin(a + h, b, beta)[0] - softmin(a - h, b, beta)[0]) / (2 * h), abs=1e-6)
    assert db == pytest.approx(1 - da)
    assert value <= min(a, b) + 1e-12


def test_fusion_gradient_is_less_imbalanced_than_softmin_for_imbalanced_inputs():
    # Fig. 6: with one robot far more urgent (small dhat), softmin gives the other one
    # almost no gradient; eq. (6) keeps a share. Numbers at c = 3 and beta = 3.
    rows = []
    for small, large in [(0.5, 3.0), (0.3, 6.0), (1.0, 10.0), (0.2, 4.0)]:
        _, f_small, f_large = fusion(small, large, 3.0)
        _, s_small, s_large = softmin(small, large, 3.0)
        rows.append((f_large / f_small, s_large / s_small))
    for fused_ratio, softmin_ratio in rows:
        assert fused_ratio > 10 * softmin_ratio
        assert fused_ratio > 0.05  # (1, 10): (4/13)^2 = 0.095; softmin: 1.9e-12
    # e.g. (0.5, 3.0): fusion 0.340 vs softmin 5.5e-4
    assert rows[0][0] == pytest.approx((0.5 + 3) ** 2 / (3 + 3) ** 2)


def test_fusion_rejects_inputs_outside_its_domain():
    with pytest.raises(ValueError, match="fusion"):
        fusion(-2.0, -2.0, 1.0)


@pytest.mark.parametrize(
    "fn, lo, hi, k", [(alpha_comm, 10, 14, 1.0), (gamma_star, 0.5, 1.2, 2.0), (beta_los, 0.2, 4.0, 1.5)]
)
def test_ramps_have_the_right_ends_and_matching_derivatives(fn, lo, hi, k):
    xs = np.linspace(lo - 1, hi + 1, 401)
    value, slope = fn(xs, lo, hi, k)
    assert np.all((value >= -1e-15) & (value <= k + 1e-15))
    h = 1e-7
    inner = (xs > lo + 1e-3) & (xs < hi - 1e-3)
    fd = (fn(xs + h, lo, hi, k)[0] - fn(xs - h, lo, hi, k)[0]) / (2 * h)
    np.testing.assert_allclose(slope[inner], fd[inner], rtol=1e-5, atol=1e-7)
    assert value[xs < lo][0] == pytest.approx(k if fn is alpha_comm else 0.0)
    assert value[xs > hi][-1] == pytest.approx(0.0 if fn is alpha_comm else k)
    # the argument is pi (x - lo)/(hi - lo): half way is k/2
    assert fn((lo + hi) / 2, lo, hi, k)[0] == pytest.approx(k / 2)
