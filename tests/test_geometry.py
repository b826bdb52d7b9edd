"""Reprojection of RGB-D frames (navwm_cli.geometry): exact where it can be, checked against the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from navwm_cli import geometry
from navwm_cli.geometry import (
    DEPTH_QUANTUM,
    MAX_QUANTA,
    NEAR,
    GeometryError,
    actions_to_poses,
    focal_length,
    reproject,
    warp_with_fill,
)
from navwm_cli.metrics.image import psnr
from navwm_cli.sim import make_env


def _tensor(rgb: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(rgb).permute(2, 0, 1)[None].float()  # (1, 3, H, W) 0..255


def test_identity_pose_returns_the_frame_and_every_pixel_is_valid():
    rng = np.random.default_rng(0)
    rgb = torch.as_tensor(rng.uniform(-1, 1, (2, 3, 16, 16)), dtype=torch.float32)
    depth = torch.as_tensor(rng.uniform(0.5, 4.0, (2, 16, 16)), dtype=torch.float32)
    for s in (1, 2, 3):
        warped, new_depth, valid = reproject(rgb, depth, torch.zeros(2, 3, 3), 90.0, s)
        assert valid.all()
        torch.testing.assert_close(warped, rgb[:, None].expand(-1, 3, -1, -1, -1))
        torch.testing.assert_close(new_depth, depth[:, None].expand(-1, 3, -1, -1), atol=1e-3, rtol=0)


def test_a_pure_turn_shifts_the_image_by_the_focal_geometry():
    """Turning left by phi moves a point at the image centre right by f tan(phi) pixels, at any depth."""
    size, fov = 32, 90.0
    f = focal_length(size, fov)
    rgb = torch.zeros(1, 3, size, size)
    rgb[0, 0, :, 15:17] = 1.0  # a red stripe at the centre columns
    depth = torch.full((1, size, size), 2.0)
    phi = math.atan(6 / f)  # 6 pixels
    warped, _, valid = reproject(rgb, depth, torch.tensor([[[0.0, 0.0, phi]]]), fov, 2)
    red_cols = torch.nonzero(warped[0, 0, 0, size // 2] > 0.5).flatten().tolist()
    assert red_cols == [21, 22]
    assert not valid[0, 0, 16, :5].any() and valid[0, 0, 16, 8:].all()  # new space entered from the left edge


def test_nearer_points_win_the_z_buffer():
    """Driving forward, a near object in front of a far wall keeps covering it."""
    rgb = torch.zeros(1, 3, 16, 16)
    depth = torch.full((1, 16, 16), 5.0)
    rgb[0, 1, 6:10, 6:10], depth[0, 6:10, 6:10] = 1.0, 1.0  # a green box 1 m ahead on a far wall
    warped, new_depth, _ = reproject(rgb, depth, torch.tensor([[[0.5, 0.0, 0.0]]]), 90.0, 2)
    assert warped[0, 0, 1, 8, 8] == 1.0 and new_depth[0, 0, 8, 8] == pytest.approx(0.5, abs=1e-3)
    green = (warped[0, 0, 1] > 0.5).sum().item()
    assert green > 16  # it looks bigger from closer


def test_warp_predicts_the_simulator_better_than_copy():
    """On real renders of apartment-7: PSNR well above copying, depth within centimetres where valid."""
    env = make_env("apartment-7", image_size=64)
    rng = np.random.default_rng(1)
    rel = np.array([[0.3, 0.05, 0.25], [0.0, 0.0, -0.5], [0.5, -0.1, 0.1]])
    gains, errors = [], []
    try:
        for _ in range(4):
            p = env.sample_free_pose(rng, clearance=0.4)
            here = env.render_at(p)
            c, s = math.cos(p[2]), math.sin(p[2])
            futures = [env.render_at([p[0] + c * x - s * y, p[1] + s * x + c * y, p[2] + a]) for x, y, a in rel]
            truth = np.stack([o.rgb for o in futures])
            warped, new_depth, valid = warp_with_fill(_tensor(here.rgb), torch.as_tensor(here.depth)[None],
                                                      torch.as_tensor(rel, dtype=torch.float32)[None], env.robot.fov_deg)
            pred = warped[0].permute(0, 2, 3, 1).round().clamp(0, 255).byte().numpy()
            gains.append(psnr(pred, truth).mean() - psnr(np.repeat(here.rgb[None], 3, 0), truth).mean())
            true_depth = np.stack([o.depth for o in futures])
            errors.append(np.median(np.abs(new_depth[0].numpy() - true_depth)[valid[0].numpy()]))
    finally:
        env.close()
    assert np.mean(gains) > 2.5, gains
    assert max(errors) < 0.03, errors


def test_actions_to_poses_and_bad_inputs():
    a = torch.tensor([[[1.0, 2.0, math.cos(0.3), math.sin(0.3)]]])
    torch.testing.assert_close(actions_to_poses(a, scale=2.0), torch.tensor([[[2.0, 4.0, 0.3]]]))
    with pytest.raises(GeometryError, match="4 values"):
        actions_to_poses(torch.zeros(1, 2, 3))
    with pytest.raises(GeometryError, match="to match"):
        reproject(torch.zeros(1, 3, 8, 8), torch.zeros(1, 4, 4), torch.zeros(1, 1, 3), 90.0)
    with pytest.raises(GeometryError, match=r"poses must be \(B=1, L, 3\)"):
        reproject(torch.zeros(1, 3, 8, 8), torch.zeros(1, 8, 8), torch.zeros(1, 1, 4), 90.0)
    with pytest.raises(GeometryError, match="fov_deg"):
        focal_length(64, 180.0)


# The straightforward implementation that reproject replaced (on 2026-12-16), kept as the reference its
# output must equal: every sub-pixel over (B, L, P) at once, one elementwise pass per operation.
def reference_reproject(rgb: torch.Tensor, depth: torch.Tensor, poses: torch.Tensor, fov_deg: float,
                        supersample: int = 2) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    B, C, H, W = rgb.shape
    L, s, dev = poses.shape[1], int(supersample), rgb.device
    f = focal_length(W, fov_deg)
    c = (W - 1) / 2.0
    P = s * s * H * W
    sub = (torch.arange(s * H, device=dev, dtype=torch.float32) + 0.5) / s - 0.5
    rows, cols = torch.meshgrid(sub, sub, indexing="ij")
    z = depth.float().nan_to_num(0.0).repeat_interleave(s, 1).repeat_interleave(s, 2).reshape(B, 1, P)
    left = -(cols.reshape(1, 1, P) - c) / f * z
    up_f = -(rows.reshape(1, 1, P) - c) * z
    x, y, phi = (poses[..., k].float()[:, :, None] for k in range(3))
    cos, sin = torch.cos(phi), torch.sin(phi)
    dx, dy = z - x, left - y
    fwd = dx * cos
    fwd.addcmul_(dy, sin)
    left2 = dy.mul_(cos).sub_(dx.mul_(sin))
    ok = (fwd > NEAR) & (z > 0)
    inv = torch.where(ok, fwd, 1.0).reciprocal_()
    col = left2.mul_(inv).mul_(-f).add_(c + 0.5).floor_()
    row = inv.mul_(up_f).neg_().add_(c + 0.5).floor_()
    ok &= (col >= 0) & (col < W) & (row >= 0) & (row < H)
    frame = torch.arange(B * L, device=dev, dtype=torch.int32).view(B, L, 1) * (H * W)
    target = (row.to(torch.int32) * W).add_(col.to(torch.int32)).add_(frame)
    target.masked_fill_(~ok, B * L * H * W)
    kdt = torch.int32 if (MAX_QUANTA + 1) * P < 2**31 - 1 else torch.int64
    quanta = fwd.div_(DEPTH_QUANTUM).clamp_(0, MAX_QUANTA).round_().to(kdt)
    key = quanta.mul_(P).add_(torch.arange(P, device=dev, dtype=kdt))
    big = torch.iinfo(kdt).max
    best = torch.full((B * L * H * W + 1,), big, dtype=kdt, device=dev)
    best.scatter_reduce_(0, target.view(-1).long(), key.view(-1), reduce="amin")
    best = best[:-1].view(B, L, H * W)
    valid = best != big
    winner = torch.where(valid, best % P, 0)
    src_pixel = (winner // (s * W) // s) * W + (winner % (s * W)) // s
    flat = rgb.reshape(B, 1, C, H * W).expand(B, L, C, H * W)
    warped = torch.gather(flat, 3, src_pixel.long()[:, :, None].expand(B, L, C, H * W)).view(B, L, C, H, W)
    warped = warped * valid.view(B, L, 1, H, W).to(warped.dtype)
    new_depth = torch.where(valid, (best // P).float() * DEPTH_QUANTUM, 0.0).view(B, L, H, W)
    return warped, new_depth, valid.view(B, L, H, W)


def reference_warp_with_fill(rgb, depth, poses, fov_deg, supersample=2):
    warped, new_depth, valid = reference_reproject(rgb, depth, poses, fov_deg, supersample)
    cur = rgb[:, None].expand(-1, poses.shape[1], -1, -1, -1)
    filled = torch.where(valid[:, :, None], warped, cur)
    filled_depth = torch.where(valid, new_depth, depth.float()[:, None].expand(-1, poses.shape[1], -1, -1))
    return filled, filled_depth, valid


def realistic_inputs(B: int, L: int, size: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random rgb, depth 0.3-8 m of tilted planes plus noise with 2 % zeros and 1 % NaN, and poses: forward
    and backward motion, strafing and turns up to 60 degrees, the identity and a pure turn among them."""
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(B, 3, size, size, generator=g) * 2 - 1
    v, u = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
    a, b, d = (torch.rand(3, B, 1, 1, generator=g) * torch.tensor([7.7, 2.0, 2.0]).view(3, 1, 1, 1)).unbind(0)
    depth = (0.3 + a + b * v + (d - 1) * u).clamp(0.3, 8.0) + 0.05 * torch.rand(B, size, size, generator=g)
    holes = torch.rand(B, size, size, generator=g)
    depth[holes < 0.02] = 0.0
    depth[(holes >= 0.02) & (holes < 0.03)] = float("nan")
    x = torch.rand(B, L, generator=g) * 1.5 - 0.3
    y = (torch.rand(B, L, generator=g) - 0.5) * 0.6
    phi = (torch.rand(B, L, generator=g) - 0.5) * 2.1
    poses = torch.stack([x, y, phi], -1)
    poses[:, 0] = 0.0  # the identity
    poses[:, 1, :2] = 0.0  # a pure turn
    return rgb, depth, poses


