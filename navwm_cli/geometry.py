"""Reprojection of an RGB-D frame into other robot poses: the geometric world model.

With no weights at all, the current frame and its metric depth predict a good part of every
future frame: back-project each pixel to a 3-D point, move the camera to the future pose, and
project the point again. What this cannot predict is what the current frame does not show
(disocclusions, space entering the field of view); those pixels come back marked invalid.

This is used three ways: as the ``warp`` baseline of ``navwm evaluate generation`` and
``navwm evaluate navigation`` (a world model with no weights), as the *geometric prior* a
``unet3d`` model with ``geometric_prior=true`` receives as input channels (it then only has to
predict what the warp cannot), and as that model's starting point (its output is the change
from the warped frame).

Conventions (those of the embedded simulator, ``sim/scene.py``): a pinhole camera at the robot's
centre looking along its heading, square images, horizontal field of view ``fov_deg``, pixel
``(row, col)`` with row 0 at the top; metric *z*-depth (distance along the optical axis), as
MuJoCo renders it. Poses are ``(x, y, phi)`` relative to the current pose, x forward and y left
(the data format's actions, ``(x, y, cos phi, sin phi)``). The camera height never changes, so
only the planar motion matters.

Forward splatting: every source pixel is split into ``supersample`` x ``supersample``
sub-pixels (so a point seen up close still covers the pixels it should after moving closer),
each lands on its nearest target pixel, and a z-buffer keeps the nearest: one
``scatter_reduce(amin)`` over keys that pack the quantised depth (1 mm) above the sub-pixel's
index, so the winner is found exactly and deterministically, batched over every frame at once.
"""

from __future__ import annotations

import math

import torch

from navwm_cli.errors import NavwmError

NEAR = 0.05  # metres: points closer to the moved camera than this are dropped
DEPTH_QUANTUM = 1e-3  # metres: z-buffer resolution
MAX_QUANTA = 50_000  # depth is clipped at 50 m (z-buffer keys: int32 up to 64 px at supersample 3)


class GeometryError(NavwmError):
    """Reprojection inputs of the wrong shape or range."""


def focal_length(size: int, fov_deg: float) -> float:
    """Pixels: the pinhole focal length of a ``size``-wide image with horizontal FOV ``fov_deg``."""
    if not 0 < fov_deg < 180:
        raise GeometryError(f"fov_deg must lie strictly between 0 and 180 degrees, got {fov_deg}")
    return size / 2.0 / math.tan(math.radians(fov_deg) / 2.0)


