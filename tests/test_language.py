"""Language goals offline: the simulator's labels and captions, the text-image encoder, its training
command, retrieval, and the ``textimage`` scorer loaded through its real checkpoint loader."""

from __future__ import annotations

import json

import numpy as np
import pytest

from navwm_cli.sim import make_env
from navwm_cli.sim.captions import (
    GOAL_TEMPLATES,
    HELD_OUT_PAIRS,
    MIN_SHARE,
    VOCABULARY,
    Query,
    ViewObject,
    describe,
    goal_query,
    tokens,
    view_objects,
)
from navwm_cli.sim.tasks import make_episodes
from tests.helpers import navwm


@pytest.fixture(scope="module")
def env():
    e = make_env("apartment-12", image_size=64)
    yield e
    e.close()


def test_labels_name_the_furniture_a_frame_shows(env):
    episodes = make_episodes(env.spec, "language", 6, seed=0)
    seen_target = 0
    for ep in episodes:
        labels = env.render_labels_at(ep.goal_pose)
        obs = env.render_at(ep.goal_pose)
        assert labels.shape == (64, 64) and labels.dtype == np.int32 and labels.min() >= -1
        view = view_objects(env.spec, labels, obs.depth)
        assert sum(v.share for v in view) <= 1.0 and all(v.share > 0 for v in view)
        names = [env.spec.objects[v.index].name for v in view]
        seen_target += ep.target in names
        for v in view:  # an object's depth (along the camera axis, 90 degree view) is where its box is
            obj = env.spec.objects[v.index]
            d = np.hypot(*(np.asarray(obj.center[:2]) - ep.goal_pose[:2]))
            assert (d - np.hypot(*obj.half_xy)) * np.cos(np.pi / 4) - 0.1 <= v.distance <= d + np.hypot(*obj.half_xy)
    assert seen_target >= 5  # a language goal pose looks at its target
    # Facing a blank wall from close by: nothing but the wall is labelled.
    free = np.asarray(env.sample_free_pose(np.random.default_rng(3)))
    assert (env.render_labels_at(free) >= -1).all()


def test_a_description_is_true_of_its_frame_and_never_names_a_held_out_pair():
    view = [ViewObject(0, "red", "sofa", "living room", 0.4, 0.9), ViewObject(1, "blue", "lamp", "living room", 0.05, 3.0)]
    rng = np.random.default_rng(0)
    named_pairs = set()
    for _ in range(400):
        text, query = describe(view, rng)
        assert query.holds(view), (text, query)
        if query.pair():
            named_pairs.add(query.pair())
            assert f"{query.colour} {query.cls}" in text
    assert ("red", "sofa") in HELD_OUT_PAIRS and ("red", "sofa") not in named_pairs
    assert ("blue", "lamp") in named_pairs  # other pairs are named together
    assert describe([ViewObject(0, "red", "sofa", "hall", MIN_SHARE / 2, 1.0)], rng) is None
    assert not goal_query("blue", "lamp").holds(view)  # far and small: not a goal view
    assert goal_query("red", "sofa").holds(view) and not Query("red", "sofa", near=False).holds(view)


def test_the_text_tower_reads_known_words_and_drops_the_rest():
    import torch

    from navwm_cli.models.textimage import build_textimage

    torch.manual_seed(0)
    model = build_textimage("textimage-micro", list(VOCABULARY))
    ids = model.token_ids(["Go to the RED sofa!", "zzz qqq", "the red sofa please"])
    assert tokens("Go to the RED sofa!") == ["go", "to", "the", "red", "sofa"]
    assert (ids[0] > 0).sum() == 5 and (ids[1] > 0).sum() == 0
    emb = model.encode_text(["go to the red sofa", "the red sofa please", "zzz"])
    assert emb.shape == (3, 16) and torch.allclose(emb.norm(dim=-1), torch.tensor([1.0, 1.0, 0.0]))  # none known: 0
    assert model.encode_image(torch.zeros(2, 3, 64, 64)).shape == (2, 16)
    with pytest.raises(ValueError, match="vocabulary"):
        build_textimage("textimage-micro", [])


