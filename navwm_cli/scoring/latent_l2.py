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
when ``pool`` > 1: a coarse layout match that forgives small shifts, and blurry predictions), of
the last imagined frame (``frames="last"``), averaged over all L frames (``frames="mean"``), or the
closest of the L frames (``frames="min"``: a trajectory that passes the goal view on its way counts
as reaching it). No weights of its own. Keeping off walls is the ``clearance`` term's job
(:mod:`navwm_cli.scoring.terms`): ``latent-l2:pool=8 + 0.4*clearance``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from navwm_cli.codecs import Codec, CodecError, PixelCodec, images_from_uint8
from navwm_cli.scoring.base import GoalScorer, Imagination, ScorerError
from navwm_cli.scoring.options import ScorerOptions, option

FRAMES = ("last", "mean", "min")


class LatentL2Scorer(GoalScorer):
    """Image goal: mean squared latent distance (see the module docstring for which latents)."""

    scorer_id: ClassVar[str] = "latent-l2"
    goal_kind: ClassVar[str] = "image"

    @dataclass(frozen=True)
    class Options(ScorerOptions):
        pool: int = option(1, "average-pool the latent maps pool x pool before comparing (a coarse layout match)",
                           min=1)
        frames: str = option("last", "which imagined frames: the last, the mean over all, or the closest",
                             choices=FRAMES)
        factor: int = option(1, "space-to-depth factor of the default pixel codec (the value does not change)",
                             min=1)
        use_latents: bool = option(True, "compare the world model's own latents when it supplies them")
        batch_size: int = option(256, "frames per codec call", min=1)

    def __init__(self, options: ScorerOptions | None = None, *, codec: Codec | None = None, **values: Any) -> None:
        o = self.options = self.make_options(options, values)
        if codec is None:
            try:
                codec = PixelCodec(factor=o.factor)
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
        self.codec = codec
        self.pool, self.frames, self.use_latents, self.batch_size = o.pool, o.frames, o.use_latents, o.batch_size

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
            return (d.amin(dim=1) if self.frames == "min" else d.mean(dim=1)).double().cpu().numpy()  # (N,)
