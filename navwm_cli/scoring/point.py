"""The ``point`` scorer: distance from the trajectory's end to a goal point, plus an obstacle term.

Cost per candidate::

    distance_weight * || end_xy - goal_xy ||                    (odometry frame, metres)
  + obstacle_weight * mean_t relu(min_clearance - centre_depth_t)

``end_xy`` is ``Imagination.endpoints_odom()`` (the last waypoint moved into the odometry frame);
``centre_depth_t`` is the mean metric depth of the central ``center`` fraction (height and width)
of imagined frame t: a frame that looks straight into something close is penalised in
proportion to how far inside ``min_clearance`` it is (NaN depth counts as 0 m: unknown is treated as
blocked; +inf as far away). Depth comes from (``depth_source``):

- ``"auto"`` (default): ``Imagination.depth`` (the world model's own predicted depth channel)
  when present, else the ``depth_provider``;
- ``"imagination"`` / ``"provider"``: only that one.

A depth provider is any object with ``predict(rgb (B, H, W, 3) uint8) -> depth (B, H, W) metres``
(the ``navwm-depth`` plugin's Depth-Anything, or a plain callable with that signature). With
``obstacle_weight=0`` no depth is needed.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError

DEPTH_SOURCES = ("auto", "imagination", "provider")


def clearance_penalty(depth: np.ndarray, min_clearance: float = 0.5, center: float = 0.5) -> np.ndarray:
    """(N, L, H, W) metres -> (N,): mean over frames of relu(min_clearance - mean central depth).

    The central ``center`` fraction (height and width) of each frame is averaged; NaN counts as
    0 m (unknown is blocked), +inf as far away.
    """
    h, w = depth.shape[-2:]
    dh, dw = max(1, round(h * center)), max(1, round(w * center))
    top, left = (h - dh) // 2, (w - dw) // 2
    central = np.nan_to_num(np.asarray(depth, dtype=np.float64)[:, :, top:top + dh, left:left + dw],
                            nan=0.0, posinf=1e6)
    return np.maximum(min_clearance - central.mean(axis=(2, 3)), 0.0).mean(axis=1)


class PointScorer(GoalScorer):
    """Point goal: end-point distance plus ``obstacle_weight`` times the central-depth clearance term."""

    scorer_id: ClassVar[str] = "point"
    goal_kind: ClassVar[str] = "point"

    def __init__(self, distance_weight: float = 1.0, obstacle_weight: float = 1.0, min_clearance: float = 0.5,
                 center: float = 0.5, depth_source: str = "auto", depth_provider: Any = None) -> None:
        for name, value in [("distance_weight", distance_weight), ("obstacle_weight", obstacle_weight),
                            ("min_clearance", min_clearance)]:
            if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value) or value < 0:
                raise ScorerError(f"scorer 'point': {name} must be a finite number >= 0, got {value!r}")
        if isinstance(center, bool) or not isinstance(center, int | float) or not 0 < center <= 1:
            raise ScorerError(f"scorer 'point': center must be a fraction in (0, 1], got {center!r}")
        if depth_source not in DEPTH_SOURCES:
            raise ScorerError(f"scorer 'point': depth_source must be one of {DEPTH_SOURCES}, got {depth_source!r}")
        if depth_provider is not None and not (hasattr(depth_provider, "predict") or callable(depth_provider)):
            raise ScorerError("scorer 'point': depth_provider must have predict(rgb (B, H, W, 3) uint8) -> "
                              f"(B, H, W) metres, or be such a callable; got {type(depth_provider).__name__}")
        if depth_source == "provider" and depth_provider is None and obstacle_weight > 0:
            raise ScorerError("scorer 'point': depth_source='provider' but no depth_provider was given")
        self.distance_weight, self.obstacle_weight = float(distance_weight), float(obstacle_weight)
        self.min_clearance, self.center = float(min_clearance), float(center)
        self.depth_source, self.depth_provider = depth_source, depth_provider

    @classmethod
    def for_tests(cls, tmp_path: Any = None, **options: Any) -> PointScorer:
        """No weights; depth comes from ``Imagination.depth`` (the contract test supplies it)."""
        return cls(**options)

    def encode_goal(self, goal: Any) -> np.ndarray:
        self.check_goal(goal)
        g = np.asarray(goal, dtype=np.float64)
        if not np.isfinite(g).all():
            raise ScorerError(f"scorer 'point': goal point must be finite metres, got {g.tolist()}")
        return g  # (2,) odometry frame

    def _depth(self, imagination: Imagination) -> np.ndarray:
        """(N, L, H, W) metres from the configured source."""
        n, length = imagination.rgb.shape[:2]
        if imagination.depth is not None and self.depth_source in ("auto", "imagination"):
            depth = np.asarray(imagination.depth, dtype=np.float64)
        elif self.depth_provider is not None and self.depth_source in ("auto", "provider"):
            rgb = np.asarray(imagination.rgb)
            flat = rgb.reshape(n * length, *rgb.shape[2:])  # (N L, H, W, 3)
            predict = getattr(self.depth_provider, "predict", self.depth_provider)
            depth = np.asarray(predict(flat), dtype=np.float64)
            if depth.ndim != 3 or depth.shape[0] != n * length:
                raise ScorerError(f"scorer 'point': depth_provider returned {depth.shape}, expected "
                                  f"({n * length}, H, W) metres for {n * length} frames")
            depth = depth.reshape(n, length, *depth.shape[1:])
        else:
            where = {"auto": "the imagination has no depth channel and no depth_provider was given",
                     "imagination": "depth_source='imagination' but the world model imagined no depth",
                     "provider": "depth_source='provider' but no depth_provider was given"}[self.depth_source]
            raise ScorerError(f"scorer 'point': the obstacle term needs depth: {where}. Use a world model that "
                              "predicts depth, pass depth_provider= (e.g. the navwm-depth plugin), or set "
                              "obstacle_weight=0")
        if depth.ndim != 4 or depth.shape[:2] != (n, length):
            raise ScorerError(f"scorer 'point': depth must be (N, L, H, W) = ({n}, {length}, H, W), got {depth.shape}")
        return depth

    def obstacle_term(self, imagination: Imagination) -> np.ndarray:
        """(N,) mean over frames of relu(min_clearance - mean central depth), metres."""
        return clearance_penalty(self._depth(imagination), self.min_clearance, self.center)

    def score(self, imagination: Imagination, goal_state: np.ndarray) -> np.ndarray:
        end = imagination.endpoints_odom()  # (N, 2)
        cost = self.distance_weight * np.linalg.norm(end - goal_state[None], axis=1)
        if self.obstacle_weight > 0:
            cost = cost + self.obstacle_weight * self.obstacle_term(imagination)
        return cost.astype(np.float64)
