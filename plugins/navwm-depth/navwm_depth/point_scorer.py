"""``point-da``: navwm's built-in ``point`` scorer with Depth-Anything as its depth source."""

from __future__ import annotations

import inspect
import os
from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_depth.depth_anything import DepthAnything

#: options of ``point-da`` that configure the depth model; every other option goes to ``point``
DEPTH_OPTIONS = tuple(inspect.signature(DepthAnything.__init__).parameters)[1:]


def point_scorer_class() -> type:
    """navwm's ``PointScorer``, imported on first use (raises ``ScorerError`` where it is missing)."""
    try:
        from navwm_cli.scoring.point import PointScorer
    except ImportError as exc:
        raise ScorerError("scorer 'point-da' needs navwm's built-in point scorer (navwm_cli.scoring.point.PointScorer), "
                          f"which this navwm does not have: {exc}") from exc
    return PointScorer


class PointDepthAnythingScorer(GoalScorer):
    """The ``point`` scorer (endpoint distance + obstacle term) whose depth comes from Depth-Anything.

    Options named in ``DEPTH_OPTIONS`` (``model_path``, ``model_id``, ``cache_dir``, ``metric``,
    ``scale``, ``shift``, ``min_depth``, ``max_depth``, ``input_size``, ``device``, ``dtype``,
    ``batch_size``) build the ``DepthAnything`` provider; the rest are the ``point`` scorer's own.
    """

    scorer_id: ClassVar[str] = "point-da"
    goal_kind: ClassVar[str] = "point"

    def __init__(self, **options: Any) -> None:
        depth_options = {k: options.pop(k) for k in DEPTH_OPTIONS if k in options}
        point_cls = point_scorer_class()
        self.depth = DepthAnything(**depth_options)
        self.point = point_cls(depth_provider=self.depth, **options)
        self.batch_relative = getattr(self.point, "batch_relative", False)  # type: ignore[misc]

    @classmethod
    def for_tests(cls, tmp_path: str | os.PathLike[str], **options: Any) -> PointDepthAnythingScorer:
        """A ``point-da`` scorer on a tiny random Depth-Anything written under ``tmp_path``."""
        from navwm_depth.testing import build_depth_anything

        folder = build_depth_anything(os.path.join(tmp_path, "tiny-depth-anything"))
        return cls(model_path=str(folder), device="cpu", **options)

    def encode_goal(self, goal: Any) -> Any:
        return self.point.encode_goal(goal)

    def reset(self) -> None:
        self.point.reset()

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        """The point scorer's occupancy memory; with ``depth_source="provider"`` mapped from Depth-Anything's depth."""
        self.point.observe(rgb, depth, pose, robot)

    def score(self, imagination: Imagination, goal_state: Any) -> np.ndarray:
        return self.point.score(imagination, goal_state)
