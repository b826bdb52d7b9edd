"""The ``distance`` scorer: a learned temporal distance from each imagined future to the goal image.

The goal network of ``navwm policy train`` (``models/gnm.py``, GNM / ViNT's distance head) predicts
how many waypoint steps separate an observation from a goal image, having learned it from the
robot's own trajectories. Cost per candidate::

    predicted steps / max_distance   (of the last imagined frame, or the mean or min over all L)

so a candidate whose future looks closer to the goal, in the network's learned sense, costs less;
dividing by the trained ``max_distance`` (the label of unrelated goals) keeps the cost near [0, 1],
on the scale of the ``revisit`` and ``avoid-seen`` terms' penalties (keeping off walls is the
``clearance`` term's job: ``distance + 0.4*clearance``). ``frames="last"`` (the default) scores only each candidate's final
frame: one network call per candidate. The network's context frames for an imagined frame are the
frames before it in the imagined sequence (the current frame before the first).

Options: ``checkpoint`` (default the shipped ``shipped:gnm-tiny-apartments``; a checkpoint or
run directory of ``navwm policy train``), ``frames``, ``batch_size``. It also serves the topological memory's localisation (``planning/topomap.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from navwm_cli.errors import NavwmError
from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.options import ScorerOptions, option

FRAMES = ("last", "mean", "min")


class DistanceScorer(GoalScorer):
    """Image goal: the goal network's predicted steps from the imagined future to the goal."""

    scorer_id: ClassVar[str] = "distance"
    goal_kind: ClassVar[str] = "image"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        checkpoint: str | None = option(None, "goal network: a checkpoint or run directory of navwm policy train "
                                              "(none: the shipped shipped:gnm-tiny-apartments)")
        frames: str = option("last", "which imagined frames: the last, the mean over all, or the closest",
                             choices=FRAMES)
        batch_size: int = option(256, "frames per network call", min=1)

    def __init__(self, options: ScorerOptions | None = None, *, network: Any = None, **values: Any) -> None:
        from navwm_cli.world.policy import SHIPPED_POLICY, GoalNetwork

        o = self.options = self.make_options(options, values)
        if network is None:
            try:
                network = GoalNetwork.from_checkpoint(o.checkpoint or SHIPPED_POLICY)
            except NavwmError as exc:
                raise ScorerError(f"scorer 'distance': {exc}") from None
        self.network = network
        self.frames, self.batch_size = o.frames, o.batch_size

    @classmethod
    def for_tests(cls, tmp_path: str | Path, **options: Any) -> DistanceScorer:
        """A tiny goal network trained for a few seconds on random 32 px frames (same frame: 0 steps,
        another frame: the maximum), saved as a checkpoint and loaded through the real loader."""
        from navwm_cli.scoring.distance_testdata import save_tiny_goal_network

        return cls(checkpoint=str(save_tiny_goal_network(Path(tmp_path) / "goal-network")), **options)

    def encode_goal(self, goal: np.ndarray) -> Any:
        self.check_goal(goal)
        try:
            return self.network.encode_goal(goal)
        except NavwmError as exc:  # frames or goal that do not fit the network
            raise ScorerError(f"scorer 'distance': {exc}") from None

    def _contexts(self, imagination: Imagination) -> tuple[np.ndarray, int]:
        """(N * L', Tc, H, W, 3) context of every scored frame, and L'."""
        rgb = np.asarray(imagination.rgb)
        if rgb.ndim != 5 or rgb.shape[-1] != 3:
            raise ScorerError(f"scorer 'distance': imagination.rgb must be (N, L, H, W, 3) uint8, got {rgb.shape}")
        N, L = rgb.shape[:2]
        tc, s = self.network.context, self.network.spacing
        if tc == 1:
            picked = rgb[:, -1:] if self.frames == "last" else rgb  # (N, L', H, W, 3)
            return picked.reshape(-1, 1, *rgb.shape[2:]), picked.shape[1]
        current = imagination.current if imagination.current is not None else rgb[0, 0]
        seq = np.concatenate([np.broadcast_to(current, (N, 1, *rgb.shape[2:])), rgb], axis=1)  # (N, L + 1, ...)
        ks = [L] if self.frames == "last" else list(range(1, L + 1))
        idx = np.array([[max(k - s * j, 0) for j in range(tc - 1, -1, -1)] for k in ks])  # (L', Tc)
        return seq[:, idx].reshape(-1, tc, *rgb.shape[2:]), len(ks)

    def score(self, imagination: Imagination, goal_state: Any) -> np.ndarray:
        contexts, picked = self._contexts(imagination)
        try:
            steps = self.network.distance(contexts, goal_state, self.batch_size)  # (N * L',)
        except NavwmError as exc:  # frames or goal that do not fit the network
            raise ScorerError(f"scorer 'distance': {exc}") from None
        d = steps.reshape(len(imagination), picked) / self.network.max_distance  # (N, L')
        return d.min(axis=1) if self.frames == "min" else d.mean(axis=1)
