"""The geometric prior: the current RGB-D frame reprojected into every future pose, as latents.

A ``unet3d`` model built with ``prior_channels > 0`` receives, for every future frame, the
codec's latents of the warped current frame (holes filled with the current frame, as the
``warp`` baseline predicts) and the warp's validity mask folded to the latent grid by
space-to-depth. With ``model.predict_delta`` its output is then the change from the warped frame,
so a network that outputs zero *is* the warp baseline, and training only has to learn what the
warp cannot know: disoccluded surfaces, space entering the view, the depth of new surfaces.

Training and the runtime world model both build the prior here, from the same inputs: the
current frame as RGB in [-1, 1] and metric depth, and the window's actions.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange

from navwm_cli.codecs import Codec
from navwm_cli.geometry import actions_to_poses, warp_with_fill
from navwm_cli.models.common import ModelError


@dataclass
class GeometricPrior:
    """The prior of one batch: ``warp`` (B, C, L, h, w) latents and ``valid`` (B, f*f, L, h, w) in {0, 1}."""

    warp: torch.Tensor
    valid: torch.Tensor

    def channels(self) -> torch.Tensor:
        """(B, C + f*f, L, h, w): what the network's input gets per future frame."""
        return torch.cat([self.warp, self.valid.to(self.warp.dtype)], dim=1)


def fold_factor(codec: Codec, image_size: int) -> int:
    """f: image pixels per latent cell along each side (the mask is folded by space-to-depth f)."""
    _c, h, w = codec.latent_shape(image_size)
    if image_size % h or image_size % w or image_size // h != image_size // w:
        raise ModelError(f"geometric prior: {image_size} px frames do not fold evenly onto {h}x{w} latents")
    return image_size // h


def prior_channels(codec: Codec, image_size: int) -> int:
    """Extra input channels per frame of a model with the geometric prior: C + f*f."""
    c, _h, _w = codec.latent_shape(image_size)
    return c + fold_factor(codec, image_size) ** 2


@torch.no_grad()
def geometric_prior(codec: Codec, rgb: torch.Tensor, depth: torch.Tensor, actions: torch.Tensor, fov_deg: float,
                    supersample: int = 2) -> GeometricPrior:
    """rgb (B, 3, H, W) in [-1, 1], depth (B, H, W) metres, actions (B, L, 4) metres -> the prior."""
    B, _, H, _W = rgb.shape
    L = actions.shape[1]
    poses = actions_to_poses(actions.float())  # (B, L, 3)
    filled, filled_depth, valid = warp_with_fill(rgb.float(), depth.float(), poses, fov_deg, supersample)
    flat_rgb = rearrange(filled, "b l c h w -> (b l) c h w")  # (B*L, 3, H, W)
    flat_depth = rearrange(filled_depth, "b l h w -> (b l) h w")  # (B*L, H, W)
    lat = codec.encode(flat_rgb, flat_depth if codec.with_depth else None)  # (B*L, C, h, w)
    f = fold_factor(codec, H)
    mask = F.pixel_unshuffle(rearrange(valid.float(), "b l h w -> (b l) 1 h w"), f) if f > 1 else \
        rearrange(valid.float(), "b l h w -> (b l) 1 h w")  # (B*L, f*f, h, w)
    warp = rearrange(lat, "(b l) c h w -> b c l h w", b=B, l=L)  # (B, C, L, h, w)
    mask = rearrange(mask, "(b l) c h w -> b c l h w", b=B, l=L)  # (B, f*f, L, h, w)
    return GeometricPrior(warp=warp, valid=mask)
