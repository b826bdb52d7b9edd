"""Reprojection of RGB-D frames (navwm_cli.geometry): exact where it can be, checked against the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from navwm_cli.geometry import GeometryError, actions_to_poses, focal_length, reproject, warp_with_fill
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
