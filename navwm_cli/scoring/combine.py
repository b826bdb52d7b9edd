"""Weighted combination of scorers, so goals of different kinds can be mixed.

``WeightedScorer([(scorer, weight, goal_state), ...])`` scores a batch with every term and returns
``sum_k weight_k * normalise_k(costs_k)``. Each term carries its own, already encoded, goal state
(``scorer.encode_goal(goal)``; ``WeightedScorer.from_goals`` does the encoding), so a language
goal and a point goal can sit side by side; ``score`` ignores its own ``goal_state`` argument.

Normalisation, per term (a fourth tuple element) or for all terms (``normalize=``), makes costs
of different units comparable before weighting. All of them except ``none`` are computed across
the N candidates of the batch, so the combination is then ``batch_relative`` (a candidate's cost
depends on the others; chunked scoring no longer equals unchunked, which the planner tolerates
because it scores each CEM iteration in one call):

- ``"none"``: raw costs;
- ``"rank"``: the candidate's rank among the N, scaled to [0, 1] (0 best; ties share their mean
  rank; a batch of one gets 0). Robust to outliers and to each scorer's scale;
- ``"zscore"``: ``(c - mean) / std`` over the batch (0 where all costs are equal).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError, observe_scorer, reset_scorer

NORMALIZATIONS = ("none", "rank", "zscore")
_ALIASES = {"z-score": "zscore", "z": "zscore", None: "none"}


def _check_norm(value: Any) -> str:
    value = _ALIASES.get(value, value)
    if value not in NORMALIZATIONS:
        raise ScorerError(f"weighted scorer: normalize must be one of {NORMALIZATIONS}, got {value!r}")
    return value


def normalise(costs: np.ndarray, how: str) -> np.ndarray:
    """Normalise (N,) costs across the batch: ``none``, ``rank`` or ``zscore`` (module docstring)."""
    costs = np.asarray(costs, dtype=np.float64)
    if how == "none":
        return costs
    if how == "rank":
        n = len(costs)
        if n < 2:
            return np.zeros(n)
        order = np.argsort(costs, kind="stable")
        ranks = np.empty(n)
        ranks[order] = np.arange(n, dtype=np.float64)
        _, inverse = np.unique(costs, return_inverse=True)
        ranks = np.bincount(inverse, ranks) / np.bincount(inverse)  # mean rank within each tie group
        return ranks[inverse] / (n - 1)
    std = costs.std()
    return (costs - costs.mean()) / std if std > 1e-12 * max(1.0, float(np.abs(costs).max())) else np.zeros_like(costs)


class WeightedScorer(GoalScorer):
    """Weighted sum of several scorers' costs, each with its own goal state and normalisation."""

    scorer_id: ClassVar[str] = "weighted"
    goal_kind: ClassVar[str] = "mixed"  # each term has its own goal kind

    def __init__(self, terms: Sequence[tuple[Any, ...]], normalize: str = "none") -> None:
        default = _check_norm(normalize)
        if not terms:
            raise ScorerError("weighted scorer: needs at least one (scorer, weight, goal_state) term")
        self.terms: list[tuple[Any, float, Any, str]] = []
        for k, term in enumerate(terms):
            if not isinstance(term, tuple | list) or len(term) not in (3, 4):
                raise ScorerError(f"weighted scorer: term {k} must be (scorer, weight, goal_state[, normalize]), "
                                  f"got {term!r}")
            scorer, weight, goal_state = term[:3]
            if not hasattr(scorer, "score"):
                raise ScorerError(f"weighted scorer: term {k} has no scorer (got {type(scorer).__name__})")
            if isinstance(weight, bool) or not isinstance(weight, int | float) or not np.isfinite(weight):
                raise ScorerError(f"weighted scorer: term {k} ({_sid(scorer)}) weight must be a finite number, "
                                  f"got {weight!r}")
            norm = _check_norm(term[3]) if len(term) == 4 else default
            self.terms.append((scorer, float(weight), goal_state, norm))
        self.batch_relative = any(n != "none" or getattr(s, "batch_relative", False) for s, _, _, n in self.terms)

    @classmethod
    def from_goals(cls, terms: Sequence[tuple[Any, ...]], normalize: str = "none") -> WeightedScorer:
        """Like the constructor, but with raw goals: ``(scorer, weight, goal[, normalize])``, encoded here."""
        encoded = []
        for term in terms:
            if not isinstance(term, tuple | list) or len(term) not in (3, 4) or not hasattr(term[0], "encode_goal"):
                raise ScorerError(f"weighted scorer: each term must be (scorer, weight, goal[, normalize]), got {term!r}")
            encoded.append((term[0], term[1], term[0].encode_goal(term[2]), *term[3:]))
        return cls(encoded, normalize=normalize)

    def encode_goal(self, goal: Any = None) -> None:
        """Nothing to encode: every term holds its own goal state."""
        return None

    def reset(self) -> None:
        """Reset every term (see ``GoalScorer.reset``)."""
        for scorer, *_ in self.terms:
            reset_scorer(scorer)

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        """Pass the real frame to every term (see ``GoalScorer.observe``)."""
        for scorer, *_ in self.terms:
            observe_scorer(scorer, rgb, depth, pose, robot)

    def parts(self, imagination: Imagination) -> np.ndarray:
        """(K, N) raw costs of the K terms, before normalisation and weights (for logs and plots)."""
        n = len(imagination)
        rows = []
        for scorer, _, goal_state, _ in self.terms:
            c = np.asarray(scorer.score(imagination, goal_state), dtype=np.float64)
            if c.shape != (n,):
                raise ScorerError(f"weighted scorer: {_sid(scorer)} returned costs of shape {c.shape} for {n} candidates")
            if not np.isfinite(c).all():
                raise ScorerError(f"weighted scorer: {_sid(scorer)} returned non-finite costs {c[~np.isfinite(c)][:3]}")
            rows.append(c)
        return np.stack(rows)

    def score(self, imagination: Imagination, goal_state: Any = None) -> np.ndarray:
        total = np.zeros(len(imagination))
        for (_, weight, _, norm), costs in zip(self.terms, self.parts(imagination), strict=True):
            total += weight * normalise(costs, norm)
        return total


def _sid(scorer: Any) -> str:
    return repr(getattr(scorer, "scorer_id", type(scorer).__name__))
