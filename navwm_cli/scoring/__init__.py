"""Goal scorers: the ``GoalScorer`` contract, built-in scorers, and weighted combinations.

The built-in scorer classes are in ``navwm_cli.scoring.builtin`` (``SCORERS``); importing this
package does not import them (nor torch).
"""

from navwm_cli.scoring.base import GOAL_KINDS, GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.combine import NORMALIZATIONS, WeightedScorer

__all__ = ["GOAL_KINDS", "NORMALIZATIONS", "GoalScorer", "Imagination", "ScorerError", "WeightedScorer"]
