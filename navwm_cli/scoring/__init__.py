"""Goal scorers: the ``GoalScorer`` contract, typed options, episode terms, and the one way to combine them.

The built-in scorer classes are in ``navwm_cli.scoring.builtin`` (``SCORERS``, ``TERMS``); importing
this package does not import them (nor torch).
"""

from navwm_cli.scoring.base import GOAL_KINDS, GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.combine import NORMALIZATIONS, WeightedScorer
from navwm_cli.scoring.options import ScorerOptions, option
from navwm_cli.scoring.spec import ScorerSpec, TermSpec
from navwm_cli.scoring.terms import EpisodeTerm

__all__ = ["GOAL_KINDS", "NORMALIZATIONS", "EpisodeTerm", "GoalScorer", "Imagination", "ScorerError", "ScorerOptions",
           "ScorerSpec", "TermSpec", "WeightedScorer", "option"]
