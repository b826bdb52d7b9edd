"""Goal scorers: the ``GoalScorer`` contract, built-in scorers, and weighted combinations."""

from navwm_cli.scoring.base import GOAL_KINDS, GoalScorer, Imagination, ScorerError

__all__ = ["GOAL_KINDS", "GoalScorer", "Imagination", "ScorerError"]
