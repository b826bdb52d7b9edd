"""A tiny goal network for tests and plugin authors: seconds on a CPU, no dataset, no downloads.

``save_tiny_goal_network(run_dir)`` trains a GNM with one 8-channel level on random 32 px frames
to tell "the goal is this very frame" (0 steps) from "another frame" (``max_distance`` steps),
and writes it as a ``navwm policy train`` checkpoint, so whatever loads it goes through the
real loader (``world/policy.py``). It knows nothing about navigation.
"""

from __future__ import annotations

from pathlib import Path

import torch

from navwm_cli.checkpoint import find_checkpoint, save_checkpoint
from navwm_cli.config import Config, config_to_dict
from navwm_cli.models.gnm import GNMConfig, build_gnm

SIZE = 32


def save_tiny_goal_network(run_dir: str | Path, steps: int = 80, seed: int = 0) -> Path:
    """Train (once per ``run_dir``) and save; returns the checkpoint directory."""
    run_dir = Path(run_dir)
    found = find_checkpoint(run_dir) if (run_dir / "checkpoints").exists() else None
    if found is not None:
        return found
    torch.manual_seed(seed)
    cfg = Config()
    cfg.robot.image_size = SIZE
    model = build_gnm(GNMConfig(channels=(8, 16), embed=16, hidden=32, norm_groups=4))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(seed)
    top = float(cfg.policy.max_distance)
    for _ in range(steps):
        obs = torch.rand(32, 1, 3, SIZE, SIZE, generator=g) * 2 - 1
        same = torch.rand(32, generator=g) < 0.5
        other = torch.rand(32, 3, SIZE, SIZE, generator=g) * 2 - 1
        goal = torch.where(same[:, None, None, None], obs[:, 0], other)
        loss = ((model.distance(obs, goal) - torch.where(same, 0.0, top)) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    config = {"navwm": config_to_dict(cfg), "model": model.config.to_dict(), "policy": {"metres_per_unit": 0.1}}
    return save_checkpoint(run_dir, steps, model, model, config, {"step": steps}, keep_last=1)
