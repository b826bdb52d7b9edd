"""`navwm evaluate generation`: the real command on a tiny trained checkpoint and the conftest dataset."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from navwm_cli.config import load_config
from navwm_cli.errors import ConfigError
from navwm_cli.evaluation import generation as gen
from navwm_cli.evaluation.generation import (
    Method,
    SetMetric,
    benchmark,
    copy_baseline,
    evaluate_generation,
    load_metrics,
    world_model_method,
)
from navwm_cli.metrics.dreamsim import dreamsim_installed
from navwm_cli.metrics.fid import frechet_distance_features
from navwm_cli.metrics.testdata import INCEPTION_FILE
from navwm_cli.scoring.lpips_testdata import save_lpips_weights

from .helpers import TINY, navwm, train_tiny

NO_DEPTH = "model.codec_options={factor: 4, with_depth: false}"  # the conftest dataset's depth is 16 px


@pytest.fixture
def tiny_run(tiny_dataset, tmp_path):
    """A 32-px unet3d trained for one step on the 3-trajectory conftest dataset (16-px frames, upscaled)."""
    return train_tiny(tiny_dataset, tmp_path / "run", NO_DEPTH)


def test_command_end_to_end(tiny_run, tiny_dataset, tmp_path, monkeypatch):
    """JSON report, grid, skipped FID (no weights) with its reason, and numbers equal to independent ones."""
    torch_home, out = tmp_path / "torch", tmp_path / "out"
    monkeypatch.setenv("TORCH_HOME", str(torch_home))
    alex, heads = save_lpips_weights(tmp_path / "lpips")
    args = ["evaluate", "generation", "--checkpoint", str(tiny_run), "--data", str(tiny_dataset), "--out", str(out),
            "--metrics", "lpips,psnr,ssim,fid", "--lpips-alexnet", str(alex), "--lpips-heads", str(heads)]
    r = navwm(*args, "--json")
    rep = json.loads(r.stdout)
    assert rep == json.loads((out / "generation.json").read_text())
    # the datasets were given as absolute paths outside the working directory: the report names them only
    assert rep["datasets"] == [tiny_dataset.name] and rep["grid"] == "grid.png" and (out / "grid.png").is_file()
    assert list(rep["metrics"]) == ["psnr", "ssim", "lpips", "fid"]  # table order, whatever the option's order
    fid = rep["metrics"]["fid"]["skipped"]
    assert str(torch_home / "hub" / "checkpoints" / INCEPTION_FILE) in fid and "--inception" in fid
    assert [m["method"] for m in rep["methods"]] == ["copy-current-frame", "warp", "warp-fill", "warp-bg", "run"]  # with depth
    copy, warp, fill, bg, model = rep["methods"]
    assert copy["regions"]["hole_fraction"] == warp["regions"]["hole_fraction"] > 0  # one mask for every method
    assert fill["regions"]["valid"] == warp["regions"]["valid"] == bg["regions"]["valid"]  # fills change only the holes
    assert fill["regions"]["holes"] != warp["regions"]["holes"]
    assert rep["windows"] == 3 and rep["horizon"] == 11 and rep["image_size"] == 32  # test trajectory: t = 0, 8, 16
    for m in (copy, warp, model):
        assert set(m["metrics"]) == {"psnr", "ssim", "lpips"}
        assert all(len(v["per_index"]) == 11 for v in m["metrics"].values())
        assert m["latency_s"] > 0
    assert copy["parameters"] == 0 and warp["parameters"] == 0 and model["parameters"] > 1000
    assert copy["action_gain"] is None  # copy reads no actions
    for m in (warp, model):
        assert set(m["action_gain"]) == {"psnr", "ssim", "lpips"}
        assert len(m["action_gain"]["psnr"]["per_index"]) == 11

    # the same windows scored here, independently of the benchmark's loop
    def psnr_per_index(predict, ds, idx, shuffle_actions=False):
        actions = np.stack([ds.spec(i).actions for i in idx])  # (windows, L, 4)
        perm = gen.derangement(len(idx)) if shuffle_actions else np.arange(len(idx))
        scores = []
        for k, i in enumerate(idx):
            item, Tc = ds[i], ds.cfg.context
            depth = item["depth"][None, :Tc].astype(np.float32) if ds.with_depth else None
            pred = predict(item["frames"][None, :Tc], actions[perm[k]][None], depth)  # (1, L, H, W, 3)
            scores.append(gen.psnr(pred, item["frames"][None, Tc:])[0])  # (L,)
        return np.mean(scores, axis=0)

    method, wm = world_model_method(tiny_run)
    ds, idx = gen.test_windows([tiny_dataset], wm.cfg.data, wm.image_size)
    assert model["parameters"] == sum(p.numel() for p in wm.model.parameters()) == method.parameters
    for row, predict in [(copy, copy_baseline), (model, method.predict), (warp, gen.warp_method(wm.cfg).predict)]:
        quick = psnr_per_index(predict, ds, idx)
        np.testing.assert_allclose(row["metrics"]["psnr"]["per_index"], quick, atol=1e-3)
        if row is not copy:  # the action gain is exactly true minus permuted, on the same windows
            wrong = psnr_per_index(predict, ds, idx, shuffle_actions=True)
            np.testing.assert_allclose(row["action_gain"]["psnr"]["per_index"], quick - wrong, atol=2e-3)
    assert copy["metrics"]["lpips"]["per_index"][0] < model["metrics"]["lpips"]["per_index"][0]  # untrained model

    grid = np.asarray(Image.open(out / "grid.png"))
    assert grid.shape == (28 + 3 * (32 + 4) + 4, 4 + 32 + 4 + 6 * (3 * 32 + 2 + 4), 3)  # 3 rows; context, 6 x 3 frames

    named = navwm("evaluate", "generation", "--checkpoint", f"mine={tiny_run}", "--data", str(tiny_dataset), "--out",
                  str(tmp_path / "named"), "--metrics", "psnr", "--json")
    assert [m["method"] for m in json.loads(named.stdout)["methods"]] == ["copy-current-frame", "warp", "warp-fill", "warp-bg", "mine"]
    table = navwm(*args[:-4], "--metrics", "psnr,fvd").stdout
    assert "PSNR dB ↑ per future frame" in table and "copy-current-frame" in table and "t+11" in table
    flat = " ".join(table.split())  # rich wraps headers in a narrow terminal
    assert "action gain per future frame" in flat and "0 means the actions are ignored" in flat
    assert "fvd skipped: I3D weights missing" in table


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--metrics", "psnr,fdi"], "--metrics 'psnr,fdi': unknown fdi"),
     ([], "nowhere: no checkpoint there"),
     (["--mean-samples", "2"], "--mean-samples 2: averages posterior means, so needs --mean")],
)
def test_bad_options_are_one_line(tiny_dataset, extra, message):
    r = navwm("evaluate", "generation", "--checkpoint", "nowhere", "--data", str(tiny_dataset), *extra, check=False)
    assert r.returncode == 1 and message in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_checkpoint_that_cannot_run_is_skipped_with_its_reason(tiny_run, tiny_dataset, tmp_path):
    """Another frame size than the first checkpoint's, or a prior that needs depth the data lack: that
    checkpoint is skipped with the reason, the others are measured; when none can run, one error."""
    other = train_tiny(tiny_dataset, tmp_path / "run64", NO_DEPTH, "robot.image_size=64")
    report = evaluate_generation([tiny_run, other], [tiny_dataset], tmp_path / "o", ["psnr"], latency_runs=0)
    assert [m.method for m in report.methods][-1] == "run" and "run64" not in [m.method for m in report.methods]
    assert "sees other windows than" in report.skipped_methods["run64"]
    assert "'image_size': 64" in report.skipped_methods["run64"]
    rgb_only = tmp_path / "rgb"
    shutil.copytree(tiny_dataset, rgb_only)
    for f in rgb_only.glob("*/depth.npz"):
        f.unlink()
    prior = train_tiny(tiny_dataset, tmp_path / "prior", "model.geometric_prior=true", "robot.image_size=16")
    with pytest.raises(ConfigError, match="no --checkpoint can run on these data: prior reprojects the current frame"):
        evaluate_generation([prior], [rgb_only], tmp_path / "o2", ["psnr"], latency_runs=0)
    with pytest.raises(ConfigError, match="--limit must be a positive number of windows, got 0"):
        evaluate_generation([tiny_run], [tiny_dataset], tmp_path / "o", ["psnr"], limit=0)
    with pytest.raises(ConfigError, match="--mean-samples 4: averages posterior means, so needs --mean"):
        evaluate_generation([tiny_run], [tiny_dataset], tmp_path / "o", ["psnr"], mean_samples=4)


def test_set_metrics_per_index_pooled_and_per_clip(tiny_dataset):
    """Fréchet distances per future frame, pooled, and per clip (current frame + L), on raw-pixel features."""
    cfg = load_config(None, TINY)
    ds, idx = gen.test_windows([tiny_dataset], cfg.data, 32)
    seen = []

    def pixels(x: np.ndarray) -> np.ndarray:
        seen.append(x.shape)
        return x.reshape(len(x), -1)[:, ::97].astype(np.float64)  # a few pixel values as features

    def shifted(context: np.ndarray, actions: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
        return (copy_baseline(context, actions) // 2).astype(np.uint8)

    metrics = {"fid": SetMetric("fid", pixels, "frame"), "fvd": SetMetric("fvd", pixels, "clip")}
    rep, keep = benchmark([Method("half", shifted)], ds, idx, metrics, latency_runs=0)
    frames = np.stack([ds[i]["frames"] for i in idx])  # (3, 12, 32, 32, 3)
    truth, pred = frames[:, 1:], shifted(frames[:, :1], np.zeros((3, 11, 4)))
    res = rep.methods[0].metrics
    want = [frechet_distance_features(pixels(truth[:, k]), pixels(pred[:, k])) for k in range(11)]
    np.testing.assert_allclose(res["fid"]["per_index"], want, rtol=1e-9)
    pooled = frechet_distance_features(pixels(truth.reshape(-1, 32, 32, 3)), pixels(pred.reshape(-1, 32, 32, 3)))
    assert res["fid"]["overall"] == pytest.approx(pooled, rel=1e-9)
    clip_t, clip_p = np.concatenate([frames[:, :1], truth], 1), np.concatenate([frames[:, :1], pred], 1)
    assert res["fvd"]["per_index"] is None and res["fvd"]["overall"] == pytest.approx(
        frechet_distance_features(pixels(clip_t), pixels(clip_p)), rel=1e-9)
    assert (3, 12, 32, 32, 3) in seen and (33, 32, 32, 3) in seen  # clips of 12 frames; all 11 frames of 3 windows
    assert rep.methods[0].latency_s is None and len(keep.context) == 3

    one, _ = benchmark([Method("half", shifted)], ds, idx[:1], metrics, latency_runs=0)
    assert one.metrics["fid"]["skipped"] == "FID needs at least 2 windows, got 1" and one.methods[0].metrics == {}


def test_missing_weights_skip_only_their_metric(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    loaded, skipped = load_metrics(["psnr", "ssim", "lpips", "dreamsim", "fid", "fvd"])
    assert sorted(loaded) == ["psnr", "ssim"]
    assert "alexnet-owt-7be5be79.pth" in skipped["lpips"] and "--lpips-alexnet" in skipped["lpips"]
    if dreamsim_installed():
        assert f"DreamSim weights missing: {tmp_path / 'hub' / 'dreamsim'} does not exist" in skipped["dreamsim"]
    else:
        assert "needs the dreamsim package" in skipped["dreamsim"]
    assert "rgb_imagenet.pt" in skipped["fvd"] and INCEPTION_FILE in skipped["fid"]


def test_action_gain_is_zero_for_a_model_that_ignores_actions_and_positive_for_geometry(sim_dataset):
    """The control that exposes an action-blind model: copy scored as if it read actions gains exactly 0;
    the warp, which follows its actions by construction, gains on the real simulator's windows."""
    cfg = load_config(None, ["robot.image_size=32"])
    ds, idx = gen.test_windows([sim_dataset], cfg.data, 32, every=4, split="all")
    assert ds.with_depth and len(idx) >= 4
    methods = [Method("blind", copy_baseline), gen.warp_method(cfg)]
    rep, _ = benchmark(methods, ds, idx, load_metrics(["psnr"])[0], latency_runs=0)
    blind, warp = rep.methods
    assert blind.action_gain["psnr"]["overall"] == 0.0 and blind.action_gain["psnr"]["late"] == 0.0
    assert warp.action_gain["psnr"]["overall"] > 1.0
    assert warp.metrics["psnr"]["overall"] > blind.metrics["psnr"]["overall"]


def test_derangement_moves_every_window():
    for n in (2, 3, 10, 97):
        perm = gen.derangement(n, seed=n)
        assert sorted(perm) == list(range(n)) and not np.any(perm == np.arange(n))
    with pytest.raises(Exception, match="at least 2 windows"):
        gen.derangement(1)
