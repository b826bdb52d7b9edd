"""``point-da``: navwm's built-in ``point`` scorer with Depth-Anything as its depth source."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination
from navwm_cli.scoring.options import ScorerOptions, option
from navwm_cli.scoring.point import PointScorer
from navwm_depth.depth_anything import DEFAULT_MODEL_ID, DepthAnything

DTYPES = ("float32", "float16", "bfloat16")


class PointDepthAnythingScorer(GoalScorer):
    """The ``point`` scorer (endpoint distance + obstacle term) whose depth comes from Depth-Anything.

    Its ``Options`` are the ``point`` scorer's, then those named in ``DEPTH_OPTIONS``
    (``model_path``, ``model_id``, ``cache_dir``, ``metric``, ``scale``, ``shift``, ``min_depth``,
    ``max_depth``, ``input_size``, ``device``, ``dtype``, ``batch_size``), which build the
    ``DepthAnything`` provider.
    """

    scorer_id: ClassVar[str] = "point-da"
    goal_kind: ClassVar[str] = "point"

    @dataclass(frozen=True)
    class Options(PointScorer.Options):
        model_path: str | None = option(None, "a local save_pretrained Depth-Anything folder")
        model_id: str = option(DEFAULT_MODEL_ID, "a model id already in the Hugging Face cache")
        cache_dir: str | None = option(None, "the Hugging Face cache to look in (default: the standard one)")
        metric: bool | None = option(None, "the checkpoint predicts metres (default: read from its config)")
        scale: float = option(1.0, "relative checkpoints: 1 / depth = scale * disparity + shift")
        shift: float = option(0.0, "relative checkpoints: the shift of that affine model (metres^-1)")
        min_depth: float = option(0.05, "metres: depth is clipped to at least this", above=0)
        max_depth: float | None = option(None, "metres: depth is clipped to at most this (default: the config's, "
                                               "or 20)", above=0)
        input_size: int | None = option(None, "the network's input side in pixels (default: the checkpoint's)",
                                        min=1)
        device: str | None = option(None, "torch device (default: cuda when available, else cpu)")
        dtype: str = option("float32", "the depth model's weights' dtype", choices=DTYPES)
        batch_size: int = option(16, "frames per depth-model call", min=1)

    def __init__(self, options: ScorerOptions | None = None, **values: Any) -> None:
        o = self.options = self.make_options(options, values)
        everything = o.values()
        self.depth = DepthAnything(**{k: everything[k] for k in DEPTH_OPTIONS})
        point = PointScorer.Options(**{k: v for k, v in everything.items() if k not in DEPTH_OPTIONS})
        self.point = PointScorer(point, depth_provider=self.depth)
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


#: options of ``point-da`` that configure the depth model; every other option goes to ``point``
DEPTH_OPTIONS = tuple(f.name for f in dataclasses.fields(PointDepthAnythingScorer.Options)
                      if f.name not in {g.name for g in dataclasses.fields(PointScorer.Options)})