def differing(new: tuple, ref: tuple) -> tuple[int, int]:
    """Pixels (of B L H W) where warped rgb, depth or valid are not bit for bit the reference's."""
    (w1, d1, v1), (w2, d2, v2) = new, ref
    assert w1.shape == w2.shape and d1.shape == d2.shape and v1.shape == v2.shape
    same = (w1.view(torch.int32) == w2.view(torch.int32)).all(2) & (d1.view(torch.int32) == d2.view(torch.int32))
    same &= v1 == v2
    return int((~same).sum()), same.numel()


@pytest.mark.parametrize("supersample", [1, 2, 3])
@pytest.mark.parametrize("chunk", [None, 5000])  # the default passes, and one pose (or a few frames) per pass
def test_reproject_equals_the_reference_implementation(supersample, chunk, monkeypatch):
    """Bit for bit on realistic inputs (the per-element float operations are those of the reference):
    the tolerance the world model allows, 0.01 % of pixels, is not needed."""
    if chunk is not None:
        monkeypatch.setattr(geometry, "CHUNK_POINTS", chunk)
    cases = [(4, 5, 64, 90.0, 0), (3, 4, 64, 90.0, 1), (5, 3, 15, 70.0, 2), (2, 6, 17, 100.0, 3)]
    for B, L, size, fov, seed in cases:
        rgb, depth, poses = realistic_inputs(B, L, size, seed)
        for new, ref in ((reproject, reference_reproject), (warp_with_fill, reference_warp_with_fill)):
            got, want = new(rgb, depth, poses, fov, supersample), ref(rgb, depth, poses, fov, supersample)
            bad, total = differing(got, want)
            assert bad <= 1e-4 * total, (new.__name__, B, L, size, supersample, bad, total)
            assert bad == 0, (new.__name__, B, L, size, supersample, bad, total)
            assert 0.3 < want[2].float().mean() < 0.95  # a realistic share of the frame is valid


