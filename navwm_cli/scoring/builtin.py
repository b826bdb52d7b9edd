"""The scorers navwm ships: ``SCORERS`` is what the built-in plugin registers (``register_scorers``).

Registering a class loads nothing: LPIPS weights load when an ``lpips`` scorer is built.
"""

from navwm_cli.scoring.latent_l2 import LatentL2Scorer
from navwm_cli.scoring.lpips import LPIPSScorer
from navwm_cli.scoring.point import PointScorer

SCORERS = [LPIPSScorer, LatentL2Scorer, PointScorer]

__all__ = ["SCORERS", "LPIPSScorer", "LatentL2Scorer", "PointScorer"]