def actions_to_poses(actions: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """(..., 4) actions ``(x, y, cos phi, sin phi)`` -> (..., 3) poses ``(x, y, phi)``; x, y times ``scale`` (metres)."""
    if actions.shape[-1] != 4:
        raise GeometryError(f"actions must end in 4 values (x, y, cos phi, sin phi), got shape {tuple(actions.shape)}")
    phi = torch.atan2(actions[..., 3], actions[..., 2])  # (...)
    return torch.stack([actions[..., 0] * scale, actions[..., 1] * scale, phi], dim=-1)  # (..., 3)


def reproject(rgb: torch.Tensor, depth: torch.Tensor, poses: torch.Tensor, fov_deg: float,
              supersample: int = 2) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Warp one RGB-D frame per batch item into each of its L poses.

    rgb (B, C, H, W) any float channels (RGB in [-1, 1], or RGB plus more), depth (B, H, W)
    metres, poses (B, L, 3) relative ``(x, y, phi)`` -> warped (B, L, C, H, W), warped depth
    (B, L, H, W) metres (z in the new camera) and valid (B, L, H, W) bool. Invalid pixels of the
    warped image and depth are 0.
    """
    if rgb.ndim != 4 or depth.shape != (rgb.shape[0], *rgb.shape[-2:]):
        raise GeometryError(f"rgb must be (B, C, H, W) and depth (B, H, W) to match; got {tuple(rgb.shape)} "
                            f"and {tuple(depth.shape)}")
    B, C, H, W = rgb.shape
    if poses.ndim != 3 or poses.shape[0] != B or poses.shape[2] != 3:
        raise GeometryError(f"poses must be (B={B}, L, 3) rows of (x, y, phi), got {tuple(poses.shape)}")
    if supersample < 1:
        raise GeometryError(f"supersample must be >= 1, got {supersample}")
    if H != W:
        raise GeometryError(f"reprojection assumes square frames (the simulator's), got {H}x{W}")
    L, s, dev = poses.shape[1], int(supersample), rgb.device
    f = focal_length(W, fov_deg)
    c = (W - 1) / 2.0
    P = s * s * H * W  # sub-pixels per source frame
    sub = (torch.arange(s * H, device=dev, dtype=torch.float32) + 0.5) / s - 0.5  # sub-pixel centres, pixel units
    rows, cols = torch.meshgrid(sub, sub, indexing="ij")  # (sH, sW) each
    z = depth.float().nan_to_num(0.0).repeat_interleave(s, 1).repeat_interleave(s, 2).reshape(B, 1, P)  # (B, 1, P)
    left = -(cols.reshape(1, 1, P) - c) / f * z  # (B, 1, P) metres left of the optical axis
    up_f = -(rows.reshape(1, 1, P) - c) * z  # (B, 1, P) metres up, times f
    x, y, phi = (poses[..., k].float()[:, :, None] for k in range(3))  # (B, L, 1) each
    cos, sin = torch.cos(phi), torch.sin(phi)
    # Elementwise over (B, L, P), in place where possible: this is the whole cost.
    dx, dy = z - x, left - y  # (B, L, P) the point relative to the new camera, old axes
    fwd = dx * cos  # (B, L, P) the point's depth in the new camera
    fwd.addcmul_(dy, sin)
    left2 = dy.mul_(cos).sub_(dx.mul_(sin))  # (B, L, P) left in the new camera (dx, dy reused)
    ok = (fwd > NEAR) & (z > 0)
    inv = torch.where(ok, fwd, 1.0).reciprocal_()  # (B, L, P)
    col = left2.mul_(inv).mul_(-f).add_(c + 0.5).floor_()  # (B, L, P) nearest target column
    row = inv.mul_(up_f).neg_().add_(c + 0.5).floor_()  # (B, L, P) nearest target row
    ok &= (col >= 0) & (col < W) & (row >= 0) & (row < H)
    frame = torch.arange(B * L, device=dev, dtype=torch.int32).view(B, L, 1) * (H * W)
    target = (row.to(torch.int32) * W).add_(col.to(torch.int32)).add_(frame)  # (B, L, P) flat output pixel
    target.masked_fill_(~ok, B * L * H * W)  # dropped points go to one spare slot
    # Keys pack the depth above the sub-pixel index; int32 while they fit (64 px), else int64.
    kdt = torch.int32 if (MAX_QUANTA + 1) * P < 2**31 - 1 else torch.int64
    quanta = fwd.div_(DEPTH_QUANTUM).clamp_(0, MAX_QUANTA).round_().to(kdt)  # (B, L, P)
    key = quanta.mul_(P).add_(torch.arange(P, device=dev, dtype=kdt))  # (B, L, P): amin picks the nearest point
    big = torch.iinfo(kdt).max
    best = torch.full((B * L * H * W + 1,), big, dtype=kdt, device=dev)
    best.scatter_reduce_(0, target.view(-1).long(), key.view(-1), reduce="amin")
    best = best[:-1].view(B, L, H * W)  # (B, L, H W) winning keys
    valid = best != big
    winner = torch.where(valid, best % P, 0)  # sub-pixel index in the source frame
    src_pixel = (winner // (s * W) // s) * W + (winner % (s * W)) // s  # (B, L, H W) source pixel index
    flat = rgb.reshape(B, 1, C, H * W).expand(B, L, C, H * W)
    warped = torch.gather(flat, 3, src_pixel.long()[:, :, None].expand(B, L, C, H * W)).view(B, L, C, H, W)
    warped = warped * valid.view(B, L, 1, H, W).to(warped.dtype)
    new_depth = torch.where(valid, (best // P).float() * DEPTH_QUANTUM, 0.0).view(B, L, H, W)
    valid = valid.view(B, L, H, W)
    return warped, new_depth, valid


def warp_with_fill(rgb: torch.Tensor, depth: torch.Tensor, poses: torch.Tensor, fov_deg: float,
                   supersample: int = 2) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`reproject`, with invalid pixels left as the current frame's (rgb and depth).

    Returns (B, L, C, H, W), (B, L, H, W) and the valid mask (B, L, H, W). This is the
    ``warp`` baseline's prediction and the geometric prior's starting point.
    """
    warped, new_depth, valid = reproject(rgb, depth, poses, fov_deg, supersample)
    L = poses.shape[1]
    cur = rgb[:, None].expand(-1, L, -1, -1, -1)  # (B, L, C, H, W)
    filled = torch.where(valid[:, :, None], warped, cur)
    filled_depth = torch.where(valid, new_depth, depth.float()[:, None].expand(-1, L, -1, -1))
    return filled, filled_depth, valid
