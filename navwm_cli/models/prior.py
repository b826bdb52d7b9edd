"""The geometric prior: the current RGB-D frame reprojected into every future pose, as latents.

A ``unet3d`` model built with ``prior_channels > 0`` receives, for every future frame, the
codec's latents of the warped current frame (holes filled with the current frame, as the
``warp`` baseline predicts) and the warp's validity mask folded to the latent grid by
space-to-depth. With ``model.predict_delta`` its output is then the change from the warped frame,
so a network that outputs zero *is* the warp baseline, and training only has to learn what the
warp cannot know: disoccluded surfaces, space entering the view, the depth of new surfaces.
With ``model.prior_composite`` the change applies only in the warp's holes
(:meth:`GeometricPrior.composite`): the output is exactly the warp wherever the warp is valid,
so the network cannot blur what geometry gets right and its training loss is the holes' alone.

Training and the runtime world model both build the prior here, from the same inputs: the
current frame as RGB in [-1, 1] and metric depth, and the window's actions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange

from navwm_cli.codecs import Codec
from navwm_cli.codecs.base import image_hw
from navwm_cli.geometry import actions_to_poses, warp_with_fill
from navwm_cli.models.common import ModelError


@dataclass
class GeometricPrior:
    """The prior of one batch: ``warp`` (B, C, L, h, w) latents and ``valid`` (B, f*f, L, h, w) in {0, 1}."""

    warp: torch.Tensor
    valid: torch.Tensor

    def channels(self, memory_format: torch.memory_format = torch.contiguous_format) -> torch.Tensor:
        """(B, C + f*f, L, h, w): what the network's input gets per future frame; ``channels_last_3d`` stores it
        frame by frame, (B, L, h, w, C + f*f), as the fast runtime reads it (world/fast.py)."""
        B, C, L, h, w = self.warp.shape
        out = torch.empty((B, C + self.valid.shape[1], L, h, w), dtype=self.warp.dtype, device=self.warp.device,
                          memory_format=memory_format)
        return torch.cat([self.warp, self.valid.to(self.warp.dtype)], dim=1, out=out)

    def valid_pixels(self) -> torch.Tensor:
        """(B, L, H, W) bool: the warp's validity mask unfolded to image pixels."""
        B, ff, L = self.valid.shape[:3]
        f = int(round(ff ** 0.5))
        flat = rearrange(self.valid, "b c l h w -> (b l) c h w")
        pixels = F.pixel_shuffle(flat, f) if f > 1 else flat  # (B*L, 1, H, W)
        return rearrange(pixels[:, 0] > 0.5, "(b l) h w -> b l h w", b=B, l=L)

    def holes(self) -> torch.Tensor:
        """(B, C, L, h, w) in {0, 1}: 1 on every latent value of a pixel the warp does not reach.

        Only for a codec whose latent cell holds its f x f pixels channel by channel, as the ``pixel``
        codec's space-to-depth does (latent channel c f^2 + k is pixel k of image channel c)."""
        return holes_of(self.channels(), self.warp.shape[1])

    def composite(self, delta: torch.Tensor) -> torch.Tensor:
        """The future latents of a change ``delta`` from the warp that applies only in the warp's holes:
        the warp wherever it is valid (the current pixel it reprojects there), the network elsewhere."""
        return self.warp + delta * self.holes()


def holes_of(channels: torch.Tensor, latent_channels: int) -> torch.Tensor:
    """:meth:`GeometricPrior.holes` from the network's prior input (B, C + f*f, L, h, w), C = ``latent_channels``
    (so that it follows any slicing of the batch that the input went through)."""
    C, ff = latent_channels, channels.shape[1] - latent_channels
    if ff < 1 or C % ff:
        raise ModelError(f"geometric prior: {C} latent channels do not hold whole {ff}-pixel cells; keeping the "
                         "warp where it is valid needs the pixel codec")
    return 1.0 - channels[:, C:].repeat(1, C // ff, 1, 1, 1)


FLOOR_FAR = 3.0  # metres: the "floor" prior's depth at and above the horizon, and its cap below it


def floor_depth(height: int, width: int, fov_deg: float, camera_height: float, far: float = FLOOR_FAR) -> torch.Tensor:
    """(H, W) metres: the z-depth a level camera ``camera_height`` m up sees when the world is a level floor,
    capped at ``far`` (and ``far`` at and above the horizon): the depth of ``model.prior_depth="floor"``,
    for RGB-only data. Under it the warp of a turn is exact (rotation does not depend on depth), and of a
    move forward or aside exact on the floor and a guess of ``far`` m elsewhere."""
    f = width / 2.0 / math.tan(math.radians(fov_deg) / 2.0)  # square pixels
    rows = torch.arange(height, dtype=torch.float32) + 0.5 - height / 2.0  # (H,) + is down
    z = torch.where(rows > 0, camera_height * f / rows.clamp_min(1e-6), torch.full_like(rows, far)).clamp_max(far)
    return z[:, None].expand(height, width).contiguous()  # (H, W)


def fold_factor(codec: Codec, image_size: int | str | tuple[int, int]) -> int:
    """f: image pixels per latent cell along each side (the mask is folded by space-to-depth f)."""
    H, W = image_hw(image_size)
    _c, h, w = codec.latent_shape((H, W))
    if H % h or W % w or H // h != W // w:
        raise ModelError(f"geometric prior: {H} x {W} frames do not fold evenly onto {h} x {w} latents")
    return H // h


def prior_channels(codec: Codec, image_size: int | str | tuple[int, int]) -> int:
    """Extra input channels per frame of a model with the geometric prior: C + f*f."""
    c, _h, _w = codec.latent_shape(image_size)
    return c + fold_factor(codec, image_size) ** 2


@torch.no_grad()
def geometric_prior(codec: Codec, rgb: torch.Tensor, depth: torch.Tensor, actions: torch.Tensor, fov_deg: float,
                    supersample: int = 2, fill: str = "current") -> GeometricPrior:
    """rgb (B, 3, H, W) in [-1, 1], depth (B, H, W) metres, actions (B, L, 4) metres -> the prior.

    ``fill``: what the warp's holes hold, ``current`` (the current frame's pixel), ``nearest`` (the
    nearest valid pixel of the same row, :func:`~navwm_cli.geometry.fill_nearest_in_row`) or
    ``background`` (the farther of the row's two nearest, :func:`~navwm_cli.geometry.fill_background_in_row`)."""
    B, _, H, _W = rgb.shape
    L = actions.shape[1]
    poses = actions_to_poses(actions.float())  # (B, L, 3)
    filled, filled_depth, valid = warp_with_fill(rgb.float(), depth.float(), poses, fov_deg, supersample, fill)
    flat_rgb = rearrange(filled, "b l c h w -> (b l) c h w")  # (B*L, 3, H, W)
    flat_depth = rearrange(filled_depth, "b l h w -> (b l) h w")  # (B*L, H, W)
    lat = codec.encode(flat_rgb, flat_depth if codec.with_depth else None)  # (B*L, C, h, w)
    f = fold_factor(codec, (H, _W))
    mask = F.pixel_unshuffle(rearrange(valid.float(), "b l h w -> (b l) 1 h w"), f) if f > 1 else \
        rearrange(valid.float(), "b l h w -> (b l) 1 h w")  # (B*L, f*f, h, w)
    warp = rearrange(lat, "(b l) c h w -> b c l h w", b=B, l=L)  # (B, C, L, h, w)
    mask = rearrange(mask, "(b l) c h w -> b c l h w", b=B, l=L)  # (B, f*f, L, h, w)
    return GeometricPrior(warp=warp, valid=mask)
