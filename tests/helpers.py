"""Helpers shared by the test modules (test modules never import each other).

- :func:`navwm`: the real CLI in a subprocess;
- ``TINY``: config overrides for a tiny 32 px world model, and :func:`train_tiny`, one that trains
  it for a step through the real loop and writes a real checkpoint;
- :class:`EndpointScorer`: a point-goal scorer (distance of each candidate's end to the goal);
- :func:`imagination`, :func:`imagination_ending_at`: ``Imagination`` batches built from frames
  or from where each candidate ends.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.scoring.base import GoalScorer, Imagination

TINY = [
    "robot.image_size=32",
    "model.overrides={channels: [8, 16], attention_levels: [false, true], heads: 2, norm_groups: 4, cross_attention_dim: 16}",
    "train.batch_size=2", "train.log_every=1", "train.ckpt_every=2", "train.warmup=2", "train.latent_cache=false",
    "collect.max_steps=30",
]


def navwm(*args: str, check: bool = True, env: dict[str, str] | None = None, **kw: Any) -> subprocess.CompletedProcess:
    """Run the CLI in a subprocess; ``env`` adds to (or overrides) this process's environment."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})}
    r = subprocess.run([sys.executable, "-m", "navwm_cli", *args], capture_output=True, text=True, env=env, **kw)
    if check:
        assert r.returncode == 0, f"navwm {' '.join(args)} failed:\n{r.stdout}\n{r.stderr}"
    return r


def train_tiny(data: Path | list[Path], run: Path, *overrides: str) -> Path:
    """Train the ``TINY`` world model for one step (``overrides`` after it) on ``data``; returns ``run``."""
    from navwm_cli.config import load_config
    from navwm_cli.training.loop import train
    from navwm_cli.training.world import WorldModelTask

    cfg = load_config(None, [*TINY, "train.steps=1", *overrides])
    train(WorldModelTask(cfg, data if isinstance(data, list) else [data]), run, cfg.train)
    return run


class EndpointScorer(GoalScorer):
    """Point goal: distance from each candidate's end to the goal (odometry frame); counts its calls."""

    scorer_id, goal_kind = "test-endpoint", "point"

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[int] = []

    def encode_goal(self, goal: Any) -> np.ndarray:
        return np.asarray(goal, dtype=float)

    def score(self, imagination: Imagination, goal_state: np.ndarray) -> np.ndarray:
        self.calls.append(len(imagination))
        return np.linalg.norm(imagination.endpoints_odom() - goal_state, axis=1)


def imagination(rgb: np.ndarray, waypoints: Any = None, pose: Any = (0.0, 0.0, 0.0), depth: Any = None,
                latents: Any = None) -> Imagination:
    """N candidates of the frames ``rgb`` (N, L, H, W, 3); waypoints default to standing still."""
    n, length = rgb.shape[:2]
    wp = np.zeros((n, length, 3)) if waypoints is None else np.asarray(waypoints, float)
    return Imagination(rgb, wp, np.asarray(pose, float), depth, latents)


def imagination_ending_at(ends: np.ndarray) -> Imagination:
    """Straight 3-waypoint candidates from the origin to ``ends`` (N, 2), black frames, depth 5 m."""
    n = len(ends)
    waypoints = np.zeros((n, 3, 3))
    waypoints[:, :, :2] = np.linspace(0, 1, 3)[None, :, None] * ends[:, None, :]
    return Imagination(rgb=np.zeros((n, 3, 8, 8, 3), np.uint8), waypoints=waypoints, pose=np.zeros(3),
                       depth=np.full((n, 3, 8, 8), 5.0))
