"""The planner's action space: unicycle arcs, velocity limits, the anchor grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navwm_cli.planning import PlanningError, VelocityLimits, anchor_grid, integrate_unicycle, waypoints_to_actions


def test_straight_line_and_quarter_circle_match_hand_computed_poses():
    dt = 0.25
    straight = integrate_unicycle(np.full((1, 4, 2), [0.4, 0.0]), dt)[0]  # 0.1 m per step
    np.testing.assert_allclose(straight, [[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0], [0.4, 0, 0]], atol=1e-12)
    # v = 0.5, w = pi/2 for 1 s (4 steps): a quarter circle of radius 1/pi to the left.
    r = 0.5 / (math.pi / 2)
    arc = integrate_unicycle(np.full((1, 4, 2), [0.5, math.pi / 2]), dt)[0]
    np.testing.assert_allclose(arc[-1], [r, r, math.pi / 2], atol=1e-12)
    theta = math.pi / 8  # after one step
    np.testing.assert_allclose(arc[0], [r * math.sin(theta), r * (1 - math.cos(theta)), theta], atol=1e-12)


def test_turn_in_place_and_right_turn_mirror_left():
    spin = integrate_unicycle(np.full((1, 3, 2), [0.0, -1.0]), 0.5)[0]
    np.testing.assert_allclose(spin[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(spin[:, 2], [-0.5, -1.0, -1.5])
    left = integrate_unicycle(np.full((1, 5, 2), [0.3, 0.7]), 0.25)[0]
    right = integrate_unicycle(np.full((1, 5, 2), [0.3, -0.7]), 0.25)[0]
    np.testing.assert_allclose(right, left * [1, -1, -1], atol=1e-12)


def test_mixed_sequence_agrees_with_the_simulator_step():
    from navwm_cli.sim.env import unicycle_step

    commands = np.array([[0.5, 0.0], [0.2, 1.0], [0.4, -0.6], [0.0, 0.5], [0.3, 0.0]])
    pose = (0.0, 0.0, 0.0)
    expected = []
    for v, w in commands:
        pose = unicycle_step(*pose, v, w, 0.25)
        expected.append(pose)
    np.testing.assert_allclose(integrate_unicycle(commands[None], 0.25)[0], expected, atol=1e-12)


def test_actions_are_position_and_heading_cos_sin():
    wp = np.array([[[1.0, 2.0, math.pi / 2], [0.5, -1.0, math.pi]]])
    np.testing.assert_allclose(waypoints_to_actions(wp), [[[1, 2, 0, 1], [0.5, -1, -1, 0]]], atol=1e-6)
    np.testing.assert_allclose(waypoints_to_actions(wp, scale=0.5)[..., :2], [[[2, 4], [1, -2]]])


def test_limits_clip_and_forbid_reverse_by_default():
    limits = VelocityLimits.of_robot(0.5, 1.0)
    clipped = limits.clip(np.array([[[2.0, -3.0], [-1.0, 0.2]]]))
    np.testing.assert_allclose(clipped, [[[0.5, -1.0], [0.0, 0.2]]])
    assert VelocityLimits.of_robot(0.5, 1.0, reverse=True).clip(np.array([-1.0, 0.0]))[0] == -0.5
    with pytest.raises(PlanningError, match="min_v"):
        VelocityLimits(1.0, 0.5, 1.0)


def test_anchor_grid_covers_forward_motion_and_both_turn_signs():
    limits = VelocityLimits.of_robot(0.5, 1.0)
    anchors = anchor_grid(32, 11, limits)
    assert anchors.shape == (32, 11, 2)
    assert np.all(anchors == anchors[:, :1])  # constant over the horizon
    pairs = {tuple(p) for p in anchors[:, 0].round(6)}
    assert len(pairs) == 32  # no duplicates
    v, w = anchors[:, 0, 0], anchors[:, 0, 1]
    assert (0.5, 0.0) in pairs  # full speed straight ahead
    assert np.any((v > 0) & (w > 0)) and np.any((v > 0) & (w < 0))
    assert w.max() == pytest.approx(1.0) and w.min() == pytest.approx(-1.0) and v.max() == pytest.approx(0.5)
    assert np.all(limits.clip(anchors) == anchors)
    np.testing.assert_allclose(np.sort(w), np.sort(-w))  # left and right symmetric
    assert anchor_grid(3, 2, limits)[:, 0].tolist() == [[0.5, -1.0], [0.5, 0.0], [0.5, 1.0]]
    with pytest.raises(PlanningError, match="at least 3"):
        anchor_grid(2, 11, limits)