def test_the_scorer_loads_its_checkpoint_and_costs_each_candidate(tmp_path, env):
    from navwm_cli.planning.command import resolve_scorer
    from navwm_cli.scoring.base import Imagination
    from navwm_cli.scoring.textimage import TextImageScorer
    from navwm_cli.world.textimage import save_tiny_encoder

    folder = save_tiny_encoder(tmp_path / "enc", image_size=64)
    scorer = resolve_scorer(f"textimage:checkpoint={folder}", "text")
    assert isinstance(scorer, TextImageScorer)
    rgb = np.stack([np.stack([env.render_at(env.sample_free_pose(np.random.default_rng(i))).rgb] * 3) for i in range(5)])
    imagination = Imagination(rgb=rgb, waypoints=np.zeros((5, 3, 3)), pose=np.zeros(3))
    goal = scorer.encode_goal("go to the red sofa")
    costs = scorer.score(imagination, goal)
    assert costs.shape == (5,) and np.all((costs >= 0) & (costs <= 1)) and np.isfinite(costs).all()
    np.testing.assert_allclose(scorer.score(imagination, goal)[:2], TextImageScorer(checkpoint=str(folder)).score(
        Imagination(rgb=rgb[:2], waypoints=np.zeros((2, 3, 3)), pose=np.zeros(3)), goal), rtol=1e-5)
    from navwm_cli.scoring.base import ScorerError

    with pytest.raises(ScorerError, match="textimage"):
        TextImageScorer(checkpoint=str(tmp_path / "missing"))
    with pytest.raises(ScorerError, match="no word of 'bring zzz' is known"):
        scorer.encode_goal("bring zzz")
    with pytest.raises(ScorerError, match="frames"):
        resolve_scorer(f"textimage:checkpoint={folder},frames=middle", "text")


def test_language_train_collects_once_trains_resumes_and_learns(tmp_path):
    """The real command on one apartment: views are collected once, a second run resumes, and the
    encoder, trained for a minute, picks the right object of that apartment far above chance."""
    run = tmp_path / "run"
    args = ["language", "train", "--out", str(run), "--scenes", "11", "--probe-scenes", "", "--per-scene", "300",
            "--world-model", "", "--model", "textimage-micro", "--batch-size", "48",
            "--set", "train.lr=0.003", "--set", "train.warmup=20", "--set", "train.log_every=50",
            "--set", "train.ckpt_every=100", "--set", "train.ema_decay=0.9"]
    r = navwm(*args, "--steps", "100")
    assert (run / "views.npz").exists() and (run / "checkpoints" / "step_00000100").exists()
    stamp = (run / "views.npz").stat().st_mtime
    r = navwm(*args, "--steps", "400")
    assert (run / "views.npz").stat().st_mtime == stamp and "resumed from 100" in r.stdout
    r = navwm("language", "train", "--out", str(run), "--scenes", "12", "--probe-scenes", "", "--world-model", "",
              check=False)
    assert r.returncode == 1 and "other settings" in r.stderr
    r = navwm("language", "evaluate", "--checkpoint", str(run), "--scenes", "11", "--world-model", "", "--json")
    table = json.loads(r.stdout)
    row = table["sources"]["render"]["all"]
    assert row["asked"] >= 5 and row["top1"] >= 2 * table["chance"], table


def test_probe_scenes_must_not_be_trained_on(tmp_path):
    r = navwm("language", "train", "--out", str(tmp_path / "r"), "--scenes", "10-12", "--probe-scenes", "11", check=False)
    assert r.returncode != 0 and "apartment-11" in r.stderr


def test_goal_instructions_are_among_the_training_sentences():
    from navwm_cli.sim.tasks import INSTRUCTIONS

    assert set(INSTRUCTIONS) <= set(GOAL_TEMPLATES)


def test_a_checkpoint_of_another_model_is_refused_by_name():
    from navwm_cli.checkpoint import CheckpointError
    from navwm_cli.world.policy import GoalNetwork
    from navwm_cli.world.textimage import TextImageEncoder

    with pytest.raises(CheckpointError, match=r"not a language train checkpoint \(its model is 'unet3d'"):
        TextImageEncoder.from_checkpoint("shipped")
    with pytest.raises(CheckpointError, match=r"not a policy train checkpoint \(its model is 'unet3d'"):
        GoalNetwork.from_checkpoint("shipped")
