"""Intervals and paired tests for closed-loop tables (pure Python and numpy, no scipy).

- :func:`wilson_interval`: the Wilson score interval of a success rate (Wilson 1927), which
  stays inside [0, 1] and keeps its coverage at 10-50 episodes where the normal (Wald) interval
  does not.
- :func:`bootstrap_mean_interval`: the percentile bootstrap of a mean (SPL), seeded, so the same
  records give the same interval.
- :func:`mcnemar_exact`: the exact two-sided McNemar test of paired successes, i.e. the binomial
  test of the discordant pairs (wins against losses) with p = 1/2.
- :func:`paired_difference_interval`: Newcombe's (1998) method 10 interval for the difference of
  two paired success rates, from Wilson intervals of each rate and the pairs' (continuity-corrected)
  correlation; about 95 % coverage at 30 paired episodes (``tests/test_metrics_stats.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of ``successes / n``; (nan, nan) for n = 0."""
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def bootstrap_mean_interval(values: Sequence[float], resamples: int = 2000, seed: int = 0,
                            level: float = 0.95) -> tuple[float, float]:
    """The percentile bootstrap interval of the mean of ``values`` (seeded: deterministic)."""
    x = np.asarray(values, dtype=np.float64)  # (n,)
    if x.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)  # (resamples,)
    tail = (1 - level) / 2 * 100
    lo, hi = np.percentile(means, [tail, 100 - tail])
    return float(lo), float(hi)


def binomial_two_sided(k: int, n: int) -> float:
    """The exact two-sided p-value of ``k`` of ``n`` under Binomial(n, 1/2): twice the smaller
    tail, capped at 1 (the distribution is symmetric, so this equals the sum of every outcome at
    most as likely as ``k``)."""
    if n == 0:
        return 1.0
    low = min(k, n - k)
    tail = sum(math.comb(n, i) for i in range(low + 1)) / 2**n
    return min(1.0, 2 * tail)


def mcnemar_exact(wins: int, losses: int) -> float:
    """The exact two-sided McNemar p-value of paired successes: of the episodes where exactly one
    of two methods succeeded, ``wins`` went to the first and ``losses`` to the second."""
    if wins < 0 or losses < 0:
        raise ValueError(f"wins and losses must be >= 0, got {wins} and {losses}")
    return binomial_two_sided(wins, wins + losses)


def paired_difference_interval(both: int, wins: int, losses: int, neither: int,
                               z: float = Z95) -> tuple[float, float]:
    """Newcombe's method 10 interval for SR(first) - SR(second) over paired episodes.

    ``both``: both succeeded, ``wins``: only the first, ``losses``: only the second, ``neither``.
    """
    a, b, c, d = both, wins, losses, neither
    n = a + b + c + d
    if min(a, b, c, d) < 0:
        raise ValueError(f"counts must be >= 0, got {a}, {b}, {c}, {d}")
    if n == 0:
        return float("nan"), float("nan")
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson_interval(a + b, n, z)
    l2, u2 = wilson_interval(a + c, n, z)
    denom = (a + b) * (c + d) * (a + c) * (b + d)
    cross = a * d - b * c
    if cross > 0:  # Newcombe's continuity correction of the pairs' correlation
        cross = max(cross - n / 2, 0.0)
    phi = 0.0 if denom == 0 else cross / math.sqrt(denom)
    theta = p1 - p2
    dl = math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    du = math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return max(-1.0, theta - dl), min(1.0, theta + du)


__all__ = ["Z95", "binomial_two_sided", "bootstrap_mean_interval", "mcnemar_exact", "paired_difference_interval",
           "wilson_interval"]
