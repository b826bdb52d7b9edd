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

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError, observe_scorer, reset_scorer
from navwm_cli.scoring.memory import DepthMap, VisitMemory


class EpisodeWrapper(GoalScorer):
    """A scorer wrapped with a weighted penalty from a per-episode memory; reports as the scorer it wraps.

    Subclasses set ``option`` (the spec option's name), build their memory in ``__init__`` and
    implement ``forget``, ``remember`` and ``penalty``.
    """

    option: ClassVar[str]

    def __init__(self, scorer: GoalScorer, weight: float) -> None:
        if isinstance(weight, bool) or not isinstance(weight, int | float) or not np.isfinite(weight) or weight < 0:
            raise ScorerError(f"scorer {getattr(scorer, 'scorer_id', '?')!r}: {self.option} must be a finite "
                              f"weight >= 0, got {weight!r}")
        self.inner, self.weight = scorer, float(weight)
        self.scorer_id = scorer.scorer_id  # type: ignore[misc]
        self.goal_kind = scorer.goal_kind  # type: ignore[misc]
        self.batch_relative = getattr(scorer, "batch_relative", False)  # type: ignore[misc]

    def encode_goal(self, goal: Any) -> Any:
        return self.inner.encode_goal(goal)

    def reset(self) -> None:
        reset_scorer(self.inner)
        self.forget()

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        observe_scorer(self.inner, rgb, depth, pose, robot)
        self.remember(depth, pose, robot)

    def score(self, imagination: Imagination, goal_state: Any) -> np.ndarray:
        costs = np.asarray(self.inner.score(imagination, goal_state), dtype=np.float64)
        return costs + self.weight * self.penalty(imagination)

    def forget(self) -> None:
        raise NotImplementedError

    def remember(self, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        raise NotImplementedError

    def penalty(self, imagination: Imagination) -> np.ndarray:
        raise NotImplementedError


class Revisit(EpisodeWrapper):
    """``scorer``'s cost + ``weight`` x the visit density at each candidate's end point."""

    option: ClassVar[str] = "revisit"

    def __init__(self, scorer: GoalScorer, weight: float, radius: float = 0.3) -> None:
        super().__init__(scorer, weight)
        self.visits = VisitMemory(radius)

    def forget(self) -> None:
        self.visits.reset()

    def remember(self, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        self.visits.add(pose)

    def penalty(self, imagination: Imagination) -> np.ndarray:
        return self.visits.density(imagination.endpoints_odom())


class AvoidSeen(EpisodeWrapper):
    """``scorer``'s cost + ``weight`` x the share of each candidate's waypoints from its first drive into a seen obstacle."""

    option: ClassVar[str] = "avoid_seen"

    def __init__(self, scorer: GoalScorer, weight: float) -> None:
        super().__init__(scorer, weight)
        self.map = DepthMap()

    def forget(self) -> None:
        self.map.reset()

    def remember(self, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        if depth is not None:
            self.map.integrate(depth, pose, robot)

    def penalty(self, imagination: Imagination) -> np.ndarray:
        if not self.map.occupied.any():
            return np.zeros(len(imagination))
        hit = np.maximum.accumulate(self.map.entering(imagination.path_odom()), axis=1)  # (N, L) from the first hit on
        return hit.mean(axis=1)
