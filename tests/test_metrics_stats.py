"""Intervals and paired tests of the closed-loop report, against numbers worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navwm_cli.metrics.stats import (
    binomial_two_sided,
    bootstrap_mean_interval,
    mcnemar_exact,
    paired_difference_interval,
    wilson_interval,
)


def test_wilson_seven_of_ten_by_hand():
    # p = 0.7, z^2 = 3.8415: centre (0.7 + 0.19207) / 1.38415 = 0.64450,
    # half 1.95996 * sqrt(0.021 + 0.0096037) / 1.38415 = 0.24772 -> [0.3968, 0.8922]
    lo, hi = wilson_interval(7, 10)
    assert lo == pytest.approx(0.3968, abs=1e-4) and hi == pytest.approx(0.8922, abs=1e-4)


def test_wilson_edges_stay_inside_zero_one():
    lo, hi = wilson_interval(0, 30)
    assert lo == 0.0 and hi == pytest.approx(3.8415 / (30 + 3.8415), abs=1e-4)  # z^2 / (n + z^2) at 0 successes
    lo, hi = wilson_interval(30, 30)
    assert hi == 1.0 and lo == pytest.approx(30 / (30 + 3.8415), abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError, match="0 <= successes <= n"):
        wilson_interval(11, 10)


def test_mcnemar_six_wins_eight_losses_by_hand():
    # Binomial(14, 1/2): P(X <= 6) = (1 + 14 + 91 + 364 + 1001 + 2002 + 3003) / 16384 = 6476 / 16384
    assert mcnemar_exact(6, 8) == pytest.approx(2 * 6476 / 16384)
    assert round(mcnemar_exact(6, 8), 2) == 0.79
    assert mcnemar_exact(8, 6) == mcnemar_exact(6, 8)


def test_mcnemar_lopsided_and_empty():
    assert mcnemar_exact(6, 0) == pytest.approx(2 / 64)  # 0.03125: six wins and no loss
    assert mcnemar_exact(13, 2) == pytest.approx(2 * (1 + 15 + 105) / 2**15)
    assert mcnemar_exact(0, 0) == 1.0 and binomial_two_sided(5, 10) == 1.0
    with pytest.raises(ValueError, match=">= 0"):
        mcnemar_exact(-1, 2)


def test_bootstrap_is_seeded_and_brackets_the_mean():
    values = [0.0] * 10 + [0.8] * 10 + [1.0] * 10
    a, b = bootstrap_mean_interval(values), bootstrap_mean_interval(values)
    assert a == b
    assert a[0] < np.mean(values) < a[1]
    # about the normal interval: mean 0.6, sd 0.4427 (population), se 0.0808 -> +-0.158
    assert a[1] - a[0] == pytest.approx(2 * 1.96 * np.std(values) / np.sqrt(30), rel=0.15)
    assert bootstrap_mean_interval([0.5] * 5) == (0.5, 0.5)


def test_paired_difference_interval_properties():
    lo, hi = paired_difference_interval(10, 3, 3, 14)
    assert lo == pytest.approx(-hi) and lo < 0 < hi  # no difference: symmetric about 0
    lo, hi = paired_difference_interval(5, 12, 0, 13)  # twelve wins, no loss
    assert 0 < lo < 12 / 30 < hi <= 1
    assert paired_difference_interval(0, 30, 0, 0)[1] == 1.0  # clipped


def test_paired_difference_interval_covers_the_truth():
    """Newcombe's interval keeps about 95 % coverage at 30 paired episodes: 0.947 here, where
    dropping the continuity correction gives 0.93, a wrong sign of the correlation 0.99 and no
    correlation term 0.98."""
    rng = np.random.default_rng(0)
    probs = np.array([0.35, 0.25, 0.10, 0.30])  # both, only first, only second, neither
    truth = probs[1] - probs[2]
    hits = 0
    trials = 2000
    for counts in rng.multinomial(30, probs, size=trials):
        lo, hi = paired_difference_interval(*(int(c) for c in counts))
        hits += lo <= truth <= hi
    assert 0.935 <= hits / trials <= 0.965
