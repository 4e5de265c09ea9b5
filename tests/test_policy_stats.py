import math

import pytest

from stack.policy.exceptions import PolicyError
from stack.policy.stats import t_interval, wilson_interval, z_value


def test_z_value_is_the_two_sided_normal_quantile():
    assert z_value(0.95) == pytest.approx(1.959964, abs=1e-6)
    assert z_value(0.90) == pytest.approx(1.644854, abs=1e-6)


@pytest.mark.parametrize(
    ("successes", "trials", "low", "high"),
    [
        # Hand-computed from the score formula with z = 1.959964 (and matching published tables).
        (47, 50, 0.83783, 0.97939),
        (5, 10, 0.23659, 0.76341),
        (0, 10, 0.0, 0.27753),
        (10, 10, 0.72247, 1.0),
        (22, 50, 0.31162, 0.57694),
    ],
)
def test_wilson_interval_matches_hand_computed_values(successes, trials, low, high):
    lo, hi = wilson_interval(successes, trials)
    assert lo == pytest.approx(low, abs=5e-5)
    assert hi == pytest.approx(high, abs=5e-5)


def test_wilson_interval_holds_the_rate_and_narrows_with_more_trials():
    for k, n in [(1, 3), (9, 10), (26, 30), (47, 50)]:
        lo, hi = wilson_interval(k, n)
        assert 0.0 <= lo < k / n < hi <= 1.0
    assert wilson_interval(0, 50)[1] < wilson_interval(0, 10)[1]
    lo_10, hi_10 = wilson_interval(5, 10)
    lo_100, hi_100 = wilson_interval(50, 100)
    assert hi_100 - lo_100 < hi_10 - lo_10


@pytest.mark.parametrize(("k", "n"), [(-1, 10), (11, 10), (0, 0)])
def test_wilson_interval_refuses_impossible_counts(k, n):
    with pytest.raises(PolicyError, match="successes <= trials"):
        wilson_interval(k, n)


def test_t_interval_matches_hand_computed_values():
    # mean 0.94, s = 0.04, t(0.975, 2) = 4.302653: half-width 4.302653 * 0.04 / sqrt(3) = 0.099366.
    mean, low, high = t_interval([0.90, 0.94, 0.98])
    assert mean == pytest.approx(0.94)
    assert low == pytest.approx(0.840634, abs=1e-6)
    assert high == pytest.approx(1.039366, abs=1e-6)
    # mean 2.5, s = 1.290994, t(0.975, 3) = 3.182446: half-width 2.054260.
    mean, low, high = t_interval([1.0, 2.0, 3.0, 4.0])
    assert (mean, low, high) == pytest.approx((2.5, 0.445740, 4.554260), abs=1e-6)


def test_t_interval_of_equal_values_is_a_point():
    assert t_interval([0.5, 0.5, 0.5]) == pytest.approx((0.5, 0.5, 0.5))


@pytest.mark.parametrize("values", [[0.9], [], [0.5, math.nan]])
def test_t_interval_refuses_too_few_or_non_finite_values(values):
    with pytest.raises(PolicyError, match="at least two finite values"):
        t_interval(values)


def test_confidence_outside_zero_one_is_refused():
    with pytest.raises(PolicyError, match="confidence"):
        wilson_interval(1, 2, confidence=1.0)
    with pytest.raises(PolicyError, match="confidence"):
        t_interval([1.0, 2.0], confidence=0.0)
