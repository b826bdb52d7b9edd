"""How well costs order the candidates of one state for one goal (the goal-progress critic's measures).

:func:`rank_quality` takes each group's costs and true geodesic distances: the within-group rank
correlation (Spearman), the regret of taking the cheapest candidate (metres), and the share of
groups whose cheapest candidate is within :data:`NEAR_BEST` of the best. :func:`auc` is the area
under the ROC curve (a contact head's). ``navwm critic evaluate`` (:mod:`navwm_cli.evaluation.critic`)
and the critic's training probe report them.
"""

from __future__ import annotations

import numpy as np

from navwm_cli.metrics.distance import average_ranks, rank_correlation

NEAR_BEST = 0.25  # metres: a cheapest candidate this close to the best counts as top-1


def rank_quality(costs: np.ndarray, labels: np.ndarray, clusters: np.ndarray | None = None,
                 resamples: int = 1000, seed: int = 0) -> dict[str, float]:
    """Mean within-group spearman, regret and top-1 share of ``costs`` (G, N) against true ``labels`` (G, N).

    With ``clusters`` (G,), the groups' start states, also the 95 % interval of the mean spearman
    and regret (``spearman_lo`` / ``_hi``, ``regret_lo`` / ``_hi``) by resampling whole states: the
    groups of one state share its candidates and are not independent."""
    costs, labels = np.asarray(costs, np.float64), np.asarray(labels, np.float64)
    rho = np.array([rank_correlation(c, t) if np.ptp(t) > 0 else np.nan for c, t in zip(costs, labels, strict=True)])
    chosen = labels[np.arange(len(labels)), np.argmin(costs, axis=1)]
    regret = chosen - labels.min(axis=1)
    out = {"spearman": float(np.nanmean(rho)) if np.isfinite(rho).any() else float("nan"),
           "regret": float(regret.mean()), "top1": float((regret <= NEAR_BEST).mean()), "groups": len(costs)}
    if clusters is not None and len(costs):
        ids, index = np.unique(np.asarray(clusters), return_inverse=True)
        valid = np.isfinite(rho)
        # per state: sums and counts, so a resample of states is a weighted sum
        rho_sum = np.bincount(index, np.where(valid, rho, 0.0), len(ids))
        rho_n = np.bincount(index, valid.astype(np.float64), len(ids))
        reg_sum, reg_n = np.bincount(index, regret, len(ids)), np.bincount(index, minlength=len(ids)).astype(np.float64)
        draws = np.random.default_rng(seed).multinomial(len(ids), np.full(len(ids), 1.0 / len(ids)), size=resamples)
        with np.errstate(invalid="ignore", divide="ignore"):
            rhos_b = (draws @ rho_sum) / (draws @ rho_n)
            regrets_b = (draws @ reg_sum) / (draws @ reg_n)
        for name, b in (("spearman", rhos_b), ("regret", regrets_b)):
            lo, hi = np.nanpercentile(b, [2.5, 97.5]) if np.isfinite(b).any() else (np.nan, np.nan)
            out[f"{name}_lo"], out[f"{name}_hi"] = float(lo), float(hi)
    return out


def auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for ``positive`` (the Mann-Whitney statistic); nan if one class."""
    scores, positive = np.asarray(scores, np.float64).ravel(), np.asarray(positive, bool).ravel()
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if not n_pos or not n_neg:
        return float("nan")
    r = average_ranks(scores)
    return float((r[positive].sum() - n_pos * (n_pos - 1) / 2) / (n_pos * n_neg))


__all__ = ["NEAR_BEST", "auc", "rank_quality"]
