"""Training the goal-conditioned network (``models/gnm.py``) on GNM datasets, as ViNT trains it.

``PolicyTask`` is what :func:`navwm_cli.training.loop.train` trains for ``navwm policy train``:
the same loop as the world model (AdamW, warm-up + cosine, EMA, safetensors checkpoints,
resume, ``metrics.jsonl``), another task.

A sample (``GoalSampler``, section ``policy`` of the config; ViNT's ``vint_dataset.py`` facts):

- a trajectory and a current frame ``t`` uniformly over all usable frames; the context is the
  ``context`` frames ending at ``t``, ``waypoint_spacing`` frames apart (the first frame repeated
  before the start);
- a goal offset ``k`` uniform in ``[0, min(max_distance, (T - 1 - t) // spacing)]``: ``k > 0`` is
  the frame ``t + k * spacing`` of the same trajectory, labelled ``k``; ``k = 0`` is a *negative*,
  a frame of any trajectory of the split (likely another one), labelled ``max_distance``;
- the waypoint targets: the poses at ``t + spacing * (1..W)`` relative to pose ``t`` as
  ``(x, y, cos, sin)``, positions divided by the metres of one waypoint step (the dataset's
  ``metric_waypoint_spacing`` times the spacing; measured from the poses where the dataset does not
  say), poses past the trajectory's end repeating its last pose; learned only for positives with
  ``min_action_distance < k < max_action_distance``.

The loss is ViNT's: ``alpha * 0.01 * MSE(distance) + (1 - alpha) * MSE(waypoints)`` (the waypoint
term averaged over the samples whose mask is on). Samples of step ``s`` are a pure function of
``(seed, s, rank)``, so a resumed run continues the same curve. Every ``train.probe_every`` steps
the EMA model is measured on the test split (``evaluation/distance.py``): the rank correlation of
predicted with true distances and the accuracy of "which of two frames is closer to the goal".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from navwm_cli.codecs import images_from_uint8
from navwm_cli.config import Config, config_to_dict
from navwm_cli.data import format as fmt
from navwm_cli.data.check import validate_for_training
from navwm_cli.data.windows import relative_actions
from navwm_cli.errors import DataError
from navwm_cli.models.gnm import GNM, build_gnm


@dataclass
class _Trajectory:
    root: Path
    name: str
    poses: np.ndarray  # (T, 3)
    unit: float  # metres of one waypoint step


@dataclass
class GoalSample:
    """Which frames one sample reads and what it is labelled."""

    trajectory: int  # index into GoalSampler.trajectories
    context: np.ndarray  # (Tc,) frame indices ending at the current frame
    goal_trajectory: int
    goal_frame: int
    distance: int  # waypoint steps to the goal (max_distance for a negative)
    negative: bool
    waypoints: np.ndarray  # (W, 4) targets, positions in waypoint-step units
    mask: bool  # learn the waypoints of this sample


def step_metres(root: Path, names: list[str], spacing: int) -> float:
    """Metres of one waypoint step in ``root``: ``metric_waypoint_spacing`` x spacing, else measured."""
    return fmt.metres_per_frame(root, names) * spacing


class GoalSampler:
    """ViNT-style (observation, goal, distance, waypoints) samples from one split of GNM datasets
    (``split="all"``: every trajectory)."""

    def __init__(self, roots: list[Path], split: str, cfg: Config, context: int, waypoints: int) -> None:
        self.cfg, self.context, self.n_waypoints = cfg.policy, int(context), int(waypoints)
        self.image_size = cfg.robot.image_size
        spacing = self.cfg.waypoint_spacing
        self.trajectories: list[_Trajectory] = []
        self.index: list[tuple[int, int]] = []  # (trajectory, current frame)
        self.units: list[float] = []
        for root in roots:
            names = fmt.list_trajectories(root) if split == "all" else fmt.read_split(root, split, cfg.data.splits_dir)
            if not names:
                continue
            unit = step_metres(root, names, spacing)
            self.units.append(unit)
            for name in names:
                poses = fmt.read_poses(root / name)
                if len(poses) <= spacing:
                    continue  # no goal one waypoint step ahead
                k = len(self.trajectories)
                self.trajectories.append(_Trajectory(root, name, poses, unit))
                self.index.extend((k, t) for t in range(len(poses) - spacing))
        if not self.index:
            raise DataError(f"no {split}-split trajectory longer than {spacing} frames in "
                            f"{', '.join(map(str, roots))}")

    @property
    def unit(self) -> float:
        """Metres of one waypoint step (the mean over the datasets)."""
        return float(np.mean(self.units))

    def sample(self, rng: np.random.Generator) -> GoalSample:
        p, spacing = self.cfg, self.cfg.waypoint_spacing
        k, t = self.index[int(rng.integers(len(self.index)))]
        traj = self.trajectories[k]
        T = len(traj.poses)
        context = np.maximum(t - spacing * np.arange(self.context - 1, -1, -1), 0)  # (Tc,)
        offset = int(rng.integers(0, min(p.max_distance, (T - 1 - t) // spacing) + 1))
        future = np.minimum(t + spacing * np.arange(1, self.n_waypoints + 1), T - 1)  # (W,) padded with the end
        targets = relative_actions(traj.poses, t, future, traj.unit)  # (W, 4)
        if offset == 0:  # a negative: any frame of any trajectory of the split
            gk, gt = self.index[int(rng.integers(len(self.index)))]
            return GoalSample(k, context, gk, gt, p.max_distance, True, targets, False)
        mask = p.min_action_distance < offset < p.max_action_distance
        return GoalSample(k, context, k, t + offset * spacing, offset, False, targets, mask)

    def frame(self, trajectory: int, index: int) -> np.ndarray:
        traj = self.trajectories[trajectory]
        return fmt.load_frame(traj.root / traj.name, int(index), self.image_size)

    def tensors(self, samples: list[GoalSample], device: torch.device) -> dict[str, torch.Tensor]:
        """The batch of ``samples``: obs (B, Tc, 3, H, W) and goal (B, 3, H, W) in [-1, 1], labels."""
        obs = np.stack([[self.frame(s.trajectory, j) for j in s.context] for s in samples])  # (B, Tc, H, W, 3)
        goal = np.stack([self.frame(s.goal_trajectory, s.goal_frame) for s in samples])  # (B, H, W, 3)
        B, Tc = obs.shape[:2]
        return {
            "obs": images_from_uint8(obs.reshape(B * Tc, *obs.shape[2:])).view(B, Tc, 3, *obs.shape[2:4]).to(device),
            "goal": images_from_uint8(goal).to(device),
            "distance": torch.tensor([s.distance for s in samples], dtype=torch.float32, device=device),
            "waypoints": torch.as_tensor(np.stack([s.waypoints for s in samples]), device=device),
            "mask": torch.tensor([s.mask for s in samples], dtype=torch.float32, device=device),
        }


def policy_model_config(cfg: Config) -> dict[str, Any]:
    """The preset named by ``policy.name`` with ``policy.overrides``, as a config dict."""
    return build_gnm(cfg.policy.name, **cfg.policy.overrides).config.to_dict()


class PolicyTask:
    """Train a :class:`~navwm_cli.models.gnm.GNM` on samples from one or more GNM datasets."""

    resume_sections = ("policy",)  # a resumed run keeps its sampling and loss

    def __init__(self, cfg: Config, data_dirs: list[str | Path], device: torch.device | None = None) -> None:
        self.cfg = cfg
        self.device = device or torch.device("cpu")
        self.model_cfg = policy_model_config(cfg)
        self.roots = [Path(r) for r in data_dirs]
        validate_for_training(self.roots, cfg.data.splits_dir)  # every trajectory, before the first step
        context, waypoints = int(self.model_cfg["context"]), int(self.model_cfg["waypoints"])
        self.samples = GoalSampler(self.roots, "train", cfg, context, waypoints)
        self._probe_sampler: GoalSampler | None = None
        try:
            self._probe_sampler = GoalSampler(self.roots, "test", cfg, context, waypoints)
        except DataError:
            self._probe_sampler = None  # no test split: no probe

    def build_model(self) -> GNM:
        return build_gnm(dict(self.model_cfg))

    def batch(self, step: int, rank: int, world: int) -> dict[str, Any]:
        n = max(1, self.cfg.train.batch_size // world)
        rng = np.random.default_rng([self.cfg.train.seed, step, rank])
        return self.samples.tensors([self.samples.sample(rng) for _ in range(n)], self.device)

    def loss(self, model: torch.nn.Module, teacher: torch.nn.Module, batch: dict[str, Any],
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        distance, waypoints = model(batch["obs"], batch["goal"])  # (B,), (B, W, 4)
        dist_loss = F.mse_loss(distance.float(), batch["distance"])
        per_sample = ((waypoints.float() - batch["waypoints"]) ** 2).mean(dim=(1, 2))  # (B,)
        mask = batch["mask"]
        action_loss = (per_sample * mask).sum() / mask.sum().clamp(min=1.0)
        alpha = self.cfg.policy.alpha
        loss = alpha * 1e-2 * dist_loss + (1 - alpha) * action_loss
        return loss, {"distance_loss": float(dist_loss.detach()), "waypoint_loss": float(action_loss.detach()),
                      "action_fraction": float(mask.mean())}

    def checkpoint_config(self) -> dict[str, Any]:
        return {"navwm": config_to_dict(self.cfg), "model": dict(self.model_cfg),
                "policy": {"metres_per_unit": self.samples.unit, "datasets": [str(r) for r in self.roots]}}

    def probe(self, ema: torch.nn.Module) -> dict[str, float]:
        """Distance quality of the EMA model on the test split (a fixed set of pairs)."""
        if self._probe_sampler is None:
            return {}
        from navwm_cli.metrics.distance import distance_quality

        q = distance_quality(ema, self._probe_sampler, pairs=self.cfg.train.probe_windows * 4, seed=1234)
        return {f"probe_{k}": v for k, v in q.items() if k in ("spearman", "pair_accuracy", "mae")}
