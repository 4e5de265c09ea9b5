"""Confidence intervals of success rates: Wilson's for one run's trials, Student's t across seeds.

A grasp test is a binomial experiment: ``k`` successes in ``n`` independent episodes. Within one run
the 95% interval of the success probability is Wilson's score interval, which stays inside [0, 1]
and keeps its coverage at rates near 0 or 1 (where the normal approximation collapses to a point).
Across training seeds, each run gives one success rate; the interval of the mean rate over seeds
is Student's t interval, which carries the seed-to-seed variation of training as well.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from scipy import stats

from stack.policy.exceptions import PolicyError

CONFIDENCE = 0.95
"""Confidence level of every interval in the reports."""


def z_value(confidence: float = CONFIDENCE) -> float:
    """Two-sided standard normal quantile: 1.95996... for 0.95."""
    _check_confidence(confidence)
    return float(stats.norm.ppf(0.5 + confidence / 2.0))


def wilson_interval(successes: int, trials: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial success probability.

    With p = k / n and z the two-sided normal quantile::

        centre = (p + z^2 / (2n)) / (1 + z^2 / n)
        half   = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / (4 n^2))

    Args:
        successes: k, the number of successful trials, 0 <= k <= n.
        trials: n, the number of trials, n >= 1.
        confidence: two-sided confidence level in (0, 1).

    Returns:
        (low, high), both in [0, 1].

    Raises:
        PolicyError: when n < 1 or k is outside [0, n].
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise PolicyError(
            f"wilson_interval needs 0 <= successes <= trials and trials >= 1; got {successes}/{trials}"
        )
    z = z_value(confidence)
    n = float(trials)
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denominator
    half = z / denominator * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n))
    # The exact bounds at k = 0 and k = n are 0 and 1; rounding must not move them inside.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """Student's t interval of the mean of ``values`` (one value per training seed).

    mean +- t_{(1 + c) / 2, m - 1} * s / sqrt(m), with s the sample standard deviation (ddof 1) of the
    m values. The bounds are not clipped: clip them to [0, 1] where the values are rates.

    Args:
        values: m >= 2 finite samples.
        confidence: two-sided confidence level in (0, 1).

    Returns:
        (mean, low, high).

    Raises:
        PolicyError: with fewer than two values (no spread to estimate) or a non-finite one.
    """
    _check_confidence(confidence)
    data = [float(v) for v in values]
    if len(data) < 2 or not all(math.isfinite(v) for v in data):
        raise PolicyError(
            f"t_interval needs at least two finite values, got {data}; run at least two seeds per mode"
        )
    m = len(data)
    mean = sum(data) / m
    sd = math.sqrt(sum((v - mean) ** 2 for v in data) / (m - 1))
    half = float(stats.t.ppf(0.5 + confidence / 2.0, m - 1)) * sd / math.sqrt(m)
    return mean, mean - half, mean + half


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise PolicyError(f"confidence must lie in (0, 1), got {confidence}; use 0.95 for 95% intervals")
