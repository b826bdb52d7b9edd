"""A goal-conditioned navigation network in the GNM / ViNT shape: temporal distance and waypoints.

``GNM(config)(obs, goal) -> (distance, waypoints)``: from the robot's last ``context`` frames and
a goal image, the number of waypoint steps (``waypoint_spacing`` frames each) between the current
frame and the goal, and the next ``waypoints`` poses relative to the current pose. It is what
GNM (Shah et al., 2023) and ViNT train on robot trajectories and what NoMaD's distance head
predicts, at CPU size:

- an **observation encoder** over the context frames stacked on channels;
- a **goal encoder** over the current frame and the goal stacked on channels (GNM's early fusion:
  the encoder compares the two images pixel by pixel, which a late fusion of two embeddings
  cannot, and that comparison is what a temporal distance needs);
- an MLP over both embeddings with two heads: the distance (one number, in waypoint steps) and
  the waypoints as per-step deltas, summed into positions, with each heading's (cos, sin)
  normalised, as GNM predicts them. Positions are in units of ``waypoint_spacing`` frames of the
  dataset's ``metric_waypoint_spacing`` (ViNT's normalisation), so the network sees the same
  scale on every dataset.

Each encoder is a small convolutional stack: per level a stride-2 3x3 conv and a 3x3 conv, with
GroupNorm and SiLU, then global average pooling. Images are (B, 3, H, W) in [-1, 1].

Trained by :mod:`navwm_cli.training.policy`; used by the ``distance`` scorer
(:mod:`navwm_cli.scoring.distance`) and the ``policy`` method of ``navwm evaluate navigation``
(:mod:`navwm_cli.planning.policy`).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from navwm_cli.models.common import ModelConfig, ModelError


@dataclasses.dataclass
class GNMConfig(ModelConfig):
    arch: ClassVar[str] = "gnm"

    context: int = 1  # observation frames, the current one last
    channels: tuple[int, ...] = (16, 32, 64, 128)  # conv channels per level (each level halves H and W)
    embed: int = 128  # width of each encoder's embedding
    hidden: int = 256  # width of the MLP over both embeddings
    waypoints: int = 5  # future poses predicted (ViNT's len_traj_pred)
    norm_groups: int = 8  # GroupNorm groups; must divide every level's channels

    def validate(self) -> None:
        for name in ("context", "embed", "hidden", "waypoints", "norm_groups"):
            if int(getattr(self, name)) < 1:
                raise ModelError(f"gnm: {name} must be >= 1, got {getattr(self, name)}")
        if not self.channels:
            raise ModelError("gnm: channels must name at least one level, got ()")
        for c in self.channels:
            if c % self.norm_groups:
                raise ModelError(f"gnm: norm_groups={self.norm_groups} does not divide level channels {c}")


class ConvEncoder(nn.Module):
    """(B, Cin, H, W) -> (B, embed): stride-2 conv + conv per level, GroupNorm + SiLU, average pool."""

    def __init__(self, cin: int, channels: tuple[int, ...], embed: int, groups: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for c in channels:
            layers += [nn.Conv2d(cin, c, 3, stride=2, padding=1), nn.GroupNorm(groups, c), nn.SiLU(),
                       nn.Conv2d(c, c, 3, padding=1), nn.GroupNorm(groups, c), nn.SiLU()]
            cin = c
        self.body = nn.Sequential(*layers)
        self.out = nn.Linear(cin, embed)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(x).mean(dim=(2, 3)))  # (B, embed)


class GNM(nn.Module):
    """forward(obs (B, Tc, 3, H, W), goal (B, 3, H, W)) -> distance (B,), waypoints (B, W, 4) as (x, y, cos, sin)."""

    kind: ClassVar[str] = "goal-policy"

    def __init__(self, config: GNMConfig) -> None:
        super().__init__()
        self.config = cfg = config
        self.obs_encoder = ConvEncoder(3 * cfg.context, cfg.channels, cfg.embed, cfg.norm_groups)
        self.goal_encoder = ConvEncoder(6, cfg.channels, cfg.embed, cfg.norm_groups)
        self.mlp = nn.Sequential(nn.Linear(2 * cfg.embed, cfg.hidden), nn.SiLU(),
                                 nn.Linear(cfg.hidden, cfg.hidden // 2), nn.SiLU())
        self.distance_head = nn.Linear(cfg.hidden // 2, 1)
        self.waypoint_head = nn.Linear(cfg.hidden // 2, 4 * cfg.waypoints)

    def features(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(B, hidden/2): the MLP's output for the context frames and the goal."""
        B, Tc = obs.shape[:2]
        if obs.ndim != 5 or Tc != self.config.context or obs.shape[2] != 3:
            raise ModelError(f"gnm: obs must be (B, {self.config.context}, 3, H, W), got {tuple(obs.shape)}")
        if goal.shape != (B, 3, *obs.shape[-2:]):
            raise ModelError(f"gnm: goal must be (B={B}, 3, H, W) like the frames, got {tuple(goal.shape)}")
        o = self.obs_encoder(obs.flatten(1, 2))  # (B, embed)
        g = self.goal_encoder(torch.cat([obs[:, -1], goal], dim=1))  # (B, embed): current frame | goal
        return self.mlp(torch.cat([o, g], dim=1))

    def distance(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(B,) predicted waypoint steps from the current frame to the goal (the distance head alone)."""
        return self.distance_head(self.features(obs, goal)).squeeze(1)

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.features(obs, goal)
        raw = self.waypoint_head(h).view(len(h), self.config.waypoints, 4)  # (B, W, 4) per-step deltas
        position = raw[..., :2].cumsum(dim=1)  # (B, W, 2): deltas summed into positions (GNM)
        heading = F.normalize(raw[..., 2:], dim=-1, eps=1e-6)  # (B, W, 2) unit (cos, sin)
        return self.distance_head(h).squeeze(1), torch.cat([position, heading], dim=-1)


PRESETS: dict[str, GNMConfig] = {
    # CPU size for 64 px frames: 4 levels (64 -> 4 px), ~0.5M parameters.
    "gnm-tiny": GNMConfig(),
    # GNM's context of 5 frames, wider.
    "gnm-small": GNMConfig(context=5, channels=(32, 64, 128, 256), embed=256, hidden=512),
}


def build_gnm(name_or_config: str | GNMConfig | dict, **overrides: object) -> GNM:
    """A GNM from a preset name, a config, or a config dict (as stored in a checkpoint)."""
    if isinstance(name_or_config, str):
        if name_or_config not in PRESETS:
            raise ModelError(f"unknown policy model {name_or_config!r}; known: {sorted(PRESETS)}")
        config = PRESETS[name_or_config]
    elif isinstance(name_or_config, dict):
        config = GNMConfig.from_dict(name_or_config)  # type: ignore[assignment]
    else:
        config = name_or_config
    if overrides:
        config = config.replace(**overrides)  # type: ignore[assignment]
    return GNM(config)
