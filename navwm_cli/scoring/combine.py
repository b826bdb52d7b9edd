"""The one way scorers combine: a weighted sum, ``sum_k weight_k * normalise_k(costs_k)``.

``WeightedScorer([(scorer, weight), ...])`` sums scorers that judge the planner's goal with
goal-free episode terms (:mod:`navwm_cli.scoring.terms`); it is what a command-line spec with
``+`` builds (``latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen``,
:mod:`navwm_cli.scoring.spec`). Its ``encode_goal(goal)`` encodes the goal once for every such
term. A term may instead carry its own, already encoded, goal state,
``(scorer, weight, goal_state)`` (``WeightedScorer.from_goals`` does the encoding), so a language
goal and a point goal can sit side by side; the planner's goal then goes to no term.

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

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError, feel_scorer, observe_scorer, reset_scorer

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


class _PlannerGoal:
    """A singleton, also through copies (``navwm serve`` deep-copies a scorer per robot session)."""

    def __repr__(self) -> str:
        return "PLANNER_GOAL"

    def __copy__(self) -> _PlannerGoal:
        return self

    def __deepcopy__(self, memo: dict[int, Any]) -> _PlannerGoal:
        return self

    def __reduce__(self) -> str:
        return "PLANNER_GOAL"


#: A term's goal state meaning "the goal the planner gives ``encode_goal``".
PLANNER_GOAL: Any = _PlannerGoal()


class WeightedScorer(GoalScorer):
    """Weighted sum of several scorers' costs (module docstring), each with its goal state and normalisation."""

    scorer_id: ClassVar[str] = "weighted"
    goal_kind: ClassVar[str] = "mixed"  # set per instance where every goal-taking term has one kind

    def __init__(self, terms: Sequence[tuple[Any, ...]], normalize: str = "none", name: str | None = None) -> None:
        default = _check_norm(normalize)
        if not terms:
            raise ScorerError("weighted scorer: needs at least one (scorer, weight[, goal_state]) term")
        self.terms: list[tuple[Any, float, Any, str]] = []
        for k, term in enumerate(terms):
            if not isinstance(term, tuple | list) or len(term) not in (2, 3, 4):
                raise ScorerError(f"weighted scorer: term {k} must be (scorer, weight[, goal_state[, normalize]]), "
                                  f"got {term!r}")
            scorer, weight, goal_state = (*term[:3], PLANNER_GOAL)[:3]
            if not hasattr(scorer, "score"):
                raise ScorerError(f"weighted scorer: term {k} has no scorer (got {type(scorer).__name__})")
            if isinstance(weight, bool) or not isinstance(weight, int | float) or not np.isfinite(weight):
                raise ScorerError(f"weighted scorer: term {k} ({_sid(scorer)}) weight must be a finite number, "
                                  f"got {weight!r}")
            norm = _check_norm(term[3]) if len(term) == 4 else default
            self.terms.append((scorer, float(weight), goal_state, norm))
        self.batch_relative = any(n != "none" or getattr(s, "batch_relative", False) for s, _, _, n in self.terms)
        kinds = {s.goal_kind for s, _, g, _ in self.terms if g is PLANNER_GOAL and s.goal_kind != "any"}
        if len(kinds) > 1:
            raise ScorerError(f"weighted scorer: the terms that take the planner's goal score different kinds of "
                              f"goal ({', '.join(sorted(kinds))}); give each its own goal_state")
        if kinds:
            self.goal_kind = kinds.pop()  # type: ignore[misc]
        if name is not None:
            self.scorer_id = name  # type: ignore[misc]

    @classmethod
    def from_goals(cls, terms: Sequence[tuple[Any, ...]], normalize: str = "none") -> WeightedScorer:
        """Like the constructor, but with raw goals: ``(scorer, weight, goal[, normalize])``, encoded here."""
        encoded = []
        for term in terms:
            if not isinstance(term, tuple | list) or len(term) not in (3, 4) or not hasattr(term[0], "encode_goal"):
                raise ScorerError(f"weighted scorer: each term must be (scorer, weight, goal[, normalize]), got {term!r}")
            encoded.append((term[0], term[1], term[0].encode_goal(term[2]), *term[3:]))
        return cls(encoded, normalize=normalize)

    def encode_goal(self, goal: Any = None) -> list[Any]:
        """Each term's goal state: its own, or ``goal`` encoded by its scorer."""
        return [scorer.encode_goal(goal) if state is PLANNER_GOAL else state for scorer, _, state, _ in self.terms]

    def goal_part(self) -> Any:
        """The combination without its goal-free terms (localisation against images wants only the
        image cost): the scorer itself when one term with weight 1 is left."""
        kept = [t for t in self.terms if t[0].goal_kind != "any"]
        if len(kept) == 1 and kept[0][1] == 1.0 and kept[0][3] == "none":
            return kept[0][0]
        return WeightedScorer(kept) if kept else self

    def reset(self) -> None:
        """Reset every term (see ``GoalScorer.reset``)."""
        for scorer, *_ in self.terms:
            reset_scorer(scorer)

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        """Pass the real frame to every term (see ``GoalScorer.observe``)."""
        for scorer, *_ in self.terms:
            observe_scorer(scorer, rgb, depth, pose, robot)

    def feel(self, points: np.ndarray) -> None:
        """Pass an obstacle the robot felt to every term (see ``GoalScorer.feel``)."""
        for scorer, *_ in self.terms:
            feel_scorer(scorer, points)

    def parts(self, imagination: Imagination, goal_state: Any = None) -> np.ndarray:
        """(K, N) raw costs of the K terms, before normalisation and weights (for logs and plots);
        ``goal_state`` is what ``encode_goal`` returned (None: the terms' own goal states)."""
        n = len(imagination)
        states = goal_state if goal_state is not None else [t[2] for t in self.terms]
        rows = []
        for (scorer, _, _, _), state in zip(self.terms, states, strict=True):
            if state is PLANNER_GOAL:
                raise ScorerError(f"weighted scorer: {_sid(scorer)} scores the planner's goal: pass what "
                                  "encode_goal(goal) returned")
            c = np.asarray(scorer.score(imagination, state), dtype=np.float64)
            if c.shape != (n,):
                raise ScorerError(f"weighted scorer: {_sid(scorer)} returned costs of shape {c.shape} for {n} candidates")
            if not np.isfinite(c).all():
                raise ScorerError(f"weighted scorer: {_sid(scorer)} returned non-finite costs {c[~np.isfinite(c)][:3]}")
            rows.append(c)
        return np.stack(rows)

    def score(self, imagination: Imagination, goal_state: Any = None) -> np.ndarray:
        total = np.zeros(len(imagination))
        for (_, weight, _, norm), costs in zip(self.terms, self.parts(imagination, goal_state), strict=True):
            total += weight * normalise(costs, norm)
        return total


def _sid(scorer: Any) -> str:
    return repr(getattr(scorer, "scorer_id", type(scorer).__name__))
