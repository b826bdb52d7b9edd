"""The ``latent-l2`` and ``point`` scorers and ``SCORERS`` (LPIPS has its own file)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navwm_cli.codecs import PixelCodec, images_from_uint8
from navwm_cli.scoring import Imagination, ScorerError
from navwm_cli.scoring.builtin import SCORERS
from navwm_cli.scoring.latent_l2 import LatentL2Scorer
from navwm_cli.scoring.point import PointScorer
from tests.helpers import imagination


def test_scorers_export():
    from navwm_cli.scoring.base import kinds_of

    assert [c.scorer_id for c in SCORERS] == ["lpips", "latent-l2", "distance", "point", "textimage", "critic"]
    assert [kinds_of(c) for c in SCORERS] == [("image",), ("image",), ("image",), ("point",), ("text",),
                                              ("image", "text", "point")]


# ---------------------------------------------------------------- latent-l2


def test_latent_l2_is_mse_in_pixel_space_whatever_the_factor():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (3, 2, 8, 8, 3), dtype=np.uint8)
    goal = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
    want = ((rgb[:, -1].astype(float) / 127.5 - goal.astype(float) / 127.5) ** 2).mean(axis=(1, 2, 3))
    for factor in (1, 2, 4):
        s = LatentL2Scorer(factor=factor)
        np.testing.assert_allclose(s.score(imagination(rgb), s.encode_goal(goal)), want, rtol=1e-5)
    mean = LatentL2Scorer(frames="mean")
    want_mean = ((rgb.astype(float) / 127.5 - goal.astype(float) / 127.5) ** 2).mean(axis=(2, 3, 4)).mean(axis=1)
    np.testing.assert_allclose(mean.score(imagination(rgb), mean.encode_goal(goal)), want_mean, rtol=1e-5)
    closest = LatentL2Scorer(frames="min")
    rgb[0, 0] = goal  # candidate 0 passes through the goal view on its way
    want_min = ((rgb.astype(float) / 127.5 - goal.astype(float) / 127.5) ** 2).mean(axis=(2, 3, 4)).min(axis=1)
    got = closest.score(imagination(rgb), closest.encode_goal(goal))
    np.testing.assert_allclose(got, want_min, rtol=1e-5, atol=1e-9)
    assert got[0] == 0.0 and got[1] > 0


def test_latent_l2_uses_imagination_latents_only_with_a_codec():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (2, 3, 8, 8, 3), dtype=np.uint8)
    goal = rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
    codec = PixelCodec(factor=2)
    z_goal = codec.encode(images_from_uint8(goal))  # (1, 12, 4, 4)
    latents = torch.stack([z_goal[0]] * 3, dim=1)[None].repeat(2, 1, 1, 1, 1)  # (N, C, L, h, w): all at the goal
    latents[1, :, -1] += 0.5
    with_codec = LatentL2Scorer(codec=codec)
    costs = with_codec.score(imagination(rgb, latents=latents), with_codec.encode_goal(goal))
    np.testing.assert_allclose(costs, [0.0, 0.25], atol=1e-6)  # from the latents, not the (random) rgb
    rgb_only = LatentL2Scorer(codec=codec, use_latents=False)
    assert (rgb_only.score(imagination(rgb, latents=latents), rgb_only.encode_goal(goal)) > 0.05).all()
    default = LatentL2Scorer()  # no codec: the imagination's latents are not in a known space, rgb is used
    np.testing.assert_allclose(default.score(imagination(rgb, latents=latents), default.encode_goal(goal)),
                               rgb_only.score(imagination(rgb), rgb_only.encode_goal(goal)), rtol=1e-5)


def test_latent_l2_errors_name_the_problem():
    with pytest.raises(ScorerError, match=r"scorer 'latent-l2': option factor=0 is not valid: expected an integer >= 1"):
        LatentL2Scorer(factor=0)
    with pytest.raises(ScorerError, match=r"scorer 'latent-l2': unknown option pol=8; its options are: pool, frames"):
        LatentL2Scorer(pol=8)
    with pytest.raises(ScorerError, match="built with depth"):
        LatentL2Scorer(codec=PixelCodec(with_depth=True))
    with pytest.raises(ScorerError, match="codec must be a navwm Codec instance, got str"):
        LatentL2Scorer(codec="pixel")
    s = LatentL2Scorer(factor=4)
    with pytest.raises(ScorerError, match="not divisible by factor 4"):
        s.encode_goal(np.zeros((6, 6, 3), np.uint8))
    goal = s.encode_goal(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ScorerError, match=r"differ in shape"):
        s.score(imagination(np.zeros((1, 1, 16, 16, 3), np.uint8)), goal)
    with pytest.raises(ScorerError, match="wants a image goal"):
        s.encode_goal(np.zeros((8, 8), np.uint8))


# ---------------------------------------------------------------- point


def _straight(n: int, length: int, ends: np.ndarray) -> np.ndarray:
    """(N, L, 3) waypoints on straight lines from the origin to ``ends`` (N, 2)."""
    t = np.linspace(1.0 / length, 1.0, length)[None, :, None]
    xy = t * ends[:, None, :]
    return np.concatenate([xy, np.zeros((n, length, 1))], axis=2)


def test_point_distance_is_from_the_end_in_the_odometry_frame():
    ends = np.array([[1.0, 0.0], [0.0, 1.0]])  # robot frame
    pose = (2.0, 1.0, np.pi / 2)  # facing +y in odometry: robot-frame (1, 0) is odom (2, 2)
    im = imagination(np.zeros((2, 3, 8, 8, 3), np.uint8), _straight(2, 3, ends), pose)
    s = PointScorer(obstacle_weight=0.0)
    np.testing.assert_allclose(s.score(im, s.encode_goal([2.0, 2.0])), [0.0, np.sqrt(2.0)], atol=1e-12)
    s2 = PointScorer(distance_weight=3.0, obstacle_weight=0.0)
    np.testing.assert_allclose(s2.score(im, s2.encode_goal((2.0, 2.0))), [0.0, 3 * np.sqrt(2.0)], atol=1e-12)


def test_point_obstacle_term_from_central_depth():
    n, length, h, w = 2, 2, 8, 8
    depth = np.full((n, length, h, w), 3.0)
    depth[1, 0, 2:6, 2:6] = 0.2  # candidate 1, frame 0: something 0.2 m ahead in the central half
    depth[1, 1, 0, 0] = 0.0  # outside the centre: ignored
    im = imagination(np.zeros((n, length, h, w, 3), np.uint8), _straight(n, length, np.zeros((n, 2))), depth=depth)
    s = PointScorer(obstacle_weight=2.0, min_clearance=0.5)
    # candidate 1: relu(0.5 - 0.2) = 0.3 on frame 0, 0 on frame 1 -> mean 0.15, times 2
    np.testing.assert_allclose(s.score(im, s.encode_goal([0.0, 0.0])), [0.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(s.obstacle_term(im), [0.0, 0.15], atol=1e-12)
    wide = PointScorer(center=1.0, min_clearance=0.5)  # the whole frame: the close patch averages out
    np.testing.assert_allclose(wide.obstacle_term(im), [0.0, 0.0], atol=1e-12)
    far = PointScorer(min_clearance=3.5)  # everything is inside 3.5 m: 0.5 per frame, plus the close patch
    np.testing.assert_allclose(far.obstacle_term(im), [0.5, (3.3 + 0.5) / 2], atol=1e-12)


def test_point_depth_from_a_provider_when_the_model_has_none():
    calls = []

    class Provider:
        def predict(self, rgb):
            calls.append(rgb.shape)
            return np.where(rgb[..., 0] > 100, 0.1, 4.0)  # bright red = close

    rgb = np.zeros((3, 2, 8, 8, 3), np.uint8)
    rgb[2, :, :, :, 0] = 255
    im = imagination(rgb, _straight(3, 2, np.zeros((3, 2))))
    s = PointScorer(depth_provider=Provider())
    np.testing.assert_allclose(s.score(im, s.encode_goal([0.0, 0.0])), [0.0, 0.0, 0.4], atol=1e-12)
    assert calls == [(6, 8, 8, 3)]  # all N L frames in one call
    s_fn = PointScorer(depth_provider=Provider().predict)  # a plain callable works too
    np.testing.assert_allclose(s_fn.score(im, s_fn.encode_goal([0.0, 0.0])), [0.0, 0.0, 0.4], atol=1e-12)
    im.depth = np.full((3, 2, 8, 8), 5.0)  # the model's own depth wins under "auto"
    np.testing.assert_allclose(s.score(im, s.encode_goal([0.0, 0.0])), 0.0, atol=1e-12)
    only_provider = PointScorer(depth_source="provider", depth_provider=Provider())
    assert only_provider.score(im, only_provider.encode_goal([0.0, 0.0]))[2] == pytest.approx(0.4)


def test_point_without_any_depth_says_so(caplog):
    """An RGB-only world model with no depth provider: on "auto" the obstacle term is off and the map stays
    empty, each said once in a warning; a source named explicitly that has nothing is an error."""
    import logging

    from navwm_cli.scoring import base

    base._WARNED.discard("point-obstacle")
    base._WARNED.discard("point-memory")
    im = imagination(np.zeros((1, 2, 8, 8, 3), np.uint8), _straight(1, 2, np.ones((1, 2))))
    s = PointScorer()
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            s.observe(np.zeros((8, 8, 3), np.uint8), None, np.zeros(3), None)
            assert s.score(im, s.encode_goal([0.0, 0.0]))[0] == pytest.approx(np.sqrt(2))  # the straight line alone
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 2 and "obstacle term is 0" in said[1] and "straight line" in said[0], said
    with pytest.raises(ScorerError, match="depth_source='imagination' but the world model imagined no depth"):
        PointScorer(depth_source="imagination").score(im, np.zeros(2))
    with pytest.raises(ScorerError, match="memory=true maps the robot's depth frames"):
        PointScorer(depth_source="imagination").observe(np.zeros((8, 8, 3), np.uint8), None, np.zeros(3), None)
    assert PointScorer(obstacle_weight=0).score(im, np.zeros(2))[0] == pytest.approx(np.sqrt(2))
    with pytest.raises(ScorerError, match="depth_source='provider' but no depth_provider"):
        PointScorer(depth_source="provider")
    with pytest.raises(ScorerError, match=r"depth_provider returned \(2, 8\), expected \(2, H, W\)"):
        PointScorer(depth_provider=lambda rgb: np.zeros((2, 8))).score(im, np.zeros(2))


def test_point_option_and_goal_errors():
    with pytest.raises(ScorerError, match="option obstacle_weight=-1 is not valid: expected a number >= 0"):
        PointScorer(obstacle_weight=-1)
    with pytest.raises(ScorerError, match=r"option center=0 is not valid: expected a number in \(0, 1\]"):
        PointScorer(center=0)
    with pytest.raises(ScorerError, match="option depth_source=lidar is not valid: expected one of auto, imagination, provider"):
        PointScorer(depth_source="lidar")
    with pytest.raises(ScorerError, match=r"wants a point goal, got ndarray\(3,\)"):
        PointScorer().encode_goal(np.zeros(3))
    with pytest.raises(ScorerError, match="must be finite"):
        PointScorer().encode_goal([np.nan, 0.0])


def test_latent_l2_pool_forgives_a_small_shift_and_scorer_options_parse():
    from navwm_cli.planning.command import resolve_scorer
    from navwm_cli.scoring.latent_l2 import LatentL2Scorer

    scorer = resolve_scorer("latent-l2:pool=8,frames=mean", "image")
    assert isinstance(scorer, LatentL2Scorer) and scorer.options == LatentL2Scorer.Options(pool=8, frames="mean")
    assert scorer.pool == 8 and scorer.frames == "mean"
    rng = np.random.default_rng(0)
    goal = np.kron(rng.integers(0, 255, (8, 8, 3)), np.ones((8, 8, 1))).astype(np.uint8)  # (64, 64, 3) blocks
    shifted = np.roll(goal, 1, axis=1)
    other = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    rgb = np.stack([shifted, other])[:, None]  # (2, 1, 64, 64, 3)
    imagination = Imagination(rgb=rgb, waypoints=np.zeros((2, 1, 3)), pose=np.zeros(3))
    plain, pooled = LatentL2Scorer(), LatentL2Scorer(pool=8)
    c_plain = plain.score(imagination, plain.encode_goal(goal))
    c_pooled = pooled.score(imagination, pooled.encode_goal(goal))
    assert c_pooled[0] < c_pooled[1] and c_pooled[0] / c_pooled[1] < c_plain[0] / c_plain[1]
    with pytest.raises(ScorerError, match="pool"):
        LatentL2Scorer(pool=0)
    with pytest.raises(ScorerError, match="does not divide"):
        LatentL2Scorer(pool=7).score(imagination, LatentL2Scorer(pool=7).encode_goal(goal))


def test_the_clearance_term_penalises_looking_into_a_wall():
    from navwm_cli.planning.command import resolve_scorer

    goal = np.full((16, 16, 3), 100, np.uint8)
    rgb = np.broadcast_to(goal, (2, 2, 16, 16, 3)).copy()  # both candidates see the goal exactly
    depth = np.stack([np.full((2, 16, 16), 0.1), np.full((2, 16, 16), 3.0)])  # (2, L, H, W): a wall 0.1 m ahead / open
    imagination = Imagination(rgb=rgb, waypoints=np.zeros((2, 2, 3)), pose=np.zeros(3), depth=depth)
    scorer = resolve_scorer("latent-l2 + 2*clearance", "image")
    # A wall 0.1 m ahead is 0.4 m inside the 0.5 m clearance: 0.8 of it.
    np.testing.assert_allclose(scorer.score(imagination, scorer.encode_goal(goal)), [2.0 * 0.8, 0.0], atol=1e-9)
    no_depth = Imagination(rgb=rgb, waypoints=np.zeros((2, 2, 3)), pose=np.zeros(3))  # e.g. topological localisation
    np.testing.assert_allclose(scorer.score(no_depth, scorer.encode_goal(goal)), [0.0, 0.0], atol=1e-9)


def test_nearest_obstacle_penalty_sees_walls_not_the_floor_in_real_depth():
    from navwm_cli.scoring.terms import nearest_obstacle_penalty
    from navwm_cli.sim.env import NavEnv
    from navwm_cli.sim.scene import empty_room

    with NavEnv(empty_room(4.0, 4.0)) as env:  # walls at x = 0 and 4
        frames = []
        for x in (2.0, 3.7):  # the wall 2 m / 0.3 m ahead
            env.set_pose([x, 2.0, 0.0])
            frames.append(env.render().depth)
        depth = np.stack(frames)[:, None]  # (2, 1, H, W)
        cam = dict(camera_height=env.robot.camera_height, fov_deg=env.robot.fov_deg)
        far, near = (float(d[0, 32, 32]) for d in depth)  # z-depth to the wall's face (a plane facing the camera)
        assert 1.8 < far < 2.0 and 0.2 < near < 0.3
        np.testing.assert_allclose(nearest_obstacle_penalty(depth, 0.5, **cam), [0.0, (0.5 - near) / 0.5], atol=0.01)
        # With a 2.5 m clearance the floor right in front (nearer than 1 m at the bottom rows) must not count.
        np.testing.assert_allclose(nearest_obstacle_penalty(depth[:1], 2.5, **cam), [(2.5 - far) / 2.5], atol=0.01)


def test_clearance_from_seen_depth_reprojects_the_real_frame_into_each_candidates_pose():
    from navwm_cli.scoring.terms import Clearance, nearest_obstacle_penalty
    from navwm_cli.sim.env import NavEnv
    from navwm_cli.sim.scene import empty_room

    with NavEnv(empty_room(4.0, 4.0)) as env:  # the wall at x = 4, 2 m ahead of the robot
        env.set_pose([2.0, 2.0, 0.0])
        seen = env.render()
        env.set_pose([3.7, 2.0, 0.0])
        there = env.render().depth  # what the robot would see 1.7 m on: the wall 0.3 m ahead
        cam = dict(camera_height=env.robot.camera_height, fov_deg=env.robot.fov_deg)
        want = nearest_obstacle_penalty(there[None, None], 0.5, **cam)[0]
        assert want > 0.3
        waypoints = np.array([[[0.0, 0.0, 0.0]], [[1.7, 0.0, 0.0]]])  # stand still / drive up to the wall
        blind = np.zeros((2, 1, *seen.depth.shape, 3), np.uint8)
        # The imagination's own depth says open floor for both; the seen depth knows better.
        imagined = Imagination(rgb=blind, waypoints=waypoints, pose=np.zeros(3), depth=np.full((2, 1, *seen.depth.shape), 3.0))
        scorer = Clearance(depth="seen")
        scorer.observe(seen.rgb, seen.depth, np.array([2.0, 2.0, 0.0]), env.robot)
        np.testing.assert_allclose(scorer.score(imagined, None), [0.0, want], atol=0.05)
        np.testing.assert_allclose(Clearance().score(imagined, None), [0.0, 0.0])
        rgb_only = Clearance(depth="seen")  # a robot without depth: the imagined depth, as depth=imagined
        rgb_only.observe(seen.rgb, None, np.zeros(3), env.robot)
        wall = Imagination(rgb=blind, waypoints=waypoints, pose=np.zeros(3), depth=np.full((2, 1, *seen.depth.shape), 0.1))
        np.testing.assert_allclose(rgb_only.score(wall, None), Clearance().score(wall, None))
        assert rgb_only.score(wall, None)[0] > 0.5


def test_clearance_from_the_map_remembers_a_wall_seen_before_a_turn():
    from navwm_cli.scoring.terms import Clearance, nearest_obstacle_penalty
    from navwm_cli.sim.env import NavEnv
    from navwm_cli.sim.scene import empty_room

    with NavEnv(empty_room(4.0, 4.0)) as env:
        cam = dict(camera_height=env.robot.camera_height, fov_deg=env.robot.fov_deg)
        env.set_pose([3.7, 2.0, 0.0])
        want = nearest_obstacle_penalty(env.render().depth[None, None], 0.5, **cam)[0]  # the wall 0.3 m ahead
        remembers, forgets = Clearance(depth="map"), Clearance(depth="seen")
        for pose in ([2.0, 2.0, 0.0], [2.0, 2.0, np.pi / 2]):  # face the wall at x = 4, then turn left, away
            env.set_pose(pose)
            frame = env.render()
            for term in (remembers, forgets):
                term.observe(frame.rgb, frame.depth, np.array(pose), env.robot)
        # From the second pose: stand still, or turn back right and end 1.7 m on, facing that wall.
        waypoints = np.array([[[0.0, 0.0, 0.0]], [[0.0, -1.7, -np.pi / 2]]])
        shape = (2, 1, *frame.depth.shape)
        cand = Imagination(rgb=np.zeros((*shape, 3), np.uint8), waypoints=waypoints, pose=np.array([2.0, 2.0, np.pi / 2]),
                           depth=np.full(shape, 3.0))
        got = remembers.score(cand, None)
        assert got[0] == 0.0 and abs(got[1] - want) < 0.15, (got, want)  # map cells are 0.1 m: 0.05 m off at most
        np.testing.assert_allclose(forgets.score(cand, None), [0.0, 0.0])  # the last frame never showed it
        remembers.reset()  # a new episode forgets the map (and, with no frame yet, reads the imagined open floor)
        np.testing.assert_allclose(remembers.score(cand, None), [0.0, 0.0])
