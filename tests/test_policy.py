"""The goal network: ViNT-style samples, training through the CLI, the distance scorer, the policy method."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from navwm_cli.config import load_config
from navwm_cli.data import format as fmt
from navwm_cli.data.windows import relative_actions
from navwm_cli.evaluation.navigation import Method, parse_method
from navwm_cli.metrics.distance import distance_quality, rank_correlation
from navwm_cli.training.policy import GoalSampler, PolicyTask
from tests.helpers import navwm

TINY = ["policy.overrides={channels: [8, 16], embed: 16, hidden: 32, norm_groups: 4}"]


def _cfg(size: int, *more: str):
    return load_config(None, [f"robot.image_size={size}", *TINY, *more])


def test_samples_are_drawn_as_vint_draws_them(tiny_dataset):
    cfg = _cfg(16, "policy.waypoint_spacing=2", "policy.max_distance=5")
    sampler = GoalSampler([tiny_dataset], "train", cfg, context=2, waypoints=3)
    rng = np.random.default_rng(0)
    samples = [sampler.sample(rng) for _ in range(400)]
    negatives = [s for s in samples if s.negative]
    positives = [s for s in samples if not s.negative]
    assert negatives and positives
    for s in negatives:
        assert s.distance == 5 and not s.mask
    for s in positives:
        t = int(s.context[-1])
        assert s.goal_trajectory == s.trajectory and s.goal_frame - t == 2 * s.distance and 1 <= s.distance <= 5
        assert s.context[0] == max(t - 2, 0)
        traj = sampler.trajectories[s.trajectory]
        future = np.minimum(t + 2 * np.arange(1, 4), len(traj.poses) - 1)
        np.testing.assert_allclose(s.waypoints, relative_actions(traj.poses, t, future, 0.125 * 2), atol=1e-6)
    # every distance 1..5 occurs, about equally often (uniform offsets, clipped near the ends)
    counts = np.bincount([s.distance for s in positives], minlength=6)[1:]
    assert counts.min() > 0.5 * counts.mean()
    # the same rng seed draws the same samples
    again = GoalSampler([tiny_dataset], "train", cfg, context=2, waypoints=3).sample(np.random.default_rng(0))
    assert (again.trajectory, again.goal_frame, again.distance) == (samples[0].trajectory, samples[0].goal_frame,
                                                                    samples[0].distance)


def test_rank_correlation():
    a = np.arange(10.0)
    assert rank_correlation(a, a * 3 + 1) == pytest.approx(1.0)
    assert rank_correlation(a, -a) == pytest.approx(-1.0)
    assert rank_correlation(a, np.ones(10)) == 0.0
    # ties share their mean rank (scipy.stats.spearmanr([1, 2, 2, 3], [1, 3, 2, 4]) = 0.9487)
    assert rank_correlation(np.array([1, 2, 2, 3.0]), np.array([1, 3, 2, 4.0])) == pytest.approx(0.9486833, abs=1e-6)


def test_a_goal_network_learns_to_rank_distances_on_real_trajectories(sim_dataset):
    """Trained 250 steps (seconds) on the expert's trajectories, it orders frames by their steps to the
    goal better than chance and than its untrained self (measured: spearman 0.47, pair accuracy 0.71)."""
    cfg = _cfg(32, "train.batch_size=32", "policy.max_distance=8", "policy.alpha=1.0")
    task = PolicyTask(cfg, [sim_dataset])
    torch.manual_seed(0)
    model = task.build_model()
    untrained = distance_quality(model, task.samples, pairs=96, seed=3)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for step in range(250):
        loss, _ = task.loss(model, model, task.batch(step, 0, 1), torch.Generator())
        opt.zero_grad()
        loss.backward()
        opt.step()
    trained = distance_quality(model, task.samples, pairs=96, seed=3)
    assert trained["spearman"] > 0.3 and trained["pair_accuracy"] > 0.6, trained
    assert trained["spearman"] > untrained["spearman"] + 0.2, (trained, untrained)
    assert trained["negative_mean"] > trained["positive_mean"]  # other trajectories look farther


def test_policy_train_cli_resumes_and_feeds_scorer_evaluate_and_policy(sim_dataset, tmp_path):
    run = tmp_path / "run"
    args = ["policy", "train", "--data", str(sim_dataset), "-o", str(run), "--batch-size", "8",
            "--set", "robot.image_size=32", "--set", TINY[0], "--set", "train.log_every=2",
            "--set", "train.ckpt_every=4", "--set", "train.probe_every=4", "--set", "train.probe_windows=4"]
    navwm(*args, "--steps", "4")
    navwm(*args, "--steps", "6")  # resumes at step 4
    assert "already at step 6 of 6" in navwm(*args, "--steps", "6").stdout  # nothing to do, and says so
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [2, 4, 6]
    assert "probe_spearman" in rows[1] and "distance_loss" in rows[0]
    # another sampling on resume is refused, naming the setting
    bad = navwm(*args, "--steps", "8", "--set", "policy.max_distance=7", check=False)
    assert bad.returncode == 1 and "policy.max_distance=7" in bad.stderr

    from navwm_cli.planning.command import resolve_scorer
    from navwm_cli.scoring.base import Imagination

    scorer = resolve_scorer(f"distance:checkpoint={run},frames=mean", "image")
    frames = fmt.load_frame(sim_dataset / fmt.read_split(sim_dataset, "test")[0], 0, 32)
    cost = scorer.score(Imagination(rgb=np.stack([np.stack([frames] * 3)] * 2), waypoints=np.zeros((2, 3, 3)),
                                    pose=np.zeros(3)), scorer.encode_goal(frames))
    assert cost.shape == (2,) and np.isfinite(cost).all() and cost[0] == pytest.approx(cost[1])

    res = navwm("evaluate", "distance", "--checkpoint", f"mine={run}", "--data", str(sim_dataset), "--pairs", "16",
                "--json")
    (row,) = json.loads(res.stdout)
    assert row["checkpoint"] == "mine" and -1 <= row["spearman"] <= 1 and 0 <= row["pair_accuracy"] <= 1

    out = tmp_path / "nav"
    res = navwm("evaluate", "navigation", "--method", f"policy={run}", "--method", "baseline", "--task", "image",
                "--task", "point", "--episodes", "1", "--max-steps", "8", "--out", str(out))
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert sorted((r["method"], r["task"]) for r in records) == [("baseline", "image"), ("baseline", "point"),
                                                                ("policy", "image")]  # no point goals for a policy
    (pol,) = [r for r in records if r["method"] == "policy"]
    assert pol["kind"] == "policy" and pol["steps"] == 8
    poses = np.array(pol["trajectory"])  # (9, 3): it drove or turned by its own commands
    assert np.abs(poses[1:] - poses[0]).max() > 1e-3


def test_method_parsing():
    assert parse_method("policy=runs/p") == Method("policy", "policy", "runs/p")
    assert parse_method("gnm=policy:shipped:gnm-tiny-apartments") == Method("gnm", "policy", "shipped:gnm-tiny-apartments")
    assert parse_method("wm=shipped:unet3d-cpu-apartments").kind == "world-model"
    assert parse_method("oracle-distance=oracle") == Method("oracle-distance", "oracle")
    assert not Method("p", "policy", "x").can_do("point") and Method("p", "policy", "x").can_do("image")


def test_policy_commands_follow_the_waypoints():
    from navwm_cli.planning.policy import PolicyPlanner

    class Net:
        spacing = 2

    p = PolicyPlanner(Net(), max_v=0.5, max_w=1.0, dt=0.25, horizon=11)
    ahead = p.commands(np.array([[0.2, 0.0, 0.0], [0.4, 0.0, 0.0]]))
    assert ahead.shape == (11, 2) and np.allclose(ahead[:, 0], 0.4) and np.allclose(ahead[:, 1], 0.0)
    left = p.commands(np.array([[0.2, 0.1, 0.4]]))
    assert left[0, 0] > 0 and left[0, 1] > 0
    behind = p.commands(np.array([[-0.2, -0.1, 0.0]]))
    assert behind[0, 0] == 0 and behind[0, 1] == -1.0  # turns in place towards it, at the limit
    fast = p.commands(np.array([[5.0, 0.0, 0.0]]))
    assert fast[0, 0] == 0.5  # clipped to max_v


def test_shipped_goal_network_ranks_frames_of_an_unseen_apartment():
    """The shipped goal network on expert routes of apartment-3 (never trained on): of two frames on
    the way to a goal, the nearer one is predicted nearer far more often than chance, and the
    distance scorer prefers the candidate whose last frame is the nearer one."""
    from navwm_cli.scoring.base import Imagination
    from navwm_cli.scoring.distance import DistanceScorer
    from navwm_cli.sim.env import make_env
    from navwm_cli.sim.expert import geodesic_distance, rollout_expert
    from navwm_cli.world.policy import GoalNetwork

    net = GoalNetwork.from_checkpoint()
    assert net.image_size == 64 and net.spacing == 2 and net.context == 1
    assert sum(p.numel() for p in net.model.parameters()) == 723_813
    scorer = DistanceScorer(network=net)
    rng = np.random.default_rng(0)
    right = total = 0
    with make_env("apartment-3") as env:
        while total < 24:
            start, goal = env.sample_free_pose(rng, clearance=0.4), env.sample_free_pose(rng, clearance=0.4)
            if not 2.0 < geodesic_distance(env, start[:2], goal[:2]) < 3.5:
                continue
            route = rollout_expert(env, start, goal[:2], rng)
            frames = route.rgb  # (T, 64, 64, 3), the last one at the goal
            if len(frames) < 30:
                continue
            state = scorer.encode_goal(frames[-1])
            for far, near in [(-30, -16), (-26, -10), (-20, -6), (-16, -4)]:
                cand = Imagination(rgb=np.stack([frames[far][None], frames[near][None]]), waypoints=np.zeros((2, 1, 3)),
                                   pose=np.zeros(3))
                cost = scorer.score(cand, state)
                right += int(cost[1] < cost[0])
                total += 1
    assert right / total >= 0.75, (right, total)
