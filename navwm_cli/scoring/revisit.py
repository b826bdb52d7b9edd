"""Scorer wrappers that remember the episode: ``Revisit`` and ``AvoidSeen``.

``Revisit``: a penalty on returning to where the robot has already planned from, for any scorer.

``Revisit(scorer, weight, radius)`` scores like ``scorer`` plus ``weight`` times the
:class:`~navwm_cli.scoring.memory.VisitMemory` density at each candidate's end: one Gaussian bump
of ``radius`` m for every plan made at a place this episode. A cost with a false minimum (an image
goal matched by a look-alike view) otherwise holds the robot there for the rest of its budget; with
the penalty it moves on after a few plans and keeps searching. Wherever a scorer id is given
(``--scorer``, ``--method`` scorers), the options ``revisit=<weight>`` and ``revisit_radius=<m>``
wrap any registered scorer in it: ``latent-l2:pool=8,revisit=0.05``.

``AvoidSeen(scorer, weight)``: ``weight`` times the fraction of a candidate's waypoints from the
first one that drives into an obstacle the robot's real depth frames have shown (the ``point``
scorer's :class:`~navwm_cli.scoring.memory.DepthMap`). A world model's imagined depth may not
stop it at a wall; the map of what was really seen does. Option ``avoid_seen=<weight>``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.memory import DepthMap, VisitMemory, odometry_path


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


class AvoidSeen(GoalScorer):
    """``scorer``'s cost + ``weight`` x the share of each candidate's waypoints from its first drive into a seen obstacle."""

    scorer_id: ClassVar[str] = "avoid-seen"

    def __init__(self, scorer: GoalScorer, weight: float) -> None:
        if isinstance(weight, bool) or not isinstance(weight, int | float) or not np.isfinite(weight) or weight < 0:
            raise ScorerError(f"scorer {getattr(scorer, 'scorer_id', '?')!r}: avoid_seen must be a finite weight >= 0, "
                              f"got {weight!r}")
        self.inner, self.weight = scorer, float(weight)
        self.map = DepthMap()
        self.scorer_id = scorer.scorer_id  # type: ignore[misc]
        self.goal_kind = scorer.goal_kind  # type: ignore[misc]
        self.batch_relative = getattr(scorer, "batch_relative", False)  # type: ignore[misc]

    def encode_goal(self, goal: Any) -> Any:
        return self.inner.encode_goal(goal)

    def reset(self) -> None:
        self.inner.reset()
        self.map.reset()

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        self.inner.observe(rgb, depth, pose, robot)
        if depth is not None:
            self.map.integrate(depth, pose, robot)

    def score(self, imagination: Imagination, goal_state: Any) -> np.ndarray:
        costs = np.asarray(self.inner.score(imagination, goal_state), dtype=np.float64)
        if not self.map.occupied.any():
            return costs
        hit = np.maximum.accumulate(self.map.entering(odometry_path(imagination)), axis=1)  # (N, L) from the first hit on
        return costs + self.weight * hit.mean(axis=1)
