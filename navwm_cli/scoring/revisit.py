"""A penalty on returning to where the robot has already planned from, for any scorer.

``Revisit(scorer, weight, radius)`` scores like ``scorer`` plus ``weight`` times the
:class:`~navwm_cli.scoring.memory.VisitMemory` density at each candidate's end: one Gaussian bump
of ``radius`` m for every plan made at a place this episode. A cost with a false minimum (an image
goal matched by a look-alike view) otherwise holds the robot there for the rest of its budget; with
the penalty it moves on after a few plans and keeps searching. Wherever a scorer id is given
(``--scorer``, ``--method`` scorers), the options ``revisit=<weight>`` and ``revisit_radius=<m>``
wrap any registered scorer in it: ``latent-l2:pool=8,revisit=0.05``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.memory import VisitMemory


class Revisit(GoalScorer):
    """``scorer``'s cost + ``weight`` x the visit density at each candidate's end point."""

    scorer_id: ClassVar[str] = "revisit"

    def __init__(self, scorer: GoalScorer, weight: float, radius: float = 0.3) -> None:
        if isinstance(weight, bool) or not isinstance(weight, int | float) or not np.isfinite(weight) or weight < 0:
            raise ScorerError(f"scorer {getattr(scorer, 'scorer_id', '?')!r}: revisit must be a finite weight >= 0, "
                              f"got {weight!r}")
        self.inner, self.weight = scorer, float(weight)
        self.visits = VisitMemory(radius)
        self.scorer_id = scorer.scorer_id  # type: ignore[misc]  # reports as the scorer it wraps
        self.goal_kind = scorer.goal_kind  # type: ignore[misc]
        self.batch_relative = getattr(scorer, "batch_relative", False)  # type: ignore[misc]

    def encode_goal(self, goal: Any) -> Any:
        return self.inner.encode_goal(goal)

    def reset(self) -> None:
        self.inner.reset()
        self.visits.reset()

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        self.inner.observe(rgb, depth, pose, robot)
        self.visits.add(pose)

    def score(self, imagination: Imagination, goal_state: Any) -> np.ndarray:
        costs = np.asarray(self.inner.score(imagination, goal_state), dtype=np.float64)
        return costs + self.weight * self.visits.density(imagination.endpoints_odom())