def test_non_finite_poses_give_invalid_frames_as_before():
    rgb, depth, poses = realistic_inputs(2, 4, 16, 4)
    poses[0, 2, 0], poses[1, 3, 2], poses[1, 1, 1] = float("nan"), float("inf"), -float("inf")
    for new, ref in ((reproject, reference_reproject), (warp_with_fill, reference_warp_with_fill)):
        got, want = new(rgb, depth, poses, 90.0, 2), ref(rgb, depth, poses, 90.0, 2)
        assert differing(got, want)[0] == 0
        assert not got[2][0, 2].any() and not got[2][1, 3].any() and not got[2][1, 1].any()


def test_nearest_in_row_fill_takes_the_closest_valid_pixel_of_the_row():
    from navwm_cli.geometry import fill_nearest_in_row

    frames = torch.arange(6.0).view(1, 1, 1, 6).repeat(1, 2, 1, 1)  # (B, C, H, W): 2 channels, one row
    valid = torch.tensor([[[False, True, False, False, True, False]]])
    assert fill_nearest_in_row(frames, valid)[0, :, 0].tolist() == [[1, 1, 1, 4, 4, 4]] * 2  # ties go left
    empty = torch.zeros(1, 1, 6, dtype=torch.bool)
    assert torch.equal(fill_nearest_in_row(frames, empty), frames)  # no valid pixel: the row stays
    with pytest.raises(GeometryError, match="valid must be"):
        fill_nearest_in_row(frames, valid[..., :5])


