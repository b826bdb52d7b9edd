"""The ``latent-l2`` scorer: mean squared distance to the goal image in a codec's latent space.

Which latents are compared:

- default (no ``codec`` given): the ``pixel`` codec with space-to-depth ``factor`` (1: plain pixels
  in [-1, 1]; f > 1 folds f x f blocks into channels, the same numbers rearranged, so the value
  does not change with f; f only has to divide the image size). Both the imagined frame(s) and
  the goal go through it from their RGB;
- ``codec=<Codec instance>`` (e.g. the world model's own ``sd-vae`` / ``taesd`` / ``pixel``): the
  goal is encoded with it once; the candidates use ``Imagination.latents`` (N, C, L, h, w) when
  the world model supplied them (no re-encoding; they must come from that same codec), else
  their RGB frames are encoded with it. ``use_latents=False`` always re-encodes the RGB.

The codec must not expect depth (a goal image has none). Cost per candidate: the mean over
(C, h, w) of the squared difference (after ``pool`` x ``pool`` average pooling of the latent maps
when ``pool`` > 1: a coarse layout match that forgives small shifts, and blurry predictions), plus
``obstacle_weight`` times :func:`~navwm_cli.scoring.point.nearest_obstacle_penalty` of
``Imagination.depth`` (how far the nearest non-floor point straight ahead falls inside
``min_clearance``, 0 to 1, averaged over the imagined frames; the camera's height and field of
view come from the last ``observe``d robot, else the default robot), which keeps the robot off
walls while it matches the view. It is 0 by default, and applies where the imagination carries
depth (the oracle, or a world model with a depth channel), not to topological localisation.
The image part is of the last imagined frame (``frames="last"``), averaged
over all L frames (``frames="mean"``), or the closest of the L frames (``frames="min"``: a
trajectory that passes the goal view on its way counts as reaching it). No weights of its own.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch

from navwm_cli.codecs import Codec, CodecError, PixelCodec, images_from_uint8
from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.point import nearest_obstacle_penalty
from navwm_cli.sim.robot import RobotConfig

FRAMES = ("last", "mean", "min")


class LatentL2Scorer(GoalScorer):
    """Image goal: mean squared latent distance (see the module docstring for which latents)."""

    scorer_id: ClassVar[str] = "latent-l2"
    goal_kind: ClassVar[str] = "image"

    def __init__(self, factor: int = 1, codec: Codec | None = None, frames: str = "last",
                 use_latents: bool = True, batch_size: int = 256, pool: int = 1, obstacle_weight: float = 0.0,
                 min_clearance: float = 0.5) -> None:
        if isinstance(pool, bool) or not isinstance(pool, int) or pool < 1:
            raise ScorerError(f"scorer 'latent-l2': pool must be a positive integer, got {pool!r}")
        for name, value in [("obstacle_weight", obstacle_weight), ("min_clearance", min_clearance)]:
            if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value) or value < 0:
                raise ScorerError(f"scorer 'latent-l2': {name} must be a finite number >= 0, got {value!r}")
        self.pool, self.obstacle_weight, self.min_clearance = pool, float(obstacle_weight), float(min_clearance)
        if frames not in FRAMES:
            raise ScorerError(f"scorer 'latent-l2': frames must be one of {FRAMES}, got {frames!r}")
        if codec is None:
            try:
                codec = PixelCodec(factor=factor)
            except CodecError as exc:
                raise ScorerError(f"scorer 'latent-l2': {exc}") from None
            self.own_codec = True
        elif not isinstance(codec, Codec):
            raise ScorerError(f"scorer 'latent-l2': codec must be a navwm Codec instance, got {type(codec).__name__}")
        else:
            self.own_codec = False
        if codec.with_depth:
            raise ScorerError(f"scorer 'latent-l2': codec {codec.codec_id!r} was built with depth, but a goal image "
                              "has none; pass a codec built with with_depth=False")
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ScorerError(f"scorer 'latent-l2': batch_size must be a positive integer, got {batch_size!r}")
        self.codec, self.frames, self.use_latents, self.batch_size = codec, frames, use_latents, batch_size
        self.robot: Any = RobotConfig()  # camera geometry for the obstacle term; updated by observe

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        self.robot = robot

    @classmethod
    def for_tests(cls, tmp_path: Any = None, **options: Any) -> LatentL2Scorer:
        """No weights: the default pixel codec."""
        return cls(**options)

    def _encode(self, rgb: np.ndarray) -> torch.Tensor:
        """uint8 (B, H, W, 3) -> float latents (B, C, h, w)."""
        try:
            out = [self.codec.encode(images_from_uint8(rgb[i:i + self.batch_size]))
                   for i in range(0, len(rgb), self.batch_size)]
        except CodecError as exc:
            raise ScorerError(f"scorer 'latent-l2': {exc}") from None
        return torch.cat(out).float()

    def encode_goal(self, goal: np.ndarray) -> torch.Tensor:
        self.check_goal(goal)
        with torch.inference_mode():
            return self._encode(goal[None])  # (1, C, h, w)

    def _candidate_latents(self, imagination: Imagination) -> torch.Tensor:
        """(N, L', C, h, w) latents of the frames being compared (L' = 1 for ``last``)."""
        lat = imagination.latents
        if lat is not None and self.use_latents and not self.own_codec:
            lat = torch.as_tensor(lat).float()
            if lat.ndim != 5:
                raise ScorerError(f"scorer 'latent-l2': imagination.latents must be (N, C, L, h, w), got {tuple(lat.shape)}")
            lat = lat.permute(0, 2, 1, 3, 4)  # (N, L, C, h, w)
            return lat[:, -1:] if self.frames == "last" else lat
        rgb = np.asarray(imagination.rgb)
        if rgb.ndim != 5 or rgb.shape[-1] != 3:
            raise ScorerError(f"scorer 'latent-l2': imagination.rgb must be (N, L, H, W, 3) uint8, got {rgb.shape}")
        rgb = rgb[:, -1:] if self.frames == "last" else rgb  # (N, L', H, W, 3)
        n, length = rgb.shape[:2]
        z = self._encode(rgb.reshape(n * length, *rgb.shape[2:]))  # (N L', C, h, w)
        return z.reshape(n, length, *z.shape[1:])

    def score(self, imagination: Imagination, goal_state: torch.Tensor) -> np.ndarray:
        with torch.inference_mode():
            z = self._candidate_latents(imagination)  # (N, L', C, h, w)
            goal = goal_state.to(z.device)
            if tuple(z.shape[2:]) != tuple(goal.shape[1:]):
                raise ScorerError(f"scorer 'latent-l2': candidate latents {tuple(z.shape[2:])} and goal latent "
                                  f"{tuple(goal.shape[1:])} differ in shape (frames and goal of different sizes?)")
            if self.pool > 1:
                if z.shape[-1] % self.pool or z.shape[-2] % self.pool:
                    raise ScorerError(f"scorer 'latent-l2': pool {self.pool} does not divide the latent maps "
                                      f"{tuple(z.shape[-2:])}")
                n, length = z.shape[:2]
                z = torch.nn.functional.avg_pool2d(z.flatten(0, 1), self.pool).unflatten(0, (n, length))
                goal = torch.nn.functional.avg_pool2d(goal, self.pool)
            d = ((z - goal[:, None]) ** 2).mean(dim=(2, 3, 4))  # (N, L')
            cost = (d.amin(dim=1) if self.frames == "min" else d.mean(dim=1)).double().cpu().numpy()  # (N,)
        if self.obstacle_weight > 0 and imagination.depth is not None:
            cost = cost + self.obstacle_weight * nearest_obstacle_penalty(
                np.asarray(imagination.depth), self.min_clearance, float(self.robot.camera_height),
                float(self.robot.fov_deg))
        return cost
