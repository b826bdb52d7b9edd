"""A minimal third-party navwm plugin registering one image-goal scorer."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from navwm_cli import hookimpl
from navwm_cli.scoring import ScorerOptions, option


class ColourHistogramScorer:
    """Cost = L1 distance between colour histograms of the last frame and the goal image.

    It does not subclass ``GoalScorer``: a scorer needs only ``scorer_id``, ``goal_kind``,
    ``encode_goal`` and ``score`` (``reset`` and ``observe`` are optional).
    """

    scorer_id = "colour-hist"
    goal_kind = "image"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        owner: ClassVar[str] = "scorer 'colour-hist'"  # what its errors name (GoalScorer subclasses get it set)
        bins: int = option(8, "histogram bins per colour channel", min=1, max=256)

    def __init__(self, options: Options | None = None, **values: Any) -> None:
        self.options = options if options is not None else self.Options.make(**values)  # bins=16 works too
        self.bins = self.options.bins

    def _hist(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, 3 * bins) normalised histograms."""
        q = (images.astype(np.int64) * self.bins) // 256  # (N, H, W, 3)
        hists = [np.stack([np.bincount(img[..., c].ravel(), minlength=self.bins) for c in range(3)]).ravel()
                 for img in q]
        h = np.stack(hists).astype(np.float64)  # (N, 3 * bins)
        return h / h.sum(axis=1, keepdims=True)

    def encode_goal(self, goal: np.ndarray) -> np.ndarray:
        return self._hist(goal[None])[0]

    def score(self, imagination, goal_state: np.ndarray) -> np.ndarray:
        """``imagination.rgb`` (N, L, H, W, 3) uint8 -> costs (N,), lower is better."""
        return np.abs(self._hist(imagination.rgb[:, -1]) - goal_state[None]).sum(axis=1)


@hookimpl
def register_scorers(register: Callable[[type], None]) -> None:
    register(ColourHistogramScorer)