def test_background_fill_takes_the_farther_edge_of_each_hole():
    from navwm_cli.geometry import fill_background_in_row, fill_nearest_in_row, warp_with_fill

    frames = torch.arange(6.0).view(1, 1, 1, 6).repeat(1, 2, 1, 1)  # (B, C, H, W): 2 channels, one row
    valid = torch.tensor([[[False, True, False, False, True, False]]])
    far_right = torch.tensor([[[0.0, 1.0, 0.0, 0.0, 3.0, 0.0]]])  # the right edge is background
    assert fill_background_in_row(frames, valid, far_right)[0, :, 0].tolist() == [[1, 1, 4, 4, 4, 4]] * 2
    far_left = torch.tensor([[[0.0, 3.0, 0.0, 0.0, 1.0, 0.0]]])
    assert fill_background_in_row(frames, valid, far_left)[0, :, 0].tolist() == [[1, 1, 1, 1, 4, 4]] * 2
    level = torch.tensor([[[0.0, 2.0, 0.0, 0.0, 2.0, 0.0]]])  # equal depth: the nearest, as the nearest fill
    assert torch.equal(fill_background_in_row(frames, valid, level), fill_nearest_in_row(frames, valid))
    with pytest.raises(GeometryError, match="depth must be"):
        fill_background_in_row(frames, valid, far_left[..., :5])
    # In the warp: valid pixels are the warp's own, and a hole is never filled nearer than the nearest fill.
    rgb, depth, poses = realistic_inputs(2, 4, 16, 4)
    plain, plain_depth, ok = warp_with_fill(rgb, depth, poses, 90.0, 2, fill="nearest")
    bg, bg_depth, ok2 = warp_with_fill(rgb, depth, poses, 90.0, 2, fill="background")
    assert torch.equal(ok, ok2) and torch.equal(bg[ok.unsqueeze(2).expand_as(bg)], plain[ok.unsqueeze(2).expand_as(bg)])
    assert (bg_depth >= plain_depth).all() and (bg_depth > plain_depth).any()
    assert not torch.equal(bg, plain)  # some hole has a farther edge that is not its nearest
    with pytest.raises(GeometryError, match="fill 'left'"):
        warp_with_fill(rgb, depth, poses, 90.0, 2, fill="left")
