"""The runtime world model and its controls: the geometric prior, per-frame FiLM, warp, copy, blind, the probe."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from navwm_cli.config import Config, load_config
from navwm_cli.errors import ConfigError, DataError
from navwm_cli.models import build_model
from navwm_cli.models.prior import prior_channels
from navwm_cli.plugins import make_codec
from navwm_cli.training.loop import train
from navwm_cli.training.world import WorldModelTask
from navwm_cli.world.controls import BlindWorldModel, CopyWorldModel, WarpWorldModel
from navwm_cli.world.model import WorldModel, WorldModelError

from .helpers import TINY

SMALL_NET = {"channels": (8, 16), "attention_levels": (False, True), "heads": 2, "norm_groups": 4,
             "cross_attention_dim": 16}


def _window(sim_dataset, size=32):
    """One real window of the conftest simulator data: current frame, its depth, 11 actions."""
    from navwm_cli.evaluation.generation import test_windows

    ds, idx = test_windows([sim_dataset], Config().data, size, split="all")
    item = ds[idx[2]]
    return item["frames"][:1][None], item["depth"][:1][None], item["actions"][None]


def _world_model(prior: bool, **net) -> WorldModel:
    cfg = load_config(None, ["robot.image_size=32", f"model.geometric_prior={str(prior).lower()}"])
    codec = make_codec("pixel", factor=4, with_depth=True)
    c, _, _ = codec.latent_shape(32)
    model = build_model("unet3d-tiny", in_channels=c, prior_channels=prior_channels(codec, 32) if prior else 0,
                        **{**SMALL_NET, "zero_out": True, **net})
    return WorldModel(model, codec, cfg)


def test_an_untrained_prior_model_is_exactly_the_warp_baseline(sim_dataset):
    """zero_out + predict_delta from the warp: before any training the model predicts the warp, not copy."""
    frames, depth, actions = _window(sim_dataset)
    wm = _world_model(prior=True)
    mine = wm.imagine(frames, actions, context_depth=depth, mean=True)
    warp = WarpWorldModel(wm.cfg).imagine(frames, actions, context_depth=depth)
    assert np.abs(mine["rgb"].astype(int) - warp["rgb"]).max() <= 1
    copy = CopyWorldModel(wm.cfg).imagine(frames, actions, context_depth=depth)
    assert not np.array_equal(warp["rgb"], copy["rgb"])
    with pytest.raises(WorldModelError, match="give the current frame.s depth"):
        wm.imagine(frames, actions, mean=True)


def test_the_posterior_mean_keeps_its_seeded_noise_between_calls(sim_dataset, monkeypatch):
    """The planner asks for the same seeds at every plan step: the noise is drawn once per (seed, shape),
    and the futures are those of a fresh draw."""
    import navwm_cli.world.model as world_model

    frames, depth, actions = _window(sim_dataset)
    torch.manual_seed(0)
    wm = _world_model(prior=True, zero_out=False)  # a network whose output reads its noise
    batch = np.repeat(frames, 3, axis=0), np.repeat(actions, 3, axis=0), np.repeat(depth, 3, axis=0)
    first = wm.imagine(batch[0], batch[1], context_depth=batch[2], seed=5, mean=True)["latents"]
    assert len(wm._noise_cache) == 1
    again = wm.imagine(batch[0], batch[1], context_depth=batch[2], seed=5, mean=True)["latents"]
    wm._noise_cache.clear()
    fresh = wm.imagine(batch[0], batch[1], context_depth=batch[2], seed=5, mean=True)["latents"]
    other = wm.imagine(batch[0], batch[1], context_depth=batch[2], seed=6, mean=True)["latents"]
    assert torch.equal(first, again) and torch.equal(first, fresh)
    assert not torch.equal(first, other)  # the noise is read, so the cache is what makes the two agree
    shape = (3, *first.shape[1:])
    assert torch.equal(wm.seeded_noise(5, shape), torch.randn(shape, generator=torch.Generator().manual_seed(5)))
    one = first.numel() * 4
    monkeypatch.setattr(world_model, "NOISE_CACHE_BYTES", 2 * one)  # room for two tensors of this shape
    for seed in (1, 2, 3):
        wm.seeded_noise(seed, shape)
    assert [k[0] for k in wm._noise_cache] == [2, 3]  # the oldest went first
    monkeypatch.setattr(world_model, "NOISE_CACHE_BYTES", one // 2)
    wm.seeded_noise(4, shape)
    assert not wm._noise_cache  # a tensor over the whole budget is not kept


def test_the_posterior_mean_of_several_noises_is_the_average_of_their_passes(sim_dataset):
    frames, depth, actions = _window(sim_dataset)
    torch.manual_seed(0)
    wm = _world_model(prior=True, zero_out=False)
    batch = np.repeat(frames, 2, axis=0), np.repeat(actions, 2, axis=0), np.repeat(depth, 2, axis=0)
    one = wm.imagine(batch[0], batch[1], context_depth=batch[2], seed=3, mean=True)["latents"]
    four = wm.imagine(batch[0], batch[1], context_depth=batch[2], seed=3, mean=True, mean_samples=4)["latents"]
    # by hand: the K x N noise rows, row k N + n for window n, through one pass each, averaged
    ctx = wm.encode(batch[0][:, 0], batch[2][:, 0])[:, :, None]
    acts = torch.as_tensor(batch[1], dtype=torch.float32)
    prior = wm.prior(batch[0][:, -1], batch[2][:, -1], acts)
    noise = torch.randn((8, *one.shape[1:]), generator=torch.Generator().manual_seed(3))
    passes = [wm.imagine_latents(ctx, acts, mean=True, prior=prior, noise=noise[2 * k:2 * k + 2]) for k in range(4)]
    torch.testing.assert_close(four, torch.stack(passes).mean(0), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(one, passes[0], atol=1e-5, rtol=1e-5)  # the first N rows are K = 1's noise
    assert not torch.allclose(one, four, atol=1e-4)
    with pytest.raises(ConfigError, match="mean_samples must be >= 1"):
        wm.imagine(batch[0], batch[1], context_depth=batch[2], mean=True, mean_samples=0)


def test_a_composite_model_is_the_warp_where_the_warp_is_valid(sim_dataset):
    """model.prior_composite: the network's change lands only in the warp's holes, whatever its weights."""
    from navwm_cli.evaluation.generation import valid_pixels

    frames, depth, actions = _window(sim_dataset)
    torch.manual_seed(0)
    wm = _world_model(prior=True, zero_out=False)  # random output weights: the change is large everywhere
    warp = WarpWorldModel(wm.cfg).imagine(frames, actions, context_depth=depth)["rgb"]
    valid = valid_pixels(frames, depth, actions, wm.cfg.robot.fov_deg)  # (1, L, H, W)
    assert 0.05 < valid.mean() < 0.95
    plain = wm.imagine(frames, actions, context_depth=depth, mean=True)["rgb"]
    assert np.abs(plain[valid].astype(int) - warp[valid]).max() > 20  # without it the network rewrites valid pixels
    wm.composite = True
    mine = wm.imagine(frames, actions, context_depth=depth, mean=True)
    assert np.abs(mine["rgb"][valid].astype(int) - warp[valid]).max() <= 1
    assert np.array_equal(mine["rgb"][~valid], plain[~valid])  # the holes are the network's, unchanged
    assert mine["latents"].shape[2] == 11


def test_the_nearest_fill_prior_and_the_warp_fill_control_agree(sim_dataset):
    """model.prior_fill=nearest: an untrained (zero-out) model predicts exactly the warp-fill control."""
    frames, depth, actions = _window(sim_dataset)
    wm = _world_model(prior=True)
    wm.prior_fill = "nearest"
    mine = wm.imagine(frames, actions, context_depth=depth, mean=True)["rgb"]
    fill = WarpWorldModel(wm.cfg, fill="nearest").imagine(frames, actions, context_depth=depth)["rgb"]
    warp = WarpWorldModel(wm.cfg).imagine(frames, actions, context_depth=depth)["rgb"]
    assert np.abs(mine.astype(int) - fill).max() <= 1 and not np.array_equal(fill, warp)
    with pytest.raises(ConfigError, match="warp fill 'left'"):
        WarpWorldModel(wm.cfg, fill="left")
    with pytest.raises(ConfigError, match="model.prior_fill"):
        load_config(None, ["model.prior_fill=left"])
    assert load_config(None, ["model.prior_fill=background"]).model.prior_fill == "background"
    wm.prior_fill = "background"  # the depth-aware fill reaches the prior: the model is then the warp-bg control
    bg = WarpWorldModel(wm.cfg, fill="background").imagine(frames, actions, context_depth=depth)["rgb"]
    assert np.abs(wm.imagine(frames, actions, context_depth=depth, mean=True)["rgb"].astype(int) - bg).max() <= 1
    with pytest.raises(ConfigError, match="model.prior_composite"):
        load_config(None, ["model.prior_composite=true"])  # without the geometric prior it means nothing


def test_a_composite_run_trains_on_the_holes_alone(sim_dataset, tmp_path):
    """The training loss of a composite model does not see the pixels the warp gets right; the probe splits."""
    cfg = load_config(None, [*TINY, "train.probe_windows=8", "train.probe_every=2", "train.steps=2",
                             "train.batch_size=4", "model.geometric_prior=true", "model.prior_composite=true"])
    task = WorldModelTask(cfg, [sim_dataset])
    model = task.build_model()
    batch = task.batch(0, 0, 1)
    prior = batch["prior"]
    holes = prior.holes()
    assert 0 < holes.mean() < 1
    moved = dict(batch, future=batch["future"] + 0.5 * (1 - holes))  # change only what the warp reaches
    assert task.objective.num_bootstrap(4) > 0  # the teacher sees a slice of the batch
    losses = [task.loss(model, model, b, torch.Generator().manual_seed(0))[0].item() for b in (batch, moved)]
    assert losses[0] == pytest.approx(losses[1], rel=1e-6)
    probe = task.probe(model)
    assert probe["probe_psnr_valid"] == probe["probe_warp_psnr_valid"]  # composite: exactly the warp there
    assert probe["probe_psnr_holes"] is not None
    train(task, tmp_path / "run", cfg.train)
    logged = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert "probe_psnr_holes" in logged[-1]


def test_per_frame_film_carries_actions_where_no_attention_is():
    """With every cross-attention silenced, only per-frame FiLM can make the output depend on the actions."""
    torch.manual_seed(0)
    B = 2
    x, ctx = torch.randn(B, 64, 11, 8, 8), torch.randn(B, 64, 1, 8, 8)
    t, d = torch.rand(B), torch.rand(B)
    a1, a2 = torch.randn(B, 11, 4), torch.randn(B, 11, 4)
    for film in (False, True):
        m = build_model("unet3d-tiny", in_channels=64, frame_film=film).eval()
        if film:
            assert torch.count_nonzero(m.frame_cond.weight) == 0  # starts as the model without FiLM
            torch.nn.init.normal_(m.frame_cond.weight, std=0.05)
        for block in m.modules():  # silence every cross-attention: actions then reach the net by FiLM only
            if hasattr(block, "cross_attn"):
                torch.nn.init.zeros_(block.cross_attn.to_out.weight)
                torch.nn.init.zeros_(block.cross_attn.to_out.bias)
        with torch.no_grad():
            diff = (m(x, t, d, ctx, a1) - m(x, t, d, ctx, a2)).abs().max().item()
        assert (diff > 1e-3) == film, (film, diff)


def test_blind_control_imagines_every_candidate_alike(sim_dataset):
    frames, depth, actions = _window(sim_dataset)
    wm = _world_model(prior=True, zero_out=False)
    blind = BlindWorldModel(wm)
    many = np.concatenate([actions, actions[:, ::-1].copy(), np.zeros_like(actions) + np.array([0, 0, 1, 0])])  # 3 candidates
    out = blind.imagine(np.repeat(frames, 3, 0), many, context_depth=np.repeat(depth, 3, 0), mean=True)["rgb"]
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[0], out[2])
    real = wm.imagine(np.repeat(frames, 3, 0), many, context_depth=np.repeat(depth, 3, 0), mean=True)["rgb"]
    assert not np.array_equal(real[0], real[1])
    assert blind.image_size == 32 and blind.cfg is wm.cfg


def test_the_probe_measures_action_gain_and_training_logs_it(sim_dataset, tmp_path):
    """A fresh copy-start model gains exactly 0; a fresh warp-start model gains what the warp gains; a run logs it."""
    base = [*TINY, "train.probe_windows=8", "train.probe_every=2", "train.steps=2"]
    for prior in (False, True):
        cfg = load_config(None, [*base, f"model.geometric_prior={str(prior).lower()}", "model.overrides.frame_film=true"])
        task = WorldModelTask(cfg, [sim_dataset])
        fresh = task.probe(task.build_model())
        split = {"probe_psnr_valid", "probe_psnr_holes", "probe_warp_psnr_valid", "probe_warp_psnr_holes"}
        assert set(fresh) == {"probe_psnr", "probe_psnr_shuffled", "probe_copy_psnr", "probe_warp_psnr", "action_gain",
                              "action_gain_late", *(split if prior else ())}
        assert fresh["probe_warp_psnr"] > fresh["probe_copy_psnr"]
        if prior:
            assert fresh["action_gain"] > 0.5 and fresh["probe_psnr"] == fresh["probe_warp_psnr"]
        else:
            assert fresh["action_gain"] == 0.0 and fresh["probe_psnr"] == fresh["probe_copy_psnr"]
    train(task, tmp_path / "run", cfg.train)
    logged = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [("action_gain" in r) for r in logged] == [False, True]


def test_geometric_prior_refuses_what_it_cannot_do(tiny_dataset, sim_dataset, tmp_path):
    rgb_only = tmp_path / "rgb"
    import shutil

    shutil.copytree(tiny_dataset, rgb_only)
    for f in rgb_only.glob("*/depth.npz"):
        f.unlink()
    with pytest.raises(DataError, match="RGB only"):
        WorldModelTask(load_config(None, [*TINY, "model.geometric_prior=true",
                                          "model.codec_options={factor: 4, with_depth: false}"]), [rgb_only])
    with pytest.raises(ConfigError, match="data.normalize=false"):
        WorldModelTask(load_config(None, [*TINY, "model.geometric_prior=true", "data.normalize=true"]), [sim_dataset])
    with pytest.raises(ConfigError, match="no prior input; use a unet3d"):
        WorldModelTask(load_config(None, ["robot.image_size=32", "model.name=cdit-tiny", "model.geometric_prior=true",
                                          "train.latent_cache=false"]), [sim_dataset])


def test_generate_and_plan_give_a_prior_model_its_depth(sim_dataset, tmp_path):
    """The command line: --trajectory brings its depth, --image needs --depth, and says so in one line."""
    from PIL import Image

    from .helpers import navwm, train_tiny

    train_tiny(sim_dataset, tmp_path / "run", "model.geometric_prior=true")
    run, traj = str(tmp_path / "run"), sim_dataset / "traj_00000"
    r = navwm("generate", "--checkpoint", run, "--trajectory", str(traj), "--mean", "--out", str(tmp_path / "g1"), "--json")
    assert json.loads(r.stdout)["frames"] == 11
    r8 = navwm("generate", "--checkpoint", run, "--trajectory", str(traj), "--mean", "--mean-samples", "8",
               "--out", str(tmp_path / "g8"), "--json")
    assert json.loads(r8.stdout)["frames"] == 11
    assert json.loads(r8.stdout)["psnr_mean"] != json.loads(r.stdout)["psnr_mean"]  # the average of 8 passes
    bad = navwm("generate", "--checkpoint", "warp", "--trajectory", str(traj), "--mean", "--mean-samples", "2",
                "--out", str(tmp_path / "gw"), check=False)
    assert bad.returncode == 1 and "averages a learned model's posterior means" in bad.stderr
    Image.open(traj / "0.jpg").save(tmp_path / "now.png")
    np.save(tmp_path / "now.npy", np.load(traj / "depth.npz")["depth"][0].astype(np.float32))
    bad = navwm("generate", "--checkpoint", run, "--image", str(tmp_path / "now.png"), "--velocities", "0.3,0.2",
                "--out", str(tmp_path / "g2"), check=False)
    assert bad.returncode == 1 and "--depth FILE" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    navwm("generate", "--checkpoint", run, "--image", str(tmp_path / "now.png"), "--depth", str(tmp_path / "now.npy"),
          "--velocities", "0.3,0.2", "--out", str(tmp_path / "g3"))
    plan = navwm("plan", "--checkpoint", run, "--image", str(tmp_path / "now.png"), "--depth", str(tmp_path / "now.npy"),
                 "--goal-point", "1.0,0.5", "--samples", "4", "--iterations", "1", "--out", str(tmp_path / "p"), "--json")
    assert len(json.loads(plan.stdout)["velocities"]) == 11
    broken = tmp_path / "broken.npy"
    broken.write_text("not numpy")
    bad = navwm("plan", "--checkpoint", run, "--image", str(tmp_path / "now.png"), "--depth", str(broken),
                "--goal-point", "1,0", "--out", str(tmp_path / "p2"), check=False)
    assert bad.returncode == 1 and "--depth" in bad.stderr and "not a depth file" in bad.stderr
