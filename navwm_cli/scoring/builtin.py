"""The scorers navwm ships: ``SCORERS`` is what the built-in plugin registers (``register_scorers``).

Registering a class loads nothing: LPIPS weights load when an ``lpips`` scorer is built,
the goal network when a ``distance`` scorer is.
"""

from navwm_cli.scoring.distance import DistanceScorer
from navwm_cli.scoring.latent_l2 import LatentL2Scorer
from navwm_cli.scoring.lpips import LPIPSScorer
from navwm_cli.scoring.point import PointScorer

SCORERS = [LPIPSScorer, LatentL2Scorer, DistanceScorer, PointScorer]

__all__ = ["SCORERS", "DistanceScorer", "LPIPSScorer", "LatentL2Scorer", "PointScorer"]
